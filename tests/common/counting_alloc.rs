//! The counting global allocator shared by the test binaries that prove "no heap allocation
//! per frame". `#[global_allocator]` is per binary, so a binary opts in with
//! `#[path = "common/counting_alloc.rs"] mod counting_alloc;`. It forwards every call to the
//! system allocator and counts `alloc`/`alloc_zeroed`/`realloc` two ways:
//! [`ALL_THREADS`] over the whole process (for pipelines whose work runs on other threads),
//! and [`ALLOCATIONS`] only on threads that set [`COUNTING`] (for single-thread measurements
//! that must not see the test harness's own allocations).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

/// Allocations by any thread since the process started.
pub static ALL_THREADS: AtomicU64 = AtomicU64::new(0);
/// Allocations by threads while their [`COUNTING`] flag was set.
pub static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Set it on the thread whose allocations [`ALLOCATIONS`] should count.
    pub static COUNTING: Cell<bool> = const { Cell::new(false) };
}

/// Heap allocations `f` makes on this thread.
#[allow(dead_code)] // not every binary that counts uses it
pub fn allocations_on_this_thread(f: impl FnOnce()) -> usize {
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    ALLOCATIONS.load(Ordering::Relaxed) - before
}

/// Checks that `segment` allocates nothing on this thread over three calls, and that the
/// counter does count (so the zero is not vacuous).
#[allow(dead_code)]
pub fn assert_allocates_nothing(mut segment: impl FnMut()) {
    assert_eq!(
        allocations_on_this_thread(|| {
            for _ in 0..3 {
                segment();
            }
        }),
        0
    );
    let counted = allocations_on_this_thread(|| drop(std::hint::black_box(vec![1u8; 10])));
    assert!(counted > 0, "the counter counts nothing");
}

pub struct CountingAlloc;

fn count() {
    ALL_THREADS.fetch_add(1, Ordering::Relaxed);
    // `try_with`: the thread-local may already be gone while a thread is exiting.
    if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards every call unchanged to the system allocator; it only counts.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

//! The daemon's iceoryx2 service variant: `ipc_threadsafe` with pooled per-loan bookkeeping.
//!
//! iceoryx2 0.10 creates one reference-counted shared-state object per loaned sample
//! (`SampleMutUninit` → `ChunkMutSharedState::new` → `ArcThreadSafetyPolicy::new`). With the
//! stock policies (`Rc` / `Arc<MutexHandle>`) that is one heap allocation per published mask,
//! freespace and frame: the only allocation left on the daemon's frame path. iceoryx2 makes
//! that policy a swappable concept (an associated type of its `Service` trait), so
//! [`PooledIpc`] is `ipc_threadsafe::Service` with every concept unchanged except
//! `ArcThreadSafetyPolicy` = [`PooledArc`]: the same recursive, process-local mutex around the
//! value, in a slot that returns to a free list when the last reference drops. After warm-up
//! (one slot per sample in flight, per size), loans take a recycled slot and allocate nothing.
//!
//! Wire compatibility: the policy lives only inside the publishing process; shared memory,
//! events, naming and static configs are `ipc::Service`'s, so `ipc::Service` subscribers in
//! Rust, Python or C++ see no difference (tested by every cross-process test in
//! `tests/publish.rs` and `tests/daemon.rs`).
//!
//! The pool: one free list per slot layout, behind a `std::sync::Mutex` (taken once per loan
//! and once per release; never contended in practice, one sink thread publishes). Each list
//! keeps at most [`MAX_FREE_PER_LAYOUT`] slots; beyond that a slot goes back to the system
//! allocator, so a burst cannot pin memory forever.

// This module is an allocator-backed smart pointer: unsafe is its subject, each use is commented.
#![allow(unsafe_code)]

use core::fmt::Debug;
use core::ptr::NonNull;
use core::sync::atomic::{fence, AtomicUsize, Ordering};
use std::alloc::Layout;
use std::sync::Mutex as StdMutex;

use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_bb_posix::mutex::{Handle, Mutex, MutexBuilder, MutexGuard, MutexHandle, MutexType};
use iceoryx2_cal::arc_sync_policy::{ArcSyncPolicy, ArcSyncPolicyCreationError, LockGuard};
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::*;

/// Free slots kept per layout; more are released to the system allocator.
pub const MAX_FREE_PER_LAYOUT: usize = 64;

static LOANS: core::sync::atomic::AtomicU64 = core::sync::atomic::AtomicU64::new(0);

/// Number of [`PooledArc`]s created in this process so far: one per loaned sample (and a few
/// per port at creation). Lets tests see that publishing happened in a window.
pub fn loans() -> u64 {
    LOANS.load(Ordering::Relaxed)
}

/// `ipc_threadsafe::Service` with [`PooledArc`] as its thread-safety policy (module docs).
#[derive(Debug, Clone)]
pub struct PooledIpc {}

impl iceoryx2::service::Service for PooledIpc {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = event::recommended::Ipc;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> = PooledArc<T>;
    type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

impl iceoryx2::service::internal::ServiceInternal<PooledIpc> for PooledIpc {}

/// One free list: slots of exactly `layout`.
struct FreeList {
    layout: Layout,
    slots: Vec<NonNull<u8>>,
}

// SAFETY: the pointers are unused, uninitialised heap blocks owned by the pool; they carry no
// thread affinity, and every access goes through `POOL`'s mutex.
unsafe impl Send for FreeList {}

static POOL: StdMutex<Vec<FreeList>> = StdMutex::new(Vec::new());

fn pool() -> std::sync::MutexGuard<'static, Vec<FreeList>> {
    // A panic while holding the lock cannot leave a list inconsistent (push/pop only).
    POOL.lock().unwrap_or_else(|e| e.into_inner())
}

/// A block for `layout` from the pool, or from the system allocator when none is free.
fn take_block(layout: Layout) -> Option<NonNull<u8>> {
    if let Some(p) = pool()
        .iter_mut()
        .find(|l| l.layout == layout)
        .and_then(|l| l.slots.pop())
    {
        return Some(p);
    }
    // SAFETY: `layout` has non-zero size (a slot holds at least the reference count).
    NonNull::new(unsafe { std::alloc::alloc(layout) })
}

/// Returns a block of `layout` (contents already dropped) to the pool or the allocator.
///
/// # Safety
/// `block` came from [`take_block`] with the same `layout` and is no longer used.
unsafe fn give_block(block: NonNull<u8>, layout: Layout) {
    let mut lists = pool();
    let idx = match lists.iter().position(|l| l.layout == layout) {
        Some(i) => i,
        None => {
            // First release of this layout (warm-up): the list's capacity is reserved now so
            // steady-state pushes never reallocate.
            lists.push(FreeList {
                layout,
                slots: Vec::with_capacity(MAX_FREE_PER_LAYOUT),
            });
            lists.len() - 1
        }
    };
    let list = &mut lists[idx];
    if list.slots.len() < MAX_FREE_PER_LAYOUT {
        list.slots.push(block);
    } else {
        drop(lists);
        // SAFETY: per this function's contract the block was allocated with `layout`.
        unsafe { std::alloc::dealloc(block.as_ptr(), layout) };
    }
}

/// Number of free slots the pool holds for values of type `T` (for tests).
pub fn free_slots_for<T: Send + Debug + Abandonable>() -> usize {
    let layout = Layout::new::<Slot<T>>();
    pool()
        .iter()
        .find(|l| l.layout == layout)
        .map_or(0, |l| l.slots.len())
}

struct Slot<T: Send + Debug> {
    refs: AtomicUsize,
    handle: MutexHandle<T>,
}

/// A shared, recursive-mutex-protected value in a pooled slot: iceoryx2's
/// `MutexProtected` policy (an `Arc<MutexHandle<T>>`) without the per-object allocation.
pub struct PooledArc<T: Send + Debug + Abandonable> {
    slot: NonNull<Slot<T>>,
}

// SAFETY: as iceoryx2's `MutexProtected`: the value is only reached through the mutex, and the
// reference count is atomic.
unsafe impl<T: Send + Debug + Abandonable> Send for PooledArc<T> {}
// SAFETY: as above.
unsafe impl<T: Send + Debug + Abandonable> Sync for PooledArc<T> {}

impl<T: Send + Debug + Abandonable> PooledArc<T> {
    fn slot(&self) -> &Slot<T> {
        // SAFETY: the slot stays initialised while any `PooledArc` refers to it (refs > 0).
        unsafe { self.slot.as_ref() }
    }

    /// Number of `PooledArc`s sharing this value.
    pub fn ref_count(&self) -> usize {
        self.slot().refs.load(Ordering::Acquire)
    }
}

impl<T: Send + Debug + Abandonable> Debug for PooledArc<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PooledArc")
            .field("slot", &self.slot)
            .field("refs", &self.ref_count())
            .finish()
    }
}

impl<T: Send + Debug + Abandonable> Clone for PooledArc<T> {
    fn clone(&self) -> Self {
        // Relaxed as in `Arc::clone`: a new reference is made from an existing one.
        self.slot().refs.fetch_add(1, Ordering::Relaxed);
        Self { slot: self.slot }
    }
}

impl<T: Send + Debug + Abandonable> Drop for PooledArc<T> {
    fn drop(&mut self) {
        if self.slot().refs.fetch_sub(1, Ordering::Release) != 1 {
            return;
        }
        // Synchronise with every other reference's release before destroying (as `Arc`).
        fence(Ordering::Acquire);
        let block = self.slot.cast::<u8>();
        // SAFETY: this was the last reference; the slot is initialised and nobody else can
        // reach it. Dropping it destroys the mutex and drops the value.
        unsafe { core::ptr::drop_in_place(self.slot.as_ptr()) };
        // SAFETY: the block came from `take_block(Layout::new::<Slot<T>>())` in `new`.
        unsafe { give_block(block, Layout::new::<Slot<T>>()) };
    }
}

impl<T: Send + Debug + Abandonable> Abandonable for PooledArc<T> {
    unsafe fn abandon_in_place(mut this: NonNull<Self>) {
        // SAFETY: the caller passes a valid, initialised `PooledArc` it gives up.
        let this = unsafe { this.as_mut() };
        if this.ref_count() == 1 {
            // Sole owner: abandon the value without running its destructor (iceoryx2's
            // testing contract), and leak the slot with it, as `MutexProtected` does.
            match this.lock_raw() {
                Ok(mut guard) => {
                    // SAFETY: the guard gives exclusive access to the initialised value.
                    unsafe { T::abandon_in_place(NonNull::from(&mut *guard)) }
                }
                Err(e) => tracing::error!("PooledArc: cannot lock to abandon: {e:?}"),
            }
        } else {
            // SAFETY: `this` is valid and not used again by the caller.
            unsafe { core::ptr::drop_in_place(this) };
        }
    }
}

impl<T: Send + Debug + Abandonable> PooledArc<T> {
    fn lock_raw(
        &self,
    ) -> Result<MutexGuard<'_, T>, iceoryx2_bb_posix::mutex::MutexLockError<'_, T>> {
        // SAFETY: the handle was initialised by `MutexBuilder::create` in `new` and lives as
        // long as the slot.
        unsafe { Mutex::from_handle(&self.slot().handle) }.lock()
    }
}

/// Access to the value of a [`PooledArc`] while its mutex is held.
pub struct PooledGuard<'parent, T: Send + Debug> {
    guard: MutexGuard<'parent, T>,
    /// As `std`'s guard: not `Send` (the recursive mutex must be unlocked by the thread that
    /// locked it) and `Sync` only for a `Sync` value. iceoryx2's guard holds only a
    /// reference to the mutex handle, which it marks `Sync` for every `T`, so without this
    /// a guard of a `Cell` could be shared between threads in safe code.
    _not_send: core::marker::PhantomData<std::sync::MutexGuard<'parent, T>>,
}

impl<T: Send + Debug> core::ops::Deref for PooledGuard<'_, T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.guard
    }
}

impl<'parent, T: Send + Debug + Abandonable> LockGuard<'parent, T> for PooledGuard<'parent, T> {}

impl<T: Send + Debug + Abandonable> ArcSyncPolicy<T> for PooledArc<T> {
    type LockGuard<'parent>
        = PooledGuard<'parent, T>
    where
        Self: 'parent,
        T: 'parent;

    fn new(value: T) -> Result<Self, ArcSyncPolicyCreationError> {
        LOANS.fetch_add(1, Ordering::Relaxed);
        let layout = Layout::new::<Slot<T>>();
        let Some(block) = take_block(layout) else {
            return Err(ArcSyncPolicyCreationError::InsufficientResources);
        };
        let slot = block.cast::<Slot<T>>();
        // SAFETY: `block` is a fresh or recycled allocation of `Slot<T>`'s layout that nobody
        // else refers to; the mutex is initialised in place, at its final address.
        unsafe {
            slot.as_ptr().write(Slot {
                refs: AtomicUsize::new(1),
                handle: MutexHandle::new(),
            });
        }
        let created = MutexBuilder::new()
            .is_interprocess_capable(false)
            .mutex_type(MutexType::Recursive)
            // SAFETY: written just above.
            .create(value, unsafe { &slot.as_ref().handle });
        if let Err(e) = created {
            // SAFETY: the slot was written above and is not shared; undo and hand it back.
            unsafe {
                core::ptr::drop_in_place(slot.as_ptr());
                give_block(block, layout);
            }
            tracing::error!("PooledArc::new: cannot create the mutex: {e:?}");
            return Err(ArcSyncPolicyCreationError::InternalFailure);
        }
        Ok(Self { slot })
    }

    fn lock(&self) -> PooledGuard<'_, T> {
        match self.lock_raw() {
            Ok(guard) => PooledGuard {
                guard,
                _not_send: core::marker::PhantomData,
            },
            // A recursive, process-local mutex that was created successfully cannot fail to
            // lock (no EDEADLK, no owner death); iceoryx2's own policy panics here too.
            Err(e) => panic!("PooledArc: locking a valid recursive mutex failed: {e:?}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU32;
    use std::sync::Arc;

    /// A guard must not be `Send` (the recursive mutex is unlocked by the thread that locked
    /// it): checked at compile time. `AmbiguousIfSend::some_item` resolves only for a type
    /// that is not `Send`; for one that is, both impls apply and this does not compile.
    #[test]
    fn a_guard_is_not_send() {
        trait AmbiguousIfSend<A> {
            fn some_item() {}
        }
        impl<T: ?Sized> AmbiguousIfSend<()> for T {}
        impl<T: ?Sized + Send> AmbiguousIfSend<u8> for T {}
        <PooledGuard<'static, u64> as AmbiguousIfSend<_>>::some_item();
        // The check itself: a `Send` type makes the same call ambiguous, so it is not written
        // out here; the type that must be `Send`, the shared value, still is.
        fn is_send<T: Send>() {}
        is_send::<PooledArc<Tracked>>();
    }

    /// Counts its drops, so the tests see the value's destructor run exactly once.
    #[derive(Debug)]
    struct Tracked {
        value: u64,
        drops: Arc<AtomicU32>,
    }
    impl Drop for Tracked {
        fn drop(&mut self) {
            self.drops.fetch_add(1, Ordering::SeqCst);
        }
    }
    impl Abandonable for Tracked {
        unsafe fn abandon_in_place(_this: NonNull<Self>) {}
    }

    /// Free lists are keyed by layout: an odd size that no iceoryx2 state or other test value
    /// has, so this list is this test's alone.
    #[derive(Debug)]
    struct OnlyHere([u64; 37], Arc<AtomicU32>);
    impl Drop for OnlyHere {
        fn drop(&mut self) {
            self.1.fetch_add(1, Ordering::SeqCst);
        }
    }
    impl Abandonable for OnlyHere {
        unsafe fn abandon_in_place(_this: NonNull<Self>) {}
    }

    /// `PooledIpc` must stay `ipc_threadsafe::Service` in every concept but the thread-safety
    /// policy, or it would silently stop talking to `ipc::Service` processes after an
    /// iceoryx2 update. (`iceoryx2` is pinned to `=0.10.0` too; this catches a hand-copy slip.)
    #[test]
    fn pooled_ipc_has_exactly_ipc_threadsafes_concepts_but_the_arc_policy() {
        use core::any::TypeId;
        use iceoryx2::service::{ipc_threadsafe, Service};
        type P = PooledIpc;
        type I = ipc_threadsafe::Service;
        fn same<A: 'static, B: 'static>() -> bool {
            TypeId::of::<A>() == TypeId::of::<B>()
        }
        assert!(same::<
            <P as Service>::StaticStorage,
            <I as Service>::StaticStorage,
        >());
        assert!(same::<
            <P as Service>::ConfigSerializer,
            <I as Service>::ConfigSerializer,
        >());
        assert!(same::<
            <P as Service>::PersistentDynamicStorage<u64>,
            <I as Service>::PersistentDynamicStorage<u64>,
        >());
        assert!(same::<<P as Service>::Bag, <I as Service>::Bag>());
        assert!(same::<
            <P as Service>::DynamicStorage<u64>,
            <I as Service>::DynamicStorage<u64>,
        >());
        assert!(same::<
            <P as Service>::ServiceNameHasher,
            <I as Service>::ServiceNameHasher,
        >());
        assert!(same::<
            <P as Service>::SharedMemory,
            <I as Service>::SharedMemory,
        >());
        assert!(same::<
            <P as Service>::ResizableSharedMemory,
            <I as Service>::ResizableSharedMemory,
        >());
        assert!(same::<<P as Service>::Connection, <I as Service>::Connection>());
        assert!(same::<<P as Service>::Event, <I as Service>::Event>());
        assert!(same::<<P as Service>::Monitoring, <I as Service>::Monitoring>());
        assert!(same::<<P as Service>::Reactor, <I as Service>::Reactor>());
        assert!(same::<
            <P as Service>::BlackboardMgmt<u64>,
            <I as Service>::BlackboardMgmt<u64>,
        >());
        assert!(same::<
            <P as Service>::BlackboardPayload,
            <I as Service>::BlackboardPayload,
        >());
        assert!(same::<<P as Service>::UniqueId, <I as Service>::UniqueId>());
    }

    #[test]
    fn clones_share_one_value_and_the_last_drop_drops_it_once() {
        let drops = Arc::new(AtomicU32::new(0));
        let a = PooledArc::new(Tracked {
            value: 42,
            drops: drops.clone(),
        })
        .unwrap();
        let b = a.clone();
        let c = b.clone();
        assert_eq!(a.ref_count(), 3);
        assert_eq!(c.lock().value, 42);
        drop(a);
        drop(c);
        assert_eq!(drops.load(Ordering::SeqCst), 0, "one reference left");
        assert_eq!(b.ref_count(), 1);
        drop(b);
        assert_eq!(drops.load(Ordering::SeqCst), 1);
    }

    #[test]
    fn a_released_slot_is_reused_by_the_next_value_of_that_type() {
        let drops = Arc::new(AtomicU32::new(0));
        let first = PooledArc::new(OnlyHere([1; 37], drops.clone())).unwrap();
        let addr = first.slot.as_ptr() as usize;
        let before = free_slots_for::<OnlyHere>();
        drop(first);
        assert_eq!(free_slots_for::<OnlyHere>(), before + 1);
        let second = PooledArc::new(OnlyHere([2; 37], drops.clone())).unwrap();
        assert_eq!(
            second.slot.as_ptr() as usize,
            addr,
            "the freed slot came back"
        );
        assert_eq!(free_slots_for::<OnlyHere>(), before);
        assert_eq!(second.lock().0, [2; 37], "the new value, not the old one");
        drop(second);
        assert_eq!(drops.load(Ordering::SeqCst), 2);
    }

    #[test]
    fn the_lock_is_recursive_like_iceoryx2s_own_policy() {
        let a = PooledArc::new(Tracked {
            value: 7,
            drops: Arc::new(AtomicU32::new(0)),
        })
        .unwrap();
        let outer = a.lock();
        let inner = a.lock(); // would deadlock with a non-recursive mutex
        assert_eq!(outer.value + inner.value, 14);
    }

    #[test]
    fn references_dropped_on_many_threads_drop_the_value_exactly_once() {
        for _ in 0..50 {
            let drops = Arc::new(AtomicU32::new(0));
            let a = PooledArc::new(Tracked {
                value: 1,
                drops: drops.clone(),
            })
            .unwrap();
            let handles: Vec<_> = (0..4)
                .map(|_| {
                    let c = a.clone();
                    std::thread::spawn(move || {
                        let v = c.lock().value;
                        drop(c);
                        v
                    })
                })
                .collect();
            drop(a);
            let sum: u64 = handles.into_iter().map(|h| h.join().unwrap()).sum();
            assert_eq!(sum, 4);
            assert_eq!(drops.load(Ordering::SeqCst), 1);
        }
    }
}

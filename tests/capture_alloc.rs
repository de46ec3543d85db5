//! Zero heap allocations per frame in steady state on the replay path.
//!
//! Its own test binary because `#[global_allocator]` is per binary: a counting allocator wraps
//! the system one and counts every `alloc`/`realloc` in the whole process. After warm-up (every
//! pool filled, every thread's channel context created), the count must not move while
//! hundreds more frames go capture thread → queue → worker → delivery → sink.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use grassd::capture::{
    CameraSpec, CameraState, Delivery, FrameBuf, FrameMeta, FrameProcessor, Pipeline,
    PipelineConfig, ReplayConfig, ResultSink, SourceConfig,
};

#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::ALL_THREADS as ALLOCS;

/// Sums a frame into a pooled output: real work that touches every byte, no allocation.
struct Sum;
impl FrameProcessor for Sum {
    type Output = u64;
    type Error = std::convert::Infallible;
    fn new_output(&self, _camera: usize) -> u64 {
        0
    }
    fn process(&mut self, _c: usize, f: &FrameBuf, out: &mut u64) -> Result<(), Self::Error> {
        *out = f.data.iter().map(|&v| v as u64).sum();
        Ok(())
    }
}

struct Keep {
    last: [u64; 4],
    /// Once set, every 100th delivery stalls 150 ms (a descheduled or slow publisher): long
    /// enough at 200 fps for every output of a camera to be in flight.
    stall: Arc<AtomicBool>,
    delivered: u64,
}
impl ResultSink for Keep {
    type Output = u64;
    fn deliver(&mut self, c: usize, _m: &FrameMeta, out: &u64) -> Delivery {
        self.last[c] = *out;
        self.delivered += 1;
        if self.stall.load(Ordering::Relaxed) && self.delivered.is_multiple_of(100) {
            std::thread::sleep(Duration::from_millis(150));
        }
        Delivery::Published
    }
}

fn keep(stall: &Arc<AtomicBool>) -> Keep {
    Keep {
        last: [0; 4],
        stall: stall.clone(),
        delivered: 0,
    }
}

fn replay_cameras(n: usize) -> Vec<CameraSpec> {
    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/replay");
    (0..n)
        .map(|i| {
            CameraSpec::new(
                &format!("cam{i}"),
                640,
                480,
                SourceConfig::Replay(ReplayConfig {
                    images: Some(vec![
                        fixtures.join("weed00.jpg"),
                        fixtures.join("weed01.jpg"),
                    ]),
                    fps: Some(200.0),
                    ..Default::default()
                }),
            )
        })
        .collect()
}

/// Runs `cfg` to steady state (150 frames), then counts the process's heap allocations over
/// 600 more, with the sink stalling from then on when `stall_after_warmup`.
fn allocations_in_steady_state(cfg: PipelineConfig, stall_after_warmup: bool) -> (u64, u64) {
    let stall = Arc::new(AtomicBool::new(false));
    let p = Pipeline::start(cfg, |_| Sum, keep(&stall)).unwrap();
    let stats = p.stats();
    let total = || stats.iter().map(|s| s.published()).sum::<u64>();
    let watchdog = Instant::now() + Duration::from_secs(120);
    let wait_for = |n: u64| {
        while total() < n {
            assert!(
                Instant::now() < watchdog,
                "watchdog: only {} frames published",
                total()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    // Warm-up: every buffer has cycled and every thread has blocked on its channels.
    wait_for(150);
    assert!(stats.iter().all(|s| s.state() == CameraState::Up));
    stall.store(stall_after_warmup, Ordering::Relaxed);
    let before = ALLOCS.load(Ordering::SeqCst);
    let published_before = total();
    wait_for(published_before + 600);
    let after = ALLOCS.load(Ordering::SeqCst);
    let frames = total() - published_before;
    let report = p.stop(Duration::from_secs(10));
    assert!(report.stats.iter().all(|s| s.accounted()));
    (after - before, frames)
}

#[test]
fn steady_state_replay_capture_allocates_nothing_per_frame() {
    // (cameras, workers, sink stalls, what it shows). The second: six workers on one camera
    // behind a sink that stalls, so every output is in flight and all six park on the
    // camera's outputs at once, more than a channel's first waiter list holds (4); the
    // pipeline must have made room for them before frames flowed.
    for (cameras, workers, stall, case) in [
        (3, 2, false, "in steady state"),
        (1, 6, true, "with six workers and a stalling sink"),
    ] {
        let cfg = PipelineConfig {
            cameras: replay_cameras(cameras),
            workers,
            queue_depth: 2,
            ..Default::default()
        };
        let (allocations, frames) = allocations_in_steady_state(cfg, stall);
        assert_eq!(
            allocations, 0,
            "{allocations} heap allocations during {frames} frames {case}"
        );
    }
}

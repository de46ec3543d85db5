//! Zero heap allocations per frame in steady state on the replay path.
//!
//! Its own test binary because `#[global_allocator]` is per binary: a counting allocator wraps
//! the system one and counts every `alloc`/`realloc` in the whole process. After warm-up (every
//! pool filled, every thread's channel context created), the count must not move while
//! hundreds more frames go capture thread → queue → worker → delivery → sink.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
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
}
impl ResultSink for Keep {
    type Output = u64;
    fn deliver(&mut self, c: usize, _m: &FrameMeta, out: &u64) -> Delivery {
        self.last[c] = *out;
        Delivery::Published
    }
}

#[test]
fn steady_state_replay_capture_allocates_nothing_per_frame() {
    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/replay");
    let cams: Vec<CameraSpec> = (0..3)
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
        .collect();
    let cfg = PipelineConfig {
        cameras: cams,
        workers: 2,
        queue_depth: 2,
        ..Default::default()
    };
    let p = Pipeline::start(cfg, |_| Sum, Keep { last: [0; 4] }).unwrap();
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
    let before = ALLOCS.load(Ordering::SeqCst);
    let published_before = total();
    wait_for(published_before + 600);
    let after = ALLOCS.load(Ordering::SeqCst);
    let frames = total() - published_before;
    let report = p.stop(Duration::from_secs(10));
    assert!(report.stats.iter().all(|s| s.accounted()));
    assert_eq!(
        after - before,
        0,
        "{} heap allocations during {frames} frames in steady state",
        after - before
    );
}

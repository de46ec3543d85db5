//! Capture pipeline end to end: replay cameras (with injected faults) through capture threads,
//! the worker pool and in-order delivery; the Aravis backend against Aravis's in-process fake
//! GigE Vision camera on 127.0.0.1 (feature `aravis`); and the `grassd cameras` command.
//!
//! No timing assertions: waits are bounded by a watchdog that fails the test with the current
//! counters instead of hanging, and every assertion is about counts, order and content.

#[path = "common/skip.rs"]
mod skip;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use grassd::capture::{
    CameraSpec, CameraState, CameraStats, Delivery, DropReason, Fault, FaultKind, FrameBuf,
    FrameMeta, FrameProcessor, Pipeline, PipelineConfig, ReplayConfig, ReplaySource, ResultSink,
    SourceConfig,
};

/// Generous upper bound for anything to happen; hitting it is a failure (deadlock, lost frame),
/// not a speed measurement.
const WATCHDOG: Duration = Duration::from_secs(60);

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/replay")
        .join(name)
}

/// A raw capture of `n` frames where frame k is filled with byte k+1 and carries its index in
/// its first pixel, so workers can check which stored frame they got.
fn raw_capture(dir: &tempfile::TempDir, name: &str, w: usize, h: usize, n: usize) -> PathBuf {
    let mut bytes = Vec::with_capacity(w * h * 3 * n);
    for k in 0..n {
        let mut f = vec![(k + 1) as u8; w * h * 3];
        f[0] = k as u8;
        bytes.extend_from_slice(&f);
    }
    let p = dir.path().join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn at(frame: u64, kind: FaultKind) -> Fault {
    Fault {
        at_frame: Some(frame),
        at_ms: None,
        kind,
    }
}

/// Checks each frame's content against the raw capture's layout, with an optional delay.
struct Checker {
    delay: Duration,
}

impl FrameProcessor for Checker {
    type Output = (u8, bool);
    type Error = std::convert::Infallible;
    fn new_output(&self, _camera: usize) -> (u8, bool) {
        (0, false)
    }
    fn process(
        &mut self,
        _c: usize,
        f: &FrameBuf,
        out: &mut (u8, bool),
    ) -> Result<(), Self::Error> {
        if !self.delay.is_zero() {
            std::thread::sleep(self.delay);
        }
        let k = f.data[0];
        let fill = f.data[1];
        out.0 = k;
        out.1 = f.data[1..].iter().all(|&v| v == fill) && fill == k.wrapping_add(1);
        Ok(())
    }
}

#[derive(Default)]
struct Log {
    /// Per camera: (sequence, stored frame index, content ok).
    got: HashMap<usize, Vec<(u64, u8, bool)>>,
    /// Per camera: states seen by tick().
    states: HashMap<usize, Vec<CameraState>>,
    /// Frames of other cameras delivered while camera 0 was Down.
    delivered_while_0_down: u64,
}

struct Sink {
    log: Arc<Mutex<Log>>,
    stats: Vec<Arc<CameraStats>>,
}

impl ResultSink for Sink {
    type Output = (u8, bool);
    fn started(&mut self, stats: &[Arc<CameraStats>]) {
        self.stats = stats.to_vec();
    }
    fn deliver(&mut self, camera: usize, meta: &FrameMeta, out: &(u8, bool)) -> Delivery {
        let mut log = self.log.lock().unwrap();
        log.got
            .entry(camera)
            .or_default()
            .push((meta.sequence, out.0, out.1));
        if camera != 0 && self.stats[0].state() == CameraState::Down {
            log.delivered_while_0_down += 1;
        }
        Delivery::Published
    }
    fn tick(&mut self, _now: u64) {
        let mut log = self.log.lock().unwrap();
        for (i, s) in self.stats.iter().enumerate() {
            let st = s.state();
            let v = log.states.entry(i).or_default();
            if v.last() != Some(&st) {
                v.push(st);
            }
        }
    }
}

fn sink() -> (Sink, Arc<Mutex<Log>>) {
    let log = Arc::new(Mutex::new(Log::default()));
    (
        Sink {
            log: log.clone(),
            stats: Vec::new(),
        },
        log,
    )
}

fn replay(raw: PathBuf, fps: f64, frames: u64, faults: Vec<Fault>) -> SourceConfig {
    SourceConfig::Replay(ReplayConfig {
        raw: Some(raw),
        fps: Some(fps),
        max_frames: Some(frames),
        faults,
        ..Default::default()
    })
}

fn wait_until_ended<S: ResultSink>(p: &Pipeline<S>)
where
    S::Output: Send + 'static,
{
    let end = Instant::now() + WATCHDOG;
    while p.stats().iter().any(|s| s.state() != CameraState::Ended) {
        assert!(
            Instant::now() < end,
            "watchdog: cameras did not end: {:?}",
            p.snapshot()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn several_replay_cameras_with_stalls_disconnects_and_corrupt_frames_account_for_every_frame() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (32, 24);
    let raw = raw_capture(&dir, "cap.rgb", w, h, 7);
    let cams = vec![
        CameraSpec::new(
            "front",
            w,
            h,
            replay(
                raw.clone(),
                250.0,
                120,
                vec![
                    at(10, FaultKind::Disconnect { down_for_ms: 150 }),
                    at(30, FaultKind::Corrupt {}),
                    at(31, FaultKind::Corrupt {}),
                    at(50, FaultKind::Stall { duration_ms: 120 }),
                ],
            ),
        ),
        CameraSpec::new(
            "left",
            w,
            h,
            replay(
                raw.clone(),
                250.0,
                120,
                vec![
                    at(5, FaultKind::Truncated {}),
                    at(
                        6,
                        FaultKind::WrongSize {
                            width: 16,
                            height: 12,
                        },
                    ),
                    at(40, FaultKind::Burst { count: 30 }),
                ],
            ),
        ),
        CameraSpec::new("right", w, h, replay(raw.clone(), 0.0, 300, vec![])),
    ];
    let cfg = PipelineConfig {
        cameras: cams,
        workers: 2,
        queue_depth: 2,
        buffers_per_camera: 0,
        reopen_backoff_initial: Duration::from_millis(20),
        reopen_backoff_max: Duration::from_millis(80),
    };
    let (sink, log) = sink();
    let p = Pipeline::start(
        cfg,
        |_| Checker {
            delay: Duration::from_micros(300),
        },
        sink,
    )
    .unwrap();
    wait_until_ended(&p);
    let report = p.stop(Duration::from_secs(10));
    assert!(report.clean);
    let log = log.lock().unwrap();
    for (i, s) in report.stats.iter().enumerate() {
        assert!(
            s.accounted(),
            "captured {} != published {} + dropped {} for {s}",
            s.captured,
            s.published,
            s.dropped_total()
        );
        let got = log.got.get(&i).cloned().unwrap_or_default();
        assert_eq!(got.len() as u64, s.published, "{s}");
        assert!(
            got.windows(2).all(|w| w[0].0 < w[1].0),
            "camera {i} out of order"
        );
        assert!(
            got.iter().all(|g| g.2),
            "camera {i} got a frame with mixed content"
        );
        // Each delivered frame is the stored frame its capture index points at.
        assert!(
            got.iter().all(|g| g.1 as u64 == g.0 % 7),
            "camera {i}: wrong frame content"
        );
    }
    let [front, left, right] = &report.stats[..] else {
        panic!()
    };
    assert_eq!(front.captured, 120);
    assert_eq!(front.dropped(DropReason::Corrupt), 2);
    assert_eq!(front.reconnects, 1);
    assert_eq!(left.captured, 120);
    assert_eq!(left.dropped(DropReason::Corrupt), 1);
    assert_eq!(left.dropped(DropReason::WrongSize), 1);
    assert_eq!(right.captured, 300);
    // The unpaced camera (a file, not a camera) waits for the two workers: none of its frames
    // is dropped for want of room, each is processed (a result finishing behind the next one
    // is still dropped `late`).
    assert_eq!(right.dropped(DropReason::QueueFull), 0, "{right}");
    assert_eq!(right.processed, 300, "{right}");
    // Camera 0 was seen Down by the sink, and came back Up.
    let st = &log.states[&0];
    let down = st
        .iter()
        .position(|&s| s == CameraState::Down)
        .expect("front never reported down");
    assert!(st[down..].contains(&CameraState::Up), "{st:?}");
}

#[test]
fn a_disconnected_camera_is_down_meanwhile_others_carry_on_and_it_comes_back_after_backoff() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (16, 8);
    let raw = raw_capture(&dir, "cap.rgb", w, h, 3);
    let cfg = PipelineConfig {
        cameras: vec![
            CameraSpec::new(
                "lost",
                w,
                h,
                replay(
                    raw.clone(),
                    200.0,
                    60,
                    vec![at(5, FaultKind::Disconnect { down_for_ms: 300 })],
                ),
            ),
            CameraSpec::new("steady", w, h, replay(raw.clone(), 200.0, 150, vec![])),
        ],
        workers: 1,
        // Deep enough that a starved worker cannot lose frames 4 and 5, asserted below.
        queue_depth: 64,
        buffers_per_camera: 0,
        reopen_backoff_initial: Duration::from_millis(10),
        reopen_backoff_max: Duration::from_millis(40),
    };
    let (sink, log) = sink();
    let started = std::time::Instant::now();
    let p = Pipeline::start(
        cfg,
        |_| Checker {
            delay: Duration::ZERO,
        },
        sink,
    )
    .unwrap();
    wait_until_ended(&p);
    let report = p.stop(Duration::from_secs(10));
    let elapsed = started.elapsed();
    let log = log.lock().unwrap();
    let lost = &report.stats[0];
    // The reopen attempts back off: after the loss the camera waits 10 ms, then 20, then 40
    // for every failed attempt. Waits are never shorter than asked, so no more attempts fit in
    // the whole run than this schedule allows (a retry every 10 ms would make ~30 in the
    // 300 ms the camera is unplugged; the exact schedule is the pipeline's unit test).
    let (mut at, mut wait, mut most) = (Duration::from_millis(10), Duration::from_millis(20), 0);
    while at < elapsed {
        most += 1;
        at += wait;
        wait = (wait * 2).min(Duration::from_millis(40));
    }
    assert!(
        (1..=most).contains(&lost.open_failures),
        "{} failed opens in {elapsed:?} (at most {most} with backoff)",
        lost.open_failures
    );
    assert_eq!(report.stats[1].open_failures, 0);
    assert!(lost.accounted() && report.stats[1].accounted());
    // Reopen attempts fail while the camera is unplugged; it comes back once, with its frames
    // continuing where they stopped.
    assert_eq!(lost.reconnects, 1, "{lost}");
    assert_eq!(lost.captured, 60);
    assert!(
        log.delivered_while_0_down > 0,
        "the other camera stalled while one was down"
    );
    let seqs: Vec<u64> = log.got[&0].iter().map(|g| g.0).collect();
    assert!(seqs.contains(&4) && seqs.contains(&5), "{seqs:?}");
}

#[test]
fn a_backend_that_panics_leaves_its_camera_down_and_reopened_not_dead_and_up() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (16, 8);
    let raw = raw_capture(&dir, "cap.rgb", w, h, 3);
    let cfg = PipelineConfig {
        cameras: vec![CameraSpec::new(
            "buggy",
            w,
            h,
            replay(
                raw,
                200.0,
                1000,
                vec![at(5, FaultKind::Panic { reopen: true })],
            ),
        )],
        workers: 1,
        queue_depth: 4,
        buffers_per_camera: 0,
        reopen_backoff_initial: Duration::from_millis(10),
        reopen_backoff_max: Duration::from_millis(200),
    };
    let (sink, log) = sink();
    let p = Pipeline::start(
        cfg,
        |_| Checker {
            delay: Duration::ZERO,
        },
        sink,
    )
    .unwrap();
    // Reopened from scratch each time, the replay panics again at its frame 5: three rounds.
    let end = Instant::now() + WATCHDOG;
    while p.stats()[0].reconnects() < 3 || p.stats()[0].captured() < 16 {
        assert!(Instant::now() < end, "watchdog: {:?}", p.snapshot());
        std::thread::sleep(Duration::from_millis(5));
    }
    let report = p.stop(Duration::from_secs(10));
    let log = log.lock().unwrap();
    let s = &report.stats[0];
    assert!(s.accounted(), "{s}");
    assert!(s.published >= 15, "{s}");
    // Each panic counted in the camera's stats (and said in its final line).
    assert!(s.panics >= 3, "{s}");
    assert!(s.to_string().contains("backend panics"), "{s}");
    // Seen down after each panic, and up again.
    let states = &log.states[&0];
    let downs = states
        .windows(2)
        .filter(|p| p == &[CameraState::Up, CameraState::Down])
        .count();
    assert!(downs >= 2, "{states:?}");
    assert!(states.contains(&CameraState::Up), "{states:?}");
}

#[test]
fn a_result_sink_that_panics_is_seen_as_no_longer_delivering() {
    struct Breaks(u32);
    impl ResultSink for Breaks {
        type Output = u64;
        fn deliver(&mut self, _c: usize, _m: &FrameMeta, _out: &u64) -> Delivery {
            self.0 += 1;
            assert!(self.0 < 3, "a bug in the sink");
            Delivery::Published
        }
    }
    struct Count;
    impl FrameProcessor for Count {
        type Output = u64;
        type Error = std::convert::Infallible;
        fn new_output(&self, _c: usize) -> u64 {
            0
        }
        fn process(&mut self, _c: usize, f: &FrameBuf, out: &mut u64) -> Result<(), Self::Error> {
            *out = f.meta.sequence;
            Ok(())
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let raw = raw_capture(&dir, "cap.rgb", 16, 8, 3);
    let cfg = PipelineConfig {
        cameras: vec![CameraSpec::new(
            "c",
            16,
            8,
            replay(raw, 200.0, 1000, vec![]),
        )],
        workers: 1,
        ..Default::default()
    };
    let p = Pipeline::start(cfg, |_| Count, Breaks(0)).unwrap();
    assert!(p.delivery_running());
    let end = Instant::now() + WATCHDOG;
    while p.delivery_running() {
        assert!(Instant::now() < end, "watchdog: {:?}", p.snapshot());
        std::thread::sleep(Duration::from_millis(5));
    }
    let report = p.stop(Duration::from_secs(1));
    assert!(report.sink.is_none(), "the sink died with its thread");
}

#[test]
fn frames_still_in_flight_when_stop_runs_out_of_time_are_counted_as_shutdown() {
    let dir = tempfile::tempdir().unwrap();
    let raw = raw_capture(&dir, "cap.rgb", 8, 8, 2);
    let cfg = PipelineConfig {
        cameras: (0..3)
            .map(|i| {
                // 1000 fps for 1000 s: the cameras outrun the 30 ms workers (queues stay
                // full) but never run out of frames before `stop`, however slowly the workers
                // get scheduled (unthrottled, a slow machine could capture all the frames first
                // and leave nothing in flight).
                CameraSpec::new(
                    &format!("c{i}"),
                    8,
                    8,
                    replay(raw.clone(), 1000.0, 1_000_000, vec![]),
                )
            })
            .collect(),
        workers: 2,
        queue_depth: 3,
        ..Default::default()
    };
    let (sink, _log) = sink();
    let p = Pipeline::start(
        cfg,
        |_| Checker {
            delay: Duration::from_millis(10),
        },
        sink,
    )
    .unwrap();
    let end = Instant::now() + WATCHDOG;
    while p.stats().iter().any(|s| s.published() < 2) {
        assert!(Instant::now() < end, "watchdog: {:?}", p.snapshot());
        std::thread::sleep(Duration::from_millis(5));
    }
    let report = p.stop(Duration::ZERO);
    // Every thread finished after the abort (a worker's frame takes 10 ms, the grace is
    // 100 ms), so each frame in flight was counted where it was, not made up by difference.
    assert_eq!(report.unjoined_in_flight, 0, "{:?}", report.stats);
    for s in &report.stats {
        assert!(s.accounted(), "{s}");
        assert_eq!(s.state, CameraState::Stopped);
    }
    let shutdown: u64 = report
        .stats
        .iter()
        .map(|s| s.dropped(DropReason::Shutdown))
        .sum();
    assert!(shutdown > 0, "{:?}", report.stats);
}

/// A snapshot taken while frames flow never shows more frames published or dropped than
/// captured (the status line and systemd's STATUS= print them mid-run): outcomes are read
/// before captures. (With the old order, captures read between two outcomes, the window is
/// nanoseconds wide against a frame's microseconds from capture to publish: this guards the
/// invariant, it did not catch the old order in three runs.)
#[test]
fn a_snapshot_mid_run_never_counts_more_outcomes_than_captures() {
    let dir = tempfile::tempdir().unwrap();
    let raw = raw_capture(&dir, "cap.rgb", 8, 8, 2);
    let cfg = PipelineConfig {
        cameras: (0..2)
            .map(|i| {
                CameraSpec::new(
                    &format!("c{i}"),
                    8,
                    8,
                    replay(raw.clone(), 2000.0, 1_000_000, vec![]),
                )
            })
            .collect(),
        workers: 2,
        queue_depth: 2,
        ..Default::default()
    };
    let (sink, _log) = sink();
    let p = Pipeline::start(
        cfg,
        |_| Checker {
            delay: Duration::ZERO,
        },
        sink,
    )
    .unwrap();
    let stats = p.stats();
    let end = Instant::now() + WATCHDOG;
    let mut seen = 0u64;
    while stats.iter().map(|s| s.published()).sum::<u64>() < 3000 {
        assert!(Instant::now() < end, "watchdog: {:?}", p.snapshot());
        for s in &stats {
            let snap = s.snapshot();
            assert!(
                snap.published + snap.dropped_total() <= snap.captured,
                "mid-run snapshot: {snap}"
            );
            seen += 1;
        }
    }
    assert!(seen > 100, "only {seen} snapshots taken");
    let r = p.stop(Duration::from_secs(5));
    assert!(r.stats.iter().all(|s| s.accounted()));
}

/// Workers that cannot keep up serve the cameras in turn: four equal cameras on one slow
/// worker each get a fair share of it, none is starved (before, the camera whose queue was
/// always full filled the token channel, and the others got a quarter of its share or less).
#[test]
fn cameras_share_an_overloaded_worker_fairly() {
    let dir = tempfile::tempdir().unwrap();
    let raw = raw_capture(&dir, "cap.rgb", 8, 8, 2);
    let cfg = PipelineConfig {
        // One camera four times as fast as the others: its queue is always full.
        cameras: [120.0, 30.0, 30.0, 30.0]
            .iter()
            .enumerate()
            .map(|(i, &fps)| {
                CameraSpec::new(
                    &format!("c{i}"),
                    8,
                    8,
                    replay(raw.clone(), fps, 1_000_000, vec![]),
                )
            })
            .collect(),
        workers: 1,
        queue_depth: 2,
        ..Default::default()
    };
    let (sink, _log) = sink();
    // 210 fps against a worker that takes 12 ms a frame (83 fps at most): always behind, and
    // the three slower cameras alone (90 fps) keep it busy too.
    let p = Pipeline::start(
        cfg,
        |_| Checker {
            delay: Duration::from_millis(12),
        },
        sink,
    )
    .unwrap();
    let end = Instant::now() + WATCHDOG;
    while p.stats().iter().map(|s| s.published()).sum::<u64>() < 200 {
        assert!(Instant::now() < end, "watchdog: {:?}", p.snapshot());
        std::thread::sleep(Duration::from_millis(10));
    }
    let report = p.stop(Duration::from_secs(5));
    let published: Vec<u64> = report.stats.iter().map(|s| s.published).collect();
    assert!(
        report
            .stats
            .iter()
            .all(|s| s.dropped(DropReason::QueueFull) > 0),
        "the worker was not behind: {:?}",
        report.stats
    );
    let (min, max) = (
        published.iter().min().unwrap(),
        published.iter().max().unwrap(),
    );
    // In turn: 53 / 53 / 53 / 52 here; served by the token's camera: 172 / 20 / 13 / 4.
    assert!(4 * min >= 3 * max, "unfair shares {published:?}");
}

#[test]
fn a_worker_stuck_past_the_stop_deadline_leaves_its_frame_counted_as_shutdown_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let raw = raw_capture(&dir, "cap.rgb", 8, 8, 2);
    let cfg = PipelineConfig {
        cameras: vec![CameraSpec::new(
            "c",
            8,
            8,
            replay(raw, 1000.0, 1_000_000, vec![]),
        )],
        workers: 1,
        queue_depth: 2,
        ..Default::default()
    };
    let (sink, _log) = sink();
    // The first frame keeps its worker far longer than the stop's grace.
    let p = Pipeline::start(
        cfg,
        |_| Checker {
            delay: Duration::from_secs(20),
        },
        sink,
    )
    .unwrap();
    let end = Instant::now() + WATCHDOG;
    while p.stats()[0].snapshot().dropped(DropReason::QueueFull) == 0 {
        assert!(Instant::now() < end, "watchdog: {:?}", p.snapshot());
        std::thread::sleep(Duration::from_millis(5));
    }
    let report = p.stop(Duration::ZERO);
    assert!(!report.clean);
    // The delivery thread did not wait for the stuck worker: the sink came back.
    assert!(
        report.sink.is_some(),
        "the sink was lost with the stuck worker"
    );
    let s = &report.stats[0];
    assert!(s.accounted(), "{s}");
    assert_eq!(s.published, 0, "{s}");
    // The worker's frame could only be counted by difference, and the report says how many.
    assert!(report.unjoined_in_flight >= 1, "{s}");
    assert!(
        s.dropped(DropReason::Shutdown) >= report.unjoined_in_flight,
        "{s}"
    );
}

#[test]
fn replay_images_of_another_size_are_refused_naming_the_file_and_both_sizes() {
    let cfg = ReplayConfig {
        images: Some(vec![fixture("weed00.jpg"), fixture("weed01.jpg")]),
        looping: false,
        ..Default::default()
    };
    let e = match ReplaySource::open("small", 320, 240, &cfg) {
        Ok(_) => panic!("640x480 images opened for a 320x240 camera"),
        Err(e) => grassd::error_with_causes(&e),
    };
    assert!(
        e.contains("small") && e.contains("weed00.jpg is 640x480") && e.contains("320x240"),
        "{e}"
    );
    // More frames than a replay camera may hold are refused before any is decoded.
    let many = ReplayConfig {
        images: Some(vec![fixture("weed00.jpg"); 10_000]),
        ..cfg
    };
    let e = match ReplaySource::open("many", 640, 480, &many) {
        Ok(_) => panic!("10 000 frames opened"),
        Err(e) => grassd::error_with_causes(&e),
    };
    assert!(
        e.contains("10000 images of 640x480") && e.contains("MiB"),
        "{e}"
    );
}

#[test]
fn a_source_config_in_toml_builds_a_running_replay_camera() {
    let dir = tempfile::tempdir().unwrap();
    let raw = raw_capture(&dir, "cap.rgb", 8, 8, 4);
    let toml_text = format!(
        r#"
        backend = "replay"
        raw = "{}"
        fps = 500
        loop = true
        max-frames = 20
        faults = [
          {{ at-frame = 3, kind = "corrupt" }},
          {{ at-ms = 5, kind = "stall", duration-ms = 20 }},
        ]
        "#,
        raw.display()
    );
    let src: SourceConfig = toml::from_str(&toml_text).unwrap();
    let cfg = PipelineConfig {
        cameras: vec![CameraSpec::new("t", 8, 8, src)],
        workers: 1,
        ..Default::default()
    };
    let (sink, _log) = sink();
    let p = Pipeline::start(
        cfg,
        |_| Checker {
            delay: Duration::ZERO,
        },
        sink,
    )
    .unwrap();
    wait_until_ended(&p);
    let r = p.stop(Duration::from_secs(5));
    assert_eq!(r.stats[0].captured, 20);
    assert_eq!(r.stats[0].dropped(DropReason::Corrupt), 1);
    assert!(r.stats[0].accounted());
}

#[test]
fn grassd_cameras_says_what_each_built_backend_found() {
    let bin = env!("CARGO_BIN_EXE_grassd");
    // Aravis discovery broadcasts: run it only inside a private network namespace.
    let aravis = cfg!(feature = "aravis");
    let out = if aravis {
        let unshare = std::process::Command::new("unshare")
            .args([
                "-n",
                "sh",
                "-c",
                &format!("ip link set lo up && exec {bin} cameras"),
            ])
            .output();
        match unshare {
            Ok(o) if o.status.success() => o,
            Ok(o) => {
                let err = String::from_utf8_lossy(&o.stderr);
                if err.contains("unshare") {
                    skip::skip_unless_ci(&format!("no network namespace available here: {err}"));
                    return;
                }
                panic!("grassd cameras failed: {err}");
            }
            Err(e) => {
                skip::skip_unless_ci(&format!("unshare not available: {e}"));
                return;
            }
        }
    } else {
        let o = std::process::Command::new(bin)
            .arg("cameras")
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        o
    };
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("replay"), "{text}");
    for (feature, name) in [
        (cfg!(feature = "v4l2"), "V4L2"),
        (aravis, "Aravis"),
        (cfg!(feature = "dc1394"), "FireWire"),
    ] {
        let line = text
            .lines()
            .find(|l| l.contains(name))
            .unwrap_or_else(|| panic!("no {name} line: {text}"));
        if feature {
            // No cameras on this machine: each backend says so on its own line.
            assert!(line.contains(": no "), "{name}: {line}");
        } else {
            assert!(line.contains("not built"), "{text}");
        }
    }
}

/// Aravis's own fake GigE Vision camera, in process, on 127.0.0.1 only (opened by address: no
/// discovery broadcast). One camera for all formats, since a second would need the same port.
#[cfg(feature = "aravis")]
mod aravis_fake {
    use super::*;
    use grassd::capture::AravisConfig;
    use std::os::fd::AsRawFd;

    /// Every fake camera listens on 127.0.0.1's GVCP port, so two tests (nextest runs each in
    /// its own process) must not run one at the same time: a pipeline would talk to the other
    /// test's camera (seen: a 60 s watchdog under load). Held until the returned file drops.
    fn one_fake_camera_at_a_time() -> std::fs::File {
        let path = std::env::temp_dir().join("grassd-test-aravis-fake.lock");
        let lock = std::fs::File::create(&path).expect("lock file");
        // SAFETY: `flock` on a file descriptor this function owns for the duration of the call.
        #[allow(unsafe_code)]
        let rc = unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX) };
        assert_eq!(rc, 0, "flock {}", path.display());
        lock
    }

    /// Records what the worker saw.
    struct Inspect;
    #[derive(Default, Clone, Debug)]
    struct Seen {
        size: (usize, usize),
        grey: bool,
        lit: bool,
        worker_thread: bool,
        device_ts: bool,
        /// Now minus the frame's capture time on each clock (None: in the future).
        age_ns: (Option<u64>, Option<u64>),
    }
    impl FrameProcessor for Inspect {
        type Output = Seen;
        type Error = std::convert::Infallible;
        fn new_output(&self, _c: usize) -> Seen {
            Seen::default()
        }
        fn process(&mut self, _c: usize, f: &FrameBuf, out: &mut Seen) -> Result<(), Self::Error> {
            out.size = (f.width, f.height);
            out.grey = f.data.chunks_exact(3).all(|p| p[0] == p[1] && p[1] == p[2]);
            out.lit = f.data.iter().any(|&v| v != 0);
            out.worker_thread = std::thread::current()
                .name()
                .is_some_and(|n| n.starts_with("worker-"));
            out.device_ts = f.meta.device_timestamp_ns.is_some();
            let (mono, real) = grassd::frame::now_ns();
            out.age_ns = (
                mono.checked_sub(f.meta.capture_monotonic_ns),
                real.checked_sub(f.meta.capture_realtime_ns),
            );
            Ok(())
        }
    }
    struct Gather(Arc<Mutex<Vec<Seen>>>);
    impl ResultSink for Gather {
        type Output = Seen;
        fn deliver(&mut self, _c: usize, _m: &FrameMeta, out: &Seen) -> Delivery {
            self.0.lock().unwrap().push(out.clone());
            Delivery::Published
        }
    }

    fn run(format: &str) -> (Vec<Seen>, grassd::capture::StatsSnapshot) {
        let src = SourceConfig::Aravis(AravisConfig {
            device: "127.0.0.1".into(),
            pixel_format: format.into(),
            frame_rate: Some(30.0),
            exposure_us: None,
            gain_db: None,
            stream_buffers: Some(4),
            packet_size: None,
        });
        let cfg = PipelineConfig {
            cameras: vec![CameraSpec::new("gige", 640, 480, src)],
            workers: 2,
            queue_depth: 2,
            ..Default::default()
        };
        let seen = Arc::new(Mutex::new(Vec::new()));
        let p = Pipeline::start(cfg, |_| Inspect, Gather(seen.clone()))
            .unwrap_or_else(|e| panic!("{format}: {}", grassd::error_with_causes(&e)));
        let end = Instant::now() + WATCHDOG;
        while p.stats()[0].published() < 5 {
            assert!(
                Instant::now() < end,
                "watchdog {format}: {:?}",
                p.snapshot()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        let r = p.stop(Duration::from_secs(5));
        let v = seen.lock().unwrap().clone();
        (v, r.stats[0].clone())
    }

    /// A GigE camera that vanishes mid-stream (the fake camera is destroyed) is found lost
    /// through its control channel, goes Down and is retried with backoff; when it is back, the
    /// pipeline reconnects by itself and frames flow again; every frame is accounted for.
    #[test]
    fn a_gige_camera_that_vanishes_mid_stream_goes_down_and_is_reconnected_when_it_is_back() {
        let _one = one_fake_camera_at_a_time();
        let fake = aravis::GvFakeCamera::new(Some("127.0.0.1"), Some("GRASSD-VANISH"));
        let src = SourceConfig::Aravis(AravisConfig {
            device: "127.0.0.1".into(),
            pixel_format: "Mono8".into(),
            frame_rate: Some(30.0),
            exposure_us: None,
            gain_db: None,
            stream_buffers: Some(4),
            packet_size: None,
        });
        let cfg = PipelineConfig {
            cameras: vec![CameraSpec::new("gige", 640, 480, src)],
            workers: 1,
            queue_depth: 2,
            reopen_backoff_initial: Duration::from_millis(50),
            ..Default::default()
        };
        let seen = Arc::new(Mutex::new(Vec::new()));
        let p = Pipeline::start(cfg, |_| Inspect, Gather(seen.clone()))
            .unwrap_or_else(|e| panic!("{}", grassd::error_with_causes(&e)));
        let stats = p.stats();
        let wait_for = |what: &str, done: &dyn Fn() -> bool| {
            let end = Instant::now() + WATCHDOG;
            while !done() {
                assert!(Instant::now() < end, "watchdog, {what}: {:?}", p.snapshot());
                std::thread::sleep(Duration::from_millis(10));
            }
        };
        wait_for("first frames", &|| stats[0].published() >= 5);
        drop(fake);
        wait_for("camera down", &|| stats[0].state() == CameraState::Down);
        // Retried while it is gone, and failing.
        wait_for("a failed reopen", &|| stats[0].open_failures() >= 1);
        let before = stats[0].published();
        let _back = aravis::GvFakeCamera::new(Some("127.0.0.1"), Some("GRASSD-VANISH"));
        wait_for("reconnected and streaming", &|| {
            stats[0].snapshot().reconnects >= 1 && stats[0].published() >= before + 5
        });
        let r = p.stop(Duration::from_secs(5));
        let s = &r.stats[0];
        assert!(s.accounted(), "{s}");
        assert_eq!(s.state, CameraState::Stopped);
    }

    /// A camera that refuses its configured pixel format (the fake camera has no BGR8) is
    /// down at start and retried, as at run time: it does not stop the pipeline starting.
    #[test]
    fn a_camera_that_refuses_its_format_at_start_is_down_and_retried_not_fatal() {
        let _one = one_fake_camera_at_a_time();
        let _fake = aravis::GvFakeCamera::new(Some("127.0.0.1"), Some("GRASSD-TEST"));
        let src = SourceConfig::Aravis(AravisConfig {
            device: "127.0.0.1".into(),
            pixel_format: "BGR8".into(),
            frame_rate: Some(30.0),
            exposure_us: None,
            gain_db: None,
            stream_buffers: Some(4),
            packet_size: None,
        });
        let cfg = PipelineConfig {
            cameras: vec![CameraSpec::new("gige", 640, 480, src)],
            workers: 1,
            queue_depth: 2,
            reopen_backoff_initial: Duration::from_millis(50),
            ..Default::default()
        };
        let seen = Arc::new(Mutex::new(Vec::new()));
        let p = Pipeline::start(cfg, |_| Inspect, Gather(seen.clone()))
            .unwrap_or_else(|e| panic!("{}", grassd::error_with_causes(&e)));
        let end = Instant::now() + WATCHDOG;
        while p.stats()[0].open_failures() < 2 {
            assert!(Instant::now() < end, "watchdog: {:?}", p.snapshot());
            std::thread::sleep(Duration::from_millis(10));
        }
        assert_eq!(p.stats()[0].state(), CameraState::Down);
        let r = p.stop(Duration::from_secs(5));
        assert!(r.stats[0].accounted(), "{}", r.stats[0]);
        assert_eq!(r.stats[0].captured, 0);
    }

    #[test]
    fn the_fake_gige_camera_delivers_mono8_rgb8_and_bayer_frames_through_the_worker_pool() {
        let _one = one_fake_camera_at_a_time();
        let _fake = aravis::GvFakeCamera::new(Some("127.0.0.1"), Some("GRASSD-TEST"));
        for format in ["Mono8", "RGB8", "BayerRG8"] {
            let (seen, stats) = run(format);
            assert!(stats.accounted(), "{format}: {stats}");
            assert!(seen.len() >= 5, "{format}: {stats}");
            for s in &seen {
                assert_eq!(s.size, (640, 480), "{format}");
                assert!(s.worker_thread && s.lit && s.device_ts, "{format}: {s:?}");
                // Aged by Aravis's own host stamp: in the past, recent, the same moment on
                // both clocks.
                let (Some(mono), Some(real)) = s.age_ns else {
                    panic!("{format}: a capture time in the future: {s:?}");
                };
                assert!(mono < 2_000_000_000, "{format}: {s:?}");
                assert!(mono.abs_diff(real) < 50_000_000, "{format}: {s:?}");
            }
            // Mono8 becomes grey RGB; the colour formats are not all grey.
            assert_eq!(
                seen.iter().all(|s| s.grey),
                format == "Mono8",
                "{format}: {seen:?}"
            );
        }
    }

    /// A capture thread that fell behind does not work through the frames that piled up in
    /// Aravis's queue one by one: it gets the newest, the older ones are handed back to Aravis
    /// and reported superseded, and the next frame is a fresh one, not the next stale one.
    #[test]
    fn a_capture_thread_that_fell_behind_skips_to_the_newest_frame_and_reports_the_rest() {
        let _one = one_fake_camera_at_a_time();
        let _fake = aravis::GvFakeCamera::new(Some("127.0.0.1"), Some("GRASSD-DRAIN"));
        let src = SourceConfig::Aravis(AravisConfig {
            device: "127.0.0.1".into(),
            pixel_format: "Mono8".into(),
            frame_rate: Some(30.0),
            exposure_us: None,
            gain_db: None,
            stream_buffers: Some(6),
            packet_size: None,
        });
        let mut cam = grassd::capture::open("gige", 640, 480, &src).expect("fake camera");
        cam.start().expect("streaming");
        let mut buf = FrameBuf::new(640, 480);
        let wait = Duration::from_secs(5);
        // Streaming: take one frame, then stop reading while ~15 frame periods pass.
        let mut first = None;
        let end = Instant::now() + WATCHDOG;
        while first.is_none() {
            assert!(
                Instant::now() < end,
                "watchdog: no frame from the fake camera"
            );
            first = cam.next_frame(wait, &mut buf).expect("first frame");
        }
        std::thread::sleep(Duration::from_millis(500));
        let resumed = grassd::frame::monotonic_ns();
        let behind = cam
            .next_frame(wait, &mut buf)
            .expect("frame after the pause")
            .expect("frames were waiting");
        assert!(
            behind.superseded >= 2,
            "the queue held several frames, only the newest is delivered: {behind:?}"
        );
        // The next frame was captured after the pause, not one of the queued ones. The 6
        // buffers filled within 200 ms of the pause's start, so the frames that waited were
        // captured at least 300 ms before the reading resumed; a fresh one at most a frame
        // period before. Judged against the resume, not against now, so a slow test thread
        // after the skip cannot make a fresh frame look old; a buffer that loopback packet
        // loss left incomplete (`Corrupt`) is skipped, as the pipeline does.
        let next = loop {
            match cam.next_frame(wait, &mut buf) {
                Ok(Some(m)) => break m,
                Ok(None) => {}
                Err(e) if matches!(e.kind, grassd::capture::CaptureErrorKind::Corrupt { .. }) => {}
                Err(e) => panic!("frame after the skip: {e}"),
            }
        };
        let before_resume_ms = resumed.saturating_sub(next.capture_monotonic_ns) as f64 / 1e6;
        assert!(
            before_resume_ms < 150.0,
            "the frame after the skip was captured {before_resume_ms} ms before reading resumed: {next:?}"
        );
        cam.stop().unwrap();
    }
}

/// libdc1394 runs here with no FireWire bus: a camera that is not on it must be a camera that
/// is down, reopened with backoff, never a crash of the process.
#[cfg(feature = "dc1394")]
#[test]
fn a_firewire_camera_that_is_not_on_the_bus_is_down_not_a_crash() {
    let src = SourceConfig::Dc1394(grassd::capture::Dc1394Config {
        guid: "0x000a47010000dead".into(),
        frame_rate: 15.0,
        dma_buffers: None,
    });
    let cfg = PipelineConfig {
        cameras: vec![CameraSpec::new("fw", 640, 480, src)],
        workers: 1,
        reopen_backoff_initial: Duration::from_millis(10),
        reopen_backoff_max: Duration::from_millis(20),
        ..Default::default()
    };
    let (sink, _log) = sink();
    let p = Pipeline::start(
        cfg,
        |_| Checker {
            delay: Duration::ZERO,
        },
        sink,
    )
    .unwrap();
    // Down, and still down after several reopen attempts (each one looked the camera up).
    let end = Instant::now() + WATCHDOG;
    while p.stats()[0].state() != CameraState::Down {
        assert!(Instant::now() < end, "watchdog: {:?}", p.snapshot());
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(p.stats()[0].state(), CameraState::Down);
    let report = p.stop(Duration::from_secs(5));
    let s = &report.stats[0];
    assert!(s.accounted() && s.captured == 0, "{s}");
}

/// Hardware checks: `#[ignore]`d because they need a real camera; `hw/check-dc1394.sh` (and, for
/// V4L2, `GRASSD_V4L2_DEVICE=/dev/video0 cargo test --features v4l2 --test capture -- --ignored`)
/// run them on a machine that has one. Each runs the camera through the real pipeline for a few
/// seconds, prints the measured frame rate and counters, and writes the last frame as a PNG so a
/// person can check the colours (a wrong YUV byte order shows up as purple/green grass).
#[cfg(any(feature = "dc1394", feature = "v4l2"))]
mod hardware {
    use super::*;

    struct Snap;
    impl FrameProcessor for Snap {
        type Output = Vec<u8>;
        type Error = std::convert::Infallible;
        fn new_output(&self, _c: usize) -> Vec<u8> {
            Vec::new()
        }
        fn process(
            &mut self,
            _c: usize,
            f: &FrameBuf,
            out: &mut Vec<u8>,
        ) -> Result<(), Self::Error> {
            out.clear();
            out.extend_from_slice(&f.data);
            Ok(())
        }
    }
    struct Last(Arc<Mutex<Vec<u8>>>);
    impl ResultSink for Last {
        type Output = Vec<u8>;
        fn deliver(&mut self, _c: usize, _m: &FrameMeta, out: &Vec<u8>) -> Delivery {
            let mut l = self.0.lock().unwrap();
            l.clear();
            l.extend_from_slice(out);
            Delivery::Published
        }
    }

    pub fn run_camera(src: SourceConfig, w: usize, h: usize, png: &str) {
        let cfg = PipelineConfig {
            cameras: vec![CameraSpec::new("hw", w, h, src)],
            workers: 2,
            ..Default::default()
        };
        let last = Arc::new(Mutex::new(Vec::new()));
        let p = Pipeline::start(cfg, |_| Snap, Last(last.clone())).unwrap_or_else(|e| {
            let mut s = e.to_string();
            let mut c = std::error::Error::source(&e);
            while let Some(x) = c {
                s += &format!(": {x}");
                c = x.source();
            }
            panic!("{s}")
        });
        std::thread::sleep(Duration::from_secs(1));
        let n0 = p.stats()[0].published();
        let t0 = Instant::now();
        std::thread::sleep(Duration::from_secs(3));
        let fps = (p.stats()[0].published() - n0) as f64 / t0.elapsed().as_secs_f64();
        let r = p.stop(Duration::from_secs(2));
        println!("measured {fps:.1} frames/s published");
        println!("{}", r.stats[0]);
        assert!(r.stats[0].accounted());
        assert!(r.stats[0].published > 0, "no frames: {}", r.stats[0]);
        let img = grassd::frame::RgbImage::from_raw(w, h, last.lock().unwrap().clone()).unwrap();
        grassd::frame::save_rgb_png(std::path::Path::new(png), &img).unwrap();
        println!("last frame written to {png}");
    }

    #[cfg(feature = "dc1394")]
    #[test]
    #[ignore = "needs a FireWire IIDC camera; run by hw/check-dc1394.sh"]
    fn a_real_dfk_21af04_delivers_640x480_frames_at_its_configured_rate() {
        let guid = std::env::var("GRASSD_DC1394_GUID").expect("set GRASSD_DC1394_GUID");
        let fps: f64 = std::env::var("GRASSD_DC1394_FPS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(30.0);
        let png = std::env::var("GRASSD_HW_PNG").unwrap_or_else(|_| "dc1394-last-frame.png".into());
        let src = SourceConfig::Dc1394(grassd::capture::Dc1394Config {
            guid,
            frame_rate: fps,
            dma_buffers: None,
        });
        run_camera(src, 640, 480, &png);
    }

    #[cfg(feature = "v4l2")]
    #[test]
    #[ignore = "needs a V4L2 camera; set GRASSD_V4L2_DEVICE (and _FORMAT, _SIZE)"]
    fn a_real_v4l2_camera_delivers_frames_of_the_negotiated_format() {
        let device = std::env::var("GRASSD_V4L2_DEVICE").expect("set GRASSD_V4L2_DEVICE");
        let format = std::env::var("GRASSD_V4L2_FORMAT").unwrap_or_else(|_| "YUYV".into());
        let size = std::env::var("GRASSD_V4L2_SIZE").unwrap_or_else(|_| "640x480".into());
        let (w, h) = size
            .split_once('x')
            .map(|(a, b)| (a.parse().unwrap(), b.parse().unwrap()))
            .unwrap();
        let src = SourceConfig::V4l2(grassd::capture::V4l2Config {
            device: device.into(),
            pixel_format: format,
            fps: None,
            buffers: None,
            exposure: None,
            gain: None,
            white_balance: None,
        });
        run_camera(src, w, h, "v4l2-last-frame.png");
    }
}

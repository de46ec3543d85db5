//! Capture pipeline benchmark (a plain binary, `harness = false`): six replay cameras at 60 fps
//! of 640x480 fixture frames through the real capture threads, queues, worker pool and in-order
//! delivery, with a trivial processor (one pass summing the bytes). Reports capture → result
//! latency (exact p50/p99/max from every delivered frame, plus the pipeline's own histogram),
//! CPU use (getrusage user+sys over wall time, in cores) and the per-camera accounting.
//! Then times each pixel conversion on a 640x480 frame (Bayer: fast path vs the reference).
//!
//! `cargo bench --bench capture` (env `GRASSD_BENCH_SECS`, default 10; `GRASSD_BENCH_WORKERS`,
//! default 2). The full path (vision + publish) is `grassd bench pipeline`.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use grassd::capture::convert::{bayer_reference, convert, PixelFormat, ALL_FORMATS};
use grassd::capture::{
    CameraSpec, Delivery, FrameBuf, FrameMeta, FrameProcessor, Pipeline, PipelineConfig,
    ReplayConfig, ResultSink, SourceConfig,
};

struct Sum;
impl FrameProcessor for Sum {
    type Output = u64;
    type Error = std::convert::Infallible;
    fn new_output(&self, _c: usize) -> u64 {
        0
    }
    fn process(&mut self, _c: usize, f: &FrameBuf, out: &mut u64) -> Result<(), Self::Error> {
        *out = f.data.iter().map(|&v| v as u64).sum();
        Ok(())
    }
}

/// Collects exact latencies into a preallocated vector (no allocation while running).
struct Latencies {
    ns: Vec<u64>,
    checksum: u64,
}
impl ResultSink for Latencies {
    type Output = u64;
    fn deliver(&mut self, _c: usize, m: &FrameMeta, out: &u64) -> Delivery {
        let now = grassd::frame::monotonic_ns();
        if self.ns.len() < self.ns.capacity() {
            self.ns.push(now.saturating_sub(m.capture_monotonic_ns));
        }
        self.checksum = self.checksum.wrapping_add(*out);
        Delivery::Published
    }
}

fn cpu_seconds() -> f64 {
    let mut u: libc::rusage = unsafe_zeroed();
    // SAFETY: `u` is a valid, writable rusage; RUSAGE_SELF cannot fail.
    #[allow(unsafe_code)]
    unsafe {
        libc::getrusage(libc::RUSAGE_SELF, &mut u);
    }
    let t = |tv: libc::timeval| tv.tv_sec as f64 + tv.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

fn unsafe_zeroed() -> libc::rusage {
    // SAFETY: rusage is a plain C struct of integers and timevals; all-zero is a valid value.
    #[allow(unsafe_code)]
    unsafe {
        std::mem::zeroed()
    }
}

fn pct(sorted: &[u64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 * q).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i] as f64 / 1000.0
}

fn main() {
    let secs: u64 = std::env::var("GRASSD_BENCH_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let workers: usize = std::env::var("GRASSD_BENCH_WORKERS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2);
    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/replay");
    let cameras: Vec<CameraSpec> = (0..6)
        .map(|i| {
            let images = (0..6)
                .map(|k| fixtures.join(format!("weed0{}.jpg", (k + i) % 6)))
                .collect();
            CameraSpec::new(
                &format!("cam{i}"),
                640,
                480,
                SourceConfig::Replay(ReplayConfig {
                    images: Some(images),
                    fps: Some(60.0),
                    ..Default::default()
                }),
            )
        })
        .collect();
    let cfg = PipelineConfig {
        cameras,
        workers,
        queue_depth: 2,
        ..Default::default()
    };
    let sink = Latencies {
        ns: Vec::with_capacity((secs as usize + 5) * 60 * 6 + 1000),
        checksum: 0,
    };
    println!("capture pipeline: 6 replay cameras, 640x480 @ 60 fps, {workers} workers, queue depth 2, {secs} s");
    let p = Pipeline::start(cfg, |_| Sum, sink).expect("pipeline starts");
    // Skip the first second (decoding is done in open; this lets threads settle).
    std::thread::sleep(Duration::from_secs(1));
    let (cpu0, t0) = (cpu_seconds(), Instant::now());
    let before: Vec<u64> = p.stats().iter().map(|s| s.published()).collect();
    std::thread::sleep(Duration::from_secs(secs));
    let (cpu1, wall) = (cpu_seconds(), t0.elapsed().as_secs_f64());
    let after: Vec<u64> = p.stats().iter().map(|s| s.published()).collect();
    let report = p.stop(Duration::from_secs(2));
    let mut lat = report.sink.expect("sink back").ns;
    lat.sort_unstable();
    let published: u64 = after.iter().zip(&before).map(|(a, b)| a - b).sum();
    println!(
        "  published {:.1} frames/s in total ({:.1} per camera)",
        published as f64 / wall,
        published as f64 / wall / 6.0
    );
    println!(
        "  capture -> result latency over {} frames: p50 {:.0} us, p99 {:.0} us, max {:.0} us",
        lat.len(),
        pct(&lat, 0.50),
        pct(&lat, 0.99),
        lat.last().copied().unwrap_or(0) as f64 / 1000.0
    );
    println!(
        "  CPU: {:.3} cores on average (user+sys {:.2} s over {:.2} s wall)",
        (cpu1 - cpu0) / wall,
        cpu1 - cpu0,
        wall
    );
    for s in &report.stats {
        println!(
            "  {s}  identity {}",
            if s.accounted() { "holds" } else { "BROKEN" }
        );
    }

    println!("pixel conversion, 640x480 -> RGB8 (mean of 50 runs):");
    let (w, h) = (640, 480);
    let src: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
    let mut dst = vec![0u8; w * h * 3];
    let jpeg = std::fs::read(fixtures.join("weed00.jpg")).expect("fixture");
    for f in ALL_FORMATS {
        let input: &[u8] = if f == PixelFormat::Mjpeg { &jpeg } else { &src };
        let t = Instant::now();
        for _ in 0..50 {
            convert(f, w, h, 0, input, &mut dst).expect("converts");
        }
        println!(
            "  {:<5} {:>8.1} us",
            f.name(),
            t.elapsed().as_secs_f64() * 1e6 / 50.0
        );
    }
    let t = Instant::now();
    for _ in 0..50 {
        bayer_reference(PixelFormat::BayerRggb8, w, h, w, &src, &mut dst);
    }
    println!(
        "  RGGB reference (baseline) {:>8.1} us",
        t.elapsed().as_secs_f64() * 1e6 / 50.0
    );
}

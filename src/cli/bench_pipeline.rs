//! `grassd bench pipeline`: replay cameras through the real daemon path (capture threads,
//! worker pool with the vision segmenter and ground projection, fusion, iceoryx2 publishing)
//! and report per-stage time, capture → publish latency, CPU use and peak RSS.
//!
//! It builds an ordinary config (N replay cameras on the bundled fixtures, 60° apart, DFK
//! 21AF04 profile) and calls [`crate::daemon::run_with_report`], the function `grassd run`
//! uses, so nothing is benchmarked that the daemon does not do. A warm-up (default 1 s) is
//! excluded from the latency and CPU figures. CPU comes from `getrusage(RUSAGE_SELF)` over the
//! measured window, peak RSS from `VmHWM` in `/proc/self/status`; the segment step's mean is
//! both wall time and the workers' thread CPU time (`CLOCK_THREAD_CPUTIME_ID`), so a step made
//! long by waiting for a core is told from one that costs that much. Services get a unique prefix
//! so a running daemon is not disturbed. The last line is machine-readable:
//! `p99_ms=<x> cpu_cores=<x> rss_mb=<x>`.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Duration;

use anyhow::Context as _;

use crate::capture::DropReason;
use crate::config::{fixtures_dir, Config};
use crate::daemon::{proc_status_kb, run_with_report, signals::Shutdown, RunOptions};

#[derive(Debug, clap::Args)]
pub struct BenchPipelineArgs {
    /// Replay cameras.
    #[arg(long, default_value_t = 6)]
    pub cameras: usize,
    /// Frames per second per camera (0 = as fast as the pipeline takes them).
    #[arg(long, default_value_t = 60.0)]
    pub fps: f64,
    /// Measured seconds (after the warm-up).
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Warm-up seconds excluded from latency and CPU.
    #[arg(long, default_value_t = 1.0)]
    pub warmup: f64,
    /// Worker threads (0 = one per CPU).
    #[arg(long, default_value_t = 0)]
    pub workers: usize,
    /// Split each frame's vision work over this many threads per worker (1 = not split).
    #[arg(long, default_value_t = 1)]
    pub bands: usize,
    /// Grass model file; default: the built-in demo config's (fixtures/models/mower-no-row.json,
    /// the learned classifier). `builtin:thesis` for the thesis method.
    #[arg(long, value_name = "FILE")]
    pub model: Option<String>,
    /// Replay these images instead of the bundled fixtures (640x480 each).
    #[arg(long, value_name = "PATH")]
    pub image: Vec<PathBuf>,
}

fn toml_str(p: &std::path::Path) -> String {
    format!("{:?}", p.display().to_string())
}

pub fn run(args: BenchPipelineArgs) -> anyhow::Result<()> {
    crate::cli::logging::init("grassd=warn,iceoryx2=error");
    if args.cameras == 0 || args.cameras > crate::msg::MAX_CAMERAS {
        return Err(crate::cli::BadInput(format!(
            "--cameras {}: must be 1..={}",
            args.cameras,
            crate::msg::MAX_CAMERAS
        ))
        .into());
    }
    let measured = crate::cli::seconds_flag("--seconds", args.seconds)?;
    // 0 (no warm-up) is allowed here, unlike the other durations.
    let warmup = if args.warmup == 0.0 {
        Duration::ZERO
    } else if args.warmup.is_nan() || args.warmup < 0.0 {
        return Err(crate::cli::BadInput(format!(
            "--warmup {}: must be 0 or a positive number of seconds",
            args.warmup
        ))
        .into());
    } else {
        crate::cli::seconds_flag("--warmup", args.warmup)?
    };
    let total = warmup
        .checked_add(measured)
        .ok_or_else(|| crate::cli::BadInput("--warmup + --seconds: too long".into()))?;
    if !(args.fps == 0.0 || (0.001..=10_000.0).contains(&args.fps)) {
        return Err(crate::cli::BadInput(format!(
            "--fps {}: must be 0 (as fast as taken) or in [0.001, 10000]",
            args.fps
        ))
        .into());
    }
    let images: Vec<PathBuf> = if args.image.is_empty() {
        let dir = fixtures_dir()
            .context("finding the bundled fixtures (set GRASSD_FIXTURES)")?
            .join("replay");
        (0..6).map(|i| dir.join(format!("weed0{i}.jpg"))).collect()
    } else {
        args.image.clone()
    };
    let model = match &args.model {
        Some(m) if m.starts_with("builtin:") => m.clone(),
        Some(m) => std::path::Path::new(m)
            .canonicalize()
            .with_context(|| format!("--model {m}"))?
            .display()
            .to_string(),
        None => fixtures_dir()
            .context("finding the bundled fixtures (set GRASSD_FIXTURES)")?
            .join("models/mower-no-row.json")
            .display()
            .to_string(),
    };
    let prefix = format!("grassdbench{}", std::process::id());
    let mut text = format!(
        "model = {:?}\nworkers = {}\nbands-per-frame = {}\nnode-name = \"{prefix}\"\n[publish]\nservice-prefix = \"{prefix}\"\n[fail-safe]\nstats-interval-s = 3600\n",
        model, args.workers, args.bands
    );
    for c in 0..args.cameras {
        let k = c % images.len();
        let list: Vec<String> = images[k..]
            .iter()
            .chain(&images[..k])
            .map(|p| toml_str(p))
            .collect();
        text.push_str(&format!(
            "\n[[camera]]\nid = \"cam{c}\"\n[camera.source]\nbackend = \"replay\"\nimages = [{}]\nfps = {}\n[camera.calibration]\nprofile = \"dfk21af04\"\npose = {{ x = 0.0, y = 0.0, z = 0.75, yaw = {}, pitch = 45.0, roll = 0.0 }}\n",
            list.join(", "),
            args.fps,
            (c as f64 * 360.0 / args.cameras as f64 + 180.0).rem_euclid(360.0) - 180.0
        ));
    }
    let cfg = Config::from_toml_str(&text, std::path::Path::new("<bench pipeline>"))?;
    let workers = cfg.workers;
    let opts = RunOptions {
        duration: Some(total),
        warmup,
        shutdown: Some(Shutdown::manual()),
        ..Default::default()
    };
    let r = run_with_report(cfg, opts)?;
    let rss_kb = proc_status_kb("VmHWM").unwrap_or(0);
    let rss_now_kb = proc_status_kb("VmRSS").unwrap_or(0);

    let captured: u64 = r.stats.iter().map(|s| s.captured).sum();
    let published: u64 = r.stats.iter().map(|s| s.published).sum();
    let dropped: u64 = r.stats.iter().map(|s| s.dropped_total()).sum();
    let unaccounted: u64 = r
        .stats
        .iter()
        .map(|s| s.captured.saturating_sub(s.published + s.dropped_total()))
        .sum();
    let mut drops = String::new();
    for reason in DropReason::ALL {
        let n: u64 = r.stats.iter().map(|s| s.dropped(reason)).sum();
        if n > 0 {
            drops.push_str(&format!(" {}={n}", reason.name()));
        }
    }
    let (seg_us, proj_us, pub_us) = r.stages.means_us();
    let window = r.window.as_secs_f64().max(1e-9);
    let cores = r.cpu.as_secs_f64() / window;
    let ms = |ns: u64| ns as f64 / 1e6;
    let p50 = ms(r.latency.quantile_ns(0.50));
    let p99 = ms(r.latency.quantile_ns(0.99));
    let max = ms(r.latency.max_ns());
    println!(
        "grassd bench pipeline: {} cameras x {} fps, {:.1} s measured after {:.1} s warm-up, {} workers, {} band(s) per frame, model {model}",
        args.cameras,
        if args.fps == 0.0 { "max".to_string() } else { format!("{}", args.fps) },
        window,
        args.warmup,
        workers,
        args.bands
    );
    println!(
        "frames: captured {captured} published {published} dropped {dropped}{} unaccounted {unaccounted}; freespace messages {}",
        if drops.is_empty() { String::new() } else { format!(" ({})", drops.trim()) },
        r.freespace_published
    );
    println!(
        "per frame (mean): segment {:.3} ms ({}), ground projection {:.3} ms, publish (mask + fusion + freespace) {:.3} ms; {} frames processed",
        seg_us / 1e3,
        if args.bands == 1 {
            format!(
                "{:.3} ms of it on the core: thread CPU time; the rest waited, preempted, for a core",
                r.stages.segment_cpu_us() / 1e3
            )
        } else {
            "wall time: with bands, the helper threads' CPU time is not the worker's".to_owned()
        },
        proj_us / 1e3,
        pub_us / 1e3,
        r.stages.frames.load(Ordering::Relaxed)
    );
    if let Some(steps) = r.stages.learned_means_us() {
        let parts: Vec<String> = steps
            .iter()
            .map(|(name, us)| format!("{name} {:.3} ms", us / 1e3))
            .collect();
        println!("segment's steps (mean, wall): {}", parts.join(", "));
    }
    println!(
        "capture -> publish latency: p50 {p50:.3} ms, p99 {p99:.3} ms, max {max:.3} ms, mean {:.3} ms (n = {})",
        ms(r.latency.mean_ns()),
        r.latency.count()
    );
    println!(
        "cpu: {cores:.3} cores ({:.2} s CPU over {window:.2} s); peak RSS {:.1} MB (now {:.1} MB); shutdown {} ms",
        r.cpu.as_secs_f64(),
        rss_kb as f64 / 1024.0,
        rss_now_kb as f64 / 1024.0,
        r.shutdown_took.as_millis()
    );
    println!(
        "p99_ms={p99:.3} cpu_cores={cores:.3} rss_mb={:.1}",
        rss_kb as f64 / 1024.0
    );
    if unaccounted > 0 {
        anyhow::bail!("{unaccounted} frames unaccounted for");
    }
    Ok(())
}

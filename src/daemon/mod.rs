//! The daemon: wires capture, vision, geometry and publish into the running service, and owns
//! everything a service needs around them — signals ([`signals`]), systemd notification
//! ([`notify`]), the fail-safe ([`sink`]), statistics and the shutdown ladder.
//!
//! Threads: capture's [`Pipeline`] runs one `cap-<camera>` thread per camera, `worker-<n>`
//! threads each with a [`DaemonProcessor`] (vision [`Segmenter`] + geometry
//! [`GroundProjector`]), and one `deliver` thread that owns the [`DaemonSink`] (iceoryx2
//! [`Publisher`], fusion, staleness, READY/WATCHDOG). The main thread only watches: it logs the
//! stats line, updates `STATUS=`, checks that the delivery thread runs and no worker is gone or
//! stuck in its processor ([`Pipeline::worker_health`]; a stall of them all is also what the
//! systemd watchdog sees), and waits for a signal, `--duration` or the end of a `--once`
//! replay.
//!
//! Shutdown ladder (SIGTERM/SIGINT, or the run's own end), sized so the whole thing fits in
//! systemd's expectations and the 2 s promise:
//! 1. `STOPPING=1` to systemd; ask the sink for its last messages; it publishes a freespace and
//!    a mask per camera flagged STOPPING within one pipeline tick (5 ms) — we wait at most
//!    [`STOPPING_MESSAGE_WAIT`];
//! 2. stop the pipeline with [`PIPELINE_STOP_DEADLINE`]: capture stops, in-flight frames drain
//!    (the sink refuses them: nothing is published after STOPPING), threads are joined, and
//!    whatever remains is counted as a shutdown drop so the accounting identity holds;
//! 3. drop the publisher (iceoryx2 ports, then node), log the final counters, exit 0.

pub mod notify;
pub mod processor;
pub mod signals;
pub mod sink;

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use tracing::{debug, error, info, warn};

use crate::capture::{
    CameraSpec, CameraState, DropReason, Pipeline, PipelineConfig, PipelineError, SourceConfig,
    StatsSnapshot, WorkerHealth,
};
use crate::config::Config;
use crate::geometry::{BinSpec, GroundProjector, PolarScan};
use crate::publish::Publisher;
use crate::vision::bands::BandPool;
use crate::vision::{BlockGrid, Segmentation, Segmenter};

use crate::latency::Histogram;
use notify::Notifier;
use processor::{DaemonProcessor, StageTimes};
use signals::Shutdown;
use sink::{DaemonSink, FreespaceSummary, SinkCamera, SinkControl};

/// Longest wait for the sink's STOPPING messages (it needs one 5 ms tick; this covers a sink
/// busy with a burst of results).
pub const STOPPING_MESSAGE_WAIT: Duration = Duration::from_millis(500);
/// Deadline for draining and joining the pipeline after the STOPPING messages. With the wait
/// above this keeps the whole ladder well under 2 s.
pub const PIPELINE_STOP_DEADLINE: Duration = Duration::from_millis(1000);
/// With `--once`: longest wait for in-flight frames after every replay source ended.
const ONCE_DRAIN: Duration = Duration::from_secs(3);
/// How long one `next_frame` call may block: bounds how fast capture threads notice a stop.
const FRAME_WAIT: Duration = Duration::from_millis(50);
/// Main-thread poll period.
const POLL: Duration = Duration::from_millis(20);
/// `STATUS=` update period.
const STATUS_PERIOD: Duration = Duration::from_secs(1);

/// How `grassd run` wants this run to go (beyond the config).
#[derive(Debug, Default, Clone)]
pub struct RunOptions {
    /// Stop by itself after this long.
    pub duration: Option<Duration>,
    /// Stop after one pass over the replay fixtures (replay cameras stop looping).
    pub once: bool,
    /// Write the segmentation panels and the polar freespace PNG here at the end.
    pub out_dir: Option<PathBuf>,
    /// Readable status line period (the demo's once-a-second line).
    pub status_every: Option<Duration>,
    /// Use this shutdown flag instead of installing signal handlers (benches, tests).
    pub shutdown: Option<Shutdown>,
    /// Exclude this much from the start of the run from the latency and CPU figures.
    pub warmup: Duration,
    /// Set once READY=1 is sent (every camera delivered a result or was declared down):
    /// lets a caller in the same process (tests, benches) wait for the pipeline to run.
    pub ready: Option<Arc<std::sync::atomic::AtomicBool>>,
}

/// What a run did (for `bench pipeline` and the CLI's closing lines).
#[derive(Debug)]
pub struct RunReport {
    /// Final counters per camera (the accounting identity holds for each).
    pub stats: Vec<StatsSnapshot>,
    /// Capture → published latency of every published mask after warm-up.
    pub latency: Histogram,
    /// Stage times summed over the run.
    pub stages: Arc<StageTimes>,
    /// Measured window (after warm-up until the stop request): wall time and CPU time.
    pub window: Duration,
    pub cpu: Duration,
    /// Whether the STOPPING messages went out and all threads joined in time.
    pub stopping_published: bool,
    pub clean: bool,
    /// Time from the stop request to the end of the ladder.
    pub shutdown_took: Duration,
    /// Pictures written for `--out`.
    pub pictures: Vec<PathBuf>,
    /// Freespace messages published.
    pub freespace_published: u64,
}

/// A stop signal came while the daemon was still setting up, before the pipeline started:
/// nothing was published, so it ends there (exit 0) rather than finish starting first.
#[derive(Debug, thiserror::Error)]
#[error("stopped by a signal during startup, before anything was published")]
pub struct StoppedDuringStartup;

/// Between the phases of startup (each can take seconds: classifiers, ground tables, camera
/// opens), so that a stop is not held until startup ends (systemd's stop timeout is 5 s).
fn stop_if_requested(shutdown: &Shutdown) -> Result<(), StoppedDuringStartup> {
    if shutdown.requested() {
        info!("stop requested during startup; ending before the pipeline starts");
        Err(StoppedDuringStartup)
    } else {
        Ok(())
    }
}

/// Runs the daemon until a signal (or the options) stop it, and says what happened.
///
/// # Errors
/// When the model, calibration, publisher or pipeline cannot be set up.
pub fn run_with_report(mut cfg: Config, opts: RunOptions) -> anyhow::Result<RunReport> {
    let shutdown = match &opts.shutdown {
        Some(s) => s.clone(),
        None => Shutdown::install().context("installing the stop signal handlers")?,
    };
    if opts.once {
        let mut non_replay = Vec::new();
        for c in &mut cfg.cameras {
            match &mut c.source {
                SourceConfig::Replay(r) => r.looping = false,
                _ => non_replay.push(c.id.clone()),
            }
        }
        if !non_replay.is_empty() {
            warn!(cameras = ?non_replay, "--once only ends replay cameras; these run until --duration or a signal");
        }
    }
    debug!(config = %cfg.describe(), "resolved configuration");
    for why in cfg.warnings(crate::vision::net_infer::Kernels::detect()) {
        warn!(config = %cfg.origin.display(), "{why}");
    }

    let bins = cfg.freespace.bins();
    let n_cam = cfg.cameras.len();
    let workers = cfg.workers.max(1);

    // Segmenters: one per distinct frame size and model, per worker (they own scratch
    // memory). A camera with a model of its own shares segmenters only with cameras of its size
    // that name the same file; `Option<usize>` is the first such camera, `None` the config's
    // model.
    let mut sizes: Vec<(usize, usize, Option<usize>)> = Vec::new();
    let mut seg_of_camera = Vec::with_capacity(n_cam);
    for (i, c) in cfg.cameras.iter().enumerate() {
        let own = c.own_model.as_ref().map(|(src, _)| {
            (0..=i)
                .find(|&j| {
                    cfg.cameras[j]
                        .own_model
                        .as_ref()
                        .is_some_and(|(s, _)| s == src)
                })
                .unwrap_or(i)
        });
        let key = (c.width, c.height, own);
        let idx = sizes.iter().position(|s| *s == key).unwrap_or_else(|| {
            sizes.push(key);
            sizes.len() - 1
        });
        seg_of_camera.push(idx);
    }
    let model_of_key = |own: Option<usize>| own.map_or(&cfg.model, |i| cfg.model_of(i));
    let mut per_worker: Vec<Vec<Segmenter>> = Vec::with_capacity(workers);
    for worker in 0..workers {
        // One band pool per worker, shared by its segmenters (a worker runs one frame at a
        // time); `bands-per-frame = 1` spawns no threads.
        let bands = Arc::new(
            BandPool::new(cfg.bands_per_frame, &format!("worker-{worker}")).with_context(|| {
                format!(
                    "starting {} band helper threads for worker {worker} (bands-per-frame)",
                    cfg.bands_per_frame - 1
                )
            })?,
        );
        let mut v = Vec::with_capacity(sizes.len());
        for (k, &(w, h, own)) in sizes.iter().enumerate() {
            let mut seg = Segmenter::new(model_of_key(own), w, h).with_context(|| {
                let source = own.map_or(&cfg.model_source, |i| cfg.model_source_of(i));
                let cameras: Vec<&str> = (0..n_cam)
                    .filter(|&i| seg_of_camera[i] == k)
                    .map(|i| cfg.cameras[i].id.as_str())
                    .collect();
                format!(
                    "setting up the grass classifier of model {} for {w}x{h} frames (cameras {})",
                    source.name(),
                    cameras.join(", ")
                )
            })?;
            if cfg.bands_per_frame > 1 {
                seg.set_bands(Arc::clone(&bands));
            }
            v.push(seg);
        }
        per_worker.push(v);
        stop_if_requested(&shutdown)?;
    }
    let grids: Vec<BlockGrid> = cfg
        .cameras
        .iter()
        .enumerate()
        .map(|(i, _)| per_worker[0][seg_of_camera[i]].grid())
        .collect();

    let mut projectors = Vec::with_capacity(n_cam);
    for (c, grid) in cfg.cameras.iter().zip(&grids) {
        projectors.push(
            GroundProjector::with_grid(&c.resolved, *grid, &bins).with_context(|| {
                format!(
                    "camera {:?} (line {} of {}): ground projection",
                    c.id,
                    c.line,
                    cfg.origin.display()
                )
            })?,
        );
    }
    let projectors = Arc::new(projectors);
    stop_if_requested(&shutdown)?;

    let ids: Vec<String> = cfg.cameras.iter().map(|c| c.id.clone()).collect();
    let publisher = Publisher::new(&cfg.node_name, &ids, &cfg.publish)
        .with_context(|| format!("creating the iceoryx2 publisher (node {:?})", cfg.node_name))?;

    let control = Arc::new(SinkControl::default());
    let stages = Arc::new(StageTimes::new(cfg.cameras.len()));
    let sink_cams = cfg
        .cameras
        .iter()
        .zip(&grids)
        .enumerate()
        .map(|(i, (c, g))| SinkCamera {
            id: c.id.clone(),
            timeout_ns: u64::try_from(c.timeout.as_nanos()).unwrap_or(u64::MAX),
            grid: *g,
            vote_threshold: cfg.model_of(i).published_vote_threshold(),
        })
        .collect();
    let sink = DaemonSink::new(
        publisher,
        sink_cams,
        bins,
        cfg.freespace.rate_hz,
        u64::try_from(cfg.fail_safe.ready_timeout.as_nanos()).unwrap_or(u64::MAX),
        Notifier::from_env(),
        Arc::clone(&control),
        Arc::clone(&stages),
    );

    let pcfg = PipelineConfig {
        cameras: cfg
            .cameras
            .iter()
            .map(|c| CameraSpec {
                id: c.id.clone(),
                width: c.width,
                height: c.height,
                source: c.source.clone(),
                timeout: c.timeout.min(FRAME_WAIT),
            })
            .collect(),
        workers,
        queue_depth: cfg.queue_depth,
        buffers_per_camera: cfg.buffers_per_camera,
        reopen_backoff_initial: cfg.fail_safe.reopen_backoff_initial,
        reopen_backoff_max: cfg.fail_safe.reopen_backoff_max,
    };
    let pool = Mutex::new(per_worker);
    let copy_frames = cfg.publish.frames;
    let models: Vec<crate::vision::Model> = sizes
        .iter()
        .map(|&(_, _, own)| model_of_key(own).clone())
        .collect();
    let make = |w: usize| {
        let segs = pool
            .lock()
            .ok()
            .and_then(|mut p| p.pop())
            .unwrap_or_else(|| {
                // Only if the pipeline asks for more workers than configured; same parameters as
                // the segmenters built (and checked) above.
                sizes
                    .iter()
                    .zip(&models)
                    .map(|(&(sw, sh, _), model)| {
                        Segmenter::new(model, sw, sh)
                            .expect("segmenter parameters were validated above")
                    })
                    .collect()
            });
        debug!(worker = w, "worker processor ready");
        DaemonProcessor::new(
            segs,
            seg_of_camera.clone(),
            Arc::clone(&projectors),
            bins,
            copy_frames,
            Arc::clone(&stages),
        )
    };
    stop_if_requested(&shutdown)?;
    let pipeline = Pipeline::start(pcfg, make, sink).map_err(|e| {
        // A camera's source refused at its open: the file and line of its [camera.source].
        let at = match &e {
            PipelineError::Source { source } => cfg
                .cameras
                .iter()
                .position(|c| c.id == source.camera)
                .map(|i| {
                    let line = cfg.cameras[i].source_line;
                    format!("{}:{line}: camera[{i}].source: ", cfg.origin.display())
                }),
            _ => None,
        };
        anyhow::Error::new(e).context(format!(
            "{}starting the capture pipeline",
            at.unwrap_or_default()
        ))
    })?;
    let stats = pipeline.stats();
    info!(
        cameras = n_cam,
        workers,
        config = %cfg.origin.display(),
        services = %format!("{}/<camera>/mask, {}/freespace", cfg.publish.service_prefix, cfg.publish.service_prefix),
        "grassd running"
    );

    // ---- watch ----
    let start = Instant::now();
    let mut status_notifier = Notifier::from_env();
    // Three reports of the same line, each with rates over its own period: systemd's STATUS=
    // (from the start), the readable status line (`--status-every`), the INFO stats line.
    let first = pipeline.snapshot();
    let mut sd_status = PeriodicStatus::new(STATUS_PERIOD, None);
    sd_status.last -= STATUS_PERIOD;
    let mut status_line = opts
        .status_every
        .map(|every| PeriodicStatus::new(every, Some(first.clone())));
    let mut stats_line = PeriodicStatus::new(cfg.fail_safe.stats_interval, Some(first));
    let has_envelope = (0..n_cam).any(|i| {
        cfg.model_of(i)
            .classifier
            .as_ref()
            .is_some_and(|c| c.envelope.is_some())
    });
    let envelope_stages = has_envelope.then_some(&*stages);
    let mut window_start: Option<(Instant, Duration)> = if opts.warmup.is_zero() {
        Some((start, cpu_time()))
    } else {
        None
    };
    let camera_ids: Vec<&str> = stats.iter().map(|s| s.id.as_str()).collect();
    let mut worker_watch = WorkerWatch::default();
    let reason = loop {
        std::thread::sleep(POLL);
        if window_start.is_none() && start.elapsed() >= opts.warmup {
            control.reset_latency.store(true, Ordering::SeqCst);
            window_start = Some((Instant::now(), cpu_time()));
        }
        if let Some(ready) = &opts.ready {
            if control.ready.load(Ordering::Relaxed) {
                ready.store(true, Ordering::Relaxed);
            }
        }
        if shutdown.requested() {
            break StopReason::Signal;
        }
        if !pipeline.delivery_running() {
            break StopReason::DeliveryEnded;
        }
        if let Some(reason) =
            worker_watch.check(pipeline.worker_health(), &camera_ids, Instant::now())
        {
            break reason;
        }
        if opts.duration.is_some_and(|d| start.elapsed() >= d) {
            break StopReason::DurationElapsed;
        }
        if opts.once
            && stats
                .iter()
                .all(|s| matches!(s.state(), CameraState::Ended))
        {
            break StopReason::OncePassDone;
        }
        if status_notifier.enabled() {
            if let Some(line) = sd_status.due(|| pipeline.snapshot(), &control, envelope_stages) {
                let note = worker_watch.note();
                status_notifier.status(format_args!("{line}{note}"));
            }
        }
        if let Some(line) = status_line
            .as_mut()
            .and_then(|s| s.due(|| pipeline.snapshot(), &control, envelope_stages))
        {
            info!("{line}{}", worker_watch.note());
        }
        if let Some(line) = stats_line.due(|| pipeline.snapshot(), &control, envelope_stages) {
            info!(target: "grassd::stats", "stats: {line}{}", worker_watch.note());
        }
    };

    if reason == StopReason::OncePassDone {
        // Every source has ended: let the frames still in flight reach the subscribers
        // before the STOPPING messages close the services.
        let end = Instant::now() + ONCE_DRAIN;
        while Instant::now() < end
            && !shutdown.requested()
            && !pipeline.snapshot().iter().all(|s| s.accounted())
        {
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    // ---- shutdown ladder ----
    // The stop begins now whatever ended the loop: a signal a second or more later ends a
    // ladder that hangs (exit 130).
    shutdown.request();
    let stop_at = Instant::now();
    let (window_t0, cpu_t0) = window_start.unwrap_or((stop_at, cpu_time()));
    let window = stop_at.saturating_duration_since(window_t0);
    let cpu = cpu_time().saturating_sub(cpu_t0);
    info!(reason = %reason, "stopping");
    // Under the sink's notification lock: no READY=1 or WATCHDOG=1 after STOPPING=1.
    control.announce_stopping(|| status_notifier.stopping());
    let wait_end = Instant::now() + STOPPING_MESSAGE_WAIT;
    while !control.stopping_published.load(Ordering::SeqCst) && Instant::now() < wait_end {
        std::thread::sleep(Duration::from_millis(1));
    }
    let stopping_published = control.stopping_published.load(Ordering::SeqCst);
    if !stopping_published {
        warn!("the STOPPING messages were not published in time");
    }
    let report = pipeline.stop(PIPELINE_STOP_DEADLINE);
    let shutdown_took = stop_at.elapsed();
    let mut unaccounted = 0u64;
    for s in &report.stats {
        if !s.accounted() {
            unaccounted += s.captured.saturating_sub(s.published + s.dropped_total());
            warn!(camera = %s.id, "accounting identity violated: {s}");
        }
    }
    for s in &report.stats {
        // One machine-readable line per camera (key=value), stable for scripts and tests.
        info!(
            camera = %s.id,
            captured = s.captured,
            published = s.published,
            dropped = s.dropped_total(),
            queue_full = s.dropped(DropReason::QueueFull),
            late = s.dropped(DropReason::Late),
            corrupt = s.dropped(DropReason::Corrupt),
            wrong_size = s.dropped(DropReason::WrongSize),
            conversion = s.dropped(DropReason::Conversion),
            processing = s.dropped(DropReason::Processing),
            not_published = s.dropped(DropReason::NotPublished),
            stale = s.dropped(DropReason::Stale),
            shutdown = s.dropped(DropReason::Shutdown),
            superseded = s.dropped(DropReason::Superseded),
            reconnects = s.reconnects,
            open_failures = s.open_failures,
            backend_panics = s.panics,
            accounted = s.accounted(),
            "final counters"
        );
    }
    let totals = Totals::of(&report.stats);
    for (counts, s) in stages.envelope.iter().zip(&report.stats) {
        let (cells, outside) = counts.load();
        if outside * 2 > cells {
            warn!(
                camera = %s.id,
                cells,
                outside_envelope = outside,
                "most of this camera's cells lay outside the model's grass envelope and were obstacles: its grass differs from the grass the model learned; run grassd calibrate on a few labelled frames of this camera"
            );
        }
    }
    let (cells, outside_envelope) = stages.envelope_totals();
    // The vision step per frame over the whole run (wall, and the workers' thread CPU time),
    // in µs: what to compare with the 1 ms budget on this machine, at the cameras' pace.
    let (segment_us, _, _) = stages.means_us();
    // And where it went, for a learned model: which part a slower PC pays for.
    let segment_steps_us = stages.learned_means_us().map_or_else(String::new, |steps| {
        let parts: Vec<String> = steps
            .iter()
            .map(|(name, us)| format!("{name}:{}", us.round() as u64))
            .collect();
        parts.join(",")
    });
    info!(
        captured = totals.captured,
        published = totals.published,
        dropped = totals.dropped,
        corrupt = totals.corrupt,
        wrong_size = totals.wrong_size,
        reconnects = totals.reconnects,
        unaccounted,
        cells,
        outside_envelope,
        segment_us = segment_us.round() as u64,
        segment_cpu_us = stages.segment_cpu_us().round() as u64,
        segment_steps_us = %segment_steps_us,
        shutdown_ms = shutdown_took.as_millis() as u64,
        clean = report.clean,
        unjoined_in_flight = report.unjoined_in_flight,
        "stopped"
    );

    let mut pictures = Vec::new();
    let (latency, freespace_published) = match &report.sink {
        Some(sink) => {
            if let Some(dir) = &opts.out_dir {
                pictures = write_pictures(dir, &cfg, &bins, sink, &projectors, &grids)
                    .with_context(|| format!("writing pictures to {}", dir.display()))?;
            }
            (
                sink.latency.clone(),
                control.freespace_published.load(Ordering::Relaxed),
            )
        }
        None => {
            warn!("the delivery thread did not finish; no final pictures");
            (
                Histogram::new(),
                control.freespace_published.load(Ordering::Relaxed),
            )
        }
    };
    drop(report.sink);
    if reason.is_failure() {
        // Exit non-zero so systemd restarts the daemon.
        anyhow::bail!("{reason}; stopped");
    }
    Ok(RunReport {
        stats: report.stats,
        latency,
        stages,
        window,
        cpu,
        stopping_published,
        clean: report.clean,
        shutdown_took,
        pictures,
        freespace_published,
    })
}

/// Why the daemon's main loop ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum StopReason {
    /// SIGTERM or SIGINT.
    Signal,
    /// `--duration` elapsed.
    DurationElapsed,
    /// `--once`: every replay camera finished its pass.
    OncePassDone,
    /// The result sink's thread died (a panic): nothing is published any more, so the daemon
    /// exits non-zero and systemd restarts it.
    DeliveryEnded,
    /// A worker thread ended while capture ran (a bug outside its processor): the daemon
    /// exits non-zero, and a restart brings back every worker.
    WorkerExited { worker: usize },
    /// A worker stayed in its processor with one frame for [`WORKER_STUCK_FATAL`]: a hang,
    /// which only a restart ends (a thread cannot be cancelled).
    WorkerStuck { worker: usize },
}

impl StopReason {
    /// The reasons that end the daemon non-zero, for systemd to restart it.
    fn is_failure(self) -> bool {
        matches!(
            self,
            StopReason::DeliveryEnded
                | StopReason::WorkerExited { .. }
                | StopReason::WorkerStuck { .. }
        )
    }
}

/// A worker in its processor with one frame this long is reported (a frame takes
/// milliseconds): an ERROR line, and the status lines name it until it comes back.
const WORKER_STUCK_REPORT: Duration = Duration::from_secs(1);
/// ... and this long ends the daemon non-zero ([`StopReason::WorkerStuck`]). Until then the
/// other workers serve every camera; with one worker, or all stuck, nothing fresh is
/// published, so freespace reads UNKNOWN and the systemd watchdog is not fed meanwhile.
const WORKER_STUCK_FATAL: Duration = Duration::from_secs(10);

/// The main loop's check of [`Pipeline::worker_health`]: logs a worker stuck in its processor
/// (once when it passes [`WORKER_STUCK_REPORT`], once when it comes back) and says when the
/// daemon must stop.
///
/// A frame's time in the processor counts only while this watch runs: a process paused
/// whole (SIGSTOP, a frozen unit, a suspended VM) would otherwise find every busy worker
/// stuck for the length of the pause when it resumes. Each check adds the time since the
/// previous one, at most [`WATCH_STEP_MAX`], to the frame it saw then.
#[derive(Debug, Default)]
struct WorkerWatch {
    /// Per worker: stuck as reported and not back yet, and the frame in its processor at
    /// the last check with the watch's time on it.
    workers: Vec<(bool, Option<WatchedFrame>)>,
    last_check: Option<Instant>,
}

/// A frame (camera, sequence) in a worker's processor and the watch's time on it.
type WatchedFrame = ((usize, u64), Duration);

/// The most one check adds to a frame's watched time (checks come every [`POLL`]).
const WATCH_STEP_MAX: Duration = Duration::from_millis(200);

impl WorkerWatch {
    /// Allocates nothing once it has seen every worker (the main loop runs it every 20 ms).
    fn check(
        &mut self,
        health: impl IntoIterator<Item = WorkerHealth>,
        camera_ids: &[&str],
        now: Instant,
    ) -> Option<StopReason> {
        let step = self
            .last_check
            .map_or(Duration::ZERO, |t| now.saturating_duration_since(t))
            .min(WATCH_STEP_MAX);
        self.last_check = Some(now);
        let mut stop = None;
        for (worker, h) in health.into_iter().enumerate() {
            if worker >= self.workers.len() {
                self.workers.resize(worker + 1, (false, None));
            }
            let (reported, seen) = &mut self.workers[worker];
            // The frame's time in the processor, as far as this watch has seen it run.
            let stuck_for = match h {
                WorkerHealth::Processing {
                    camera,
                    sequence,
                    busy,
                } => {
                    let key = (camera, sequence);
                    let watched = match *seen {
                        Some((k, t)) if k == key => t + step,
                        _ => Duration::ZERO,
                    };
                    *seen = Some((key, watched));
                    busy.min(watched)
                }
                _ => {
                    *seen = None;
                    Duration::ZERO
                }
            };
            match h {
                WorkerHealth::Exited => {
                    error!(
                        worker = %format_args!("worker-{worker}"),
                        "a worker thread ended while capture runs (a bug); stopping so that systemd restarts the daemon"
                    );
                    stop = stop.or(Some(StopReason::WorkerExited { worker }));
                }
                WorkerHealth::Processing {
                    camera, sequence, ..
                } if stuck_for >= WORKER_STUCK_REPORT => {
                    let camera = camera_ids.get(camera).copied().unwrap_or("?");
                    if !*reported {
                        *reported = true;
                        error!(
                            worker = %format_args!("worker-{worker}"),
                            camera,
                            sequence,
                            busy_s = stuck_for.as_secs_f64(),
                            "a worker is stuck in its processor with one frame; the other workers serve every camera, and the daemon stops if it is still stuck after {} s",
                            WORKER_STUCK_FATAL.as_secs()
                        );
                    }
                    if stuck_for >= WORKER_STUCK_FATAL {
                        error!(
                            worker = %format_args!("worker-{worker}"),
                            camera,
                            sequence,
                            busy_s = stuck_for.as_secs_f64(),
                            "a worker is still stuck in its processor; stopping so that systemd restarts the daemon"
                        );
                        stop = stop.or(Some(StopReason::WorkerStuck { worker }));
                    }
                }
                WorkerHealth::Idle | WorkerHealth::Processing { .. } => {
                    if std::mem::take(reported) {
                        warn!(
                            worker = %format_args!("worker-{worker}"),
                            "the stuck worker is back"
                        );
                    }
                }
            }
        }
        stop
    }

    /// For the status lines: the workers reported stuck now, or nothing.
    fn note(&self) -> String {
        let stuck: Vec<String> = self
            .workers
            .iter()
            .enumerate()
            .filter(|(_, (r, _))| *r)
            .map(|(w, _)| format!("worker-{w}"))
            .collect();
        if stuck.is_empty() {
            String::new()
        } else {
            format!("; stuck in the processor: {}", stuck.join(", "))
        }
    }
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            StopReason::Signal => "signal",
            StopReason::DurationElapsed => "--duration elapsed",
            StopReason::OncePassDone => "--once: every replay camera finished its pass",
            StopReason::DeliveryEnded => {
                "the delivery thread ended (a panic in the result sink): nothing is published any more"
            }
            StopReason::WorkerExited { worker } => {
                return write!(f, "worker-{worker} ended while capture ran (a bug)");
            }
            StopReason::WorkerStuck { worker } => {
                return write!(
                    f,
                    "worker-{worker} was stuck in its processor with one frame for {} s",
                    WORKER_STUCK_FATAL.as_secs()
                );
            }
        })
    }
}

fn summary_of(control: &SinkControl) -> FreespaceSummary {
    control.summary.lock().map(|g| *g).unwrap_or_default()
}

/// Process CPU time (user + system) from `getrusage`.
pub fn cpu_time() -> Duration {
    let (u, s) = rusage();
    u + s
}

/// CPU time of the calling thread (CLOCK_THREAD_CPUTIME_ID), ns: what a stage costs on its
/// core, without the time the thread waited, preempted, for the CPU. `None` if the clock
/// fails. A system call (the vDSO does not serve this clock): ~0.1-0.5 µs.
#[allow(unsafe_code)]
pub fn thread_cpu_ns() -> Option<u64> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid clock id and a valid pointer to a timespec this function owns.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    (rc == 0).then(|| ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64)
}

/// (user, system) CPU time of this process.
#[allow(unsafe_code)]
pub fn rusage() -> (Duration, Duration) {
    // SAFETY: `rusage` is a plain C struct of integers (timevals and longs): all-zero bytes
    // are a valid value of it.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: RUSAGE_SELF with a valid pointer to a properly sized rusage.
    let rc = unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    if rc != 0 {
        return (Duration::ZERO, Duration::ZERO);
    }
    let tv = |t: libc::timeval| {
        Duration::from_secs(t.tv_sec as u64) + Duration::from_micros(t.tv_usec as u64)
    };
    (tv(ru.ru_utime), tv(ru.ru_stime))
}

/// A field of `/proc/self/status` in kB (`VmRSS`, `VmHWM`).
pub fn proc_status_kb(field: &str) -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    text.lines()
        .find(|l| l.starts_with(field) && l[field.len()..].starts_with(':'))
        .and_then(|l| l[field.len() + 1..].split_whitespace().next()?.parse().ok())
}

#[derive(Default)]
struct Totals {
    captured: u64,
    published: u64,
    dropped: u64,
    corrupt: u64,
    wrong_size: u64,
    reconnects: u64,
    up: usize,
    p50_us: u64,
    p99_us: u64,
}

impl Totals {
    fn of(snap: &[StatsSnapshot]) -> Totals {
        let mut t = Totals::default();
        for s in snap {
            t.captured += s.captured;
            t.published += s.published;
            t.dropped += s.dropped_total();
            t.corrupt += s.dropped(DropReason::Corrupt);
            t.wrong_size += s.dropped(DropReason::WrongSize);
            t.reconnects += s.reconnects;
            t.up += matches!(s.state, CameraState::Up) as usize;
            t.p50_us = t.p50_us.max(s.latency_p50_us.unwrap_or(0));
            t.p99_us = t.p99_us.max(s.latency_p99_us.unwrap_or(0));
        }
        t
    }
}

/// A status report due every `period`, its rates over the time since the previous one.
struct PeriodicStatus {
    period: Duration,
    last: Instant,
    prev: Option<Vec<StatsSnapshot>>,
    /// Per camera: cells segmented and cells outside the grass envelope at the previous
    /// report.
    prev_cells: Vec<(u64, u64)>,
}

impl PeriodicStatus {
    fn new(period: Duration, prev: Option<Vec<StatsSnapshot>>) -> Self {
        Self {
            period,
            last: Instant::now(),
            prev,
            prev_cells: Vec::new(),
        }
    }

    /// The line, when the period has passed (once a second at most: one small allocation).
    /// `stages` is `None` for a model without a grass envelope (nothing to count).
    fn due(
        &mut self,
        snapshot: impl FnOnce() -> Vec<StatsSnapshot>,
        control: &SinkControl,
        stages: Option<&StageTimes>,
    ) -> Option<String> {
        if self.last.elapsed() < self.period {
            return None;
        }
        let secs = self.last.elapsed().as_secs_f64();
        self.last = Instant::now();
        let snap = snapshot();
        let outside_envelope = stages.and_then(|st| {
            let now: Vec<(u64, u64)> = st.envelope.iter().map(|c| c.load()).collect();
            self.prev_cells.resize(now.len(), (0, 0));
            let period: Vec<(u64, u64)> = now
                .iter()
                .zip(&self.prev_cells)
                .map(|(n, p)| (n.0.saturating_sub(p.0), n.1.saturating_sub(p.1)))
                .collect();
            self.prev_cells = now;
            EnvelopeShare::of(&period, &snap)
        });
        let line = StatusLine {
            stale_episodes: control.stale_episodes.load(Ordering::Relaxed),
            snap: &snap,
            prev: self.prev.as_deref(),
            secs,
            summary: &summary_of(control),
            outside_envelope,
        }
        .to_string();
        self.prev = Some(snap);
        Some(line)
    }
}

/// One readable line: cameras capturing, rates, drops, latency, freespace summary (with the
/// cameras whose results are fresh: a camera can capture while every frame it sends is
/// dropped, e.g. at the wrong size, and its sector is then UNKNOWN), and the share of cells,
/// over all cameras, outside the model's grass envelope.
struct StatusLine<'a> {
    stale_episodes: u64,
    snap: &'a [StatsSnapshot],
    prev: Option<&'a [StatsSnapshot]>,
    secs: f64,
    summary: &'a FreespaceSummary,
    /// Share of the period's cells the grass envelope made obstacles (None: no envelope, or
    /// no cells in the period).
    outside_envelope: Option<EnvelopeShare>,
}

/// The period's share of cells outside the grass envelope, over all cameras and for the
/// camera with the highest share.
#[derive(Clone, Debug, PartialEq)]
struct EnvelopeShare {
    all: f64,
    /// With more than one camera: the id and share of the camera with the highest share.
    highest: Option<(String, f64)>,
}

impl EnvelopeShare {
    /// From per-camera (cells, outside) of the period, in the order of `snap`'s cameras;
    /// `None` without cells.
    fn of(period: &[(u64, u64)], snap: &[StatsSnapshot]) -> Option<Self> {
        // A worker adds a frame's cells, then its vetoed cells: read in between, a period
        // can hold the second without the first. Never more outside than cells.
        let period: Vec<(u64, u64)> = period.iter().map(|&(c, o)| (c, o.min(c))).collect();
        let (cells, outside) = period.iter().fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        if cells == 0 {
            return None;
        }
        // The first camera with the highest share, when some camera has any.
        let mut highest: Option<(String, f64)> = None;
        if period.len() > 1 {
            for ((c, o), s) in period.iter().zip(snap) {
                let share = *o as f64 / (*c).max(1) as f64;
                if *o > 0 && highest.as_ref().is_none_or(|h| share > h.1) {
                    highest = Some((s.id.clone(), share));
                }
            }
        }
        Some(Self {
            all: outside as f64 / cells as f64,
            highest,
        })
    }
}

impl std::fmt::Display for StatusLine<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let t = Totals::of(self.snap);
        write!(f, "cameras {}/{} capturing", t.up, self.snap.len())?;
        if let Some(prev) = self.prev {
            let p = Totals::of(prev);
            let secs = self.secs.max(1e-3);
            write!(
                f,
                ", {:.1} fps captured, {:.1} fps published",
                (t.captured - p.captured.min(t.captured)) as f64 / secs,
                (t.published - p.published.min(t.published)) as f64 / secs
            )?;
        }
        write!(f, ", published {} dropped {}", t.published, t.dropped)?;
        let mut first = true;
        for r in DropReason::ALL {
            let n: u64 = self.snap.iter().map(|s| s.dropped(r)).sum();
            if n > 0 {
                write!(f, "{}{}={n}", if first { " (" } else { " " }, r.name())?;
                first = false;
            }
        }
        if !first {
            write!(f, ")")?;
        }
        if t.reconnects > 0 {
            write!(f, ", reconnects {}", t.reconnects)?;
        }
        if self.stale_episodes > 0 {
            write!(f, ", stale episodes {}", self.stale_episodes)?;
        }
        write!(
            f,
            ", latency p50 {:.1} ms p99 {:.1} ms",
            t.p50_us as f64 / 1e3,
            t.p99_us as f64 / 1e3
        )?;
        let s = self.summary;
        write!(
            f,
            "; freespace {}/{} cameras fresh, bins obstacle {} view-limit {} unknown {}",
            s.fresh_cameras, s.cameras, s.obstacle_bins, s.view_limit_bins, s.unknown_bins
        )?;
        if let Some((r, b)) = s.nearest_obstacle {
            write!(f, ", nearest obstacle {r:.2} m at {b:.0}°")?;
        }
        if let Some(share) = &self.outside_envelope {
            write!(
                f,
                "; outside the grass envelope {:.0} % of cells",
                share.all * 100.0
            )?;
            if let Some((id, highest)) = &share.highest {
                write!(f, " (highest {id} {:.0} %)", highest * 100.0)?;
            }
        }
        let down: Vec<&str> = self
            .snap
            .iter()
            .filter(|s| !matches!(s.state, CameraState::Up))
            .map(|s| s.id.as_str())
            .collect();
        if !down.is_empty() {
            write!(f, "; not capturing: {}", down.join(", "))?;
        }
        Ok(())
    }
}

/// `--out`: the polar freespace plot (the newest scan of every camera, fresh or not) and one
/// segmentation panel per camera (its first replay image, or nothing for live cameras).
fn write_pictures(
    dir: &Path,
    cfg: &Config,
    bins: &BinSpec,
    sink: &DaemonSink,
    projectors: &[GroundProjector],
    grids: &[BlockGrid],
) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut written = Vec::new();
    let mut fused = PolarScan::new(bins);
    sink.fuse_latest(&mut fused);
    let path = dir.join("freespace.png");
    let refs: Vec<&GroundProjector> = projectors.iter().collect();
    crate::geometry::render_polar_png(&path, bins, &fused, &refs)?;
    written.push(path);
    for (i, c) in cfg.cameras.iter().enumerate() {
        let image = match &c.source {
            SourceConfig::Replay(r) => match (&r.images, &r.dir) {
                (Some(list), _) => list.first().cloned(),
                (None, Some(d)) => first_image_in(d),
                _ => None,
            },
            _ => None,
        };
        let Some(image) = image else { continue };
        let img = crate::frame::load_rgb(&image)?;
        if img.width != c.width || img.height != c.height {
            continue;
        }
        let mut seg = Segmenter::new(cfg.model_of(i), c.width, c.height)?;
        let mut out = Segmentation::new(grids[i]);
        seg.segment(img.view(), &mut out)?;
        let stem = image
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("frame");
        let path = dir.join(format!("segment-{}-{stem}.png", c.id));
        write_panel(&path, &img, &out)?;
        written.push(path);
    }
    Ok(written)
}

fn first_image_in(dir: &Path) -> Option<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect();
    v.sort();
    v.into_iter().next()
}

/// A two-pane picture: the frame, and the frame with each block tinted by its decision
/// (green = grass, red = obstacle) and its vote as brightness of the tint.
fn write_panel(
    path: &Path,
    img: &crate::frame::RgbImage,
    seg: &Segmentation,
) -> anyhow::Result<()> {
    let (w, h) = (img.width, img.height);
    let mut out = crate::frame::RgbImage::new(w * 2, h);
    let g = seg.grid;
    for y in 0..h {
        for x in 0..w {
            let p = img.pixel(x, y);
            out.put_pixel(x, y, p);
            let q = match g.last_cell_at(x, y) {
                Some(i) => {
                    let tint = if seg.grass[i] {
                        [40u8, 220, 40]
                    } else {
                        [230, 40, 40]
                    };
                    let a = 0.35 + 0.3 * seg.votes[i].clamp(0.0, 1.0);
                    [0, 1, 2].map(|k| (p[k] as f32 * (1.0 - a) + tint[k] as f32 * a) as u8)
                }
                None => [p[0] / 3, p[1] / 3, p[2] / 3],
            };
            out.put_pixel(w + x, y, q);
        }
    }
    crate::frame::save_rgb_png(path, &out)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thread_cpu_time_counts_this_threads_work_and_not_its_sleep_nor_other_threads() {
        let cpu = || thread_cpu_ns().expect("CLOCK_THREAD_CPUTIME_ID");
        // Another thread spins while this one sleeps: a process clock would count its work.
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let spinner = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    std::hint::spin_loop();
                }
            })
        };
        let c0 = cpu();
        std::thread::sleep(Duration::from_millis(30));
        let slept = cpu() - c0;
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        spinner.join().unwrap();
        let wall = Instant::now();
        let c1 = cpu();
        let mut x = 0u64;
        while wall.elapsed() < Duration::from_millis(30) {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
        let worked = cpu() - c1;
        let wall_ns = wall.elapsed().as_nanos() as u64;
        // A sleep costs (almost) no CPU of this thread; a spin costs CPU, never more than the
        // wall time it took.
        assert!(slept < 10_000_000, "{slept} ns of CPU while asleep");
        assert!(
            worked > 1_000 && worked <= wall_ns + 1_000_000,
            "{worked} ns of CPU over {wall_ns} ns"
        );
    }

    fn camera(id: &str, state: CameraState, captured: u64) -> StatsSnapshot {
        let dropped = DropReason::ALL.map(|r| {
            if r == DropReason::WrongSize {
                captured
            } else {
                0
            }
        });
        StatsSnapshot {
            id: id.into(),
            captured,
            processed: 0,
            published: 0,
            dropped,
            reconnects: 0,
            open_failures: 0,
            panics: 0,
            state,
            last_frame_mono_ns: 0,
            latency_p50_us: None,
            latency_p99_us: None,
            latency_samples: 0,
        }
    }

    #[test]
    fn a_stuck_worker_is_reported_then_ends_the_daemon_and_an_exited_one_ends_it_at_once() {
        let ids = ["front", "rear"];
        let busy = |camera, sequence, ms| WorkerHealth::Processing {
            camera,
            sequence,
            busy: Duration::from_millis(ms),
        };
        let t0 = Instant::now();
        let at = |ms| t0 + Duration::from_millis(ms);
        let mut watch = WorkerWatch::default();
        // Checked every 100 ms: worker 1 holds frame 7 of rear from 0 on, worker 0 moves on.
        let mut stop = None;
        for k in 0..=10 {
            let t = k * 100;
            stop = watch.check([busy(0, k, 5), busy(1, 7, t)], &ids, at(t));
            assert_eq!(stop, None, "at {t} ms");
            if t < 1000 {
                assert_eq!(watch.note(), "", "at {t} ms");
            }
        }
        // 1 s in: named in the status lines, the daemon goes on.
        assert_eq!(watch.note(), "; stuck in the processor: worker-1");
        // Back (a new frame): no longer named.
        assert_eq!(
            watch.check([busy(0, 11, 5), busy(1, 8, 2)], &ids, at(1100)),
            None
        );
        assert_eq!(watch.note(), "");
        // Stuck for WORKER_STUCK_FATAL on one frame: stop, non-zero.
        let fatal = WORKER_STUCK_FATAL.as_millis() as u64;
        for t in (1200..=1200 + fatal).step_by(100) {
            stop = watch.check([busy(0, 9, t - 1200), WorkerHealth::Idle], &ids, at(t));
            if stop.is_some() {
                assert_eq!(t, 1200 + fatal);
            }
        }
        assert_eq!(stop, Some(StopReason::WorkerStuck { worker: 0 }));
        assert!(stop.unwrap().is_failure());
        // A process paused whole for 30 s mid-frame is not a stuck worker when it resumes:
        // only the watch's own running time counts.
        let mut watch = WorkerWatch::default();
        assert_eq!(watch.check([busy(0, 3, 10)], &ids, at(0)), None);
        assert_eq!(watch.check([busy(0, 3, 30_010)], &ids, at(30_000)), None);
        assert_eq!(watch.note(), "");
        // A worker gone: stop at once, non-zero.
        let mut watch = WorkerWatch::default();
        let stop = watch.check([WorkerHealth::Idle, WorkerHealth::Exited], &ids, at(0));
        assert_eq!(stop, Some(StopReason::WorkerExited { worker: 1 }));
        assert!(stop.unwrap().is_failure());
        assert_eq!(
            stop.unwrap().to_string(),
            "worker-1 ended while capture ran (a bug)"
        );
        for ok in [
            StopReason::Signal,
            StopReason::DurationElapsed,
            StopReason::OncePassDone,
        ] {
            assert!(!ok.is_failure());
        }
    }

    #[test]
    fn the_status_line_tells_capturing_cameras_from_fresh_ones() {
        // Both cameras capture, every frame of one is dropped at the wrong size: it is
        // capturing but not fresh, and the line must not read as all well.
        let snap = [
            camera("front", CameraState::Up, 10),
            camera("rear", CameraState::Down, 0),
        ];
        let summary = FreespaceSummary {
            fresh_cameras: 0,
            cameras: 2,
            unknown_bins: 720,
            ..FreespaceSummary::default()
        };
        let line = StatusLine {
            stale_episodes: 0,
            snap: &snap,
            prev: None,
            secs: 1.0,
            summary: &summary,
            outside_envelope: EnvelopeShare::of(&[(300, 102), (0, 0)], &snap),
        }
        .to_string();
        assert!(line.starts_with("cameras 1/2 capturing"), "{line}");
        assert!(line.contains("wrong_size=10"), "{line}");
        assert!(line.contains("freespace 0/2 cameras fresh"), "{line}");
        assert!(
            line.contains("; outside the grass envelope 34 % of cells (highest front 34 %)"),
            "{line}"
        );
        assert!(line.ends_with("; not capturing: rear"), "{line}");
    }

    #[test]
    fn the_envelope_share_names_the_camera_whose_grass_the_model_knows_least() {
        let snap = [
            camera("front", CameraState::Up, 0),
            camera("left", CameraState::Up, 0),
            camera("rear", CameraState::Up, 0),
        ];
        // 5 %, 90 % and 10 % of 200 cells each: 35 % over all, left the highest.
        let share = EnvelopeShare::of(&[(200, 10), (200, 180), (200, 20)], &snap).unwrap();
        assert!((share.all - 210.0 / 600.0).abs() < 1e-12, "{share:?}");
        assert_eq!(share.highest, Some(("left".to_owned(), 0.9)));
        // A camera without cells in the period is not the highest; one camera names none.
        let share = EnvelopeShare::of(&[(0, 0), (100, 1), (0, 0)], &snap).unwrap();
        assert_eq!(share.highest, Some(("left".to_owned(), 0.01)));
        // A tie names the first; nothing vetoed names none; a torn read never exceeds 100 %.
        let share = EnvelopeShare::of(&[(100, 0), (100, 20), (100, 20)], &snap).unwrap();
        assert_eq!(share.highest, Some(("left".to_owned(), 0.2)));
        assert_eq!(
            EnvelopeShare::of(&[(100, 0), (50, 0)], &snap[..2])
                .unwrap()
                .highest,
            None
        );
        let torn = EnvelopeShare::of(&[(10, 30), (100, 0)], &snap[..2]).unwrap();
        assert_eq!(torn.highest, Some(("front".to_owned(), 1.0)));
        assert!((torn.all - 10.0 / 110.0).abs() < 1e-12, "{torn:?}");
        assert_eq!(
            EnvelopeShare::of(&[(100, 50)], &snap[..1]).unwrap().highest,
            None
        );
        assert_eq!(EnvelopeShare::of(&[(0, 0), (0, 0)], &snap[..2]), None);
    }
}

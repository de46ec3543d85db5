//! The capture pipeline: one capture thread per camera → bounded per-camera queues → a worker
//! pool running a [`FrameProcessor`] → one delivery thread handing results to a [`ResultSink`]
//! in capture order per camera, with every frame accounted for in [`CameraStats`].
//!
//! Why it is shaped so:
//! - **Fixed buffer pools, no per-frame allocation.** Each camera owns `buffers_per_camera`
//!   [`FrameBuf`]s circulating through bounded channels (free pool → capture → queue → worker →
//!   free pool), and `buffers_per_camera` processor outputs circulating worker → delivery →
//!   output pool. Bounded crossbeam channels are fixed arrays, so moving a buffer allocates
//!   nothing.
//! - **The freshest frame wins.** A camera's queue holds at most `queue_depth` frames. When it is
//!   full, the capture thread itself takes the *oldest* waiting frame back out (it holds a
//!   receiver of its own queue), counts it `queue_full` and reuses its buffer. Latency stays
//!   bounded by the queue depth, however slow the workers are. The exception is an unpaced
//!   replay (a file read as fast as the pipeline takes it, not a camera): it waits for room.
//! - **Workers serve every camera without a `Select`.** Each queued frame is announced by a
//!   camera-index token on one shared bounded channel whose capacity is the sum of the queue
//!   depths. A worker takes a token, then that camera's oldest frame, or, when a drop already
//!   removed it, any other camera's frame. So there is always at least one token per queued frame
//!   (a token send that finds the channel full is dropped, which is safe because a full channel
//!   already holds a token for every frame that could be queued), workers block on one channel,
//!   and shutdown is simply "all capture threads gone → token channel disconnected → drain".
//! - **In-order delivery.** Workers finish out of order. The delivery thread remembers the last
//!   sequence delivered per camera: a result older than that is dropped as `late` and never
//!   delivered after a newer one. It calls [`ResultSink::tick`] every [`TICK`] (200 Hz) even
//!   without frames, so the sink can mark stale cameras and publish fused output.
//! - **Lost cameras come back.** A device-lost error (or a failing `start`) marks the camera
//!   Down, then the capture thread calls `stop` and, after a capped exponential backoff, `start`
//!   again; a successful restart counts a reconnect. Other cameras are untouched: each has its
//!   own thread, queue and pools.
//! - **Exact accounting.** Every captured frame ends in exactly one counter: published or one
//!   drop reason. [`Pipeline::stop`] stops capture, lets the workers and the sink drain what is
//!   in flight, and, past its deadline, aborts: whatever is still queued or in flight is counted
//!   `shutdown`. Hence `captured = published + Σ dropped` holds exactly after `stop`.

use std::panic::{self, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{
    bounded, Receiver, RecvTimeoutError, Select, SendTimeoutError, Sender, TrySendError,
};
use tracing::{debug, error, info, info_span, trace, warn};

use super::stats::{CameraState, CameraStats, DropReason, StatsSnapshot};
use super::{open, CaptureError, CaptureErrorKind, FrameBuf, FrameMeta, FrameSource, SourceConfig};

/// How often the delivery thread calls [`ResultSink::tick`]: 5 ms = 200 Hz, twice the 100 Hz
/// the sink is promised, so a 100 ms staleness timeout is resolved to within 5 %.
pub const TICK: Duration = Duration::from_millis(5);

/// How long blocked pipeline threads wait before re-checking the stop/abort flags: short enough
/// that `stop` is prompt, long enough to cost nothing (20 wake-ups a second per idle thread).
const POLL: Duration = Duration::from_millis(50);

/// Frame processing on a worker thread. One instance per worker ([`Pipeline::start`]'s
/// `make_processor(worker_index)`), so it can own its scratch memory.
pub trait FrameProcessor: Send + 'static {
    /// The result of one frame. Pooled: created up front with [`FrameProcessor::new_output`],
    /// overwritten by `process`, handed to the sink, then reused.
    type Output: Send + 'static;
    /// A fresh output for frames of `camera` (index into [`PipelineConfig::cameras`]).
    fn new_output(&self, camera: usize) -> Self::Output;
    /// Why a frame could not be processed (logged with its causes).
    type Error: std::error::Error + Send + 'static;
    /// Processes one well-formed frame (size already checked against the camera's).
    /// An `Err` drops the frame, counted `processing`. A panic is caught by the worker and
    /// counted the same way, and the processor is called again for the next frame: so every
    /// per-frame state must be rebuilt by each call, never carried over from the last one.
    fn process(
        &mut self,
        camera: usize,
        frame: &FrameBuf,
        out: &mut Self::Output,
    ) -> Result<(), Self::Error>;
}

/// Why a worker dropped a frame as `processing`.
enum ProcessFailure<E> {
    Failed(E),
    /// With the panic's message.
    Panicked(String),
}

impl<E: std::error::Error + 'static> std::fmt::Display for ProcessFailure<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ProcessFailure::Failed(e) => f.write_str(&crate::error_with_causes(e)),
            ProcessFailure::Panicked(what) => write!(f, "the frame processor panicked: {what}"),
        }
    }
}

/// What became of one delivered result (every answer but `Published` is a counted drop).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Delivery {
    Published,
    /// Refused or failed to publish: counted `not_published`.
    NotPublished,
    /// Older than the camera's timeout on arrival, or from a stream of its camera that has
    /// ended since (the camera lost or reconnected), so published only as a STALE mask with
    /// no grass: counted `stale`.
    Stale,
    /// Refused because the sink has said its last word (STOPPING): counted `shutdown`, as
    /// the frames the stop leaves in flight are.
    AfterStop,
}

/// Receives results on the delivery thread, in capture order per camera.
pub trait ResultSink: Send + 'static {
    type Output;
    /// One result, and what became of it.
    fn deliver(&mut self, camera: usize, meta: &FrameMeta, out: &Self::Output) -> Delivery;
    /// Called every [`TICK`] (≥ 100 Hz) even without frames: staleness, fusion, watchdog.
    fn tick(&mut self, _now_mono_ns: u64) {}
    /// Called once on the delivery thread before anything else, with every camera's live
    /// counters (e.g. to read [`CameraStats::state`] in `tick`).
    fn started(&mut self, _stats: &[Arc<CameraStats>]) {}
}

/// One camera of the pipeline.
#[derive(Clone, Debug)]
pub struct CameraSpec {
    pub id: String,
    pub width: usize,
    pub height: usize,
    pub source: SourceConfig,
    /// How long one `next_frame` call may wait (also bounds how quickly `stop` is noticed).
    pub timeout: Duration,
}

impl CameraSpec {
    /// A camera with the default 100 ms frame timeout.
    pub fn new(id: &str, width: usize, height: usize, source: SourceConfig) -> Self {
        Self {
            id: id.to_owned(),
            width,
            height,
            source,
            timeout: Duration::from_millis(100),
        }
    }
}

/// Pipeline sizing.
#[derive(Clone, Debug)]
pub struct PipelineConfig {
    pub cameras: Vec<CameraSpec>,
    /// Worker threads (≥ 1).
    pub workers: usize,
    /// Frames waiting per camera before the oldest is dropped (≥ 1).
    pub queue_depth: usize,
    /// Frame buffers (and outputs) per camera; 0 = `queue_depth + workers + 2`, enough that the
    /// capture thread never waits for a buffer while frames are queued or being processed.
    pub buffers_per_camera: usize,
    pub reopen_backoff_initial: Duration,
    pub reopen_backoff_max: Duration,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            cameras: Vec::new(),
            workers: std::thread::available_parallelism().map_or(2, |n| n.get()),
            queue_depth: 2,
            buffers_per_camera: 0,
            reopen_backoff_initial: Duration::from_millis(100),
            reopen_backoff_max: Duration::from_secs(5),
        }
    }
}

impl PipelineConfig {
    fn buffers(&self) -> usize {
        if self.buffers_per_camera == 0 {
            self.queue_depth + self.workers + 2
        } else {
            self.buffers_per_camera
        }
    }
}

/// Why the pipeline could not start.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PipelineError {
    #[error("pipeline config `{field}`: {reason}")]
    Config { field: &'static str, reason: String },
    #[error("cannot open camera source")]
    Source {
        #[source]
        source: CaptureError,
    },
    #[error("cannot spawn thread {name}")]
    Spawn {
        name: String,
        #[source]
        source: std::io::Error,
    },
}

/// What [`Pipeline::stop`] hands back.
pub struct StopReport<S> {
    /// Final counters, one per camera, in config order (the identity holds for each).
    pub stats: Vec<StatsSnapshot>,
    /// The sink, back from the delivery thread (`None` if that thread did not finish or
    /// panicked).
    pub sink: Option<S>,
    /// True when every thread finished within the deadline, and none of them by a panic.
    pub clean: bool,
    /// Frames counted `shutdown` only by difference (captured − published − dropped), because
    /// a thread never finished, even after the abort, or died in a panic, and what it held
    /// could not be counted one by one: 0 whenever every thread ended normally.
    pub unjoined_in_flight: u64,
}

struct Done<O> {
    camera: usize,
    meta: FrameMeta,
    out: O,
}

/// What a worker thread is doing, from [`Pipeline::worker_health`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WorkerHealth {
    /// Waiting for a frame, or for an output slot of the frame's camera.
    Idle,
    /// In its processor with one frame (`sequence` of camera index `camera`) for `busy`.
    Processing {
        camera: usize,
        sequence: u64,
        busy: Duration,
    },
    /// Its thread ended before [`Pipeline::stop`] (a panic outside the processor, a bug):
    /// the pipeline goes on with the other workers, and this one's share is not done.
    Exited,
}

/// The frame a worker is in its processor with, written by the worker and read by
/// [`Pipeline::worker_health`]. Relaxed stores and loads: it is a report, nothing synchronises
/// through it, and a read that straddles two frames is retried.
#[derive(Debug, Default)]
#[repr(align(64))] // one cache line each: every worker writes its own twice a frame
struct WorkerActivity {
    /// `monotonic_ns() + 1` when the worker entered its processor; 0 outside it.
    since_ns: AtomicU64,
    camera: AtomicUsize,
    sequence: AtomicU64,
}

impl WorkerActivity {
    /// A seqlock's write, `since_ns` its sequence (0, set by [`WorkerActivity::leave`], is
    /// "being written"): the fence keeps the stores below after that 0 for a reader that
    /// sees them.
    fn enter(&self, camera: usize, sequence: u64) {
        self.since_ns.store(0, Ordering::Relaxed);
        std::sync::atomic::fence(Ordering::Release);
        self.camera.store(camera, Ordering::Relaxed);
        self.sequence.store(sequence, Ordering::Relaxed);
        self.since_ns
            .store(crate::frame::monotonic_ns() + 1, Ordering::Release);
    }

    fn leave(&self) {
        self.since_ns.store(0, Ordering::Release);
    }

    fn health(&self, now_ns: u64) -> WorkerHealth {
        for _ in 0..3 {
            let since = self.since_ns.load(Ordering::Acquire);
            if since == 0 {
                return WorkerHealth::Idle;
            }
            let camera = self.camera.load(Ordering::Relaxed);
            let sequence = self.sequence.load(Ordering::Relaxed);
            // Keeps the two loads above before the check below (an Acquire load alone
            // orders only what follows it).
            std::sync::atomic::fence(Ordering::Acquire);
            if self.since_ns.load(Ordering::Relaxed) == since {
                return WorkerHealth::Processing {
                    camera,
                    sequence,
                    busy: Duration::from_nanos(now_ns.saturating_sub(since - 1)),
                };
            }
        }
        // Three frames in the time of three reads: busy, not stuck.
        WorkerHealth::Idle
    }
}

/// A running pipeline (see the module docs). Stop it with [`Pipeline::stop`].
pub struct Pipeline<S: ResultSink> {
    stats: Vec<Arc<CameraStats>>,
    stop_capture: Arc<AtomicBool>,
    abort: Arc<AtomicBool>,
    captures: Vec<JoinHandle<()>>,
    workers: Vec<JoinHandle<()>>,
    /// One per worker, in spawn order.
    activity: Arc<[WorkerActivity]>,
    delivery: Option<JoinHandle<S>>,
    frame_rx: Vec<Receiver<FrameBuf>>,
    result_rx: Receiver<Done<S::Output>>,
}

fn spawn<T: Send + 'static>(
    name: String,
    f: impl FnOnce() -> T + Send + 'static,
) -> Result<JoinHandle<T>, PipelineError> {
    std::thread::Builder::new()
        .name(name.clone())
        .spawn(f)
        .map_err(|source| PipelineError::Spawn { name, source })
}

impl<S: ResultSink> Pipeline<S>
where
    S::Output: Send + 'static,
{
    /// Opens every camera, then starts the capture threads (`cap-<id>`), `workers` worker threads
    /// (`worker-<n>`, each with its own `make_processor(n)`) and the delivery thread
    /// (`deliver`) that owns `sink`.
    ///
    /// A camera whose device cannot be opened right now (unplugged, busy) does not stop the
    /// pipeline: it starts Down and is retried with backoff.
    ///
    /// # Errors
    /// A bad [`PipelineConfig`] (no cameras, duplicate ids, zero workers/queue), a source config
    /// error that retrying cannot fix (backend not built, bad file, format mismatch), or a thread
    /// that cannot be spawned.
    pub fn start<P, F>(
        cfg: PipelineConfig,
        make_processor: F,
        sink: S,
    ) -> Result<Self, PipelineError>
    where
        P: FrameProcessor<Output = S::Output>,
        F: Fn(usize) -> P,
    {
        let bad = |field, reason: String| Err(PipelineError::Config { field, reason });
        if cfg.cameras.is_empty() {
            return bad("cameras", "no cameras configured".into());
        }
        if cfg.workers == 0 {
            return bad("workers", "must be at least 1".into());
        }
        if cfg.queue_depth == 0 {
            return bad("queue_depth", "must be at least 1".into());
        }
        if cfg.reopen_backoff_initial.is_zero()
            || cfg.reopen_backoff_max < cfg.reopen_backoff_initial
        {
            return bad("reopen_backoff", "initial must be > 0 and <= max".into());
        }
        for (i, c) in cfg.cameras.iter().enumerate() {
            if cfg.cameras[..i].iter().any(|o| o.id == c.id) {
                return bad("cameras", format!("camera id {:?} appears twice", c.id));
            }
        }
        let n_cam = cfg.cameras.len();
        let buffers = cfg.buffers();

        // Open every source up front so config errors surface here, not in a thread. Anything
        // else is that camera's own failure, retried in its thread like a loss at run time:
        // a camera that is unplugged, or refuses its format while another client holds its
        // control, must not keep the other cameras from starting.
        // All at once: an absent GigE camera takes seconds to give up on, and six one after
        // another would outlast the unit's stop timeout if a stop came during start.
        let opened: Vec<Result<Box<dyn FrameSource>, CaptureError>> = std::thread::scope(|scope| {
            let opening: Vec<_> = cfg
                .cameras
                .iter()
                .map(|c| scope.spawn(move || open(&c.id, c.width, c.height, &c.source)))
                .collect();
            opening
                .into_iter()
                .zip(&cfg.cameras)
                .map(|(h, c)| {
                    h.join().unwrap_or_else(|payload| {
                        let what = crate::dispose_of_panic(payload);
                        Err(CaptureError::new(
                            &c.id,
                            CaptureErrorKind::Backend {
                                call: "open",
                                reason: format!("the backend panicked: {what}"),
                            },
                        ))
                    })
                })
                .collect()
        });
        let mut sources: Vec<Option<Box<dyn FrameSource>>> = Vec::with_capacity(n_cam);
        for (c, r) in cfg.cameras.iter().zip(opened) {
            match r {
                Ok(s) => sources.push(Some(s)),
                Err(e) if !e.kind.is_config_error() => {
                    warn!(error = &e as &dyn std::error::Error, camera = %c.id, "camera not available at start, will retry");
                    sources.push(None);
                }
                Err(e) => return Err(PipelineError::Source { source: e }),
            }
        }

        let processors: Vec<P> = (0..cfg.workers).map(&make_processor).collect();
        let stats: Vec<Arc<CameraStats>> = cfg
            .cameras
            .iter()
            .map(|c| Arc::new(CameraStats::new(&c.id)))
            .collect();
        let stop_capture = Arc::new(AtomicBool::new(false));
        let abort = Arc::new(AtomicBool::new(false));

        let mut frame_tx = Vec::new();
        let mut frame_rx = Vec::new();
        let mut free_tx = Vec::new();
        let mut free_rx = Vec::new();
        let mut out_tx = Vec::new();
        let mut out_rx = Vec::new();
        for _ in &cfg.cameras {
            let (ft, fr) = bounded::<FrameBuf>(cfg.queue_depth);
            let (pt, pr) = bounded::<FrameBuf>(buffers);
            let (ot, or) = bounded::<S::Output>(buffers);
            frame_tx.push(ft);
            frame_rx.push(fr);
            free_tx.push(pt);
            free_rx.push(pr);
            out_tx.push(ot);
            out_rx.push(or);
        }
        let (token_tx, token_rx) = bounded::<usize>(cfg.queue_depth * n_cam);
        // As many slots as outputs exist, so a worker's send never finds it full.
        let (result_tx, result_rx) = bounded::<Done<S::Output>>(buffers * n_cam);
        // The channels a thread blocks on, while still empty, each for as many threads as may
        // wait on it at once (every worker on the tokens and on a camera's outputs); then the
        // pools are filled.
        for rx in &free_rx {
            warm_waiters(rx, 1);
        }
        for rx in &out_rx {
            warm_waiters(rx, cfg.workers);
        }
        warm_waiters(&token_rx, cfg.workers);
        warm_waiters(&result_rx, 1);
        for (i, c) in cfg.cameras.iter().enumerate() {
            for _ in 0..buffers {
                let _ = free_tx[i].try_send(FrameBuf::new(c.width, c.height));
            }
            for _ in 0..buffers {
                let _ = out_tx[i].try_send(processors[0].new_output(i));
            }
        }

        let activity: Arc<[WorkerActivity]> = (0..cfg.workers)
            .map(|_| WorkerActivity::default())
            .collect();
        let mut pipeline = Pipeline {
            stats: stats.clone(),
            stop_capture: stop_capture.clone(),
            abort: abort.clone(),
            captures: Vec::new(),
            workers: Vec::new(),
            activity: activity.clone(),
            delivery: None,
            frame_rx: frame_rx.clone(),
            result_rx: result_rx.clone(),
        };

        // Delivery first, so results have somewhere to go.
        {
            let stats = stats.clone();
            let abort = abort.clone();
            let out_tx = out_tx.clone();
            let result_rx = result_rx.clone();
            let h = spawn("deliver".into(), move || {
                deliver_loop(sink, &stats, &abort, &out_tx, &result_rx)
            });
            match h {
                Ok(h) => pipeline.delivery = Some(h),
                Err(e) => {
                    return Err(e);
                }
            }
        }
        for (n, mut processor) in processors.into_iter().enumerate() {
            let w = Worker {
                stats: stats.clone(),
                activity: activity.clone(),
                index: n,
                abort: abort.clone(),
                token_rx: token_rx.clone(),
                frame_rx: frame_rx.clone(),
                free_tx: free_tx.clone(),
                out_rx: out_rx.clone(),
                out_tx: out_tx.clone(),
                result_tx: result_tx.clone(),
            };
            let h = spawn(format!("worker-{n}"), move || w.run(&mut processor));
            match h {
                Ok(h) => pipeline.workers.push(h),
                Err(e) => {
                    pipeline.abort_start();
                    return Err(e);
                }
            }
        }
        drop(result_tx);
        for (i, (spec, source)) in cfg.cameras.iter().zip(sources).enumerate() {
            if source.is_none() {
                stats[i].set_state(CameraState::Down);
            }
            let c = Capture {
                index: i,
                spec: spec.clone(),
                source,
                stats: stats[i].clone(),
                stop: stop_capture.clone(),
                frame_tx: frame_tx[i].clone(),
                frame_rx: frame_rx[i].clone(),
                free_tx: free_tx[i].clone(),
                free_rx: free_rx[i].clone(),
                token_tx: token_tx.clone(),
                backoff: Backoff::new(cfg.reopen_backoff_initial, cfg.reopen_backoff_max),
                waits_for_room: matches!(&spec.source, SourceConfig::Replay(r)
                    if r.fps.is_none_or(|f| f == 0.0)),
            };
            let h = spawn(format!("cap-{}", spec.id), move || c.run());
            match h {
                Ok(h) => pipeline.captures.push(h),
                Err(e) => {
                    drop(token_tx);
                    pipeline.abort_start();
                    return Err(e);
                }
            }
        }
        info!(
            cameras = n_cam,
            workers = cfg.workers,
            queue_depth = cfg.queue_depth,
            buffers_per_camera = buffers,
            "capture pipeline started"
        );
        Ok(pipeline)
    }

    fn abort_start(&mut self) {
        self.stop_capture.store(true, Ordering::SeqCst);
        self.abort.store(true, Ordering::SeqCst);
    }

    /// Live counters, one per camera, in config order.
    pub fn stats(&self) -> Vec<Arc<CameraStats>> {
        self.stats.clone()
    }

    /// Whether the delivery thread (the result sink) still runs. It ends only at
    /// [`Pipeline::stop`], or when the sink panicked: then nothing is delivered any more, and
    /// the owner must stop rather than carry on looking healthy.
    pub fn delivery_running(&self) -> bool {
        self.delivery.as_ref().is_some_and(|h| !h.is_finished())
    }

    /// What each worker is doing, in spawn order (`worker-<n>`). The owner's runtime check
    /// that no worker is stuck in its processor or gone: the pipeline itself carries on with
    /// the workers it has, and a stall of them all is what the systemd watchdog sees.
    /// An iterator, so that the owner's periodic check allocates nothing.
    pub fn worker_health(&self) -> impl Iterator<Item = WorkerHealth> + '_ {
        let now = crate::frame::monotonic_ns();
        // Before `stop` no worker ends: a capture thread whose source ended waits for the
        // stop, so the token channel stays open.
        self.workers
            .iter()
            .zip(self.activity.iter())
            .map(move |(h, a)| {
                if h.is_finished() {
                    WorkerHealth::Exited
                } else {
                    a.health(now)
                }
            })
    }

    /// Snapshots of all cameras' counters.
    pub fn snapshot(&self) -> Vec<StatsSnapshot> {
        self.stats.iter().map(|s| s.snapshot()).collect()
    }

    /// Stops capture, drains in-flight frames through the workers and the sink, and joins every
    /// thread. Whatever is still in flight when `deadline` runs out is dropped and counted
    /// `shutdown`; the accounting identity then holds exactly for every camera.
    pub fn stop(mut self, deadline: Duration) -> StopReport<S> {
        let end = Instant::now() + deadline;
        self.stop_capture.store(true, Ordering::SeqCst);
        // A thread that panicked (a bug outside the contained parts) may have died holding a
        // frame it had not counted yet: it is joined, but its share is settled by difference
        // below like a stuck thread's.
        let mut panicked = 0;
        let mut clean = join_all(&mut self.captures, end, &mut panicked);
        // Capture threads are gone: the token channel disconnects, workers drain and exit.
        clean &= join_all(&mut self.workers, end, &mut panicked);
        if !clean {
            self.abort.store(true, Ordering::SeqCst);
        }
        let mut sink = None;
        if let Some(h) = self.delivery.take() {
            // Past the deadline, give the aborted threads one poll period to notice.
            let d_end = if clean {
                end
            } else {
                Instant::now() + POLL * 2
            };
            if wait_finished(&h, d_end) {
                sink = joined(h);
            } else {
                self.abort.store(true, Ordering::SeqCst);
                if wait_finished(&h, Instant::now() + POLL * 2) {
                    sink = joined(h);
                } else {
                    clean = false;
                }
            }
        }
        if !clean {
            // Aborted threads get a moment to count what they hold as shutdown.
            self.abort.store(true, Ordering::SeqCst);
            let grace = Instant::now() + POLL * 2;
            join_all(&mut self.captures, grace, &mut panicked);
            join_all(&mut self.workers, grace, &mut panicked);
        }
        // Frames or results left in channels were captured but never delivered.
        for (i, rx) in self.frame_rx.iter().enumerate() {
            while rx.try_recv().is_ok() {
                self.stats[i].add_dropped(DropReason::Shutdown);
            }
        }
        while let Ok(d) = self.result_rx.try_recv() {
            self.stats[d.camera].add_dropped(DropReason::Shutdown);
        }
        let all_joined = self.captures.is_empty() && self.workers.is_empty() && sink.is_some();
        let all_joined_whole = all_joined && panicked == 0;
        let mut unjoined_in_flight = 0;
        if !all_joined_whole {
            // A thread is stuck (e.g. a processor that never returns): whatever it holds is, by
            // definition, in flight at shutdown.
            for s in &self.stats {
                let snap = s.snapshot();
                let accounted = snap.published + snap.dropped_total();
                if snap.captured > accounted {
                    let n = snap.captured - accounted;
                    s.add_dropped_n(DropReason::Shutdown, n);
                    unjoined_in_flight += n;
                }
            }
            if panicked > 0 && all_joined {
                warn!(
                    unjoined_in_flight,
                    panicked,
                    "capture pipeline threads panicked; any frames they held uncounted are counted shutdown"
                );
            } else if self.captures.is_empty() && self.workers.is_empty() {
                warn!(
                    unjoined_in_flight,
                    "the result sink was lost (its thread panicked or did not finish); the frames it held are counted shutdown"
                );
            } else {
                warn!(
                    unjoined_in_flight,
                    "capture pipeline threads did not finish within the stop deadline; the frames they held are counted shutdown"
                );
            }
        }
        for s in &self.stats {
            s.set_state(CameraState::Stopped);
        }
        let stats: Vec<StatsSnapshot> = self.stats.iter().map(|s| s.snapshot()).collect();
        for s in &stats {
            info!(camera = %s.id, "{s}");
        }
        StopReport {
            stats,
            sink,
            clean: clean && all_joined_whole,
            unjoined_in_flight,
        }
    }
}

/// Gives an empty channel's waiter list room for `waiters` threads parked on it at once, and
/// this thread its crossbeam blocking context, before frames flow: both are allocated the first
/// time they are needed, which could otherwise be long after warm-up (the first time a worker
/// finds a camera's outputs all in flight, or the fifth worker parks on the tokens).
///
/// Through a `Select` holding the receive `waiters` times, because a select registers every
/// operation before it looks at its deadline, so a zero timeout is enough and nothing depends
/// on timing. `recv_timeout` spins and yields before it registers and gives up at its
/// deadline: with a 2 ms wait, on a loaded host it timed out unregistered in 2 of 25 runs of
/// `tests/capture_alloc.rs` beside 8 busy loops, and the first real block then allocated
/// mid-stream (this way: 0 of 60).
fn warm_waiters<T>(rx: &Receiver<T>, waiters: usize) {
    debug_assert!(rx.is_empty(), "warmed before anything is sent");
    let mut select = Select::new();
    for _ in 0..waiters.max(1) {
        select.recv(rx);
    }
    if let Ok(op) = select.select_timeout(Duration::ZERO) {
        // Only a disconnected channel is ready here (nothing has been sent on it yet).
        let _ = op.recv(rx);
    }
}

/// Creates this thread's crossbeam blocking context (a thread-local allocated on first block),
/// so it is not allocated in the middle of steady-state capture.
fn warm_thread() {
    let (_tx, rx) = bounded::<()>(1);
    warm_waiters(&rx, 1);
}

fn wait_finished<T>(h: &JoinHandle<T>, end: Instant) -> bool {
    while !h.is_finished() {
        if Instant::now() >= end {
            return false;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    true
}

/// The thread's result, `None` when it panicked (its payload disposed of safely).
fn joined<T>(h: JoinHandle<T>) -> Option<T> {
    h.join().map_err(crate::dispose_of_panic).ok()
}

/// Joins the handles that finish before `end`; true when all did (unfinished ones stay).
/// Those that ended in a panic are added to `panicked`.
fn join_all(handles: &mut Vec<JoinHandle<()>>, end: Instant, panicked: &mut u64) -> bool {
    let mut pending = Vec::new();
    for h in handles.drain(..) {
        if wait_finished(&h, end) {
            if joined(h).is_none() {
                *panicked += 1;
                warn!("a capture pipeline thread panicked");
            }
        } else {
            pending.push(h);
        }
    }
    *handles = pending;
    handles.is_empty()
}

struct Capture {
    index: usize,
    spec: CameraSpec,
    source: Option<Box<dyn FrameSource>>,
    stats: Arc<CameraStats>,
    stop: Arc<AtomicBool>,
    frame_tx: Sender<FrameBuf>,
    frame_rx: Receiver<FrameBuf>,
    free_tx: Sender<FrameBuf>,
    free_rx: Receiver<FrameBuf>,
    token_tx: Sender<usize>,
    backoff: Backoff,
    /// An unpaced replay (a file read as fast as the pipeline takes it, not a camera): it waits
    /// for a free buffer and queue room instead of dropping its oldest frame, so `--once`
    /// sees every frame.
    waits_for_room: bool,
}

/// How long a source must stream before its loss counts as new (the reopen backoff starts
/// over) rather than as the same fault again.
const STABLE_STREAM: Duration = Duration::from_secs(10);

/// The wait between attempts to reopen a camera: `initial`, doubling after each failed
/// attempt (or each loss soon after an open) up to `max`, and back to `initial` once the
/// camera has streamed for [`STABLE_STREAM`]. Exponential so a camera that is gone for good
/// costs almost nothing; capped so one that comes back is found soon.
#[derive(Clone, Copy, Debug)]
struct Backoff {
    initial: Duration,
    max: Duration,
    next: Duration,
}

impl Backoff {
    fn new(initial: Duration, max: Duration) -> Backoff {
        Backoff {
            initial,
            max,
            next: initial,
        }
    }

    /// The wait before the next attempt (the one after it is twice as long, up to `max`).
    fn next_delay(&mut self) -> Duration {
        let d = self.next;
        self.next = (d * 2).min(self.max);
        d
    }

    fn reset(&mut self) {
        self.next = self.initial;
    }
}

impl Capture {
    fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Sleeps `d` in short slices; false when stop was requested meanwhile.
    fn sleep(&self, d: Duration) -> bool {
        let end = Instant::now() + d;
        loop {
            if self.stopping() {
                return false;
            }
            let now = Instant::now();
            if now >= end {
                return true;
            }
            std::thread::sleep((end - now).min(Duration::from_millis(10)));
        }
    }

    fn run(mut self) {
        let span = info_span!("capture", camera = %self.spec.id);
        let _enter = span.enter();
        warm_thread();
        // A panic in a backend (a driver binding's bug) must not end the camera for good while
        // its state still reads "up": the camera is marked down and reopened after the longest
        // backoff, and the frame buffer the panic took with it is replaced.
        let mut panics = 0u64;
        // The frame numbering survives reopening, after a loss or a panic alike.
        let mut sequence = 0u64;
        while let Err(payload) =
            panic::catch_unwind(AssertUnwindSafe(|| self.capture(&mut sequence)))
        {
            panics += 1;
            self.stats.add_panic();
            self.stats.set_state(CameraState::Down);
            let what = crate::dispose_of_panic(payload);
            error!(panics, panic = %what, "capture panicked (a backend bug): camera down, reopening");
            // Reopened from scratch: the driver object may be in any state after the panic
            // (a replay source keeps its place and its faults, each of which fires once).
            self.stop_source_caught();
            if !self.source.as_ref().is_some_and(|s| s.survives_panic()) {
                self.source = None;
            }
            let _ = self
                .free_tx
                .try_send(FrameBuf::new(self.spec.width, self.spec.height));
            if !self.sleep(self.backoff.max) {
                break;
            }
        }
        self.stop_source_caught();
        debug!("capture thread exits");
    }

    /// [`Capture::stop_source`], a panic in it contained (its payload disposed of safely).
    fn stop_source_caught(&mut self) {
        if let Err(payload) = panic::catch_unwind(AssertUnwindSafe(|| self.stop_source())) {
            let what = crate::dispose_of_panic(payload);
            error!(panic = %what, "stopping the source panicked (a backend bug)");
        }
    }

    /// The capture loop: opens the source (again after a loss, with backoff), captures into
    /// pooled buffers and queues them until stopped or the source ends.
    fn capture(&mut self, sequence: &mut u64) {
        self.backoff.reset();
        let mut streaming = false;
        // Since when the source has streamed: only a stream that lasted resets the backoff,
        // so a device that opens and fails at once (a flaky link) is retried ever less often.
        let mut streaming_since = Instant::now();
        let mut was_up = false;
        let mut spare: Option<FrameBuf> = None;
        let (w, h) = (self.spec.width, self.spec.height);
        'main: while !self.stopping() {
            if !streaming {
                match self.restart() {
                    Ok(()) => {
                        streaming = true;
                        if was_up || self.stats.state() == CameraState::Down {
                            self.stats.add_reconnect();
                            info!("camera reconnected");
                        } else {
                            debug!("camera streaming");
                        }
                        was_up = true;
                        self.stats.set_state(CameraState::Up);
                        streaming_since = Instant::now();
                    }
                    Err(e) => {
                        self.stats.add_open_failure();
                        let wait = self.backoff.next_delay();
                        if self.stats.state() != CameraState::Down {
                            warn!(
                                error = &e as &dyn std::error::Error,
                                "camera down, reopening with backoff"
                            );
                        } else {
                            debug!(
                                error = &e as &dyn std::error::Error,
                                backoff_ms = wait.as_millis() as u64,
                                "camera still down"
                            );
                        }
                        self.stats.set_state(CameraState::Down);
                        if !self.sleep(wait) {
                            break;
                        }
                        continue;
                    }
                }
            }
            let mut buf = match spare.take() {
                Some(b) => b,
                None => match self.acquire() {
                    Some(b) => b,
                    None => continue,
                },
            };
            // An unpaced replay takes its next frame only once the queue has room for it, so
            // the frame does not age (and go stale) waiting to be queued. Only this thread
            // queues this camera's frames, so the room stays.
            if self.waits_for_room && self.frame_tx.is_full() {
                std::thread::sleep(Duration::from_millis(1));
                spare = Some(buf);
                continue;
            }
            let r = match self.source.as_mut() {
                Some(source) => source.next_frame(self.spec.timeout, &mut buf),
                None => {
                    streaming = false;
                    spare = Some(buf);
                    continue;
                }
            };
            match r {
                Ok(None) => spare = Some(buf),
                Ok(Some(meta)) => {
                    // Never later than now: a source's clock cannot make a frame younger.
                    let now = crate::frame::monotonic_ns();
                    let mono = match meta.capture_monotonic_ns {
                        0 => now,
                        t => t.min(now),
                    };
                    self.count_superseded(meta.superseded, sequence, mono);
                    self.stats.add_captured(mono);
                    buf.meta = FrameMeta {
                        sequence: *sequence,
                        capture_monotonic_ns: mono,
                        stream: self.stats.reconnects(),
                        ..meta
                    };
                    *sequence += 1;
                    if buf.width != w || buf.height != h {
                        self.stats.add_dropped(DropReason::WrongSize);
                        // Said with both sizes, the first time and every 1000th: a camera
                        // whose every frame is the wrong size is a config mistake to fix.
                        let n = self.stats.dropped(DropReason::WrongSize);
                        if crate::report_due(n, 1) {
                            warn!(
                                width = buf.width,
                                height = buf.height,
                                configured_width = w,
                                configured_height = h,
                                dropped = n,
                                "frame of the wrong size dropped: the camera delivers {}x{}, the config says {w}x{h}",
                                buf.width,
                                buf.height
                            );
                        }
                        spare = Some(buf);
                    } else if !buf.is_well_formed() {
                        self.stats.add_dropped(DropReason::Corrupt);
                        trace!(bytes = buf.data.len(), "truncated frame dropped");
                        spare = Some(buf);
                    } else {
                        trace!(sequence = buf.meta.sequence, "frame captured");
                        self.send(buf);
                    }
                }
                Err(e) => {
                    spare = Some(buf);
                    self.count_superseded(e.superseded, sequence, crate::frame::monotonic_ns());
                    if let Some(reason) = e.kind.drop_reason() {
                        self.stats.add_captured(crate::frame::monotonic_ns());
                        *sequence += 1;
                        self.stats.add_dropped(reason);
                        trace!(error = &e as &dyn std::error::Error, "frame dropped");
                    } else if matches!(e.kind, CaptureErrorKind::EndOfStream) {
                        info!("camera source ended");
                        self.stop_source();
                        self.stats.set_state(CameraState::Ended);
                        while self.sleep(POLL) {}
                        break 'main;
                    } else {
                        warn!(
                            error = &e as &dyn std::error::Error,
                            "camera lost, reopening with backoff"
                        );
                        self.stats.set_state(CameraState::Down);
                        self.stop_source();
                        streaming = false;
                        if streaming_since.elapsed() >= STABLE_STREAM {
                            self.backoff.reset();
                        }
                        let wait = self.backoff.next_delay();
                        if !self.sleep(wait) {
                            break;
                        }
                    }
                }
            }
        }
        drop(spare);
    }

    /// Frames the source skipped in the driver's queue (before a frame or an error) were
    /// captured too: numbered and counted dropped `superseded`, never silently lost.
    fn count_superseded(&self, skipped: u32, sequence: &mut u64, mono: u64) {
        if skipped > 0 {
            let n = u64::from(skipped);
            self.stats.add_captured_n(n, mono);
            self.stats.add_dropped_n(DropReason::Superseded, n);
            *sequence += n;
        }
    }

    fn stop_source(&mut self) {
        if let Some(s) = self.source.as_mut() {
            if let Err(e) = s.stop() {
                debug!(
                    error = &e as &dyn std::error::Error,
                    "stopping camera failed"
                );
            }
        }
    }

    /// (Re)opens the source if needed and starts it.
    fn restart(&mut self) -> Result<(), CaptureError> {
        if self.source.is_none() {
            self.source = Some(open(
                &self.spec.id,
                self.spec.width,
                self.spec.height,
                &self.spec.source,
            )?);
        }
        let s = self.source.as_mut().expect("just opened");
        s.start()
    }

    /// A buffer from the pool; when the pool is empty, the oldest queued frame (dropped as
    /// queue_full); else waits for a worker to return one (`None` on timeout or stop).
    fn acquire(&self) -> Option<FrameBuf> {
        if let Ok(b) = self.free_rx.try_recv() {
            return Some(b);
        }
        if self.waits_for_room {
            return self.free_rx.recv_timeout(POLL).ok();
        }
        if let Ok(old) = self.frame_rx.try_recv() {
            self.stats.add_dropped(DropReason::QueueFull);
            return Some(old);
        }
        self.free_rx.recv_timeout(self.spec.timeout.min(POLL)).ok()
    }

    /// Queues a frame; when the queue is full, the oldest waiting frame is dropped (an unpaced
    /// replay waits for room instead; stopped meanwhile, its frame is dropped `shutdown`).
    fn send(&self, mut buf: FrameBuf) {
        if self.waits_for_room {
            loop {
                match self.frame_tx.send_timeout(buf, POLL) {
                    Ok(()) => {
                        let _ = self.token_tx.try_send(self.index);
                        return;
                    }
                    Err(SendTimeoutError::Timeout(b)) if self.stopping() => {
                        self.stats.add_dropped(DropReason::Shutdown);
                        let _ = self.free_tx.try_send(b);
                        return;
                    }
                    Err(SendTimeoutError::Timeout(b)) => buf = b,
                    Err(SendTimeoutError::Disconnected(_)) => {
                        unreachable!("the capture thread holds a receiver of its own queue")
                    }
                }
            }
        }
        loop {
            match self.frame_tx.try_send(buf) {
                Ok(()) => {
                    // Full token channel: it already holds a token for every queued frame.
                    let _ = self.token_tx.try_send(self.index);
                    return;
                }
                Err(TrySendError::Full(b)) => {
                    buf = b;
                    if let Ok(old) = self.frame_rx.try_recv() {
                        self.stats.add_dropped(DropReason::QueueFull);
                        let _ = self.free_tx.try_send(old);
                    }
                }
                Err(TrySendError::Disconnected(_)) => {
                    unreachable!("the capture thread holds a receiver of its own queue")
                }
            }
        }
    }
}

/// Takes a frame from the first camera, in turn from `start`, that has one: every camera is
/// tried once. A token only says that some frame is waiting, not whose: a token can outlive
/// its frame (a full queue dropped it, and the frame that took its place brought a token of its
/// own) while another camera's frame has none (a full token channel refused it). Served by the
/// token's camera, a camera whose queue is always full would fill the token channel with
/// tokens and starve the others whenever the workers fall behind (seen: 128 / 99 / 27 / 9
/// frames for four equal cameras on one worker); served in turn, each camera with a frame
/// waiting gets its share.
fn take_in_turn<T>(
    start: usize,
    n: usize,
    mut take: impl FnMut(usize) -> Option<T>,
) -> Option<(usize, T)> {
    (0..n)
        .map(|k| (start + k) % n)
        .find_map(|c| take(c).map(|f| (c, f)))
}

struct Worker<O> {
    stats: Vec<Arc<CameraStats>>,
    activity: Arc<[WorkerActivity]>,
    /// This worker's entry of `activity`.
    index: usize,
    abort: Arc<AtomicBool>,
    token_rx: Receiver<usize>,
    frame_rx: Vec<Receiver<FrameBuf>>,
    free_tx: Vec<Sender<FrameBuf>>,
    out_rx: Vec<Receiver<O>>,
    out_tx: Vec<Sender<O>>,
    result_tx: Sender<Done<O>>,
}

impl<O: Send + 'static> Worker<O> {
    fn run<P: FrameProcessor<Output = O>>(self, processor: &mut P) {
        warm_thread();
        let n = self.frame_rx.len();
        let mut next = 0;
        loop {
            match self.token_rx.recv_timeout(POLL) {
                Ok(_) => {}
                // Aborted (a stop past its deadline): do not wait for the token channel to
                // close, a capture thread stuck in a camera's open may hold it for good.
                Err(RecvTimeoutError::Timeout) if self.abort.load(Ordering::Relaxed) => break,
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => break,
            };
            // The oldest frame of the next camera in turn that has one.
            if let Some((c, f)) = take_in_turn(next, n, |c| self.frame_rx[c].try_recv().ok()) {
                next = (c + 1) % n;
                self.handle(processor, c, f);
            }
        }
        // Token channel closed (capture has stopped) or aborted: drain anything still queued
        // (counted `shutdown` when aborted).
        for c in 0..n {
            while let Ok(f) = self.frame_rx[c].try_recv() {
                self.handle(processor, c, f);
            }
        }
    }

    fn handle<P: FrameProcessor<Output = O>>(
        &self,
        processor: &mut P,
        cam: usize,
        frame: FrameBuf,
    ) {
        let stats = &self.stats[cam];
        let mut out = loop {
            if self.abort.load(Ordering::Relaxed) {
                stats.add_dropped(DropReason::Shutdown);
                let _ = self.free_tx[cam].try_send(frame);
                return;
            }
            match self.out_rx[cam].recv_timeout(POLL) {
                Ok(o) => break o,
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => {
                    stats.add_dropped(DropReason::Shutdown);
                    let _ = self.free_tx[cam].try_send(frame);
                    return;
                }
            }
        };
        // A panic in the processor (a bug, not bad input: that is an `Err`) costs this frame,
        // counted `processing`, not the worker: the output is discarded and every per-frame
        // state of a processor is rebuilt by its next call, so unwinding past it is sound.
        let activity = &self.activity[self.index];
        activity.enter(cam, frame.meta.sequence);
        let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            processor.process(cam, &frame, &mut out)
        }));
        activity.leave();
        let r = match caught {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => Err(ProcessFailure::Failed(e)),
            Err(payload) => Err(ProcessFailure::Panicked(crate::dispose_of_panic(payload))),
        };
        let meta = frame.meta;
        let _ = self.free_tx[cam].try_send(frame);
        match r {
            Ok(()) => {
                stats.add_processed();
                // Never full (one slot per output in existence), so this does not block.
                let done = Done {
                    camera: cam,
                    meta,
                    out,
                };
                let sent = match self.result_tx.try_send(done) {
                    Ok(()) => Ok(()),
                    Err(TrySendError::Full(d)) => {
                        self.result_tx.send(d).map_err(|e| e.into_inner())
                    }
                    Err(TrySendError::Disconnected(d)) => Err(d),
                };
                if let Err(d) = sent {
                    stats.add_dropped(DropReason::Shutdown);
                    let _ = self.out_tx[cam].try_send(d.out);
                }
            }
            Err(reason) => {
                stats.add_dropped(DropReason::Processing);
                let failed = stats.dropped(DropReason::Processing);
                if crate::report_due(failed, 3) {
                    warn!(camera = %stats.id, sequence = meta.sequence, failed, %reason, "frame processing failed (the first 3 and every 1000th are logged; all are counted)");
                } else {
                    debug!(camera = %stats.id, sequence = meta.sequence, %reason, "frame processing failed");
                }
                let _ = self.out_tx[cam].try_send(out);
            }
        }
    }
}

fn deliver_loop<S: ResultSink>(
    mut sink: S,
    stats: &[Arc<CameraStats>],
    abort: &AtomicBool,
    out_tx: &[Sender<S::Output>],
    result_rx: &Receiver<Done<S::Output>>,
) -> S {
    warm_thread();
    sink.started(stats);
    let mut last: Vec<Option<u64>> = vec![None; stats.len()];
    let mut next_tick = Instant::now();
    loop {
        let now = Instant::now();
        if now >= next_tick {
            sink.tick(crate::frame::monotonic_ns());
            next_tick = now + TICK;
        }
        match result_rx.recv_timeout(next_tick.saturating_duration_since(Instant::now())) {
            Ok(Done { camera, meta, out }) => {
                let s = &stats[camera];
                if abort.load(Ordering::Relaxed) {
                    s.add_dropped(DropReason::Shutdown);
                } else if last[camera].is_some_and(|l| meta.sequence <= l) {
                    s.add_dropped(DropReason::Late);
                    trace!(camera = %s.id, sequence = meta.sequence, "late result dropped");
                } else {
                    last[camera] = Some(meta.sequence);
                    let delivery = sink.deliver(camera, &meta, &out);
                    let done = crate::frame::monotonic_ns();
                    s.record_latency_ns(done.saturating_sub(meta.capture_monotonic_ns));
                    match delivery {
                        Delivery::Published => s.add_published(),
                        Delivery::NotPublished => s.add_dropped(DropReason::NotPublished),
                        Delivery::Stale => s.add_dropped(DropReason::Stale),
                        Delivery::AfterStop => s.add_dropped(DropReason::Shutdown),
                    }
                }
                let _ = out_tx[camera].try_send(out);
            }
            // Aborted, and nothing arrived for a tick: what was in flight is counted; a worker
            // stuck in its processor must not keep this thread (and the sink) from the stop.
            Err(RecvTimeoutError::Timeout) if abort.load(Ordering::Relaxed) => break,
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
    }
    sink.tick(crate::frame::monotonic_ns());
    sink
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Waits until `done` holds, with a watchdog, so a regression fails rather than hangs.
    /// An unpaced, not looping replay of the raw file `f`.
    fn file_replay(f: &tempfile::NamedTempFile) -> SourceConfig {
        SourceConfig::Replay(ReplayConfig {
            raw: Some(f.path().to_owned()),
            looping: false,
            ..Default::default()
        })
    }

    /// One 8x4 camera `a` of `src`.
    fn one_camera(src: SourceConfig, workers: usize, queue_depth: usize) -> PipelineConfig {
        PipelineConfig {
            cameras: vec![CameraSpec::new("a", 8, 4, src)],
            workers,
            queue_depth,
            ..Default::default()
        }
    }

    fn wait_for(done: impl Fn() -> bool) {
        let end = Instant::now() + Duration::from_secs(60);
        while !done() {
            assert!(Instant::now() < end, "watchdog: still waiting after 60 s");
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    use crate::capture::replay::ReplayConfig;

    #[test]
    fn a_worker_tries_every_camera_once_in_turn_from_its_start() {
        for n in 1..=5 {
            for start in 0..n {
                let mut tried = Vec::new();
                let got = take_in_turn(start, n, |c| {
                    tried.push(c);
                    None::<()>
                });
                assert!(got.is_none());
                let want: Vec<usize> = (0..n).map(|k| (start + k) % n).collect();
                assert_eq!(tried, want, "{n} cameras from {start}");
                // The only camera with a frame is found wherever it is.
                for holder in 0..n {
                    let got = take_in_turn(start, n, |c| (c == holder).then_some(c * 10));
                    assert_eq!(got, Some((holder, holder * 10)));
                }
            }
        }
    }

    /// A source that opens and is lost again at its next frame, four times: each reopen waits
    /// twice as long as the one before (100 + 200 + 400 + 800 ms), where a backoff reset at
    /// every successful open would wait 100 ms each time.
    #[test]
    fn a_source_lost_right_after_each_reopen_is_retried_ever_less_often() {
        use crate::capture::replay::{Fault, FaultKind};
        let f = raw(8, 4, 8);
        let faults = (2..6)
            .map(|n| Fault {
                at_frame: Some(n),
                at_ms: None,
                kind: FaultKind::Disconnect { down_for_ms: 0 },
            })
            .collect();
        let src = SourceConfig::Replay(ReplayConfig {
            raw: Some(f.path().to_owned()),
            looping: false,
            faults,
            ..Default::default()
        });
        let cfg = PipelineConfig {
            cameras: vec![CameraSpec::new("a", 8, 4, src)],
            workers: 1,
            queue_depth: 16,
            reopen_backoff_initial: Duration::from_millis(100),
            reopen_backoff_max: Duration::from_secs(5),
            ..Default::default()
        };
        let t0 = Instant::now();
        let p = Pipeline::start(cfg, |_| Sum, Collect::default()).unwrap();
        wait_for(|| p.stats()[0].state() == CameraState::Ended);
        let took = t0.elapsed();
        let r = p.stop(Duration::from_secs(5));
        let s = &r.stats[0];
        assert_eq!(s.reconnects, 4, "{s}");
        assert!(s.accounted(), "{s}");
        // Sleeps are never shorter than asked, so this holds on any host.
        assert!(
            took >= Duration::from_millis(1500),
            "four quick losses reopened within {took:?}: the backoff did not grow"
        );
    }

    #[test]
    fn reopen_waits_double_from_initial_up_to_max_and_start_over_once_streaming() {
        let ms = Duration::from_millis;
        let mut b = Backoff::new(ms(10), ms(45));
        let waits: Vec<Duration> = (0..5).map(|_| b.next_delay()).collect();
        assert_eq!(waits, [ms(10), ms(20), ms(40), ms(45), ms(45)]);
        b.reset();
        assert_eq!((b.next_delay(), b.next_delay()), (ms(10), ms(20)));
    }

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

    #[derive(Default)]
    struct Collect {
        got: Vec<(usize, u64, u64)>,
        ticks: u64,
    }
    impl ResultSink for Collect {
        type Output = u64;
        fn deliver(&mut self, c: usize, m: &FrameMeta, out: &u64) -> Delivery {
            self.got.push((c, m.sequence, *out));
            Delivery::Published
        }
        fn tick(&mut self, _now: u64) {
            self.ticks += 1;
        }
    }

    fn raw(w: usize, h: usize, n: usize) -> tempfile::NamedTempFile {
        let f = tempfile::NamedTempFile::new().unwrap();
        let bytes: Vec<u8> = (0..w * h * 3 * n)
            .map(|i| (i / (w * h * 3)) as u8 + 1)
            .collect();
        std::fs::write(f.path(), bytes).unwrap();
        f
    }

    #[test]
    fn a_finite_replay_is_delivered_in_order_and_fully_accounted() {
        let f = raw(8, 4, 5);
        let src = SourceConfig::Replay(ReplayConfig {
            raw: Some(f.path().to_owned()),
            looping: false,
            ..Default::default()
        });
        let cfg = PipelineConfig {
            cameras: vec![
                CameraSpec::new("a", 8, 4, src.clone()),
                CameraSpec::new("b", 8, 4, src),
            ],
            workers: 2,
            queue_depth: 8,
            ..Default::default()
        };
        let p = Pipeline::start(cfg, |_| Sum, Collect::default()).unwrap();
        let stats = p.stats();
        wait_for(|| stats.iter().all(|s| s.state() == CameraState::Ended));
        let r = p.stop(Duration::from_secs(5));
        assert!(r.clean);
        let sink = r.sink.unwrap();
        for (i, s) in r.stats.iter().enumerate() {
            assert!(s.accounted(), "{s}");
            assert_eq!(s.captured, 5);
            let seqs: Vec<u64> = sink.got.iter().filter(|g| g.0 == i).map(|g| g.1).collect();
            assert!(seqs.windows(2).all(|w| w[0] < w[1]), "{seqs:?}");
            assert_eq!(seqs.len() as u64, s.published);
        }
        // Each delivered sum is that frame's constant value times its byte count.
        for &(_, seq, sum) in &sink.got {
            assert_eq!(sum, (seq + 1) * 8 * 4 * 3);
        }
        assert!(sink.ticks > 0);
    }

    /// [`Sum`], 2 ms a frame.
    struct SlowSum;
    impl FrameProcessor for SlowSum {
        type Output = u64;
        type Error = std::convert::Infallible;
        fn new_output(&self, _camera: usize) -> u64 {
            0
        }
        fn process(&mut self, c: usize, f: &FrameBuf, out: &mut u64) -> Result<(), Self::Error> {
            std::thread::sleep(Duration::from_millis(2));
            Sum.process(c, f, out)
        }
    }

    #[test]
    fn an_unpaced_replay_waits_for_the_workers_instead_of_dropping_frames() {
        let f = raw(8, 4, 30);
        let cfg = one_camera(file_replay(&f), 1, 1);
        let p = Pipeline::start(cfg, |_| SlowSum, Collect::default()).unwrap();
        let stats = p.stats();
        wait_for(|| stats[0].state() == CameraState::Ended && stats[0].accounted());
        let r = p.stop(Duration::from_secs(5));
        let s = &r.stats[0];
        // A file read as fast as the pipeline takes it: every frame, none dropped queue_full.
        assert_eq!((s.captured, s.published), (30, 30), "{s}");
        let seqs: Vec<u64> = r.sink.unwrap().got.iter().map(|g| g.1).collect();
        assert_eq!(seqs, (0..30).collect::<Vec<u64>>());
    }

    /// Frames a source skipped in its driver queue (replay's `backlog` fault, as the FireWire
    /// and GigE backends do when the capture thread falls behind) are captured, numbered and
    /// dropped `superseded`: the delivered frame keeps the sequence of its own position.
    /// Unpaced, and paced at 4 fps, slower than the 100 ms a `next_frame` call waits: the
    /// skip happens in one call and the frame comes in a later one, so the count must carry.
    /// And with the newest frame damaged (paced, so the skip and the damaged frame come in
    /// different calls): the skipped ones are counted with the error.
    #[test]
    fn frames_skipped_in_the_driver_queue_are_numbered_and_counted_superseded() {
        for (fps, corrupt_newest) in [(None, false), (Some(4.0), false), (Some(4.0), true)] {
            skipped_frames_are_counted(fps, corrupt_newest);
        }
    }

    fn skipped_frames_are_counted(fps: Option<f64>, corrupt_newest: bool) {
        use crate::capture::replay::{Fault, FaultKind};
        let f = raw(8, 4, 12);
        let mut faults = vec![Fault {
            at_frame: Some(3),
            at_ms: None,
            kind: FaultKind::Backlog { frames: 4 },
        }];
        if corrupt_newest {
            faults.push(Fault {
                at_frame: Some(7),
                at_ms: None,
                kind: FaultKind::Corrupt {},
            });
        }
        let src = SourceConfig::Replay(ReplayConfig {
            raw: Some(f.path().to_owned()),
            looping: false,
            fps,
            faults,
            ..Default::default()
        });
        let cfg = PipelineConfig {
            cameras: vec![CameraSpec::new("a", 8, 4, src)],
            workers: 1,
            queue_depth: 16,
            ..Default::default()
        };
        let p = Pipeline::start(cfg, |_| Sum, Collect::default()).unwrap();
        wait_for(|| p.stats()[0].state() == CameraState::Ended);
        let r = p.stop(Duration::from_secs(5));
        let s = &r.stats[0];
        assert!(s.accounted(), "{fps:?}: {s}");
        assert_eq!(s.captured, 12, "{fps:?}: {s}");
        assert_eq!(s.dropped(DropReason::Superseded), 4, "{fps:?}: {s}");
        let corrupt = u64::from(corrupt_newest);
        assert_eq!(s.dropped(DropReason::Corrupt), corrupt, "{fps:?}: {s}");
        assert_eq!(s.published, 8 - corrupt, "{fps:?}: {s}");
        let sink = r.sink.unwrap();
        let seqs: Vec<u64> = sink.got.iter().map(|g| g.1).collect();
        let want: &[u64] = if corrupt_newest {
            &[0, 1, 2, 8, 9, 10, 11]
        } else {
            &[0, 1, 2, 7, 8, 9, 10, 11]
        };
        assert_eq!(seqs, want, "{fps:?}");
        // and each is the frame of that position (frame k holds the value k + 1)
        for &(_, seq, sum) in &sink.got {
            assert_eq!(sum, (seq + 1) * 8 * 4 * 3, "{fps:?}: frame {seq}");
        }
    }

    /// Panics on the frame whose bytes are all 3 (sequence 2 of [`raw`]); with `true`, with a
    /// payload whose drop panics too.
    struct PanicsOnThree(bool);
    /// A panic payload that panics when dropped.
    struct PanicsWhenDropped;
    impl Drop for PanicsWhenDropped {
        fn drop(&mut self) {
            panic!("a panic payload's drop panicked");
        }
    }
    impl FrameProcessor for PanicsOnThree {
        type Output = u64;
        type Error = std::convert::Infallible;
        fn new_output(&self, _camera: usize) -> u64 {
            0
        }
        fn process(&mut self, c: usize, f: &FrameBuf, out: &mut u64) -> Result<(), Self::Error> {
            if f.data[0] == 3 {
                if self.0 {
                    std::panic::panic_any(PanicsWhenDropped);
                }
                panic!("a bug in a frame processor");
            }
            Sum.process(c, f, out)
        }
    }

    #[test]
    fn a_panicking_processor_costs_its_frame_counted_processing_not_the_worker() {
        panicking_processor_costs_its_frame(false);
    }

    #[test]
    fn a_panic_whose_payload_panics_when_dropped_does_not_end_the_worker() {
        panicking_processor_costs_its_frame(true);
    }

    fn panicking_processor_costs_its_frame(payload_panics_on_drop: bool) {
        let f = raw(8, 4, 5);
        let cfg = one_camera(file_replay(&f), 1, 8);
        let p = Pipeline::start(
            cfg,
            |_| PanicsOnThree(payload_panics_on_drop),
            Collect::default(),
        )
        .unwrap();
        let stats = p.stats();
        wait_for(|| stats[0].state() == CameraState::Ended);
        let r = p.stop(Duration::from_secs(5));
        assert!(r.clean);
        let s = &r.stats[0];
        assert!(s.accounted(), "{s}");
        assert_eq!(s.captured, 5);
        assert_eq!(s.dropped(DropReason::Processing), 1, "{s}");
        assert_eq!(s.published, 4, "{s}");
        // The one worker lived on: the frames after the panic were delivered.
        let seqs: Vec<u64> = r.sink.unwrap().got.iter().map(|g| g.1).collect();
        assert_eq!(seqs, vec![0, 1, 3, 4]);
    }

    /// A processing error whose drop panics: a bug outside the processor's containment,
    /// which ends the worker thread that handles it.
    #[derive(Debug)]
    struct DropPanics;
    impl std::fmt::Display for DropPanics {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("a failure whose drop panics")
        }
    }
    impl std::error::Error for DropPanics {}
    impl Drop for DropPanics {
        fn drop(&mut self) {
            panic!("a processing error's drop panicked");
        }
    }
    /// Fails the frame whose bytes are all 3 (sequence 2 of [`raw`]) with a [`DropPanics`].
    struct FailsOnThree;
    impl FrameProcessor for FailsOnThree {
        type Output = u64;
        type Error = DropPanics;
        fn new_output(&self, _camera: usize) -> u64 {
            0
        }
        fn process(&mut self, c: usize, f: &FrameBuf, out: &mut u64) -> Result<(), DropPanics> {
            if f.data[0] == 3 {
                return Err(DropPanics);
            }
            Sum.process(c, f, out).map_err(|never| match never {})
        }
    }

    #[test]
    fn a_worker_that_dies_in_a_panic_makes_the_stop_unclean_and_loses_no_frame_uncounted() {
        let f = raw(8, 4, 5);
        let cfg = one_camera(file_replay(&f), 1, 8);
        let p = Pipeline::start(cfg, |_| FailsOnThree, Collect::default()).unwrap();
        wait_for(|| p.worker_health().eq([WorkerHealth::Exited]));
        let r = p.stop(Duration::from_secs(5));
        assert!(!r.clean, "a worker died: the stop is not clean");
        let s = &r.stats[0];
        assert!(s.accounted(), "{s}");
        // Frames 0 and 1 went out; frame 2 was counted before its error's drop killed the
        // worker; whatever was captured after it had no worker left and is counted shutdown.
        assert_eq!(s.published, 2, "{s}");
        assert_eq!(s.dropped(DropReason::Processing), 1, "{s}");
        assert_eq!(s.dropped(DropReason::Shutdown), s.captured - 3, "{s}");
        assert_eq!(
            r.unjoined_in_flight, 0,
            "every frame was counted one by one"
        );
        let seqs: Vec<u64> = r.sink.unwrap().got.iter().map(|g| g.1).collect();
        assert_eq!(seqs, vec![0, 1]);
    }

    /// Holds the frame of `sequence` in its processor until `release` says.
    struct HoldsFrame {
        sequence: u64,
        release: Receiver<()>,
    }
    impl FrameProcessor for HoldsFrame {
        type Output = u64;
        type Error = std::convert::Infallible;
        fn new_output(&self, _camera: usize) -> u64 {
            0
        }
        fn process(&mut self, c: usize, f: &FrameBuf, out: &mut u64) -> Result<(), Self::Error> {
            if f.meta.sequence == self.sequence {
                let _ = self.release.recv();
            }
            Sum.process(c, f, out)
        }
    }

    #[test]
    fn worker_health_names_the_frame_a_worker_is_held_on_and_how_long() {
        let (a, b) = (raw(8, 4, 6), raw(8, 4, 6));
        let cfg = PipelineConfig {
            cameras: vec![
                CameraSpec::new("a", 8, 4, file_replay(&a)),
                CameraSpec::new("b", 8, 4, file_replay(&b)),
            ],
            workers: 2,
            queue_depth: 8,
            ..Default::default()
        };
        let (release_tx, release_rx) = bounded::<()>(2);
        let p = Pipeline::start(
            cfg,
            |_| HoldsFrame {
                sequence: 3,
                release: release_rx.clone(),
            },
            Collect::default(),
        )
        .unwrap();
        let held = |p: &Pipeline<Collect>| {
            p.worker_health()
                .filter_map(|h| match h {
                    WorkerHealth::Processing {
                        camera,
                        sequence: 3,
                        busy,
                    } => Some((camera, busy)),
                    _ => None,
                })
                .collect::<Vec<_>>()
        };
        // Both workers end up holding a frame 3, one of each camera.
        wait_for(|| held(&p).len() == 2);
        std::thread::sleep(Duration::from_millis(30));
        let mut now = held(&p);
        now.sort();
        let health: Vec<WorkerHealth> = p.worker_health().collect();
        assert_eq!(now.len(), 2, "{health:?}");
        assert_eq!((now[0].0, now[1].0), (0, 1));
        assert!(now
            .iter()
            .all(|(_, busy)| *busy >= Duration::from_millis(30)));
        release_tx.send(()).unwrap();
        release_tx.send(()).unwrap();
        let stats = p.stats();
        wait_for(|| stats.iter().all(|s| s.state() == CameraState::Ended));
        wait_for(|| stats.iter().all(|s| s.snapshot().accounted()));
        // Out of the processor, and still running once every source has ended (they end at
        // the stop).
        wait_for(|| {
            p.worker_health()
                .eq([WorkerHealth::Idle, WorkerHealth::Idle])
        });
        let r = p.stop(Duration::from_secs(5));
        assert!(r.clean);
        // Every frame went through a processor (a held one may then be late behind the
        // next, which the other worker delivered first).
        assert!(
            r.stats.iter().all(|s| s.processed == 6 && s.accounted()),
            "{:?}",
            r.stats
        );
    }

    #[test]
    fn duplicate_camera_ids_and_zero_workers_are_config_errors() {
        let src = SourceConfig::Replay(ReplayConfig::default());
        let cfg = PipelineConfig {
            cameras: vec![
                CameraSpec::new("a", 8, 4, src.clone()),
                CameraSpec::new("a", 8, 4, src),
            ],
            workers: 1,
            ..Default::default()
        };
        let e = Pipeline::start(cfg.clone(), |_| Sum, Collect::default())
            .err()
            .unwrap();
        assert!(e.to_string().contains("cameras"), "{e}");
        let e = Pipeline::start(
            PipelineConfig { workers: 0, ..cfg },
            |_| Sum,
            Collect::default(),
        )
        .err()
        .unwrap();
        assert!(e.to_string().contains("workers"), "{e}");
    }

    #[test]
    fn a_bad_source_config_fails_start_naming_the_camera() {
        let cfg = PipelineConfig {
            cameras: vec![CameraSpec::new(
                "left",
                8,
                4,
                SourceConfig::Replay(ReplayConfig::default()),
            )],
            workers: 1,
            ..Default::default()
        };
        let e = Pipeline::start(cfg, |_| Sum, Collect::default())
            .err()
            .unwrap();
        let PipelineError::Source { source } = e else {
            panic!("{e}")
        };
        assert_eq!(source.camera, "left");
    }
}

#[cfg(test)]
mod delivery_tests {
    use super::*;

    struct Seqs(Vec<u64>);
    impl ResultSink for Seqs {
        type Output = ();
        fn deliver(&mut self, _c: usize, m: &FrameMeta, _o: &()) -> Delivery {
            self.0.push(m.sequence);
            match m.sequence {
                5 => Delivery::NotPublished,
                3 => Delivery::Stale,
                _ => Delivery::Published,
            }
        }
    }

    #[test]
    fn a_result_older_than_one_delivered_is_dropped_as_late_never_delivered() {
        let stats = vec![Arc::new(CameraStats::new("c"))];
        let (otx, orx) = bounded::<()>(8);
        let (rtx, rrx) = bounded(8);
        for s in [1u64, 0, 3, 2, 5, 4] {
            let meta = FrameMeta {
                sequence: s,
                ..Default::default()
            };
            rtx.send(Done {
                camera: 0,
                meta,
                out: (),
            })
            .unwrap();
        }
        drop(rtx);
        let abort = AtomicBool::new(false);
        let sink = deliver_loop(Seqs(Vec::new()), &stats, &abort, &[otx], &rrx);
        assert_eq!(sink.0, vec![1, 3, 5]);
        let s = stats[0].snapshot();
        assert_eq!(s.dropped(DropReason::Late), 3);
        assert_eq!(s.dropped(DropReason::NotPublished), 1);
        assert_eq!(s.dropped(DropReason::Stale), 1);
        assert_eq!(s.published, 1);
        // Every output went back to the pool.
        assert_eq!(orx.len(), 6);
    }
}

//! The publishing end of the pipeline and the fail-safe: per-camera masks, the fused 360°
//! freespace, staleness, READY/WATCHDOG, and the last STOPPING message.
//!
//! It runs on the pipeline's delivery thread, which hands it results in capture order per
//! camera ([`ResultSink::deliver`]) and calls [`ResultSink::tick`] every 5 ms even when no frame
//! arrives. Keeping all of this on one thread means no locks on the per-frame path and one
//! clock for every staleness decision.
//!
//! Fail-safe rules (the safety rule: missing, late, stale or failed data never reads as free):
//! - A camera is **fresh** while its newest delivered result was captured no longer than its
//!   `timeout` ago (CLOCK_MONOTONIC capture stamp vs. now). Only fresh cameras are passed to
//!   [`fuse`]; the others are `None`, so their sector becomes UNKNOWN (NaN range).
//! - The freespace is fused and published on every delivered result and, without results, at
//!   least at `rate_hz` from `tick`, so a stalled camera's sector turns UNKNOWN within its timeout
//!   plus one tick even when every camera stalls.
//! - Freespace flags: `DEGRADED | CAMERA_DOWN` when any camera is not fresh (stalled, lost,
//!   never delivered), plus `STALE` when none is; `camera_mask` has the bits of the fresh
//!   cameras, and the header's capture time is the oldest fresh camera's (so every known bin
//!   is at most as old as the message says). A camera that turns stale also gets one mask
//!   flagged `STALE | CAMERA_DOWN` with every cell "not grass", repeated once a second while
//!   it stays stale; so does a camera that has not delivered a result within its timeout of
//!   the start (its header's capture time 0: no data), not only from the ready timeout on.
//! - A result already older than its camera's timeout when it reaches the sink (workers
//!   behind) is never published as OK: its mask goes out flagged `STALE` with every cell "not
//!   grass", and the pipeline counts the frame dropped as `stale`. So does a result of a
//!   stream that ended (its camera lost, or reconnected, since the frame was captured:
//!   [`FrameMeta::stream`]), flagged `STALE | CAMERA_DOWN`: a frame that waited in the workers
//!   through a loss is not the camera's view, whatever its age.
//! - `WATCHDOG=1` only after a fresh result of a streaming camera was actually published (see
//!   [`Watchdog`]; the last frames of a finite replay that ended do not count): when every
//!   camera stalls, pings stop and systemd restarts the service.
//! - `READY=1` once every camera delivered a result or was declared down (capture reports it
//!   Down, or its source ended with none of its frames left in the workers, or `ready_timeout`
//!   passed without a frame); neither READY=1 nor WATCHDOG=1 after STOPPING=1
//!   ([`SinkControl::notify_unless_stopping`]).
//! - Shutdown: once [`SinkControl::stop_requested`] is set, the next tick publishes a last
//!   freespace and a last mask per camera flagged `STOPPING` (masks all "not grass"), sets
//!   [`SinkControl::stopping_published`], and publishes nothing afterwards (results delivered
//!   later are refused and counted by the pipeline as `shutdown`, with the frames the stop
//!   leaves in flight).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use tracing::{info, warn};

use super::notify::{Notifier, Watchdog};
use super::processor::{FrameResult, StageTimes};
use crate::capture::{CameraState, CameraStats, Delivery, FrameMeta, ResultSink};
use crate::frame::monotonic_ns;
use crate::geometry::{fuse, BinSpec, PolarScan};
use crate::latency::Histogram;
use crate::msg::{self, bin_kind, flags};
use crate::publish::Publisher;
use crate::vision::BlockGrid;

/// Shared between the sink (delivery thread) and the daemon's main thread.
#[derive(Debug, Default)]
pub struct SinkControl {
    /// Main → sink: publish the STOPPING messages now.
    pub stop_requested: AtomicBool,
    /// Sink → main: the STOPPING messages are out.
    pub stopping_published: AtomicBool,
    /// Main → sink: forget the latency recorded so far (end of warm-up).
    pub reset_latency: AtomicBool,
    /// Sink → main: READY=1 was sent.
    pub ready: AtomicBool,
    /// Freespace messages published.
    pub freespace_published: AtomicU64,
    /// Times any camera turned stale (all cameras).
    pub stale_episodes: AtomicU64,
    /// Latest freespace summary (updated at most every 100 ms).
    pub summary: Mutex<FreespaceSummary>,
    /// True once main said STOPPING=1 to systemd. The sink sends READY=1 and WATCHDOG=1 only
    /// while holding this lock and seeing `false`, and main sets it and sends STOPPING=1 under
    /// the same lock: the flag alone left a window of microseconds in which a ping decided
    /// before the flag was sent after STOPPING=1.
    stopping_announced: Mutex<bool>,
}

impl SinkControl {
    /// Runs `notify` (a READY=1 or WATCHDOG=1) unless STOPPING=1 was announced, and keeps
    /// [`SinkControl::announce_stopping`] waiting until it returns. Returns whether it ran.
    pub fn notify_unless_stopping<T>(&self, notify: impl FnOnce() -> T) -> Option<T> {
        let announced = self
            .stopping_announced
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        (!*announced).then(notify)
    }

    /// Sets [`SinkControl::stop_requested`] and runs `announce` (STOPPING=1) under the lock
    /// that [`SinkControl::notify_unless_stopping`] holds: nothing the sink notifies can follow it.
    pub fn announce_stopping(&self, announce: impl FnOnce()) {
        let mut announced = self
            .stopping_announced
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        self.stop_requested.store(true, Ordering::SeqCst);
        *announced = true;
        announce();
    }
}

/// A few numbers about the latest fused freespace, for log lines.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FreespaceSummary {
    pub obstacle_bins: usize,
    pub view_limit_bins: usize,
    pub unknown_bins: usize,
    /// Nearest obstacle: (range m, bearing deg).
    pub nearest_obstacle: Option<(f32, f32)>,
    pub fresh_cameras: usize,
    pub cameras: usize,
    pub flags: u32,
}

impl FreespaceSummary {
    fn of(scan: &PolarScan, bins: &BinSpec, fresh: usize, cameras: usize, flags: u32) -> Self {
        let mut s = FreespaceSummary {
            fresh_cameras: fresh,
            cameras,
            flags,
            ..Default::default()
        };
        for (i, &k) in scan.kinds.iter().enumerate() {
            match k {
                bin_kind::OBSTACLE => {
                    s.obstacle_bins += 1;
                    let r = scan.ranges[i];
                    if s.nearest_obstacle.is_none_or(|(best, _)| r < best) {
                        s.nearest_obstacle = Some((r, bins.centre(i).to_degrees() as f32));
                    }
                }
                bin_kind::VIEW_LIMIT => s.view_limit_bins += 1,
                _ => s.unknown_bins += 1,
            }
        }
        s
    }
}

/// At most one "camera stale" WARN per camera per this interval (the rest are counted).
const STALE_LOG_INTERVAL_NS: u64 = 5_000_000_000;
/// How often `tick` hands new subscribers their history ([`Publisher::update_connections`]).
const CONNECTIONS_PERIOD_NS: u64 = 100_000_000;

/// Static facts about one camera the sink needs.
#[derive(Clone, Debug)]
pub struct SinkCamera {
    pub id: String,
    pub timeout_ns: u64,
    pub grid: BlockGrid,
    /// The vote of this camera's model above which a cell is grass (published in its masks).
    pub vote_threshold: f64,
}

impl SinkCamera {
    /// [`Self::vote_threshold`] in the mask's 0-255 vote units.
    fn vote_threshold_u8(&self) -> u32 {
        (self.vote_threshold.clamp(0.0, 1.0) * 255.0).round() as u32
    }
}

struct CamState {
    cfg: SinkCamera,
    scan: PolarScan,
    have: bool,
    /// `scan` was captured from the stream the camera was still streaming when it was
    /// delivered, and the camera has not stopped streaming or reconnected since
    /// (`reconnects_at` is the scan's stream, [`FrameMeta::stream`]): a scan from before a
    /// loss never counts again, however soon the camera is back, even when the loss fell
    /// between two refreshes or the scan reached the sink only after the reconnect.
    current: bool,
    reconnects_at: u64,
    fresh: bool,
    capture_mono: u64,
    capture_real: u64,
    last_stale_mask_ns: u64,
    declared_down: bool,
    /// Times this camera turned stale.
    stale_episodes: u64,
    last_stale_log_ns: u64,
    /// The last stale episode was logged (so its end is logged too).
    stale_logged: bool,
    /// Results that arrived older than the timeout, and when that was last logged.
    stale_results: u64,
    last_too_old_log_ns: u64,
    /// Results that arrived after the stream they came from ended, and when that was last
    /// logged.
    lost_results: u64,
    last_lost_log_ns: u64,
}

/// Why a result is published as a blank stale mask rather than as what it saw.
#[derive(Clone, Copy, Debug)]
enum StaleResult {
    /// Older than its camera's timeout on arrival (workers behind on an overloaded machine):
    /// what it saw may have changed. The camera itself is fine, so the mask is only STALE.
    TooOld { age_ns: u64 },
    /// Its camera was lost or reconnected after it was captured: what the camera sees now is
    /// not known, so the mask is `STALE | CAMERA_DOWN` and the scan never counts again.
    Lost,
}

/// See the module docs.
pub struct DaemonSink {
    publisher: Publisher,
    cams: Vec<CamState>,
    bins: BinSpec,
    fused: PolarScan,
    notifier: Notifier,
    watchdog: Watchdog,
    control: Arc<SinkControl>,
    stages: Arc<StageTimes>,
    stats: Vec<Arc<CameraStats>>,
    start_ns: u64,
    ready_timeout_ns: u64,
    freespace_period_ns: u64,
    last_freespace_ns: u64,
    last_summary_ns: u64,
    last_connections_ns: u64,
    stopped: bool,
    publish_errors: u64,
    /// Capture → published latency of every published mask.
    pub latency: Histogram,
}

impl DaemonSink {
    /// A sink publishing through `publisher` for `cameras` (config order).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        publisher: Publisher,
        cameras: Vec<SinkCamera>,
        bins: BinSpec,
        rate_hz: f64,
        ready_timeout_ns: u64,
        notifier: Notifier,
        control: Arc<SinkControl>,
        stages: Arc<StageTimes>,
    ) -> Self {
        let watchdog = Watchdog::new(notifier.watchdog_interval());
        let cams = cameras
            .into_iter()
            .map(|cfg| CamState {
                cfg,
                scan: PolarScan::new(&bins),
                have: false,
                current: false,
                reconnects_at: 0,
                fresh: false,
                capture_mono: 0,
                capture_real: 0,
                last_stale_mask_ns: 0,
                declared_down: false,
                stale_episodes: 0,
                last_stale_log_ns: 0,
                stale_logged: false,
                stale_results: 0,
                last_too_old_log_ns: 0,
                lost_results: 0,
                last_lost_log_ns: 0,
            })
            .collect();
        Self {
            publisher,
            cams,
            bins,
            fused: PolarScan::new(&bins),
            notifier,
            watchdog,
            control,
            stages,
            stats: Vec::new(),
            start_ns: monotonic_ns(),
            ready_timeout_ns,
            freespace_period_ns: (1e9 / rate_hz.max(0.001)) as u64,
            last_freespace_ns: 0,
            last_summary_ns: 0,
            last_connections_ns: 0,
            stopped: false,
            publish_errors: 0,
            latency: Histogram::new(),
        }
    }

    /// Fuses the newest scan of every camera that ever delivered one, fresh or not (for the
    /// end-of-run picture of `--out`, which shows what each camera saw last).
    pub fn fuse_latest(&self, out: &mut PolarScan) {
        let mut refs: [Option<&PolarScan>; msg::MAX_CAMERAS] = [None; msg::MAX_CAMERAS];
        for (i, c) in self.cams.iter().enumerate() {
            refs[i] = c.have.then_some(&c.scan);
        }
        fuse(&refs[..self.cams.len()], out);
    }

    /// iceoryx2 publish failures so far.
    pub fn publish_errors(&self) -> u64 {
        self.publish_errors
    }

    fn publish_failed(&mut self, what: &str, e: &(dyn std::error::Error + 'static)) {
        self.publish_errors += 1;
        if crate::report_due(self.publish_errors, 3) {
            warn!(
                error = e,
                count = self.publish_errors,
                "publishing {what} failed"
            );
        }
    }

    /// Re-evaluates freshness at `now`; returns whether any camera changed state.
    fn refresh(&mut self, now: u64) -> bool {
        let mut changed = false;
        for (i, c) in self.cams.iter_mut().enumerate() {
            // A camera known to be lost, ended or stopped is not current however recent its
            // last result: its sector goes UNKNOWN now, not a timeout later.
            let state = self.stats.get(i).map(|s| s.state());
            let streaming = state.is_none_or(|s| s == CameraState::Up);
            let reconnected = self
                .stats
                .get(i)
                .is_some_and(|s| s.reconnects() != c.reconnects_at);
            if !streaming || reconnected {
                c.current = false;
            }
            let fresh = c.have
                && c.current
                && streaming
                && now.saturating_sub(c.capture_mono) <= c.cfg.timeout_ns;
            if fresh == c.fresh {
                continue;
            }
            changed = true;
            c.fresh = fresh;
            if fresh {
                c.last_stale_mask_ns = 0;
                if c.stale_logged {
                    c.stale_logged = false;
                    info!(camera = %c.cfg.id, "camera fresh again: its sector is known");
                }
            } else if c.have {
                // The decision above is made every time; the log is rate-limited so a camera
                // hovering around its timeout (an overloaded machine) cannot flood the journal.
                c.stale_episodes += 1;
                self.control.stale_episodes.fetch_add(1, Ordering::Relaxed);
                if now.saturating_sub(c.last_stale_log_ns) >= STALE_LOG_INTERVAL_NS {
                    if streaming {
                        warn!(
                            camera = %c.cfg.id,
                            state = ?state,
                            timeout_ms = c.cfg.timeout_ns / 1_000_000,
                            episodes = c.stale_episodes,
                            "camera stale: no result within its timeout, its sector is UNKNOWN"
                        );
                    } else {
                        warn!(
                            camera = %c.cfg.id,
                            state = ?state,
                            episodes = c.stale_episodes,
                            "camera not streaming: its sector is UNKNOWN"
                        );
                    }
                    c.last_stale_log_ns = now;
                    c.stale_logged = true;
                }
            }
        }
        changed
    }

    /// Fuses the fresh cameras and publishes the freespace with `extra` flags; whether it went
    /// out.
    fn publish_freespace(&mut self, now: u64, extra: u32) -> bool {
        let t0 = monotonic_ns();
        // Freshness judged again at the instant the message is stamped with: a camera that
        // passed its timeout since `now` (a preempted sink) is not fresh in it, and none in it
        // is older than its timeout at the message's own publish time.
        let stamp = crate::frame::now_ns();
        self.refresh(stamp.0);
        let n = self.cams.len();
        let mut refs: [Option<&PolarScan>; msg::MAX_CAMERAS] = [None; msg::MAX_CAMERAS];
        let mut mask = 0u32;
        let mut fresh = 0usize;
        // The header carries the oldest fresh camera's capture time: a controller that judges
        // the message by its age then never uses a sector older than that. Without a fresh
        // camera (all UNKNOWN, STALE) it is the newest capture of any camera, for the record.
        let (mut cap_mono, mut cap_real) = (u64::MAX, 0u64);
        let (mut any_mono, mut any_real) = (0u64, 0u64);
        // The last message holds no camera: nothing will update it, so no bin in it may read
        // as seen (it carried the latest fused bins, which `listen` showed as free range).
        let stopping = extra & flags::STOPPING != 0;
        for (i, c) in self.cams.iter().enumerate() {
            if c.capture_mono > any_mono {
                (any_mono, any_real) = (c.capture_mono, c.capture_real);
            }
            if c.fresh && !stopping {
                refs[i] = Some(&c.scan);
                mask |= 1 << i;
                fresh += 1;
                if c.capture_mono < cap_mono {
                    (cap_mono, cap_real) = (c.capture_mono, c.capture_real);
                }
            }
        }
        fuse(&refs[..n], &mut self.fused);
        let mut fl = extra;
        if fresh < n {
            fl |= flags::DEGRADED | flags::CAMERA_DOWN;
        }
        if fresh == 0 {
            fl |= flags::STALE;
            (cap_mono, cap_real) = (any_mono, any_real);
        }
        let fused = &self.fused;
        let bins = self.bins;
        let r = self.publisher.publish_freespace_at(Some(stamp), |f| {
            f.header.flags = fl;
            f.header.camera_mask = mask;
            f.header.capture_monotonic_ns = cap_mono;
            f.header.capture_realtime_ns = cap_real;
            f.angle_min = bins.angle_min;
            f.angle_increment = bins.increment;
            f.camera_count = n as u32;
            fused.write_to(f);
        });
        let sent = match r {
            Ok(_) => {
                self.control
                    .freespace_published
                    .fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(e) => {
                self.publish_failed("freespace", &e);
                false
            }
        };
        self.last_freespace_ns = now;
        if now.saturating_sub(self.last_summary_ns) >= 100_000_000 || extra & flags::STOPPING != 0 {
            self.last_summary_ns = now;
            let s = FreespaceSummary::of(&self.fused, &self.bins, fresh, n, fl);
            if let Ok(mut g) = self.control.summary.try_lock() {
                *g = s;
            }
        }
        self.stages
            .publish_ns
            .fetch_add(monotonic_ns() - t0, Ordering::Relaxed);
        sent
    }

    /// A result that must not read as the camera's current view, published as a mask with
    /// no grass so a controller reading masks sees it at once (not at the next once-a-second
    /// down mask); the frame is counted stale and the watchdog is not fed.
    fn deliver_stale(
        &mut self,
        camera: usize,
        meta: &FrameMeta,
        why: StaleResult,
        now: u64,
    ) -> Delivery {
        let c = &mut self.cams[camera];
        let mask_flags = match why {
            StaleResult::TooOld { age_ns } => {
                // The camera works (its results are late): it counts as delivering for READY.
                c.have = true;
                c.capture_mono = meta.capture_monotonic_ns;
                c.capture_real = meta.capture_realtime_ns;
                c.stale_results += 1;
                if now.saturating_sub(c.last_too_old_log_ns) >= STALE_LOG_INTERVAL_NS {
                    c.last_too_old_log_ns = now;
                    warn!(
                        camera = %c.cfg.id,
                        age_ms = age_ns / 1_000_000,
                        timeout_ms = c.cfg.timeout_ns / 1_000_000,
                        results = c.stale_results,
                        "result older than the camera's timeout on arrival: published as a STALE mask, counted stale"
                    );
                }
                flags::STALE
            }
            StaleResult::Lost => {
                // A camera whose only results came from a stream that ended has not delivered
                // (READY waits for it, or declares it down).
                c.current = false;
                c.lost_results += 1;
                if now.saturating_sub(c.last_lost_log_ns) >= STALE_LOG_INTERVAL_NS {
                    c.last_lost_log_ns = now;
                    warn!(
                        camera = %c.cfg.id,
                        sequence = meta.sequence,
                        results = c.lost_results,
                        "result of a camera lost or reconnected since its capture: published as a STALE mask, counted stale"
                    );
                }
                c.last_stale_mask_ns = now;
                flags::STALE | flags::CAMERA_DOWN
            }
        };
        self.publish_blank_mask(camera, mask_flags);
        self.refresh(now);
        let _ = self.publish_freespace(now, 0);
        self.check_ready(now);
        Delivery::Stale
    }

    /// A mask with every cell "not grass" (votes 0) and `fl` flags, for a stale or stopping
    /// camera.
    fn publish_blank_mask(&mut self, camera: usize, fl: u32) {
        let c = &self.cams[camera];
        let grid = c.cfg.grid;
        let (mono, real) = (c.capture_mono, c.capture_real);
        let thr = c.cfg.vote_threshold_u8();
        let r = self.publisher.publish_mask(camera, |m| {
            m.header.flags = fl;
            m.header.camera_mask = 0;
            m.header.capture_monotonic_ns = mono;
            m.header.capture_realtime_ns = real;
            fill_grid(m, &grid, thr);
            // votes and grass stay zero: nothing is verified grass
        });
        if let Err(e) = r {
            self.publish_failed("mask", &e);
        }
    }

    fn check_ready(&mut self, now: u64) {
        if self.control.ready.load(Ordering::Relaxed)
            || self.control.stop_requested.load(Ordering::SeqCst)
        {
            return;
        }
        let timed_out = now.saturating_sub(self.start_ns) >= self.ready_timeout_ns;
        let mut all = true;
        for (i, c) in self.cams.iter_mut().enumerate() {
            if c.have || c.declared_down {
                continue;
            }
            // An ended source whose frames are still in the workers is not down yet: its
            // result may be on its way (a one-image replay under `--once`).
            let down = self.stats.get(i).is_some_and(|s| match s.state() {
                CameraState::Down => true,
                CameraState::Ended => s.accounted(),
                _ => false,
            });
            if down || timed_out {
                c.declared_down = true;
                let (captured, dropped) = self
                    .stats
                    .get(i)
                    .map_or((0, 0), |s| (s.captured(), s.snapshot().dropped_total()));
                warn!(
                    camera = %c.cfg.id,
                    captured,
                    dropped,
                    "camera declared down at startup (no result yet: {captured} frames captured, {dropped} dropped); its sector is UNKNOWN until it delivers"
                );
            } else {
                all = false;
            }
        }
        if all {
            let up = self.cams.iter().filter(|c| c.have).count();
            info!(
                cameras_up = up,
                cameras = self.cams.len(),
                "ready: every camera delivered a frame or was declared down (READY=1)"
            );
            let notifier = &self.notifier;
            if self
                .control
                .notify_unless_stopping(|| notifier.ready())
                .is_some()
            {
                self.control.ready.store(true, Ordering::Relaxed);
            }
        }
    }

    fn publish_stopping(&mut self, now: u64) {
        for i in 0..self.cams.len() {
            self.publish_blank_mask(i, flags::STOPPING | flags::STALE);
        }
        self.refresh(now);
        let _ = self.publish_freespace(now, flags::STOPPING);
        self.stopped = true;
        self.control
            .stopping_published
            .store(true, Ordering::SeqCst);
        info!("published the last freespace and masks flagged STOPPING");
    }
}

fn fill_grid(m: &mut msg::Mask, grid: &BlockGrid, thr: u32) {
    m.image_width = grid.width as u32;
    m.image_height = grid.height as u32;
    m.block = grid.block as u32;
    m.stride = grid.stride as u32;
    m.cols = grid.cols as u32;
    m.rows = grid.rows as u32;
    m.vote_threshold = thr;
}

impl ResultSink for DaemonSink {
    type Output = FrameResult;

    fn started(&mut self, stats: &[Arc<CameraStats>]) {
        self.stats = stats.to_vec();
        self.start_ns = monotonic_ns();
    }

    fn deliver(&mut self, camera: usize, meta: &FrameMeta, out: &FrameResult) -> Delivery {
        if self.stopped {
            return Delivery::AfterStop;
        }
        if camera >= self.cams.len() {
            return Delivery::NotPublished;
        }
        let t0 = monotonic_ns();
        // A frame still in flight when its camera was lost is delivered while it is down, or
        // after it reconnected: its stream has ended, so it is not published as the camera's
        // current view. (A finite source that ended delivers its last frames as they are; its
        // sector goes UNKNOWN all the same, as it no longer streams.)
        // The state first (Acquire): a reconnect is counted before the state says Up.
        let state = self.stats.get(camera).map(|s| (s.state(), s.reconnects()));
        if state.is_some_and(|(st, stream)| {
            !matches!(st, CameraState::Up | CameraState::Ended) || stream != meta.stream
        }) {
            return self.deliver_stale(camera, meta, StaleResult::Lost, t0);
        }
        let streaming = state.is_none_or(|(st, _)| st == CameraState::Up);
        {
            let c = &mut self.cams[camera];
            c.scan.copy_from(&out.scan);
            c.have = true;
            c.current = streaming;
            c.reconnects_at = meta.stream;
            c.capture_mono = meta.capture_monotonic_ns;
            c.capture_real = meta.capture_realtime_ns;
        }
        let grid = out.seg.grid;
        let thr = self.cams[camera].cfg.vote_threshold_u8();
        let seg = &out.seg;
        let (mono, real) = (meta.capture_monotonic_ns, meta.capture_realtime_ns);
        // Too old? Judged at the mask's own publish time, which it is stamped with (the sink
        // may have been preempted since the result arrived): an OK mask is never older than
        // its camera's timeout when it goes out. After the lost check: a result both too old
        // and of a lost stream says CAMERA_DOWN.
        let stamp = msg::now_ns();
        let age_ns = stamp.0.saturating_sub(mono);
        if age_ns > self.cams[camera].cfg.timeout_ns {
            return self.deliver_stale(camera, meta, StaleResult::TooOld { age_ns }, stamp.0);
        }
        let r = self.publisher.publish_mask_at(camera, Some(stamp), |m| {
            m.header.flags = flags::OK;
            m.header.camera_mask = 1 << camera;
            m.header.capture_monotonic_ns = mono;
            m.header.capture_realtime_ns = real;
            fill_grid(m, &grid, thr);
            let n = grid.len().min(msg::MAX_CELLS);
            for i in 0..n {
                m.votes[i] = seg.vote_u8(i);
                m.grass[i] = seg.grass[i] as u8;
            }
        });
        let published = match r {
            Ok(_) => true,
            Err(e) => {
                self.publish_failed("mask", &e);
                false
            }
        };
        if published && !out.rgb.is_empty() {
            let header = msg::FrameHeader {
                header: msg::Header {
                    capture_monotonic_ns: mono,
                    capture_realtime_ns: real,
                    camera_mask: 1 << camera,
                    ..msg::Header::new()
                },
                width: out.width as u32,
                height: out.height as u32,
                stride: (out.width * 3) as u32,
                format: msg::pixel_format::RGB8,
                ..Default::default()
            };
            if let Err(e) = self.publisher.publish_frame(camera, header, &out.rgb) {
                self.publish_failed("frame", &e);
            }
        }
        self.stages
            .publish_ns
            .fetch_add(monotonic_ns() - t0, Ordering::Relaxed);
        let now = monotonic_ns();
        self.refresh(now);
        let freespace_sent = self.publish_freespace(now, 0);
        self.check_ready(now);
        if !published {
            return Delivery::NotPublished;
        }
        self.stages.published.fetch_add(1, Ordering::Relaxed);
        self.latency.record(monotonic_ns().saturating_sub(mono));
        // Fresh results of streaming cameras really flow, mask and freespace: this (and only this) feeds the
        // systemd watchdog, from READY=1 on (systemd's watchdog applies to a started service).
        // A daemon whose freespace cannot be published is not healthy, whatever its masks do.
        // Nothing after STOPPING=1 (`SinkControl::notify_unless_stopping`).
        // The last results of a finite source that ended are published, but it no longer
        // streams: they do not vouch for the daemon.
        if freespace_sent && streaming && self.control.ready.load(Ordering::Relaxed) {
            let (watchdog, notifier) = (&mut self.watchdog, &self.notifier);
            self.control
                .notify_unless_stopping(|| watchdog.on_published(now, notifier));
        }
        Delivery::Published
    }

    fn tick(&mut self, now_mono_ns: u64) {
        if self.stopped {
            return;
        }
        // The pipeline's clock and ours are both CLOCK_MONOTONIC; take ours for consistency.
        let now = monotonic_ns().max(now_mono_ns);
        if self.control.stop_requested.load(Ordering::SeqCst) {
            self.publish_stopping(now);
            return;
        }
        if self.control.reset_latency.swap(false, Ordering::Relaxed) {
            self.latency.clear();
        }
        if now.saturating_sub(self.last_connections_ns) >= CONNECTIONS_PERIOD_NS {
            // A controller that subscribes while a camera is down still gets that camera's
            // latest mask now, not at its next once-a-second STALE mask.
            self.last_connections_ns = now;
            if let Err(e) = self.publisher.update_connections() {
                self.publish_failed("connection update", &e);
            }
        }
        let changed = self.refresh(now);
        let since_start = now.saturating_sub(self.start_ns);
        for i in 0..self.cams.len() {
            let c = &self.cams[i];
            // A camera that has not delivered within its timeout since the start is as
            // stale as one that stopped delivering: its mask subscribers hear so now, not
            // at the ready timeout (seconds later) or never.
            let silent = c.have || c.declared_down || since_start >= c.cfg.timeout_ns;
            if !c.fresh && silent && now.saturating_sub(c.last_stale_mask_ns) >= 1_000_000_000 {
                self.cams[i].last_stale_mask_ns = now;
                self.publish_blank_mask(i, flags::STALE | flags::CAMERA_DOWN);
            }
        }
        // Ticks come every `TICK`: with half a tick of slack, a period that is not a whole
        // number of ticks is met early rather than a tick late ("at least this often").
        let slack = crate::capture::pipeline::TICK.as_nanos() as u64 / 2;
        if changed || now.saturating_sub(self.last_freespace_ns) + slack >= self.freespace_period_ns
        {
            let _ = self.publish_freespace(now, 0);
        }
        self.check_ready(now);
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use iceoryx2::prelude::ipc;

    use super::*;
    use crate::msg::{Freespace, Mask};
    use crate::publish::subscribe::{self, Subscription};
    use crate::publish::PublishConfig;
    use crate::vision::Segmentation;

    /// Long enough that a loaded test machine never makes a fresh result stale.
    const TIMEOUT_NS: u64 = 1_000_000_000;

    #[test]
    fn a_notification_decided_before_stopping_is_sent_before_it_and_none_after() {
        let control = Arc::new(SinkControl::default());
        let sent = Arc::new(Mutex::new(Vec::<&str>::new()));
        let (inside_tx, inside_rx) = std::sync::mpsc::channel();
        let pinger = {
            let (control, sent) = (control.clone(), sent.clone());
            std::thread::spawn(move || {
                control.notify_unless_stopping(|| {
                    inside_tx.send(()).unwrap();
                    // Main announces STOPPING while this ping is on its way.
                    std::thread::sleep(Duration::from_millis(50));
                    sent.lock().unwrap().push("WATCHDOG=1");
                })
            })
        };
        inside_rx.recv().unwrap();
        control.announce_stopping(|| sent.lock().unwrap().push("STOPPING=1"));
        assert!(pinger.join().unwrap().is_some());
        assert!(control.stop_requested.load(Ordering::SeqCst));
        assert_eq!(
            control.notify_unless_stopping(|| sent.lock().unwrap().push("READY=1")),
            None
        );
        assert_eq!(*sent.lock().unwrap(), ["WATCHDOG=1", "STOPPING=1"]);
    }
    /// The bin the camera's scan sees as free.
    const SEEN_BIN: usize = 360;

    struct Subscribers {
        mask: Subscription<ipc::Service, Mask>,
        freespace: Subscription<ipc::Service, Freespace>,
        /// The subscribers' node: kept alive with them.
        _node: iceoryx2::node::Node<ipc::Service>,
    }

    fn prefix(tag: &str) -> String {
        format!("grassd-sink-test-{tag}-{}", std::process::id())
    }

    /// A real publisher and subscribers (iceoryx2, this process) around one camera's sink,
    /// and a result whose every cell is grass and whose scan sees bin [`SEEN_BIN`] free.
    fn sink_and_subscribers(tag: &str) -> (DaemonSink, Subscribers, FrameResult) {
        sink_at_rate(tag, 50.0)
    }

    fn sink_at_rate(tag: &str, rate_hz: f64) -> (DaemonSink, Subscribers, FrameResult) {
        sink_notifying(tag, rate_hz, Notifier::disabled())
    }

    fn sink_notifying(
        tag: &str,
        rate_hz: f64,
        notifier: Notifier,
    ) -> (DaemonSink, Subscribers, FrameResult) {
        let prefix = prefix(tag);
        let cfg = PublishConfig {
            service_prefix: prefix.clone(),
            ..PublishConfig::default()
        };
        let publisher = Publisher::new(&format!("{prefix}-node"), &["cam".to_string()], &cfg)
            .expect("publisher");
        let grid = BlockGrid::new(64, 62, 31, 31).unwrap();
        let bins = BinSpec::default();
        let sink = DaemonSink::new(
            publisher,
            vec![SinkCamera {
                id: "cam".into(),
                timeout_ns: TIMEOUT_NS,
                grid,
                vote_threshold: 0.5,
            }],
            bins,
            rate_hz,
            5_000_000_000,
            notifier,
            Arc::new(SinkControl::default()),
            Arc::new(StageTimes::default()),
        );
        let node = subscribe::node::<ipc::Service>(&format!("{prefix}-sub")).unwrap();
        let mut mask = Subscription::new(&msg::service::mask_in(&prefix, "cam")).unwrap();
        let mut freespace = Subscription::new(&msg::service::freespace_in(&prefix)).unwrap();
        assert!(mask.connect(&node).unwrap() && freespace.connect(&node).unwrap());
        let mut seg = Segmentation::new(grid);
        seg.votes.fill(1.0);
        seg.grass.fill(true); // every cell grass: what a stale mask must not pass on
        let mut scan = PolarScan::new(&bins);
        scan.kinds[SEEN_BIN] = bin_kind::VIEW_LIMIT;
        scan.ranges[SEEN_BIN] = 2.0;
        scan.near_limits[SEEN_BIN] = 0.5;
        let result = FrameResult {
            seg,
            scan,
            rgb: Vec::new(),
            width: 64,
            height: 62,
        };
        let subs = Subscribers {
            mask,
            freespace,
            _node: node,
        };
        (sink, subs, result)
    }

    fn meta_captured_ago(ago_ns: u64) -> FrameMeta {
        let (mono, real) = crate::frame::now_ns();
        FrameMeta {
            capture_monotonic_ns: mono.saturating_sub(ago_ns),
            capture_realtime_ns: real.saturating_sub(ago_ns),
            ..Default::default()
        }
    }

    /// The newest freespace message published so far.
    fn latest_freespace(subs: &mut Subscribers) -> (u32, u8, f32) {
        let mut latest = None;
        while let Some(sample) = subs.freespace.receive().unwrap() {
            latest = Some((
                sample.header.flags,
                sample.kinds[SEEN_BIN],
                sample.ranges[SEEN_BIN],
            ));
        }
        latest.expect("a freespace message was published")
    }

    #[test]
    fn a_result_older_than_the_timeout_on_arrival_goes_out_stale_with_no_grass() {
        let (mut sink, mut subs, result) = sink_and_subscribers("old");
        let delivery = sink.deliver(0, &meta_captured_ago(2 * TIMEOUT_NS), &result);
        assert_eq!(delivery, Delivery::Stale);
        let sample = subs.mask.receive().unwrap().expect("a mask was published");
        assert_eq!(sample.header.flags & flags::STALE, flags::STALE);
        assert_eq!(sample.header.camera_mask, 0);
        assert_eq!((sample.cols, sample.rows), (2, 2));
        assert!(
            sample.grass[..4].iter().all(|&g| g == 0),
            "no grass in a stale mask"
        );
        // Its free bin stays UNKNOWN in the freespace, flagged as coming from no fresh camera.
        let (fl, kind, range) = latest_freespace(&mut subs);
        assert_eq!(kind, bin_kind::UNKNOWN);
        assert!(range.is_nan());
        assert_eq!(fl & flags::STALE, flags::STALE);
        assert_eq!(
            sink.latency.count(),
            0,
            "a stale result is not a published one"
        );
    }

    /// Results that reach the sink right at their timeout: whichever side of it each falls,
    /// no mask goes out OK stamped later than its timeout after capture (judged at arrival
    /// and stamped after the copy, a preempted sink sent such masks).
    #[test]
    fn no_mask_goes_out_ok_stamped_later_than_its_timeout_after_capture() {
        let (mut sink, mut subs, result) = sink_and_subscribers("edge");
        let (mut ok, mut stale) = (0, 0);
        for k in 0..500u64 {
            // From 20 µs before the timeout to just past it, as the result is made.
            let meta = meta_captured_ago(TIMEOUT_NS - 20_000 + k * 40);
            let delivery = sink.deliver(0, &meta, &result);
            while let Some(m) = subs.mask.receive().unwrap() {
                let age = m.header.publish_monotonic_ns - m.header.capture_monotonic_ns;
                if m.header.flags == flags::OK {
                    ok += 1;
                    assert!(
                        age <= TIMEOUT_NS,
                        "OK mask {age} ns after capture ({delivery:?})"
                    );
                } else {
                    stale += 1;
                    assert!(m.grass[..4].iter().all(|&g| g == 0));
                }
            }
        }
        assert!(ok + stale >= 500, "{ok} ok, {stale} stale");
    }

    /// The last results of a finite source that ended go out as they are, but only a
    /// streaming camera's result vouches for the daemon to systemd's watchdog.
    #[test]
    fn only_a_streaming_cameras_result_feeds_the_watchdog() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify.sock");
        let server = std::os::unix::net::UnixDatagram::bind(&path).unwrap();
        server
            .set_read_timeout(Some(Duration::from_millis(300)))
            .unwrap();
        let notifier = Notifier::from_parts(Some(path.as_os_str()), Some("2000000"), None, 1);
        let (mut sink, _subs, result) = sink_notifying("wd", 50.0, notifier);
        let stats = vec![Arc::new(CameraStats::new("cam"))];
        stats[0].set_state(CameraState::Ended);
        sink.started(&stats);
        sink.control.ready.store(true, Ordering::Relaxed);
        let mut buf = [0u8; 256];
        assert_eq!(
            sink.deliver(0, &meta_captured_ago(0), &result),
            Delivery::Published
        );
        let sent = server.recv(&mut buf).map(|n| buf[..n].to_vec());
        assert!(sent.is_err(), "an ended source pinged: {sent:?}");
        stats[0].set_state(CameraState::Up);
        assert_eq!(
            sink.deliver(0, &meta_captured_ago(0), &result),
            Delivery::Published
        );
        let n = server
            .recv(&mut buf)
            .expect("a streaming camera's result pings");
        assert_eq!(&buf[..n], b"WATCHDOG=1\n");
    }

    #[test]
    fn a_fresh_result_goes_out_ok_with_its_grass_and_its_free_bin() {
        let (mut sink, mut subs, result) = sink_and_subscribers("fresh");
        let delivery = sink.deliver(0, &meta_captured_ago(0), &result);
        assert_eq!(delivery, Delivery::Published);
        let sample = subs.mask.receive().unwrap().expect("a mask was published");
        assert_eq!(sample.header.flags, flags::OK);
        assert_eq!(sample.header.camera_mask, 1);
        assert!(sample.grass[..4].iter().all(|&g| g == 1));
        assert_eq!(
            latest_freespace(&mut subs),
            (flags::OK, bin_kind::VIEW_LIMIT, 2.0)
        );
        assert_eq!(sink.latency.count(), 1);
    }

    /// `rate-hz` is a floor: at 150 Hz (a period of 6.7 ms, not a whole number of 5 ms
    /// ticks) the freespace goes out at least 150 times a second of ticks, where waiting for
    /// the whole period at each tick gave one every other tick (100 Hz).
    #[test]
    fn the_freespace_goes_out_at_least_at_its_rate_between_ticks() {
        let (mut sink, mut subs, _) = sink_at_rate("rate", 150.0);
        let tick = crate::capture::pipeline::TICK.as_nanos() as u64;
        let t0 = monotonic_ns();
        let mut sequences = std::collections::BTreeSet::new();
        let ticks = 40;
        for k in 1..=ticks {
            sink.tick(t0 + k * tick);
            while let Some(sample) = subs.freespace.receive().unwrap() {
                sequences.insert(sample.header.sequence);
            }
        }
        let span_s = (ticks * tick) as f64 / 1e9;
        let want = (150.0 * span_s) as usize;
        assert!(
            sequences.len() >= want,
            "{} freespace messages in {span_s} s of ticks, want at least {want}",
            sequences.len()
        );
    }

    #[test]
    fn a_camera_that_passes_its_timeout_before_the_freespace_is_stamped_is_not_in_it() {
        let (mut sink, mut subs, result) = sink_and_subscribers("stamp");
        // Fresh on arrival, 5 ms before its timeout ...
        let meta = meta_captured_ago(TIMEOUT_NS - 5_000_000);
        assert_eq!(sink.deliver(0, &meta, &result), Delivery::Published);
        let judged_at = monotonic_ns();
        // ... and past it by the time a (preempted) sink publishes what it judged earlier.
        std::thread::sleep(std::time::Duration::from_millis(20));
        assert!(sink.publish_freespace(judged_at, 0));
        let mut newest = None;
        while let Some(sample) = subs.freespace.receive().unwrap() {
            let h = sample.header;
            if h.camera_mask & 1 != 0 {
                let age = h.publish_monotonic_ns - meta.capture_monotonic_ns;
                assert!(age <= TIMEOUT_NS, "claims the camera at {age} ns old");
            }
            newest = Some((h.camera_mask, h.flags, sample.kinds[SEEN_BIN]));
        }
        let (mask, fl, kind) = newest.expect("a freespace message was published");
        assert_eq!(
            mask, 0,
            "the camera is past its timeout at the message's publish time"
        );
        assert_eq!(fl & flags::STALE, flags::STALE);
        assert_eq!(kind, bin_kind::UNKNOWN);
    }

    /// A camera lost and back within its timeout: the scan from before the loss does not count
    /// again once it streams; its next result does.
    #[test]
    fn a_result_from_before_a_camera_was_lost_goes_out_as_a_down_mask_and_never_counts_again() {
        let (mut sink, mut subs, result) = sink_and_subscribers("back");
        let stats = vec![Arc::new(CameraStats::new("cam"))];
        stats[0].set_state(CameraState::Up);
        sink.started(&stats);
        assert_eq!(
            sink.deliver(0, &meta_captured_ago(0), &result),
            Delivery::Published
        );
        assert_eq!(latest_freespace(&mut subs).1, bin_kind::VIEW_LIMIT);
        stats[0].set_state(CameraState::Down);
        assert!(sink.publish_freespace(monotonic_ns(), 0));
        assert_eq!(latest_freespace(&mut subs).1, bin_kind::UNKNOWN);
        // Reconnected, well within the timeout of that result, no new frame yet.
        stats[0].set_state(CameraState::Up);
        assert!(sink.publish_freespace(monotonic_ns(), 0));
        assert_eq!(latest_freespace(&mut subs).1, bin_kind::UNKNOWN);
        assert_eq!(
            sink.deliver(0, &meta_captured_ago(0), &result),
            Delivery::Published
        );
        assert_eq!(latest_freespace(&mut subs).1, bin_kind::VIEW_LIMIT);
        // A frame still in flight when the camera was lost, delivered while it is down, goes
        // out as a down mask with no grass (counted stale), and does not count once the camera
        // is back either.
        stats[0].set_state(CameraState::Down);
        assert!(sink.publish_freespace(monotonic_ns(), 0));
        while subs.mask.receive().unwrap().is_some() {}
        assert_eq!(
            sink.deliver(0, &meta_captured_ago(0), &result),
            Delivery::Stale
        );
        let down = flags::STALE | flags::CAMERA_DOWN;
        let mask = subs.mask.receive().unwrap().expect("a down mask");
        assert_eq!(mask.header.flags & down, down);
        assert!(mask.grass[..4].iter().all(|&g| g == 0));
        drop(mask);
        // One older than the timeout as well: said down, not merely late.
        assert_eq!(
            sink.deliver(0, &meta_captured_ago(2 * TIMEOUT_NS), &result),
            Delivery::Stale
        );
        let mask = subs.mask.receive().unwrap().expect("a down mask");
        assert_eq!(mask.header.flags & down, down);
        drop(mask);
        stats[0].add_reconnect();
        stats[0].set_state(CameraState::Up);
        assert!(sink.publish_freespace(monotonic_ns(), 0));
        assert_eq!(latest_freespace(&mut subs).1, bin_kind::UNKNOWN);
        // A frame of the stream before the reconnect that reaches the sink after it (it
        // waited in the workers): the same.
        assert_eq!(
            sink.deliver(0, &meta_captured_ago(0), &result),
            Delivery::Stale
        );
        let mask = subs.mask.receive().unwrap().expect("a down mask");
        assert_eq!(mask.header.flags & down, down);
        drop(mask);
        assert_eq!(latest_freespace(&mut subs).1, bin_kind::UNKNOWN);
        // The new stream's frames count.
        let new_stream = FrameMeta {
            stream: 1,
            ..meta_captured_ago(0)
        };
        assert_eq!(sink.deliver(0, &new_stream, &result), Delivery::Published);
        assert_eq!(latest_freespace(&mut subs).1, bin_kind::VIEW_LIMIT);
        // Lost and back between two looks (the reconnect counted, the state Up again).
        stats[0].add_reconnect();
        assert!(sink.publish_freespace(monotonic_ns(), 0));
        assert_eq!(latest_freespace(&mut subs).1, bin_kind::UNKNOWN);
    }

    #[test]
    fn the_last_freespace_holds_no_camera_and_no_seen_bin() {
        let (mut sink, mut subs, result) = sink_and_subscribers("last");
        assert_eq!(
            sink.deliver(0, &meta_captured_ago(0), &result),
            Delivery::Published
        );
        assert_eq!(latest_freespace(&mut subs).1, bin_kind::VIEW_LIMIT);
        // Stopped with the camera still fresh: the last message must not carry its bins.
        sink.control.announce_stopping(|| {});
        sink.tick(monotonic_ns());
        let (fl, kind, _) = latest_freespace(&mut subs);
        assert_eq!(
            fl & (flags::STOPPING | flags::STALE),
            flags::STOPPING | flags::STALE
        );
        assert_eq!(kind, bin_kind::UNKNOWN);
        // A result that reaches the sink after it is counted with the stop's, not as a
        // publish failure.
        assert_eq!(
            sink.deliver(0, &meta_captured_ago(0), &result),
            Delivery::AfterStop
        );
    }

    #[test]
    fn an_ended_source_is_declared_down_only_once_its_frames_are_accounted_for() {
        let (mut sink, _subs, _result) = sink_and_subscribers("ended");
        let stats = vec![Arc::new(CameraStats::new("cam"))];
        sink.started(&stats);
        // A one-image replay: its frame captured, the source ended, the result still in the
        // workers. Declared down then, it read "no result yet" and was then published.
        stats[0].add_captured(monotonic_ns());
        stats[0].set_state(CameraState::Ended);
        sink.check_ready(monotonic_ns());
        assert!(!sink.cams[0].declared_down);
        assert!(!sink.control.ready.load(Ordering::Relaxed));
        // Its frame dropped: nothing more can come, so it is down and the daemon ready.
        stats[0].add_dropped(crate::capture::DropReason::Processing);
        sink.check_ready(monotonic_ns());
        assert!(sink.cams[0].declared_down);
        assert!(sink.control.ready.load(Ordering::Relaxed));
    }

    #[test]
    fn a_camera_silent_since_the_start_gets_a_down_mask_after_its_timeout_not_the_ready_timeout() {
        let (mut sink, mut subs, result) = sink_and_subscribers("silent");
        let t0 = monotonic_ns();
        sink.tick(t0);
        assert!(
            subs.mask.receive().unwrap().is_none(),
            "within its timeout of the start a camera is not yet late"
        );
        // Past its timeout, long before the ready timeout (5 s): a mask that says so.
        sink.tick(t0 + TIMEOUT_NS + 1);
        let sample = subs.mask.receive().unwrap().expect("a down mask");
        assert_eq!(
            sample.header.flags & (flags::STALE | flags::CAMERA_DOWN),
            flags::STALE | flags::CAMERA_DOWN
        );
        assert_eq!(sample.header.camera_mask, 0);
        assert_eq!(
            sample.header.capture_monotonic_ns, 0,
            "no data: no capture time"
        );
        assert_eq!((sample.cols, sample.rows), (2, 2));
        assert!(sample.grass[..4].iter().all(|&g| g == 0));
        assert!(
            !sink.cams[0].declared_down,
            "not declared down before the ready timeout"
        );
        assert!(!sink.control.ready.load(Ordering::Relaxed));
        let (fl, kind, _) = latest_freespace(&mut subs);
        assert_eq!(fl & flags::CAMERA_DOWN, flags::CAMERA_DOWN);
        assert_eq!(kind, bin_kind::UNKNOWN);
        // Its first result then goes out as it is.
        assert_eq!(
            sink.deliver(0, &meta_captured_ago(0), &result),
            Delivery::Published
        );
        let sample = subs.mask.receive().unwrap().expect("the first mask");
        assert_eq!(sample.header.flags, flags::OK);
        assert!(sample.grass[..4].iter().all(|&g| g == 1));
    }

    #[test]
    fn a_controller_that_subscribes_late_gets_the_latest_mask_at_the_next_tick() {
        let (mut sink, _early, result) = sink_and_subscribers("late");
        assert_eq!(
            sink.deliver(0, &meta_captured_ago(0), &result),
            Delivery::Published
        );
        let prefix = prefix("late");
        let node = subscribe::node::<ipc::Service>(&format!("{prefix}-late")).unwrap();
        let mut late: Subscription<ipc::Service, Mask> =
            Subscription::new(&msg::service::mask_in(&prefix, "cam")).unwrap();
        assert!(late.connect(&node).unwrap());
        assert!(
            late.receive().unwrap().is_none(),
            "nothing before the publisher acts"
        );
        // Within the camera's timeout no STALE mask is due, so only the connection update
        // can hand the OK mask over.
        sink.tick(monotonic_ns());
        let sample = late
            .receive()
            .unwrap()
            .expect("the latest mask, from history");
        assert_eq!(sample.header.flags, flags::OK);
    }
}

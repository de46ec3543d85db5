//! Per-camera counters shared by the capture thread, the workers and the delivery stage.
//!
//! Why atomics and a fixed-bucket histogram ([`AtomicHistogram`]): every stage updates them from its own thread on
//! every frame, readers (the 10 s INFO line, sd_notify STATUS=, tests) snapshot them at any
//! time, and none of that may lock or allocate. The accounting identity
//! `captured = published + Σ dropped[reason]` is what [`StatsSnapshot::accounted`] checks; the
//! pipeline guarantees it exactly once it has stopped (while running, frames in flight make the
//! right-hand side smaller).

use std::sync::atomic::{
    AtomicU64, AtomicU8,
    Ordering::{Acquire, Relaxed, Release},
};

use crate::latency::AtomicHistogram;

/// Why a captured frame was not published.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DropReason {
    /// The camera's queue was full: the oldest waiting frame made room for the new one.
    QueueFull,
    /// A newer frame of the same camera was already delivered.
    Late,
    /// The source reported a damaged or truncated frame.
    Corrupt,
    /// The frame's size differs from the camera's configured size.
    WrongSize,
    /// Pixel-format conversion failed.
    Conversion,
    /// The frame processor returned an error.
    Processing,
    /// The sink declined to publish it (`ResultSink::deliver` returned
    /// [`Delivery::NotPublished`](crate::capture::Delivery::NotPublished)).
    NotPublished,
    /// Its result arrived older than the camera's timeout (an overloaded machine), or after
    /// its camera was lost or reconnected: the sink published it as a STALE mask with no
    /// grass, never as free space.
    Stale,
    /// Still in flight when the pipeline stopped, or delivered after the sink's last (STOPPING)
    /// message.
    Shutdown,
    /// Waited in the driver's queue behind a newer frame of the same camera (the capture
    /// thread fell behind): the source skipped to the newest and reported the older ones.
    Superseded,
}

impl DropReason {
    pub const ALL: [DropReason; 10] = [
        DropReason::QueueFull,
        DropReason::Late,
        DropReason::Corrupt,
        DropReason::WrongSize,
        DropReason::Conversion,
        DropReason::Processing,
        DropReason::NotPublished,
        DropReason::Stale,
        DropReason::Shutdown,
        DropReason::Superseded,
    ];

    pub fn name(self) -> &'static str {
        match self {
            DropReason::QueueFull => "queue_full",
            DropReason::Late => "late",
            DropReason::Corrupt => "corrupt",
            DropReason::WrongSize => "wrong_size",
            DropReason::Conversion => "conversion",
            DropReason::Processing => "processing",
            DropReason::NotPublished => "not_published",
            DropReason::Stale => "stale",
            DropReason::Shutdown => "shutdown",
            DropReason::Superseded => "superseded",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// Camera state as the pipeline sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum CameraState {
    /// Opening / starting for the first time.
    Starting = 0,
    /// Streaming.
    Up = 1,
    /// Lost or failing; being reopened with backoff.
    Down = 2,
    /// A finite source delivered all its frames.
    Ended = 3,
    /// The pipeline stopped its capture thread.
    Stopped = 4,
}

impl CameraState {
    fn from_u8(v: u8) -> Self {
        match v {
            1 => CameraState::Up,
            2 => CameraState::Down,
            3 => CameraState::Ended,
            4 => CameraState::Stopped,
            _ => CameraState::Starting,
        }
    }
}

/// Counters of one camera (see the module docs).
#[derive(Debug)]
pub struct CameraStats {
    pub id: String,
    captured: AtomicU64,
    processed: AtomicU64,
    published: AtomicU64,
    dropped: [AtomicU64; DropReason::ALL.len()],
    reconnects: AtomicU64,
    open_failures: AtomicU64,
    panics: AtomicU64,
    state: AtomicU8,
    last_frame_mono_ns: AtomicU64,
    latency: AtomicHistogram,
}

impl CameraStats {
    pub fn new(id: &str) -> Self {
        Self {
            id: id.to_owned(),
            captured: AtomicU64::new(0),
            processed: AtomicU64::new(0),
            published: AtomicU64::new(0),
            dropped: std::array::from_fn(|_| AtomicU64::new(0)),
            reconnects: AtomicU64::new(0),
            open_failures: AtomicU64::new(0),
            panics: AtomicU64::new(0),
            state: AtomicU8::new(CameraState::Starting as u8),
            last_frame_mono_ns: AtomicU64::new(0),
            latency: AtomicHistogram::new(),
        }
    }

    pub fn add_captured(&self, mono_ns: u64) {
        self.add_captured_n(1, mono_ns);
    }
    /// `n` frames captured, the newest at `mono_ns`.
    pub fn add_captured_n(&self, n: u64, mono_ns: u64) {
        // Release / Acquire on the counters of the identity: a reader that sees a frame's
        // outcome also sees it captured (see `snapshot`).
        self.captured.fetch_add(n, Release);
        self.last_frame_mono_ns.store(mono_ns, Relaxed);
    }
    pub fn add_processed(&self) {
        self.processed.fetch_add(1, Release);
    }
    pub fn add_published(&self) {
        self.published.fetch_add(1, Release);
    }
    pub fn add_dropped(&self, reason: DropReason) {
        self.add_dropped_n(reason, 1);
    }
    pub fn add_dropped_n(&self, reason: DropReason, n: u64) {
        self.dropped[reason.index()].fetch_add(n, Release);
    }
    /// Release, as [`CameraStats::set_state`]: the capture thread counts a reconnect before it
    /// says `Up`, so whoever reads `Up` (Acquire) reads the new count too, and a frame of the
    /// stream before it is never taken for one of the new stream.
    pub fn add_reconnect(&self) {
        self.reconnects.fetch_add(1, Release);
    }
    pub fn set_state(&self, s: CameraState) {
        self.state.store(s as u8, Release);
    }
    pub fn state(&self) -> CameraState {
        CameraState::from_u8(self.state.load(Acquire))
    }
    /// Frames captured so far (no allocation, unlike [`CameraStats::snapshot`]).
    pub fn captured(&self) -> u64 {
        self.captured.load(Acquire)
    }
    /// Results published so far.
    pub fn published(&self) -> u64 {
        self.published.load(Acquire)
    }
    /// Frames dropped so far for `reason`.
    pub fn dropped(&self, reason: DropReason) -> u64 {
        self.dropped[reason.index()].load(Acquire)
    }
    /// Reconnects so far.
    pub fn reconnects(&self) -> u64 {
        self.reconnects.load(Acquire)
    }
    /// One attempt to open (or reopen) the camera failed.
    pub fn add_open_failure(&self) {
        self.open_failures.fetch_add(1, Relaxed);
    }
    /// Failed attempts to open the camera so far (each followed by a backoff wait).
    pub fn open_failures(&self) -> u64 {
        self.open_failures.load(Relaxed)
    }
    /// The camera's backend panicked (a bug in a driver binding): the camera was reopened.
    pub fn add_panic(&self) {
        self.panics.fetch_add(1, Relaxed);
    }
    /// Backend panics so far.
    pub fn panics(&self) -> u64 {
        self.panics.load(Relaxed)
    }
    /// Host monotonic time of the last captured frame (0: none yet).
    pub fn last_frame_mono_ns(&self) -> u64 {
        self.last_frame_mono_ns.load(Relaxed)
    }
    /// Records one capture → result latency.
    pub fn record_latency_ns(&self, ns: u64) {
        self.latency.record(ns);
    }

    /// Whether every frame captured so far is published or dropped (none in flight), read
    /// in [`CameraStats::snapshot`]'s order and without its copy of the id.
    pub fn accounted(&self) -> bool {
        let published = self.published.load(Acquire);
        let dropped: u64 = self.dropped.iter().map(|d| d.load(Acquire)).sum();
        self.captured.load(Acquire) == published + dropped
    }

    /// A consistent-enough copy of all counters (each read atomically, not all at one instant).
    /// The outcomes are read before `captured`, each with Acquire: every frame counted
    /// published or dropped was counted captured before, so a copy taken mid-run never shows
    /// more outcomes than captures (it may show frames still in flight).
    pub fn snapshot(&self) -> StatsSnapshot {
        let latency = self.latency.load();
        let published = self.published.load(Acquire);
        let processed = self.processed.load(Acquire);
        let dropped = std::array::from_fn(|i| self.dropped[i].load(Acquire));
        let captured = self.captured.load(Acquire);
        StatsSnapshot {
            id: self.id.clone(),
            captured,
            processed,
            published,
            dropped,
            reconnects: self.reconnects.load(Relaxed),
            open_failures: self.open_failures(),
            panics: self.panics(),
            state: self.state(),
            last_frame_mono_ns: self.last_frame_mono_ns(),
            latency_p50_us: latency.quantile_ns(0.50).map(ns_to_us_above),
            latency_p99_us: latency.quantile_ns(0.99).map(ns_to_us_above),
            latency_samples: latency.total(),
        }
    }
}

/// Whole microseconds at or above `ns`.
fn ns_to_us_above(ns: u64) -> u64 {
    ns.div_ceil(1000)
}

/// Plain numbers copied out of [`CameraStats`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StatsSnapshot {
    pub id: String,
    pub captured: u64,
    pub processed: u64,
    pub published: u64,
    /// Indexed by [`DropReason`] (use [`StatsSnapshot::dropped`]).
    pub dropped: [u64; DropReason::ALL.len()],
    pub reconnects: u64,
    /// Failed attempts to open the camera (each followed by a backoff wait).
    pub open_failures: u64,
    /// Times the camera's backend panicked (each one reopened it).
    pub panics: u64,
    pub state: CameraState,
    pub last_frame_mono_ns: u64,
    /// Capture → result latency percentiles (bucket upper bounds, µs); `None` before any result.
    pub latency_p50_us: Option<u64>,
    pub latency_p99_us: Option<u64>,
    pub latency_samples: u64,
}

impl StatsSnapshot {
    pub fn dropped(&self, reason: DropReason) -> u64 {
        self.dropped[reason.index()]
    }
    pub fn dropped_total(&self) -> u64 {
        self.dropped.iter().sum()
    }
    /// The accounting identity: captured = published + Σ dropped.
    pub fn accounted(&self) -> bool {
        self.captured == self.published + self.dropped_total()
    }
}

impl std::fmt::Display for StatsSnapshot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: {:?} captured {} processed {} published {} reconnects {}",
            self.id, self.state, self.captured, self.processed, self.published, self.reconnects
        )?;
        if self.open_failures > 0 {
            write!(f, " failed opens {}", self.open_failures)?;
        }
        if self.panics > 0 {
            write!(f, " backend panics {}", self.panics)?;
        }
        for r in DropReason::ALL {
            let n = self.dropped(r);
            if n > 0 {
                write!(f, " {}={n}", r.name())?;
            }
        }
        if let (Some(a), Some(b)) = (self.latency_p50_us, self.latency_p99_us) {
            write!(f, " latency p50 {a} us p99 {b} us")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_come_from_the_recorded_latencies() {
        let s = CameraStats::new("c");
        assert_eq!(s.snapshot().latency_p50_us, None);
        for _ in 0..98 {
            s.record_latency_ns(1_000_000); // 1 ms
        }
        s.record_latency_ns(20_000_000);
        s.record_latency_ns(20_000_000);
        let snap = s.snapshot();
        let p50 = snap.latency_p50_us.unwrap();
        assert!((1000..=1063).contains(&p50), "{p50}");
        let p99 = snap.latency_p99_us.unwrap();
        assert!((20_000..=21_250).contains(&p99), "{p99}");
        assert_eq!(snap.latency_samples, 100);
    }

    #[test]
    fn the_identity_counts_every_drop_reason() {
        let s = CameraStats::new("c");
        for (i, r) in DropReason::ALL.into_iter().enumerate() {
            for _ in 0..=i {
                s.add_captured(1);
                s.add_dropped(r);
            }
        }
        s.add_captured(2);
        s.add_published();
        let snap = s.snapshot();
        let n = DropReason::ALL.len() as u64;
        assert_eq!(snap.dropped_total(), n * (n + 1) / 2);
        for (i, r) in DropReason::ALL.into_iter().enumerate() {
            assert_eq!(snap.dropped(r), i as u64 + 1, "{}", r.name());
        }
        assert!(snap.accounted());
        s.add_captured(3);
        assert!(!s.snapshot().accounted());
    }
}

//! Per-camera counters shared by the capture thread, the workers and the delivery stage.
//!
//! Why atomics and a fixed-bucket histogram: every stage updates them from its own thread on
//! every frame, readers (the 10 s INFO line, sd_notify STATUS=, tests) snapshot them at any
//! time, and none of that may lock or allocate. The accounting identity
//! `captured = published + Σ dropped[reason]` is what [`StatsSnapshot::accounted`] checks; the
//! pipeline guarantees it exactly once it has stopped (while running, frames in flight make the
//! right-hand side smaller).

use std::sync::atomic::{AtomicU64, AtomicU8, Ordering::Relaxed};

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
    /// Its result arrived older than the camera's timeout (an overloaded machine): the sink
    /// published it as a STALE mask with no grass, never as free space.
    Stale,
    /// Still in flight when the pipeline stopped.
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

/// Latency histogram buckets: 8 linear sub-buckets per power of two of microseconds, from
/// < 1 µs up to 2^33 µs (~2.4 h); anything longer lands in the last bucket. Resolution is
/// 12.5 % of the value, which is plenty for p50/p99 against a 5 ms target.
const SUB: usize = 8;
const OCTAVES: usize = 31;
pub const LATENCY_BUCKETS: usize = SUB * OCTAVES;

fn bucket_of(us: u64) -> usize {
    if us < SUB as u64 {
        return us as usize;
    }
    let oct = 63 - us.leading_zeros() as usize; // floor(log2), >= 3
    let sub = ((us >> (oct - 3)) & (SUB as u64 - 1)) as usize;
    ((oct - 2) * SUB + sub).min(LATENCY_BUCKETS - 1)
}

/// Upper bound (exclusive, µs) of a bucket.
fn bucket_upper_us(b: usize) -> u64 {
    if b < SUB {
        return b as u64 + 1;
    }
    let oct = b / SUB + 2;
    let sub = (b % SUB) as u64;
    (SUB as u64 + sub + 1) << (oct - 3)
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
    state: AtomicU8,
    last_frame_mono_ns: AtomicU64,
    latency: [AtomicU64; LATENCY_BUCKETS],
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
            state: AtomicU8::new(CameraState::Starting as u8),
            last_frame_mono_ns: AtomicU64::new(0),
            latency: std::array::from_fn(|_| AtomicU64::new(0)),
        }
    }

    pub fn add_captured(&self, mono_ns: u64) {
        self.add_captured_n(1, mono_ns);
    }
    /// `n` frames captured, the newest at `mono_ns`.
    pub fn add_captured_n(&self, n: u64, mono_ns: u64) {
        self.captured.fetch_add(n, Relaxed);
        self.last_frame_mono_ns.store(mono_ns, Relaxed);
    }
    pub fn add_processed(&self) {
        self.processed.fetch_add(1, Relaxed);
    }
    pub fn add_published(&self) {
        self.published.fetch_add(1, Relaxed);
    }
    pub fn add_dropped(&self, reason: DropReason) {
        self.add_dropped_n(reason, 1);
    }
    pub fn add_dropped_n(&self, reason: DropReason, n: u64) {
        self.dropped[reason.index()].fetch_add(n, Relaxed);
    }
    pub fn add_reconnect(&self) {
        self.reconnects.fetch_add(1, Relaxed);
    }
    pub fn set_state(&self, s: CameraState) {
        self.state.store(s as u8, Relaxed);
    }
    pub fn state(&self) -> CameraState {
        CameraState::from_u8(self.state.load(Relaxed))
    }
    /// Frames captured so far (no allocation, unlike [`CameraStats::snapshot`]).
    pub fn captured(&self) -> u64 {
        self.captured.load(Relaxed)
    }
    /// Results published so far.
    pub fn published(&self) -> u64 {
        self.published.load(Relaxed)
    }
    /// Frames dropped so far for `reason`.
    pub fn dropped(&self, reason: DropReason) -> u64 {
        self.dropped[reason.index()].load(Relaxed)
    }
    /// Reconnects so far.
    pub fn reconnects(&self) -> u64 {
        self.reconnects.load(Relaxed)
    }
    /// Host monotonic time of the last captured frame (0: none yet).
    pub fn last_frame_mono_ns(&self) -> u64 {
        self.last_frame_mono_ns.load(Relaxed)
    }
    /// Records one capture → result latency.
    pub fn record_latency_ns(&self, ns: u64) {
        self.latency[bucket_of(ns / 1000)].fetch_add(1, Relaxed);
    }

    /// A consistent-enough copy of all counters (each read atomically, not all at one instant).
    pub fn snapshot(&self) -> StatsSnapshot {
        let mut hist = [0u64; LATENCY_BUCKETS];
        for (h, a) in hist.iter_mut().zip(&self.latency) {
            *h = a.load(Relaxed);
        }
        let dropped = std::array::from_fn(|i| self.dropped[i].load(Relaxed));
        StatsSnapshot {
            id: self.id.clone(),
            captured: self.captured.load(Relaxed),
            processed: self.processed.load(Relaxed),
            published: self.published.load(Relaxed),
            dropped,
            reconnects: self.reconnects.load(Relaxed),
            state: self.state(),
            last_frame_mono_ns: self.last_frame_mono_ns(),
            latency_p50_us: percentile(&hist, 0.50),
            latency_p99_us: percentile(&hist, 0.99),
            latency_samples: hist.iter().sum(),
        }
    }
}

fn percentile(hist: &[u64], q: f64) -> Option<u64> {
    let n: u64 = hist.iter().sum();
    if n == 0 {
        return None;
    }
    let rank = ((n as f64) * q).ceil().max(1.0) as u64;
    let mut acc = 0;
    for (b, &c) in hist.iter().enumerate() {
        acc += c;
        if acc >= rank {
            return Some(bucket_upper_us(b));
        }
    }
    Some(bucket_upper_us(hist.len() - 1))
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
    fn histogram_buckets_are_monotonic_and_bound_their_values() {
        let mut last = 0;
        for us in (0..5_000_000u64).step_by(997) {
            let b = bucket_of(us);
            assert!(b >= last);
            last = b;
            assert!(
                us < bucket_upper_us(b),
                "{us} -> {b} -> {}",
                bucket_upper_us(b)
            );
            if b > 0 {
                assert!(us >= bucket_upper_us(b - 1), "{us} below bucket {b}");
            }
        }
        assert_eq!(bucket_of(u64::MAX / 1000), LATENCY_BUCKETS - 1);
    }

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
        assert!((1000..=1125).contains(&p50), "{p50}");
        let p99 = snap.latency_p99_us.unwrap();
        assert!((20_000..=22_500).contains(&p99), "{p99}");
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

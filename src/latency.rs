//! Latency histograms: one log-linear bucket layout, in the two forms the per-frame path
//! needs. Recording is an array increment (no allocation, no lock), so either can sit on the
//! per-frame path; percentiles are read at the end of a run or for a stats line.
//!
//! - [`Histogram`] belongs to one thread (the daemon's publishing sink) and also keeps the exact
//!   max and mean;
//! - [`AtomicHistogram`] is updated from any thread (each camera's workers) and read at any time
//!   by another (the stats line, `STATUS=`), so its counters are atomics.
//!
//! Both share [`Counts`], so a value lands in the same bucket and a quantile is read the same
//! way in both. Buckets are log-linear (HdrHistogram-style): 16 linear sub-buckets per power of
//! two from 1 µs, so any value is reported within 1/16 (≈ 6 %) above itself, up to 2^30 µs
//! (≈ 18 min); longer values land in the last bucket, values below 1 µs in the first.

use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

/// Sub-buckets per power of two.
const SUB: usize = 16;
/// Octaves of 16 sub-buckets above the first 16 µs (the last ends at 2^30 µs ≈ 18 min).
const OCTAVES: usize = 26;
const BUCKETS: usize = SUB * (OCTAVES + 1);

/// The bucket of a latency in nanoseconds.
fn bucket_of(ns: u64) -> usize {
    let us = ns / 1000;
    if us < SUB as u64 {
        return us as usize;
    }
    let octave = (63 - us.leading_zeros()) as usize; // floor(log2(us)) >= 4
    let shift = octave - 4; // keep 4 bits below the leading one => 16 sub-buckets
    let sub = ((us >> shift) as usize) - SUB;
    ((octave - 3) * SUB + sub).min(BUCKETS - 1)
}

/// Upper edge (ns, inclusive) of bucket `i`: reported values err on the high side.
fn bucket_upper_ns(i: usize) -> u64 {
    if i < SUB {
        return (i as u64 + 1) * 1000 - 1;
    }
    let octave = i / SUB + 3;
    let sub = (i % SUB) as u64;
    let shift = octave - 4;
    (((SUB as u64 + sub + 1) << shift) - 1) * 1000 + 999
}

/// Plain bucket counts: what both histograms count into, or copy out to.
#[derive(Clone, Debug)]
pub struct Counts([u64; BUCKETS]);

impl Counts {
    const fn zero() -> Counts {
        Counts([0; BUCKETS])
    }

    /// Number of recorded values.
    pub fn total(&self) -> u64 {
        self.0.iter().sum()
    }

    /// The `q` quantile (0..=1) as the upper edge (ns) of its bucket; `None` when empty.
    pub fn quantile_ns(&self, q: f64) -> Option<u64> {
        let total = self.total();
        if total == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &c) in self.0.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return Some(bucket_upper_ns(i));
            }
        }
        Some(bucket_upper_ns(BUCKETS - 1))
    }
}

/// Latency histogram in nanoseconds, owned by one thread; exact max and mean.
#[derive(Clone, Debug)]
pub struct Histogram {
    counts: Box<Counts>,
    total: u64,
    max_ns: u64,
    sum_ns: u128,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl Histogram {
    pub fn new() -> Histogram {
        Histogram {
            counts: Box::new(Counts::zero()),
            total: 0,
            max_ns: 0,
            sum_ns: 0,
        }
    }

    /// Records one latency.
    pub fn record(&mut self, ns: u64) {
        self.counts.0[bucket_of(ns)] += 1;
        self.total += 1;
        self.max_ns = self.max_ns.max(ns);
        self.sum_ns += ns as u128;
    }

    /// Number of recorded values.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// Largest recorded value (exact).
    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    /// Mean (exact).
    pub fn mean_ns(&self) -> u64 {
        if self.total == 0 {
            0
        } else {
            (self.sum_ns / self.total as u128) as u64
        }
    }

    /// The `q` quantile (0..=1), as the upper edge of its bucket capped at the exact max;
    /// 0 when empty.
    pub fn quantile_ns(&self, q: f64) -> u64 {
        self.counts
            .quantile_ns(q)
            .map_or(0, |ns| ns.min(self.max_ns))
    }

    /// Adds another histogram's counts.
    pub fn merge(&mut self, other: &Histogram) {
        for (a, b) in self.counts.0.iter_mut().zip(other.counts.0.iter()) {
            *a += b;
        }
        self.total += other.total;
        self.max_ns = self.max_ns.max(other.max_ns);
        self.sum_ns += other.sum_ns;
    }

    /// Forgets everything (e.g. after warm-up).
    pub fn clear(&mut self) {
        self.counts.0.fill(0);
        self.total = 0;
        self.max_ns = 0;
        self.sum_ns = 0;
    }
}

/// Latency histogram in nanoseconds, recorded from any thread and read from any other.
#[derive(Debug)]
pub struct AtomicHistogram([AtomicU64; BUCKETS]);

impl Default for AtomicHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl AtomicHistogram {
    pub fn new() -> AtomicHistogram {
        AtomicHistogram(std::array::from_fn(|_| AtomicU64::new(0)))
    }

    /// Records one latency.
    pub fn record(&self, ns: u64) {
        self.0[bucket_of(ns)].fetch_add(1, Relaxed);
    }

    /// A copy of the counts (each read atomically, not all at one instant).
    pub fn load(&self) -> Counts {
        Counts(std::array::from_fn(|i| self.0[i].load(Relaxed)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The naive quantile of a sorted list: the smallest value with at least q·n values ≤ it.
    fn naive(sorted: &[u64], q: f64) -> u64 {
        let rank = ((q * sorted.len() as f64).ceil() as usize).max(1);
        sorted[rank - 1]
    }

    proptest::proptest! {
        #[test]
        fn quantiles_are_within_one_sixteenth_above_the_exact_value(
            mut values in proptest::collection::vec(0u64..10_000_000_000, 1..300),
            q in 0.0f64..=1.0,
        ) {
            let mut h = Histogram::new();
            for &v in &values { h.record(v); }
            values.sort_unstable();
            let exact = naive(&values, q);
            let got = h.quantile_ns(q);
            proptest::prop_assert!(got >= exact, "got {got} < exact {exact}");
            proptest::prop_assert!(got as f64 <= exact as f64 * (1.0 + 1.0 / 16.0) + 2000.0, "got {got} vs exact {exact}");
            proptest::prop_assert_eq!(h.max_ns(), *values.last().unwrap());
            proptest::prop_assert_eq!(h.count(), values.len() as u64);
        }
    }

    #[test]
    fn buckets_are_monotonic_and_each_bounds_its_values() {
        let mut last = 0;
        for ns in (0..5_000_000_000u64).step_by(997_001) {
            let b = bucket_of(ns);
            assert!(b >= last);
            last = b;
            assert!(
                ns <= bucket_upper_ns(b),
                "{ns} -> {b} -> {}",
                bucket_upper_ns(b)
            );
            if b > 0 {
                assert!(ns > bucket_upper_ns(b - 1), "{ns} below bucket {b}");
            }
        }
        assert_eq!(bucket_of(u64::MAX), BUCKETS - 1);
    }

    proptest::proptest! {
        #[test]
        fn the_atomic_histogram_counts_like_the_plain_one(
            values in proptest::collection::vec(0u64..10_000_000_000, 1..300),
            q in 0.0f64..=1.0,
        ) {
            let mut plain = Histogram::new();
            let shared = AtomicHistogram::new();
            for &v in &values {
                plain.record(v);
                shared.record(v);
            }
            let counts = shared.load();
            proptest::prop_assert_eq!(counts.total(), values.len() as u64);
            // The plain one caps at its exact max; the bucket edge is the same.
            let edge = counts.quantile_ns(q).unwrap();
            proptest::prop_assert_eq!(edge.min(plain.max_ns()), plain.quantile_ns(q));
        }
    }

    #[test]
    fn an_empty_histogram_reports_zero() {
        assert_eq!(AtomicHistogram::new().load().quantile_ns(0.5), None);
        let h = Histogram::new();
        assert_eq!(h.quantile_ns(0.99), 0);
        assert_eq!(h.mean_ns(), 0);
    }
}

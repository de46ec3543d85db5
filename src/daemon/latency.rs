//! A fixed-size latency histogram for the publishing path: recording is an array increment
//! (no allocation, no lock), so it can sit on the per-frame path; percentiles are read at the
//! end of a run or for a stats line.
//!
//! Buckets are log-linear (HdrHistogram-style): 16 linear sub-buckets per power of two from
//! 1 µs, so any value is reported within 1/16 (≈ 6 %) of itself, up to 2^30 µs (≈ 18 min).
//! Values below 1 µs land in the first bucket. `max` is kept exactly.

/// Sub-buckets per power of two.
const SUB: usize = 16;
/// Octaves of 16 sub-buckets above the first 16 µs (the last ends at 2^30 µs ≈ 18 min).
const OCTAVES: usize = 26;
const BUCKETS: usize = SUB * (OCTAVES + 1);

/// Latency histogram in nanoseconds.
#[derive(Clone, Debug)]
pub struct Histogram {
    counts: Box<[u64; BUCKETS]>,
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
            counts: Box::new([0; BUCKETS]),
            total: 0,
            max_ns: 0,
            sum_ns: 0,
        }
    }

    fn index(ns: u64) -> usize {
        let us = ns / 1000;
        if us < SUB as u64 {
            return us as usize;
        }
        let octave = (63 - us.leading_zeros()) as usize; // floor(log2(us)) >= 4
        let shift = octave - 4; // keep 4 bits below the leading one => 16 sub-buckets
        let sub = ((us >> shift) as usize) - SUB;
        ((octave - 3) * SUB + sub).min(BUCKETS - 1)
    }

    /// Upper edge (ns) of bucket `i`: reported values err on the high side.
    fn upper_ns(i: usize) -> u64 {
        if i < SUB {
            return (i as u64 + 1) * 1000;
        }
        let octave = i / SUB + 3;
        let sub = (i % SUB) as u64;
        let shift = octave - 4;
        (((SUB as u64 + sub + 1) << shift) - 1) * 1000 + 999
    }

    /// Records one latency.
    pub fn record(&mut self, ns: u64) {
        self.counts[Self::index(ns)] += 1;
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

    /// The `q` quantile (0..=1), as the upper edge of its bucket, capped at the exact max.
    pub fn quantile_ns(&self, q: f64) -> u64 {
        if self.total == 0 {
            return 0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return Self::upper_ns(i).min(self.max_ns);
            }
        }
        self.max_ns
    }

    /// Adds another histogram's counts.
    pub fn merge(&mut self, other: &Histogram) {
        for (a, b) in self.counts.iter_mut().zip(other.counts.iter()) {
            *a += b;
        }
        self.total += other.total;
        self.max_ns = self.max_ns.max(other.max_ns);
        self.sum_ns += other.sum_ns;
    }

    /// Forgets everything (e.g. after warm-up).
    pub fn clear(&mut self) {
        self.counts.fill(0);
        self.total = 0;
        self.max_ns = 0;
        self.sum_ns = 0;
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
    fn an_empty_histogram_reports_zero() {
        let h = Histogram::new();
        assert_eq!(h.quantile_ns(0.99), 0);
        assert_eq!(h.mean_ns(), 0);
    }
}

//! Polar freespace: the bin layout ([`BinSpec`]), one scan ([`PolarScan`], per camera or
//! fused, the same shape as `msg::Freespace`'s arrays) and the fusion of several cameras'
//! scans ([`fuse`]).
//!
//! Fusion rules, per bin, over the scans that are fresh (`Some`) and cover the bin (kind not
//! UNKNOWN):
//! - any OBSTACLE → OBSTACLE at the nearest obstacle range ("the nearer obstacle wins"; an
//!   obstacle seen by one camera is never cancelled by another camera's grass — anything not
//!   verified as grass is an obstacle), reported only when the ground between the fused near limit and it was
//!   seen; otherwise the bin is VIEW_LIMIT at the start of the unseen stretch (next rule);
//! - otherwise VIEW_LIMIT at the far end of the ground seen without a gap: each scan saw
//!   `[near limit, range]`; starting from the smallest near limit, a scan extends the seen
//!   stretch only if its own starts inside it. Two cameras seeing 0.2–1.0 m and 2.0–3.0 m give
//!   1.0 m, not 3.0 m: nobody saw 1.0–2.0 m;
//! - no covering fresh scan, or none with a finite stretch of seen ground → UNKNOWN, NaN range
//!   and NaN near limit. A covering OBSTACLE whose range is not finite is an obstacle at 0
//!   (a scan's near limit is where its whole bin is seen; part of it may be seen nearer).
//!
//! Obstacles a camera saw outside the stretch where it sees its whole bin (beyond its far
//! limit, or in a bin at the edge of its view that it sees only in part) are candidates too,
//! from every fresh scan, covering or not: that camera's own scan cannot report them (it does
//! not see the whole bin there), but another camera's grass over the same ground must not
//! cancel them. So two overlapping views never fuse to more free range than either allows.
//!
//! The near limit is the smallest near limit of the covering scans. Stale or dead cameras are
//! passed as `None` by the caller (the daemon's fuser decides staleness with its clock), so the
//! function is a pure, allocation-free map from scans to a scan.

use crate::msg::bin_kind;

/// Bin layout: bin i covers bearings `[angle_min + i·increment, angle_min + (i+1)·increment)`,
/// radians counter-clockwise from +x (REP 103). Default: 720 bins of 0.5° from -π.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BinSpec {
    pub count: usize,
    pub angle_min: f32,
    pub increment: f32,
}

impl Default for BinSpec {
    fn default() -> Self {
        Self {
            count: 720,
            angle_min: -std::f32::consts::PI,
            increment: (0.5f32).to_radians(),
        }
    }
}

impl BinSpec {
    /// Bin containing `bearing` (radians, any multiple of 2π); `None` when the bins do not cover
    /// it (a spec of less than 360°).
    pub fn bin_of(&self, bearing: f64) -> Option<usize> {
        let tau = std::f64::consts::TAU;
        let rel = (bearing - self.angle_min as f64).rem_euclid(tau);
        let i = (rel / self.increment as f64).floor();
        if i >= 0.0 && (i as usize) < self.count {
            Some(i as usize)
        } else if self.covers_full_circle() && i as usize == self.count {
            // rounding at the wrap point
            Some(0)
        } else {
            None
        }
    }

    /// Bearing of the centre of bin `i`.
    pub fn centre(&self, i: usize) -> f64 {
        self.angle_min as f64 + (i as f64 + 0.5) * self.increment as f64
    }

    /// Bearing of the start of bin `i`.
    pub fn start(&self, i: usize) -> f64 {
        self.angle_min as f64 + i as f64 * self.increment as f64
    }

    fn covers_full_circle(&self) -> bool {
        (self.count as f64 * self.increment as f64 - std::f64::consts::TAU).abs() < 1e-4
    }

    /// Checks the spec is usable (and fits the message's `MAX_BINS`).
    pub fn validate(&self) -> Result<(), super::GeometryError> {
        let ok = self.count > 0
            && self.count <= crate::msg::MAX_BINS
            && self.increment.is_finite()
            && self.increment > 0.0
            && self.angle_min.is_finite()
            && (self.count as f64 * self.increment as f64) <= std::f64::consts::TAU + 1e-4;
        if ok {
            Ok(())
        } else {
            Err(super::GeometryError::Bins {
                reason: format!(
                    "{} bins of {} rad from {} rad: need 1..={} bins, increment > 0, at most 360° in total",
                    self.count,
                    self.increment,
                    self.angle_min,
                    crate::msg::MAX_BINS
                ),
            })
        }
    }
}

/// One polar freespace: per bin the free range (m from the robot origin, NaN when UNKNOWN),
/// the near limit of view (NaN when no camera covers the bin) and the [`bin_kind`]; for
/// [`fuse`], the obstacles seen outside the bin's reported stretch.
#[derive(Clone, Debug, PartialEq)]
pub struct PolarScan {
    pub ranges: Vec<f32>,
    pub near_limits: Vec<f32>,
    pub kinds: Vec<u8>,
    /// Per bin, the nearest range of an obstacle this camera saw where it does not see the
    /// whole bin (beyond the far limit, or anywhere in a bin it sees only in part; +inf when
    /// none). Not in the message: the scan's own kind cannot say it, fusion uses it (module
    /// docs). Always +inf in a fused scan.
    pub outside_obstacles: Vec<f32>,
}

impl PolarScan {
    /// An all-UNKNOWN scan with `bins.count` bins.
    pub fn new(bins: &BinSpec) -> Self {
        Self {
            ranges: vec![f32::NAN; bins.count],
            near_limits: vec![f32::NAN; bins.count],
            kinds: vec![bin_kind::UNKNOWN; bins.count],
            outside_obstacles: vec![f32::INFINITY; bins.count],
        }
    }

    /// Copies every array of `other` (the same bin count) without allocating.
    pub fn copy_from(&mut self, other: &PolarScan) {
        self.ranges.copy_from_slice(&other.ranges);
        self.near_limits.copy_from_slice(&other.near_limits);
        self.kinds.copy_from_slice(&other.kinds);
        self.outside_obstacles
            .copy_from_slice(&other.outside_obstacles);
    }

    pub fn len(&self) -> usize {
        self.kinds.len()
    }

    pub fn is_empty(&self) -> bool {
        self.kinds.is_empty()
    }

    /// Marks every bin UNKNOWN (NaN range and near limit, no obstacle outside the view).
    pub fn set_unknown(&mut self) {
        self.ranges.fill(f32::NAN);
        self.near_limits.fill(f32::NAN);
        self.kinds.fill(bin_kind::UNKNOWN);
        self.outside_obstacles.fill(f32::INFINITY);
    }

    /// Copies into a message's fixed arrays (bins beyond `len()` are set UNKNOWN / NaN).
    pub fn write_to(&self, msg: &mut crate::msg::Freespace) {
        let n = self.len().min(crate::msg::MAX_BINS);
        msg.ranges[..n].copy_from_slice(&self.ranges[..n]);
        msg.near_limits[..n].copy_from_slice(&self.near_limits[..n]);
        msg.kinds[..n].copy_from_slice(&self.kinds[..n]);
        msg.ranges[n..].fill(f32::NAN);
        msg.near_limits[n..].fill(f32::NAN);
        msg.kinds[n..].fill(bin_kind::UNKNOWN);
        msg.bin_count = n as u32;
    }
}

/// Fuses per-camera scans into `out` (see the module docs for the rules). `None` entries are
/// stale or dead cameras and contribute nothing. Scans whose length differs from `out`'s are
/// ignored (a programming error, caught by a debug assertion). Allocation-free.
pub fn fuse(scans: &[Option<&PolarScan>], out: &mut PolarScan) {
    out.set_unknown();
    let n = out.len();
    let covering = |b: usize| {
        scans
            .iter()
            .flatten()
            .filter(move |s| s.len() == n && s.kinds[b] != bin_kind::UNKNOWN)
    };
    debug_assert!(
        scans.iter().flatten().all(|s| s.len() == n),
        "scan with a different bin count"
    );
    for b in 0..n {
        let mut any = false;
        let mut near = f32::NAN;
        let mut obstacle: Option<f32> = None;
        for s in covering(b) {
            any = true;
            let (range, near_limit) = (s.ranges[b], s.near_limits[b]);
            if near_limit.is_finite() && (near.is_nan() || near_limit < near) {
                near = near_limit;
            }
            if s.kinds[b] == bin_kind::OBSTACLE {
                // An obstacle whose range is not a number is still an obstacle, at the mower:
                // the near limit is where the whole bin is seen, part of it may be seen nearer.
                let at = if range.is_finite() { range } else { 0.0 };
                obstacle = Some(obstacle.map_or(at, |o| o.min(at)));
            }
        }
        if !any {
            continue;
        }
        // Obstacles seen where a camera does not see the whole bin, by any fresh scan. NaN
        // never compares below, so only real ranges count.
        for s in scans.iter().flatten().filter(|s| s.len() == n) {
            let at = s.outside_obstacles[b];
            if at < obstacle.unwrap_or(f32::INFINITY) {
                obstacle = Some(at.max(0.0));
            }
        }
        // Seen ground, chained outwards from the nearest near limit: a scan extends it only
        // where its own seen stretch [near limit, range] starts inside it, so ground no camera
        // saw (a gap between two footprints) ends the free stretch. Never past an obstacle; a
        // stretch with a bound that is not a finite number extends nothing.
        let mut reach = near;
        let mut seen = false;
        if near.is_finite() {
            loop {
                let mut extended = false;
                for s in covering(b) {
                    let (range, near_limit) = (s.ranges[b], s.near_limits[b]);
                    if !(range.is_finite() && near_limit.is_finite()) {
                        continue;
                    }
                    let end = obstacle.map_or(range, |o| range.min(o));
                    if near_limit <= reach && end > reach {
                        reach = end;
                        extended = true;
                        seen = true;
                    }
                }
                if !extended {
                    break;
                }
            }
        }
        let (kind, range) = match obstacle {
            Some(o) if !near.is_finite() || o <= reach => (bin_kind::OBSTACLE, o),
            _ if seen => (bin_kind::VIEW_LIMIT, reach),
            // covered, but no usable stretch of seen ground: nothing is verified
            _ => continue,
        };
        out.kinds[b] = kind;
        out.ranges[b] = range;
        out.near_limits[b] = near;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan(bins: &BinSpec, cells: &[(usize, u8, f32, f32)]) -> PolarScan {
        let mut s = PolarScan::new(bins);
        for &(b, kind, range, near) in cells {
            s.kinds[b] = kind;
            s.ranges[b] = range;
            s.near_limits[b] = near;
        }
        s
    }

    #[test]
    fn bearings_map_to_bins_around_the_whole_circle() {
        let bins = BinSpec::default();
        assert_eq!(bins.bin_of(-std::f64::consts::PI), Some(0));
        assert_eq!(bins.bin_of(0.0), Some(360));
        assert_eq!(bins.bin_of(-1e-6), Some(359)); // (the f32 bin edges are ~1e-7 rad off the f64 ones)
        assert_eq!(bins.bin_of(std::f64::consts::PI - 1e-6), Some(719));
        assert_eq!(bins.bin_of(std::f64::consts::PI), Some(0));
        assert_eq!(
            bins.bin_of(3.0 * std::f64::consts::PI + 0.01),
            bins.bin_of(std::f64::consts::PI + 0.01)
        );
        for b in [0, 1, 359, 360, 719] {
            assert_eq!(bins.bin_of(bins.centre(b)), Some(b));
        }
        // a half circle ahead: bearings behind are in no bin
        let front = BinSpec {
            count: 360,
            angle_min: -std::f32::consts::FRAC_PI_2,
            increment: 0.5f32.to_radians(),
        };
        assert_eq!(front.bin_of(std::f64::consts::PI), None);
        assert_eq!(front.bin_of(0.0), Some(180));
        assert!(front.validate().is_ok());
        assert!(BinSpec {
            count: 2000,
            ..BinSpec::default()
        }
        .validate()
        .is_err());
    }

    #[test]
    fn fusion_keeps_the_nearer_obstacle_the_farther_view_limit_and_the_nearer_near_limit() {
        use bin_kind::*;
        let bins = BinSpec {
            count: 6,
            angle_min: 0.0,
            increment: 1.0,
        };
        let a = scan(
            &bins,
            &[
                (0, OBSTACLE, 1.0, 0.4),
                (1, VIEW_LIMIT, 1.5, 0.4),
                (2, OBSTACLE, 0.8, 0.4),
                (3, VIEW_LIMIT, 1.2, 0.5),
            ],
        );
        let b = scan(
            &bins,
            &[
                (0, OBSTACLE, 0.7, 0.6),
                (1, OBSTACLE, 1.4, 0.3),
                (2, VIEW_LIMIT, 1.6, 0.3),
                (3, VIEW_LIMIT, 1.7, 0.6),
                (4, VIEW_LIMIT, 1.1, 0.45),
            ],
        );
        let mut out = PolarScan::new(&bins);
        fuse(&[Some(&a), None, Some(&b)], &mut out);
        assert_eq!(
            out.kinds,
            vec![OBSTACLE, OBSTACLE, OBSTACLE, VIEW_LIMIT, VIEW_LIMIT, UNKNOWN]
        );
        assert_eq!(&out.ranges[..5], &[0.7, 1.4, 0.8, 1.7, 1.1]);
        assert_eq!(&out.near_limits[..5], &[0.4, 0.3, 0.3, 0.5, 0.45]);
        assert!(out.ranges[5].is_nan() && out.near_limits[5].is_nan());
        // order of the cameras does not matter
        let mut swapped = PolarScan::new(&bins);
        fuse(&[Some(&b), Some(&a)], &mut swapped);
        assert_eq!(swapped.kinds, out.kinds);
        assert_eq!(&swapped.ranges[..5], &out.ranges[..5]);
    }

    #[test]
    fn an_obstacle_one_camera_saw_outside_its_whole_bin_view_is_not_cancelled_by_another_cameras_grass(
    ) {
        use bin_kind::*;
        let bins = BinSpec {
            count: 4,
            angle_min: 0.0,
            increment: 1.0,
        };
        // A sees bins 0 and 3 whole from 0.4 to 1.0 m and saw an obstacle beyond that in bin
        // 0 (1.5 m) and bin 3 (1.5 m); bins 1 and 2 it sees only in part, an obstacle at 0.9 m.
        let mut a = scan(
            &bins,
            &[(0, VIEW_LIMIT, 1.0, 0.4), (3, VIEW_LIMIT, 1.0, 0.4)],
        );
        a.outside_obstacles = vec![1.5, 0.9, 0.9, 1.5];
        // B sees bins 0 and 1 whole and calls them grass out to 2.5 / 2.0 m.
        let b = scan(
            &bins,
            &[(0, VIEW_LIMIT, 2.5, 0.3), (1, VIEW_LIMIT, 2.0, 0.3)],
        );
        let mut out = PolarScan::new(&bins);
        fuse(&[Some(&a), Some(&b)], &mut out);
        assert_eq!(out.kinds, vec![OBSTACLE, OBSTACLE, UNKNOWN, VIEW_LIMIT]);
        assert_eq!(&out.ranges[..2], &[1.5, 0.9]);
        assert!(out.ranges[2].is_nan());
        // Alone, A's own bin ends where its view of the whole bin does.
        assert_eq!(out.ranges[3], 1.0);
        assert_eq!(out.outside_obstacles, vec![f32::INFINITY; 4]);
        // The same both ways round; a stale A says nothing.
        let mut swapped = PolarScan::new(&bins);
        fuse(&[Some(&b), Some(&a)], &mut swapped);
        assert_eq!(swapped.kinds, out.kinds);
        assert_eq!([0, 1, 3].map(|i| swapped.ranges[i]), [1.5, 0.9, 1.0]);
        fuse(&[None, Some(&b)], &mut out);
        assert_eq!(out.kinds[..2], [VIEW_LIMIT, VIEW_LIMIT]);
        assert_eq!(&out.ranges[..2], &[2.5, 2.0]);
    }

    #[test]
    fn ground_no_camera_saw_ends_the_free_stretch() {
        use bin_kind::*;
        let bins = BinSpec {
            count: 5,
            angle_min: 0.0,
            increment: 1.0,
        };
        // (bin, kind, range, near limit)
        let near_cam = scan(
            &bins,
            &[
                (0, VIEW_LIMIT, 1.0, 0.2),
                (1, VIEW_LIMIT, 1.0, 0.2),
                (2, VIEW_LIMIT, 1.0, 0.2),
                (3, VIEW_LIMIT, 2.0, 0.2),
            ],
        );
        let far_cam = scan(
            &bins,
            &[
                (0, VIEW_LIMIT, 3.0, 2.0),
                (1, OBSTACLE, 2.5, 2.0),
                (2, VIEW_LIMIT, 3.0, 1.0),
                (3, VIEW_LIMIT, 3.0, 1.5),
                (4, OBSTACLE, 2.5, f32::NAN),
            ],
        );
        for order in [[&near_cam, &far_cam], [&far_cam, &near_cam]] {
            let mut out = PolarScan::new(&bins);
            fuse(&[Some(order[0]), Some(order[1])], &mut out);
            // 0: a gap 1.0-2.0 m: free only to 1.0; 1: the obstacle lies past the gap, so the
            // bin says where seen ground ends, not the obstacle; 2: touching stretches chain;
            // 3: overlapping ones too; 4: an obstacle with no near limit is still an obstacle.
            assert_eq!(
                out.kinds,
                vec![VIEW_LIMIT, VIEW_LIMIT, VIEW_LIMIT, VIEW_LIMIT, OBSTACLE]
            );
            assert_eq!(out.ranges, vec![1.0, 1.0, 3.0, 3.0, 2.5]);
            assert_eq!(&out.near_limits[..4], &[0.2; 4]);
            assert!(out.near_limits[4].is_nan());
        }
    }

    #[test]
    fn chaining_needs_no_particular_camera_order() {
        use bin_kind::*;
        let bins = BinSpec {
            count: 1,
            angle_min: 0.0,
            increment: 1.0,
        };
        let near = scan(&bins, &[(0, VIEW_LIMIT, 1.0, 0.2)]);
        let middle = scan(&bins, &[(0, VIEW_LIMIT, 2.0, 1.0)]);
        let far = scan(&bins, &[(0, VIEW_LIMIT, 3.0, 2.0)]);
        // Farthest first: each pass over the scans extends the stretch by one of them.
        let mut out = PolarScan::new(&bins);
        fuse(&[Some(&far), Some(&middle), Some(&near)], &mut out);
        assert_eq!(
            (out.kinds[0], out.ranges[0], out.near_limits[0]),
            (VIEW_LIMIT, 3.0, 0.2)
        );
    }

    #[test]
    fn ranges_that_are_not_finite_numbers_never_read_as_free() {
        use bin_kind::*;
        let bins = BinSpec {
            count: 4,
            angle_min: 0.0,
            increment: 1.0,
        };
        let good = scan(
            &bins,
            &[
                (0, VIEW_LIMIT, 1.0, 0.2),
                (1, VIEW_LIMIT, 1.0, 0.2),
                (2, VIEW_LIMIT, 1.0, 0.2),
            ],
        );
        let bad = scan(
            &bins,
            &[
                (0, VIEW_LIMIT, f32::NAN, 0.5),
                (1, OBSTACLE, f32::INFINITY, 0.5),
                (2, OBSTACLE, f32::NAN, 0.6),
                (3, VIEW_LIMIT, f32::INFINITY, 0.3),
            ],
        );
        let mut out = PolarScan::new(&bins);
        fuse(&[Some(&good), Some(&bad)], &mut out);
        // 0: a NaN stretch extends nothing; 1, 2: an obstacle without a usable range is one at
        // the mower; 3: "free to infinity" is not a seen stretch, so nothing is known.
        assert_eq!(out.kinds, vec![VIEW_LIMIT, OBSTACLE, OBSTACLE, UNKNOWN]);
        assert_eq!(&out.ranges[..3], &[1.0, 0.0, 0.0]);
        assert!(out.ranges[3].is_nan() && out.near_limits[3].is_nan());
    }

    #[test]
    fn a_scan_is_copied_into_the_message_with_unknown_padding() {
        let bins = BinSpec {
            count: 4,
            angle_min: 0.0,
            increment: 1.0,
        };
        let s = scan(&bins, &[(1, bin_kind::OBSTACLE, 0.9, 0.4)]);
        let mut msg = crate::msg::Freespace {
            header: crate::msg::Header::new(),
            angle_min: 0.0,
            angle_increment: 1.0,
            bin_count: 0,
            camera_count: 1,
            ranges: [0.0; crate::msg::MAX_BINS],
            near_limits: [0.0; crate::msg::MAX_BINS],
            kinds: [7; crate::msg::MAX_BINS],
        };
        s.write_to(&mut msg);
        assert_eq!(msg.bin_count, 4);
        assert_eq!(msg.kinds[1], bin_kind::OBSTACLE);
        assert_eq!(msg.ranges[1], 0.9);
        assert_eq!(msg.kinds[0], bin_kind::UNKNOWN);
        assert!(msg.ranges[0].is_nan() && msg.ranges[100].is_nan());
        assert_eq!(msg.kinds[100], bin_kind::UNKNOWN);
    }
}

//! Ground projection of a block-grid grass mask into one camera's polar scan.
//!
//! Everything that depends only on the camera, the grid and the bins is computed once in
//! [`GroundProjector::new`]; [`GroundProjector::scan`] is then a table walk with no allocation
//! and no trigonometry (a few thousand adds per frame).
//!
//! What a frame says, per grid column: walk the cells bottom → top; the cells below the first
//! non-grass cell are verified ground; that cell's bottom edge is where the obstacle stands on
//! the ground (its ground-contact point), and everything above it in the image is hidden behind
//! the obstacle. So the region "not verified free" of column `c` with lowest obstacle row `k` is
//! the part of the column's pixel span from cell k's bottom edge up to the top of the grid.
//! The tables hold, for each cell (k, c), every bin that region's ground projection touches and
//! the nearest range it reaches in that bin (sampled at 1 px across the column and at every cell
//! edge plus every 2 px vertically; a bin that leaves the region through a column side between
//! two sampled rows is given the lower row's nearest range, so sampling never makes a range
//! farther than the obstacle). With a camera at the robot origin the nearest point is the
//! contact edge itself; with an offset camera the column's rays are not radial from the robot
//! origin, and the hidden region also caps the bins it crosses (conservative, never optimistic).
//!
//! Footprint per bin (the visible ground, independent of the frame): rays from the robot origin
//! across the bin (5 sub-rays, both edges included) are marched outwards and each point is
//! projected into the image; the ground a ray sees is where it lands inside the grid's pixel
//! coverage (the block grid may leave a few pixels at the right/bottom edge uncovered; those
//! are not seen) and within `max_range`. A bin is in the footprint only when every sub-ray sees
//! ground; its near limit is the farthest entry and its far limit (the VIEW_LIMIT range) the
//! nearest exit of the sub-rays, so the whole bin is seen between the two (checked against 33
//! rays per bin; the entry is largest at a bin edge where the view's near boundary is convex). For a down-tilted camera the far exit is the ground under the grid's top
//! edge; for one that sees the horizon it is `max_range`.
//!
//! Block quantisation ([`ContactRow`]): the contract's contact is the bottom edge of the lowest
//! non-grass block. The thesis classifier flags a block once roughly half of it is obstacle
//! (hue: more than 50 % grass-hued pixels needed; the texture statistics fail earlier), so the
//! lowest flagged block's bottom edge sits ≈ half a block below the true contact, and with
//! non-overlapping blocks the estimate also jumps in whole blocks. Measured on the synthetic
//! scene (tests/geometry.rs; rig front camera, box at 0.90 m, post at 1.11 m from the origin):
//!
//! | grid (31-px blocks) | bottom edge (default) | block centre |
//! |---|---|---|
//! | stride 31 (thesis)  | +1.6 / +1.2 cm | +4.4 / +4.8 cm |
//! | stride 8 (overlap)  | −2.6 / −3.4 cm | −0.02 / −0.02 cm |
//!
//! So with overlapping blocks the bottom edge is conservative (nearer) by about half a block of
//! ground, and the block centre is unbiased; with the thesis's non-overlapping grid neither is
//! better than ≈ ±5 cm, and the bottom edge is not even safe there (a block with a third of
//! obstacle in it may still vote grass). Use `stride < block` for ranging.

use crate::msg::bin_kind;
use crate::vision::{BlockGrid, Segmentation};

use super::camera::{CameraCalibration, CameraModel};
use super::polar::{BinSpec, PolarScan};
use super::GeometryError;
use nalgebra::Point3;

/// Default farthest ground range a camera reports (m). Beyond ≈ 5 m a DFK 21AF04 at 0.75 m sees
/// the ground at ≈ 8.5° depression, where one pixel row spans ≈ 4.7 cm of ground and a 31-px
/// block ≈ 1.5 m: a range from there is no longer a measurement.
pub const DEFAULT_MAX_RANGE: f64 = 5.0;

/// Where inside the lowest non-grass block of a column the obstacle is taken to stand.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ContactRow {
    /// The block's bottom edge (its lowest image row): the contract's definition. A block that
    /// is only partly obstacle already counts, so the range is biased nearer by up to one block
    /// height (in pixels) at the obstacle's range.
    #[default]
    BottomEdge,
    /// The block's middle row. The thesis's classifier decides a block by majority-like rules
    /// (hue: more than half of the pixels), so on an overlapping grid (stride < block) the
    /// lowest non-grass block is the one about half covered by the obstacle and its middle
    /// row is the unbiased estimate of the contact (measured: tests/geometry.rs, synthetic
    /// scene). Not conservative: can be farther than the truth by the classifier's jitter.
    BlockCentre,
}

impl ContactRow {
    /// Contact line's offset below the block's top edge, in blocks (0 = top edge).
    fn fraction(self) -> f64 {
        match self {
            ContactRow::BottomEdge => 1.0,
            ContactRow::BlockCentre => 0.5,
        }
    }
}

/// Knobs of [`GroundProjector::with_options`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProjectorOptions {
    /// Farthest ground range reported (m); see [`DEFAULT_MAX_RANGE`].
    pub max_range: f64,
    /// Contact row inside the lowest obstacle block.
    pub contact: ContactRow,
}

impl Default for ProjectorOptions {
    fn default() -> Self {
        Self {
            max_range: DEFAULT_MAX_RANGE,
            contact: ContactRow::BottomEdge,
        }
    }
}

/// Intervals between the sub-rays per bin used to find the footprint (so `SUBRAYS + 1` rays,
/// both bin edges included).
const SUBRAYS: usize = 4;
/// Step of the footprint ray march (m); each crossing is then refined by bisection.
const MARCH_STEP: f64 = 0.01;

/// The projector checks that a grid has no gaps between cells (stride <= block), which the
/// per-column contact search needs; `vision::BlockGrid` itself also allows sparser grids.
fn validate_grid(grid: &BlockGrid) -> Result<(), GeometryError> {
    let ok = grid.block > 0
        && grid.stride > 0
        && grid.stride <= grid.block
        && grid.cols > 0
        && grid.rows > 0
        && grid.covered_width() <= grid.width
        && grid.covered_height() <= grid.height;
    if ok {
        Ok(())
    } else {
        Err(GeometryError::Grid {
            reason: format!(
                "grid {grid:?} does not fit its image or has gaps (need 0 < stride <= block)"
            ),
        })
    }
}

/// Precomputed ground projection of one camera on one grid (see the module docs).
#[derive(Clone, Debug)]
pub struct GroundProjector {
    grid: BlockGrid,
    bins: BinSpec,
    max_range: f64,
    contact: ContactRow,
    model: CameraModel,
    position: (f64, f64),
    near: Vec<f32>,
    far: Vec<f32>,
    base_kinds: Vec<u8>,
    /// `offsets[cell]..offsets[cell+1]` index `entry_bins` / `entry_ranges`; of those, the
    /// entries before `outside_from[cell]` are inside the footprint (range below the bin's far
    /// limit), the rest are outside obstacles. Split once here, so the per-frame walk has no
    /// test per entry.
    offsets: Vec<u32>,
    outside_from: Vec<u32>,
    entry_bins: Vec<u16>,
    entry_ranges: Vec<f32>,
}

impl GroundProjector {
    /// The contract constructor: tables for camera `cal` on the vision grid `grid`, with
    /// [`DEFAULT_MAX_RANGE`]. Overlapping grids (stride < block) are fine; grids with gaps
    /// (stride > block) are refused (the gaps would be counted as seen).
    ///
    /// # Errors
    /// As [`Self::with_grid`].
    pub fn new(
        cal: &CameraCalibration,
        grid: &BlockGrid,
        bins: &BinSpec,
    ) -> Result<Self, GeometryError> {
        Self::with_grid(cal, *grid, bins)
    }

    /// This camera's scan from a segmentation (see [`Self::scan_mask`]). A segmentation on a
    /// different grid than the projector's gives an all-UNKNOWN scan. No allocation.
    pub fn scan(&self, seg: &Segmentation, out: &mut PolarScan) {
        if seg.grid != self.grid {
            debug_assert!(
                false,
                "segmentation grid {:?} != projector grid {:?}",
                seg.grid, self.grid
            );
            out.set_unknown();
            return;
        }
        self.scan_mask(&seg.grass, out);
    }

    /// Builds the tables with [`DEFAULT_MAX_RANGE`].
    ///
    /// # Errors
    /// The grid does not match the camera's image size, the grid or bins are inconsistent, or
    /// the camera sees no ground at all within range (e.g. mounted below the ground or looking
    /// up).
    pub fn with_grid(
        cal: &CameraCalibration,
        grid: BlockGrid,
        bins: &BinSpec,
    ) -> Result<Self, GeometryError> {
        Self::with_options(cal, grid, bins, ProjectorOptions::default())
    }

    /// Builds the tables with explicit options.
    pub fn with_options(
        cal: &CameraCalibration,
        grid: BlockGrid,
        bins: &BinSpec,
        options: ProjectorOptions,
    ) -> Result<Self, GeometryError> {
        let max_range = options.max_range;
        validate_grid(&grid)?;
        bins.validate()?;
        if bins.count > u16::MAX as usize {
            return Err(GeometryError::Bins {
                reason: format!("{} bins do not fit the u16 bin tables", bins.count),
            });
        }
        let intr = &cal.intrinsics;
        intr.validate("calibration")?;
        if grid.width != intr.width || grid.height != intr.height {
            return Err(GeometryError::Grid {
                reason: format!(
                    "grid is for {}x{} images, camera delivers {}x{}",
                    grid.width, grid.height, intr.width, intr.height
                ),
            });
        }
        if !(max_range.is_finite() && max_range > 0.0) {
            return Err(GeometryError::Grid {
                reason: format!("max range {max_range} must be finite and > 0"),
            });
        }
        let model = cal.model();
        let lattice = Lattice::new(&model, &grid, bins, max_range, options.contact);
        let (near, far, base_kinds) = footprint(&model, &grid, bins, max_range, &lattice);
        if !base_kinds.iter().any(|&k| k != bin_kind::UNKNOWN) {
            return Err(GeometryError::NoGround {
                reason: format!(
                    "camera at z = {:.3} m, pitch {:.1}° sees no ground within {max_range} m",
                    cal.pose.z,
                    cal.pose.pitch.to_degrees()
                ),
            });
        }
        let (offsets, mut entry_bins, mut entry_ranges) = cell_tables(&grid, bins, &lattice);
        let outside_from = split_inside_first(
            &offsets,
            &mut entry_bins,
            &mut entry_ranges,
            &base_kinds,
            &far,
        );
        Ok(Self {
            grid,
            bins: *bins,
            max_range,
            contact: options.contact,
            model,
            position: (cal.pose.x, cal.pose.y),
            near,
            far,
            base_kinds,
            offsets,
            outside_from,
            entry_bins,
            entry_ranges,
        })
    }

    /// This camera's scan from a grass mask (`grass[row * cols + col]`, true = verified grass):
    /// bins outside the footprint UNKNOWN, bins inside VIEW_LIMIT at the far limit unless an
    /// obstacle region is nearer (OBSTACLE). An obstacle region in a bin outside the footprint,
    /// or in a bin only from its far limit on, goes to the scan's outside obstacles for
    /// fusion. A mask of the wrong length, or an `out` with the wrong bin count, gives an
    /// all-UNKNOWN scan (never a made-up one). No allocation.
    pub fn scan_mask(&self, grass: &[bool], out: &mut PolarScan) {
        let n = self.bins.count;
        if out.len() != n || grass.len() != self.grid.len() {
            // The same in debug and release builds, so the test below covers what runs.
            out.set_unknown();
            return;
        }
        out.ranges.copy_from_slice(&self.far);
        out.near_limits.copy_from_slice(&self.near);
        out.kinds.copy_from_slice(&self.base_kinds);
        out.outside_obstacles.fill(f32::INFINITY);
        let cols = self.grid.cols;
        for c in 0..cols {
            let lowest_obstacle = (0..self.grid.rows).rev().find(|&r| !grass[r * cols + c]);
            let Some(r) = lowest_obstacle else { continue };
            let cell = r * cols + c;
            let (a, m, b) = (
                self.offsets[cell] as usize,
                self.outside_from[cell] as usize,
                self.offsets[cell + 1] as usize,
            );
            for (&bin, &range) in self.entry_bins[a..m].iter().zip(&self.entry_ranges[a..m]) {
                let bin = bin as usize;
                if range < out.ranges[bin] {
                    out.ranges[bin] = range;
                    out.kinds[bin] = bin_kind::OBSTACLE;
                }
            }
            for (&bin, &range) in self.entry_bins[m..b].iter().zip(&self.entry_ranges[m..b]) {
                let o = &mut out.outside_obstacles[bin as usize];
                *o = o.min(range);
            }
        }
    }

    /// The slow oracle for [`Self::scan_mask`], from first principles and without the tables:
    /// per bin, rays from the robot origin (the same sub-rays as the footprint) are marched
    /// over the ground; each point is projected into the image, and it is blocked when it
    /// lies, in some grid column that contains it, at or above that column's contact line
    /// (the lowest non-grass cell's). The bin's range is the nearest sub-ray event (blocked
    /// point → OBSTACLE, leaving the visible ground → VIEW_LIMIT). Its outside obstacles, in a
    /// bin it reports as VIEW_LIMIT or does not cover, are the nearest blocked point of any
    /// sub-ray, wherever the ray is seen. Tests only.
    pub fn scan_reference(&self, grass: &[bool], out: &mut PolarScan) {
        let g = self.grid;
        out.set_unknown();
        if grass.len() != g.len() || out.len() != self.bins.count {
            return;
        }
        let contact_y: Vec<Option<f64>> = (0..g.cols)
            .map(|c| {
                (0..g.rows)
                    .rev()
                    .find(|&r| !grass[r * g.cols + c])
                    .map(|r| (r * g.stride) as f64 - 0.5 + self.contact.fraction() * g.block as f64)
            })
            .collect();
        // columns c with u in [c*stride - 0.5, c*stride + block - 0.5]
        let blocked = |(u, v): (f64, f64)| {
            let first = ((u + 0.5 - g.block as f64) / g.stride as f64)
                .ceil()
                .max(0.0) as usize;
            let last = (((u + 0.5) / g.stride as f64).floor() as usize).min(g.cols - 1);
            (first..=last).any(|c| contact_y[c].is_some_and(|y| v <= y))
        };
        let view = View::new(&self.model, &g);
        let bisect = |bearing: f64, mut no: f64, mut yes: f64, pred: &dyn Fn(f64) -> bool| {
            for _ in 0..40 {
                let mid = 0.5 * (no + yes);
                if pred(mid) {
                    yes = mid;
                } else {
                    no = mid;
                }
            }
            let _ = bearing;
            yes
        };
        let steps = (self.max_range / MARCH_STEP).ceil() as usize;
        for b in 0..self.bins.count {
            // Outside obstacles: the first blocked point of every sub-ray, wherever it is seen.
            let mut blocked_at = f64::INFINITY;
            for bearing in subray_bearings(&self.bins, b) {
                let hit = |r: f64| view.pixel(bearing, r).is_some_and(blocked);
                let mut prev = 0.0;
                for s in 1..=steps {
                    let r = (s as f64 * MARCH_STEP).min(self.max_range);
                    if hit(r) {
                        blocked_at = blocked_at.min(bisect(bearing, prev, r, &hit));
                        break;
                    }
                    prev = r;
                }
            }
            let (mut near, mut event, mut obstacle, mut all) = (0.0f64, f64::INFINITY, false, true);
            let mut exit = f64::INFINITY;
            for bearing in subray_bearings(&self.bins, b) {
                let sees = |r: f64| view.pixel(bearing, r).is_some();
                let hit = |r: f64| view.pixel(bearing, r).is_some_and(blocked);
                let mut entered = None;
                let mut first: Option<(f64, bool)> = None;
                let mut prev = 0.0;
                for s in 1..=steps {
                    let r = (s as f64 * MARCH_STEP).min(self.max_range);
                    match (entered, view.pixel(bearing, r)) {
                        (None, Some(px)) => {
                            entered = Some(bisect(bearing, prev, r, &sees));
                            if blocked(px) {
                                first = Some((bisect(bearing, prev, r, &hit), true));
                                break;
                            }
                        }
                        (Some(_), Some(px)) if blocked(px) => {
                            first = Some((bisect(bearing, prev, r, &hit), true));
                            break;
                        }
                        (Some(_), None) => {
                            first = Some((bisect(bearing, r, prev, &sees), false));
                            break;
                        }
                        _ => {}
                    }
                    prev = r;
                }
                let Some(e) = entered else {
                    all = false;
                    break;
                };
                near = near.max(e);
                // Where the ray leaves the view, past any obstacle (for the bin's coverage).
                exit = exit.min(
                    march_through_view(&view, bearing, self.max_range).map_or(e, |(_, out)| out),
                );
                let (r, is_obstacle) = first.unwrap_or((self.max_range, false));
                if r < event {
                    event = r;
                    obstacle = is_obstacle;
                }
            }
            if all && near < exit {
                out.near_limits[b] = near as f32;
                out.ranges[b] = event as f32;
                out.kinds[b] = if obstacle {
                    bin_kind::OBSTACLE
                } else {
                    bin_kind::VIEW_LIMIT
                };
            }
            if out.kinds[b] != bin_kind::OBSTACLE {
                out.outside_obstacles[b] = blocked_at as f32;
            }
        }
    }

    pub fn grid(&self) -> BlockGrid {
        self.grid
    }

    pub fn bins(&self) -> &BinSpec {
        &self.bins
    }

    pub fn max_range(&self) -> f64 {
        self.max_range
    }

    /// Camera position (x, y) on the robot, m.
    pub fn camera_position(&self) -> (f64, f64) {
        self.position
    }

    /// Whether bin `b` is in this camera's footprint.
    pub fn covers(&self, b: usize) -> bool {
        self.base_kinds
            .get(b)
            .is_some_and(|&k| k != bin_kind::UNKNOWN)
    }

    /// Near limit of the visible ground per bin (NaN outside the footprint).
    pub fn near_limits(&self) -> &[f32] {
        &self.near
    }

    /// Far limit of the visible ground per bin (NaN outside the footprint).
    pub fn far_limits(&self) -> &[f32] {
        &self.far
    }
}

/// Ground projections of image points on a lattice: x at every half-integer (pixel edges) of
/// the grid's coverage, y at every cell bottom edge and every 2 px in between.
struct Lattice {
    ys: Vec<f64>,
    /// For each y index, which cell row has its bottom edge there.
    edge_row: Vec<Option<usize>>,
    nx: usize,
    /// `hits[yi * nx + xi]`: (bin, range) of the ground point, if it is on the ground within
    /// range and inside the bin spec.
    hits: Vec<Option<(u16, f32)>>,
}

impl Lattice {
    fn new(
        model: &CameraModel,
        grid: &BlockGrid,
        bins: &BinSpec,
        max_range: f64,
        contact: ContactRow,
    ) -> Self {
        let nx = grid.covered_width() + 1;
        let mut rows: Vec<(f64, Option<usize>)> = Vec::new();
        let mut y = -0.5;
        let bottom = grid.covered_height() as f64 - 0.5;
        while y < bottom {
            rows.push((y, None));
            y += 2.0;
        }
        rows.push((bottom, None));
        for k in 0..grid.rows {
            let contact_y = (k * grid.stride) as f64 - 0.5 + contact.fraction() * grid.block as f64;
            rows.push((contact_y, Some(k)));
        }
        // by y, and at equal y the contact edge (Some) first so dedup keeps it
        rows.sort_by(|a, b| a.0.total_cmp(&b.0).then(b.1.is_some().cmp(&a.1.is_some())));
        rows.dedup_by(|later, earlier| later.0 == earlier.0);
        let (ys, edge_row): (Vec<f64>, Vec<Option<usize>>) = rows.into_iter().unzip();
        let mut hits = Vec::with_capacity(ys.len() * nx);
        for &y in &ys {
            for xi in 0..nx {
                let x = xi as f64 - 0.5;
                let hit = model.pixel_to_ground(x, y).and_then(|(gx, gy)| {
                    let r = gx.hypot(gy);
                    if r > max_range {
                        return None;
                    }
                    let b = bins.bin_of(gy.atan2(gx))?;
                    Some((b as u16, r as f32))
                });
                hits.push(hit);
            }
        }
        Self {
            ys,
            edge_row,
            nx,
            hits,
        }
    }
}

/// Which ground points a camera's grid sees: the ground → pixel map with the grid's pixel
/// coverage and a domain guard for the distortion polynomial.
struct View<'a> {
    model: &'a CameraModel,
    lim_x: f64,
    lim_y: f64,
    umax: f64,
    vmax: f64,
}

impl<'a> View<'a> {
    fn new(model: &'a CameraModel, grid: &BlockGrid) -> Self {
        // Accept only points whose undistorted normalised coordinates are within 1.25x of the
        // image border's: a polynomial that folds over far outside the image would otherwise
        // map them back inside.
        let intr = &model.intrinsics;
        let mut lim_x: f64 = 0.0;
        let mut lim_y: f64 = 0.0;
        let (w, h) = (intr.width as f64 - 0.5, intr.height as f64 - 0.5);
        for (u, v) in [
            (-0.5, -0.5),
            (w, -0.5),
            (-0.5, h),
            (w, h),
            (intr.cx, -0.5),
            (intr.cx, h),
            (-0.5, intr.cy),
            (w, intr.cy),
        ] {
            if let Some((x, y)) = intr.undistort_within(
                (u - intr.cx) / intr.fx,
                (v - intr.cy) / intr.fy,
                model.fold_radius,
            ) {
                lim_x = lim_x.max(x.abs());
                lim_y = lim_y.max(y.abs());
            }
        }
        Self {
            model,
            lim_x: lim_x * 1.25,
            lim_y: lim_y * 1.25,
            umax: grid.covered_width() as f64 - 0.5,
            vmax: grid.covered_height() as f64 - 0.5,
        }
    }

    /// The pixel at which the ground point at (bearing, range) from the robot origin is seen,
    /// if the grid covers it.
    fn pixel(&self, bearing: f64, r: f64) -> Option<(f64, f64)> {
        let p = Point3::new(r * bearing.cos(), r * bearing.sin(), 0.0);
        let ((u, v), (x, y)) = self.model.project_with_normalized(p)?;
        // Beyond the fold the polynomial images ground a second time onto real pixels (a
        // ghost the camera does not see): never part of the footprint.
        (x.abs() <= self.lim_x
            && y.abs() <= self.lim_y
            && self
                .model
                .intrinsics
                .in_fold_free_domain(x, y, self.model.fold_radius)
            && (-0.5..=self.umax).contains(&u)
            && (-0.5..=self.vmax).contains(&v))
        .then_some((u, v))
    }
}

/// Per-bin near/far limits and base kinds (VIEW_LIMIT inside the footprint, UNKNOWN outside).
fn footprint(
    model: &CameraModel,
    grid: &BlockGrid,
    bins: &BinSpec,
    max_range: f64,
    lattice: &Lattice,
) -> (Vec<f32>, Vec<f32>, Vec<u8>) {
    let n = bins.count;
    let mut near = vec![f32::NAN; n];
    let mut far = vec![f32::NAN; n];
    let mut kinds = vec![bin_kind::UNKNOWN; n];
    // Candidate bins: those the lattice touches, widened by one bin each side.
    let mut candidate = vec![false; n];
    for &(b, _) in lattice.hits.iter().flatten() {
        let b = b as usize;
        candidate[b] = true;
        if b > 0 {
            candidate[b - 1] = true;
        } else if bins.bin_of(bins.start(0) - 1e-9).is_some() {
            candidate[n - 1] = true;
        }
        if b + 1 < n {
            candidate[b + 1] = true;
        } else if bins.bin_of(bins.start(n)).is_some() {
            candidate[0] = true;
        }
    }
    let view = View::new(model, grid);
    for b in 0..n {
        if !candidate[b] {
            continue;
        }
        // Every sub-ray must see ground. The near limit is the farthest entry: nearer than it,
        // some part of the bin is not seen, so no obstacle there could be (the safe side).
        // The far limit is the nearest exit, for the same reason.
        let mut b_near: f64 = 0.0;
        let mut b_far = f64::INFINITY;
        let mut all = true;
        for bearing in subray_bearings(bins, b) {
            let Some((enter, exit)) = march_through_view(&view, bearing, max_range) else {
                all = false;
                break;
            };
            b_near = b_near.max(enter);
            b_far = b_far.min(exit);
        }
        // A sliver at a corner of the view, where one edge ray enters beyond the point where
        // another leaves, has no stretch seen by the whole bin: not in the footprint.
        if all && b_near < b_far {
            near[b] = b_near as f32;
            far[b] = b_far as f32;
            kinds[b] = bin_kind::VIEW_LIMIT;
        }
    }
    (near, far, kinds)
}

/// The bearings of bin `b`'s sub-rays: both edges and [`SUBRAYS`] - 1 between them. The
/// edges are included because the entry range over a bin is largest at one of them wherever
/// the near boundary of the view is convex (the ground under the image's bottom row), so
/// sampling them makes the near limit exact there rather than up to a bin's width optimistic.
fn subray_bearings(bins: &BinSpec, b: usize) -> impl Iterator<Item = f64> + '_ {
    let start = bins.start(b);
    let increment = bins.increment as f64;
    (0..=SUBRAYS).map(move |j| start + increment * j as f64 / SUBRAYS as f64)
}

/// Marches one ray from the robot origin outwards: where it first sees ground and where it
/// leaves the view again (`max_range` if it does not), each crossing refined by bisection;
/// `None` when it sees no ground within `max_range`.
fn march_through_view(view: &View, bearing: f64, max_range: f64) -> Option<(f64, f64)> {
    let sees = |r: f64| view.pixel(bearing, r).is_some();
    let bisect = |mut outside: f64, mut inside: f64| -> f64 {
        for _ in 0..40 {
            let mid = 0.5 * (outside + inside);
            if sees(mid) {
                inside = mid;
            } else {
                outside = mid;
            }
        }
        inside
    };
    let steps = (max_range / MARCH_STEP).ceil() as usize;
    let mut enter = None;
    let mut prev = 0.0;
    for s in 1..=steps {
        let r = (s as f64 * MARCH_STEP).min(max_range);
        match (enter, sees(r)) {
            (None, true) => enter = Some(bisect(prev, r)),
            (Some(e), false) => return Some((e, bisect(r, prev))),
            _ => {}
        }
        prev = r;
    }
    enter.map(|e| (e, max_range))
}

/// For each cell (k, c): the bins touched by column c's region from cell k's bottom edge to the
/// top of the grid, with the nearest range in each (see the module docs). Bins outside the
/// footprint (seen only in part) are kept: their obstacles are the scan's outside obstacles.
fn cell_tables(
    grid: &BlockGrid,
    bins: &BinSpec,
    lattice: &Lattice,
) -> (Vec<u32>, Vec<u16>, Vec<f32>) {
    let cells = grid.len();
    let mut per_cell: Vec<Vec<(u16, f32)>> = vec![Vec::new(); cells];
    let mut best = vec![f32::INFINITY; bins.count];
    let mut touched: Vec<usize> = Vec::new();
    let (mut above, mut here): (Vec<usize>, Vec<usize>) = (Vec::new(), Vec::new());
    for c in 0..grid.cols {
        let x0 = c * grid.stride;
        let x1 = x0 + grid.block; // inclusive lattice index of the right edge
        for &b in &touched {
            best[b] = f32::INFINITY;
        }
        touched.clear();
        above.clear();
        for (yi, edge) in lattice.edge_row.iter().enumerate() {
            let row = &lattice.hits[yi * lattice.nx..(yi + 1) * lattice.nx];
            here.clear();
            let mut row_nearest = f32::INFINITY;
            for &(b, r) in row[x0..=x1].iter().flatten() {
                let b = b as usize;
                row_nearest = row_nearest.min(r);
                if best[b].is_infinite() {
                    touched.push(b);
                }
                if r < best[b] {
                    best[b] = r;
                }
                here.push(b);
            }
            // A bin in the row above but not in this one leaves the strip through a column
            // side between the two rows, nearer than any sampled point of it: bounded by this
            // row's nearest point (ranges fall towards the image bottom), so a side hit is
            // never farther than the obstacle it stands for.
            for &b in &above {
                if !here.contains(&b) && row_nearest < best[b] {
                    best[b] = row_nearest;
                }
            }
            std::mem::swap(&mut above, &mut here);
            if let Some(k) = *edge {
                let mut list: Vec<(u16, f32)> =
                    touched.iter().map(|&b| (b as u16, best[b])).collect();
                list.sort_unstable_by_key(|e| e.0);
                per_cell[k * grid.cols + c] = list;
            }
        }
        debug_assert!(lattice.ys.windows(2).all(|w| w[0] < w[1]));
    }
    let mut offsets = Vec::with_capacity(cells + 1);
    let mut entry_bins = Vec::new();
    let mut entry_ranges = Vec::new();
    offsets.push(0u32);
    for list in per_cell {
        for (b, r) in list {
            entry_bins.push(b);
            entry_ranges.push(r);
        }
        offsets.push(entry_bins.len() as u32);
    }
    (offsets, entry_bins, entry_ranges)
}

/// Orders each cell's entries inside the footprint first (known bin, range below its far
/// limit), the outside obstacles after them; returns where each cell's outside part starts.
fn split_inside_first(
    offsets: &[u32],
    bins: &mut [u16],
    ranges: &mut [f32],
    base_kinds: &[u8],
    far: &[f32],
) -> Vec<u32> {
    let inside =
        |b: u16, r: f32| base_kinds[b as usize] != bin_kind::UNKNOWN && r < far[b as usize];
    let mut outside_from = Vec::with_capacity(offsets.len().saturating_sub(1));
    for w in offsets.windows(2) {
        let (a, b) = (w[0] as usize, w[1] as usize);
        let mut cell: Vec<(u16, f32)> = bins[a..b]
            .iter()
            .copied()
            .zip(ranges[a..b].iter().copied())
            .collect();
        // Stable: inside entries keep their bin order, and so do the outside ones.
        cell.sort_by_key(|&(b, r)| !inside(b, r));
        let n_inside = cell.iter().filter(|&&(b, r)| inside(b, r)).count();
        for (k, (b, r)) in cell.into_iter().enumerate() {
            bins[a + k] = b;
            ranges[a + k] = r;
        }
        outside_from.push((a + n_inside) as u32);
    }
    outside_from
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::camera::{Intrinsics, Pose};
    use crate::geometry::fuse;
    use proptest::prelude::*;

    fn distorted() -> Intrinsics {
        Intrinsics {
            k1: -0.30,
            k2: 0.12,
            p1: 0.0007,
            p2: -0.0004,
            k3: -0.02,
            cx: 322.6,
            cy: 236.9,
            ..Intrinsics::dfk21af04()
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 6, ..ProptestConfig::default() })]

        /// The table walk agrees with the first-principles oracle: the same footprint, never a
        /// farther range than the oracle (5 mm for rounding; before a bin leaving a column side
        /// between two lattice rows was bounded by the next row, the tables' 2-px vertical
        /// sampling let one be 16 mm farther, saved in proptest-regressions), and the same kind
        /// and range (1 cm) on most bins (typically 85–95 %; the
        /// bound is ≥ 2/3 because CI met a stride-8 mask with many obstacle columns at 74 of
        /// 99, saved in proptest-regressions). The rest are bins that a column boundary
        /// crosses: the tables take the nearest point anywhere in the bin's wedge, the oracle
        /// only sees its 5 sub-rays (so the tables are nearer, never farther: asserted on every
        /// bin above, and that is the safety property).
        #[test]
        fn the_table_scan_agrees_with_the_ray_marching_oracle(
            yaw in -180.0f64..180.0,
            pitch in 35.0f64..60.0,
            roll in -5.0f64..5.0,
            offset in 0.0f64..0.35,
            stride in prop::sample::select(vec![31usize, 16, 8]),
            centre in any::<bool>(),
            distort in any::<bool>(),
            lowest in prop::collection::vec(prop::option::weighted(0.4, 0usize..60), 80),
        ) {
            let (s, c) = yaw.to_radians().sin_cos();
            let cal = CameraCalibration {
                intrinsics: if distort { distorted() } else { Intrinsics::dfk21af04() },
                pose: Pose::from_degrees(offset * c, offset * s, 0.75, yaw, pitch, roll),
            };
            let grid = BlockGrid::new(640, 480, 31, stride).unwrap();
            let bins = BinSpec::default();
            let options = ProjectorOptions {
                contact: if centre { ContactRow::BlockCentre } else { ContactRow::BottomEdge },
                max_range: 2.5,
            };
            let p = GroundProjector::with_options(&cal, grid, &bins, options).unwrap();
            let mut grass = vec![true; grid.len()];
            for col in 0..grid.cols {
                if let Some(r) = lowest[col % lowest.len()] {
                    grass[(r % grid.rows) * grid.cols + col] = false;
                }
            }
            let mut fast = PolarScan::new(&bins);
            let mut slow = PolarScan::new(&bins);
            p.scan_mask(&grass, &mut fast);
            p.scan_reference(&grass, &mut slow);
            let (mut covered, mut agree) = (0usize, 0usize);
            for b in 0..bins.count {
                prop_assert_eq!(fast.kinds[b] == bin_kind::UNKNOWN, slow.kinds[b] == bin_kind::UNKNOWN, "coverage of bin {}", b);
                if fast.kinds[b] == bin_kind::UNKNOWN {
                    continue;
                }
                covered += 1;
                prop_assert!((fast.near_limits[b] - slow.near_limits[b]).abs() < 1e-4);
                prop_assert!(fast.ranges[b] <= slow.ranges[b] + 0.005,
                    "bin {}: table {} ({}) farther than oracle {} ({})", b, fast.ranges[b], fast.kinds[b], slow.ranges[b], slow.kinds[b]);
                if fast.kinds[b] == slow.kinds[b] && (fast.ranges[b] - slow.ranges[b]).abs() <= 0.01 {
                    agree += 1;
                }
            }
            prop_assert!(covered > 50);
            prop_assert!(agree * 3 >= covered * 2, "only {} of {} bins agree", agree, covered);
            // Every obstacle the oracle sees outside a bin's whole view, the tables see too, and
            // never farther (where the tables found an obstacle inside, it stands for it).
            for b in 0..bins.count {
                if fast.kinds[b] != bin_kind::OBSTACLE && slow.outside_obstacles[b].is_finite() {
                    prop_assert!(fast.outside_obstacles[b] <= slow.outside_obstacles[b] + 0.005,
                        "bin {} ({}): outside obstacle {} in the tables, {} in the oracle",
                        b, fast.kinds[b], fast.outside_obstacles[b], slow.outside_obstacles[b]);
                }
            }
        }
    }

    #[test]
    fn a_mask_of_the_wrong_size_gives_an_unknown_scan() {
        let cal = CameraCalibration::dfk21af04(Pose::from_degrees(0.0, 0.0, 0.75, 0.0, 45.0, 0.0));
        let grid = BlockGrid::new(640, 480, 32, 32).unwrap();
        let bins = BinSpec::default();
        let p = GroundProjector::with_grid(&cal, grid, &bins).unwrap();
        let mut scan = PolarScan::new(&bins);
        p.scan_mask(&vec![true; grid.len()], &mut scan);
        assert!(scan.kinds.contains(&bin_kind::VIEW_LIMIT));
        p.scan_mask(&[true; 3], &mut scan);
        assert!(scan.kinds.iter().all(|&k| k == bin_kind::UNKNOWN));
        assert!(scan.ranges.iter().all(|r| r.is_nan()));
        // and a scan of the wrong bin count is reset the same way
        let mut short = PolarScan::new(&BinSpec {
            count: 36,
            ..BinSpec::default()
        });
        short.kinds.fill(bin_kind::VIEW_LIMIT);
        short.ranges.fill(1.0);
        p.scan_mask(&vec![true; grid.len()], &mut short);
        assert!(short.kinds.iter().all(|&k| k == bin_kind::UNKNOWN));
        assert!(short.ranges.iter().all(|r| r.is_nan()));
    }

    /// Two overlapping views: where the left camera sees a bin only in part (its view's edge)
    /// or beyond its far limit, the obstacles it saw there still win over the right camera's
    /// grass in the fused scan.
    #[test]
    fn obstacles_at_the_edge_of_one_view_survive_fusion_with_another_cameras_grass() {
        let grid = BlockGrid::new(640, 480, 31, 16).unwrap();
        let bins = BinSpec::default();
        let pose = |yaw| Pose::from_degrees(0.0, 0.0, 0.75, yaw, 45.0, 0.0);
        let left =
            GroundProjector::with_grid(&CameraCalibration::dfk21af04(pose(0.0)), grid, &bins)
                .unwrap();
        let right =
            GroundProjector::with_grid(&CameraCalibration::dfk21af04(pose(-25.0)), grid, &bins)
                .unwrap();
        let (mut a, mut b, mut fused) = (
            PolarScan::new(&bins),
            PolarScan::new(&bins),
            PolarScan::new(&bins),
        );
        left.scan_mask(&vec![false; grid.len()], &mut a); // nothing verified as grass
        right.scan_mask(&vec![true; grid.len()], &mut b); // all grass
        fuse(&[Some(&a), Some(&b)], &mut fused);
        let edge: Vec<usize> = (0..bins.count)
            .filter(|&i| !left.covers(i) && a.outside_obstacles[i].is_finite() && right.covers(i))
            .collect();
        assert!(!edge.is_empty(), "no bin at the edge of the left view");
        for &i in &edge {
            assert_eq!(fused.kinds[i], bin_kind::OBSTACLE, "bin {i}");
            assert!(fused.ranges[i] <= a.outside_obstacles[i], "bin {i}");
        }
        // Bins the left camera does not see at all keep the right camera's grass.
        let unseen = (0..bins.count)
            .find(|&i| a.outside_obstacles[i].is_infinite() && right.covers(i))
            .expect("a bin only the right camera sees");
        assert_eq!(fused.kinds[unseen], bin_kind::VIEW_LIMIT);
        assert_eq!(fused.ranges[unseen], b.ranges[unseen]);
    }

    #[test]
    fn a_camera_that_sees_no_ground_is_refused() {
        let up = CameraCalibration::dfk21af04(Pose::from_degrees(0.0, 0.0, 0.75, 0.0, -60.0, 0.0));
        let grid = BlockGrid::new(640, 480, 32, 32).unwrap();
        let err = GroundProjector::with_grid(&up, grid, &BinSpec::default()).unwrap_err();
        assert!(err.to_string().contains("no ground"), "{err}");
        let wrong = BlockGrid::new(320, 240, 32, 32).unwrap();
        let cal = CameraCalibration::dfk21af04(Pose::from_degrees(0.0, 0.0, 0.75, 0.0, 45.0, 0.0));
        let err = GroundProjector::with_grid(&cal, wrong, &BinSpec::default()).unwrap_err();
        assert!(err.to_string().contains("320x240"), "{err}");
    }

    /// Every ground point the footprint counts as seen is the one its pixel sees, and with
    /// every block an obstacle no bin reads as a view limit: for a wide lens whose distortion
    /// turns back just outside the picture (beyond the fold it would image ground a second
    /// time onto real pixels, see `View::pixel`) and for the distorted test lens.
    #[test]
    fn every_ground_point_the_footprint_counts_as_seen_is_the_one_its_pixel_sees() {
        let wide = CameraCalibration {
            intrinsics: Intrinsics {
                fx: 400.0,
                fy: 400.0,
                cx: 319.5,
                cy: 239.5,
                k1: -0.145,
                ..Intrinsics::dfk21af04()
            },
            pose: Pose::from_degrees(0.0, 0.0, 0.75, 0.0, 45.0, 0.0),
        };
        let tilted = CameraCalibration {
            intrinsics: distorted(),
            pose: Pose::from_degrees(-0.15, 0.26, 0.75, 120.0, 50.0, 3.0),
        };
        for cal in [wide, tilted] {
            let grid = BlockGrid::new(640, 480, 32, 32).unwrap();
            let bins = BinSpec::default();
            let p = GroundProjector::with_grid(&cal, grid, &bins).unwrap();
            let mut scan = PolarScan::new(&bins);
            p.scan_mask(&vec![false; grid.len()], &mut scan);
            let free: Vec<usize> = (0..bins.count)
                .filter(|&b| scan.kinds[b] == bin_kind::VIEW_LIMIT)
                .collect();
            assert!(
                free.is_empty(),
                "bins free with every block an obstacle: {free:?}"
            );
            let model = cal.model();
            let view = View::new(&model, &grid);
            let mut checked = 0;
            for b in (0..bins.count).filter(|&b| p.covers(b)) {
                let bearing = bins.start(b) + 0.5 * bins.increment as f64;
                let (near, far) = (p.near_limits()[b] as f64, p.far_limits()[b] as f64);
                for r in [near, 0.5 * (near + far), far] {
                    let (u, v) = view.pixel(bearing, r).expect("a seen point has a pixel");
                    let (gx, gy) = model.pixel_to_ground(u, v).expect("its pixel sees ground");
                    let miss = (gx - r * bearing.cos()).hypot(gy - r * bearing.sin());
                    assert!(
                        miss < 1e-3,
                        "bin {b} at {r:.3} m: its pixel sees ground {miss:.3} m away"
                    );
                    checked += 1;
                }
            }
            assert!(checked > 150, "only {checked} points checked");
        }
    }

    /// The footprint's limits are safe over the whole bin, not just at its sampled rays: no
    /// ray of 33 across the bin enters the view farther than the near limit or leaves it
    /// nearer than the far limit (1 mm: the bisection). With the bin's 4 inner rays and the
    /// nearest entry, as before, the reference rig's near limits were up to 3.1 mm too near.
    #[test]
    fn the_footprint_limits_hold_on_every_ray_of_the_bin_not_only_the_sampled_ones() {
        let bins = BinSpec::default();
        let cameras = [
            CameraCalibration::dfk21af04(Pose::from_degrees(0.30, 0.0, 0.75, 0.0, 45.0, 0.0)),
            CameraCalibration {
                intrinsics: distorted(),
                pose: Pose::from_degrees(-0.15, 0.26, 0.75, 120.0, 50.0, 3.0),
            },
        ];
        for cal in &cameras {
            let grid = BlockGrid::new(640, 480, 31, 31).unwrap();
            let p = GroundProjector::with_grid(cal, grid, &bins).unwrap();
            let model = cal.model();
            let view = View::new(&model, &grid);
            let mut covered = 0;
            for b in (0..bins.count).filter(|&b| p.covers(b)) {
                covered += 1;
                let (near, far) = (p.near_limits()[b] as f64, p.far_limits()[b] as f64);
                assert!(
                    near < far,
                    "bin {b}: near limit {near} not below far limit {far}"
                );
                for j in 0..=32 {
                    let bearing = bins.start(b) + bins.increment as f64 * j as f64 / 32.0;
                    let (enter, exit) = march_through_view(&view, bearing, p.max_range())
                        .unwrap_or_else(|| panic!("bin {b}: ray {j} sees no ground"));
                    assert!(
                        enter <= near + 1e-3,
                        "bin {b} ray {j}: enters at {enter}, near limit {near}"
                    );
                    assert!(
                        exit >= far - 1e-3,
                        "bin {b} ray {j}: leaves at {exit}, far limit {far}"
                    );
                }
            }
            assert!(covered > 50, "only {covered} bins in the footprint");
        }
    }
}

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
//! edge plus every 2 px vertically). With a camera at the robot origin the nearest point is the
//! contact edge itself; with an offset camera the column's rays are not radial from the robot
//! origin, and the hidden region also caps the bins it crosses (conservative, never optimistic).
//!
//! Footprint per bin (the visible ground, independent of the frame): rays from the robot origin
//! inside the bin (4 sub-rays) are marched outwards and each point is projected into the
//! image; the ground a ray sees is where it lands inside the grid's pixel coverage (the block
//! grid may leave a few pixels at the right/bottom edge uncovered; those are not seen) and
//! within `max_range`. A bin is in the footprint only when every sub-ray sees ground; its near
//! limit is the nearest entry and its far limit (the VIEW_LIMIT range) the nearest exit of
//! the sub-rays. For a down-tilted camera the far exit is the ground under the grid's top
//! edge; for one that sees the horizon it is `max_range`.
//!
//! Block quantisation: the contact range is that of the bottom edge of the lowest non-grass
//! block, so a real contact anywhere inside that block is reported up to one block height
//! nearer (safe direction); with overlapping blocks (stride < block) the lowest non-grass
//! block's bottom edge moves in steps of `stride` instead of `block`.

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

/// Sub-rays per bin used to find the footprint.
const SUBRAYS: usize = 4;
/// Step of the footprint ray march (m); each crossing is then refined by bisection.
const MARCH_STEP: f64 = 0.01;

/// The block grid a mask lives on (the same numbers as `vision::BlockGrid`): cell (col, row)
/// at index `row * cols + col` covers pixels `x in [col*stride, col*stride+block)`,
/// `y in [row*stride, row*stride+block)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GridGeometry {
    pub width: usize,
    pub height: usize,
    pub block: usize,
    pub stride: usize,
    pub cols: usize,
    pub rows: usize,
}

impl GridGeometry {
    /// The grid of `block`-pixel cells every `stride` pixels that fits in a `width`x`height`
    /// image (cols = (width - block) / stride + 1).
    pub fn new(
        width: usize,
        height: usize,
        block: usize,
        stride: usize,
    ) -> Result<Self, GeometryError> {
        if block == 0 || stride == 0 || stride > block || block > width || block > height {
            return Err(GeometryError::Grid {
                reason: format!(
                    "block {block} / stride {stride} do not fit a {width}x{height} image (need 0 < stride <= block <= size)"
                ),
            });
        }
        Ok(Self {
            width,
            height,
            block,
            stride,
            cols: (width - block) / stride + 1,
            rows: (height - block) / stride + 1,
        })
    }

    /// Pixels covered horizontally (from x = 0).
    pub fn covered_width(&self) -> usize {
        (self.cols - 1) * self.stride + self.block
    }

    /// Pixels covered vertically (from y = 0).
    pub fn covered_height(&self) -> usize {
        (self.rows - 1) * self.stride + self.block
    }

    pub fn cells(&self) -> usize {
        self.cols * self.rows
    }

    fn validate(&self) -> Result<(), GeometryError> {
        let ok = self.block > 0
            && self.stride > 0
            && self.stride <= self.block
            && self.cols > 0
            && self.rows > 0
            && self.covered_width() <= self.width
            && self.covered_height() <= self.height;
        if ok {
            Ok(())
        } else {
            Err(GeometryError::Grid {
                reason: format!("inconsistent grid {self:?}"),
            })
        }
    }
}

/// Precomputed ground projection of one camera on one grid (see the module docs).
#[derive(Clone, Debug)]
pub struct GroundProjector {
    grid: GridGeometry,
    bins: BinSpec,
    max_range: f64,
    position: (f64, f64),
    near: Vec<f32>,
    far: Vec<f32>,
    base_kinds: Vec<u8>,
    /// `offsets[cell]..offsets[cell+1]` index `entry_bins` / `entry_ranges`.
    offsets: Vec<u32>,
    entry_bins: Vec<u16>,
    entry_ranges: Vec<f32>,
}

impl From<BlockGrid> for GridGeometry {
    fn from(g: BlockGrid) -> Self {
        Self {
            width: g.width,
            height: g.height,
            block: g.block,
            stride: g.stride,
            cols: g.cols,
            rows: g.rows,
        }
    }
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
        Self::with_grid(cal, GridGeometry::from(*grid), bins)
    }

    /// This camera's scan from a segmentation (see [`Self::scan_mask`]). A segmentation on a
    /// different grid than the projector's gives an all-UNKNOWN scan. No allocation.
    pub fn scan(&self, seg: &Segmentation, out: &mut PolarScan) {
        if GridGeometry::from(seg.grid) != self.grid {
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
        grid: GridGeometry,
        bins: &BinSpec,
    ) -> Result<Self, GeometryError> {
        Self::with_options(cal, grid, bins, ProjectorOptions::default())
    }

    /// Builds the tables with explicit options.
    pub fn with_options(
        cal: &CameraCalibration,
        grid: GridGeometry,
        bins: &BinSpec,
        options: ProjectorOptions,
    ) -> Result<Self, GeometryError> {
        let max_range = options.max_range;
        grid.validate()?;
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
        let (offsets, entry_bins, entry_ranges) = cell_tables(&grid, bins, &lattice, &base_kinds);
        Ok(Self {
            grid,
            bins: *bins,
            max_range,
            position: (cal.pose.x, cal.pose.y),
            near,
            far,
            base_kinds,
            offsets,
            entry_bins,
            entry_ranges,
        })
    }

    /// This camera's scan from a grass mask (`grass[row * cols + col]`, true = verified grass):
    /// bins outside the footprint UNKNOWN, bins inside VIEW_LIMIT at the far limit unless an
    /// obstacle region is nearer (OBSTACLE). A mask of the wrong length, or an `out` with the
    /// wrong bin count, gives an all-UNKNOWN scan (never a made-up one). No allocation.
    pub fn scan_mask(&self, grass: &[bool], out: &mut PolarScan) {
        let n = self.bins.count;
        if out.len() != n || grass.len() != self.grid.cells() {
            debug_assert!(false, "scan_mask: mask or scan of the wrong size");
            out.set_unknown();
            return;
        }
        out.ranges.copy_from_slice(&self.far);
        out.near_limits.copy_from_slice(&self.near);
        out.kinds.copy_from_slice(&self.base_kinds);
        let cols = self.grid.cols;
        for c in 0..cols {
            let lowest_obstacle = (0..self.grid.rows).rev().find(|&r| !grass[r * cols + c]);
            let Some(r) = lowest_obstacle else { continue };
            let cell = r * cols + c;
            let (a, b) = (self.offsets[cell] as usize, self.offsets[cell + 1] as usize);
            for (&bin, &range) in self.entry_bins[a..b].iter().zip(&self.entry_ranges[a..b]) {
                let bin = bin as usize;
                if range < out.ranges[bin] {
                    out.ranges[bin] = range;
                    out.kinds[bin] = bin_kind::OBSTACLE;
                }
            }
        }
    }

    pub fn grid_geometry(&self) -> GridGeometry {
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

    /// Bins and nearest ranges that an obstacle whose lowest cell is (col, row) blocks.
    pub fn cell_entries(&self, col: usize, row: usize) -> impl Iterator<Item = (usize, f32)> + '_ {
        let cell = row * self.grid.cols + col;
        let (a, b) = if col < self.grid.cols && row < self.grid.rows {
            (self.offsets[cell] as usize, self.offsets[cell + 1] as usize)
        } else {
            (0, 0)
        };
        self.entry_bins[a..b]
            .iter()
            .zip(&self.entry_ranges[a..b])
            .map(|(&b, &r)| (b as usize, r))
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
        grid: &GridGeometry,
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

/// Per-bin near/far limits and base kinds (VIEW_LIMIT inside the footprint, UNKNOWN outside).
fn footprint(
    model: &CameraModel,
    grid: &GridGeometry,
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
    // Domain guard for the distortion polynomial: accept only points whose undistorted
    // normalised coordinates are within 1.25x of the image border's (a polynomial that folds
    // over far outside the image would otherwise map them back inside).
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
        if let Some((x, y)) = intr.pixel_to_normalized(u, v) {
            lim_x = lim_x.max(x.abs());
            lim_y = lim_y.max(y.abs());
        }
    }
    let (lim_x, lim_y) = (lim_x * 1.25, lim_y * 1.25);
    let (umax, vmax) = (
        grid.covered_width() as f64 - 0.5,
        grid.covered_height() as f64 - 0.5,
    );
    let sees = |bearing: f64, r: f64| -> bool {
        let p = Point3::new(r * bearing.cos(), r * bearing.sin(), 0.0);
        match model.project_with_normalized(p) {
            Some(((u, v), (x, y))) => {
                x.abs() <= lim_x
                    && y.abs() <= lim_y
                    && (-0.5..=umax).contains(&u)
                    && (-0.5..=vmax).contains(&v)
            }
            None => false,
        }
    };
    let bisect = |bearing: f64, mut outside: f64, mut inside: f64| -> f64 {
        for _ in 0..40 {
            let mid = 0.5 * (outside + inside);
            if sees(bearing, mid) {
                inside = mid;
            } else {
                outside = mid;
            }
        }
        inside
    };
    for b in 0..n {
        if !candidate[b] {
            continue;
        }
        let mut b_near = f64::INFINITY;
        let mut b_far = f64::INFINITY;
        let mut all = true;
        for j in 0..SUBRAYS {
            let bearing = bins.start(b) + bins.increment as f64 * (j as f64 + 0.5) / SUBRAYS as f64;
            let steps = (max_range / MARCH_STEP).ceil() as usize;
            let mut enter = None;
            let mut exit = None;
            let mut prev = 0.0;
            for s in 1..=steps {
                let r = (s as f64 * MARCH_STEP).min(max_range);
                let inside = sees(bearing, r);
                match (enter, inside) {
                    (None, true) => enter = Some(bisect(bearing, prev, r)),
                    (Some(_), false) => {
                        exit = Some(bisect(bearing, r, prev));
                        break;
                    }
                    _ => {}
                }
                prev = r;
            }
            match enter {
                Some(e) => {
                    b_near = b_near.min(e);
                    b_far = b_far.min(exit.unwrap_or(max_range));
                }
                None => {
                    all = false;
                    break;
                }
            }
        }
        if all {
            near[b] = b_near as f32;
            far[b] = b_far as f32;
            kinds[b] = bin_kind::VIEW_LIMIT;
        }
    }
    (near, far, kinds)
}

/// For each cell (k, c): the bins touched by column c's region from cell k's bottom edge to the
/// top of the grid, with the nearest range in each (see the module docs). Bins outside the
/// footprint are left out.
fn cell_tables(
    grid: &GridGeometry,
    bins: &BinSpec,
    lattice: &Lattice,
    base_kinds: &[u8],
) -> (Vec<u32>, Vec<u16>, Vec<f32>) {
    let cells = grid.cells();
    let mut per_cell: Vec<Vec<(u16, f32)>> = vec![Vec::new(); cells];
    let mut best = vec![f32::INFINITY; bins.count];
    let mut touched: Vec<usize> = Vec::new();
    for c in 0..grid.cols {
        let x0 = c * grid.stride;
        let x1 = x0 + grid.block; // inclusive lattice index of the right edge
        for &b in &touched {
            best[b] = f32::INFINITY;
        }
        touched.clear();
        for (yi, edge) in lattice.edge_row.iter().enumerate() {
            let row = &lattice.hits[yi * lattice.nx..(yi + 1) * lattice.nx];
            for &(b, r) in row[x0..=x1].iter().flatten() {
                let b = b as usize;
                if base_kinds[b] == bin_kind::UNKNOWN {
                    continue;
                }
                if best[b].is_infinite() {
                    touched.push(b);
                }
                if r < best[b] {
                    best[b] = r;
                }
            }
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

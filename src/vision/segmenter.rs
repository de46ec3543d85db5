//! The production classifier: one [`Segmenter`] per camera (or per worker), sized once, then
//! `segment` per frame with no heap allocation.
//!
//! With a learned model (the shipped default) `segment` hands the frame to the learned path
//! ([`super::classifier::LearnedPath`]: block features, trees, neighbour spread, optional frame
//! network) and the thesis pass below is not run. With the thesis model it streams the frame
//! top to bottom keeping only three rows of everything:
//! 1. per image row: `S = R+G+B` (u16) and the hue decision as one bit per pixel. Hue is a
//!    function of `(R−G, G−B)` only, so it is decided by a 511×511-bit table (32 KiB) built at
//!    construction from [`reference::hue_from_diffs`] (exact by construction: no trigonometry
//!    per pixel), or, in the SIMD kernels, by the table's equivalent integer sector test
//!    ([`HueSector`], verified against the table for every reachable colour at construction);
//! 2. per row: signed Prewitt `Gx`, `Gy` (i16) from the three S rows around it (border
//!    replicate), their per-cell sums, and the thresholded binary rows packed 64 pixels per
//!    `u64`;
//! 3. one row behind: unconnected-pixel removal with word shifts over the three binary rows,
//!    then per-cell popcounts for the areas and the combined image's moments (`M10` from
//!    popcounts of the row masked by each bit of the local x coordinate).
//!
//! The row kernels (steps 1 and 2) live in [`super::kernels`] with a scalar version and
//! SIMD versions chosen once at runtime; all produce identical integers. Everything after the
//! integer sums is [`super::stats`], shared with the reference.
//!
//! [`reference::hue_from_diffs`]: super::reference::hue_from_diffs
//! [`HueSector`]: super::kernels::HueSector

use super::kernels::{self, HueTable, Kernels};
use super::model::Model;
use super::stats::{self, BlockStats};
use super::{BlockGrid, Segmentation, VisionError};
use std::sync::{Arc, Mutex};

use super::bands::{band_range, BandPool};
use crate::frame::RgbView;

/// Time spent per stage of one frame (see [`Segmenter::time_stages`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct StageTimes {
    pub intensity_hue: std::time::Duration,
    pub gradient: std::time::Duration,
    pub clean_and_moments: std::time::Duration,
    pub classify: std::time::Duration,
}

/// What every band reads and nothing writes while a frame is processed.
struct Plan {
    grid: BlockGrid,
    threshold: i16,
    words: usize,
    kernels: Kernels,
    hue: HueTable,
    /// Per image row, the cell rows whose Prewitt sums it feeds (see [`SumTerm`]).
    sum_terms: Vec<SumTerm>,
    sum_term_start: Vec<u32>,
    zero: Vec<u64>,
    span: kernels::CellSpan,
}

/// The rows one pass over (a band of) the frame keeps: three of everything.
#[derive(Clone)]
struct RowScratch {
    s_rows: [Vec<u16>; 3],
    hue_row: Vec<u64>,
    /// Per cell column, this row's Gx telescoping term `f` and Gy span term `Hw` (see
    /// [`SumTerm`]): computed once per row, shared by every cell row the row feeds.
    gx_f: Vec<i64>,
    gy_hw: Vec<i64>,
    bits_h: [Vec<u64>; 3],
    bits_v: [Vec<u64>; 3],
    clean_h: Vec<u64>,
    clean_v: Vec<u64>,
    cell_counts: Vec<u32>,
    cell_rows_out: Vec<kernels::CellRow>,
}

impl RowScratch {
    fn new(grid: &BlockGrid, words: usize) -> Self {
        let row = || vec![0u16; grid.width];
        // Kernels never read past `width` (vector tails overlap instead); bit rows carry one
        // spare zero word so a cell's bits can always be read as a 128-bit pair.
        let bits = || vec![0u64; words + 1];
        Self {
            s_rows: [row(), row(), row()],
            hue_row: bits(),
            gx_f: vec![0; grid.cols],
            gy_hw: vec![0; grid.cols],
            bits_h: [bits(), bits(), bits()],
            bits_v: [bits(), bits(), bits()],
            clean_h: bits(),
            clean_v: bits(),
            cell_counts: vec![0; grid.cols],
            cell_rows_out: vec![kernels::CellRow::default(); grid.cols],
        }
    }
}

/// One band's scratch and the statistics of its cell rows.
struct BandWork {
    rows: std::ops::Range<usize>,
    scratch: RowScratch,
    stats: Vec<BlockStats>,
}

/// The production grass classifier for one image size (see the module docs).
pub struct Segmenter {
    model: Model,
    weights: [f64; 8],
    plan: Plan,
    scratch: RowScratch,
    stats: Vec<BlockStats>,
    /// Band-parallel thesis statistics (see [`Segmenter::set_bands`]); `None` runs one pass.
    bands: Option<(Arc<BandPool>, Vec<Mutex<BandWork>>)>,
    /// Bands each frame is split into (thesis statistics or learned features).
    band_count: usize,
    /// The model's learned classifier (issue 7), used by `segment` instead of the thesis vote.
    learned: Option<Box<super::classifier::LearnedPath>>,
}

impl Segmenter {
    /// A segmenter for `width`×`height` frames, with every buffer allocated here.
    ///
    /// # Errors
    /// [`VisionError::InvalidModel`] for an invalid model, [`VisionError::BlockTooLarge`] when
    /// the model's block does not fit the image.
    ///
    /// # Example
    /// ```
    /// use grassd::frame::RgbImage;
    /// use grassd::vision::{Model, Segmentation, Segmenter};
    /// # fn main() -> Result<(), Box<dyn std::error::Error>> {
    /// let mut seg = Segmenter::new(&Model::thesis_default(), 640, 480)?;
    /// let mut out = Segmentation::new(seg.grid()); // allocate once, reuse every frame
    /// let frame = RgbImage::new(640, 480);
    /// seg.segment(frame.view(), &mut out)?;
    /// assert_eq!((seg.grid().cols, seg.grid().rows), (20, 15));
    /// assert!(!out.grass[0]); // a black frame has no texture and no hue: obstacle
    /// # Ok(())
    /// # }
    /// ```
    pub fn new(model: &Model, width: usize, height: usize) -> Result<Segmenter, VisionError> {
        Self::with_kernels(model, width, height, kernels::detect())
    }

    /// As [`Segmenter::new`] with an explicit row-kernel choice (tests and benches).
    pub fn with_kernels(
        model: &Model,
        width: usize,
        height: usize,
        kernels: Kernels,
    ) -> Result<Segmenter, VisionError> {
        model
            .validate()
            .map_err(|reason| VisionError::InvalidModel { reason })?;
        let grid = BlockGrid::new(width, height, model.block, model.stride)?;
        let t = model.edge_threshold_sum();
        // |G(S)| <= 2295 always, so a threshold at or above it can never be exceeded.
        let threshold = t.min(i16::MAX as i32) as i16;
        let words = width.div_ceil(64);
        let (sum_terms, sum_term_start) = sum_plan(&grid);
        Ok(Segmenter {
            model: model.clone(),
            weights: model.weight_array(),
            plan: Plan {
                grid,
                threshold,
                words,
                kernels,
                hue: kernels::build_hue_table(model),
                sum_terms,
                sum_term_start,
                zero: vec![0u64; words + 1],
                span: kernels::CellSpan {
                    cols: grid.cols,
                    stride: grid.stride,
                    block: grid.block,
                },
            },
            scratch: RowScratch::new(&grid, words),
            stats: vec![BlockStats::default(); grid.len()],
            bands: None,
            band_count: 1,
            learned: match &model.classifier {
                Some(c) => Some(Box::new(super::classifier::LearnedPath::new(
                    c,
                    width,
                    height,
                    model.block,
                    model.stride,
                )?)),
                None => None,
            },
        })
    }

    /// A model that calls every block grass even in uniform black, grey and white frames
    /// tells nothing from grass (a threshold below every score it can give, a classifier that
    /// scores everything alike) and would publish every obstacle as free ground: an error.
    /// Models that work stop at the first frame (every shipped one calls black not grass).
    /// Called where a model's decisions are used (the config check, `segment`, `freespace`),
    /// not where a model in training is only measured.
    /// The model's grass envelope is off during the check: uniform frames lie outside it, and
    /// the question is what the classifier itself decides.
    pub fn refuse_if_everything_is_grass(&mut self) -> Result<(), VisionError> {
        if let Some(lp) = self.learned.as_mut() {
            lp.set_envelope_on(false);
        }
        let verdict = self.classifier_tells_something_from_grass();
        if let Some(lp) = self.learned.as_mut() {
            lp.set_envelope_on(true);
        }
        verdict
    }

    fn classifier_tells_something_from_grass(&mut self) -> Result<(), VisionError> {
        let grid = self.plan.grid;
        let mut out = Segmentation::new(grid);
        let mut frame = vec![0u8; grid.width * grid.height * 3];
        for level in [0u8, 128, 255] {
            frame.fill(level);
            let view = RgbView {
                width: grid.width,
                height: grid.height,
                data: &frame,
            };
            self.segment(view, &mut out)?;
            if out.grass.iter().any(|&g| !g) {
                return Ok(());
            }
        }
        // With a handful of blocks the frame-relative features compare a block with itself:
        // then the frame, not the model, is the likelier cause.
        if grid.cols * grid.rows < 4 {
            return Err(VisionError::FrameTooSmall {
                width: grid.width,
                height: grid.height,
                blocks: grid.cols * grid.rows,
                block: grid.block,
            });
        }
        Err(VisionError::InvalidModel {
            reason: "it calls every block grass, even in uniform black, grey and white frames: it tells nothing from grass (is its threshold below every score its classifier gives?)".into(),
        })
    }

    pub fn grid(&self) -> BlockGrid {
        self.plan.grid
    }

    /// Splits every following frame into `pool.bands()` bands of cell rows run on `pool`
    /// (see [`super::bands`]), for the thesis statistics and the learned path's features
    /// alike. Results are identical to one pass. More bands than cell rows are clamped; one
    /// band turns splitting off.
    pub fn set_bands(&mut self, pool: Arc<BandPool>) {
        let g = self.plan.grid;
        let n = pool.bands().clamp(1, g.rows);
        self.band_count = n;
        if let Some(l) = &mut self.learned {
            l.set_bands(Arc::clone(&pool));
        }
        // A learned model never computes the thesis statistics per frame (`segment`), and
        // `compute_stats` alone may then run in one pass.
        if n == 1 || self.learned.is_some() {
            self.bands = None;
            return;
        }
        let work = (0..n)
            .map(|i| {
                let rows = band_range(g.rows, n, i);
                Mutex::new(BandWork {
                    stats: vec![BlockStats::default(); rows.len() * g.cols],
                    rows,
                    scratch: RowScratch::new(&g, self.plan.words),
                })
            })
            .collect();
        self.bands = Some((pool, work));
    }

    /// Number of bands each frame is split into (1 = not split).
    pub fn band_count(&self) -> usize {
        self.band_count
    }

    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Which row kernels this segmenter uses.
    pub fn kernels(&self) -> Kernels {
        self.plan.kernels
    }

    /// The learned classifier's path (scores, features of the last frame), when the model has
    /// one.
    pub fn learned(&self) -> Option<&super::classifier::LearnedPath> {
        self.learned.as_deref()
    }

    /// The integer block sums of the last segmented frame.
    pub fn stats(&self) -> &[BlockStats] {
        &self.stats
    }

    /// Classifies one frame into `out` (which must be `Segmentation::new(self.grid())`).
    ///
    /// # Errors
    /// [`VisionError::ImageSize`], [`VisionError::BufferSize`] or [`VisionError::OutputGrid`]
    /// when the frame or output does not match this segmenter; nothing is written then.
    pub fn segment(&mut self, img: RgbView<'_>, out: &mut Segmentation) -> Result<(), VisionError> {
        if self.learned.is_none() {
            self.compute_stats(img)?;
        }
        let grid = self.plan.grid;
        if out.grid != grid || out.votes.len() != grid.len() || out.grass.len() != grid.len() {
            return Err(VisionError::OutputGrid {
                want_cols: grid.cols,
                want_rows: grid.rows,
                got_cols: out.grid.cols,
                got_rows: out.grid.rows,
            });
        }
        if let Some(l) = &mut self.learned {
            return l.run(img, &mut out.votes, &mut out.grass);
        }
        let n = grid.block_area();
        for (i, s) in self.stats.iter().enumerate() {
            let (v, g) = stats::classify(&self.model, &self.weights, s, n);
            out.votes[i] = v;
            out.grass[i] = g;
        }
        Ok(())
    }

    /// Computes the block sums of one frame (available from [`Segmenter::stats`]).
    ///
    /// # Errors
    /// As [`Segmenter::segment`].
    pub fn compute_stats(&mut self, img: RgbView<'_>) -> Result<(), VisionError> {
        let g = self.plan.grid;
        if img.width != g.width || img.height != g.height {
            return Err(VisionError::ImageSize {
                want_width: g.width,
                want_height: g.height,
                got_width: img.width,
                got_height: img.height,
            });
        }
        let want = g.width * g.height * 3;
        if img.data.len() != want {
            return Err(VisionError::BufferSize {
                width: g.width,
                height: g.height,
                want,
                got: img.data.len(),
            });
        }
        match &self.bands {
            None => self
                .plan
                .band(img, 0..g.rows, &mut self.scratch, &mut self.stats),
            Some((pool, work)) => {
                let plan = &self.plan;
                // A pool may have more bands than this grid has rows: those bands idle.
                pool.run(&|b| {
                    let Some(w) = work.get(b) else { return };
                    let mut w = w.lock().unwrap_or_else(|e| e.into_inner());
                    let BandWork {
                        rows,
                        scratch,
                        stats,
                    } = &mut *w;
                    plan.band(img, rows.clone(), scratch, stats);
                })
                .map_err(|e| VisionError::Band { source: e })?;
                for w in work {
                    let w = w.lock().unwrap_or_else(|e| e.into_inner());
                    self.stats[w.rows.start * g.cols..w.rows.end * g.cols]
                        .copy_from_slice(&w.stats);
                }
            }
        }
        Ok(())
    }

    /// Runs each stage alone over the whole frame (not fused, so rows leave the cache between
    /// stages) to attribute time per stage for `grassd bench vision`. The block sums it leaves
    /// behind are not meaningful; use [`Segmenter::segment`] for results.
    ///
    /// # Errors
    /// As [`Segmenter::segment`].
    pub fn time_stages(
        &mut self,
        img: RgbView<'_>,
        out: &mut Segmentation,
    ) -> Result<StageTimes, VisionError> {
        use std::time::Instant;
        self.compute_stats(img)?;
        let g = self.plan.grid;
        let (h, hc) = (g.height, g.covered_height());
        let last = (h - 1).min(hc);
        let (plan, sc, stats) = (&self.plan, &mut self.scratch, &mut self.stats[..]);
        let all = 0..g.rows;
        let t0 = Instant::now();
        for y in 0..h {
            plan.intensity_row(sc, stats, &all, img, y);
        }
        let t1 = Instant::now();
        for y in 0..=last {
            plan.gradient_row(sc, y);
        }
        let t2 = Instant::now();
        for y in 0..hc {
            plan.clean_row(sc, stats, &all, y, y + 1 < h);
        }
        let t3 = Instant::now();
        let n = g.block_area();
        for (i, s) in self.stats.iter().enumerate() {
            let (v, gr) = stats::classify(&self.model, &self.weights, s, n);
            out.votes[i] = v;
            out.grass[i] = gr;
        }
        let t4 = Instant::now();
        Ok(StageTimes {
            intensity_hue: t1 - t0,
            gradient: t2 - t1,
            clean_and_moments: t3 - t2,
            classify: t4 - t3,
        })
    }
}

impl Plan {
    /// Cell rows whose span contains image row `y`.
    fn cell_rows(&self, y: usize) -> std::ops::Range<usize> {
        let g = &self.grid;
        let first = if y + 1 >= g.block {
            (y + 1 - g.block).div_ceil(g.stride)
        } else {
            0
        };
        let end = (y / g.stride + 1).min(g.rows);
        first..end.max(first)
    }

    /// The block sums of cell rows `band` into `stats` (`band.len() * cols` cells, the
    /// band's first row first). Streams the image rows those cells need, from two above the
    /// band (the Prewitt window of the row above, whose binary row the neighbour test of the
    /// band's first row reads) to two below; with `band` = every row this is the whole frame.
    fn band(
        &self,
        img: RgbView<'_>,
        band: std::ops::Range<usize>,
        sc: &mut RowScratch,
        stats: &mut [BlockStats],
    ) {
        for s in stats.iter_mut() {
            *s = BlockStats::default();
        }
        if band.is_empty() {
            return;
        }
        let g = self.grid;
        let h = g.height;
        // Image rows of the band's cells.
        let y_lo = band.start * g.stride;
        let y_hi = (band.end - 1) * g.stride + g.block - 1;
        // Binary rows are needed one past the cells' rows (for the neighbour test).
        let first = y_lo.saturating_sub(1);
        let last = (h - 1).min(y_hi + 1);
        let mut s_done = first.saturating_sub(1);
        for yb in first..=last {
            let need = (yb + 1).min(h - 1);
            while s_done <= need {
                self.intensity_row(sc, stats, &band, img, s_done);
                s_done += 1;
            }
            self.gradient_row(sc, yb);
            if yb > y_lo && yb - 1 <= y_hi {
                self.clean_row(sc, stats, &band, yb - 1, true);
            }
        }
        if last == h - 1 && y_hi == h - 1 {
            self.clean_row(sc, stats, &band, h - 1, false);
        }
    }

    /// Step 1: S row and hue bits of image row `y`; hue counts and Prewitt sum terms into the
    /// cells of `band` (`stats` holds the band's cells only).
    fn intensity_row(
        &self,
        sc: &mut RowScratch,
        stats: &mut [BlockStats],
        band: &std::ops::Range<usize>,
        img: RgbView<'_>,
        y: usize,
    ) {
        let g = self.grid;
        let w = g.width;
        let rgb = &img.data[y * w * 3..(y + 1) * w * 3];
        let s = &mut sc.s_rows[y % 3];
        (self.kernels.intensity_hue)(rgb, &self.hue, &mut s[..], &mut sc.hue_row);
        let rows = self.cell_rows(y);
        let rows = rows.start.max(band.start)..rows.end.min(band.end);
        if !rows.is_empty() {
            (self.kernels.cell_popcounts)(&sc.hue_row, self.span, &mut sc.cell_counts);
            for r in rows {
                let r = r - band.start;
                let cells = &mut stats[r * g.cols..(r + 1) * g.cols];
                for (st, &pc) in cells.iter_mut().zip(&sc.cell_counts) {
                    st.hue_grass += pc;
                }
            }
        }
        // The cells' Σ Gx and Σ Gy, by telescoping (see `SumTerm`): four S values per cell for
        // Gx on every row near a cell, a weighted span sum for Gy on four rows per cell row.
        let (lo, hi) = (
            self.sum_term_start[y] as usize,
            self.sum_term_start[y + 1] as usize,
        );
        let terms = &self.sum_terms[lo..hi];
        let in_band = |t: &&SumTerm| band.contains(&(t.cell_row as usize));
        if !terms.iter().any(|t| in_band(&t)) {
            return;
        }
        let s = &sc.s_rows[y % 3][..w];
        let any_gy = terms.iter().filter(in_band).any(|t| t.cgy != 0);
        let (block, stride) = (g.block, g.stride);
        for (c, f) in sc.gx_f.iter_mut().enumerate() {
            let a = c * stride;
            let b = a + block - 1;
            let (al, br) = (a.saturating_sub(1), (b + 1).min(w - 1));
            *f = s[br] as i64 + s[b] as i64 - s[a] as i64 - s[al] as i64;
        }
        if any_gy {
            for (c, hw) in sc.gy_hw.iter_mut().enumerate() {
                let a = c * stride;
                let b = a + block - 1;
                let (al, br) = (a.saturating_sub(1), (b + 1).min(w - 1));
                let span: u32 = s[a..=b].iter().map(|&v| v as u32).sum();
                *hw = 3 * span as i64 - s[b] as i64 + s[al] as i64 - s[a] as i64 + s[br] as i64;
            }
        }
        for t in terms.iter().filter(in_band) {
            let r = t.cell_row as usize - band.start;
            let cells = &mut stats[r * g.cols..(r + 1) * g.cols];
            let (wx, cgy) = (t.wx as i64, t.cgy as i64);
            if cgy == 0 {
                // Most rows: inside one cell row, Gx only.
                for (st, &f) in cells.iter_mut().zip(&sc.gx_f) {
                    st.sum_gx += wx * f;
                }
            } else {
                for ((st, &f), &hw) in cells.iter_mut().zip(&sc.gx_f).zip(&sc.gy_hw) {
                    st.sum_gx += wx * f;
                    st.sum_gy += cgy * hw;
                }
            }
        }
    }

    /// Step 2: the thresholded Prewitt binary rows of image row `y`.
    fn gradient_row(&self, sc: &mut RowScratch, y: usize) {
        let g = self.grid;
        let h = g.height;
        let [s0, s1, s2] = &sc.s_rows;
        let ring = [s0, s1, s2];
        let up = ring[y.saturating_sub(1) % 3];
        let mid = ring[y % 3];
        let down = ring[(y + 1).min(h - 1) % 3];
        (self.kernels.gradient)(
            g.width,
            up,
            mid,
            down,
            self.threshold,
            &mut sc.bits_h[y % 3],
            &mut sc.bits_v[y % 3],
        );
    }

    /// Step 3: removes unconnected pixels of binary row `y` (rows `y±1` from the ring; the
    /// row below is absent when `has_below` is false) and adds the row to the cells of `band`.
    fn clean_row(
        &self,
        sc: &mut RowScratch,
        stats: &mut [BlockStats],
        band: &std::ops::Range<usize>,
        y: usize,
        has_below: bool,
    ) {
        let rows = self.cell_rows(y);
        let rows = rows.start.max(band.start)..rows.end.min(band.end);
        if rows.is_empty() {
            return;
        }
        let zero = &self.zero;
        let rows3 = kernels::CleanRows {
            up_h: if y == 0 {
                zero
            } else {
                &sc.bits_h[(y - 1) % 3]
            },
            cur_h: &sc.bits_h[y % 3],
            dn_h: if has_below {
                &sc.bits_h[(y + 1) % 3]
            } else {
                zero
            },
            up_v: if y == 0 {
                zero
            } else {
                &sc.bits_v[(y - 1) % 3]
            },
            cur_v: &sc.bits_v[y % 3],
            dn_v: if has_below {
                &sc.bits_v[(y + 1) % 3]
            } else {
                zero
            },
            words: self.words,
        };
        (self.kernels.clean_cells)(
            rows3,
            self.span,
            &mut sc.clean_h,
            &mut sc.clean_v,
            &mut sc.cell_rows_out,
        );
        let g = self.grid;
        for r in rows {
            let ly = (y - r * g.stride) as u64;
            let r = r - band.start;
            let cells = &mut stats[r * g.cols..(r + 1) * g.cols];
            for (s, c) in cells.iter_mut().zip(&sc.cell_rows_out) {
                s.area_h += c.area_h;
                s.area_v += c.area_v;
                s.m00 += c.m00;
                s.m10 += c.m10;
                s.m01 += ly * c.m00 as u64;
            }
        }
    }
}

/// How one image row `r` feeds the Prewitt sums of one cell row (rows `y0..=y1`).
///
/// With `f(r) = S[r][b+1] + S[r][b] − S[r][a] − S[r][a−1]` (columns clamped) the Gx sum over
/// a cell telescopes in x: `Σ_cell Gx = Σ_r wx(r)·f(r)`, where `wx(r)` counts the pairs
/// `(y, dy)`, `y ∈ [y0, y1]`, `dy ∈ {−1,0,1}`, whose clamped row `y+dy` is `r`. The Gy sum
/// telescopes in y: `Σ_cell Gy = Hw(y1+1) + Hw(y1) − Hw(y0) − Hw(y0−1)` (rows clamped) with
/// `Hw(r) = Σ_{x=a..=b} (S[r][x−1] + S[r][x] + S[r][x+1])`; `cgy(r)` is `r`'s coefficient.
/// Both are exact integer identities, so the sums equal the reference's pixel-by-pixel sums
/// (property-tested), at a few operations per cell instead of two per pixel.
#[derive(Clone, Copy, Debug)]
struct SumTerm {
    cell_row: u32,
    wx: i32,
    cgy: i32,
}

/// Every row's [`SumTerm`]s, flattened, with `start[r]..start[r+1]` indexing row `r`'s.
fn sum_plan(g: &BlockGrid) -> (Vec<SumTerm>, Vec<u32>) {
    let h = g.height as i64;
    let clamp = |v: i64| v.clamp(0, h - 1);
    let mut per_row: Vec<Vec<SumTerm>> = vec![Vec::new(); g.height];
    for cr in 0..g.rows {
        let y0 = (cr * g.stride) as i64;
        let y1 = y0 + g.block as i64 - 1;
        for r in clamp(y0 - 1)..=clamp(y1 + 1) {
            let mut wx = 0;
            for y in y0..=y1 {
                for dy in -1..=1 {
                    wx += (clamp(y + dy) == r) as i32;
                }
            }
            let cgy = (clamp(y1 + 1) == r) as i32 + (y1 == r) as i32
                - (y0 == r) as i32
                - (clamp(y0 - 1) == r) as i32;
            if wx != 0 || cgy != 0 {
                per_row[r as usize].push(SumTerm {
                    cell_row: cr as u32,
                    wx,
                    cgy,
                });
            }
        }
    }
    let mut terms = Vec::new();
    let mut start = Vec::with_capacity(g.height + 1);
    for row in per_row {
        start.push(terms.len() as u32);
        terms.extend(row);
    }
    start.push(terms.len() as u32);
    (terms, start)
}

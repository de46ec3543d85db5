//! Cheap per-block colour and texture features beyond the thesis statistics (issue 7).
//!
//! The thesis's seven texture statistics plus hue keep grass recall high on real, varied ground
//! but let most obstacles through. A quick study on the same kind of data found that the signal
//! sits in: the block's image row (perspective), values relative to the frame's mean (per-frame
//! normalisation against exposure and white balance), colour statistics (chromaticity, excess
//! green, saturation, a coarse hue histogram) and a few edge-magnitude histogram bins. This
//! module computes exactly those, [`NUM_BLOCK_FEATURES`] `f32` per block, named in
//! [`FEATURE_NAMES`], followed by the optional coarse colour patch of [`super::coarse`]
//! ([`NUM_FEATURES`] in all).
//!
//! # Shape
//! Every feature is a function of per-block *sums* of [`NUM_CHANNELS`] integer per-pixel
//! channels (R, G, B, S², ExG², chroma, |Gx|, |Gy|, r, r², g², …, bin indicators). Sums make
//! overlapping blocks (stride < block) cheap: the image is cut into square tiles of side
//! `gcd(block, stride)`, each pixel is added once into its tile, tile sums are combined
//! horizontally with a prefix sum per tile row and vertically by adding each tile row into the
//! block rows that contain it. With stride == block (the default) a tile is a block and the
//! combination steps are trivial. All sums are `i64`, so the fast path is exact and agrees with
//! the naive [`extract_reference`] to float rounding of the final division (proptest). The
//! coarse patch after them ([`super::coarse`]) is not a block sum; the reference computes it
//! naively from the pixels too.
//!
//! [`FeatureExtractor`] owns every buffer; [`FeatureExtractor::extract`] allocates nothing.
//!
//! # Choices
//! - Pixel chromaticity r = R/(R+G+B) is computed in fixed point (`R * RECIP[S] >> 16`, scaled
//!   to 0..=255) to avoid a division per pixel; a black pixel (S = 0) has r = g = 85 (1/3).
//! - Prewitt responses are taken on S = R+G+B (3× intensity) with the border replicated; the
//!   reported means are in intensity-Prewitt units (S response / 3) divided by 255. The edge
//!   histogram bins cut |Gx|+|Gy| (intensity units) at 21 (the thesis's edge threshold), 63 and 189.
//! - Coarse hue: the six HSV sextants (cheap comparisons, no trigonometry) plus a "grey" bin for
//!   pixels whose chroma max−min is below [`FeatureConfig::grey_chroma`] (HSI hue undefined).
//! - Frame-relative features compare the block with the mean over the region the grid covers
//!   (`[0, (cols−1)·stride + block)` in x and y), not with pixels outside every block.
//! - `subsample = k` uses every k-th pixel in x and y (Prewitt still sees full-resolution
//!   neighbours): 1/k² of the per-pixel work for block means that barely move (the learned
//!   default is 4, see `classifier::DEFAULT_SUBSAMPLE`).

use std::ops::Range;
use std::sync::{Arc, Mutex};

use super::bands::{band_range, BandPanicked, BandPool};
use super::coarse::{patch_name, CoarseImage, PATCH_LEN};
use crate::frame::RgbView;

/// Number of integer per-pixel channels summed per block.
pub const NUM_CHANNELS: usize = 30;
/// Number of named block features (own, frame-relative and grid context), before the patch.
pub const NUM_BLOCK_FEATURES: usize = 49;
/// Index of the first coarse-patch feature ([`super::coarse`]), written only when
/// [`FeatureConfig::coarse_patch`] is on (else 0).
pub const FIRST_PATCH_FEATURE: usize = NUM_BLOCK_FEATURES;
/// Number of features per block: the named ones, then the coarse patch.
pub const NUM_FEATURES: usize = NUM_BLOCK_FEATURES + PATCH_LEN;

/// Names of the block features `0..NUM_BLOCK_FEATURES`, in the order of a block's feature
/// vector; [`feature_name`] names every feature.
pub const FEATURE_NAMES: [&str; NUM_BLOCK_FEATURES] = [
    "row",
    "chroma_r",
    "chroma_g",
    "exg",
    "intensity",
    "exg_std",
    "intensity_std",
    "saturation",
    "pix_r_mean",
    "pix_r_std",
    "pix_g_mean",
    "pix_g_std",
    "edge_x",
    "edge_y",
    "edge_bin0",
    "edge_bin1",
    "edge_bin2",
    "edge_bin3",
    "hue_0",
    "hue_30",
    "hue_60",
    "hue_90",
    "hue_120",
    "hue_150",
    "hue_180",
    "hue_210",
    "hue_240",
    "hue_270",
    "hue_300",
    "hue_330",
    "hue_grey",
    "rel_chroma_g",
    "rel_chroma_r",
    "rel_exg",
    "rel_intensity",
    "rel_edge",
    "edge_per_intensity",
    "edge_anisotropy",
    "intensity_cv",
    "nb_exg",
    "nb_chroma_g",
    "nb_intensity",
    "nb_edge",
    "nb_saturation",
    "rowrel_exg",
    "rowrel_chroma_g",
    "rowrel_intensity",
    "rowrel_edge",
    "rowrel_saturation",
];

/// Name of feature `i` (0..[`NUM_FEATURES`]).
pub fn feature_name(i: usize) -> String {
    match FEATURE_NAMES.get(i) {
        Some(n) => (*n).to_owned(),
        None => patch_name(i - FIRST_PATCH_FEATURE),
    }
}

/// The feature layout a learned classifier's column indices refer to: how many features,
/// and an FNV-1a 64 of their names in order. Stored in the model file
/// (`classifier.feature_layout`) and checked on load, so a model trained before features were
/// added, removed or moved is refused instead of scoring the wrong columns.
pub fn layout_signature() -> String {
    let names: Vec<String> = (0..NUM_FEATURES).map(feature_name).collect();
    format!(
        "{NUM_FEATURES} features, names fnv1a64 {:016x}",
        crate::fnv1a64(names.join(",").bytes())
    )
}

/// Index of the first block-grid context feature (`nb_*`, `rowrel_*`): features before it are
/// functions of the block's own pixels and the frame means only.
pub const FIRST_CONTEXT_FEATURE: usize = 39;

// Channel indices.
const CH_R: usize = 0;
const CH_G: usize = 1;
const CH_B: usize = 2;
const CH_S2: usize = 3;
const CH_EXG2: usize = 4;
const CH_CHROMA: usize = 5;
const CH_GX: usize = 6;
const CH_GY: usize = 7;
const CH_PR: usize = 8;
const CH_PR2: usize = 9;
const CH_PG: usize = 10;
const CH_PG2: usize = 11;
const CH_COUNT: usize = 12;
const CH_EDGE_BIN: usize = 13; // 4 bins
const CH_HUE_BIN: usize = 17; // 13 bins

/// Edge histogram cut points on |Gx|+|Gy| in S units (3× the intensity-unit cuts 21, 63, 189).
const EDGE_CUTS_S: [i32; 3] = [63, 189, 567];

/// Knobs of the feature extraction (stored in the model file with the classifier).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "daemon", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "daemon", serde(deny_unknown_fields))]
pub struct FeatureConfig {
    /// 1 = every pixel; 2 = every second pixel in x and y.
    pub subsample: usize,
    /// Pixels with max−min below this (0..=255) go into the grey hue bin.
    pub grey_chroma: u8,
    /// Compute the coarse-patch features ([`super::coarse`]); absent in model files written
    /// before they existed: off.
    #[cfg_attr(feature = "daemon", serde(default))]
    pub coarse_patch: bool,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        Self {
            subsample: 1,
            grey_chroma: 12,
            coarse_patch: false,
        }
    }
}

/// Why features could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum FeatureError {
    #[error("block {block} with stride {stride} does not fit a {width}x{height} image")]
    Geometry {
        width: usize,
        height: usize,
        block: usize,
        stride: usize,
    },
    #[error("subsample {subsample} must be 1..=block ({block})")]
    Subsample { subsample: usize, block: usize },
    #[error("image is {got_w}x{got_h}, the extractor was built for {want_w}x{want_h}")]
    ImageSize {
        want_w: usize,
        want_h: usize,
        got_w: usize,
        got_h: usize,
    },
    #[error("output holds {got} values, {want} needed ({cells} cells x {NUM_FEATURES})")]
    OutputSize {
        want: usize,
        got: usize,
        cells: usize,
    },
    #[error(transparent)]
    Band(#[from] BandPanicked),
}

/// The block layout shared with `vision::BlockGrid`: cell (col,row) covers
/// x in [col·stride, col·stride+block), y in [row·stride, row·stride+block).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    pub width: usize,
    pub height: usize,
    pub block: usize,
    pub stride: usize,
    pub cols: usize,
    pub rows: usize,
}

impl Layout {
    pub fn new(
        width: usize,
        height: usize,
        block: usize,
        stride: usize,
    ) -> Result<Self, FeatureError> {
        if block == 0 || stride == 0 || block > width || block > height {
            return Err(FeatureError::Geometry {
                width,
                height,
                block,
                stride,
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

    pub fn cells(&self) -> usize {
        self.cols * self.rows
    }

    /// Width of the covered region.
    pub fn covered_w(&self) -> usize {
        (self.cols - 1) * self.stride + self.block
    }

    /// Height of the covered region.
    pub fn covered_h(&self) -> usize {
        (self.rows - 1) * self.stride + self.block
    }
}

/// `RECIP[s] = (255 << 16) / s`: fixed-point reciprocal for chromaticity.
static RECIP: std::sync::LazyLock<[u32; 766]> = std::sync::LazyLock::new(|| {
    let mut t = [0u32; 766];
    for (s, v) in t.iter_mut().enumerate().skip(1) {
        *v = (255u32 << 16) / s as u32;
    }
    t
});

/// Chromaticity of one channel in 0..=255 fixed point; 85 (1/3) for a black pixel.
#[inline]
fn chroma8(c: u32, s: u32, recip: &[u32; 766]) -> i64 {
    if s == 0 {
        85
    } else {
        ((c * recip[s as usize]) >> 16) as i64
    }
}

/// Coarse hue bin: 0..=11 for the twelve 30° sectors of HSV hue (sector k covers
/// [30k, 30k+30)°; a hue exactly on a sextant boundary goes to the lower sector), 12 grey.
/// Comparisons only: no division, no trigonometry.
#[inline]
fn hue_bin(r: i32, g: i32, b: i32, grey_chroma: i32) -> usize {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let c = max - min;
    if c < grey_chroma.max(1) {
        return 12;
    }
    // HSV: h' = base/2 + d/c with (base, d) chosen by the maximal channel.
    let (base, d) = if max == r {
        (0usize, g - b)
    } else if max == g {
        (4, b - r)
    } else {
        (8, r - g)
    };
    if d >= 0 {
        base + (2 * d >= c) as usize
    } else {
        (base + 10) % 12 + (-2 * d <= c) as usize
    }
}

#[inline]
fn edge_bin(m: i32) -> usize {
    (m >= EDGE_CUTS_S[0]) as usize + (m >= EDGE_CUTS_S[1]) as usize + (m >= EDGE_CUTS_S[2]) as usize
}

/// Index of (r, g, b) in a hue table.
#[inline(always)]
fn hue_lut_index(r: i32, g: i32, b: i32) -> usize {
    ((r - g + 255) * 511 + (g - b + 255)) as usize
}

fn build_hue_lut(grey: i32) -> Vec<u8> {
    let mut lut = vec![0u8; 511 * 511];
    for d1 in -255i32..=255 {
        for d2 in -255i32..=255 {
            // A representative (r, g, b) with r − g = d1, g − b = d2 (any offset gives the same
            // bin; channels may leave 0..=255 here, which hue_bin does not mind).
            let b = 0;
            let g = d2;
            let r = d1 + d2;
            lut[hue_lut_index(r, g, b)] = hue_bin(r, g, b, grey) as u8;
        }
    }
    lut
}

/// Adds one pixel's channels into `acc`. `gx`, `gy` are the Prewitt responses on S at this
/// pixel.
#[inline(always)]
fn add_pixel(
    acc: &mut [i64; NUM_CHANNELS],
    rgb: [u8; 3],
    gx: i32,
    gy: i32,
    hue: usize,
    recip: &[u32; 766],
) {
    let (r, g, b) = (rgb[0] as i32, rgb[1] as i32, rgb[2] as i32);
    let s = r + g + b;
    let exg = 2 * g - r - b;
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let pr = chroma8(r as u32, s as u32, recip);
    let pg = chroma8(g as u32, s as u32, recip);
    acc[CH_R] += r as i64;
    acc[CH_G] += g as i64;
    acc[CH_B] += b as i64;
    acc[CH_S2] += (s * s) as i64;
    acc[CH_EXG2] += (exg * exg) as i64;
    acc[CH_CHROMA] += (max - min) as i64;
    let (ax, ay) = (gx.abs(), gy.abs());
    acc[CH_GX] += ax as i64;
    acc[CH_GY] += ay as i64;
    acc[CH_PR] += pr;
    acc[CH_PR2] += pr * pr;
    acc[CH_PG] += pg;
    acc[CH_PG2] += pg * pg;
    acc[CH_COUNT] += 1;
    acc[CH_EDGE_BIN + edge_bin(ax + ay)] += 1;
    acc[CH_HUE_BIN + hue] += 1;
}

/// Frame-level means used by the relative features.
#[derive(Clone, Copy, Debug, Default)]
struct FrameMeans {
    chroma_r: f64,
    chroma_g: f64,
    exg: f64,
    intensity: f64,
    edge: f64,
}

fn frame_means(total: &[i64]) -> FrameMeans {
    let n = total[CH_COUNT].max(1) as f64;
    let s = (total[CH_R] + total[CH_G] + total[CH_B]) as f64;
    let (cr, cg) = if s > 0.0 {
        (total[CH_R] as f64 / s, total[CH_G] as f64 / s)
    } else {
        (1.0 / 3.0, 1.0 / 3.0)
    };
    FrameMeans {
        chroma_r: cr,
        chroma_g: cg,
        exg: (2 * total[CH_G] - total[CH_R] - total[CH_B]) as f64 / n / 255.0,
        intensity: s / (3.0 * n) / 255.0,
        edge: (total[CH_GX] + total[CH_GY]) as f64 / 3.0 / n / 255.0,
    }
}

fn std_from(sum: f64, sum2: f64, n: f64) -> f64 {
    let m = sum / n;
    (sum2 / n - m * m).max(0.0).sqrt()
}

/// Turns one block's channel sums into its feature vector.
fn finish_block(sums: &[i64], row_frac: f32, fm: &FrameMeans, out: &mut [f32]) {
    let n = sums[CH_COUNT].max(1) as f64;
    let (r, g, b) = (sums[CH_R] as f64, sums[CH_G] as f64, sums[CH_B] as f64);
    let s = r + g + b;
    let (cr, cg) = if s > 0.0 {
        (r / s, g / s)
    } else {
        (1.0 / 3.0, 1.0 / 3.0)
    };
    let exg_sum = 2.0 * g - r - b;
    let exg = exg_sum / n / 255.0;
    let intensity = s / (3.0 * n) / 255.0;
    let edge_x = sums[CH_GX] as f64 / 3.0 / n / 255.0;
    let edge_y = sums[CH_GY] as f64 / 3.0 / n / 255.0;
    out[0] = row_frac;
    out[1] = cr as f32;
    out[2] = cg as f32;
    out[3] = exg as f32;
    out[4] = intensity as f32;
    out[5] = (std_from(exg_sum, sums[CH_EXG2] as f64, n) / 255.0) as f32;
    out[6] = (std_from(s, sums[CH_S2] as f64, n) / 3.0 / 255.0) as f32;
    out[7] = (sums[CH_CHROMA] as f64 / n / 255.0) as f32;
    out[8] = (sums[CH_PR] as f64 / n / 255.0) as f32;
    out[9] = (std_from(sums[CH_PR] as f64, sums[CH_PR2] as f64, n) / 255.0) as f32;
    out[10] = (sums[CH_PG] as f64 / n / 255.0) as f32;
    out[11] = (std_from(sums[CH_PG] as f64, sums[CH_PG2] as f64, n) / 255.0) as f32;
    out[12] = edge_x as f32;
    out[13] = edge_y as f32;
    for k in 0..4 {
        out[14 + k] = (sums[CH_EDGE_BIN + k] as f64 / n) as f32;
    }
    for k in 0..13 {
        out[18 + k] = (sums[CH_HUE_BIN + k] as f64 / n) as f32;
    }
    out[31] = (cg - fm.chroma_g) as f32;
    out[32] = (cr - fm.chroma_r) as f32;
    out[33] = (exg - fm.exg) as f32;
    out[34] = (intensity / fm.intensity.max(1e-6)) as f32;
    out[35] = ((edge_x + edge_y) / fm.edge.max(1e-6)) as f32;
    // Illumination-invariant ratios (a shadow scales intensity, its spread and edges alike).
    let lit = intensity.max(INTENSITY_FLOOR);
    out[36] = ((edge_x + edge_y) / lit) as f32;
    out[37] = (edge_x / (edge_x + edge_y).max(1e-9)) as f32;
    out[38] = (out[6] as f64 / lit) as f32;
}

/// Floor on a block's mean intensity (0..1) in the ratio features: 5/255, so near-black blocks
/// do not produce huge ratios from sensor noise.
const INTENSITY_FLOOR: f64 = 5.0 / 255.0;

/// Own-block features the context features summarise: exg, chroma_g, intensity,
/// edge (x + y), saturation.
const CONTEXT_KEYS: usize = 5;

#[inline]
fn context_key(f: &[f32], k: usize) -> f32 {
    match k {
        0 => f[3],
        1 => f[2],
        2 => f[4],
        3 => f[12] + f[13],
        _ => f[7],
    }
}

/// Block-grid context, computed from the finished own-block features of the whole grid:
/// `nb_*` = mean over the block's existing 8-neighbours (the block itself when it has none),
/// `rowrel_*` = the block's value minus the mean of its grid row (perspective: blocks of one
/// image row are at about the same distance). `row_means` is caller-owned scratch of
/// `rows * CONTEXT_KEYS`.
fn context_features(l: &Layout, out: &mut [f32], row_means: &mut [f32]) {
    let nf = NUM_FEATURES;
    for r in 0..l.rows {
        let mut acc = [0f32; CONTEXT_KEYS];
        for c in 0..l.cols {
            let f = &out[(r * l.cols + c) * nf..][..nf];
            for (k, a) in acc.iter_mut().enumerate() {
                *a += context_key(f, k);
            }
        }
        for k in 0..CONTEXT_KEYS {
            row_means[r * CONTEXT_KEYS + k] = acc[k] / l.cols as f32;
        }
    }
    for r in 0..l.rows {
        for c in 0..l.cols {
            let mut acc = [0f32; CONTEXT_KEYS];
            let mut n = 0usize;
            for rr in r.saturating_sub(1)..(r + 2).min(l.rows) {
                for cc in c.saturating_sub(1)..(c + 2).min(l.cols) {
                    if (rr, cc) == (r, c) {
                        continue;
                    }
                    let f = &out[(rr * l.cols + cc) * nf..][..nf];
                    for (k, a) in acc.iter_mut().enumerate() {
                        *a += context_key(f, k);
                    }
                    n += 1;
                }
            }
            let i = r * l.cols + c;
            let mut own = [0f32; CONTEXT_KEYS];
            for (k, o) in own.iter_mut().enumerate() {
                *o = context_key(&out[i * nf..(i + 1) * nf], k);
            }
            let f = &mut out[i * nf..(i + 1) * nf];
            for k in 0..CONTEXT_KEYS {
                f[FIRST_CONTEXT_FEATURE + k] = if n == 0 { own[k] } else { acc[k] / n as f32 };
                f[FIRST_CONTEXT_FEATURE + CONTEXT_KEYS + k] =
                    own[k] - row_means[r * CONTEXT_KEYS + k];
            }
        }
    }
}

/// Row feature: the block's centre row as a fraction of the image height (0 top, 1 bottom).
fn row_frac(layout: &Layout, row: usize) -> f32 {
    ((row * layout.stride) as f64 + layout.block as f64 / 2.0) as f32 / layout.height as f32
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// Per-band scratch and output: the ring of S rows, one tile row of sums and its prefix, and
/// the block sums of the band's grid rows (see [`FeatureExtractor::set_bands`]).
#[derive(Debug, Clone)]
struct BandScratch {
    /// Padded S rows (width + 2) for the Prewitt window: rows y-1, y, y+1.
    s_rows: [Vec<i32>; 3],
    s_row_idx: [usize; 3],
    /// Per padded column: S(y−1) + S(y) + S(y+1) and S(y+1) − S(y−1) of the current row.
    col_sum: Vec<i32>,
    row_diff: Vec<i32>,
    /// One tile row of channel sums: tiles_x * NUM_CHANNELS.
    tile_row: Vec<i64>,
    /// Horizontal prefix over `tile_row`: (tiles_x + 1) * NUM_CHANNELS.
    prefix: Vec<i64>,
    /// Block sums of this band's grid rows: band rows * cols * NUM_CHANNELS.
    blocks: Vec<i64>,
    /// Channel sums over the tile rows this band owns (each tile row is owned by one band).
    total: Vec<i64>,
}

impl BandScratch {
    fn new(width: usize, tiles_x: usize, cells: usize) -> Self {
        Self {
            s_rows: [vec![0; width + 2], vec![0; width + 2], vec![0; width + 2]],
            s_row_idx: [usize::MAX; 3],
            col_sum: vec![0; width + 2],
            row_diff: vec![0; width + 2],
            tile_row: vec![0; tiles_x * NUM_CHANNELS],
            prefix: vec![0; (tiles_x + 1) * NUM_CHANNELS],
            blocks: vec![0; cells * NUM_CHANNELS],
            total: vec![0; NUM_CHANNELS],
        }
    }

    /// Makes S row `y` available in one of the three ring slots and returns the slot.
    fn s_row(&mut self, img: &RgbView<'_>, y: usize) -> usize {
        let slot = y % 3;
        if self.s_row_idx[slot] != y {
            let w = img.width;
            let row = &img.data[y * w * 3..(y + 1) * w * 3];
            rgb_sums(row, &mut self.s_rows[slot][1..w + 1]);
            let dst = &mut self.s_rows[slot];
            dst[0] = dst[1];
            dst[w + 1] = dst[w];
            self.s_row_idx[slot] = y;
        }
        slot
    }
}

with_avx2! {
    /// `dst[i] = R + G + B` of pixel `i` of the RGB row `row` (as many pixels as both hold).
    fn rgb_sums(row: &[u8], dst: &mut [i32]) = rgb_sums_simple else rgb_sums_plain;
}

/// The loop the compiler vectorises with AVX2 (as an interleaved load of stride 3).
#[inline(always)]
fn rgb_sums_simple(row: &[u8], dst: &mut [i32]) {
    for (d, p) in dst.iter_mut().zip(row.chunks_exact(3)) {
        *d = p[0] as i32 + p[1] as i32 + p[2] as i32;
    }
}

/// Without AVX2: four pixels per step from exact-size chunks, no bounds checks in the loop
/// (the stride-3 layout defeats SSE2 auto-vectorisation; this halves the scalar cost).
fn rgb_sums_plain(row: &[u8], dst: &mut [i32]) {
    // Both cut to the pixels they share, so that the two remainders below line up.
    let n = dst.len().min(row.len() / 3);
    let (row, dst) = (&row[..3 * n], &mut dst[..n]);
    let mut d4 = dst.chunks_exact_mut(4);
    let mut p4 = row.chunks_exact(12);
    for (d, p) in (&mut d4).zip(&mut p4) {
        d[0] = p[0] as i32 + p[1] as i32 + p[2] as i32;
        d[1] = p[3] as i32 + p[4] as i32 + p[5] as i32;
        d[2] = p[6] as i32 + p[7] as i32 + p[8] as i32;
        d[3] = p[9] as i32 + p[10] as i32 + p[11] as i32;
    }
    for (d, p) in d4
        .into_remainder()
        .iter_mut()
        .zip(p4.remainder().chunks_exact(3))
    {
        *d = p[0] as i32 + p[1] as i32 + p[2] as i32;
    }
}

/// What every band reads and nobody writes while a frame is extracted.
#[derive(Debug, Clone)]
struct Plan {
    layout: Layout,
    cfg: FeatureConfig,
    tile: usize,
    tiles_x: usize,
    /// `hue_bin` as a function of (R−G, G−B): 511 x 511 entries (the bin depends on the
    /// channel differences only). A table lookup instead of data-dependent branches, which
    /// mispredict on natural images.
    hue_lut: Vec<u8>,
}

impl Plan {
    /// Adds the channel sums of grid rows `band` into `sc.blocks` (indexed from the band's
    /// first row) and the band's own tile rows into `sc.total`. Reads the tile rows every
    /// block of the band covers, so overlapping blocks (stride < block) near a band edge see
    /// the same pixels as in one pass; a tile row counts towards `total` only in the band
    /// that owns it (`[first row · tile_stride, next band's first row · tile_stride)`, the
    /// last band up to the covered height).
    fn accumulate_band(&self, img: &RgbView<'_>, band: Range<usize>, sc: &mut BandScratch) {
        let l = self.layout;
        let recip: &[u32; 766] = &RECIP;
        let t = self.tile;
        let sub = self.cfg.subsample;
        let tile_stride = l.stride / t; // tiles between block origins
        let tile_block = l.block / t; // tiles per block side
        let tiles_y = l.covered_h() / t;
        let w = l.width;
        sc.blocks.fill(0);
        sc.total.fill(0);
        sc.s_row_idx = [usize::MAX; 3];
        if band.is_empty() {
            return;
        }
        let ty_first = band.start * tile_stride;
        let ty_end = ((band.end - 1) * tile_stride + tile_block).min(tiles_y);
        let owned_end = if band.end == l.rows {
            tiles_y
        } else {
            band.end * tile_stride
        };

        // Tile rows in a gap between blocks (stride > block) belong to no block but still count
        // towards the frame total, hence the `max`.
        for ty in ty_first..ty_end.max(owned_end) {
            sc.tile_row.fill(0);
            for y in ty * t..(ty + 1) * t {
                if y % sub != 0 {
                    continue;
                }
                let above = sc.s_row(img, y.saturating_sub(1));
                let mid = sc.s_row(img, y);
                let below = sc.s_row(img, (y + 1).min(l.height - 1));
                let (sa, sm, sb) = (&sc.s_rows[above], &sc.s_rows[mid], &sc.s_rows[below]);
                // Row passes (contiguous, vectorised): column sums for Gx, row differences for
                // Gy; per pixel then gx = V[p+1] − V[p−1], gy = D[p−1] + D[p] + D[p+1].
                for (((v, d), (a, m)), b) in sc
                    .col_sum
                    .iter_mut()
                    .zip(sc.row_diff.iter_mut())
                    .zip(sa.iter().zip(sm))
                    .zip(sb)
                {
                    *v = a + m + b;
                    *d = b - a;
                }
                let (vs, ds) = (&sc.col_sum, &sc.row_diff);
                let lut = &self.hue_lut[..];
                let row = &img.data[y * w * 3..(y + 1) * w * 3];
                for (tx, acc) in sc.tile_row.chunks_exact_mut(NUM_CHANNELS).enumerate() {
                    let Ok(acc) = <&mut [i64; NUM_CHANNELS]>::try_from(acc) else {
                        continue; // unreachable: chunks are exactly NUM_CHANNELS long
                    };
                    let end = (tx + 1) * t;
                    let mut x = (tx * t).div_ceil(sub) * sub;
                    while x < end {
                        // Padded index of pixel x is x + 1.
                        let p = x + 1;
                        let gx = vs[p + 1] - vs[p - 1];
                        let gy = ds[p - 1] + ds[p] + ds[p + 1];
                        let rgb = [row[x * 3], row[x * 3 + 1], row[x * 3 + 2]];
                        let hue = lut[hue_lut_index(rgb[0] as i32, rgb[1] as i32, rgb[2] as i32)]
                            as usize;
                        add_pixel(acc, rgb, gx, gy, hue.min(12), recip);
                        x += sub;
                    }
                }
            }
            // Horizontal prefix over this tile row.
            for k in 0..NUM_CHANNELS {
                sc.prefix[k] = 0;
            }
            for tx in 0..self.tiles_x {
                for k in 0..NUM_CHANNELS {
                    sc.prefix[(tx + 1) * NUM_CHANNELS + k] =
                        sc.prefix[tx * NUM_CHANNELS + k] + sc.tile_row[tx * NUM_CHANNELS + k];
                }
            }
            if ty < owned_end {
                for k in 0..NUM_CHANNELS {
                    sc.total[k] += sc.prefix[self.tiles_x * NUM_CHANNELS + k];
                }
            }
            // Block rows containing tile row ty: r*tile_stride <= ty < r*tile_stride + tile_block,
            // restricted to this band.
            let r_hi = (ty / tile_stride).min(band.end - 1);
            let r_lo = (ty + 1)
                .saturating_sub(tile_block)
                .div_ceil(tile_stride)
                .max(band.start);
            for r in r_lo..=r_hi {
                for c in 0..l.cols {
                    let x0 = c * tile_stride;
                    let x1 = x0 + tile_block;
                    let i = (r - band.start) * l.cols + c;
                    let dst = &mut sc.blocks[i * NUM_CHANNELS..][..NUM_CHANNELS];
                    for (k, d) in dst.iter_mut().enumerate() {
                        *d += sc.prefix[x1 * NUM_CHANNELS + k] - sc.prefix[x0 * NUM_CHANNELS + k];
                    }
                }
            }
        }
    }
}

/// Band-parallel extraction: the pool and one scratch per band.
#[derive(Debug)]
struct Split {
    pool: Arc<BandPool>,
    ranges: Vec<Range<usize>>,
}

/// Computes the block features of frames of one size; owns all scratch buffers.
#[derive(Debug)]
pub struct FeatureExtractor {
    plan: Plan,
    /// One scratch per band (one when not split); a band's mutex is only ever taken by the
    /// thread running that band, and by `extract` after the bands are done.
    bands: Vec<Mutex<BandScratch>>,
    split: Option<Split>,
    total: Vec<i64>,
    /// Per grid row means of the context keys: rows * CONTEXT_KEYS.
    row_means: Vec<f32>,
    coarse: CoarseImage,
}

impl Clone for FeatureExtractor {
    fn clone(&self) -> Self {
        Self {
            plan: self.plan.clone(),
            bands: self
                .bands
                .iter()
                .map(|b| Mutex::new(lock(b).clone()))
                .collect(),
            split: self.split.as_ref().map(|s| Split {
                pool: Arc::clone(&s.pool),
                ranges: s.ranges.clone(),
            }),
            total: self.total.clone(),
            row_means: self.row_means.clone(),
            coarse: self.coarse.clone(),
        }
    }
}

fn lock(m: &Mutex<BandScratch>) -> std::sync::MutexGuard<'_, BandScratch> {
    // Scratch is fully rewritten by every frame, so a poisoned one is as good as any.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl FeatureExtractor {
    /// An extractor for `width`x`height` frames and the given block layout.
    ///
    /// # Errors
    /// [`FeatureError::Geometry`] when the block does not fit, [`FeatureError::Subsample`] when
    /// `cfg.subsample` is 0 or larger than the block.
    pub fn new(
        width: usize,
        height: usize,
        block: usize,
        stride: usize,
        cfg: FeatureConfig,
    ) -> Result<Self, FeatureError> {
        let layout = Layout::new(width, height, block, stride)?;
        if cfg.subsample == 0 || cfg.subsample > block {
            return Err(FeatureError::Subsample {
                subsample: cfg.subsample,
                block,
            });
        }
        let tile = gcd(block, stride);
        let tiles_x = layout.covered_w() / tile;
        Ok(Self {
            plan: Plan {
                layout,
                cfg,
                tile,
                tiles_x,
                hue_lut: build_hue_lut(cfg.grey_chroma as i32),
            },
            bands: vec![Mutex::new(BandScratch::new(width, tiles_x, layout.cells()))],
            split: None,
            total: vec![0; NUM_CHANNELS],
            row_means: vec![0.0; layout.rows * CONTEXT_KEYS],
            coarse: CoarseImage::new(width, height),
        })
    }

    /// Splits every following [`extract`](Self::extract) into `pool.bands()` bands of grid
    /// rows run on `pool` (see [`super::bands`]); results are identical to one pass. A pool
    /// of one band, or more bands than grid rows, is clamped.
    pub fn set_bands(&mut self, pool: Arc<BandPool>) {
        let l = self.plan.layout;
        let n = pool.bands().clamp(1, l.rows);
        let ranges: Vec<_> = (0..n).map(|i| band_range(l.rows, n, i)).collect();
        self.bands = ranges
            .iter()
            .map(|r| {
                Mutex::new(BandScratch::new(
                    l.width,
                    self.plan.tiles_x,
                    r.len() * l.cols,
                ))
            })
            .collect();
        self.split = (n > 1).then_some(Split { pool, ranges });
    }

    pub fn layout(&self) -> Layout {
        self.plan.layout
    }

    pub fn config(&self) -> FeatureConfig {
        self.plan.cfg
    }

    /// Number of `f32` values [`extract`](Self::extract) writes: cells × [`NUM_FEATURES`].
    pub fn output_len(&self) -> usize {
        self.plan.layout.cells() * NUM_FEATURES
    }

    /// Writes the features of every block of `img` into `out` (cell-major: cell i's features at
    /// `out[i*NUM_FEATURES..(i+1)*NUM_FEATURES]`). Allocates nothing.
    ///
    /// # Errors
    /// [`FeatureError::ImageSize`] when `img` is not the size the extractor was built for,
    /// [`FeatureError::OutputSize`] when `out` has the wrong length, [`FeatureError::Band`]
    /// when a band worker panicked.
    pub fn extract(&mut self, img: RgbView<'_>, out: &mut [f32]) -> Result<(), FeatureError> {
        let l = self.plan.layout;
        if img.width != l.width
            || img.height != l.height
            || img.data.len() != l.width * l.height * 3
        {
            return Err(FeatureError::ImageSize {
                want_w: l.width,
                want_h: l.height,
                got_w: img.width,
                got_h: img.height,
            });
        }
        if out.len() != self.output_len() {
            return Err(FeatureError::OutputSize {
                want: self.output_len(),
                got: out.len(),
                cells: l.cells(),
            });
        }
        match &self.split {
            None => self
                .plan
                .accumulate_band(&img, 0..l.rows, &mut lock(&self.bands[0])),
            Some(split) => {
                let (plan, bands, ranges) = (&self.plan, &self.bands, &split.ranges);
                // A pool may have more bands than this grid has rows: those bands idle.
                split.pool.run(&|b| {
                    if let (Some(rows), Some(sc)) = (ranges.get(b), bands.get(b)) {
                        plan.accumulate_band(&img, rows.clone(), &mut lock(sc));
                    }
                })?;
            }
        }
        self.total.fill(0);
        for b in &self.bands {
            for (t, v) in self.total.iter_mut().zip(&lock(b).total) {
                *t += v;
            }
        }
        let fm = frame_means(&self.total);
        let mut first_row = 0;
        for b in &self.bands {
            let sc = lock(b);
            let band_rows = sc.blocks.len() / (l.cols * NUM_CHANNELS);
            for r in first_row..first_row + band_rows {
                let rf = row_frac(&l, r);
                for c in 0..l.cols {
                    let i = r * l.cols + c;
                    let j = (r - first_row) * l.cols + c;
                    finish_block(
                        &sc.blocks[j * NUM_CHANNELS..(j + 1) * NUM_CHANNELS],
                        rf,
                        &fm,
                        &mut out[i * NUM_FEATURES..(i + 1) * NUM_FEATURES],
                    );
                }
            }
            first_row += band_rows;
        }
        context_features(&l, out, &mut self.row_means);
        patch_features(&l, self.plan.cfg, img, &mut self.coarse, out);
        Ok(())
    }
}

/// Writes (or, with the patch off, zeroes) every cell's coarse-patch features.
fn patch_features(
    l: &Layout,
    cfg: FeatureConfig,
    img: RgbView<'_>,
    coarse: &mut CoarseImage,
    out: &mut [f32],
) {
    if cfg.coarse_patch {
        coarse.build(img, cfg.subsample);
    }
    for r in 0..l.rows {
        for c in 0..l.cols {
            let f = &mut out[(r * l.cols + c) * NUM_FEATURES..][FIRST_PATCH_FEATURE..NUM_FEATURES];
            if cfg.coarse_patch {
                coarse.patch(c * l.stride + l.block / 2, r * l.stride + l.block / 2, f);
            } else {
                f.fill(0.0);
            }
        }
    }
}

/// S = R+G+B at (x, y) with the border replicated.
fn s_at(img: &RgbView<'_>, x: isize, y: isize) -> i32 {
    let x = x.clamp(0, img.width as isize - 1) as usize;
    let y = y.clamp(0, img.height as isize - 1) as usize;
    let i = (y * img.width + x) * 3;
    img.data[i] as i32 + img.data[i + 1] as i32 + img.data[i + 2] as i32
}

/// Naive oracle: loops over every block's pixels directly (no tiles, no prefix sums, no ring
/// buffers). Slow; used by tests to check [`FeatureExtractor::extract`].
///
/// # Errors
/// As [`FeatureExtractor::new`].
pub fn extract_reference(
    img: RgbView<'_>,
    block: usize,
    stride: usize,
    cfg: FeatureConfig,
) -> Result<Vec<f32>, FeatureError> {
    let l = Layout::new(img.width, img.height, block, stride)?;
    if cfg.subsample == 0 || cfg.subsample > block {
        return Err(FeatureError::Subsample {
            subsample: cfg.subsample,
            block,
        });
    }
    let recip: &[u32; 766] = &RECIP;
    let grey = cfg.grey_chroma as i32;
    let sums_over = |x0: usize, y0: usize, x1: usize, y1: usize| -> [i64; NUM_CHANNELS] {
        let mut acc = [0i64; NUM_CHANNELS];
        for y in y0..y1 {
            for x in x0..x1 {
                if x % cfg.subsample != 0 || y % cfg.subsample != 0 {
                    continue;
                }
                let (xi, yi) = (x as isize, y as isize);
                let mut gx = 0;
                let mut gy = 0;
                for d in -1..=1 {
                    gx += s_at(&img, xi + 1, yi + d) - s_at(&img, xi - 1, yi + d);
                    gy += s_at(&img, xi + d, yi + 1) - s_at(&img, xi + d, yi - 1);
                }
                let i = (y * img.width + x) * 3;
                let rgb = [img.data[i], img.data[i + 1], img.data[i + 2]];
                let hue = hue_bin(rgb[0] as i32, rgb[1] as i32, rgb[2] as i32, grey);
                add_pixel(&mut acc, rgb, gx, gy, hue, recip);
            }
        }
        acc
    };
    let fm = frame_means(&sums_over(0, 0, l.covered_w(), l.covered_h()));
    let mut out = vec![0f32; l.cells() * NUM_FEATURES];
    for r in 0..l.rows {
        for c in 0..l.cols {
            let (x0, y0) = (c * stride, r * stride);
            let sums = sums_over(x0, y0, x0 + block, y0 + block);
            let i = r * l.cols + c;
            finish_block(
                &sums,
                row_frac(&l, r),
                &fm,
                &mut out[i * NUM_FEATURES..(i + 1) * NUM_FEATURES],
            );
        }
    }
    let mut row_means = vec![0f32; l.rows * CONTEXT_KEYS];
    context_features(&l, &mut out, &mut row_means);
    if cfg.coarse_patch {
        reference_patches(img, &l, cfg.subsample, &mut out);
    }
    Ok(out)
}

/// Naive coarse patches for [`extract_reference`]: every tile's mean straight from its
/// sampled pixels, the frame normalisation in two passes in f64, each block's patch indexed
/// without the fast path's buffers.
fn reference_patches(img: RgbView<'_>, l: &Layout, sub: usize, out: &mut [f32]) {
    use super::coarse::{SCALE, SIDE};
    let (cw, chh) = (
        img.width.div_ceil(SCALE).max(1),
        img.height.div_ceil(SCALE).max(1),
    );
    let mut tiles: Vec<Option<[f64; 3]>> = vec![None; cw * chh];
    for ty in 0..chh {
        for tx in 0..cw {
            let (mut acc, mut n) = ([0f64; 3], 0usize);
            for y in ty * SCALE..((ty + 1) * SCALE).min(img.height) {
                for x in tx * SCALE..((tx + 1) * SCALE).min(img.width) {
                    if x % sub == 0 && y % sub == 0 {
                        for (k, a) in acc.iter_mut().enumerate() {
                            *a += img.data[(y * img.width + x) * 3 + k] as f64;
                        }
                        n += 1;
                    }
                }
            }
            if n > 0 {
                tiles[ty * cw + tx] = Some(acc.map(|a| a / n as f64));
            }
        }
    }
    let seen: Vec<[f64; 3]> = tiles.iter().flatten().copied().collect();
    let count = seen.len().max(1) as f64;
    let mean: [f64; 3] = std::array::from_fn(|k| seen.iter().map(|t| t[k]).sum::<f64>() / count);
    let spread: [f64; 3] = std::array::from_fn(|k| {
        let var = seen.iter().map(|t| (t[k] - mean[k]).powi(2)).sum::<f64>() / count;
        var.sqrt() + 1.0
    });
    for r in 0..l.rows {
        for c in 0..l.cols {
            let (cx, cy) = (
                (c * l.stride + l.block / 2) / SCALE,
                (r * l.stride + l.block / 2) / SCALE,
            );
            for dy in 0..SIDE {
                for dx in 0..SIDE {
                    let px = (cx + dx).saturating_sub(SIDE / 2).min(cw - 1);
                    let py = (cy + dy).saturating_sub(SIDE / 2).min(chh - 1);
                    for k in 0..3 {
                        let v = tiles[py * cw + px].map_or(0.0, |t| (t[k] - mean[k]) / spread[k]);
                        out[(r * l.cols + c) * NUM_FEATURES
                            + FIRST_PATCH_FEATURE
                            + (dy * SIDE + dx) * 3
                            + k] = v as f32;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::RgbImage;
    use proptest::prelude::*;

    fn uniform(w: usize, h: usize, rgb: [u8; 3]) -> RgbImage {
        let mut img = RgbImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                img.put_pixel(x, y, rgb);
            }
        }
        img
    }

    fn feature(out: &[f32], cell: usize, name: &str) -> f32 {
        let k = FEATURE_NAMES.iter().position(|n| *n == name).unwrap();
        out[cell * NUM_FEATURES + k]
    }

    #[test]
    fn a_uniform_green_block_has_hand_computed_colour_features_and_no_edges() {
        // R=40, G=120, B=40: S=200, chroma g = 0.6, r = 0.2, ExG = 2*120-80 = 160.
        let img = uniform(8, 8, [40, 120, 40]);
        let mut fx = FeatureExtractor::new(8, 8, 4, 4, FeatureConfig::default()).unwrap();
        let mut out = vec![0.0; fx.output_len()];
        fx.extract(img.view(), &mut out).unwrap();
        assert!((feature(&out, 0, "chroma_g") - 0.6).abs() < 1e-6);
        assert!((feature(&out, 0, "chroma_r") - 0.2).abs() < 1e-6);
        assert!((feature(&out, 0, "exg") - 160.0 / 255.0).abs() < 1e-6);
        assert!((feature(&out, 0, "intensity") - (200.0 / 3.0) / 255.0).abs() < 1e-6);
        assert!((feature(&out, 0, "saturation") - 80.0 / 255.0).abs() < 1e-6);
        // pixel chroma g in fixed point: 120 * ((255<<16)/200) >> 16 = 152.
        assert!((feature(&out, 0, "pix_g_mean") - 152.0 / 255.0).abs() < 1e-6);
        assert_eq!(feature(&out, 0, "exg_std"), 0.0);
        assert_eq!(feature(&out, 0, "edge_x"), 0.0);
        assert_eq!(feature(&out, 0, "edge_bin0"), 1.0);
        // G is max and B >= R: sextant green->cyan.
        // G is max, d = B - R = 0 < C/2: the 120-150° sector.
        assert_eq!(feature(&out, 0, "hue_120"), 1.0);
        // Context on a uniform frame: neighbours equal the block, nothing relative to the row.
        assert!((feature(&out, 0, "nb_exg") - 160.0 / 255.0).abs() < 1e-6);
        assert_eq!(feature(&out, 3, "rowrel_intensity"), 0.0);
        assert_eq!(feature(&out, 0, "rel_exg"), 0.0);
        assert!((feature(&out, 0, "rel_intensity") - 1.0).abs() < 1e-6);
        // Row of the first block row: centre 2 of height 8; second block row: 6/8.
        assert_eq!(feature(&out, 0, "row"), 0.25);
        assert_eq!(feature(&out, 2, "row"), 0.75);
    }

    #[test]
    fn a_vertical_step_edge_gives_the_hand_computed_prewitt_mean() {
        // Left half black, right half white (S = 765), 4x4 image, one 4x4 block.
        let mut img = uniform(4, 4, [0, 0, 0]);
        for y in 0..4 {
            for x in 2..4 {
                img.put_pixel(x, y, [255, 255, 255]);
            }
        }
        let out = extract_reference(img.view(), 4, 4, FeatureConfig::default()).unwrap();
        // gx on S: columns 1 and 2 see 3*765 = 2295, columns 0 and 3 see 0 (replicated border).
        // Mean |gx| = (2 * 4 * 2295) / 16 = 1147.5 in S units; /3/255 = 1.5.
        assert!((feature(&out, 0, "edge_x") - 1.5).abs() < 1e-6);
        assert_eq!(feature(&out, 0, "edge_y"), 0.0);
        // Half the pixels land in the top edge bin, half in the bottom one.
        assert_eq!(feature(&out, 0, "edge_bin3"), 0.5);
        assert_eq!(feature(&out, 0, "edge_bin0"), 0.5);
        assert_eq!(feature(&out, 0, "hue_grey"), 1.0);
    }

    #[test]
    fn hue_sectors_of_known_colours_are_the_hand_computed_30_degree_bins() {
        // (colour, true HSV hue, expected sector)
        let cases = [
            ([255, 0, 0], 0.0, 0),
            ([255, 255, 0], 60.0, 1), // exactly on a sextant boundary: lower sector
            ([0, 255, 0], 120.0, 4),
            ([0, 255, 128], 150.1, 5),
            ([255, 0, 128], 329.9, 10),
            ([128, 0, 255], 270.1, 9),
            ([40, 120, 40], 120.0, 4),
            ([100, 100, 100], f64::NAN, 12),
        ];
        for (rgb, _hue, want) in cases {
            assert_eq!(hue_bin(rgb[0], rgb[1], rgb[2], 12), want, "{rgb:?}");
        }
        assert_eq!(edge_bin(62), 0);
        assert_eq!(edge_bin(63), 1);
        assert_eq!(edge_bin(567), 3);
    }

    #[test]
    fn a_wrong_sized_image_or_output_is_an_error_not_a_panic() {
        let mut fx = FeatureExtractor::new(8, 8, 4, 2, FeatureConfig::default()).unwrap();
        let img = uniform(9, 8, [1, 2, 3]);
        let mut out = vec![0.0; fx.output_len()];
        assert!(matches!(
            fx.extract(img.view(), &mut out),
            Err(FeatureError::ImageSize { .. })
        ));
        let img = uniform(8, 8, [1, 2, 3]);
        let mut short = vec![0.0; 3];
        assert!(matches!(
            fx.extract(img.view(), &mut short),
            Err(FeatureError::OutputSize { .. })
        ));
        assert!(FeatureExtractor::new(8, 8, 9, 2, FeatureConfig::default()).is_err());
    }

    #[test]
    fn the_coarse_patch_is_the_coarse_image_around_each_block_centre_and_zero_when_off() {
        // 64x48, left half dark green, right half bright grey; blocks 16, stride 16.
        let mut img = uniform(64, 48, [20, 90, 30]);
        for y in 0..48 {
            for x in 32..64 {
                img.put_pixel(x, y, [200, 200, 200]);
            }
        }
        let on = FeatureConfig {
            subsample: 2,
            coarse_patch: true,
            ..FeatureConfig::default()
        };
        let mut fx = FeatureExtractor::new(64, 48, 16, 16, on).unwrap();
        let mut out = vec![f32::NAN; fx.output_len()];
        fx.extract(img.view(), &mut out).unwrap();
        let mut coarse = CoarseImage::new(64, 48);
        coarse.build(img.view(), 2);
        let mut want = vec![0.0; PATCH_LEN];
        let l = fx.layout();
        for r in 0..l.rows {
            for c in 0..l.cols {
                coarse.patch(c * 16 + 8, r * 16 + 8, &mut want);
                let i = r * l.cols + c;
                let got = &out[i * NUM_FEATURES + FIRST_PATCH_FEATURE..(i + 1) * NUM_FEATURES];
                assert_eq!(got, &want[..], "cell {c},{r}");
            }
        }
        // Block (0,0) is dark green: its own coarse pixel (patch centre, dy = dx = 3) has R
        // below the frame's mean R; block (3,0) is grey: above.
        let centre_r = FIRST_PATCH_FEATURE + (3 * 6 + 3) * 3;
        assert!(out[centre_r] < 0.0 && out[3 * NUM_FEATURES + centre_r] > 0.0);
        let mut fx = FeatureExtractor::new(64, 48, 16, 16, FeatureConfig::default()).unwrap();
        fx.extract(img.view(), &mut out).unwrap();
        assert!(out
            .chunks_exact(NUM_FEATURES)
            .all(|f| f[FIRST_PATCH_FEATURE..].iter().all(|&v| v == 0.0)));
        assert_eq!(feature_name(FIRST_PATCH_FEATURE), "patch_0_0_r");
        assert_eq!(feature_name(2), "chroma_g");
    }

    proptest! {
        #[test]
        fn the_rgb_sum_row_kernels_agree_with_the_sum_of_each_pixel(
            row in proptest::collection::vec(any::<u8>(), 0..200), spare in 0usize..9,
        ) {
            let pixels = row.len() / 3;
            // As many sums as pixels, or more slots than pixels (left untouched).
            let want: Vec<i32> = row
                .chunks_exact(3)
                .map(|p| p.iter().map(|&v| v as i32).sum())
                .chain(std::iter::repeat_n(-1, spare))
                .collect();
            for kernel in [rgb_sums as fn(&[u8], &mut [i32]), rgb_sums_plain, rgb_sums_simple] {
                let mut got = vec![-1; pixels + spare];
                kernel(&row, &mut got);
                prop_assert_eq!(&got, &want);
            }
            // A destination shorter than the row: only its slots are written.
            let short = pixels / 2;
            let mut got = vec![-1; short];
            rgb_sums(&row, &mut got);
            prop_assert_eq!(&got[..], &want[..short]);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn the_tiled_extractor_matches_the_naive_reference(
            w in 4usize..40, h in 4usize..40, block in 2usize..12, stride in 1usize..12,
            sub in 1usize..3, seed in any::<u64>(),
        ) {
            prop_assume!(block <= w && block <= h && sub <= block);
            let mut state = seed | 1;
            let mut img = RgbImage::new(w, h);
            for v in img.data.iter_mut() {
                state ^= state << 13; state ^= state >> 7; state ^= state << 17;
                *v = (state >> 24) as u8;
            }
            let cfg = FeatureConfig { subsample: sub, grey_chroma: 12, coarse_patch: seed % 2 == 0 };
            let want = extract_reference(img.view(), block, stride, cfg).unwrap();
            let mut fx = FeatureExtractor::new(w, h, block, stride, cfg).unwrap();
            let mut got = vec![f32::NAN; fx.output_len()];
            fx.extract(img.view(), &mut got).unwrap();
            // Twice, to prove no state leaks between frames.
            fx.extract(img.view(), &mut got).unwrap();
            for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                // Both divide identical i64 sums: equal up to f32 rounding.
                prop_assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "feature {} ({}): {} vs {}", i, feature_name(i % NUM_FEATURES), a, b);
            }
        }
    }
}

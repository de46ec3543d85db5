//! The grass classifier of the thesis (`shared/seed/thesis.txt`, chapter 3): HSI hue, Prewitt
//! texture, seven block statistics, per-identifier decisions and the weighted vote.
//!
//! It is shaped as three layers so that the fast code can be proved equal to the plain code:
//! - [`reference`](mod@reference): a plain, per-pixel, allocate-freely scalar oracle that follows the equations
//!   line by line. Nothing in production calls it per frame.
//! - [`Segmenter`] ([`segmenter`]): the production path. It owns every scratch buffer (sized at
//!   [`Segmenter::new`]), streams the frame row by row with bit-packed binary rows and popcounts,
//!   decides hue through a precomputed table, and allocates nothing per frame.
//! - [`stats`]: what both share. The image work of both paths ends in integer block sums
//!   ([`BlockStats`]); the floating-point statistics, the decisions and the vote are computed
//!   from those integers by the same functions. So the integer sums are compared bit-exactly
//!   and the statistics, decisions and votes are then bit-exact by construction (float
//!   tolerance: zero).
//!
//! [`model`] holds the versioned model file and the thesis defaults; [`dataset`], [`eval`] and
//! [`plot`] are the offline tools behind `grassd train/eval/segment`.
//!
//! A model file may instead carry a learned block classifier (issue 7, the shipped default:
//! [`classifier`] over [`features`], with [`coarse`] context, [`postfilter`], the grass
//! [`envelope`], optionally the frame network of [`net`] / [`net_infer`]). The [`Segmenter`] then runs that path
//! ([`classifier::LearnedPath`]) and not the thesis statistics and vote above; the three layers
//! (reference, fast path, proptests that they agree) hold for it the same way.
//!
//! # Choices where the thesis is ambiguous (each is tested or asserted in this module's tests)
//! - **Hue (eq. 3–6)**: the normalisation by `R+G+B` (eq. 4–6) cancels exactly in the ratio of
//!   eq. 3, so hue is computed from the integer differences `R−G`, `G−B`, `R−B` in `f64`
//!   (`acos`, then `2π − acos` when `B > G`). This makes hue a function of `(R−G, G−B)` only,
//!   which is what lets the production path use an exact 511×511 table.
//! - **Grey (undefined hue)**: a pixel whose `max(R,G,B) − min(R,G,B) <= grey_tolerance` has no
//!   hue and is never grass-hued. The default tolerance is 0: exactly the thesis's singularity
//!   (`R = G = B`, including black). The model file may raise it.
//! - **Hue truncation (eq. 7)**: `H = (int)(180·h/π)` truncates toward zero to an integer
//!   degree; a result of 360 (possible only by rounding of `2π − acos` for hues just below
//!   360°) is folded to 359 so `H ∈ [0, 360)`.
//! - **Hue window**: a pixel is grass-hued when the circular distance `min(|H−μ|, 360−|H−μ|)`
//!   is `<= k·σ` (k = 2, "within two standard deviations", inclusive). For the thesis's
//!   μ = 180.04 the circular and linear distances are the same.
//! - **Hue block rule**: a block is grass by hue when `count > min_fraction · n` ("more than
//!   50 %", strict), with `n = block²` counting grey pixels as not grass-hued.
//! - **Intensity (eq. 8)**: `I = (R+G+B)/3` is kept exact: the code works on `S = R+G+B` and
//!   divides by 3 only where a value in intensity units is reported. No truncation to u8.
//! - **Prewitt (eq. 1–2)**: applied as correlation with the kernels exactly as printed (`Gx` =
//!   right column minus left column, `Gy` = bottom row minus top row, y grows downward), as
//!   OpenCV's `filter2D` does. `Gx` gives the "horizontal" texture image (hTx), `Gy` the
//!   "vertical" one (vTx).
//! - **Signed vs absolute**: the grayscale texture images are the SIGNED responses (Table 1's
//!   mean grayscale texture of grass is negative, which only a signed response can give); the
//!   binary images threshold the edge STRENGTH `|response| > edge_threshold` (strictly above;
//!   "discarding edge strengths below … and setting … above the threshold to 1"). In integer
//!   form: `|G(S)| > floor(3·t)`, which equals `|G(S)/3| > t` for every real `t >= 0`.
//! - **Image borders**: Prewitt needs a 3×3 neighbourhood; outside the image the intensity is
//!   the nearest edge pixel's (border replicate / clamp-to-edge), so border pixels get a real
//!   (one-sided) response instead of an artificial row of zeros. Inside the image the 3×3
//!   neighbourhood may reach outside the block: blocks are cut from the texture image of the
//!   whole frame, as the thesis cuts neighbourhoods from whole images.
//! - **Unconnected pixels**: a set pixel of a binary image with none of its 8 neighbours set (in
//!   the same binary image, one pass on the thresholded image, neighbours across block borders
//!   count, outside the image counts as unset) is cleared. Done separately for h and v, before
//!   the combination; combined = cleaned h OR cleaned v ("summed" read as a binary union).
//! - **Block grid**: only whole blocks; cell `(col,row)` covers `x ∈ [col·stride,
//!   col·stride+block)`; `cols = (width − block)/stride + 1`. Pixels right of / below the last
//!   whole block are not classified (they still feed Prewitt of their neighbours). A block
//!   larger than the image is an error. Stride defaults to the block (the thesis's
//!   non-overlapping blocks).
//! - **Statistics**: variance (eq. 10) uses `w` = set pixels of the cleaned binary image and
//!   `n = block²`; the binary area is `M00` of the cleaned h / v image (= `w`); the mean
//!   grayscale texture is `Σ G / n` in intensity units (signed); moments (eq. 11–13) use local
//!   0-based coordinates inside the block (so a 31×31 block's centre is 15, as in Table 1).
//! - **Empty block centroid**: `M00 = 0` makes eq. 12–13 undefined; the centroid identifier
//!   then says "not grass" (grass always has edges) and the statistic is reported as absent.
//! - **Texture decisions**: `|stat − mean| <= k·σ` (inclusive), k = 3; the centroid identifier
//!   is one identifier that needs both `x̄` and `ȳ` within range.
//! - **Vote (eq. 15)**: `Σ α_i` over identifiers that say grass, summed in `f64` in the fixed
//!   order of [`Identifier::ALL`], stored as `f32`; a block is grass when the `f64` vote is
//!   strictly greater than the threshold ("voting agreement greater than 0.5").
//! - **Weights**: the defaults are Table 4 (six identifiers, mean-texture weights 0, as the
//!   thesis drops them); training derives α by eq. 14, `(2·grass recall + obstacle recall)/3`
//!   (its 80 grass and 40 obstacle samples), drops identifiers with α <= 0.75 like the thesis,
//!   and normalises the rest to sum 1; what training cannot take from the thesis (grass
//!   statistics from all pure-grass blocks, not illuminated grass only) is in [`train`].
//! - **Built-in hue (eq. 16)**: μ = 180.04°, σ = 30.08° as printed. Eq. 3 on RGB grass gives
//!   ≈ 95–110° (ycor-dev trains 106.75°), so the built-in window accepts only about a quarter
//!   to a third of real grass pixels; the thesis's camera or conversion (perhaps BGR channel
//!   order, which moves grass to ≈ 140–155°) is not recoverable from the text. Train a model
//!   on your frames instead.

/// Defines `$name` to run `$plain` compiled for AVX2 when the CPU has it (checked at runtime),
/// else as built. For loops whose AVX2 build gives the same bits (no sum reordered: independent
/// channels or lanes), so the plain function is the reference. Defined here, before the
/// modules, so that every module of `vision` can use it.
/// `= plain else other;` runs `other` where AVX2 is missing (a loop shaped for scalar code).
macro_rules! with_avx2 {
    (@without $plain:ident) => { $plain };
    (@without $plain:ident $other:ident) => { $other };
    ($($(#[$meta:meta])* fn $name:ident($($arg:ident: $ty:ty),*) $(-> $ret:ty)? = $plain:ident $(else $other:ident)?;)*) => {$(
        $(#[$meta])*
        #[allow(unsafe_code)]
        fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                fn avx2($($arg: $ty),*) $(-> $ret)? {
                    $plain($($arg),*)
                }
                if std::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has AVX2 (checked on the line above), the one
                    // requirement of calling a function built with that target feature.
                    return unsafe { avx2($($arg),*) };
                }
            }
            with_avx2!(@without $plain $($other)?)($($arg),*)
        }
    )*};
}

pub mod bands;
pub mod classifier;
pub mod coarse;
pub mod dataset;
pub mod envelope;
pub mod eval;
pub mod fast;
pub mod fast_trees;
pub mod features;
pub mod kernels;
pub mod model;
pub mod net;
pub mod net_infer;
pub mod operating_point;
pub mod plot;
pub mod postfilter;
pub mod reference;
pub mod segmenter;
pub mod stats;
pub mod train;

pub use model::{Model, ModelError};
pub use segmenter::{Segmenter, StageTimes};
pub use stats::{BlockStats, Features, Identifier};

/// Why the vision pipeline could not run on a given image or model.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum VisionError {
    #[error("block of {block}x{block} px does not fit in a {width}x{height} image")]
    BlockTooLarge {
        block: usize,
        width: usize,
        height: usize,
    },
    #[error("invalid block grid: {reason}")]
    InvalidGrid { reason: String },
    /// The model's check that it tells anything from grass failed on a frame of a handful of
    /// blocks, where its frame-relative features compare a block with itself: the frame, not
    /// the model, is the likelier cause.
    #[error(
        "the {width}x{height} frame holds only {blocks} block(s) of {block} px, too few for the \
         model's frame-relative features (on uniform frames it calls every block grass): is the \
         frame far smaller than the camera's?"
    )]
    FrameTooSmall {
        width: usize,
        height: usize,
        blocks: usize,
        block: usize,
    },
    #[error(
        "image is {got_width}x{got_height}, the segmenter was built for {want_width}x{want_height}"
    )]
    ImageSize {
        want_width: usize,
        want_height: usize,
        got_width: usize,
        got_height: usize,
    },
    #[error("image buffer holds {got} bytes, a {width}x{height} RGB8 image needs {want}")]
    BufferSize {
        width: usize,
        height: usize,
        want: usize,
        got: usize,
    },
    #[error("segmentation output is for a {got_cols}x{got_rows} grid, the segmenter's is {want_cols}x{want_rows}")]
    OutputGrid {
        want_cols: usize,
        want_rows: usize,
        got_cols: usize,
        got_rows: usize,
    },
    #[error("invalid model: {reason}")]
    InvalidModel { reason: String },
    #[error("frame not segmented")]
    Band { source: bands::BandPanicked },
}

/// The grid of square blocks laid over an image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlockGrid {
    pub width: usize,
    pub height: usize,
    pub block: usize,
    pub stride: usize,
    pub cols: usize,
    pub rows: usize,
}

impl BlockGrid {
    /// The grid of whole `block`×`block` cells, `stride` apart, that fit in the image.
    ///
    /// # Errors
    /// [`VisionError::BlockTooLarge`] when the block does not fit, [`VisionError::InvalidGrid`]
    /// for a zero block or stride.
    pub fn new(
        width: usize,
        height: usize,
        block: usize,
        stride: usize,
    ) -> Result<BlockGrid, VisionError> {
        if block == 0 || stride == 0 {
            return Err(VisionError::InvalidGrid {
                reason: format!("block ({block}) and stride ({stride}) must be at least 1"),
            });
        }
        if block > width || block > height {
            return Err(VisionError::BlockTooLarge {
                block,
                width,
                height,
            });
        }
        Ok(BlockGrid {
            width,
            height,
            block,
            stride,
            cols: (width - block) / stride + 1,
            rows: (height - block) / stride + 1,
        })
    }

    /// Number of cells.
    pub fn len(&self) -> usize {
        self.cols * self.rows
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Top-left pixel of cell `i` (`i = row*cols + col`).
    pub fn origin(&self, i: usize) -> (usize, usize) {
        ((i % self.cols) * self.stride, (i / self.cols) * self.stride)
    }

    /// The cell a picture shows at pixel `(x, y)`: of the cells covering it (several when the
    /// stride is below the block), the last in index order; `None` outside every cell.
    pub fn last_cell_at(&self, x: usize, y: usize) -> Option<usize> {
        if self.cols == 0 || self.rows == 0 || self.stride == 0 {
            return None;
        }
        let col = (x / self.stride).min(self.cols - 1);
        let row = (y / self.stride).min(self.rows - 1);
        let inside = x < col * self.stride + self.block && y < row * self.stride + self.block;
        inside.then_some(row * self.cols + col)
    }

    /// Pixels per block (`n` of eq. 9–10).
    pub fn block_area(&self) -> usize {
        self.block * self.block
    }

    /// One past the last image column any cell covers.
    pub fn covered_width(&self) -> usize {
        (self.cols - 1) * self.stride + self.block
    }

    /// One past the last image row any cell covers.
    pub fn covered_height(&self) -> usize {
        (self.rows - 1) * self.stride + self.block
    }
}

/// Per-cell result of one frame: the vote (probability map, eq. 15) and the grass decision.
#[derive(Clone, Debug, PartialEq)]
pub struct Segmentation {
    pub grid: BlockGrid,
    /// Vote per cell, 0..=1, index `row*cols + col`.
    pub votes: Vec<f32>,
    /// Grass decision per cell (`vote > vote_threshold`).
    pub grass: Vec<bool>,
}

impl Segmentation {
    /// An all-obstacle result sized for `grid` (allocate once, reuse every frame).
    pub fn new(grid: BlockGrid) -> Self {
        Self {
            grid,
            votes: vec![0.0; grid.len()],
            grass: vec![false; grid.len()],
        }
    }

    /// Vote of cell `i` scaled to 0..=255 (rounded), as published in `msg::Mask`.
    pub fn vote_u8(&self, i: usize) -> u8 {
        (self.votes[i].clamp(0.0, 1.0) * 255.0).round() as u8
    }
}

#[cfg(test)]
mod tests;

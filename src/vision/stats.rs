//! What the reference and the production path share: the integer block sums they both
//! compute ([`BlockStats`]), and the floating-point statistics (eq. 9–13), per-identifier
//! decisions and the vote (eq. 15) derived from those sums.
//!
//! Keeping the floating-point part in one place is the design's equality argument: the two
//! paths must agree bit for bit on [`BlockStats`] (integers, property-tested), and everything
//! after that is the same function applied to the same integers.

use super::model::{HueModel, Model};

/// The identifiers of Table 2, in the thesis's column order (also the vote's summation order).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Identifier {
    Hue,
    VarH,
    VarV,
    AreaH,
    AreaV,
    Centroid,
    MeanH,
    MeanV,
}

impl Identifier {
    pub const ALL: [Identifier; 8] = [
        Identifier::Hue,
        Identifier::VarH,
        Identifier::VarV,
        Identifier::AreaH,
        Identifier::AreaV,
        Identifier::Centroid,
        Identifier::MeanH,
        Identifier::MeanV,
    ];

    /// Machine name (model file keys, JSON keys).
    pub fn name(self) -> &'static str {
        match self {
            Identifier::Hue => "hue",
            Identifier::VarH => "var_h",
            Identifier::VarV => "var_v",
            Identifier::AreaH => "area_h",
            Identifier::AreaV => "area_v",
            Identifier::Centroid => "centroid",
            Identifier::MeanH => "mean_h",
            Identifier::MeanV => "mean_v",
        }
    }

    /// The thesis's column heading (Table 2).
    pub fn label(self) -> &'static str {
        match self {
            Identifier::Hue => "Hue",
            Identifier::VarH => "Var(R)hTx",
            Identifier::VarV => "Var(R)vTx",
            Identifier::AreaH => "A hTx",
            Identifier::AreaV => "A vTx",
            Identifier::Centroid => "(x,y)",
            Identifier::MeanH => "I hTx",
            Identifier::MeanV => "I vTx",
        }
    }

    pub fn index(self) -> usize {
        self as usize
    }
}

/// Integer sums of one block, as both implementations compute them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BlockStats {
    /// Pixels whose hue is within the grass window (grey pixels never count).
    pub hue_grass: u32,
    /// Set pixels of the cleaned horizontal (Gx) binary image: `w` of eq. 10, `M00` of hTx.
    pub area_h: u32,
    /// Set pixels of the cleaned vertical (Gy) binary image.
    pub area_v: u32,
    /// Σ Gx(S) over the block, `S = R+G+B` (divide by `3n` for the mean in intensity units).
    pub sum_gx: i64,
    /// Σ Gy(S) over the block.
    pub sum_gy: i64,
    /// `M00` of the combined (h OR v) binary image.
    pub m00: u32,
    /// `M10` of the combined image, local x (0-based inside the block).
    pub m10: u64,
    /// `M01` of the combined image, local y.
    pub m01: u64,
}

/// The thesis's statistics of one block, in its units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Features {
    /// Fraction of grass-hued pixels.
    pub hue_fraction: f64,
    /// Eq. 10 on the horizontal / vertical binary image.
    pub var_h: f64,
    pub var_v: f64,
    /// Binary area `M00` of the horizontal / vertical binary image.
    pub area_h: f64,
    pub area_v: f64,
    /// Eq. 12–13 of the combined image; `None` for an empty block (`M00 = 0`).
    pub centroid: Option<(f64, f64)>,
    /// Mean signed grayscale texture (intensity units).
    pub mean_h: f64,
    pub mean_v: f64,
}

/// Eq. 10: variance of a binary block with `w` set pixels out of `n`.
pub fn binary_variance(w: u32, n: usize) -> f64 {
    let w = w as f64;
    let n = n as f64;
    (w - w * w / n) / (n - 1.0)
}

impl Features {
    /// The statistics of a block of `n` pixels from its integer sums.
    pub fn from_stats(s: &BlockStats, n: usize) -> Features {
        let nf = n as f64;
        Features {
            hue_fraction: s.hue_grass as f64 / nf,
            var_h: binary_variance(s.area_h, n),
            var_v: binary_variance(s.area_v, n),
            area_h: s.area_h as f64,
            area_v: s.area_v as f64,
            centroid: if s.m00 == 0 {
                None
            } else {
                Some((s.m10 as f64 / s.m00 as f64, s.m01 as f64 / s.m00 as f64))
            },
            mean_h: s.sum_gx as f64 / (3.0 * nf),
            mean_v: s.sum_gy as f64 / (3.0 * nf),
        }
    }
}

/// Whether a pixel hue (`None` = grey, undefined) is inside the grass window.
pub fn hue_in_window(h: &HueModel, hue: Option<u16>) -> bool {
    match hue {
        None => false,
        Some(deg) => {
            let d = (deg as f64 - h.mean).abs() % 360.0;
            let d = d.min(360.0 - d);
            d <= h.k * h.sigma
        }
    }
}

/// Per-identifier decisions (true = says grass), indexed by [`Identifier::index`].
pub fn decisions(model: &Model, s: &BlockStats, n: usize) -> [bool; 8] {
    let f = Features::from_stats(s, n);
    let t = &model.texture;
    let mut d = [false; 8];
    d[Identifier::Hue.index()] = s.hue_grass as f64 > model.hue.min_fraction * n as f64;
    d[Identifier::VarH.index()] = t.var_h.accepts(f.var_h);
    d[Identifier::VarV.index()] = t.var_v.accepts(f.var_v);
    d[Identifier::AreaH.index()] = t.area_h.accepts(f.area_h);
    d[Identifier::AreaV.index()] = t.area_v.accepts(f.area_v);
    d[Identifier::Centroid.index()] = match f.centroid {
        Some((x, y)) => t.centroid_x.accepts(x) && t.centroid_y.accepts(y),
        None => false,
    };
    d[Identifier::MeanH.index()] = t.mean_h.accepts(f.mean_h);
    d[Identifier::MeanV.index()] = t.mean_v.accepts(f.mean_v);
    d
}

/// Eq. 15: the sum of the weights of the identifiers that say grass, in [`Identifier::ALL`] order.
pub fn vote(weights: &[f64; 8], d: &[bool; 8]) -> f64 {
    let mut v = 0.0f64;
    for i in 0..8 {
        if d[i] {
            v += weights[i];
        }
    }
    v
}

/// Fills `votes`/`grass` of one cell from its sums (shared by both implementations).
pub fn classify(model: &Model, weights: &[f64; 8], s: &BlockStats, n: usize) -> (f32, bool) {
    let v = vote(weights, &decisions(model, s, n));
    (v as f32, v > model.vote_threshold)
}

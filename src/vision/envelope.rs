//! The grass envelope: a block whose own colour or texture lies outside everything the
//! training grass showed is an obstacle, whatever the classifier scores it.
//!
//! Why: a learned classifier is only trustworthy where it saw data. Boosted trees extrapolate
//! with a constant beyond their last split, so a block unlike any training block (a uniform
//! black, white, red or grey surface: a tarp, a box, a painted post) gets whatever score the
//! nearest leaf holds, and on ycor-dev that is often grass. Painted into grass photos, the
//! default model passed about half of such blocks as grass (issue 7's vision review; measured
//! in the README). "Anything not verified as grass is an obstacle": a block outside the
//! support of the grass the model learned from is not verified.
//!
//! Shape: per feature, the closed range `[lo, hi]` of that feature over the training grass
//! blocks (no quantile, no margin: the range the grass really spans, so no training grass
//! block is vetoed by a range and the cost on new grass is what falls outside it, measured on held-out
//! frames). Only a few of the block's *own* absolute features ([`DEFAULT_FEATURES`]): colour
//! (chromaticity, saturation), brightness and texture strength. Not the frame-relative or
//! neighbourhood ones (they describe context, not the block), not the image row, and not
//! excess green (on ycor-dev its upper end cut held-out grass greener than any training
//! block, and "greener" is the last thing to veto).
//!
//! One joint bound beside them, [`ColourOrTexture`]: grass shows colour or texture, so a block
//! needs `max(mean_colour_saturation / s, intensity_cv / c)` (each over its grass median) at
//! least as high as the training grass block at the 0.1 % quantile ([`TRIMMED_SHARE`];
//! the one bound that is a quantile, not the extreme). A grey surface with a camera's noise
//! lies inside each single range; only its colour and its texture are never both so low
//! together in grass. Two choices make the bound hold such a surface (README, Accuracy):
//! - the colour term is the saturation of the block's *mean* colour
//!   ([`mean_colour_saturation`], from its chromaticity), not the mean of its pixels'
//!   saturations (`saturation`): independent noise in each channel gives every grey pixel a
//!   saturation of a few levels, as much as ycor-dev's dullest grass shows, but it averages
//!   out of the mean colour over the block's pixels;
//! - the quantile: ycor-dev's single dullest grass block sits at half the value of the one at
//!   0.1 %, and as the bound it let dark grey with noise of σ 4 per channel through.
//!
//! Together they veto 8 % of ycor-dev's held-out obstacle blocks, for 0.09 % of its held-out
//! grass blocks; the bound before them (per-pixel saturation, at the minimum) vetoed 0.05 %
//! and 0.006 %. A grey with a tint as colourful
//! as the median grass (a beige path) still passes the envelope: the classifier decides it.
//!
//! The envelope is applied after the neighbour spread, as the last word: a vetoed cell scores
//! `-inf` (vote 0), is never grass at any threshold, and does not spread its `-inf` to its
//! neighbours.
//!
//! `grassd calibrate` widens the envelope to the new camera's labelled grass: grass a person
//! labelled is verified, bar the most extreme [`TRIMMED_SHARE`] at each end of every range when
//! there are 1000 labelled grass blocks or more (a slip of the labelling brush over a path
//! must not widen a range for good); calibrate reports how many it left out.

use serde::{Deserialize, Serialize};

use super::classifier::BlockSet;
use super::features::FEATURE_NAMES;

/// The features an envelope may bound: the block's own colour, brightness, texture and
/// hue-histogram features (`chroma_r` .. `hue_grey`) and its own ratios (`edge_per_intensity`,
/// `edge_anisotropy`, `intensity_cv`); not the image row, not the frame-relative `rel_*` and
/// not the neighbourhood context.
fn boundable(i: usize) -> bool {
    (1..31).contains(&i) || (36..39).contains(&i)
}

/// Index of a feature an envelope may bound; the reason names `key` otherwise.
fn boundable_index(name: &str, key: &str) -> Result<usize, String> {
    FEATURE_NAMES
        .iter()
        .position(|n| *n == name)
        .filter(|&i| boundable(i))
        .ok_or_else(|| {
            let own: Vec<&str> = (0..FEATURE_NAMES.len())
                .filter(|&i| boundable(i))
                .map(|i| FEATURE_NAMES[i])
                .collect();
            format!(
                "{key} = {name:?} is not one of the block's own features ({})",
                own.join(", ")
            )
        })
}

/// The name of the derived quantity [`mean_colour_saturation`], which the [`ColourOrTexture`]
/// bound may read beside the block's own features.
pub const MEAN_COLOUR_SATURATION: &str = "mean_colour_saturation";

/// The two quantities of the [`ColourOrTexture`] bound that [`GrassEnvelope::fit`] writes.
/// Envelopes written before 2026-12-24 name `saturation` (per pixel) first; they load and
/// work as written.
pub const COLOUR_OR_TEXTURE: [&str; 2] = [MEAN_COLOUR_SATURATION, "intensity_cv"];

/// HSI saturation of the block's mean colour, from its chromaticity `r` and `g`
/// (`b = 1 - r - g`): `1 - 3 min(r, g, b)`; 0 for grey, 1 for a pure primary. NaN if either is.
#[inline]
pub fn mean_colour_saturation(r: f32, g: f32) -> f32 {
    if r.is_nan() || g.is_nan() {
        return f32::NAN;
    }
    1.0 - 3.0 * r.min(g).min(1.0 - r - g)
}

/// What one term of the joint bound reads from a block's feature row.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Quantity {
    Feature(usize),
    /// [`mean_colour_saturation`] of the `chroma_r` and `chroma_g` features.
    MeanColourSaturation {
        r: usize,
        g: usize,
    },
}

impl Quantity {
    /// A boundable feature's name, or [`MEAN_COLOUR_SATURATION`]; the reason names `key`.
    fn resolve(name: &str, key: &str) -> Result<Self, String> {
        if name == MEAN_COLOUR_SATURATION {
            let at = |n: &str| FEATURE_NAMES.iter().position(|f| *f == n);
            return match (at("chroma_r"), at("chroma_g")) {
                (Some(r), Some(g)) => Ok(Self::MeanColourSaturation { r, g }),
                _ => Err(format!("{key}: the chromaticity features are missing")),
            };
        }
        boundable_index(name, key)
            .map(Self::Feature)
            .map_err(|e| format!("{e}, nor {MEAN_COLOUR_SATURATION:?}"))
    }

    #[inline]
    fn of(self, row: &[f32]) -> f32 {
        let at = |i: usize| row.get(i).copied().unwrap_or(f32::NAN);
        match self {
            Self::Feature(i) => at(i),
            Self::MeanColourSaturation { r, g } => mean_colour_saturation(at(r), at(g)),
        }
    }
}

/// The features the envelope bounds by default (names in [`FEATURE_NAMES`]).
pub const DEFAULT_FEATURES: [&str; 7] = [
    "chroma_r",
    "chroma_g",
    "intensity",
    "saturation",
    "intensity_std",
    "edge_x",
    "edge_y",
];

/// One feature's range over the grass it was fitted on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bound {
    /// A block feature's name ([`FEATURE_NAMES`], before the context features).
    pub feature: String,
    pub lo: f32,
    pub hi: f32,
}

/// "Grass shows colour or texture": `max(a / scale_a, b / scale_b) >= lo` for the two
/// `features` (block features or [`MEAN_COLOUR_SATURATION`]), with each scale the quantity's
/// grass median and `lo` the [`TRIMMED_SHARE`] quantile of the grass blocks' values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColourOrTexture {
    pub features: [String; 2],
    pub scales: [f32; 2],
    pub lo: f32,
}

/// The ranges a block's own features must all fall in for it to be grass (model file key
/// `classifier.envelope`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GrassEnvelope {
    pub bounds: Vec<Bound>,
    /// Absent in envelopes written before it: no joint bound.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub colour_or_texture: Option<ColourOrTexture>,
    /// How many grass blocks the ranges were taken from.
    pub grass_blocks: usize,
}

/// An envelope with its feature names resolved to indices, ready to test blocks.
#[derive(Clone, Debug, PartialEq)]
pub struct Checker {
    bounds: Vec<(usize, f32, f32)>,
    /// Quantities, reciprocal scales and the lowest value of the joint bound.
    joint: Option<([Quantity; 2], [f32; 2], f32)>,
}

/// The joint bound's value for one row: `max(a / scale_a, b / scale_b)` (NaN if either is).
#[inline]
fn joint_value(row: &[f32], q: [Quantity; 2], inv_scales: [f32; 2]) -> f32 {
    let a = q[0].of(row) * inv_scales[0];
    let b = q[1].of(row) * inv_scales[1];
    if a.is_nan() || b.is_nan() {
        f32::NAN
    } else {
        a.max(b)
    }
}

impl GrassEnvelope {
    /// The ranges of [`DEFAULT_FEATURES`] over the grass blocks of `set`; `None` when it has
    /// no grass block.
    pub fn fit(set: &BlockSet) -> Option<Self> {
        let index = |name: &str| {
            FEATURE_NAMES
                .iter()
                .position(|n| *n == name)
                .expect("DEFAULT_FEATURES are feature names (test)")
        };
        let mut bounds: Vec<Bound> = DEFAULT_FEATURES
            .iter()
            .map(|n| Bound {
                feature: (*n).to_owned(),
                lo: f32::INFINITY,
                hi: f32::NEG_INFINITY,
            })
            .collect();
        let idx: Vec<usize> = DEFAULT_FEATURES.iter().map(|n| index(n)).collect();
        let grass_blocks = widen_bounds(set, &idx, &mut bounds);
        if grass_blocks == 0 {
            return None;
        }
        let joint_idx = COLOUR_OR_TEXTURE.map(|n| {
            Quantity::resolve(n, "COLOUR_OR_TEXTURE").expect("COLOUR_OR_TEXTURE resolves (test)")
        });
        let median = |q: Quantity| {
            let mut v: Vec<f32> = set
                .grass_rows()
                .map(|r| q.of(r))
                .filter(|v| v.is_finite())
                .collect();
            v.sort_by(f32::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(0.0)
        };
        let scales = joint_idx.map(median);
        // A grass median of 0 (a degenerate set) leaves no scale to compare with: no bound.
        let colour_or_texture = scales
            .iter()
            .all(|&s| s > 0.0 && s.is_finite())
            .then(|| {
                let inv = scales.map(|s| 1.0 / s);
                low_quantile(set.grass_rows().map(|r| joint_value(r, joint_idx, inv))).map(|lo| {
                    ColourOrTexture {
                        features: COLOUR_OR_TEXTURE.map(str::to_owned),
                        scales,
                        lo,
                    }
                })
            })
            .flatten();
        Some(Self {
            bounds,
            colour_or_texture,
            grass_blocks,
        })
    }

    /// Widens every range and the joint bound to cover the grass blocks of `set` too, bar the
    /// [`TRIMMED_SHARE`] most extreme at each end (none with fewer than 1000 blocks); returns
    /// how many grass blocks there were.
    ///
    /// # Errors
    /// The envelope does not resolve ([`Self::checker`]).
    pub fn widen(&mut self, set: &BlockSet) -> Result<usize, String> {
        self.widen_to_rows(&set.grass_rows().collect::<Vec<_>>())
    }

    /// [`Self::widen`] to grass blocks given by their feature rows.
    ///
    /// # Errors
    /// The envelope does not resolve ([`Self::checker`]).
    pub fn widen_to_rows(&mut self, grass_rows: &[&[f32]]) -> Result<usize, String> {
        let checker = self.checker()?;
        let n = grass_rows.len();
        let column = |f: usize| grass_rows.iter().filter_map(move |r| r.get(f).copied());
        for (&(f, _, _), b) in checker.bounds.iter().zip(self.bounds.iter_mut()) {
            // A few frames labelled by hand: the most extreme 0.1 % at each end (a labelling
            // slip over a path or a post) do not move the range; NaN widens nothing.
            if let Some((lo, hi)) = trimmed_range(column(f)) {
                b.lo = b.lo.min(lo);
                b.hi = b.hi.max(hi);
            }
        }
        if let (Some(j), Some((jidx, inv, _))) = (&mut self.colour_or_texture, checker.joint) {
            // The same quantile as the fit, of the new grass: one odd block in a thousand
            // (a mislabel) does not lower it. NaN rows widen nothing (and are outside anyway).
            if let Some(lo) = low_quantile(grass_rows.iter().map(|r| joint_value(r, jidx, inv))) {
                j.lo = j.lo.min(lo);
            }
        }
        self.grass_blocks += n;
        Ok(n)
    }

    /// Resolves the feature names and checks the ranges; the reason names the key.
    ///
    /// # Errors
    /// No bounds or no grass blocks, an unknown feature name or one that is not the block's
    /// own, a repeated one, a non-finite bound or `lo > hi`, a joint bound's non-positive scale.
    pub fn checker(&self) -> Result<Checker, String> {
        if self.bounds.is_empty() {
            return Err(
                "classifier.envelope.bounds is empty (to go without an envelope, remove classifier.envelope)"
                    .to_owned(),
            );
        }
        if self.grass_blocks == 0 {
            return Err(
                "classifier.envelope.grass_blocks = 0: ranges fitted on no grass".to_owned(),
            );
        }
        let mut bounds = Vec::with_capacity(self.bounds.len());
        for (i, b) in self.bounds.iter().enumerate() {
            let key = format!("classifier.envelope.bounds[{i}]");
            let f = boundable_index(&b.feature, &format!("{key}.feature"))?;
            if bounds.iter().any(|&(g, _, _)| g == f) {
                return Err(format!("{key}.feature = {:?} is bounded twice", b.feature));
            }
            if !(b.lo.is_finite() && b.hi.is_finite() && b.lo <= b.hi) {
                return Err(format!(
                    "{key}: lo = {} and hi = {} must be finite with lo <= hi",
                    b.lo, b.hi
                ));
            }
            bounds.push((f, b.lo, b.hi));
        }
        let joint = match &self.colour_or_texture {
            None => None,
            Some(j) => {
                let key = "classifier.envelope.colour_or_texture";
                let a = Quantity::resolve(&j.features[0], &format!("{key}.features[0]"))?;
                let b = Quantity::resolve(&j.features[1], &format!("{key}.features[1]"))?;
                if a == b {
                    return Err(format!("{key}.features names {:?} twice", j.features[0]));
                }
                if !j.scales.iter().all(|&s| s.is_finite() && s > 0.0) {
                    return Err(format!(
                        "{key}.scales = {:?}: must be finite and above 0",
                        j.scales
                    ));
                }
                if !j.lo.is_finite() {
                    return Err(format!("{key}.lo = {}: must be finite", j.lo));
                }
                Some(([a, b], j.scales.map(|s| 1.0 / s), j.lo))
            }
        };
        Ok(Checker { bounds, joint })
    }
}

/// The share of grass blocks allowed below the joint bound's `lo`: it is the value of the
/// grass block at this quantile, not the lowest one. On ycor-dev the single dullest grass block
/// sits at half the value of the one at 0.1 %, and with it as the bound dark grey with noise of
/// σ 4 per channel passed (computed on the dumped block features); at 0.1 % the bound vetoes
/// 0.09 % of held-out grass and 8 % of obstacle blocks, against 0.006 % and 3 % at the minimum
/// (both with the mean colour's term; 3 folds of ycor-dev's train + validation frames; README,
/// Accuracy). With fewer than 1000
/// blocks it is the minimum.
///
/// [`GrassEnvelope::widen`] (`grassd calibrate`) trims the same share at each end of the new
/// camera's labelled grass before it widens a range: a few hand-labelled frames, where one
/// slip of the brush over a path would otherwise widen the range for good. The fit's ranges
/// are not trimmed (they are the training grass's whole span).
pub const TRIMMED_SHARE: f64 = 0.001;

/// The [`TRIMMED_SHARE`] quantile of the finite `values` (the value at index
/// `floor(n * q)` in ascending order); `None` without a finite value.
fn low_quantile(values: impl Iterator<Item = f32>) -> Option<f32> {
    trimmed_range(values).map(|(lo, _)| lo)
}

/// The finite `values`' range without the `floor(n * TRIMMED_SHARE)` lowest and as many
/// highest; `None` without a finite value.
fn trimmed_range(values: impl Iterator<Item = f32>) -> Option<(f32, f32)> {
    let mut v: Vec<f32> = values.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_unstable_by(f32::total_cmp);
    let k = ((v.len() as f64 * TRIMMED_SHARE) as usize).min((v.len() - 1) / 2);
    Some((v[k], v[v.len() - 1 - k]))
}

/// Widens `bounds` (feature `idx[i]` into `bounds[i]`) to cover every grass row of `set`;
/// returns how many grass rows there are.
fn widen_bounds(set: &BlockSet, idx: &[usize], bounds: &mut [Bound]) -> usize {
    let mut n = 0;
    for row in set.grass_rows() {
        n += 1;
        for (&f, b) in idx.iter().zip(bounds.iter_mut()) {
            // `min`/`max` skip a NaN feature: it widens nothing (and is outside anyway).
            b.lo = b.lo.min(row[f]);
            b.hi = b.hi.max(row[f]);
        }
    }
    n
}

impl Checker {
    /// Whether a block's feature row lies inside every range (a NaN feature does not).
    #[inline]
    pub fn contains(&self, row: &[f32]) -> bool {
        self.bounds
            .iter()
            .all(|&(f, lo, hi)| row.get(f).is_some_and(|&v| v >= lo && v <= hi))
            && self
                .joint
                .is_none_or(|(idx, inv, lo)| joint_value(row, idx, inv) >= lo)
    }

    /// Sets the score of every cell whose row (`dim`-wide, in `features`) lies outside to
    /// `-inf`; returns how many. Allocates nothing.
    pub fn veto(&self, features: &[f32], dim: usize, scores: &mut [f32]) -> usize {
        debug_assert_eq!(
            features.len(),
            scores.len() * dim,
            "one feature row per score"
        );
        let mut vetoed = 0;
        for (s, row) in scores.iter_mut().zip(features.chunks_exact(dim)) {
            if !self.contains(row) {
                *s = f32::NEG_INFINITY;
                vetoed += 1;
            }
        }
        vetoed
    }
}

#[cfg(test)]
mod tests {
    use super::super::features::NUM_FEATURES;
    use super::*;

    fn row(values: &[(&str, f32)]) -> Vec<f32> {
        let mut r = vec![0.5f32; NUM_FEATURES];
        for (n, v) in values {
            r[FEATURE_NAMES.iter().position(|x| x == n).unwrap()] = *v;
        }
        r
    }

    #[test]
    fn every_default_feature_is_an_own_absolute_block_feature() {
        let own: Vec<&str> = (0..FEATURE_NAMES.len())
            .filter(|&i| boundable(i))
            .map(|i| FEATURE_NAMES[i])
            .collect();
        assert_eq!((own[0], own[29]), ("chroma_r", "hue_grey"));
        assert_eq!(
            own[30..],
            ["edge_per_intensity", "edge_anisotropy", "intensity_cv"]
        );
        for n in DEFAULT_FEATURES.iter().chain(&COLOUR_OR_TEXTURE[1..]) {
            assert!(own.contains(n), "{n}");
        }
        assert_eq!(COLOUR_OR_TEXTURE[0], MEAN_COLOUR_SATURATION);
    }

    #[test]
    fn the_ranges_are_the_grass_blocks_min_and_max_and_obstacles_do_not_widen_them() {
        let mut set = BlockSet::default();
        let rows = [
            row(&[("chroma_g", 0.36), ("intensity", 0.2)]),
            row(&[("chroma_g", 0.40), ("intensity", 0.6)]),
            row(&[("chroma_g", 0.90), ("intensity", 0.99)]), // obstacle
        ];
        let flat: Vec<f32> = rows.concat();
        set.add_frame(&flat, 3, 1, [Some(true), Some(true), Some(false)]);
        let env = GrassEnvelope::fit(&set).unwrap();
        assert_eq!(env.grass_blocks, 2);
        let b = |n: &str| env.bounds.iter().find(|b| b.feature == n).unwrap().clone();
        assert_eq!((b("chroma_g").lo, b("chroma_g").hi), (0.36, 0.40));
        assert_eq!((b("intensity").lo, b("intensity").hi), (0.2, 0.6));
        assert_eq!((b("edge_x").lo, b("edge_x").hi), (0.5, 0.5));

        let c = env.checker().unwrap();
        assert!(c.contains(&rows[0]) && c.contains(&rows[1]));
        assert!(!c.contains(&rows[2]));
        // Inclusive at both ends; just past either end is out; NaN is out.
        assert!(c.contains(&row(&[("chroma_g", 0.40), ("intensity", 0.2)])));
        assert!(!c.contains(&row(&[("chroma_g", 0.4001), ("intensity", 0.3)])));
        assert!(!c.contains(&row(&[("intensity", 0.1999)])));
        assert!(!c.contains(&row(&[("chroma_g", 0.38), ("intensity", f32::NAN)])));
        let mut scores = vec![3.0f32, 2.0, 9.0];
        assert_eq!(c.veto(&flat, NUM_FEATURES, &mut scores), 1);
        assert_eq!(scores, vec![3.0, 2.0, f32::NEG_INFINITY]);
    }

    #[test]
    fn the_mean_colours_saturation_is_hsi_saturation_of_the_chromaticity() {
        assert!(mean_colour_saturation(1.0 / 3.0, 1.0 / 3.0).abs() < 1e-6);
        // (r, g, b) = (0.2, 0.6, 0.2): 1 - 3 * 0.2.
        assert!((mean_colour_saturation(0.2, 0.6) - 0.4).abs() < 1e-6);
        // The minimum may be blue: (0.5, 0.4, 0.1).
        assert!((mean_colour_saturation(0.5, 0.4) - 0.7).abs() < 1e-6);
        assert!((mean_colour_saturation(0.0, 1.0) - 1.0).abs() < 1e-6);
        assert!(mean_colour_saturation(f32::NAN, 0.3).is_nan());
        assert!(mean_colour_saturation(0.3, f32::NAN).is_nan());
    }

    /// A block row whose mean colour has saturation `sat` (chromaticity ((1-s)/3, (1+s)/3,
    /// 1/3)) and whose intensity_cv is `cv`.
    fn colour_and_texture(sat: f32, cv: f32) -> Vec<f32> {
        row(&[
            ("chroma_r", (1.0 - sat) / 3.0),
            ("chroma_g", (1.0 + sat) / 3.0),
            ("intensity_cv", cv),
        ])
    }

    #[test]
    fn a_block_with_neither_colour_nor_texture_is_outside_though_each_lies_in_its_range() {
        let g = colour_and_texture;
        let rows = [g(0.1, 0.4), g(0.2, 0.1), g(0.3, 0.2)];
        let mut set = BlockSet::default();
        set.add_frame(&rows.concat(), 3, 1, [Some(true); 3]);
        let mut env = GrassEnvelope::fit(&set).unwrap();
        let j = env.colour_or_texture.clone().unwrap();
        // Scales are the grass medians (0.2 and 0.2); the values max(s/0.2, cv/0.2) of the
        // three blocks are 2.0, 1.0 and 1.5: the lowest, 1.0, is the bound.
        assert_eq!(j.features, COLOUR_OR_TEXTURE.map(str::to_owned));
        assert!(
            (j.scales[0] - 0.2).abs() < 1e-6 && j.scales[1] == 0.2,
            "{:?}",
            j.scales
        );
        assert!((j.lo - 1.0).abs() < 1e-5, "{}", j.lo);
        let c = env.checker().unwrap();
        assert!(rows.iter().all(|r| c.contains(r)));
        // 0.15 / 0.15: inside saturation's [0.1, 0.3] and intensity_cv's [0.1, 0.4], but
        // max(0.75, 0.75) < 1: grey and smooth together, unlike every grass block.
        let grey = g(0.15, 0.15);
        assert!(!c.contains(&grey));
        assert!(c.contains(&g(0.25, 0.12)), "max(1.25, 0.6) >= 1");
        assert!(!c.contains(&g(0.25, f32::NAN)));
        // Labelled grass of a new camera lowers the bound to take it in.
        let mut more = BlockSet::default();
        more.add_frame(&grey, 1, 1, [Some(true)]);
        env.widen(&more).unwrap();
        assert!((env.colour_or_texture.as_ref().unwrap().lo - 0.75).abs() < 1e-5);
        assert!(env.checker().unwrap().contains(&grey));
        // Broken by hand: the reason names the key.
        let broken = |f: &dyn Fn(&mut ColourOrTexture)| {
            let mut e = env.clone();
            f(e.colour_or_texture.as_mut().unwrap());
            e.checker().unwrap_err()
        };
        assert!(broken(&|j| j.scales[1] = 0.0).contains("colour_or_texture.scales"));
        assert!(broken(&|j| j.lo = f32::NAN).contains("colour_or_texture.lo"));
        assert!(broken(&|j| j.features[1] = MEAN_COLOUR_SATURATION.into()).contains("twice"));
        assert!(broken(&|j| j.features[0] = "rel_exg".into())
            .contains("colour_or_texture.features[0] = \"rel_exg\""));
    }

    /// Independent noise in each channel gives grey pixels a saturation; the mean colour
    /// stays grey. An envelope written before the mean colour's term (per-pixel `saturation`)
    /// still loads and reads that feature.
    #[test]
    fn channel_noise_is_not_colour_and_old_envelopes_keep_their_term() {
        let at = |n: &str| FEATURE_NAMES.iter().position(|f| *f == n).unwrap();
        let block = |r: f32, g: f32, sat: f32, cv: f32| {
            row(&[
                ("chroma_r", r),
                ("chroma_g", g),
                ("saturation", sat),
                ("intensity_cv", cv),
            ])
        };
        let grass = [
            block(0.30, 0.40, 0.05, 0.2),
            block(0.36, 0.36, 0.02, 0.1),
            block(0.31, 0.39, 0.04, 0.3),
        ];
        // Mid-grey with a few levels of noise per channel (measured on painted frames:
        // per-pixel saturation ~0.027, intensity_cv ~0.02, mean colour grey).
        let noisy_grey = block(0.333, 0.334, 0.027, 0.02);
        let mut set = BlockSet::default();
        set.add_frame(&grass.concat(), 3, 1, [Some(true); 3]);
        let mut env = GrassEnvelope::fit(&set).unwrap();
        // Only the joint bound, so that no single range decides.
        env.bounds = vec![Bound {
            feature: "intensity".into(),
            lo: 0.0,
            hi: 1.0,
        }];
        let c = env.checker().unwrap();
        assert!(grass.iter().all(|r| c.contains(r)));
        assert!(!c.contains(&noisy_grey));
        // The same bound over per-pixel saturation, as envelopes before it were written: the
        // noise's saturation (0.027 over a median of 0.04) passes it.
        let mut old = env.clone();
        let j = old.colour_or_texture.as_mut().unwrap();
        j.features[0] = "saturation".into();
        j.scales[0] = 0.04;
        let (sat, cv, cv_scale) = (at("saturation"), at("intensity_cv"), j.scales[1]);
        j.lo = grass
            .iter()
            .map(|r| (r[sat] / 0.04).max(r[cv] / cv_scale))
            .fold(f32::INFINITY, f32::min);
        let c = old.checker().unwrap();
        assert!(grass.iter().all(|r| c.contains(r)));
        assert!(c.contains(&noisy_grey));
    }

    #[test]
    fn one_odd_grass_block_in_a_thousand_does_not_set_the_joint_bound() {
        // 2000 grass blocks with colour and texture at their medians (joint value 1), one of
        // them dull (0.1): the bound is the value at index floor(2000 * 0.001) = 2, so 1.
        let mut rows: Vec<Vec<f32>> = (0..2000).map(|_| colour_and_texture(0.2, 0.2)).collect();
        rows[700] = colour_and_texture(0.02, 0.02);
        let mut set = BlockSet::default();
        set.add_frame(&rows.concat(), 2000, 1, vec![Some(true); 2000]);
        let env = GrassEnvelope::fit(&set).unwrap();
        let lo = env.colour_or_texture.as_ref().unwrap().lo;
        assert!((lo - 1.0).abs() < 1e-5, "{lo}");
        assert!(!env.checker().unwrap().contains(&rows[700]));
        // Widening by a few new blocks (fewer than 1000: their minimum) takes a dull one in;
        // one among 2000 new ones does not move the bound.
        let mut few = env.clone();
        let mut new = BlockSet::default();
        new.add_frame(&rows[700], 1, 1, [Some(true)]);
        few.widen(&new).unwrap();
        assert!(few.checker().unwrap().contains(&rows[700]));
        let mut many = env.clone();
        many.widen(&set).unwrap();
        assert_eq!(many.colour_or_texture, env.colour_or_texture);
        // The ranges too: one block of 2000 far brighter than the rest does not widen
        // `intensity`, one alone does.
        let mut bright = rows.clone();
        bright[5] = row(&[("intensity", 0.99)]);
        let mut trimmed = env.clone();
        let mut new = BlockSet::default();
        new.add_frame(&bright.concat(), 2000, 1, vec![Some(true); 2000]);
        trimmed.widen(&new).unwrap();
        let hi = |e: &GrassEnvelope| {
            e.bounds
                .iter()
                .find(|b| b.feature == "intensity")
                .unwrap()
                .hi
        };
        assert_eq!(hi(&trimmed), hi(&env));
        let mut alone = env.clone();
        let mut one = BlockSet::default();
        one.add_frame(&bright[5], 1, 1, [Some(true)]);
        alone.widen(&one).unwrap();
        assert_eq!(hi(&alone), 0.99);
        assert_eq!(trimmed_range([1.0, 5.0, 3.0].into_iter()), Some((1.0, 5.0)));
        assert_eq!(
            low_quantile([f32::NAN, 3.0, f32::INFINITY].into_iter()),
            Some(3.0)
        );
        assert_eq!(low_quantile([f32::NAN].into_iter()), None);
    }

    #[test]
    fn no_grass_fits_no_envelope_and_widening_takes_new_grass_in() {
        let mut obstacles = BlockSet::default();
        obstacles.add_frame(&row(&[]), 1, 1, [Some(false)]);
        assert!(GrassEnvelope::fit(&obstacles).is_none());

        let mut set = BlockSet::default();
        set.add_frame(&row(&[("saturation", 0.1)]), 1, 1, [Some(true)]);
        let mut env = GrassEnvelope::fit(&set).unwrap();
        let greener = row(&[("saturation", 0.3)]);
        assert!(!env.checker().unwrap().contains(&greener));
        let mut new_camera = BlockSet::default();
        new_camera.add_frame(&greener, 1, 1, [Some(true)]);
        assert_eq!(env.widen(&new_camera), Ok(1));
        assert_eq!(env.grass_blocks, 2);
        assert!(env.checker().unwrap().contains(&greener));
        assert!(env
            .checker()
            .unwrap()
            .contains(&row(&[("saturation", 0.2)])));
    }

    #[test]
    fn a_broken_envelope_is_refused_naming_the_key() {
        let ok = Bound {
            feature: "intensity".into(),
            lo: 0.1,
            hi: 0.9,
        };
        let env = |b: Vec<Bound>| GrassEnvelope {
            bounds: b,
            colour_or_texture: None,
            grass_blocks: 1,
        };
        let err = |e: GrassEnvelope| e.checker().unwrap_err();
        let mut unknown = ok.clone();
        unknown.feature = "greenness".into();
        assert!(err(env(vec![ok.clone(), unknown])).contains("bounds[1].feature = \"greenness\""));
        for not_own in ["row", "rel_intensity", "nb_exg"] {
            let mut b = ok.clone();
            b.feature = not_own.into();
            assert!(
                err(env(vec![b])).contains("not one of the block's own features"),
                "{not_own}"
            );
        }
        assert!(err(env(vec![])).contains("bounds is empty"));
        let mut none = env(vec![ok.clone()]);
        none.grass_blocks = 0;
        assert!(err(none).contains("grass_blocks = 0"));
        assert!(err(env(vec![ok.clone(), ok.clone()])).contains("bounded twice"));
        let mut inverted = ok.clone();
        inverted.lo = 0.95;
        assert!(err(env(vec![inverted])).contains("bounds[0]: lo = 0.95 and hi = 0.9"));
        let mut infinite = ok.clone();
        infinite.hi = f32::INFINITY;
        assert!(err(env(vec![infinite])).contains("must be finite"));
    }
}

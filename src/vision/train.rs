//! Training: the thesis's protocol (§3.2, §4.4–4.5) on labelled frames.
//!
//! 1. From the training split, the statistics of *pure grass* blocks (every labelled pixel
//!    grass, at most half ignored) give each texture statistic's mean and σ (sample σ, n−1);
//!    the centroid only over blocks with edges. Hue: per block the mean and σ of its defined
//!    pixel hues; the model's hue mean is the average of block means and its σ the average of
//!    block σs (the thesis averages neighbourhood statistics; pixels are then tested against
//!    this within-block spread).
//! 2. On the validation split, each identifier's α is eq. 14: the share identified correctly
//!    with two grass samples to each obstacle sample, as in the thesis's 40 illuminated + 40
//!    shaded grass and 40 obstacle neighbourhoods, so `(2·grass recall + obstacle recall) / 3`
//!    (Table 3 from Table 2's counts: test below), using the ≥ 50 % block truth of scoring.
//!    Identifiers with α <= `min_alpha` (0.75, the thesis's "over 30/40" rule) get weight 0;
//!    the rest are normalised to sum 1 (Table 4). When none passes, the ones better than
//!    chance (α > 0.5) are kept instead, and `grassd train` says so: on varied real ground
//!    that fallback is what runs, intensity identifiers included, which the thesis drops.
//!
//! Where the protocol departs from the thesis, because the datasets cannot say what it used:
//! the grass statistics come from every pure-grass block, sunlit and shaded alike (the thesis
//! takes them from illuminated grass only, §4.4; no dataset here labels illumination), which
//! widens the σs several times over Table 1's; hue statistics come from the blocks themselves
//! (the thesis's §3.2.1 uses 50×50 neighbourhoods), averaged linearly (no wrap: grass hue is
//! far from 0°/360°).
//!
//! Accumulators are streaming (sums and sums of squares in f64), so a dataset is read frame by
//! frame.

use super::dataset::{self, Truth};
use super::model::{Gauss, Model};
use super::reference;
use super::stats::{BlockStats, Features, Identifier};
use super::BlockGrid;
use crate::frame::RgbImage;

/// Running mean / σ.
#[derive(Clone, Copy, Debug, Default)]
pub struct Moments {
    pub n: u64,
    pub sum: f64,
    pub sum_sq: f64,
}

impl Moments {
    pub fn add(&mut self, x: f64) {
        self.n += 1;
        self.sum += x;
        self.sum_sq += x * x;
    }
    pub fn mean(&self) -> f64 {
        self.sum / self.n as f64
    }
    /// Sample standard deviation (n − 1).
    pub fn sigma(&self) -> f64 {
        if self.n < 2 {
            return 0.0;
        }
        let m = self.mean();
        ((self.sum_sq - self.n as f64 * m * m) / (self.n as f64 - 1.0))
            .max(0.0)
            .sqrt()
    }
    fn gauss(&self, k: f64) -> Gauss {
        Gauss {
            mean: self.mean(),
            sigma: self.sigma(),
            k,
        }
    }
}

/// Accumulates grass statistics from training frames (step 1).
#[derive(Clone, Debug, Default)]
pub struct GrassStats {
    pub blocks: u64,
    pub hue_mean: Moments,
    pub hue_sigma: Moments,
    pub var_h: Moments,
    pub var_v: Moments,
    pub area_h: Moments,
    pub area_v: Moments,
    pub centroid_x: Moments,
    pub centroid_y: Moments,
    pub mean_h: Moments,
    pub mean_v: Moments,
}

impl GrassStats {
    /// Adds the pure grass blocks of one frame (`sums` from a segmenter over `img`).
    pub fn add_frame(
        &mut self,
        model: &Model,
        img: &RgbImage,
        grid: &BlockGrid,
        sums: &[BlockStats],
        truth: &Truth,
    ) {
        let n = grid.block_area();
        for (i, s) in sums.iter().enumerate() {
            if !dataset::block_counts(truth, grid, i).is_pure_grass() {
                continue;
            }
            self.blocks += 1;
            let f = Features::from_stats(s, n);
            self.var_h.add(f.var_h);
            self.var_v.add(f.var_v);
            self.area_h.add(f.area_h);
            self.area_v.add(f.area_v);
            self.mean_h.add(f.mean_h);
            self.mean_v.add(f.mean_v);
            if let Some((x, y)) = f.centroid {
                self.centroid_x.add(x);
                self.centroid_y.add(y);
            }
            let (x0, y0) = grid.origin(i);
            let mut hm = Moments::default();
            for y in y0..y0 + grid.block {
                for x in x0..x0 + grid.block {
                    let [r, g, b] = img.pixel(x, y);
                    if let Some(h) = reference::hue_degrees(r, g, b, model.grey_tolerance) {
                        hm.add(h as f64);
                    }
                }
            }
            if hm.n >= 2 {
                self.hue_mean.add(hm.mean());
                self.hue_sigma.add(hm.sigma());
            }
        }
    }

    /// `base` with the learned means and σs (k and thresholds kept from `base`).
    pub fn apply(&self, base: &Model) -> Result<Model, String> {
        if self.blocks < 2 || self.centroid_x.n < 2 || self.hue_mean.n < 2 {
            return Err(format!(
                "{} pure grass blocks in the training split, of which {} have edge pixels and {} at least 2 coloured (not grey) pixels; the grass statistics need 2 blocks of each",
                self.blocks, self.centroid_x.n, self.hue_mean.n
            ));
        }
        let mut m = base.clone();
        m.hue.mean = self.hue_mean.mean().rem_euclid(360.0);
        m.hue.sigma = self.hue_sigma.mean();
        let t = &mut m.texture;
        t.var_h = self.var_h.gauss(base.texture.var_h.k);
        t.var_v = self.var_v.gauss(base.texture.var_v.k);
        t.area_h = self.area_h.gauss(base.texture.area_h.k);
        t.area_v = self.area_v.gauss(base.texture.area_v.k);
        t.centroid_x = self.centroid_x.gauss(base.texture.centroid_x.k);
        t.centroid_y = self.centroid_y.gauss(base.texture.centroid_y.k);
        t.mean_h = self.mean_h.gauss(base.texture.mean_h.k);
        t.mean_v = self.mean_v.gauss(base.texture.mean_v.k);
        Ok(m)
    }
}

/// Eq. 14 per identifier on validation frames (step 2).
#[derive(Clone, Debug, Default)]
pub struct AlphaStats {
    pub report: super::eval::Report,
}

impl AlphaStats {
    pub fn add_frame(
        &mut self,
        model: &Model,
        grid: &BlockGrid,
        sums: &[BlockStats],
        truth: &Truth,
    ) {
        self.report.add_frame(model, grid, sums, truth);
    }

    /// α per identifier (eq. 14), in [`Identifier::ALL`] order.
    pub fn alphas(&self) -> [f64; 8] {
        let mut a = [0.0; 8];
        for id in Identifier::ALL {
            let v = self.report.identifiers[id.index()].eq14_alpha();
            a[id.index()] = if v.is_finite() { v } else { 0.0 };
        }
        a
    }

    /// Whether each identifier tells grass from obstacles better than chance (grass recall +
    /// obstacle recall > 1). Not `α > 0.5`: eq. 14 weights grass twice, so an identifier that
    /// calls every block grass has α = 2/3.
    pub fn better_than_chance(&self) -> [bool; 8] {
        let mut b = [false; 8];
        for id in Identifier::ALL {
            b[id.index()] = self.report.identifiers[id.index()].balanced_accuracy() > 0.5;
        }
        b
    }
}

/// Normalised weights from α: identifiers no better than chance or with α <= `min_alpha`
/// dropped (weight 0), the rest scaled to sum 1 (better than chance too, because eq. 14 gives
/// an identifier that calls everything grass α = 2/3, and a grass recall of 0.95 with an
/// obstacle recall of 0.40 α = 0.77). When none passes `min_alpha`, falls back to the
/// identifiers better than chance (`Some((weights, false))`); `None` when none is.
pub fn normalised_weights(
    alpha: &[f64; 8],
    better_than_chance: &[bool; 8],
    min_alpha: f64,
) -> Option<([f64; 8], bool)> {
    for strict in [true, false] {
        let kept: Vec<f64> = (0..8)
            .map(|i| {
                let keep = better_than_chance[i] && (!strict || alpha[i] > min_alpha);
                if keep {
                    alpha[i]
                } else {
                    0.0
                }
            })
            .collect();
        let sum: f64 = kept.iter().sum();
        if sum > 0.0 {
            let mut w = [0.0; 8];
            for i in 0..8 {
                w[i] = kept[i] / sum;
            }
            return Some((w, strict));
        }
    }
    None
}

/// Decisions are identical whatever the weights; this is the model used to score validation
/// frames for α (weights all equal so it validates).
pub fn unweighted(m: &Model) -> Model {
    let mut u = m.clone();
    u.weights = super::model::Weights::from_array([1.0 / 8.0; 8]);
    u
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Table 2's counts (40 illuminated grass, 40 shaded grass, 40 artificial obstacles per
    /// identifier; flowers left out, as the thesis does) give Table 3's α through eq. 14.
    #[test]
    fn eq14_turns_table_2s_counts_into_table_3s_alphas() {
        use super::super::eval::Confusion;
        // (illuminated, shaded, obstacles) correct of 40 each, in Identifier::ALL order.
        let table2 = [
            (40, 21, 32),
            (40, 36, 37),
            (40, 36, 31),
            (38, 36, 35),
            (38, 36, 35),
            (40, 39, 28),
            (38, 40, 10),
            (14, 8, 33),
        ];
        let table3 = [
            0.7750, 0.9416, 0.8916, 0.9083, 0.9083, 0.8916, 0.7333, 0.45833,
        ];
        for (i, (&(lit, shaded, obstacles), want)) in table2.iter().zip(table3).enumerate() {
            let c = Confusion {
                tp: lit + shaded,
                fn_: 80 - lit - shaded,
                tn: obstacles,
                fp: 40 - obstacles,
            };
            // Table 3 truncates to four decimals.
            assert!(
                (c.eq14_alpha() - want).abs() < 1e-4,
                "identifier {i}: {}",
                c.eq14_alpha()
            );
        }
    }

    #[test]
    fn weights_drop_weak_identifiers_and_sum_to_one() {
        let a = [
            0.775, 0.9416, 0.8916, 0.9083, 0.9083, 0.8916, 0.7333, 0.45833,
        ];
        let (w, strict) = normalised_weights(&a, &[true; 8], 0.75).unwrap();
        assert!(strict);
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert_eq!((w[6], w[7]), (0.0, 0.0));
        // Reproduces Table 4 from Table 3.
        let t4 = [0.1458, 0.1771, 0.1677, 0.1708, 0.1708, 0.1677];
        for i in 0..6 {
            assert!((w[i] - t4[i]).abs() < 1e-4);
        }
        // α above the cut is not enough: one no better than chance is dropped.
        let mut chance = [true; 8];
        chance[2] = false;
        let (w, strict) = normalised_weights(&a, &chance, 0.75).unwrap();
        assert!(strict);
        assert_eq!(w[2], 0.0);
        // None passes 0.75: the ones better than chance are kept, whatever their α.
        let informative = [false, true, false, false, false, false, false, true];
        let (w, strict) = normalised_weights(&[0.7; 8], &informative, 0.75).unwrap();
        assert!(!strict);
        assert_eq!(w, [0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5]);
        assert!(normalised_weights(&[0.7; 8], &[false; 8], 0.75).is_none());
    }

    #[test]
    fn moments_give_the_sample_sigma() {
        let mut m = Moments::default();
        for x in [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0] {
            m.add(x);
        }
        assert_eq!(m.mean(), 5.0);
        assert!((m.sigma() - (32.0f64 / 7.0).sqrt()).abs() < 1e-12);
    }
}

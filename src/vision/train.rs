//! Training: the thesis's protocol (§3.2, §4.4–4.5) on labelled frames.
//!
//! 1. From the training split, the statistics of *pure grass* blocks (every labelled pixel
//!    grass, at most half ignored) give each texture statistic's mean and σ (sample σ, n−1);
//!    the centroid only over blocks with edges. Hue: per block the mean and σ of its defined
//!    pixel hues; the model's hue mean is the average of block means and its σ the average of
//!    block σs (the thesis averages neighbourhood statistics; pixels are then tested against
//!    this within-block spread).
//! 2. On the validation split, each identifier's α is eq. 14 read as balanced accuracy (mean of
//!    grass and obstacle recall; equal to eq. 14 on the thesis's equal class sizes), using the
//!    ≥ 50 % block truth of scoring. Identifiers with α <= `min_alpha` (0.75, the thesis's
//!    "over 30/40" rule) get weight 0; the rest are normalised to sum 1 (Table 4).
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

    /// α per identifier (balanced accuracy), in [`Identifier::ALL`] order.
    pub fn alphas(&self) -> [f64; 8] {
        let mut a = [0.0; 8];
        for id in Identifier::ALL {
            let v = self.report.identifiers[id.index()].balanced_accuracy();
            a[id.index()] = if v.is_finite() { v } else { 0.0 };
        }
        a
    }
}

/// Normalised weights from α: identifiers with α <= `min_alpha` dropped (weight 0), the rest
/// scaled to sum 1. Falls back to the identifiers better than chance (α > 0.5) when none passes
/// `min_alpha`; `None` when none is better than chance.
pub fn normalised_weights(alpha: &[f64; 8], min_alpha: f64) -> Option<([f64; 8], f64)> {
    for cut in [min_alpha, 0.5] {
        let kept: Vec<f64> = alpha
            .iter()
            .map(|&a| if a > cut { a } else { 0.0 })
            .collect();
        let sum: f64 = kept.iter().sum();
        if sum > 0.0 {
            let mut w = [0.0; 8];
            for i in 0..8 {
                w[i] = kept[i] / sum;
            }
            return Some((w, cut));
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

    #[test]
    fn weights_drop_weak_identifiers_and_sum_to_one() {
        let a = [
            0.775, 0.9416, 0.8916, 0.9083, 0.9083, 0.8916, 0.7333, 0.45833,
        ];
        let (w, cut) = normalised_weights(&a, 0.75).unwrap();
        assert_eq!(cut, 0.75);
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert_eq!((w[6], w[7]), (0.0, 0.0));
        // Reproduces Table 4 from Table 3.
        let t4 = [0.1458, 0.1771, 0.1677, 0.1708, 0.1708, 0.1677];
        for i in 0..6 {
            assert!((w[i] - t4[i]).abs() < 1e-4);
        }
        assert!(normalised_weights(&[0.5; 8], 0.75).is_none());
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

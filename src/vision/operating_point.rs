//! Operating points: turning a classifier's grass score into a decision at a chosen grass
//! recall, the block-level figures of merit, ROC AUC, and per-camera re-calibration.
//!
//! Why a recall target and not a fixed threshold: a mower that stops on every grass block is
//! useless, one that drives through obstacles is dangerous. We fix the grass recall we need
//! (default [`DEFAULT_GRASS_RECALL`] = 0.95) on validation blocks and read off the obstacle
//! recall we get; scores of different classifiers are then compared at the same grass recall.
//! Thresholds do not carry from one camera to another (issue 7), so [`recalibrate`] picks a new
//! one from a few labelled frames of the new camera, with a margin for the small sample.
//!
//! Convention everywhere: a block is predicted grass when `score >= threshold`; "positive" in
//! the confusion counts is grass (TP = grass called grass, FP = obstacle called grass).

use serde::{Deserialize, Serialize};

/// Default grass recall target.
pub const DEFAULT_GRASS_RECALL: f64 = 0.95;

/// Why no operating point could be chosen.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum OperatingPointError {
    #[error("no grass blocks in the calibration data")]
    NoGrass,
    #[error("target grass recall {0} is outside (0, 1]")]
    Target(f64),
    #[error("{scores} scores for {labels} labels")]
    Shape { scores: usize, labels: usize },
}

/// Block-level confusion counts and the figures of issue 2 / Tables 2 and 5.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    pub blocks: usize,
    pub tp: usize,
    #[serde(rename = "fn")]
    pub fn_: usize,
    pub fp: usize,
    pub tn: usize,
    pub grass_recall: f64,
    pub obstacle_recall: f64,
    pub balanced_accuracy: f64,
    pub grass_iou: f64,
}

impl Metrics {
    /// Figures from counts (a rate with an empty denominator is 0).
    pub fn from_counts(tp: usize, fn_: usize, fp: usize, tn: usize) -> Self {
        let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
        let grass_recall = ratio(tp, tp + fn_);
        let obstacle_recall = ratio(tn, tn + fp);
        Self {
            blocks: tp + fn_ + fp + tn,
            tp,
            fn_,
            fp,
            tn,
            grass_recall,
            obstacle_recall,
            balanced_accuracy: 0.5 * (grass_recall + obstacle_recall),
            grass_iou: ratio(tp, tp + fn_ + fp),
        }
    }

    /// Counts a predicted-vs-true pair of masks.
    pub fn from_decisions(pred: &[bool], grass: &[bool]) -> Self {
        let (mut tp, mut fn_, mut fp, mut tn) = (0, 0, 0, 0);
        for (&p, &g) in pred.iter().zip(grass) {
            match (g, p) {
                (true, true) => tp += 1,
                (true, false) => fn_ += 1,
                (false, true) => fp += 1,
                (false, false) => tn += 1,
            }
        }
        Self::from_counts(tp, fn_, fp, tn)
    }
}

fn check(scores: &[f32], grass: &[bool]) -> Result<(), OperatingPointError> {
    if scores.len() != grass.len() {
        return Err(OperatingPointError::Shape {
            scores: scores.len(),
            labels: grass.len(),
        });
    }
    Ok(())
}

/// Figures when blocks with `score >= threshold` are called grass.
pub fn metrics_at(scores: &[f32], grass: &[bool], threshold: f32) -> Metrics {
    let (mut tp, mut fn_, mut fp, mut tn) = (0, 0, 0, 0);
    for (&s, &g) in scores.iter().zip(grass) {
        match (g, s >= threshold) {
            (true, true) => tp += 1,
            (true, false) => fn_ += 1,
            (false, true) => fp += 1,
            (false, false) => tn += 1,
        }
    }
    Metrics::from_counts(tp, fn_, fp, tn)
}

/// The highest threshold whose grass recall on these blocks is at least `target`: with the
/// grass scores sorted ascending, the one at index ⌊(1 − target)·n⌋ (so at most that many grass
/// blocks fall below it). NaN and `-inf` scores sort lowest and are never grass (the
/// threshold is at least `f32::MIN`).
///
/// # Errors
/// No grass blocks, a target outside (0, 1], or mismatched lengths.
pub fn threshold_for_grass_recall(
    scores: &[f32],
    grass: &[bool],
    target: f64,
) -> Result<f32, OperatingPointError> {
    check(scores, grass)?;
    if !(target > 0.0 && target <= 1.0) {
        return Err(OperatingPointError::Target(target));
    }
    let mut g: Vec<f32> = scores
        .iter()
        .zip(grass)
        .filter(|(_, &l)| l)
        .map(|(&s, _)| if s.is_nan() { f32::NEG_INFINITY } else { s })
        .collect();
    if g.is_empty() {
        return Err(OperatingPointError::NoGrass);
    }
    g.sort_by(f32::total_cmp);
    let k = (((1.0 - target) * g.len() as f64) + 1e-9).floor() as usize;
    // Never -inf: a block scored -inf (vetoed by the grass envelope, or NaN) is not grass at
    // any threshold; when more grass than the target allows is vetoed, the lowest finite
    // threshold passes everything else and the recall reported falls short of the target.
    Ok(g[k.min(g.len() - 1)].max(f32::MIN))
}

/// ROC AUC of grass-vs-obstacle by the rank-sum (Mann–Whitney) formula, ties counted half.
/// 0.5 when one class is missing.
pub fn roc_auc(scores: &[f32], grass: &[bool]) -> f64 {
    let n = scores.len().min(grass.len());
    let mut idx: Vec<usize> = (0..n).collect();
    idx.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]));
    let (mut rank_sum, mut ng) = (0f64, 0usize);
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && scores[idx[j + 1]] == scores[idx[i]] {
            j += 1;
        }
        let avg = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            if grass[k] {
                rank_sum += avg;
                ng += 1;
            }
        }
        i = j + 1;
    }
    let no = n - ng;
    if ng == 0 || no == 0 {
        return 0.5;
    }
    (rank_sum - (ng * (ng + 1)) as f64 / 2.0) / (ng as f64 * no as f64)
}

/// One point of the grass-recall vs obstacle-recall tradeoff.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub threshold: f32,
    pub grass_recall: f64,
    pub obstacle_recall: f64,
}

/// The tradeoff curve at `points` grass-recall targets evenly spaced in (0, 1].
pub fn tradeoff_curve(scores: &[f32], grass: &[bool], points: usize) -> Vec<CurvePoint> {
    (1..=points)
        .filter_map(|k| {
            let target = k as f64 / points as f64;
            let t = threshold_for_grass_recall(scores, grass, target).ok()?;
            let m = metrics_at(scores, grass, t);
            Some(CurvePoint {
                threshold: t,
                grass_recall: m.grass_recall,
                obstacle_recall: m.obstacle_recall,
            })
        })
        .collect()
}

/// A chosen threshold and the figures it had on the data it was chosen on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OperatingPoint {
    pub threshold: f32,
    pub target_grass_recall: f64,
    /// The grass recall target actually used (the target plus the small-sample margin).
    pub effective_target: f64,
    pub metrics: Metrics,
    pub auc: f64,
    /// What the threshold was chosen on (e.g. "ycor-dev validation split, 30 frames").
    pub chosen_on: String,
}

/// Chooses the threshold for `target` grass recall on validation blocks.
///
/// # Errors
/// As [`threshold_for_grass_recall`].
pub fn choose(
    scores: &[f32],
    grass: &[bool],
    target: f64,
    chosen_on: &str,
) -> Result<OperatingPoint, OperatingPointError> {
    let threshold = threshold_for_grass_recall(scores, grass, target)?;
    Ok(OperatingPoint {
        threshold,
        target_grass_recall: target,
        effective_target: target,
        metrics: metrics_at(scores, grass, threshold),
        auc: roc_auc(scores, grass),
        chosen_on: chosen_on.to_owned(),
    })
}

/// The target raised by `z` binomial standard errors for `n` grass blocks, capped below 1:
/// with few labelled blocks the empirical quantile is noisy, and a threshold that just meets
/// the target on them misses it on the next frames about half the time. z = 1 makes that about
/// one time in six.
pub fn conservative_target(target: f64, n_grass: usize, z: f64) -> f64 {
    if n_grass == 0 {
        return target;
    }
    let se = (target * (1.0 - target) / n_grass as f64).sqrt();
    (target + z * se)
        .min(1.0 - 0.5 / n_grass as f64)
        .max(target)
}

/// Margin (in binomial standard errors) used by [`recalibrate`].
pub const RECALIBRATION_Z: f64 = 1.0;

/// Per-camera re-calibration: a new threshold from a few labelled frames of the new camera
/// (their block scores and labels) for `target` grass recall, with the small-sample margin of
/// [`conservative_target`]. The classifier itself is unchanged.
///
/// # Errors
/// As [`threshold_for_grass_recall`].
pub fn recalibrate(
    scores: &[f32],
    grass: &[bool],
    target: f64,
    chosen_on: &str,
) -> Result<OperatingPoint, OperatingPointError> {
    check(scores, grass)?;
    let n_grass = grass.iter().filter(|&&g| g).count();
    let eff = conservative_target(target, n_grass, RECALIBRATION_Z);
    let mut op = choose(scores, grass, eff, chosen_on)?;
    op.target_grass_recall = target;
    op.effective_target = eff;
    Ok(op)
}

/// Colours of the curves in [`render_tradeoff`], in order (cycled).
pub const CURVE_COLOURS: [[u8; 3]; 6] = [
    [220, 40, 40],
    [30, 120, 220],
    [20, 160, 60],
    [200, 120, 0],
    [150, 50, 180],
    [90, 90, 90],
];

/// Draws tradeoff curves (x = grass recall, y = obstacle recall, both 0..1) as a `size`x`size`
/// RGB picture: white background, grey grid every 0.1, a dashed line at the default grass
/// recall target, one polyline per curve in [`CURVE_COLOURS`] order. No text (the caller
/// prints the legend).
pub fn render_tradeoff(curves: &[Vec<CurvePoint>], size: usize) -> crate::frame::RgbImage {
    let size = size.max(64);
    let mut img = crate::frame::RgbImage::new(size, size);
    img.data.fill(255);
    let margin = size / 16;
    let span = (size - 2 * margin) as f64;
    let to_px = |gr: f64, or: f64| -> (f64, f64) {
        (
            margin as f64 + gr.clamp(0.0, 1.0) * span,
            (size - margin) as f64 - or.clamp(0.0, 1.0) * span,
        )
    };
    let put = |img: &mut crate::frame::RgbImage, x: f64, y: f64, c: [u8; 3]| {
        let (xi, yi) = (x.round() as isize, y.round() as isize);
        if xi >= 0 && yi >= 0 && (xi as usize) < size && (yi as usize) < size {
            img.put_pixel(xi as usize, yi as usize, c);
        }
    };
    for k in 0..=10 {
        let v = k as f64 / 10.0;
        let c = if k == 0 || k == 10 {
            [0, 0, 0]
        } else {
            [215, 215, 215]
        };
        for t in 0..=size * 2 {
            let u = t as f64 / (size * 2) as f64;
            let (x, y) = to_px(v, u);
            put(&mut img, x, y, c);
            let (x, y) = to_px(u, v);
            put(&mut img, x, y, c);
        }
    }
    for t in 0..=size {
        if (t / 4) % 2 == 0 {
            let (x, y) = to_px(DEFAULT_GRASS_RECALL, t as f64 / size as f64);
            put(&mut img, x, y, [120, 120, 120]);
        }
    }
    for (ci, curve) in curves.iter().enumerate() {
        let c = CURVE_COLOURS[ci % CURVE_COLOURS.len()];
        for w in curve.windows(2) {
            let (x0, y0) = to_px(w[0].grass_recall, w[0].obstacle_recall);
            let (x1, y1) = to_px(w[1].grass_recall, w[1].obstacle_recall);
            let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
            for s in 0..=steps {
                let u = s as f64 / steps as f64;
                let (x, y) = (x0 + u * (x1 - x0), y0 + u * (y1 - y0));
                put(&mut img, x, y, c);
                put(&mut img, x + 1.0, y, c);
                put(&mut img, x, y + 1.0, c);
            }
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auc_of_a_tiny_known_ranking_is_hand_computed() {
        // grass scores {0.9, 0.6, 0.4}, obstacle {0.7, 0.2}: pairs (g > o):
        // 0.9>0.7, 0.9>0.2, 0.6>0.2, 0.4>0.2 = 4 of 6 -> 2/3.
        let s = [0.9, 0.7, 0.6, 0.4, 0.2];
        let g = [true, false, true, true, false];
        assert!((roc_auc(&s, &g) - 4.0 / 6.0).abs() < 1e-12);
        // A tie between classes counts one half: grass {1, 0.5}, obstacle {0.5}: (1 + 0.5)/2.
        assert!((roc_auc(&[1.0, 0.5, 0.5], &[true, true, false]) - 0.75).abs() < 1e-12);
        assert_eq!(roc_auc(&[1.0, 2.0], &[true, true]), 0.5);
    }

    #[test]
    fn the_threshold_for_a_recall_target_keeps_at_least_that_recall_and_is_the_highest_such() {
        // 20 grass scores 1..=20, 5 obstacles at 0.5..2.5.
        let mut s: Vec<f32> = (1..=20).map(|v| v as f32).collect();
        let mut g = vec![true; 20];
        s.extend([0.5, 1.0, 1.5, 2.0, 2.5]);
        g.extend([false; 5]);
        // 95 % of 20 = 19 grass blocks must pass: threshold = 2nd smallest grass score = 2.
        let t = threshold_for_grass_recall(&s, &g, 0.95).unwrap();
        assert_eq!(t, 2.0);
        let m = metrics_at(&s, &g, t);
        assert_eq!((m.tp, m.fn_, m.fp, m.tn), (19, 1, 2, 3));
        assert!((m.grass_recall - 0.95).abs() < 1e-12);
        assert!((m.obstacle_recall - 0.6).abs() < 1e-12);
        assert!((m.balanced_accuracy - 0.775).abs() < 1e-12);
        assert!((m.grass_iou - 19.0 / 22.0).abs() < 1e-12);
        assert_eq!(threshold_for_grass_recall(&s, &g, 1.0).unwrap(), 1.0);
        assert_eq!(
            threshold_for_grass_recall(&s, &g, 1.5),
            Err(OperatingPointError::Target(1.5))
        );
        assert_eq!(
            threshold_for_grass_recall(&[1.0], &[false], 0.9),
            Err(OperatingPointError::NoGrass)
        );
    }

    #[test]
    fn blocks_scored_minus_infinity_are_never_grass_even_when_the_target_needs_them() {
        // 4 grass blocks, 2 of them vetoed by the grass envelope (-inf): 95 % is out of reach.
        let s = [f32::NEG_INFINITY, f32::NEG_INFINITY, 1.0, 2.0, 0.5];
        let g = [true, true, true, true, false];
        let t = threshold_for_grass_recall(&s, &g, 0.95).unwrap();
        assert_eq!(t, f32::MIN);
        let m = metrics_at(&s, &g, t);
        // The vetoed grass stays out, everything else passes; the recall says so.
        assert_eq!((m.tp, m.fn_, m.fp, m.tn), (2, 2, 1, 0));
        assert_eq!(m.grass_recall, 0.5);
        // Within reach, the veto changes nothing: 50 % keeps the two finite grass scores.
        assert_eq!(threshold_for_grass_recall(&s, &g, 0.5).unwrap(), 1.0);
    }

    #[test]
    fn recalibration_on_few_blocks_aims_above_the_target() {
        let s: Vec<f32> = (0..100).map(|v| v as f32).collect();
        let g = vec![true; 100];
        let op = recalibrate(&s, &g, 0.95, "test").unwrap();
        // se = sqrt(0.95*0.05/100) = 0.0218 -> effective 0.9718 -> k = 2 -> threshold 2.
        assert!((op.effective_target - (0.95 + (0.0475f64 / 100.0).sqrt())).abs() < 1e-12);
        assert_eq!(op.threshold, 2.0);
        assert!(op.metrics.grass_recall >= 0.97);
        assert_eq!(conservative_target(0.95, 0, 1.0), 0.95);
    }

    #[test]
    fn the_tradeoff_curve_is_monotone_in_grass_recall() {
        let s: Vec<f32> = (0..50).map(|v| ((v * 37) % 50) as f32).collect();
        let g: Vec<bool> = (0..50).map(|v| v % 3 != 0).collect();
        let c = tradeoff_curve(&s, &g, 10);
        assert_eq!(c.len(), 10);
        for w in c.windows(2) {
            assert!(w[0].grass_recall <= w[1].grass_recall);
            assert!(w[0].obstacle_recall >= w[1].obstacle_recall);
        }
    }
}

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
    #[error("frame ends must ascend to the {blocks} blocks (the last is {last})")]
    FrameEnds { blocks: usize, last: usize },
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

/// How the `chosen_on` of a threshold `grassd calibrate` chose begins (the daemon tells a
/// calibrated model from one with its training threshold by it).
pub const CALIBRATED_ON: &str = "grassd calibrate on ";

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
/// one time in six, if blocks were independent. They are not: the misses of a threshold
/// cluster in a few frames, so on real frames the next frames' recall moves further than this
/// margin (by `examples/calibrate_study.py`, 5 labelled frames of ycor-dev missed the target
/// on the other frames in 4 of 8 draws); [`frame_interval`] measures that spread.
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

/// Whether a score can never be grass at any threshold: `-inf` (the grass envelope's veto) or
/// NaN.
pub fn is_vetoed(score: f32) -> bool {
    score == f32::NEG_INFINITY || score.is_nan()
}

/// Frames with at least one block among `frame_ends` (as [`frame_interval`] takes them).
pub fn labelled_frames(frame_ends: &[usize]) -> usize {
    let mut start = 0;
    frame_ends
        .iter()
        .filter(|&&end| {
            let some = end > start;
            start = end;
            some
        })
        .count()
}

/// [`recalibrate`]'s threshold and the effective target it was chosen for.
fn recalibrated_threshold(
    scores: &[f32],
    grass: &[bool],
    target: f64,
) -> Result<(f32, f64), OperatingPointError> {
    check(scores, grass)?;
    let (inside, inside_grass): (Vec<f32>, Vec<bool>) = scores
        .iter()
        .zip(grass)
        .filter(|(&s, _)| !is_vetoed(s))
        .map(|(&s, &g)| (s, g))
        .unzip();
    let n_grass = inside_grass.iter().filter(|&&g| g).count();
    let eff = conservative_target(target, n_grass, RECALIBRATION_Z);
    Ok((
        threshold_for_grass_recall(&inside, &inside_grass, eff)?,
        eff,
    ))
}

/// Per-camera re-calibration: a new threshold from a few labelled frames of the new camera
/// (their block scores and labels) for `target` grass recall, with the small-sample margin of
/// [`conservative_target`]. The classifier itself is unchanged.
///
/// The threshold keeps `target` of the grass blocks the grass envelope passes; blocks it
/// vetoed (scored `-inf`, or NaN: never grass, see [`is_vetoed`]) are left out of that choice, and counted in the figures, which are
/// over every block. Chasing the target through vetoed grass would lower the threshold to
/// the floor once the veto alone misses more than `1 - target` of the grass, passing every
/// obstacle inside the envelope for nothing: on a camera whose grass strays past what the
/// envelope was widened to, the few frames it was shown, that is the common case
/// (`examples/calibrate_study.py`). The grass the veto costs is the caller's to report.
///
/// # Errors
/// As [`threshold_for_grass_recall`]; [`OperatingPointError::NoGrass`] also when the
/// envelope vetoed every grass block.
pub fn recalibrate(
    scores: &[f32],
    grass: &[bool],
    target: f64,
    chosen_on: &str,
) -> Result<OperatingPoint, OperatingPointError> {
    let (threshold, eff) = recalibrated_threshold(scores, grass, target)?;
    Ok(OperatingPoint {
        threshold,
        target_grass_recall: target,
        effective_target: eff,
        metrics: metrics_at(scores, grass, threshold),
        auc: roc_auc(scores, grass),
        chosen_on: chosen_on.to_owned(),
    })
}

/// Resamples [`frame_interval`] draws; with a fixed seed the interval is the same every run.
pub const FRAME_RESAMPLES: usize = 2000;

/// Share of the resamples an interval of [`frame_interval`] holds.
pub const FRAME_INTERVAL_LEVEL: f64 = 0.90;

/// What calibrating on a camera's frames is likely to do on its next frames, from a frame
/// bootstrap of the procedure: [`FRAME_INTERVAL_LEVEL`] intervals of grass and obstacle recall.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameInterval {
    pub frames: usize,
    pub grass_recall: (f64, f64),
    pub obstacle_recall: (f64, f64),
}

/// The spread of grass and obstacle recall on a camera's next frames after [`recalibrate`]
/// for `target` on frames like these, by bootstrapping the whole procedure: `resamples`
/// times, as many frames as there are drawn with replacement are calibrated on (their blocks
/// pooled, the threshold re-chosen as [`recalibrate`] chooses it), and that threshold is
/// scored on the frames that draw left out, pooled: next frames it never saw
/// (`frame_ends[f]` is the end of frame f's blocks in `scores` / `grass`).
///
/// Frames are the unit because blocks are not independent: the grass a threshold misses sits
/// in a few frames (leaf litter, shade), so a block-level margin such as
/// [`conservative_target`]'s understates how far the recall moves from one set of frames to
/// the next. Re-choosing the threshold in each resample is what a bootstrap at one fixed
/// threshold misses: that threshold was fitted to these very frames, so it meets the target
/// on them by construction, and a set of frames that lacks this camera's hardest grass gives
/// a threshold that misses it. Scoring on the left-out frames (about a third of them), not on
/// the frames calibrated on, removes the optimism of scoring a threshold where it was fitted
/// and adds the next frames' own variation; for a long run of next frames it is on the wide
/// side, as a few left-out frames vary more than many. (At one fixed threshold the 90 %
/// interval held the next frames' grass recall in about 60 % of
/// `examples/calibrate_study.py`'s draws.)
///
/// A resample that draws every frame (nothing left out), whose calibration frames hold no
/// grass inside the envelope, or whose left-out frames lack grass (or obstacle) blocks, does
/// not count towards that interval; a recall with no resample is `(0, 0)`. Frames without a
/// block (all ignored) are left out, of `frames` too. With one frame, or frames all alike,
/// the interval is the point itself: the bootstrap cannot see variation between frames it
/// was not shown. Each resample sorts the drawn grass scores once.
///
/// # Errors
/// Mismatched lengths, `frame_ends` not ascending to `scores.len()`, or a target outside
/// (0, 1].
pub fn frame_interval(
    scores: &[f32],
    grass: &[bool],
    frame_ends: &[usize],
    target: f64,
    resamples: usize,
    seed: u64,
) -> Result<FrameInterval, OperatingPointError> {
    check(scores, grass)?;
    if !(target > 0.0 && target <= 1.0) {
        return Err(OperatingPointError::Target(target));
    }
    let bad_ends = OperatingPointError::FrameEnds {
        blocks: scores.len(),
        last: frame_ends.last().copied().unwrap_or(0),
    };
    if frame_ends.last().copied().unwrap_or(0) != scores.len()
        || frame_ends.windows(2).any(|w| w[0] > w[1])
    {
        return Err(bad_ends);
    }
    // Frames without a labelled block are not frames of the sample (every block ignored).
    let mut start = 0;
    let frames: Vec<std::ops::Range<usize>> = frame_ends
        .iter()
        .filter_map(|&end| {
            let r = start..end;
            start = end;
            (!r.is_empty()).then_some(r)
        })
        .collect();
    let n = frames.len();
    let (mut grass_recalls, mut obstacle_recalls) = (Vec::new(), Vec::new());
    let mut push = |m: Metrics| {
        if m.tp + m.fn_ > 0 {
            grass_recalls.push(m.grass_recall);
        }
        if m.fp + m.tn > 0 {
            obstacle_recalls.push(m.obstacle_recall);
        }
    };
    if n < 2 {
        // One frame shows nothing of how frames differ: the point itself.
        if let Ok((threshold, _)) = recalibrated_threshold(scores, grass, target) {
            push(metrics_at(scores, grass, threshold));
        }
    }
    let mut rng = crate::vision::net::Rng::new(seed);
    let (mut pooled_scores, mut pooled_grass) = (Vec::new(), Vec::new());
    let mut drawn = vec![false; n];
    for _ in 0..resamples.max(1) * usize::from(n >= 2) {
        pooled_scores.clear();
        pooled_grass.clear();
        drawn.fill(false);
        for _ in 0..n {
            let f = rng.below(n);
            drawn[f] = true;
            let r = frames[f].clone();
            pooled_scores.extend_from_slice(&scores[r.clone()]);
            pooled_grass.extend_from_slice(&grass[r]);
        }
        // Every frame drawn: none is a next frame to score on.
        if drawn.iter().all(|&d| d) {
            continue;
        }
        // Calibration frames without grass the envelope passes: calibrate would refuse them.
        let Ok((threshold, _)) = recalibrated_threshold(&pooled_scores, &pooled_grass, target)
        else {
            continue;
        };
        let (mut tp, mut fn_, mut fp, mut tn) = (0, 0, 0, 0);
        for (r, _) in frames.iter().zip(&drawn).filter(|(_, &d)| !d) {
            let m = metrics_at(&scores[r.clone()], &grass[r.clone()], threshold);
            (tp, fn_, fp, tn) = (tp + m.tp, fn_ + m.fn_, fp + m.fp, tn + m.tn);
        }
        push(Metrics::from_counts(tp, fn_, fp, tn));
    }
    let interval = |mut v: Vec<f64>| -> (f64, f64) {
        if v.is_empty() {
            return (0.0, 0.0);
        }
        v.sort_by(f64::total_cmp);
        let tail = (1.0 - FRAME_INTERVAL_LEVEL) / 2.0;
        let at = |q: f64| v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
        (at(tail), at(1.0 - tail))
    };
    Ok(FrameInterval {
        frames: n,
        grass_recall: interval(grass_recalls),
        obstacle_recall: interval(obstacle_recalls),
    })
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

    /// Blocks of frames given as (grass passed, grass missed, obstacles passed, obstacles
    /// rejected) at threshold 0.5: scores 1 for passed, 0 for not.
    fn frames(counts: &[(usize, usize, usize, usize)]) -> (Vec<f32>, Vec<bool>, Vec<usize>) {
        let (mut scores, mut grass, mut ends) = (Vec::new(), Vec::new(), Vec::new());
        for &(tp, fn_, fp, tn) in counts {
            for (n, score, is_grass) in [
                (tp, 1.0, true),
                (fn_, 0.0, true),
                (fp, 1.0, false),
                (tn, 0.0, false),
            ] {
                scores.extend(std::iter::repeat_n(score, n));
                grass.extend(std::iter::repeat_n(is_grass, n));
            }
            ends.push(scores.len());
        }
        (scores, grass, ends)
    }

    /// Frames given as their blocks' (score, is grass), concatenated, with their ends.
    fn scored(frames: &[Vec<(f32, bool)>]) -> (Vec<f32>, Vec<bool>, Vec<usize>) {
        let (mut scores, mut grass, mut ends) = (Vec::new(), Vec::new(), Vec::new());
        for f in frames {
            for &(s, g) in f {
                scores.push(s);
                grass.push(g);
            }
            ends.push(scores.len());
        }
        (scores, grass, ends)
    }

    /// `grass` grass blocks scored `at`, then `obstacles` obstacle blocks scored -1.
    fn frame(grass: usize, at: f32, obstacles: usize) -> Vec<(f32, bool)> {
        let mut f = vec![(at, true); grass];
        f.extend(std::iter::repeat_n((-1.0, false), obstacles));
        f
    }

    #[test]
    fn a_threshold_chosen_on_frames_without_the_hard_grass_misses_it_and_the_interval_says_so() {
        // Frame A's 20 grass blocks score 2, frame B's score 0; each has one obstacle at -1.
        // Calibrated on both, the threshold passes all grass (it must keep ~98 % of 40 grass
        // blocks): on these frames recall is 1, and a bootstrap at that fixed threshold would
        // say (1, 1). But calibrated on AA (a quarter of the draws: a camera's frames that
        // happen to lack its hard grass), the threshold is 2, and on the frame left out, B,
        // grass recall is 0; calibrated on BB, the threshold is 0 and A's grass passes (1);
        // AB and BA leave no frame out and do not count. So half the counted draws give 0.
        let (s, g, ends) = scored(&[frame(20, 2.0, 1), frame(20, 0.0, 1)]);
        let all = recalibrate(&s, &g, 0.95, "test").unwrap();
        assert_eq!(
            (all.threshold, all.metrics.grass_recall),
            (0.0, 1.0),
            "{all:?}"
        );
        let i = frame_interval(&s, &g, &ends, 0.95, FRAME_RESAMPLES, 1).unwrap();
        assert_eq!(i.frames, 2);
        assert_eq!(i.grass_recall, (0.0, 1.0));
        // Every threshold chosen is at least 0, above every obstacle's -1.
        assert_eq!(i.obstacle_recall, (1.0, 1.0));
        // The same seed, the same interval.
        assert_eq!(
            frame_interval(&s, &g, &ends, 0.95, FRAME_RESAMPLES, 1).unwrap(),
            i
        );
        // Frames whose every block was ignored are no frames of the sample.
        let (s, g, ends) = scored(&[vec![], frame(20, 2.0, 1), vec![], frame(20, 0.0, 1)]);
        let i = frame_interval(&s, &g, &ends, 0.95, FRAME_RESAMPLES, 1).unwrap();
        assert_eq!((i.frames, labelled_frames(&ends)), (2, 2));
        assert_eq!(i.grass_recall, (0.0, 1.0));
    }

    #[test]
    fn one_frame_or_frames_all_alike_give_the_point_itself() {
        // Grass at 0.2, 0.4, 0.6, 0.8 and obstacles at 0.1 and 0.5: calibrated for 0.95 on one
        // copy or six, the threshold keeps every grass block (4 or 24 of them: the
        // effective target keeps the lowest), 0.2, which passes the obstacle at 0.5.
        let f = vec![
            (0.2, true),
            (0.4, true),
            (0.6, true),
            (0.8, true),
            (0.1, false),
            (0.5, false),
        ];
        for copies in [1, 6] {
            let (s, g, ends) = scored(&vec![f.clone(); copies]);
            let i = frame_interval(&s, &g, &ends, 0.95, 100, 7).unwrap();
            assert_eq!(
                (i.frames, i.grass_recall, i.obstacle_recall),
                (copies, (1.0, 1.0), (0.5, 0.5))
            );
        }
        // A frame without obstacles, alone: no obstacle recall to resample.
        let (s, g, ends) = scored(&[frame(4, 1.0, 0)]);
        let i = frame_interval(&s, &g, &ends, 0.95, 100, 7).unwrap();
        assert_eq!(
            (i.grass_recall, i.obstacle_recall),
            ((1.0, 1.0), (0.0, 0.0))
        );
        // Frames without grass cannot be calibrated on: no resample, no interval.
        let (s, g, ends) = scored(&[frame(0, 1.0, 3)]);
        let i = frame_interval(&s, &g, &ends, 0.95, 100, 7).unwrap();
        assert_eq!(
            (i.grass_recall, i.obstacle_recall),
            ((0.0, 0.0), (0.0, 0.0))
        );
    }

    #[test]
    fn the_frame_interval_narrows_with_more_frames_and_sits_around_the_target() {
        // Each frame's 20 grass blocks spread evenly over one unit above an offset that
        // cycles through 0, 0.2, 0.4 and 0.6 (darker and brighter frames), 20 obstacles
        // the same way one unit lower: what a threshold keeps differs between frames.
        let make = |n: usize| {
            let frames: Vec<Vec<(f32, bool)>> = (0..n)
                .map(|k| {
                    let offset = 0.2 * (k % 4) as f32;
                    (0..20)
                        .flat_map(|j| {
                            let v = offset + j as f32 / 20.0;
                            [(v, true), (v - 1.0, false)]
                        })
                        .collect()
                })
                .collect();
            scored(&frames)
        };
        let width = |n: usize| {
            let (s, g, ends) = make(n);
            let i = frame_interval(&s, &g, &ends, 0.95, FRAME_RESAMPLES, 3).unwrap();
            assert!(
                i.grass_recall.0 < 0.95 && 0.95 < i.grass_recall.1,
                "{n}: {i:?}"
            );
            assert!(i.obstacle_recall.0 < i.obstacle_recall.1, "{n}: {i:?}");
            i.grass_recall.1 - i.grass_recall.0
        };
        let (w8, w32) = (width(8), width(32));
        // About 1/sqrt(frames): four times the frames, half the width.
        assert!(w32 < 0.7 * w8 && w32 > 0.3 * w8, "{w8} {w32}");
    }

    #[test]
    fn frame_ends_that_do_not_cover_the_blocks_are_refused() {
        let (s, g, _) = frames(&[(2, 0, 0, 1), (0, 2, 0, 1)]);
        for ends in [vec![3], vec![3, 5], vec![4, 3, 6], vec![]] {
            assert!(
                matches!(
                    frame_interval(&s, &g, &ends, 0.95, 10, 1),
                    Err(OperatingPointError::FrameEnds { blocks: 6, .. })
                ),
                "{ends:?}"
            );
        }
        assert!(matches!(
            frame_interval(&s, &g, &[3, 6], 1.5, 10, 1),
            Err(OperatingPointError::Target(_))
        ));
    }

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
    fn recalibration_keeps_the_target_of_the_grass_the_envelope_passes_not_of_vetoed_grass() {
        // 100 grass blocks scored 0..99 inside the envelope, 20 vetoed; 50 obstacles inside,
        // scored -50..-1 (below all grass). Chasing 95 % of all 120 grass blocks would need
        // 114 of them, more than the 100 the envelope passes: the threshold would fall to the
        // floor and pass every obstacle. Kept for the 100 it passes, it is the same threshold
        // as without the vetoed blocks, and no obstacle passes.
        let mut s: Vec<f32> = (0..100).map(|v| v as f32).collect();
        let mut g = vec![true; 100];
        s.extend([f32::NEG_INFINITY; 20]);
        g.extend([true; 20]);
        s.extend((1..=50).map(|v| -(v as f32)));
        g.extend([false; 50]);
        let op = recalibrate(&s, &g, 0.95, "test").unwrap();
        let alone = recalibrate(&s[..100], &g[..100], 0.95, "test").unwrap();
        assert_eq!(
            (op.threshold, op.effective_target),
            (alone.threshold, alone.effective_target)
        );
        // The figures count every block, the vetoed grass as missed: 98 of 120.
        assert_eq!((op.metrics.tp, op.metrics.fn_, op.metrics.fp), (98, 22, 0));
        assert_eq!(op.metrics.obstacle_recall, 1.0);
        // A NaN score is never grass either: left out like a veto.
        let mut with_nan = s.clone();
        with_nan[100] = f32::NAN;
        assert_eq!(
            recalibrate(&with_nan, &g, 0.95, "test").unwrap().threshold,
            op.threshold
        );
        // Every grass block vetoed: nothing to choose a threshold on.
        assert_eq!(
            recalibrate(&s[100..], &g[100..], 0.95, "test").unwrap_err(),
            OperatingPointError::NoGrass
        );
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

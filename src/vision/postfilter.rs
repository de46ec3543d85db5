//! Neighbourhood post-filter on the block grid (thesis ch. 5.2: an obstacle block whose every
//! neighbour is grass is probably a false positive, since the mower meets no obstacle that
//! small).
//!
//! # The rule
//! A cell classified *not grass* is flipped to grass only when ALL of these hold:
//! 1. it is an interior cell (it has all 8 neighbours; border cells are never flipped, because
//!    the part of an obstacle outside the frame is unknown);
//! 2. every one of its 8 neighbours is classified grass **and** each neighbour's score is at
//!    least `confident_grass` (a stricter level than the decision threshold);
//! 3. its own score is at least `min_own_score` (a cell that is clearly not grass is kept even
//!    when isolated).
//!
//! The decision reads only the *input* mask, so flips never cascade. Consequence (tested,
//! including by proptest): **a cell with at least one not-grass 8-neighbour is never flipped**,
//! so any connected cluster of two or more obstacle cells passes through untouched, and the
//! filter never turns grass into obstacle.
//!
//! # Risk
//! A real obstacle that occupies a single cell and is surrounded by confidently-grass cells is
//! deleted when its own score is above `min_own_score`: e.g. a thin post or a small animal far
//! enough away to fit inside one block, or a hose crossing the lawn diagonally at one block.
//! With overlapping blocks (stride < block) an object that straddles a cell boundary lights up
//! neighbouring cells and survives; with stride = block a small object can fall in one cell.
//! `min_own_score` bounds the damage to cells the classifier itself was unsure about; setting
//! [`PostFilter::disabled`] turns the filter off.
//!
//! # Off by default
//! It publishes as grass a cell the classifier did not call grass, against the rule that
//! anything not verified as grass is an obstacle, and it buys nothing measurable: with the
//! levels `grassd train` chose, it changed none of ycor-dev's 83 060 blocks (150 frames;
//! the neighbour spread below already lowers the cells around an obstacle cell, so they
//! rarely reach `confident_grass`). `grassd train` stores it disabled unless given
//! `--postfilter`, `grassd calibrate` re-levels it only where a model has it on, and no
//! shipped model has it on.

//!
//! # Neighbour spread (before the threshold)
//! [`NeighbourSpread`] lowers each cell's score by `weight` times the mean of its existing
//! 8-neighbours' scores when that mean is below 0 (the classifier's even-odds level):
//! `s' = s + weight · min(mean_neighbours(s), 0)`. Obstacle evidence spreads to the cells
//! around it; grass evidence never raises a score, so at a fixed threshold the spread can only
//! turn grass into obstacle. Obstacles in real frames are regions, and a block beside one is
//! less likely to be grass than its own statistics say (grouped CV on ycor-dev, obstacle
//! recall at 95 % grass recall with weight 1: 0.700 -> 0.713 with grassd's trees, 0.700 ->
//! 0.717 in the LightGBM screen `examples/feature_screen.py`; held-out test frames of the
//! study: 0.744 -> 0.771).
//! Risk: the threshold is then chosen on spread scores and lands lower, so an isolated
//! one-cell obstacle whose own score falls between the two thresholds passes where it would
//! not have before (ycor-dev has a single such block, too few to measure the effect). Weight 0
//! (the value of model files written before the spread existed) is the identity.

use serde::{Deserialize, Serialize};

/// The one-sided neighbour spread of scores (module docs). Stored in the model file.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NeighbourSpread {
    /// 0 = off; the learned default is [`NeighbourSpread::DEFAULT_WEIGHT`].
    pub weight: f32,
}

impl Default for NeighbourSpread {
    /// Off, so model files without the field score exactly as before.
    fn default() -> Self {
        Self { weight: 0.0 }
    }
}

impl NeighbourSpread {
    /// Chosen by grouped CV (accuracy_study --cv 1, subsample 4, default trees: weight 0.5 /
    /// 1 / 2 give 0.712 / 0.713 / 0.713 against 0.700 without); 1 is mid-plateau.
    pub const DEFAULT_WEIGHT: f32 = 1.0;
    /// Largest weight a model file may carry.
    pub const MAX_WEIGHT: f32 = 8.0;

    /// Spreads the scores of a `cols`x`rows` grid (index = row·cols + col) from `scores_in`
    /// into `scores_out`. NaN neighbours are skipped; a cell whose neighbours are all NaN keeps
    /// its own score. Allocates nothing.
    pub fn apply(&self, cols: usize, rows: usize, scores_in: &[f32], scores_out: &mut [f32]) {
        let n = (cols * rows).min(scores_in.len()).min(scores_out.len());
        debug_assert!(n == cols * rows, "score slices shorter than the grid");
        if self.weight == 0.0 || n < cols * rows {
            scores_out[..n].copy_from_slice(&scores_in[..n]);
            return;
        }
        for r in 0..rows {
            for c in 0..cols {
                let (mut sum, mut count) = (0f32, 0u32);
                for rr in r.saturating_sub(1)..(r + 2).min(rows) {
                    for cc in c.saturating_sub(1)..(c + 2).min(cols) {
                        let v = scores_in[rr * cols + cc];
                        if (rr, cc) != (r, c) && !v.is_nan() {
                            sum += v;
                            count += 1;
                        }
                    }
                }
                let i = r * cols + c;
                let mean = if count > 0 { sum / count as f32 } else { 0.0 };
                // `!(mean >= 0)` also catches a NaN mean (neighbours at +inf and -inf from a
                // hostile model file): the cell then scores NaN, which is never grass.
                scores_out[i] = if mean >= 0.0 {
                    scores_in[i]
                } else {
                    scores_in[i] + self.weight * mean
                };
            }
        }
    }
}

/// Parameters of the isolated-cell filter (stored in the model file; scores in the
/// classifier's units).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PostFilter {
    /// Every neighbour's score must reach this for the centre to flip.
    pub confident_grass: f32,
    /// The centre's own score must reach this for it to flip.
    pub min_own_score: f32,
}

impl PostFilter {
    /// A filter that never flips anything.
    pub fn disabled() -> Self {
        // f32::MAX rather than +inf so the model file stays valid JSON.
        Self {
            confident_grass: f32::MAX,
            min_own_score: f32::MAX,
        }
    }

    /// Whether this filter can flip nothing (no score reaches its levels).
    pub fn is_disabled(&self) -> bool {
        self.confident_grass == f32::MAX || self.min_own_score == f32::MAX
    }

    /// Levels from validation scores: neighbours must score at least what only 5 % of
    /// validation obstacle blocks reach, the centre at least the median obstacle score (so a
    /// cell the classifier finds more obstacle-like than a typical obstacle is always kept).
    /// Disabled when there are no obstacle blocks.
    pub fn from_validation(scores: &[f32], grass: &[bool]) -> Self {
        let mut obst: Vec<f32> = scores
            .iter()
            .zip(grass)
            // Finite only: NaN and -inf (vetoed by the grass envelope) say nothing of the
            // levels of the classifier's own obstacle scores.
            .filter(|(s, &g)| !g && s.is_finite())
            .map(|(&s, _)| s)
            .collect();
        if obst.is_empty() {
            return Self::disabled();
        }
        obst.sort_by(f32::total_cmp);
        let q = |p: f64| obst[((p * (obst.len() - 1) as f64).round() as usize).min(obst.len() - 1)];
        Self {
            confident_grass: q(0.95),
            min_own_score: q(0.5),
        }
    }

    /// Applies the rule to a `cols`x`rows` grid (index = row·cols + col): `grass_in` is the
    /// thresholded decision, `scores` the classifier scores, `grass_out` the result. Returns the
    /// number of cells flipped. Allocates nothing.
    ///
    /// # Panics
    /// Never on valid sizes; slices shorter than `cols * rows` are a programming error checked
    /// by `debug_assert!` and handled by treating missing cells as untouched.
    pub fn apply(
        &self,
        cols: usize,
        rows: usize,
        scores: &[f32],
        grass_in: &[bool],
        grass_out: &mut [bool],
    ) -> usize {
        let n = cols * rows;
        debug_assert!(scores.len() >= n && grass_in.len() >= n && grass_out.len() >= n);
        let n = n.min(scores.len()).min(grass_in.len()).min(grass_out.len());
        grass_out[..n].copy_from_slice(&grass_in[..n]);
        if cols < 3 || rows < 3 || n < cols * rows {
            return 0;
        }
        let mut flipped = 0;
        for r in 1..rows - 1 {
            for c in 1..cols - 1 {
                let i = r * cols + c;
                if grass_in[i] || scores[i] < self.min_own_score || scores[i].is_nan() {
                    continue;
                }
                let mut all_confident = true;
                'nb: for dr in [r - 1, r, r + 1] {
                    for dc in [c - 1, c, c + 1] {
                        let j = dr * cols + dc;
                        if j != i
                            && (!grass_in[j]
                                || scores[j].is_nan()
                                || scores[j] < self.confident_grass)
                        {
                            all_confident = false;
                            break 'nb;
                        }
                    }
                }
                if all_confident {
                    grass_out[i] = true;
                    flipped += 1;
                }
            }
        }
        flipped
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn spread_of_a_hand_computed_3x2_grid() {
        // 3 cols x 2 rows:  [ 4, -2,  6]
        //                   [-4,  2, -8]
        let s = [4.0, -2.0, 6.0, -4.0, 2.0, -8.0];
        let mut out = [0f32; 6];
        NeighbourSpread { weight: 0.5 }.apply(3, 2, &s, &mut out);
        // cell 0: neighbours -2, -4, 2 -> mean -4/3 -> 4 - 2/3
        // cell 1: 4, 6, -4, 2, -8 -> mean 0 -> unchanged
        // cell 2: -2, 2, -8 -> mean -8/3 -> 6 - 4/3
        // cell 3: 4, -2, 2 -> mean 4/3 > 0 -> unchanged (grass evidence never raises)
        // cell 4: 4, -2, 6, -4, -8 -> mean -4/5 -> 2 - 0.4
        // cell 5: -2, 6, 2 -> mean 2 -> unchanged
        let want = [4.0 - 2.0 / 3.0, -2.0, 6.0 - 4.0 / 3.0, -4.0, 1.6, -8.0];
        for (o, w) in out.iter().zip(want) {
            assert!((o - w).abs() < 1e-5, "{out:?} vs {want:?}");
        }
    }

    #[test]
    fn spread_weight_zero_is_the_identity_and_nan_neighbours_are_skipped() {
        let s = [1.0, f32::NAN, -3.0, f32::NAN];
        let mut out = [0f32; 4];
        NeighbourSpread::default().apply(2, 2, &s, &mut out);
        assert_eq!(out[0], 1.0);
        assert!(out[1].is_nan());
        NeighbourSpread { weight: 1.0 }.apply(2, 2, &s, &mut out);
        // cell 0: only -3 counts -> 1 - 3; cell 2: only 1 counts -> unchanged.
        assert_eq!(out[0], -2.0);
        assert_eq!(out[2], -3.0);
        assert!(out[1].is_nan() && out[3].is_nan());
    }

    #[test]
    fn a_nan_neighbour_mean_from_infinite_scores_makes_the_cell_nan_never_grass() {
        let s = [0.0, f32::INFINITY, f32::NEG_INFINITY];
        let mut out = [0f32; 3];
        NeighbourSpread { weight: 1.0 }.apply(3, 1, &s, &mut out);
        assert!(out[1].is_nan(), "{out:?}"); // its neighbours: 0 and -inf -> -inf mean
        assert_eq!(out[0], 0.0); // its neighbour is +inf: unchanged
    }

    proptest! {
        #[test]
        fn spread_never_raises_a_score_and_keeps_obstacle_clusters(
            cols in 1usize..7,
            rows in 1usize..7,
            weight in 0f32..4.0,
            seed in proptest::collection::vec(-10f32..10.0, 49),
        ) {
            let s = &seed[..cols * rows];
            let mut out = vec![0f32; cols * rows];
            NeighbourSpread { weight }.apply(cols, rows, s, &mut out);
            for (o, i) in out.iter().zip(s) {
                prop_assert!(o <= i, "a score was raised: {i} -> {o}");
            }
            // At any threshold, a cell below it stays below it.
            for t in [-2.0f32, 0.0, 2.0] {
                for (o, i) in out.iter().zip(s) {
                    prop_assert!(*i >= t || *o < t);
                }
            }
        }
    }

    /// A 5x5 grid from a picture: '#' obstacle, '.' grass.
    fn grid(pic: &[&str]) -> Vec<bool> {
        pic.iter()
            .flat_map(|row| row.chars().map(|ch| ch == '.'))
            .collect()
    }

    fn scores_from(grass: &[bool]) -> Vec<f32> {
        grass.iter().map(|&g| if g { 5.0 } else { 0.0 }).collect()
    }

    const PF: PostFilter = PostFilter {
        confident_grass: 4.0,
        min_own_score: -1.0,
    };

    #[test]
    fn levels_come_from_finite_obstacle_scores_only() {
        // Vetoed obstacles (-inf, the grass envelope) and NaN say nothing of the levels: with
        // them counted, half the obstacles at -inf would put min_own_score at -inf.
        let scores = [
            f32::NEG_INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            -3.0,
            -1.0,
            2.0,
        ];
        let grass = [false, false, false, false, false, true];
        let p = PostFilter::from_validation(&scores, &grass);
        assert!(
            p.min_own_score.is_finite() && p.confident_grass.is_finite(),
            "{p:?}"
        );
        assert_eq!(
            p,
            PostFilter::from_validation(&[-3.0, -1.0], &[false, false])
        );
    }

    #[test]
    fn an_isolated_obstacle_cell_among_confident_grass_is_flipped() {
        let g = grid(&[".....", ".....", "..#..", ".....", "....."]);
        let mut out = vec![false; 25];
        assert_eq!(PF.apply(5, 5, &scores_from(&g), &g, &mut out), 1);
        assert!(out.iter().all(|&v| v));
    }

    #[test]
    fn two_adjacent_obstacle_cells_are_never_flipped_even_diagonally() {
        for pic in [
            [".....", ".....", "..##.", ".....", "....."],
            [".....", ".#...", "..#..", ".....", "....."],
        ] {
            let g = grid(&pic);
            let mut out = vec![false; 25];
            assert_eq!(PF.apply(5, 5, &scores_from(&g), &g, &mut out), 0);
            assert_eq!(out, g);
        }
    }

    #[test]
    fn an_isolated_cell_is_kept_when_a_neighbour_is_not_confident_or_it_is_clearly_an_obstacle() {
        let g = grid(&[".....", ".....", "..#..", ".....", "....."]);
        let mut s = scores_from(&g);
        s[13] = 3.0; // right neighbour is grass but below confident_grass
        let mut out = vec![false; 25];
        assert_eq!(PF.apply(5, 5, &s, &g, &mut out), 0);
        assert!(!out[12]);
        let mut s = scores_from(&g);
        s[12] = -2.0; // own score below min_own_score
        assert_eq!(PF.apply(5, 5, &s, &g, &mut out), 0);
        assert!(!out[12]);
    }

    #[test]
    fn border_cells_are_never_flipped() {
        let g = grid(&["..#..", ".....", ".....", ".....", "#...."]);
        let mut out = vec![false; 25];
        assert_eq!(PF.apply(5, 5, &scores_from(&g), &g, &mut out), 0);
        assert_eq!(out, g);
    }

    proptest! {
        #[test]
        fn no_obstacle_cell_with_an_obstacle_neighbour_is_ever_flipped_and_grass_never_becomes_obstacle(
            cols in 1usize..12, rows in 1usize..12, seed in any::<u64>(),
            conf in -2.0f32..2.0, own in -2.0f32..2.0,
        ) {
            let n = cols * rows;
            let mut st = seed | 1;
            let mut next = || { st ^= st << 13; st ^= st >> 7; st ^= st << 17; st };
            let scores: Vec<f32> = (0..n).map(|_| (next() % 1000) as f32 / 250.0 - 2.0).collect();
            let grass: Vec<bool> = (0..n).map(|_| next() % 5 != 0).collect();
            let pf = PostFilter { confident_grass: conf, min_own_score: own };
            let mut out = vec![false; n];
            let flipped = pf.apply(cols, rows, &scores, &grass, &mut out);
            let mut changed = 0;
            for r in 0..rows {
                for c in 0..cols {
                    let i = r * cols + c;
                    if grass[i] { prop_assert!(out[i]); continue; }
                    let has_obstacle_nb = (r.saturating_sub(1)..(r + 2).min(rows)).any(|rr|
                        (c.saturating_sub(1)..(c + 2).min(cols)).any(|cc| (rr, cc) != (r, c) && !grass[rr * cols + cc]));
                    if has_obstacle_nb { prop_assert!(!out[i]); }
                    if out[i] { changed += 1; }
                }
            }
            prop_assert_eq!(changed, flipped);
        }
    }
}

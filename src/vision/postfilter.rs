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

use serde::{Deserialize, Serialize};

/// Parameters of the isolated-cell filter (stored in the model file; scores in the
/// classifier's units).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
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

    /// Levels from validation scores: neighbours must score at least what only 5 % of
    /// validation obstacle blocks reach, the centre at least the median obstacle score (so a
    /// cell the classifier finds more obstacle-like than a typical obstacle is always kept).
    /// Disabled when there are no obstacle blocks.
    pub fn from_validation(scores: &[f32], grass: &[bool]) -> Self {
        let mut obst: Vec<f32> = scores
            .iter()
            .zip(grass)
            .filter(|(s, &g)| !g && !s.is_nan())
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

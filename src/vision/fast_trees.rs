//! AVX2 walk of the learned trees ([`super::classifier::Trees`]): eight rows descend each
//! tree together, one vector lane per row.
//!
//! The scalar walk in `Trees::score` is the reference; this one computes the same leaf for
//! every row and adds the leaves in the same order, so scores are bit-identical (proptest
//! `interleaved_tree_scoring_equals_scoring_row_by_row` in `classifier`). A tree walk is a
//! chain of dependent loads; on a vector the per-node feature index and threshold are not
//! gathered but picked from registers: the nodes of one tree level are loaded in runs of 8
//! and each lane selects its node with a `vpermd`/`vpermps` by its index within the run
//! (levels 0–2 share one run). Only the row's feature value and the leaf are gathered.
//! Every descent waits on its gather, so four independent trees descend at once to keep the
//! core busy. Measured (`grassd bench vision --model fixtures/models/trees.json`, 150
//! trees of depth 6 over 300 blocks): the whole vision step from a median of 0.56-0.59 ms to
//! 0.46-0.48 ms; one tree at a time was no faster than the scalar lanes.
//!
//! Reachable only through [`score_rows`], which checks AVX2 at runtime and every bound the
//! intrinsics rely on, and otherwise scores nothing (the caller falls back to scalar).

use super::classifier::Trees;

/// Whether this CPU runs the vector walk (AVX2, probed at runtime).
pub fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Scores the leading rows of `x` (row-major, `dim` wide) into `out` in groups of 8 and
/// returns how many it scored: a multiple of 8, or 0 when this CPU has no AVX2, the trees are
/// not 4 to 8 levels deep (a validated model is at most 8; deeper levels would need ever
/// more runs per lane), `dim` is 0, a split reads a feature at or beyond `dim`, the arrays
/// disagree in size, or the rows' offsets would not fit an i32. Rows from the returned count
/// on are the caller's.
pub fn score_rows(trees: &Trees, x: &[f32], dim: usize, out: &mut [f32]) -> usize {
    #[cfg(target_arch = "x86_64")]
    {
        let Trees {
            depth,
            base,
            split_feature,
            split_threshold,
            leaf,
            ..
        } = trees;
        let depth = *depth;
        if !(4..=8).contains(&depth) || dim == 0 || !available() {
            return 0;
        }
        let internal = (1usize << depth) - 1;
        let rounds = leaf.len() >> depth;
        let n = (out.len().min(x.len() / dim) / 8) * 8;
        if leaf.len() != rounds << depth
            || split_feature.len() != rounds * internal
            || split_threshold.len() != rounds * internal
            || split_feature.iter().any(|&f| f as usize >= dim)
            || n.checked_mul(dim).is_none_or(|m| m > i32::MAX as usize)
        {
            return 0;
        }
        // SAFETY: AVX2 was detected just above, and the checks above are the bounds `walk`
        // documents: every split feature is below `dim`, the first `n` rows of `x` and
        // entries of `out` exist, the three arrays hold `rounds` complete trees of `depth`
        // (4..=8) levels, and `n * dim` fits the i32 gather offsets.
        #[allow(unsafe_code)]
        unsafe {
            avx2::walk(
                depth,
                *base as f32,
                split_feature,
                split_threshold,
                leaf,
                x,
                dim,
                n,
                out,
            )
        };
        n
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (trees, x, dim, out);
        0
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    /// Trees walked at once for one group of 8 rows. Each descent waits for a gather, so one
    /// tree alone leaves the core idle; independent trees fill that wait. Their leaves are
    /// still added in tree order.
    const TREES_AT_ONCE: usize = 4;

    /// # Safety
    /// The CPU has AVX2; `4 <= depth <= 8`; `split_feature` and `split_threshold` hold `rounds`
    /// trees of `2^depth - 1` nodes and `leaf` `rounds` trees of `2^depth` leaves; every
    /// split feature is `< dim`; `n` is a multiple of 8 with `n * dim <= x.len()`,
    /// `n <= out.len()` and `n * dim <= i32::MAX`.
    #[allow(unsafe_code, clippy::too_many_arguments)]
    #[target_feature(enable = "avx2")]
    pub unsafe fn walk(
        depth: usize,
        base: f32,
        split_feature: &[u16],
        split_threshold: &[f32],
        leaf: &[f32],
        x: &[f32],
        dim: usize,
        n: usize,
        out: &mut [f32],
    ) {
        let rounds = leaf.len() >> depth;
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let trees = Trees {
            depth,
            feat: split_feature.as_ptr(),
            thr: split_threshold.as_ptr(),
            leaf: leaf.as_ptr(),
            x: x.as_ptr(),
        };
        for start in (0..n).step_by(8) {
            let rows = _mm256_add_epi32(_mm256_set1_epi32(start as i32), lanes);
            let row_offset = _mm256_mullo_epi32(rows, _mm256_set1_epi32(dim as i32));
            let mut score = _mm256_set1_ps(base);
            let mut tree = 0;
            while tree + TREES_AT_ONCE <= rounds {
                score = trees.add_leaves::<TREES_AT_ONCE>(tree, row_offset, score);
                tree += TREES_AT_ONCE;
            }
            while tree < rounds {
                score = trees.add_leaves::<1>(tree, row_offset, score);
                tree += 1;
            }
            // SAFETY: start + 8 <= n <= out.len().
            _mm256_storeu_ps(out.as_mut_ptr().add(start), score);
        }
    }

    /// The model's arrays and the rows, as `walk` was given them (its safety conditions hold).
    struct Trees {
        depth: usize,
        feat: *const u16,
        thr: *const f32,
        leaf: *const f32,
        x: *const f32,
    }

    impl Trees {
        /// `score` plus the leaves that trees `first..first + N` give the 8 rows at
        /// `row_offset` (row * dim), added in tree order.
        ///
        /// # Safety
        /// As `walk`, `first + N <= rounds`, and `row_offset` holds `r * dim` for 8 rows
        /// `r < n`.
        #[allow(unsafe_code)]
        #[inline]
        #[target_feature(enable = "avx2")]
        unsafe fn add_leaves<const N: usize>(
            &self,
            first: usize,
            row_offset: __m256i,
            mut score: __m256,
        ) -> __m256 {
            let internal = (1usize << self.depth) - 1;
            // SAFETY (all pointer arithmetic below): each tree t < rounds, so its nodes
            // `t * internal ..+ internal` and leaves `t * (internal + 1) ..+ internal + 1`
            // are inside the arrays.
            let feat: [*const u16; N] =
                std::array::from_fn(|i| self.feat.add((first + i) * internal));
            let thr: [*const f32; N] =
                std::array::from_fn(|i| self.thr.add((first + i) * internal));
            let one = _mm256_set1_epi32(1);
            // One descent of a lane's heap index: k = 2k + 1 + (x[row * dim + f] >= t).
            let descend = |k: __m256i, f: __m256i, t: __m256| {
                // SAFETY: f < dim and the row < n, so row * dim + f < n * dim <= x.len(), and
                // n * dim <= i32::MAX, so the i32 offsets do not wrap.
                let v = _mm256_i32gather_ps::<4>(self.x, _mm256_add_epi32(row_offset, f));
                // Ordered compare: a NaN feature goes left, as in the scalar walk; `right`
                // is -1 where true.
                let right = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_GE_OQ>(v, t));
                _mm256_sub_epi32(_mm256_add_epi32(_mm256_add_epi32(k, k), one), right)
            };
            // SAFETY: levels 0..2 are nodes 0..6, read as one run of 8 (node 7 is read, never
            // picked; depth >= 4 puts it inside the tree).
            let f0: [__m256i; N] = std::array::from_fn(|i| {
                _mm256_cvtepu16_epi32(_mm_loadu_si128(feat[i] as *const __m128i))
            });
            let t0: [__m256; N] = std::array::from_fn(|i| _mm256_loadu_ps(thr[i]));
            let mut k = [_mm256_setzero_si256(); N];
            for _ in 0..3 {
                for i in 0..N {
                    k[i] = descend(
                        k[i],
                        _mm256_permutevar8x32_epi32(f0[i], k[i]),
                        _mm256_permutevar8x32_ps(t0[i], k[i]),
                    );
                }
            }
            for level in 3..self.depth {
                // SAFETY: level `level` is nodes first_node .. first_node + 2^level, read as
                // 2^(level-3) runs of 8, all inside the tree (first_node + 2^level =
                // 2^(level+1) - 1 <= internal, as level < depth).
                let first_node = (1usize << level) - 1;
                for i in 0..N {
                    let within = _mm256_sub_epi32(k[i], _mm256_set1_epi32(first_node as i32));
                    let run = _mm256_srli_epi32::<3>(within);
                    let mut f = _mm256_setzero_si256();
                    let mut t = _mm256_setzero_ps();
                    for r in 0..1usize << (level - 3) {
                        let at = first_node + 8 * r;
                        let fr = _mm256_cvtepu16_epi32(_mm_loadu_si128(
                            feat[i].add(at) as *const __m128i
                        ));
                        let tr = _mm256_loadu_ps(thr[i].add(at));
                        let pick = _mm256_cmpeq_epi32(run, _mm256_set1_epi32(r as i32));
                        // vpermd / vpermps read the low 3 bits of `within`: the node in the run.
                        f = _mm256_blendv_epi8(f, _mm256_permutevar8x32_epi32(fr, within), pick);
                        t = _mm256_blendv_ps(
                            t,
                            _mm256_permutevar8x32_ps(tr, within),
                            _mm256_castsi256_ps(pick),
                        );
                    }
                    k[i] = descend(k[i], f, t);
                }
            }
            let offset = _mm256_set1_epi32(internal as i32);
            for (i, ki) in k.iter().enumerate() {
                // SAFETY: after `depth` descents internal <= k < 2 * internal + 1, so the leaf
                // index k - internal is below 2^depth, inside this tree's leaves.
                let leaves = self.leaf.add((first + i) * (internal + 1));
                let value = _mm256_i32gather_ps::<4>(leaves, _mm256_sub_epi32(*ki, offset));
                score = _mm256_add_ps(score, value);
            }
            score
        }
    }
}

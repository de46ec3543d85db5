//! AVX2 and AVX-512 walks of the learned trees ([`super::classifier::Trees`]): eight (or
//! sixteen) rows descend each tree together, one vector lane per row.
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
//! Where the CPU has AVX-512 (F, BW, VL) and the trees are at most 6 levels deep (the shipped
//! models' depth), groups of 16 rows take the AVX-512 walk: a tree's 63 nodes and 64 leaves
//! sit in four registers each, so a lane's node and its leaf are two-register permutes and
//! only the feature values are gathered. Measured on this machine's Zen 5 (`grassd bench
//! vision`, three interleaved pairs each, a busy host): `trees.json` p10 0.385-0.389 ms
//! against 0.439-0.446 ms with the AVX2 walk, `default.json` 0.608-0.620 against 0.643-0.650.
//!
//! Reachable only through [`score_rows`], which checks the instruction sets at runtime and
//! every bound the intrinsics rely on, and otherwise scores nothing (the caller falls back to
//! scalar).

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
    score_rows_with(trees, x, dim, out, true)
}

/// [`score_rows`], with the AVX-512 walk only where `avx512` (so that the tests also run
/// the AVX2 walk over every group on a CPU with AVX-512).
pub(crate) fn score_rows_with(
    trees: &Trees,
    x: &[f32],
    dim: usize,
    out: &mut [f32],
    avx512: bool,
) -> usize {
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
        // Groups of 16 rows in AVX-512 where the CPU has it and the trees fit its registers,
        // the rest in groups of 8 in AVX2.
        let wide = if avx512 && depth <= avx512::MAX_DEPTH && avx512::available() {
            n / 16 * 16
        } else {
            0
        };
        // SAFETY: AVX-512 F, BW and VL were detected for `wide > 0` (AVX2 for both, just
        // above), and the checks above are the bounds both walks document: every split
        // feature is below `dim`; the first `n` rows of `x` and entries of `out` exist, so
        // rows `wide..n` do from `wide * dim` and `wide` on; the three arrays hold `rounds`
        // complete trees of `depth` (4..=8, at most 6 for AVX-512) levels; `n * dim` fits
        // the i32 gather offsets; `wide` and `n - wide` are multiples of 16 and 8.
        #[allow(unsafe_code)]
        unsafe {
            if wide > 0 {
                avx512::walk(
                    depth,
                    *base as f32,
                    split_feature,
                    split_threshold,
                    leaf,
                    x,
                    dim,
                    wide,
                    out,
                );
            }
            avx2::walk(
                depth,
                *base as f32,
                split_feature,
                split_threshold,
                leaf,
                &x[wide * dim..],
                dim,
                n - wide,
                &mut out[wide..],
            )
        };
        n
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (trees, x, dim, out, avx512);
        0
    }
}

/// The model's arrays and the rows, as a vector walk was given them (its safety conditions
/// hold); each walk adds its own `add_leaves_*`.
#[cfg(target_arch = "x86_64")]
struct Walk {
    depth: usize,
    feat: *const u16,
    thr: *const f32,
    leaf: *const f32,
    x: *const f32,
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::Walk;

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
        let trees = Walk {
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
                score = trees.add_leaves_8::<TREES_AT_ONCE>(tree, row_offset, score);
                tree += TREES_AT_ONCE;
            }
            while tree < rounds {
                score = trees.add_leaves_8::<1>(tree, row_offset, score);
                tree += 1;
            }
            // SAFETY: start + 8 <= n <= out.len().
            _mm256_storeu_ps(out.as_mut_ptr().add(start), score);
        }
    }

    impl Walk {
        /// `score` plus the leaves that trees `first..first + N` give the 8 rows at
        /// `row_offset` (row * dim), added in tree order.
        ///
        /// # Safety
        /// As `walk`, `first + N <= rounds`, and `row_offset` holds `r * dim` for 8 rows
        /// `r < n`.
        #[allow(unsafe_code)]
        #[inline]
        #[target_feature(enable = "avx2")]
        unsafe fn add_leaves_8<const N: usize>(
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

/// The same walk in AVX-512 for trees of at most [`MAX_DEPTH`](avx512::MAX_DEPTH) levels:
/// sixteen rows a vector, and a tree's 63 nodes and 64 leaves held in four registers each,
/// so every level's node and the leaf are picked by `vpermt2d`/`vpermt2ps` from registers
/// instead of the AVX2 walk's runs and blends and its leaf gather; only the rows' feature
/// values are gathered. The same leaves are added in the same order (bit-identical: the
/// proptest `interleaved_tree_scoring_equals_scoring_row_by_row` and
/// `the_shipped_models_score_a_real_photo_the_same_in_vector_lanes_and_row_by_row` in
/// `classifier`).
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use super::Walk;

    /// The deepest trees this walk takes: 63 nodes and 64 leaves fit four registers.
    pub const MAX_DEPTH: usize = 6;
    /// Independent trees walked at once for one group of 16 rows (as in the AVX2 walk).
    const TREES_AT_ONCE: usize = 4;

    /// Whether this CPU runs it (AVX-512 F, BW and VL, probed at runtime).
    pub fn available() -> bool {
        std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512bw")
            && std::is_x86_feature_detected!("avx512vl")
    }

    /// # Safety
    /// The CPU has AVX-512 F, BW and VL; `1 <= depth <= MAX_DEPTH`; `split_feature` and
    /// `split_threshold` hold `rounds` trees of `2^depth - 1` nodes and `leaf` `rounds`
    /// trees of `2^depth` leaves; every split feature is `< dim`; `n` is a multiple of 16
    /// with `n * dim <= x.len()`, `n <= out.len()` and `n * dim <= i32::MAX`.
    #[allow(unsafe_code, clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f,avx512bw,avx512vl")]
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
        let lanes = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
        let trees = Walk {
            depth,
            feat: split_feature.as_ptr(),
            thr: split_threshold.as_ptr(),
            leaf: leaf.as_ptr(),
            x: x.as_ptr(),
        };
        for start in (0..n).step_by(16) {
            let rows = _mm512_add_epi32(_mm512_set1_epi32(start as i32), lanes);
            let row_offset = _mm512_mullo_epi32(rows, _mm512_set1_epi32(dim as i32));
            let mut score = _mm512_set1_ps(base);
            let mut tree = 0;
            while tree + TREES_AT_ONCE <= rounds {
                score = trees.add_leaves_16::<TREES_AT_ONCE>(tree, row_offset, score);
                tree += TREES_AT_ONCE;
            }
            while tree < rounds {
                score = trees.add_leaves_16::<1>(tree, row_offset, score);
                tree += 1;
            }
            // SAFETY: start + 16 <= n <= out.len().
            _mm512_storeu_ps(out.as_mut_ptr().add(start), score);
        }
    }

    /// The lanes of register `r` (entries `16 r .. 16 r + 16`) among the first `count`.
    fn lanes_below(count: usize, r: usize) -> __mmask16 {
        let ahead = count.saturating_sub(16 * r).min(16);
        ((1u32 << ahead) - 1) as __mmask16
    }

    /// Entry `k` (0..64) of the 64 entries in `r`, per lane; `wide` when `k` may be 32 or
    /// more (else only the first two registers are read).
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn pick_ps(r: &[__m512; 4], k: __m512i, wide: bool) -> __m512 {
        // vpermt2ps reads the low 5 bits of k: the entry among two registers.
        let low = _mm512_permutex2var_ps(r[0], k, r[1]);
        if !wide {
            return low;
        }
        let high = _mm512_permutex2var_ps(r[2], k, r[3]);
        _mm512_mask_blend_ps(_mm512_cmpge_epi32_mask(k, _mm512_set1_epi32(32)), low, high)
    }

    /// As [`pick_ps`], for integers.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn pick_epi32(r: &[__m512i; 4], k: __m512i, wide: bool) -> __m512i {
        let low = _mm512_permutex2var_epi32(r[0], k, r[1]);
        if !wide {
            return low;
        }
        let high = _mm512_permutex2var_epi32(r[2], k, r[3]);
        _mm512_mask_blend_epi32(_mm512_cmpge_epi32_mask(k, _mm512_set1_epi32(32)), low, high)
    }

    impl Walk {
        /// `score` plus the leaves that trees `first..first + N` give the 16 rows at
        /// `row_offset` (row * dim), added in tree order.
        ///
        /// # Safety
        /// As `walk`, `first + N <= rounds`, and `row_offset` holds `r * dim` for 16 rows
        /// `r < n`.
        #[allow(unsafe_code)]
        #[inline]
        #[target_feature(enable = "avx512f,avx512bw,avx512vl")]
        unsafe fn add_leaves_16<const N: usize>(
            &self,
            first: usize,
            row_offset: __m512i,
            mut score: __m512,
        ) -> __m512 {
            let internal = (1usize << self.depth) - 1;
            // SAFETY (the masked loads): tree t < rounds has nodes t * internal ..+ internal
            // and leaves t * (internal + 1) ..+ internal + 1 inside the arrays, and a masked
            // load reads only the lanes of its mask, the tree's own entries. A register past
            // a shallow tree's last entry (mask 0) gets an address past the array, made with
            // `wrapping_add` (no `add` beyond an allocation) and never read.
            let feat: [[__m512i; 4]; N] = std::array::from_fn(|i| {
                let p = self.feat.add((first + i) * internal) as *const i16;
                std::array::from_fn(|r| {
                    let m = lanes_below(internal, r);
                    _mm512_cvtepu16_epi32(_mm256_maskz_loadu_epi16(m, p.wrapping_add(16 * r)))
                })
            });
            let thr: [[__m512; 4]; N] = std::array::from_fn(|i| {
                let p = self.thr.add((first + i) * internal);
                std::array::from_fn(|r| {
                    _mm512_maskz_loadu_ps(lanes_below(internal, r), p.wrapping_add(16 * r))
                })
            });
            let one = _mm512_set1_epi32(1);
            let mut k = [_mm512_setzero_si512(); N];
            for level in 0..self.depth {
                // Level `level` holds nodes up to 2^(level+1) - 2: past 31 only at level 5.
                let wide = level >= 5;
                for i in 0..N {
                    let f = pick_epi32(&feat[i], k[i], wide);
                    let t = pick_ps(&thr[i], k[i], wide);
                    // SAFETY: f < dim and the row < n, so row * dim + f < n * dim <= x.len(),
                    // and n * dim <= i32::MAX, so the i32 offsets do not wrap.
                    let v = _mm512_i32gather_ps::<4>(_mm512_add_epi32(row_offset, f), self.x);
                    // Ordered compare: a NaN feature goes left, as in the scalar walk.
                    let right = _mm512_cmp_ps_mask::<_CMP_GE_OQ>(v, t);
                    let down = _mm512_add_epi32(_mm512_add_epi32(k[i], k[i]), one);
                    k[i] = _mm512_mask_add_epi32(down, right, down, one);
                }
            }
            let offset = _mm512_set1_epi32(internal as i32);
            let leaves = internal + 1;
            for (i, ki) in k.iter().enumerate() {
                // After `depth` descents internal <= k < 2 * internal + 1: leaf k - internal
                // is below 2^depth <= 64.
                let p = self.leaf.add((first + i) * leaves);
                let l: [__m512; 4] = std::array::from_fn(|r| {
                    _mm512_maskz_loadu_ps(lanes_below(leaves, r), p.wrapping_add(16 * r))
                });
                let value = pick_ps(&l, _mm512_sub_epi32(*ki, offset), leaves > 32);
                score = _mm512_add_ps(score, value);
            }
            score
        }
    }
}

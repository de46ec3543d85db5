//! SIMD row kernels (x86_64 AVX2), chosen at runtime by a one-time CPU probe, with the scalar
//! kernels of [`super::kernels`] as the fallback everywhere else. They compute the same
//! integers as the scalar kernels (and so as the reference): the proptests in
//! `vision::tests` run every kernel set [`available`] on this CPU against the reference.
//!
//! - intensity + hue: for a window with an exact narrow (16-bit) sector form and no explicit
//!   grey mask (the thesis window), 32 pixels per step: one byte shuffle per 4 pixels builds
//!   the u16 pairs `(R,G)` and `(G,B)`, whose difference `(R−G, G−B)` is already `madd`'s
//!   operand layout, so the two half-plane tests need no further shuffles and `S = R+G+B`
//!   comes from the same registers. Other windows: 16 pixels per step with full
//!   de-interleave (two `madd` tests, or the table read per pixel when no sector form exists).
//! - Prewitt: 16 pixels per vector in i16 lanes from three S rows, `|G| > t` compared in-lane;
//!   four vectors' masks are packed (`packs`/`vpermq`/`movemask`) into one 64-bit word in a
//!   register and stored once; the first pixel and the tail use the scalar code with border
//!   replicate.
//! - cell sums (hue popcounts; areas, `M00`, `M10`): each cell's bits are read as one
//!   unaligned 8-byte window (cells up to 57 px; the window bound is checked once per row),
//!   with hardware `popcnt`.
//!
//! Only `#[target_feature(enable = "avx2")]` functions use intrinsics; they are reachable only
//! through the kernel table handed out after `is_x86_feature_detected!` says AVX2, POPCNT and
//! BMI2.

use super::kernels::Kernels;

/// Every SIMD kernel set this CPU supports, best first.
pub fn available() -> Vec<Kernels> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("popcnt")
            && std::is_x86_feature_detected!("bmi2")
        {
            return vec![avx2::kernels()];
        }
    }
    Vec::new()
}

/// The fastest SIMD kernel set, if any (probed once per process).
pub fn best() -> Option<Kernels> {
    static BEST: std::sync::OnceLock<Option<Kernels>> = std::sync::OnceLock::new();
    *BEST.get_or_init(|| available().into_iter().next())
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::super::kernels::{
        self, hue_bit, CellRow, CellSpan, CleanRows, HueSector, HueTable, Kernels,
    };

    pub fn kernels() -> Kernels {
        Kernels {
            name: "avx2",
            intensity_hue,
            gradient,
            cell_popcounts,
            clean_cells,
        }
    }

    fn cell_popcounts(bits: &[u64], span: CellSpan, out: &mut [u32]) {
        // SAFETY: only handed out after the AVX2, POPCNT and BMI2 probe in `available`; the
        // only raw reads inside are the unaligned 8-byte windows that `fits` bounds first.
        #[allow(unsafe_code)]
        unsafe {
            cell_popcounts_popcnt(bits, span, out)
        }
    }

    /// The generic body compiled with hardware `popcnt` (baseline x86_64 has none, so
    /// `count_ones` would otherwise be a dozen bit operations).
    ///
    /// # Safety
    /// The CPU must have POPCNT and BMI2. Slices are only indexed with bounds checks or
    /// within the windows `fits` has bounded.
    #[allow(unsafe_code)]
    #[target_feature(enable = "popcnt,bmi2")]
    unsafe fn cell_popcounts_popcnt(bits: &[u64], span: CellSpan, out: &mut [u32]) {
        // A hue row has the same layout as a binary row: `len - 1` words plus a spare.
        if bits.is_empty() || !fits(span, bits.len() - 1, bits.len()) {
            return kernels::cell_popcounts_generic(bits, span, out);
        }
        for (c, o) in out.iter_mut().enumerate().take(span.cols) {
            // SAFETY: `fits` checked that every cell's 8-byte window is inside the row.
            *o = chunk(bits, c * span.stride, span.block).count_ones();
        }
    }

    fn clean_cells(
        rows: CleanRows<'_>,
        span: CellSpan,
        clean_h: &mut [u64],
        clean_v: &mut [u64],
        out: &mut [CellRow],
    ) {
        // SAFETY: as `cell_popcounts`.
        #[allow(unsafe_code)]
        unsafe {
            clean_cells_popcnt(rows, span, clean_h, clean_v, out)
        }
    }

    /// # Safety
    /// The CPU must have POPCNT, AVX2 and BMI2. Rows that `fits` does not bound go to the
    /// generic kernel.
    #[allow(unsafe_code)]
    #[target_feature(enable = "popcnt,avx2,bmi2")]
    unsafe fn clean_cells_popcnt(
        rows: CleanRows<'_>,
        span: CellSpan,
        clean_h: &mut [u64],
        clean_v: &mut [u64],
        out: &mut [CellRow],
    ) {
        if span.block > 32 || !fits(span, rows.words, clean_h.len().min(clean_v.len())) {
            return kernels::clean_cells_generic(rows, span, clean_h, clean_v, out);
        }
        kernels::clean_bits(rows.up_h, rows.cur_h, rows.dn_h, clean_h, rows.words);
        kernels::clean_bits(rows.up_v, rows.cur_v, rows.dn_v, clean_v, rows.words);
        let m = kernels::POS_MASK;
        for (c, o) in out.iter_mut().enumerate().take(span.cols) {
            let start = c * span.stride;
            // SAFETY: `fits` checked that every cell's 8-byte window is inside both rows.
            let a = chunk(clean_h, start, span.block);
            let b = chunk(clean_v, start, span.block);
            let u = a | b;
            let m10 = (u & m[0]).count_ones()
                + ((u & m[1]).count_ones() << 1)
                + ((u & m[2]).count_ones() << 2)
                + ((u & m[3]).count_ones() << 3)
                + ((u & m[4]).count_ones() << 4);
            *o = CellRow {
                area_h: a.count_ones(),
                area_v: b.count_ones(),
                m00: u.count_ones(),
                m10: m10 as u64,
            };
        }
    }

    /// Whether every cell's bits can be read as one unaligned 8-byte window (cells of at
    /// most 57 px; `words` words of row plus the spare word).
    fn fits(span: CellSpan, words: usize, len: usize) -> bool {
        span.cols >= 1
            && span.block <= 57
            && (span.cols - 1) * span.stride + span.block <= 64 * words
            && len > words
    }

    /// `len` (<= 57) bits of a packed row from bit `start`, read as one unaligned little-endian
    /// 8-byte window starting at byte `start / 8`.
    ///
    /// # Safety
    /// `start / 8 + 8 <= 8 * bits.len()` (guaranteed by [`fits`] for every cell).
    #[allow(unsafe_code)]
    #[inline(always)]
    unsafe fn chunk(bits: &[u64], start: usize, len: usize) -> u64 {
        let p = (bits.as_ptr() as *const u8).add(start >> 3) as *const u64;
        let v = u64::from_le(p.read_unaligned()) >> (start & 7);
        v & ((1u64 << len) - 1)
    }

    #[allow(clippy::needless_range_loop)]
    /// Byte-shuffle masks that gather channel `ch` of 16 RGB pixels from three 16-byte loads.
    fn deinterleave_masks(ch: usize) -> [[i8; 16]; 3] {
        let mut m = [[-128i8; 16]; 3];
        for i in 0..16 {
            let byte = 3 * i + ch;
            m[byte / 16][i] = (byte % 16) as i8;
        }
        m
    }

    fn intensity_hue(rgb: &[u8], table: &HueTable, s: &mut [u16], hue: &mut [u64]) {
        let w = rgb.len() / 3;
        assert!(s.len() >= w && hue.len() * 64 >= w);
        // SAFETY: this kernel set is only handed out after `is_x86_feature_detected!("avx2")`
        // (see `available`); the slice lengths the function relies on are asserted above.
        #[allow(unsafe_code)]
        unsafe {
            intensity_hue_avx2(rgb, table, s, hue)
        }
    }

    /// Byte-shuffle masks that turn 4 RGB pixels (12 bytes at offset `o` of a 128-bit lane)
    /// into the u16 pairs `(R_j, G_j)` (`pairs_rg`) and `(G_j, B_j)` (`pairs_gb`).
    fn pair_masks(o: usize) -> ([i8; 16], [i8; 16]) {
        let (mut rg, mut gb) = ([-128i8; 16], [-128i8; 16]);
        for j in 0..4 {
            rg[4 * j] = (o + 3 * j) as i8;
            rg[4 * j + 2] = (o + 3 * j + 1) as i8;
            gb[4 * j] = (o + 3 * j + 1) as i8;
            gb[4 * j + 2] = (o + 3 * j + 2) as i8;
        }
        (rg, gb)
    }

    /// 32 pixels per step for a narrow sector with no explicit grey mask (the thesis
    /// window): each 128-bit lane takes 4 pixels and one byte shuffle each builds the u16
    /// pairs `(R,G)` and `(G,B)`; their difference is `(R−G, G−B)`, exactly the operand
    /// layout of `madd`, so `L = p·(R−G) + q·(G−B)` comes out per pixel in 32-bit lanes with
    /// no further shuffling, and `S = (R+G) + B` from a `madd` by ones and a shift. Lanes are
    /// loaded so that the 32→16→8-bit packs land in pixel order (one `vpermq` at the end).
    ///
    /// # Safety
    /// The CPU must have AVX2, and `s.len() >= w`, `hue.len() * 64 >= w` for `w = rgb.len() / 3`
    /// (what `intensity_hue` asserts).
    #[allow(unsafe_code)]
    #[target_feature(enable = "avx2")]
    unsafe fn intensity_hue_pairs(
        rgb: &[u8],
        table: &HueTable,
        sc: HueSector,
        s: &mut [u16],
        hue: &mut [u64],
    ) {
        let w = rgb.len() / 3;
        hue.fill(0);
        let m = |lo: &[i8; 16], hi: &[i8; 16]| {
            _mm256_loadu2_m128i(hi.as_ptr() as *const __m128i, lo.as_ptr() as *const __m128i)
        };
        let (rg0, gb0) = pair_masks(0);
        let (rg4, gb4) = pair_masks(4);
        // X0's low lane is loaded at the chunk start (offset 0); every other lane 4 bytes
        // before its first pixel, so no load reaches past the chunk's 96 bytes.
        let (mrg_a, mgb_a) = (m(&rg0, &rg4), m(&gb0, &gb4));
        let (mrg_b, mgb_b) = (m(&rg4, &rg4), m(&gb4, &gb4));
        let pair =
            |p: i32, q: i32| _mm256_set1_epi32(((q as u32) << 16 | (p as u32 & 0xFFFF)) as i32);
        let pq1 = pair(sc.p1, sc.q1);
        let pq2 = pair(sc.p2, sc.q2);
        let t1 = _mm256_set1_epi32(if sc.strict1 { 0 } else { -1 });
        let t2 = _mm256_set1_epi32(if sc.strict2 { 0 } else { -1 });
        let ones = _mm256_set1_epi16(1);
        let convex = sc.convex;
        let mut acc = 0u64;
        let mut x = 0usize;
        while x + 32 <= w {
            // SAFETY (pointer reads/writes below): bytes 3x .. 3x+96 <= 3w of `rgb` (the
            // lane offsets are 0, 8, 20, 32, 44, 56, 68, 80, each + 16 <= 96) and elements
            // x .. x+32 <= w of `s`.
            let p = rgb.as_ptr().add(3 * x);
            let ld = |lo: usize, hi: usize| {
                _mm256_loadu2_m128i(p.add(hi) as *const __m128i, p.add(lo) as *const __m128i)
            };
            // Pixels (0-3 | 8-11), (4-7 | 12-15), (16-19 | 24-27), (20-23 | 28-31).
            let xs = [ld(0, 20), ld(8, 32), ld(44, 68), ld(56, 80)];
            let mut sums = [_mm256_setzero_si256(); 4];
            let mut ins = [_mm256_setzero_si256(); 4];
            for i in 0..4 {
                let (mrg, mgb) = if i == 0 {
                    (mrg_a, mgb_a)
                } else {
                    (mrg_b, mgb_b)
                };
                let a = _mm256_shuffle_epi8(xs[i], mrg);
                let b = _mm256_shuffle_epi8(xs[i], mgb);
                let d = _mm256_sub_epi16(a, b);
                sums[i] = _mm256_add_epi32(_mm256_madd_epi16(a, ones), _mm256_srli_epi32(b, 16));
                let in1 = _mm256_cmpgt_epi32(_mm256_madd_epi16(d, pq1), t1);
                let in2 = _mm256_cmpgt_epi32(_mm256_madd_epi16(d, pq2), t2);
                ins[i] = if convex {
                    _mm256_and_si256(in1, in2)
                } else {
                    _mm256_or_si256(in1, in2)
                };
            }
            let sp = s.as_mut_ptr().add(x) as *mut __m256i;
            _mm256_storeu_si256(sp, _mm256_packus_epi32(sums[0], sums[1]));
            _mm256_storeu_si256(sp.add(1), _mm256_packus_epi32(sums[2], sums[3]));
            let m8 = _mm256_packs_epi16(
                _mm256_packs_epi32(ins[0], ins[1]),
                _mm256_packs_epi32(ins[2], ins[3]),
            );
            let bits = _mm256_movemask_epi8(_mm256_permute4x64_epi64(m8, 0b11_01_10_00)) as u32;
            acc |= (bits as u64) << (x % 64);
            if x % 64 == 32 {
                hue[x / 64] = acc;
                acc = 0;
            }
            x += 32;
        }
        if x % 64 == 32 {
            hue[x / 64] = acc;
        }
        for x in x..w {
            let (r, g, b) = (rgb[3 * x], rgb[3 * x + 1], rgb[3 * x + 2]);
            s[x] = r as u16 + g as u16 + b as u16;
            hue[x / 64] |= hue_bit(&table.bits, r, g, b) << (x % 64);
        }
    }

    /// # Safety
    /// As [`intensity_hue_pairs`]: AVX2, and the lengths `intensity_hue` asserts.
    #[allow(unsafe_code)]
    #[target_feature(enable = "avx2")]
    unsafe fn intensity_hue_avx2(rgb: &[u8], table: &HueTable, s: &mut [u16], hue: &mut [u64]) {
        let w = rgb.len() / 3;
        if let Some(sc) = table.sector {
            let narrow = [sc.p1, sc.q1, sc.p2, sc.q2]
                .iter()
                .all(|v| (i16::MIN as i32..=i16::MAX as i32).contains(v));
            let need_grey_mask =
                !(sc.grey_tolerance == 0 && sc.convex && (sc.strict1 || sc.strict2));
            if narrow && !need_grey_mask {
                return intensity_hue_pairs(rgb, table, sc, s, hue);
            }
        }
        hue.fill(0);
        let load_mask = |m: &[i8; 16]| _mm_loadu_si128(m.as_ptr() as *const __m128i);
        let [r0, r1, r2] = deinterleave_masks(0).map(|m| load_mask(&m));
        let [g0, g1, g2] = deinterleave_masks(1).map(|m| load_mask(&m));
        let [b0, b1, b2] = deinterleave_masks(2).map(|m| load_mask(&m));
        let sector = table.sector;
        let narrow = sector
            .map(|sc| {
                [sc.p1, sc.q1, sc.p2, sc.q2]
                    .iter()
                    .all(|v| (i16::MIN as i32..=i16::MAX as i32).contains(v))
            })
            .unwrap_or(false);
        let (pq1_hi, pq1_lo, pq2_hi, pq2_lo, t1, t2) = match sector {
            Some(sc) => {
                // L = p·d1 + q·d2 = ((p_hi·d1 + q_hi·d2) << 15) + (p_lo·d1 + q_lo·d2), every
                // part a 16-bit madd; p_lo, q_lo in [-2^14, 2^14] so they fit i16.
                let split = |v: i32| {
                    let hi = (v + (1 << 14)) >> 15;
                    (hi, v - (hi << 15))
                };
                let pair = |p: i32, q: i32| {
                    _mm256_set1_epi32(((q as u32) << 16 | (p as u32 & 0xFFFF)) as i32)
                };
                let split = |v: i32| if narrow { (0, v) } else { split(v) };
                let (p1h, p1l) = split(sc.p1);
                let (q1h, q1l) = split(sc.q1);
                let (p2h, p2l) = split(sc.p2);
                let (q2h, q2l) = split(sc.q2);
                (
                    pair(p1h, q1h),
                    pair(p1l, q1l),
                    pair(p2h, q2h),
                    pair(p2l, q2l),
                    _mm256_set1_epi32(if sc.strict1 { 0 } else { -1 }),
                    _mm256_set1_epi32(if sc.strict2 { 0 } else { -1 }),
                )
            }
            None => {
                let z = _mm256_setzero_si256();
                (z, z, z, z, z, z)
            }
        };
        let convex = sector.map(|s| s.convex).unwrap_or(true);
        // With no grey tolerance a grey pixel is d1 = d2 = 0, so L1 = L2 = 0; a convex sector
        // with a strict test already rejects it and the explicit grey mask can be skipped.
        let need_grey_mask = sector
            .map(|s| !(s.grey_tolerance == 0 && s.convex && (s.strict1 || s.strict2)))
            .unwrap_or(true);
        let tol = _mm256_set1_epi16(sector.map(|s| s.grey_tolerance).unwrap_or(0) as i16);
        let chunks = w / 16;
        let mut acc = 0u64;
        for c in 0..chunks {
            // SAFETY (pointer reads/writes below): chunk c covers bytes 48c..48c+48 <= 3w of
            // `rgb` and elements 16c..16c+16 <= w of `s`.
            let p = rgb.as_ptr().add(48 * c);
            let a = _mm_loadu_si128(p as *const __m128i);
            let b = _mm_loadu_si128(p.add(16) as *const __m128i);
            let cc = _mm_loadu_si128(p.add(32) as *const __m128i);
            let gather = |m0, m1, m2| {
                _mm_or_si128(
                    _mm_or_si128(_mm_shuffle_epi8(a, m0), _mm_shuffle_epi8(b, m1)),
                    _mm_shuffle_epi8(cc, m2),
                )
            };
            let r = _mm256_cvtepu8_epi16(gather(r0, r1, r2));
            let g = _mm256_cvtepu8_epi16(gather(g0, g1, g2));
            let bl = _mm256_cvtepu8_epi16(gather(b0, b1, b2));
            let sum = _mm256_add_epi16(_mm256_add_epi16(r, g), bl);
            _mm256_storeu_si256(s.as_mut_ptr().add(16 * c) as *mut __m256i, sum);
            let bits16: u64 = if sector.is_some() {
                let d1 = _mm256_sub_epi16(r, g);
                let d2 = _mm256_sub_epi16(g, bl);
                let defined = if need_grey_mask {
                    let d3 = _mm256_add_epi16(d1, d2);
                    let spread = _mm256_max_epi16(
                        _mm256_max_epi16(_mm256_abs_epi16(d1), _mm256_abs_epi16(d2)),
                        _mm256_abs_epi16(d3),
                    );
                    _mm256_cmpgt_epi16(spread, tol)
                } else {
                    _mm256_set1_epi16(-1)
                };
                let half = |v: __m256i, def: __m256i| {
                    let (l1, l2) = if narrow {
                        (_mm256_madd_epi16(v, pq1_lo), _mm256_madd_epi16(v, pq2_lo))
                    } else {
                        (
                            _mm256_add_epi32(
                                _mm256_slli_epi32(_mm256_madd_epi16(v, pq1_hi), 15),
                                _mm256_madd_epi16(v, pq1_lo),
                            ),
                            _mm256_add_epi32(
                                _mm256_slli_epi32(_mm256_madd_epi16(v, pq2_hi), 15),
                                _mm256_madd_epi16(v, pq2_lo),
                            ),
                        )
                    };
                    let in1 = _mm256_cmpgt_epi32(l1, t1);
                    let in2 = _mm256_cmpgt_epi32(l2, t2);
                    let inside = if convex {
                        _mm256_and_si256(in1, in2)
                    } else {
                        _mm256_or_si256(in1, in2)
                    };
                    let inside = if need_grey_mask {
                        _mm256_and_si256(inside, def)
                    } else {
                        inside
                    };
                    _mm256_movemask_ps(_mm256_castsi256_ps(inside)) as u64
                };
                // unpack{lo,hi} interleave (d1,d2) pairs within 128-bit lanes; with the 64-bit
                // quarters first reordered to (0,2,1,3), lo holds pixels 0-7 and hi 8-15 in
                // order, so the two 8-bit masks just concatenate.
                let q = |v: __m256i| _mm256_permute4x64_epi64(v, 0b11_01_10_00);
                let (d1, d2) = (q(d1), q(d2));
                let defined = if need_grey_mask { q(defined) } else { defined };
                let (def_lo, def_hi) = if need_grey_mask {
                    (
                        _mm256_unpacklo_epi16(defined, defined),
                        _mm256_unpackhi_epi16(defined, defined),
                    )
                } else {
                    (defined, defined)
                };
                let lo = half(_mm256_unpacklo_epi16(d1, d2), def_lo);
                let hi = half(_mm256_unpackhi_epi16(d1, d2), def_hi);
                lo | (hi << 8)
            } else {
                let mut v = 0u64;
                for i in 0..16 {
                    let x = 16 * c + i;
                    v |= hue_bit(&table.bits, rgb[3 * x], rgb[3 * x + 1], rgb[3 * x + 2]) << i;
                }
                v
            };
            // Whole 64-bit words are assembled in a register and stored once.
            acc |= bits16 << ((16 * c) % 64);
            if (16 * c) % 64 == 48 {
                hue[(16 * c) / 64] = acc;
                acc = 0;
            }
        }
        if !chunks.is_multiple_of(4) {
            hue[(16 * chunks) / 64] = acc;
        }
        for x in 16 * chunks..w {
            let (r, g, b) = (rgb[3 * x], rgb[3 * x + 1], rgb[3 * x + 2]);
            s[x] = r as u16 + g as u16 + b as u16;
            hue[x / 64] |= hue_bit(&table.bits, r, g, b) << (x % 64);
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn gradient(
        w: usize,
        up: &[u16],
        mid: &[u16],
        down: &[u16],
        t: i16,
        bh: &mut [u64],
        bv: &mut [u64],
    ) {
        assert!(up.len() >= w && mid.len() >= w && down.len() >= w);
        assert!(bh.len() * 64 >= w + 64 && bv.len() * 64 >= w + 64);
        // SAFETY: only handed out after the AVX2 probe; lengths asserted above (the bit rows
        // have one spare word, which the 16-bit spill into the next word may touch).
        #[allow(unsafe_code)]
        unsafe {
            gradient_avx2(w, up, mid, down, t, bh, bv)
        }
    }

    /// One pixel with border replicate (first pixel and tail), as the scalar kernel.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn pixel(
        x: usize,
        w: usize,
        up: &[u16],
        mid: &[u16],
        down: &[u16],
        t: i16,
        bh: &mut [u64],
        bv: &mut [u64],
    ) {
        let xl = x.saturating_sub(1);
        let xr = if x + 1 < w { x + 1 } else { w - 1 };
        let csl = up[xl] + mid[xl] + down[xl];
        let csr = up[xr] + mid[xr] + down[xr];
        let a = csr as i16 - csl as i16;
        let b = (down[xl] + down[x] + down[xr]) as i16 - (up[xl] + up[x] + up[xr]) as i16;
        bh[x / 64] |= ((a.abs() > t) as u64) << (x % 64);
        bv[x / 64] |= ((b.abs() > t) as u64) << (x % 64);
    }

    #[inline]
    fn or16(row: &mut [u64], x: usize, bits: u64) {
        let (word, off) = (x / 64, x % 64);
        row[word] |= bits << off;
        if off > 48 {
            row[word + 1] |= bits >> (64 - off);
        }
    }

    /// # Safety
    /// The CPU must have AVX2; `up`, `mid` and `down` hold at least `w` values and `bh`, `bv`
    /// at least `w + 64` bits (one spare word), as `gradient` asserts.
    #[allow(unsafe_code, clippy::too_many_arguments)]
    #[target_feature(enable = "avx2")]
    unsafe fn gradient_avx2(
        w: usize,
        up: &[u16],
        mid: &[u16],
        down: &[u16],
        t: i16,
        bh: &mut [u64],
        bv: &mut [u64],
    ) {
        bh.fill(0);
        bv.fill(0);
        pixel(0, w, up, mid, down, t, bh, bv);
        let tv = _mm256_set1_epi16(t);
        let ld = |r: &[u16], o: usize| _mm256_loadu_si256(r.as_ptr().add(o) as *const __m256i);
        // SAFETY (loads below): lanes x-1 ..= x+16 < w of each row, for x + 17 <= w.
        let masks = |x: usize| {
            let (ul, ml, dl) = (ld(up, x - 1), ld(mid, x - 1), ld(down, x - 1));
            let (ur, mr, dr) = (ld(up, x + 1), ld(mid, x + 1), ld(down, x + 1));
            let (uc, dc) = (ld(up, x), ld(down, x));
            let csl = _mm256_add_epi16(_mm256_add_epi16(ul, ml), dl);
            let csr = _mm256_add_epi16(_mm256_add_epi16(ur, mr), dr);
            let a = _mm256_sub_epi16(csr, csl);
            let b = _mm256_sub_epi16(
                _mm256_add_epi16(_mm256_add_epi16(dl, dc), dr),
                _mm256_add_epi16(_mm256_add_epi16(ul, uc), ur),
            );
            (
                _mm256_cmpgt_epi16(_mm256_abs_epi16(a), tv),
                _mm256_cmpgt_epi16(_mm256_abs_epi16(b), tv),
            )
        };
        let step = |x: usize, bh: &mut [u64], bv: &mut [u64]| {
            let (mh, mv) = masks(x);
            // packs: bytes 0-7 h[0..8], 8-15 v[0..8], 16-23 h[8..16], 24-31 v[8..16].
            let m = _mm256_movemask_epi8(_mm256_packs_epi16(mh, mv)) as u32 as u64;
            or16(bh, x, (m & 0xFF) | ((m >> 8) & 0xFF00));
            or16(bv, x, ((m >> 8) & 0xFF) | ((m >> 16) & 0xFF00));
        };
        // 32 pixels' masks packed to bytes in pixel order (`packs` interleaves the 128-bit
        // lanes of its two inputs; `vpermq` puts the quarters back in order).
        let bits32 = |h0: __m256i, h1: __m256i| {
            let p = _mm256_permute4x64_epi64(_mm256_packs_epi16(h0, h1), 0b11_01_10_00);
            _mm256_movemask_epi8(p) as u32 as u64
        };
        // Main loop: pixels x .. x+64 with x = 64k + 1, assembled in registers; word k holds
        // pixel 64k (the previous group's last bit, `carry`) and the group's first 63 bits.
        let (mut carry_h, mut carry_v) = (bh[0] & 1, bv[0] & 1);
        let mut x = 1;
        while x + 65 <= w {
            let (h0, v0) = masks(x);
            let (h1, v1) = masks(x + 16);
            let (h2, v2) = masks(x + 32);
            let (h3, v3) = masks(x + 48);
            let h = bits32(h0, h1) | (bits32(h2, h3) << 32);
            let v = bits32(v0, v1) | (bits32(v2, v3) << 32);
            let k = x / 64;
            bh[k] = carry_h | (h << 1);
            bv[k] = carry_v | (v << 1);
            carry_h = h >> 63;
            carry_v = v >> 63;
            x += 64;
        }
        bh[x / 64] = carry_h;
        bv[x / 64] = carry_v;
        while x + 17 <= w {
            step(x, bh, bv);
            x += 16;
        }
        // The tail as one more (overlapping) vector: OR-ing equal bits again is harmless.
        if x + 1 < w && w >= 18 {
            step(w - 17, bh, bv);
            x = w - 1;
        }
        while x < w {
            pixel(x, w, up, mid, down, t, bh, bv);
            x += 1;
        }
    }
}

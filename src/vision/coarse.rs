//! Coarse colour context of a block (issue 7): the frame shrunk 16× and normalised per
//! channel, and a 6×6 patch of it at each block's centre (coarse offsets −3..=+2) as
//! [`PATCH_LEN`] features.
//!
//! The block statistics see only a block's own 31×31 pixels and their 8 neighbours' means;
//! grassd's trees and an independent LightGBM screen both plateau there (about 0.70 pooled
//! out-of-fold obstacle recall at 95 % grass recall on ycor-dev). Raw, frame-normalised colour
//! of the ~96×96 pixels about the block at 1/16 resolution is the one cheap input that moved it:
//! +0.016 out of fold in the screen (`examples/feature_screen.py --only patch`), the trees
//! choose which of the patch's pixels matter. A trail, a tree trunk or a patch of sky next to a
//! block looks the same at this scale in any frame, wherever the block is.
//!
//! # Shape
//! - Coarse pixel (cx, cy) is the mean R, G, B of the sampled pixels (every `subsample`-th in x
//!   and y, as the block features) in `[16cx, 16cx+16) × [16cy, 16cy+16)`, clipped to the image;
//!   the coarse image is `ceil(w/16) × ceil(h/16)`.
//! - Normalised per channel over the whole coarse image (the whole frame, unlike the block
//!   features' frame means, which cover only the grid's region): `(mean − frame mean) / (frame std + 1)` (0..255
//!   units; the +1 keeps a flat frame finite). A coarse pixel with no sampled pixel (a sliver of
//!   an edge tile at a large subsample) reads as the frame mean, 0.
//! - Patch of a block centred at pixel (x, y): coarse pixels `(x/16 − 3 + dx, y/16 − 3 + dy)` for
//!   dx, dy in 0..6, clamped to the coarse image (the border replicated); feature
//!   `(dy·6 + dx)·3 + channel`.
//!
//! One pass over every `subsample`-th pixel in x and y, then a gather: the whole vision step
//! with the default model went from a median of 0.55-0.56 ms to 0.62-0.63 ms per 640×480 frame
//! (`grassd bench vision --frames 3000 --model …`, interleaved runs).

use crate::frame::RgbView;

/// Downscale factor of the coarse image.
pub const SCALE: usize = 16;
/// Side of the patch around a block, in coarse pixels.
pub const SIDE: usize = 6;
/// Features per block: SIDE² pixels × R, G, B.
pub const PATCH_LEN: usize = SIDE * SIDE * 3;

/// Name of patch feature `k` (0..[`PATCH_LEN`]): `patch_<dy>_<dx>_<r|g|b>`.
pub fn patch_name(k: usize) -> String {
    let (pixel, ch) = (k / 3, k % 3);
    format!(
        "patch_{}_{}_{}",
        pixel / SIDE,
        pixel % SIDE,
        ["r", "g", "b"][ch]
    )
}

/// The normalised coarse image of one frame size; owns its buffers.
#[derive(Clone, Debug)]
pub struct CoarseImage {
    width: usize,
    height: usize,
    /// Per coarse pixel: R, G, B sums.
    sums: Vec<u32>,
    counts: Vec<u32>,
    /// Per coarse pixel: normalised R, G, B.
    norm: Vec<f32>,
}

impl CoarseImage {
    /// Buffers for `width`×`height` frames (both ≥ 1).
    pub fn new(width: usize, height: usize) -> Self {
        let (w, h) = (width.div_ceil(SCALE).max(1), height.div_ceil(SCALE).max(1));
        Self {
            width: w,
            height: h,
            sums: vec![0; w * h * 3],
            counts: vec![0; w * h],
            norm: vec![0.0; w * h * 3],
        }
    }

    /// Coarse image size (width, height).
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Builds the normalised coarse image of `img`, sampling every `subsample`-th pixel (≥ 1).
    /// Allocates nothing. `img` must be the size given to [`new`](Self::new).
    pub fn build(&mut self, img: RgbView<'_>, subsample: usize) {
        debug_assert_eq!(
            (self.width, self.height),
            (
                img.width.div_ceil(SCALE).max(1),
                img.height.div_ceil(SCALE).max(1)
            ),
            "CoarseImage built for another frame size"
        );
        let sub = subsample.max(1);
        self.sums.fill(0);
        self.counts.fill(0);
        for y in (0..img.height).step_by(sub) {
            let row = &img.data[y * img.width * 3..][..img.width * 3];
            let base = (y / SCALE).min(self.height - 1) * self.width;
            // A coarse pixel's sampled pixels of this row are summed in registers and added
            // once: adding each to memory chained every add on the one before it.
            let mut x = 0;
            while x < img.width {
                let cx = (x / SCALE).min(self.width - 1);
                let end = if cx + 1 == self.width {
                    img.width
                } else {
                    (cx + 1) * SCALE
                };
                let (mut r, mut g, mut b, mut n) = (0u32, 0u32, 0u32, 0u32);
                while x < end {
                    r += row[x * 3] as u32;
                    g += row[x * 3 + 1] as u32;
                    b += row[x * 3 + 2] as u32;
                    n += 1;
                    x += sub;
                }
                let c = base + cx;
                self.sums[c * 3] += r;
                self.sums[c * 3 + 1] += g;
                self.sums[c * 3 + 2] += b;
                self.counts[c] += n;
            }
        }
        let mut acc = [0f64; 3];
        let mut acc2 = [0f64; 3];
        let mut n = 0f64;
        for (c, &count) in self.counts.iter().enumerate() {
            if count == 0 {
                continue;
            }
            for ch in 0..3 {
                let m = self.sums[c * 3 + ch] as f64 / count as f64;
                self.norm[c * 3 + ch] = m as f32;
                acc[ch] += m;
                acc2[ch] += m * m;
            }
            n += 1.0;
        }
        let n = n.max(1.0);
        let mut mean = [0f32; 3];
        let mut scale = [0f32; 3];
        for ch in 0..3 {
            let m = acc[ch] / n;
            mean[ch] = m as f32;
            scale[ch] = (1.0 / ((acc2[ch] / n - m * m).max(0.0).sqrt() + 1.0)) as f32;
        }
        for (c, &count) in self.counts.iter().enumerate() {
            for ch in 0..3 {
                let v = &mut self.norm[c * 3 + ch];
                *v = if count == 0 {
                    0.0
                } else {
                    (*v - mean[ch]) * scale[ch]
                };
            }
        }
    }

    /// Writes the [`PATCH_LEN`] patch features around pixel (`x`, `y`) into `out`.
    pub fn patch(&self, x: usize, y: usize, out: &mut [f32]) {
        let (cx, cy) = ((x / SCALE) as isize, (y / SCALE) as isize);
        let half = (SIDE / 2) as isize;
        for dy in 0..SIDE {
            let py = (cy - half + dy as isize).clamp(0, self.height as isize - 1) as usize;
            for dx in 0..SIDE {
                let px = (cx - half + dx as isize).clamp(0, self.width as isize - 1) as usize;
                let src = &self.norm[(py * self.width + px) * 3..][..3];
                out[(dy * SIDE + dx) * 3..][..3].copy_from_slice(src);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::RgbImage;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// `build`'s sums and counts, added per coarse pixel and row, equal each sampled
        /// pixel added on its own, for any size (partial edge tiles) and subsample.
        #[test]
        fn coarse_sums_equal_the_per_pixel_sums(
            w in 1usize..80, h in 1usize..40, sub in 1usize..9, seed in any::<u64>(),
        ) {
            let mut state = seed | 1;
            let mut img = RgbImage::new(w, h);
            for v in img.data.iter_mut() {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                *v = (state >> 24) as u8;
            }
            let mut c = CoarseImage::new(w, h);
            c.build(img.view(), sub);
            let (cw, ch) = c.size();
            let mut sums = vec![0u32; cw * ch * 3];
            let mut counts = vec![0u32; cw * ch];
            for y in (0..h).step_by(sub) {
                for x in (0..w).step_by(sub) {
                    let cell = (y / SCALE).min(ch - 1) * cw + (x / SCALE).min(cw - 1);
                    for k in 0..3 {
                        sums[cell * 3 + k] += img.data[(y * w + x) * 3 + k] as u32;
                    }
                    counts[cell] += 1;
                }
            }
            prop_assert_eq!(&c.sums, &sums);
            prop_assert_eq!(&c.counts, &counts);
        }
    }

    #[test]
    fn a_two_tone_frame_gives_hand_computed_normalised_patch_values() {
        // 32x16: left coarse pixel R=100, right R=200 (G=B=0). Channel R over the 2 coarse
        // pixels: mean 150, std 50 -> (100-150)/51 and (200-150)/51. G, B: flat -> 0.
        let mut img = RgbImage::new(32, 16);
        for y in 0..16 {
            for x in 0..32 {
                img.put_pixel(x, y, [if x < 16 { 100 } else { 200 }, 0, 0]);
            }
        }
        let mut c = CoarseImage::new(32, 16);
        assert_eq!(c.size(), (2, 1));
        c.build(img.view(), 1);
        let mut out = vec![9.0; PATCH_LEN];
        // Centre (8, 8) -> coarse (0, 0); patch columns 0..6 map to coarse x -3..3 clamped:
        // dx 0..=3 -> left (x <= 0), dx 4, 5 -> right.
        c.patch(8, 8, &mut out);
        let left = -50.0 / 51.0;
        let right = 50.0 / 51.0;
        for dy in 0..SIDE {
            for dx in 0..SIDE {
                let k = (dy * SIDE + dx) * 3;
                let want = if dx <= 3 { left } else { right };
                assert!((out[k] - want).abs() < 1e-6, "dy {dy} dx {dx}: {}", out[k]);
                assert_eq!(out[k + 1], 0.0);
                assert_eq!(out[k + 2], 0.0);
            }
        }
        // Centre (24, 8) -> coarse (1, 0): dx 0..=2 -> left, 3.. -> right.
        c.patch(24, 8, &mut out);
        assert!((out[2 * 3] - left).abs() < 1e-6);
        assert!((out[3 * 3] - right).abs() < 1e-6);
        assert_eq!(patch_name(3 * 3 + 1), "patch_0_3_g");
    }

    #[test]
    fn subsampling_and_partial_edge_tiles_stay_finite() {
        // 17 wide: the second coarse column is one pixel (x = 16), which subsample 5 misses
        // (x = 0, 5, 10, 15): it reads as the frame mean, 0.
        let mut img = RgbImage::new(17, 3);
        for y in 0..3 {
            for x in 0..17 {
                img.put_pixel(x, y, [x as u8 * 10, 50, 200]);
            }
        }
        let mut c = CoarseImage::new(17, 3);
        assert_eq!(c.size(), (2, 1));
        c.build(img.view(), 5);
        let mut out = vec![1.0; PATCH_LEN];
        c.patch(16, 1, &mut out);
        assert!(out.iter().all(|v| v.is_finite()));
        // Only one coarse pixel had samples: it is the frame mean, so everything is 0.
        assert!(out.iter().all(|&v| v == 0.0), "{out:?}");
    }
}

//! Row kernels of the production [`Segmenter`](super::Segmenter): the per-pixel work
//! (intensity, hue lookup, Prewitt, threshold, bit packing). This file holds the scalar
//! versions and the dispatcher; SIMD versions live in [`super::fast`] and must produce the
//! same integers (proved by `vision::tests` proptests that run every available kernel set).
//!
//! A kernel set is a table of plain function pointers chosen once per [`Segmenter`]; the
//! indirect call happens once per row, not per pixel.
//!
//! [`Segmenter`]: super::Segmenter

use std::fmt;

/// Extra elements at the end of every row buffer so vector kernels can touch whole vectors.
pub const PAD: usize = 32;

/// `S = R+G+B` per pixel into `s`, hue-window bits into `hue` (bits past the row are zero).
pub type IntensityHueFn = fn(rgb: &[u8], lut: &[u64], s: &mut [u16], hue: &mut [u64]);

/// Signed Prewitt `Gx`, `Gy` of the middle of three S rows (border replicate) into `gx`, `gy`,
/// and `|G| > t` packed into `bh`, `bv` (bits past the row are zero).
pub type GradientFn = fn(
    width: usize,
    up: &[u16],
    mid: &[u16],
    down: &[u16],
    t: i16,
    gx: &mut [i16],
    gy: &mut [i16],
    bh: &mut [u64],
    bv: &mut [u64],
);

/// Σ of a slice of i16 (a cell's span of a Prewitt row).
pub type SumFn = fn(&[i16]) -> i32;

/// One consistent set of row kernels.
#[derive(Clone, Copy)]
pub struct Kernels {
    pub name: &'static str,
    pub intensity_hue: IntensityHueFn,
    pub gradient: GradientFn,
    pub sum_i16: SumFn,
}

impl fmt::Debug for Kernels {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Kernels({})", self.name)
    }
}

/// The portable scalar kernels.
pub fn scalar() -> Kernels {
    Kernels {
        name: "scalar",
        intensity_hue: intensity_hue_scalar,
        gradient: gradient_scalar,
        sum_i16: sum_i16_scalar,
    }
}

/// Every kernel set this CPU can run, scalar first (for tests and benches).
pub fn available() -> Vec<Kernels> {
    let mut v = vec![scalar()];
    v.extend(super::fast::available());
    v
}

/// The fastest kernel set this CPU can run (probed once).
pub fn detect() -> Kernels {
    super::fast::best().unwrap_or_else(scalar)
}

#[inline]
pub(crate) fn hue_bit(lut: &[u64], r: u8, g: u8, b: u8) -> u64 {
    let idx = ((r as usize + 255 - g as usize) << 9) | (g as usize + 255 - b as usize);
    (lut[idx >> 6] >> (idx & 63)) & 1
}

fn intensity_hue_scalar(rgb: &[u8], lut: &[u64], s: &mut [u16], hue: &mut [u64]) {
    let w = rgb.len() / 3;
    for (word, chunk) in hue.iter_mut().zip(0..) {
        let start = chunk * 64;
        let mut bits = 0u64;
        if start < w {
            let end = (start + 64).min(w);
            for x in start..end {
                let (r, g, b) = (rgb[3 * x], rgb[3 * x + 1], rgb[3 * x + 2]);
                s[x] = r as u16 + g as u16 + b as u16;
                bits |= hue_bit(lut, r, g, b) << (x - start);
            }
        }
        *word = bits;
    }
}

#[allow(clippy::too_many_arguments)]
fn gradient_scalar(
    w: usize,
    up: &[u16],
    mid: &[u16],
    down: &[u16],
    t: i16,
    gx: &mut [i16],
    gy: &mut [i16],
    bh: &mut [u64],
    bv: &mut [u64],
) {
    for x in 0..w {
        let xl = x.saturating_sub(1);
        let xr = if x + 1 < w { x + 1 } else { w - 1 };
        let csl = up[xl] + mid[xl] + down[xl];
        let csr = up[xr] + mid[xr] + down[xr];
        gx[x] = csr as i16 - csl as i16;
        gy[x] = (down[xl] + down[x] + down[xr]) as i16 - (up[xl] + up[x] + up[xr]) as i16;
    }
    pack_threshold(&gx[..w], t, bh);
    pack_threshold(&gy[..w], t, bv);
}

/// `|g| > t` packed 64 per word; words past the row are zeroed.
pub(crate) fn pack_threshold(g: &[i16], t: i16, bits: &mut [u64]) {
    for (i, word) in bits.iter_mut().enumerate() {
        let start = i * 64;
        let mut v = 0u64;
        if start < g.len() {
            for (j, &x) in g[start..(start + 64).min(g.len())].iter().enumerate() {
                v |= ((x.abs() > t) as u64) << j;
            }
        }
        *word = v;
    }
}

fn sum_i16_scalar(v: &[i16]) -> i32 {
    v.iter().map(|&x| x as i32).sum()
}

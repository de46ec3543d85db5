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

use super::model::Model;
use super::{reference, stats};

/// Extra elements at the end of every row buffer so vector kernels can touch whole vectors.
pub const PAD: usize = 32;

/// `S = R+G+B` per pixel into `s`, hue-window bits into `hue` (bits past the row are zero).
pub type IntensityHueFn = fn(rgb: &[u8], table: &HueTable, s: &mut [u16], hue: &mut [u64]);

/// The hue decision as a function of `(R−G, G−B)`, in two exact forms.
#[derive(Clone, Debug)]
pub struct HueTable {
    /// 511×511 bits (row `R−G+255`, 512 bits apart; column `G−B+255`) built from the reference.
    pub bits: Vec<u64>,
    /// The same decision as two integer half-plane tests, when one reproduces `bits` exactly
    /// for every reachable colour (checked at construction); lets SIMD kernels skip the
    /// table lookup.
    pub sector: Option<HueSector>,
}

/// The hue window as a sector of the chromaticity plane: `L_i = p_i·(R−G) + q_i·(G−B)`, inside
/// when `L1 >= 0` (or `> 0` if `strict1`) and/or `L2 > 0` (or `>= 0`), and not grey.
///
/// HSI hue is the angle of `(2R−G−B, √3(G−B)) = (2d1+d2, √3·d2)`, so an arc of integer hues
/// `[a, b]` is the angle sector `[a°, (b+1)°)`: two half-planes through the origin (their
/// intersection when the arc is under 180°, their union when over). The coefficients are the
/// boundary directions scaled by 2^21 and rounded; `|L| < 2^31` for every 8-bit colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HueSector {
    pub p1: i32,
    pub q1: i32,
    pub p2: i32,
    pub q2: i32,
    pub strict1: bool,
    pub strict2: bool,
    /// Intersection (arc < 180°) or union (arc > 180°) of the half-planes.
    pub convex: bool,
    pub grey_tolerance: i32,
}

impl HueSector {
    /// The exact integer decision for one colour difference.
    pub fn inside(&self, d1: i32, d2: i32) -> bool {
        if spread(d1, d2) <= self.grey_tolerance {
            return false;
        }
        let l1 = self.p1 * d1 + self.q1 * d2;
        let l2 = self.p2 * d1 + self.q2 * d2;
        let in1 = if self.strict1 { l1 > 0 } else { l1 >= 0 };
        let in2 = if self.strict2 { l2 > 0 } else { l2 >= 0 };
        if self.convex {
            in1 && in2
        } else {
            in1 || in2
        }
    }
}

/// `max(R,G,B) − min(R,G,B)` from `d1 = R−G`, `d2 = G−B`.
pub fn spread(d1: i32, d2: i32) -> i32 {
    d1.abs().max(d2.abs()).max((d1 + d2).abs())
}

/// Scale of the sector coefficients: `4·2^21·255 < 2^31`, so `L` never overflows an i32.
const SECTOR_SCALE: f64 = (1u64 << 21) as f64;

/// Builds the hue table for a model: the bit table from the reference, and the sector form if
/// one matches the table for every reachable `(R−G, G−B)`.
pub fn build_hue_table(model: &Model) -> HueTable {
    let mut bits = vec![0u64; 512 * 512 / 64];
    for rg in -255i32..=255 {
        for gb in -255i32..=255 {
            let h = reference::hue_from_diffs(rg, gb, model.grey_tolerance);
            if stats::hue_in_window(&model.hue, h) {
                let idx = (rg + 255) as usize * 512 + (gb + 255) as usize;
                bits[idx / 64] |= 1 << (idx % 64);
            }
        }
    }
    let sector = find_sector(model, &bits);
    HueTable { bits, sector }
}

fn table_bit(bits: &[u64], d1: i32, d2: i32) -> bool {
    let idx = (d1 + 255) as usize * 512 + (d2 + 255) as usize;
    (bits[idx / 64] >> (idx % 64)) & 1 == 1
}

fn find_sector(model: &Model, bits: &[u64]) -> Option<HueSector> {
    let accepted: Vec<bool> = (0..360u16)
        .map(|h| stats::hue_in_window(&model.hue, Some(h)))
        .collect();
    let count = accepted.iter().filter(|a| **a).count();
    if count == 0 || count == 360 || count == 180 {
        return None;
    }
    let starts: Vec<usize> = (0..360)
        .filter(|&h| accepted[h] && !accepted[(h + 359) % 360])
        .collect();
    if starts.len() != 1 {
        return None;
    }
    let a = starts[0] as f64;
    let b1 = ((starts[0] + count) % 360) as f64;
    let (sa, ca) = a.to_radians().sin_cos();
    let (sb, cb) = b1.to_radians().sin_cos();
    let r3 = 3f64.sqrt();
    let k = SECTOR_SCALE;
    let base = HueSector {
        p1: (-2.0 * sa * k).round() as i32,
        q1: ((r3 * ca - sa) * k).round() as i32,
        p2: (2.0 * sb * k).round() as i32,
        q2: ((sb - r3 * cb) * k).round() as i32,
        strict1: false,
        strict2: true,
        convex: count < 180,
        grey_tolerance: model.grey_tolerance as i32,
    };
    for (strict1, strict2) in [(false, true), (true, true), (false, false), (true, false)] {
        let s = HueSector {
            strict1,
            strict2,
            ..base
        };
        let ok = (-255i32..=255).all(|d1| {
            (-255i32..=255)
                .filter(|&d2| spread(d1, d2) <= 255)
                .all(|d2| s.inside(d1, d2) == table_bit(bits, d1, d2))
        });
        if ok {
            return Some(s);
        }
    }
    None
}

/// Signed Prewitt `Gx`, `Gy` of the middle of three S rows (border replicate), thresholded
/// `|G| > t` and packed into `bh`, `bv` (bits past the row are zero). The responses themselves
/// are not stored: the cells' sums are computed from S by telescoping (see the segmenter).
pub type GradientFn =
    fn(width: usize, up: &[u16], mid: &[u16], down: &[u16], t: i16, bh: &mut [u64], bv: &mut [u64]);

/// One consistent set of row kernels.
#[derive(Clone, Copy)]
pub struct Kernels {
    pub name: &'static str,
    pub intensity_hue: IntensityHueFn,
    pub gradient: GradientFn,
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

/// The table's bit for one pixel.
#[inline]
pub fn hue_bit(lut: &[u64], r: u8, g: u8, b: u8) -> u64 {
    let idx = ((r as usize + 255 - g as usize) << 9) | (g as usize + 255 - b as usize);
    (lut[idx >> 6] >> (idx & 63)) & 1
}

fn intensity_hue_scalar(rgb: &[u8], table: &HueTable, s: &mut [u16], hue: &mut [u64]) {
    let lut = &table.bits[..];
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

fn gradient_scalar(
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
    for x in 0..w {
        let xl = x.saturating_sub(1);
        let xr = if x + 1 < w { x + 1 } else { w - 1 };
        let csl = up[xl] + mid[xl] + down[xl];
        let csr = up[xr] + mid[xr] + down[xr];
        let gx = csr as i16 - csl as i16;
        let gy = (down[xl] + down[x] + down[xr]) as i16 - (up[xl] + up[x] + up[xr]) as i16;
        bh[x / 64] |= ((gx.abs() > t) as u64) << (x % 64);
        bv[x / 64] |= ((gy.abs() > t) as u64) << (x % 64);
    }
}

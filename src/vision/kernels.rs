//! Row kernels of the production [`Segmenter`](super::Segmenter): the per-pixel and per-cell
//! work (intensity, hue decision, Prewitt, threshold, bit packing, unconnected-pixel removal,
//! popcount moments), plus the hue decision table and its exact integer sector form. This
//! file holds the scalar versions and the dispatcher; SIMD versions live in [`super::fast`]
//! and must produce the same integers (proved by `vision::tests` proptests that run every
//! available kernel set against the reference).
//!
//! A kernel set is a table of plain function pointers chosen once per [`Segmenter`]; the
//! indirect call happens once per row, not per pixel.
//!
//! [`Segmenter`]: super::Segmenter

use std::fmt;

use super::model::Model;
use super::{reference, stats};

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
/// boundary directions scaled by 16000 (fits i16) or 2^21 and rounded; `|L| < 2^31` for every
/// 8-bit colour.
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

/// Coefficient scale whose results fit i16 (`|coefficient| <= 2`, `2·16000 < 2^15`).
const NARROW_SCALE: f64 = 16000.0;

/// Scale of the wide sector coefficients: `4·2^21·255 < 2^31`, so `L` never overflows an i32.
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
    // A small scale first: coefficients within i16 let SIMD kernels use one 16-bit madd per
    // test; the large scale resolves boundary rays that pass very close to lattice points.
    for k in [NARROW_SCALE, SECTOR_SCALE] {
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
    }
    None
}

/// Signed Prewitt `Gx`, `Gy` of the middle of three S rows (border replicate), thresholded
/// `|G| > t` and packed into `bh`, `bv` (bits past the row are zero). The responses themselves
/// are not stored: the cells' sums are computed from S by telescoping (see the segmenter).
pub type GradientFn =
    fn(width: usize, up: &[u16], mid: &[u16], down: &[u16], t: i16, bh: &mut [u64], bv: &mut [u64]);

/// The cells along one row of the grid.
#[derive(Clone, Copy, Debug)]
pub struct CellSpan {
    pub cols: usize,
    pub stride: usize,
    pub block: usize,
}

/// One row's contribution to one cell: areas of the cleaned h / v rows, `M00` and `M10`
/// (local x) of their union.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CellRow {
    pub area_h: u32,
    pub area_v: u32,
    pub m00: u32,
    pub m10: u64,
}

/// The three binary rows around row `y` of both images (absent neighbours are zero rows).
#[derive(Clone, Copy)]
pub struct CleanRows<'a> {
    pub up_h: &'a [u64],
    pub cur_h: &'a [u64],
    pub dn_h: &'a [u64],
    pub up_v: &'a [u64],
    pub cur_v: &'a [u64],
    pub dn_v: &'a [u64],
    pub words: usize,
}

/// Set bits per cell span of a packed row into `out[col]`.
pub type PopcountFn = fn(bits: &[u64], span: CellSpan, out: &mut [u32]);

/// Unconnected-pixel removal of the middle rows into `clean_h`/`clean_v`, then the per-cell
/// [`CellRow`] sums into `out[col]`.
pub type CleanFn = fn(
    rows: CleanRows<'_>,
    span: CellSpan,
    clean_h: &mut [u64],
    clean_v: &mut [u64],
    out: &mut [CellRow],
);

/// One consistent set of row kernels.
#[derive(Clone, Copy)]
pub struct Kernels {
    pub name: &'static str,
    pub intensity_hue: IntensityHueFn,
    pub gradient: GradientFn,
    pub cell_popcounts: PopcountFn,
    pub clean_cells: CleanFn,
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
        cell_popcounts: cell_popcounts_generic,
        clean_cells: clean_cells_generic,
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

/// Masks selecting the bit positions whose index has bit k set (for `Σ x` via popcounts).
pub const POS_MASK: [u64; 6] = [
    0xAAAA_AAAA_AAAA_AAAA,
    0xCCCC_CCCC_CCCC_CCCC,
    0xF0F0_F0F0_F0F0_F0F0,
    0xFF00_FF00_FF00_FF00,
    0xFFFF_0000_FFFF_0000,
    0xFFFF_FFFF_0000_0000,
];

/// `len` (1..=64) bits of a packed row starting at bit `start`, in the low bits.
#[inline(always)]
fn extract(bits: &[u64], start: usize, len: usize) -> u64 {
    debug_assert!((1..=64).contains(&len));
    // Bit rows carry one spare zero word, so `w + 1` is always inside the row.
    let w = start / 64;
    let pair = bits[w] as u128 | ((bits[w + 1] as u128) << 64);
    ((pair >> (start % 64)) as u64) & (u64::MAX >> (64 - len))
}

/// Σ of bit positions of a chunk of `len` (1..=64) bits (position 0 = lowest bit). Positions
/// below `len` have no bit `k` set once `2^k >= len`, so those masks are skipped (a 31-px
/// block needs five popcounts, not six).
#[inline(always)]
fn position_sum(v: u64, len: usize) -> u64 {
    let mut s = 0u64;
    for (k, m) in POS_MASK.iter().enumerate() {
        if 1usize << k >= len {
            break;
        }
        s += ((v & m).count_ones() as u64) << k;
    }
    s
}

/// Generic body of [`PopcountFn`]; SIMD kernel sets compile it with `popcnt` enabled.
#[inline(always)]
pub fn cell_popcounts_generic(bits: &[u64], span: CellSpan, out: &mut [u32]) {
    if span.block <= 64 {
        for (c, o) in out.iter_mut().enumerate().take(span.cols) {
            *o = extract(bits, c * span.stride, span.block).count_ones();
        }
        return;
    }
    for (c, o) in out.iter_mut().enumerate().take(span.cols) {
        let start = c * span.stride;
        let mut n = 0;
        let mut off = 0;
        while off < span.block {
            let l = (span.block - off).min(64);
            n += extract(bits, start + off, l).count_ones();
            off += l;
        }
        *o = n;
    }
}

/// `cur` with every bit cleared that has no set bit among its 8 neighbours.
///
/// With `n = up | down` and `t = n | cur`, a pixel's 8 neighbours are `n` at its own column
/// and `t` one column left or right, so one shifted copy of `t` each way (carrying across
/// words) suffices.
#[inline(always)]
pub fn clean_bits(up: &[u64], cur: &[u64], down: &[u64], out: &mut [u64], words: usize) {
    let (up, cur, down, out) = (
        &up[..words],
        &cur[..words],
        &down[..words],
        &mut out[..words],
    );
    let t_at = |i: usize| {
        if i < words {
            up[i] | down[i] | cur[i]
        } else {
            0
        }
    };
    let mut prev_t = 0u64;
    let mut t = t_at(0);
    for i in 0..words {
        let next_t = t_at(i + 1);
        let n = up[i] | down[i];
        // Bit x of (t << 1 | prev >> 63) is t's bit x−1: the left neighbour.
        let left = (t << 1) | (prev_t >> 63);
        let right = (t >> 1) | (next_t << 63);
        out[i] = cur[i] & (n | left | right);
        prev_t = t;
        t = next_t;
    }
}

/// Generic body of [`CleanFn`]; SIMD kernel sets compile it with `popcnt` enabled.
#[inline(always)]
pub fn clean_cells_generic(
    rows: CleanRows<'_>,
    span: CellSpan,
    clean_h: &mut [u64],
    clean_v: &mut [u64],
    out: &mut [CellRow],
) {
    clean_bits(rows.up_h, rows.cur_h, rows.dn_h, clean_h, rows.words);
    clean_bits(rows.up_v, rows.cur_v, rows.dn_v, clean_v, rows.words);
    if span.block <= 32 {
        // One chunk per cell and local x < 32: five position masks, fully unrolled.
        for (c, o) in out.iter_mut().enumerate().take(span.cols) {
            let start = c * span.stride;
            let a = extract(clean_h, start, span.block);
            let b = extract(clean_v, start, span.block);
            let u = a | b;
            let m10 = (u & POS_MASK[0]).count_ones()
                + ((u & POS_MASK[1]).count_ones() << 1)
                + ((u & POS_MASK[2]).count_ones() << 2)
                + ((u & POS_MASK[3]).count_ones() << 3)
                + ((u & POS_MASK[4]).count_ones() << 4);
            *o = CellRow {
                area_h: a.count_ones(),
                area_v: b.count_ones(),
                m00: u.count_ones(),
                m10: m10 as u64,
            };
        }
        return;
    }
    for (c, o) in out.iter_mut().enumerate().take(span.cols) {
        let start = c * span.stride;
        let mut r = CellRow::default();
        let mut off = 0;
        while off < span.block {
            let l = (span.block - off).min(64);
            let a = extract(clean_h, start + off, l);
            let b = extract(clean_v, start + off, l);
            let u = a | b;
            r.area_h += a.count_ones();
            r.area_v += b.count_ones();
            let pc = u.count_ones();
            r.m00 += pc;
            r.m10 += off as u64 * pc as u64 + position_sum(u, l);
            off += l;
        }
        *o = r;
    }
}

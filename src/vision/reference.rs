//! The scalar reference: the thesis's equations applied pixel by pixel to whole-image planes,
//! with plain loops and fresh allocations. It is the oracle the production [`Segmenter`]
//! (and any fast path) is property-tested against, and the tool training uses for per-pixel
//! hue statistics. Clarity over speed; the choices it embodies are listed in [`crate::vision`].
//!
//! [`Segmenter`]: super::Segmenter

use super::model::Model;
use super::stats::{self, BlockStats};
use super::{BlockGrid, Segmentation, VisionError};
use crate::frame::RgbView;

/// Eq. 3–7 on one pixel: integer hue in degrees `[0, 360)`, `None` when grey (undefined).
pub fn hue_degrees(r: u8, g: u8, b: u8, grey_tolerance: u8) -> Option<u16> {
    hue_from_diffs(r as i32 - g as i32, g as i32 - b as i32, grey_tolerance)
}

/// Eq. 3–7 from `R−G` and `G−B` (the normalisation of eq. 4–6 cancels in eq. 3).
pub fn hue_from_diffs(rg: i32, gb: i32, grey_tolerance: u8) -> Option<u16> {
    let rb = rg + gb;
    let spread = rg.abs().max(gb.abs()).max(rb.abs());
    if spread <= grey_tolerance as i32 {
        return None;
    }
    let num = 0.5 * (rg + rb) as f64;
    let den = ((rg * rg + rb * gb) as f64).sqrt();
    let theta = (num / den).clamp(-1.0, 1.0).acos();
    let h = if gb < 0 {
        2.0 * std::f64::consts::PI - theta
    } else {
        theta
    };
    let deg = (180.0 * h / std::f64::consts::PI) as i32;
    Some(deg.clamp(0, 359) as u16)
}

/// Every intermediate image of the method, one value per pixel, row-major.
#[derive(Clone, Debug)]
pub struct ReferenceImages {
    pub width: usize,
    pub height: usize,
    /// Eq. 7 hue, `None` = grey.
    pub hue: Vec<Option<u16>>,
    /// `R+G+B` = 3·I (eq. 8).
    pub intensity_sum: Vec<i32>,
    /// Signed Prewitt responses on `R+G+B` (divide by 3 for intensity units).
    pub gx: Vec<i32>,
    pub gy: Vec<i32>,
    /// `|G| > t` before removing unconnected pixels.
    pub raw_h: Vec<bool>,
    pub raw_v: Vec<bool>,
    /// After removing unconnected pixels.
    pub bin_h: Vec<bool>,
    pub bin_v: Vec<bool>,
    /// `bin_h OR bin_v`.
    pub combined: Vec<bool>,
}

/// Removes set pixels with no set 8-neighbour (outside the image counts as unset).
pub fn remove_unconnected(bin: &[bool], width: usize, height: usize) -> Vec<bool> {
    let mut out = vec![false; bin.len()];
    for y in 0..height {
        for x in 0..width {
            if !bin[y * width + x] {
                continue;
            }
            let mut connected = false;
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    if dx == 0 && dy == 0 {
                        continue;
                    }
                    let nx = x as i64 + dx;
                    let ny = y as i64 + dy;
                    if nx >= 0
                        && ny >= 0
                        && (nx as usize) < width
                        && (ny as usize) < height
                        && bin[ny as usize * width + nx as usize]
                    {
                        connected = true;
                    }
                }
            }
            out[y * width + x] = connected;
        }
    }
    out
}

/// Computes every intermediate image of `img` under `model`.
pub fn images(model: &Model, img: RgbView<'_>) -> ReferenceImages {
    let (w, h) = (img.width, img.height);
    let n = w * h;
    let mut hue = Vec::with_capacity(n);
    let mut s = Vec::with_capacity(n);
    for p in img.data.chunks_exact(3) {
        hue.push(hue_degrees(p[0], p[1], p[2], model.grey_tolerance));
        s.push(p[0] as i32 + p[1] as i32 + p[2] as i32);
    }
    // Border replicate: coordinates outside the image are clamped to the nearest edge pixel.
    let at = |x: i64, y: i64| -> i32 {
        let cx = x.clamp(0, w as i64 - 1) as usize;
        let cy = y.clamp(0, h as i64 - 1) as usize;
        s[cy * w + cx]
    };
    let mut gx = vec![0i32; n];
    let mut gy = vec![0i32; n];
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let mut sx = 0;
            let mut sy = 0;
            for d in -1..=1 {
                // Eq. 1: right column minus left column; eq. 2: bottom row minus top row.
                sx += at(x + 1, y + d) - at(x - 1, y + d);
                sy += at(x + d, y + 1) - at(x + d, y - 1);
            }
            gx[y as usize * w + x as usize] = sx;
            gy[y as usize * w + x as usize] = sy;
        }
    }
    let t = model.edge_threshold_sum();
    let raw_h: Vec<bool> = gx.iter().map(|g| g.abs() > t).collect();
    let raw_v: Vec<bool> = gy.iter().map(|g| g.abs() > t).collect();
    let bin_h = remove_unconnected(&raw_h, w, h);
    let bin_v = remove_unconnected(&raw_v, w, h);
    let combined = bin_h.iter().zip(&bin_v).map(|(a, b)| *a || *b).collect();
    ReferenceImages {
        width: w,
        height: h,
        hue,
        intensity_sum: s,
        gx,
        gy,
        raw_h,
        raw_v,
        bin_h,
        bin_v,
        combined,
    }
}

/// The integer sums of every cell of `grid`.
pub fn block_stats(model: &Model, im: &ReferenceImages, grid: &BlockGrid) -> Vec<BlockStats> {
    let mut out = Vec::with_capacity(grid.len());
    for i in 0..grid.len() {
        let (x0, y0) = grid.origin(i);
        let mut s = BlockStats::default();
        for ly in 0..grid.block {
            for lx in 0..grid.block {
                let p = (y0 + ly) * im.width + x0 + lx;
                if stats::hue_in_window(&model.hue, im.hue[p]) {
                    s.hue_grass += 1;
                }
                s.area_h += im.bin_h[p] as u32;
                s.area_v += im.bin_v[p] as u32;
                s.sum_gx += im.gx[p] as i64;
                s.sum_gy += im.gy[p] as i64;
                if im.combined[p] {
                    s.m00 += 1;
                    s.m10 += lx as u64;
                    s.m01 += ly as u64;
                }
            }
        }
        out.push(s);
    }
    out
}

/// The whole method on one image: block sums and the segmentation.
///
/// # Errors
/// [`VisionError`] when the block does not fit the image or the model is invalid.
pub fn segment(
    model: &Model,
    img: RgbView<'_>,
) -> Result<(Vec<BlockStats>, Segmentation), VisionError> {
    model
        .validate()
        .map_err(|reason| VisionError::InvalidModel { reason })?;
    let grid = BlockGrid::new(img.width, img.height, model.block, model.stride)?;
    let im = images(model, img);
    let sums = block_stats(model, &im, &grid);
    let mut seg = Segmentation::new(grid);
    let weights = model.weight_array();
    for (i, s) in sums.iter().enumerate() {
        let (v, g) = stats::classify(model, &weights, s, grid.block_area());
        seg.votes[i] = v;
        seg.grass[i] = g;
    }
    Ok((sums, seg))
}

//! Scatter plots of block statistics by class, like the thesis's Figures 15–30
//! (horizontal vs vertical statistic, one point per block; green grass, red obstacles),
//! drawn straight into an RGB buffer so no plotting crate is needed. Axis ranges are printed
//! in the corners with a built-in 3x5 digit font.

use std::path::{Path, PathBuf};

use super::eval::Point;
use crate::frame::{self, FrameError, RgbImage};

const SIZE: usize = 480;
const MARGIN: usize = 36;
const GRASS: [u8; 3] = [0, 150, 0];
const OBSTACLE: [u8; 3] = [210, 30, 30];

/// 3x5 glyphs for `0-9 . - e`, one row per u8 (3 low bits, MSB left).
fn glyph(c: char) -> Option<[u8; 5]> {
    Some(match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        'e' => [0, 7, 7, 4, 7],
        _ => return None,
    })
}

fn text(img: &mut RgbImage, x: usize, y: usize, s: &str, scale: usize) {
    let mut cx = x;
    for c in s.chars() {
        if let Some(g) = glyph(c) {
            for (row, bits) in g.iter().enumerate() {
                for col in 0..3 {
                    if bits & (4 >> col) != 0 {
                        for dy in 0..scale {
                            for dx in 0..scale {
                                let (px, py) = (cx + col * scale + dx, y + row * scale + dy);
                                if px < img.width && py < img.height {
                                    img.put_pixel(px, py, [0, 0, 0]);
                                }
                            }
                        }
                    }
                }
            }
        }
        cx += 4 * scale;
    }
}

fn range(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in v {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = (hi - lo) * 0.04;
    (lo - pad, hi + pad)
}

/// One scatter of `(x, y)` pairs by class; `diagonal` draws `y = x` in grey.
pub fn scatter(points: &[(bool, f64, f64)], diagonal: bool) -> RgbImage {
    let mut img = RgbImage::new(SIZE, SIZE);
    img.data.fill(255);
    let (x0, x1) = range(points.iter().map(|p| p.1));
    let (y0, y1) = range(points.iter().map(|p| p.2));
    let (lo, hi) = if diagonal {
        (x0.min(y0), x1.max(y1))
    } else {
        (0.0, 0.0)
    };
    let (x0, x1, y0, y1) = if diagonal {
        (lo, hi, lo, hi)
    } else {
        (x0, x1, y0, y1)
    };
    let plot = SIZE - 2 * MARGIN;
    let to_px = |x: f64, y: f64| -> (usize, usize) {
        let px = MARGIN as f64 + (x - x0) / (x1 - x0) * plot as f64;
        let py = (SIZE - MARGIN) as f64 - (y - y0) / (y1 - y0) * plot as f64;
        (
            px.clamp(0.0, (SIZE - 1) as f64) as usize,
            py.clamp(0.0, (SIZE - 1) as f64) as usize,
        )
    };
    for i in 0..=plot {
        img.put_pixel(MARGIN + i, SIZE - MARGIN, [0, 0, 0]);
        img.put_pixel(MARGIN, SIZE - MARGIN - i, [0, 0, 0]);
        if diagonal {
            img.put_pixel(MARGIN + i, SIZE - MARGIN - i, [180, 180, 180]);
        }
    }
    // Obstacles first, grass on top (the thesis's figures emphasise the grass cluster).
    for pass in [false, true] {
        for &(g, x, y) in points.iter().filter(|p| p.0 == pass) {
            let (px, py) = to_px(x, y);
            let col = if g { GRASS } else { OBSTACLE };
            for dy in 0..2 {
                for dx in 0..2 {
                    if px + dx < SIZE && py + dy < SIZE {
                        img.put_pixel(px + dx, py + dy, col);
                    }
                }
            }
        }
    }
    let fmt = |v: f64| format!("{v:.3}");
    text(&mut img, MARGIN, SIZE - MARGIN + 8, &fmt(x0), 2);
    text(&mut img, SIZE - MARGIN - 60, SIZE - MARGIN + 8, &fmt(x1), 2);
    text(&mut img, 2, SIZE - MARGIN - 14, &fmt(y0), 2);
    text(&mut img, 2, MARGIN - 12, &fmt(y1), 2);
    img
}

/// Writes the four plots of Figures 15–30 for one block size into `dir`; returns the paths.
///
/// # Errors
/// [`FrameError::Write`] when a PNG cannot be written.
pub fn write_all(dir: &Path, block: usize, points: &[Point]) -> Result<Vec<PathBuf>, FrameError> {
    type Pick = fn(&Point) -> Option<(f64, f64)>;
    let sets: [(&str, bool, Pick); 4] = [
        ("variance_h_vs_v", true, |p| {
            Some((p.features.var_h, p.features.var_v))
        }),
        ("mean_texture_h_vs_v", true, |p| {
            Some((p.features.mean_h, p.features.mean_v))
        }),
        ("area_h_vs_v", true, |p| {
            Some((p.features.area_h, p.features.area_v))
        }),
        ("centroid_x_vs_y", false, |p| p.features.centroid),
    ];
    let mut out = Vec::new();
    for (name, diag, f) in sets {
        let pts: Vec<(bool, f64, f64)> = points
            .iter()
            .filter_map(|p| f(p).map(|(x, y)| (p.grass, x, y)))
            .collect();
        let path = dir.join(format!("{name}_block{block}.png"));
        frame::save_rgb_png(&path, &scatter(&pts, diag))?;
        out.push(path);
    }
    Ok(out)
}

/// Longest pane side of a [`panel`]: a larger frame is shown at every k-th pixel, so the
/// panel of a 16384x16384 frame takes 50 MB, not 3.2 GB.
pub const PANEL_MAX_SIDE: usize = 2048;

/// The panel of Figures 33–35, four panes left to right: the input, the vote map (grey =
/// vote·255 per block), the binary mask (white grass, black obstacle) and the input with
/// obstacle blocks tinted red. Pixels outside the block grid are mid-grey (128) in the vote and
/// mask panes and darkened in the overlay. A pane is the frame's `width`×`height`, or every
/// k-th pixel of it when a side exceeds [`PANEL_MAX_SIDE`].
pub fn panel(img: &RgbImage, seg: &super::Segmentation) -> RgbImage {
    panel_within(img, seg, PANEL_MAX_SIDE)
}

/// [`panel`] with panes of at most `max_side` pixels a side (k = ⌈side / max_side⌉).
pub fn panel_within(img: &RgbImage, seg: &super::Segmentation, max_side: usize) -> RgbImage {
    let step = img.width.max(img.height).div_ceil(max_side.max(1)).max(1);
    let (w, h) = (img.width.div_ceil(step), img.height.div_ceil(step));
    let g = seg.grid;
    let mut out = RgbImage::new(4 * w, h);
    for y in 0..h {
        for x in 0..w {
            let (sx, sy) = (x * step, y * step);
            let p = img.pixel(sx, sy);
            out.put_pixel(x, y, p);
            let (vote, mask, over) = match g.last_cell_at(sx, sy) {
                Some(i) => {
                    let v = seg.vote_u8(i);
                    let m = if seg.grass[i] { 255 } else { 0 };
                    let o = if seg.grass[i] {
                        p
                    } else {
                        [(p[0] as u16 / 2 + 127) as u8, p[1] / 2, p[2] / 2]
                    };
                    (v, m, o)
                }
                None => (128, 128, [p[0] / 3, p[1] / 3, p[2] / 3]),
            };
            out.put_pixel(w + x, y, [vote; 3]);
            out.put_pixel(2 * w + x, y, [mask; 3]);
            out.put_pixel(3 * w + x, y, over);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::super::{BlockGrid, Segmentation};
    use super::*;

    #[test]
    fn the_cell_shown_at_a_pixel_is_the_last_cell_covering_it() {
        for (block, stride) in [(31, 31), (31, 8), (16, 5)] {
            let g = BlockGrid::new(100, 70, block, stride).unwrap();
            for y in 0..g.height {
                for x in 0..g.width {
                    // By brute force over every cell, in index order.
                    let want = (0..g.len()).rev().find(|&i| {
                        let (x0, y0) = g.origin(i);
                        (x0..x0 + block).contains(&x) && (y0..y0 + block).contains(&y)
                    });
                    assert_eq!(g.last_cell_at(x, y), want, "({x}, {y}) {block}/{stride}");
                }
            }
        }
    }

    #[test]
    fn a_frame_larger_than_the_limit_is_shown_at_every_kth_pixel() {
        let mut img = RgbImage::new(100, 60);
        for y in 0..60 {
            for x in 0..100 {
                img.put_pixel(x, y, [x as u8, y as u8, 7]);
            }
        }
        let g = BlockGrid::new(100, 60, 16, 16).unwrap();
        let mut seg = Segmentation::new(g);
        for i in 0..g.len() {
            seg.grass[i] = i % 3 == 0;
        }
        // 100 / 32 -> every 4th pixel: panes of 25 x 15.
        let p = panel_within(&img, &seg, 32);
        assert_eq!((p.width, p.height), (4 * 25, 15));
        for y in 0..15 {
            for x in 0..25 {
                assert_eq!(p.pixel(x, y), img.pixel(4 * x, 4 * y));
                let mask = match g.last_cell_at(4 * x, 4 * y) {
                    Some(i) if seg.grass[i] => 255,
                    Some(_) => 0,
                    None => 128,
                };
                assert_eq!(p.pixel(2 * 25 + x, y), [mask; 3], "({x}, {y})");
            }
        }
        // Within the limit nothing is skipped.
        let full = panel(&img, &seg);
        assert_eq!((full.width, full.height), (400, 60));
    }
}

//! The top-down polar picture of a freespace, in the spirit of the thesis's Figure 4 (the
//! CWRU Cutter's LIDAR view): the mower at the centre, forward (+x) up, left (+y) to the left.
//!
//! Drawn pixel by pixel with the `image` crate only (no plotting crate): each pixel is turned
//! into (range, bearing), looked up in the bins, and coloured by what the scan says there. The
//! colours are public constants so tests (and readers of the PNG) can tell the regions apart.

use std::path::Path;

use crate::msg::bin_kind;

use super::polar::{BinSpec, PolarScan};
use super::projector::GroundProjector;
use super::GeometryError;

/// Width and height of the plot, pixels.
pub const PLOT_SIZE: u32 = 800;
/// No fresh data (UNKNOWN) and not in any footprint.
pub const COLOUR_UNKNOWN: [u8; 3] = [40, 40, 40];
/// Inside some camera's footprint but not known free (beyond the free range, or a stale
/// camera's sector).
pub const COLOUR_FOOTPRINT: [u8; 3] = [85, 95, 125];
/// Verified free ground (from the near limit to the free range).
pub const COLOUR_FREE: [u8; 3] = [70, 180, 70];
/// Between the mower and the near limit of view: not seen by any camera.
pub const COLOUR_BLIND: [u8; 3] = [30, 75, 30];
/// Obstacle at the free range.
pub const COLOUR_OBSTACLE: [u8; 3] = [235, 40, 40];
/// Edge of the visible ground (VIEW_LIMIT range).
pub const COLOUR_VIEW_LIMIT: [u8; 3] = [235, 235, 235];
/// The mower body.
pub const COLOUR_MOWER: [u8; 3] = [235, 200, 40];
/// Camera positions.
pub const COLOUR_CAMERA: [u8; 3] = [40, 140, 255];
/// Range rings every [`RING_STEP_M`].
pub const COLOUR_RING: [u8; 3] = [150, 150, 150];
/// Distance between range rings, m.
pub const RING_STEP_M: f64 = 0.5;
/// Half length / half width of the drawn mower body, m.
pub const MOWER_HALF_SIZE_M: (f64, f64) = (0.25, 0.2);

/// Metres shown from the centre to the plot's edge for this scan: 10 % beyond the farthest
/// footprint edge or range, at least 1 m.
pub fn plot_radius_m(fused: &PolarScan, footprints: &[&GroundProjector]) -> f64 {
    let mut r: f64 = 1.0;
    for fp in footprints {
        for &f in fp.far_limits().iter().filter(|f| f.is_finite()) {
            r = r.max(f as f64);
        }
    }
    for &f in fused.ranges.iter().filter(|f| f.is_finite()) {
        r = r.max(f as f64);
    }
    r * 1.1
}

/// Pixel position of a robot-frame ground point in the plot of [`render_polar_png`].
pub fn plot_pixel(x: f64, y: f64, radius_m: f64) -> (f64, f64) {
    let c = PLOT_SIZE as f64 / 2.0;
    let s = c / radius_m;
    (c - y * s, c - x * s)
}

/// Renders `fused` and the cameras' footprints as a [`PLOT_SIZE`]² PNG at `path`.
///
/// # Errors
/// The PNG cannot be written, or a scan's bin count does not match `bins`.
pub fn render_polar_png(
    path: &Path,
    bins: &BinSpec,
    fused: &PolarScan,
    footprints: &[&GroundProjector],
) -> Result<(), GeometryError> {
    let img = render_polar(bins, fused, footprints).map_err(|reason| GeometryError::Plot {
        path: path.to_owned(),
        reason,
    })?;
    let rgb = crate::frame::RgbImage::from_raw(
        img.width() as usize,
        img.height() as usize,
        img.into_raw(),
    )
    .map_err(|reason| GeometryError::Plot {
        path: path.to_owned(),
        reason: reason.to_string(),
    })?;
    crate::frame::save_rgb_png(path, &rgb).map_err(|e| GeometryError::Plot {
        path: path.to_owned(),
        reason: e.to_string(),
    })
}

/// The plot as an image (what [`render_polar_png`] writes).
pub fn render_polar(
    bins: &BinSpec,
    fused: &PolarScan,
    footprints: &[&GroundProjector],
) -> Result<image::RgbImage, String> {
    if fused.len() != bins.count {
        return Err(format!(
            "fused scan has {} bins, bin spec {}",
            fused.len(),
            bins.count
        ));
    }
    if let Some(fp) = footprints.iter().find(|fp| fp.bins().count != bins.count) {
        return Err(format!(
            "a footprint has {} bins, bin spec {}",
            fp.bins().count,
            bins.count
        ));
    }
    let radius = plot_radius_m(fused, footprints);
    let c = PLOT_SIZE as f64 / 2.0;
    let s = c / radius; // px per metre
    let mut img = image::RgbImage::new(PLOT_SIZE, PLOT_SIZE);
    for py in 0..PLOT_SIZE {
        for px in 0..PLOT_SIZE {
            // pixel centre → robot frame (x up, y left)
            let x = (c - (py as f64 + 0.5)) / s;
            let y = (c - (px as f64 + 0.5)) / s;
            let r = x.hypot(y);
            let mut colour = COLOUR_UNKNOWN;
            if let Some(b) = bins.bin_of(y.atan2(x)) {
                let in_footprint = footprints.iter().any(|fp| {
                    let (n, f) = (fp.near_limits()[b], fp.far_limits()[b]);
                    n.is_finite() && (n as f64..=f as f64).contains(&r)
                });
                if in_footprint {
                    colour = COLOUR_FOOTPRINT;
                }
                let kind = fused.kinds[b];
                let range = fused.ranges[b] as f64;
                let near = fused.near_limits[b] as f64;
                let edge = 2.0 / s; // 2 px thick boundary
                if kind != bin_kind::UNKNOWN && range.is_finite() {
                    if r < near {
                        colour = COLOUR_BLIND;
                    } else if r <= range {
                        colour = COLOUR_FREE;
                    }
                    if kind == bin_kind::OBSTACLE && r > range && r <= range + 2.5 * edge {
                        colour = COLOUR_OBSTACLE;
                    } else if kind == bin_kind::VIEW_LIMIT && r > range - edge && r <= range {
                        colour = COLOUR_VIEW_LIMIT;
                    }
                }
            }
            let ring = (r / RING_STEP_M).round() * RING_STEP_M;
            if ring > 0.0 && (r - ring).abs() * s < 0.5 && colour != COLOUR_OBSTACLE {
                colour = blend(colour, COLOUR_RING);
            }
            if x.abs() <= MOWER_HALF_SIZE_M.0 && y.abs() <= MOWER_HALF_SIZE_M.1 {
                colour = COLOUR_MOWER;
            }
            img.put_pixel(px, py, image::Rgb(colour));
        }
    }
    for fp in footprints {
        let (cx, cy) = fp.camera_position();
        let (u, v) = plot_pixel(cx, cy, radius);
        for dy in -3i64..=3 {
            for dx in -3i64..=3 {
                if dx * dx + dy * dy > 9 {
                    continue;
                }
                let (qx, qy) = (u as i64 + dx, v as i64 + dy);
                if (0..PLOT_SIZE as i64).contains(&qx) && (0..PLOT_SIZE as i64).contains(&qy) {
                    img.put_pixel(qx as u32, qy as u32, image::Rgb(COLOUR_CAMERA));
                }
            }
        }
    }
    Ok(img)
}

fn blend(a: [u8; 3], b: [u8; 3]) -> [u8; 3] {
    [
        ((a[0] as u16 + b[0] as u16) / 2) as u8,
        ((a[1] as u16 + b[1] as u16) / 2) as u8,
        ((a[2] as u16 + b[2] as u16) / 2) as u8,
    ]
}

//! A synthetic scene renderer: flat grass-textured ground with obstacles of known position,
//! seen through a [`CameraCalibration`] (inverse projection per pixel: pixel → ray → nearest
//! hit among the obstacles and the ground plane).
//!
//! It exists so geometry can be tested end to end against ground truth: the image goes through
//! the real classifier and the real projector, and the recovered range and bearing are compared
//! with the obstacle's known ground contact. The ground texture is procedural and fixed in world
//! coordinates (a hash of a ≈3 mm cell plus finer blade streaks), so the same scene looks the
//! same from every camera, with grass-like hue (green, ≈ 90–120°) and the strong local
//! intensity contrast the thesis's Prewitt texture statistics expect from grass. Obstacles are
//! flat-coloured (grey, red, …) with mild shading: not grass by hue.
//!
//! Every pixel is rendered at its centre (no anti-aliasing); a pixel whose ray misses both the
//! ground and every obstacle (sky) is pale blue.

use nalgebra::{Point3, Vector3};

use crate::frame::RgbImage;

use super::camera::CameraCalibration;

/// An obstacle standing on the ground (z from 0 to `height`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Obstacle {
    /// Axis-aligned box (robot frame) centred at (x, y) on the ground.
    Box {
        x: f64,
        y: f64,
        size_x: f64,
        size_y: f64,
        height: f64,
        colour: [u8; 3],
    },
    /// Vertical cylinder centred at (x, y) on the ground.
    Cylinder {
        x: f64,
        y: f64,
        radius: f64,
        height: f64,
        colour: [u8; 3],
    },
}

impl Obstacle {
    /// Ground-contact point nearest to `from` (x, y) along the line of sight on the ground:
    /// the range, from `from`, of the obstacle's nearest ground point in the direction of its
    /// centre. For a box that is its nearest face along the ray to its centre; for a cylinder,
    /// distance to the centre minus the radius.
    pub fn nearest_ground_range(&self, from: (f64, f64)) -> f64 {
        match *self {
            Obstacle::Cylinder { x, y, radius, .. } => (x - from.0).hypot(y - from.1) - radius,
            Obstacle::Box {
                x,
                y,
                size_x,
                size_y,
                ..
            } => {
                let d = Vector3::new(x - from.0, y - from.1, 0.0);
                let o = Point3::new(from.0, from.1, 0.0);
                let lo = Point3::new(x - size_x / 2.0, y - size_y / 2.0, -1.0);
                let hi = Point3::new(x + size_x / 2.0, y + size_y / 2.0, 1.0);
                slab(o, d.normalize(), lo, hi).map_or(f64::NAN, |(t, _)| t)
            }
        }
    }

    /// Bearing of the obstacle centre from `from`.
    pub fn bearing(&self, from: (f64, f64)) -> f64 {
        let (x, y) = match *self {
            Obstacle::Box { x, y, .. } | Obstacle::Cylinder { x, y, .. } => (x, y),
        };
        (y - from.1).atan2(x - from.0)
    }

    /// Ray hit: distance along the (unit) ray and the surface normal.
    fn hit(&self, o: Point3<f64>, d: Vector3<f64>) -> Option<(f64, Vector3<f64>)> {
        match *self {
            Obstacle::Box {
                x,
                y,
                size_x,
                size_y,
                height,
                ..
            } => {
                let lo = Point3::new(x - size_x / 2.0, y - size_y / 2.0, 0.0);
                let hi = Point3::new(x + size_x / 2.0, y + size_y / 2.0, height);
                slab(o, d, lo, hi)
            }
            Obstacle::Cylinder {
                x,
                y,
                radius,
                height,
                ..
            } => {
                let mut best: Option<(f64, Vector3<f64>)> = None;
                // side
                let (ox, oy) = (o.x - x, o.y - y);
                let a = d.x * d.x + d.y * d.y;
                if a > 1e-12 {
                    let b = 2.0 * (ox * d.x + oy * d.y);
                    let c = ox * ox + oy * oy - radius * radius;
                    let disc = b * b - 4.0 * a * c;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / (2.0 * a);
                        let z = o.z + t * d.z;
                        if t > 0.0 && (0.0..=height).contains(&z) {
                            let n = Vector3::new(ox + t * d.x, oy + t * d.y, 0.0) / radius;
                            best = Some((t, n));
                        }
                    }
                }
                // top cap
                if d.z.abs() > 1e-12 {
                    let t = (height - o.z) / d.z;
                    let (px, py) = (ox + t * d.x, oy + t * d.y);
                    if t > 0.0
                        && px * px + py * py <= radius * radius
                        && best.is_none_or(|(bt, _)| t < bt)
                    {
                        best = Some((t, Vector3::z()));
                    }
                }
                best
            }
        }
    }

    fn colour(&self) -> [u8; 3] {
        match *self {
            Obstacle::Box { colour, .. } | Obstacle::Cylinder { colour, .. } => colour,
        }
    }
}

/// Ray / axis-aligned box intersection (slab method): entry distance and face normal.
fn slab(
    o: Point3<f64>,
    d: Vector3<f64>,
    lo: Point3<f64>,
    hi: Point3<f64>,
) -> Option<(f64, Vector3<f64>)> {
    let mut t_enter = f64::NEG_INFINITY;
    let mut t_exit = f64::INFINITY;
    let mut normal = Vector3::zeros();
    for axis in 0..3 {
        let (oa, da, l, h) = (o[axis], d[axis], lo[axis], hi[axis]);
        if da.abs() < 1e-12 {
            if oa < l || oa > h {
                return None;
            }
            continue;
        }
        let (mut t0, mut t1) = ((l - oa) / da, (h - oa) / da);
        let mut n = Vector3::zeros();
        n[axis] = -da.signum();
        if t0 > t1 {
            std::mem::swap(&mut t0, &mut t1);
        }
        if t0 > t_enter {
            t_enter = t0;
            normal = n;
        }
        t_exit = t_exit.min(t1);
    }
    (t_enter <= t_exit && t_enter > 0.0).then_some((t_enter, normal))
}

/// A flat ground with obstacles. `seed` varies the grass texture.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scene {
    pub seed: u64,
    pub grass: GrassStyle,
    pub obstacles: Vec<Obstacle>,
}

/// Finest grass texture cell on the ground, m: smaller than the smallest ground footprint of
/// a DFK 21AF04 pixel at 0.75 m (≈ 1.2 mm), so point sampling sees it as independent per-pixel
/// detail at every range, as a real lawn's blades are at this resolution.
pub const GRASS_FINE_CELL_M: f64 = 0.0004;
/// Coarse grass patch size (clumps, light and shade), m.
pub const GRASS_PATCH_M: f64 = 0.02;

fn hash(mut z: u64) -> u64 {
    // splitmix64 finaliser
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn unit(seed: u64, i: i64, j: i64, k: u64) -> f64 {
    let h = hash(seed ^ hash((i as u64).wrapping_mul(0x1_0000_0001) ^ hash(j as u64 ^ (k << 56))));
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Brightness / hue tuning of the synthetic lawn (see [`grass_colour`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GrassStyle {
    /// HSV hue range, degrees (start, width).
    pub hue: (f64, f64),
    /// HSV saturation range (start, width).
    pub saturation: (f64, f64),
    /// Mean HSV value.
    pub value: f64,
    /// Half-width of the uniform per-fine-cell value noise.
    pub fine_noise: f64,
    /// Half-width of the uniform per-patch value variation.
    pub patch_noise: f64,
}

impl Default for GrassStyle {
    /// Tuned so the thesis's default model ([`crate::vision::Model::thesis_default`], hue
    /// 180° ± 2·30°, binary-texture area ≈ 36 % of a block above the Prewitt threshold 21)
    /// classifies the synthetic lawn as grass (tested in this module).
    fn default() -> Self {
        Self {
            hue: (150.0, 30.0),
            saturation: (0.45, 0.3),
            value: 0.5,
            fine_noise: 0.08,
            patch_noise: 0.08,
        }
    }
}

/// The grass colour at ground point (x, y): per 0.4 mm cell a random brightness and hue, on top
/// of a per-2 cm patch brightness.
pub fn grass_colour(seed: u64, style: &GrassStyle, x: f64, y: f64) -> [u8; 3] {
    let (i, j) = (
        (x / GRASS_FINE_CELL_M).floor() as i64,
        (y / GRASS_FINE_CELL_M).floor() as i64,
    );
    let (pi, pj) = (
        (x / GRASS_PATCH_M).floor() as i64,
        (y / GRASS_PATCH_M).floor() as i64,
    );
    let fine = 2.0 * unit(seed, i, j, 1) - 1.0;
    let patch = 2.0 * unit(seed, pi, pj, 3) - 1.0;
    let v = (style.value + style.fine_noise * fine + style.patch_noise * patch).clamp(0.02, 1.0);
    let hue = style.hue.0 + style.hue.1 * unit(seed, i, j, 2);
    let sat = style.saturation.0 + style.saturation.1 * unit(seed, i, j, 4);
    hsv_to_rgb(hue, sat, v)
}

fn hsv_to_rgb(h: f64, s: f64, v: f64) -> [u8; 3] {
    let c = v * s;
    let hp = h / 60.0;
    let x = c * (1.0 - (hp % 2.0 - 1.0).abs());
    let (r, g, b) = match hp as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    let to = |f: f64| ((f + m) * 255.0).round().clamp(0.0, 255.0) as u8;
    [to(r), to(g), to(b)]
}

/// A scene around the reference rig (`camera::reference_rig`): a grey box ahead, a red post
/// front-left, a brown trunk behind, a blue bucket front-right; every obstacle inside one
/// camera's footprint (0.67–1.8 m from the robot origin on the camera's axis).
pub fn demo_scene() -> Scene {
    let polar = |r: f64, deg: f64| (r * deg.to_radians().cos(), r * deg.to_radians().sin());
    let (px, py) = polar(1.15, 55.0);
    let (tx, ty) = polar(1.3, 185.0);
    let (bx, by) = polar(1.0, -65.0);
    Scene {
        seed: 1,
        grass: GrassStyle::default(),
        obstacles: vec![
            Obstacle::Box {
                x: 1.0,
                y: 0.05,
                size_x: 0.2,
                size_y: 0.3,
                height: 0.3,
                colour: [128, 128, 128],
            },
            Obstacle::Cylinder {
                x: px,
                y: py,
                radius: 0.04,
                height: 0.5,
                colour: [190, 40, 35],
            },
            Obstacle::Cylinder {
                x: tx,
                y: ty,
                radius: 0.12,
                height: 1.5,
                colour: [110, 75, 45],
            },
            Obstacle::Cylinder {
                x: bx,
                y: by,
                radius: 0.13,
                height: 0.3,
                colour: [40, 70, 200],
            },
        ],
    }
}

/// The nearest obstacle hit of a pixel's ray: distance, normal, colour, texture cell.
type Hit = (f64, Vector3<f64>, [u8; 3], (i64, i64));

/// Renders `scene` as camera `cal` sees it.
pub fn render(cal: &CameraCalibration, scene: &Scene) -> RgbImage {
    let model = cal.model();
    let (w, h) = (cal.intrinsics.width, cal.intrinsics.height);
    let mut img = RgbImage::new(w, h);
    let o = model.position;
    let light = Vector3::new(0.4, 0.3, 0.85).normalize();
    for v in 0..h {
        for u in 0..w {
            let Some(d) = model.pixel_ray(u as f64, v as f64) else {
                img.put_pixel(u, v, [0, 0, 0]);
                continue;
            };
            let d = d.normalize();
            let ground_t = if d.z < -1e-9 && o.z > 0.0 {
                Some(-o.z / d.z)
            } else {
                None
            };
            let mut best: Option<Hit> = None;
            for ob in &scene.obstacles {
                if let Some((t, n)) = ob.hit(o, d) {
                    if best.is_none_or(|b| t < b.0) {
                        let p = o + t * d;
                        let key = ((p.x / 0.004).floor() as i64, (p.z / 0.004).floor() as i64);
                        best = Some((t, n, ob.colour(), key));
                    }
                }
            }
            let rgb = match (best, ground_t) {
                (Some((t, n, colour, key)), g) if g.is_none_or(|gt| t < gt) => {
                    let shade = 0.55 + 0.45 * n.dot(&light).abs();
                    let noise = 0.94 + 0.12 * unit(scene.seed ^ 0xABCD, key.0, key.1, 9);
                    let f = shade * noise;
                    [
                        (colour[0] as f64 * f).min(255.0) as u8,
                        (colour[1] as f64 * f).min(255.0) as u8,
                        (colour[2] as f64 * f).min(255.0) as u8,
                    ]
                }
                (_, Some(t)) => {
                    let p = o + t * d;
                    grass_colour(scene.seed, &scene.grass, p.x, p.y)
                }
                _ => [170, 200, 235],
            };
            img.put_pixel(u, v, rgb);
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::camera::Pose;
    use crate::vision::{Model, Segmentation, Segmenter};

    fn dfk() -> CameraCalibration {
        CameraCalibration::dfk21af04(Pose::from_degrees(0.0, 0.0, 0.75, 0.0, 45.0, 0.0))
    }

    #[test]
    fn the_thesis_classifier_calls_the_synthetic_lawn_grass() {
        let img = render(&dfk(), &Scene::default());
        for stride in [31usize, 8] {
            let mut model = Model::thesis_default();
            model.stride = stride;
            let mut seg = Segmenter::new(&model, 640, 480).unwrap();
            let mut out = Segmentation::new(seg.grid());
            seg.segment(img.view(), &mut out).unwrap();
            let grass = out.grass.iter().filter(|&&g| g).count();
            assert!(
                grass * 100 >= out.grass.len() * 99,
                "stride {stride}: only {grass} of {} blocks are grass",
                out.grass.len()
            );
        }
    }

    #[test]
    fn a_grey_box_is_not_grass_and_hides_what_is_behind_it() {
        let cal = dfk();
        let scene = Scene {
            obstacles: vec![Obstacle::Box {
                x: 0.9,
                y: 0.0,
                size_x: 0.2,
                size_y: 0.4,
                height: 0.3,
                colour: [128, 128, 128],
            }],
            ..Scene::default()
        };
        let img = render(&cal, &scene);
        // The box's front face centre is imaged grey, the ground before it green.
        let m = cal.model();
        let (u, v) = m.project(Point3::new(0.8, 0.0, 0.1)).unwrap();
        let p = img.pixel(u as usize, v as usize);
        assert!(
            p[0].abs_diff(p[1]) < 10 && p[1].abs_diff(p[2]) < 10,
            "{p:?}"
        );
        let (u, v) = m.project(Point3::new(0.6, 0.0, 0.0)).unwrap();
        let p = img.pixel(u as usize, v as usize);
        assert!(p[1] > p[0], "{p:?}");
        let model = Model::thesis_default();
        let mut seg = Segmenter::new(&model, 640, 480).unwrap();
        let mut out = Segmentation::new(seg.grid());
        seg.segment(img.view(), &mut out).unwrap();
        let g = seg.grid();
        let cell = |x: f64, z: f64| {
            let (u, v) = m.project(Point3::new(x, 0.0, z)).unwrap();
            (v as usize / g.stride).min(g.rows - 1) * g.cols
                + (u as usize / g.stride).min(g.cols - 1)
        };
        assert!(!out.grass[cell(0.8, 0.15)]);
        assert!(out.grass[cell(0.5, 0.0)]);
    }

    #[test]
    fn box_and_cylinder_distances_along_the_centre_line_are_their_near_faces() {
        let b = Obstacle::Box {
            x: 1.0,
            y: 0.0,
            size_x: 0.2,
            size_y: 0.2,
            height: 0.3,
            colour: [0; 3],
        };
        assert!((b.nearest_ground_range((0.0, 0.0)) - 0.9).abs() < 1e-12);
        let c = Obstacle::Cylinder {
            x: 0.0,
            y: 1.0,
            radius: 0.1,
            height: 0.3,
            colour: [0; 3],
        };
        assert!((c.nearest_ground_range((0.0, 0.0)) - 0.9).abs() < 1e-12);
        assert!((c.bearing((0.0, 0.0)) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }
}

//! The camera model: pinhole intrinsics with OpenCV `plumb_bob` distortion, a mounting pose in
//! the robot frame, and the three maps every other geometry stage is built from — pixel → ray,
//! ray → ground point, robot point → pixel.
//!
//! Conventions, fixed here once:
//! - Pixel coordinates are OpenCV's (and ROS `camera_info`'s): the centre of pixel (i, j) is at
//!   (u, v) = (i, j), so a W×H image spans u ∈ [-0.5, W-0.5], v ∈ [-0.5, H-0.5].
//! - Optical frame (OpenCV, REP 103 `_optical`): x right, y down, z forward.
//! - Robot frame (REP 103): x forward, y left, z up, origin on the ground under the mower's
//!   centre. The ground is the plane z = 0.
//! - The pose is (x, y, z) of the camera's optical centre in the robot frame and the intrinsic
//!   Z-Y-X Euler angles (yaw, pitch, roll) of a camera *body* frame (x along the optical axis,
//!   y to the image's left, z to the image's top) relative to the robot frame:
//!   `R = Rz(yaw) · Ry(pitch) · Rx(roll)`, right-handed, radians in this struct (degrees in
//!   the config). With all angles zero the camera looks along +x, level, image top up.
//!   - yaw > 0 turns the camera to the left (counter-clockwise seen from above);
//!   - **pitch > 0 tilts the camera DOWN** (a right-handed rotation about +y, the robot's left
//!     axis, moves +x towards -z): `pitch = 45` in a config means "looking 45° below the
//!     horizon";
//!   - roll > 0 turns the image clockwise as seen from behind the camera (right side down).
//!
//! Distortion is the OpenCV / ROS `plumb_bob` model on normalised coordinates:
//! `xd = x·(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²)`,
//! `yd = y·(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2y²) + 2 p2 x y`.
//! Undistortion has no closed form; it is solved by Newton's method (the fixed-point iteration
//! OpenCV uses for `undistortPoints` stops after 5 steps and is not exact enough for the
//! 1e-6 px round trip we test).

use nalgebra::{Matrix2, Matrix3, Point3, Vector2, Vector3};

use super::GeometryError;

/// Pinhole intrinsics with `plumb_bob` distortion, in pixels (OpenCV pixel-centre convention).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub width: usize,
    pub height: usize,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

/// Mounting pose of a camera in the robot frame: metres and radians (see the module docs for
/// the angle conventions; `pitch > 0` is tilted down).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw: f64,
    pub pitch: f64,
    pub roll: f64,
}

/// Intrinsics plus mounting pose: everything needed to put a pixel on the ground.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraCalibration {
    pub intrinsics: Intrinsics,
    pub pose: Pose,
}

/// DFK 21AF04 sensor: Sony ICX098BQ, 640x480 active pixels of 5.6 µm.
pub const DFK21AF04_PIXEL_PITCH_MM: f64 = 0.0056;
/// The 4.0 mm lens the thesis's mower carried.
pub const DFK21AF04_FOCAL_MM: f64 = 4.0;
/// Mounting height of the thesis's cameras, metres.
pub const DFK21AF04_HEIGHT_M: f64 = 0.75;
/// Down-tilt of the thesis's cameras, degrees.
pub const DFK21AF04_PITCH_DEG: f64 = 45.0;

/// Largest normalised radius accepted by [`Intrinsics::undistort_normalized`]'s result before
/// it is declared outside the model's domain (≈ 84° off axis; no lens we support sees that).
const MAX_NORMALIZED_RADIUS: f64 = 10.0;

/// Focal lengths a lens can have, in pixels.
const MIN_FOCAL_PX: f64 = 1.0;
const MAX_FOCAL_PX: f64 = 1e6;
/// The largest magnitude of a `plumb_bob` distortion coefficient.
const MAX_DISTORTION: f64 = 1e3;

impl Intrinsics {
    /// The DFK 21AF04 with its 4.0 mm lens, uncalibrated: `fx = fy = 4.0 / 0.0056 = 714.29 px`,
    /// no distortion, principal point at the exact centre of the sensor.
    ///
    /// The principal point is (319.5, 239.5), not (320, 240): in the OpenCV/ROS convention the
    /// centre of pixel 0 is at 0, so the 640-pixel row spans [-0.5, 639.5] and its centre is
    /// 319.5. With it the optical axis is symmetric: the top and bottom image edges are both
    /// exactly 240 px (atan(240/714.29) = 18.57°) off axis, as the datasheet geometry says.
    /// (cx = 320 would shift the axis half a pixel, ≈ 1 mm on the ground at 0.75 m.)
    pub fn dfk21af04() -> Self {
        let f = DFK21AF04_FOCAL_MM / DFK21AF04_PIXEL_PITCH_MM;
        Self {
            width: 640,
            height: 480,
            fx: f,
            fy: f,
            cx: 319.5,
            cy: 239.5,
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        }
    }

    /// Checks that the numbers describe a usable camera; `origin` names the file or config
    /// section in the error.
    pub fn validate(&self, origin: &str) -> Result<(), GeometryError> {
        let bad = |field: &'static str, reason: String| GeometryError::Field {
            origin: origin.to_owned(),
            field,
            reason,
        };
        if self.width == 0 || self.height == 0 {
            return Err(bad(
                "width/height",
                format!("image size {}x{} is empty", self.width, self.height),
            ));
        }
        let max = crate::frame::MAX_IMAGE_SIDE;
        if self.width > max || self.height > max {
            return Err(bad(
                "width/height",
                format!(
                    "image size {}x{} is larger than any camera's ({max} on a side at most)",
                    self.width, self.height
                ),
            ));
        }
        for (field, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(
                    field,
                    format!("focal length {v} must be finite and > 0"),
                ));
            }
            // Beyond these the field of view is a few hundredths of a degree, or one pixel
            // spans 45°: no lens, a unit mistake (mm for pixels, or the reverse).
            if !(MIN_FOCAL_PX..=MAX_FOCAL_PX).contains(&v) {
                return Err(bad(
                    field,
                    format!(
                        "focal length {v} px is outside {MIN_FOCAL_PX}..={MAX_FOCAL_PX:e} (in pixels, not mm?)"
                    ),
                ));
            }
        }
        for (field, v, side) in [
            ("cx", self.cx, self.width as f64),
            ("cy", self.cy, self.height as f64),
        ] {
            if v.is_finite() && !(0.0..=side).contains(&v) {
                return Err(bad(
                    field,
                    format!("principal point {v} is outside the image (0..={side})"),
                ));
            }
        }
        for (field, v) in [
            ("k1", self.k1),
            ("k2", self.k2),
            ("p1", self.p1),
            ("p2", self.p2),
            ("k3", self.k3),
        ] {
            if v.is_finite() && v.abs() > MAX_DISTORTION {
                return Err(bad(
                    field,
                    format!("distortion coefficient {v} is beyond ±{MAX_DISTORTION} (plumb_bob)"),
                ));
            }
        }
        for (field, v) in [
            ("cx", self.cx),
            ("cy", self.cy),
            ("k1", self.k1),
            ("k2", self.k2),
            ("p1", self.p1),
            ("p2", self.p2),
            ("k3", self.k3),
        ] {
            if !v.is_finite() {
                return Err(bad(field, format!("{v} is not a finite number")));
            }
        }
        // Every pixel must be the image of one ray. Where the radial polynomial turns back
        // inside the picture, the pixels beyond its turning point are the image of no ray, and
        // ground beyond it would be imaged a second time onto real pixels: a ghost view the
        // footprint would count as seen. Radius grows towards the border, so the border decides.
        if self.has_distortion() {
            let fold = self.fold_radius();
            let (w, h) = (self.width as f64 - 0.5, self.height as f64 - 0.5);
            let border = (0..=self.width)
                .flat_map(|i| {
                    let u = i as f64 - 0.5;
                    [(u, -0.5), (u, h)]
                })
                .chain((0..=self.height).flat_map(|j| {
                    let v = j as f64 - 0.5;
                    [(-0.5, v), (w, v)]
                }));
            for (u, v) in border {
                if self
                    .undistort_within((u - self.cx) / self.fx, (v - self.cy) / self.fy, fold)
                    .is_none()
                {
                    let radial = [self.k1, self.k2, self.k3].iter().any(|&k| k != 0.0);
                    let tangential = self.p1 != 0.0 || self.p2 != 0.0;
                    let field = match (radial, tangential) {
                        (true, false) => "k1/k2/k3",
                        (false, true) => "p1/p2",
                        _ => "k1/k2/k3/p1/p2",
                    };
                    return Err(bad(
                        field,
                        format!(
                            "the distortion (k1 {}, k2 {}, k3 {}, p1 {}, p2 {}) folds back inside the {}x{} image: the pixel at ({u}, {v}) is the image of no ray (the polynomial turns back at {:.1}° off axis); check the coefficients, the focal lengths and the image size the calibration was made for",
                            self.k1,
                            self.k2,
                            self.k3,
                            self.p1,
                            self.p2,
                            self.width,
                            self.height,
                            fold.atan().to_degrees()
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The undistorted normalised radius at which the radial distortion
    /// `r (1 + k1 r² + k2 r⁴ + k3 r⁶)` stops growing ([`MAX_NORMALIZED_RADIUS`] when it grows
    /// that far). Inside it the lens maps each ray to its own point; beyond it the polynomial
    /// folds back and would image rays a second time onto pixels that belong to others.
    pub fn fold_radius(&self) -> f64 {
        // d/dr of r·radial(r²) = 1 + 3 k1 s + 5 k2 s² + 7 k3 s³ with s = r²: its first zero.
        let slope = |s: f64| 1.0 + s * (3.0 * self.k1 + s * (5.0 * self.k2 + s * 7.0 * self.k3));
        let s_max = MAX_NORMALIZED_RADIUS * MAX_NORMALIZED_RADIUS;
        const STEPS: usize = 2000;
        let mut lo = 0.0;
        for i in 1..=STEPS {
            // Finer near the axis, where real lenses turn (s up to ~4).
            let hi = s_max * (i as f64 / STEPS as f64).powi(2);
            if slope(hi) <= 0.0 {
                let mut hi = hi;
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if slope(mid) > 0.0 {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                return lo.sqrt();
            }
            lo = hi;
        }
        MAX_NORMALIZED_RADIUS
    }

    fn has_distortion(&self) -> bool {
        self.k1 != 0.0 || self.k2 != 0.0 || self.p1 != 0.0 || self.p2 != 0.0 || self.k3 != 0.0
    }

    /// Applies the `plumb_bob` distortion to undistorted normalised coordinates.
    pub fn distort_normalized(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        (xd, yd)
    }

    /// Jacobian of [`Self::distort_normalized`] at (x, y).
    fn distort_jacobian(&self, x: f64, y: f64) -> Matrix2<f64> {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        // d radial / d r2
        let dradial = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
        let dxd_dx = radial + x * dradial * 2.0 * x + 2.0 * self.p1 * y + self.p2 * 6.0 * x;
        let dxd_dy = x * dradial * 2.0 * y + 2.0 * self.p1 * x + self.p2 * 2.0 * y;
        let dyd_dx = y * dradial * 2.0 * x + self.p1 * 2.0 * x + 2.0 * self.p2 * y;
        let dyd_dy = radial + y * dradial * 2.0 * y + self.p1 * 6.0 * y + 2.0 * self.p2 * x;
        Matrix2::new(dxd_dx, dxd_dy, dyd_dx, dyd_dy)
    }

    /// Inverts the distortion: the undistorted normalised coordinates whose distortion is
    /// (xd, yd). `None` when there is no such point inside [`Self::fold_radius`] (where the
    /// polynomial folds over, outside the calibrated field of view).
    pub fn undistort_normalized(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        self.undistort_within(xd, yd, self.fold_radius())
    }

    /// [`Self::undistort_normalized`] with the fold radius already known (it costs a search).
    pub fn undistort_within(&self, xd: f64, yd: f64, fold_radius: f64) -> Option<(f64, f64)> {
        if !self.has_distortion() {
            return Some((xd, yd));
        }
        let target = Vector2::new(xd, yd);
        // Start Newton from the radial part's own inverse (bisection inside the fold radius,
        // where it is monotonic): started from (xd, yd) it can run past the fold to a ghost root.
        let rd = target.norm();
        let radial_image = |r: f64| {
            let s = r * r;
            r * (1.0 + s * (self.k1 + s * (self.k2 + s * self.k3)))
        };
        let mut p = target;
        if rd > 0.0 {
            let (mut lo, mut hi) = (0.0, fold_radius);
            if radial_image(hi) >= rd {
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if radial_image(mid) < rd {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                p = target * (0.5 * (lo + hi) / rd);
            }
        }
        for _ in 0..50 {
            let (fx, fy) = self.distort_normalized(p.x, p.y);
            let residual = Vector2::new(fx, fy) - target;
            if residual.norm() < 1e-14 {
                break;
            }
            let step = self.distort_jacobian(p.x, p.y).try_inverse()? * residual;
            p -= step;
            if !(p.x.is_finite() && p.y.is_finite()) || p.norm() > MAX_NORMALIZED_RADIUS {
                return None;
            }
        }
        let (fx, fy) = self.distort_normalized(p.x, p.y);
        if (Vector2::new(fx, fy) - target).norm() > 1e-10 {
            return None;
        }
        // A fold-over solution (beyond the fold radius, or a Jacobian not positive) is not the
        // physical one.
        if !self.in_fold_free_domain(p.x, p.y, fold_radius) {
            return None;
        }
        Some((p.x, p.y))
    }

    /// Whether undistorted normalised (x, y) lies where the lens images each ray once: inside
    /// the fold radius, with a positive Jacobian.
    pub fn in_fold_free_domain(&self, x: f64, y: f64, fold_radius: f64) -> bool {
        x.hypot(y) < fold_radius && self.distort_jacobian(x, y).determinant() > 0.0
    }

    /// Pixel → undistorted normalised coordinates (x/z, y/z in the optical frame).
    pub fn pixel_to_normalized(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        self.undistort_normalized((u - self.cx) / self.fx, (v - self.cy) / self.fy)
    }

    /// Undistorted normalised coordinates → pixel.
    pub fn normalized_to_pixel(&self, x: f64, y: f64) -> (f64, f64) {
        let (xd, yd) = self.distort_normalized(x, y);
        (self.cx + self.fx * xd, self.cy + self.fy * yd)
    }

    /// Distorts an ideal (undistorted) pixel position: the pixel where a ray that an ideal
    /// pinhole camera would image at (u, v) really lands.
    pub fn distort_pixel(&self, u: f64, v: f64) -> (f64, f64) {
        self.normalized_to_pixel((u - self.cx) / self.fx, (v - self.cy) / self.fy)
    }

    /// Inverse of [`Self::distort_pixel`].
    pub fn undistort_pixel(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        let (x, y) = self.pixel_to_normalized(u, v)?;
        Some((self.cx + self.fx * x, self.cy + self.fy * y))
    }
}

impl Pose {
    /// A pose from degrees (the config's unit) for the angles, metres for the position.
    pub fn from_degrees(x: f64, y: f64, z: f64, yaw: f64, pitch: f64, roll: f64) -> Self {
        Self {
            x,
            y,
            z,
            yaw: yaw.to_radians(),
            pitch: pitch.to_radians(),
            roll: roll.to_radians(),
        }
    }

    /// Rotation robot ← camera body (body: x optical axis, y image-left, z image-up).
    pub fn robot_from_body(&self) -> Matrix3<f64> {
        let (sy, cy) = self.yaw.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        let (sr, cr) = self.roll.sin_cos();
        let rz = Matrix3::new(cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0);
        let ry = Matrix3::new(cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp);
        let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr);
        rz * ry * rx
    }

    /// Rotation robot ← optical frame (x right, y down, z forward).
    pub fn robot_from_optical(&self) -> Matrix3<f64> {
        // body = (z_opt, -x_opt, -y_opt)
        let body_from_optical = Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        self.robot_from_body() * body_from_optical
    }

    /// The optical centre in the robot frame.
    pub fn position(&self) -> Point3<f64> {
        Point3::new(self.x, self.y, self.z)
    }
}

impl CameraCalibration {
    /// The built-in DFK 21AF04 profile ([`Intrinsics::dfk21af04`]) at the given pose. The
    /// thesis's mounting is `Pose::from_degrees(x, y, 0.75, yaw, 45.0, 0.0)`.
    pub fn dfk21af04(pose: Pose) -> Self {
        Self {
            intrinsics: Intrinsics::dfk21af04(),
            pose,
        }
    }

    /// Precomputes the rotation for repeated projections.
    pub fn model(&self) -> CameraModel {
        CameraModel {
            intrinsics: self.intrinsics,
            position: self.pose.position(),
            robot_from_optical: self.pose.robot_from_optical(),
            fold_radius: self.intrinsics.fold_radius(),
        }
    }
}

/// A [`CameraCalibration`] with its rotation precomputed: the hot form used to build projector
/// tables and to render synthetic scenes.
#[derive(Clone, Copy, Debug)]
pub struct CameraModel {
    pub intrinsics: Intrinsics,
    pub position: Point3<f64>,
    pub robot_from_optical: Matrix3<f64>,
    /// [`Intrinsics::fold_radius`], computed once.
    pub fold_radius: f64,
}

impl CameraModel {
    /// Unit-free direction (not normalised) in the robot frame of the ray through pixel (u, v).
    pub fn pixel_ray(&self, u: f64, v: f64) -> Option<Vector3<f64>> {
        let i = &self.intrinsics;
        let (x, y) = i.undistort_within((u - i.cx) / i.fx, (v - i.cy) / i.fy, self.fold_radius)?;
        Some(self.robot_from_optical * Vector3::new(x, y, 1.0))
    }

    /// Where the ray through pixel (u, v) meets the ground plane z = 0, as (x, y) in the robot
    /// frame. `None` when the ray does not point down (at or above the horizon) or the camera
    /// is not above the ground.
    pub fn pixel_to_ground(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        let d = self.pixel_ray(u, v)?;
        ray_to_ground(self.position, d)
    }

    /// Pixel at which a robot-frame point is imaged; `None` for points behind the camera.
    pub fn project(&self, p: Point3<f64>) -> Option<(f64, f64)> {
        let q = self.robot_from_optical.transpose() * (p - self.position);
        if q.z <= 1e-9 {
            return None;
        }
        Some(self.intrinsics.normalized_to_pixel(q.x / q.z, q.y / q.z))
    }

    /// Like [`Self::project`], but also returns the undistorted normalised coordinates, so a
    /// caller can reject points outside the distortion model's trustworthy domain.
    pub fn project_with_normalized(&self, p: Point3<f64>) -> Option<((f64, f64), (f64, f64))> {
        let q = self.robot_from_optical.transpose() * (p - self.position);
        if q.z <= 1e-9 {
            return None;
        }
        let n = (q.x / q.z, q.y / q.z);
        Some((self.intrinsics.normalized_to_pixel(n.0, n.1), n))
    }
}

/// Intersects a ray from `origin` along `d` with the ground plane z = 0.
pub fn ray_to_ground(origin: Point3<f64>, d: Vector3<f64>) -> Option<(f64, f64)> {
    // A ray must fall at least 1e-6 per unit length to count as reaching the ground (this
    // keeps the intersection finite; anything that shallow is far beyond any max range).
    if origin.z <= 0.0 || d.z >= -1e-6 * d.norm() {
        return None;
    }
    let s = -origin.z / d.z;
    Some((origin.x + s * d.x, origin.y + s * d.y))
}

/// The reference rig of `hw/rigs/six-dfk21af04.toml`: six DFK 21AF04 on a 0.30 m ring, 60°
/// apart, 0.75 m high, 45° down, as (camera id, calibration) in the file's order. Used by
/// `grassd freespace` when no config is given; a test checks it matches the file.
pub fn reference_rig() -> Vec<(&'static str, CameraCalibration)> {
    [
        ("front", 0.30, 0.0, 0.0),
        ("front-left", 0.15, 0.26, 60.0),
        ("rear-left", -0.15, 0.26, 120.0),
        ("rear", -0.30, 0.0, 180.0),
        ("rear-right", -0.15, -0.26, -120.0),
        ("front-right", 0.15, -0.26, -60.0),
    ]
    .into_iter()
    .map(|(id, x, y, yaw)| {
        (
            id,
            CameraCalibration::dfk21af04(Pose::from_degrees(
                x,
                y,
                DFK21AF04_HEIGHT_M,
                yaw,
                DFK21AF04_PITCH_DEG,
                0.0,
            )),
        )
    })
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intrinsics_no_lens_can_have_are_refused_naming_the_field() {
        let good = CameraCalibration::dfk21af04(Pose::from_degrees(0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
            .intrinsics;
        assert!(good.validate("t").is_ok());
        type Spoil = fn(&mut Intrinsics);
        let cases: [(Spoil, &str, &str); 6] = [
            // Refused before its border is walked for the distortion check (it took minutes).
            (
                |i| i.width = 100_000_000_000,
                "width/height",
                "larger than any camera",
            ),
            (|i| i.cx = 10_000.0, "cx", "outside the image"),
            (|i| i.fx = 1e300, "fx", "outside 1..="),
            (|i| i.fy = 1e-300, "fy", "outside 1..="),
            (|i| i.k1 = 1e300, "k1", "beyond ±1000"),
            (|i| i.cy = -1.0, "cy", "outside the image"),
        ];
        for (spoil, field, says) in cases {
            let mut i = good;
            spoil(&mut i);
            let e = i.validate("t").unwrap_err();
            assert!(
                matches!(&e, GeometryError::Field { field: f, .. } if *f == field),
                "{e}"
            );
            assert!(e.to_string().contains(says), "{e}");
        }
    }

    /// k1 = -0.3 alone: r (1 - 0.3 r²) grows while 1 - 0.9 r² > 0, so it turns back at
    /// r = sqrt(1 / 0.9) = 1.05409 and reaches at most 1.05409 x 0.7 = 0.73786 there. With
    /// fx = fy = 400 the image's corners (distorted radius 1.0) and its side edges (0.8) are
    /// beyond that: no ray lands there, and what lands near them is ghost ground imaged a
    /// second time. Such a calibration is refused; before, its side lobes read as free ground.
    #[test]
    fn a_lens_that_folds_back_inside_the_image_is_refused_naming_the_distortion() {
        let folding = Intrinsics {
            fx: 400.0,
            fy: 400.0,
            cx: 319.5,
            cy: 239.5,
            k1: -0.30,
            ..Intrinsics::dfk21af04()
        };
        assert!((folding.fold_radius() - (1.0f64 / 0.9).sqrt()).abs() < 1e-9);
        // The side edge's distorted radius 0.8 has no undistorted point inside the fold; the
        // polynomial's far, mirrored root (about -2.15) is not the ray.
        assert_eq!(folding.undistort_normalized(0.8, 0.0), None);
        let e = folding.validate("cal.toml").unwrap_err().to_string();
        assert!(
            e.contains("cal.toml")
                && e.contains("`k1/k2/k3`")
                && e.contains("folds back inside the 640x480 image"),
            "{e}"
        );
        // Tangential terms alone that fold the image back are named as such.
        let tangential = Intrinsics {
            k1: 0.0,
            p1: 1000.0,
            p2: -1000.0,
            ..folding
        };
        let e = tangential.validate("cal.toml").unwrap_err().to_string();
        assert!(e.contains("`p1/p2`") && e.contains("folds back"), "{e}");
        // A milder lens on the same sensor turns back beyond its corners and is accepted;
        // inside the fold, undistorting inverts distorting.
        let mild = Intrinsics {
            k1: -0.145,
            ..folding
        };
        assert!(mild.validate("cal.toml").is_ok());
        let (x, y) = mild
            .undistort_normalized(0.8, 0.6)
            .expect("the corner's ray");
        assert!(x.hypot(y) < mild.fold_radius());
        let (xd, yd) = mild.distort_normalized(x, y);
        assert!((xd - 0.8).abs() < 1e-9 && (yd - 0.6).abs() < 1e-9);
    }

    #[test]
    fn the_pose_angles_follow_the_documented_signs() {
        let ray = |pose: Pose, u: f64, v: f64| {
            CameraCalibration::dfk21af04(pose)
                .model()
                .pixel_ray(u, v)
                .unwrap()
                .normalize()
        };
        let c = (319.5, 239.5);
        // level, forward: the axis is +x, image right is -y (robot's right), image up is +z
        let level = Pose::from_degrees(0.0, 0.0, 1.0, 0.0, 0.0, 0.0);
        assert!((ray(level, c.0, c.1) - Vector3::x()).norm() < 1e-12);
        assert!(ray(level, 600.0, c.1).y < 0.0);
        assert!(ray(level, c.0, 10.0).z > 0.0);
        // pitch > 0 looks down
        assert!(ray(Pose::from_degrees(0.0, 0.0, 1.0, 0.0, 30.0, 0.0), c.0, c.1).z < -0.49);
        // yaw > 0 turns left (+y)
        assert!(ray(Pose::from_degrees(0.0, 0.0, 1.0, 30.0, 0.0, 0.0), c.0, c.1).y > 0.49);
        // roll > 0: the image's right side goes down
        assert!(
            ray(
                Pose::from_degrees(0.0, 0.0, 1.0, 0.0, 0.0, 10.0),
                639.5,
                c.1
            )
            .z < 0.0
        );
    }

    #[test]
    fn projecting_a_ground_point_returns_the_pixel_it_came_from() {
        let cal = CameraCalibration {
            intrinsics: Intrinsics {
                k1: -0.3,
                k2: 0.1,
                p1: 0.001,
                p2: -0.0005,
                k3: -0.02,
                ..Intrinsics::dfk21af04()
            },
            pose: Pose::from_degrees(0.2, -0.1, 0.75, 20.0, 45.0, 2.0),
        };
        let m = cal.model();
        for (u, v) in [(0.0, 479.0), (319.5, 239.5), (639.0, 100.0), (50.0, 20.0)] {
            let (x, y) = m.pixel_to_ground(u, v).unwrap();
            let (pu, pv) = m.project(Point3::new(x, y, 0.0)).unwrap();
            assert!(
                (pu - u).abs() < 1e-6 && (pv - v).abs() < 1e-6,
                "({u},{v}) -> ({pu},{pv})"
            );
        }
    }
}

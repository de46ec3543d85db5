//! Where a camera's calibration comes from: the config's `CalibrationConfig` (a built-in
//! profile, a ROS `camera_info` YAML, an intrinsics TOML file, or inline intrinsics, plus the
//! mounting pose in degrees) and the two file formats.
//!
//! The YAML reader accepts exactly what ROS `camera_calibration` writes (`image_width`,
//! `image_height`, `camera_name`, `camera_matrix`, `distortion_model`,
//! `distortion_coefficients`, `rectification_matrix`, `projection_matrix`, each matrix as
//! `{rows, cols, data}`), checks the shapes, and refuses anything that is not a monocular
//! `plumb_bob` calibration. The TOML intrinsics file (`hw/profiles/dfk21af04.toml`,
//! `fixtures/calibration/*.toml`) carries the same numbers under readable names. Every error
//! names the file (or config section) and the field.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::camera::{CameraCalibration, Intrinsics, Pose};
use super::GeometryError;

/// A camera's calibration as written in the config (TOML, kebab-case):
///
/// ```toml
/// # exactly one intrinsics source:
/// profile = "dfk21af04"                 # built-in profile
/// # camera-info = "front.yaml"          # ROS camera_info YAML (relative to the config's dir)
/// # intrinsics-file = "front.toml"      # intrinsics TOML file (same keys as [intrinsics])
/// # [intrinsics]                        # inline
/// # width = 640 … (see IntrinsicsConfig)
/// [pose]                                # robot frame REP 103; metres and DEGREES
/// x = 0.30
/// y = 0.0
/// z = 0.75
/// yaw = 0.0      # > 0 turns left
/// pitch = 45.0   # > 0 tilts DOWN: 45 = looking 45° below the horizon
/// roll = 0.0
/// ```
#[derive(Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct CalibrationConfig {
    /// Built-in profile name (`"dfk21af04"`).
    #[serde(default)]
    pub profile: Option<String>,
    /// Path of a ROS `camera_info` YAML file, relative to the config file's directory.
    #[serde(default)]
    pub camera_info: Option<PathBuf>,
    /// Path of an intrinsics TOML file, relative to the config file's directory.
    #[serde(default)]
    pub intrinsics_file: Option<PathBuf>,
    /// Inline intrinsics.
    #[serde(default)]
    pub intrinsics: Option<IntrinsicsConfig>,
    /// Mounting pose.
    pub pose: PoseConfig,
}

/// The farthest a camera may be mounted from the robot's origin, in metres on each axis.
pub const MAX_MOUNT_M: f64 = 100.0;

/// Mounting pose in the config: metres, and degrees for the angles (`pitch > 0` = down).
#[derive(Deserialize, Clone, Copy, Debug, PartialEq)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct PoseConfig {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    /// Degrees, > 0 turns the camera left (counter-clockwise seen from above).
    pub yaw: f64,
    /// Degrees, > 0 tilts the camera down.
    pub pitch: f64,
    /// Degrees, > 0 turns the image clockwise seen from behind the camera.
    #[serde(default)]
    pub roll: f64,
}

impl PoseConfig {
    pub fn to_pose(&self) -> Pose {
        Pose::from_degrees(self.x, self.y, self.z, self.yaw, self.pitch, self.roll)
    }
}

/// Intrinsics in TOML (inline `[intrinsics]` or a whole intrinsics file). Distortion
/// coefficients default to 0 (an ideal lens); everything else is required.
#[derive(Deserialize, Clone, Copy, Debug, PartialEq)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct IntrinsicsConfig {
    pub width: usize,
    pub height: usize,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    #[serde(default)]
    pub k1: f64,
    #[serde(default)]
    pub k2: f64,
    #[serde(default)]
    pub p1: f64,
    #[serde(default)]
    pub p2: f64,
    #[serde(default)]
    pub k3: f64,
}

impl IntrinsicsConfig {
    pub fn to_intrinsics(&self) -> Intrinsics {
        Intrinsics {
            width: self.width,
            height: self.height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            k1: self.k1,
            k2: self.k2,
            p1: self.p1,
            p2: self.p2,
            k3: self.k3,
        }
    }
}

/// An intrinsics TOML file: optional descriptive `camera-name` / `description`, then
/// `[intrinsics]`.
#[derive(Deserialize, Clone, Debug)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct IntrinsicsFile {
    #[serde(default)]
    #[allow(dead_code)]
    camera_name: Option<String>,
    #[serde(default)]
    #[allow(dead_code)]
    description: Option<String>,
    intrinsics: IntrinsicsConfig,
}

impl CalibrationConfig {
    /// Resolves the intrinsics source (files relative to `base_dir`, normally the directory of
    /// the config file) and converts the pose to radians.
    ///
    /// # Errors
    /// None or more than one intrinsics source, an unknown profile, an unreadable or invalid
    /// file (the error names the file and the field), or non-finite / non-positive numbers.
    pub fn resolve(&self, base_dir: &Path) -> Result<CameraCalibration, GeometryError> {
        let sources = [
            self.profile.is_some(),
            self.camera_info.is_some(),
            self.intrinsics_file.is_some(),
            self.intrinsics.is_some(),
        ]
        .iter()
        .filter(|&&s| s)
        .count();
        if sources != 1 {
            return Err(GeometryError::Field {
                origin: "calibration".into(),
                field: "profile/camera-info/intrinsics-file/intrinsics",
                reason: format!("exactly one intrinsics source must be given, found {sources}"),
            });
        }
        let intrinsics = if let Some(name) = &self.profile {
            builtin_profile(name)?
        } else if let Some(p) = &self.camera_info {
            CameraCalibration::load_camera_info_yaml(&base_dir.join(p))?
        } else if let Some(p) = &self.intrinsics_file {
            CameraCalibration::load_intrinsics_toml(&base_dir.join(p))?
        } else if let Some(i) = &self.intrinsics {
            let i = i.to_intrinsics();
            i.validate("calibration.intrinsics")?;
            i
        } else {
            unreachable!("exactly one source checked above")
        };
        let p = &self.pose;
        // Metres on a robot and degrees of a turn: a value past these is a typo (a yaw of 1e20
        // degrees, a camera 1 km from the robot), and below the ground nothing can be seen.
        for (field, v, lo, hi) in [
            ("x", p.x, -MAX_MOUNT_M, MAX_MOUNT_M),
            ("y", p.y, -MAX_MOUNT_M, MAX_MOUNT_M),
            ("z", p.z, 0.0, MAX_MOUNT_M),
            ("yaw", p.yaw, -360.0, 360.0),
            ("pitch", p.pitch, -360.0, 360.0),
            ("roll", p.roll, -360.0, 360.0),
        ] {
            let reason = if !v.is_finite() {
                format!("{v} is not a finite number")
            } else if field == "z" && v <= 0.0 {
                format!("{v} m: the camera must be above the ground (z > 0)")
            } else if !(lo..=hi).contains(&v) {
                let unit = if matches!(field, "x" | "y" | "z") {
                    " m"
                } else {
                    "°"
                };
                format!("{v}{unit} is not in {lo}..={hi}")
            } else {
                continue;
            };
            return Err(GeometryError::Field {
                origin: "calibration.pose".into(),
                field,
                reason,
            });
        }
        Ok(CameraCalibration {
            intrinsics,
            pose: p.to_pose(),
        })
    }
}

/// The intrinsics of a built-in profile by name.
pub fn builtin_profile(name: &str) -> Result<Intrinsics, GeometryError> {
    match name {
        "dfk21af04" => Ok(Intrinsics::dfk21af04()),
        other => Err(GeometryError::UnknownProfile {
            name: other.to_owned(),
        }),
    }
}

/// `{rows, cols, data}` as camera_calibration writes every matrix.
#[derive(Deserialize, Debug)]
struct YamlMatrix {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

/// The camera_calibration YAML layout (ROS 1 `camera_calibration_parsers` / ROS 2 the same).
#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct CameraInfoYaml {
    image_width: usize,
    image_height: usize,
    #[serde(default)]
    #[allow(dead_code)]
    camera_name: Option<String>,
    camera_matrix: YamlMatrix,
    distortion_model: String,
    distortion_coefficients: YamlMatrix,
    #[serde(default)]
    rectification_matrix: Option<YamlMatrix>,
    #[serde(default)]
    projection_matrix: Option<YamlMatrix>,
}

fn check_matrix(
    path: &Path,
    field: &'static str,
    m: &YamlMatrix,
    rows: usize,
    cols: usize,
) -> Result<(), GeometryError> {
    if m.rows != rows || m.cols != cols || m.data.len() != rows * cols {
        return Err(GeometryError::Field {
            origin: path.display().to_string(),
            field,
            reason: format!(
                "expected a {rows}x{cols} matrix, got rows={} cols={} with {} values",
                m.rows,
                m.cols,
                m.data.len()
            ),
        });
    }
    Ok(())
}

impl CameraCalibration {
    /// Reads the intrinsics from a ROS `camera_info` YAML file as written by
    /// `camera_calibration` (monocular, `plumb_bob`).
    ///
    /// # Errors
    /// The file cannot be read or parsed, a matrix has the wrong shape, the distortion model is
    /// not `plumb_bob`, the rectification is not the identity (a stereo calibration: use the
    /// rectified stream's projection instead), or a number is invalid. The error names the
    /// file and the field.
    pub fn load_camera_info_yaml(path: &Path) -> Result<Intrinsics, GeometryError> {
        let text = read_text(path)?;
        // The YAML parser's time grows with the square of the nesting: refused before it.
        if let Some(depth) = flow_nesting_over(&text, MAX_FLOW_NESTING) {
            return Err(GeometryError::Parse {
                path: path.to_owned(),
                reason: format!(
                    "brackets nested {depth} deep, more than the {MAX_FLOW_NESTING} a calibration may have (camera_info needs 1)"
                ),
            });
        }
        let y: CameraInfoYaml = serde_yaml::from_str(&text).map_err(|e| GeometryError::Parse {
            path: path.to_owned(),
            reason: e.to_string(),
        })?;
        let origin = path.display().to_string();
        check_matrix(path, "camera_matrix", &y.camera_matrix, 3, 3)?;
        let k = &y.camera_matrix.data;
        if k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
            return Err(GeometryError::Field {
                origin,
                field: "camera_matrix",
                reason: format!("expected [fx, 0, cx, 0, fy, cy, 0, 0, 1] (no skew), got {k:?}"),
            });
        }
        if y.distortion_model != "plumb_bob" {
            return Err(GeometryError::Field {
                origin,
                field: "distortion_model",
                reason: format!(
                    "only plumb_bob (k1, k2, p1, p2, k3) is supported, got {:?}",
                    y.distortion_model
                ),
            });
        }
        let d = &y.distortion_coefficients;
        if d.rows != 1 || d.data.len() != d.cols || !(d.cols == 5 || d.cols == 4) {
            return Err(GeometryError::Field {
                origin,
                field: "distortion_coefficients",
                reason: format!(
                    "plumb_bob needs a 1x5 (or 1x4) matrix, got rows={} cols={} with {} values",
                    d.rows,
                    d.cols,
                    d.data.len()
                ),
            });
        }
        if let Some(r) = &y.rectification_matrix {
            check_matrix(path, "rectification_matrix", r, 3, 3)?;
            let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
            if r.data
                .iter()
                .zip(identity)
                .any(|(a, b)| (a - b).abs() > 1e-9)
            {
                return Err(GeometryError::Field {
                    origin,
                    field: "rectification_matrix",
                    reason: "not the identity: stereo-rectified calibrations are not supported"
                        .into(),
                });
            }
        }
        if let Some(p) = &y.projection_matrix {
            check_matrix(path, "projection_matrix", p, 3, 4)?;
        }
        let intr = Intrinsics {
            width: y.image_width,
            height: y.image_height,
            fx: k[0],
            fy: k[4],
            cx: k[2],
            cy: k[5],
            k1: d.data[0],
            k2: d.data[1],
            p1: d.data[2],
            p2: d.data[3],
            k3: d.data.get(4).copied().unwrap_or(0.0),
        };
        intr.validate(&origin)?;
        Ok(intr)
    }

    /// Reads the intrinsics from a TOML intrinsics file (`[intrinsics]` with width, height,
    /// fx, fy, cx, cy, k1, k2, p1, p2, k3; optional top-level `camera-name`, `description`).
    ///
    /// # Errors
    /// Unreadable file, TOML syntax or unknown/missing key (the message names the key and
    /// line), or invalid numbers.
    pub fn load_intrinsics_toml(path: &Path) -> Result<Intrinsics, GeometryError> {
        let text = read_text(path)?;
        let f: IntrinsicsFile = toml::from_str(&text).map_err(|e| GeometryError::Parse {
            path: path.to_owned(),
            reason: e.to_string(),
        })?;
        let intr = f.intrinsics.to_intrinsics();
        intr.validate(&path.display().to_string())?;
        Ok(intr)
    }
}
/// The largest calibration file read: a camera_info YAML or intrinsics TOML is under 2 KB.
const MAX_CALIBRATION_FILE: u64 = 64 << 10;

/// The deepest `[`/`{` nesting a calibration's YAML may have.
const MAX_FLOW_NESTING: usize = 16;

/// How deep `[`/`{` brackets outside quotes and comments nest in `text`, when deeper than
/// `max` (else `None`).
fn flow_nesting_over(text: &str, max: usize) -> Option<usize> {
    let (mut depth, mut deepest) = (0usize, 0usize);
    for line in text.lines() {
        let mut quote = None;
        let mut prev = ' ';
        for c in line.chars() {
            match (quote, c) {
                (None, '#') if prev.is_whitespace() => break,
                (None, '"' | '\'') => quote = Some(c),
                (Some('"'), '"') if prev != '\\' => quote = None,
                (Some('\''), '\'') => quote = None,
                (None, '[' | '{') => {
                    depth += 1;
                    deepest = deepest.max(depth);
                }
                (None, ']' | '}') => depth = depth.saturating_sub(1),
                _ => {}
            }
            prev = c;
        }
    }
    (deepest > max).then_some(deepest)
}

/// A calibration file's text (bounded, a regular file), the error naming the file.
fn read_text(path: &Path) -> Result<String, GeometryError> {
    crate::frame::read_input_text(path, MAX_CALIBRATION_FILE).map_err(|error| GeometryError::Read {
        path: path.to_owned(),
        error,
    })
}

//! Geometry: from a camera's grass mask to a 360° polar freespace around the mower.
//!
//! The controller does not steer on pixels; it needs what a LIDAR gives — per bearing, how far
//! the mower can drive. This module owns the chain that turns block masks into that:
//! - [`camera`]: pinhole + `plumb_bob` distortion, the mounting pose (REP 103 robot frame,
//!   **pitch > 0 = tilted down**), pixel ↔ ray ↔ ground maps, the built-in DFK 21AF04 profile;
//! - [`calibration`]: the config's [`CalibrationConfig`] and the ROS `camera_info` YAML /
//!   TOML readers;
//! - [`projector`]: [`GroundProjector`], per camera + grid tables computed once at startup so a
//!   frame's scan is an allocation-free table walk;
//! - [`polar`]: [`BinSpec`], [`PolarScan`] and [`fuse`] (nearer obstacle wins, stale cameras
//!   contribute nothing, uncovered bins are UNKNOWN with NaN range);
//! - [`plot`]: [`render_polar_png`], the top-down picture (thesis Fig. 4 style);
//! - [`synth`]: a synthetic ground + obstacle renderer through the same camera model, for tests
//!   and fixtures.
//!
//! All ranges are metres from the robot origin (the ground point under the mower's centre) and
//! all bearings are from there, counter-clockwise from +x — not from the cameras, which sit
//! off-centre on a rig.

use std::path::PathBuf;

pub mod calibration;
pub mod camera;
pub mod plot;
pub mod polar;
pub mod projector;
pub mod synth;

pub use calibration::{CalibrationConfig, IntrinsicsConfig, PoseConfig};
pub use camera::{reference_rig, CameraCalibration, CameraModel, Intrinsics, Pose};
pub use plot::render_polar_png;
pub use polar::{fuse, BinSpec, PolarScan};
pub use projector::{ContactRow, GroundProjector, ProjectorOptions, DEFAULT_MAX_RANGE};

/// Why a calibration, grid or plot could not be used. File errors name the file; field errors
/// name the file (or config section) and the field.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GeometryError {
    /// (The I/O error is part of the message and deliberately not a `#[source]`, so `{:#}`
    /// prints it once.)
    #[error("{}: cannot read: {error}", path.display())]
    Read {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{}: cannot parse: {reason}", path.display())]
    Parse { path: PathBuf, reason: String },
    #[error("{origin}: field `{field}`: {reason}")]
    Field {
        origin: String,
        field: &'static str,
        reason: String,
    },
    #[error("unknown camera profile {name:?} (built in: \"dfk21af04\")")]
    UnknownProfile { name: String },
    #[error("bins: {reason}")]
    Bins { reason: String },
    #[error("grid: {reason}")]
    Grid { reason: String },
    #[error("no ground in view: {reason}")]
    NoGround { reason: String },
    #[error("{}: cannot write plot: {reason}", path.display())]
    Plot { path: PathBuf, reason: String },
}

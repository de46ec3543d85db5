//! The daemon's configuration: one TOML file, parsed into a raw mirror of the file and then
//! resolved into a validated [`Config`] that nothing can misread.
//!
//! Shape (ripgrep's low → high split): [`RawConfig`] mirrors the TOML exactly
//! (`kebab-case`, `deny_unknown_fields`, so a typo is an error and never a silently ignored
//! key); [`Config::from_toml_str`] turns it into [`Config`]: durations instead of milliseconds,
//! paths resolved against the config file's folder, camera ids unique, every camera has a
//! calibration, every backend was compiled in, the model file is readable. Nothing past this
//! module sees a `RawConfig`.
//!
//! Every error is a [`ConfigError`] that names the file, the line and the dotted key
//! (`grassd.toml:14: camera[1].source.backend: …`), because the person reading it is standing
//! next to a mower with a laptop: `toml` gives byte spans, [`locate`] turns them into
//! line + key path, and fields whose *value* is checked later keep their span
//! ([`toml::Spanned`]) for the same purpose.
//!
//! The camera source, calibration and publish sections are the serde types of the modules that
//! own them (`capture`, `geometry`, `publish`); this module only places them and checks what
//! needs the whole file (ids, backends, files).
//!
//! [`Config::builtin_demo`] is the configuration used when no config file exists: six replay
//! cameras on the bundled fixtures, laid out like the reference rig. The fixtures folder is
//! found at run time ([`fixtures_dir`]): `$GRASSD_FIXTURES`, then `fixtures/` or
//! `../share/grassd/fixtures/` next to the executable, then the source tree it was built
//! from (`CARGO_MANIFEST_DIR/fixtures`, so `cargo run` works from anywhere).

pub mod locate;

use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;
use toml::Spanned;

use crate::frame::MAX_IMAGE_SIDE;

pub use locate::Location;

pub use crate::capture::SourceConfig;
pub use crate::geometry::CalibrationConfig;
pub use crate::publish::PublishConfig;

/// Default per-camera staleness timeout: a camera whose newest result is older than this
/// counts as stale, its sector goes UNKNOWN (DESIGN.md: "within its timeout (default 100 ms)").
pub const DEFAULT_CAMERA_TIMEOUT: Duration = Duration::from_millis(100);
/// The longest staleness timeout a config may set: a camera's result older than this must
/// never count as the current view (a mower crosses metres in that time).
pub const MAX_CAMERA_TIMEOUT_MS: u64 = 5000;
/// The longest `ready-timeout-ms` and `reopen-backoff-max-ms`: ten minutes.
const MAX_FAIL_SAFE_MS: u64 = 600_000;
/// How long startup waits for a camera's first frame before declaring it down (READY=1 is sent
/// when every camera delivered a frame or was declared down).
pub const DEFAULT_READY_TIMEOUT: Duration = Duration::from_secs(5);
/// Name used as the "file" of the built-in demo configuration in messages.
pub const BUILTIN_ORIGIN: &str = "<built-in demo config>";

// ---------------------------------------------------------------------------------------------
// Errors

/// A config file could not be used. Displays as `FILE:LINE: KEY: reason`.
#[derive(Debug)]
pub struct ConfigError {
    /// The config file (or [`BUILTIN_ORIGIN`]).
    pub file: PathBuf,
    /// 1-based line, when the problem is at a place in the file.
    pub line: Option<usize>,
    /// Dotted key path (`camera[1].source.backend`); empty for whole-file problems.
    pub key: String,
    /// What is wrong.
    pub kind: ConfigErrorKind,
}

/// What is wrong with a config.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigErrorKind {
    /// The file could not be read.
    #[error("cannot read config file: {0}")]
    Read(std::io::Error),
    /// TOML syntax error, unknown key, wrong type or bad value as reported by the parser.
    #[error("{message}")]
    Parse { message: String },
    /// Two cameras share an id (ids name services and must be unique).
    #[error("duplicate camera id {id:?} (first used on line {first_line})")]
    DuplicateCameraId { id: String, first_line: usize },
    /// A camera has no `[camera.calibration]`: without it its mask cannot be put on the ground.
    #[error("camera {camera:?} has no calibration (add [camera.calibration] with profile = \"dfk21af04\", camera-info = \"file.yaml\" or inline intrinsics, and a pose)")]
    MissingCalibration { camera: String },
    /// The calibration could not be resolved.
    #[error("camera {camera:?}: {reason}")]
    BadCalibration { camera: String, reason: String },
    /// The config names a camera backend this binary was built without.
    #[error("camera {camera:?}: backend {backend:?} is not built into this grassd (rebuild with `--features {backend}`)")]
    BackendNotBuilt { camera: String, backend: String },
    /// The model file is missing or unreadable.
    #[error("model file {path} cannot be used: {reason}")]
    UnreadableModel { path: PathBuf, reason: String },
    /// Any other invalid value, with the reason.
    #[error("{reason}")]
    Invalid { reason: String },
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        if !self.key.is_empty() {
            write!(f, ": {}", self.key)?;
        }
        write!(f, ": {}", self.kind)
    }
}

impl std::error::Error for ConfigError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        // The kind (including an I/O error's text) is already part of the message; returning
        // it as the source too would print it twice under `{:#}`.
        None
    }
}

/// Builds errors that point into one document.
struct Doc<'a> {
    text: &'a str,
    file: &'a Path,
    opts: &'a LoadOptions,
}

/// Knobs of config loading that are not in the file.
#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    /// Treat these backends as not built, in addition to the ones really missing.
    pub pretend_not_built: Vec<String>,
    /// Accept camera backends this binary was built without: for tools that read a rig
    /// (calibrations, bins, model) and never open its cameras (`grassd freespace`).
    pub cameras_not_opened: bool,
    /// A model given outside the file (`grassd freespace --model`), checked against every
    /// camera in place of the file's `model`, which is then not read.
    pub model_instead: Option<(PathBuf, crate::vision::Model)>,
}

impl Doc<'_> {
    fn at(&self, offset: usize, kind: ConfigErrorKind) -> ConfigError {
        let loc = locate::locate(self.text, offset);
        ConfigError {
            file: self.file.to_path_buf(),
            line: Some(loc.line),
            key: loc.key,
            kind,
        }
    }

    /// At the line defining `key` inside the table `span` starts (see
    /// [`locate::table_extent`]), else at the table's own line ([`Self::at_table`]).
    fn at_key(&self, span: Range<usize>, key: &str, kind: ConfigErrorKind) -> ConfigError {
        let table = locate::table_path(self.text, span.clone()).key;
        let extent = locate::table_extent(self.text, span.clone());
        // `faults.at-frame` (a source's own deserializer names the path): its last key, in
        // the table or its sub-tables; `faults` alone may be a `[[camera.source.faults]]`.
        let last = key.rsplit('.').next().unwrap_or(key);
        let found = locate::find_key_in(self.text, span.clone(), last, Some(&table))
            .or_else(|| locate::find_key_in(self.text, extent.clone(), last, Some(&table)))
            .or_else(|| locate::find_header_in(self.text, extent, key));
        match found {
            Some(loc) => ConfigError {
                file: self.file.to_path_buf(),
                line: Some(loc.line),
                key: loc.key,
                kind,
            },
            None => self.at_table(span, kind),
        }
    }

    /// At the line `span` starts on, named by the table it is the value of
    /// ([`locate::table_path`]: `camera[0].source` for a dotted `source.dir = …`, not
    /// `camera[0].source.dir`).
    fn at_table(&self, span: Range<usize>, kind: ConfigErrorKind) -> ConfigError {
        let loc = locate::table_path(self.text, span);
        ConfigError {
            file: self.file.to_path_buf(),
            line: Some(loc.line),
            key: loc.key,
            kind,
        }
    }

    fn invalid(&self, span: Range<usize>, reason: impl Into<String>) -> ConfigError {
        self.at(
            span.start,
            ConfigErrorKind::Invalid {
                reason: reason.into(),
            },
        )
    }

    /// A serde/TOML error: point at the key the message names when there is one (unknown or
    /// missing field), else at the span's start.
    fn parse_error(&self, err: &toml::de::Error) -> ConfigError {
        let mut message = err.message().trim().to_string();
        // The TOML crate hands a date or time to serde as a map: say what the file holds.
        if let Some(span) = err.span() {
            let value = self.text.get(span).unwrap_or("");
            if message.starts_with("invalid type: map") && looks_like_toml_datetime(value) {
                message = message.replacen("invalid type: map", "invalid type: date/time", 1);
            }
        }
        let kind = ConfigErrorKind::Parse {
            message: message.clone(),
        };
        let Some(span) = err.span() else {
            return ConfigError {
                file: self.file.to_path_buf(),
                line: None,
                key: String::new(),
                kind,
            };
        };
        if let Some(field) = quoted_after(&message, "unknown field `") {
            return self.at_key(span, &field, kind);
        }
        if let Some(variant) = quoted_after(&message, "unknown variant `") {
            // The value of `backend = "…"` or of a fault's `kind` (also in a
            // `[[camera.source.faults]]` table): the line where it stands quoted, outside a
            // comment.
            let table = locate::table_extent(self.text, span.clone());
            if let Some(at) = locate::find_quoted_value(self.text, table, &variant) {
                return self.at(at, kind);
            }
        }
        // A camera source's own table (see `SourceConfig`'s Deserialize): "… in `fps`".
        if let Some(field) = quoted_after(&message, "in `") {
            // `invalid type: string "x"`: the line with that value, if one holds it.
            if let Some(v) = quoted_string_after(&message, "invalid type: string ") {
                let extent = locate::table_extent(self.text, span.clone());
                let last = field.rsplit('.').next().unwrap_or(&field);
                if let Some(loc) = locate::find_key_with_value(self.text, extent, last, &v) {
                    return ConfigError {
                        file: self.file.to_path_buf(),
                        line: Some(loc.line),
                        key: loc.key,
                        kind,
                    };
                }
            }
            return self.at_key(span, &field, kind);
        }
        // `SourceConfig`'s own check of its `backend` key.
        if message.starts_with("backend must be") {
            return self.at_key(span, "backend", kind);
        }
        if let Some(field) = quoted_after(&message, "missing field `") {
            let mut e = self.at_table(span, kind);
            e.key = if e.key.is_empty() {
                field
            } else {
                format!("{}.{field}", e.key)
            };
            return e;
        }
        self.at_table(span, kind)
    }
}

/// The `"…"` right after `prefix` in `message`, quotes included (serde's `string "x"`).
fn quoted_string_after(message: &str, prefix: &str) -> Option<String> {
    let rest = message.get(message.find(prefix)? + prefix.len()..)?;
    let body = rest.strip_prefix('"')?;
    Some(format!("\"{}\"", &body[..body.find('"')?]))
}

/// A TOML date, time or date-time as written (`1979-05-27`, `07:32:00`, `1979-05-27T07:32Z`).
fn looks_like_toml_datetime(value: &str) -> bool {
    let b = value.trim().as_bytes();
    let digits =
        |r: std::ops::Range<usize>| b.get(r).is_some_and(|d| d.iter().all(u8::is_ascii_digit));
    (digits(0..4) && b.get(4) == Some(&b'-'))
        || (digits(0..2) && b.get(2) == Some(&b':') && digits(3..5))
}

fn quoted_after(message: &str, prefix: &str) -> Option<String> {
    let rest = &message[message.find(prefix)? + prefix.len()..];
    Some(rest[..rest.find('`')?].to_string())
}

/// Upper bound of `bands-per-frame`: more helper threads than this per worker only add wake-up
/// latency on any mower PC.
pub const MAX_BANDS_PER_FRAME: usize = 16;

// ---------------------------------------------------------------------------------------------
// Raw mirror of the file

/// The TOML file exactly as written. See `systemd/grassd.toml` for a commented example.
#[derive(Debug, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct RawConfig {
    /// tracing filter used when `RUST_LOG` is unset, e.g. `"info"` or `"grassd=debug"`.
    pub log_level: Option<Spanned<String>>,
    /// Grass model file (relative to the config file), or `"builtin:thesis"` (the default).
    pub model: Option<Spanned<String>>,
    /// Worker threads; 0 or absent = number of CPUs (divided by `bands-per-frame`).
    pub workers: Option<Spanned<usize>>,
    /// Cores one frame's vision work is split over (bands of block rows; 1 or absent = not
    /// split). Each worker then keeps `bands-per-frame − 1` helper threads.
    pub bands_per_frame: Option<Spanned<usize>>,
    /// Frames waiting per camera before the oldest is dropped (freshest wins).
    pub queue_depth: Option<Spanned<usize>>,
    /// Frame buffers per camera in the pool (0 or absent = queue-depth + workers + 2).
    pub buffers_per_camera: Option<Spanned<usize>>,
    /// iceoryx2 node name.
    pub node_name: Option<Spanned<String>>,
    #[serde(default)]
    pub freespace: RawFreespace,
    #[serde(default)]
    pub fail_safe: RawFailSafe,
    pub publish: Option<Spanned<PublishConfig>>,
    #[serde(default, rename = "camera")]
    pub cameras: Vec<Spanned<RawCamera>>,
}

/// `[freespace]`: the polar bins of the fused output.
#[derive(Debug, Default, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct RawFreespace {
    /// Number of bins over 360° (default 720, at most `msg::MAX_BINS`).
    pub bins: Option<Spanned<usize>>,
    /// Bearing of the start of bin 0 in degrees (default -180).
    pub angle_min_deg: Option<Spanned<f64>>,
    /// Fused freespace published at least this often, also without new frames (default 50).
    pub rate_hz: Option<Spanned<f64>>,
}

/// `[fail-safe]`: timeouts and backoff.
#[derive(Debug, Default, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct RawFailSafe {
    /// Default staleness timeout per camera (ms, default 100).
    pub camera_timeout_ms: Option<Spanned<u64>>,
    /// Wait for a camera's first frame before declaring it down at startup (ms, default 5000).
    pub ready_timeout_ms: Option<Spanned<u64>>,
    /// First reopen delay after a camera is lost (ms, default 100).
    pub reopen_backoff_initial_ms: Option<Spanned<u64>>,
    /// Reopen delay cap (ms, default 5000).
    pub reopen_backoff_max_ms: Option<Spanned<u64>>,
    /// Period of the INFO stats line (s, default 10).
    pub stats_interval_s: Option<Spanned<f64>>,
}

/// One `[[camera]]`.
#[derive(Debug, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct RawCamera {
    /// Unique id; names the services (`grassd/<id>/mask`).
    pub id: Spanned<String>,
    /// Frame size the source delivers (default 640x480).
    pub width: Option<Spanned<usize>>,
    pub height: Option<Spanned<usize>>,
    /// Staleness timeout of this camera (ms; default `fail-safe.camera-timeout-ms`).
    pub timeout_ms: Option<Spanned<u64>>,
    /// This camera's grass model (relative to the config file, or `"builtin:thesis"`) in place
    /// of the top-level `model`: one `grassd calibrate` re-chose for this camera.
    pub model: Option<Spanned<String>>,
    /// `[camera.source]`: backend, device selector, format, rate, controls.
    pub source: Spanned<SourceConfig>,
    /// `[camera.calibration]`: profile or intrinsics, and pose.
    pub calibration: Option<Spanned<CalibrationConfig>>,
}

// ---------------------------------------------------------------------------------------------
// Validated config

/// Where the grass model comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum ModelSource {
    /// The thesis's Table 1/4 values, 31x31 blocks (`vision::Model::thesis_default()`).
    ThesisDefault,
    /// A model file (absolute path, checked readable).
    File(PathBuf),
}

impl ModelSource {
    /// The model as a config names it: `builtin:thesis` or the file's path.
    pub fn name(&self) -> String {
        match self {
            ModelSource::ThesisDefault => crate::vision::model::BUILTIN_THESIS.to_string(),
            ModelSource::File(p) => p.display().to_string(),
        }
    }
}

/// Polar bins of the fused freespace.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FreespaceConfig {
    pub bins: usize,
    /// As written (for messages); `angle_min_rad` is what the code uses.
    pub angle_min_deg: f64,
    pub angle_min_rad: f32,
    pub increment_rad: f32,
    /// Minimum publish rate of the fused freespace (also without new frames, so staleness
    /// reaches subscribers).
    pub rate_hz: f64,
}

impl FreespaceConfig {
    /// The polar bins these settings describe.
    pub fn bins(&self) -> crate::geometry::BinSpec {
        crate::geometry::BinSpec {
            count: self.bins,
            angle_min: self.angle_min_rad,
            increment: self.increment_rad,
        }
    }
}

/// Timeouts of the fail-safe behaviour.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FailSafeConfig {
    /// `camera-timeout-ms`: each camera's timeout unless it sets its own.
    pub camera_timeout: Duration,
    pub ready_timeout: Duration,
    pub reopen_backoff_initial: Duration,
    pub reopen_backoff_max: Duration,
    pub stats_interval: Duration,
}

/// One camera, validated.
#[derive(Clone, Debug)]
pub struct CameraConfig {
    pub id: String,
    pub width: usize,
    pub height: usize,
    /// Results older than this make the camera's sector UNKNOWN.
    pub timeout: Duration,
    pub source: SourceConfig,
    pub calibration: CalibrationConfig,
    /// The calibration resolved (files read, degrees to radians).
    pub resolved: crate::geometry::CameraCalibration,
    /// Line of the camera in its file (for later messages).
    pub line: usize,
    /// Line of its `[camera.source]` in the file (for messages about the source).
    pub source_line: usize,
    /// The camera's own `model`, loaded; `None`: the config's [`Config::model`].
    pub own_model: Option<(ModelSource, crate::vision::Model)>,
}

/// The validated configuration the daemon runs with.
#[derive(Clone, Debug)]
pub struct Config {
    /// The file it came from ([`BUILTIN_ORIGIN`] for the demo).
    pub origin: PathBuf,
    /// Folder relative paths were resolved against.
    pub base_dir: PathBuf,
    /// tracing filter used when `RUST_LOG` is unset.
    pub log_level: String,
    /// Where the model came from.
    pub model_source: ModelSource,
    /// The grass model, loaded: the one of every camera without a `model` of its own. What a
    /// camera runs is [`Config::model_of`].
    pub model: crate::vision::Model,
    /// Worker threads (resolved: never 0).
    pub workers: usize,
    /// Bands each frame's vision work is split into (1 = one pass on the worker).
    pub bands_per_frame: usize,
    pub queue_depth: usize,
    pub buffers_per_camera: usize,
    pub node_name: String,
    pub freespace: FreespaceConfig,
    pub fail_safe: FailSafeConfig,
    pub publish: PublishConfig,
    pub cameras: Vec<CameraConfig>,
    /// True for [`Config::builtin_demo`].
    pub is_demo: bool,
}

impl Config {
    /// Reads and validates a config file.
    ///
    /// # Errors
    /// [`ConfigError`] naming the file, and for problems inside it the line and key.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        Self::load_with(path, &LoadOptions::default())
    }

    /// [`Config::load`] with [`LoadOptions`].
    ///
    /// # Errors
    /// As [`Config::load`].
    pub fn load_with(path: &Path, opts: &LoadOptions) -> Result<Config, ConfigError> {
        let text =
            crate::frame::read_input_text(path, crate::frame::MAX_TEXT_FILE).map_err(|e| {
                ConfigError {
                    file: path.to_path_buf(),
                    line: None,
                    key: String::new(),
                    kind: ConfigErrorKind::Read(e),
                }
            })?;
        Self::from_toml_str_with(&text, path, opts)
    }

    /// Parses and validates config text; `origin` is the file it came from (used in messages
    /// and as the base of relative paths).
    ///
    /// # Errors
    /// [`ConfigError`] naming `origin`, the line and the key.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<Config, ConfigError> {
        Self::from_toml_str_with(text, origin, &LoadOptions::default())
    }

    /// [`Config::from_toml_str`] with [`LoadOptions`] (tests use it to pretend a backend was
    /// not built, since CI builds all of them).
    ///
    /// # Errors
    /// As [`Config::from_toml_str`].
    pub fn from_toml_str_with(
        text: &str,
        origin: &Path,
        opts: &LoadOptions,
    ) -> Result<Config, ConfigError> {
        let doc = Doc {
            text,
            file: origin,
            opts,
        };
        let raw: RawConfig = toml::from_str(text).map_err(|e| doc.parse_error(&e))?;
        let base_dir = match origin.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let base_dir = std::path::absolute(&base_dir).unwrap_or(base_dir);
        resolve(&doc, raw, origin, base_dir)
    }

    /// The configuration used when no config file exists: six replay cameras on the bundled
    /// fixtures (`fixtures/replay/*.jpg`), 60° apart like the reference rig.
    ///
    /// # Errors
    /// When the fixtures folder cannot be found (see [`fixtures_dir`]).
    pub fn builtin_demo() -> Result<Config, ConfigError> {
        let fixtures = fixtures_dir().ok_or_else(|| ConfigError {
            file: PathBuf::from(BUILTIN_ORIGIN),
            line: None,
            key: String::new(),
            kind: ConfigErrorKind::Invalid {
                reason: format!(
                    "the bundled fixtures were not found (looked in $GRASSD_FIXTURES, next to the executable and in {}); set GRASSD_FIXTURES to the fixtures folder",
                    BUILD_FIXTURES
                ),
            },
        })?;
        let text = demo_toml(&fixtures);
        let mut cfg = Self::from_toml_str(&text, Path::new(BUILTIN_ORIGIN))?;
        cfg.base_dir = fixtures;
        cfg.is_demo = true;
        Ok(cfg)
    }

    /// The model camera `i` (config order) runs: its own `model`, else the config's.
    ///
    /// # Panics
    /// `i` out of range.
    pub fn model_of(&self, i: usize) -> &crate::vision::Model {
        self.cameras[i]
            .own_model
            .as_ref()
            .map_or(&self.model, |(_, m)| m)
    }

    /// Where camera `i`'s model came from.
    ///
    /// # Panics
    /// `i` out of range.
    pub fn model_source_of(&self, i: usize) -> &ModelSource {
        self.cameras[i]
            .own_model
            .as_ref()
            .map_or(&self.model_source, |(src, _)| src)
    }

    /// Index of a camera by id.
    pub fn camera_index(&self, id: &str) -> Option<usize> {
        self.cameras.iter().position(|c| c.id == id)
    }

    /// Why this config's model is unsafe on real cameras, if it is: without a `model` key (or
    /// with `builtin:thesis`) the daemon runs the thesis method as written, which on real, varied ground passes most
    /// obstacles as grass. Replay-only configs (demos, tests) are not warned about.
    /// Cameras whose timeout is not above one and a half frame periods at the rate their
    /// source is asked for: their sector would go UNKNOWN between two frames on time.
    pub fn timeout_warning(&self) -> Option<String> {
        let short: Vec<String> = self
            .cameras
            .iter()
            .filter_map(|c| {
                let period_ms = 1000.0 / c.source.nominal_fps()?;
                let timeout_ms = c.timeout.as_secs_f64() * 1000.0;
                (timeout_ms < 1.5 * period_ms).then(|| {
                    format!(
                        "{} (timeout-ms {timeout_ms:.0}, a frame every {period_ms:.0} ms)",
                        c.id
                    )
                })
            })
            .collect();
        (!short.is_empty()).then(|| {
            format!(
                "camera(s) {} have a timeout below one and a half frame periods: each goes \
                 stale, its sector UNKNOWN, between frames that arrive on time; set timeout-ms \
                 (per camera, or [fail-safe] camera-timeout-ms) to at least twice the frame period",
                short.join(", ")
            )
        })
    }

    /// Cameras mounted at the same pose as an earlier one (a copied `[[camera]]` whose pose
    /// was not edited): they see the same ground, and the sector the copy was meant for is
    /// seen by none (it reads UNKNOWN, so the mower stops there).
    pub fn pose_warning(&self) -> Option<String> {
        let same: Vec<String> = (0..self.cameras.len())
            .flat_map(|j| {
                (0..j)
                    .find(|&i| self.cameras[i].resolved.pose == self.cameras[j].resolved.pose)
                    .map(|i| format!("{} = {}", self.cameras[j].id, self.cameras[i].id))
            })
            .collect();
        (!same.is_empty()).then(|| {
            format!(
                "camera(s) mounted at the same pose as another ({}): they see the same ground, \
                 and no camera sees the sector a copied pose was meant for",
                same.join(", ")
            )
        })
    }

    /// Every warning this config earns on this CPU (`kernels`, from [`Kernels::detect`]), in
    /// the order `check-config` prints them and the daemon logs them at startup.
    ///
    /// [`Kernels::detect`]: crate::vision::net_infer::Kernels::detect
    pub fn warnings(&self, kernels: crate::vision::net_infer::Kernels) -> Vec<String> {
        [
            self.model_warning(),
            self.threshold_warning(),
            self.timeout_warning(),
            self.pose_warning(),
            self.network_cost_warning(kernels),
        ]
        .into_iter()
        .flatten()
        .collect()
    }

    /// Real cameras whose learned model keeps the threshold `grassd train` chose on its own
    /// training frames: on frames it had not seen that threshold kept more grass than its
    /// target, so more obstacles passed as grass than the target means (README: "On frames
    /// split by groups"). A threshold `grassd calibrate` chose for the cameras is not warned
    /// about.
    pub fn threshold_warning(&self) -> Option<String> {
        let uncalibrated: Vec<&str> = (0..self.cameras.len())
            .filter(|&i| {
                !matches!(self.cameras[i].source, SourceConfig::Replay(_))
                    && self.model_of(i).classifier.as_ref().is_some_and(|c| {
                        !c.operating_point
                            .chosen_on
                            .starts_with(crate::vision::operating_point::CALIBRATED_ON)
                    })
            })
            .map(|i| self.cameras[i].id.as_str())
            .collect();
        (!uncalibrated.is_empty()).then(|| {
            format!(
                concat!(
                    "camera(s) {} run a learned model with the threshold chosen on its training ",
                    "frames, not for these cameras: on frames it had not seen, the default's kept ",
                    "97.8 % of the grass for a 95 % target, so more obstacles pass as grass than ",
                    "the target means (README: Accuracy); re-choose it with grassd calibrate on a ",
                    "few labelled frames of these cameras"
                ),
                uncalibrated.join(", ")
            )
        })
    }

    pub fn model_warning(&self) -> Option<String> {
        let on_thesis: Vec<&str> = (0..self.cameras.len())
            .filter(|&i| {
                !matches!(self.cameras[i].source, SourceConfig::Replay(_))
                    && *self.model_source_of(i) == ModelSource::ThesisDefault
            })
            .map(|i| self.cameras[i].id.as_str())
            .collect();
        (!on_thesis.is_empty()).then(|| {
            format!(
                "camera(s) {} run the thesis method as written (no `model` key, or builtin:thesis), \
                 which on real, varied ground passes most obstacles as grass (README: Accuracy); \
                 set model = \"model.json\" (top level, or in a camera's [[camera]]) to a learned \
                 model (e.g. fixtures/models/default.json) re-calibrated for these cameras with \
                 grassd calibrate",
                on_thesis.join(", ")
            )
        })
    }

    /// Why this config's cameras may overrun the vision budget on this CPU, if they may:
    /// a model averaged with the frame network runs the network's plain loops where the CPU
    /// lacks AVX2 + FMA (`kernels`, from [`Kernels::detect`]), ~0.7 ms more per 640x480 frame and network
    /// (README: Which model).
    ///
    /// [`Kernels::detect`]: crate::vision::net_infer::Kernels::detect
    pub fn network_cost_warning(
        &self,
        kernels: crate::vision::net_infer::Kernels,
    ) -> Option<String> {
        if kernels != crate::vision::net_infer::Kernels::Plain {
            return None;
        }
        let with_network: Vec<&str> = (0..self.cameras.len())
            .filter(|&i| {
                self.model_of(i)
                    .classifier
                    .as_ref()
                    .is_some_and(|c| c.network.is_some())
            })
            .map(|i| self.cameras[i].id.as_str())
            .collect();
        (!with_network.is_empty()).then(|| {
            format!(
                "camera(s) {}: the model averages its frame network(s) in, and this CPU has no AVX2 + FMA, \
                 so they run their plain loops (~0.7 ms more per 640x480 frame for each, past a 1 ms \
                 vision budget); fixtures/models/trees.json is the same trees without the networks",
                with_network.join(", ")
            )
        })
    }

    /// The resolved configuration as readable text (for `grassd check-config`).
    pub fn describe(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        let _ = writeln!(s, "# resolved from {}", self.origin.display());
        let _ = writeln!(s, "log-level = {:?}", self.log_level);
        describe_model(&mut s, &self.model_source, &self.model);
        let _ = writeln!(s, "workers = {}", self.workers);
        let _ = writeln!(s, "bands-per-frame = {}", self.bands_per_frame);
        let _ = writeln!(s, "queue-depth = {}", self.queue_depth);
        if self.buffers_per_camera == 0 {
            let _ = writeln!(
                s,
                "buffers-per-camera = {} # automatic: queue-depth + workers + 2",
                self.queue_depth + self.workers.max(1) + 2
            );
        } else {
            let _ = writeln!(s, "buffers-per-camera = {}", self.buffers_per_camera);
        }
        let _ = writeln!(s, "node-name = {:?}", self.node_name);
        let f = &self.freespace;
        let _ = writeln!(s, "\n[freespace]");
        let _ = writeln!(
            s,
            "bins = {}\nangle-min-deg = {}\n# increment = {:.4} deg\nrate-hz = {}",
            f.bins,
            f.angle_min_deg,
            (f.increment_rad as f64).to_degrees(),
            f.rate_hz
        );
        let fs = &self.fail_safe;
        let _ = writeln!(s, "\n[fail-safe]");
        let _ = writeln!(
            s,
            "camera-timeout-ms = {}  # each camera's timeout-ms unless it sets its own\nready-timeout-ms = {}\nreopen-backoff-initial-ms = {}\nreopen-backoff-max-ms = {}\nstats-interval-s = {}",
            fs.camera_timeout.as_millis(),
            fs.ready_timeout.as_millis(),
            fs.reopen_backoff_initial.as_millis(),
            fs.reopen_backoff_max.as_millis(),
            fs.stats_interval.as_secs_f64()
        );
        let _ = writeln!(s, "\n[publish]\n# {:?}", self.publish);
        for c in &self.cameras {
            let _ = writeln!(s, "\n[[camera]]  # line {}", c.line);
            let _ = writeln!(
                s,
                "id = {:?}\nwidth = {}\nheight = {}\ntimeout-ms = {}",
                c.id,
                c.width,
                c.height,
                c.timeout.as_millis()
            );
            if let Some((source, model)) = &c.own_model {
                describe_model(&mut s, source, model);
            }
            let _ = writeln!(s, "# source: {:?}", c.source);
            let _ = writeln!(s, "# calibration: {:?}", c.calibration);
        }
        s
    }
}

/// The `model = ...` line of [`Config::describe`] and, for a learned model, its classifier.
fn describe_model(s: &mut String, source: &ModelSource, model: &crate::vision::Model) {
    use std::fmt::Write as _;
    match source {
        ModelSource::ThesisDefault => {
            let _ = writeln!(
                s,
                "model = \"builtin:thesis\"  # thesis Table 1/4, 31x31 blocks"
            );
        }
        ModelSource::File(p) => {
            let _ = writeln!(s, "model = {:?}", p.display().to_string());
        }
    }
    if let Some(c) = &model.classifier {
        let envelope = match &c.envelope {
            Some(e) => format!(
                "grass envelope over {} features from {} grass blocks",
                e.bounds.len(),
                e.grass_blocks
            ),
            None => "no grass envelope".to_owned(),
        };
        let _ = writeln!(
            s,
            "# classifier: {}, threshold {} for grass recall {}, {envelope}",
            c.name(),
            c.threshold(),
            c.operating_point.target_grass_recall
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Resolution and validation

/// The tracing filter for a config's `log-level`: a bare level (`"debug"`) applies to grassd
/// (iceoryx2 stays at warn); anything with `=` or `,` is used as a full filter, with `warn`
/// for every target it does not name unless it gives a level of its own for them (a filter
/// of `iceoryx2=info` alone would silence grassd's warnings).
pub fn log_filter(level: &str) -> String {
    if level.contains('=') || level.contains(',') {
        let has_default = level
            .split(',')
            .any(|d| !d.trim().is_empty() && !d.contains('='));
        if has_default {
            level.to_string()
        } else {
            format!("warn,{level}")
        }
    } else {
        format!("grassd={level},iceoryx2=warn")
    }
}

fn resolve(
    doc: &Doc<'_>,
    raw: RawConfig,
    origin: &Path,
    base_dir: PathBuf,
) -> Result<Config, ConfigError> {
    let log_level = match raw.log_level {
        None => "info".to_string(),
        Some(s) if s.get_ref().trim().is_empty() => {
            return Err(doc.invalid(
                s.span(),
                "is empty: give a level (trace, debug, info, warn, error, off) or a tracing filter",
            ))
        }
        Some(s) => {
            // A filter that does not parse would drop every log line, warnings included.
            let directive = log_filter(s.get_ref());
            if let Err(e) = tracing_subscriber::EnvFilter::builder().parse(&directive) {
                return Err(doc.invalid(
                    s.span(),
                    format!(
                        "{:?} is not a level (trace, debug, info, warn, error, off) or a tracing filter: {e}",
                        s.get_ref()
                    ),
                ));
            }
            s.into_inner()
        }
    };

    let (model_source, model) = match (&doc.opts.model_instead, &raw.model) {
        (Some((path, model)), _) => (ModelSource::File(path.clone()), model.clone()),
        (None, None) => (
            ModelSource::ThesisDefault,
            crate::vision::Model::thesis_default(),
        ),
        (None, Some(m)) => resolve_model(doc, &base_dir, m)?,
    };

    let bands_per_frame = match &raw.bands_per_frame {
        None => 1,
        Some(b) if (1..=MAX_BANDS_PER_FRAME).contains(b.get_ref()) => *b.get_ref(),
        Some(b) => {
            return Err(doc.invalid(
                b.span(),
                format!(
                    "bands-per-frame = {} must be 1..={MAX_BANDS_PER_FRAME} (1 = not split)",
                    b.get_ref()
                ),
            ))
        }
    };
    // Automatic workers share the CPUs with their band helpers: workers x bands <= CPUs.
    let workers = match raw.workers.as_ref().map(|w| (*w.get_ref(), w.span())) {
        None | Some((0, _)) => (std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
            / bands_per_frame)
            .max(1),
        Some((n, _)) if n <= MAX_WORKERS => n,
        Some((n, span)) => {
            return Err(doc.invalid(
                span,
                format!("workers = {n} is more than {MAX_WORKERS} (0 = one per CPU)"),
            ))
        }
    };
    let queue_depth = positive(doc, &raw.queue_depth, 2, "must be at least 1")?;
    at_most(doc, &raw.queue_depth, MAX_QUEUE_DEPTH, "queue-depth")?;
    at_most(
        doc,
        &raw.buffers_per_camera,
        MAX_BUFFERS_PER_CAMERA,
        "buffers-per-camera",
    )?;
    // 0 / absent: capture's automatic size (queue-depth + workers + 2).
    let buffers_per_camera = match &raw.buffers_per_camera {
        None => 0,
        Some(b) if *b.get_ref() == 0 || *b.get_ref() >= queue_depth + 2 => *b.get_ref(),
        Some(b) => {
            return Err(doc.invalid(
                b.span(),
                format!(
                    "buffers-per-camera = {} is too few for queue-depth = {queue_depth} (need at least queue-depth + 2: one being captured, one being processed; 0 = automatic)",
                    b.get_ref()
                ),
            ))
        }
    };
    let node_name_span = raw.node_name.as_ref().map(|s| s.span());
    let node_name = raw
        .node_name
        .map(|s| s.into_inner())
        .unwrap_or_else(|| "grassd".to_string());

    let bins = match &raw.freespace.bins {
        None => 720,
        Some(b) if (MIN_BINS..=crate::msg::MAX_BINS).contains(b.get_ref()) => *b.get_ref(),
        Some(b) => {
            return Err(doc.invalid(
                b.span(),
                format!(
                    "bins = {} is out of range {MIN_BINS}..={} (a bin wider than 10° is too coarse to steer by, and may hold no camera's view at all)",
                    b.get_ref(),
                    crate::msg::MAX_BINS
                ),
            ))
        }
    };
    let angle_min_deg = match &raw.freespace.angle_min_deg {
        None => -180.0,
        Some(a) if a.get_ref().is_finite() && a.get_ref().abs() <= 360.0 => *a.get_ref(),
        Some(a) => {
            return Err(doc.invalid(
                a.span(),
                format!("angle-min-deg = {} must be within -360..=360", a.get_ref()),
            ))
        }
    };
    let rate_hz = match &raw.freespace.rate_hz {
        None => 50.0,
        Some(r) if (1.0..=200.0).contains(r.get_ref()) => *r.get_ref(),
        Some(r) => {
            return Err(doc.invalid(
                r.span(),
                "rate-hz must be in 1..=200: the publisher checks every 5 ms (and publishes at every camera's result besides), and a controller must hear from it at least once a second",
            ))
        }
    };
    let freespace = FreespaceConfig {
        bins,
        angle_min_deg,
        angle_min_rad: angle_min_deg.to_radians() as f32,
        increment_rad: (std::f64::consts::TAU / bins as f64) as f32,
        rate_hz,
    };

    let ms = |v: &Option<Spanned<u64>>, default: u64| -> Duration {
        Duration::from_millis(v.as_ref().map(|s| *s.get_ref()).unwrap_or(default))
    };
    let fsr = &raw.fail_safe;
    let default_timeout = ms(
        &fsr.camera_timeout_ms,
        DEFAULT_CAMERA_TIMEOUT.as_millis() as u64,
    );
    let timeout_range = format!("must be in 1..={MAX_CAMERA_TIMEOUT_MS}");
    if default_timeout.is_zero() || default_timeout.as_millis() > MAX_CAMERA_TIMEOUT_MS as u128 {
        return Err(doc.invalid(
            fsr.camera_timeout_ms
                .as_ref()
                .map(|s| s.span())
                .unwrap_or(0..0),
            format!("{timeout_range} (ms)"),
        ));
    }
    let stats_interval = match &fsr.stats_interval_s {
        None => Duration::from_secs(10),
        Some(s) if (MIN_STATS_INTERVAL_S..=MAX_STATS_INTERVAL_S).contains(s.get_ref()) => {
            Duration::from_secs_f64(*s.get_ref())
        }
        Some(s) => {
            return Err(doc.invalid(
                s.span(),
                format!(
                    "stats-interval-s must be in [{MIN_STATS_INTERVAL_S}, {MAX_STATS_INTERVAL_S}] (a tenth of a second to one day)"
                ),
            ))
        }
    };
    let fail_safe = FailSafeConfig {
        camera_timeout: default_timeout,
        ready_timeout: ms(
            &fsr.ready_timeout_ms,
            DEFAULT_READY_TIMEOUT.as_millis() as u64,
        ),
        reopen_backoff_initial: ms(&fsr.reopen_backoff_initial_ms, 100),
        reopen_backoff_max: ms(&fsr.reopen_backoff_max_ms, 5000),
        stats_interval,
    };
    for (value, what) in [
        (&fsr.ready_timeout_ms, "ready-timeout-ms"),
        (&fsr.reopen_backoff_max_ms, "reopen-backoff-max-ms"),
    ] {
        if let Some(v) = value {
            if !(1..=MAX_FAIL_SAFE_MS).contains(v.get_ref()) {
                return Err(doc.invalid(
                    v.span(),
                    format!(
                        "{what} = {} must be in 1..={MAX_FAIL_SAFE_MS} (ms; 0 would declare every camera down before it can deliver, or retry at once for ever; more than 10 min would leave a camera that came back unseen)",
                        v.get_ref()
                    ),
                ));
            }
        }
    }
    if fail_safe.reopen_backoff_initial.is_zero() {
        let span = fsr
            .reopen_backoff_initial_ms
            .as_ref()
            .map(|s| s.span())
            .unwrap_or(0..0);
        return Err(doc.invalid(span, "must be > 0 (ms)"));
    }
    if fail_safe.reopen_backoff_max < fail_safe.reopen_backoff_initial {
        // At the max if it is written, else at the initial that exceeds its default.
        let span = fsr
            .reopen_backoff_max_ms
            .as_ref()
            .or(fsr.reopen_backoff_initial_ms.as_ref())
            .map(|s| s.span())
            .unwrap_or(0..0);
        return Err(doc.invalid(
            span,
            "reopen-backoff-max-ms is below reopen-backoff-initial-ms",
        ));
    }

    // Errors in [publish] point at the key's line (the table's, if the key is not found).
    let publish_span = raw.publish.as_ref().map(|p| p.span());
    let publish_error = |key: &str, reason: String| {
        let kind = ConfigErrorKind::Invalid { reason };
        match &publish_span {
            Some(span) => doc.at_key(span.clone(), key, kind),
            None => ConfigError {
                file: origin.to_path_buf(),
                line: None,
                key: format!("publish.{key}"),
                kind,
            },
        }
    };
    let publish = raw.publish.map(|p| p.into_inner()).unwrap_or_default();
    if !(1..=crate::publish::MAX_SUBSCRIBERS).contains(&publish.max_subscribers) {
        return Err(publish_error(
            "max-subscribers",
            format!(
                "{} is not in 1..={}",
                publish.max_subscribers,
                crate::publish::MAX_SUBSCRIBERS
            ),
        ));
    }
    if let Err(e) = crate::publish::validate_prefix(&publish.service_prefix) {
        return Err(publish_error("service-prefix", e.to_string()));
    }

    if raw.cameras.is_empty() {
        return Err(ConfigError {
            file: origin.to_path_buf(),
            line: None,
            key: "camera".into(),
            kind: ConfigErrorKind::Invalid {
                reason: "no [[camera]] configured".into(),
            },
        });
    }
    if raw.cameras.len() > crate::msg::MAX_CAMERAS {
        return Err(doc.invalid(
            raw.cameras[crate::msg::MAX_CAMERAS].span(),
            format!("at most {} cameras are supported", crate::msg::MAX_CAMERAS),
        ));
    }

    let mut cameras: Vec<CameraConfig> = Vec::with_capacity(raw.cameras.len());
    for spanned in raw.cameras {
        let cam = spanned.into_inner();
        let id_span = cam.id.span();
        let id = cam.id.into_inner();
        let line = locate::line_of(doc.text, id_span.start);
        if !crate::msg::is_valid_camera_id(&id) {
            return Err(doc.invalid(
                id_span,
                format!(
                    "camera id {id:?} must be 1..={} characters of [A-Za-z0-9_-] (it names iceoryx2 services)",
                    crate::msg::CAMERA_ID_LEN
                ),
            ));
        }
        if let Some(first) = cameras.iter().find(|c| c.id == id) {
            return Err(doc.at(
                id_span.start,
                ConfigErrorKind::DuplicateCameraId {
                    id,
                    first_line: first.line,
                },
            ));
        }
        let width = positive(doc, &cam.width, 640, "must be at least 1")?;
        let height = positive(doc, &cam.height, 480, "must be at least 1")?;
        at_most(doc, &cam.width, MAX_IMAGE_SIDE, "width")?;
        at_most(doc, &cam.height, MAX_IMAGE_SIDE, "height")?;
        let timeout = match &cam.timeout_ms {
            None => default_timeout,
            Some(t) if (1..=MAX_CAMERA_TIMEOUT_MS).contains(t.get_ref()) => {
                Duration::from_millis(*t.get_ref())
            }
            Some(t) => return Err(doc.invalid(t.span(), format!("{timeout_range} (ms)"))),
        };

        let source_span = cam.source.span();
        let source_line = locate::locate(doc.text, source_span.start).line;
        let mut source = cam.source.into_inner();
        check_backend(doc, &id, &source, source_span.clone())?;
        if let Err(e) = source.check_settings(width, height) {
            let key = match &e {
                crate::capture::CaptureErrorKind::Config { field, .. } => *field,
                _ => "backend",
            };
            // `width/height` is the camera's, not the source's.
            let (span, key) = match key {
                "width/height" => match (&cam.width, &cam.height) {
                    (Some(w), _) if width != 640 => (w.span(), "width"),
                    (_, Some(h)) if height != 480 => (h.span(), "height"),
                    _ => (id_span.clone(), "id"),
                },
                _ => (source_span, key),
            };
            return Err(doc.at_key(
                span,
                key,
                ConfigErrorKind::Invalid {
                    reason: format!("camera {id:?}: {e}"),
                },
            ));
        }
        // Relative replay paths are relative to the config file's folder (the backend would
        // take them against the working directory, which for a service is `/`).
        source.resolve_paths(&base_dir);
        if let Some((key, device)) = source.device_identity() {
            if let Some(first) = cameras
                .iter()
                .find(|c| c.source.device_identity().is_some_and(|(_, d)| d == device))
            {
                return Err(doc.at_key(
                    source_span,
                    key,
                    ConfigErrorKind::Invalid {
                        reason: format!(
                            "camera {id:?}: {device} is already camera {:?}'s (line {}): two cameras cannot open one device",
                            first.id, first.source_line
                        ),
                    },
                ));
            }
        }

        let Some(calibration) = cam.calibration else {
            let mut e = doc.at(
                id_span.start,
                ConfigErrorKind::MissingCalibration { camera: id.clone() },
            );
            e.key = format!("{}.calibration", parent_key(&e.key));
            return Err(e);
        };
        let cal_span = calibration.span();
        let calibration = calibration.into_inner();
        let resolved = calibration.resolve(&base_dir).map_err(|e| {
            let kind = ConfigErrorKind::BadCalibration {
                camera: id.clone(),
                reason: e.to_string(),
            };
            match &e {
                // Inline intrinsics: the line of the field itself (a file's field is not in
                // this text, and the error names the file).
                crate::geometry::GeometryError::Field { field, .. } => {
                    // The span of a table written as `[camera.calibration]` does not cover its
                    // `[camera.calibration.intrinsics]` sub-table: look up to the next camera.
                    let rest = &doc.text[cal_span.start.min(doc.text.len())..];
                    let end = rest
                        .find("\n[[")
                        .map_or(doc.text.len(), |i| cal_span.start + i);
                    doc.at_key(cal_span.start..end, field, kind)
                }
                _ => doc.at(cal_span.start, kind),
            }
        })?;
        if resolved.intrinsics.width != width || resolved.intrinsics.height != height {
            return Err(doc.at(
                cal_span.start,
                ConfigErrorKind::BadCalibration {
                    camera: id.clone(),
                    reason: format!(
                        "the calibration is for {}x{} images, the camera delivers {width}x{height} (set width/height on the camera)",
                        resolved.intrinsics.width, resolved.intrinsics.height
                    ),
                },
            ));
        }
        // A model given outside the file replaces every model the file names.
        let own_model = match (&doc.opts.model_instead, &cam.model) {
            (None, Some(m)) => Some(resolve_model(doc, &base_dir, m)?),
            _ => None,
        };
        let (cam_source, cam_model) = own_model
            .as_ref()
            .map_or((&model_source, &model), |(src, m)| (src, m));
        check_model_fits(
            doc,
            match (&own_model, &cam.model) {
                (Some(_), Some(m)) => m.span().start,
                _ => id_span.start,
            },
            id_span.start,
            cal_span.clone(),
            &id,
            cam_model,
            cam_source,
            &resolved,
            &freespace,
        )?;
        cameras.push(CameraConfig {
            id,
            width,
            height,
            timeout,
            source,
            calibration,
            resolved,
            line,
            source_line,
            own_model,
        });
    }

    let ids: Vec<&str> = cameras.iter().map(|c| c.id.as_str()).collect();
    if let Err(e) = crate::publish::check_names(&node_name, &ids, &publish) {
        let cause = std::error::Error::source(&e)
            .map(|c| format!(": {c}"))
            .unwrap_or_default();
        let reason = format!("{e}{cause}");
        return Err(match (&e, &node_name_span) {
            (crate::publish::PublishError::InvalidName { what: "node", .. }, Some(span)) => {
                doc.invalid(span.clone(), reason)
            }
            _ => publish_error("service-prefix", reason),
        });
    }

    Ok(Config {
        origin: origin.to_path_buf(),
        base_dir,
        log_level,
        model_source,
        model,
        workers,
        bands_per_frame,
        queue_depth,
        buffers_per_camera,
        node_name,
        freespace,
        fail_safe,
        publish,
        cameras,
        is_demo: false,
    })
}

/// `camera[1].id` → `camera[1]`.
fn parent_key(key: &str) -> &str {
    key.rsplit_once('.').map(|(p, _)| p).unwrap_or(key)
}

/// Upper bounds of values that size memory up front (channels, buffer pools, frames).
const MAX_WORKERS: usize = 256;
const MAX_QUEUE_DEPTH: usize = 1024;
const MAX_BUFFERS_PER_CAMERA: usize = 4096;
/// The fewest freespace bins a config may ask for (10° each).
pub const MIN_BINS: usize = 36;
const MAX_STATS_INTERVAL_S: f64 = 86_400.0;
/// Below this the statistics lines would flood the journal.
const MIN_STATS_INTERVAL_S: f64 = 0.1;

fn at_most(
    doc: &Doc<'_>,
    v: &Option<Spanned<usize>>,
    max: usize,
    key: &str,
) -> Result<(), ConfigError> {
    match v {
        Some(s) if *s.get_ref() > max => Err(doc.invalid(
            s.span(),
            format!("{key} = {} is more than {max}", s.get_ref()),
        )),
        _ => Ok(()),
    }
}

/// A `model` key's value loaded: `"builtin:thesis"`, or a file relative to `base_dir`; the
/// error is at the key's value.
fn resolve_model(
    doc: &Doc<'_>,
    base_dir: &Path,
    m: &Spanned<String>,
) -> Result<(ModelSource, crate::vision::Model), ConfigError> {
    if m.get_ref() == crate::vision::model::BUILTIN_THESIS {
        return Ok((
            ModelSource::ThesisDefault,
            crate::vision::Model::thesis_default(),
        ));
    }
    if m.get_ref().starts_with("builtin:") {
        return Err(doc.at(
            m.span().start,
            ConfigErrorKind::Invalid {
                reason: format!(
                    "no built-in model is called {:?} (built in: {:?})",
                    m.get_ref(),
                    crate::vision::model::BUILTIN_THESIS
                ),
            },
        ));
    }
    let path = base_dir.join(m.get_ref());
    let model = load_model(&path).map_err(|reason| {
        doc.at(
            m.span().start,
            ConfigErrorKind::UnreadableModel {
                path: path.clone(),
                reason,
            },
        )
    })?;
    Ok((ModelSource::File(path), model))
}

/// The model's block grid over this camera's frames fits the mask message, and every cell can
/// be put on the ground: checked here so that `check-config` catches it, not the first frame.
/// Errors about the model are at `model_at` (the camera's own `model` key, else its id); a
/// frame too small for the model is the camera's, at `camera_at` (its id); a cell that cannot
/// be put on the ground is the pose's, in `calibration_at` (the span of the camera's
/// `[camera.calibration]`).
#[allow(clippy::too_many_arguments)]
fn check_model_fits(
    doc: &Doc<'_>,
    model_at: usize,
    camera_at: usize,
    calibration_at: Range<usize>,
    camera: &str,
    model: &crate::vision::Model,
    source: &ModelSource,
    calibration: &crate::geometry::CameraCalibration,
    freespace: &FreespaceConfig,
) -> Result<(), ConfigError> {
    let (w, h) = (calibration.intrinsics.width, calibration.intrinsics.height);
    let model_name = source.name();
    let bad_at = |at: usize, reason: String| {
        doc.at(
            at,
            ConfigErrorKind::Invalid {
                reason: format!("camera {camera:?} with model {model_name}: {reason}"),
            },
        )
    };
    let bad = |reason: String| bad_at(model_at, reason);
    let grid = crate::vision::BlockGrid::new(w, h, model.block, model.stride)
        .map_err(|e| bad(e.to_string()))?;
    // The segmenter refuses a model that calls everything grass: said here, at the model's
    // camera, rather than when the pipeline starts.
    crate::vision::Segmenter::new(model, w, h)
        .and_then(|mut s| s.refuse_if_everything_is_grass())
        .map_err(|e| match e {
            // The camera's frame size, not the model.
            crate::vision::VisionError::FrameTooSmall { .. } => doc.at(
                camera_at,
                ConfigErrorKind::Invalid {
                    reason: format!("camera {camera:?}: {e}"),
                },
            ),
            _ => bad(crate::error_with_causes(&e)),
        })?;
    if grid.len() > crate::msg::MAX_CELLS {
        return Err(bad(format!(
            "{}x{} blocks of {} pixels at stride {} over {w}x{h} frames are {} cells, more than a mask message holds ({}); use a larger block or stride",
            grid.cols,
            grid.rows,
            model.block,
            model.stride,
            grid.len(),
            crate::msg::MAX_CELLS
        )));
    }
    crate::geometry::GroundProjector::with_grid(calibration, grid, &freespace.bins())
        .map(|_| ())
        .map_err(|e| match e {
            // The pose's: at its key, without the model.
            crate::geometry::GeometryError::NoGround { .. } => doc.at_key(
                calibration_at,
                "pose",
                ConfigErrorKind::Invalid {
                    reason: format!("camera {camera:?}: ground projection: {e}"),
                },
            ),
            // The model's grid (a stride past its block leaves unseen stripes).
            _ => bad(format!("ground projection: {e}")),
        })
}

fn positive(
    doc: &Doc<'_>,
    v: &Option<Spanned<usize>>,
    default: usize,
    reason: &str,
) -> Result<usize, ConfigError> {
    match v {
        None => Ok(default),
        Some(s) if *s.get_ref() >= 1 => Ok(*s.get_ref()),
        Some(s) => Err(doc.invalid(s.span(), reason)),
    }
}

fn check_backend(
    doc: &Doc<'_>,
    camera: &str,
    source: &SourceConfig,
    span: Range<usize>,
) -> Result<(), ConfigError> {
    let backend = source.backend_name();
    let built = crate::capture::backend_built(source) || doc.opts.cameras_not_opened;
    if !built || doc.opts.pretend_not_built.iter().any(|b| b == backend) {
        return Err(doc.at_key(
            span,
            "backend",
            ConfigErrorKind::BackendNotBuilt {
                camera: camera.to_string(),
                backend: backend.to_string(),
            },
        ));
    }
    Ok(())
}

/// Loads a model file; the reason it cannot be used otherwise.
fn load_model(path: &Path) -> Result<crate::vision::Model, String> {
    let meta = std::fs::metadata(path).map_err(|e| e.to_string())?;
    if !meta.is_file() {
        return Err("not a regular file".into());
    }
    // ModelError's kind: its Display would name the file again, which the config error does.
    crate::vision::Model::load(path).map_err(|e| e.kind.to_string())
}

// ---------------------------------------------------------------------------------------------
// Built-in demo

/// The fixtures folder of the source tree this binary was built from.
pub const BUILD_FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures");

/// Finds the bundled fixtures: `$GRASSD_FIXTURES`; `fixtures/` or `../share/grassd/fixtures/`
/// next to the executable (an installed copy); the build's source tree ([`BUILD_FIXTURES`]).
/// A folder counts when it has a `replay/` subfolder.
pub fn fixtures_dir() -> Option<PathBuf> {
    let mut candidates: Vec<PathBuf> = Vec::new();
    if let Some(p) = std::env::var_os("GRASSD_FIXTURES") {
        candidates.push(PathBuf::from(p));
    }
    if let Ok(exe) = std::env::current_exe() {
        if let Some(dir) = exe.parent() {
            candidates.push(dir.join("fixtures"));
            candidates.push(dir.join("../share/grassd/fixtures"));
        }
    }
    candidates.push(PathBuf::from(BUILD_FIXTURES));
    candidates.into_iter().find(|c| c.join("replay").is_dir())
}

/// The demo config text for a fixtures folder (its `replay/` images and `models/`).
fn demo_toml(fixtures_dir: &Path) -> String {
    let dir = fixtures_dir
        .display()
        .to_string()
        .replace('\\', "\\\\")
        .replace('"', "\\\"");
    DEMO_TEMPLATE
        .replace("@REPLAY_DIR@", &format!("{dir}/replay"))
        .replace("@FIXTURES_DIR@", &dir)
}

/// The built-in demo, written as a config file so it goes through exactly the same parsing.
const DEMO_TEMPLATE: &str = include_str!("demo.toml");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_builtin_demo_config_parses_and_has_six_cameras() {
        let cfg = Config::builtin_demo().expect("demo config");
        assert_eq!(cfg.cameras.len(), 6);
        assert!(cfg.is_demo);
        assert!(cfg.base_dir.join("replay").is_dir());
    }
}

//! Camera capture: the [`FrameSource`] abstraction, its backends, pixel-format conversion and
//! the capture → worker → delivery [`pipeline`].
//!
//! Why it is shaped so:
//! - A source writes into a caller-owned, pooled [`FrameBuf`] (copper's `new/start/process/stop`
//!   lifecycle, libv4l's `CaptureStream::next`), because a borrowed driver buffer cannot cross a
//!   channel and a fresh `Vec` per frame would allocate in the hot path.
//! - `next_frame` returning `Ok(None)` means "timeout, nothing arrived"; a vanished device is an
//!   `Err` whose [`CaptureErrorKind::is_device_lost`] is true, never a silent `None` (the mistake
//!   kornia's `grab_frame` makes). Frame-level problems (corrupt, wrong size, conversion) are
//!   errors too, so the pipeline can count them under their own reason and carry on.
//! - `start` acquires the device and `stop` releases it, so the pipeline reconnects a lost
//!   camera by calling `stop` then `start` again on the same source (after a backoff): the
//!   replay backend uses this to model a camera that is unplugged for a while.
//! - [`SourceConfig`] always has every backend variant, whichever cargo features are built, so a
//!   config naming `aravis` parses everywhere; [`open`] then fails with
//!   [`CaptureErrorKind::BackendNotBuilt`] naming the camera, the backend and the cargo feature,
//!   never a silent fallback.

use std::path::PathBuf;
use std::time::Duration;

use serde::Deserialize;

use crate::frame::RgbView;

pub mod convert;
pub mod pipeline;
pub mod replay;
pub mod stats;

#[cfg(feature = "aravis")]
pub mod aravis;
#[cfg(feature = "dc1394")]
pub mod dc1394;
#[cfg(all(feature = "v4l2", target_os = "linux"))]
pub mod v4l2;
/// V4L2 pieces that need no device (format mapping, negotiation check, control plan); always
/// built so they are unit-tested in every configuration.
pub mod v4l2_plan;

pub use convert::{ConvertError, PixelFormat};
pub use pipeline::{
    CameraSpec, Delivery, FrameProcessor, Pipeline, PipelineConfig, PipelineError, ResultSink,
    StopReport, WorkerHealth,
};
pub use replay::{Fault, FaultKind, ReplayConfig, ReplaySource};
pub use stats::{CameraState, CameraStats, DropReason, StatsSnapshot};
pub use v4l2_plan::V4l2Config;

/// Timestamps and sequence of one captured frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameMeta {
    /// Per camera, 0, 1, 2, … per captured frame (assigned by the pipeline's capture thread, so
    /// it stays monotonic across reconnects; sources number their own frames the same way).
    pub sequence: u64,
    /// Host CLOCK_MONOTONIC when the frame arrived (ns): when the driver received it where
    /// the driver stamps frames with a host clock ([`capture_times`]), else when it was taken.
    pub capture_monotonic_ns: u64,
    /// Host CLOCK_REALTIME of the same moment (ns).
    pub capture_realtime_ns: u64,
    /// The camera's or driver's own timestamp (ns, backend-defined epoch), where it has one.
    pub device_timestamp_ns: Option<u64>,
    /// Frames that were waiting in the driver's queue before this one and were skipped so
    /// that this, the newest, is delivered (set by the source; the pipeline counts each as
    /// captured and dropped `superseded`, and numbers them, so the sequence jumps past them).
    pub superseded: u32,
    /// The camera's stream this frame came from: its reconnect count when it was captured
    /// (set by the pipeline's capture thread). A result whose camera has reconnected since, or
    /// is down, is from a stream that ended and never reads as current.
    pub stream: u64,
}

/// A driver's host-clock timestamp of a frame: when the driver received it, before it waited
/// in the driver's queue for the capture thread.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HostStamp {
    /// CLOCK_MONOTONIC, ns (V4L2 buffers flagged `TIMESTAMP_MONOTONIC`).
    Monotonic(u64),
    /// CLOCK_REALTIME, ns (libdc1394's frame timestamp, Aravis's system timestamp).
    Realtime(u64),
}

/// A frame's capture time on both clocks, given the host clocks `now` (monotonic, realtime)
/// when the capture thread took it and the driver's own host timestamp, if any. The frame is
/// as old as the driver says: a frame that waited in the driver's queue while the thread was
/// held up must not read as fresh, so the age the stamp implies moves both clocks back. A stamp
/// in the future (a clock stepped, a broken driver) counts as age 0: never later than now.
pub fn capture_times(stamp: Option<HostStamp>, now: (u64, u64)) -> (u64, u64) {
    let (mono, real) = now;
    let age = match stamp {
        Some(HostStamp::Monotonic(t)) => mono.saturating_sub(t),
        Some(HostStamp::Realtime(t)) => real.saturating_sub(t),
        None => 0,
    };
    (mono.saturating_sub(age), real.saturating_sub(age))
}

/// Waits up to `timeout` for `fd` to be readable, for the backends that wait on a driver's fd
/// (V4L2, FireWire): `Ok(Some(revents))` when something happened (a filled buffer, or an error
/// or hang-up the caller judges from `revents`), `Ok(None)` when the time ran out. A signal
/// that interrupts the wait (the daemon's handlers may run on any thread) resumes it for the
/// time left: it must not read as a lost camera, nor end the wait early.
pub fn wait_readable(fd: std::os::raw::c_int, timeout: Duration) -> std::io::Result<Option<i16>> {
    let deadline = std::time::Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        // Rounded up, so a wait of under a millisecond still waits rather than spinning.
        let ms = left.as_micros().div_ceil(1000).min(i32::MAX as u128) as i32;
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid, initialised pollfd and a count of 1; poll only writes `revents`.
        #[allow(unsafe_code)]
        let n = unsafe { libc::poll(&mut pfd, 1, ms) };
        match n {
            0 => return Ok(None),
            n if n > 0 => return Ok(Some(pfd.revents)),
            _ => {
                let e = std::io::Error::last_os_error();
                if e.kind() != std::io::ErrorKind::Interrupted {
                    return Err(e);
                }
                if std::time::Instant::now() >= deadline {
                    return Ok(None);
                }
            }
        }
    }
}

/// A pooled RGB8 frame buffer. Sources resize `data` within its capacity (allocated once by
/// [`FrameBuf::new`]), so steady-state capture does not allocate.
#[derive(Debug, Clone, Default)]
pub struct FrameBuf {
    pub width: usize,
    pub height: usize,
    /// Packed RGB8, `width * height * 3` bytes when the frame is well formed.
    pub data: Vec<u8>,
    pub meta: FrameMeta,
}

impl FrameBuf {
    /// A zeroed buffer for `width x height` RGB8 frames.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0; width * height * 3],
            meta: FrameMeta::default(),
        }
    }

    /// Borrowed view of the pixels (the caller checked the size; see [`FrameBuf::is_well_formed`]).
    pub fn view(&self) -> RgbView<'_> {
        RgbView {
            width: self.width,
            height: self.height,
            data: &self.data,
        }
    }

    /// Sets the size and makes `data` exactly `width * height * 3` bytes long (reusing the
    /// existing allocation when it is large enough), returning the pixel bytes to fill.
    pub fn prepare(&mut self, width: usize, height: usize) -> &mut [u8] {
        self.width = width;
        self.height = height;
        self.data.resize(width * height * 3, 0);
        &mut self.data
    }

    /// True when `data` holds exactly `width * height` RGB8 pixels.
    pub fn is_well_formed(&self) -> bool {
        self.width > 0 && self.height > 0 && self.data.len() == self.width * self.height * 3
    }
}

/// A camera: open it (with [`open`]), `start` streaming, pull frames, `stop`.
pub trait FrameSource: Send {
    /// Acquires the device and starts streaming. Called again after `stop` to reconnect.
    fn start(&mut self) -> Result<(), CaptureError>;
    /// Waits up to `timeout` for the next frame and writes it (RGB8) into `into`.
    /// `Ok(None)`: the timeout elapsed. Device loss is an `Err`, never `None`. Where the driver
    /// already holds newer frames (the thread fell behind), a source may deliver the newest
    /// and set [`FrameMeta::superseded`] to the number it skipped.
    fn next_frame(
        &mut self,
        timeout: Duration,
        into: &mut FrameBuf,
    ) -> Result<Option<FrameMeta>, CaptureError>;
    /// Stops streaming and releases the device. Must be safe to call more than once.
    fn stop(&mut self) -> Result<(), CaptureError>;
    /// Whether the source stays usable after a panic in one of its calls (then it is stopped
    /// and started again, keeping its state); otherwise the capture thread opens it anew,
    /// since a driver binding may be in any state after a panic. Default: no.
    fn survives_panic(&self) -> bool {
        false
    }
}

/// A capture failure, always naming the camera.
#[derive(Debug, thiserror::Error)]
#[error("camera {camera}")]
pub struct CaptureError {
    pub camera: String,
    #[source]
    pub kind: CaptureErrorKind,
    /// Frames the source skipped in the driver's queue before it met this error (see
    /// [`FrameMeta::superseded`]): counted by the pipeline whatever the error is.
    pub superseded: u32,
}

impl CaptureError {
    pub fn new(camera: &str, kind: CaptureErrorKind) -> Self {
        Self {
            camera: camera.to_owned(),
            kind,
            superseded: 0,
        }
    }

    /// The same error, reporting `n` frames skipped before it.
    pub fn with_superseded(self, n: u32) -> Self {
        Self {
            superseded: n,
            ..self
        }
    }
}

/// What went wrong. Grouped by what the pipeline does about it: see
/// [`CaptureErrorKind::is_device_lost`] and [`CaptureErrorKind::drop_reason`].
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CaptureErrorKind {
    /// The config names a backend this binary was built without.
    #[error(
        "backend {backend:?} is not built into this binary (rebuild with `--features {feature}`)"
    )]
    BackendNotBuilt {
        backend: &'static str,
        feature: &'static str,
    },
    /// The source config is invalid.
    #[error("invalid source config `{field}`: {reason}")]
    Config { field: &'static str, reason: String },
    /// A file the source needs could not be read.
    #[error("{}: cannot read", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A replay image could not be decoded.
    #[error("cannot load replay image")]
    Image {
        #[source]
        source: crate::frame::FrameError,
    },
    /// The device could not be opened or configured.
    #[error("cannot open {device}: {reason}")]
    Open { device: String, reason: String },
    /// The device negotiated something other than what the config requires.
    #[error("negotiated {negotiated}, config requires {required}")]
    FormatMismatch {
        negotiated: String,
        required: String,
    },
    /// The device vanished or its stream failed: the pipeline reopens it with backoff.
    #[error("device lost: {reason}")]
    DeviceLost { reason: String },
    /// A device that is (still) gone at reconnect time.
    #[error("device unavailable: {reason}")]
    Unavailable { reason: String },
    /// A frame arrived damaged (error flag, empty or truncated payload): dropped, counted.
    #[error("corrupt frame: {reason}")]
    Corrupt { reason: String },
    /// A frame of another size than the camera is configured for: dropped, counted.
    #[error("frame is {width}x{height}, camera is configured for {want_width}x{want_height}")]
    WrongSize {
        width: usize,
        height: usize,
        want_width: usize,
        want_height: usize,
    },
    /// The pixel data could not be converted to RGB8: dropped, counted.
    #[error("pixel conversion failed")]
    Conversion {
        #[source]
        source: ConvertError,
    },
    /// A finite source (replay without `loop`) has delivered all its frames.
    #[error("end of stream")]
    EndOfStream,
    /// Any other backend failure (an SDK call that failed with its message).
    #[error("{call}: {reason}")]
    Backend { call: &'static str, reason: String },
}

impl CaptureErrorKind {
    /// The config asks for something that cannot work (a missing backend, a bad source
    /// setting, an unreadable or undecodable replay file): restarting cannot fix it, unlike a
    /// device that is absent or failing. A format the device did not take is not counted here:
    /// a GigE camera refuses a pixel format while another client holds control, and that
    /// passes, so the service keeps restarting for it.
    pub fn is_config_error(&self) -> bool {
        matches!(
            self,
            CaptureErrorKind::BackendNotBuilt { .. }
                | CaptureErrorKind::Config { .. }
                | CaptureErrorKind::Io { .. }
                | CaptureErrorKind::Image { .. }
        )
    }

    /// The device is gone (or its stream broke): reopen with backoff, report Down meanwhile.
    pub fn is_device_lost(&self) -> bool {
        matches!(
            self,
            CaptureErrorKind::DeviceLost { .. }
                | CaptureErrorKind::Unavailable { .. }
                | CaptureErrorKind::Backend { .. }
                | CaptureErrorKind::Open { .. }
        )
    }

    /// A frame arrived but cannot be used: the reason it is counted under.
    pub fn drop_reason(&self) -> Option<DropReason> {
        match self {
            CaptureErrorKind::Corrupt { .. } => Some(DropReason::Corrupt),
            CaptureErrorKind::WrongSize { .. } => Some(DropReason::WrongSize),
            CaptureErrorKind::Conversion { .. } => Some(DropReason::Conversion),
            _ => None,
        }
    }
}

/// Where a camera's frames come from (`backend = "..."` in the camera's `source` table).
///
/// ```toml
/// [camera.source]
/// backend = "replay"              # or "v4l2", "aravis", "dc1394"
/// path = "fixtures/replay"        # folder, one image, or raw capture (.rgb); or dir/images/raw
/// fps = 30                        # absent or 0: as fast as the pipeline pulls
/// loop = true
/// faults = [
///   { at-frame = 100, kind = "stall", duration-ms = 300 },
///   { at-ms = 5000, kind = "disconnect", down-for-ms = 2000 },
///   { at-frame = 250, kind = "corrupt" },
///   { at-frame = 260, kind = "truncated" },
///   { at-frame = 270, kind = "wrong-size", width = 320, height = 240 },
///   { at-frame = 300, kind = "burst", count = 20 },
/// ]
/// # v4l2:   device = "/dev/v4l/by-id/…", pixel-format = "YUYV", fps, buffers, exposure, gain, white-balance
/// # aravis: device = "192.168.1.20", pixel-format = "BayerRG8", frame-rate, exposure-us, gain-db, stream-buffers, packet-size
/// # dc1394: guid = "0x000a4701…", frame-rate = 30 (15 or 30), dma-buffers
/// ```
#[derive(Clone, Debug, PartialEq)]
pub enum SourceConfig {
    Replay(ReplayConfig),
    V4l2(V4l2Config),
    Aravis(AravisConfig),
    Dc1394(Dc1394Config),
}

/// Sixteen decimal digits without `0x`: hex or decimal? See [`parse_iidc_guid`].
fn is_ambiguous_guid(t: &str) -> bool {
    t.len() == 16 && t.bytes().all(|b| b.is_ascii_digit())
}

impl SourceConfig {
    /// The device this source opens, as one string per device, with the key that names it:
    /// two cameras of a config must not open the same one (the second open would fail, or
    /// steal the first's stream, and its sector would stay UNKNOWN). `None` for a replay: two
    /// cameras may replay one file. A V4L2 path is resolved through its links
    /// (`/dev/v4l/by-id/…` and `/dev/video0` are one device); a GUID is compared by value.
    pub fn device_identity(&self) -> Option<(&'static str, String)> {
        match self {
            SourceConfig::Replay(_) => None,
            SourceConfig::V4l2(c) => {
                let path = std::fs::canonicalize(&c.device).unwrap_or_else(|_| c.device.clone());
                Some(("device", format!("V4L2 device {}", path.display())))
            }
            SourceConfig::Aravis(c) => {
                Some(("device", format!("Aravis device {:?}", c.device.trim())))
            }
            SourceConfig::Dc1394(c) => Some((
                "guid",
                match parse_iidc_guid(&c.guid) {
                    Some(g) => format!("FireWire GUID {g:#018x}"),
                    None => format!("FireWire GUID {:?}", c.guid),
                },
            )),
        }
    }

    /// The frame rate the config asks of the source, where it says one.
    pub fn nominal_fps(&self) -> Option<f64> {
        let fps = match self {
            SourceConfig::Replay(r) => r.fps,
            SourceConfig::V4l2(v) => v.fps,
            SourceConfig::Aravis(a) => a.frame_rate,
            SourceConfig::Dc1394(d) => Some(d.frame_rate),
        };
        fps.filter(|f| f.is_finite() && *f > 0.0)
    }
}

/// The backends' names, as `backend = "…"` spells them.
const BACKENDS: &[&str] = &["replay", "v4l2", "aravis", "dc1394"];

/// By `backend`, then the backend's own table. Not serde's internally tagged enum: that buffers
/// the table and its errors lose the key (`invalid type: string "ten", expected f64` with no
/// `fps`); deserialized this way they say ``in `fps` `` and the config names the line.
impl<'de> Deserialize<'de> for SourceConfig {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let mut table = toml::Table::deserialize(d)?;
        let backend = match table.remove("backend") {
            Some(toml::Value::String(b)) => b,
            Some(other) => {
                return Err(D::Error::custom(format!(
                    "backend must be a string (one of {}), not {}",
                    BACKENDS.join(", "),
                    other.type_str()
                )))
            }
            None => return Err(D::Error::missing_field("backend")),
        };
        let rest = toml::Value::Table(table);
        let parsed = match backend.as_str() {
            "replay" => ReplayConfig::deserialize(rest).map(SourceConfig::Replay),
            "v4l2" => V4l2Config::deserialize(rest).map(SourceConfig::V4l2),
            "aravis" => AravisConfig::deserialize(rest).map(SourceConfig::Aravis),
            "dc1394" => Dc1394Config::deserialize(rest).map(SourceConfig::Dc1394),
            other => return Err(D::Error::unknown_variant(other, BACKENDS)),
        };
        parsed.map_err(|e| D::Error::custom(e.to_string().trim_end().replace('\n', " ")))
    }
}

impl SourceConfig {
    /// The backend name as written in config files.
    pub fn backend_name(&self) -> &'static str {
        match self {
            SourceConfig::Replay(_) => "replay",
            SourceConfig::V4l2(_) => "v4l2",
            SourceConfig::Aravis(_) => "aravis",
            SourceConfig::Dc1394(_) => "dc1394",
        }
    }

    /// Resolves the relative file paths in the config (replay `dir`, `images`, `raw`) against
    /// `base` (the config file's folder); absolute paths and device names are left alone.
    pub fn resolve_paths(&mut self, base: &std::path::Path) {
        if let SourceConfig::Replay(r) = self {
            let fix = |p: &mut PathBuf| {
                if p.is_relative() {
                    *p = base.join(&*p);
                }
            };
            r.dir.iter_mut().for_each(fix);
            r.path.iter_mut().for_each(fix);
            r.raw.iter_mut().for_each(fix);
            r.images.iter_mut().flatten().for_each(fix);
        }
    }

    /// The cargo feature that builds this backend (`None`: always built).
    pub fn cargo_feature(&self) -> Option<&'static str> {
        match self {
            SourceConfig::Replay(_) => None,
            SourceConfig::V4l2(_) => Some("v4l2"),
            SourceConfig::Aravis(_) => Some("aravis"),
            SourceConfig::Dc1394(_) => Some("dc1394"),
        }
    }
}

/// GigE Vision / USB3 Vision camera through Aravis (feature `aravis`).
#[derive(Deserialize, Clone, Debug, PartialEq)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct AravisConfig {
    /// Aravis device id or address ("192.168.1.20", "The Imaging Source-12345678"). Required:
    /// a daemon never opens "the first camera it finds".
    pub device: String,
    /// GenICam pixel format: "Mono8", "RGB8", "BayerRG8", "BayerGR8", "BayerGB8", "BayerBG8",
    /// "YUV422Packed" (UYVY order).
    pub pixel_format: String,
    /// Frames per second; `fps` is accepted too.
    #[serde(default, alias = "fps")]
    pub frame_rate: Option<f64>,
    /// Exposure time in microseconds.
    #[serde(default)]
    pub exposure_us: Option<f64>,
    #[serde(default)]
    pub gain_db: Option<f64>,
    /// Buffers pushed to the stream (default 8).
    #[serde(default)]
    pub stream_buffers: Option<usize>,
    /// GigE packet size in bytes (default: Aravis's negotiation).
    #[serde(default)]
    pub packet_size: Option<u32>,
}

/// FireWire IIDC camera through libdc1394 (feature `dc1394`), e.g. the DFK 21AF04.
#[derive(Deserialize, Clone, Debug, PartialEq)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Dc1394Config {
    /// 64-bit IEEE 1394 GUID (hex string "0x…" or decimal). Required.
    pub guid: String,
    /// 15 or 30 (frames per second); `fps` is accepted too.
    #[serde(default = "default_dc1394_rate", alias = "fps")]
    pub frame_rate: f64,
    /// DMA ring buffers (default 4).
    #[serde(default)]
    pub dma_buffers: Option<u32>,
}

fn default_dc1394_rate() -> f64 {
    30.0
}

/// GenICam pixel-format names the Aravis backend accepts, and the converter each one takes.
pub const GENICAM_PIXEL_FORMATS: &[(&str, PixelFormat)] = &[
    ("Mono8", PixelFormat::Mono8),
    ("RGB8", PixelFormat::Rgb8),
    ("RGB8Packed", PixelFormat::Rgb8),
    ("BGR8", PixelFormat::Bgr8),
    ("BGR8Packed", PixelFormat::Bgr8),
    ("BayerRG8", PixelFormat::BayerRggb8),
    ("BayerBG8", PixelFormat::BayerBggr8),
    ("BayerGR8", PixelFormat::BayerGrbg8),
    ("BayerGB8", PixelFormat::BayerGbrg8),
    ("YUV422Packed", PixelFormat::Uyvy),
    ("YUV422_8_UYVY", PixelFormat::Uyvy),
    ("YUV422_YUYV_Packed", PixelFormat::Yuyv),
    ("YUV422_8", PixelFormat::Yuyv),
];

/// The Aravis backend's `pixel-format`, by its GenICam name (exact case, as GenICam spells it).
pub fn genicam_pixel_format(name: &str) -> Result<PixelFormat, CaptureErrorKind> {
    GENICAM_PIXEL_FORMATS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|&(_, f)| f)
        .ok_or_else(|| {
            let names: Vec<&str> = GENICAM_PIXEL_FORMATS.iter().map(|(n, _)| *n).collect();
            CaptureErrorKind::Config {
                field: "pixel-format",
                reason: format!("{name:?} is not one of {}", names.join(", ")),
            }
        })
}

/// The IIDC backend's frame rates: 640x480 YUV422 on an S400 bus (at 60 fps a cycle's packet
/// would be 5120 bytes, beyond S400's 4096).
pub const IIDC_FRAME_RATES: [f64; 2] = [15.0, 30.0];

/// The GUID and the index in [`IIDC_FRAME_RATES`] of an IIDC camera's config, checked against
/// the one mode the backend drives (640x480).
pub fn iidc_settings(
    cfg: &Dc1394Config,
    width: usize,
    height: usize,
) -> Result<(u64, usize), CaptureErrorKind> {
    let guid = parse_iidc_guid(&cfg.guid).ok_or_else(|| CaptureErrorKind::Config {
        field: "guid",
        reason: if is_ambiguous_guid(cfg.guid.trim()) {
            format!(
                "{:?}: 16 digits read as hex (as GUIDs are printed) or as decimal; write 0x{} for hex",
                cfg.guid,
                cfg.guid.trim()
            )
        } else {
            format!("{:?} is not a 64-bit GUID (hex 0x… or decimal)", cfg.guid)
        },
    })?;
    let rate = IIDC_FRAME_RATES
        .iter()
        .position(|r| (cfg.frame_rate - r).abs() < 0.01)
        .ok_or_else(|| CaptureErrorKind::Config {
            field: "frame-rate",
            reason: format!(
                "{} fps: 640x480 YUV422 over FireWire 400 runs at 15 or 30 (60 needs more than an S400 packet holds)",
                cfg.frame_rate
            ),
        })?;
    if (width, height) != (640, 480) {
        return Err(CaptureErrorKind::Config {
            field: "width/height",
            reason: format!("{width}x{height}: the IIDC backend drives 640x480 YUV422 only"),
        });
    }
    Ok((guid, rate))
}

/// An IEEE 1394 GUID: hex with `0x`, decimal, or bare hex. Sixteen bare decimal digits are
/// refused (`None`): GUIDs are printed as 16 hex digits, so `0007480000000001` is most likely
/// hex, yet reads as a decimal number too; the wrong reading would open another camera.
pub fn parse_iidc_guid(s: &str) -> Option<u64> {
    let t = s.trim();
    if let Some(h) = t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
        return u64::from_str_radix(h, 16).ok();
    }
    if is_ambiguous_guid(t) {
        return None;
    }
    t.parse::<u64>()
        .ok()
        .or_else(|| u64::from_str_radix(t, 16).ok())
}

impl SourceConfig {
    /// The settings its backend would refuse at open whatever the device (pixel formats, the
    /// IIDC GUID, rate and size), checked without one: config loading calls it, so
    /// `check-config` refuses what `run` would, and names the line. Replay files are read by
    /// [`open`].
    pub fn check_settings(&self, width: usize, height: usize) -> Result<(), CaptureErrorKind> {
        match self {
            SourceConfig::Replay(_) => Ok(()),
            SourceConfig::V4l2(c) => {
                not_empty("device", c.device.as_os_str().is_empty())?;
                v4l2_plan::parse_pixel_format(&c.pixel_format)?;
                // Whole frames per second: V4L2 takes an integer interval.
                within("fps", c.fps, 1.0, MAX_FPS)?;
                within("buffers", c.buffers.map(f64::from), 2.0, 32.0)
            }
            SourceConfig::Aravis(c) => {
                not_empty("device", c.device.trim().is_empty())?;
                genicam_pixel_format(&c.pixel_format)?;
                within("frame-rate", c.frame_rate, 0.1, MAX_FPS)?;
                within("exposure-us", c.exposure_us, 1.0, 1e8)?;
                within("gain-db", c.gain_db, -100.0, 100.0)?;
                within(
                    "stream-buffers",
                    c.stream_buffers.map(|b| b as f64),
                    2.0,
                    256.0,
                )?;
                within("packet-size", c.packet_size.map(f64::from), 576.0, 65_535.0)
            }
            SourceConfig::Dc1394(c) => {
                iidc_settings(c, width, height)?;
                within("dma-buffers", c.dma_buffers.map(f64::from), 2.0, 64.0)
            }
        }
    }
}

/// The highest frame rate a source config may ask for.
const MAX_FPS: f64 = 1000.0;

fn not_empty(field: &'static str, empty: bool) -> Result<(), CaptureErrorKind> {
    if empty {
        return Err(CaptureErrorKind::Config {
            field,
            reason: "must not be empty (it says which camera to open)".into(),
        });
    }
    Ok(())
}

/// `value`, when set, is a number in `lo..=hi` (a backend would otherwise clamp it, or hand
/// NaN to the driver, without a word).
fn within(
    field: &'static str,
    value: Option<f64>,
    lo: f64,
    hi: f64,
) -> Result<(), CaptureErrorKind> {
    match value {
        Some(v) if !(lo..=hi).contains(&v) => Err(CaptureErrorKind::Config {
            field,
            reason: format!("{v} is not in {lo}..={hi}"),
        }),
        _ => Ok(()),
    }
}

/// True when this binary was built with the backend `cfg` names.
pub fn backend_built(cfg: &SourceConfig) -> bool {
    match cfg {
        SourceConfig::Replay(_) => true,
        SourceConfig::V4l2(_) => cfg!(all(feature = "v4l2", target_os = "linux")),
        SourceConfig::Aravis(_) => cfg!(feature = "aravis"),
        SourceConfig::Dc1394(_) => cfg!(feature = "dc1394"),
    }
}

/// Builds the source for camera `camera_id` (frames of `width x height`) from its config.
/// Validates the config and, for hardware backends, opens and configures the device once so a
/// format mismatch is reported at startup; [`FrameSource::start`] starts streaming.
///
/// # Errors
/// [`CaptureErrorKind::BackendNotBuilt`] when the backend's cargo feature is off; otherwise the
/// backend's open/config errors, all naming `camera_id`.
pub fn open(
    camera_id: &str,
    width: usize,
    height: usize,
    cfg: &SourceConfig,
) -> Result<Box<dyn FrameSource>, CaptureError> {
    open_if_built(camera_id, width, height, cfg, backend_built(cfg))
}

/// [`open`], told whether the backend is built (tests pass `false` to reach the error a build
/// without the feature gives).
fn open_if_built(
    camera_id: &str,
    width: usize,
    height: usize,
    cfg: &SourceConfig,
    built: bool,
) -> Result<Box<dyn FrameSource>, CaptureError> {
    if width == 0 || height == 0 {
        return Err(CaptureError::new(
            camera_id,
            CaptureErrorKind::Config {
                field: "width/height",
                reason: format!("{width}x{height} is empty"),
            },
        ));
    }
    cfg.check_settings(width, height)
        .map_err(|kind| CaptureError::new(camera_id, kind))?;
    if !(built && backend_built(cfg)) {
        return Err(CaptureError::new(
            camera_id,
            CaptureErrorKind::BackendNotBuilt {
                backend: cfg.backend_name(),
                feature: cfg.cargo_feature().unwrap_or("daemon"),
            },
        ));
    }
    match cfg {
        SourceConfig::Replay(c) => Ok(Box::new(replay::ReplaySource::open(
            camera_id, width, height, c,
        )?)),
        #[cfg(all(feature = "v4l2", target_os = "linux"))]
        SourceConfig::V4l2(c) => Ok(Box::new(v4l2::V4l2Source::open(
            camera_id, width, height, c,
        )?)),
        #[cfg(feature = "aravis")]
        SourceConfig::Aravis(c) => Ok(Box::new(aravis::AravisSource::open(
            camera_id, width, height, c,
        )?)),
        #[cfg(feature = "dc1394")]
        SourceConfig::Dc1394(c) => Ok(Box::new(dc1394::Dc1394Source::open(
            camera_id, width, height, c,
        )?)),
        #[allow(unreachable_patterns)]
        _ => unreachable!("backend_built() returned true for a backend without code"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iidc_guids_parse_as_hex_or_decimal_and_only_the_dfk_21af04_rates_pass() {
        assert_eq!(
            parse_iidc_guid("0x000a47011234abcd"),
            Some(0x000a_4701_1234_abcd)
        );
        assert_eq!(
            parse_iidc_guid("000a47011234abcd"),
            Some(0x000a_4701_1234_abcd)
        );
        assert_eq!(parse_iidc_guid("42"), Some(42));
        // Hex as printed, or a decimal number? Neither guess is safe.
        assert_eq!(parse_iidc_guid("0007480000000001"), None);
        assert_eq!(
            parse_iidc_guid("0x0007480000000001"),
            Some(0x7_4800_0000_0001)
        );
        let ambiguous = Dc1394Config {
            guid: "0007480000000001".into(),
            frame_rate: 30.0,
            dma_buffers: None,
        };
        let e = iidc_settings(&ambiguous, 640, 480).unwrap_err().to_string();
        assert!(e.contains("write 0x0007480000000001 for hex"), "{e}");
        assert_eq!(parse_iidc_guid("0xnothex"), None);
        let rate = |frame_rate| {
            let cfg = Dc1394Config {
                guid: "0x1".into(),
                frame_rate,
                dma_buffers: None,
            };
            iidc_settings(&cfg, 640, 480).map(|(_, r)| IIDC_FRAME_RATES[r])
        };
        assert_eq!(rate(15.0).unwrap(), 15.0);
        assert_eq!(rate(30.0).unwrap(), 30.0);
        assert!(rate(60.0).is_err(), "5120-byte packets do not fit S400");
        assert!(rate(25.0).is_err());
    }

    #[test]
    fn frame_level_errors_are_counted_under_their_own_reason_and_device_errors_under_none() {
        use crate::capture::stats::DropReason;
        let conversion = CaptureErrorKind::Conversion {
            source: ConvertError::Truncated {
                format: PixelFormat::Yuyv,
                width: 4,
                height: 2,
                want: 16,
                got: 3,
            },
        };
        let cases = [
            (
                CaptureErrorKind::Corrupt { reason: "x".into() },
                Some(DropReason::Corrupt),
            ),
            (
                CaptureErrorKind::WrongSize {
                    width: 1,
                    height: 1,
                    want_width: 2,
                    want_height: 2,
                },
                Some(DropReason::WrongSize),
            ),
            (conversion, Some(DropReason::Conversion)),
            (CaptureErrorKind::DeviceLost { reason: "x".into() }, None),
            (CaptureErrorKind::EndOfStream, None),
        ];
        for (kind, reason) in cases {
            assert_eq!(kind.drop_reason(), reason, "{kind:?}");
        }
    }

    #[test]
    fn a_wait_on_a_driver_fd_resumes_after_a_signal_and_sees_data_or_its_timeout() {
        static RECEIVED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        extern "C" fn ignore(_: libc::c_int) {
            // An atomic add is async-signal-safe.
            RECEIVED.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        }
        let mut fds = [0; 2];
        // SAFETY: pipe(2) writes two fds into the array; a handler that does nothing is
        // async-signal-safe, installed without SA_RESTART so poll fails with EINTR; the
        // signal goes to this test's own waiting thread, which is alive until joined.
        #[allow(unsafe_code)]
        let (rc, waiter) = unsafe {
            let mut act: libc::sigaction = std::mem::zeroed();
            act.sa_sigaction = ignore as extern "C" fn(libc::c_int) as usize;
            assert_eq!(
                libc::sigaction(libc::SIGUSR1, &act, std::ptr::null_mut()),
                0
            );
            (libc::pipe(fds.as_mut_ptr()), libc::pthread_self())
        };
        assert_eq!(rc, 0);
        let [read_end, write_end] = fds;
        // Nothing written: the whole timeout passes, interrupted twice on the way.
        let interrupter = std::thread::spawn(move || {
            for _ in 0..2 {
                std::thread::sleep(Duration::from_millis(60));
                // SAFETY: see above.
                #[allow(unsafe_code)]
                unsafe {
                    libc::pthread_kill(waiter, libc::SIGUSR1)
                };
            }
        });
        let started = std::time::Instant::now();
        assert_eq!(
            wait_readable(read_end, Duration::from_millis(300)).unwrap(),
            None
        );
        assert!(started.elapsed() >= Duration::from_millis(300));
        interrupter.join().unwrap();
        // Both signals came during the wait (it outlasts them): they really interrupted it.
        assert_eq!(RECEIVED.load(std::sync::atomic::Ordering::SeqCst), 2);
        // Interrupted, then written to: the wait sees the data.
        let writer = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(60));
            // SAFETY: see above.
            #[allow(unsafe_code)]
            unsafe {
                libc::pthread_kill(waiter, libc::SIGUSR1);
            }
            std::thread::sleep(Duration::from_millis(60));
            // SAFETY: one byte from a live buffer into the pipe's write end.
            #[allow(unsafe_code)]
            unsafe {
                libc::write(write_end, [1u8].as_ptr().cast(), 1)
            }
        });
        let revents = wait_readable(read_end, Duration::from_secs(10)).unwrap();
        assert_eq!(revents.map(|r| r & libc::POLLIN), Some(libc::POLLIN));
        assert_eq!(writer.join().unwrap(), 1);
        assert_eq!(RECEIVED.load(std::sync::atomic::Ordering::SeqCst), 3);
        // SAFETY: both fds are ours and not used after this.
        #[allow(unsafe_code)]
        unsafe {
            libc::close(read_end);
            libc::close(write_end);
        }
    }

    #[test]
    fn a_frame_that_waited_in_the_driver_is_as_old_as_its_stamp_and_never_in_the_future() {
        let now = (5_000_000_000, 1_700_000_000_000_000_000);
        assert_eq!(capture_times(None, now), now);
        // Received 40 ms before the thread took it, on either clock: both move back 40 ms.
        let back = (now.0 - 40_000_000, now.1 - 40_000_000);
        assert_eq!(
            capture_times(Some(HostStamp::Monotonic(now.0 - 40_000_000)), now),
            back
        );
        assert_eq!(
            capture_times(Some(HostStamp::Realtime(now.1 - 40_000_000)), now),
            back
        );
        // A stamp after now (a stepped clock) is now, not later.
        assert_eq!(
            capture_times(Some(HostStamp::Monotonic(now.0 + 7)), now),
            now
        );
        assert_eq!(
            capture_times(Some(HostStamp::Realtime(now.1 + 7)), now),
            now
        );
        // A realtime stamp from before the monotonic clock's epoch ages the frame to 0, not
        // around.
        assert_eq!(capture_times(Some(HostStamp::Realtime(1)), now).0, 0);
    }

    #[test]
    fn every_backend_variant_parses_whatever_features_are_built() {
        let t = r#"
            [[cam]]
            backend = "replay"
            dir = "fixtures/replay"
            [[cam]]
            backend = "v4l2"
            device = "/dev/video0"
            pixel-format = "YUYV"
            [[cam]]
            backend = "aravis"
            device = "127.0.0.1"
            pixel-format = "Mono8"
            [[cam]]
            backend = "dc1394"
            guid = "0x000a4701120a2b3c"
        "#;
        #[derive(Deserialize)]
        struct T {
            cam: Vec<SourceConfig>,
        }
        let t: T = toml::from_str(t).unwrap();
        let names: Vec<_> = t.cam.iter().map(|c| c.backend_name()).collect();
        assert_eq!(names, ["replay", "v4l2", "aravis", "dc1394"]);
    }

    #[test]
    fn the_camera_sources_of_the_shipped_rig_and_replay_configs_parse() {
        for file in [
            "hw/rigs/six-dfk21af04.toml",
            "fixtures/configs/replay-two.toml",
        ] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
            let Ok(text) = std::fs::read_to_string(&path) else {
                continue; // not in this checkout
            };
            let v: toml::Value = toml::from_str(&text).unwrap();
            let cams = v
                .get("camera")
                .and_then(|c| c.as_array())
                .cloned()
                .unwrap_or_default();
            assert!(!cams.is_empty(), "{file}");
            for c in cams {
                let src = c.get("source").cloned().unwrap();
                let parsed = SourceConfig::deserialize(src.clone());
                assert!(parsed.is_ok(), "{file}: {src}: {parsed:?}");
            }
        }
    }

    #[test]
    fn an_unknown_key_in_a_source_is_rejected() {
        let r: Result<SourceConfig, _> = toml::from_str(
            "backend = \"aravis\"\ndevice = \"x\"\npixel-format = \"Mono8\"\nbogus = 1",
        );
        assert!(r.unwrap_err().to_string().contains("bogus"));
    }

    #[test]
    fn opening_a_backend_that_is_not_built_names_camera_backend_and_feature() {
        let cfg = SourceConfig::Aravis(AravisConfig {
            device: "127.0.0.1".into(),
            pixel_format: "Mono8".into(),
            frame_rate: None,
            exposure_us: None,
            gain_db: None,
            stream_buffers: None,
            packet_size: None,
        });
        // Whether or not this build has the feature, the error a build without it gives.
        let err = open_if_built("front", 640, 480, &cfg, false).err().unwrap();
        assert_eq!(err.camera, "front");
        let msg = format!("{}", err.kind);
        assert!(
            msg.contains("aravis") && msg.contains("--features aravis"),
            "{msg}"
        );
    }

    #[test]
    fn relative_replay_paths_resolve_against_the_config_folder() {
        let mut c: SourceConfig =
            toml::from_str("backend = \"replay\"\nimages = [\"a.png\", \"/abs/b.png\"]").unwrap();
        c.resolve_paths(std::path::Path::new("/etc/grassd"));
        let SourceConfig::Replay(r) = c else { panic!() };
        assert_eq!(
            r.images.unwrap(),
            vec![
                PathBuf::from("/etc/grassd/a.png"),
                PathBuf::from("/abs/b.png")
            ]
        );
    }

    #[test]
    fn frame_buf_prepare_reuses_its_allocation() {
        let mut b = FrameBuf::new(4, 4);
        let cap = b.data.capacity();
        let ptr = b.data.as_ptr();
        b.prepare(2, 2);
        assert_eq!(b.data.len(), 12);
        assert_eq!((b.width, b.height), (2, 2));
        assert!(b.is_well_formed());
        b.prepare(4, 4);
        assert_eq!((b.data.capacity(), b.data.as_ptr()), (cap, ptr));
        assert!(b.is_well_formed());
    }
}

//! Everything about V4L2 capture that does not need a device: the config, fourcc ↔
//! [`PixelFormat`] mapping, the negotiated-format check, which controls to set (and how values
//! are clamped to the device's range), buffer triage and timestamp conversion.
//!
//! Why a separate, always-built module: no `/dev/video*` exists on CI machines (no vivid or
//! v4l2loopback), so the ioctl-issuing part (`v4l2.rs`, feature `v4l2`) is kept as thin as
//! possible and every decision it makes is a pure function here, unit-tested in every build.

use std::path::PathBuf;

use serde::Deserialize;

use super::convert::PixelFormat;
use super::CaptureErrorKind;

/// `backend = "v4l2"` source config.
#[derive(Deserialize, Clone, Debug, PartialEq)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct V4l2Config {
    /// Device node; prefer a stable `/dev/v4l/by-id/...` or `/dev/v4l/by-path/...` link.
    pub device: PathBuf,
    /// Fourcc or name: YUYV, UYVY, RGB3 (RGB24), BGR3 (BGR24), GREY, RGGB, BA81 (BGGR), GRBG,
    /// GBRG, MJPG.
    pub pixel_format: String,
    /// Frame rate to request (the negotiated one is logged); `frame-rate` is accepted too.
    #[serde(default, alias = "frame-rate")]
    pub fps: Option<f64>,
    /// mmap buffers (default 4).
    #[serde(default)]
    pub buffers: Option<u32>,
    /// Manual exposure in V4L2 units of 100 µs (`exposure_time_absolute`); turns auto off.
    #[serde(default)]
    pub exposure: Option<i64>,
    /// Gain (device units).
    #[serde(default)]
    pub gain: Option<i64>,
    /// White balance temperature in kelvin; turns auto white balance off.
    #[serde(default)]
    pub white_balance: Option<i64>,
}

/// V4L2 control ids (linux/v4l2-controls.h).
pub mod cid {
    pub const AUTO_WHITE_BALANCE: u32 = 0x0098_090c;
    pub const GAIN: u32 = 0x0098_0913;
    pub const WHITE_BALANCE_TEMPERATURE: u32 = 0x0098_091a;
    pub const EXPOSURE_AUTO: u32 = 0x009a_0901;
    pub const EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
    /// `V4L2_EXPOSURE_MANUAL` value of the `EXPOSURE_AUTO` menu.
    pub const EXPOSURE_MANUAL: i64 = 1;
}

/// The fourcc of a pixel format, as V4L2 spells it.
pub fn fourcc_of(f: PixelFormat) -> [u8; 4] {
    match f {
        PixelFormat::Rgb8 => *b"RGB3",
        PixelFormat::Bgr8 => *b"BGR3",
        PixelFormat::Mono8 => *b"GREY",
        PixelFormat::Yuyv => *b"YUYV",
        PixelFormat::Uyvy => *b"UYVY",
        PixelFormat::BayerRggb8 => *b"RGGB",
        PixelFormat::BayerBggr8 => *b"BA81",
        PixelFormat::BayerGrbg8 => *b"GRBG",
        PixelFormat::BayerGbrg8 => *b"GBRG",
        PixelFormat::Mjpeg => *b"MJPG",
    }
}

/// The pixel format of a V4L2 fourcc we can convert.
pub fn format_of_fourcc(fourcc: [u8; 4]) -> Option<PixelFormat> {
    super::convert::ALL_FORMATS
        .into_iter()
        .find(|&f| fourcc_of(f) == fourcc)
        .or(match &fourcc {
            b"JPEG" => Some(PixelFormat::Mjpeg),
            b"Y800" => Some(PixelFormat::Mono8),
            _ => None,
        })
}

/// Parses the config's `pixel-format` (fourcc or common name, case-insensitive).
pub fn parse_pixel_format(s: &str) -> Result<PixelFormat, CaptureErrorKind> {
    let up = s.trim().to_ascii_uppercase();
    let f = match up.as_str() {
        "RGB24" | "RGB" => Some(PixelFormat::Rgb8),
        "BGR24" | "BGR" => Some(PixelFormat::Bgr8),
        "BGGR" => Some(PixelFormat::BayerBggr8),
        "MJPEG" => Some(PixelFormat::Mjpeg),
        "GRAY" | "MONO8" => Some(PixelFormat::Mono8),
        _ if up.len() == 4 => {
            let b = up.as_bytes();
            format_of_fourcc([b[0], b[1], b[2], b[3]])
        }
        _ => None,
    };
    f.ok_or_else(|| CaptureErrorKind::Config {
        field: "pixel-format",
        reason: format!(
            "{s:?} is not one of YUYV, UYVY, RGB3/RGB24, BGR3/BGR24, GREY, RGGB, BA81/BGGR, GRBG, GBRG, MJPG"
        ),
    })
}

/// Printable fourcc ("YUYV"; non-printable bytes as '?').
pub fn fourcc_str(f: [u8; 4]) -> String {
    f.iter()
        .map(|&b| if b.is_ascii_graphic() { b as char } else { '?' })
        .collect()
}

/// A format as requested or as read back from the driver.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Negotiated {
    pub fourcc: [u8; 4],
    pub width: u32,
    pub height: u32,
    /// bytesperline (0 for compressed formats).
    pub stride: u32,
    /// `v4l2_field`: 1 (NONE) is a progressive frame; 0 (ANY) is what a request says.
    pub field: u32,
}

/// `V4L2_FIELD_ANY`, `V4L2_FIELD_NONE` (progressive).
pub const FIELD_ANY: u32 = 0;
pub const FIELD_NONE: u32 = 1;

impl std::fmt::Display for Negotiated {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} {}x{}",
            fourcc_str(self.fourcc),
            self.width,
            self.height
        )
    }
}

/// Refuses a negotiated format that differs from the request (drivers silently substitute the
/// nearest size or format they support) or whose stride cannot hold a row.
pub fn check_negotiated(
    required: Negotiated,
    got: Negotiated,
) -> Result<PixelFormat, CaptureErrorKind> {
    if got.fourcc != required.fourcc || got.width != required.width || got.height != required.height
    {
        return Err(CaptureErrorKind::FormatMismatch {
            negotiated: got.to_string(),
            required: required.to_string(),
        });
    }
    // Interlaced or field-sequential buffers would be converted as if the rows were in
    // order: a scrambled frame. ANY is not a field order a driver may return; some do.
    if !matches!(got.field, FIELD_NONE | FIELD_ANY) {
        return Err(CaptureErrorKind::FormatMismatch {
            negotiated: format!("{got} with field order {} (interlaced)", got.field),
            required: "progressive frames (V4L2_FIELD_NONE)".into(),
        });
    }
    let fmt = format_of_fourcc(got.fourcc).ok_or_else(|| CaptureErrorKind::FormatMismatch {
        negotiated: got.to_string(),
        required: "a convertible pixel format".into(),
    })?;
    if let Some(min) = fmt.min_stride(got.width as usize) {
        if got.stride != 0 && (got.stride as usize) < min {
            return Err(CaptureErrorKind::FormatMismatch {
                negotiated: format!("{got} with {} bytes per line", got.stride),
                required: format!("at least {min} bytes per line"),
            });
        }
    }
    Ok(fmt)
}

/// A control the device offers (from VIDIOC_QUERYCTRL).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ControlInfo {
    pub id: u32,
    pub name: String,
    pub minimum: i64,
    pub maximum: i64,
}

/// What to do with the config's controls on this device.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ControlPlan {
    /// (control id, value) in the order to set them (auto modes off before manual values).
    pub set: Vec<(u32, i64)>,
    /// Config keys the device has no control for (logged, not fatal: "where present").
    pub missing: Vec<&'static str>,
    /// (config key, asked, clamped-to) for values outside the device's range.
    pub clamped: Vec<(&'static str, i64, i64)>,
}

/// Plans the control writes for `cfg` against the controls the device offers.
pub fn plan_controls(cfg: &V4l2Config, available: &[ControlInfo]) -> ControlPlan {
    let mut plan = ControlPlan::default();
    let find = |id: u32| available.iter().find(|c| c.id == id);
    let put =
        |plan: &mut ControlPlan, key: &'static str, auto: Option<(u32, i64)>, id: u32, v: i64| {
            let Some(info) = find(id) else {
                plan.missing.push(key);
                return;
            };
            if let Some((auto_id, manual)) = auto {
                if find(auto_id).is_some() {
                    plan.set.push((auto_id, manual));
                }
            }
            let c = v.clamp(info.minimum, info.maximum);
            if c != v {
                plan.clamped.push((key, v, c));
            }
            plan.set.push((id, c));
        };
    if let Some(v) = cfg.exposure {
        put(
            &mut plan,
            "exposure",
            Some((cid::EXPOSURE_AUTO, cid::EXPOSURE_MANUAL)),
            cid::EXPOSURE_ABSOLUTE,
            v,
        );
    }
    if let Some(v) = cfg.gain {
        put(&mut plan, "gain", None, cid::GAIN, v);
    }
    if let Some(v) = cfg.white_balance {
        put(
            &mut plan,
            "white-balance",
            Some((cid::AUTO_WHITE_BALANCE, 0)),
            cid::WHITE_BALANCE_TEMPERATURE,
            v,
        );
    }
    plan
}

/// What to do with a dequeued buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BufferVerdict {
    Use,
    /// The driver flagged the buffer as erroneous (V4L2_BUF_FLAG_ERROR).
    Error,
    /// `bytesused == 0`.
    Empty,
    /// Fewer bytes than a raw frame needs.
    Short {
        want: usize,
        got: usize,
    },
}

/// Triages a dequeued buffer: error flag, empty, or short for an uncompressed format.
pub fn classify_buffer(error_flag: bool, bytesused: usize, need: Option<usize>) -> BufferVerdict {
    if error_flag {
        BufferVerdict::Error
    } else if bytesused == 0 {
        BufferVerdict::Empty
    } else if let Some(want) = need.filter(|&w| bytesused < w) {
        BufferVerdict::Short {
            want,
            got: bytesused,
        }
    } else {
        BufferVerdict::Use
    }
}

/// Whether a V4L2 buffer's timestamp is CLOCK_MONOTONIC (`V4L2_BUF_FLAG_TIMESTAMP_MASK` of
/// its flags is `TIMESTAMP_MONOTONIC`; `COPY` and `UNKNOWN` stamps are not host clock).
pub fn monotonic_stamp(flags: u32) -> bool {
    const MASK: u32 = 0xe000;
    const MONOTONIC: u32 = 0x2000;
    flags & MASK == MONOTONIC
}

/// A V4L2 buffer timestamp (timeval; CLOCK_MONOTONIC for drivers that set
/// V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC, which is all current ones) in ns; `None` when unset.
pub fn timestamp_ns(sec: i64, usec: i64) -> Option<u64> {
    if sec <= 0 && usec <= 0 {
        return None;
    }
    Some(sec as u64 * 1_000_000_000 + usec.max(0) as u64 * 1000)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::convert::ALL_FORMATS;

    fn req(f: &[u8; 4], w: u32, h: u32) -> Negotiated {
        Negotiated {
            fourcc: *f,
            width: w,
            height: h,
            stride: 0,
            field: FIELD_NONE,
        }
    }

    #[test]
    fn only_a_monotonic_buffer_stamp_counts_as_host_clock() {
        assert!(monotonic_stamp(0x2000));
        assert!(monotonic_stamp(0x2000 | 0x0001 | 0x0100)); // with MAPPED, KEYFRAME
        assert!(!monotonic_stamp(0x0000)); // UNKNOWN
        assert!(!monotonic_stamp(0x4000)); // COPY: the application's clock
        assert!(!monotonic_stamp(0x6000)); // not a defined type
    }

    #[test]
    fn every_pixel_format_round_trips_through_its_fourcc() {
        for f in ALL_FORMATS {
            assert_eq!(format_of_fourcc(fourcc_of(f)), Some(f));
            assert_eq!(parse_pixel_format(&fourcc_str(fourcc_of(f))).unwrap(), f);
        }
        assert_eq!(parse_pixel_format("rgb24").unwrap(), PixelFormat::Rgb8);
        assert_eq!(parse_pixel_format("BGGR").unwrap(), PixelFormat::BayerBggr8);
        assert!(parse_pixel_format("NV12")
            .unwrap_err()
            .to_string()
            .contains("NV12"));
    }

    #[test]
    fn a_substituted_format_or_size_is_refused_with_both_named() {
        let e = check_negotiated(req(b"GREY", 640, 480), req(b"YUYV", 640, 480)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "negotiated YUYV 640x480, config requires GREY 640x480"
        );
        let e = check_negotiated(req(b"YUYV", 640, 480), req(b"YUYV", 320, 240)).unwrap_err();
        assert!(e.to_string().contains("negotiated YUYV 320x240"));
        assert_eq!(
            check_negotiated(req(b"YUYV", 640, 480), req(b"YUYV", 640, 480)).unwrap(),
            PixelFormat::Yuyv
        );
        let mut short = req(b"YUYV", 640, 480);
        short.stride = 640;
        assert!(check_negotiated(req(b"YUYV", 640, 480), short).is_err());
        // Interlaced (4) or sequential top-bottom (5) fields are refused; ANY is let through.
        for field in [4, 5] {
            let mut interlaced = req(b"YUYV", 640, 480);
            interlaced.field = field;
            let e = check_negotiated(req(b"YUYV", 640, 480), interlaced).unwrap_err();
            assert!(e.to_string().contains("interlaced"), "{e}");
        }
        let mut any = req(b"YUYV", 640, 480);
        any.field = FIELD_ANY;
        assert!(check_negotiated(req(b"YUYV", 640, 480), any).is_ok());
    }

    #[test]
    fn controls_are_set_where_present_clamped_and_auto_modes_turned_off_first() {
        let cfg = V4l2Config {
            device: "/dev/video0".into(),
            pixel_format: "YUYV".into(),
            fps: None,
            buffers: None,
            exposure: Some(5000),
            gain: Some(7),
            white_balance: Some(4500),
        };
        let avail = vec![
            ControlInfo {
                id: cid::EXPOSURE_AUTO,
                name: "Auto Exposure".into(),
                minimum: 0,
                maximum: 3,
            },
            ControlInfo {
                id: cid::EXPOSURE_ABSOLUTE,
                name: "Exposure".into(),
                minimum: 1,
                maximum: 2047,
            },
            ControlInfo {
                id: cid::GAIN,
                name: "Gain".into(),
                minimum: 0,
                maximum: 255,
            },
        ];
        let p = plan_controls(&cfg, &avail);
        assert_eq!(
            p.set,
            vec![
                (cid::EXPOSURE_AUTO, 1),
                (cid::EXPOSURE_ABSOLUTE, 2047),
                (cid::GAIN, 7)
            ]
        );
        assert_eq!(p.clamped, vec![("exposure", 5000, 2047)]);
        assert_eq!(p.missing, vec!["white-balance"]);
    }

    #[test]
    fn error_flagged_empty_and_short_buffers_are_told_apart() {
        assert_eq!(classify_buffer(true, 100, Some(10)), BufferVerdict::Error);
        assert_eq!(classify_buffer(false, 0, None), BufferVerdict::Empty);
        assert_eq!(
            classify_buffer(false, 5, Some(10)),
            BufferVerdict::Short { want: 10, got: 5 }
        );
        assert_eq!(classify_buffer(false, 10, Some(10)), BufferVerdict::Use);
        assert_eq!(classify_buffer(false, 3, None), BufferVerdict::Use);
    }

    #[test]
    fn driver_timestamps_convert_to_nanoseconds_and_zero_means_none() {
        assert_eq!(timestamp_ns(0, 0), None);
        assert_eq!(timestamp_ns(12, 345_678), Some(12_345_678_000));
    }
}

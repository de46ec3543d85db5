//! The message contract between grassd and the mower's controller.
//!
//! This module is the only part of grassd a controller needs: build grassd with
//! `default-features = false` and you get these types and iceoryx2, nothing else (no camera,
//! vision or image crates). Everything here is fixed-size, `#[repr(C)]`, pointer-free and
//! derives iceoryx2's [`ZeroCopySend`], so Rust, C, C++ and Python subscribers map the same
//! bytes in shared memory without copying. iceoryx2 matches the `type_name`, size and
//! alignment of a payload, not its field layout, so the layout is pinned by tests
//! (`layout_is_pinned`), by the ctypes mirror in `examples/python_subscriber.py` and by the C/C++
//! header `examples/grassd_msg.h` (compiled and compared field by field in `tests/publish.rs`).
//!
//! Conventions (ROS REP 103 / REP 117):
//! - Robot frame: x forward, y left, z up, origin on the ground under the mower's centre.
//!   Bearings are counter-clockwise from +x, in radians. Ranges are metres.
//! - A range is never a made-up number: a bin with no fresh data has `kind == UNKNOWN` and a NaN
//!   range (REP 117: NaN = no measurement). A bin that saw grass out to the edge of the visible
//!   ground is `VIEW_LIMIT` with the range of that edge: free up to there, unknown beyond. Only
//!   `OBSTACLE` bins carry the range of a detected obstacle.
//! - Times are nanoseconds: `*_monotonic_ns` from CLOCK_MONOTONIC (compare with your own
//!   CLOCK_MONOTONIC to get age and latency), `*_realtime_ns` from CLOCK_REALTIME (for logs).
//! - Safety rule: anything not verified as grass is an obstacle, and anything missing, late or
//!   stale is UNKNOWN. A controller must check [`Header::flags`] and the per-bin kind, and treat
//!   a message older than its own deadline as no message at all.

use iceoryx2::prelude::ZeroCopySend;

/// Current CLOCK_MONOTONIC and CLOCK_REALTIME in nanoseconds.
pub fn now_ns() -> (u64, u64) {
    (
        clock_ns(libc::CLOCK_MONOTONIC),
        clock_ns(libc::CLOCK_REALTIME),
    )
}

/// CLOCK_MONOTONIC in nanoseconds: the clock of every `*_monotonic_ns` field, so a
/// controller computes a message's age as `monotonic_ns() - header.capture_monotonic_ns`.
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; clock_gettime only writes into it and cannot
    // fail for CLOCK_MONOTONIC / CLOCK_REALTIME on Linux.
    #[allow(unsafe_code)]
    unsafe {
        libc::clock_gettime(clock, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Whether `id` may name a camera: it becomes part of iceoryx2 service names
/// (`<prefix>/<id>/mask`) and fills [`CAMERA_ID_LEN`] bytes of a header.
pub fn is_valid_camera_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= CAMERA_ID_LEN
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// Bumped on every incompatible change to any message in this module.
pub const FORMAT_VERSION: u32 = 1;

/// Most cameras a rig may have (one bit each in [`Header::camera_mask`]).
pub const MAX_CAMERAS: usize = 16;
/// Bytes for a camera id, NUL-padded UTF-8.
pub const CAMERA_ID_LEN: usize = 32;
/// Most grid cells a mask carries: 640x480 with 11-pixel blocks is 58x43 = 2494; a 1280x720
/// camera with 31-pixel blocks at stride 16 is 79x44 = 3476.
pub const MAX_CELLS: usize = 8192;
/// Most polar bins (0.25° resolution over 360°).
pub const MAX_BINS: usize = 1440;

/// Service names. `<camera>` is the camera id from the config.
pub mod service {
    /// Per-camera grass mask: `grassd/<camera>/mask`.
    pub fn mask(camera: &str) -> String {
        format!("grassd/{camera}/mask")
    }
    /// Per-camera RGB frame (optional): `grassd/<camera>/frame`.
    pub fn frame(camera: &str) -> String {
        format!("grassd/{camera}/frame")
    }
    /// Fused 360° freespace.
    pub const FREESPACE: &str = "grassd/freespace";

    /// The prefix of every service name above. A daemon configured with another
    /// `publish.service-prefix` (e.g. to run several instances, or in tests) publishes under
    /// that prefix instead; use the `*_in` functions to build its names.
    pub const DEFAULT_PREFIX: &str = "grassd";

    /// `<prefix>/<camera>/mask`.
    pub fn mask_in(prefix: &str, camera: &str) -> String {
        format!("{prefix}/{camera}/mask")
    }
    /// `<prefix>/<camera>/frame`.
    pub fn frame_in(prefix: &str, camera: &str) -> String {
        format!("{prefix}/{camera}/frame")
    }
    /// `<prefix>/freespace`.
    pub fn freespace_in(prefix: &str) -> String {
        format!("{prefix}/freespace")
    }
}

/// Status bits in [`Header::flags`]. No bit set means OK.
pub mod flags {
    /// Everything this message covers is fresh and was computed normally.
    pub const OK: u32 = 0;
    /// Some input is missing or was late (e.g. one camera of several is down); the message is
    /// still valid for the parts marked as known.
    pub const DEGRADED: u32 = 1 << 0;
    /// The data is older than its timeout (a re-publication of old data, or no new frame).
    pub const STALE: u32 = 1 << 1;
    /// At least one source camera is down or late: its frame is older than its timeout, or it
    /// has not delivered (see [`super::Header::camera_mask`] for the ones that contributed).
    pub const CAMERA_DOWN: u32 = 1 << 2;
    /// The daemon is shutting down; this is its last message on this service. A last mask
    /// has every cell "not grass", a last freespace no camera and every bin UNKNOWN.
    pub const STOPPING: u32 = 1 << 3;
}

/// Kinds of a polar freespace bin.
pub mod bin_kind {
    /// No fresh data covers this bin: range is NaN. Do not drive there.
    pub const UNKNOWN: u8 = 0;
    /// An obstacle (anything not verified as grass) at `range`.
    pub const OBSTACLE: u8 = 1;
    /// Grass seen up to `range`, the far edge of the visible ground; unknown beyond.
    pub const VIEW_LIMIT: u8 = 2;

    /// Whether a bin of this kind was seen: only [`OBSTACLE`] and [`VIEW_LIMIT`]. Every other
    /// value, [`UNKNOWN`] or one this version does not define (a corrupt sample), is unseen.
    pub const fn is_seen(kind: u8) -> bool {
        matches!(kind, OBSTACLE | VIEW_LIMIT)
    }
}

/// Common header at the start of every message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct Header {
    /// [`FORMAT_VERSION`] of the publisher. Refuse a message whose version you do not know.
    pub version: u32,
    /// Bit set of [`flags`].
    pub flags: u32,
    /// Per-service sequence number, +1 per published sample; a gap means samples you did not
    /// get: overwritten before you read them (latest wins) or, rarely, a send that failed (the
    /// daemon logs it; a mask's frame is then counted `not_published`).
    pub sequence: u64,
    /// When the source frame was captured, CLOCK_MONOTONIC ns. For the fused freespace: the
    /// oldest of the fresh cameras' frames it was built from, so no known bin is older than
    /// this (with no fresh camera, `STALE`: the newest frame of any camera).
    pub capture_monotonic_ns: u64,
    /// The same instant, CLOCK_REALTIME ns.
    pub capture_realtime_ns: u64,
    /// When this sample was published, CLOCK_MONOTONIC ns.
    pub publish_monotonic_ns: u64,
    /// The same instant, CLOCK_REALTIME ns.
    pub publish_realtime_ns: u64,
    /// Bit i set: camera with index i (order of the config) contributed fresh data.
    pub camera_mask: u32,
    /// Index of the source camera for per-camera messages; `u32::MAX` for fused messages.
    pub camera_index: u32,
}

impl Header {
    /// A header with the current format version and everything else zero.
    pub const fn new() -> Self {
        Self {
            version: FORMAT_VERSION,
            flags: flags::OK,
            sequence: 0,
            capture_monotonic_ns: 0,
            capture_realtime_ns: 0,
            publish_monotonic_ns: 0,
            publish_realtime_ns: 0,
            camera_mask: 0,
            camera_index: u32::MAX,
        }
    }

    /// True when no status bit is set.
    pub fn is_ok(&self) -> bool {
        self.flags == flags::OK
    }
}

impl Default for Header {
    fn default() -> Self {
        Self::new()
    }
}

/// Per-camera grass mask on the block grid: service `grassd/<camera>/mask`.
///
/// Cell `(col, row)` is at index `row * cols + col`; it covers image pixels
/// `x in [col*stride, col*stride + block)`, `y in [row*stride, row*stride + block)`.
/// Only the first `cols * rows` entries are meaningful; the rest are zero.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("grassd::msg::Mask")]
#[repr(C)]
pub struct Mask {
    pub header: Header,
    /// Camera id, NUL-padded UTF-8.
    pub camera_id: [u8; CAMERA_ID_LEN],
    pub image_width: u32,
    pub image_height: u32,
    /// Block edge in pixels.
    pub block: u32,
    /// Distance between block origins in pixels (== block for non-overlapping blocks).
    pub stride: u32,
    pub cols: u32,
    pub rows: u32,
    /// Vote threshold in the same 0–255 scale as `votes`, both rounded from the classifier's
    /// 0–1 scale on their own, so `grass` (decided before rounding) is about `votes >
    /// threshold`: a cell exactly at the threshold may be either. A post-filter may also have
    /// changed `grass`; read it, not a comparison.
    pub vote_threshold: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Grass probability (the weighted vote) per cell, 0 = certainly not grass, 255 = grass.
    pub votes: [u8; MAX_CELLS],
    /// 1 = grass (drivable), 0 = obstacle or unknown.
    pub grass: [u8; MAX_CELLS],
}

/// Fused 360° polar freespace around the mower: service `grassd/freespace`. Like a
/// `sensor_msgs/LaserScan` with a kind and a near limit per bin.
///
/// Bin i covers bearings `[angle_min + i*angle_increment, angle_min + (i+1)*angle_increment)`.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("grassd::msg::Freespace")]
#[repr(C)]
pub struct Freespace {
    pub header: Header,
    /// Bearing of the start of bin 0, radians (REP 103: counter-clockwise from +x).
    pub angle_min: f32,
    /// Width of a bin, radians.
    pub angle_increment: f32,
    /// Number of meaningful bins (≤ [`MAX_BINS`]).
    pub bin_count: u32,
    /// Number of cameras configured (bits of `header.camera_mask` beyond this are unused).
    pub camera_count: u32,
    /// Free range per bin, metres from the robot origin; NaN when `kind` is UNKNOWN.
    pub ranges: [f32; MAX_BINS],
    /// Per bin, metres: the whole width of the bin is seen from here out; nearer than this
    /// the rig does not see all of it, so an obstacle there may be unseen (parts of the bin
    /// can be seen a little nearer: an OBSTACLE's range may be a few mm below its near limit).
    /// NaN when no camera covers the bin.
    pub near_limits: [f32; MAX_BINS],
    /// [`bin_kind`] per bin.
    pub kinds: [u8; MAX_BINS],
}

/// Pixel formats of [`FrameHeader::format`].
pub mod pixel_format {
    /// Packed 8-bit RGB, 3 bytes per pixel.
    pub const RGB8: u32 = 1;
}

/// User header of the optional per-camera frame service `grassd/<camera>/frame`; the payload
/// is a `[u8]` slice of `height * stride` bytes.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("grassd::msg::FrameHeader")]
#[repr(C)]
pub struct FrameHeader {
    pub header: Header,
    pub camera_id: [u8; CAMERA_ID_LEN],
    pub width: u32,
    pub height: u32,
    /// Bytes per row.
    pub stride: u32,
    /// [`pixel_format`].
    pub format: u32,
}

impl Default for FrameHeader {
    /// A header with the current format version, RGB8 format and everything else zero
    /// (iceoryx2 needs `Default` for the user header of a loaned sample).
    fn default() -> Self {
        Self {
            header: Header::new(),
            camera_id: [0; CAMERA_ID_LEN],
            width: 0,
            height: 0,
            stride: 0,
            format: pixel_format::RGB8,
        }
    }
}

/// Encodes a camera id into the fixed NUL-padded field (truncated at a char boundary).
pub fn encode_camera_id(id: &str) -> [u8; CAMERA_ID_LEN] {
    let mut out = [0u8; CAMERA_ID_LEN];
    let mut end = id.len().min(CAMERA_ID_LEN);
    while !id.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&id.as_bytes()[..end]);
    out
}

/// Decodes a NUL-padded camera id field.
pub fn decode_camera_id(raw: &[u8; CAMERA_ID_LEN]) -> &str {
    let end = raw.iter().position(|&b| b == 0).unwrap_or(CAMERA_ID_LEN);
    std::str::from_utf8(&raw[..end]).unwrap_or("")
}

#[cfg(test)]
mod tests {
    //! The layout is the contract with C, C++ and Python subscribers: iceoryx2 only compares
    //! type name, size and alignment, so a reordered field would go unnoticed without these
    //! pins. `examples/python_subscriber.py` checks the same offsets on its ctypes mirror.
    use super::*;
    use core::mem::{align_of, offset_of, size_of};

    #[test]
    fn only_obstacle_and_view_limit_bins_are_seen() {
        let seen: Vec<u8> = (0..=u8::MAX).filter(|&k| bin_kind::is_seen(k)).collect();
        assert_eq!(seen, [bin_kind::OBSTACLE, bin_kind::VIEW_LIMIT]);
    }

    #[test]
    fn layout_is_pinned() {
        assert_eq!((size_of::<Header>(), align_of::<Header>()), (56, 8));
        assert_eq!(offset_of!(Header, version), 0);
        assert_eq!(offset_of!(Header, flags), 4);
        assert_eq!(offset_of!(Header, sequence), 8);
        assert_eq!(offset_of!(Header, capture_monotonic_ns), 16);
        assert_eq!(offset_of!(Header, capture_realtime_ns), 24);
        assert_eq!(offset_of!(Header, publish_monotonic_ns), 32);
        assert_eq!(offset_of!(Header, publish_realtime_ns), 40);
        assert_eq!(offset_of!(Header, camera_mask), 48);
        assert_eq!(offset_of!(Header, camera_index), 52);

        assert_eq!((size_of::<Mask>(), align_of::<Mask>()), (16504, 8));
        assert_eq!(offset_of!(Mask, camera_id), 56);
        assert_eq!(offset_of!(Mask, image_width), 88);
        assert_eq!(offset_of!(Mask, image_height), 92);
        assert_eq!(offset_of!(Mask, block), 96);
        assert_eq!(offset_of!(Mask, stride), 100);
        assert_eq!(offset_of!(Mask, cols), 104);
        assert_eq!(offset_of!(Mask, rows), 108);
        assert_eq!(offset_of!(Mask, vote_threshold), 112);
        assert_eq!(offset_of!(Mask, reserved), 116);
        assert_eq!(offset_of!(Mask, votes), 120);
        assert_eq!(offset_of!(Mask, grass), 120 + MAX_CELLS);

        assert_eq!(
            (size_of::<Freespace>(), align_of::<Freespace>()),
            (13032, 8)
        );
        assert_eq!(offset_of!(Freespace, angle_min), 56);
        assert_eq!(offset_of!(Freespace, angle_increment), 60);
        assert_eq!(offset_of!(Freespace, bin_count), 64);
        assert_eq!(offset_of!(Freespace, camera_count), 68);
        assert_eq!(offset_of!(Freespace, ranges), 72);
        assert_eq!(offset_of!(Freespace, near_limits), 72 + 4 * MAX_BINS);
        assert_eq!(offset_of!(Freespace, kinds), 72 + 8 * MAX_BINS);

        assert_eq!(
            (size_of::<FrameHeader>(), align_of::<FrameHeader>()),
            (104, 8)
        );
        assert_eq!(offset_of!(FrameHeader, camera_id), 56);
        assert_eq!(offset_of!(FrameHeader, width), 88);
        assert_eq!(offset_of!(FrameHeader, height), 92);
        assert_eq!(offset_of!(FrameHeader, stride), 96);
        assert_eq!(offset_of!(FrameHeader, format), 100);
    }

    #[test]
    fn type_names_are_the_ones_subscribers_ask_for() {
        use iceoryx2::prelude::ZeroCopySend;
        // SAFETY: `type_name` only returns a static string; its `unsafe` is the promise that
        // every language's definition has the same layout, which `layout_is_pinned` checks.
        #[allow(unsafe_code)]
        let names = unsafe {
            [
                <Mask as ZeroCopySend>::type_name(),
                <Freespace as ZeroCopySend>::type_name(),
                <FrameHeader as ZeroCopySend>::type_name(),
            ]
        };
        assert_eq!(
            names,
            [
                "grassd::msg::Mask",
                "grassd::msg::Freespace",
                "grassd::msg::FrameHeader"
            ]
        );
    }

    #[test]
    fn service_names_use_the_prefix() {
        assert_eq!(
            service::mask("front"),
            service::mask_in(service::DEFAULT_PREFIX, "front")
        );
        assert_eq!(
            service::frame("front"),
            service::frame_in(service::DEFAULT_PREFIX, "front")
        );
        assert_eq!(
            service::FREESPACE,
            service::freespace_in(service::DEFAULT_PREFIX)
        );
        assert_eq!(service::mask_in("t1", "cam"), "t1/cam/mask");
    }

    #[test]
    fn camera_ids_round_trip_and_truncate_at_char_boundaries() {
        assert_eq!(
            decode_camera_id(&encode_camera_id("front-left")),
            "front-left"
        );
        let long = "é".repeat(20); // 40 bytes, 2 per char
        let enc = encode_camera_id(&long);
        assert_eq!(decode_camera_id(&enc), "é".repeat(16));
    }
}

//! One JSON object per received (or published) sample, the `--dump` format shared by
//! `grassd listen`, `examples/fake_publisher.rs` and `examples/python_subscriber.py`, so tests
//! can compare what each side saw for the same sequence number.
//!
//! Arrays are summarised by an FNV-1a 64 checksum over their meaningful raw bytes (the
//! first `cols*rows` cells, the first `bin_count` bins; f32 as little-endian bit patterns, so
//! NaN bins compare exactly), written as 16 hex digits. Floats that are single values are
//! written as numbers; compare them after rounding to f32. The Python mirror computes the
//! same fields the same way; keep the two in step.

use serde_json::{json, Value};

use crate::msg::{self, Freespace, Header, Mask};

use crate::fnv1a64;

fn fnv_hex(bytes: &[u8]) -> String {
    format!("{:016x}", fnv1a64(bytes.iter().copied()))
}

/// Over the values' little-endian bits.
fn f32s_hex(v: &[f32]) -> String {
    let h = fnv1a64(v.iter().flat_map(|x| x.to_bits().to_le_bytes()));
    format!("{h:016x}")
}

fn header_fields(o: &mut serde_json::Map<String, Value>, h: &Header) {
    o.insert("version".into(), json!(h.version));
    o.insert("flags".into(), json!(h.flags));
    o.insert("sequence".into(), json!(h.sequence));
    o.insert("capture_monotonic_ns".into(), json!(h.capture_monotonic_ns));
    o.insert("capture_realtime_ns".into(), json!(h.capture_realtime_ns));
    o.insert("publish_monotonic_ns".into(), json!(h.publish_monotonic_ns));
    o.insert("publish_realtime_ns".into(), json!(h.publish_realtime_ns));
    o.insert("camera_mask".into(), json!(h.camera_mask));
    o.insert("camera_index".into(), json!(h.camera_index));
}

/// Number of meaningful mask cells (clamped to [`msg::MAX_CELLS`]).
pub fn mask_cells(m: &Mask) -> usize {
    (m.cols as usize)
        .saturating_mul(m.rows as usize)
        .min(msg::MAX_CELLS)
}

/// The dump record of a mask. `receive_monotonic_ns` is `None` on the publishing side.
pub fn mask_record(service: &str, m: &Mask, receive_monotonic_ns: Option<u64>) -> Value {
    let n = mask_cells(m);
    let mut o = serde_json::Map::new();
    o.insert("service".into(), json!(service));
    o.insert("type".into(), json!("mask"));
    header_fields(&mut o, &m.header);
    o.insert(
        "camera_id".into(),
        json!(msg::decode_camera_id(&m.camera_id)),
    );
    o.insert("image_width".into(), json!(m.image_width));
    o.insert("image_height".into(), json!(m.image_height));
    o.insert("block".into(), json!(m.block));
    o.insert("stride".into(), json!(m.stride));
    o.insert("cols".into(), json!(m.cols));
    o.insert("rows".into(), json!(m.rows));
    o.insert("vote_threshold".into(), json!(m.vote_threshold));
    o.insert("votes_fnv".into(), json!(fnv_hex(&m.votes[..n])));
    o.insert("grass_fnv".into(), json!(fnv_hex(&m.grass[..n])));
    o.insert(
        "grass_cells".into(),
        json!(m.grass[..n].iter().filter(|&&g| g != 0).count()),
    );
    if let Some(r) = receive_monotonic_ns {
        o.insert("receive_monotonic_ns".into(), json!(r));
    }
    Value::Object(o)
}

/// Number of meaningful freespace bins (clamped to [`msg::MAX_BINS`]).
pub fn freespace_bins(f: &Freespace) -> usize {
    (f.bin_count as usize).min(msg::MAX_BINS)
}

/// The dump record of a freespace message.
pub fn freespace_record(service: &str, f: &Freespace, receive_monotonic_ns: Option<u64>) -> Value {
    let n = freespace_bins(f);
    let mut o = serde_json::Map::new();
    o.insert("service".into(), json!(service));
    o.insert("type".into(), json!("freespace"));
    header_fields(&mut o, &f.header);
    o.insert("angle_min".into(), json!(f.angle_min));
    o.insert("angle_increment".into(), json!(f.angle_increment));
    o.insert("bin_count".into(), json!(f.bin_count));
    o.insert("camera_count".into(), json!(f.camera_count));
    o.insert("ranges_fnv".into(), json!(f32s_hex(&f.ranges[..n])));
    o.insert(
        "near_limits_fnv".into(),
        json!(f32s_hex(&f.near_limits[..n])),
    );
    o.insert("kinds_fnv".into(), json!(fnv_hex(&f.kinds[..n])));
    let count = |k: u8| f.kinds[..n].iter().filter(|&&x| x == k).count();
    o.insert(
        "obstacle_bins".into(),
        json!(count(msg::bin_kind::OBSTACLE)),
    );
    o.insert("unknown_bins".into(), json!(count(msg::bin_kind::UNKNOWN)));
    if let Some(r) = receive_monotonic_ns {
        o.insert("receive_monotonic_ns".into(), json!(r));
    }
    Value::Object(o)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f32_checksum_is_over_little_endian_bits() {
        let v = [1.5f32, f32::NAN, -0.0];
        let mut bytes = Vec::new();
        for x in v {
            bytes.extend_from_slice(&x.to_bits().to_le_bytes());
        }
        assert_eq!(f32s_hex(&v), format!("{:016x}", fnv1a64(bytes)));
    }
}

//! grassd: camera-based grass segmentation and polar freespace for autonomous lawnmowers.
//!
//! Module map (data flows top to bottom):
//! - [`capture`]: camera backends (replay, V4L2, Aravis, FireWire IIDC), one capture thread
//!   per camera, pooled frame buffers, pixel-format conversion, the worker pool.
//! - [`vision`]: the grass classifier of the thesis (HSI hue, Prewitt texture, block
//!   statistics, weighted vote), reference and fast implementations, model files, train/eval.
//! - [`geometry`]: camera calibration, ground projection, per-camera and fused polar freespace.
//! - [`publish`]: iceoryx2 publishers of [`msg`] types.
//! - [`msg`]: the message contract with the controller (the only module without the `daemon`
//!   feature).
//! - [`frame`]: RGB8 images, the bounded reader of input files, strict JPEG decoding, clocks.
//! - [`latency`]: the latency histograms the capture counters and the daemon's sink share.
//! - [`config`], [`daemon`], [`cli`]: the service around it.

pub mod msg;

#[cfg(feature = "daemon")]
pub mod capture;
#[cfg(feature = "daemon")]
pub mod cli;
#[cfg(feature = "daemon")]
pub mod config;
#[cfg(feature = "daemon")]
pub mod daemon;
#[cfg(feature = "daemon")]
pub mod frame;
#[cfg(feature = "daemon")]
pub mod geometry;
#[cfg(feature = "daemon")]
pub mod latency;
#[cfg(feature = "daemon")]
pub mod publish;
#[cfg(feature = "daemon")]
pub mod vision;

/// An error and its causes as one line ("what: why: why"), for messages and logs that carry
/// a library error as text (errors name only themselves in `Display`; the causes are their
/// `source()` chain).
pub fn error_with_causes(e: &(dyn std::error::Error + 'static)) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        text += &format!(": {c}");
        cause = c.source();
    }
    text
}

/// FNV-1a, 64 bit: the one hash behind dataset splits, cross-validation folds and the dump's
/// checksums (stable across runs, machines and languages: `examples/python_subscriber.py`
/// computes the same).
pub fn fnv1a64(bytes: impl IntoIterator<Item = u8>) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// Whether the `count`th occurrence (from 1) of a repeated problem is logged: the first
/// `first`, then every 1000th, so a fault on every frame cannot flood the journal but never
/// goes quiet either (each logged line carries the running count).
pub fn report_due(count: u64, first: u64) -> bool {
    count <= first || count.is_multiple_of(1000)
}

/// The message of a caught panic (empty when its payload is not a string), with the payload
/// disposed of safely: a payload whose `Drop` panics would otherwise unwind the thread that
/// caught it, past the `catch_unwind` meant to contain the panic. Such a payload, and the
/// second panic's, is leaked: a bug's rare cost, one allocation each.
pub fn dispose_of_panic(payload: Box<dyn std::any::Any + Send>) -> String {
    let what = payload
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_default();
    let dropped = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || drop(payload)));
    if let Err(second) = dropped {
        std::mem::forget(second);
    }
    what
}

#[cfg(test)]
mod tests {
    //! The helpers every module shares.

    #[test]
    fn repeated_problems_are_reported_first_few_then_every_thousandth() {
        let due: Vec<u64> = (1..=3000).filter(|&n| super::report_due(n, 3)).collect();
        assert_eq!(due, [1, 2, 3, 1000, 2000, 3000]);
        assert!(!super::report_due(1, 0) && super::report_due(1000, 0));
    }

    #[test]
    fn fnv1a64_matches_the_published_test_vectors() {
        assert_eq!(super::fnv1a64(*b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(super::fnv1a64(*b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(super::fnv1a64(*b"foobar"), 0x8594_4171_f739_67e8);
    }
}

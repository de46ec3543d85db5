//! A stand-in for the daemon's publishing side, for transport tests and demos without cameras:
//! the real [`grassd::publish::Publisher`] publishing deterministic masks and freespace at a
//! fixed rate. The content is a function of the frame number, so a subscriber's dump can be
//! checked against this program's `--dump` for the same sequence numbers.
//!
//! ```text
//! cargo run --example fake_publisher -- --prefix grassd --cameras front,rear --rate-hz 100
//! ```
//! Prints `ready` on stdout once every service exists. Runs until `--count` frames were
//! published (forever without it) or it is killed.

use std::f32::consts::PI;
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Parser;
use grassd::msg::{self, bin_kind, flags};
use grassd::publish::{dump, fill_unknown, PublishConfig, Publisher};

#[derive(Debug, Parser)]
struct Args {
    /// Service prefix.
    #[arg(long, default_value = "grassd")]
    prefix: String,
    /// Camera ids (one mask service each).
    #[arg(long, value_delimiter = ',', default_value = "front")]
    cameras: Vec<String>,
    /// Frames per second (each frame: one mask per camera, then one freespace).
    #[arg(long, default_value_t = 100.0)]
    rate_hz: f64,
    /// Stop after this many frames (default: run until killed).
    #[arg(long)]
    count: Option<u64>,
    /// iceoryx2 node name.
    #[arg(long, default_value = "grassd")]
    node: String,
    /// Write one JSON line per published sample (publisher-owned times omitted).
    #[arg(long)]
    dump: Option<PathBuf>,
    /// First frame number (so a restarted publisher can send different content).
    #[arg(long, default_value_t = 0)]
    first_frame: u64,
    /// Start publishing only once every service has this many subscribers (or 60 s passed),
    /// so subscribers that start slowly on a loaded machine still see the same frames.
    #[arg(long, default_value_t = 0)]
    wait_subscribers: usize,
    /// How long before publishing the freespace was captured, in ms (a daemon that is behind).
    #[arg(long, default_value_t = 3)]
    freespace_age_ms: u64,
    /// Flag the last freespace (of --count) STOPPING, as the daemon's last message is. It keeps
    /// its camera and free bins, where the daemon's has none (every bin UNKNOWN): worse on
    /// purpose, so a subscriber is tested to key on the flag, not on the bins.
    #[arg(long)]
    stop_flagged: bool,
}

/// Freespace bins the fake publishes (0.5° each).
const BINS: usize = 720;

fn fill_mask(m: &mut msg::Mask, camera: usize, frame: u64) {
    let (mono, real) = grassd_now();
    m.header.capture_monotonic_ns = mono.saturating_sub(2_000_000);
    m.header.capture_realtime_ns = real.saturating_sub(2_000_000);
    m.header.camera_mask = 1 << camera;
    m.header.flags = if frame % 50 == 49 {
        flags::DEGRADED
    } else {
        flags::OK
    };
    m.image_width = 640;
    m.image_height = 480;
    m.block = 31;
    m.stride = 31;
    m.cols = 20;
    m.rows = 15;
    m.vote_threshold = 127;
    for i in 0..(m.cols * m.rows) as usize {
        let v = ((frame * 31 + i as u64 * 7 + camera as u64 * 13) % 256) as u8;
        m.votes[i] = v;
        m.grass[i] = u8::from(v > 127);
    }
}

fn fill_freespace(f: &mut msg::Freespace, cameras: usize, frame: u64, age_ms: u64) {
    let (mono, real) = grassd_now();
    let age = age_ms.saturating_mul(1_000_000);
    f.header.capture_monotonic_ns = mono.saturating_sub(age);
    f.header.capture_realtime_ns = real.saturating_sub(age);
    f.header.camera_mask = (1u32 << cameras) - 1;
    f.angle_min = -PI;
    f.angle_increment = 2.0 * PI / BINS as f32;
    f.bin_count = BINS as u32;
    f.camera_count = cameras as u32;
    for i in 0..BINS {
        if i % 90 < 10 {
            f.kinds[i] = bin_kind::UNKNOWN;
            f.ranges[i] = f32::NAN;
            f.near_limits[i] = f32::NAN;
        } else {
            f.kinds[i] = if (i as u64 + frame).is_multiple_of(7) {
                bin_kind::OBSTACLE
            } else {
                bin_kind::VIEW_LIMIT
            };
            f.ranges[i] = 0.5 + ((i as u64 * 13 + frame) % 100) as f32 * 0.01;
            f.near_limits[i] = 0.37;
        }
    }
    fill_unknown(f, BINS);
}

fn grassd_now() -> (u64, u64) {
    grassd::frame::now_ns()
}

/// Patches the publisher-owned fields into a record built inside `fill`.
fn finish_record(mut rec: serde_json::Value, sequence: u64) -> serde_json::Value {
    let o = rec.as_object_mut().expect("records are objects");
    o.insert("sequence".into(), sequence.into());
    o.insert("version".into(), msg::FORMAT_VERSION.into());
    o.remove("publish_monotonic_ns");
    o.remove("publish_realtime_ns");
    rec
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let cfg = PublishConfig {
        service_prefix: args.prefix.clone(),
        ..PublishConfig::default()
    };
    let mut publisher = Publisher::new(&args.node, &args.cameras, &cfg)?;
    let mut dump_file = match &args.dump {
        Some(p) => Some(std::io::BufWriter::new(std::fs::File::create(p)?)),
        None => None,
    };
    println!("ready");
    std::io::stdout().flush()?;
    let waiting = Instant::now();
    let connected = |p: &Publisher| {
        p.freespace_subscribers() >= args.wait_subscribers
            && (0..args.cameras.len()).all(|c| p.mask_subscribers(c) >= args.wait_subscribers)
    };
    while !connected(&publisher) {
        if waiting.elapsed() > Duration::from_secs(60) {
            eprintln!(
                "fake_publisher: fewer than {} subscribers after 60 s; publishing anyway",
                args.wait_subscribers
            );
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    publisher.update_connections()?;

    let period = Duration::from_secs_f64(1.0 / args.rate_hz.max(0.001));
    let start = Instant::now();
    let mut n = 0u64;
    while args.count.is_none_or(|c| n < c) {
        let frame = args.first_frame + n;
        for (camera, id) in args.cameras.iter().enumerate() {
            let mut rec = None;
            let name = msg::service::mask_in(&args.prefix, id);
            let seq = publisher.publish_mask(camera, |m| {
                fill_mask(m, camera, frame);
                if dump_file.is_some() {
                    m.header.camera_index = camera as u32;
                    m.camera_id = msg::encode_camera_id(id);
                    rec = Some(dump::mask_record(&name, m, None));
                }
            })?;
            if let (Some(f), Some(r)) = (dump_file.as_mut(), rec) {
                writeln!(f, "{}", finish_record(r, seq))?;
            }
        }
        let mut rec = None;
        let name = msg::service::freespace_in(&args.prefix);
        let ncams = args.cameras.len();
        let seq = publisher.publish_freespace(|f| {
            fill_freespace(f, ncams, frame, args.freespace_age_ms);
            if args.stop_flagged && args.count == Some(n + 1) {
                f.header.flags |= msg::flags::STOPPING;
            }
            if dump_file.is_some() {
                f.header.camera_index = u32::MAX;
                rec = Some(dump::freespace_record(&name, f, None));
            }
        })?;
        if let (Some(f), Some(r)) = (dump_file.as_mut(), rec) {
            writeln!(f, "{}", finish_record(r, seq))?;
            f.flush()?;
        }
        n += 1;
        let next = start + period * n as u32;
        if let Some(wait) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    Ok(())
}

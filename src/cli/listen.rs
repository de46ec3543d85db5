//! `grassd listen`: a subscriber for operators and tests. It follows `<prefix>/freespace` and
//! the per-camera masks (given with `--cameras`, or discovered), and prints per service every
//! `--interval` seconds: rate, latency publish→receive and capture→receive (CLOCK_MONOTONIC,
//! the same clock as the headers; for freespace from its oldest contributing camera's capture,
//! so it is the age of the stalest known bin), sequence gaps, status flags, and for freespace the
//! minimum free range per sector. It prints an event line when a service appears, falls
//! silent beyond `--timeout-ms`, when its publisher's iceoryx2 node is dead (it then removes
//! the node's stale resources) or gone, and when a (restarted) publisher is back — it never
//! needs restarting itself. `--dump FILE` writes one JSON line per sample
//! (`grassd::publish::dump`), the format the Python subscriber and the tests share.
//!
//! SIGINT and SIGTERM stop it cleanly: the summary lines are printed and the dump flushed.
//!
//! It polls every [`POLL`] instead of blocking: grassd publishes no wake-up events, and a
//! 200 µs sleep costs little CPU while adding at most that to the measured latency (the bench
//! `benches/publish.rs` measures the transport itself, busy-polling).
//!
//! Event lines start with a keyword (`waiting`, `connected`, `publisher`, `silent`, `dead`,
//! `gone`, `restart`, `back`, `summary`) followed by the service name, so scripts can grep.

use std::collections::BTreeMap;
use std::f32::consts::PI;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::prelude::{ipc, PayloadHeader};

use crate::frame::monotonic_ns;
use crate::latency::Histogram;
use crate::msg::{self, bin_kind, flags, Freespace, Header, Mask};
use crate::publish::dump;
use crate::publish::subscribe::{self, Liveness, Subscription};

/// Poll period of the receive loop.
pub const POLL: Duration = Duration::from_micros(200);

/// How often mask services are looked for when no cameras are given. Not the report interval:
/// a listener started before the daemon would otherwise miss up to one interval of masks.
const DISCOVER_EVERY: Duration = Duration::from_secs(1);

#[derive(Debug, clap::Args)]
pub struct ListenArgs {
    /// Report a service silent after this long without a sample, in milliseconds.
    #[arg(long, default_value_t = 500)]
    pub timeout_ms: u64,
    /// Camera ids whose masks to follow, comma-separated (default: every
    /// `<prefix>/<camera>/mask` service that exists, rediscovered every second).
    #[arg(long, value_delimiter = ',')]
    pub cameras: Vec<String>,
    /// Do not follow masks, only freespace.
    #[arg(long)]
    pub no_masks: bool,
    /// Stop once every followed service delivered N samples (exit 1 when --duration or a
    /// signal ends it first).
    #[arg(long)]
    pub count: Option<u64>,
    /// Stop after S seconds (with --count: fail if the count was not reached by then).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Write one JSON line per received sample to FILE.
    #[arg(long)]
    pub dump: Option<PathBuf>,
    /// Service prefix (the daemon's `publish.service-prefix`).
    #[arg(long, default_value = msg::service::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Seconds between report lines.
    #[arg(long, default_value_t = 1.0)]
    pub interval: f64,
    /// Sectors of the freespace minimum-range line (8: front, front-left, …).
    #[arg(long, default_value_t = 8)]
    pub sectors: usize,
}

/// Where a service's publisher stands, as far as this listener can tell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Status {
    /// Service does not exist yet.
    Absent,
    /// Connected, nothing received yet.
    Waiting,
    Live,
    Silent,
    Dead,
    Gone,
}

/// Counters and samples of one report interval plus the whole run.
#[derive(Default)]
struct Stats {
    received: u64,
    total: u64,
    gaps: u64,
    total_gaps: u64,
    restarts: u64,
    deaths: u64,
    silences: u64,
    flags_seen: u32,
    pub_lat: Histogram,
    cap_lat: Histogram,
    sector_min: Vec<Option<(f32, bool)>>,
    grass_fraction: Option<f32>,
    /// Capture time of the newest sample (0: none, or it had none): the sector minimums and
    /// the grass share are shown only while it is younger than `--timeout-ms`.
    last_capture_ns: u64,
}

impl Stats {
    /// Latencies of one sample received at `rx_ns`; a capture time of 0 means "no frame
    /// yet" (e.g. a freespace published before any camera delivered) and is not a latency.
    fn record_latency(&mut self, h: &Header, rx_ns: u64) {
        self.pub_lat
            .record(rx_ns.saturating_sub(h.publish_monotonic_ns));
        if h.capture_monotonic_ns > 0 {
            self.cap_lat
                .record(rx_ns.saturating_sub(h.capture_monotonic_ns));
        }
    }
}

struct Follow<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static> {
    sub: Subscription<ipc::Service, T>,
    status: Status,
    last_seq: Option<u64>,
    last_node: Option<UniqueNodeId>,
    last_rx: Instant,
    /// Flags of the newest sample: a publisher that vanishes after a STOPPING sample stopped
    /// cleanly; one that vanishes without it failed.
    last_flags: u32,
    /// Silence since the last sample was already reported (once per silence).
    silence_reported: bool,
    stats: Stats,
}

impl<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static> Follow<T> {
    fn new(service: &str) -> anyhow::Result<Self> {
        Ok(Self {
            sub: Subscription::new(service)?,
            status: Status::Absent,
            last_seq: None,
            last_node: None,
            last_rx: Instant::now(),
            last_flags: 0,
            silence_reported: false,
            stats: Stats::default(),
        })
    }

    /// Bookkeeping for one received sample; returns whether its latency counts (not the
    /// first one from a publisher, which may be history).
    fn on_sample(&mut self, h: &Header, node: UniqueNodeId, now: Instant) -> bool {
        let name = self.sub.name();
        let mut fresh = true;
        let new_node = self.last_node != Some(node);
        if new_node {
            println!("publisher: {name} node {node} sequence {}", h.sequence);
            fresh = false;
        }
        if !matches!(self.status, Status::Live | Status::Waiting) {
            println!(
                "back: {name} receiving again after {:.3} s",
                now.duration_since(self.last_rx).as_secs_f64()
            );
        }
        match self.last_seq {
            Some(prev) if new_node || h.sequence <= prev => {
                // A new publisher node, or the numbering started over: a restart, not a gap.
                self.stats.restarts += 1;
                println!("restart: {name} sequence {prev} -> {}", h.sequence);
            }
            Some(prev) => {
                let gap = h.sequence - prev - 1;
                self.stats.gaps += gap;
                self.stats.total_gaps += gap;
            }
            None => {}
        }
        self.last_seq = Some(h.sequence);
        self.last_node = Some(node);
        self.last_rx = now;
        self.status = Status::Live;
        self.stats.received += 1;
        self.stats.total += 1;
        self.stats.flags_seen |= h.flags;
        self.last_flags = h.flags;
        self.silence_reported = false;
        fresh
    }

    /// Silence, death and departure checks.
    /// `reaped`: dead nodes already cleaned up through another service (a node's cleanup
    /// detaches it from all its services, so the others would only see it gone).
    fn check(
        &mut self,
        now: Instant,
        timeout: Duration,
        reaped: &mut Vec<UniqueNodeId>,
    ) -> anyhow::Result<()> {
        let name = self.sub.name().to_owned();
        // A publisher that is gone is as silent as a live one that stopped sending: both are
        // reported once the timeout passes (once per silence; `Gone` stays `Gone`).
        if matches!(self.status, Status::Live | Status::Gone)
            && !self.silence_reported
            && now.duration_since(self.last_rx) > timeout
        {
            if self.status == Status::Live {
                self.status = Status::Silent;
            }
            self.silence_reported = true;
            self.stats.silences += 1;
            println!(
                "silent: {name} no sample for {} ms (timeout {} ms)",
                now.duration_since(self.last_rx).as_millis(),
                timeout.as_millis()
            );
        }
        // The node to watch: the one we received from, else (nothing received yet) any
        // publisher attached to the service.
        let watched = self.last_node.or_else(|| {
            (self.status == Status::Waiting)
                .then(|| self.sub.publisher_nodes().first().copied())
                .flatten()
        });
        if let Some(id) = watched {
            if matches!(self.status, Status::Live | Status::Silent | Status::Waiting) {
                match self.sub.node_state(&id)? {
                    Liveness::Dead => {
                        self.status = Status::Dead;
                        self.stats.deaths += 1;
                        let dead = self.sub.reap_dead_nodes()?;
                        reaped.extend(dead.iter().map(|d| d.id));
                        let who = dead
                            .iter()
                            .find(|d| d.id == id)
                            .map(|d| match d.pid {
                                Some(pid) => format!("{:?} pid {pid}", d.name),
                                None => format!("{:?}", d.name),
                            })
                            .unwrap_or_default();
                        println!(
                            "dead: {name} publisher node {id} {who} died; removed its stale \
                             resources (cleaned {} dead node(s))",
                            dead.iter().filter(|d| d.cleaned).count()
                        );
                    }
                    Liveness::Gone if reaped.contains(&id) => {
                        self.status = Status::Dead;
                        self.stats.deaths += 1;
                        println!(
                            "dead: {name} publisher node {id} died (its stale resources were \
                             removed through another service)"
                        );
                    }
                    Liveness::Gone if self.last_flags & crate::msg::flags::STOPPING == 0 => {
                        // iceoryx2 lets any process clean up a dead node (a new node does so
                        // on creation, e.g. the restarted daemon), so a killed publisher may
                        // be gone before we see it dead. Without a STOPPING sample it did not
                        // stop cleanly: that is a death.
                        self.status = Status::Dead;
                        self.stats.deaths += 1;
                        println!(
                            "dead: {name} publisher node {id} vanished without a STOPPING \
                             message (its stale resources were removed by another process)"
                        );
                    }
                    Liveness::Gone => {
                        self.status = Status::Gone;
                        println!("gone: {name} publisher node {id} stopped cleanly (STOPPING)");
                    }
                    Liveness::Alive | Liveness::Unknown => {}
                }
            }
        }
        Ok(())
    }

    fn reached(&self, count: u64) -> bool {
        self.stats.total >= count
    }
}

fn fmt_ns(ns: u64) -> String {
    if ns >= 10_000_000 {
        format!("{:.0}ms", ns as f64 / 1e6)
    } else if ns >= 1_000_000 {
        format!("{:.2}ms", ns as f64 / 1e6)
    } else {
        format!("{}µs", ns / 1000)
    }
}

fn flag_names(f: u32) -> String {
    if f == flags::OK {
        return "OK".into();
    }
    let mut v = Vec::new();
    for (bit, name) in [
        (flags::DEGRADED, "DEGRADED"),
        (flags::STALE, "STALE"),
        (flags::CAMERA_DOWN, "CAMERA_DOWN"),
        (flags::STOPPING, "STOPPING"),
    ] {
        if f & bit != 0 {
            v.push(name.to_string());
        }
    }
    let unknown = f & !(flags::DEGRADED | flags::STALE | flags::CAMERA_DOWN | flags::STOPPING);
    if unknown != 0 {
        v.push(format!("0x{unknown:x}"));
    }
    v.join("|")
}

fn sector_label(i: usize, n: usize) -> String {
    const EIGHT: [&str; 8] = [
        "front",
        "front-left",
        "left",
        "rear-left",
        "rear",
        "rear-right",
        "right",
        "front-right",
    ];
    if n == 8 {
        EIGHT[i].to_owned()
    } else {
        format!("{:.0}°", i as f32 * 360.0 / n as f32)
    }
}

/// Minimum free range per sector, sectors centred on 0, 360/n, … degrees (REP 103:
/// counter-clockwise from forward): `Some((range, limited by an obstacle))`, or `None` when any
/// bin of the sector is UNKNOWN, or its bins do not cover it (a layout of less than 360°):
/// part of it was not seen, so it is not free.
fn sector_minimums(f: &Freespace, n: usize, out: &mut Vec<Option<(f32, bool)>>) {
    out.clear();
    out.resize(n, Some((f32::INFINITY, false)));
    let w = 2.0 * PI / n as f32;
    // Angle of each sector the bins cover (bins are assigned by their centres, so a sector
    // fully covered holds its width to within one bin).
    let mut covered = [0.0f32; msg::MAX_BINS];
    for i in 0..dump::freespace_bins(f) {
        let bearing = f.angle_min + (i as f32 + 0.5) * f.angle_increment;
        let s = ((bearing + w / 2.0).rem_euclid(2.0 * PI) / w) as usize % n;
        covered[s] += f.angle_increment.abs();
        let (kind, r) = (f.kinds[i], f.ranges[i]);
        if !bin_kind::is_seen(kind) || !r.is_finite() {
            out[s] = None;
        } else if let Some(cur) = out[s] {
            if r < cur.0 {
                out[s] = Some((r, kind == bin_kind::OBSTACLE));
            }
        }
    }
    let slack = f.angle_increment.abs();
    for (o, c) in out.iter_mut().zip(covered) {
        if o.is_some_and(|(r, _)| r.is_infinite()) || c < w - slack {
            *o = None; // no bin at all, or bins over only part of the sector
        }
    }
}

fn report<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static>(
    f: &mut Follow<T>,
    elapsed: f64,
    sectors: usize,
    timeout_ns: u64,
) {
    let s = &mut f.stats;
    let name = f.sub.name();
    if s.received == 0 {
        let state = match f.status {
            Status::Absent => "does not exist yet",
            Status::Waiting => "connected, no sample yet",
            Status::Live => "live",
            Status::Silent => "silent",
            Status::Dead => "publisher dead",
            Status::Gone => "publisher gone",
        };
        println!("{name}  0 samples ({state})");
        return;
    }
    let lat = |h: &Histogram| {
        if h.count() == 0 {
            "-".to_owned()
        } else {
            format!(
                "p50 {} p99 {} max {}",
                fmt_ns(h.quantile_ns(0.5)),
                fmt_ns(h.quantile_ns(0.99)),
                fmt_ns(h.max_ns())
            )
        }
    };
    let mut line = format!(
        "{name}  {:.1} Hz  pub→rx {}  cap→rx {}  gaps {}  flags {}",
        s.received as f64 / elapsed,
        lat(&s.pub_lat),
        lat(&s.cap_lat),
        s.gaps,
        flag_names(s.flags_seen),
    );
    // What the newest sample says is shown only while it is fresh now: the interval may have
    // ended seconds after the publisher went quiet.
    let age_ns = monotonic_ns().checked_sub(s.last_capture_ns);
    let fresh = s.last_capture_ns != 0 && age_ns.is_some_and(|a| a <= timeout_ns);
    if let Some(g) = s.grass_fraction.filter(|_| fresh) {
        line.push_str(&format!("  grass {:.0}%", g * 100.0));
    }
    if !s.sector_min.is_empty() && !fresh {
        match age_ns.filter(|_| s.last_capture_ns != 0) {
            Some(a) => line.push_str(&format!(
                "\n  free: none, the newest sample was captured {} ms ago",
                a / 1_000_000
            )),
            None => line.push_str("\n  free: none, no sample with a capture yet"),
        }
    } else if !s.sector_min.is_empty() {
        line.push_str("\n  free:");
        for (i, m) in s.sector_min.iter().enumerate().take(sectors) {
            let label = sector_label(i, sectors);
            match m {
                None => line.push_str(&format!(" {label} ?")),
                Some((r, obstacle)) => line.push_str(&format!(
                    " {label} {r:.2}m{}",
                    if *obstacle { "*" } else { "" }
                )),
            }
        }
    }
    println!("{line}");
    s.received = 0;
    s.gaps = 0;
    s.flags_seen = 0;
    s.pub_lat.clear();
    s.cap_lat.clear();
}

fn summary<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static>(f: &Follow<T>) {
    let s = &f.stats;
    println!(
        "summary: {} received {} gaps {} restarts {} deaths {} silences {}",
        f.sub.name(),
        s.total,
        s.total_gaps,
        s.restarts,
        s.deaths,
        s.silences
    );
}

fn connect<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static>(
    f: &mut Follow<T>,
    node: &iceoryx2::prelude::Node<ipc::Service>,
) -> anyhow::Result<()> {
    if f.sub.is_connected() {
        return Ok(());
    }
    if f.sub.connect(node)? {
        println!("connected: {}", f.sub.name());
        f.status = Status::Waiting;
        f.last_rx = Instant::now();
    }
    Ok(())
}

pub fn run(args: ListenArgs) -> anyhow::Result<()> {
    crate::publish::validate_prefix(&args.prefix)
        .map_err(|e| crate::cli::BadInput(format!("--prefix: {e}")))?;
    if let Some(id) = args.cameras.iter().find(|id| !msg::is_valid_camera_id(id)) {
        return Err(crate::cli::BadInput(format!(
            "--cameras: {id:?} is not a camera id (1..={} characters of [A-Za-z0-9_-])",
            msg::CAMERA_ID_LEN
        ))
        .into());
    }
    if args.count == Some(0) {
        return Err(crate::cli::BadInput("--count must be at least 1".into()).into());
    }
    if args.timeout_ms == 0 {
        return Err(crate::cli::BadInput("--timeout-ms must be at least 1".into()).into());
    }
    if !(1..=msg::MAX_BINS).contains(&args.sectors) {
        return Err(crate::cli::BadInput(format!(
            "--sectors {}: must be 1..={} (one per freespace bin at most)",
            args.sectors,
            msg::MAX_BINS
        ))
        .into());
    }
    let timeout = Duration::from_millis(args.timeout_ms);
    let check_every = (timeout / 4).clamp(Duration::from_millis(5), Duration::from_millis(100));
    let interval =
        crate::cli::seconds_flag("--interval", args.interval)?.max(Duration::from_millis(50));
    // A deadline too far to represent is no deadline.
    let deadline = match args.duration {
        Some(d) => Instant::now().checked_add(crate::cli::seconds_flag("--duration", d)?),
        None => None,
    };

    // SIGINT/SIGTERM end the loop cleanly (summary printed, dump flushed, iceoryx2 node
    // removed) instead of killing the process with its resources left behind.
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing the SIGINT/SIGTERM handler")?;
    }

    let node = subscribe::node::<ipc::Service>(&format!("{}-listen", args.prefix))
        .context("starting the listener's iceoryx2 node")?;
    let mut dump_out = match &args.dump {
        Some(p) => {
            Some(BufWriter::new(File::create(p).with_context(|| {
                format!("creating dump file {}", p.display())
            })?))
        }
        None => None,
    };

    let freespace_name = msg::service::freespace_in(&args.prefix);
    let mut freespace = Follow::<Freespace>::new(&freespace_name)?;
    let mut masks: BTreeMap<String, Follow<Mask>> = BTreeMap::new();
    let discover = args.cameras.is_empty() && !args.no_masks;
    if !args.no_masks {
        for cam in &args.cameras {
            masks.insert(
                cam.clone(),
                Follow::new(&msg::service::mask_in(&args.prefix, cam))?,
            );
        }
    }
    let mut announced_absent: Vec<String> = Vec::new();
    let mut reaped: Vec<UniqueNodeId> = Vec::new();

    let start = Instant::now();
    let mut last_report = start;
    let mut last_check = start;
    let mut last_discover: Option<Instant> = None;
    loop {
        let now = Instant::now();
        if discover && last_discover.is_none_or(|t| now.duration_since(t) >= DISCOVER_EVERY) {
            last_discover = Some(now);
            for cam in subscribe::discover_mask_cameras::<ipc::Service>(&args.prefix) {
                if !masks.contains_key(&cam) {
                    masks.insert(
                        cam.clone(),
                        Follow::new(&msg::service::mask_in(&args.prefix, &cam))?,
                    );
                }
            }
        }

        // Connect what exists.
        connect(&mut freespace, &node)?;
        if !freespace.sub.is_connected() && !announced_absent.contains(&freespace_name) {
            println!("waiting: {freespace_name} does not exist yet");
            announced_absent.push(freespace_name.clone());
        }
        for m in masks.values_mut() {
            connect(m, &node)?;
            let n = m.sub.name().to_owned();
            if !m.sub.is_connected() && !announced_absent.contains(&n) {
                println!("waiting: {n} does not exist yet");
                announced_absent.push(n);
            }
        }

        // Drain.
        let mut got_any = false;
        while let Some(sample) = freespace.sub.receive()? {
            got_any = true;
            let rx_ns = monotonic_ns();
            let f = sample.payload();
            check_version(&freespace_name, &f.header)?;
            let fresh = freespace.on_sample(&f.header, sample.header().node_id(), Instant::now());
            if fresh {
                freespace.stats.record_latency(&f.header, rx_ns);
            }
            sector_minimums(f, args.sectors, &mut freespace.stats.sector_min);
            freespace.stats.last_capture_ns = f.header.capture_monotonic_ns;
            if let Some(out) = dump_out.as_mut() {
                writeln!(
                    out,
                    "{}",
                    dump::freespace_record(&freespace_name, f, Some(rx_ns))
                )
                .context("writing the dump file")?;
            }
        }
        for m in masks.values_mut() {
            while let Some(sample) = m.sub.receive()? {
                got_any = true;
                let rx_ns = monotonic_ns();
                let mask = sample.payload();
                let name = m.sub.name().to_owned();
                check_version(&name, &mask.header)?;
                let fresh = m.on_sample(&mask.header, sample.header().node_id(), Instant::now());
                if fresh {
                    m.stats.record_latency(&mask.header, rx_ns);
                }
                let n = dump::mask_cells(mask);
                m.stats.grass_fraction = (n > 0)
                    .then(|| mask.grass[..n].iter().filter(|&&g| g != 0).count() as f32 / n as f32);
                m.stats.last_capture_ns = mask.header.capture_monotonic_ns;
                if let Some(out) = dump_out.as_mut() {
                    writeln!(out, "{}", dump::mask_record(&name, mask, Some(rx_ns)))
                        .context("writing the dump file")?;
                }
            }
        }

        let now = Instant::now();
        if now.duration_since(last_check) >= check_every {
            last_check = now;
            freespace.check(now, timeout, &mut reaped)?;
            for m in masks.values_mut() {
                m.check(now, timeout, &mut reaped)?;
            }
        }
        if now.duration_since(last_report) >= interval {
            let elapsed = now.duration_since(last_report).as_secs_f64();
            last_report = now;
            report(
                &mut freespace,
                elapsed,
                args.sectors,
                timeout.as_nanos() as u64,
            );
            for m in masks.values_mut() {
                report(m, elapsed, args.sectors, timeout.as_nanos() as u64);
            }
            if let Some(out) = dump_out.as_mut() {
                out.flush().context("writing the dump file")?;
            }
        }

        if let Some(c) = args.count {
            let all = freespace.reached(c) && masks.values().all(|m| m.reached(c));
            if all && (args.no_masks || !masks.is_empty()) {
                break;
            }
        }
        if let Some(d) = deadline {
            if now >= d {
                if let Some(c) = args.count {
                    finish(&freespace, &masks, dump_out.as_mut())?;
                    anyhow::bail!(
                        "listened {:.1} s without receiving {c} samples on every service",
                        args.duration.unwrap_or(0.0)
                    );
                }
                break;
            }
        }
        if stop.load(Ordering::Relaxed) {
            if let Some(c) = args.count {
                // A script waiting for --count samples must not read a signal as success.
                finish(&freespace, &masks, dump_out.as_mut())?;
                anyhow::bail!("stopped by a signal before {c} samples arrived on every service");
            }
            break;
        }
        if !got_any {
            std::thread::sleep(POLL);
        }
    }
    finish(&freespace, &masks, dump_out.as_mut())
}

fn finish(
    freespace: &Follow<Freespace>,
    masks: &BTreeMap<String, Follow<Mask>>,
    dump_out: Option<&mut BufWriter<File>>,
) -> anyhow::Result<()> {
    summary(freespace);
    for m in masks.values() {
        summary(m);
    }
    if let Some(out) = dump_out {
        out.flush().context("writing the dump file")?;
    }
    std::io::stdout().flush().ok();
    Ok(())
}

/// Refuses messages of an unknown format version (their layout may differ).
fn check_version(service: &str, h: &Header) -> anyhow::Result<()> {
    if h.version != msg::FORMAT_VERSION {
        anyhow::bail!(
            "{service}: message format version {} but this grassd understands {}",
            h.version,
            msg::FORMAT_VERSION
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sector_minimums_take_the_nearest_bin_and_a_sector_with_an_unknown_bin_is_unknown() {
        let mut f = Box::new(Freespace {
            header: Header::new(),
            angle_min: -PI,
            angle_increment: 2.0 * PI / 8.0,
            bin_count: 8,
            camera_count: 1,
            ranges: [f32::NAN; msg::MAX_BINS],
            near_limits: [f32::NAN; msg::MAX_BINS],
            kinds: [bin_kind::UNKNOWN; msg::MAX_BINS],
        });
        // 8 bins of 45° from -180°: bin 4 is centred on 22.5°, bin 0 on -157.5°.
        f.kinds[4] = bin_kind::OBSTACLE;
        f.ranges[4] = 1.0;
        f.kinds[0] = bin_kind::VIEW_LIMIT;
        f.ranges[0] = 2.0;
        f.kinds[3] = bin_kind::VIEW_LIMIT;
        f.ranges[3] = 3.0;
        let mut out = Vec::new();
        sector_minimums(&f, 4, &mut out);
        // 4 sectors centred on 0, 90, 180, 270 (each ±45°): front = bins 3 and 4 (-22.5°,
        // 22.5°), left = 5, 6, rear = 7, 0, right = 1, 2.
        assert_eq!(out[0], Some((1.0, true))); // the nearer of 1.0 (obstacle) and 3.0
        assert_eq!(out, vec![Some((1.0, true)), None, None, None]);
        // Rear: bin 0 is seen to 2 m, but bin 7 is UNKNOWN: the sector is not free.
        f.kinds[7] = bin_kind::VIEW_LIMIT;
        f.ranges[7] = 4.0;
        sector_minimums(&f, 4, &mut out);
        assert_eq!(out[2], Some((2.0, false)));
        // One unknown bin makes a known sector unknown, whatever the other bin says.
        f.kinds[3] = bin_kind::UNKNOWN;
        f.ranges[3] = 0.1;
        sector_minimums(&f, 4, &mut out);
        assert_eq!(out[0], None);
        // A seen range that is not a number is unknown too.
        f.kinds[0] = bin_kind::VIEW_LIMIT;
        f.ranges[0] = f32::NAN;
        sector_minimums(&f, 4, &mut out);
        assert_eq!(out[2], None);
        // A layout of less than 360°: four 22.5° bins from -45° cover the front sector; two
        // of them cover only half of it, which is then not free.
        f.angle_min = -PI / 4.0;
        f.angle_increment = PI / 8.0;
        f.bin_count = 4;
        for i in 0..4 {
            f.kinds[i] = bin_kind::VIEW_LIMIT;
            f.ranges[i] = 2.0;
        }
        sector_minimums(&f, 4, &mut out);
        assert_eq!(out, vec![Some((2.0, false)), None, None, None]);
        f.bin_count = 2;
        sector_minimums(&f, 4, &mut out);
        assert_eq!(out, vec![None; 4]);
    }

    #[test]
    fn flag_names_list_every_set_bit() {
        assert_eq!(flag_names(0), "OK");
        assert_eq!(flag_names(flags::STALE | flags::STOPPING), "STALE|STOPPING");
        assert_eq!(flag_names(1 << 9), "0x200");
    }
}

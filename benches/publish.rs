//! iceoryx2 publish→receive latency of grassd's messages, the way the daemon and a controller
//! use them: the real `grassd::publish::Publisher` (zeroed loan, fill, stamp, send) and a
//! busy-polling subscriber, between two threads and between two processes.
//!
//! Latency = subscriber's CLOCK_MONOTONIC at receive − the header's `publish_monotonic_ns`
//! (stamped just before `send`, so it includes the send itself). Samples are paced
//! [`PERIOD`] apart so each one is measured alone, not behind a queue. Also reported: the
//! cost of one `publish_*` call on the publishing thread (loan + 13–16 KB memset + fill +
//! send), which is what the daemon pays per message.
//!
//! ```text
//! cargo bench --bench publish                    # GRASSD_BENCH_SAMPLES=20000 by default
//! sudo chrt -f 10 target/release/deps/publish-*  # as a controller would run: SCHED_FIFO
//! ```
//! `n=` is the number of samples the subscriber saw (after warm-up): fewer than published
//! means it was not scheduled in time and latest-wins overwrote samples — on a loaded machine
//! the default-priority rows measure the scheduler, not the transport.
//!
//! Measured 2026-12-14 on the 2-core build VM at load average ≈ 10 (other builds running),
//! release build, SCHED_FIFO 10, 5000 samples, µs:
//!
//! | row | p50 | p90 | p99 | p99.9 |
//! |---|---|---|---|---|
//! | freespace, two processes, publish→receive | 0.46 | 0.58 | 2.17 | 90.6 |
//! | mask, two processes, publish→receive | 0.46 | 0.59 | 3.17 | 54.2 |
//! | freespace, two threads, publish→receive | 0.45 | 0.57 | 0.97 | 116 |
//! | mask, two threads, publish→receive | 0.47 | 0.63 | 0.86 | 33.6 |
//! | `publish_freespace` call | 0.72 | 1.19 | 1.66 | 20.1 |
//! | `publish_mask` call | 0.75 | 1.45 | 2.09 | 33.6 |
//!
//! At default priority on the same loaded machine the subscriber saw only 3–17 % of the
//! samples and p99 was 8–16 ms (scheduling), while p50 stayed 0.5–0.6 µs.
//! A plain binary rather than criterion: criterion reports mean/median time per iteration,
//! while the target here is a one-way latency percentile (p99 ≤ 50 µs, DESIGN.md).

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use grassd::frame::monotonic_ns;
use grassd::msg::{self, Freespace, Mask};
use grassd::publish::subscribe::{self, Subscription};
use grassd::publish::{PublishConfig, Publisher};
use iceoryx2::prelude::ipc;

/// Time between two published samples.
const PERIOD: Duration = Duration::from_micros(200);
/// Samples dropped at the start (connection set-up, page faults of the first loans).
const WARMUP: usize = 200;

#[derive(Clone, Copy, Debug)]
enum Kind {
    Mask,
    Freespace,
}

fn samples() -> usize {
    std::env::var("GRASSD_BENCH_SAMPLES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_000)
}

fn spin_until(t: Instant) {
    while Instant::now() < t {
        std::hint::spin_loop();
    }
}

/// Publishes `n` samples of `kind`, paced; returns per-call publish cost in ns.
fn publish_loop(prefix: &str, kind: Kind, n: usize, start_after: Duration) -> Vec<u64> {
    let cfg = PublishConfig {
        service_prefix: prefix.to_owned(),
        ..PublishConfig::default()
    };
    let mut p = Publisher::new("bench-pub", &["cam".to_string()], &cfg).expect("publisher");
    std::thread::sleep(start_after);
    let mut cost = Vec::with_capacity(n);
    let mut next = Instant::now();
    for i in 0..n {
        next += PERIOD;
        spin_until(next);
        let t0 = Instant::now();
        match kind {
            Kind::Mask => p
                .publish_mask(0, |m| {
                    m.cols = 58;
                    m.rows = 43;
                    m.votes[i % 2494] = 200;
                })
                .map(|_| ()),
            Kind::Freespace => p
                .publish_freespace(|f| {
                    f.bin_count = 720;
                    f.ranges[i % 720] = 1.0;
                })
                .map(|_| ()),
        }
        .expect("publish");
        cost.push(t0.elapsed().as_nanos() as u64);
    }
    // Linger so the subscriber drains the last samples before the services go away.
    std::thread::sleep(Duration::from_millis(300));
    cost
}

/// Busy-polls until `n` samples arrived (or a watchdog); returns latencies in ns.
fn receive_loop<T>(prefix: &str, kind: Kind, n: usize, header: fn(&T) -> &msg::Header) -> Vec<u64>
where
    T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static,
{
    let node = subscribe::node::<ipc::Service>("bench-sub").expect("node");
    let name = match kind {
        Kind::Mask => msg::service::mask_in(prefix, "cam"),
        Kind::Freespace => msg::service::freespace_in(prefix),
    };
    let mut sub = Subscription::<ipc::Service, T>::new(&name).expect("name");
    let watchdog = Instant::now() + Duration::from_secs(120);
    while !sub.connect(&node).expect("connect") {
        assert!(Instant::now() < watchdog, "service {name} never appeared");
        std::thread::sleep(Duration::from_millis(1));
    }
    let mut lat = Vec::with_capacity(n);
    let mut last_seq = None;
    let mut last_rx = Instant::now();
    while lat.len() < n && Instant::now() < watchdog {
        if !lat.is_empty() && last_rx.elapsed() > Duration::from_secs(1) {
            break; // publisher finished; some samples were overwritten before we looked
        }
        if let Some(s) = sub.receive().expect("receive") {
            let rx = monotonic_ns();
            last_rx = Instant::now();
            let h = header(s.payload());
            if last_seq.is_some_and(|q| h.sequence <= q) {
                continue;
            }
            last_seq = Some(h.sequence);
            lat.push(rx.saturating_sub(h.publish_monotonic_ns));
        } else {
            std::hint::spin_loop();
        }
    }
    lat
}

fn mask_header(m: &Mask) -> &msg::Header {
    &m.header
}
fn freespace_header(f: &Freespace) -> &msg::Header {
    &f.header
}

fn receive(prefix: &str, kind: Kind, n: usize) -> Vec<u64> {
    match kind {
        Kind::Mask => receive_loop::<Mask>(prefix, kind, n, mask_header),
        Kind::Freespace => receive_loop::<Freespace>(prefix, kind, n, freespace_header),
    }
}

fn pct(v: &mut [u64], p: f64) -> f64 {
    v.sort_unstable();
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() - 1) as f64 * p).round() as usize] as f64 / 1000.0
}

fn print_row(what: &str, mut v: Vec<u64>) {
    let n = v.len();
    let v = &mut v[WARMUP.min(n)..];
    let (p50, p90, p99, p999) = (pct(v, 0.5), pct(v, 0.9), pct(v, 0.99), pct(v, 0.999));
    let max = v.last().map_or(f64::NAN, |&m| m as f64 / 1000.0);
    println!(
        "{what:<44} n={:<6} p50 {p50:>7.2} µs  p90 {p90:>7.2}  p99 {p99:>7.2}  p99.9 {p999:>8.2}  max {max:>8.1}",
        v.len()
    );
}

fn main() {
    // Child role for the two-process runs: publish, then exit.
    if let Ok(role) = std::env::var("GRASSD_BENCH_PUBLISHER") {
        let (prefix, kind) = role.split_once(':').expect("prefix:kind");
        let kind = if kind == "mask" {
            Kind::Mask
        } else {
            Kind::Freespace
        };
        publish_loop(prefix, kind, samples() + WARMUP, Duration::from_millis(300));
        return;
    }
    let n = samples();
    println!(
        "grassd publish→receive latency, {n} samples per row after {WARMUP} warm-up, one every {} µs, busy-polling subscriber",
        PERIOD.as_micros()
    );
    for kind in [Kind::Freespace, Kind::Mask] {
        let label = match kind {
            Kind::Freespace => "freespace (13 032 B)",
            Kind::Mask => "mask (16 504 B)",
        };
        // Two threads.
        let prefix = format!("bench-{}-t-{kind:?}", std::process::id());
        let pp = prefix.clone();
        let publisher = std::thread::Builder::new()
            .name("bench-pub".into())
            .spawn(move || publish_loop(&pp, kind, n + WARMUP, Duration::from_millis(300)))
            .unwrap();
        let lat = receive(&prefix, kind, n + WARMUP);
        let cost = publisher.join().unwrap();
        print_row(&format!("{label}, threads: publish→receive"), lat);
        print_row(&format!("{label}, threads: publish_* call"), cost);

        // Two processes.
        let prefix = format!("bench-{}-p-{kind:?}", std::process::id());
        let kind_s = match kind {
            Kind::Mask => "mask",
            Kind::Freespace => "freespace",
        };
        let mut child = Command::new(std::env::current_exe().unwrap())
            .env("GRASSD_BENCH_PUBLISHER", format!("{prefix}:{kind_s}"))
            .env("GRASSD_BENCH_SAMPLES", n.to_string())
            .stdout(Stdio::null())
            .spawn()
            .unwrap();
        let lat = receive(&prefix, kind, n + WARMUP);
        let status = child.wait().unwrap();
        assert!(status.success(), "publisher process failed");
        print_row(&format!("{label}, processes: publish→receive"), lat);
    }
}

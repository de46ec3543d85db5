//! A minimal mower controller: what a Rust controller that depends on
//! `grassd = { version = "0.1", default-features = false }` writes. It uses only
//! `grassd::msg` and iceoryx2 — no other part of grassd — and shows the three rules of the
//! contract:
//! 1. refuse a message whose `header.version` you do not know;
//! 2. judge freshness yourself: a message whose capture time is older than your deadline is
//!    no message (the daemon may be stuck, dead, or its cameras down);
//! 3. drive only where a bin is known (`OBSTACLE`/`VIEW_LIMIT` range), never into `UNKNOWN`.
//!
//! It also notices a dead daemon through iceoryx2's node liveness.
//!
//! ```text
//! cargo run --example controller -- [prefix] [deadline_ms]
//! ```

use std::time::Duration;

use grassd::msg::{self, bin_kind, flags, Freespace};
use iceoryx2::prelude::*;

/// CLOCK_MONOTONIC in ns, the clock of every `*_monotonic_ns` field. A real controller reads
/// it with `libc::clock_gettime(CLOCK_MONOTONIC)` (or `nix`); this example borrows grassd's
/// helper when built with the default features and otherwise returns `None`, leaving only
/// the arrival-time rule (no sample for `deadline` → stop).
fn monotonic_ns() -> Option<u64> {
    #[cfg(feature = "daemon")]
    {
        Some(grassd::frame::monotonic_ns())
    }
    #[cfg(not(feature = "daemon"))]
    {
        None
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let prefix = args
        .next()
        .unwrap_or_else(|| msg::service::DEFAULT_PREFIX.into());
    let deadline_ms: u64 = args.next().map_or(Ok(200), |s| s.parse())?;

    let node = NodeBuilder::new()
        .name(&"controller".try_into()?)
        .create::<ipc::Service>()?;
    let service_name = msg::service::freespace_in(&prefix);
    let service = loop {
        match node
            .service_builder(&service_name.as_str().try_into()?)
            .publish_subscribe::<Freespace>()
            .open()
        {
            Ok(s) => break s,
            Err(e) => {
                eprintln!("waiting for {service_name}: {e:?}");
                node.wait(Duration::from_millis(500))?;
            }
        }
    };
    let subscriber = service.subscriber_builder().create()?;
    println!("controller: following {service_name}, deadline {deadline_ms} ms");

    let deadline = Duration::from_millis(deadline_ms);
    let mut last_node = None;
    let mut last_arrival = std::time::Instant::now();
    let mut last_capture = 0u64;
    let mut stopped = true;
    while node.wait(Duration::from_millis(10)).is_ok() {
        while let Some(sample) = subscriber.receive()? {
            let f: &Freespace = sample.payload();
            if f.header.version != msg::FORMAT_VERSION {
                return Err(format!("unknown grassd format version {}", f.header.version).into());
            }
            last_node = Some(sample.header().node_id());
            last_arrival = std::time::Instant::now();
            last_capture = f.header.capture_monotonic_ns;
            stopped = false;
            let ahead = free_range_ahead(f);
            println!(
                "seq {} flags {:#x}{} free ahead {}",
                f.header.sequence,
                f.header.flags,
                if f.header.flags & flags::STOPPING != 0 {
                    " (daemon stopping)"
                } else {
                    ""
                },
                ahead.map_or("unknown: stop".into(), |r| format!("{r:.2} m")),
            );
        }
        let too_old = monotonic_ns()
            .is_some_and(|now| now.saturating_sub(last_capture) > deadline_ms * 1_000_000);
        if !stopped && (last_arrival.elapsed() > deadline || too_old) {
            println!("stale: no freespace captured within {deadline_ms} ms: stop the blades");
            stopped = true;
        }
        if let Some(id) = last_node {
            let mut dead = false;
            service.nodes(|state| {
                if matches!(state, NodeState::Dead(_)) && state.node_id() == &id {
                    dead = true;
                }
                CallbackProgression::Continue
            })?;
            if dead {
                println!("grassd died (node {id}): stop; waiting for it to come back");
                service.try_cleanup_dead_nodes();
                last_node = None;
            }
        }
    }
    Ok(())
}

/// Minimum known free range over the bins within ±15° of straight ahead (REP 103: bearing 0
/// is +x, forward). `None` when any of them is UNKNOWN: unknown is not free.
fn free_range_ahead(f: &Freespace) -> Option<f32> {
    let half = 15f32.to_radians();
    let mut best: Option<f32> = None;
    for i in 0..(f.bin_count as usize).min(msg::MAX_BINS) {
        let bearing = f.angle_min + (i as f32 + 0.5) * f.angle_increment;
        let bearing = (bearing + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU)
            - std::f32::consts::PI;
        if bearing.abs() > half {
            continue;
        }
        if f.kinds[i] == bin_kind::UNKNOWN || !f.ranges[i].is_finite() {
            return None;
        }
        best = Some(best.map_or(f.ranges[i], |b| b.min(f.ranges[i])));
    }
    best
}

//! A minimal mower controller: what a Rust controller that depends on
//! `grassd = { version = "0.1", default-features = false }` writes. It uses only
//! `grassd::msg` and iceoryx2 — no other part of grassd — and shows the three rules of the
//! contract:
//! 1. refuse a message whose `header.version` you do not know;
//! 2. judge freshness yourself, before using anything in the message: one whose capture time
//!    (`msg::monotonic_ns()` minus `capture_monotonic_ns`) is older than your deadline is no
//!    message (the daemon may be stuck, dead, behind, or its cameras down);
//! 3. drive only where a bin is known (`OBSTACLE`/`VIEW_LIMIT` range), never into `UNKNOWN`;
//!    and nearer than a bin's `near_limits` the rig cannot see at all: what is there must have
//!    been seen on the way in.
//!
//! It also notices a dead daemon through iceoryx2's node liveness and a restarted one by a new
//! publisher node or numbering that starts over, stops at once on the daemon's last message
//! (flagged `STOPPING`), and gives up on a service of another format or user.
//!
//! ```text
//! cargo run --example controller -- [prefix] [deadline_ms]
//! ```

use std::time::Duration;

use grassd::msg::{self, bin_kind, flags, Freespace};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;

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
            // Another message format (rule 1) or another user's services: waiting cannot help.
            Err(
                e @ (PublishSubscribeOpenError::IncompatibleTypes
                | PublishSubscribeOpenError::InsufficientPermissions),
            ) => {
                return Err(format!(
                    "{service_name}: {e:?} (another grassd format, or run as grassd's user)"
                )
                .into())
            }
            Err(e) => {
                eprintln!("waiting for {service_name}: {e:?}");
                node.wait(Duration::from_millis(500))?;
            }
        }
    };
    let subscriber = service.subscriber_builder().create()?;
    println!("controller: following {service_name}, deadline {deadline_ms} ms");

    let deadline = Duration::from_millis(deadline_ms);
    let deadline_ns = deadline_ms.saturating_mul(1_000_000);
    let mut last_node = None;
    let mut last_sequence: Option<u64> = None;
    let mut last_fresh = std::time::Instant::now();
    let mut last_capture = 0u64;
    let mut stopped = true;
    while node.wait(Duration::from_millis(10)).is_ok() {
        while let Some(sample) = subscriber.receive()? {
            let f: &Freespace = sample.payload();
            // Rule 1.
            if f.header.version != msg::FORMAT_VERSION {
                return Err(format!("unknown grassd format version {}", f.header.version).into());
            }
            // A new publisher node, or numbering that started over: the daemon restarted.
            let node_id = sample.header().node_id();
            if last_node.is_some_and(|n| n != node_id)
                || last_sequence.is_some_and(|s| f.header.sequence <= s)
            {
                println!(
                    "grassd restarted (sequence {} -> {})",
                    last_sequence.unwrap_or(0),
                    f.header.sequence
                );
            }
            last_node = Some(node_id);
            last_sequence = Some(f.header.sequence);
            // Rule 2, before anything else is read: a sample that waited (in the buffer, in a
            // stuck daemon) or was captured long ago does not count, not even as a heartbeat.
            // A capture time in the future (grassd never stamps one) is a broken clock, not
            // a fresh sample.
            let Some(age_ns) = msg::monotonic_ns().checked_sub(f.header.capture_monotonic_ns)
            else {
                println!("seq {} captured in the future: ignored", f.header.sequence);
                continue;
            };
            if f.header.capture_monotonic_ns == 0 || age_ns > deadline_ns {
                println!(
                    "seq {} captured {} ms ago: older than the deadline, ignored",
                    f.header.sequence,
                    age_ns / 1_000_000
                );
                continue;
            }
            // The daemon's last message: nothing will update it, so stop now, not a deadline
            // later.
            if f.header.flags & flags::STOPPING != 0 {
                println!(
                    "seq {} flags {:#x} (daemon stopping) free ahead unknown: stop",
                    f.header.sequence, f.header.flags
                );
                stopped = true;
                last_capture = 0;
                continue;
            }
            last_fresh = std::time::Instant::now();
            last_capture = f.header.capture_monotonic_ns;
            stopped = false;
            // Rule 3.
            let ahead = free_range_ahead(f);
            println!(
                "seq {} flags {:#x} free ahead {}",
                f.header.sequence,
                f.header.flags,
                ahead.map_or("unknown: stop".into(), |(r, blind)| format!(
                    "{r:.2} m (unseen nearer than {blind:.2} m)"
                )),
            );
        }
        let too_old = msg::monotonic_ns().saturating_sub(last_capture) > deadline_ns;
        if !stopped && (last_fresh.elapsed() > deadline || too_old) {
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
/// is +x, forward), with the farthest near limit among them (nearer than that the rig does not
/// see). `None` when any of them is UNKNOWN: unknown is not free.
fn free_range_ahead(f: &Freespace) -> Option<(f32, f32)> {
    let half = 15f32.to_radians();
    let mut best: Option<(f32, f32)> = None;
    let mut covered = 0.0f32;
    for i in 0..(f.bin_count as usize).min(msg::MAX_BINS) {
        let bearing = f.angle_min + (i as f32 + 0.5) * f.angle_increment;
        let bearing = (bearing + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU)
            - std::f32::consts::PI;
        if bearing.abs() > half {
            continue;
        }
        covered += f.angle_increment;
        let (range, near) = (f.ranges[i], f.near_limits[i]);
        if !bin_kind::is_seen(f.kinds[i]) || !range.is_finite() {
            return None;
        }
        // A near limit that is not a number: count the whole bin as unseen.
        let near = if near.is_finite() { near } else { range };
        best = Some(best.map_or((range, near), |(r, n)| (r.min(range), n.max(near))));
    }
    // Bins that cover only part of the window (a layout of less than 360°): the rest of it is
    // not known, so not free (one bin of slack for where the window's edges cut bins).
    if covered < 2.0 * half - f.angle_increment.abs() {
        return None;
    }
    best
}

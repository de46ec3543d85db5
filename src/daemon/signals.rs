//! SIGTERM/SIGINT/SIGHUP handling for the daemon.
//!
//! The daemon owns signals (iceoryx2's own handling is disabled in the publisher): the handler
//! only sets an [`AtomicBool`] (async-signal-safe, via `signal-hook`), and the daemon's main
//! thread, which polls it every 20 ms, runs the shutdown ladder in ordinary code: have the sink
//! publish a last message flagged STOPPING, stop the pipeline with a deadline, exit 0. A signal
//! that comes [`ESCALATE_AFTER`] or more after the stop began (the first signal, or the run's
//! own end) terminates at once with exit code 130 (the operator pressed Ctrl-C again, or
//! systemd escalates), so a wedged shutdown can never hold the process; one sooner is taken as
//! part of the same stop (a closed terminal sends SIGHUP twice, `kill` may send TERM, INT and
//! HUP together), which ends normally within milliseconds. SIGHUP (a closed
//! terminal or ssh session, `kill -HUP`) stops it the same way: left at its default it would
//! end the process at once, with no STOPPING message for the controller. SIGQUIT keeps its
//! default (quit with a core dump): the way to get a core from a wedged daemon.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};

/// Exit code when a signal ends a stop that has taken too long (128 + SIGINT, shell
/// convention).
pub const EXIT_ON_SECOND_SIGNAL: i32 = 130;

/// How long after the stop began a further stop signal ends the process at once. The ladder
/// takes tens of milliseconds; a signal within this is part of the same stop.
pub const ESCALATE_AFTER: Duration = Duration::from_secs(1);

/// The "shutdown requested" flag, set by SIGTERM, SIGINT or SIGHUP.
#[derive(Clone, Debug)]
pub struct Shutdown {
    flag: Arc<AtomicBool>,
    /// `monotonic_ns()` when the stop began (the first signal or [`Shutdown::request`]), 0
    /// before.
    since_ns: Arc<AtomicU64>,
}

impl Shutdown {
    /// Installs the handlers for SIGTERM, SIGINT and SIGHUP.
    ///
    /// # Errors
    /// When the handlers cannot be installed.
    pub fn install() -> std::io::Result<Shutdown> {
        let shutdown = Shutdown::manual();
        for sig in [SIGTERM, SIGINT, SIGHUP] {
            let s = shutdown.clone();
            // SAFETY: the action is async-signal-safe: atomic loads and stores on memory the
            // Arcs keep alive for the process's life (the handler is never unregistered),
            // clock_gettime, and `low_level::exit` (`_exit`); it allocates nothing and takes no
            // lock.
            #[allow(unsafe_code)]
            unsafe {
                signal_hook::low_level::register(sig, move || {
                    if s.begin_stop() >= ESCALATE_AFTER.as_nanos() as u64 {
                        signal_hook::low_level::exit(EXIT_ON_SECOND_SIGNAL);
                    }
                })?;
            }
        }
        Ok(shutdown)
    }

    /// A flag no signal sets (for benches and tests that stop by themselves).
    pub fn manual() -> Shutdown {
        Shutdown {
            flag: Arc::new(AtomicBool::new(false)),
            since_ns: Arc::new(AtomicU64::new(0)),
        }
    }

    /// Marks the stop as begun (keeping the first time) and returns how long ago it began, in
    /// nanoseconds (0 for the call that began it). Async-signal-safe.
    fn begin_stop(&self) -> u64 {
        let now = crate::msg::monotonic_ns().max(1);
        let began = match self
            .since_ns
            .compare_exchange(0, now, Ordering::SeqCst, Ordering::SeqCst)
        {
            Ok(_) => now,
            Err(first) => first,
        };
        self.flag.store(true, Ordering::SeqCst);
        now.saturating_sub(began)
    }

    /// True once a signal arrived (or [`Shutdown::request`] was called).
    pub fn requested(&self) -> bool {
        self.flag.load(Ordering::Relaxed)
    }

    /// Requests shutdown from code (e.g. `--duration` elapsed): the stop begins now, so a
    /// signal [`ESCALATE_AFTER`] later ends a wedged one.
    pub fn request(&self) {
        self.begin_stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stop_begins_once_and_later_calls_see_how_long_ago() {
        let s = Shutdown::manual();
        assert!(!s.requested());
        assert_eq!(s.begin_stop(), 0);
        assert!(s.requested());
        std::thread::sleep(Duration::from_millis(20));
        // The first time is kept: a signal now is 20 ms into the same stop, not a new one.
        let later = s.begin_stop();
        assert!(
            later >= 20_000_000 && later < ESCALATE_AFTER.as_nanos() as u64,
            "{later}"
        );
        let clone = s.clone();
        assert!(clone.begin_stop() >= later);
    }
}

//! SIGTERM/SIGINT/SIGHUP handling for the daemon.
//!
//! The daemon owns signals (iceoryx2's own handling is disabled in the publisher): the handler
//! only sets an [`AtomicBool`] (async-signal-safe, via `signal-hook`), and the daemon's main
//! thread, which polls it every 20 ms, runs the shutdown ladder in ordinary code: have the sink
//! publish a last message flagged STOPPING, stop the pipeline with a deadline, exit 0. A second signal
//! while that runs terminates at once with exit code 130 (the operator pressed Ctrl-C twice, or
//! systemd escalates), so a wedged shutdown can never hold the process. SIGHUP (a closed
//! terminal or ssh session, `kill -HUP`) stops it the same way: left at its default it would
//! end the process at once, with no STOPPING message for the controller. SIGQUIT keeps its
//! default (quit with a core dump): the way to get a core from a wedged daemon.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};

/// Exit code when a second signal arrives during shutdown (128 + SIGINT, shell convention).
pub const EXIT_ON_SECOND_SIGNAL: i32 = 130;

/// The "shutdown requested" flag, set by SIGTERM, SIGINT or SIGHUP.
#[derive(Clone, Debug)]
pub struct Shutdown {
    flag: Arc<AtomicBool>,
}

impl Shutdown {
    /// Installs the handlers for SIGTERM, SIGINT and SIGHUP.
    ///
    /// # Errors
    /// When the handlers cannot be installed.
    pub fn install() -> std::io::Result<Shutdown> {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [SIGTERM, SIGINT, SIGHUP] {
            // Order matters: the conditional exit is checked before the flag is set, so the
            // first signal only sets the flag, the second one exits.
            signal_hook::flag::register_conditional_shutdown(
                sig,
                EXIT_ON_SECOND_SIGNAL,
                Arc::clone(&flag),
            )?;
            signal_hook::flag::register(sig, Arc::clone(&flag))?;
        }
        Ok(Shutdown { flag })
    }

    /// A flag no signal sets (for benches and tests that stop by themselves).
    pub fn manual() -> Shutdown {
        Shutdown {
            flag: Arc::new(AtomicBool::new(false)),
        }
    }

    /// True once a signal arrived (or [`Shutdown::request`] was called).
    pub fn requested(&self) -> bool {
        self.flag.load(Ordering::Relaxed)
    }

    /// Requests shutdown from code (e.g. `--duration` elapsed).
    pub fn request(&self) {
        self.flag.store(true, Ordering::Relaxed);
    }
}

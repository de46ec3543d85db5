//! The daemon: wires capture, vision, geometry and publish into the running service and owns
//! everything a service needs around them — signals ([`signals`]), systemd notification
//! ([`notify`]), staleness and the fail-safe, statistics.
//!
//! (Integration of the pipeline follows once capture/vision/geometry/publish land.)

pub mod latency;
pub mod notify;
pub mod signals;

use std::path::PathBuf;
use std::time::Duration;

use crate::config::Config;

/// How `grassd run` wants this run to go (beyond the config).
#[derive(Debug, Default, Clone)]
pub struct RunOptions {
    /// Stop by itself after this long.
    pub duration: Option<Duration>,
    /// Stop after one pass over the replay fixtures.
    pub once: bool,
    /// Write pictures here at the end.
    pub out_dir: Option<PathBuf>,
    /// Readable status line period (the demo's once-a-second line).
    pub status_every: Option<Duration>,
}

/// Runs the daemon until a signal (or the options) stop it.
///
/// # Errors
/// When the pipeline cannot start.
pub fn run(cfg: Config, opts: RunOptions) -> anyhow::Result<()> {
    let _ = (cfg, opts);
    anyhow::bail!(
        "the daemon pipeline is not integrated yet (waiting for capture/vision/geometry/publish)"
    )
}

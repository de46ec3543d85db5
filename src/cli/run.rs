//! `grassd run` and `grassd check-config`: the daemon's command line.
//!
//! `run` loads the config (default `/etc/grassd/grassd.toml`; when that default does not exist
//! it runs the built-in replay demo and says so), sets up logging and hands over to
//! [`crate::daemon::run_with_report`]. `check-config` validates a file and prints the resolved
//! config.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context as _;

use crate::config::Config;

/// Where `grassd run` looks for its config by default.
pub const DEFAULT_CONFIG: &str = "/etc/grassd/grassd.toml";

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Config file. When omitted and /etc/grassd/grassd.toml does not exist, the built-in demo
    /// (six replay cameras on the bundled fixtures) runs instead.
    #[arg(long, short = 'c', value_name = "PATH")]
    pub config: Option<PathBuf>,
    /// Stop by itself after this many seconds.
    #[arg(long, value_name = "SECS")]
    pub duration: Option<f64>,
    /// Stop after one pass over the replay fixtures (replay cameras only).
    #[arg(long)]
    pub once: bool,
    /// At the end, write segmentation panels and the polar freespace PNG into DIR.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print a readable status line this often (seconds); default 1 for the demo, off otherwise
    /// (the INFO stats line every 10 s is always logged); 0 turns it off.
    #[arg(long, value_name = "SECS")]
    pub status_every: Option<f64>,
    /// Run the built-in demo (six replay cameras on the bundled fixtures) even where
    /// /etc/grassd/grassd.toml exists, as on an installed mower.
    #[arg(long, conflicts_with = "config")]
    pub demo: bool,
    /// Publish under this service prefix instead of the config's `publish.service-prefix`
    /// (e.g. a demo or a check beside the running service, which keeps `grassd`).
    #[arg(long, value_name = "PREFIX")]
    pub service_prefix: Option<String>,
}

/// Loads the config `grassd run` should use; the flag says it is the built-in demo because
/// no config file exists (logged once logging is set up).
pub fn load_for_run(path: Option<&Path>, demo: bool) -> anyhow::Result<(Config, bool)> {
    if demo {
        return Ok((
            Config::builtin_demo().context("building the built-in demo config")?,
            true,
        ));
    }
    match path {
        Some(p) => Ok((
            Config::load(p).with_context(|| format!("loading config {}", p.display()))?,
            false,
        )),
        None if Path::new(DEFAULT_CONFIG).exists() => Ok((
            Config::load(Path::new(DEFAULT_CONFIG))
                .with_context(|| format!("loading config {DEFAULT_CONFIG}"))?,
            false,
        )),
        None => Ok((
            Config::builtin_demo().context("building the built-in demo config")?,
            true,
        )),
    }
}

/// A bug that panics on every frame (the worker catches it and counts the frame
/// `processing`) must not flood the journal: the first 10 panics are reported in full by the
/// standard hook, then every 1000th, with the running count.
fn limit_panic_reports() {
    use std::sync::atomic::{AtomicU64, Ordering};
    static PANICS: AtomicU64 = AtomicU64::new(0);
    let report = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let n = PANICS.fetch_add(1, Ordering::Relaxed) + 1;
        if panic_report_due(n) {
            report(info);
            if n >= 10 {
                tracing::error!(
                    panics = n,
                    "panics so far; only every 1000th is reported now"
                );
            }
        }
    }));
}

/// Whether the `n`th panic (from 1) is reported.
fn panic_report_due(n: u64) -> bool {
    crate::report_due(n, 10)
}

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    // First of all: a stop that comes while the config and its models load (seconds) must not
    // kill the process with the default action, nor wait for startup to end.
    let shutdown = crate::daemon::signals::Shutdown::install()
        .context("installing the stop signal handlers")?;
    let loaded = load_for_run(args.config.as_deref(), args.demo);
    let filter = match &loaded {
        Ok((cfg, _)) => crate::config::log_filter(&cfg.log_level),
        Err(_) => crate::cli::logging::DEFAULT_FILTER.to_string(),
    };
    crate::cli::logging::init(&filter);
    limit_panic_reports();
    let (mut cfg, demo) = loaded?;
    if let Some(prefix) = args.service_prefix {
        let mut publish = cfg.publish.clone();
        publish.service_prefix = prefix;
        let ids: Vec<&str> = cfg.cameras.iter().map(|c| c.id.as_str()).collect();
        crate::publish::check_names(&cfg.node_name, &ids, &publish).map_err(|e| {
            crate::cli::BadInput(format!(
                "--service-prefix {:?}: {e}",
                publish.service_prefix
            ))
        })?;
        cfg.publish = publish;
    }
    if demo && args.demo {
        tracing::info!(
            fixtures = %cfg.base_dir.display(),
            "--demo: running the built-in demo (six replay cameras on the bundled fixtures)"
        );
    } else if demo {
        tracing::info!(
            fixtures = %cfg.base_dir.display(),
            "no config file at {DEFAULT_CONFIG}: running the built-in demo (six replay cameras on the bundled fixtures); pass --config PATH for a real rig"
        );
    }
    let duration = args
        .duration
        .map(|d| crate::cli::seconds_flag("--duration", d))
        .transpose()?;
    // The pictures are written at shutdown: a path that cannot be a folder fails now, not then.
    if let Some(out) = args.out.as_ref().filter(|p| p.exists() && !p.is_dir()) {
        return Err(crate::cli::BadInput(format!(
            "--out {}: is a file, not a folder",
            out.display()
        ))
        .into());
    }
    // ... and one that cannot be made (a parent that is a file, no permission) too.
    if let Some(out) = &args.out {
        std::fs::create_dir_all(out).map_err(|e| {
            crate::cli::BadInput(format!(
                "--out {}: cannot create the folder: {e}",
                out.display()
            ))
        })?;
    }
    let status_every = match args.status_every {
        Some(0.0) => None,
        // Below a tenth of a second the status lines would flood the journal.
        Some(s) if s < 0.1 => {
            return Err(crate::cli::BadInput(format!(
                "--status-every {s}: must be 0 (off) or at least 0.1 seconds"
            ))
            .into())
        }
        Some(s) => Some(crate::cli::seconds_flag("--status-every", s)?),
        None if cfg.is_demo => Some(Duration::from_secs(1)),
        None => None,
    };
    let opts = crate::daemon::RunOptions {
        duration,
        once: args.once,
        out_dir: args.out,
        status_every,
        shutdown: Some(shutdown),
        ..Default::default()
    };
    let report = match crate::daemon::run_with_report(cfg, opts) {
        Ok(r) => r,
        // Nothing was published: a clean stop, not a failure for systemd to restart.
        Err(e) if e.is::<crate::daemon::StoppedDuringStartup>() => return Ok(()),
        Err(e) => return Err(e),
    };
    if !report.pictures.is_empty() {
        if let Some(dir) = report.pictures[0].parent() {
            println!(
                "grassd: wrote {} pictures to {}:",
                report.pictures.len(),
                dir.display()
            );
        }
        for p in &report.pictures {
            println!("  {}", p.display());
        }
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct CheckConfigArgs {
    /// Config file to validate.
    #[arg(value_name = "PATH", default_value = DEFAULT_CONFIG)]
    pub path: PathBuf,
}

pub fn check_config(args: CheckConfigArgs) -> anyhow::Result<()> {
    let cfg = Config::load(&args.path)?;
    // Replay sources are files: load them as `run` would, so a missing directory, an image
    // that does not decode or a bad fps fails here too. Hardware is not opened (that would
    // take the device from a running daemon).
    for c in &cfg.cameras {
        if let crate::capture::SourceConfig::Replay(r) = &c.source {
            crate::capture::replay::ReplaySource::open(&c.id, c.width, c.height, r).with_context(
                || {
                    format!(
                        "{}:{}: camera {:?}: replay source",
                        cfg.origin.display(),
                        c.source_line,
                        c.id
                    )
                },
            )?;
        }
    }
    print!("{}", cfg.describe());
    for why in cfg.warnings(crate::vision::net_infer::Kernels::detect()) {
        println!("\n# WARNING: {why}");
    }
    println!(
        "\n# OK: {} is valid ({} camera(s))",
        args.path.display(),
        cfg.cameras.len()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn panics_are_reported_in_full_ten_times_then_every_thousandth() {
        let reported: Vec<u64> = (1..=5000).filter(|&n| super::panic_report_due(n)).collect();
        let mut want: Vec<u64> = (1..=10).collect();
        want.extend([1000, 2000, 3000, 4000, 5000]);
        assert_eq!(reported, want);
    }
}

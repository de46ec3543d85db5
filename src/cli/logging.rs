//! Logging set-up shared by every subcommand: `tracing` with an `EnvFilter` (`RUST_LOG`, else
//! the command's default: the config's `log-level` for `run`, warnings only for the tools),
//! to journald when systemd gave us a journal stream, otherwise to stderr. iceoryx2's own logs
//! arrive through its `tracing` feature.

use std::io::IsTerminal;

use tracing_subscriber::{layer::SubscriberExt, util::SubscriberInitExt, EnvFilter};

/// Installs the global subscriber. `default_directive` is used when `RUST_LOG` is unset or
/// empty, and when it is not a filter (then a warning says so: a typo must not silently
/// change what is logged). Calling it twice is harmless (the second call does nothing).
pub fn init(default_directive: &str) {
    let mut refused = None;
    let filter = match std::env::var("RUST_LOG") {
        // Read as `log-level` is: a bare level is grassd's, and a filter that names only
        // some targets keeps `warn` for the rest (so `inof` is refused, not taken as a
        // target that silences everything, and grassd's warnings are never silenced).
        Ok(v) if !v.trim().is_empty() => EnvFilter::try_new(crate::config::log_filter(v.trim()))
            .unwrap_or_else(|e| {
                refused = Some((v, e.to_string()));
                EnvFilter::new(default_directive)
            }),
        Ok(_) => EnvFilter::new(default_directive),
        Err(std::env::VarError::NotPresent) => EnvFilter::new(default_directive),
        Err(std::env::VarError::NotUnicode(v)) => {
            refused = Some((v.to_string_lossy().into_owned(), "not UTF-8".to_string()));
            EnvFilter::new(default_directive)
        }
    };
    let journald = if std::env::var_os("JOURNAL_STREAM").is_some() {
        tracing_journald::layer().ok()
    } else {
        None
    };
    let fmt = if journald.is_none() {
        // Colour only for a person at a terminal, never into log files or pipes.
        Some(
            tracing_subscriber::fmt::layer()
                .with_writer(std::io::stderr)
                .with_ansi(std::io::stderr().is_terminal()),
        )
    } else {
        None
    };
    let _ = tracing_subscriber::registry()
        .with(filter)
        .with(journald)
        .with(fmt)
        .try_init();
    if let Some((value, error)) = refused {
        // Past the filter: whatever it keeps, this must be seen.
        eprintln!(
            "grassd: warning: RUST_LOG {value:?} is not a log filter ({error}); logging with {default_directive:?} instead"
        );
    }
}

/// The default filter for daemon-like commands.
pub const DEFAULT_FILTER: &str = "grassd=info,iceoryx2=warn";

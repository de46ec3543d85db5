//! Command-line front end: one clap subcommand per tool, each implemented in its own file so
//! the tools stay independent (`run`/`check-config` in `run.rs`, the vision tools in
//! `vision_tools.rs`, `listen` in `listen.rs`, …). Errors travel as `anyhow::Error` to
//! [`main`], which prints them once with `{:#}` (the whole context chain) and picks the exit
//! code: 0 success, 1 runtime failure, 2 bad input (usage, config, model or image file).

use std::path::Path;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

pub mod bench_pipeline;
pub mod bench_vision;
pub mod cameras;
pub mod freespace;
pub mod listen;
pub mod logging;
pub mod run;
pub mod snapshot;
pub mod vision_tools;

#[derive(Debug, Parser)]
#[command(
    name = "grassd",
    version,
    about = "Camera grass segmentation and polar freespace for lawnmowers"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the daemon (default config /etc/grassd/grassd.toml; built-in replay demo without one).
    Run(run::RunArgs),
    /// Validate a config file and print the resolved configuration.
    CheckConfig(run::CheckConfigArgs),
    /// List the cameras every built backend can see.
    Cameras(cameras::CamerasArgs),
    /// Train a grass model from labelled images.
    Train(vision_tools::TrainArgs),
    /// Score a model on labelled images (block level, Tables 2 and 5 layout).
    Eval(vision_tools::EvalArgs),
    /// Segment one image and write a panel PNG (input, vote map, mask, overlay).
    Segment(vision_tools::SegmentArgs),
    /// Re-calibrate a model's operating threshold for a new camera from a few labelled frames.
    Calibrate(vision_tools::CalibrateArgs),
    /// Subscribe to a running daemon and print rates, latency, gaps, flags and free ranges.
    Listen(listen::ListenArgs),
    /// Save frames of a running daemon's cameras for labelling (needs `[publish] frames = true`).
    Snapshot(snapshot::SnapshotArgs),
    /// Render the polar freespace of a rig's camera images (or a synthetic scene) as a top-down PNG.
    Freespace(freespace::FreespaceArgs),
    /// Benchmarks: `bench vision` (one core, per stage) and `bench pipeline` (real daemon path).
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Time the vision pipeline on one core for 640x480 frames.
    Vision(bench_vision::BenchVisionArgs),
    /// Run replay cameras through the real daemon path and report latency, CPU and RSS.
    Pipeline(bench_pipeline::BenchPipelineArgs),
}

/// An error that means the user's input was bad (exit code 2), as opposed to a runtime failure.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

/// A [`BadInput`] error (exit 2).
pub(crate) fn bad_input(msg: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(BadInput(msg.into()))
}

/// Refuses an output file that cannot be written (its folder is missing, or it is a folder)
/// before any work is done, so a long training run does not end in a path error.
pub(crate) fn check_output_file(flag: &str, path: &Path) -> anyhow::Result<()> {
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !parent.is_dir() {
        return Err(bad_input(format!(
            "{flag} {}: folder {} does not exist",
            path.display(),
            parent.display()
        )));
    }
    if path.is_dir() {
        return Err(bad_input(format!("{flag} {}: is a folder", path.display())));
    }
    Ok(())
}

/// [`check_output_file`] for a picture: it must also be named `.png`, the format it is
/// written in (else the write fails after all the work).
pub(crate) fn check_png_output(flag: &str, path: &Path) -> anyhow::Result<()> {
    check_output_file(flag, path)?;
    let png = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !png {
        return Err(bad_input(format!(
            "{flag} {}: must end in .png (the picture is written as PNG)",
            path.display()
        )));
    }
    Ok(())
}

/// A command-line number of seconds: finite, above zero, and not beyond what a
/// [`std::time::Duration`] holds.
pub(crate) fn seconds_flag(flag: &str, secs: f64) -> Result<std::time::Duration, BadInput> {
    if !(secs.is_finite() && secs > 0.0) {
        return Err(BadInput(format!(
            "{flag} {secs}: must be a positive number of seconds"
        )));
    }
    std::time::Duration::try_from_secs_f64(secs).map_err(|_| {
        BadInput(format!(
            "{flag} {secs:e}: too long (at most {:e} seconds)",
            u64::MAX as f64
        ))
    })
}

/// Exit code for bad input (config, model, image files, usage).
pub const EXIT_BAD_INPUT: u8 = 2;

/// Log filter of the tools (everything but `run` and `bench pipeline`, which set up their own
/// from the config): grassd's warnings reach stderr, its INFO lines do not; of iceoryx2 only
/// errors (its warning that no iceoryx2.toml exists would open every `grassd listen`; the
/// tools report iceoryx2 failures themselves).
const TOOL_FILTER: &str = "grassd=warn,iceoryx2=error";

/// A tool whose output goes to a pipe that closes (`grassd listen | head`) ends quietly, as
/// Unix tools do, instead of panicking in `println!` on EPIPE. Not for the daemon: it writes
/// nothing to stdout, and a closed log pipe must not kill it.
fn restore_sigpipe() {
    #[allow(unsafe_code)]
    // SAFETY: `signal` with SIG_DFL only sets the process's disposition of SIGPIPE; no
    // handler runs, so there is nothing for it to race with.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    if !matches!(
        cli.command,
        Command::Run(_) | Command::Bench(BenchCommand::Pipeline(_))
    ) {
        logging::init(TOOL_FILTER);
        restore_sigpipe();
    }
    let result = match cli.command {
        Command::Run(args) => run::run(args),
        Command::CheckConfig(args) => run::check_config(args),
        Command::Cameras(args) => cameras::run(args),
        Command::Train(args) => vision_tools::train(args),
        Command::Eval(args) => vision_tools::eval(args),
        Command::Segment(args) => vision_tools::segment(args),
        Command::Calibrate(args) => vision_tools::calibrate(args),
        Command::Listen(args) => listen::run(args),
        Command::Snapshot(args) => snapshot::run(args),
        Command::Freespace(args) => freespace::run(args),
        Command::Bench(BenchCommand::Vision(args)) => bench_vision::run(args),
        Command::Bench(BenchCommand::Pipeline(args)) => bench_pipeline::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("grassd: error: {err:#}");
            if is_bad_input(&err) {
                ExitCode::from(EXIT_BAD_INPUT)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

/// Bad input is any error chain that contains a [`BadInput`], one of the library's input
/// error types (config, model, image file), or a camera source the config set up wrongly
/// ([`crate::capture::CaptureErrorKind::is_config_error`]).
fn is_bad_input(err: &anyhow::Error) -> bool {
    err.chain().any(|e| {
        e.is::<BadInput>()
            || e.is::<crate::frame::FrameError>()
            || e.is::<crate::config::ConfigError>()
            || e.is::<crate::vision::ModelError>()
            || e.downcast_ref::<crate::capture::CaptureError>()
                .is_some_and(|c| c.kind.is_config_error())
    })
}

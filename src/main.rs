//! The `grassd` binary: parse the command line, set up logging, dispatch, choose the exit code.
//! Everything else lives in the library (`grassd::cli` and below).

use std::process::ExitCode;

fn main() -> ExitCode {
    grassd::cli::main()
}

//! The `grassd` binary: hands over to `grassd::cli::main`, which parses the command line, sets
//! up logging, dispatches and chooses the exit code. Everything lives in the library.

use std::process::ExitCode;

fn main() -> ExitCode {
    grassd::cli::main()
}

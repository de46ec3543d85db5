//! Running the `grassd` binary from integration tests: shared by the test binaries that drive
//! the CLI (`#[path = "common/cli.rs"] mod cli;`). Not every binary uses every helper.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs the `grassd` built for this test run with `args`.
pub fn grassd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_grassd"))
        .args(args)
        .output()
        .expect("run grassd")
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A path as the `&str` a command-line argument needs.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// A file under the repository's `fixtures/`.
pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures")
        .join(name)
}

/// Runs grassd expecting bad input: exit code 2, every one of `needles` in stderr, no panic.
pub fn assert_bad_input(args: &[&str], needles: &[&str]) {
    let o = grassd(args);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "args {args:?}\nstderr: {err}");
    for n in needles {
        assert!(err.contains(n), "stderr lacks {n:?}: {err}");
    }
    assert!(!err.contains("panicked"), "{err}");
}

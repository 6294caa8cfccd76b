//! Helpers for the end-to-end tests in `tests/tests/`: locating the real `poms-master` and
//! `poms-worker` binaries and running them with bounded waits.
//!
//! The binaries are built by `cargo test --workspace` (the master and worker packages
//! have integration tests of their own, which makes cargo build their executables) into
//! the same profile folder as this test executable.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Path of the workspace binary `name` next to the running test executable.
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test-exe>  →  target/<profile>/<name>
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("test executable lives in target/<profile>/deps");
    let path = profile_dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    assert!(
        path.exists(),
        "{} not found: run the tests with `cargo test --workspace --release` so cargo builds it",
        path.display()
    );
    path
}

/// A fresh, empty temporary folder unique to this test and process.
pub fn temp_dir(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("poms-{test}-{}", std::process::id()));
    if dir.exists() {
        std::fs::remove_dir_all(&dir).expect("clear old temp dir");
    }
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir
}

/// Runs `poms-master` with `args` to completion and returns its output, panicking with
/// its stderr if it fails.
pub fn master(args: &[&str]) -> Output {
    let output = Command::new(binary("poms-master"))
        .args(args)
        .output()
        .expect("poms-master starts");
    assert!(
        output.status.success(),
        "poms-master {args:?} failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

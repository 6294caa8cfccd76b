//! The API docs build without a warning: `cargo doc --no-deps --workspace` with
//! `RUSTDOCFLAGS="-D warnings"` (broken intra-doc links, unclosed HTML tags, bare URLs,
//! invalid code-block attributes, ... are errors), so the test command
//! `cargo test --release --workspace` fails when they do not.
//!
//! `cargo doc` checks the dependencies in the dev profile (`target/debug`) and writes
//! `target/doc`: it takes the dev profile's build lock, not the release one this test
//! was built under, so it runs while `cargo test --release` is running. It inherits
//! `CARGO_TARGET_DIR` and so shares the warm cache. Measured on 2 cores: 0.4 s when
//! nothing changed, ~15-25 s when a workspace crate changed (re-checked and
//! re-documented); cold (every dependency checked in the dev profile first) 6.3 min
//! with the machine's load average at 8, ~3 min of CPU.

use std::process::{Command, Stdio};
use std::sync::mpsc::{RecvTimeoutError, channel};
use std::time::{Duration, Instant};

use poms_tests::workspace_root;

/// A cold run checks every dependency in the dev profile first; 2 loaded cores.
const DOC_WAIT: Duration = Duration::from_secs(30 * 60);

#[test]
fn rustdoc_builds_without_warnings() {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    // `-D warnings` on top of whatever the caller passes to rustdoc. The encoded form
    // (which cargo prefers when set) would shadow RUSTDOCFLAGS, so it is folded in.
    let mut flags = std::env::var("RUSTDOCFLAGS").unwrap_or_default();
    if let Ok(encoded) = std::env::var("CARGO_ENCODED_RUSTDOCFLAGS") {
        for flag in encoded.split('\u{1f}').filter(|f| !f.is_empty()) {
            flags.push(' ');
            flags.push_str(flag);
        }
    }
    flags.push_str(" -D warnings");
    let started = Instant::now();
    let mut command = Command::new(&cargo);
    // The variables cargo sets for running this test are not the caller's: a build script
    // that tracks one (ring's tracks CARGO_MANIFEST_DIR) would be re-run, and everything
    // above it re-checked, each time `cargo doc` alternates between here and a shell.
    for (name, _) in std::env::vars_os() {
        let name = name.to_string_lossy();
        if ["CARGO_PKG_", "CARGO_MANIFEST_", "CARGO_BIN_"]
            .iter()
            .any(|prefix| name.starts_with(prefix))
            || [
                "CARGO_CRATE_NAME",
                "CARGO_PRIMARY_PACKAGE",
                "CARGO_TARGET_TMPDIR",
                "CARGO_RUSTC_CURRENT_DIR",
                "OUT_DIR",
            ]
            .contains(&name.as_ref())
        {
            command.env_remove(name.as_ref());
        }
    }
    let child = command
        .current_dir(workspace_root())
        // --locked: never rewrite Cargo.lock; --offline: `cargo test` has already fetched
        // every package the workspace needs, and tests only talk to 127.0.0.1.
        .args(["doc", "--no-deps", "--workspace", "--locked", "--offline"])
        .env("RUSTDOCFLAGS", flags.trim())
        .env_remove("CARGO_ENCODED_RUSTDOCFLAGS")
        .env("CARGO_TERM_COLOR", "never")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{} doc starts: {e}", cargo.to_string_lossy()));
    let pid = child.id();
    let (tx, rx) = channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    let output = match rx.recv_timeout(DOC_WAIT) {
        Ok(output) => output.expect("cargo doc's output"),
        Err(RecvTimeoutError::Timeout) => {
            let _ = Command::new("kill")
                .args(["-KILL", &pid.to_string()])
                .status();
            panic!("cargo doc did not finish within {DOC_WAIT:?}");
        }
        Err(RecvTimeoutError::Disconnected) => panic!("cargo doc's waiting thread died"),
    };
    let stderr = String::from_utf8_lossy(&output.stderr);
    // rustdoc's messages without cargo's progress lines (hundreds on a cold cache).
    let progress = [
        "Compiling ",
        "Checking ",
        "Documenting ",
        "Fresh ",
        "Blocking ",
        "Finished ",
        "Generated ",
        "Locking ",
        "Downloaded ",
    ];
    let messages: Vec<&str> = stderr
        .lines()
        .filter(|l| !progress.iter().any(|p| l.trim_start().starts_with(p)))
        .collect();
    let messages = messages.join("\n");
    assert!(
        output.status.success(),
        "`cargo doc --no-deps --workspace` with RUSTDOCFLAGS=\"-D warnings\" failed \
         ({}): fix the doc comments it names\n{messages}",
        output.status
    );
    // Warnings rustdoc does not turn into errors (none should be left) are failures too.
    let warnings: Vec<&str> = stderr
        .lines()
        .filter(|l| l.trim_start().starts_with("warning"))
        .collect();
    assert!(warnings.is_empty(), "cargo doc warned:\n{messages}");
    eprintln!("cargo doc: {:.1} s", started.elapsed().as_secs_f64());
}

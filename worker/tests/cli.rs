//! `poms-worker` rejects unusable settings before dialling anywhere.

use std::process::Command;

#[test]
fn a_bad_master_url_is_a_clear_error() {
    let output = Command::new(env!("CARGO_BIN_EXE_poms-worker"))
        .args(["--master", "not a url", "--threads", "1"])
        .output()
        .expect("poms-worker starts");
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("bad master address"), "{stderr}");
}

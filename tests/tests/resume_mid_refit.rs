//! `run` killed in the middle of an autoencoder refit and continued with `run --resume`
//! continues the refit from its snapshot (`refit.pb`), not from its first epoch, and ends
//! with the same files as an uninterrupted run.

use poms_proto::v1;
use poms_tests::{
    Process, assert_same_results, master, paper_schedule_poms_spec, temp_dir, wait_for_file,
};
use prost::Message;

/// 1,200 evaluations: the initial 400, one refit, two loops of 4 × 100. The `paper`
/// schedule's first refit holds rows out but its slope stays negative at lr 1e-5, so it
/// runs its 1,500 epochs: long enough to be killed in the middle.
fn spec() -> Vec<String> {
    paper_schedule_poms_spec("1200", "6", "1500")
}

fn run_args<'a>(spec: &'a [String], out: &'a str) -> Vec<&'a str> {
    let mut args = vec!["run"];
    args.extend(spec.iter().map(String::as_str));
    args.extend(["--threads", "2", "--out", out]);
    args
}

#[test]
fn a_run_killed_during_a_refit_continues_the_refit_and_ends_as_the_uninterrupted_run() {
    let dir = temp_dir("resume-mid-refit");
    let reference = dir.join("uninterrupted");
    let interrupted = dir.join("interrupted");
    let (reference_arg, interrupted_arg) = (
        reference.to_string_lossy().into_owned(),
        interrupted.to_string_lossy().into_owned(),
    );
    let spec = spec();
    master(&run_args(&spec, &reference_arg));
    assert!(
        finished_snapshot(&reference),
        "a finished run keeps the snapshot of its last refit, finished"
    );

    // A snapshot after every epoch, so that the first one appears at once.
    let mut run = Process::start_with_env(
        "poms-master",
        &run_args(&spec, &interrupted_arg),
        &[("POMS_REFIT_SNAPSHOT_SECS".into(), "0".into())],
        Some(&dir.join("interrupted.log")),
    );
    let snapshot_file = interrupted.join("refit.pb");
    wait_for_file(&snapshot_file);
    run.kill();
    let bytes = std::fs::read(&snapshot_file).expect("the snapshot outlives the kill");
    let snapshot = v1::RefitSnapshot::decode(bytes.as_slice()).expect("a whole snapshot");
    assert!(
        !snapshot.finished && snapshot.epochs < 1500,
        "killed in the middle of the refit, at epoch {} (finished: {})",
        snapshot.epochs,
        snapshot.finished
    );
    assert!(interrupted.join("checkpoint.pb").is_file());

    let resumed = master(&["run", "--resume", &interrupted_arg, "--threads", "2"]);
    let stderr = String::from_utf8_lossy(&resumed.stderr);
    assert!(
        stderr.contains("resuming the refit from its snapshot"),
        "{stderr}"
    );
    assert!(
        stderr.contains(&format!("epoch={}", snapshot.epochs)),
        "it continues at the snapshot's epoch: {stderr}"
    );
    // The resumed run reports the refit with all its epochs (its seconds count the
    // training before the kill too; timings are not asserted).
    let stdout = String::from_utf8_lossy(&resumed.stdout);
    assert!(
        stdout.contains("refit for loop 1 on ") && stdout.contains(" policies: 1500 epochs in "),
        "{stdout}"
    );
    assert_same_results(&reference, &interrupted);
    assert!(
        finished_snapshot(&interrupted),
        "the snapshot left is of a finished refit"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Whether `dir/refit.pb` is a whole snapshot of a refit that ran to its end.
fn finished_snapshot(dir: &std::path::Path) -> bool {
    std::fs::read(dir.join("refit.pb"))
        .ok()
        .and_then(|bytes| v1::RefitSnapshot::decode(bytes.as_slice()).ok())
        .is_some_and(|snapshot| snapshot.finished)
}

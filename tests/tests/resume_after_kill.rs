//! `run` killed with SIGKILL in the middle of a loop and continued with `run --resume`
//! ends with the same files as an uninterrupted run of the same seed, and its continued
//! log replays to them with every evaluation in it exactly once.

use poms_tests::{
    Process, assert_same_results, master, master_output, replay_stdout, temp_dir,
    wait_for_file_lines,
};

/// PoMS with a small autoencoder: the resumed run must restore trained weights, three
/// random streams and the archive to match.
fn spec() -> Vec<&'static str> {
    vec![
        "--env",
        "striker2d",
        "--algo",
        "poms",
        "--evals",
        "4000",
        "--seed",
        "4",
        "--initial-population",
        "500",
        "--batch-size",
        "100",
        "--iterations-per-loop",
        "5",
        "--hidden-size",
        "16",
        "--latent-size",
        "4",
        "--ae-max-epochs",
        "5",
    ]
}

#[test]
fn a_killed_run_resumes_to_the_uninterrupted_result() {
    let dir = temp_dir("resume-after-kill");
    let reference = dir.join("uninterrupted");
    let interrupted = dir.join("interrupted");
    let (reference_arg, interrupted_arg) = (
        reference.to_string_lossy().into_owned(),
        interrupted.to_string_lossy().into_owned(),
    );

    let mut args = vec!["run"];
    args.extend(spec());
    args.extend(["--threads", "2", "--out", &reference_arg]);
    master(&args);
    assert!(
        reference.join("checkpoint.pb").is_file(),
        "a finished run keeps its last checkpoint, to be carried on from"
    );

    let mut args = vec!["run"];
    args.extend(spec());
    args.extend(["--threads", "1", "--out", &interrupted_arg]);
    let mut run = Process::start("poms-master", &args, Some(&dir.join("interrupted.log")));
    run.wait_for_line("checkpoint: loop 2 done");
    // Loop 2 ends at iteration 15 (5 of the initial population, 5 per loop): kill once
    // loop 3 has finished an iteration, so the files hold more than the checkpoint.
    let coverage = interrupted.join("coverage.csv");
    wait_for_file_lines(&coverage, 1 + 16);
    run.kill();
    let rows_at_kill = std::fs::read_to_string(&coverage)
        .expect("coverage")
        .lines()
        .count()
        - 1;
    assert!(
        (16..20).contains(&rows_at_kill),
        "killed in the middle of loop 3, at {rows_at_kill} rows"
    );
    assert!(interrupted.join("checkpoint.pb").is_file());
    assert!(
        !interrupted.join("archive.csv").exists(),
        "killed before the end"
    );

    // Spec flags make no sense with --resume.
    let refused = master_output(&["run", "--resume", &interrupted_arg, "--seed", "5"]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("drop the spec flags"));

    let resumed = master(&["run", "--resume", &interrupted_arg, "--threads", "2"]);
    let stdout = String::from_utf8_lossy(&resumed.stdout);
    assert!(stdout.contains("resuming"), "{stdout}");
    assert!(stdout.contains("done: 4000 evaluations"), "{stdout}");
    assert_same_results(&reference, &interrupted);

    // The continued log rebuilds the same files, every evaluation id once, in order.
    let report = replay_stdout(&interrupted.join("log.mcap"), &dir.join("replayed"));
    assert!(
        report.contains("log complete: 4000 evaluations"),
        "{report}"
    );

    // A finished run has nothing left to resume.
    let again = master_output(&["run", "--resume", &interrupted_arg]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("nothing to resume"));
    std::fs::remove_dir_all(&dir).ok();
}

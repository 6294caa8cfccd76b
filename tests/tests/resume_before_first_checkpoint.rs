//! A run killed during its initial population, before any checkpoint exists, resumes by
//! starting over and ends with the same files as an uninterrupted run.

use poms_tests::{Process, assert_same_results, master, temp_dir, wait_for_file_lines};

fn spec() -> Vec<&'static str> {
    vec![
        "--env",
        "striker2d",
        "--algo",
        "mape-iso",
        "--evals",
        "2500",
        "--seed",
        "9",
        "--initial-population",
        "2000",
        "--batch-size",
        "100",
    ]
}

#[test]
fn a_run_killed_before_its_first_checkpoint_starts_over_to_the_same_result() {
    let dir = temp_dir("resume-before-checkpoint");
    let (reference, interrupted) = (dir.join("uninterrupted"), dir.join("interrupted"));
    let mut args = vec!["run"];
    args.extend(spec());
    args.extend([
        "--threads",
        "2",
        "--out",
        reference.to_str().expect("utf-8"),
    ]);
    master(&args);

    let mut args = vec!["run"];
    args.extend(spec());
    args.extend([
        "--threads",
        "1",
        "--out",
        interrupted.to_str().expect("utf-8"),
    ]);
    let mut run = Process::start("poms-master", &args, None);
    // Two iterations of the 20-iteration initial population are on disk.
    wait_for_file_lines(&interrupted.join("coverage.csv"), 1 + 2);
    run.kill();
    assert!(
        !interrupted.join("checkpoint.pb").exists(),
        "killed too late"
    );

    let resumed = master(&["run", "--resume", interrupted.to_str().expect("utf-8")]);
    let stdout = String::from_utf8_lossy(&resumed.stdout);
    assert!(stdout.contains("starts over"), "{stdout}");
    assert_same_results(&reference, &interrupted);
    std::fs::remove_dir_all(&dir).ok();
}

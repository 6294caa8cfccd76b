//! A finished run carried on to a larger budget with `run --resume DIR --evals N` ends with
//! the files of a run started with that budget, its log replays to them, and a budget
//! that would throw results away is refused with the folder left as it was.

use poms_tests::{
    RUN_FILES, assert_same_results, master, master_output, poms_spec, replay_stdout, temp_dir,
};

/// PoMS, loops of 4 × 100 after the initial 400: 1,450 ends on a short batch of 50 in
/// loop 3, whose refit the finished run kept; 2,000 ends loop 4.
fn spec(evals: &str) -> Vec<String> {
    poms_spec(
        evals,
        "3",
        &[
            "--hidden-size",
            "16",
            "--latent-size",
            "4",
            "--ae-max-epochs",
            "20",
        ],
    )
}

fn run(spec: &[String], out: &str) {
    let mut args = vec!["run"];
    args.extend(spec.iter().map(String::as_str));
    args.extend(["--threads", "2", "--out", out]);
    master(&args);
}

#[test]
fn a_finished_run_carried_on_ends_as_a_run_of_the_larger_budget() {
    let dir = temp_dir("budget-carried-on");
    let (carried, reference) = (dir.join("carried"), dir.join("reference"));
    let carried_arg = carried.to_string_lossy().into_owned();
    run(&spec("1450"), &carried_arg);
    run(&spec("2000"), &reference.to_string_lossy());
    let before: Vec<Vec<u8>> = RUN_FILES
        .iter()
        .map(|file| std::fs::read(carried.join(file)).expect("a finished run's file"))
        .collect();

    let smaller = master_output(&["run", "--resume", &carried_arg, "--evals", "1400"]);
    assert!(!smaller.status.success());
    let stderr = String::from_utf8_lossy(&smaller.stderr);
    assert!(
        stderr.contains("evals 1400") && stderr.contains("1450"),
        "{stderr}"
    );
    let unchanged: Vec<Vec<u8>> = RUN_FILES
        .iter()
        .map(|file| std::fs::read(carried.join(file)).expect("still there"))
        .collect();
    assert!(before == unchanged, "a refused budget changed the folder");

    let carried_on = master(&[
        "run",
        "--resume",
        &carried_arg,
        "--evals",
        "2000",
        "--threads",
        "2",
    ]);
    let stdout = String::from_utf8_lossy(&carried_on.stdout);
    assert!(
        stdout.contains("budget 1450 -> 2000 evaluations, going on from the checkpoint at 1200"),
        "{stdout}"
    );
    assert!(stdout.contains("done: 2000 evaluations"), "{stdout}");
    let stderr = String::from_utf8_lossy(&carried_on.stderr);
    assert!(
        stderr.contains("the refit had finished before the run stopped"),
        "loop 3's refit is taken from the kept snapshot, not trained again: {stderr}"
    );
    assert_same_results(&reference, &carried);

    let report = replay_stdout(&carried.join("log.mcap"), &dir.join("replayed"));
    assert!(
        report.contains("log complete: 2000 evaluations"),
        "{report}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

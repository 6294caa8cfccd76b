//! A refused command prints one `error:` line that names what is wrong and says each cause
//! once (our errors carry their cause in their message and as their source).

use poms_tests::{master_output, run_with_env, temp_dir};

fn stderr_of(output: &std::process::Output) -> String {
    assert!(!output.status.success(), "accepted");
    String::from_utf8_lossy(&output.stderr).into_owned()
}

#[test]
fn resuming_a_folder_that_never_held_a_run_says_so() {
    let dir = temp_dir("error-lines-empty");
    let dir_arg = dir.to_string_lossy().into_owned();
    for args in [
        vec!["run", "--resume", &dir_arg],
        vec!["run", "--resume", &dir_arg, "--evals", "500"],
    ] {
        let stderr = stderr_of(&master_output(&args));
        assert!(
            stderr.contains("holds no run (it has no spec.toml)"),
            "{stderr}"
        );
        assert!(!stderr.contains("os error"), "{stderr}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_unreadable_spec_names_the_file_and_its_cause_once() {
    let dir = temp_dir("error-lines-unreadable");
    // A folder where the file should be: reading it fails with EISDIR.
    std::fs::create_dir(dir.join("spec.toml")).expect("mkdir");
    let dir_arg = dir.to_string_lossy().into_owned();
    let stderr = stderr_of(&master_output(&["run", "--resume", &dir_arg]));
    assert!(stderr.contains("spec.toml: "), "{stderr}");
    assert_eq!(stderr.matches("os error").count(), 1, "{stderr}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_worker_given_a_bad_address_says_the_cause_once() {
    let output = run_with_env("poms-worker", &["--master", "http://[::1"], &[]);
    let stderr = stderr_of(&output);
    let line = stderr
        .lines()
        .find(|line| line.starts_with("error: "))
        .unwrap_or_else(|| panic!("no error line: {stderr}"));
    assert!(line.contains("bad master address"), "{line}");
    assert_eq!(line.matches("invalid URI").count(), 1, "{line}");
}

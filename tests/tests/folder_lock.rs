//! A results folder belongs to one process at a time: while a run writes it, `--resume` and
//! `--overwrite` on it are refused and change nothing; once its holder is killed (the OS
//! drops the lock), the run resumes.

use poms_tests::{Process, master, master_output, temp_dir};

#[test]
fn a_folder_in_use_is_refused_until_its_holder_dies() {
    let dir = temp_dir("folder-lock");
    let out = dir.join("run");
    let out_arg = out.to_string_lossy().into_owned();
    let spec = [
        "--env",
        "striker2d",
        "--algo",
        "mape-iso",
        "--evals",
        "20000",
        "--seed",
        "2",
        "--initial-population",
        "500",
        "--batch-size",
        "100",
        "--iterations-per-loop",
        "10",
    ];
    let mut args = vec!["run"];
    args.extend(spec);
    args.extend(["--threads", "1", "--out", &out_arg]);
    let mut run = Process::start("poms-master", &args, None);
    run.wait_for_line("checkpoint: loop 0 done");

    let resume = master_output(&["run", "--resume", &out_arg]);
    assert!(!resume.status.success());
    assert!(
        String::from_utf8_lossy(&resume.stderr).contains("in use by another poms-master"),
        "{}",
        String::from_utf8_lossy(&resume.stderr)
    );
    let mut args = vec!["run"];
    args.extend(spec);
    args.extend(["--out", &out_arg, "--overwrite"]);
    let overwrite = master_output(&args);
    assert!(!overwrite.status.success());
    assert!(String::from_utf8_lossy(&overwrite.stderr).contains("in use"));
    assert!(
        out.join("checkpoint.pb").is_file() && out.join("log.mcap").is_file(),
        "the refused commands removed files"
    );

    run.kill();
    let resumed = master(&["run", "--resume", &out_arg, "--threads", "2"]);
    assert!(String::from_utf8_lossy(&resumed.stdout).contains("done: 20000 evaluations"));
    std::fs::remove_dir_all(&dir).ok();
}

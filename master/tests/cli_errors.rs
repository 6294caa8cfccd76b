//! `poms-master run` rejects bad input with a message that names the problem, and leaves
//! nothing behind.

use std::process::Command;

fn run(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_poms-master"))
        .arg("run")
        .args(args)
        .output()
        .expect("poms-master starts");
    let text = String::from_utf8_lossy(&out.stderr).into_owned()
        + &String::from_utf8_lossy(&out.stdout);
    (out.status.success(), text)
}

#[test]
fn unknown_env_and_algo_list_the_choices() {
    let (ok, text) = run(&["--env", "moon-lander", "--evals", "10"]);
    assert!(!ok);
    assert!(text.contains("unknown environment `moon-lander`"), "{text}");
    assert!(text.contains("striker2d"), "{text}");
    let (ok, text) = run(&["--algo", "hill-climb", "--evals", "10"]);
    assert!(!ok);
    assert!(text.contains("mape-iso"), "{text}");
}

#[test]
fn nonsense_numbers_name_the_field_and_write_nothing() {
    let dir = std::env::temp_dir().join(format!("poms-cli-errors-{}", std::process::id()));
    let out = dir.to_string_lossy().into_owned();
    for (args, field) in [
        (vec!["--evals", "0"], "evals"),
        (vec!["--evals", "10", "--sigma", "-0.5"], "sigma"),
        (vec!["--evals", "10", "--sigma", "NaN"], "sigma"),
        (vec!["--evals", "10", "--batch-size", "0"], "batch_size"),
    ] {
        let mut all = args.clone();
        all.extend(["--out", &out]);
        let (ok, text) = run(&all);
        assert!(!ok, "{args:?} accepted");
        assert!(text.contains(&format!("invalid `{field}`")), "{args:?}: {text}");
        assert!(!dir.exists(), "{args:?} created the results folder");
    }
}

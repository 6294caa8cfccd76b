//! A client that submits hostile specs (sizes far past any bound, a hidden layer of four
//! billion units, NaN and infinite floats, unknown fields, a 10 MB TOML string, deep
//! nesting, an experiment larger than the master's --max-memory) is refused with
//! INVALID_ARGUMENT or RESOURCE_EXHAUSTED every time, before any folder is created, while
//! the master keeps serving; a good small experiment then runs to the end.

use poms_tests::{Server, master, master_output, submit, temp_dir, watch};

const GOOD: &str = poms_tests::SMALL_SPEC;

const INVALID: &str = "invalid argument";
const EXHAUSTED: &str = "resource has been exhausted";

/// `GOOD` with the line starting `key =` replaced by `line`, or `line` appended.
fn with(key: &str, line: &str) -> String {
    let mut found = false;
    let mut text: String = GOOD
        .lines()
        .map(|l| {
            if l.starts_with(&format!("{key} =")) {
                found = true;
                format!("{line}\n")
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    if !found {
        text.push_str(line);
        text.push('\n');
    }
    text
}

#[test]
fn hostile_specs_are_refused_and_the_master_serves_on() {
    let dir = temp_dir("hostile-specs");
    let server = Server::start(&dir, "127.0.0.1:0", &["--max-memory", "1GiB"]);
    let huge_string = format!("env = \"{}\"\n", "x".repeat(10 << 20));
    let deep = format!("env = {}{}\n", "[".repeat(30_000), "]".repeat(30_000));
    let poms = |line: &str| format!("{}[manifold]\n{line}\n", with("algo", "algo = \"poms\""));
    let walker = with("env", "env = \"bipedal-walker\"");
    let cases: Vec<(String, &str, &str)> = vec![
        (
            poms("hidden_size = 200000"),
            INVALID,
            "manifold.hidden_size",
        ),
        (
            poms("hidden_size = 4000000000"),
            INVALID,
            "manifold.hidden_size",
        ),
        (poms("hidden_size = 1e30"), INVALID, "hidden_size"),
        (poms("hidden_size = -1"), INVALID, "hidden_size"),
        (
            poms("latent_size = 18446744073709551615"),
            INVALID,
            "manifold.latent_size",
        ),
        (
            poms("max_epochs = 18446744073709551615"),
            INVALID,
            "manifold.max_epochs",
        ),
        (
            poms("batch_size = 18446744073709551615"),
            INVALID,
            "manifold.batch_size",
        ),
        (
            poms("stop_window = 18446744073709551615"),
            INVALID,
            "manifold.stop_window",
        ),
        (
            poms("learning_rate = inf"),
            INVALID,
            "manifold.learning_rate",
        ),
        (poms("sigma_theta = nan"), INVALID, "manifold.sigma_theta"),
        (poms("stop_slope = -inf"), INVALID, "manifold.stop_slope"),
        (poms("hiden_size = 100"), INVALID, "unknown field"),
        (with("sigma", "sigma = nan"), INVALID, "sigma"),
        (with("sigma", "sigma = inf"), INVALID, "sigma"),
        (
            with("evals", "evals = 18446744073709551615"),
            INVALID,
            "evals",
        ),
        (with("evals", "evals = 1e30"), INVALID, "evals"),
        (
            with(
                "initial_population",
                "initial_population = 18446744073709551615",
            ),
            INVALID,
            "initial_population",
        ),
        (
            with(
                "iterations_per_loop",
                "iterations_per_loop = 18446744073709551615",
            ),
            INVALID,
            "iterations_per_loop",
        ),
        (
            with("batch_size", "batch_size = 18446744073709551615"),
            INVALID,
            "batch_size",
        ),
        (with("sigmaa", "sigmaa = 0.1"), INVALID, "unknown field"),
        (huge_string, INVALID, "more than the 65536"),
        (deep, INVALID, "invalid spec"),
        // Within every bound, but over this master's 1 GiB: a 4096-wide autoencoder on
        // Bipedal-Walker's 50,000 cells, and batches of 100,000 policies in flight.
        (
            format!(
                "{}[manifold]\nhidden_size = 4096\n",
                walker.replace("mape-iso", "poms")
            ),
            EXHAUSTED,
            "--max-memory of 1.00 GiB",
        ),
        (
            walker.replace("batch_size = 50", "batch_size = 100000"),
            EXHAUSTED,
            "batches in flight",
        ),
    ];
    for (index, (spec, code, needle)) in cases.iter().enumerate() {
        let path = dir.join(format!("spec{index}.toml"));
        std::fs::write(&path, spec).expect("write spec");
        let path_arg = path.to_string_lossy().into_owned();
        let output = master_output(&["submit", "--master", &server.url, "--spec-file", &path_arg]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "case {index} ({needle}) accepted");
        assert!(stderr.contains(code), "case {index}: not {code}: {stderr}");
        assert!(
            stderr.contains(needle),
            "case {index}: no `{needle}`: {stderr}"
        );
        assert!(
            stderr.len() < 10_000,
            "case {index}: a {} byte error",
            stderr.len()
        );
        // Still serving after every one.
        master(&["health", "--master", &server.url, "--timeout-secs", "10"]);
    }
    let listing = master(&["list", "--master", &server.url]);
    assert_eq!(
        String::from_utf8_lossy(&listing.stdout).trim(),
        "no experiments"
    );
    let created = std::fs::read_dir(&server.results).map_or(0, |d| d.count());
    assert_eq!(created, 0, "a refused spec left a results folder");

    let mut workers = server.connected_workers(&dir, 1);
    let id = submit(&server.url, "1000", "2", &[]);
    let (done, last) = watch(&server.url, &id, &[]);
    assert!(done, "the good experiment did not finish: {last}");
    assert!(server.results.join(&id).join("archive.csv").is_file());
    let (stopped, _) = workers.remove(0).terminate();
    assert!(stopped);
    std::fs::remove_dir_all(&dir).ok();
}

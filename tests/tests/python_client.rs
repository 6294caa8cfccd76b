//! The Python client of `clients/python` against a real master: stubs generated from the
//! protos with grpcio-tools, a typed spec submitted with only four fields set, a progress
//! line per update, and the archive read into numpy matching the master's archive export.
//! The virtual environment is made once under the target directory (pip needs its
//! registry the first time) and reused.

use std::path::{Path, PathBuf};
use std::process::Command;

use poms_tests::{Server, binary, temp_dir, workspace_root};

/// `python3` of a virtual environment with `requirements.txt` installed, made on first use.
fn python() -> PathBuf {
    let target = binary("poms-master")
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>/poms-master")
        .to_owned();
    let venv = target.join("python-client-venv");
    let python = venv.join("bin").join("python");
    let ready = |python: &Path| {
        Command::new(python)
            .args(["-c", "import grpc, grpc_tools, numpy"])
            .status()
            .is_ok_and(|s| s.success())
    };
    if !ready(&python) {
        let made = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .status()
            .expect("python3 runs (install Python 3.10 or later)");
        assert!(made.success(), "python3 -m venv {}", venv.display());
        let requirements = workspace_root().join("clients/python/requirements.txt");
        let installed = Command::new(&python)
            .args(["-m", "pip", "install", "--quiet", "-r"])
            .arg(&requirements)
            .status()
            .expect("pip runs");
        assert!(
            installed.success(),
            "pip install -r {}",
            requirements.display()
        );
        assert!(
            ready(&python),
            "the venv imports grpc, grpc_tools and numpy"
        );
    }
    python
}

fn run_python(python: &Path, args: &[&str]) -> String {
    let output = Command::new(python)
        .args(args)
        .current_dir(workspace_root().join("clients/python"))
        .output()
        .expect("python runs");
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        output.status.success(),
        "python {args:?} failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    stdout
}

#[test]
fn the_python_example_submits_watches_and_downloads_the_archive() {
    let python = python();
    run_python(&python, &["generate.py"]);

    let dir = temp_dir("python-client");
    let server = Server::start(&dir, "127.0.0.1:0", &[]);
    let mut worker = server.worker(&dir, "py-w0", &[]);
    worker.wait_for_line("connected to");
    let address = server.url.trim_start_matches("http://").to_owned();

    let defaults = run_python(
        &python,
        &[
            "example.py",
            "--master",
            &address,
            "--env",
            "ENV_BIPEDAL_KICKER",
            "--algo",
            "ALGO_POMS",
            "--show-defaults",
        ],
    );
    assert!(
        defaults.contains("latent_size: 100") && defaults.contains("evals: 1000000"),
        "the master's defaults for Bipedal-Kicker PoMS: {defaults}"
    );

    let saved = dir.join("archive.npz");
    let saved_arg = saved.to_string_lossy().into_owned();
    let out = run_python(
        &python,
        &[
            "example.py",
            "--master",
            &address,
            "--evals",
            "1500",
            "--initial-population",
            "500",
            "--save",
            &saved_arg,
        ],
    );
    let id = out
        .lines()
        .find_map(|l| l.strip_prefix("submitted "))
        .expect("a submitted line")
        .trim()
        .to_owned();
    assert!(
        out.contains("EXPERIMENT_STATE_DONE 1500/1500 evals"),
        "progress lines to the end: {out}"
    );
    let elites: usize = out
        .lines()
        .find_map(|l| l.strip_prefix("archive: "))
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .expect("an archive line");
    let exported = std::fs::read_to_string(server.results.join(&id).join("archive.csv"))
        .expect("the master's archive export");
    assert_eq!(
        elites,
        exported.lines().count() - 1,
        "numpy holds every elite of the export: {out}"
    );
    assert!(elites > 0 && saved.exists());
    let (clean, lines) = worker.terminate();
    assert!(clean, "{lines:?}");
}

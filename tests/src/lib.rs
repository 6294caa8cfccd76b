//! Helpers for the end-to-end tests in `tests/tests/`: the real `poms-master` and
//! `poms-worker` binaries started as processes on 127.0.0.1, readiness read from their
//! stdout (never a sleep), every wait bounded.
//!
//! The binaries are built by `cargo test --workspace` (the master and worker packages
//! have integration tests of their own, which makes cargo build their executables) into
//! the same profile folder as this test executable.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Output, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

/// The longest any single wait in these tests may take.
pub const WAIT: Duration = Duration::from_secs(120);

/// Path of the workspace binary `name` next to the running test executable.
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test-exe>  →  target/<profile>/<name>
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("test executable lives in target/<profile>/deps");
    let path = profile_dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    assert!(
        path.exists(),
        "{} not found: run the tests with `cargo test --workspace --release` so cargo builds it",
        path.display()
    );
    path
}

/// A fresh, empty temporary folder unique to this test and process.
pub fn temp_dir(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("poms-{test}-{}", std::process::id()));
    if dir.exists() {
        std::fs::remove_dir_all(&dir).expect("clear old temp dir");
    }
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir
}

/// Runs `poms-master` with `args` to completion and returns its output, panicking with
/// its stderr if it fails.
pub fn master(args: &[&str]) -> Output {
    let output = master_output(args);
    assert!(
        output.status.success(),
        "poms-master {args:?} failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

/// Runs `poms-master` with `args` to completion, success or not.
pub fn master_output(args: &[&str]) -> Output {
    Command::new(binary("poms-master"))
        .args(args)
        .output()
        .expect("poms-master starts")
}

/// Runs workspace binary `name` with `args` and extra environment `env` to completion,
/// success or not.
pub fn run_with_env(name: &str, args: &[&str], env: &[(String, String)]) -> Output {
    Command::new(binary(name))
        .args(args)
        .envs(env.iter().map(|(k, v)| (k, v)))
        .output()
        .unwrap_or_else(|e| panic!("{name} starts: {e}"))
}

/// The workspace's root folder (where `Cargo.toml`, `docker-compose.yml` and `deploy/` are).
/// Read from the `CARGO_MANIFEST_DIR` that `cargo test` sets when it runs a test, not the
/// one compiled into this library: a shared target directory may hold this library built
/// from a clone at another path, and cargo does not rebuild it for a move.
pub fn workspace_root() -> PathBuf {
    let manifest_dir = std::env::var_os("CARGO_MANIFEST_DIR")
        .map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from);
    manifest_dir
        .parent()
        .expect("tests/ lives in the workspace root")
        .to_owned()
}

/// The user docs' pages, relative to the workspace root: `README.md`, then `docs/*.md` in
/// name order.
pub fn docs_pages(root: &Path) -> Vec<PathBuf> {
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .expect("docs/ is readable")
        .map(|entry| entry.expect("docs/ entry").path())
        .filter(|path| path.extension().is_some_and(|e| e == "md") && path.is_file())
        .map(|path| Path::new("docs").join(path.file_name().expect("a file name")))
        .collect();
    docs.sort();
    docs.insert(0, PathBuf::from("README.md"));
    docs
}

/// A port on 127.0.0.1 that was free a moment ago (bound, then released).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("bind an ephemeral port")
        .port()
}

/// The `NAME=value` lines of an env file (`#` comments and blank lines skipped), as
/// docker-compose's `env_file` reads them.
pub fn read_env_file(path: &Path) -> Vec<(String, String)> {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let (name, value) = l
                .split_once('=')
                .unwrap_or_else(|| panic!("{}: `{l}` is not NAME=value", path.display()));
            (name.trim().to_owned(), value.to_owned())
        })
        .collect()
}

/// A child process whose stdout lines arrive on a channel; killed when dropped.
#[derive(Debug)]
pub struct Process {
    child: Child,
    lines: Receiver<String>,
    seen: Vec<String>,
}

impl Process {
    /// Starts `binary` with `args`, stdout piped and stderr to `log` (if given).
    pub fn start(binary_name: &str, args: &[&str], log: Option<&Path>) -> Self {
        Self::start_with_env(binary_name, args, &[], log)
    }

    /// [`Process::start`] with extra environment variables `env` (name, value).
    pub fn start_with_env(
        binary_name: &str,
        args: &[&str],
        env: &[(String, String)],
        log: Option<&Path>,
    ) -> Self {
        let stderr = match log {
            Some(path) => Stdio::from(std::fs::File::create(path).expect("log file")),
            None => Stdio::null(),
        };
        let mut child = Command::new(binary(binary_name))
            .args(args)
            .envs(env.iter().map(|(k, v)| (k, v)))
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .expect("process starts");
        let stdout: ChildStdout = child.stdout.take().expect("piped stdout");
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Self {
            child,
            lines,
            seen: Vec::new(),
        }
    }

    /// Waits (at most [`WAIT`]) for a stdout line containing `needle` and returns it.
    pub fn wait_for_line(&mut self, needle: &str) -> String {
        let deadline = Instant::now() + WAIT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    if line.contains(needle) {
                        return line;
                    }
                }
                Err(RecvTimeoutError::Timeout) => {
                    panic!(
                        "no line with `{needle}` within {WAIT:?}; saw {:?}",
                        self.seen
                    )
                }
                Err(RecvTimeoutError::Disconnected) => {
                    panic!(
                        "process exited before printing `{needle}`; saw {:?}",
                        self.seen
                    )
                }
            }
        }
    }

    /// The process id.
    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// SIGKILL, no clean-up.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// SIGTERM, then waits (bounded) for the exit and returns every stdout line printed.
    pub fn terminate(mut self) -> (bool, Vec<String>) {
        let status = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .expect("kill runs");
        assert!(status.success(), "kill -TERM failed");
        self.wait_exit()
    }

    /// Waits (bounded) for the process to exit by itself; returns success and all lines.
    pub fn wait_exit(&mut self) -> (bool, Vec<String>) {
        let deadline = Instant::now() + WAIT;
        loop {
            if let Some(status) = self.child.try_wait().expect("wait") {
                let rest: Vec<String> = self.lines.try_iter().collect();
                let mut lines = std::mem::take(&mut self.seen);
                lines.extend(rest);
                // Drain what the reader thread still holds.
                while let Ok(line) = self.lines.recv_timeout(Duration::from_millis(200)) {
                    lines.push(line);
                }
                return (status.success(), lines);
            }
            assert!(
                Instant::now() < deadline,
                "process did not exit within {WAIT:?}"
            );
            // Bounded poll of the exit status; not a readiness wait.
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Waits (at most [`WAIT`]) until the text file at `path` has at least `lines` lines:
/// readiness for runs that report progress in a file rather than on stdout.
pub fn wait_for_file_lines(path: &Path, lines: usize) {
    let deadline = Instant::now() + WAIT;
    loop {
        let now = std::fs::read_to_string(path)
            .map(|text| text.lines().count())
            .unwrap_or(0);
        if now >= lines {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "{} had {now} lines, not {lines}, within {WAIT:?}",
            path.display()
        );
        // Bounded poll of a file the process appends to; not a fixed wait.
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Waits (bounded by [`WAIT`]) until a file exists at `path`.
pub fn wait_for_file(path: &Path) {
    let deadline = Instant::now() + WAIT;
    while !path.is_file() {
        assert!(
            Instant::now() < deadline,
            "{} did not appear within {WAIT:?}",
            path.display()
        );
        // Bounded poll of a file the process writes; not a fixed wait.
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Waits (bounded by [`WAIT`]) until the file at `path` contains `needle`.
pub fn wait_for_file_text(path: &Path, needle: &str) {
    let deadline = Instant::now() + WAIT;
    while !std::fs::read_to_string(path).is_ok_and(|text| text.contains(needle)) {
        assert!(
            Instant::now() < deadline,
            "{} did not show `{needle}` within {WAIT:?}",
            path.display()
        );
        // Bounded poll of a file the process appends to; not a fixed wait.
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A `poms-master serve` on 127.0.0.1 with a free port.
#[derive(Debug)]
pub struct Server {
    /// The process.
    pub process: Process,
    /// `http://127.0.0.1:PORT`.
    pub url: String,
    /// Its results root.
    pub results: PathBuf,
}

impl Server {
    /// Starts `serve --listen LISTEN --results DIR/results EXTRA...` and waits until it
    /// prints its address.
    pub fn start(dir: &Path, listen: &str, extra: &[&str]) -> Self {
        Self::start_with_env(dir, listen, extra, &[])
    }

    /// [`Server::start`] with extra environment variables `env` (name, value).
    pub fn start_with_env(
        dir: &Path,
        listen: &str,
        extra: &[&str],
        env: &[(String, String)],
    ) -> Self {
        let results = dir.join("results");
        let results_arg = results.to_string_lossy().into_owned();
        let mut args = vec!["serve", "--listen", listen, "--results", &results_arg];
        args.extend_from_slice(extra);
        let mut process =
            Process::start_with_env("poms-master", &args, env, Some(&dir.join("master.log")));
        let line = process.wait_for_line("listening on");
        let address = line.rsplit(' ').next().expect("address").to_owned();
        Self {
            process,
            url: format!("http://{address}"),
            results,
        }
    }

    /// Starts `count` workers `w0`, `w1`, … for this master and waits until each is
    /// connected.
    pub fn connected_workers(&self, dir: &Path, count: usize) -> Vec<Process> {
        let mut workers: Vec<Process> = (0..count)
            .map(|i| self.worker(dir, &format!("w{i}"), &[]))
            .collect();
        for worker in &mut workers {
            worker.wait_for_line("connected to");
        }
        workers
    }

    /// Starts a worker for this master (`--threads 1`) and returns it (not yet waited on).
    pub fn worker(&self, dir: &Path, name: &str, extra: &[&str]) -> Process {
        start_worker(dir, &self.url, name, extra)
    }
}

/// Starts `poms-worker --master URL --id NAME --threads 1 EXTRA...`.
pub fn start_worker(dir: &Path, url: &str, name: &str, extra: &[&str]) -> Process {
    let mut args = vec!["--master", url, "--id", name, "--threads", "1"];
    args.extend_from_slice(extra);
    Process::start("poms-worker", &args, Some(&dir.join(format!("{name}.log"))))
}

/// The spec flags every distributed test uses: small, with several loops.
pub fn small_spec(evals: &str, seed: &str) -> Vec<String> {
    [
        "--env",
        "striker2d",
        "--algo",
        "mape-iso",
        "--evals",
        evals,
        "--seed",
        seed,
        "--initial-population",
        "400",
        "--batch-size",
        "100",
        "--iterations-per-loop",
        "4",
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect()
}

/// [`small_spec`] with PoMS in place of MAPE-Iso, then `extra` (the refit tests' flags).
pub fn poms_spec(evals: &str, seed: &str, extra: &[&str]) -> Vec<String> {
    small_spec(evals, seed)
        .into_iter()
        .map(|arg| {
            if arg == "mape-iso" {
                "poms".to_owned()
            } else {
                arg
            }
        })
        .chain(extra.iter().map(|s| (*s).to_owned()))
        .collect()
}

/// [`poms_spec`] with a small autoencoder (16 hidden units, 4 latent dimensions) at the
/// `paper` schedule, its refits capped at `max_epochs`.
pub fn paper_schedule_poms_spec(evals: &str, seed: &str, max_epochs: &str) -> Vec<String> {
    poms_spec(
        evals,
        seed,
        &[
            "--hidden-size",
            "16",
            "--latent-size",
            "4",
            "--ae-schedule",
            "paper",
            "--ae-max-epochs",
            max_epochs,
        ],
    )
}

/// PoMS with a first refit long enough to be interrupted or to outlast a snapshot: the
/// authors' schedule runs its every epoch (nothing held out), up to 3,000.
pub fn poms_long_first_refit_spec() -> Vec<String> {
    poms_spec(
        "1200",
        "4",
        &["--ae-schedule", "authors", "--ae-max-epochs", "3000"],
    )
}

/// `submit` of `spec` (flags) to `url`; returns the experiment id.
pub fn submit_spec(url: &str, spec: &[String]) -> String {
    let mut args = vec!["submit", "--master", url];
    args.extend(spec.iter().map(String::as_str));
    String::from_utf8_lossy(&master(&args).stdout)
        .trim()
        .to_owned()
}

/// The plain files every finished run leaves in its results folder.
pub const RUN_FILES: [&str; 4] = [
    "coverage.csv",
    "archive.csv",
    "archive_params.f32",
    "spec.toml",
];

/// `poms-master replay LOG --out OUT`'s standard output (the replay must succeed).
pub fn replay_stdout(log: &Path, out: &Path) -> String {
    let replayed = master(&[
        "replay",
        &log.to_string_lossy(),
        "--out",
        &out.to_string_lossy(),
    ]);
    String::from_utf8_lossy(&replayed.stdout).into_owned()
}

/// Asserts two results folders hold byte-identical run outputs.
pub fn assert_same_results(a: &Path, b: &Path) {
    for file in RUN_FILES {
        let left = std::fs::read(a.join(file))
            .unwrap_or_else(|e| panic!("{}: {e}", a.join(file).display()));
        let right = std::fs::read(b.join(file))
            .unwrap_or_else(|e| panic!("{}: {e}", b.join(file).display()));
        assert!(!left.is_empty(), "{file} is empty");
        assert!(
            left == right,
            "{file} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
}

/// Runs `spec` (flags) embedded on 2 threads into `dir/embedded` and returns that folder.
pub fn embedded_run(dir: &Path, spec: &[String]) -> PathBuf {
    let out = dir.join("embedded");
    let out_arg = out.to_string_lossy().into_owned();
    let mut args: Vec<&str> = vec!["run"];
    args.extend(spec.iter().map(String::as_str));
    args.extend(["--out", &out_arg, "--threads", "2"]);
    master(&args);
    out
}

/// Runs the small spec embedded into `dir/embedded` and returns that folder.
pub fn embedded_reference(dir: &Path, evals: &str, seed: &str) -> PathBuf {
    embedded_run(dir, &small_spec(evals, seed))
}

/// `submit` to `url` with the small spec; returns the experiment id.
pub fn submit(url: &str, evals: &str, seed: &str, extra: &[&str]) -> String {
    let spec = small_spec(evals, seed);
    let mut args: Vec<&str> = vec!["submit", "--master", url];
    args.extend(spec.iter().map(String::as_str));
    args.extend_from_slice(extra);
    let output = master(&args);
    String::from_utf8_lossy(&output.stdout).trim().to_owned()
}

/// `watch` an experiment to its end; returns whether it ended `done` and the last line.
pub fn watch(url: &str, id: &str, extra: &[&str]) -> (bool, String) {
    let mut args = vec!["watch", "--master", url, id];
    args.extend_from_slice(extra);
    let output = master_output(&args);
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    let last = stdout.lines().last().unwrap_or_default().to_owned();
    (output.status.success(), last)
}

/// A small mape-iso experiment on 2D-Striker (500 evaluations) as a spec file's text, for
/// tests that submit or plant one.
pub const SMALL_SPEC: &str = r#"env = "striker2d"
algo = "mape-iso"
seed = 1
task_seed = 1
evals = 500
initial_population = 100
iterations_per_loop = 2
batch_size = 50
sigma = 0.1
"#;

//! End-to-end evaluations/s of the same experiment embedded (`run --threads 2`) and
//! distributed (`serve` + 2 workers with 1 thread each), real processes on 127.0.0.1.
//!
//! Run: `cargo bench -p poms-master --bench remote_vs_embedded [-- EVALS]`
//! (default 10,000 evaluations of 2D-Striker MAPE-Iso at the paper's schedule).
//! Each mode runs the identical spec; the two results folders must be identical (the run
//! fails otherwise). A smoke run (under `cargo test`, see `common/mode.rs`) does 300
//! evaluations.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

#[path = "common/mode.rs"]
mod mode;

/// Longest wait for one readiness line of a started process.
const READY_WITHIN: Duration = Duration::from_secs(60);

type Lines = Receiver<std::io::Result<String>>;

/// A started process, killed when dropped (so an early error leaves nothing running).
struct Started(Child);

impl Drop for Started {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `bin`; its stdout lines arrive on the receiver (read on a thread, so a wait for
/// one can time out).
fn spawn(bin: &str, args: &[&str]) -> std::io::Result<(Started, Lines)> {
    let mut child = Command::new(bin)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()?;
    let stdout = child
        .stdout
        .take()
        .ok_or_else(|| std::io::Error::other("no stdout"))?;
    let (tx, rx) = channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    Ok((Started(child), rx))
}

/// The first line holding `needle`, within [`READY_WITHIN`].
fn wait_line(lines: &Lines, needle: &str) -> std::io::Result<String> {
    let deadline = Instant::now() + READY_WITHIN;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match lines.recv_timeout(left) {
            Ok(line) => {
                let line = line?;
                if line.contains(needle) {
                    return Ok(line);
                }
            }
            Err(_) => {
                return Err(std::io::Error::other(format!(
                    "no line with `{needle}` within {READY_WITHIN:?} (or the process ended)"
                )));
            }
        }
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mode = mode::Mode::detect();
    let evals = match mode::positional_args().first() {
        None => mode.pick(10_000u64, 300).to_string(),
        Some(a) => match a.parse::<u64>() {
            Ok(n) if n > 0 => n.to_string(),
            _ => return Err(format!("EVALS is a whole number above 0, not `{a}`").into()),
        },
    };
    let master = env!("CARGO_BIN_EXE_poms-master");
    let worker = master.replace("poms-master", "poms-worker");
    if !std::path::Path::new(&worker).exists() {
        return Err(format!(
            "{worker} not built: run `cargo build --release -p poms-worker` first"
        )
        .into());
    }
    let dir = std::env::temp_dir().join(format!("poms-remote-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let spec = [
        "--env",
        "striker2d",
        "--algo",
        "mape-iso",
        "--evals",
        &evals,
        "--seed",
        "1",
    ];

    let embedded_out = dir.join("embedded");
    let embedded_arg = embedded_out.to_string_lossy().into_owned();
    let started = Instant::now();
    let mut args = vec!["run", "--threads", "2", "--out", &embedded_arg];
    args.extend(spec);
    let status = Command::new(master)
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()?;
    assert!(status.success(), "embedded run failed");
    let embedded = started.elapsed().as_secs_f64();

    let results = dir.join("served");
    let results_arg = results.to_string_lossy().into_owned();
    let (server, server_lines) = spawn(
        master,
        &[
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--results",
            &results_arg,
        ],
    )?;
    let address = wait_line(&server_lines, "listening on")?
        .rsplit(' ')
        .next()
        .map(str::to_owned)
        .ok_or("no address")?;
    let url = format!("http://{address}");
    let mut workers = Vec::new();
    for i in 0..2 {
        let name = format!("bench{i}");
        let (child, lines) = spawn(
            &worker,
            &["--master", &url, "--threads", "1", "--id", &name],
        )?;
        wait_line(&lines, "connected to")?;
        workers.push(child);
    }
    let started = Instant::now();
    let mut args = vec!["submit", "--master", &url, "--watch"];
    args.extend(spec);
    let output = Command::new(master)
        .args(&args)
        .stderr(Stdio::null())
        .output()?;
    let remote = started.elapsed().as_secs_f64();
    assert!(output.status.success(), "distributed run failed");
    let id = String::from_utf8_lossy(&output.stdout)
        .lines()
        .next()
        .unwrap_or_default()
        .to_owned();
    let same = ["coverage.csv", "archive.csv", "archive_params.f32"]
        .iter()
        .all(|f| {
            let embedded = std::fs::read(embedded_out.join(f)).ok();
            let served = std::fs::read(results.join(&id).join(f)).ok();
            embedded.is_some() && embedded == served
        });
    drop(workers);
    drop(server);
    let n: f64 = evals.parse()?;
    println!("| mode | evaluations | seconds | evaluations/s |");
    println!("|---|---:|---:|---:|");
    println!(
        "| embedded, 2 threads | {n} | {embedded:.1} | {:.0} |",
        n / embedded
    );
    println!(
        "| 2 workers × 1 thread | {n} | {remote:.1} | {:.0} |",
        n / remote
    );
    println!(
        "remote / embedded = {:.1}%; identical results: {same}",
        100.0 * embedded / remote
    );
    std::fs::remove_dir_all(&dir).ok();
    assert!(same, "the embedded and distributed results folders differ");
    Ok(())
}

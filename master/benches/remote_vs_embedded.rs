//! End-to-end evaluations/s of the same experiment embedded (`run --threads 2`) and
//! distributed (`serve` + 2 workers with 1 thread each), real processes on 127.0.0.1.
//!
//! Run: `cargo bench -p poms-master --bench remote_vs_embedded [-- EVALS]`
//! (default 10,000 evaluations of 2D-Striker MAPE-Iso at the paper's schedule).
//! Each mode runs the identical spec; the two results folders are also compared.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::Instant;

fn spawn(
    bin: &str,
    args: &[&str],
) -> std::io::Result<(Child, std::io::Lines<BufReader<std::process::ChildStdout>>)> {
    let mut child = Command::new(bin)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()?;
    let stdout = child
        .stdout
        .take()
        .ok_or_else(|| std::io::Error::other("no stdout"))?;
    Ok((child, BufReader::new(stdout).lines()))
}

fn wait_line(
    lines: &mut std::io::Lines<BufReader<std::process::ChildStdout>>,
    needle: &str,
) -> std::io::Result<String> {
    for line in lines.by_ref() {
        let line = line?;
        if line.contains(needle) {
            return Ok(line);
        }
    }
    Err(std::io::Error::other(format!(
        "process ended before `{needle}`"
    )))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let evals = std::env::args()
        .skip(1)
        .find(|a| !a.starts_with('-'))
        .unwrap_or_else(|| "10000".into());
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
    let (server, mut server_lines) = spawn(
        master,
        &[
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--results",
            &results_arg,
        ],
    )?;
    let address = wait_line(&mut server_lines, "listening on")?
        .rsplit(' ')
        .next()
        .map(str::to_owned)
        .ok_or("no address")?;
    let url = format!("http://{address}");
    let mut workers = Vec::new();
    for i in 0..2 {
        let name = format!("bench{i}");
        let (child, mut lines) = spawn(
            &worker,
            &["--master", &url, "--threads", "1", "--id", &name],
        )?;
        wait_line(&mut lines, "connected to")?;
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
            std::fs::read(embedded_out.join(f)).ok()
                == std::fs::read(results.join(&id).join(f)).ok()
        });
    for mut child in workers.into_iter().chain([server]) {
        let _ = child.kill();
        let _ = child.wait();
    }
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
    Ok(())
}

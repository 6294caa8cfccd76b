//! The docker-compose topology, stood in for on this machine (which has no container
//! engine): one master and 3 workers as separate processes started from the very
//! arguments `docker-compose.yml` gives the `master` and `worker` services, with the
//! environment of their `env_file` (the committed `deploy/poms.env.example` with its
//! placeholder token replaced by a random one, as the README's set-up step does, so the
//! token is on). An experiment is submitted and watched with the client subcommands, as
//! `docker compose run --rm master poms-master submit ...` would.
//!
//! The only rewrites, the ones a container network makes for free:
//! - the master's `--listen 0.0.0.0:50051` becomes `127.0.0.1:PORT` with a free port;
//! - the hostname `master` (and the published port) maps to `127.0.0.1:PORT`: every URL
//!   `http://master:50051` (workers) and `http://127.0.0.1:50051` (healthcheck) is
//!   rewritten to `http://127.0.0.1:PORT`;
//! - the named volume mounted at `/results` becomes a temporary folder.

use std::path::{Path, PathBuf};

use poms_tests::{Process, free_port, read_env_file, run_with_env, temp_dir, workspace_root};
use serde_norway::Value;

const COMPOSE_PORT: &str = "50051";

fn strings(value: &Value, what: &str) -> Vec<String> {
    match value {
        Value::Sequence(items) => items
            .iter()
            .map(|v| match v {
                Value::String(s) => s.clone(),
                Value::Number(n) => n.to_string(),
                other => panic!("{what}: not a string: {other:?}"),
            })
            .collect(),
        Value::String(s) => s.split_whitespace().map(str::to_owned).collect(),
        other => panic!("{what}: neither a list nor a string: {other:?}"),
    }
}

struct Service {
    command: Vec<String>,
    env: Vec<(String, String)>,
    healthcheck: Option<Vec<String>>,
}

fn service(compose: &Value, name: &str) -> Service {
    let service = &compose["services"][name];
    assert!(
        service.is_mapping(),
        "no service `{name}` in docker-compose.yml"
    );
    let command = strings(&service["command"], &format!("services.{name}.command"));
    // The env_file is git-ignored (it holds the real token); its committed example stands
    // in, with the README's step applied: the placeholder token replaced by a random one.
    let env = match &service["env_file"] {
        Value::Null => Vec::new(),
        files => strings(files, "env_file")
            .iter()
            .flat_map(|file| read_env_file(&example_of(file)))
            .map(|(name, value)| {
                if name == "POMS_TOKEN" {
                    (name, random_token())
                } else {
                    (name, value)
                }
            })
            .collect(),
    };
    let healthcheck = match &service["healthcheck"]["test"] {
        Value::Null => None,
        test => {
            let mut test = strings(test, "healthcheck.test");
            assert_eq!(test.first().map(String::as_str), Some("CMD"));
            test.remove(0);
            Some(test)
        }
    };
    Service {
        command,
        env,
        healthcheck,
    }
}

/// What `openssl rand -hex 16` gives in the README's set-up step: 32 hex digits, the same
/// for every service of this test (they share the env file).
fn random_token() -> String {
    static TOKEN: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    TOKEN
        .get_or_init(|| {
            let nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos());
            format!("{:016x}{:016x}", std::process::id(), nanos as u64)
        })
        .clone()
}

fn example_of(env_file: &str) -> PathBuf {
    let example = workspace_root().join(format!("{env_file}.example"));
    assert!(example.exists(), "{} is missing", example.display());
    example
}

/// Rewrites the container-network addresses to this machine's (see the module doc).
fn localise(args: &[String], port: u16, results: &Path) -> Vec<String> {
    let here = format!("127.0.0.1:{port}");
    let mut out = Vec::with_capacity(args.len());
    let mut previous = "";
    for arg in args {
        let arg = match previous {
            "--listen" => {
                assert_eq!(arg, &format!("0.0.0.0:{COMPOSE_PORT}"));
                here.clone()
            }
            "--results" => {
                assert_eq!(arg, "/results", "the results volume is mounted at /results");
                results.to_string_lossy().into_owned()
            }
            _ => arg
                .replace(&format!("//master:{COMPOSE_PORT}"), &format!("//{here}"))
                .replace(&format!("//127.0.0.1:{COMPOSE_PORT}"), &format!("//{here}")),
        };
        out.push(arg);
        previous = args[out.len() - 1].as_str();
    }
    out
}

fn refs(args: &[String]) -> Vec<&str> {
    args.iter().map(String::as_str).collect()
}

fn split_binary(argv: &[String]) -> (&str, &[String]) {
    let (binary, rest) = argv.split_first().expect("a non-empty command");
    assert!(
        binary == "poms-master" || binary == "poms-worker",
        "unexpected binary {binary}"
    );
    (binary.as_str(), rest)
}

#[test]
fn compose_topology_runs_an_experiment_to_completion() {
    let dir = temp_dir("compose-topology");
    let text = std::fs::read_to_string(workspace_root().join("docker-compose.yml"))
        .expect("docker-compose.yml");
    let compose: Value = serde_norway::from_str(&text).expect("docker-compose.yml is YAML");
    let master = service(&compose, "master");
    let worker = service(&compose, "worker");
    assert!(
        master
            .env
            .iter()
            .any(|(k, v)| k == "POMS_TOKEN" && !v.is_empty()),
        "the compose env file gives a token"
    );

    let port = free_port();
    let results = dir.join("results");
    let url = format!("http://127.0.0.1:{port}");

    // master: the compose command, localised.
    let master_argv = localise(&master.command, port, &results);
    let (binary, args) = split_binary(&master_argv);
    assert_eq!(binary, "poms-master");
    let mut server = Process::start_with_env(
        binary,
        &refs(args),
        &master.env,
        Some(&dir.join("master.log")),
    );
    let line = server.wait_for_line("poms-master listening on");
    assert!(line.ends_with(&format!("127.0.0.1:{port}")), "{line}");

    // The compose healthcheck, as docker would run it (workers wait for it: service_healthy).
    let health_argv = localise(
        master
            .healthcheck
            .as_ref()
            .expect("the master has a healthcheck"),
        port,
        &results,
    );
    let (binary, args) = split_binary(&health_argv);
    let health = run_with_env(binary, &refs(args), &master.env);
    assert!(
        health.status.success(),
        "healthcheck {health_argv:?} failed: {}{}",
        String::from_utf8_lossy(&health.stdout),
        String::from_utf8_lossy(&health.stderr)
    );
    assert!(String::from_utf8_lossy(&health.stdout).contains("SERVING"));

    // worker ×3 (`--scale worker=3`): the compose command, localised; default id and threads.
    let worker_argv = localise(&worker.command, port, &results);
    let (binary, args) = split_binary(&worker_argv);
    assert_eq!(binary, "poms-worker");
    let mut workers: Vec<Process> = (0..3)
        .map(|i| {
            Process::start_with_env(
                binary,
                &refs(args),
                &worker.env,
                Some(&dir.join(format!("worker{i}.log"))),
            )
        })
        .collect();
    for worker in &mut workers {
        let line = worker.wait_for_line("connected to");
        assert!(line.contains(&url), "{line}");
    }

    // The client, with the env file's token, like `docker compose run --rm master ...`.
    let spec = [
        "--env",
        "striker2d",
        "--algo",
        "mape-iso",
        "--evals",
        "1200",
        "--seed",
        "3",
        "--initial-population",
        "400",
        "--batch-size",
        "100",
        "--iterations-per-loop",
        "4",
    ];
    let mut submit_args = vec!["submit", "--master", url.as_str()];
    submit_args.extend(spec);
    let submitted = run_with_env("poms-master", &submit_args, &master.env);
    assert!(
        submitted.status.success(),
        "submit failed: {}",
        String::from_utf8_lossy(&submitted.stderr)
    );
    let id = String::from_utf8_lossy(&submitted.stdout).trim().to_owned();
    assert!(
        !id.is_empty() && !id.contains(char::is_whitespace),
        "id `{id}`"
    );

    let watched = run_with_env(
        "poms-master",
        &["watch", "--master", &url, &id],
        &master.env,
    );
    let watch_out = String::from_utf8_lossy(&watched.stdout).into_owned();
    assert!(
        watched.status.success(),
        "watch failed: {watch_out}{}",
        String::from_utf8_lossy(&watched.stderr)
    );
    let last = watch_out.lines().last().unwrap_or_default();
    assert!(
        last.contains(" done ") && last.contains("1200/1200 evals"),
        "{last}"
    );

    // The results folder on the (stand-in) volume is complete.
    let folder = results.join(&id);
    for file in poms_tests::RUN_FILES {
        let len = std::fs::metadata(folder.join(file))
            .unwrap_or_else(|e| panic!("{}: {e}", folder.join(file).display()))
            .len();
        assert!(len > 0, "{file} is empty");
    }
    let coverage = std::fs::read_to_string(folder.join("coverage.csv")).expect("coverage.csv");
    let last_row = coverage.lines().last().expect("coverage rows");
    assert_eq!(
        last_row.split(',').next(),
        Some("1200"),
        "last coverage row `{last_row}` reaches the budget"
    );
    let spec_toml = std::fs::read_to_string(folder.join("spec.toml")).expect("spec.toml");
    assert!(spec_toml.contains("evals = 1200"), "{spec_toml}");
    let archive_rows = std::fs::read_to_string(folder.join("archive.csv"))
        .expect("archive.csv")
        .lines()
        .count();
    assert!(archive_rows > 1, "archive.csv has no policies");
    let params = std::fs::metadata(folder.join("archive_params.f32"))
        .expect("archive_params.f32")
        .len();
    assert_eq!(params % 4, 0, "archive_params.f32 holds whole f32s");

    // Workers stop cleanly on SIGTERM (what `docker compose stop` sends), between them
    // having done every batch.
    let mut policies = 0u64;
    for (i, worker) in workers.into_iter().enumerate() {
        let (ok, lines) = worker.terminate();
        assert!(ok, "worker {i} did not exit cleanly: {lines:?}");
        let summary = lines
            .iter()
            .find(|l| l.contains(": stopped after "))
            .unwrap_or_else(|| panic!("worker {i} printed no summary: {lines:?}"));
        policies += summary
            .rsplit('(')
            .next()
            .and_then(|rest| rest.split(' ').next())
            .and_then(|n| n.parse::<u64>().ok())
            .unwrap_or_else(|| panic!("bad summary `{summary}`"));
    }
    assert!(policies >= 1200, "workers evaluated {policies} policies");
    let (ok, _) = server.terminate();
    assert!(ok, "the master did not exit cleanly on SIGTERM");
    std::fs::remove_dir_all(&dir).ok();
}

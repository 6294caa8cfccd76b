//! `poms-worker`: a stateless evaluator that dials in to a `poms-master`.

use std::time::Duration;

use anyhow::Context;
use clap::{Parser, ValueEnum};
use poms_worker::client::{self, WorkerConfig};

/// Evaluate PoMS policy batches for a master. Workers hold no state: start and stop any
/// number of them at any time.
#[derive(Debug, Parser)]
#[command(name = "poms-worker", version, about)]
struct Args {
    /// The master's URL (https:// when it serves TLS).
    #[arg(long, env = "POMS_MASTER", default_value = "http://127.0.0.1:50051")]
    master: String,
    /// Rollout threads (0 = one per core).
    #[arg(long, env = "POMS_THREADS", default_value_t = 0)]
    threads: usize,
    /// Shared bearer token, if the master was given one.
    #[arg(long, env = "POMS_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Name in the master's logs [default: HOSTNAME-PID].
    #[arg(long, env = "POMS_WORKER_ID")]
    id: Option<String>,
    /// Batches held at once (evaluating or queued) [default: 2 per thread, at most 16];
    /// a master lets a worker hold at most 16, so larger values are clamped.
    #[arg(long)]
    prefetch: Option<u32>,
    /// PEM CA certificate to trust for a TLS master.
    #[arg(long, env = "POMS_TLS_CA")]
    tls_ca: Option<std::path::PathBuf>,
    /// Longest pause between reconnection attempts, seconds.
    #[arg(long, default_value_t = 5.0)]
    max_backoff_secs: f64,
    /// Largest message accepted from the master, MiB.
    #[arg(long, default_value_t = 64)]
    max_message_mib: usize,
    /// Take no autoencoder refits from a master started with `--refits-on-workers`
    /// (rollouts only; the master trains the refits itself or on other workers).
    #[arg(long)]
    no_refits: bool,
    /// Test only: flip the lowest bit of this env's first golden descriptor value, to
    /// check that a master refuses a worker whose results differ from its own.
    #[arg(long, hide = true, value_name = "ENV")]
    perturb_golden: Option<String>,
    /// Log line format (filter with RUST_LOG).
    #[arg(long, value_enum, env = "POMS_LOG_FORMAT", default_value_t = LogFormat::Text)]
    log_format: LogFormat,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum LogFormat {
    Text,
    Json,
}

/// Longest `--max-backoff-secs`: a day; a worker that waits longer between attempts is
/// one nobody is waiting for.
const MAX_BACKOFF: Duration = Duration::from_secs(86_400);

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    init_logging(args.log_format);
    match run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {}", poms_proto::error_text(error.as_ref()));
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    // `Duration::from_secs_f64` panics on values too large for a Duration; ask first.
    let max_backoff = match Duration::try_from_secs_f64(args.max_backoff_secs) {
        Ok(backoff) if args.max_backoff_secs > 0.0 && backoff <= MAX_BACKOFF => backoff,
        _ => anyhow::bail!(
            "--max-backoff-secs must be a positive number of seconds, at most {} (got {})",
            MAX_BACKOFF.as_secs(),
            args.max_backoff_secs
        ),
    };
    let threads = if args.threads == 0 {
        std::thread::available_parallelism().map_or(1, usize::from)
    } else {
        args.threads
    };
    let tls_ca = args
        .tls_ca
        .as_ref()
        .map(|path| std::fs::read(path).with_context(|| format!("reading {}", path.display())))
        .transpose()?;
    let worker_id = args.id.clone().unwrap_or_else(default_worker_id);
    let golden = golden_rollouts(args.perturb_golden.as_deref())?;
    let name = worker_id.clone();
    let config = WorkerConfig {
        master: args.master.clone(),
        worker_id,
        threads,
        // Small batches run side by side, one thread each (see `client`): two per thread
        // keeps every thread fed while a result makes its round trip.
        prefetch: args
            .prefetch
            .unwrap_or_else(|| u32::try_from(threads.saturating_mul(2)).unwrap_or(u32::MAX))
            .clamp(1, poms_proto::MAX_WORKER_CREDIT),
        token: args.token.clone(),
        tls_ca,
        max_backoff,
        max_message_bytes: args.max_message_mib.saturating_mul(1 << 20),
        golden,
        refits: !args.no_refits,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let stats = runtime.block_on(async move {
        let (stop, stopped) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            wait_for_signal().await;
            let _ = stop.send(true);
        });
        client::run(config, stopped).await
    })?;
    println!(
        "poms-worker {name}: stopped after {} batches ({} policies)",
        stats.batches, stats.policies
    );
    Ok(())
}

/// The golden rollouts the master checks this build against when it joins (one short
/// rollout per env, ~0.1 s in all), optionally perturbed for tests.
fn golden_rollouts(perturb: Option<&str>) -> anyhow::Result<Vec<poms_envs::golden::GoldenRollout>> {
    let mut golden = poms_envs::golden::golden_rollouts();
    if let Some(name) = perturb {
        let env: poms_envs::EnvKind = name.parse()?;
        let rollout = golden
            .iter_mut()
            .find(|g| g.env == env)
            .context("every env has a golden rollout")?;
        let first = rollout
            .descriptor_bits
            .first_mut()
            .with_context(|| format!("the {name} golden rollout has no descriptor to perturb"))?;
        *first ^= 1;
    }
    tracing::info!(
        build = poms_envs::golden::BUILD_FINGERPRINT,
        "golden rollouts done"
    );
    Ok(golden)
}

fn default_worker_id() -> String {
    let host = std::fs::read_to_string("/etc/hostname")
        .ok()
        .map(|h| h.trim().to_owned())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "worker".to_owned());
    format!("{host}-{}", std::process::id())
}

async fn wait_for_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match (
            signal(SignalKind::terminate()),
            signal(SignalKind::interrupt()),
        ) {
            (Ok(mut term), Ok(mut int)) => {
                tokio::select! {
                    _ = term.recv() => {}
                    _ = int.recv() => {}
                }
            }
            _ => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

fn init_logging(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,poms_worker=info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
}

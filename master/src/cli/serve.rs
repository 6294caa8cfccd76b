//! `poms-master serve`: run submitted experiments on the workers that dial in.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use poms_master::service::registry::Limits;
use poms_master::service::workers_api::Heartbeats;
use poms_master::service::{ServeConfig, serve};

/// Flags of `serve`.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Address to listen on (port 0 picks a free port; the chosen address is printed).
    #[arg(long, env = "POMS_LISTEN", default_value = "0.0.0.0:50051")]
    listen: SocketAddr,
    /// Shared bearer token required from workers and clients.
    #[arg(long, env = "POMS_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// PEM certificate chain for TLS (with --tls-key).
    #[arg(long, env = "POMS_TLS_CERT", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// PEM private key for TLS (with --tls-cert).
    #[arg(long, env = "POMS_TLS_KEY", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Folder under which every experiment gets its results folder.
    #[arg(long, env = "POMS_RESULTS", default_value = "results")]
    results: PathBuf,
    /// Heartbeat interval on worker streams, milliseconds.
    #[arg(long, default_value_t = 1000)]
    heartbeat_ms: u64,
    /// Silence after which a worker is dropped and its batches re-queued, milliseconds.
    #[arg(long, default_value_t = 10_000)]
    heartbeat_timeout_ms: u64,
    /// Largest gRPC message, MiB.
    #[arg(long, default_value_t = 64)]
    max_message_mib: usize,
    /// Largest batch_size a submitted spec may ask for.
    #[arg(long, default_value_t = 100_000)]
    max_batch_size: u64,
    /// Most policies sent to a worker in one message (a message of that many policies of
    /// the largest env must fit in --max-message-mib).
    #[arg(long, default_value_t = 256)]
    max_chunk: usize,
    /// Do not resume the interrupted experiments found under --results at start-up
    /// (folders with a checkpoint.pb and no archive export).
    #[arg(long)]
    no_resume: bool,
    /// Share of every worker's answers evaluated again (by another worker, or by this
    /// master when no other is connected) before they are used: 0 trusts every
    /// well-formed answer, 1 audits every one. A worker found wrong is disconnected and
    /// refused, and its experiments go back to a checkpoint before its first unchecked
    /// answer, so results stay those of the embedded run.
    #[arg(long, default_value_t = poms_master::service::DEFAULT_VERIFY_SHARE)]
    verify_share: f64,
    /// Cores all experiments' autoencoder refits may keep busy at once (0 = every core of
    /// this machine). A refit waits for a core rather than crowd the worker streams out.
    #[arg(long, default_value_t = 0)]
    refit_threads: usize,
    /// Train autoencoder refits on workers (one whose golden refit matches this master's,
    /// the one running the fewest) instead of on this machine: results stay the same,
    /// bit for bit; a refit whose worker fails or leaves is trained here. Trust: a worker's
    /// refit is not checked again, so use it with workers you run.
    #[arg(long)]
    refits_on_workers: bool,
    #[command(flatten)]
    memory: super::run::MemoryArgs,
}

/// Longest heartbeat timeout: a day (the interval travels to workers as 32-bit
/// milliseconds, and timers far in the future overflow).
const MAX_HEARTBEAT_MS: u64 = 86_400_000;

/// Largest `--max-message-mib`: gRPC frames carry a 32-bit length.
const MAX_MESSAGE_MIB: usize = 4095;

pub fn serve_command(args: ServeArgs) -> anyhow::Result<()> {
    if args.heartbeat_ms == 0 || args.heartbeat_timeout_ms <= args.heartbeat_ms {
        anyhow::bail!("--heartbeat-timeout-ms must exceed --heartbeat-ms, which must be above 0");
    }
    if args.heartbeat_timeout_ms > MAX_HEARTBEAT_MS {
        anyhow::bail!(
            "--heartbeat-timeout-ms (and --heartbeat-ms) must be at most {MAX_HEARTBEAT_MS} (a day)"
        );
    }
    if args.max_chunk == 0 || args.max_message_mib == 0 {
        anyhow::bail!("--max-chunk and --max-message-mib must be at least 1");
    }
    if args.max_message_mib > MAX_MESSAGE_MIB {
        anyhow::bail!(
            "--max-message-mib must be at most {MAX_MESSAGE_MIB} (gRPC messages carry a 32-bit length)"
        );
    }
    let tls = match (&args.tls_cert, &args.tls_key) {
        (Some(cert), Some(key)) => Some((
            std::fs::read(cert).with_context(|| format!("reading {}", cert.display()))?,
            std::fs::read(key).with_context(|| format!("reading {}", key.display()))?,
        )),
        _ => None,
    };
    let mut config = ServeConfig::new(args.results.clone());
    config.token = args.token.clone();
    config.tls = tls;
    config.heartbeats = Heartbeats {
        interval: Duration::from_millis(args.heartbeat_ms),
        timeout: Duration::from_millis(args.heartbeat_timeout_ms),
    };
    config.max_message_bytes = args.max_message_mib << 20;
    config.resume = !args.no_resume;
    config.verify_share = args.verify_share;
    config.refits_on_workers = args.refits_on_workers;
    config.limits = Limits {
        max_batch_size: args.max_batch_size,
        max_chunk: args.max_chunk,
        max_memory: args.memory.budget(),
    };
    config.validate()?;
    if args.refit_threads > 0 {
        // Nothing has refit yet: the budget is unset until the first experiment trains.
        poms_master::manifold::cores::set_refit_cores(args.refit_threads);
    }
    std::fs::create_dir_all(&args.results)
        .with_context(|| format!("creating {}", args.results.display()))?;
    let runtime = tokio::runtime::Runtime::new().context("starting the async runtime")?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(args.listen)
            .await
            .with_context(|| format!("listening on {}", args.listen))?;
        let address = listener.local_addr()?;
        // Readiness line for people, scripts and tests.
        println!("poms-master listening on {address}");
        tracing::info!(
            "an experiment may hold up to {} (--max-memory)",
            poms_master::cost::Bytes(config.limits.max_memory)
        );
        if config.token.is_none() {
            tracing::warn!("no --token: any client on the network can submit experiments");
        } else if config.tls.is_none() && poms_proto::auth::token_in_clear_on(address) {
            poms_proto::auth::warn_token_in_clear(&format!("to this master on {address}"));
        }
        serve(config, listener, super::shutdown_signal()).await?;
        tracing::info!("server stopped");
        anyhow::Ok(())
    })
}

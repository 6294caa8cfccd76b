//! `poms-master health`: a gRPC health probe (`grpc.health.v1.Health/Check`) for container
//! healthchecks and scripts. Exits 0 when the master answers SERVING, 1 otherwise.
//!
//! Health checking is served without the bearer token, so the probe needs none.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

/// Flags of `health`.
#[derive(Debug, Args)]
pub struct HealthArgs {
    /// The master's URL (https:// when it serves TLS).
    #[arg(long, env = "POMS_MASTER", default_value = "http://127.0.0.1:50051")]
    master: String,
    /// PEM CA certificate to trust for a TLS master.
    #[arg(long, env = "POMS_TLS_CA")]
    tls_ca: Option<PathBuf>,
    /// Service to ask about (empty: the whole server; or poms.v1.Workers, poms.v1.Experiments).
    #[arg(long, default_value = "")]
    service: String,
    /// Give up after this many seconds (connecting and asking together).
    #[arg(long, default_value_t = 5.0)]
    timeout_secs: f64,
}

pub fn health(args: HealthArgs) -> anyhow::Result<()> {
    if !(args.timeout_secs.is_finite() && args.timeout_secs > 0.0) {
        bail!("--timeout-secs must be a positive number of seconds");
    }
    let timeout = Duration::from_secs_f64(args.timeout_secs);
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let status = runtime.block_on(async {
        tokio::time::timeout(timeout, check(&args))
            .await
            .with_context(|| {
                format!("no health answer from {} within {:?}", args.master, timeout)
            })?
    })?;
    let shown = if args.service.is_empty() {
        "server"
    } else {
        &args.service
    };
    println!("{} {shown}: {}", args.master, status.as_str_name());
    if status != ServingStatus::Serving {
        bail!("{shown} is {}", status.as_str_name());
    }
    Ok(())
}

async fn check(args: &HealthArgs) -> anyhow::Result<ServingStatus> {
    let channel = super::client::connect(&args.master, args.tls_ca.as_deref()).await?;
    let response = HealthClient::new(channel)
        .check(HealthCheckRequest {
            service: args.service.clone(),
        })
        .await
        .map_err(|status| anyhow::anyhow!("{}: {}", status.code(), status.message()))?
        .into_inner();
    Ok(ServingStatus::try_from(response.status).unwrap_or(ServingStatus::Unknown))
}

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
    let timeout = timeout_of(args.timeout_secs)?;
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

/// `--timeout-secs` as a duration: positive, finite, and small enough for a `Duration`
/// (`Duration::from_secs_f64` panics past about 584 billion years).
fn timeout_of(seconds: f64) -> anyhow::Result<Duration> {
    match Duration::try_from_secs_f64(seconds) {
        Ok(timeout) if seconds > 0.0 => Ok(timeout),
        _ => bail!("--timeout-secs must be a positive number of seconds (got {seconds})"),
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timeouts_that_are_no_duration_are_refused_not_panicked_on() {
        assert_eq!(timeout_of(1.5).expect("fine"), Duration::from_millis(1500));
        for bad in [0.0, -1.0, 1e30, f64::INFINITY, f64::NAN, f64::MAX] {
            let error = timeout_of(bad).expect_err("refused");
            assert!(error.to_string().contains("--timeout-secs"), "{error}");
        }
    }
}

//! The serving master: experiments submitted over gRPC, evaluated by any number of
//! `poms-worker` processes that dial in.
//!
//! - [`dispatcher`]: chunks waiting, chunks in flight, worker credit; the promises
//!   "no evaluation lost or applied twice" live here.
//! - [`remote_pool`]: the [`crate::evaluator::Evaluator`] over the dispatcher, so the
//!   same driver runs embedded or distributed (it cuts each batch into equal chunks and
//!   takes their replies together, see `reply`); [`spec_wire`]: the typed spec of the API.
//! - [`verification`]: which workers' answers are checked and how, and the rollback an
//!   experiment takes when a worker was wrong.
//! - [`workers_api`], [`experiments_api`]: the two gRPC services; [`registry`]: the
//!   experiments and their threads; [`auth`]: the shared bearer token.
//!
//! Health checking (`grpc.health.v1`) and reflection are served without the token, so
//! standard probes and `grpcurl list` work; everything else needs it when one is set.

pub mod auth;
pub mod checkpoint_history;
mod chunk_queue;
pub mod dispatcher;
pub mod experiments_api;
pub mod refit_desk;
pub mod registry;
pub mod remote_pool;
mod reply;
pub mod spec_wire;
pub mod verification;
pub mod workers_api;

use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use poms_proto::v1;
use tokio::net::TcpListener;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::server::TcpIncoming;
use tonic::transport::{Identity, Server, ServerTlsConfig};

use self::auth::RequireToken;
use self::dispatcher::Dispatcher;
use self::experiments_api::ExperimentsApi;
use self::registry::{Limits, Registry};
use self::workers_api::{Heartbeats, WorkersApi};

/// Everything `serve` needs.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Shared bearer token for workers and clients; `None` accepts every call.
    pub token: Option<String>,
    /// PEM certificate chain and private key; plain HTTP/2 without them.
    pub tls: Option<(Vec<u8>, Vec<u8>)>,
    /// Folder under which each experiment gets its results folder.
    pub results_root: PathBuf,
    /// Worker heartbeat interval and timeout.
    pub heartbeats: Heartbeats,
    /// Largest gRPC message accepted or sent, bytes.
    pub max_message_bytes: usize,
    /// Spec and chunk limits.
    pub limits: Limits,
    /// Resume the interrupted experiments found under `results_root` at start-up.
    pub resume: bool,
    /// Share of every worker's answers evaluated a second time before they are used
    /// (0 = trust every well-formed answer, 1 = audit every one); see [`verification`].
    pub verify_share: f64,
    /// Hand autoencoder refits to workers whose golden refit matches this master's
    /// (see [`refit_desk`]) instead of training them on this machine's cores.
    pub refits_on_workers: bool,
}

/// Default [`ServeConfig::verify_share`]: about one answer in twenty is checked, so a
/// worker that lies on every batch is caught within its first few (its first
/// [`dispatcher::ALWAYS_VERIFIED_FIRST`] are always checked) for ~5% more rollouts.
pub const DEFAULT_VERIFY_SHARE: f64 = 0.05;

impl ServeConfig {
    /// Defaults suited to a LAN or one machine.
    pub fn new(results_root: PathBuf) -> Self {
        Self {
            token: None,
            tls: None,
            results_root,
            heartbeats: Heartbeats {
                interval: Duration::from_secs(1),
                timeout: Duration::from_secs(10),
            },
            max_message_bytes: 64 << 20,
            limits: Limits {
                max_batch_size: 100_000,
                max_chunk: 256,
                max_memory: crate::cost::default_memory_budget(),
            },
            resume: true,
            verify_share: DEFAULT_VERIFY_SHARE,
            refits_on_workers: false,
        }
    }
}

/// Slack for everything of an `EvaluationBatch` message but its parameters (ids, seed,
/// counts, field tags, the experiment id), bytes; the real overhead is under 200.
const BATCH_OVERHEAD_BYTES: u64 = 4096;

/// Settings of a [`ServeConfig`] that cannot work together.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The token would be refused by the workers and clients (and guessed by others).
    #[error("--token / POMS_TOKEN: {0}")]
    Token(#[from] poms_proto::auth::TokenError),
    /// `verify_share` is not a share.
    #[error("--verify-share {share} must be a number from 0 (no verification) to 1 (every answer)")]
    VerifyShare {
        /// The setting.
        share: f64,
    },
    /// `max_chunk` is outside what a batch may hold.
    #[error(
        "--max-chunk {max_chunk} must be between 1 and {} (the most policies a worker accepts in one batch)",
        poms_proto::MAX_BATCH_POLICIES
    )]
    Chunk {
        /// The setting.
        max_chunk: usize,
    },
    /// The largest chunk would not fit in a message.
    #[error(
        "--max-chunk {max_chunk} does not fit in --max-message-mib {message_mib}: a chunk of \
         {max_chunk} {env} policies ({params} parameters each, 4 bytes a parameter) is \
         {needed} bytes; lower --max-chunk to at most {fitting} or raise --max-message-mib to \
         at least {needed_mib} (and the workers' --max-message-mib with it)"
    )]
    ChunkTooLarge {
        /// The chunk setting.
        max_chunk: usize,
        /// The message limit, MiB (rounded down).
        message_mib: usize,
        /// The env with the most parameters.
        env: poms_envs::EnvKind,
        /// Its parameter count.
        params: usize,
        /// Bytes such a chunk's message needs.
        needed: u64,
        /// The message limit that would fit, MiB.
        needed_mib: u64,
        /// The largest chunk that fits.
        fitting: u64,
    },
}

impl ServeConfig {
    /// Checks that the settings work together: a usable token, and a chunk of `max_chunk`
    /// policies of the env with the most parameters fitting in `max_message_bytes` (else
    /// every batch of that env would fail to send, and the experiment would never move).
    pub fn validate(&self) -> Result<(), ConfigError> {
        if let Some(token) = &self.token {
            poms_proto::auth::check_token(token)?;
        }
        if !(0.0..=1.0).contains(&self.verify_share) {
            return Err(ConfigError::VerifyShare {
                share: self.verify_share,
            });
        }
        let max_chunk = self.limits.max_chunk;
        if max_chunk == 0 || max_chunk > poms_proto::MAX_BATCH_POLICIES as usize {
            return Err(ConfigError::Chunk { max_chunk });
        }
        let (env, params) = poms_envs::EnvKind::ALL
            .iter()
            .map(|kind| (*kind, kind.spec().param_count()))
            .max_by_key(|&(_, params)| params)
            .unwrap_or((poms_envs::EnvKind::Striker2d, 0));
        let per_policy = params as u64 * 4;
        let needed = max_chunk as u64 * per_policy + BATCH_OVERHEAD_BYTES;
        let limit = self.max_message_bytes as u64;
        if needed > limit {
            return Err(ConfigError::ChunkTooLarge {
                max_chunk,
                message_mib: self.max_message_bytes >> 20,
                env,
                params,
                needed,
                needed_mib: needed.div_ceil(1 << 20),
                fitting: limit.saturating_sub(BATCH_OVERHEAD_BYTES) / per_policy.max(1),
            });
        }
        Ok(())
    }
}

/// Why the server stopped.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The configuration cannot work (see [`ServeConfig::validate`]).
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Transport failure (TLS set-up, the listener).
    #[error("gRPC server: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// Reflection could not load the descriptors.
    #[error("gRPC reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
}

/// Serves until `shutdown` resolves.
pub async fn serve(
    config: ServeConfig,
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), ServeError> {
    let dispatcher = Dispatcher::with_verification(config.verify_share);
    serve_with_dispatcher(config, dispatcher, listener, shutdown).await
}

/// As [`serve`], over a dispatcher the caller keeps a handle to (benchmarks drive it
/// directly through a [`remote_pool::RemotePool`]).
pub async fn serve_with_dispatcher(
    config: ServeConfig,
    dispatcher: Arc<Dispatcher>,
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), ServeError> {
    config.validate()?;
    if config.refits_on_workers {
        dispatcher.refits().enable(config.max_message_bytes);
    }
    let registry = Arc::new(Registry::new(
        Arc::clone(&dispatcher),
        config.results_root.clone(),
        config.limits,
    ));
    let finished = registry.register_finished();
    let stopped = registry.register_stopped();
    if stopped > 0 {
        tracing::info!(
            stopped,
            "failed or cancelled experiments under {} (not resumed)",
            config.results_root.display()
        );
    }
    if config.resume {
        let (resumed, failed) = registry.resume_interrupted();
        if !resumed.is_empty() || !failed.is_empty() {
            tracing::info!(
                resumed = resumed.len(),
                not_resumable = failed.len(),
                "interrupted experiments under {}",
                config.results_root.display()
            );
        }
    }
    if finished > 0 {
        tracing::info!(
            finished,
            "finished experiments under {}",
            config.results_root.display()
        );
    }
    let guard = RequireToken::new(config.token.as_deref());
    let check = move |request| guard.check(request);

    // Ends the worker streams when the shutdown signal comes, so the server can drain.
    let (stop_workers, stopping) = tokio::sync::watch::channel(false);
    let shutdown = async move {
        shutdown.await;
        let _ = stop_workers.send(true);
    };
    let workers = v1::workers_server::WorkersServer::new(WorkersApi::new(
        dispatcher,
        config.heartbeats,
        stopping,
    ))
    .max_decoding_message_size(config.max_message_bytes)
    .max_encoding_message_size(config.max_message_bytes);
    let experiments = v1::experiments_server::ExperimentsServer::new(ExperimentsApi::new(registry))
        .max_decoding_message_size(config.max_message_bytes)
        .max_encoding_message_size(config.max_message_bytes);

    let (health, health_service) = tonic_health::server::health_reporter();
    health
        .set_serving::<v1::workers_server::WorkersServer<WorkersApi>>()
        .await;
    health
        .set_serving::<v1::experiments_server::ExperimentsServer<ExperimentsApi>>()
        .await;
    // Both reflection versions: grpcurl speaks v1, grpcio's reflection client and the
    // tools built on it still ask v1alpha.
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(poms_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(poms_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()?;

    // `serve_with_incoming*` ignores the builder's `tcp_nodelay`: the accepted sockets
    // must get it themselves. Without it, Nagle held a batch behind the previous
    // message's delayed ACK (~40 ms on Linux) and one experiment's iterations on 16–32
    // workers took 3× their rollouts.
    let incoming = TcpIncoming::from(listener).with_nodelay(Some(true));
    let mut server = Server::builder();
    if let Some((cert, key)) = &config.tls {
        server =
            server.tls_config(ServerTlsConfig::new().identity(Identity::from_pem(cert, key)))?;
    }
    server
        .add_service(health_service)
        .add_service(reflection)
        .add_service(reflection_v1alpha)
        .add_service(InterceptedService::new(workers, check.clone()))
        .add_service(InterceptedService::new(experiments, check))
        .serve_with_incoming_shutdown(incoming, shutdown)
        .await?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chunk_that_cannot_fit_a_message_is_refused_naming_both_flags() {
        let mut config = ServeConfig::new(PathBuf::from("unused"));
        assert!(config.validate().is_ok(), "the defaults work together");
        config.max_message_bytes = 1 << 20;
        config.limits.max_chunk = 100_000;
        let message = config.validate().expect_err("too large").to_string();
        assert!(
            message.contains("--max-chunk 100000") && message.contains("--max-message-mib 1"),
            "{message}"
        );
        let fitting: usize = message
            .split("lower --max-chunk to at most ")
            .nth(1)
            .and_then(|rest| rest.split(' ').next())
            .and_then(|n| n.parse().ok())
            .expect("a suggestion");
        config.limits.max_chunk = fitting;
        assert!(config.validate().is_ok(), "the suggested chunk fits");
        config.limits.max_chunk = fitting + 1;
        assert!(config.validate().is_err());
        config.limits.max_chunk = 0;
        assert!(matches!(config.validate(), Err(ConfigError::Chunk { .. })));
    }

    #[test]
    fn the_example_token_and_short_tokens_are_refused() {
        let mut config = ServeConfig::new(PathBuf::from("unused"));
        for bad in [poms_proto::auth::EXAMPLE_TOKEN, "s3cret"] {
            config.token = Some(bad.to_owned());
            let message = config.validate().expect_err("refused").to_string();
            assert!(message.contains("openssl rand -hex 16"), "{message}");
        }
        config.token = Some("0123456789abcdef0123456789abcdef".to_owned());
        assert!(config.validate().is_ok());
    }
}

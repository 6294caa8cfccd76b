//! The worker process: dial the master, hold one stream, evaluate what arrives, and keep
//! reconnecting (with capped exponential back-off) until told to stop.
//!
//! Flow control is credit based: the worker grants `prefetch` batches at the start and one
//! more with every result, so it never holds more than `prefetch` batches. Batches are
//! evaluated one at a time on `threads` threads, off the async runtime, while the runtime
//! keeps heartbeats flowing. On shutdown the worker grants no more credit, finishes the
//! batches it holds, sends their results and closes its stream; the master re-queues
//! anything still outstanding.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use poms_proto::v1::workers_client::WorkersClient;
use poms_proto::v1::{self, master_message, worker_message};
use tokio::sync::{mpsc, watch};
use tokio::time::{Instant, interval, sleep, timeout};
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};

use crate::auth::{BearerToken, InvalidToken};
use crate::wire;

/// Everything a worker needs to know.
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    /// The master's URL, e.g. `http://127.0.0.1:50051` (`https://` with TLS).
    pub master: String,
    /// Name shown in the master's logs.
    pub worker_id: String,
    /// Rollout threads.
    pub threads: usize,
    /// Most batches held at once (one evaluating, the rest waiting).
    pub prefetch: u32,
    /// Bearer token, if the master requires one.
    pub token: Option<String>,
    /// PEM CA certificate to trust for TLS (`https://` URLs).
    pub tls_ca: Option<Vec<u8>>,
    /// Longest wait between reconnection attempts.
    pub max_backoff: Duration,
    /// Largest message accepted from the master, bytes.
    pub max_message_bytes: usize,
}

/// Why a worker stopped for good (transient failures are retried, not returned).
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// The master URL or TLS settings are unusable.
    #[error("bad master address or TLS settings: {0}")]
    Endpoint(#[from] tonic::transport::Error),
    /// The token cannot be sent.
    #[error(transparent)]
    Token(#[from] InvalidToken),
    /// The master refused the token.
    #[error(
        "the master refused this worker's token (UNAUTHENTICATED): set --token or POMS_TOKEN to the master's token"
    )]
    Unauthenticated,
    /// The master runs an incompatible version or sent something this build cannot run.
    #[error("incompatible master: {0}")]
    Incompatible(String),
}

enum SessionEnd {
    /// Shutdown was requested and every held batch was answered.
    Drained,
    /// The stream ended or broke; reconnect.
    Lost(String),
}

/// What a worker did over its life.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WorkerStats {
    /// Batches evaluated and answered.
    pub batches: u64,
    /// Policies evaluated in them.
    pub policies: u64,
}

/// Runs the worker until `shutdown` turns true (SIGTERM, say), then drains and returns
/// what it did.
pub async fn run(
    config: WorkerConfig,
    mut shutdown: watch::Receiver<bool>,
) -> Result<WorkerStats, WorkerError> {
    let stats = Arc::new(Mutex::new(WorkerStats::default()));
    let endpoint = endpoint(&config)?;
    let token = BearerToken::new(config.token.as_deref())?;
    let initial_backoff = Duration::from_millis(100);
    let mut backoff = initial_backoff;
    loop {
        if *shutdown.borrow() {
            return Ok(read(&stats));
        }
        match endpoint.connect().await {
            Ok(channel) => {
                backoff = initial_backoff;
                let end =
                    session(channel, token.clone(), &config, shutdown.clone(), &stats).await?;
                match end {
                    SessionEnd::Drained => return Ok(read(&stats)),
                    SessionEnd::Lost(why) => tracing::warn!("lost the master: {why}; reconnecting"),
                }
            }
            Err(error) => tracing::info!(
                "master {} not reachable ({error}); retrying in {backoff:?}",
                config.master
            ),
        }
        tokio::select! {
            () = sleep(backoff) => {}
            _ = shutdown.changed() => return Ok(read(&stats)),
        }
        backoff = backoff.saturating_mul(2).min(config.max_backoff);
    }
}

fn read(stats: &Mutex<WorkerStats>) -> WorkerStats {
    *stats.lock().unwrap_or_else(|p| p.into_inner())
}

fn endpoint(config: &WorkerConfig) -> Result<Endpoint, WorkerError> {
    let mut endpoint = Endpoint::from_shared(config.master.clone())?
        .connect_timeout(Duration::from_secs(5))
        .tcp_nodelay(true);
    if let Some(ca) = &config.tls_ca {
        endpoint = endpoint
            .tls_config(ClientTlsConfig::new().ca_certificate(Certificate::from_pem(ca)))?;
    }
    Ok(endpoint)
}

fn send_kind(kind: worker_message::Kind) -> v1::WorkerMessage {
    v1::WorkerMessage { kind: Some(kind) }
}

async fn session(
    channel: Channel,
    token: BearerToken,
    config: &WorkerConfig,
    mut shutdown: watch::Receiver<bool>,
    stats: &Arc<Mutex<WorkerStats>>,
) -> Result<SessionEnd, WorkerError> {
    let (outbox, outbox_rx) = mpsc::channel::<v1::WorkerMessage>(64);
    let hello = v1::Hello {
        worker_id: config.worker_id.clone(),
        threads: config.threads as u32,
        version: env!("CARGO_PKG_VERSION").to_owned(),
    };
    // The channel was just made with room for 64 messages: these two cannot fail.
    let _ = outbox.try_send(send_kind(worker_message::Kind::Hello(hello)));
    let _ = outbox.try_send(send_kind(worker_message::Kind::Credit(v1::Credit {
        batches: config.prefetch.max(1),
    })));

    let mut client = WorkersClient::with_interceptor(channel, token)
        .max_decoding_message_size(config.max_message_bytes)
        .max_encoding_message_size(config.max_message_bytes);
    let mut inbound = match client.join(ReceiverStream::new(outbox_rx)).await {
        Ok(response) => response.into_inner(),
        Err(status) if status.code() == tonic::Code::Unauthenticated => {
            return Err(WorkerError::Unauthenticated);
        }
        Err(status) if status.code() == tonic::Code::FailedPrecondition => {
            return Err(WorkerError::Incompatible(status.message().to_owned()));
        }
        Err(status) => return Ok(SessionEnd::Lost(status.to_string())),
    };
    let heartbeat_every = match timeout(Duration::from_secs(10), inbound.message()).await {
        Ok(Ok(Some(v1::MasterMessage {
            kind: Some(master_message::Kind::Welcome(welcome)),
        }))) => Duration::from_millis(u64::from(welcome.heartbeat_interval_ms.max(50))),
        Ok(Err(status)) if status.code() == tonic::Code::Unauthenticated => {
            return Err(WorkerError::Unauthenticated);
        }
        Ok(Err(status)) if status.code() == tonic::Code::FailedPrecondition => {
            return Err(WorkerError::Incompatible(status.message().to_owned()));
        }
        other => {
            return Ok(SessionEnd::Lost(format!(
                "no welcome from the master: {other:?}"
            )));
        }
    };
    // Readiness line for people and for tests.
    println!(
        "poms-worker {}: connected to {}",
        config.worker_id, config.master
    );
    tracing::info!(master = %config.master, "connected");

    let draining = Arc::new(AtomicBool::new(false));
    let (work, work_rx) = mpsc::unbounded_channel::<v1::EvaluationBatch>();
    let compute = tokio::spawn(compute_loop(
        work_rx,
        outbox.clone(),
        config.threads,
        Arc::clone(&draining),
        Arc::clone(stats),
    ));
    let mut ticks = interval(heartbeat_every);
    let silence_limit = heartbeat_every * 10;
    let mut last_heard = Instant::now();

    let end = loop {
        tokio::select! {
            message = inbound.message() => match message {
                Ok(Some(v1::MasterMessage { kind: Some(master_message::Kind::Batch(batch)) })) => {
                    last_heard = Instant::now();
                    if work.send(batch).is_err() {
                        break SessionEnd::Lost("evaluator stopped".into());
                    }
                }
                Ok(Some(_)) => last_heard = Instant::now(),
                Ok(None) => break SessionEnd::Lost("the master closed the stream".into()),
                Err(status) => break SessionEnd::Lost(status.to_string()),
            },
            _ = ticks.tick() => {
                if last_heard.elapsed() > silence_limit {
                    break SessionEnd::Lost(format!("no word from the master for {silence_limit:?}"));
                }
                let _ = outbox.try_send(send_kind(worker_message::Kind::Heartbeat(v1::Heartbeat {})));
            }
            _ = shutdown.changed() => {
                tracing::info!("shutting down: finishing the batches held");
                draining.store(true, Ordering::SeqCst);
                break SessionEnd::Drained;
            }
        }
    };
    drop(work);
    match compute.await {
        Ok(Ok(())) => {}
        Ok(Err(fatal)) => return Err(fatal),
        Err(join) => return Ok(SessionEnd::Lost(format!("evaluator task failed: {join}"))),
    }
    if let SessionEnd::Drained = end {
        // Close our side and wait (bounded) for the master to close its side, so every
        // result is delivered before the process exits.
        drop(outbox);
        let _ = timeout(Duration::from_secs(10), async {
            while let Ok(Some(_)) = inbound.message().await {}
        })
        .await;
    }
    Ok(end)
}

/// Evaluates batches one at a time, in arrival order, and sends each result back.
async fn compute_loop(
    mut work: mpsc::UnboundedReceiver<v1::EvaluationBatch>,
    outbox: mpsc::Sender<v1::WorkerMessage>,
    threads: usize,
    draining: Arc<AtomicBool>,
    stats: Arc<Mutex<WorkerStats>>,
) -> Result<(), WorkerError> {
    while let Some(batch) = work.recv().await {
        if draining.load(Ordering::SeqCst) && outbox.is_closed() {
            break;
        }
        let result = tokio::task::spawn_blocking(move || evaluate(batch, threads))
            .await
            .map_err(|e| WorkerError::Incompatible(format!("evaluation task failed: {e}")))??;
        let policies = result.evaluations.len() as u64;
        if outbox
            .send(send_kind(worker_message::Kind::Result(result)))
            .await
            .is_err()
        {
            break;
        }
        {
            let mut stats = stats.lock().unwrap_or_else(|p| p.into_inner());
            stats.batches += 1;
            stats.policies += policies;
        }
        if !draining.load(Ordering::SeqCst) {
            let credit = send_kind(worker_message::Kind::Credit(v1::Credit { batches: 1 }));
            if outbox.send(credit).await.is_err() {
                break;
            }
        }
    }
    Ok(())
}

/// Runs one batch. A batch this build cannot run means master and worker disagree on the
/// protocol: that is fatal, not something to paper over with fake results.
fn evaluate(
    batch: v1::EvaluationBatch,
    threads: usize,
) -> Result<v1::EvaluationResult, WorkerError> {
    let kind = wire::env_from_wire(batch.env).ok_or_else(|| {
        WorkerError::Incompatible(format!(
            "batch {} names env {}, unknown to this worker",
            batch.batch_id, batch.env
        ))
    })?;
    let env = kind.spec();
    let param_count = batch.param_count as usize;
    let count = batch.count as usize;
    let values = poms_proto::unpack_f32(&batch.params, count.saturating_mul(param_count))
        .map_err(|e| WorkerError::Incompatible(format!("batch {}: {e}", batch.batch_id)))?;
    let policies: Vec<&[f32]> = if param_count == 0 {
        vec![&[][..]; count]
    } else {
        values.chunks_exact(param_count).collect()
    };
    let evaluations = crate::evaluate_batch(&env, batch.task_seed, &policies, threads);
    Ok(v1::EvaluationResult {
        batch_id: batch.batch_id,
        experiment_id: batch.experiment_id,
        evaluations: evaluations.iter().map(wire::evaluation_to_wire).collect(),
    })
}

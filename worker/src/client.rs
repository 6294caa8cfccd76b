//! The worker process: dial the master, hold one stream, evaluate what arrives, and keep
//! reconnecting (with capped exponential back-off) until told to stop.
//!
//! Flow control is credit based: the worker grants `prefetch` batches at the start and one
//! more with every result, so it never holds more than `prefetch` batches. Batches are
//! evaluated off the async runtime (which keeps heartbeats flowing) on the worker's
//! `threads` threads, several side by side when they are small: each takes as many threads
//! as it has policies, up to all of them. On shutdown the worker grants no more credit, finishes the
//! batches it holds, sends their results and closes its stream; the master re-queues
//! anything still outstanding.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use poms_proto::v1::workers_client::WorkersClient;
use poms_proto::v1::{self, master_message, worker_message};
use tokio::sync::{Semaphore, mpsc, watch};
use tokio::task::JoinSet;
use tokio::time::{Instant, interval, sleep, timeout};
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};

use poms_proto::auth::{self, BearerToken, TokenError};
use poms_proto::wire;

use crate::refits::Refits;

/// Everything a worker needs to know.
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    /// The master's URL, e.g. `http://127.0.0.1:50051` (`https://` with TLS).
    pub master: String,
    /// Name shown in the master's logs.
    pub worker_id: String,
    /// Rollout threads.
    pub threads: usize,
    /// Most batches held at once (evaluating or waiting); at most
    /// [`poms_proto::MAX_WORKER_CREDIT`] (larger values are clamped to it).
    pub prefetch: u32,
    /// Bearer token, if the master requires one.
    pub token: Option<String>,
    /// PEM CA certificate to trust for TLS (`https://` URLs).
    pub tls_ca: Option<Vec<u8>>,
    /// Longest wait between reconnection attempts.
    pub max_backoff: Duration,
    /// Largest message accepted from the master, bytes.
    pub max_message_bytes: usize,
    /// This build's golden rollouts (see `poms_envs::golden`), sent in `Hello`.
    pub golden: Vec<poms_envs::golden::GoldenRollout>,
    /// Whether to offer to train refits (`Hello.golden_refit`) for a master started with
    /// `--refits-on-workers`.
    pub refits: bool,
}

/// Why a worker stopped for good (transient failures are retried, not returned).
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// The master URL or TLS settings are unusable.
    #[error("bad master address or TLS settings: {0}")]
    Endpoint(#[from] tonic::transport::Error),
    /// The token cannot be sent.
    #[error(transparent)]
    Token(#[from] TokenError),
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
    if config.token.is_some() && auth::token_in_clear_to(&config.master) {
        auth::warn_token_in_clear(&format!("to {}", config.master));
    }
    if config.prefetch > poms_proto::MAX_WORKER_CREDIT {
        tracing::warn!(
            "--prefetch {} is more than the {} batches a master lets one worker hold; using {}",
            config.prefetch,
            poms_proto::MAX_WORKER_CREDIT,
            poms_proto::MAX_WORKER_CREDIT
        );
    }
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

/// How often to send heartbeats, and how long a silent master is waited for: the
/// master's interval (at least 50 ms) and its own drop timeout, or 10 intervals from a
/// master that does not send one.
fn silence_rules(welcome: &v1::Welcome) -> (Duration, Duration) {
    let every = Duration::from_millis(u64::from(welcome.heartbeat_interval_ms.max(50)));
    let limit = match welcome.heartbeat_timeout_ms {
        0 => every * 10,
        ms => Duration::from_millis(u64::from(ms)).max(every * 2),
    };
    (every, limit)
}

async fn session(
    channel: Channel,
    token: BearerToken,
    config: &WorkerConfig,
    mut shutdown: watch::Receiver<bool>,
    stats: &Arc<Mutex<WorkerStats>>,
) -> Result<SessionEnd, WorkerError> {
    let (outbox, outbox_rx) = mpsc::channel::<v1::WorkerMessage>(64);
    let mut hello = poms_proto::wire::hello(
        &config.worker_id,
        u32::try_from(config.threads).unwrap_or(u32::MAX),
        env!("CARGO_PKG_VERSION"),
        &config.golden,
    );
    if config.refits {
        hello.golden_refit = poms_manifold::golden::golden_refit_digest();
    }
    // The channel was just made with room for 64 messages: these two cannot fail.
    let _ = outbox.try_send(send_kind(worker_message::Kind::Hello(hello)));
    let _ = outbox.try_send(send_kind(worker_message::Kind::Credit(v1::Credit {
        batches: config.prefetch.clamp(1, poms_proto::MAX_WORKER_CREDIT),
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
    let (heartbeat_every, silence_limit, credit_in_results) =
        match timeout(Duration::from_secs(10), inbound.message()).await {
            Ok(Ok(Some(v1::MasterMessage {
                kind: Some(master_message::Kind::Welcome(welcome)),
            }))) => {
                let (every, limit) = silence_rules(&welcome);
                (every, limit, welcome.credit_in_results)
            }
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
        credit_in_results,
        Arc::clone(&draining),
        Arc::clone(stats),
    ));
    let mut ticks = interval(heartbeat_every);
    let mut last_heard = Instant::now();
    let refits = Refits::new(config.max_message_bytes);

    let end = loop {
        tokio::select! {
            message = inbound.message() => match message {
                Ok(Some(v1::MasterMessage { kind: Some(master_message::Kind::Batch(batch)) })) => {
                    last_heard = Instant::now();
                    if work.send(batch).is_err() {
                        break SessionEnd::Lost("evaluator stopped".into());
                    }
                }
                Ok(Some(v1::MasterMessage { kind: Some(master_message::Kind::Refit(job)) })) => {
                    last_heard = Instant::now();
                    refits.start(job, outbox.clone());
                }
                Ok(Some(v1::MasterMessage { kind: Some(master_message::Kind::RefitCancel(cancel)) })) => {
                    last_heard = Instant::now();
                    refits.cancel(cancel.job_id);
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
    refits.cancel_all();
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
/// Evaluates the batches that arrive; see [`compute_loop_with`].
async fn compute_loop(
    work: mpsc::UnboundedReceiver<v1::EvaluationBatch>,
    outbox: mpsc::Sender<v1::WorkerMessage>,
    threads: usize,
    credit_in_results: bool,
    draining: Arc<AtomicBool>,
    stats: Arc<Mutex<WorkerStats>>,
) -> Result<(), WorkerError> {
    compute_loop_with(
        work,
        outbox,
        threads,
        credit_in_results,
        draining,
        stats,
        evaluate,
    )
    .await
}

/// Evaluates the batches that arrive with `evaluate`, each on as many of the `threads` as
/// it has policies (at least one), so small batches run side by side: a master with
/// hundreds of threads connected cuts one-policy chunks, and an 8-thread worker then runs
/// eight at once instead of one. Each result goes back when its batch is done, with one
/// more credit unless draining (inside the result when `credit_in_results`, the master
/// having said it takes that, else as a `Credit` message after it); the master matches
/// results by batch id, so their order does not matter. Returns once `work` closes and every batch taken has been answered,
/// or at the first evaluation that fails.
async fn compute_loop_with<F>(
    mut work: mpsc::UnboundedReceiver<v1::EvaluationBatch>,
    outbox: mpsc::Sender<v1::WorkerMessage>,
    threads: usize,
    credit_in_results: bool,
    draining: Arc<AtomicBool>,
    stats: Arc<Mutex<WorkerStats>>,
    evaluate: F,
) -> Result<(), WorkerError>
where
    F: Fn(v1::EvaluationBatch, usize) -> Result<v1::EvaluationResult, WorkerError>
        + Copy
        + Send
        + 'static,
{
    let threads = threads.max(1);
    let free_threads = Arc::new(Semaphore::new(threads));
    let mut running: JoinSet<Result<(), WorkerError>> = JoinSet::new();
    let mut outcome = Ok(());
    loop {
        tokio::select! {
            Some(done) = running.join_next(), if !running.is_empty() => {
                if let Err(e) = flatten(done) {
                    outcome = Err(e);
                    break;
                }
            }
            batch = work.recv() => {
                let Some(batch) = batch else { break };
                if draining.load(Ordering::SeqCst) && outbox.is_closed() {
                    break;
                }
                let share = (batch.count as usize).clamp(1, threads);
                let permits = u32::try_from(share).unwrap_or(u32::MAX);
                let Ok(permit) = Arc::clone(&free_threads).acquire_many_owned(permits).await else {
                    break; // never closed
                };
                let (outbox, draining, stats) =
                    (outbox.clone(), Arc::clone(&draining), Arc::clone(&stats));
                running.spawn(async move {
                    let mut result = tokio::task::spawn_blocking(move || evaluate(batch, share))
                        .await
                        .map_err(task_failed)??;
                    drop(permit);
                    let policies = result.evaluations.len() as u64;
                    let more = !draining.load(Ordering::SeqCst);
                    if more && credit_in_results {
                        result.credit = 1;
                    }
                    if outbox
                        .send(send_kind(worker_message::Kind::Result(result)))
                        .await
                        .is_err()
                    {
                        return Ok(()); // the stream is going away; the session ends it
                    }
                    {
                        let mut stats = stats.lock().unwrap_or_else(|p| p.into_inner());
                        stats.batches += 1;
                        stats.policies += policies;
                    }
                    if more && !credit_in_results {
                        let credit =
                            send_kind(worker_message::Kind::Credit(v1::Credit { batches: 1 }));
                        let _ = outbox.send(credit).await;
                    }
                    Ok(())
                });
            }
        }
    }
    // What was taken is answered before the loop ends (a draining worker finishes its
    // batches); after a failure the rest are only waited for.
    while let Some(done) = running.join_next().await {
        if let Err(e) = flatten(done)
            && outcome.is_ok()
        {
            outcome = Err(e);
        }
    }
    outcome
}

/// A finished evaluation task's outcome, a panic in it counted as a failure.
fn flatten(
    done: Result<Result<(), WorkerError>, tokio::task::JoinError>,
) -> Result<(), WorkerError> {
    done.map_err(task_failed)?
}

/// An evaluation task that panicked or was cancelled.
fn task_failed(e: tokio::task::JoinError) -> WorkerError {
    WorkerError::Incompatible(format!("evaluation task failed: {e}"))
}

/// Runs one batch. A batch this build cannot run as its header describes it (an unknown
/// env, a parameter count other than the env's, a byte length that does not match) means
/// master and worker disagree on the protocol: it is checked before anything is allocated
/// for it, logged, and answered with no evaluations, which the master takes as "this
/// worker cannot run it" (it tries another worker, and fails the experiment with a message
/// if none can). Fake results would be worse: they would enter the archive.
fn evaluate(
    batch: v1::EvaluationBatch,
    threads: usize,
) -> Result<v1::EvaluationResult, WorkerError> {
    let env = match wire::check_batch(&batch) {
        Ok(env) => env,
        Err(problem) => {
            tracing::error!(batch = batch.batch_id, experiment = %batch.experiment_id, "cannot run this batch: {problem}");
            return Ok(v1::EvaluationResult {
                batch_id: batch.batch_id,
                experiment_id: batch.experiment_id,
                evaluations: Vec::new(),
                credit: 0,
            });
        }
    };
    let param_count = env.param_count();
    let values = poms_proto::unpack_f32(&batch.params, batch.count as usize * param_count)
        .map_err(|e| WorkerError::Incompatible(format!("batch {}: {e}", batch.batch_id)))?;
    // check_batch refused a zero parameter count (no env has one), so chunks are whole
    // policies.
    let policies: Vec<&[f32]> = values.chunks_exact(param_count.max(1)).collect();
    let evaluations = poms_envs::evaluate_batch(&env, batch.task_seed, &policies, threads);
    Ok(v1::EvaluationResult {
        batch_id: batch.batch_id,
        experiment_id: batch.experiment_id,
        evaluations: evaluations.iter().map(wire::evaluation_to_wire).collect(),
        credit: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What the fake evaluator saw: batches in flight now, the most at once, the thread
    /// shares it was given.
    static SEEN: Mutex<(usize, usize, Vec<usize>)> = Mutex::new((0, 0, Vec::new()));
    static CHANGED: std::sync::Condvar = std::sync::Condvar::new();

    /// Holds each batch until `count` batches are in flight at once (or 10 s pass), so
    /// only batches that run side by side all get through quickly.
    fn side_by_side(
        batch: v1::EvaluationBatch,
        share: usize,
    ) -> Result<v1::EvaluationResult, WorkerError> {
        let mut seen = SEEN.lock().unwrap_or_else(|p| p.into_inner());
        seen.0 += 1;
        seen.1 = seen.1.max(seen.0);
        seen.2.push(share);
        CHANGED.notify_all();
        let want = batch.task_seed as usize;
        let (mut seen, _) = CHANGED
            .wait_timeout_while(seen, Duration::from_secs(10), |s| s.1 < want)
            .unwrap_or_else(|p| p.into_inner());
        seen.0 -= 1;
        Ok(v1::EvaluationResult {
            batch_id: batch.batch_id,
            experiment_id: batch.experiment_id,
            evaluations: Vec::new(),
            credit: 0,
        })
    }

    /// Answers at once, with no evaluations (what is sent back is all that is looked at).
    fn instantly(
        batch: v1::EvaluationBatch,
        _: usize,
    ) -> Result<v1::EvaluationResult, WorkerError> {
        Ok(v1::EvaluationResult {
            batch_id: batch.batch_id,
            experiment_id: batch.experiment_id,
            evaluations: Vec::new(),
            credit: 0,
        })
    }

    /// Results and credit messages sent for three batches, `(in_results, draining)`.
    async fn credit_sent(in_results: bool, draining: bool) -> (Vec<u32>, u32) {
        let (work_tx, work_rx) = mpsc::unbounded_channel();
        let (outbox, mut sent) = mpsc::channel(64);
        for id in 0..3 {
            let mut one = batch(1, 1, 4);
            one.batch_id = id;
            work_tx.send(one).expect("queued");
        }
        drop(work_tx);
        let stats = Arc::new(Mutex::new(WorkerStats::default()));
        let done = compute_loop_with(
            work_rx,
            outbox,
            2,
            in_results,
            Arc::new(AtomicBool::new(draining)),
            stats,
            instantly,
        )
        .await;
        assert!(done.is_ok(), "{done:?}");
        let (mut in_result, mut messages) = (Vec::new(), 0);
        while let Ok(message) = sent.try_recv() {
            match message.kind {
                Some(worker_message::Kind::Result(r)) => in_result.push(r.credit),
                Some(worker_message::Kind::Credit(c)) => messages += c.batches,
                other => panic!("unexpected {other:?}"),
            }
        }
        (in_result, messages)
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn credit_rides_in_results_only_for_a_master_that_takes_it() {
        assert_eq!(credit_sent(true, false).await, (vec![1, 1, 1], 0));
        assert_eq!(credit_sent(false, false).await, (vec![0, 0, 0], 3));
        // A draining worker asks for nothing more either way.
        assert_eq!(credit_sent(true, true).await, (vec![0, 0, 0], 0));
        assert_eq!(credit_sent(false, true).await, (vec![0, 0, 0], 0));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn small_batches_run_side_by_side_on_the_worker_s_threads() {
        let (work_tx, work_rx) = mpsc::unbounded_channel();
        let (outbox, mut sent) = mpsc::channel(64);
        // Four one-policy batches on four threads: all four at once. `task_seed` tells
        // the fake evaluator how many to wait for.
        for id in 0..4 {
            let mut one = batch(1, 1, 4);
            one.batch_id = id;
            one.task_seed = 4;
            work_tx.send(one).expect("queued");
        }
        // Then a batch bigger than the worker: all four threads.
        let mut big = batch(10, 1, 40);
        big.batch_id = 9;
        big.task_seed = 0;
        work_tx.send(big).expect("queued");
        drop(work_tx);
        let stats = Arc::new(Mutex::new(WorkerStats::default()));
        let done = compute_loop_with(
            work_rx,
            outbox,
            4,
            false,
            Arc::new(AtomicBool::new(false)),
            Arc::clone(&stats),
            side_by_side,
        )
        .await;
        assert!(done.is_ok(), "{done:?}");
        let seen = SEEN.lock().unwrap_or_else(|p| p.into_inner()).clone();
        assert_eq!(seen.1, 4, "four one-policy batches ran at once");
        assert_eq!(seen.2.iter().filter(|s| **s == 1).count(), 4);
        assert_eq!(
            seen.2.last(),
            Some(&4),
            "a 10-policy batch takes all 4 threads"
        );
        let (mut results, mut credits) = (Vec::new(), 0);
        while let Ok(message) = sent.try_recv() {
            match message.kind {
                Some(worker_message::Kind::Result(r)) => results.push(r.batch_id),
                Some(worker_message::Kind::Credit(c)) => credits += c.batches,
                other => panic!("unexpected {other:?}"),
            }
        }
        results.sort_unstable();
        assert_eq!(results, vec![0, 1, 2, 3, 9], "each batch answered once");
        assert_eq!(credits, 5, "one credit per result");
        assert_eq!(read(&stats).batches, 5);
    }

    #[test]
    fn a_silent_master_is_waited_for_as_long_as_it_waits_for_us() {
        let welcome = |interval, timeout| v1::Welcome {
            heartbeat_interval_ms: interval,
            heartbeat_timeout_ms: timeout,
            version: String::new(),
            credit_in_results: true,
        };
        let ms = Duration::from_millis;
        assert_eq!(
            silence_rules(&welcome(1000, 10_000)),
            (ms(1000), ms(10_000))
        );
        assert_eq!(silence_rules(&welcome(200, 3_000)), (ms(200), ms(3_000)));
        // An older master sends no timeout: ten intervals, as before.
        assert_eq!(silence_rules(&welcome(1000, 0)), (ms(1000), ms(10_000)));
        // Never shorter than two intervals, never a zero interval.
        assert_eq!(silence_rules(&welcome(1000, 1)), (ms(1000), ms(2000)));
        assert_eq!(silence_rules(&welcome(0, 0)), (ms(50), ms(500)));
    }
    use poms_envs::EnvKind;

    fn batch(count: u32, param_count: u32, bytes: usize) -> v1::EvaluationBatch {
        v1::EvaluationBatch {
            batch_id: 3,
            experiment_id: "e".into(),
            env: wire::env_to_wire(EnvKind::Striker2d) as i32,
            task_seed: 0,
            param_count,
            count,
            params: vec![0u8; bytes].into(),
        }
    }

    #[test]
    fn a_batch_with_a_wrong_header_is_answered_empty_without_allocating() {
        let params = EnvKind::Striker2d.spec().param_count() as u32;
        let good = evaluate(batch(2, params, 2 * params as usize * 4), 1).expect("runs");
        assert_eq!(good.evaluations.len(), 2);
        for bad in [
            // A count that would allocate terabytes if believed.
            batch(u32::MAX, params, 8),
            batch(u32::MAX, 0, 0),
            batch(2, params + 1, 2 * (params as usize + 1) * 4),
            batch(2, params, 7),
            v1::EvaluationBatch {
                env: 42,
                ..batch(1, params, params as usize * 4)
            },
        ] {
            let answer = evaluate(bad, 1).expect("answered, not fatal");
            assert_eq!(answer.batch_id, 3);
            assert!(answer.evaluations.is_empty());
        }
    }
}

//! The `Workers` gRPC service: one stream per worker, bridged to the [`Dispatcher`].

use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use poms_proto::v1::{self, master_message, worker_message};
use tokio::sync::{mpsc, watch};
use tokio::time::{Instant, interval, timeout};
use tokio_stream::Stream;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::UnboundedReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use poms_envs::golden::GoldenRollout;

use super::dispatcher::{Dispatcher, ResultOutcome};

/// Bad results in a row (malformed, or for a batch the worker does not hold) after which a
/// worker is disconnected. An honest worker sends neither: its results come from the same
/// code as everyone's, and it answers only what it was sent. Three leaves room for a
/// one-off glitch while a worker sending garbage stops costing work after three batches;
/// it may reconnect, and its batches went to others in the meantime.
pub const MAX_BAD_RESULTS_IN_A_ROW: u32 = 3;

/// Timing of the worker streams.
#[derive(Debug, Clone, Copy)]
pub struct Heartbeats {
    /// How often both sides send a heartbeat.
    pub interval: Duration,
    /// Silence after which a worker counts as gone and its batches are re-queued.
    pub timeout: Duration,
}

/// Whole milliseconds of `d`, saturated at `u32::MAX` (about 50 days).
fn millis_u32(d: Duration) -> u32 {
    u32::try_from(d.as_millis()).unwrap_or(u32::MAX)
}

/// Serves worker streams.
#[derive(Debug, Clone)]
pub struct WorkersApi {
    dispatcher: Arc<Dispatcher>,
    heartbeats: Heartbeats,
    stopping: watch::Receiver<bool>,
    /// This build's golden rollouts, which every joining worker must reproduce.
    golden: Arc<Vec<GoldenRollout>>,
}

impl WorkersApi {
    /// Bridges worker streams to `dispatcher`; every stream ends once `stopping` turns
    /// true, so a graceful shutdown does not wait on workers that never hang up.
    pub fn new(
        dispatcher: Arc<Dispatcher>,
        heartbeats: Heartbeats,
        stopping: watch::Receiver<bool>,
    ) -> Self {
        Self {
            dispatcher,
            heartbeats,
            stopping,
            golden: Arc::new(poms_envs::golden::golden_rollouts()),
        }
    }
}

/// Why a worker's `Hello` is refused beyond its version, or `None` to let it join: its
/// golden rollouts must match this build's to the bit (else its results would differ from
/// the embedded run's), and it must not be one found returning wrong results.
fn refusal(hello: &v1::Hello, ours: &[GoldenRollout], dispatcher: &Dispatcher) -> Option<String> {
    let name = printable_name(&hello.worker_id);
    if let Some(reason) = dispatcher.banned(&name) {
        return Some(format!(
            "worker {name} is refused for the rest of this master's life: {reason}"
        ));
    }
    let theirs = match poms_proto::wire::goldens_from_wire(&hello.golden) {
        Ok(theirs) => theirs,
        Err(problem) => {
            return Some(format!(
                "worker {name}: malformed golden rollouts: {problem}"
            ));
        }
    };
    let difference = poms_envs::golden::compare(ours, &theirs).err()?;
    let build: String = hello
        .build
        .chars()
        .take(200)
        .filter(|c| !c.is_control())
        .collect();
    Some(format!(
        "worker {name}'s golden rollout differs from this master's, so its results would \
         not be the embedded run's: {difference} (worker build: {}; master build: {}); run \
         the master's build, on a CPU whose floating point agrees",
        if build.is_empty() {
            "not reported"
        } else {
            &build
        },
        poms_envs::golden::BUILD_FINGERPRINT
    ))
}

/// Longest worker name kept for the logs, characters.
const MAX_NAME_CHARS: usize = 64;

/// `name` cut to [`MAX_NAME_CHARS`] with control characters replaced, so a worker cannot
/// forge or flood log lines through its name.
fn printable_name(name: &str) -> String {
    let name: String = name
        .chars()
        .take(MAX_NAME_CHARS)
        .map(|c| if c.is_control() { '?' } else { c })
        .collect();
    if name.is_empty() {
        "(unnamed)".to_owned()
    } else {
        name
    }
}

type MasterStream = Pin<Box<dyn Stream<Item = Result<v1::MasterMessage, Status>> + Send>>;

fn master_kind(kind: master_message::Kind) -> v1::MasterMessage {
    v1::MasterMessage { kind: Some(kind) }
}

#[tonic::async_trait]
impl v1::workers_server::Workers for WorkersApi {
    type JoinStream = MasterStream;

    async fn join(
        &self,
        request: Request<Streaming<v1::WorkerMessage>>,
    ) -> Result<Response<Self::JoinStream>, Status> {
        let mut inbound = request.into_inner();
        let hello = match timeout(Duration::from_secs(10), inbound.message()).await {
            Ok(Ok(Some(v1::WorkerMessage {
                kind: Some(worker_message::Kind::Hello(hello)),
            }))) => hello,
            Ok(Err(status)) => return Err(status),
            Err(_) => return Err(Status::deadline_exceeded("no hello within 10 s")),
            Ok(_) => {
                return Err(Status::invalid_argument(
                    "the first message must be a hello",
                ));
            }
        };
        let ours = env!("CARGO_PKG_VERSION");
        if !poms_proto::wire::compatible_versions(&hello.version, ours) {
            return Err(Status::failed_precondition(format!(
                "worker version {} cannot serve master version {ours}",
                hello.version
            )));
        }
        if let Some(why) = refusal(&hello, &self.golden, &self.dispatcher) {
            tracing::warn!("worker refused: {why}");
            return Err(Status::failed_precondition(why));
        }
        // The name goes into every log line about this worker: keep it short and printable.
        let mut hello = hello;
        hello.worker_id = printable_name(&hello.worker_id);
        let (outbox, outbox_rx) = mpsc::unbounded_channel();
        let _ = outbox.send(master_kind(master_message::Kind::Welcome(v1::Welcome {
            heartbeat_interval_ms: millis_u32(self.heartbeats.interval),
            version: ours.to_owned(),
            heartbeat_timeout_ms: millis_u32(self.heartbeats.timeout),
            credit_in_results: true,
        })));
        let worker = self
            .dispatcher
            .add_worker(&hello.worker_id, hello.threads, outbox.clone());
        let takes_refits = self.dispatcher.refits().add_worker(
            worker,
            &hello.worker_id,
            hello.golden_refit,
            outbox.clone(),
        );
        let mut condemned = self.dispatcher.disconnect_signal(worker);
        tracing::info!(worker = %hello.worker_id, threads = hello.threads, takes_refits, build = %hello.build.chars().take(200).collect::<String>(), "worker joined");
        let dispatcher = Arc::clone(&self.dispatcher);
        let heartbeats = self.heartbeats;
        let mut stopping = self.stopping.clone();
        tokio::spawn(async move {
            let mut ticks = interval(heartbeats.interval);
            let mut last_heard = Instant::now();
            let mut bad_in_a_row = 0u32;
            let mut warned_cap = false;
            let name = &hello.worker_id;
            let why = loop {
                tokio::select! {
                    message = inbound.message() => match message {
                        Ok(Some(message)) => {
                            last_heard = Instant::now();
                            match message.kind {
                                Some(worker_message::Kind::Credit(credit)) => {
                                    let grant = dispatcher.grant(worker, credit.batches);
                                    if grant.capped && !warned_cap {
                                        warned_cap = true;
                                        tracing::warn!(worker = %name, asked = credit.batches, cap = poms_proto::MAX_WORKER_CREDIT, "credit capped: a worker holds at most {} batches", poms_proto::MAX_WORKER_CREDIT);
                                    }
                                }
                                Some(worker_message::Kind::Result(result)) => {
                                    let batch = result.batch_id;
                                    let bad = match dispatcher.complete(worker, &result) {
                                        ResultOutcome::Accepted | ResultOutcome::Dropped => None,
                                        ResultOutcome::Refused(problem) => {
                                            tracing::warn!(worker = %name, batch, %problem, "batch refused; re-queued for another worker");
                                            None
                                        }
                                        ResultOutcome::NotHeld => {
                                            tracing::warn!(worker = %name, batch, "result for a batch this worker does not hold; dropped");
                                            Some(format!("a result for batch {batch}, which it does not hold"))
                                        }
                                        ResultOutcome::Rejected(problem) => {
                                            tracing::warn!(worker = %name, batch, %problem, "malformed result rejected; batch re-queued");
                                            Some(format!("a malformed result for batch {batch} ({problem})"))
                                        }
                                    };
                                    match bad {
                                        None => bad_in_a_row = 0,
                                        Some(last) => {
                                            bad_in_a_row += 1;
                                            if bad_in_a_row >= MAX_BAD_RESULTS_IN_A_ROW {
                                                break format!("disconnected: {bad_in_a_row} bad results in a row, the last {last}");
                                            }
                                        }
                                    }
                                }
                                Some(worker_message::Kind::RefitEpoch(report)) => {
                                    dispatcher.refits().epoch(worker, &report);
                                }
                                Some(worker_message::Kind::RefitKept(kept)) => {
                                    let job = kept.job_id;
                                    if !dispatcher.refits().kept(worker, kept) {
                                        tracing::warn!(worker = %name, job, "refit snapshot for a job this worker does not hold; dropped");
                                    }
                                }
                                Some(worker_message::Kind::RefitDone(done)) => {
                                    let job = done.job_id;
                                    if !dispatcher.refits().done(worker, done) {
                                        tracing::warn!(worker = %name, job, "refit answer for a job this worker does not hold; dropped");
                                    }
                                }
                                Some(worker_message::Kind::Heartbeat(_)) | None => {}
                                Some(worker_message::Kind::Hello(_)) => {
                                    break "disconnected: a second hello".to_owned();
                                }
                            }
                        }
                        Ok(None) => break "stream closed".to_owned(),
                        Err(status) => break format!("stream failed: {status}"),
                    },
                    _ = stopping.wait_for(|stop| *stop) => {
                        break "the master is shutting down".to_owned();
                    }
                    Ok(reason) = async { condemned.as_mut().expect("guarded").await }, if condemned.is_some() => {
                        break format!("disconnected and refused from now on: {reason}");
                    }
                    _ = ticks.tick() => {
                        if last_heard.elapsed() > heartbeats.timeout {
                            break format!("silent for {:?}", heartbeats.timeout);
                        }
                        let _ = outbox.send(master_kind(master_message::Kind::Heartbeat(v1::Heartbeat {})));
                    }
                }
            };
            dispatcher.refits().remove_worker(worker);
            let requeued = dispatcher.remove_worker(worker);
            if why.starts_with("disconnected") {
                tracing::warn!(worker = %hello.worker_id, requeued, "worker {why}");
            } else {
                tracing::info!(worker = %hello.worker_id, requeued, "worker left: {why}");
            }
            // Dropping `outbox` (and the dispatcher's copy, gone with the worker) ends
            // the response stream.
        });
        let stream = UnboundedReceiverStream::new(outbox_rx).map(Ok::<_, Status>);
        Ok(Response::new(Box::pin(stream)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worker_names_are_short_and_printable() {
        assert_eq!(printable_name("w0"), "w0");
        assert_eq!(printable_name("a\nforged line"), "a?forged line");
        assert_eq!(printable_name(""), "(unnamed)");
        assert_eq!(printable_name(&"x".repeat(10_000)).len(), MAX_NAME_CHARS);
    }
}

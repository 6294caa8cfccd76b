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

use super::dispatcher::{Dispatcher, ResultOutcome};

/// Timing of the worker streams.
#[derive(Debug, Clone, Copy)]
pub struct Heartbeats {
    /// How often both sides send a heartbeat.
    pub interval: Duration,
    /// Silence after which a worker counts as gone and its batches are re-queued.
    pub timeout: Duration,
}

/// Serves worker streams.
#[derive(Debug, Clone)]
pub struct WorkersApi {
    dispatcher: Arc<Dispatcher>,
    heartbeats: Heartbeats,
    stopping: watch::Receiver<bool>,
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
        }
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
        if !poms_worker::wire::compatible_versions(&hello.version, ours) {
            return Err(Status::failed_precondition(format!(
                "worker version {} cannot serve master version {ours}",
                hello.version
            )));
        }
        let (outbox, outbox_rx) = mpsc::unbounded_channel();
        let _ = outbox.send(master_kind(master_message::Kind::Welcome(v1::Welcome {
            heartbeat_interval_ms: self.heartbeats.interval.as_millis() as u32,
            version: ours.to_owned(),
        })));
        let worker = self
            .dispatcher
            .add_worker(&hello.worker_id, hello.threads, outbox.clone());
        tracing::info!(worker = %hello.worker_id, threads = hello.threads, "worker joined");
        let dispatcher = Arc::clone(&self.dispatcher);
        let heartbeats = self.heartbeats;
        let mut stopping = self.stopping.clone();
        tokio::spawn(async move {
            let mut ticks = interval(heartbeats.interval);
            let mut last_heard = Instant::now();
            let why = loop {
                tokio::select! {
                    message = inbound.message() => match message {
                        Ok(Some(message)) => {
                            last_heard = Instant::now();
                            match message.kind {
                                Some(worker_message::Kind::Credit(credit)) => {
                                    dispatcher.grant(worker, credit.batches);
                                }
                                Some(worker_message::Kind::Result(result)) => {
                                    if let ResultOutcome::Rejected(problem) = dispatcher.complete(worker, &result) {
                                        tracing::warn!(worker = %hello.worker_id, batch = result.batch_id, %problem, "malformed result rejected; batch re-queued");
                                    }
                                }
                                Some(worker_message::Kind::Heartbeat(_)) | None => {}
                                Some(worker_message::Kind::Hello(_)) => {
                                    break "a second hello".to_owned();
                                }
                            }
                        }
                        Ok(None) => break "stream closed".to_owned(),
                        Err(status) => break format!("stream failed: {status}"),
                    },
                    _ = stopping.wait_for(|stop| *stop) => {
                        break "the master is shutting down".to_owned();
                    }
                    _ = ticks.tick() => {
                        if last_heard.elapsed() > heartbeats.timeout {
                            break format!("silent for {:?}", heartbeats.timeout);
                        }
                        let _ = outbox.send(master_kind(master_message::Kind::Heartbeat(v1::Heartbeat {})));
                    }
                }
            };
            let requeued = dispatcher.remove_worker(worker);
            tracing::info!(worker = %hello.worker_id, requeued, "worker left: {why}");
            // Dropping `outbox` (and the dispatcher's copy, gone with the worker) ends
            // the response stream.
        });
        let stream = UnboundedReceiverStream::new(outbox_rx).map(Ok::<_, Status>);
        Ok(Response::new(Box::pin(stream)))
    }
}

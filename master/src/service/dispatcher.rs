//! The dispatcher: batches waiting for workers, batches in flight, and the workers' credit.
//!
//! Every evaluator request is cut into chunks, each with a batch id unique for the life of
//! the master. A chunk is in exactly one place: the queue, or in flight at one worker.
//! A result is accepted only from the worker that holds the chunk and only once; anything
//! else (a late result after a re-queue, a duplicate) is dropped. A malformed result, or
//! a worker that goes away, puts the chunk back at the front of the queue. All state sits
//! behind one mutex and every change ends with `pump`, which hands queued chunks to
//! workers with spare credit, so there is no dispatcher task to keep alive.

use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::sync::Mutex;
use std::sync::mpsc;

use poms_envs::{EnvSpec, Evaluation};
use poms_proto::v1;
use tokio::sync::mpsc::UnboundedSender;

/// One answered chunk, delivered to the evaluator that asked for it.
#[derive(Debug)]
pub struct ChunkReply {
    /// Index of the chunk's first policy in the evaluator's batch.
    pub offset: usize,
    /// One evaluation per policy of the chunk.
    pub evaluations: Vec<Evaluation>,
}

/// A connected worker, as the dispatcher tracks it.
pub type WorkerId = u64;

struct Chunk {
    message: v1::EvaluationBatch,
    env: EnvSpec,
    offset: usize,
    reply: mpsc::Sender<ChunkReply>,
    holder: Option<WorkerId>,
}

struct Worker {
    name: String,
    threads: u32,
    credits: u32,
    holding: HashSet<u64>,
    outbox: UnboundedSender<v1::MasterMessage>,
}

#[derive(Default)]
struct State {
    next_batch_id: u64,
    next_worker_id: WorkerId,
    queue: VecDeque<u64>,
    chunks: HashMap<u64, Chunk>,
    workers: BTreeMap<WorkerId, Worker>,
    counters: Counters,
}

/// Running totals, for logs and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Chunks handed to a worker (re-sends included).
    pub sent: u64,
    /// Results accepted.
    pub accepted: u64,
    /// Results dropped as duplicates or for chunks the worker no longer holds.
    pub dropped: u64,
    /// Results rejected as malformed (their chunk was re-queued).
    pub rejected: u64,
    /// Chunks re-queued because their worker left.
    pub requeued: u64,
}

/// What became of one result a worker sent.
#[derive(Debug, Clone, PartialEq)]
pub enum ResultOutcome {
    /// Accepted and delivered.
    Accepted,
    /// Not held by this worker (a duplicate, or already re-sent elsewhere): ignored.
    Dropped,
    /// Malformed: the chunk is queued again.
    Rejected(String),
}

/// Shared by the worker streams and the remote evaluators.
#[derive(Default)]
pub struct Dispatcher {
    state: Mutex<State>,
}

impl std::fmt::Debug for Dispatcher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let state = self.lock();
        f.debug_struct("Dispatcher")
            .field("queued", &state.queue.len())
            .field("chunks", &state.chunks.len())
            .field("workers", &state.workers.len())
            .finish()
    }
}

impl Dispatcher {
    /// An empty dispatcher.
    pub fn new() -> Self {
        Self::default()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        // A panic while holding the lock leaves consistent state (every change is
        // completed before anything can panic), so a poisoned lock is still usable.
        self.state
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Total rollout threads of the connected workers.
    pub fn worker_threads(&self) -> u32 {
        self.lock().workers.values().map(|w| w.threads.max(1)).sum()
    }

    /// Number of connected workers.
    pub fn worker_count(&self) -> usize {
        self.lock().workers.len()
    }

    /// The running totals.
    pub fn counters(&self) -> Counters {
        self.lock().counters
    }

    /// Queues `policies` for evaluation in chunks of at most `chunk_size`, returning the
    /// chunk ids (to abandon them later) and the channel their replies arrive on.
    pub fn submit(
        &self,
        experiment_id: &str,
        env: &EnvSpec,
        task_seed: u64,
        policies: &[Vec<f32>],
        chunk_size: usize,
    ) -> (Vec<u64>, mpsc::Receiver<ChunkReply>) {
        let (reply, replies) = mpsc::channel();
        let param_count = env.param_count();
        let mut state = self.lock();
        let mut ids = Vec::new();
        for (index, chunk) in policies.chunks(chunk_size.max(1)).enumerate() {
            let mut params = Vec::with_capacity(chunk.len() * param_count * 4);
            for policy in chunk {
                poms_proto::pack_f32(policy, &mut params);
            }
            let batch_id = state.next_batch_id;
            state.next_batch_id += 1;
            let message = v1::EvaluationBatch {
                batch_id,
                experiment_id: experiment_id.to_owned(),
                env: poms_worker::wire::env_to_wire(env.kind) as i32,
                task_seed,
                param_count: param_count as u32,
                count: chunk.len() as u32,
                params: params.into(),
            };
            state.chunks.insert(
                batch_id,
                Chunk {
                    message,
                    env: env.clone(),
                    offset: index * chunk_size.max(1),
                    reply: reply.clone(),
                    holder: None,
                },
            );
            state.queue.push_back(batch_id);
            ids.push(batch_id);
        }
        pump(&mut state);
        (ids, replies)
    }

    /// Forgets chunks nobody waits for any more (a cancelled experiment).
    pub fn abandon(&self, batch_ids: &[u64]) {
        let mut state = self.lock();
        for id in batch_ids {
            if let Some(chunk) = state.chunks.remove(id)
                && let Some(holder) = chunk.holder
                && let Some(worker) = state.workers.get_mut(&holder)
            {
                worker.holding.remove(id);
            }
        }
        state.queue.retain(|id| !batch_ids.contains(id));
    }

    /// Registers a worker stream; batches for it go to `outbox`.
    pub fn add_worker(
        &self,
        name: &str,
        threads: u32,
        outbox: UnboundedSender<v1::MasterMessage>,
    ) -> WorkerId {
        let mut state = self.lock();
        let id = state.next_worker_id;
        state.next_worker_id += 1;
        state.workers.insert(
            id,
            Worker {
                name: name.to_owned(),
                threads,
                credits: 0,
                holding: HashSet::new(),
                outbox,
            },
        );
        id
    }

    /// The worker grants `batches` more credit.
    pub fn grant(&self, worker: WorkerId, batches: u32) {
        let mut state = self.lock();
        if let Some(w) = state.workers.get_mut(&worker) {
            w.credits = w.credits.saturating_add(batches);
        }
        pump(&mut state);
    }

    /// A worker's stream ended or went silent: everything it held goes back to the front
    /// of the queue. Returns how many chunks were re-queued.
    pub fn remove_worker(&self, worker: WorkerId) -> usize {
        let mut state = self.lock();
        let Some(gone) = state.workers.remove(&worker) else {
            return 0;
        };
        let mut held: Vec<u64> = gone.holding.into_iter().collect();
        held.sort_unstable_by(|a, b| b.cmp(a));
        for id in &held {
            if let Some(chunk) = state.chunks.get_mut(id) {
                chunk.holder = None;
                state.queue.push_front(*id);
            }
        }
        state.counters.requeued += held.len() as u64;
        if !held.is_empty() {
            tracing::warn!(worker = %gone.name, chunks = held.len(), "worker left; re-queued its batches");
        }
        pump(&mut state);
        held.len()
    }

    /// Takes one result from `worker`.
    pub fn complete(&self, worker: WorkerId, result: &v1::EvaluationResult) -> ResultOutcome {
        let mut state = self.lock();
        let held = state
            .chunks
            .get(&result.batch_id)
            .is_some_and(|c| c.holder == Some(worker));
        if !held {
            state.counters.dropped += 1;
            return ResultOutcome::Dropped;
        }
        let Some(chunk) = state.chunks.get(&result.batch_id) else {
            return ResultOutcome::Dropped;
        };
        match parse_result(chunk, result) {
            Ok(evaluations) => {
                if let Some(chunk) = state.chunks.remove(&result.batch_id) {
                    // The evaluator may have given up (cancelled); nothing to deliver then.
                    let _ = chunk.reply.send(ChunkReply {
                        offset: chunk.offset,
                        evaluations,
                    });
                }
                if let Some(w) = state.workers.get_mut(&worker) {
                    w.holding.remove(&result.batch_id);
                }
                state.counters.accepted += 1;
                ResultOutcome::Accepted
            }
            Err(problem) => {
                if let Some(chunk) = state.chunks.get_mut(&result.batch_id) {
                    chunk.holder = None;
                }
                if let Some(w) = state.workers.get_mut(&worker) {
                    w.holding.remove(&result.batch_id);
                }
                state.queue.push_front(result.batch_id);
                state.counters.rejected += 1;
                pump(&mut state);
                ResultOutcome::Rejected(problem)
            }
        }
    }
}

fn parse_result(chunk: &Chunk, result: &v1::EvaluationResult) -> Result<Vec<Evaluation>, String> {
    if result.evaluations.len() != chunk.message.count as usize {
        return Err(format!(
            "{} evaluations for a batch of {}",
            result.evaluations.len(),
            chunk.message.count
        ));
    }
    result
        .evaluations
        .iter()
        .enumerate()
        .map(|(i, e)| {
            poms_worker::wire::evaluation_from_wire(&chunk.env, e)
                .map_err(|problem| format!("evaluation {i}: {problem}"))
        })
        .collect()
}

/// Hands queued chunks to workers with credit, the one with most spare credit first.
fn pump(state: &mut State) {
    while !state.queue.is_empty() {
        let Some((&worker_id, _)) = state
            .workers
            .iter()
            .filter(|(_, w)| w.credits > 0)
            .max_by_key(|(id, w)| (w.credits, std::cmp::Reverse(**id)))
        else {
            return;
        };
        let Some(batch_id) = state.queue.pop_front() else {
            return;
        };
        let Some(chunk) = state.chunks.get_mut(&batch_id) else {
            continue; // abandoned
        };
        let message = v1::MasterMessage {
            kind: Some(v1::master_message::Kind::Batch(chunk.message.clone())),
        };
        let Some(worker) = state.workers.get_mut(&worker_id) else {
            return;
        };
        if worker.outbox.send(message).is_err() {
            // The stream is going away; its handler will remove the worker. Keep the chunk.
            worker.credits = 0;
            state.queue.push_front(batch_id);
            continue;
        }
        worker.credits -= 1;
        worker.holding.insert(batch_id);
        chunk.holder = Some(worker_id);
        state.counters.sent += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use poms_envs::EnvKind;
    use tokio::sync::mpsc::unbounded_channel;

    fn ok_result(batch: &v1::EvaluationBatch) -> v1::EvaluationResult {
        v1::EvaluationResult {
            batch_id: batch.batch_id,
            experiment_id: batch.experiment_id.clone(),
            evaluations: (0..batch.count)
                .map(|_| v1::Evaluation {
                    status: v1::EvaluationStatus::Ok as i32,
                    steps: 5,
                    descriptor: vec![0.0, 0.1, 0.2],
                })
                .collect(),
        }
    }

    fn next_batch(
        rx: &mut tokio::sync::mpsc::UnboundedReceiver<v1::MasterMessage>,
    ) -> Option<v1::EvaluationBatch> {
        match rx.try_recv().ok()?.kind? {
            v1::master_message::Kind::Batch(b) => Some(b),
            _ => None,
        }
    }

    #[test]
    fn credit_limits_what_a_worker_holds_and_duplicates_are_dropped() {
        let env = EnvKind::Striker2d.spec();
        let dispatcher = Dispatcher::new();
        let (tx, mut rx) = unbounded_channel();
        let worker = dispatcher.add_worker("w", 1, tx);
        let policies = vec![vec![0.0; env.param_count()]; 5];
        let (ids, replies) = dispatcher.submit("e", &env, 0, &policies, 2);
        assert_eq!(ids.len(), 3);
        assert!(next_batch(&mut rx).is_none(), "no credit, nothing sent");
        dispatcher.grant(worker, 1);
        let first = next_batch(&mut rx).expect("one batch");
        assert!(next_batch(&mut rx).is_none(), "only one credit");
        assert_eq!(
            dispatcher.complete(worker, &ok_result(&first)),
            ResultOutcome::Accepted
        );
        assert_eq!(
            dispatcher.complete(worker, &ok_result(&first)),
            ResultOutcome::Dropped
        );
        let reply = replies.try_recv().expect("delivered");
        assert_eq!((reply.offset, reply.evaluations.len()), (0, 2));
        assert!(
            replies.try_recv().is_err(),
            "the duplicate was not delivered"
        );
    }

    #[test]
    fn a_departed_worker_s_batches_go_to_another() {
        let env = EnvKind::Striker2d.spec();
        let dispatcher = Dispatcher::new();
        let (tx_a, mut rx_a) = unbounded_channel();
        let a = dispatcher.add_worker("a", 1, tx_a);
        dispatcher.grant(a, 5);
        let (_, replies) =
            dispatcher.submit("e", &env, 0, &vec![vec![0.0; env.param_count()]; 4], 2);
        let held = [next_batch(&mut rx_a), next_batch(&mut rx_a)];
        assert!(held.iter().all(Option::is_some));
        assert_eq!(dispatcher.remove_worker(a), 2);
        let (tx_b, mut rx_b) = unbounded_channel();
        let b = dispatcher.add_worker("b", 1, tx_b);
        dispatcher.grant(b, 5);
        let mut offsets = Vec::new();
        while let Some(batch) = next_batch(&mut rx_b) {
            assert_eq!(
                dispatcher.complete(b, &ok_result(&batch)),
                ResultOutcome::Accepted
            );
            offsets.push(replies.try_recv().expect("reply").offset);
        }
        offsets.sort_unstable();
        assert_eq!(offsets, vec![0, 2]);
        // A late result from the departed worker is dropped.
        let late = held[0].as_ref().map(ok_result).expect("held");
        assert_eq!(dispatcher.complete(a, &late), ResultOutcome::Dropped);
    }

    #[test]
    fn malformed_results_are_rejected_and_resent() {
        let env = EnvKind::Striker2d.spec();
        let dispatcher = Dispatcher::new();
        let (tx, mut rx) = unbounded_channel();
        let worker = dispatcher.add_worker("w", 1, tx);
        dispatcher.grant(worker, 1);
        let (_, replies) = dispatcher.submit("e", &env, 0, &[vec![0.0; env.param_count()]], 4);
        let batch = next_batch(&mut rx).expect("sent");
        let mut bad = ok_result(&batch);
        bad.evaluations[0].descriptor[1] = f32::NAN;
        assert!(matches!(
            dispatcher.complete(worker, &bad),
            ResultOutcome::Rejected(_)
        ));
        let mut short = ok_result(&batch);
        short.evaluations.clear();
        dispatcher.grant(worker, 1);
        let again = next_batch(&mut rx).expect("re-sent");
        assert_eq!(again.batch_id, batch.batch_id);
        assert!(matches!(
            dispatcher.complete(worker, &short),
            ResultOutcome::Rejected(_)
        ));
        dispatcher.grant(worker, 1);
        let third = next_batch(&mut rx).expect("re-sent again");
        assert_eq!(
            dispatcher.complete(worker, &ok_result(&third)),
            ResultOutcome::Accepted
        );
        assert_eq!(replies.try_recv().expect("delivered").evaluations.len(), 1);
        assert_eq!(dispatcher.counters().rejected, 2);
    }
}

//! The dispatcher: batches waiting for workers, batches in flight, and the workers' credit.
//!
//! Every evaluator request is cut into chunks, each with a batch id unique for the life of
//! the master. A chunk is in exactly one place: the queue, or in flight at one worker.
//! A result is accepted only from the worker that holds the chunk and only once; anything
//! else (a late result after a re-queue, a duplicate, an id the worker never held) is
//! dropped. A malformed result, or a worker that goes away, puts the chunk back at the
//! front of the queue. All state sits behind one mutex and every change ends with `pump`,
//! which hands queued chunks to workers with spare credit (to one whose threads are all
//! busy only while the backlog is deep, [`PREFETCH_BACKLOG_PER_THREAD`]), so there is no
//! dispatcher task to keep alive.
//!
//! Workers are not trusted: one holds at most [`poms_proto::MAX_WORKER_CREDIT`] batches
//! whatever credit it asks for; a thread count counts for at most [`MAX_WORKER_THREADS`];
//! a rejected chunk goes next to a worker that has not rejected it when one is connected
//! (so one broken worker cannot fail an experiment), and a chunk rejected
//! [`MAX_CHUNK_REJECTIONS`] times fails its evaluator's request with the last problem
//! instead of circulating forever.
//!
//! Workers are also checked: a share of every worker's answered chunks (its first
//! [`ALWAYS_VERIFIED_FIRST`] always) is held back and evaluated again by another worker,
//! or by the master itself when no other worker is connected (see [`verification`]).
//! Descriptors, steps and statuses must agree to the bit; on a disagreement the master's
//! own evaluation decides, the worker found wrong is disconnected and banned, and every
//! experiment that took its unverified results is told to roll back ([`Dispatcher::take_rollback`]).
//!
//! [`verification`]: super::verification

use std::cmp::Reverse;
use std::collections::{BTreeMap, BTreeSet, BinaryHeap, HashMap, HashSet};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, Weak};

use poms_envs::{EnvSpec, Evaluation};
use poms_proto::v1;
use tokio::sync::mpsc::UnboundedSender;
use tokio::sync::oneshot;

use super::chunk_queue::ChunkQueue;
use super::refit_desk::RefitDesk;
use super::reply::Reply;
use super::verification::{
    Claim, LocalJob, Rollback, Selector, VerificationStats, first_difference,
};

/// Answered chunks of every worker that are always verified, whatever the share: a
/// worker that lies from the start is caught on its first batches.
pub const ALWAYS_VERIFIED_FIRST: u64 = 2;

/// Times a chunk's results may be rejected (malformed, or the worker could not run it)
/// before its request fails. Results are computed by the same code on every worker, so
/// one rejection already means a broken or hostile worker, and each re-send goes to
/// another worker while one has not tried it: five failures mean no worker can run it.
pub const MAX_CHUNK_REJECTIONS: u32 = 5;

/// Most threads one worker's `Hello` counts for. Threads only size chunks (smaller chunks
/// for more threads), so a worker claiming billions would cut batches into one-policy
/// chunks; 1024 is beyond any machine a worker runs on today.
pub const MAX_WORKER_THREADS: u32 = 1024;

/// A chunk given to a worker whose every thread already holds one waits there for a
/// thread, behind chunks whose lengths nobody knows: at the end of a batch that worker may
/// still be on a long rollout while others sit idle. Such waiting places (the workers'
/// prefetch) are filled only while at least this many queued policies wait for each
/// connected thread, when there is enough work to keep every thread busy and a chunk held
/// ahead saves its worker a round trip; below it, the chunk stays queued for the first
/// thread to come free. Measured with one experiment on 16 and 64 simulated one-thread
/// workers (docs/benchmarks.md, "Scale").
pub const PREFETCH_BACKLOG_PER_THREAD: usize = 2;

/// One answered chunk, delivered to the evaluator that asked for it.
#[derive(Debug)]
pub struct ChunkReply {
    /// Index of the chunk's first policy in the evaluator's batch.
    pub offset: usize,
    /// One evaluation per policy of the chunk.
    pub evaluations: Vec<Evaluation>,
}

/// A chunk that no worker could answer with acceptable results.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "batch {batch_id} of experiment {experiment_id}: its results were rejected {attempts} \
     times (last: {problem}); the workers cannot run this master's batches: check their \
     logs, and run workers of the master's version"
)]
pub struct ChunkFailed {
    /// The chunk's batch id.
    pub batch_id: u64,
    /// Its experiment.
    pub experiment_id: String,
    /// Rejections it had.
    pub attempts: u32,
    /// The last rejection's reason.
    pub problem: String,
}

/// What an evaluator hears about one of its chunks.
pub type ChunkOutcome = Result<ChunkReply, ChunkFailed>;

/// A connected worker, as the dispatcher tracks it.
pub type WorkerId = u64;

struct Chunk {
    message: v1::EvaluationBatch,
    env: EnvSpec,
    holder: Option<WorkerId>,
    /// Workers whose results for it were rejected (it goes to others first).
    rejected_by: Vec<WorkerId>,
    kind: ChunkKind,
}

enum ChunkKind {
    /// Policies an evaluator waits for.
    Primary {
        offset: usize,
        reply: Reply,
        /// The experiment's rollback mark when it was submitted (see [`Rollback`]).
        mark: u64,
        /// Answers held back until verified: the first worker's, then a disagreeing
        /// second worker's.
        claims: Vec<Claim>,
        /// Its copy out for a second opinion, if any.
        copy: Option<u64>,
    },
    /// A copy of primary chunk `of` for a second opinion; never sent to `exclude`.
    SecondOpinion { of: u64, exclude: WorkerId },
}

struct Worker {
    name: String,
    threads: u32,
    credits: u32,
    holding: HashSet<u64>,
    /// Chunks abandoned (cancelled) while this worker held them: its late results for
    /// them are expected and dropped quietly.
    released: HashSet<u64>,
    outbox: UnboundedSender<v1::MasterMessage>,
    /// Fired to end the worker's stream when it is found returning wrong results.
    disconnect: Option<oneshot::Sender<String>>,
    /// Its answers accepted so far (the first [`ALWAYS_VERIFIED_FIRST`] are verified).
    answered: u64,
}

#[derive(Default)]
struct State {
    next_batch_id: u64,
    next_worker_id: WorkerId,
    queue: ChunkQueue,
    chunks: HashMap<u64, Chunk>,
    workers: BTreeMap<WorkerId, Worker>,
    /// The connected workers' threads, each counted as [`thread_count`] counts it.
    connected_threads: usize,
    /// The workers with credit left: all that `pump` looks at. With hundreds of workers
    /// busy, a few at a time have credit, and every result and grant pumps.
    with_credit: BTreeSet<WorkerId>,
    /// Of those, the ones with a thread that holds no chunk: all that `pump` looks at
    /// while the backlog is too shallow to send chunks ahead ([`PREFETCH_BACKLOG_PER_THREAD`]),
    /// which is when most workers keep a credit they are not sent anything for.
    with_free_thread: BTreeSet<WorkerId>,
    counters: Counters,
    selector: Selector,
    /// Where the master's own evaluations for verification go; `None` without verification.
    local: Option<mpsc::Sender<LocalJob>>,
    /// Names of workers found returning wrong results, with the reason: refused at join.
    banned: HashMap<String, String>,
    /// Per experiment, per worker: the lowest rollback mark among its results that were
    /// delivered unverified.
    unverified: HashMap<String, HashMap<WorkerId, u64>>,
    /// Rollbacks the experiments have not taken yet.
    rollbacks: HashMap<String, Rollback>,
    /// Verification work per experiment.
    stats: HashMap<String, VerificationStats>,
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
    /// Chunks given up after [`MAX_CHUNK_REJECTIONS`] rejections.
    pub failed: u64,
    /// Chunks whose answer was checked by a second evaluation.
    pub verified: u64,
    /// Policies evaluated again for verification (by workers or by the master).
    pub verification_evaluations: u64,
    /// Verifications in which two answers differed.
    pub mismatches: u64,
    /// Workers found returning wrong results (disconnected and banned).
    pub condemned: u64,
}

/// What became of one result a worker sent.
#[derive(Debug, Clone, PartialEq)]
pub enum ResultOutcome {
    /// Accepted and delivered.
    Accepted,
    /// For a chunk abandoned while this worker held it (its experiment was cancelled):
    /// expected, ignored.
    Dropped,
    /// For a chunk this worker does not hold (a duplicate, one re-sent elsewhere after it
    /// was given up on, or an id never sent to it): ignored, and worth a warning.
    NotHeld,
    /// Malformed: the chunk is queued again (or, after [`MAX_CHUNK_REJECTIONS`], failed).
    Rejected(String),
    /// No evaluations for a non-empty chunk: the worker says it cannot run it (see
    /// `evaluation.proto`). Counted against the chunk like a rejection, not against the
    /// worker, which may run other experiments' batches.
    Refused(String),
}

/// Shared by the worker streams and the remote evaluators.
#[derive(Default)]
pub struct Dispatcher {
    state: Mutex<State>,
    /// Refit jobs: a desk of their own (they are not chunks of a batch), reached through
    /// the dispatcher because every worker stream and experiment already holds it.
    refits: Arc<RefitDesk>,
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
    /// An empty dispatcher that trusts every well-formed answer.
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty dispatcher that verifies `share` (0 to 1) of every worker's answers, and
    /// the first [`ALWAYS_VERIFIED_FIRST`] of each when `share > 0`. Its own evaluations
    /// (second opinions when only one worker is connected, and every tie-break) run on
    /// one thread of this process.
    pub fn with_verification(share: f64) -> Arc<Self> {
        if share.is_nan() || share <= 0.0 {
            return Arc::new(Self::new());
        }
        Arc::new_cyclic(|weak: &Weak<Self>| {
            let (jobs, queue) = mpsc::channel();
            let weak = weak.clone();
            // Ends when the dispatcher (the only sender's owner) is dropped.
            std::thread::Builder::new()
                .name("poms-verify".into())
                .spawn(move || {
                    super::verification::run_local_jobs(&queue, |of, evaluations| {
                        if let Some(dispatcher) = weak.upgrade() {
                            dispatcher.complete_local(of, evaluations);
                        }
                    })
                })
                .map_or_else(
                    |error| {
                        tracing::warn!("no verification thread ({error}); verification off");
                        Self::new()
                    },
                    |_| Self {
                        state: Mutex::new(State {
                            selector: Selector::new(share),
                            local: Some(jobs),
                            ..State::default()
                        }),
                        refits: Arc::default(),
                    },
                )
        })
    }

    /// The refit jobs' desk (`serve --refits-on-workers`).
    pub fn refits(&self) -> &Arc<RefitDesk> {
        &self.refits
    }

    /// Whether it verifies workers' answers (so a worker can be found wrong).
    pub fn verifies(&self) -> bool {
        self.lock().local.is_some()
    }

    /// Why the worker named `name` is banned, if it is.
    pub fn banned(&self, name: &str) -> Option<String> {
        self.lock().banned.get(name).cloned()
    }

    /// The rollback `experiment_id` must take, if one of its workers was found wrong;
    /// taking it clears it. The other workers' marks stay: answers of theirs from before
    /// the checkpoint the experiment goes back to are still in its archive, so if one of
    /// them is found wrong later the experiment must go back before those too.
    pub fn take_rollback(&self, experiment_id: &str) -> Option<Rollback> {
        self.lock().rollbacks.remove(experiment_id)
    }

    /// Verification work done for `experiment_id` so far.
    pub fn verification_of(&self, experiment_id: &str) -> VerificationStats {
        self.lock()
            .stats
            .get(experiment_id)
            .copied()
            .unwrap_or_default()
    }

    /// Forgets what the dispatcher keeps about a finished experiment.
    pub fn forget_experiment(&self, experiment_id: &str) {
        let mut state = self.lock();
        state.unverified.remove(experiment_id);
        state.rollbacks.remove(experiment_id);
        state.stats.remove(experiment_id);
    }

    /// A receiver that fires (with the reason) when `worker` is to be disconnected for
    /// wrong results. One per worker; `None` if it is gone or was asked already.
    pub fn disconnect_signal(&self, worker: WorkerId) -> Option<oneshot::Receiver<String>> {
        let mut state = self.lock();
        let w = state.workers.get_mut(&worker)?;
        if w.disconnect.is_some() {
            return None;
        }
        let (fire, signal) = oneshot::channel();
        w.disconnect = Some(fire);
        Some(signal)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        // A panic while holding the lock leaves consistent state (every change is
        // completed before anything can panic), so a poisoned lock is still usable.
        self.state
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Total rollout threads of the connected workers (each counted as at least 1 and at
    /// most [`MAX_WORKER_THREADS`]; the sum saturates).
    pub fn worker_threads(&self) -> u32 {
        self.lock()
            .workers
            .values()
            .map(|w| w.threads.clamp(1, MAX_WORKER_THREADS))
            .fold(0u32, u32::saturating_add)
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
    /// chunk ids (to abandon them later) and the channel their replies arrive on. `mark`
    /// is the experiment's rollback mark (see [`Rollback`]).
    pub fn submit(
        &self,
        experiment_id: &str,
        env: &EnvSpec,
        task_seed: u64,
        policies: &[Vec<f32>],
        chunk_size: usize,
        mark: u64,
    ) -> (Vec<u64>, mpsc::Receiver<ChunkOutcome>) {
        let size = chunk_size.max(1);
        let sizes: Vec<usize> = policies.chunks(size).map(<[Vec<f32>]>::len).collect();
        self.queue_request(experiment_id, env, task_seed, policies, &sizes, mark, false)
    }

    /// [`Dispatcher::submit`] in chunks of the given sizes, in order (they must add up to
    /// the number of policies; a shortfall leaves the last policies out, an excess is
    /// cut), the replies held until every chunk is answered (or one fails) and then
    /// delivered together: for an evaluator that needs them all.
    pub fn submit_gathered(
        &self,
        experiment_id: &str,
        env: &EnvSpec,
        task_seed: u64,
        policies: &[Vec<f32>],
        sizes: &[usize],
        mark: u64,
    ) -> (Vec<u64>, mpsc::Receiver<ChunkOutcome>) {
        self.queue_request(experiment_id, env, task_seed, policies, sizes, mark, true)
    }

    #[allow(clippy::too_many_arguments)]
    fn queue_request(
        &self,
        experiment_id: &str,
        env: &EnvSpec,
        task_seed: u64,
        policies: &[Vec<f32>],
        sizes: &[usize],
        mark: u64,
        gathered: bool,
    ) -> (Vec<u64>, mpsc::Receiver<ChunkOutcome>) {
        let (to, replies) = mpsc::channel();
        let param_count = env.param_count();
        // Packing copies every parameter: done before taking the lock, which the worker
        // streams need for every result and credit.
        let mut packed = Vec::with_capacity(sizes.len());
        let mut offset = 0;
        for &size in sizes {
            let chunk = &policies[offset.min(policies.len())..(offset + size).min(policies.len())];
            if chunk.is_empty() {
                break;
            }
            let mut params = Vec::with_capacity(chunk.len() * param_count * 4);
            for policy in chunk {
                poms_proto::pack_f32(policy, &mut params);
            }
            packed.push((offset, chunk.len(), params));
            offset += chunk.len();
        }
        let reply = if gathered {
            Reply::gathered(packed.len(), to)
        } else {
            Reply::Each(to)
        };
        let wire_env = poms_proto::wire::env_to_wire(env.kind) as i32;
        let mut state = self.lock();
        let mut ids = Vec::with_capacity(packed.len());
        for (offset, count, params) in packed {
            let batch_id = state.next_batch_id;
            state.next_batch_id += 1;
            let message = v1::EvaluationBatch {
                batch_id,
                experiment_id: experiment_id.to_owned(),
                env: wire_env,
                task_seed,
                param_count: param_count as u32,
                count: count as u32,
                params: params.into(),
            };
            state.chunks.insert(
                batch_id,
                Chunk {
                    message,
                    env: env.clone(),
                    holder: None,
                    rejected_by: Vec::new(),
                    kind: ChunkKind::Primary {
                        offset,
                        reply: reply.clone(),
                        mark,
                        claims: Vec::new(),
                        copy: None,
                    },
                },
            );
            state.queue.push_back(batch_id, count as u32);
            ids.push(batch_id);
        }
        pump(&mut state);
        (ids, replies)
    }

    /// Policies waiting in the queue for a worker (every experiment's).
    pub fn queued_policies(&self) -> usize {
        self.lock().queue.policies()
    }

    /// Forgets chunks nobody waits for any more (a cancelled experiment).
    pub fn abandon(&self, batch_ids: &[u64]) {
        let mut state = self.lock();
        let mut gone: Vec<u64> = batch_ids.to_vec();
        for id in batch_ids {
            if let Some(Chunk {
                kind:
                    ChunkKind::Primary {
                        copy: Some(copy), ..
                    },
                ..
            }) = state.chunks.get(id)
            {
                gone.push(*copy);
            }
        }
        for id in &gone {
            if let Some(chunk) = state.chunks.remove(id)
                && let Some(holder) = chunk.holder
                && let Some(worker) = state.workers.get_mut(&holder)
            {
                worker.holding.remove(id);
                worker.released.insert(*id);
                file_worker(&mut state, holder);
            }
        }
        state.queue.retain(|id| !gone.contains(&id));
        // A thread freed here may be what a held-back chunk waits for.
        pump(&mut state);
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
        let worker = Worker {
            name: name.to_owned(),
            threads,
            credits: 0,
            holding: HashSet::new(),
            released: HashSet::new(),
            outbox,
            disconnect: None,
            answered: 0,
        };
        state.connected_threads += thread_count(&worker);
        state.workers.insert(id, worker);
        id
    }

    /// The worker grants `batches` more credit; what it may hold in all (credit plus
    /// batches in hand) is capped at [`poms_proto::MAX_WORKER_CREDIT`]. Returns the credit
    /// it now has (less than it asked for when the cap cut the grant).
    pub fn grant(&self, worker: WorkerId, batches: u32) -> Grant {
        let mut state = self.lock();
        let grant = add_credit(&mut state, worker, batches);
        pump(&mut state);
        grant
    }

    /// A worker's stream ended or went silent: everything it held goes back to the front
    /// of the queue. Returns how many chunks were re-queued.
    pub fn remove_worker(&self, worker: WorkerId) -> usize {
        let mut state = self.lock();
        let Some(gone) = state.workers.remove(&worker) else {
            return 0;
        };
        state.connected_threads -= thread_count(&gone);
        file_worker(&mut state, worker);
        let mut held: Vec<u64> = gone.holding.into_iter().collect();
        held.sort_unstable_by(|a, b| b.cmp(a));
        for id in &held {
            if let Some(chunk) = state.chunks.get_mut(id) {
                chunk.holder = None;
                let count = chunk.message.count;
                state.queue.push_front(*id, count);
            }
        }
        state.counters.requeued += held.len() as u64;
        if !held.is_empty() {
            tracing::warn!(worker = %gone.name, chunks = held.len(), "worker left; re-queued its batches");
        }
        pump(&mut state);
        held.len()
    }

    /// Takes one result from `worker`, and the credit it carries (`result.credit`, capped
    /// as [`Self::grant`] caps), under one lock and one pump.
    pub fn complete(&self, worker: WorkerId, result: &v1::EvaluationResult) -> ResultOutcome {
        let mut state = self.lock();
        let outcome = complete_locked(&mut state, worker, result);
        if result.credit > 0 {
            add_credit(&mut state, worker, result.credit);
        }
        pump(&mut state);
        outcome
    }

    /// The master's own evaluation of primary chunk `of` (a second opinion or a
    /// tie-break): it is the reference, so every held answer that differs condemns its
    /// worker, and it is what the evaluator gets.
    fn complete_local(&self, of: u64, evaluations: Vec<Evaluation>) {
        let mut state = self.lock();
        let Some(chunk) = state.chunks.remove(&of) else {
            return; // abandoned meanwhile
        };
        let experiment = chunk.message.experiment_id.clone();
        let ChunkKind::Primary {
            offset,
            reply,
            claims,
            ..
        } = chunk.kind
        else {
            return;
        };
        state.counters.verified += 1;
        add_verification_work(&mut state, &experiment, evaluations.len());
        for claim in &claims {
            if let Some(difference) = first_difference(&claim.evaluations, &evaluations) {
                state.counters.mismatches += 1;
                let reason = format!(
                    "its answer to batch {of} of experiment {experiment} differs from the \
                     master's own evaluation: {difference}"
                );
                condemn(&mut state, claim.worker, &claim.name, &reason);
            }
        }
        // The evaluator may have given up (cancelled); nothing to deliver then.
        reply.send(Ok(ChunkReply {
            offset,
            evaluations,
        }));
        pump(&mut state);
    }
}

/// [`Dispatcher::complete`] without the credit and the pump.
fn complete_locked(
    state: &mut State,
    worker: WorkerId,
    result: &v1::EvaluationResult,
) -> ResultOutcome {
    let held = state
        .chunks
        .get(&result.batch_id)
        .is_some_and(|c| c.holder == Some(worker));
    if !held {
        state.counters.dropped += 1;
        let released = state
            .workers
            .get_mut(&worker)
            .is_some_and(|w| w.released.remove(&result.batch_id));
        return if released {
            ResultOutcome::Dropped
        } else {
            ResultOutcome::NotHeld
        };
    }
    let Some(chunk) = state.chunks.get(&result.batch_id) else {
        return ResultOutcome::NotHeld;
    };
    let refused = result.evaluations.is_empty() && chunk.message.count > 0;
    let parsed = parse_result(chunk, result);
    if let Some(w) = state.workers.get_mut(&worker) {
        w.holding.remove(&result.batch_id);
    }
    file_worker(state, worker);
    match parsed {
        Ok(evaluations) => {
            state.counters.accepted += 1;
            accept(state, result.batch_id, worker, evaluations);
            ResultOutcome::Accepted
        }
        Err(problem) => {
            let problem = if refused {
                format!("the worker cannot run it ({problem}; its log says why)")
            } else {
                problem
            };
            reject(state, result.batch_id, worker, &problem);
            if refused {
                ResultOutcome::Refused(problem)
            } else {
                ResultOutcome::Rejected(problem)
            }
        }
    }
}

/// A well-formed answer of `worker` to chunk `batch_id`: delivered, held back for a
/// second opinion, or compared with the answer it is a second opinion on.
fn accept(state: &mut State, batch_id: u64, worker: WorkerId, evaluations: Vec<Evaluation>) {
    let Some(chunk) = state.chunks.get_mut(&batch_id) else {
        return;
    };
    chunk.holder = None;
    let name = state
        .workers
        .get(&worker)
        .map_or_else(|| format!("worker {worker}"), |w| w.name.clone());
    match &mut chunk.kind {
        ChunkKind::SecondOpinion { of, .. } => {
            let of = *of;
            let experiment = chunk.message.experiment_id.clone();
            state.chunks.remove(&batch_id);
            add_verification_work(state, &experiment, evaluations.len());
            let Some(primary) = state.chunks.get_mut(&of) else {
                return; // abandoned meanwhile
            };
            let ChunkKind::Primary {
                offset,
                claims,
                copy,
                ..
            } = &mut primary.kind
            else {
                return;
            };
            *copy = None;
            let agrees = claims
                .first()
                .is_some_and(|first| first_difference(&first.evaluations, &evaluations).is_none());
            if agrees {
                let offset = *offset;
                if let Some(Chunk {
                    kind: ChunkKind::Primary { reply, .. },
                    ..
                }) = state.chunks.remove(&of)
                {
                    state.counters.verified += 1;
                    reply.send(Ok(ChunkReply {
                        offset,
                        evaluations,
                    }));
                }
            } else {
                // Two workers disagree: the master's own evaluation decides.
                state.counters.mismatches += 1;
                claims.push(Claim {
                    worker,
                    name,
                    evaluations,
                });
                queue_local(state, of);
            }
        }
        ChunkKind::Primary {
            offset,
            mark,
            claims,
            copy,
            ..
        } => {
            let answered = state.workers.get(&worker).map_or(u64::MAX, |w| w.answered);
            if let Some(w) = state.workers.get_mut(&worker) {
                w.answered += 1;
            }
            let verify = state.local.is_some()
                && (answered < ALWAYS_VERIFIED_FIRST || state.selector.pick());
            if verify {
                claims.push(Claim {
                    worker,
                    name,
                    evaluations,
                });
                let copy_id = state.next_batch_id;
                state.next_batch_id += 1;
                *copy = Some(copy_id);
                let mut message = chunk.message.clone();
                message.batch_id = copy_id;
                let count = message.count;
                let env = chunk.env.clone();
                state.chunks.insert(
                    copy_id,
                    Chunk {
                        message,
                        env,
                        holder: None,
                        rejected_by: Vec::new(),
                        kind: ChunkKind::SecondOpinion {
                            of: batch_id,
                            exclude: worker,
                        },
                    },
                );
                // Its iteration waits on it: ahead of everything else.
                state.queue.push_front(copy_id, count);
                return;
            }
            let (offset, mark) = (*offset, *mark);
            let experiment = chunk.message.experiment_id.clone();
            if let Some(Chunk {
                kind: ChunkKind::Primary { reply, .. },
                ..
            }) = state.chunks.remove(&batch_id)
            {
                reply.send(Ok(ChunkReply {
                    offset,
                    evaluations,
                }));
            }
            if state.local.is_some() {
                let first = state
                    .unverified
                    .entry(experiment)
                    .or_default()
                    .entry(worker)
                    .or_insert(mark);
                *first = (*first).min(mark);
            }
        }
    }
}

/// A malformed answer or a refusal of `worker` to chunk `batch_id`: the chunk goes to
/// another worker, and a primary rejected [`MAX_CHUNK_REJECTIONS`] times fails its
/// request. A second opinion is not worth five tries: the master gives it instead.
fn reject(state: &mut State, batch_id: u64, worker: WorkerId, problem: &str) {
    state.counters.rejected += 1;
    let Some(chunk) = state.chunks.get_mut(&batch_id) else {
        return;
    };
    chunk.holder = None;
    chunk.rejected_by.push(worker);
    let attempts = u32::try_from(chunk.rejected_by.len()).unwrap_or(u32::MAX);
    match &chunk.kind {
        ChunkKind::SecondOpinion { of, .. } => {
            let of = *of;
            state.chunks.remove(&batch_id);
            if let Some(Chunk {
                kind: ChunkKind::Primary { copy, .. },
                ..
            }) = state.chunks.get_mut(&of)
            {
                *copy = None;
            }
            queue_local(state, of);
        }
        ChunkKind::Primary { .. } if attempts >= MAX_CHUNK_REJECTIONS => {
            if let Some(Chunk {
                kind: ChunkKind::Primary { reply, .. },
                message,
                ..
            }) = state.chunks.remove(&batch_id)
            {
                // The evaluator may have given up already; nobody to tell then.
                reply.send(Err(ChunkFailed {
                    batch_id,
                    experiment_id: message.experiment_id,
                    attempts,
                    problem: problem.to_owned(),
                }));
            }
            state.counters.failed += 1;
        }
        ChunkKind::Primary { .. } => state.queue.push_front(batch_id, chunk.message.count),
    }
}

/// Sends primary chunk `of` to the master's own evaluator.
fn queue_local(state: &mut State, of: u64) {
    let Some(chunk) = state.chunks.get(&of) else {
        return;
    };
    let job = LocalJob {
        of,
        env: chunk.env.clone(),
        task_seed: chunk.message.task_seed,
        params: chunk.message.params.clone(),
    };
    if let Some(local) = &state.local
        && local.send(job).is_ok()
    {
        return;
    }
    // No evaluator of its own (verification off or its thread gone): the chunk cannot be
    // decided, so it fails rather than waiting forever.
    if let Some(Chunk {
        kind: ChunkKind::Primary { reply, .. },
        message,
        ..
    }) = state.chunks.remove(&of)
    {
        reply.send(Err(ChunkFailed {
            batch_id: of,
            experiment_id: message.experiment_id,
            attempts: 0,
            problem: "the master's verification thread is gone".into(),
        }));
    }
}

fn add_verification_work(state: &mut State, experiment: &str, policies: usize) {
    state.counters.verification_evaluations += policies as u64;
    state
        .stats
        .entry(experiment.to_owned())
        .or_default()
        .evaluations += policies as u64;
}

/// `worker` returned wrong results: banned by name, disconnected (its chunks re-queued),
/// and every experiment holding its unverified results told to roll back.
fn condemn(state: &mut State, worker: WorkerId, name: &str, reason: &str) {
    tracing::warn!(worker = %name, "worker condemned: {reason}");
    state.counters.condemned += 1;
    state.banned.insert(name.to_owned(), reason.to_owned());
    if let Some(mut gone) = state.workers.remove(&worker) {
        state.connected_threads -= thread_count(&gone);
        file_worker(state, worker);
        if let Some(fire) = gone.disconnect.take() {
            let _ = fire.send(reason.to_owned());
        }
        let mut held: Vec<u64> = gone.holding.into_iter().collect();
        held.sort_unstable_by(|a, b| b.cmp(a));
        for id in held {
            if let Some(chunk) = state.chunks.get_mut(&id) {
                chunk.holder = None;
                state.queue.push_front(id, chunk.message.count);
                state.counters.requeued += 1;
            }
        }
    }
    for (experiment, workers) in &mut state.unverified {
        if let Some(mark) = workers.remove(&worker) {
            let rollback = state
                .rollbacks
                .entry(experiment.clone())
                .or_insert_with(|| Rollback {
                    mark,
                    worker: name.to_owned(),
                    reason: reason.to_owned(),
                });
            if mark < rollback.mark {
                rollback.mark = mark;
            }
        }
        if let Some(stats) = state.stats.get_mut(experiment) {
            stats.workers_refused += 1;
        }
    }
}

/// What a worker's credit grant came to.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Grant {
    /// The credit it now has.
    pub credits: u32,
    /// Whether [`poms_proto::MAX_WORKER_CREDIT`] cut the grant.
    pub capped: bool,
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
            poms_proto::wire::evaluation_from_wire(&chunk.env, e)
                .map_err(|problem| format!("evaluation {i}: {problem}"))
        })
        .collect()
}

/// Adds `batches` to `worker`'s credit, capped so that credit plus batches in hand stay
/// within [`poms_proto::MAX_WORKER_CREDIT`].
fn add_credit(state: &mut State, worker: WorkerId, batches: u32) -> Grant {
    let Some(w) = state.workers.get_mut(&worker) else {
        return Grant::default();
    };
    let room = poms_proto::MAX_WORKER_CREDIT
        .saturating_sub(u32::try_from(w.holding.len()).unwrap_or(u32::MAX));
    let asked = w.credits.saturating_add(batches);
    w.credits = asked.min(room);
    let grant = Grant {
        credits: w.credits,
        capped: asked > room,
    };
    file_worker(state, worker);
    grant
}

/// Files `worker` under `with_credit` and `with_free_thread` as its credit and the chunks
/// it holds now say (out of both once it is gone).
fn file_worker(state: &mut State, worker: WorkerId) {
    let (credit, free_thread) = state.workers.get(&worker).map_or((false, false), |w| {
        (w.credits > 0, w.holding.len() < thread_count(w))
    });
    file(&mut state.with_credit, worker, credit);
    file(&mut state.with_free_thread, worker, credit && free_thread);
}

fn file(set: &mut BTreeSet<WorkerId>, worker: WorkerId, member: bool) {
    if member {
        set.insert(worker);
    } else {
        set.remove(&worker);
    }
}

/// Whether enough policies wait to send chunks ahead to workers whose threads are busy.
fn backlog_is_deep(state: &State) -> bool {
    state.queue.policies() >= PREFETCH_BACKLOG_PER_THREAD * state.connected_threads
}

/// Hands queued chunks to workers with credit, the one with most spare credit first (ties
/// to the oldest worker), and to a worker whose threads all hold a chunk only while the
/// backlog is deep ([`PREFETCH_BACKLOG_PER_THREAD`]). A chunk that a worker's results were
/// rejected for goes to another worker first: to that one only once every connected worker
/// has had it rejected.
///
/// It runs on every submission, result and credit, under the lock, so it costs
/// O(log workers) per chunk sent rather than a sort of every worker: with hundreds of
/// workers the master spends its time on results, not on choosing.
fn pump(state: &mut State) {
    // Second opinions exist only when workers are verified.
    if state.local.is_some() {
        hand_orphans_to_master(state);
    }
    if state.queue.is_empty() {
        return;
    }
    // The queue only shrinks during a pump, so a shallow backlog stays shallow: then only
    // workers with a free thread can be sent anything.
    let candidates = if backlog_is_deep(state) {
        &state.with_credit
    } else {
        &state.with_free_thread
    };
    let mut ready: BinaryHeap<(u32, Reverse<WorkerId>)> = candidates
        .iter()
        .filter_map(|id| state.workers.get(id).map(|w| (w.credits, Reverse(*id))))
        .collect();
    while !state.queue.is_empty() {
        let Some((_, Reverse(worker_id))) = ready.pop() else {
            return;
        };
        let all_threads_busy = state
            .workers
            .get(&worker_id)
            .is_some_and(|w| w.holding.len() >= thread_count(w));
        if all_threads_busy && !backlog_is_deep(state) {
            // Kept for a thread that comes free; this worker keeps its credit.
            continue;
        }
        let Some(position) =
            state
                .queue
                .iter()
                .position(|batch_id| match state.chunks.get(&batch_id) {
                    // Abandoned: taken off the queue below like any other.
                    None => true,
                    Some(Chunk {
                        kind: ChunkKind::SecondOpinion { exclude, .. },
                        ..
                    }) => *exclude != worker_id,
                    Some(chunk) => {
                        !chunk.rejected_by.contains(&worker_id)
                            || state.workers.keys().all(|w| chunk.rejected_by.contains(w))
                    }
                })
        else {
            // Nothing queued is for this worker, and taking chunks off the queue cannot
            // change that during this pump: the next worker is asked.
            continue;
        };
        let Some((batch_id, count)) = state.queue.remove(position) else {
            return;
        };
        let Some(chunk) = state.chunks.get_mut(&batch_id) else {
            // Abandoned: dropped from the queue, and the worker's credit is untouched.
            ready.push((
                state.workers.get(&worker_id).map_or(0, |w| w.credits),
                Reverse(worker_id),
            ));
            continue;
        };
        let Some(worker) = state.workers.get_mut(&worker_id) else {
            // Unreachable (the heap holds connected workers only), but keep the chunk.
            state.queue.insert(position, batch_id, count);
            continue;
        };
        let message = v1::MasterMessage {
            kind: Some(v1::master_message::Kind::Batch(chunk.message.clone())),
        };
        if worker.outbox.send(message).is_err() {
            // The stream is going away; its handler will remove the worker. Keep the chunk.
            worker.credits = 0;
            file_worker(state, worker_id);
            state.queue.insert(position, batch_id, count);
            continue;
        }
        worker.credits -= 1;
        worker.holding.insert(batch_id);
        chunk.holder = Some(worker_id);
        state.counters.sent += 1;
        let credits = worker.credits;
        file_worker(state, worker_id);
        if credits > 0 {
            ready.push((credits, Reverse(worker_id)));
        }
    }
}

/// The threads `worker` counts for: at least 1, at most [`MAX_WORKER_THREADS`].
fn thread_count(worker: &Worker) -> usize {
    worker.threads.clamp(1, MAX_WORKER_THREADS) as usize
}

/// A second opinion that no connected worker may give is the master's to give.
fn hand_orphans_to_master(state: &mut State) {
    let orphans: Vec<u64> = state
        .queue
        .iter()
        .filter(|id| match state.chunks.get(id) {
            Some(Chunk {
                kind: ChunkKind::SecondOpinion { exclude, .. },
                ..
            }) => state.workers.keys().all(|w| w == exclude),
            _ => false,
        })
        .collect();
    for copy in orphans {
        state.queue.retain(|id| id != copy);
        if let Some(Chunk {
            kind: ChunkKind::SecondOpinion { of, .. },
            ..
        }) = state.chunks.remove(&copy)
        {
            if let Some(Chunk {
                kind: ChunkKind::Primary { copy, .. },
                ..
            }) = state.chunks.get_mut(&of)
            {
                *copy = None;
            }
            queue_local(state, of);
        }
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
            credit: 0,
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
        let (ids, replies) = dispatcher.submit("e", &env, 0, &policies, 2, 0);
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
            ResultOutcome::NotHeld
        );
        let reply = replies.try_recv().expect("delivered").expect("answered");
        assert_eq!((reply.offset, reply.evaluations.len()), (0, 2));
        assert!(
            replies.try_recv().is_err(),
            "the duplicate was not delivered"
        );
    }

    #[test]
    fn credit_carried_in_a_result_brings_the_next_batch_and_is_capped() {
        let env = EnvKind::Striker2d.spec();
        let dispatcher = Dispatcher::new();
        let (tx, mut rx) = unbounded_channel();
        let worker = dispatcher.add_worker("w", 1, tx);
        let policies = vec![vec![0.0; env.param_count()]; 4];
        let (ids, _replies) = dispatcher.submit("e", &env, 0, &policies, 1, 0);
        assert_eq!(ids.len(), 4);
        dispatcher.grant(worker, 1);
        let first = next_batch(&mut rx).expect("one batch");
        assert!(next_batch(&mut rx).is_none(), "only one credit");
        // The answer carries the next credit: the next batch follows, no Credit message.
        let mut answer = ok_result(&first);
        answer.credit = 1;
        assert_eq!(
            dispatcher.complete(worker, &answer),
            ResultOutcome::Accepted
        );
        let second = next_batch(&mut rx).expect("the result's credit sent one more");
        assert!(next_batch(&mut rx).is_none(), "and only one");
        // Without credit in it, a result frees the batch but asks for nothing.
        assert_eq!(
            dispatcher.complete(worker, &ok_result(&second)),
            ResultOutcome::Accepted
        );
        assert!(next_batch(&mut rx).is_none(), "no credit, nothing sent");
        // Credit in results is capped like any grant.
        dispatcher.grant(worker, 1);
        let third = next_batch(&mut rx).expect("granted");
        let mut greedy = ok_result(&third);
        greedy.credit = u32::MAX;
        assert_eq!(
            dispatcher.complete(worker, &greedy),
            ResultOutcome::Accepted
        );
        assert!(next_batch(&mut rx).is_some(), "the last batch");
        assert_eq!(
            dispatcher.grant(worker, 0).credits,
            poms_proto::MAX_WORKER_CREDIT - 1,
            "credit plus the batch in hand stay within the cap"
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
            dispatcher.submit("e", &env, 0, &vec![vec![0.0; env.param_count()]; 4], 2, 0);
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
            offsets.push(replies.try_recv().expect("reply").expect("answered").offset);
        }
        offsets.sort_unstable();
        assert_eq!(offsets, vec![0, 2]);
        // A late result from the departed worker is dropped.
        let late = held[0].as_ref().map(ok_result).expect("held");
        assert_eq!(dispatcher.complete(a, &late), ResultOutcome::NotHeld);
    }

    #[test]
    fn a_busy_worker_is_sent_more_only_while_the_backlog_is_deep() {
        assert_eq!(
            PREFETCH_BACKLOG_PER_THREAD, 2,
            "the case below is built for 2"
        );
        let env = EnvKind::Striker2d.spec();
        let dispatcher = Dispatcher::new();
        let (tx, mut rx) = unbounded_channel();
        let worker = dispatcher.add_worker("w", 1, tx);
        dispatcher.grant(worker, 2);
        let policies = vec![vec![0.0; env.param_count()]; 3];
        dispatcher.submit("e", &env, 0, &policies, 1, 0);
        // The free thread takes chunk 0; 2 policies wait for 1 thread, as deep as the
        // rule asks, so chunk 1 goes ahead to wait at the worker.
        let first = next_batch(&mut rx).expect("chunk 0");
        let second = next_batch(&mut rx).expect("chunk 1, held ahead");
        assert!(next_batch(&mut rx).is_none(), "no credit left");
        assert_eq!(dispatcher.queued_policies(), 1);
        // Chunk 0 answered with credit back: the thread is on chunk 1 and 1 policy waits,
        // too few to hold one ahead of it.
        assert_eq!(
            dispatcher.complete(worker, &ok_result(&first)),
            ResultOutcome::Accepted
        );
        dispatcher.grant(worker, 1);
        assert!(
            next_batch(&mut rx).is_none(),
            "chunk 2 waits for a free thread"
        );
        assert_eq!(dispatcher.queued_policies(), 1);
        // The thread is free once chunk 1 is answered: chunk 2 goes.
        assert_eq!(
            dispatcher.complete(worker, &ok_result(&second)),
            ResultOutcome::Accepted
        );
        let third = next_batch(&mut rx).expect("chunk 2");
        assert_eq!(third.batch_id, second.batch_id + 1);
        assert_eq!(dispatcher.queued_policies(), 0);
    }

    #[test]
    fn gathered_replies_come_together_once_the_last_chunk_is_answered() {
        let env = EnvKind::Striker2d.spec();
        let dispatcher = Dispatcher::new();
        let (tx, mut rx) = unbounded_channel();
        // A thread per chunk, so every chunk is sent at once (no prefetch held back).
        let worker = dispatcher.add_worker("w", 3, tx);
        dispatcher.grant(worker, 3);
        let policies = vec![vec![0.0; env.param_count()]; 6];
        let (ids, replies) = dispatcher.submit_gathered("e", &env, 0, &policies, &[3, 2, 1], 0);
        assert_eq!(ids.len(), 3);
        let batches: Vec<v1::EvaluationBatch> =
            (0..3).filter_map(|_| next_batch(&mut rx)).collect();
        assert_eq!(
            batches.iter().map(|b| b.count).collect::<Vec<_>>(),
            vec![3, 2, 1]
        );
        for batch in &batches[..2] {
            assert_eq!(
                dispatcher.complete(worker, &ok_result(batch)),
                ResultOutcome::Accepted
            );
            assert!(replies.try_recv().is_err(), "held until the last chunk");
        }
        assert_eq!(
            dispatcher.complete(worker, &ok_result(&batches[2])),
            ResultOutcome::Accepted
        );
        let mut offsets: Vec<usize> = replies
            .try_iter()
            .map(|r| r.expect("answered").offset)
            .collect();
        offsets.sort_unstable();
        assert_eq!(offsets, vec![0, 3, 5]);

        // A failure ends the request at once, with what was gathered before it.
        let (_, replies) = dispatcher.submit_gathered("e", &env, 0, &policies[..2], &[1, 1], 0);
        dispatcher.grant(worker, 2);
        let first = next_batch(&mut rx).expect("sent");
        let second = next_batch(&mut rx).expect("sent");
        assert_eq!(
            dispatcher.complete(worker, &ok_result(&first)),
            ResultOutcome::Accepted
        );
        for _ in 0..MAX_CHUNK_REJECTIONS {
            assert!(matches!(
                dispatcher.complete(worker, &malformed(&second)),
                ResultOutcome::Rejected(_)
            ));
            dispatcher.grant(worker, 1);
            let _ = next_batch(&mut rx);
        }
        let outcomes: Vec<ChunkOutcome> = replies.try_iter().collect();
        assert_eq!(outcomes.len(), 2);
        assert!(outcomes[0].is_ok() && outcomes[1].is_err());
    }

    #[test]
    fn malformed_results_are_rejected_and_resent() {
        let env = EnvKind::Striker2d.spec();
        let dispatcher = Dispatcher::new();
        let (tx, mut rx) = unbounded_channel();
        let worker = dispatcher.add_worker("w", 1, tx);
        dispatcher.grant(worker, 1);
        let (_, replies) = dispatcher.submit("e", &env, 0, &[vec![0.0; env.param_count()]], 4, 0);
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
            ResultOutcome::Refused(_)
        ));
        dispatcher.grant(worker, 1);
        let third = next_batch(&mut rx).expect("re-sent again");
        assert_eq!(
            dispatcher.complete(worker, &ok_result(&third)),
            ResultOutcome::Accepted
        );
        assert_eq!(
            replies
                .try_recv()
                .expect("delivered")
                .expect("answered")
                .evaluations
                .len(),
            1
        );
        assert_eq!(dispatcher.counters().rejected, 2);
    }

    fn malformed(batch: &v1::EvaluationBatch) -> v1::EvaluationResult {
        let mut bad = ok_result(batch);
        bad.evaluations[0].status = 42;
        bad
    }

    #[test]
    fn a_worker_holds_at_most_the_cap_whatever_credit_it_asks_for() {
        let env = EnvKind::Striker2d.spec();
        let dispatcher = Dispatcher::new();
        let (tx, mut rx) = unbounded_channel();
        let greedy = dispatcher.add_worker("greedy", u32::MAX, tx);
        let (tx_b, _rx_b) = unbounded_channel();
        dispatcher.add_worker("b", u32::MAX, tx_b);
        assert_eq!(dispatcher.worker_threads(), 2 * MAX_WORKER_THREADS);
        let grant = dispatcher.grant(greedy, u32::MAX);
        assert_eq!(
            grant,
            Grant {
                credits: poms_proto::MAX_WORKER_CREDIT,
                capped: true
            }
        );
        let policies = vec![vec![0.0; env.param_count()]; 40];
        let _pending = dispatcher.submit("e", &env, 0, &policies, 1, 0);
        let mut held = Vec::new();
        while let Some(batch) = next_batch(&mut rx) {
            held.push(batch);
        }
        assert_eq!(held.len(), poms_proto::MAX_WORKER_CREDIT as usize);
        // More credit while holding the cap buys nothing.
        assert_eq!(dispatcher.grant(greedy, u32::MAX).credits, 0);
        assert!(next_batch(&mut rx).is_none());
        // Answering one makes room for one.
        assert_eq!(
            dispatcher.complete(greedy, &ok_result(&held[0])),
            ResultOutcome::Accepted
        );
        assert_eq!(dispatcher.grant(greedy, u32::MAX).credits, 1);
        assert!(next_batch(&mut rx).is_some());
        assert!(next_batch(&mut rx).is_none());
    }

    #[test]
    fn a_rejected_chunk_goes_to_another_worker_first() {
        let env = EnvKind::Striker2d.spec();
        let dispatcher = Dispatcher::new();
        let (tx_bad, mut rx_bad) = unbounded_channel();
        let bad = dispatcher.add_worker("bad", 1, tx_bad);
        let (tx_good, mut rx_good) = unbounded_channel();
        let good = dispatcher.add_worker("good", 1, tx_good);
        dispatcher.grant(bad, 1);
        let (_, replies) = dispatcher.submit("e", &env, 0, &[vec![0.0; env.param_count()]], 4, 0);
        let batch = next_batch(&mut rx_bad).expect("sent to the one with credit");
        assert!(matches!(
            dispatcher.complete(bad, &malformed(&batch)),
            ResultOutcome::Rejected(_)
        ));
        dispatcher.grant(bad, 1);
        assert!(
            next_batch(&mut rx_bad).is_none(),
            "not back to the worker that botched it while another is connected"
        );
        dispatcher.grant(good, 1);
        let again = next_batch(&mut rx_good).expect("the other worker gets it");
        assert_eq!(again.batch_id, batch.batch_id);
        assert_eq!(
            dispatcher.complete(good, &ok_result(&again)),
            ResultOutcome::Accepted
        );
        assert!(replies.try_recv().expect("delivered").is_ok());
    }

    #[test]
    fn a_chunk_rejected_too_often_fails_its_request() {
        let env = EnvKind::Striker2d.spec();
        let dispatcher = Dispatcher::new();
        let (tx, mut rx) = unbounded_channel();
        let worker = dispatcher.add_worker("w", 1, tx);
        let (_, replies) = dispatcher.submit("e7", &env, 0, &[vec![0.0; env.param_count()]], 4, 0);
        for attempt in 1..=MAX_CHUNK_REJECTIONS {
            dispatcher.grant(worker, 1);
            let batch = next_batch(&mut rx).expect("sent again: the only worker");
            let empty = v1::EvaluationResult {
                evaluations: Vec::new(),
                ..ok_result(&batch)
            };
            assert!(matches!(
                dispatcher.complete(worker, &empty),
                ResultOutcome::Refused(_)
            ));
            if attempt < MAX_CHUNK_REJECTIONS {
                assert!(replies.try_recv().is_err(), "still trying");
            }
        }
        let failed = replies.try_recv().expect("told").expect_err("given up on");
        assert_eq!(failed.attempts, MAX_CHUNK_REJECTIONS);
        let message = failed.to_string();
        assert!(
            message.contains("e7") && message.contains("cannot run it"),
            "{message}"
        );
        dispatcher.grant(worker, 1);
        assert!(next_batch(&mut rx).is_none(), "not sent a sixth time");
        assert_eq!(dispatcher.counters().failed, 1);
    }

    /// What an honest worker answers: the real rollouts of the batch's policies.
    fn true_result(batch: &v1::EvaluationBatch) -> v1::EvaluationResult {
        let env = poms_proto::wire::env_from_wire(batch.env)
            .expect("env")
            .spec();
        let flat =
            poms_proto::unpack_f32(&batch.params, (batch.count * batch.param_count) as usize)
                .expect("params");
        v1::EvaluationResult {
            batch_id: batch.batch_id,
            experiment_id: batch.experiment_id.clone(),
            evaluations: flat
                .chunks(batch.param_count as usize)
                .map(|p| {
                    poms_proto::wire::evaluation_to_wire(&poms_envs::rollout(
                        &env,
                        p,
                        batch.task_seed,
                    ))
                })
                .collect(),
            credit: 0,
        }
    }

    /// A liar's answer: the truth with the first descriptor value nudged by one bit.
    fn lie(batch: &v1::EvaluationBatch) -> v1::EvaluationResult {
        let mut result = true_result(batch);
        let value = &mut result.evaluations[0].descriptor[0];
        *value = f32::from_bits(value.to_bits() ^ 1);
        result
    }

    fn policies(env: &EnvSpec, n: usize) -> Vec<Vec<f32>> {
        (0..n)
            .map(|i| vec![0.01 * i as f32; env.param_count()])
            .collect()
    }

    fn wait(replies: &mpsc::Receiver<ChunkOutcome>) -> ChunkReply {
        replies
            .recv_timeout(std::time::Duration::from_secs(60))
            .expect("a reply within a minute")
            .expect("answered")
    }

    #[test]
    fn a_checked_answer_waits_for_another_worker_to_agree() {
        let env = EnvKind::Striker2d.spec();
        let dispatcher = Dispatcher::with_verification(1.0);
        let (tx_a, mut rx_a) = unbounded_channel();
        let a = dispatcher.add_worker("a", 1, tx_a);
        let (tx_b, mut rx_b) = unbounded_channel();
        let b = dispatcher.add_worker("b", 1, tx_b);
        dispatcher.grant(a, 1);
        let (_, replies) = dispatcher.submit("e", &env, 0, &policies(&env, 2), 2, 0);
        let batch = next_batch(&mut rx_a).expect("sent to a");
        let answer = true_result(&batch);
        assert_eq!(dispatcher.complete(a, &answer), ResultOutcome::Accepted);
        assert!(replies.try_recv().is_err(), "held back until checked");
        dispatcher.grant(a, 1);
        assert!(
            next_batch(&mut rx_a).is_none(),
            "never checked by its own worker"
        );
        dispatcher.grant(b, 1);
        let copy = next_batch(&mut rx_b).expect("the copy goes to b");
        assert_ne!(copy.batch_id, batch.batch_id);
        assert_eq!(copy.params, batch.params);
        assert_eq!(
            dispatcher.complete(b, &true_result(&copy)),
            ResultOutcome::Accepted
        );
        let reply = wait(&replies);
        assert_eq!(
            reply.evaluations,
            poms_envs::evaluate_batch(&env, 0, &policies(&env, 2), 1)
        );
        let counters = dispatcher.counters();
        assert_eq!(
            (counters.verified, counters.verification_evaluations),
            (1, 2)
        );
        assert_eq!(dispatcher.verification_of("e").evaluations, 2);
    }

    #[test]
    fn a_lone_liar_is_checked_by_the_master_condemned_and_banned() {
        let env = EnvKind::Striker2d.spec();
        let dispatcher = Dispatcher::with_verification(0.05);
        let (tx, mut rx) = unbounded_channel();
        let liar = dispatcher.add_worker("liar", 1, tx);
        let mut kicked = dispatcher.disconnect_signal(liar).expect("a signal");
        dispatcher.grant(liar, 1);
        let (_, replies) = dispatcher.submit("e", &env, 0, &policies(&env, 3), 3, 0);
        let batch = next_batch(&mut rx).expect("sent");
        // Its first answers are always checked, whatever the share.
        assert_eq!(
            dispatcher.complete(liar, &lie(&batch)),
            ResultOutcome::Accepted
        );
        let reply = wait(&replies);
        assert_eq!(
            reply.evaluations,
            poms_envs::evaluate_batch(&env, 0, &policies(&env, 3), 1),
            "the evaluator gets the master's own evaluation"
        );
        let reason = kicked.try_recv().expect("disconnected");
        assert!(
            reason.contains("differs from the master's own evaluation"),
            "{reason}"
        );
        assert!(dispatcher.banned("liar").is_some());
        assert_eq!(dispatcher.worker_count(), 0);
        assert_eq!(dispatcher.counters().condemned, 1);
    }

    #[test]
    fn a_worker_found_wrong_sends_back_the_experiments_it_answered_unchecked() {
        let env = EnvKind::Striker2d.spec();
        // Practically nothing is checked after each worker's first two answers.
        let dispatcher = Dispatcher::with_verification(1e-12);
        let (tx_a, mut rx_a) = unbounded_channel();
        let a = dispatcher.add_worker("a", 1, tx_a);
        let (tx_b, mut rx_b) = unbounded_channel();
        let b = dispatcher.add_worker("b", 1, tx_b);
        // a's first two answers are honest and checked by b.
        for _ in 0..2 {
            dispatcher.grant(a, 1);
            let (_, replies) = dispatcher.submit("e", &env, 0, &policies(&env, 1), 1, 3);
            let batch = next_batch(&mut rx_a).expect("to a");
            dispatcher.complete(a, &true_result(&batch));
            dispatcher.grant(b, 1);
            let copy = next_batch(&mut rx_b).expect("copy to b");
            dispatcher.complete(b, &true_result(&copy));
            wait(&replies);
        }
        // Its third goes through unchecked, at mark 7.
        dispatcher.grant(a, 1);
        let (_, replies) = dispatcher.submit("e", &env, 0, &policies(&env, 1), 1, 7);
        let batch = next_batch(&mut rx_a).expect("to a");
        dispatcher.complete(a, &true_result(&batch));
        wait(&replies);
        assert_eq!(dispatcher.take_rollback("e"), None);
        // b's first answer is checked by a, which lies: the master decides against a.
        dispatcher.grant(b, 1);
        let (_, replies) = dispatcher.submit("e", &env, 0, &policies(&env, 1), 1, 9);
        let batch = next_batch(&mut rx_b).expect("to b");
        dispatcher.complete(b, &true_result(&batch));
        dispatcher.grant(a, 1);
        let copy = next_batch(&mut rx_a).expect("copy to a");
        dispatcher.complete(a, &lie(&copy));
        wait(&replies);
        let rollback = dispatcher.take_rollback("e").expect("a rollback");
        assert_eq!((rollback.mark, rollback.worker.as_str()), (7, "a"));
        assert!(dispatcher.banned("a").is_some() && dispatcher.banned("b").is_none());
        assert_eq!(dispatcher.take_rollback("e"), None, "taken once");
    }

    #[test]
    fn late_results_of_a_cancelled_chunk_are_expected_others_are_not() {
        let env = EnvKind::Striker2d.spec();
        let dispatcher = Dispatcher::new();
        let (tx, mut rx) = unbounded_channel();
        let worker = dispatcher.add_worker("w", 1, tx);
        dispatcher.grant(worker, 2);
        let (ids, _replies) =
            dispatcher.submit("e", &env, 0, &[vec![0.0; env.param_count()]], 4, 0);
        let batch = next_batch(&mut rx).expect("sent");
        dispatcher.abandon(&ids);
        assert_eq!(
            dispatcher.complete(worker, &ok_result(&batch)),
            ResultOutcome::Dropped
        );
        let stranger = v1::EvaluationResult {
            batch_id: 1 << 60,
            ..ok_result(&batch)
        };
        assert_eq!(
            dispatcher.complete(worker, &stranger),
            ResultOutcome::NotHeld
        );
    }
}

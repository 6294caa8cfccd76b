//! The gRPC implementation of [`Evaluator`]: batches go to whichever workers are connected.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use poms_envs::{EnvSpec, Evaluation};

use super::dispatcher::Dispatcher;
use crate::evaluator::{Evaluator, EvaluatorError};

/// Sends an experiment's batches through the shared [`Dispatcher`] and waits for them.
#[derive(Debug)]
pub struct RemotePool {
    dispatcher: Arc<Dispatcher>,
    experiment_id: String,
    cancelled: Arc<AtomicBool>,
    max_chunk: usize,
    /// Evaluations at the experiment's latest checkpoint (the rollback mark of what it
    /// submits now).
    checkpointed_at: Arc<AtomicU64>,
}

impl RemotePool {
    /// A pool for one experiment; setting `cancelled` makes a waiting `evaluate` give up.
    /// `checkpointed_at` is kept by whoever writes the experiment's checkpoints.
    pub fn new(
        dispatcher: Arc<Dispatcher>,
        experiment_id: String,
        cancelled: Arc<AtomicBool>,
        max_chunk: usize,
        checkpointed_at: Arc<AtomicU64>,
    ) -> Self {
        Self {
            dispatcher,
            experiment_id,
            cancelled,
            max_chunk: max_chunk.max(1),
            checkpointed_at,
        }
    }

    /// The rollback the experiment must take, as the error that stops its run.
    fn rollback(&self) -> Option<EvaluatorError> {
        let rollback = self.dispatcher.take_rollback(&self.experiment_id)?;
        Some(EvaluatorError::RollBack {
            mark: rollback.mark,
            worker: rollback.worker,
            reason: rollback.reason,
        })
    }

    /// Chunks small enough that every connected thread gets about two, so one slow worker
    /// does not hold up an iteration; results do not depend on it.
    fn chunk_size(&self, batch: usize) -> usize {
        let threads = self.dispatcher.worker_threads().max(4) as usize;
        batch
            .div_ceil(threads.saturating_mul(2))
            .clamp(1, self.max_chunk)
    }
}

impl Evaluator for RemotePool {
    fn evaluate(
        &mut self,
        env: &EnvSpec,
        task_seed: u64,
        batch: &[Vec<f32>],
    ) -> Result<Vec<Evaluation>, EvaluatorError> {
        if let Some(rollback) = self.rollback() {
            return Err(rollback);
        }
        let chunk_size = self.chunk_size(batch.len());
        let mark = self.checkpointed_at.load(Ordering::SeqCst);
        let (ids, replies) =
            self.dispatcher
                .submit(&self.experiment_id, env, task_seed, batch, chunk_size, mark);
        let mut slots: Vec<Option<Evaluation>> = vec![None; batch.len()];
        let mut waiting = ids.len();
        while waiting > 0 {
            match replies.recv_timeout(Duration::from_millis(100)) {
                Ok(Err(failed)) => {
                    // No worker can run one chunk: the others are not worth waiting for.
                    self.dispatcher.abandon(&ids);
                    return Err(EvaluatorError::Rejected(failed.to_string()));
                }
                Ok(Ok(reply)) => {
                    for (i, evaluation) in reply.evaluations.into_iter().enumerate() {
                        if let Some(slot) = slots.get_mut(reply.offset + i) {
                            *slot = Some(evaluation);
                        }
                    }
                    waiting -= 1;
                }
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                    if self.cancelled.load(Ordering::SeqCst) {
                        self.dispatcher.abandon(&ids);
                        return Err(EvaluatorError::Unavailable("experiment cancelled".into()));
                    }
                }
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                    return Err(EvaluatorError::Unavailable(
                        "dispatcher dropped the batch".into(),
                    ));
                }
            }
        }
        // Nothing of this batch is used if the run must go back anyway.
        if let Some(rollback) = self.rollback() {
            return Err(rollback);
        }
        let evaluations: Vec<Evaluation> = slots.into_iter().flatten().collect();
        if evaluations.len() != batch.len() {
            return Err(EvaluatorError::WrongResultCount {
                expected: batch.len(),
                got: evaluations.len(),
            });
        }
        Ok(evaluations)
    }
}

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

    /// The chunk sizes `batch` policies are cut into; results do not depend on them.
    fn chunk_sizes(&self, batch: usize) -> Vec<usize> {
        chunk_sizes_for(
            batch,
            self.dispatcher.queued_policies(),
            self.dispatcher.worker_threads() as usize,
            self.max_chunk,
        )
    }
}

/// Chunks that shrink as the batch drains (factoring): each round cuts one chunk per
/// connected thread, each of half the round's share of the work still waiting (the rest
/// of this batch plus the `queued` policies of other experiments ahead of it). The first
/// round goes out at once, one chunk per thread; as a worker answers, the queue hands it
/// the next, smaller chunk, so the slowest worker's last chunk is small and an iteration
/// no longer ends on the unluckiest of equal chunks (2D-Striker's rollouts are bimodal:
/// median 0.4 ms, one in five near the 3 ms cap). Behind other experiments' work (a
/// sweep) the share counts their queue too, so chunks stay large: fewer messages for the
/// master, which is what it spends its time on with hundreds of workers. With more
/// threads than policies, one policy per chunk.
///
/// Measured against equal chunks, two per thread, all sent at once (scale bench, one
/// 2D-Striker experiment, median iteration between refits at 4 / 8 / 16 / 32 / 64 slots):
/// 65 / 40 / 28 / 23 / 20 ms against 70 / 45 / 31 / 24 / 19 ms. An earlier measurement
/// that favoured equal chunks was made while the master's sockets lacked `TCP_NODELAY`,
/// when every extra round trip could wait ~40 ms for a delayed ACK.
fn chunk_sizes_for(batch: usize, queued: usize, threads: usize, max_chunk: usize) -> Vec<usize> {
    let threads = threads.max(1);
    let max_chunk = max_chunk.max(1);
    let mut sizes = Vec::new();
    let mut left = batch;
    while left > 0 {
        let size = (left + queued)
            .div_ceil(threads.saturating_mul(2))
            .clamp(1, max_chunk);
        for _ in 0..threads {
            let cut = size.min(left);
            if cut == 0 {
                break;
            }
            sizes.push(cut);
            left -= cut;
        }
    }
    sizes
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
        let sizes = self.chunk_sizes(batch.len());
        let mark = self.checkpointed_at.load(Ordering::SeqCst);
        let (ids, replies) = self.dispatcher.submit_gathered(
            &self.experiment_id,
            env,
            task_seed,
            batch,
            &sizes,
            mark,
        );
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

#[cfg(test)]
mod tests {
    use super::chunk_sizes_for;

    #[test]
    fn chunks_cover_the_batch_shrink_as_it_drains_and_grow_behind_other_work() {
        for (batch, queued, threads, max_chunk) in [
            (200, 0, 8, 256),
            (200, 0, 512, 256),
            (7, 0, 1, 256),
            (200, 5000, 512, 256),
            (1000, 0, 1, 16),
        ] {
            let sizes = chunk_sizes_for(batch, queued, threads, max_chunk);
            assert_eq!(sizes.iter().sum::<usize>(), batch);
            assert!(sizes.windows(2).all(|w| w[0] >= w[1]), "{sizes:?}");
            assert!(
                sizes.iter().all(|s| (1..=max_chunk).contains(s)),
                "{sizes:?}"
            );
        }
        assert_eq!(chunk_sizes_for(200, 0, 512, 256), vec![1; 200]);
        // Rounds of 4 (one chunk per thread), each half of what is left over 4.
        assert_eq!(
            chunk_sizes_for(200, 0, 4, 256),
            [
                vec![25; 4],
                vec![13; 4],
                vec![6; 4],
                vec![3; 4],
                vec![2; 4],
                vec![1; 4]
            ]
            .concat()
        );
        assert_eq!(chunk_sizes_for(7, 0, 1, 256), vec![4, 2, 1]);
        // Behind other experiments' work the chunks stay larger: fewer messages.
        assert!(chunk_sizes_for(200, 8000, 512, 256).len() < 40);
        assert!(chunk_sizes_for(0, 0, 8, 256).is_empty());
    }
}

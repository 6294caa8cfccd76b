//! The one seam between the search and the physics.
//!
//! The driver hands an [`Evaluator`] a batch of parameter vectors and gets one
//! [`Evaluation`] per vector back, in order. [`LocalPool`] runs them on threads of this
//! process; the gRPC pool sends them to workers. Nothing above this trait knows which.

use poms_envs::{EnvSpec, Evaluation};

/// Why a batch could not be evaluated at all (single rollouts fail inside `Evaluation`).
#[derive(Debug, thiserror::Error)]
pub enum EvaluatorError {
    /// The evaluator returned a different number of results than it was given policies.
    #[error("evaluator returned {got} results for {expected} policies")]
    WrongResultCount {
        /// Policies sent.
        expected: usize,
        /// Results received.
        got: usize,
    },
    /// The evaluator was shut down or lost every way to run work.
    #[error("evaluator unavailable: {0}")]
    Unavailable(String),
    /// Part of the batch could not be evaluated: every attempt's results were rejected.
    #[error("evaluation failed: {0}")]
    Rejected(String),
    /// Answers the run already used came from a worker since found returning wrong
    /// results: the run must go back to a checkpoint taken at or before `mark` evaluations.
    #[error(
        "worker {worker} was found returning wrong results ({reason}); the run goes back to \
         its checkpoint at or before {mark} evaluations"
    )]
    RollBack {
        /// Evaluations at the latest checkpoint before the worker's first unchecked answer.
        mark: u64,
        /// The worker.
        worker: String,
        /// What it got wrong.
        reason: String,
    },
}

/// Something that turns parameter vectors into evaluations.
pub trait Evaluator {
    /// Evaluates `batch` on `env` with the experiment's `task_seed`, in batch order.
    fn evaluate(
        &mut self,
        env: &EnvSpec,
        task_seed: u64,
        batch: &[Vec<f32>],
    ) -> Result<Vec<Evaluation>, EvaluatorError>;
}

/// Evaluates on a fixed number of threads of this process.
#[derive(Debug, Clone)]
pub struct LocalPool {
    threads: usize,
}

impl LocalPool {
    /// A pool of `threads` threads (0 means one per available core).
    pub fn new(threads: usize) -> Self {
        let threads = if threads == 0 {
            std::thread::available_parallelism().map_or(1, usize::from)
        } else {
            threads
        };
        Self { threads }
    }

    /// Number of threads rollouts run on.
    pub fn threads(&self) -> usize {
        self.threads
    }
}

impl Evaluator for LocalPool {
    fn evaluate(
        &mut self,
        env: &EnvSpec,
        task_seed: u64,
        batch: &[Vec<f32>],
    ) -> Result<Vec<Evaluation>, EvaluatorError> {
        Ok(poms_envs::evaluate_batch(
            env,
            task_seed,
            batch,
            self.threads,
        ))
    }
}

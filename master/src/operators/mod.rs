//! Search operators: where children come from.
//!
//! Every algorithm is one [`Operator`]: it proposes a batch of children from the archive
//! (`ask`), hears what became of them (`tell`), and, if it learns, refits between loops
//! (`refit`). The driver owns the schedule and the archive; operators own nothing but
//! their own model state. Randomness is always passed in, never global.

mod mape_iso;
mod ps_glorot;
mod ps_uniform;
pub mod sampling;
pub mod selection;

pub use mape_iso::MapeIso;
pub use ps_glorot::PsGlorot;
pub use ps_uniform::PsUniform;

use poms_envs::PolicyShape;

use crate::archive::{GridArchive, Insertion};
use crate::config::{Algo, ExperimentSpec};
use crate::rng::ChaCha8Rng;

/// How a candidate was made (logged per evaluation, and the basis of the mixing ratio).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// Sampled from scratch (initial population, random search).
    Fresh,
    /// Mutated in parameter space.
    ParameterSpace,
    /// Mutated in a learned latent space and decoded.
    LatentSpace,
}

/// One child proposed for evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// Flat policy parameters.
    pub params: Vec<f32>,
    /// The archive cell of its parent, if it has one.
    pub parent: Option<usize>,
    /// How it was made.
    pub origin: Origin,
}

impl Candidate {
    /// A candidate sampled from scratch.
    pub fn fresh(params: Vec<f32>) -> Self {
        Self {
            params,
            parent: None,
            origin: Origin::Fresh,
        }
    }
}

/// What a refit of a learned model reports (coverage.csv columns and logs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefitReport {
    /// Held-out reconstruction error after training.
    pub test_loss: f64,
    /// Training epochs run.
    pub epochs: u64,
}

/// A search algorithm, as the driver sees it.
pub trait Operator: Send {
    /// The initial population; U(-1, 1) per parameter unless the algorithm says otherwise.
    fn initial_population(
        &mut self,
        shape: PolicyShape,
        count: usize,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Candidate> {
        (0..count)
            .map(|_| Candidate::fresh(sampling::uniform(shape.param_count(), rng)))
            .collect()
    }

    /// Proposes `count` children of the archive's elites.
    fn ask(&mut self, archive: &GridArchive, count: usize, rng: &mut ChaCha8Rng) -> Vec<Candidate>;

    /// Hears what became of the last batch, in candidate order.
    fn tell(&mut self, _candidates: &[Candidate], _outcomes: &[Insertion]) {}

    /// Refits a learned model on the archive between loops; `None` if nothing is learnt.
    fn refit(&mut self, _archive: &GridArchive, _rng: &mut ChaCha8Rng) -> Option<RefitReport> {
        None
    }
}

/// The operator of `spec.algo`, configured from the spec.
pub fn build(spec: &ExperimentSpec) -> Box<dyn Operator> {
    let shape = spec.env.spec().policy_shape();
    match spec.algo {
        Algo::MapeIso => Box::new(MapeIso::new(spec.sigma as f32, shape)),
        Algo::PsUniform => Box::new(PsUniform::new(shape)),
        Algo::PsGlorot => Box::new(PsGlorot::new(shape)),
    }
}

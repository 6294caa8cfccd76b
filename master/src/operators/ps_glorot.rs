//! ps-glorot: random search with fresh Glorot-normal policies, from the first evaluation.

use poms_envs::PolicyShape;

use super::{Candidate, Operator, sampling};
use crate::archive::GridArchive;
use crate::rng::ChaCha8Rng;

/// Ignores the archive; every policy, the initial population included, is Glorot-normal.
#[derive(Debug, Clone)]
pub struct PsGlorot {
    shape: PolicyShape,
}

impl PsGlorot {
    /// Random search over policies of `shape`.
    pub fn new(shape: PolicyShape) -> Self {
        Self { shape }
    }
}

impl Operator for PsGlorot {
    fn initial_population(
        &mut self,
        shape: PolicyShape,
        count: usize,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Candidate> {
        (0..count)
            .map(|_| Candidate::fresh(sampling::glorot(shape, rng)))
            .collect()
    }

    fn ask(
        &mut self,
        _archive: &GridArchive,
        count: usize,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Candidate> {
        self.initial_population(self.shape, count, rng)
    }
}

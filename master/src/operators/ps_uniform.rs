//! ps-uniform: random search with fresh U(-1, 1) policies.

use poms_envs::PolicyShape;

use super::{Candidate, Operator};
use crate::archive::GridArchive;
use crate::rng::ChaCha8Rng;

/// Ignores the archive; every child is a fresh uniform sample.
#[derive(Debug, Clone)]
pub struct PsUniform {
    shape: PolicyShape,
}

impl PsUniform {
    /// Random search over policies of `shape`.
    pub fn new(shape: PolicyShape) -> Self {
        Self { shape }
    }
}

impl Operator for PsUniform {
    fn ask(
        &mut self,
        _archive: &GridArchive,
        count: usize,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Candidate> {
        self.initial_population(self.shape, count, rng)
    }
}

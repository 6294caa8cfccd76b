//! MAPE-Iso: θ' = θ + N(0, σ² I) in parameter space.

use poms_envs::PolicyShape;

use super::{Candidate, Operator, Origin, sampling, selection};
use crate::archive::GridArchive;
use crate::rng::ChaCha8Rng;

/// Isotropic Gaussian mutation of uniformly selected elites.
#[derive(Debug, Clone)]
pub struct MapeIso {
    sigma: f32,
    shape: PolicyShape,
}

impl MapeIso {
    /// `sigma` is the standard deviation of the per-parameter noise.
    pub fn new(sigma: f32, shape: PolicyShape) -> Self {
        Self { sigma, shape }
    }
}

impl Operator for MapeIso {
    fn ask(&mut self, archive: &GridArchive, count: usize, rng: &mut ChaCha8Rng) -> Vec<Candidate> {
        let parents = selection::uniform_parents(archive, count, rng);
        if parents.is_empty() {
            // Nothing survived the initial population: keep sampling from scratch.
            return self.initial_population(self.shape, count, rng);
        }
        parents
            .into_iter()
            .map(|cell| {
                let mut params = archive
                    .get(cell)
                    .map(|elite| elite.params.clone())
                    .unwrap_or_default();
                sampling::add_isotropic_noise(&mut params, self.sigma, rng);
                Candidate {
                    params,
                    parent: Some(cell),
                    origin: Origin::ParameterSpace,
                }
            })
            .collect()
    }
}

//! PoMS: latent-space mutation with region-based mixing (Algorithm 2 of the paper).
//!
//! Between loops the manifold (AE or PCA) is refit ([`LearnedManifold`]). Each selected
//! parent θ that reconstructs well enough (the rule is the spec's `mixing_errors`) is mutated
//! in latent space (z = E(θ), z' ~ N(z, Σ_Z), child = D(z')); the others get
//! θ + N(0, σ_Θ² I). The same struct serves `poms`, `poms-no-jacobian` and `poms-pca`: they
//! differ in the manifold, in Σ_Z and in whether they mix at all.

use poms_envs::PolicyShape;
use poms_proto::v1;

pub use super::learned::{LearnedManifold, ManifoldKind, ParentCode};
use std::sync::Arc;

use super::{
    Candidate, Operator, Origin, RefitReport, RefitStore, RefitWatcher, RemoteTrainer, sampling,
    selection,
};
use crate::archive::{GridArchive, Insertion};
use crate::checkpoint::CheckpointError;
use crate::config::ManifoldSettings;
use crate::manifold::{LatentCovariance, sample_diagonal, sample_latent};
use crate::rng::ChaCha8Rng;

/// How latent noise is shaped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LatentNoise {
    /// Σ_Z from the decoder Jacobian.
    Jacobian(LatentCovariance),
    /// Σ_Z = diag(spread of the training set's latent codes), PoMS-no-jacobian.
    Spread,
}

/// The PoMS family of operators.
#[derive(Debug, Clone)]
pub struct LatentSearch {
    shape: PolicyShape,
    sigma_theta: f64,
    noise: LatentNoise,
    manifold: LearnedManifold,
}

impl LatentSearch {
    /// A PoMS-family operator.
    pub fn new(
        shape: PolicyShape,
        settings: ManifoldSettings,
        kind: ManifoldKind,
        noise: LatentNoise,
    ) -> Self {
        Self {
            shape,
            sigma_theta: settings.sigma_theta,
            noise,
            manifold: LearnedManifold::new(kind, settings, shape.param_count()),
        }
    }

    /// `poms`: AE, Jacobian-scaled Σ_Z of the configured mode.
    pub fn poms(shape: PolicyShape, settings: ManifoldSettings) -> Self {
        let noise = LatentNoise::Jacobian(settings.latent_covariance);
        Self::new(shape, settings, ManifoldKind::Autoencoder, noise)
    }

    /// The learned manifold (for inspection and benchmarks).
    pub fn learned(&self) -> &LearnedManifold {
        &self.manifold
    }

    /// Children of `parents` (cell, archive revision, params), in order. The manifold's
    /// matrix products are batched over the whole set; the random draws happen per child in
    /// parent order.
    fn children(
        &mut self,
        parents: &[(usize, u64, &[f32])],
        rng: &mut ChaCha8Rng,
    ) -> Vec<Candidate> {
        let mut out: Vec<Candidate> = Vec::with_capacity(parents.len());
        let codes = self.manifold.parent_codes(parents);
        let latent = self.manifold.latent_parents(parents, &codes);
        let mut moved: Vec<(usize, Vec<f64>)> = Vec::new();
        for (((cell, _, params), code), latent) in parents.iter().zip(codes).zip(latent) {
            let z2 = match (code, latent, self.manifold.get()) {
                (Some(code), true, Some(manifold)) => match self.noise {
                    LatentNoise::Jacobian(mode) => {
                        sample_latent(manifold, &code.z, self.sigma_theta, mode, rng)
                    }
                    LatentNoise::Spread => {
                        Some(sample_diagonal(&code.z, &self.manifold.spread, rng))
                    }
                },
                _ => None,
            };
            match z2 {
                Some(z2) => {
                    moved.push((out.len(), z2));
                    out.push(Candidate {
                        params: Vec::new(),
                        parent: Some(*cell),
                        origin: Origin::LatentSpace,
                    });
                }
                None => {
                    let mut child = params.to_vec();
                    sampling::add_isotropic_noise(&mut child, self.sigma_theta as f32, rng);
                    out.push(Candidate {
                        params: child,
                        parent: Some(*cell),
                        origin: Origin::ParameterSpace,
                    });
                }
            }
        }
        if let Some(manifold) = self.manifold.get()
            && !moved.is_empty()
        {
            let zs: Vec<Vec<f64>> = moved.iter().map(|(_, z)| z.clone()).collect();
            for ((slot, _), params) in moved.iter().zip(manifold.decode_batch(&zs)) {
                out[*slot].params = params;
            }
        }
        out
    }
}

impl Operator for LatentSearch {
    fn ask(&mut self, archive: &GridArchive, count: usize, rng: &mut ChaCha8Rng) -> Vec<Candidate> {
        let parents = selection::uniform_parents(archive, count, rng);
        if parents.is_empty() {
            return self.initial_population(self.shape, count, rng);
        }
        let elites: Vec<(usize, u64, &[f32])> = parents
            .into_iter()
            .filter_map(|cell| {
                let elite = archive.get(cell)?;
                Some((cell, archive.revision(cell), elite.params.as_slice()))
            })
            .collect();
        self.children(&elites, rng)
    }

    fn tell(&mut self, candidates: &[Candidate], outcomes: &[Insertion]) {
        self.manifold.record_insertions(candidates, outcomes);
    }

    fn refit(&mut self, archive: &GridArchive, rng: &mut ChaCha8Rng) -> Option<RefitReport> {
        self.manifold.refit(archive, rng)
    }

    fn watch_refits(&mut self, watcher: RefitWatcher) {
        self.manifold.watch(watcher);
    }

    fn train_refits_on(&mut self, trainer: Arc<dyn RemoteTrainer>) {
        self.manifold.train_on(trainer);
    }

    fn keep_refits(&mut self, store: Arc<dyn RefitStore>) {
        self.manifold.keep_in(store);
    }

    fn save_state(&self) -> v1::OperatorState {
        let mut state = v1::OperatorState::default();
        self.manifold.save(&mut state);
        state
    }

    fn restore_state(&mut self, state: &v1::OperatorState) -> Result<(), CheckpointError> {
        self.manifold.restore(state)
    }
}

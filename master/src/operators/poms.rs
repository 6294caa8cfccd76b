//! PoMS: latent-space mutation with region-based mixing (Algorithm 2 of the paper).
//!
//! Between loops the manifold (AE or PCA) is refit on every policy in the archive, and
//! the mixing threshold ε_recn is set to the archive's mean reconstruction error. Each
//! selected parent θ with ‖θ − D(E(θ))‖² < ε_recn is mutated in latent space
//! (z = E(θ), z' ~ N(z, Σ_Z), child = D(z')); the others get θ + N(0, σ_Θ² I).
//! The same struct serves `poms`, `poms-no-jacobian` and `poms-pca`: they differ only in
//! the manifold and in Σ_Z.

use poms_envs::PolicyShape;
use poms_proto::v1;

use std::collections::HashMap;
use std::ops::ControlFlow;
use std::sync::Arc;

use super::{
    Candidate, Operator, Origin, RefitDetail, RefitReport, RefitWatcher, sampling, selection,
};
use crate::archive::GridArchive;
use crate::checkpoint::{CheckpointError, codec};
use crate::config::ManifoldSettings;
use crate::manifold::autoencoder::Autoencoder;
use crate::manifold::pca::Pca;
use crate::manifold::train::train_watched;
use crate::manifold::{LatentCovariance, Manifold, sample_diagonal, sample_latent};
use crate::rng::ChaCha8Rng;

/// Which manifold is learnt.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ManifoldKind {
    /// The autoencoder, trained with burn; weights carry over between refits.
    Autoencoder,
    /// PCA, refit from scratch.
    Pca,
}

/// How latent noise is shaped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LatentNoise {
    /// Σ_Z from the decoder Jacobian.
    Jacobian(LatentCovariance),
    /// Σ_Z = diag(range of the archive's latent codes per dimension), as the paper's
    /// PoMS-no-jacobian (the range enters as a variance).
    Spread,
}

/// The learned state shared by the manifold-based operators (also used by DDE).
#[derive(Debug, Clone)]
pub struct LearnedManifold {
    kind: ManifoldKind,
    settings: ManifoldSettings,
    params: usize,
    ae: Option<Autoencoder>,
    pca: Option<Pca>,
    /// ε_recn: mean reconstruction error over the archive after the last refit.
    pub threshold: f64,
    /// Per-dimension range of the archive's latent codes after the last refit.
    pub spread: Vec<f64>,
    /// [`LearnedManifold::latent_codes`]' memo since the last refit: cell → (the elite's
    /// archive revision, its latent code if it is under ε_recn). Parents are drawn from
    /// the same archive thousands of times per loop, and encoding and decoding them was
    /// most of a PoMS iteration's time outside rollouts.
    codes: HashMap<usize, (u64, Option<Vec<f64>>)>,
    /// Who hears each refit's epochs, if anyone.
    watcher: Option<RefitWatcher>,
}

impl LearnedManifold {
    /// Nothing learnt yet.
    pub fn new(kind: ManifoldKind, settings: ManifoldSettings, params: usize) -> Self {
        Self {
            kind,
            settings,
            params,
            ae: None,
            pca: None,
            threshold: f64::INFINITY,
            spread: Vec::new(),
            codes: HashMap::new(),
            watcher: None,
        }
    }

    /// Reports every later refit's epochs to `watcher`.
    pub fn watch(&mut self, watcher: RefitWatcher) {
        self.watcher = Some(watcher);
    }

    /// The current manifold, once one has been fit.
    pub fn get(&self) -> Option<&dyn Manifold> {
        match self.kind {
            ManifoldKind::Autoencoder => self.ae.as_ref().map(|m| m as &dyn Manifold),
            ManifoldKind::Pca => self.pca.as_ref().map(|m| m as &dyn Manifold),
        }
    }

    /// Refits on every elite of the archive; `None` if it holds fewer than two.
    pub fn refit(&mut self, archive: &GridArchive, rng: &mut ChaCha8Rng) -> Option<RefitReport> {
        let (cells, data): (Vec<usize>, Vec<Vec<f32>>) = archive
            .filled_cells()
            .iter()
            .filter_map(|c| archive.get(*c).map(|e| (*c, e.params.clone())))
            .unzip();
        if data.len() < 2 {
            return None;
        }
        let report = match self.kind {
            ManifoldKind::Autoencoder => {
                let s = &self.settings;
                let current = self.ae.take().unwrap_or_else(|| {
                    Autoencoder::new(self.params, s.hidden_size, s.latent_size, rng)
                });
                let watcher = self.watcher.clone();
                let (trained, report) =
                    train_watched(&current, &data, &s.train, rng, &mut |progress| {
                        watcher
                            .as_ref()
                            .map_or(ControlFlow::Continue(()), |w| w.notify(progress))
                    });
                let detail = RefitDetail {
                    train_curve: report.train_curve.iter().map(|v| *v as f32).collect(),
                    test_curve: report.test_curve.iter().map(|v| *v as f32).collect(),
                    weights: trained.flat_weights(),
                };
                self.ae = Some(trained);
                RefitReport {
                    test_loss: report.test_loss,
                    epochs: report.epochs,
                    detail: Some(Arc::new(detail)),
                }
            }
            ManifoldKind::Pca => {
                let pca = Pca::fit(&data, self.settings.latent_size, rng);
                let weights = pca
                    .mean
                    .iter()
                    .chain(&pca.basis.data)
                    .map(|v| *v as f32)
                    .collect();
                self.pca = Some(pca);
                RefitReport {
                    test_loss: f64::NAN,
                    epochs: 0,
                    detail: Some(Arc::new(RefitDetail {
                        weights,
                        ..RefitDetail::default()
                    })),
                }
            }
        };
        let Some(manifold) = self.get() else {
            return Some(report);
        };
        let mut total = 0.0;
        let m = manifold.latent_size();
        let (mut low, mut high) = (vec![f64::INFINITY; m], vec![f64::NEG_INFINITY; m]);
        let mut encoded = Vec::with_capacity(data.len());
        // The same batched path as `latent_codes`, so parents are compared like with like.
        for chunk in data.chunks(1024) {
            let rows: Vec<&[f32]> = chunk.iter().map(Vec::as_slice).collect();
            let zs = manifold.encode_batch(&rows);
            let backs = manifold.decode_batch(&zs);
            for ((row, back), z) in rows.iter().zip(&backs).zip(zs) {
                let error = squared_distance(row, back);
                total += error;
                for (i, zi) in z.iter().enumerate() {
                    low[i] = low[i].min(*zi);
                    high[i] = high[i].max(*zi);
                }
                encoded.push((z, error));
            }
        }
        self.threshold = total / data.len() as f64;
        // Every elite's code under the new manifold, as `latent_codes` would compute it.
        self.codes = cells
            .iter()
            .zip(encoded)
            .map(|(cell, (z, error))| {
                let code = (error < self.threshold).then_some(z);
                (*cell, (archive.revision(*cell), code))
            })
            .collect();
        self.spread = low
            .iter()
            .zip(&high)
            .map(|(l, h)| (h - l).max(0.0))
            .collect();
        let mut report = report;
        if report.test_loss.is_nan() {
            // PCA: report the archive's mean reconstruction error instead.
            report.test_loss = self.threshold;
        }
        Some(report)
    }
}

impl LearnedManifold {
    /// For each parent (cell, archive revision, parameters): its latent code z = E(θ) when
    /// its reconstruction error ‖θ − D(E(θ))‖² is under ε_recn (so it is mutated in latent
    /// space), `None` when it is not or nothing has been fit yet. Memoised per elite until
    /// the next refit; the misses go through the manifold as one batch, and every row's
    /// result is independent of its batch, so the memo never changes a bit.
    pub fn latent_codes(&mut self, parents: &[(usize, u64, &[f32])]) -> Vec<Option<Vec<f64>>> {
        let mut misses: Vec<(usize, u64, &[f32])> = Vec::new();
        for &(cell, revision, params) in parents {
            let known = self.codes.get(&cell).is_some_and(|(r, _)| *r == revision);
            if !known && !misses.iter().any(|(c, _, _)| *c == cell) {
                misses.push((cell, revision, params));
            }
        }
        let Some(manifold) = self.get() else {
            return vec![None; parents.len()];
        };
        if !misses.is_empty() {
            let rows: Vec<&[f32]> = misses.iter().map(|(_, _, p)| *p).collect();
            let zs = manifold.encode_batch(&rows);
            let backs = manifold.decode_batch(&zs);
            let threshold = self.threshold;
            let fresh: Vec<Option<Vec<f64>>> = zs
                .into_iter()
                .zip(backs.iter().zip(&rows))
                .map(|(z, (back, row))| (squared_distance(row, back) < threshold).then_some(z))
                .collect();
            for ((cell, revision, _), code) in misses.iter().zip(fresh) {
                self.codes.insert(*cell, (*revision, code));
            }
        }
        parents
            .iter()
            .map(|(cell, _, _)| self.codes.get(cell).and_then(|(_, code)| code.clone()))
            .collect()
    }

    /// Writes the learned state into `state` (for a checkpoint).
    pub fn save(&self, state: &mut v1::OperatorState) {
        state.autoencoder = self
            .ae
            .as_ref()
            .map(codec::autoencoder_to_wire)
            .unwrap_or_default();
        state.pca = self.pca.as_ref().map(codec::pca_to_wire);
        state.threshold = Some(self.threshold);
        state.spread = self.spread.clone();
    }

    /// Restores what [`LearnedManifold::save`] wrote.
    pub fn restore(&mut self, state: &v1::OperatorState) -> Result<(), CheckpointError> {
        let s = &self.settings;
        self.ae = if state.autoencoder.is_empty() {
            None
        } else {
            Some(codec::autoencoder_from_wire(
                &state.autoencoder,
                self.params,
                s.hidden_size,
                s.latent_size,
            )?)
        };
        self.pca = state
            .pca
            .as_ref()
            .map(|p| codec::pca_from_wire(p, self.params))
            .transpose()?;
        if self.kind == ManifoldKind::Autoencoder && self.pca.is_some()
            || self.kind == ManifoldKind::Pca && self.ae.is_some()
        {
            return Err(CheckpointError::Invalid(
                "the checkpoint holds another kind of manifold than this algorithm learns".into(),
            ));
        }
        self.threshold = state.threshold.unwrap_or(f64::INFINITY);
        self.spread = state.spread.clone();
        // Rebuilt lazily under the restored manifold (same values: it is a memo).
        self.codes.clear();
        Ok(())
    }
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
        let latent_parents = self.manifold.latent_codes(parents);
        let mut moved: Vec<(usize, Vec<f64>)> = Vec::new();
        for ((cell, _, params), z) in parents.iter().zip(latent_parents) {
            let latent = match (z, self.manifold.get()) {
                (Some(z), Some(manifold)) => match self.noise {
                    LatentNoise::Jacobian(mode) => {
                        sample_latent(manifold, &z, self.sigma_theta, mode, rng)
                    }
                    LatentNoise::Spread => Some(sample_diagonal(&z, &self.manifold.spread, rng)),
                },
                _ => None,
            };
            match latent {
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

fn squared_distance(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum()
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

    fn refit(&mut self, archive: &GridArchive, rng: &mut ChaCha8Rng) -> Option<RefitReport> {
        self.manifold.refit(archive, rng)
    }

    fn watch_refits(&mut self, watcher: RefitWatcher) {
        self.manifold.watch(watcher);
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

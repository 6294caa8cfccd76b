//! DDE: data-driven encoding MAP-Elites (Gaier, Asteroth & Mouret 2020), as the PoMS
//! paper ran it: the same AE as PoMS, three variation operators and a UCB1 bandit that
//! picks, per iteration, the mix in which they are used, rewarded by the share of that
//! iteration's children inserted into the archive.
//!
//! Operators (DESIGN §6; all σ are standard deviations):
//! - reconstruction crossover: θ + α (D(E(θ)) − θ), α ~ U(0, 1) — a line crossover between
//!   the elite and its reconstruction (marked `LatentSpace`: it goes through the AE);
//! - Iso+LineDD with σ_iso = 0.003, σ_line = 0.1;
//! - Gaussian: θ + N(0, 0.003² I).

use poms_envs::PolicyShape;
use poms_proto::v1;
use rand::RngExt;

use super::mape_isolinedd::{iso_line_dd, other_elite};
use super::poms::{LearnedManifold, ManifoldKind};
use super::{Candidate, Operator, Origin, RefitReport, RefitWatcher, sampling, selection};
use crate::archive::{GridArchive, Insertion};
use crate::checkpoint::CheckpointError;
use crate::config::ManifoldSettings;
use crate::rng::ChaCha8Rng;

/// σ_iso of DDE's Iso+LineDD.
pub const ISO_SIGMA: f32 = 0.003;
/// σ_line of DDE's Iso+LineDD.
pub const LINE_SIGMA: f32 = 0.1;
/// σ of DDE's Gaussian mutation.
pub const GAUSSIAN_SIGMA: f32 = 0.003;

/// The bandit's arms: shares of (reconstruction crossover, Iso+LineDD, Gaussian).
pub const ARMS: [[f64; 3]; 7] = [
    [1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
    [0.5, 0.5, 0.0],
    [0.5, 0.0, 0.5],
    [0.0, 0.5, 0.5],
    [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0],
];

/// UCB1 (Auer et al. 2002): play every arm once, then argmax mean + c √(2 ln t / n).
#[derive(Debug, Clone, PartialEq)]
pub struct Ucb1 {
    counts: Vec<u64>,
    sums: Vec<f64>,
    exploration: f64,
}

impl Ucb1 {
    /// `arms` arms with exploration constant `exploration` (1 = the textbook UCB1).
    pub fn new(arms: usize, exploration: f64) -> Self {
        Self {
            counts: vec![0; arms],
            sums: vec![0.0; arms],
            exploration,
        }
    }

    /// The arm to play next (ties go to the lowest index: deterministic).
    pub fn choose(&self) -> usize {
        if let Some(untried) = self.counts.iter().position(|c| *c == 0) {
            return untried;
        }
        let total: u64 = self.counts.iter().sum();
        let ln_t = (total as f64).ln();
        let score = |a: usize| {
            let n = self.counts[a] as f64;
            self.sums[a] / n + self.exploration * (2.0 * ln_t / n).sqrt()
        };
        (0..self.counts.len())
            .max_by(|a, b| score(*a).total_cmp(&score(*b)).then(b.cmp(a)))
            .unwrap_or(0)
    }

    /// Records `reward` for `arm`.
    pub fn update(&mut self, arm: usize, reward: f64) {
        if arm < self.counts.len() {
            self.counts[arm] += 1;
            self.sums[arm] += reward;
        }
    }

    /// How often each arm was played.
    pub fn counts(&self) -> &[u64] {
        &self.counts
    }
}

/// The `dde` operator.
#[derive(Debug, Clone)]
pub struct Dde {
    shape: PolicyShape,
    manifold: LearnedManifold,
    bandit: Ucb1,
    last_arm: Option<usize>,
}

impl Dde {
    /// With the PoMS autoencoder settings.
    pub fn new(shape: PolicyShape, settings: ManifoldSettings) -> Self {
        Self {
            shape,
            manifold: LearnedManifold::new(
                ManifoldKind::Autoencoder,
                settings,
                shape.param_count(),
            ),
            bandit: Ucb1::new(ARMS.len(), 1.0),
            last_arm: None,
        }
    }

    /// The bandit (for inspection).
    pub fn bandit(&self) -> &Ucb1 {
        &self.bandit
    }

    /// A child of `parent` by `operator` (1 = Iso+LineDD, 2 = Gaussian; 0 = reconstruction
    /// crossover with the parent's reconstruction `back`, falling back to 1 without one).
    fn child(
        archive: &GridArchive,
        cell: usize,
        operator: usize,
        back: Option<&[f32]>,
        rng: &mut ChaCha8Rng,
    ) -> Option<(Vec<f32>, Origin)> {
        let parent = &archive.get(cell)?.params;
        match (operator, back) {
            (0, Some(back)) => {
                let alpha: f32 = rng.random_range(0.0..1.0);
                let child = parent
                    .iter()
                    .zip(back)
                    .map(|(a, r)| a + alpha * (r - a))
                    .collect();
                Some((child, Origin::LatentSpace))
            }
            (0 | 1, _) => {
                let other = &archive.get(other_elite(archive, cell, rng))?.params;
                let child = iso_line_dd(parent, other, ISO_SIGMA, LINE_SIGMA, rng);
                Some((child, Origin::ParameterSpace))
            }
            _ => {
                let mut child = parent.clone();
                sampling::add_isotropic_noise(&mut child, GAUSSIAN_SIGMA, rng);
                Some((child, Origin::ParameterSpace))
            }
        }
    }
}

impl Operator for Dde {
    fn ask(&mut self, archive: &GridArchive, count: usize, rng: &mut ChaCha8Rng) -> Vec<Candidate> {
        let parents = selection::uniform_parents(archive, count, rng);
        if parents.is_empty() {
            self.last_arm = None;
            return self.initial_population(self.shape, count, rng);
        }
        let arm = self.bandit.choose();
        self.last_arm = Some(arm);
        let shares = ARMS[arm];
        let operators: Vec<usize> = parents
            .iter()
            .map(|_| {
                let u: f64 = rng.random_range(0.0..1.0);
                if u < shares[0] {
                    0
                } else if u < shares[0] + shares[1] {
                    1
                } else {
                    2
                }
            })
            .collect();
        // Reconstructions of the crossover parents, as one batch through the AE.
        let mut backs: Vec<Option<Vec<f32>>> = vec![None; parents.len()];
        if let Some(m) = self.manifold.get() {
            let picked: Vec<usize> = (0..parents.len()).filter(|i| operators[*i] == 0).collect();
            let rows: Vec<&[f32]> = picked
                .iter()
                .filter_map(|i| archive.get(parents[*i]).map(|e| e.params.as_slice()))
                .collect();
            if rows.len() == picked.len() && !rows.is_empty() {
                let decoded = m.decode_batch(&m.encode_batch(&rows));
                for (i, back) in picked.into_iter().zip(decoded) {
                    backs[i] = Some(back);
                }
            }
        }
        parents
            .into_iter()
            .zip(operators)
            .zip(backs)
            .filter_map(|((cell, operator), back)| {
                let (params, origin) = Self::child(archive, cell, operator, back.as_deref(), rng)?;
                Some(Candidate {
                    params,
                    parent: Some(cell),
                    origin,
                })
            })
            .collect()
    }

    fn tell(&mut self, candidates: &[Candidate], outcomes: &[Insertion]) {
        if let Some(arm) = self.last_arm.take()
            && !candidates.is_empty()
        {
            let inserted = outcomes.iter().filter(|o| o.inserted()).count();
            self.bandit
                .update(arm, inserted as f64 / candidates.len() as f64);
        }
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
        state.bandit = Some(v1::BanditState {
            counts: self.bandit.counts.clone(),
            sums: self.bandit.sums.clone(),
            last_arm: self.last_arm.map(|a| a as u64),
        });
        state
    }

    fn restore_state(&mut self, state: &v1::OperatorState) -> Result<(), CheckpointError> {
        self.manifold.restore(state)?;
        let bandit = state
            .bandit
            .as_ref()
            .ok_or_else(|| CheckpointError::Invalid("DDE's bandit state is missing".into()))?;
        let arms = self.bandit.counts.len();
        if bandit.counts.len() != arms || bandit.sums.len() != arms {
            return Err(CheckpointError::Invalid(format!(
                "DDE's bandit has {} arms in the checkpoint, {arms} here",
                bandit.counts.len()
            )));
        }
        self.bandit.counts = bandit.counts.clone();
        self.bandit.sums = bandit.sums.clone();
        self.last_arm = bandit
            .last_arm
            .and_then(|a| usize::try_from(a).ok())
            .filter(|a| *a < arms);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Stream, stream};

    #[test]
    fn ucb1_finds_the_best_arm_of_a_planted_problem() {
        let means = [0.2, 0.35, 0.5, 0.3, 0.45];
        let mut bandit = Ucb1::new(means.len(), 1.0);
        let mut rng = stream(4, Stream::Operator);
        for _ in 0..5000 {
            let arm = bandit.choose();
            let reward = if rng.random_bool(means[arm]) {
                1.0
            } else {
                0.0
            };
            bandit.update(arm, reward);
        }
        let best = (0..means.len())
            .max_by_key(|a| bandit.counts()[*a])
            .unwrap_or(0);
        assert_eq!(best, 2, "counts {:?}", bandit.counts());
        assert!(bandit.counts()[2] > 2500, "counts {:?}", bandit.counts());
        assert_eq!(bandit.choose(), 2);
    }
}

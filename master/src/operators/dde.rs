//! DDE: data-driven encoding MAP-Elites (Gaier, Asteroth & Mouret 2020) as the PoMS
//! authors ran it (`ls_mape_dde` in their code): the PoMS autoencoder, three variation
//! operators and a UCB bandit over nine mixes of them.
//!
//! Each iteration plays one arm, a share (s₀, s₁, s₂) of the batch for each operator. The
//! selected parents are cut, in selection order, into contiguous slices: the first ⌊s₀n⌋
//! get the reconstruction crossover ½(θ + D(E(θ))) (`LatentSpace`), the next ⌊s₁n⌋
//! Iso+LineDD (σ_iso 0.003, σ_line 0.1), the rest θ + N(0, 0.003² I).
//!
//! The bandit keeps what the paper calls a moving average of the reward (the share of the
//! batch that filled or replaced a cell), updated as in the authors' code: counts start at
//! one, after each iteration *every* arm's value moves towards its reward (zero for the
//! arms not played) by 1/count, then the played arm's count grows. The first iteration of
//! each loop plays a uniformly drawn arm; the others play argmax v + √(2 ln Σn / n).
//!
//! Ours: the Iso+LineDD partner is drawn uniformly from the archive's other elites
//! ([`other_elite`]), where the authors pair the slice's parents by a random derangement;
//! each child has the same distribution either way. Before a model exists the crossover
//! slice falls back to Iso+LineDD (in practice DDE only asks after its first refit).

use poms_envs::PolicyShape;
use poms_proto::v1;
use rand::RngExt;

use super::mape_isolinedd::{iso_line_dd, other_elite};
use super::poms::{LearnedManifold, ManifoldKind};
use std::sync::Arc;

use super::{
    Candidate, Operator, Origin, RefitReport, RefitStore, RefitWatcher, RemoteTrainer, sampling,
    selection,
};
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

/// The bandit's arms, in the authors' order: shares of (reconstruction crossover,
/// Iso+LineDD, Gaussian).
pub const ARMS: [[f64; 3]; 9] = [
    [0.0, 0.0, 1.0],
    [0.25, 0.0, 0.75],
    [0.5, 0.0, 0.5],
    [0.75, 0.0, 0.25],
    [1.0, 0.0, 0.0],
    [0.0, 0.25, 0.75],
    [0.0, 0.5, 0.5],
    [0.0, 0.75, 0.25],
    [0.0, 1.0, 0.0],
];

/// Where `arm` cuts a batch of `n` parents: `[0, a)` reconstruction crossover, `[a, b)`
/// Iso+LineDD, `[b, n)` Gaussian, with a = ⌊s₀n⌋ and b = a + ⌊s₁n⌋.
pub fn slice_bounds(arm: usize, n: usize) -> (usize, usize) {
    let shares = ARMS.get(arm).copied().unwrap_or([0.0, 0.0, 1.0]);
    let take = |share: f64| (share * n as f64).floor() as usize;
    let a = take(shares[0]).min(n);
    let b = (a + take(shares[1])).min(n);
    (a, b)
}

/// DDE's UCB bandit over moving-average values (see the module doc).
#[derive(Debug, Clone, PartialEq)]
pub struct Bandit {
    /// Moving-average reward per arm, from 0.
    values: Vec<f64>,
    /// Plays per arm, from 1.
    counts: Vec<u64>,
}

impl Bandit {
    /// `arms` arms, values 0 and counts 1.
    pub fn new(arms: usize) -> Self {
        Self {
            values: vec![0.0; arms],
            counts: vec![1; arms],
        }
    }

    /// argmax v_a + √(2 ln Σn / n_a); ties go to the lowest index.
    pub fn choose(&self) -> usize {
        let total: u64 = self.counts.iter().sum();
        let ln_total = (total as f64).ln();
        let mut best = (0, f64::NEG_INFINITY);
        for (arm, (v, n)) in self.values.iter().zip(&self.counts).enumerate() {
            let score = v + (2.0 * ln_total / *n as f64).sqrt();
            if score > best.1 {
                best = (arm, score);
            }
        }
        best.0
    }

    /// Records `reward` for `arm`: every arm's value moves by (r_a − v_a)/n_a, r_a being
    /// `reward` for `arm` and 0 for the others, then `arm`'s count grows by one.
    pub fn update(&mut self, arm: usize, reward: f64) {
        if arm >= self.counts.len() {
            return;
        }
        for (a, (v, n)) in self.values.iter_mut().zip(&self.counts).enumerate() {
            let r = if a == arm { reward } else { 0.0 };
            *v += (r - *v) / *n as f64;
        }
        self.counts[arm] += 1;
    }

    /// The moving-average value of each arm.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// Each arm's count (1 + how often it was played).
    pub fn counts(&self) -> &[u64] {
        &self.counts
    }
}

/// The `dde` operator.
#[derive(Debug, Clone)]
pub struct Dde {
    shape: PolicyShape,
    manifold: LearnedManifold,
    bandit: Bandit,
    /// The arm of the batch last asked for, until `tell` hears of it.
    last_arm: Option<usize>,
    /// Set by `refit` (the start of a loop): the next `ask` plays a random arm.
    fresh_loop: bool,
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
            bandit: Bandit::new(ARMS.len()),
            last_arm: None,
            fresh_loop: true,
        }
    }

    /// The bandit (for inspection).
    pub fn bandit(&self) -> &Bandit {
        &self.bandit
    }

    /// Iso+LineDD child of the elite in `cell`.
    fn iso_line(
        archive: &GridArchive,
        cell: usize,
        parent: &[f32],
        rng: &mut ChaCha8Rng,
    ) -> Vec<f32> {
        let other = other_elite(archive, cell, rng);
        match archive.get(other) {
            Some(o) => iso_line_dd(parent, &o.params, ISO_SIGMA, LINE_SIGMA, rng),
            None => iso_line_dd(parent, parent, ISO_SIGMA, LINE_SIGMA, rng),
        }
    }

    /// The children of `parents` (filled cells, in selection order) under `arm`.
    fn children(
        &self,
        archive: &GridArchive,
        parents: &[usize],
        arm: usize,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Candidate> {
        let elites: Vec<(usize, &[f32])> = parents
            .iter()
            .filter_map(|c| archive.get(*c).map(|e| (*c, e.params.as_slice())))
            .collect();
        let (crossover_end, iso_line_end) = slice_bounds(arm, elites.len());
        // D(E(θ)) of the whole crossover slice, as one batch through the AE.
        let reconstructions: Vec<Vec<f32>> = match self.manifold.get() {
            Some(m) if crossover_end > 0 => {
                let rows: Vec<&[f32]> = elites[..crossover_end].iter().map(|(_, p)| *p).collect();
                m.decode_batch(&m.encode_batch(&rows))
            }
            _ => Vec::new(),
        };
        elites
            .iter()
            .enumerate()
            .map(|(i, &(cell, parent))| {
                let (params, origin) = if i < crossover_end
                    && let Some(back) = reconstructions.get(i)
                {
                    let child = parent
                        .iter()
                        .zip(back)
                        .map(|(a, r)| 0.5 * (a + r))
                        .collect();
                    (child, Origin::LatentSpace)
                } else if i < iso_line_end {
                    // Also the crossover slice's fallback before a model exists.
                    (
                        Self::iso_line(archive, cell, parent, rng),
                        Origin::ParameterSpace,
                    )
                } else {
                    let mut child = parent.to_vec();
                    sampling::add_isotropic_noise(&mut child, GAUSSIAN_SIGMA, rng);
                    (child, Origin::ParameterSpace)
                };
                Candidate {
                    params,
                    parent: Some(cell),
                    origin,
                }
            })
            .collect()
    }
}

impl Operator for Dde {
    fn ask(&mut self, archive: &GridArchive, count: usize, rng: &mut ChaCha8Rng) -> Vec<Candidate> {
        let parents = selection::uniform_parents(archive, count, rng);
        if parents.is_empty() {
            self.last_arm = None;
            return self.initial_population(self.shape, count, rng);
        }
        let arm = if std::mem::take(&mut self.fresh_loop) {
            rng.random_range(0..ARMS.len())
        } else {
            self.bandit.choose()
        };
        self.last_arm = Some(arm);
        self.children(archive, &parents, arm, rng)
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
        self.fresh_loop = true;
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

    /// The bandit goes in `BanditState`: `counts` the counts, `values` the moving-average
    /// values. The fresh-loop flag is not kept: checkpoints
    /// are taken at loop boundaries, and the driver refits again after a restore.
    fn save_state(&self) -> v1::OperatorState {
        let mut state = v1::OperatorState::default();
        self.manifold.save(&mut state);
        state.bandit = Some(v1::BanditState {
            counts: self.bandit.counts.clone(),
            values: self.bandit.values.clone(),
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
        let arms = ARMS.len();
        if bandit.counts.len() != arms || bandit.values.len() != arms {
            return Err(CheckpointError::Invalid(format!(
                "DDE's bandit has {} counts and {} values in the checkpoint, {arms} arms here",
                bandit.counts.len(),
                bandit.values.len()
            )));
        }
        if bandit.counts.contains(&0) || bandit.values.iter().any(|v| !v.is_finite()) {
            return Err(CheckpointError::Invalid(
                "DDE's bandit has a zero count or a non-finite value".into(),
            ));
        }
        self.bandit.counts = bandit.counts.clone();
        self.bandit.values = bandit.values.clone();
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
    use crate::config::{Algo, ExperimentSpec};
    use crate::rng::{Stream, stream};

    const SHAPE: PolicyShape = PolicyShape {
        inputs: 3,
        hidden: 4,
        outputs: 2,
    };

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    /// A DDE with the tiny test AE, and an archive of `cells` random elites on one axis.
    fn setup(cells: usize) -> (Dde, GridArchive) {
        let settings = ExperimentSpec::tiny(Algo::Dde, 400, 1, 2).manifold_settings();
        let dde = Dde::new(SHAPE, settings);
        let mut rng = stream(7, Stream::Archive);
        let rows: Vec<Vec<f32>> = (0..cells)
            .map(|_| sampling::uniform(SHAPE.param_count(), &mut rng))
            .collect();
        let archive = crate::archive::testing::line_archive(&rows);
        (dde, archive)
    }

    /// Four scripted plays from a fresh bandit (v = 0, n = 1 for every arm), checked
    /// against a hand-computed table. Only arms 4 and 7 are ever non-zero.
    ///
    /// | step | play (arm, r) | v₄ (n₄ before)                | v₇ (n₇ before)           | n₄ | n₇ |
    /// |------|---------------|-------------------------------|--------------------------|----|----|
    /// | 1    | (4, 1.0)      | 0 + (1.0 − 0)/1 = 1.0         | 0                        | 2  | 1  |
    /// | 2    | (7, 0.5)      | 1.0 + (0 − 1.0)/2 = 0.5       | 0 + (0.5 − 0)/1 = 0.5    | 2  | 2  |
    /// | 3    | (4, 0.8)      | 0.5 + (0.8 − 0.5)/2 = 0.65    | 0.5 + (0 − 0.5)/2 = 0.25 | 3  | 2  |
    /// | 4    | (4, 0.95)     | 0.65 + (0.95 − 0.65)/3 = 0.75 | 0.25 + (0 − 0.25)/2 = 0.125 | 4 | 2 |
    ///
    /// The other arms have n = 1, so each step sets them to 0 + (0 − v)/1 = 0.
    fn scripted() -> Bandit {
        let mut bandit = Bandit::new(ARMS.len());
        let table: [(usize, f64, f64, f64, u64, u64); 4] = [
            (4, 1.0, 1.0, 0.0, 2, 1),
            (7, 0.5, 0.5, 0.5, 2, 2),
            (4, 0.8, 0.65, 0.25, 3, 2),
            (4, 0.95, 0.75, 0.125, 4, 2),
        ];
        for (step, (arm, reward, v4, v7, n4, n7)) in table.into_iter().enumerate() {
            bandit.update(arm, reward);
            for a in 0..ARMS.len() {
                let (v, n) = match a {
                    4 => (v4, n4),
                    7 => (v7, n7),
                    _ => (0.0, 1),
                };
                assert!(
                    close(bandit.values()[a], v),
                    "step {}: v{a} = {} not {v}",
                    step + 1,
                    bandit.values()[a]
                );
                assert_eq!(bandit.counts()[a], n, "step {}: n{a}", step + 1);
            }
        }
        bandit
    }

    #[test]
    fn bandit_values_and_counts_follow_the_hand_computed_table() {
        scripted();
    }

    #[test]
    fn ucb_choice_after_the_script_is_the_hand_computed_argmax() {
        let mut bandit = scripted();
        // Σn = 13, 2 ln 13 = 5.1299: the seven unplayed arms score 0 + √5.1299 = 2.2649,
        // arm 4 0.75 + √(5.1299/4) = 1.8825, arm 7 0.125 + √(5.1299/2) = 1.7265. Seven-way
        // tie at the top: the lowest index, arm 0.
        assert_eq!(bandit.choose(), 0);
        // Play each unplayed arm once with reward 0. Each step sets the played arm to
        // 0 + (0 − 0)/1 = 0 and multiplies v₄ by (1 − 1/4) and v₇ by (1 − 1/2):
        // v₄ = 0.75 · 0.75⁷ = 0.75⁸ = 0.100113, v₇ = 0.125 / 2⁷ = 0.000977; n₄ = 4, the
        // other eight arms n = 2, Σn = 20.
        for arm in [0, 1, 2, 3, 5, 6, 8] {
            bandit.update(arm, 0.0);
        }
        assert!(close(bandit.values()[4], 0.75f64.powi(8)));
        assert!(close(bandit.values()[7], 0.125 / 128.0));
        assert_eq!(bandit.counts(), &[2, 2, 2, 2, 4, 2, 2, 2, 2]);
        // Scores, ln 20 = 2.995732: zero-valued arms √(2 ln 20 / 2) = 1.730818, arm 7
        // 1.730818 + 0.000977 = 1.731795, arm 4 0.100113 + √(2 ln 20 / 4) = 1.323987.
        assert_eq!(bandit.choose(), 7);
    }

    #[test]
    fn slices_are_the_floors_of_the_shares_in_arm_order() {
        // (crossover, Iso+LineDD, Gaussian) children of a batch of 200, per arm.
        let expected = [
            (0, 0, 200),
            (50, 0, 150),
            (100, 0, 100),
            (150, 0, 50),
            (200, 0, 0),
            (0, 50, 150),
            (0, 100, 100),
            (0, 150, 50),
            (0, 200, 0),
        ];
        for (arm, want) in expected.into_iter().enumerate() {
            let (a, b) = slice_bounds(arm, 200);
            assert_eq!((a, b - a, 200 - b), want, "arm {arm}");
        }
        // Floors: 0.25 · 7 = 1.75 → 1, 0.75 · 7 = 5.25 → 5.
        assert_eq!(slice_bounds(1, 7), (1, 1));
        assert_eq!(slice_bounds(7, 7), (0, 5));
    }

    #[test]
    fn each_slice_gets_its_operator_and_the_crossover_is_exact() {
        let (mut dde, archive) = setup(30);
        assert!(
            dde.refit(&archive, &mut stream(2, Stream::Manifold))
                .is_some()
        );
        let Some(manifold) = dde.manifold.get() else {
            panic!("no model after the refit");
        };
        let mut rng = stream(3, Stream::Operator);
        for (arm, shares) in ARMS.iter().enumerate() {
            let parents = selection::uniform_parents(&archive, 200, &mut rng);
            assert_eq!(parents.len(), 200);
            let mut replay = rng.clone();
            let children = dde.children(&archive, &parents, arm, &mut rng);
            assert_eq!(children.len(), 200, "arm {arm}");
            let (a, b) = slice_bounds(arm, 200);
            let latent = children
                .iter()
                .filter(|c| c.origin == Origin::LatentSpace)
                .count();
            assert_eq!(latent, (shares[0] * 200.0) as usize, "arm {arm}");
            let elite = |cell: usize| {
                archive
                    .get(cell)
                    .map(|e| e.params.clone())
                    .unwrap_or_default()
            };
            let rows: Vec<Vec<f32>> = parents[..a].iter().map(|c| elite(*c)).collect();
            let refs: Vec<&[f32]> = rows.iter().map(Vec::as_slice).collect();
            let backs = if a > 0 {
                manifold.decode_batch(&manifold.encode_batch(&refs))
            } else {
                Vec::new()
            };
            for (i, (child, cell)) in children.iter().zip(&parents).enumerate() {
                assert_eq!(child.parent, Some(*cell), "arm {arm}, child {i}");
                let theta = elite(*cell);
                // Rebuild the child from the same random stream, operator by slice.
                let (want, origin) = if i < a {
                    let back = &backs[i];
                    let mid = theta.iter().zip(back).map(|(t, r)| 0.5 * (t + r)).collect();
                    (mid, Origin::LatentSpace)
                } else if i < b {
                    let other = elite(other_elite(&archive, *cell, &mut replay));
                    let child = iso_line_dd(&theta, &other, ISO_SIGMA, LINE_SIGMA, &mut replay);
                    (child, Origin::ParameterSpace)
                } else {
                    let mut child = theta.clone();
                    sampling::add_isotropic_noise(&mut child, GAUSSIAN_SIGMA, &mut replay);
                    (child, Origin::ParameterSpace)
                };
                assert_eq!(child.origin, origin, "arm {arm}, child {i}");
                assert!(child.params == want, "arm {arm}, child {i} differs");
            }
            // Both streams consumed the same draws.
            assert_eq!(replay, rng, "arm {arm}");
        }
    }

    #[test]
    fn a_refit_makes_the_next_ask_play_a_random_arm_then_ucb_resumes() {
        let (mut dde, archive) = setup(30);
        let mut manifold_rng = stream(2, Stream::Manifold);
        let mut rng = stream(5, Stream::Operator);
        let tell_half = |dde: &mut Dde, children: &[Candidate]| {
            let outcomes: Vec<Insertion> = (0..children.len())
                .map(|i| {
                    if i % 2 == 0 {
                        Insertion::NewCell { cell: i }
                    } else {
                        Insertion::Kept { cell: i }
                    }
                })
                .collect();
            dde.tell(children, &outcomes);
        };
        for round in 0..3 {
            dde.refit(&archive, &mut manifold_rng);
            assert!(dde.fresh_loop);
            // The random arm is the Operator stream's draw right after parent selection.
            let mut replay = rng.clone();
            selection::uniform_parents(&archive, 20, &mut replay);
            let random = replay.random_range(0..ARMS.len());
            let ucb = dde.bandit().choose();
            let children = dde.ask(&archive, 20, &mut rng);
            assert_eq!(dde.last_arm, Some(random), "round {round}");
            assert!(!dde.fresh_loop, "round {round}: the flag was not consumed");
            tell_half(&mut dde, &children);
            // The next two asks follow the bandit.
            for _ in 0..2 {
                let ucb_now = dde.bandit().choose();
                let children = dde.ask(&archive, 20, &mut rng);
                assert_eq!(dde.last_arm, Some(ucb_now), "round {round}");
                tell_half(&mut dde, &children);
            }
            if round == 0 {
                // With this seed the random draw is not what UCB would have played.
                assert_ne!(random, ucb, "pick another seed: the test shows nothing");
            }
        }
        // Nine plays, each rewarded 0.5.
        assert_eq!(dde.bandit().counts().iter().sum::<u64>(), 9 + 9);
    }

    #[test]
    fn the_bandit_round_trips_through_a_checkpoint_and_bad_lengths_are_refused() {
        let (mut dde, _) = setup(0);
        dde.bandit = scripted();
        let state = dde.save_state();
        let (mut restored, _) = setup(0);
        restored.restore_state(&state).expect("restores");
        assert_eq!(restored.bandit, dde.bandit);
        let mut short = state.clone();
        if let Some(b) = short.bandit.as_mut() {
            b.counts.pop();
        }
        assert!(matches!(
            restored.restore_state(&short),
            Err(CheckpointError::Invalid(_))
        ));
        let mut missing = state;
        missing.bandit = None;
        assert!(restored.restore_state(&missing).is_err());
    }
}

//! Search operators: where children come from.
//!
//! Every algorithm is one [`Operator`]: it proposes a batch of children from the archive
//! (`ask`), hears what became of them (`tell`), and, if it learns, refits between loops
//! (`refit`). The driver owns the schedule and the archive; operators own nothing but
//! their own model state. Randomness is always passed in, never global.

pub mod dde;
pub mod learned;
mod mape_iso;
pub mod mape_isolinedd;
pub mod poms;
mod poms_no_jacobian;
mod poms_pca;
mod ps_glorot;
mod ps_uniform;
pub mod sampling;
pub mod selection;

pub use dde::Dde;
pub use mape_iso::MapeIso;
pub use mape_isolinedd::MapeIsoLineDd;
pub use poms::LatentSearch;
pub use poms_no_jacobian::poms_no_jacobian;
pub use poms_pca::poms_pca;
pub use ps_glorot::PsGlorot;
pub use ps_uniform::PsUniform;

use poms_envs::PolicyShape;

use poms_proto::v1;

use std::ops::ControlFlow;
use std::sync::Arc;

use crate::archive::{GridArchive, Insertion};
use crate::checkpoint::CheckpointError;
use crate::config::{Algo, ExperimentSpec};
use crate::manifold::autoencoder::Autoencoder;
use crate::manifold::snapshot::{RefitKeeper, RefitSnapshot};
use crate::manifold::train::{EpochProgress, TrainConfig, TrainReport};
use crate::manifold::wire::SnapshotShape;
use crate::rng::ChaCha8Rng;

/// Hears a refit's progress after every epoch, for people watching (a progress bar). It
/// sees copies of numbers: continuing changes no result; `Break` abandons the refit, for an
/// experiment being cancelled (whose results are thrown away).
#[derive(Clone)]
pub struct RefitWatcher(Arc<dyn Fn(EpochProgress) -> ControlFlow<()> + Send + Sync>);

impl RefitWatcher {
    /// A watcher calling `hear` after every epoch.
    pub fn new(hear: impl Fn(EpochProgress) -> ControlFlow<()> + Send + Sync + 'static) -> Self {
        Self(Arc::new(hear))
    }

    /// Passes one epoch's progress on; `Break` asks to stop the refit.
    pub fn notify(&self, progress: EpochProgress) -> ControlFlow<()> {
        (self.0)(progress)
    }
}

impl std::fmt::Debug for RefitWatcher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("RefitWatcher")
    }
}

/// Somewhere other than this thread to train an autoencoder refit (a worker, see
/// `service::refit_desk`). It must give the bits training here would: the trained model,
/// its report and the Manifold stream after it. `None`: train it here (nowhere to send
/// it, or the other place failed, or `on_epoch` asked to stop).
pub trait RemoteTrainer: Send + Sync + std::fmt::Debug {
    /// Trains `start` on `rows` under `config` from the stream `rng`, reporting epochs
    /// to `on_epoch`, and, with `snapshots`, continuing from its `from` and handing the
    /// snapshots that come back to its `keeper`; `None` when the refit must be trained
    /// here instead (from the keeper's latest snapshot).
    fn train(
        &self,
        start: &Autoencoder,
        rows: &[Vec<f32>],
        config: &TrainConfig,
        rng: &ChaCha8Rng,
        on_epoch: &mut dyn FnMut(EpochProgress) -> ControlFlow<()>,
        snapshots: Option<RemoteSnapshots<'_>>,
    ) -> Option<(Autoencoder, TrainReport, ChaCha8Rng)>;
}

/// The snapshots of a refit trained elsewhere: where it continues from and who keeps what
/// comes back.
#[derive(Debug, Clone, Copy)]
pub struct RemoteSnapshots<'a> {
    /// What a snapshot of this refit must fit.
    pub shape: SnapshotShape,
    /// Where an earlier attempt stopped, already checked against `shape`.
    pub from: Option<&'a RefitSnapshot>,
    /// Who keeps the snapshots, and how often it wants them.
    pub keeper: &'a dyn RefitKeeper,
}

/// Where an experiment keeps snapshots of its autoencoder refits, so a run killed in the
/// middle of one continues it (`checkpoint::refit_file`).
pub trait RefitStore: RefitKeeper + Send + Sync {
    /// The kept snapshot of the refit `shape` describes, if there is one that fits it.
    fn load(&self, shape: &SnapshotShape) -> Option<RefitSnapshot>;
}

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
#[derive(Debug, Clone, PartialEq)]
pub struct RefitReport {
    /// Held-out reconstruction error after training.
    pub test_loss: f64,
    /// Training epochs run.
    pub epochs: u64,
    /// Loss curves and the model's weights, for the log (`None` when rebuilt from a log).
    pub detail: Option<std::sync::Arc<RefitDetail>>,
}

/// The bulky part of a refit's report, logged on `/manifold/refits`. Two are equal when
/// they computed the same (curves and weights): `seconds` is how long it took, which no
/// run repeats.
#[derive(Debug, Clone, Default)]
pub struct RefitDetail {
    /// Mean training minibatch loss per epoch.
    pub train_curve: Vec<f32>,
    /// Held-out loss per epoch.
    pub test_curve: Vec<f32>,
    /// The model's parameters after the refit, in its own order (the autoencoder: each
    /// layer's weights `[in, out]` then biases, encoder first; PCA: the mean, then the
    /// P × M basis row-major, as f32).
    pub weights: Vec<f32>,
    /// Policies in the training set.
    pub rows: usize,
    /// Wall-clock seconds the refit took (a resumed one: in every process that trained
    /// it). Not part of the run's bits.
    pub seconds: f64,
    /// Of `seconds`, those of earlier processes (a refit resumed from its snapshot): work
    /// kept across the interruption, which the log's active time then counts too.
    pub earlier_seconds: f64,
}

impl PartialEq for RefitDetail {
    fn eq(&self, other: &Self) -> bool {
        self.train_curve == other.train_curve
            && self.test_curve == other.test_curve
            && self.weights == other.weights
            && self.rows == other.rows
    }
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

    /// Reports the progress of every later refit to `watcher` (operators that learn nothing
    /// ignore it).
    fn watch_refits(&mut self, _watcher: RefitWatcher) {}

    /// Offers every later autoencoder refit to `trainer` (operators that train none
    /// ignore it).
    fn train_refits_on(&mut self, _trainer: Arc<dyn RemoteTrainer>) {}

    /// Keeps snapshots of every later autoencoder refit in `store` and continues a refit
    /// from the one kept there (operators that train none ignore it).
    fn keep_refits(&mut self, _store: Arc<dyn RefitStore>) {}

    /// The state a checkpoint must keep (learned models, bandit statistics); empty for
    /// operators that keep nothing between iterations.
    fn save_state(&self) -> v1::OperatorState {
        v1::OperatorState::default()
    }

    /// Restores what [`Operator::save_state`] returned.
    fn restore_state(&mut self, _state: &v1::OperatorState) -> Result<(), CheckpointError> {
        Ok(())
    }
}

/// The operator of `spec.algo`, configured from the spec.
pub fn build(spec: &ExperimentSpec) -> Box<dyn Operator> {
    let shape = spec.env.spec().policy_shape();
    match spec.algo {
        Algo::MapeIso => Box::new(MapeIso::new(spec.sigma as f32, shape)),
        Algo::PsUniform => Box::new(PsUniform::new(shape)),
        Algo::PsGlorot => Box::new(PsGlorot::new(shape)),
        Algo::MapeIsoLineDd => Box::new(MapeIsoLineDd::new(
            shape,
            mape_isolinedd::ISO_SIGMA,
            mape_isolinedd::LINE_SIGMA,
        )),
        Algo::Poms => Box::new(LatentSearch::poms(shape, spec.manifold_settings())),
        Algo::PomsNoJacobian => Box::new(poms_no_jacobian(shape, spec.manifold_settings())),
        Algo::PomsPca => Box::new(poms_pca(shape, spec.manifold_settings())),
        Algo::Dde => Box::new(Dde::new(shape, spec.manifold_settings())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::driver::Experiment;
    use crate::evaluator::LocalPool;

    /// A small schedule on striker2d: 3 loops after the initial population, a tiny AE.
    fn small(algo: Algo, seed: u64) -> ExperimentSpec {
        ExperimentSpec::tiny(algo, 400, seed, 2)
    }

    type Cells = Vec<(usize, Vec<f32>)>;

    fn run(spec: ExperimentSpec) -> (Cells, Vec<Option<f64>>) {
        let mut experiment = Experiment::new(spec).expect("valid");
        let mut pool = LocalPool::new(2);
        let mut shares = Vec::new();
        while let Some(step) = experiment.step(&mut pool).expect("runs") {
            let record = step.record;
            shares.push(record.parameter_space_share);
            if record.loop_index >= 1 && record.iteration == 2 {
                // The first iteration after the initial population opens loop 1 with a refit.
                let learns = !matches!(
                    experiment.spec().algo,
                    Algo::MapeIso | Algo::MapeIsoLineDd | Algo::PsUniform | Algo::PsGlorot
                );
                assert_eq!(record.refit.is_some(), learns, "{}", experiment.spec().algo);
            }
        }
        let archive = experiment.archive();
        let cells = archive
            .filled_cells()
            .iter()
            .map(|c| {
                (
                    *c,
                    archive
                        .get(*c)
                        .map(|e| e.params.clone())
                        .unwrap_or_default(),
                )
            })
            .collect();
        (cells, shares)
    }

    #[test]
    fn every_algorithm_runs_end_to_end_and_is_deterministic() {
        for algo in Algo::ALL {
            let (first, shares) = run(small(*algo, 11));
            let (second, _) = run(small(*algo, 11));
            assert!(first.len() > 1, "{algo}: {} cells", first.len());
            assert!(first == second, "{algo}: two runs with one seed differ");
            let mutated: Vec<f64> = shares.iter().flatten().copied().collect();
            match algo {
                Algo::Poms | Algo::PomsPca => assert_mixes(*algo, &mutated),
                // As the authors ran it: every parent in latent space, never parameter space.
                Algo::PomsNoJacobian => assert!(
                    !mutated.is_empty() && mutated.iter().all(|s| *s == 0.0),
                    "{algo}: parameter-space children {mutated:?}"
                ),
                _ => {}
            }
        }
    }

    /// Region-based mixing: some children in latent space, some in parameter space.
    fn assert_mixes(algo: impl std::fmt::Display, shares: &[f64]) {
        assert!(
            shares.iter().any(|s| *s < 1.0),
            "{algo}: no latent children {shares:?}"
        );
        assert!(
            shares.iter().any(|s| *s > 0.0),
            "{algo}: no parameter children {shares:?}"
        );
    }

    #[test]
    fn the_authors_variants_run_and_are_deterministic() {
        use crate::config::{LatentSpread, Mixing, MixingErrors, TrainSchedule};
        let mut authors = small(Algo::Poms, 12);
        authors.manifold.schedule = TrainSchedule::Authors;
        authors.manifold.mixing_errors = MixingErrors::AtInsertion;
        let mut mixing_ablation = small(Algo::PomsNoJacobian, 12);
        mixing_ablation.manifold.mixing = Some(Mixing::Region);
        mixing_ablation.manifold.latent_spread = LatentSpread::Std;
        let mut fast_pca = small(Algo::PomsPca, 12);
        fast_pca.manifold.schedule = TrainSchedule::Fast;
        fast_pca.manifold.mixing_errors = MixingErrors::AtInsertion;
        for spec in [authors, mixing_ablation, fast_pca] {
            let label = format!("{} {:?}", spec.algo, spec.manifold);
            let (first, shares) = run(spec.clone());
            let (second, _) = run(spec);
            assert!(first == second, "{label}: two runs with one seed differ");
            let mutated: Vec<f64> = shares.iter().flatten().copied().collect();
            // At least one child each way in every batch under `at-insertion`.
            assert_mixes(&label, &mutated);
        }
    }
}

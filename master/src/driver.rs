//! The experiment driver: the paper's schedule around one operator and one evaluator.
//!
//! Loop 0 is the initial population, evaluated in batches of `batch_size`. Every later
//! loop first lets the operator refit (manifold methods learn here), then runs
//! `iterations_per_loop` iterations of `batch_size` children. The budget may end a loop
//! early and truncates the last batch. Each iteration's results are applied to the archive
//! in candidate order once the whole batch is back, so the outcome is a pure function of
//! the spec, whichever evaluator ran the rollouts and in whatever order they finished.

use poms_envs::{EnvSpec, Evaluation};
use poms_proto::v1;

use crate::archive::{GridArchive, Insertion};
use crate::checkpoint::{self, CheckpointError, codec};
use crate::config::{ExperimentSpec, SpecError};
use crate::evaluator::{Evaluator, EvaluatorError};
use std::sync::Arc;

use crate::operators::{
    self, Candidate, Operator, Origin, RefitReport, RefitStore, RefitWatcher, RemoteTrainer,
};
use crate::rng::{self, ChaCha8Rng, Stream};

/// What one iteration did (a row of `coverage.csv`).
#[derive(Debug, Clone, PartialEq)]
pub struct IterationRecord {
    /// Evaluations done so far, this iteration's included.
    pub evaluations: u64,
    /// Loop index (0 = initial population).
    pub loop_index: u64,
    /// Iteration index over the whole run, from 0.
    pub iteration: u64,
    /// Filled cells after the iteration.
    pub filled: usize,
    /// Filled cells / total cells.
    pub coverage: f64,
    /// Children that filled an empty cell.
    pub new_cells: usize,
    /// Children that replaced an incumbent.
    pub replaced: usize,
    /// Children whose evaluation diverged or had invalid input.
    pub failed: usize,
    /// Share of this iteration's children mutated in parameter space (rather than in a
    /// latent space); `None` when no child was mutated.
    pub parameter_space_share: Option<f64>,
    /// The refit that opened this iteration's loop, on its first iteration only.
    pub refit: Option<RefitReport>,
}

/// One finished iteration: its record, the children and what became of each.
#[derive(Debug, Clone)]
pub struct Iteration {
    /// The `coverage.csv` row.
    pub record: IterationRecord,
    /// The children evaluated, in order.
    pub candidates: Vec<Candidate>,
    /// What the archive did with each child, in the same order.
    pub outcomes: Vec<Insertion>,
    /// The children's evaluations, in the same order.
    pub evaluations: Vec<Evaluation>,
}

/// Receives progress as the driver goes.
pub trait Observer {
    /// Called with an iteration's raw evaluations (in candidate order) just before
    /// [`Observer::iteration`] reports the same iteration; ignored unless overridden.
    fn evaluated(
        &mut self,
        _record: &IterationRecord,
        _evaluations: &[Evaluation],
    ) -> Result<(), ObserverError> {
        Ok(())
    }

    /// Called after a checkpoint was written at the loop boundary that `record` reached
    /// (by [`crate::results`]); ignored unless overridden.
    fn checkpointed(&mut self, _record: &IterationRecord) -> Result<(), ObserverError> {
        Ok(())
    }

    /// Called after every iteration has been applied to the archive; ignored unless
    /// overridden.
    fn iteration(
        &mut self,
        _record: &IterationRecord,
        _candidates: &[Candidate],
        _outcomes: &[Insertion],
        _archive: &GridArchive,
    ) -> Result<(), ObserverError> {
        Ok(())
    }
}

/// The observer that records nothing: for runs whose results folder is all one wants.
impl Observer for () {}

/// An observer's failure (a full disk, say); it stops the run.
pub type ObserverError = Box<dyn std::error::Error + Send + Sync>;

/// Why a run stopped before its budget.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    /// The spec failed validation; nothing ran.
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// The evaluator failed a batch.
    #[error("evaluation failed: {0}")]
    Evaluator(#[from] EvaluatorError),
    /// An observer failed (e.g. writing results).
    #[error("recording progress failed: {0}")]
    Observer(ObserverError),
}

/// One experiment in progress.
pub struct Experiment {
    spec: ExperimentSpec,
    env: EnvSpec,
    archive: GridArchive,
    operator: Box<dyn Operator>,
    operator_rng: ChaCha8Rng,
    archive_rng: ChaCha8Rng,
    manifold_rng: ChaCha8Rng,
    evaluations: u64,
    loop_index: u64,
    iteration: u64,
    iterations_in_loop: u64,
}

impl std::fmt::Debug for Experiment {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Experiment")
            .field("spec", &self.spec)
            .field("evaluations", &self.evaluations)
            .field("filled", &self.archive.filled_count())
            .finish_non_exhaustive()
    }
}

impl Experiment {
    /// Validates `spec` and sets up an empty archive and the operator.
    pub fn new(spec: ExperimentSpec) -> Result<Self, SpecError> {
        spec.validate()?;
        let env = spec.env.spec();
        Ok(Self {
            archive: GridArchive::new(env.grid),
            operator: operators::build(&spec),
            operator_rng: rng::stream(spec.seed, Stream::Operator),
            archive_rng: rng::stream(spec.seed, Stream::Archive),
            manifold_rng: rng::stream(spec.seed, Stream::Manifold),
            env,
            spec,
            evaluations: 0,
            loop_index: 0,
            iteration: 0,
            iterations_in_loop: 0,
        })
    }

    /// The spec this experiment runs.
    pub fn spec(&self) -> &ExperimentSpec {
        &self.spec
    }

    /// The environment's published spec.
    pub fn env(&self) -> &EnvSpec {
        &self.env
    }

    /// Reports every later refit's epochs to `watcher` (results do not change).
    pub fn watch_refits(&mut self, watcher: RefitWatcher) {
        self.operator.watch_refits(watcher);
    }

    /// Offers every later autoencoder refit to `trainer` (results do not change: it must
    /// give the bits training here would, and a refit it cannot take is trained here).
    pub fn train_refits_on(&mut self, trainer: Arc<dyn RemoteTrainer>) {
        self.operator.train_refits_on(trainer);
    }

    /// Keeps snapshots of every later autoencoder refit in `store`, and continues a refit
    /// from the one there (results do not change: a resumed refit gives the bits of an
    /// uninterrupted one).
    pub fn keep_refits(&mut self, store: Arc<dyn RefitStore>) {
        self.operator.keep_refits(store);
    }

    /// The archive as it stands.
    pub fn archive(&self) -> &GridArchive {
        &self.archive
    }

    /// The current loop (0 = initial population).
    pub fn loop_index(&self) -> u64 {
        self.loop_index
    }

    /// Evaluations done.
    pub fn evaluations(&self) -> u64 {
        self.evaluations
    }

    /// Whether the budget is spent.
    pub fn is_done(&self) -> bool {
        self.evaluations >= self.spec.evals
    }

    /// Whether a loop (or the initial population) has just ended and another follows: the
    /// points where [`Experiment::checkpoint`] is taken.
    pub fn at_loop_boundary(&self) -> bool {
        !self.is_done()
            && self.evaluations >= self.spec.initial_population
            && (self.loop_index == 0 || self.iterations_in_loop == self.spec.iterations_per_loop)
    }

    /// The whole search state, for [`Experiment::restore`]; `spec_toml` is the spec as
    /// written to `spec.toml` and `log` where the log stood.
    pub fn checkpoint(&self, spec_toml: &str, log: v1::LogPosition) -> v1::Checkpoint {
        v1::Checkpoint {
            format_version: checkpoint::FORMAT_VERSION,
            spec_toml: spec_toml.to_owned(),
            evaluations: self.evaluations,
            loop_index: self.loop_index,
            iteration: self.iteration,
            iterations_in_loop: self.iterations_in_loop,
            operator_rng: Some(codec::rng_to_wire(&self.operator_rng)),
            archive_rng: Some(codec::rng_to_wire(&self.archive_rng)),
            manifold_rng: Some(codec::rng_to_wire(&self.manifold_rng)),
            elites: codec::elites_to_wire(&self.archive),
            operator: Some(self.operator.save_state()),
            log: Some(log),
        }
    }

    /// The experiment of `spec` exactly as it stood when `saved` was taken.
    pub fn restore(spec: ExperimentSpec, saved: &v1::Checkpoint) -> Result<Self, CheckpointError> {
        let mut experiment =
            Self::new(spec).map_err(|e| CheckpointError::Invalid(e.to_string()))?;
        check_counters(&experiment.spec, saved)?;
        check_operator_sizes(&experiment, saved.operator.as_ref())?;
        experiment.evaluations = saved.evaluations;
        experiment.loop_index = saved.loop_index;
        experiment.iteration = saved.iteration;
        experiment.iterations_in_loop = saved.iterations_in_loop;
        experiment.operator_rng = codec::rng_from_wire(saved.operator_rng.as_ref(), "operator")?;
        experiment.archive_rng = codec::rng_from_wire(saved.archive_rng.as_ref(), "archive")?;
        experiment.manifold_rng = codec::rng_from_wire(saved.manifold_rng.as_ref(), "manifold")?;
        let params = experiment.env.param_count();
        codec::elites_from_wire(&mut experiment.archive, &saved.elites, params)?;
        let empty = v1::OperatorState::default();
        experiment
            .operator
            .restore_state(saved.operator.as_ref().unwrap_or(&empty))?;
        Ok(experiment)
    }

    /// Runs one iteration; `None` once the budget is spent.
    pub fn step(
        &mut self,
        evaluator: &mut dyn Evaluator,
    ) -> Result<Option<Iteration>, DriverError> {
        if self.is_done() {
            return Ok(None);
        }
        let remaining = self.spec.evals - self.evaluations;
        let initial_left = self
            .spec
            .initial_population
            .saturating_sub(self.evaluations);
        let mut refit = None;
        let candidates = if initial_left > 0 {
            let count = self.spec.batch_size.min(initial_left).min(remaining) as usize;
            self.operator
                .initial_population(self.env.policy_shape(), count, &mut self.operator_rng)
        } else {
            if self.loop_index == 0 || self.iterations_in_loop == self.spec.iterations_per_loop {
                self.loop_index += 1;
                self.iterations_in_loop = 0;
                refit = self.operator.refit(&self.archive, &mut self.manifold_rng);
            }
            self.iterations_in_loop += 1;
            let count = self.spec.batch_size.min(remaining) as usize;
            self.operator
                .ask(&self.archive, count, &mut self.operator_rng)
        };

        let batch: Vec<Vec<f32>> = candidates.iter().map(|c| c.params.clone()).collect();
        let evaluations = evaluator.evaluate(&self.env, self.spec.task_seed, &batch)?;
        if evaluations.len() != candidates.len() {
            return Err(EvaluatorError::WrongResultCount {
                expected: candidates.len(),
                got: evaluations.len(),
            }
            .into());
        }
        let outcomes: Vec<Insertion> = candidates
            .iter()
            .zip(&evaluations)
            .map(|(c, e)| self.archive.offer(&c.params, e, &mut self.archive_rng))
            .collect();
        self.operator.tell(&candidates, &outcomes);
        self.evaluations += candidates.len() as u64;

        let record = IterationRecord {
            evaluations: self.evaluations,
            loop_index: self.loop_index,
            iteration: self.iteration,
            filled: self.archive.filled_count(),
            coverage: self.archive.coverage(),
            new_cells: count(&outcomes, |o| matches!(o, Insertion::NewCell { .. })),
            replaced: count(&outcomes, |o| matches!(o, Insertion::Replaced { .. })),
            failed: count(&outcomes, |o| matches!(o, Insertion::Failed)),
            parameter_space_share: parameter_space_share(&candidates),
            refit,
        };
        self.iteration += 1;
        Ok(Some(Iteration {
            record,
            candidates,
            outcomes,
            evaluations,
        }))
    }

    /// Runs to the end of the budget, reporting every iteration to `observer`.
    pub fn run(
        &mut self,
        evaluator: &mut dyn Evaluator,
        observer: &mut dyn Observer,
    ) -> Result<(), DriverError> {
        while let Some(step) = self.step(evaluator)? {
            observer
                .evaluated(&step.record, &step.evaluations)
                .map_err(DriverError::Observer)?;
            observer
                .iteration(
                    &step.record,
                    &step.candidates,
                    &step.outcomes,
                    &self.archive,
                )
                .map_err(DriverError::Observer)?;
        }
        Ok(())
    }
}

fn count(outcomes: &[Insertion], predicate: impl Fn(&Insertion) -> bool) -> usize {
    outcomes.iter().filter(|o| predicate(o)).count()
}

fn parameter_space_share(candidates: &[Candidate]) -> Option<f64> {
    let parameter = count_origin(candidates, Origin::ParameterSpace);
    let latent = count_origin(candidates, Origin::LatentSpace);
    let mutated = parameter + latent;
    (mutated > 0).then(|| parameter as f64 / mutated as f64)
}

fn count_origin(candidates: &[Candidate], origin: Origin) -> usize {
    candidates.iter().filter(|c| c.origin == origin).count()
}

/// The checkpoint's counters are ones this spec's schedule reaches at a loop boundary:
/// a file is input, and a counter past the schedule would make the driver index or loop
/// out of bounds later.
fn check_counters(spec: &ExperimentSpec, saved: &v1::Checkpoint) -> Result<(), CheckpointError> {
    let invalid = |what: String| Err(CheckpointError::Invalid(what));
    let evaluations = saved.evaluations;
    if evaluations > spec.evals {
        return invalid(format!(
            "it is at {evaluations} evaluations, past the budget of {}",
            spec.evals
        ));
    }
    if evaluations < spec.initial_population.min(spec.evals) {
        return invalid(format!(
            "it is at {evaluations} evaluations, inside the initial population of {} (no \
             checkpoint is taken there)",
            spec.initial_population
        ));
    }
    if saved.iterations_in_loop > spec.iterations_per_loop {
        return invalid(format!(
            "it is {} iterations into a loop of {}",
            saved.iterations_in_loop, spec.iterations_per_loop
        ));
    }
    // Every iteration evaluates between 1 and batch_size policies, and every loop has at
    // least one iteration.
    if saved.iteration > evaluations
        || u128::from(evaluations) > u128::from(saved.iteration) * u128::from(spec.batch_size)
    {
        return invalid(format!(
            "{evaluations} evaluations cannot come from {} iterations of at most {}",
            saved.iteration, spec.batch_size
        ));
    }
    if saved.loop_index > saved.iteration {
        return invalid(format!(
            "loop {} cannot come after {} iterations",
            saved.loop_index, saved.iteration
        ));
    }
    if let Some(log) = &saved.log {
        if !(log.elapsed_seconds.is_finite() && log.elapsed_seconds >= 0.0) {
            return invalid(format!(
                "the run's elapsed time is {} seconds",
                log.elapsed_seconds
            ));
        }
        if log.coverage_rows != saved.iteration {
            return invalid(format!(
                "coverage.csv had {} rows at the checkpoint, after {} iterations",
                log.coverage_rows, saved.iteration
            ));
        }
    }
    Ok(())
}

/// The operator state's sizes fit the spec (the autoencoder's layers, the latent spread
/// and the training rows are checked by the operator as it restores them).
fn check_operator_sizes(
    experiment: &Experiment,
    state: Option<&v1::OperatorState>,
) -> Result<(), CheckpointError> {
    let Some(state) = state else { return Ok(()) };
    let invalid = |what: String| Err(CheckpointError::Invalid(what));
    let latent = experiment.spec.manifold_settings().latent_size;
    if let Some(pca) = &state.pca
        && pca.cols as usize != latent
    {
        return invalid(format!(
            "the PCA has {} components, the spec's latent size is {latent}",
            pca.cols
        ));
    }
    let cells = experiment.archive.cell_count() as u64;
    let off_grid = state
        .stored_errors
        .iter()
        .map(|s| s.cell)
        .chain(state.training_set.iter().map(|r| r.cell))
        .find(|cell| *cell >= cells);
    if let Some(cell) = off_grid {
        return invalid(format!(
            "the operator state names cell {cell}, off the env's grid of {cells} cells"
        ));
    }
    if state.stored_errors.len() as u64 > cells || state.training_set.len() as u64 > cells {
        return invalid(format!(
            "the operator state holds {} stored errors and {} training rows for {cells} cells",
            state.stored_errors.len(),
            state.training_set.len()
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Algo;
    use crate::evaluator::LocalPool;
    use poms_envs::EnvKind;

    struct Collect(Vec<IterationRecord>);

    impl Observer for Collect {
        fn iteration(
            &mut self,
            record: &IterationRecord,
            _: &[Candidate],
            _: &[Insertion],
            _: &GridArchive,
        ) -> Result<(), ObserverError> {
            self.0.push(record.clone());
            Ok(())
        }
    }

    fn small(algo: Algo) -> ExperimentSpec {
        ExperimentSpec::tiny(algo, 700, 5, 3)
    }

    fn elites(experiment: &Experiment) -> Vec<(usize, Vec<f32>, Vec<f32>)> {
        let archive = experiment.archive();
        archive
            .filled_cells()
            .iter()
            .filter_map(|c| {
                archive
                    .get(*c)
                    .map(|e| (*c, e.params.clone(), e.descriptor.clone()))
            })
            .collect()
    }

    #[test]
    fn restoring_any_loop_boundary_checkpoint_continues_identically() {
        // Every algorithm, plus PoMS with the authors' training set and stored errors (the
        // state only that variant keeps).
        let mut authors = small(Algo::Poms);
        authors.manifold.schedule = crate::config::TrainSchedule::Authors;
        authors.manifold.mixing_errors = crate::config::MixingErrors::AtInsertion;
        let specs: Vec<ExperimentSpec> = Algo::ALL
            .iter()
            .map(|a| small(*a))
            .chain([authors])
            .collect();
        for spec in specs {
            let algo = &spec.algo;
            let mut pool = LocalPool::new(2);
            let mut reference = Experiment::new(spec.clone()).expect("valid");
            let mut checkpoints = Vec::new();
            let mut records = Vec::new();
            while let Some(step) = reference.step(&mut pool).expect("runs") {
                records.push(step.record);
                if reference.at_loop_boundary() {
                    let saved = reference.checkpoint("", position(&reference));
                    // Through the wire format, as on disk.
                    let bytes = prost::Message::encode_to_vec(&saved);
                    let decoded: v1::Checkpoint =
                        prost::Message::decode(bytes.as_slice()).expect("decodes");
                    checkpoints.push((records.len(), decoded));
                }
            }
            assert!(
                checkpoints.len() >= 3,
                "{algo}: {} checkpoints",
                checkpoints.len()
            );
            for (done, saved) in &checkpoints {
                let mut resumed = Experiment::restore(spec.clone(), saved).expect("restores");
                let mut tail = Vec::new();
                while let Some(step) = resumed.step(&mut pool).expect("runs") {
                    tail.push(step.record);
                }
                assert!(
                    tail.as_slice() == &records[*done..],
                    "{algo}: the records after checkpoint {done} differ"
                );
                assert!(
                    elites(&resumed) == elites(&reference),
                    "{algo}: the final archive after resuming at {done} differs"
                );
            }
        }
    }

    #[test]
    fn a_checkpoint_of_another_algorithm_or_grid_is_refused() {
        let mut pool = LocalPool::new(1);
        let mut poms = Experiment::new(small(Algo::Poms)).expect("valid");
        while !poms.at_loop_boundary() || poms.loop_index < 1 {
            poms.step(&mut pool).expect("runs");
        }
        let saved = poms.checkpoint("", position(&poms));
        Experiment::restore(small(Algo::Poms), &saved).expect("its own spec restores");
        assert!(Experiment::restore(small(Algo::PomsPca), &saved).is_err());
        assert!(Experiment::restore(small(Algo::Dde), &saved).is_err());
        let mut other_grid = small(Algo::Poms);
        other_grid.env = EnvKind::BipedalKicker;
        assert!(Experiment::restore(other_grid, &saved).is_err());
    }

    /// Where the log stands at a checkpoint of `experiment`, as the results folder has it.
    fn position(experiment: &Experiment) -> v1::LogPosition {
        v1::LogPosition {
            coverage_rows: experiment.iteration,
            elapsed_seconds: 1.5,
            ..Default::default()
        }
    }

    #[test]
    fn a_checkpoint_with_counters_or_sizes_off_the_spec_is_refused() {
        let mut pool = LocalPool::new(1);
        let spec = small(Algo::PomsPca);
        let mut pca = Experiment::new(spec.clone()).expect("valid");
        while !pca.at_loop_boundary() || pca.loop_index < 2 {
            pca.step(&mut pool).expect("runs");
        }
        let good = pca.checkpoint("", position(&pca));
        assert!(
            good.operator
                .as_ref()
                .and_then(|o| o.pca.as_ref())
                .is_some()
        );
        Experiment::restore(spec.clone(), &good).expect("restores");
        type Edit = fn(&mut v1::Checkpoint);
        let cases: [(&str, Edit); 11] = [
            ("past the budget", |c| c.evaluations = u64::MAX),
            ("inside the initial population", |c| c.evaluations = 1),
            ("iterations into a loop", |c| {
                c.iterations_in_loop = u64::MAX
            }),
            ("cannot come from", |c| c.iteration = 1),
            ("cannot come from", |c| c.iteration = u64::MAX),
            ("cannot come after", |c| c.loop_index = u64::MAX),
            ("elapsed time", |c| {
                c.log.get_or_insert_default().elapsed_seconds = f64::INFINITY;
            }),
            ("coverage.csv had", |c| {
                c.log.get_or_insert_default().coverage_rows += 1;
            }),
            ("components", |c| {
                let op = c.operator.get_or_insert_default();
                let pca = op.pca.get_or_insert_default();
                pca.cols += 1;
                pca.basis.extend(vec![0.0; pca.rows as usize]);
            }),
            ("off the env's grid", |c| {
                c.operator
                    .get_or_insert_default()
                    .stored_errors
                    .push(v1::StoredError {
                        cell: u64::MAX,
                        error: 0.0,
                    });
            }),
            ("descriptor", |c| c.elites[0].descriptor.push(0.0)),
        ];
        for (expected, edit) in cases {
            let mut bad = good.clone();
            edit(&mut bad);
            match Experiment::restore(spec.clone(), &bad) {
                Err(CheckpointError::Invalid(message)) => {
                    assert!(message.contains(expected), "{expected}: {message}");
                }
                other => panic!("{expected}: {other:?}"),
            }
        }
    }

    #[test]
    fn schedule_follows_the_budget_and_loops() {
        let mut spec = ExperimentSpec::paper(EnvKind::Striker2d, Algo::MapeIso, 95, 3);
        spec.initial_population = 25;
        spec.batch_size = 10;
        spec.iterations_per_loop = 3;
        let mut experiment = Experiment::new(spec).expect("valid");
        let mut records = Collect(Vec::new());
        experiment
            .run(&mut LocalPool::new(2), &mut records)
            .expect("runs");
        let rows: Vec<(u64, u64)> = records
            .0
            .iter()
            .map(|r| (r.evaluations, r.loop_index))
            .collect();
        assert_eq!(
            rows,
            vec![
                (10, 0),
                (20, 0),
                (25, 0),
                (35, 1),
                (45, 1),
                (55, 1),
                (65, 2),
                (75, 2),
                (85, 2),
                (95, 3),
            ]
        );
        assert_eq!(experiment.evaluations(), 95);
        assert!(records.0.iter().all(|r| r.filled >= 1));
        assert_eq!(records.0[3].parameter_space_share, Some(1.0));
        assert_eq!(records.0[0].parameter_space_share, None);
    }
}

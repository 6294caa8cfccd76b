//! The experiments a serving master runs: submission, a thread per running experiment,
//! progress for watchers, cancellation and archive snapshots.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use poms_proto::v1;
use tokio::sync::watch;

use super::checkpoint_history::CheckpointHistory;
use super::dispatcher::Dispatcher;
use super::remote_pool::RemotePool;
use crate::archive::{GridArchive, Insertion};
use crate::config::{ExperimentSpec, SpecError};
use crate::cost::CostError;
use crate::driver::{DriverError, Experiment, IterationRecord, Observer, ObserverError};
use crate::evaluator::EvaluatorError;
use crate::operators::{Candidate, RefitWatcher};
use crate::output::ArchiveFiles;
use crate::report::runs::{CoverageRow, read_coverage};
use crate::results::{self, Interrupted, ResultsError};
pub use crate::results::{CANCELLED_MARKER, FAILED_MARKER};

/// Largest spec TOML accepted: a spec is a few hundred bytes, and a parser's error quotes
/// the offending line, which must stay small enough for a gRPC status.
pub const MAX_SPEC_BYTES: usize = 64 * 1024;

/// What an experiment thread starts from.
enum Start {
    /// A new experiment into an empty folder.
    Fresh(Box<Experiment>),
    /// An interrupted one, from its checkpoint.
    Resumed(Box<Interrupted>),
}

/// Limits a submitted spec must respect on this master.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Largest `batch_size` accepted.
    pub max_batch_size: u64,
    /// Most policies sent to a worker in one message.
    pub max_chunk: usize,
    /// Memory one experiment may hold, bytes (`--max-memory`); see
    /// [`ExperimentSpec::check_cost`].
    pub max_memory: u64,
}

/// Why a submission was refused.
#[derive(Debug, thiserror::Error)]
pub enum SubmitError {
    /// The TOML is larger than any spec.
    #[error(
        "the spec is {bytes} bytes, more than the {MAX_SPEC_BYTES} a spec may have; send the \
         TOML of a spec.toml or a preset"
    )]
    TooLarge {
        /// Its size.
        bytes: usize,
    },
    /// The TOML does not describe a spec (unknown field or value, wrong type).
    #[error("invalid spec: {0}")]
    Parse(String),
    /// A field has a value that cannot run.
    #[error(transparent)]
    Invalid(#[from] SpecError),
    /// The experiment would hold more memory than this master may give it.
    #[error(transparent)]
    TooCostly(#[from] CostError),
    /// The results folder could not be created.
    #[error(transparent)]
    Results(#[from] ResultsError),
}

/// One submitted experiment.
#[derive(Debug)]
pub struct Entry {
    /// Its id.
    pub id: String,
    /// What it runs.
    pub spec: ExperimentSpec,
    /// Where its results go.
    pub dir: PathBuf,
    progress: watch::Sender<v1::Progress>,
    cancelled: Arc<AtomicBool>,
    snapshot: Mutex<Option<Arc<GridArchive>>>,
}

impl Entry {
    /// An experiment of `spec` in `dir`, in `state`, with `evaluations` behind it.
    fn new(
        id: String,
        spec: ExperimentSpec,
        dir: PathBuf,
        state: v1::ExperimentState,
        evaluations: u64,
    ) -> Self {
        let progress = v1::Progress {
            experiment_id: id.clone(),
            state: state as i32,
            env: spec.env.to_string(),
            algo: spec.algo.to_string(),
            budget: spec.evals,
            evaluations,
            spec_toml: toml::to_string(&spec).unwrap_or_default(),
            spec: Some(super::spec_wire::spec_to_wire(&spec)),
            ..Default::default()
        };
        Self {
            id,
            spec,
            dir,
            progress: watch::Sender::new(progress),
            cancelled: Arc::new(AtomicBool::new(false)),
            snapshot: Mutex::new(None),
        }
    }

    /// The latest progress.
    pub fn progress(&self) -> v1::Progress {
        self.progress.borrow().clone()
    }

    /// A receiver that sees every progress update.
    pub fn subscribe(&self) -> watch::Receiver<v1::Progress> {
        self.progress.subscribe()
    }

    /// Asks the experiment to stop; it ends in the `CANCELLED` state.
    pub fn cancel(&self) {
        self.cancelled.store(true, Ordering::SeqCst);
    }

    /// The archive as of the last loop boundary (the final one once the run ended; read
    /// from the archive export for an experiment a previous master process finished).
    pub fn archive(&self) -> Option<Arc<GridArchive>> {
        let mut snapshot = self.snapshot.lock().unwrap_or_else(|p| p.into_inner());
        if snapshot.is_none() && is_terminal(self.progress().state) {
            *snapshot = load_export(&self.dir, &self.spec).map(Arc::new);
        }
        snapshot.clone()
    }

    fn set_snapshot(&self, archive: &GridArchive) {
        *self.snapshot.lock().unwrap_or_else(|p| p.into_inner()) = Some(Arc::new(archive.clone()));
    }
}

/// The archive export of a finished run in `dir`, as an archive.
fn load_export(dir: &std::path::Path, spec: &ExperimentSpec) -> Option<GridArchive> {
    let env = spec.env.spec();
    let elites = crate::output::read_archive(&ArchiveFiles::in_dir(dir), env.param_count()).ok()?;
    let mut archive = GridArchive::new(env.grid);
    for (cell, elite) in elites {
        archive.place(cell, elite)?;
    }
    Some(archive)
}

/// The final row of a finished run's `coverage.csv` in `dir` (read as `report` reads it),
/// if it reaches the budget.
fn finished_row(dir: &std::path::Path, spec: &ExperimentSpec) -> Option<CoverageRow> {
    let last = *read_coverage(dir).ok()?.last()?;
    (last.evaluations >= spec.evals).then_some(last)
}

/// The spec in `dir/spec.toml`, if it reads as one.
fn spec_in(dir: &std::path::Path) -> Option<ExperimentSpec> {
    toml::from_str(&std::fs::read_to_string(dir.join("spec.toml")).ok()?).ok()
}

/// Whether a progress state is final.
pub fn is_terminal(state: i32) -> bool {
    matches!(
        v1::ExperimentState::try_from(state),
        Ok(v1::ExperimentState::Done
            | v1::ExperimentState::Failed
            | v1::ExperimentState::Cancelled)
    )
}

/// All experiments of this master.
#[derive(Debug)]
pub struct Registry {
    dispatcher: Arc<Dispatcher>,
    results_root: PathBuf,
    limits: Limits,
    experiments: Mutex<Vec<Arc<Entry>>>,
}

impl Registry {
    /// A registry writing results under `results_root`.
    pub fn new(dispatcher: Arc<Dispatcher>, results_root: PathBuf, limits: Limits) -> Self {
        Self {
            dispatcher,
            results_root,
            limits,
            experiments: Mutex::new(Vec::new()),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<Arc<Entry>>> {
        self.experiments.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Every experiment, in submission order.
    pub fn list(&self) -> Vec<Arc<Entry>> {
        self.lock().clone()
    }

    /// The experiment `id`.
    pub fn get(&self, id: &str) -> Option<Arc<Entry>> {
        self.lock().iter().find(|e| e.id == id).cloned()
    }

    /// Validates `spec_toml`, checks what it would cost against this master's memory
    /// budget and starts the experiment on its own thread; nothing is created on disk
    /// before all of that passed.
    pub fn submit(&self, spec_toml: &str) -> Result<Arc<Entry>, SubmitError> {
        if spec_toml.len() > MAX_SPEC_BYTES {
            return Err(SubmitError::TooLarge {
                bytes: spec_toml.len(),
            });
        }
        let spec = ExperimentSpec::from_toml(spec_toml).map_err(SubmitError::Parse)?;
        self.submit_spec(spec)
    }

    /// [`Registry::submit`] of a spec already parsed (from typed fields, say).
    pub fn submit_spec(&self, spec: ExperimentSpec) -> Result<Arc<Entry>, SubmitError> {
        spec.validate()?;
        if spec.batch_size > self.limits.max_batch_size {
            return Err(SpecError {
                field: "batch_size",
                problem: format!(
                    "{} exceeds this master's limit of {} (--max-batch-size)",
                    spec.batch_size, self.limits.max_batch_size
                ),
            }
            .into());
        }
        spec.check_cost(self.limits.max_memory)?;
        let mut experiments = self.lock();
        let base = format!("{}-{}-seed{}", spec.env, spec.algo, spec.seed);
        let (id, dir) = (1..)
            .map(|n| {
                let id = format!("{base}-{n}");
                let dir = self.results_root.join(&id);
                (id, dir)
            })
            .find(|(id, dir)| !dir.exists() && !experiments.iter().any(|e| &e.id == id))
            .unwrap_or_else(|| unreachable!("an unbounded range always has a free name"));
        results::prepare_dir(&dir, false)?;
        let experiment = Experiment::new(spec.clone())?;
        let entry = self.start(
            &mut experiments,
            id,
            dir,
            Start::Fresh(Box::new(experiment)),
        );
        tracing::info!(experiment = %entry.id, "experiment submitted");
        Ok(entry)
    }

    /// Lists the experiments that earlier master processes finished under the results root
    /// (folders with a spec, a complete `coverage.csv` and an archive export), as `done`
    /// under their folder's name, so `list`, `status`, `GetArchive` and `sweep --master`
    /// see them. Returns how many.
    pub fn register_finished(&self) -> usize {
        let mut experiments = self.lock();
        let mut count = 0;
        for (id, dir) in self.run_folders(|dir| ArchiveFiles::in_dir(dir).csv.exists()) {
            let Some(spec) = spec_in(&dir) else { continue };
            let Some(last) = finished_row(&dir, &spec) else {
                continue;
            };
            if experiments.iter().any(|e| e.id == id) {
                continue;
            }
            let entry = Entry::new(id, spec, dir, v1::ExperimentState::Done, last.evaluations);
            entry.progress.send_modify(|p| {
                p.filled = last.filled as u64;
                p.coverage = last.coverage;
            });
            experiments.push(Arc::new(entry));
            count += 1;
        }
        count
    }

    /// Lists the experiments that earlier master processes ended as failed or cancelled
    /// (folders with a `FAILED` or `CANCELLED` marker and a spec that reads), in that state
    /// and, for a failed one, with the marker's reason, so `list` and `status` say what
    /// happened to them. They are not resumed. Returns how many.
    pub fn register_stopped(&self) -> usize {
        let mut experiments = self.lock();
        let mut count = 0;
        let marked = |dir: &std::path::Path| {
            !ArchiveFiles::in_dir(dir).csv.exists()
                && (dir.join(FAILED_MARKER).exists() || dir.join(CANCELLED_MARKER).exists())
        };
        for (id, dir) in self.run_folders(marked) {
            if experiments.iter().any(|e| e.id == id) {
                continue;
            }
            let Some(spec) = spec_in(&dir) else {
                tracing::warn!(folder = %dir.display(), "skipped: its spec.toml does not read");
                continue;
            };
            let last = read_coverage(&dir)
                .ok()
                .and_then(|rows| rows.last().copied());
            let failure = results::failure_in(&dir);
            let state = if failure.is_some() {
                v1::ExperimentState::Failed
            } else {
                v1::ExperimentState::Cancelled
            };
            let entry = Entry::new(id, spec, dir, state, last.map_or(0, |row| row.evaluations));
            entry.progress.send_modify(|p| {
                if let Some(last) = last {
                    p.filled = last.filled as u64;
                    p.coverage = last.coverage;
                }
                p.error = failure.unwrap_or_default();
            });
            experiments.push(Arc::new(entry));
            count += 1;
        }
        count
    }

    /// The folders under the results root that `keep` accepts, with their names (the
    /// experiment ids), sorted.
    fn run_folders(&self, keep: impl Fn(&std::path::Path) -> bool) -> Vec<(String, PathBuf)> {
        let mut folders: Vec<(String, PathBuf)> = std::fs::read_dir(&self.results_root)
            .map(|entries| {
                entries
                    .filter_map(Result::ok)
                    .map(|e| e.path())
                    .filter(|p| keep(p))
                    .filter_map(|p| {
                        let id = p.file_name()?.to_string_lossy().into_owned();
                        Some((id, p))
                    })
                    .collect()
            })
            .unwrap_or_default();
        folders.sort();
        folders
    }

    /// Resumes every interrupted experiment under the results root: folders with a spec,
    /// no archive export and no cancellation or failure mark, left by a master that was
    /// killed or stopped (from their checkpoint; from the start if they had none yet).
    /// Each keeps its id (its folder's name). Returns the ids resumed and, for folders
    /// that could not be, why: a folder is input like any other, so one whose spec does
    /// not read, does not validate, would cost more than the budget, or whose checkpoint
    /// is damaged is logged and left as it is, and the master serves on.
    pub fn resume_interrupted(&self) -> (Vec<String>, Vec<(PathBuf, ResultsError)>) {
        let interrupted = self.run_folders(|p| {
            p.join("spec.toml").exists()
                && !ArchiveFiles::in_dir(p).csv.exists()
                && !p.join(CANCELLED_MARKER).exists()
                && !p.join(FAILED_MARKER).exists()
        });
        let (mut resumed, mut failed) = (Vec::new(), Vec::new());
        for (id, dir) in interrupted {
            let mut experiments = self.lock();
            if experiments.iter().any(|e| e.id == id) {
                continue;
            }
            let loaded = results::read_spec(&dir)
                .and_then(|spec| Ok(spec.check_cost(self.limits.max_memory)?))
                .and_then(|_| Interrupted::load(&dir));
            match loaded {
                Ok(interrupted) => {
                    let entry = self.start(
                        &mut experiments,
                        id,
                        dir,
                        Start::Resumed(Box::new(interrupted)),
                    );
                    tracing::info!(experiment = %entry.id, "interrupted experiment resumed");
                    resumed.push(entry.id.clone());
                }
                Err(error) => {
                    tracing::warn!(folder = %dir.display(), "cannot resume: {error}");
                    failed.push((dir, error));
                }
            }
        }
        (resumed, failed)
    }

    /// Registers an experiment and starts its thread.
    fn start(
        &self,
        experiments: &mut Vec<Arc<Entry>>,
        id: String,
        dir: PathBuf,
        start: Start,
    ) -> Arc<Entry> {
        let (spec, evaluations) = match &start {
            Start::Fresh(e) => (e.spec().clone(), e.evaluations()),
            Start::Resumed(i) => (i.spec().clone(), i.experiment.evaluations()),
        };
        let entry = Arc::new(Entry::new(
            id.clone(),
            spec,
            dir,
            v1::ExperimentState::Running,
            evaluations,
        ));
        experiments.push(Arc::clone(&entry));

        let checkpointed_at = Arc::new(AtomicU64::new(match &start {
            Start::Resumed(i) if !i.starts_over() => evaluations,
            _ => 0,
        }));
        let pool = RemotePool::new(
            Arc::clone(&self.dispatcher),
            id.clone(),
            Arc::clone(&entry.cancelled),
            self.limits.max_chunk,
            Arc::clone(&checkpointed_at),
        );
        let runner = Arc::clone(&entry);
        let dispatcher = Arc::clone(&self.dispatcher);
        let spawned = std::thread::Builder::new()
            .name(format!("experiment {id}"))
            .spawn(move || {
                let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    run_experiment(&runner, start, pool, &dispatcher, &checkpointed_at);
                }));
                if let Err(payload) = outcome {
                    // A bug, not bad input: report it rather than leave watchers hanging,
                    // and keep a restarted master from running into it again.
                    let reason = format!(
                        "internal error: the experiment thread panicked: {}",
                        panic_message(payload.as_ref())
                    );
                    fail(&runner, &reason);
                }
            });
        if let Err(error) = spawned {
            fail(&entry, &format!("could not start a thread: {error}"));
        }
        entry
    }
}

/// What a panic said, if it said it with a string (as `panic!` and `expect` do).
fn panic_message(payload: &(dyn std::any::Any + Send)) -> &str {
    payload
        .downcast_ref::<&str>()
        .copied()
        .or_else(|| payload.downcast_ref::<String>().map(String::as_str))
        .unwrap_or("(no message)")
}

/// Ends `entry` as failed because of `reason`: the folder's `FAILED` marker (so a restarted
/// master lists it as failed rather than resuming it) and the state its watchers see.
fn fail(entry: &Entry, reason: &str) {
    if let Err(error) = results::mark_failed(&entry.dir, reason) {
        tracing::warn!(experiment = %entry.id, "marking the folder failed: {error}");
    }
    tracing::warn!(experiment = %entry.id, "experiment failed: {reason}");
    entry.progress.send_modify(|p| {
        p.state = v1::ExperimentState::Failed as i32;
        p.error = reason.to_owned();
    });
}

impl Registry {
    /// The memory budget of one experiment on this master, bytes.
    pub fn max_memory(&self) -> u64 {
        self.limits.max_memory
    }
}

fn run_experiment(
    entry: &Arc<Entry>,
    start: Start,
    mut pool: RemotePool,
    dispatcher: &Arc<Dispatcher>,
    checkpointed_at: &Arc<AtomicU64>,
) {
    // Earlier checkpoints are worth keeping only when a worker can be found wrong.
    let history = dispatcher
        .verifies()
        .then(|| CheckpointHistory::of(&entry.dir));
    let mut start = start;
    let (experiment, outcome) = loop {
        let mut publisher = Publisher {
            entry,
            loop_index: 0,
            dispatcher,
            history: history.as_ref(),
            checkpointed_at,
        };
        let (experiment, outcome) = match start {
            Start::Fresh(mut experiment) => {
                hook_refits(&mut experiment, entry, dispatcher);
                let outcome =
                    results::run_into(&mut experiment, &mut pool, &entry.dir, &mut publisher);
                (*experiment, outcome)
            }
            Start::Resumed(mut interrupted) => {
                hook_refits(&mut interrupted.experiment, entry, dispatcher);
                entry.set_snapshot(interrupted.experiment.archive());
                let outcome =
                    results::resume_into(&mut interrupted, &mut pool, &entry.dir, &mut publisher);
                (interrupted.experiment, outcome)
            }
        };
        let Err(ResultsError::Driver(DriverError::Evaluator(EvaluatorError::RollBack {
            mark,
            worker,
            reason,
        }))) = &outcome
        else {
            break (experiment, outcome);
        };
        match roll_back(
            entry,
            history.as_ref(),
            *mark,
            worker,
            reason,
            checkpointed_at,
        ) {
            Ok(interrupted) => start = Start::Resumed(Box::new(interrupted)),
            Err(error) => break (experiment, Err(error)),
        }
    };
    if let Some(history) = &history
        && let Err(error) = history.remove()
    {
        tracing::warn!(experiment = %entry.id, "removing the checkpoint history: {error}");
    }
    dispatcher.forget_experiment(&entry.id);
    let cancelled = entry.cancelled.load(Ordering::SeqCst);
    match &outcome {
        Err(_) if cancelled => {
            // A cancelled experiment is not resumed when the master restarts.
            if let Err(error) = std::fs::write(entry.dir.join(CANCELLED_MARKER), b"cancelled\n") {
                tracing::warn!(experiment = %entry.id, "marking the folder cancelled: {error}");
            }
        }
        // Another process holds the folder: it is not this experiment's to mark.
        Err(ResultsError::InUse(_)) | Ok(()) => {}
        Err(error) => {
            if let Err(error) = results::mark_failed(&entry.dir, &error.to_string()) {
                tracing::warn!(experiment = %entry.id, "marking the folder failed: {error}");
            }
        }
    }
    entry.set_snapshot(experiment.archive());
    entry.progress.send_modify(|p| {
        p.evaluations = experiment.evaluations();
        p.coverage = experiment.archive().coverage();
        p.filled = experiment.archive().filled_count() as u64;
        match &outcome {
            Ok(()) => p.state = v1::ExperimentState::Done as i32,
            Err(_) if entry.cancelled.load(Ordering::SeqCst) => {
                p.state = v1::ExperimentState::Cancelled as i32;
            }
            Err(error) => {
                p.state = v1::ExperimentState::Failed as i32;
                p.error = error.to_string();
            }
        }
    });
    match outcome {
        Ok(()) => tracing::info!(experiment = %entry.id, "experiment done"),
        Err(error) => tracing::warn!(experiment = %entry.id, "experiment stopped: {error}"),
    }
}

/// Takes the experiment in `entry.dir` back to its newest kept checkpoint at or before
/// `mark` evaluations (to its start without one) after `worker` was found wrong, and says
/// so in its progress and the log.
fn roll_back(
    entry: &Entry,
    history: Option<&CheckpointHistory>,
    mark: u64,
    worker: &str,
    reason: &str,
    checkpointed_at: &AtomicU64,
) -> Result<Interrupted, ResultsError> {
    let io = |error: std::io::Error| ResultsError::Io {
        path: entry.dir.join(super::checkpoint_history::HISTORY_DIR),
        source: error,
    };
    let back_to = match history {
        Some(history) => history.restore(mark).map_err(io)?,
        // Unreachable without verification (nobody is found wrong), but safe: start over.
        None => {
            crate::checkpoint::remove(&entry.dir)?;
            None
        }
    };
    checkpointed_at.store(back_to.unwrap_or(0), Ordering::SeqCst);
    let note = format!(
        "worker {worker} was found returning wrong results ({reason}); {}",
        back_to.map_or_else(
            || "started over from the beginning".to_owned(),
            |e| format!("back to the checkpoint at {e} evaluations")
        )
    );
    tracing::warn!(experiment = %entry.id, "{note}");
    entry.progress.send_modify(|p| {
        p.rollbacks += 1;
        p.notes.insert(0, note.clone());
        p.notes.truncate(MAX_NOTES);
    });
    Interrupted::load(&entry.dir)
}

/// Notes kept in an experiment's progress (the latest).
const MAX_NOTES: usize = 16;

/// Publishes `experiment`'s refit epochs to its watchers and, under
/// `--refits-on-workers`, offers its refits to the workers.
fn hook_refits(experiment: &mut Experiment, entry: &Arc<Entry>, dispatcher: &Arc<Dispatcher>) {
    experiment.watch_refits(refit_publisher(entry));
    if dispatcher.refits().enabled() {
        experiment.train_refits_on(dispatcher.refits().clone());
    }
}

/// Publishes every refit epoch to the experiment's watchers, and abandons the refit once
/// the experiment is cancelled (a refit at the paper's schedule can take minutes).
fn refit_publisher(entry: &Arc<Entry>) -> RefitWatcher {
    let entry = Arc::clone(entry);
    RefitWatcher::new(move |epoch| {
        entry.progress.send_modify(|p| {
            p.refit = Some(v1::RefitProgress {
                epoch: epoch.epoch,
                max_epochs: epoch.max_epochs,
                test_loss: epoch.test_loss,
                held_out: epoch.held_out,
            });
        });
        if entry.cancelled.load(Ordering::SeqCst) {
            std::ops::ControlFlow::Break(())
        } else {
            std::ops::ControlFlow::Continue(())
        }
    })
}

/// Publishes progress after every iteration and stops the run once cancelled; keeps the
/// checkpoint history and the rollback mark when workers are verified.
struct Publisher<'a> {
    entry: &'a Entry,
    loop_index: u64,
    dispatcher: &'a Dispatcher,
    history: Option<&'a CheckpointHistory>,
    checkpointed_at: &'a AtomicU64,
}

impl Observer for Publisher<'_> {
    fn iteration(
        &mut self,
        record: &IterationRecord,
        _: &[Candidate],
        _: &[Insertion],
        archive: &GridArchive,
    ) -> Result<(), ObserverError> {
        if record.loop_index != self.loop_index {
            self.entry.set_snapshot(archive);
            self.loop_index = record.loop_index;
        }
        let verification = self.dispatcher.verification_of(&self.entry.id);
        self.entry.progress.send_modify(|p| {
            p.verification_evaluations = verification.evaluations;
            p.evaluations = record.evaluations;
            p.coverage = record.coverage;
            p.filled = record.filled as u64;
            p.r#loop = record.loop_index;
            p.parameter_space_share = record.parameter_space_share;
            p.refit = None;
            if let Some(refit) = &record.refit {
                p.manifold_test_loss = Some(refit.test_loss);
            }
        });
        if self.entry.cancelled.load(Ordering::SeqCst) {
            return Err("cancelled".into());
        }
        Ok(())
    }

    fn checkpointed(&mut self, record: &IterationRecord) -> Result<(), ObserverError> {
        if let Some(history) = self.history
            && let Err(error) = history.record(record.evaluations)
        {
            // Costs only work: a rollback then goes to an older copy, or starts over.
            tracing::warn!(experiment = %self.entry.id, "keeping a copy of the checkpoint: {error}");
        }
        self.checkpointed_at
            .store(record.evaluations, Ordering::SeqCst);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Algo;
    use crate::manifold::train::EpochProgress;

    fn registry(root: &std::path::Path, max_memory: u64) -> Registry {
        Registry::new(
            Arc::new(Dispatcher::new()),
            root.to_owned(),
            Limits {
                max_batch_size: 100_000,
                max_chunk: 256,
                max_memory,
            },
        )
    }

    fn spec_toml(spec: &ExperimentSpec) -> String {
        toml::to_string(spec).expect("serializes")
    }

    #[test]
    fn poisoned_folders_are_skipped_and_failed_ones_listed_not_resumed() {
        let temp = tempfile::tempdir().expect("temp dir");
        let root = temp.path();
        let folder = |name: &str, spec: &str| {
            let dir = root.join(name);
            std::fs::create_dir_all(&dir).expect("folder");
            std::fs::write(dir.join("spec.toml"), spec).expect("spec");
            dir
        };
        let good = spec_toml(&ExperimentSpec::tiny(Algo::MapeIso, 300, 1, 2));
        folder("garbage", "\u{0}\u{1} not toml [[[");
        let damaged = folder("damaged", &good);
        std::fs::write(damaged.join("checkpoint.pb"), b"\xff\xff\xff").expect("write");
        let mut wide = ExperimentSpec::tiny(Algo::Poms, 300, 1, 2);
        wide.manifold.hidden_size = 200_000;
        folder("wide", &spec_toml(&wide));
        let costly = folder(
            "costly",
            &spec_toml(&ExperimentSpec::paper(
                poms_envs::EnvKind::BipedalWalker,
                Algo::MapeIso,
                1000,
                1,
            )),
        );
        let failed = folder("failed", &good);
        results::mark_failed(&failed, "the evaluator went away").expect("mark");

        let registry = registry(root, 512 << 20);
        let (resumed, refused) = registry.resume_interrupted();
        assert!(resumed.is_empty(), "{resumed:?}");
        let mut refused: Vec<String> = refused
            .iter()
            .map(|(dir, error)| format!("{}: {error}", dir.display()))
            .collect();
        refused.sort();
        assert_eq!(refused.len(), 4, "{refused:?}");
        assert!(refused[0].contains("costly") && refused[0].contains("--max-memory"));
        assert!(refused[1].contains("damaged") && refused[1].contains("not a PoMS checkpoint"));
        assert!(refused[2].contains("garbage"));
        assert!(refused[3].contains("wide") && refused[3].contains("manifold.hidden_size"));
        assert!(
            !costly.join(FAILED_MARKER).exists(),
            "a refusal is not a failure"
        );

        assert_eq!(registry.register_stopped(), 1);
        let listed = registry.get("failed").expect("listed").progress();
        assert_eq!(listed.state, v1::ExperimentState::Failed as i32);
        assert_eq!(listed.error, "the evaluator went away");
        assert_eq!(registry.list().len(), 1);
    }

    #[test]
    fn submissions_over_the_limits_are_refused_before_any_folder_exists() {
        let temp = tempfile::tempdir().expect("temp dir");
        let registry = registry(temp.path(), 64 << 20);
        let walker =
            ExperimentSpec::paper(poms_envs::EnvKind::BipedalWalker, Algo::MapeIso, 1000, 1);
        match registry.submit(&spec_toml(&walker)) {
            Err(SubmitError::TooCostly(error)) => {
                assert!(
                    error.to_string().contains("archive at full grid"),
                    "{error}"
                );
            }
            other => panic!("{other:?}"),
        }
        let huge = format!("env = \"{}\"\n", "x".repeat(MAX_SPEC_BYTES));
        assert!(matches!(
            registry.submit(&huge),
            Err(SubmitError::TooLarge { .. })
        ));
        let mut wide = ExperimentSpec::tiny(Algo::Poms, 300, 1, 2);
        wide.manifold.hidden_size = 4_000_000_000;
        match registry.submit(&spec_toml(&wide)) {
            Err(SubmitError::Invalid(error)) => assert_eq!(error.field, "manifold.hidden_size"),
            other => panic!("{other:?}"),
        }
        assert!(registry.list().is_empty());
        assert_eq!(std::fs::read_dir(temp.path()).expect("root").count(), 0);
    }

    #[test]
    fn a_failure_marks_the_folder_and_tells_the_watchers() {
        let temp = tempfile::tempdir().expect("temp dir");
        let entry = Entry::new(
            "e1".into(),
            ExperimentSpec::tiny(Algo::MapeIso, 100, 1, 2),
            temp.path().to_owned(),
            v1::ExperimentState::Running,
            0,
        );
        let payload: Box<dyn std::any::Any + Send> = Box::new(String::from("index out of bounds"));
        let reason = format!("internal error: {}", panic_message(payload.as_ref()));
        fail(&entry, &reason);
        assert_eq!(entry.progress().state, v1::ExperimentState::Failed as i32);
        assert_eq!(
            entry.progress().error,
            "internal error: index out of bounds"
        );
        assert_eq!(
            results::failure_in(temp.path()).as_deref(),
            Some("internal error: index out of bounds")
        );
    }

    #[test]
    fn watchers_see_each_refit_epoch_until_the_next_iteration() {
        let spec = ExperimentSpec::tiny(Algo::Poms, 100, 1, 2);
        let entry = Arc::new(Entry::new(
            "e1".into(),
            spec.clone(),
            PathBuf::from("unused"),
            v1::ExperimentState::Running,
            0,
        ));
        let mut watch = entry.subscribe();
        let publisher = refit_publisher(&entry);
        for epoch in 1..=3 {
            let heard = publisher.notify(EpochProgress {
                epoch,
                max_epochs: 10,
                test_loss: 1.0 / epoch as f64,
                held_out: true,
            });
            assert!(heard.is_continue(), "a running experiment's refit goes on");
            assert!(
                watch.has_changed().unwrap_or(false),
                "epoch {epoch} published"
            );
            let seen = watch.borrow_and_update().refit;
            assert_eq!(
                seen,
                Some(v1::RefitProgress {
                    epoch,
                    max_epochs: 10,
                    test_loss: 1.0 / epoch as f64,
                    held_out: true,
                })
            );
        }
        let record = IterationRecord {
            evaluations: 20,
            loop_index: 1,
            iteration: 3,
            filled: 4,
            coverage: 0.01,
            new_cells: 1,
            replaced: 0,
            failed: 0,
            parameter_space_share: Some(0.5),
            refit: None,
        };
        let dispatcher = Dispatcher::new();
        let checkpointed_at = AtomicU64::new(0);
        let mut iterations = Publisher {
            entry: &entry,
            loop_index: 1,
            dispatcher: &dispatcher,
            history: None,
            checkpointed_at: &checkpointed_at,
        };
        let archive = GridArchive::new(spec.env.spec().grid);
        assert!(iterations.iteration(&record, &[], &[], &archive).is_ok());
        assert_eq!(entry.progress().refit, None);
        assert_eq!(entry.progress().evaluations, 20);

        entry.cancel();
        let heard = publisher.notify(EpochProgress {
            epoch: 4,
            max_epochs: 10,
            test_loss: 0.2,
            held_out: true,
        });
        assert!(heard.is_break(), "a cancelled experiment's refit stops");
    }
}

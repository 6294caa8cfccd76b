//! Running an experiment into a results folder: the one code path shared by `run` and the
//! service, so both leave the same files.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use poms_envs::Evaluation;
use poms_proto::v1;

use crate::archive::{GridArchive, Insertion};
use crate::checkpoint::refit_cache;
use crate::checkpoint::refit_file::{self, RefitFile};
use crate::checkpoint::{self, CheckpointError};
use crate::config::{ExperimentSpec, SpecError};
use crate::cost::CostError;
use crate::driver::{DriverError, Experiment, IterationRecord, Observer, ObserverError};
use crate::evaluator::Evaluator;
use crate::log::{LOG_FILE, LogError, LogOptions, LogWriter};
use crate::operators::Candidate;
use crate::output::{ArchiveFiles, CoverageCsv, write_archive};

pub mod budget;

/// Why a results folder could not be prepared or completed.
#[derive(Debug, thiserror::Error)]
pub enum ResultsError {
    /// The folder already holds a run and overwriting was not asked for.
    #[error(
        "{0} already holds a run; pass --overwrite to replace it, --resume to continue an \
         interrupted one, or choose another --out"
    )]
    Occupied(PathBuf),
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The failure.
        source: std::io::Error,
    },
    /// The run itself stopped early.
    #[error(transparent)]
    Driver(#[from] DriverError),
    /// Writing the MCAP log failed.
    #[error("the experiment log: {0}")]
    Log(#[from] LogError),
    /// Writing, reading or restoring the checkpoint failed.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// Resuming was asked of a run that already finished.
    #[error(
        "{0} holds a finished run (its archive export is written); there is nothing to \
         resume: add --evals N to carry it on to a larger budget"
    )]
    Finished(PathBuf),
    /// A finished run's budget cannot change: it kept no checkpoint.
    #[error(
        "{0} holds a finished run but no checkpoint to carry it on from (earlier builds of \
         poms-master removed it at the end of a run); run it again with the new budget in \
         another folder"
    )]
    NoCheckpoint(PathBuf),
    /// The folder has no `spec.toml`, so it holds no run to resume or carry on.
    #[error(
        "{0} holds no run (it has no spec.toml); pass the --out folder of an earlier run, \
         or start a new run there without --resume"
    )]
    NotARun(PathBuf),
    /// Another process is running an experiment in the folder.
    #[error(
        "{0} is in use by another poms-master (a run, a resume or a served experiment); \
         wait for it to end or stop it first"
    )]
    InUse(PathBuf),
    /// `spec.toml` does not parse or no longer matches the checkpoint.
    #[error("{path}: {problem}")]
    Spec {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// The folder's spec would hold more memory than the master may use.
    #[error(transparent)]
    TooCostly(#[from] CostError),
    /// The refit snapshot interval in the environment is not a number of seconds.
    #[error(transparent)]
    RefitInterval(#[from] refit_file::IntervalError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ResultsError + '_ {
    move |source| ResultsError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Name of the lock file a running experiment holds in its folder.
const LOCK_FILE: &str = ".lock";

/// An exclusive lock on a results folder for as long as it lives: two processes never
/// write one folder (the OS drops the lock when its holder dies, even by SIGKILL).
#[derive(Debug)]
pub struct FolderLock(#[allow(dead_code)] std::fs::File);

/// Takes the lock of `dir` (which must exist), or says who has it.
pub fn lock_dir(dir: &Path) -> Result<FolderLock, ResultsError> {
    let path = dir.join(LOCK_FILE);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(io(&path))?;
    match file.try_lock() {
        Ok(()) => Ok(FolderLock(file)),
        Err(std::fs::TryLockError::WouldBlock) => Err(ResultsError::InUse(dir.to_owned())),
        Err(std::fs::TryLockError::Error(source)) => Err(ResultsError::Io { path, source }),
    }
}

/// Whether another process holds the lock of `dir`, found without writing anything: a
/// folder with no lock file has never had a holder.
pub fn in_use(dir: &Path) -> bool {
    std::fs::File::open(dir.join(LOCK_FILE))
        .is_ok_and(|file| matches!(file.try_lock(), Err(std::fs::TryLockError::WouldBlock)))
}

/// File a cancelled experiment leaves in its folder, so a restarted master leaves it be.
pub const CANCELLED_MARKER: &str = "CANCELLED";

/// File an experiment that failed (an error or a panic of its run) leaves in its folder,
/// holding the reason: a restarted master lists it as failed and does not resume it (it
/// would fail again, and its reason would be lost). `run --resume` still retries it.
pub const FAILED_MARKER: &str = "FAILED";

/// Most bytes of a `FAILED` marker read back (the reason is a line or two).
const MARKER_READ_LIMIT: u64 = 64 * 1024;

/// Marks `dir` as failed because of `reason`.
pub fn mark_failed(dir: &Path, reason: &str) -> Result<(), ResultsError> {
    let path = dir.join(FAILED_MARKER);
    std::fs::write(&path, format!("{}\n", reason.trim_end())).map_err(io(&path))
}

/// The reason in `dir`'s `FAILED` marker, if it has one (its first 64 KiB).
pub fn failure_in(dir: &Path) -> Option<String> {
    use std::io::Read;
    let file = std::fs::File::open(dir.join(FAILED_MARKER)).ok()?;
    let mut text = Vec::new();
    file.take(MARKER_READ_LIMIT).read_to_end(&mut text).ok()?;
    Some(String::from_utf8_lossy(&text).trim_end().to_owned())
}

/// Every file a run leaves in its folder, finished or not (the lock file aside, which the
/// writer holds): what `--overwrite` and a sweep's re-run remove, so that nothing of the
/// old run (an archive export that would make it look finished, a marker that would stop
/// a restarted master from resuming it) survives into the new one.
pub fn run_files(dir: &Path) -> Vec<PathBuf> {
    let archive = ArchiveFiles::in_dir(dir);
    let log = dir.join(LOG_FILE);
    let coverage = dir.join(COVERAGE_FILE);
    vec![
        dir.join(SPEC_FILE),
        coverage.with_extension("csv.resuming"),
        coverage,
        log.with_extension("mcap.resuming"),
        log,
        archive.csv,
        archive.params,
        checkpoint::path_in(dir),
        dir.join(format!("{}.tmp", checkpoint::CHECKPOINT_FILE)),
        refit_file::path_in(dir),
        dir.join(format!("{}.tmp", refit_file::REFIT_FILE)),
        dir.join(CANCELLED_MARKER),
        dir.join(FAILED_MARKER),
    ]
}

/// Removes every file of [`run_files`] that exists in `dir`.
pub fn remove_run_files(dir: &Path) -> Result<(), ResultsError> {
    remove_present(run_files(dir))
}

/// Removes each of `paths` that exists.
fn remove_present(paths: impl IntoIterator<Item = PathBuf>) -> Result<(), ResultsError> {
    for path in paths {
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(source) => return Err(ResultsError::Io { path, source }),
        }
    }
    Ok(())
}

/// Creates `dir`, refusing to mix a new run into an old one unless `overwrite` (which
/// removes every file of the old run), and never touching a folder another process is
/// running in.
pub fn prepare_dir(dir: &Path, overwrite: bool) -> Result<(), ResultsError> {
    let has_results = run_files(dir).iter().any(|path| path.exists());
    if has_results && !overwrite {
        return Err(ResultsError::Occupied(dir.to_owned()));
    }
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let lock = lock_dir(dir)?;
    // A stale checkpoint or archive export must never be taken for the new run's.
    remove_run_files(dir)?;
    drop(lock);
    Ok(())
}

/// Drops the markers of an earlier failure or cancellation once a run of the folder goes
/// on (an explicit `run --resume`): they describe a run that is no longer the last word.
fn clear_markers(dir: &Path) -> Result<(), ResultsError> {
    remove_present([dir.join(CANCELLED_MARKER), dir.join(FAILED_MARKER)])
}

/// The spec in `dir/spec.toml`, parsed and validated (a folder's spec may have been
/// written by hand, or by an older poms-master with looser bounds).
pub fn read_spec(dir: &Path) -> Result<ExperimentSpec, ResultsError> {
    let (spec_path, spec_text) = read_spec_text(dir)?;
    parse_spec(&spec_path, &spec_text)
}

/// `dir/spec.toml`'s path and text; a folder without one holds no run.
fn read_spec_text(dir: &Path) -> Result<(PathBuf, String), ResultsError> {
    let spec_path = dir.join(SPEC_FILE);
    match std::fs::read_to_string(&spec_path) {
        Ok(text) => Ok((spec_path, text)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            Err(ResultsError::NotARun(dir.to_owned()))
        }
        Err(e) => Err(io(&spec_path)(e)),
    }
}

fn parse_spec(spec_path: &Path, spec_text: &str) -> Result<ExperimentSpec, ResultsError> {
    let spec: ExperimentSpec = toml::from_str(spec_text).map_err(|e| ResultsError::Spec {
        path: spec_path.to_owned(),
        problem: e.to_string(),
    })?;
    spec.validate().map_err(|e: SpecError| ResultsError::Spec {
        path: spec_path.to_owned(),
        problem: e.to_string(),
    })?;
    Ok(spec)
}

/// Reads `dir`'s checkpoint for `spec`: a checkpoint holds about an archive, the model
/// and the training set, and anything much larger is not one of this spec's and is not
/// read into memory.
fn read_checkpoint(dir: &Path, spec: &ExperimentSpec) -> Result<v1::Checkpoint, CheckpointError> {
    let cost = spec.cost();
    let most = cost
        .checkpoint
        .saturating_add(cost.model)
        .saturating_add(16 << 20);
    checkpoint::read_bounded(dir, most)
}

/// Forwards each iteration to every observer in turn.
#[derive(Default)]
pub struct Fanout<'a>(pub Vec<&'a mut dyn Observer>);

impl std::fmt::Debug for Fanout<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Fanout({} observers)", self.0.len())
    }
}

impl Observer for Fanout<'_> {
    fn evaluated(
        &mut self,
        record: &IterationRecord,
        evaluations: &[Evaluation],
    ) -> Result<(), ObserverError> {
        for observer in &mut self.0 {
            observer.evaluated(record, evaluations)?;
        }
        Ok(())
    }

    fn iteration(
        &mut self,
        record: &IterationRecord,
        candidates: &[Candidate],
        outcomes: &[Insertion],
        archive: &GridArchive,
    ) -> Result<(), ObserverError> {
        for observer in &mut self.0 {
            observer.iteration(record, candidates, outcomes, archive)?;
        }
        Ok(())
    }

    fn checkpointed(&mut self, record: &IterationRecord) -> Result<(), ObserverError> {
        for observer in &mut self.0 {
            observer.checkpointed(record)?;
        }
        Ok(())
    }
}

/// Runs `experiment` to the end of its budget with `evaluator`, writing `spec.toml`,
/// `coverage.csv` (as it goes), the MCAP log `log.mcap` (as it goes) and the final archive
/// into `dir` (prepared beforehand with [`prepare_dir`]); `observer` hears every iteration
/// too. The log holds only inserted policies' parameters; see [`run_into_with`].
pub fn run_into(
    experiment: &mut Experiment,
    evaluator: &mut dyn Evaluator,
    dir: &Path,
    observer: &mut dyn Observer,
) -> Result<(), ResultsError> {
    run_into_with(experiment, evaluator, dir, observer, LogOptions::default())
}

/// [`run_into`] with a choice of what the log holds.
pub fn run_into_with(
    experiment: &mut Experiment,
    evaluator: &mut dyn Evaluator,
    dir: &Path,
    observer: &mut dyn Observer,
    log_options: LogOptions,
) -> Result<(), ResultsError> {
    let _lock = lock_dir(dir)?;
    clear_markers(dir)?;
    start_into(experiment, evaluator, dir, observer, log_options)
}

/// [`run_into_with`] with the folder's lock already held.
fn start_into(
    experiment: &mut Experiment,
    evaluator: &mut dyn Evaluator,
    dir: &Path,
    observer: &mut dyn Observer,
    log_options: LogOptions,
) -> Result<(), ResultsError> {
    let spec_path = dir.join(SPEC_FILE);
    let spec_text = toml::to_string(experiment.spec()).map_err(|e| ResultsError::Spec {
        path: spec_path.clone(),
        problem: e.to_string(),
    })?;
    std::fs::write(&spec_path, &spec_text).map_err(io(&spec_path))?;
    let coverage_path = dir.join(COVERAGE_FILE);
    let coverage = CoverageCsv::create(&coverage_path).map_err(io(&coverage_path))?;
    let log = LogWriter::create(
        &dir.join(LOG_FILE),
        experiment.spec(),
        &spec_text,
        log_options,
    )?;
    drive(
        experiment, evaluator, dir, &spec_text, coverage, log, observer,
    )
}

/// An interrupted run, read back from its results folder, ready to go on.
#[derive(Debug)]
pub struct Interrupted {
    /// The experiment as it stood at its last checkpoint (fresh without one).
    pub experiment: Experiment,
    /// `spec.toml` as the folder holds it: what later checkpoints and the log record.
    spec_text: String,
    /// `None` when the run stopped before its first checkpoint: it starts over, which ends
    /// in the same files since a run is a pure function of its spec.
    checkpoint: Option<v1::Checkpoint>,
}

impl Interrupted {
    /// Reads `dir/spec.toml` and `dir/checkpoint.pb` and restores the experiment; without
    /// a checkpoint (stopped during the initial population) it starts from the beginning.
    /// The checkpoint's spec must be the folder's, its budget aside (see [`budget`]).
    pub fn load(dir: &Path) -> Result<Self, ResultsError> {
        if ArchiveFiles::in_dir(dir).csv.exists() {
            return Err(ResultsError::Finished(dir.to_owned()));
        }
        let (spec_path, spec_text) = read_spec_text(dir)?;
        let spec = parse_spec(&spec_path, &spec_text)?;
        let checkpoint = match read_checkpoint(dir, &spec) {
            Ok(checkpoint) => checkpoint,
            Err(CheckpointError::Missing(_)) => {
                return Ok(Self {
                    experiment: Experiment::new(spec).map_err(DriverError::from)?,
                    spec_text,
                    checkpoint: None,
                });
            }
            Err(error) => return Err(error.into()),
        };
        budget::check_same_run(&spec_path, &spec, &spec_text, &checkpoint)?;
        let experiment = Experiment::restore(spec, &checkpoint)?;
        Ok(Self {
            experiment,
            spec_text,
            checkpoint: Some(checkpoint),
        })
    }

    /// Whether there was no checkpoint, so the run starts over.
    pub fn starts_over(&self) -> bool {
        self.checkpoint.is_none()
    }

    /// The folder's spec.
    pub fn spec(&self) -> &ExperimentSpec {
        self.experiment.spec()
    }
}

/// Carries on the interrupted run of `dir` to the end of its budget: `coverage.csv` and
/// `log.mcap` are cut back to the checkpoint and continued, then the archive is exported as
/// by [`run_into`]. The finished folder is the same as an uninterrupted run's.
pub fn resume_into(
    interrupted: &mut Interrupted,
    evaluator: &mut dyn Evaluator,
    dir: &Path,
    observer: &mut dyn Observer,
) -> Result<(), ResultsError> {
    let _lock = lock_dir(dir)?;
    clear_markers(dir)?;
    let Some(saved) = &interrupted.checkpoint else {
        // Stopped before its first checkpoint: run it again, with the log options it had.
        let options = LogOptions {
            all_params: crate::log::read_spec_record(&dir.join(LOG_FILE))
                .is_some_and(|r| r.all_params),
        };
        return start_into(
            &mut interrupted.experiment,
            evaluator,
            dir,
            observer,
            options,
        );
    };
    let position = saved.log.unwrap_or_default();
    let coverage_path = dir.join(COVERAGE_FILE);
    let coverage =
        CoverageCsv::resume(&coverage_path, position.coverage_rows).map_err(io(&coverage_path))?;
    let log = LogWriter::resume(
        &dir.join(LOG_FILE),
        interrupted.experiment.spec(),
        &interrupted.spec_text,
        &position,
    )?;
    let spec_text = interrupted.spec_text.clone();
    drive(
        &mut interrupted.experiment,
        evaluator,
        dir,
        &spec_text,
        coverage,
        log,
        observer,
    )
}

const SPEC_FILE: &str = "spec.toml";
const COVERAGE_FILE: &str = "coverage.csv";

/// The loop shared by fresh and resumed runs: every iteration to the observers, a
/// checkpoint at every loop boundary, the archive export at the end.
fn drive(
    experiment: &mut Experiment,
    evaluator: &mut dyn Evaluator,
    dir: &Path,
    spec_text: &str,
    mut coverage: CoverageCsv,
    mut log: LogWriter,
    observer: &mut dyn Observer,
) -> Result<(), ResultsError> {
    let refits = RefitFile::new(dir, refit_file::interval()?).with_cache(refit_cache::dir()?);
    experiment.keep_refits(Arc::new(refits));
    let mut go = || -> Result<(), ResultsError> {
        while let Some(step) = experiment.step(evaluator)? {
            let mut all = Fanout(vec![&mut coverage, &mut log, &mut *observer]);
            all.evaluated(&step.record, &step.evaluations)
                .map_err(DriverError::Observer)?;
            all.iteration(
                &step.record,
                &step.candidates,
                &step.outcomes,
                experiment.archive(),
            )
            .map_err(DriverError::Observer)?;
            if experiment.at_loop_boundary() {
                // Everything the checkpoint points to is on disk before it is.
                let coverage_path = dir.join(COVERAGE_FILE);
                coverage.sync().map_err(io(&coverage_path))?;
                let mut position = log.sync()?;
                position.coverage_rows = step.record.iteration + 1;
                checkpoint::write(dir, &experiment.checkpoint(spec_text, position))?;
                // The refit it kept is now behind the checkpoint.
                refit_file::remove(dir)?;
                observer
                    .checkpointed(&step.record)
                    .map_err(DriverError::Observer)?;
            }
        }
        Ok(())
    };
    let outcome = go();
    // Finish the log even when the run stopped early, so it is a complete MCAP file.
    let finished = log.finish();
    outcome?;
    finished?;
    let files = ArchiveFiles::in_dir(dir);
    write_archive(experiment.archive(), &files).map_err(io(&files.csv))?;
    // The last checkpoint and the snapshot of the refit after it stay: with them the
    // finished run can be carried on to a larger budget (see [`budget`]).
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Algo;
    use crate::evaluator::LocalPool;

    fn run_small(dir: &Path) {
        let spec = ExperimentSpec::tiny(Algo::MapeIso, 200, 3, 2);
        prepare_dir(dir, false).expect("prepared");
        let mut experiment = Experiment::new(spec).expect("valid");
        run_into(&mut experiment, &mut LocalPool::new(1), dir, &mut ()).expect("runs");
    }

    #[test]
    fn overwrite_removes_every_file_of_the_old_run() {
        let temp = tempfile::tempdir().expect("temp dir");
        let dir = temp.path().join("run");
        run_small(&dir);
        // A finished run, and the leftovers a crash or the service can leave.
        for stray in [
            "checkpoint.pb",
            "checkpoint.pb.tmp",
            "log.mcap.resuming",
            FAILED_MARKER,
        ] {
            std::fs::write(dir.join(stray), b"stale").expect("write");
        }
        assert!(matches!(
            prepare_dir(&dir, false),
            Err(ResultsError::Occupied(_))
        ));
        prepare_dir(&dir, true).expect("overwrite");
        let left: Vec<String> = std::fs::read_dir(&dir)
            .expect("folder")
            .filter_map(Result::ok)
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|name| name != LOCK_FILE)
            .collect();
        assert!(left.is_empty(), "survived the overwrite: {left:?}");
        // An overwritten run interrupted before its first checkpoint is resumable, not
        // taken for the old finished one.
        std::fs::write(
            dir.join(SPEC_FILE),
            toml::to_string(&ExperimentSpec::tiny(Algo::MapeIso, 200, 3, 2)).expect("toml"),
        )
        .expect("spec");
        let interrupted = Interrupted::load(&dir).expect("resumable");
        assert!(interrupted.starts_over());
    }

    #[test]
    fn a_failure_is_kept_with_its_reason_and_a_bad_spec_in_a_folder_is_refused() {
        let temp = tempfile::tempdir().expect("temp dir");
        let dir = temp.path();
        // A folder that never held a run is named as such, not as a file that is missing.
        for refused in [
            read_spec(dir).map(|_| ()),
            Interrupted::load(dir).map(|_| ()),
            budget::set_budget(dir, 400).map(|_| ()),
        ] {
            match refused {
                Err(error @ ResultsError::NotARun(_)) => {
                    assert!(error.to_string().contains("holds no run"), "{error}");
                }
                other => panic!("{other:?}"),
            }
        }
        assert_eq!(failure_in(dir), None);
        mark_failed(dir, "the disk is full\n").expect("marked");
        assert_eq!(failure_in(dir).as_deref(), Some("the disk is full"));

        std::fs::write(dir.join(SPEC_FILE), "this is = not [ a spec").expect("write");
        assert!(matches!(read_spec(dir), Err(ResultsError::Spec { .. })));
        assert!(matches!(
            Interrupted::load(dir),
            Err(ResultsError::Spec { .. })
        ));
        let mut wide = ExperimentSpec::tiny(Algo::Poms, 200, 3, 2);
        wide.manifold.hidden_size = 200_000;
        std::fs::write(dir.join(SPEC_FILE), toml::to_string(&wide).expect("toml")).expect("write");
        match Interrupted::load(dir) {
            Err(ResultsError::Spec { problem, .. }) => {
                assert!(problem.contains("manifold.hidden_size"), "{problem}");
            }
            other => panic!("{other:?}"),
        }
    }
}

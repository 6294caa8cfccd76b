//! Running an experiment into a results folder: the one code path shared by `run` and the
//! service, so both leave the same files.

use std::path::{Path, PathBuf};

use poms_envs::Evaluation;

use crate::archive::{GridArchive, Insertion};
use crate::driver::{DriverError, Experiment, IterationRecord, Observer, ObserverError};
use crate::evaluator::Evaluator;
use crate::log::{LOG_FILE, LogError, LogOptions, LogWriter};
use crate::operators::Candidate;
use crate::output::{ArchiveFiles, CoverageCsv, write_archive};

/// Why a results folder could not be prepared or completed.
#[derive(Debug, thiserror::Error)]
pub enum ResultsError {
    /// The folder already holds a run and overwriting was not asked for.
    #[error("{0} already holds a run; pass --overwrite to replace it or choose another --out")]
    Occupied(PathBuf),
    /// Writing a file failed.
    #[error("writing {path}: {source}")]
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
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ResultsError + '_ {
    move |source| ResultsError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Creates `dir`, refusing to mix a new run into an old one unless `overwrite`.
pub fn prepare_dir(dir: &Path, overwrite: bool) -> Result<(), ResultsError> {
    let has_results = dir.join("coverage.csv").exists()
        || dir.join("spec.toml").exists()
        || dir.join(LOG_FILE).exists();
    if has_results && !overwrite {
        return Err(ResultsError::Occupied(dir.to_owned()));
    }
    std::fs::create_dir_all(dir).map_err(io(dir))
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
    let spec_path = dir.join("spec.toml");
    let spec_text = toml::to_string(experiment.spec()).map_err(|e| ResultsError::Io {
        path: spec_path.clone(),
        source: std::io::Error::other(e),
    })?;
    std::fs::write(&spec_path, &spec_text).map_err(io(&spec_path))?;
    let coverage_path = dir.join("coverage.csv");
    let mut coverage = CoverageCsv::create(&coverage_path).map_err(io(&coverage_path))?;
    let log_path = dir.join(LOG_FILE);
    let mut log = LogWriter::create(&log_path, experiment.spec(), &spec_text, log_options)?;
    let outcome = experiment.run(
        evaluator,
        &mut Fanout(vec![&mut coverage, &mut log, observer]),
    );
    // Finish the log even when the run stopped early, so it is a complete MCAP file.
    let finished = log.finish();
    outcome?;
    finished?;
    let files = ArchiveFiles::in_dir(dir);
    write_archive(experiment.archive(), &files).map_err(io(&files.csv))?;
    Ok(())
}

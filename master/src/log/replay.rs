//! `replay`: rebuilding a run's plain results from its log alone, and checking them.
//!
//! The log holds every evaluation's fate (new cell, replaced, kept, failed, with its cell
//! and descriptor) and the parameters of every policy the archive took in, so replaying
//! the insertions in order rebuilds the archive without re-running anything, and the
//! coverage curve with it. The rebuilt `spec.toml`, `coverage.csv`, `archive.csv` and
//! `archive_params.f32` are written with the same writers as a run and compared byte for
//! byte with the run's own files when they sit beside the log.

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};

use poms_envs::Status;
use poms_proto::v1;

use super::{LogError, LogMessage, stream_log_file};
use crate::archive::{Elite, GridArchive};
use crate::config::ExperimentSpec;
use crate::driver::IterationRecord;
use crate::operators::RefitReport;
use crate::output::{ArchiveFiles, CoverageCsv, write_archive};

/// What to replay into and what to re-run.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Folder for the rebuilt files [default: `replay/` beside the log].
    pub out: Option<PathBuf>,
    /// Re-run this many logged elites (spread evenly over the filled cells) and check each
    /// lands in its logged cell.
    pub verify_cells: usize,
    /// Re-run the elites of these cells too.
    pub cells: Vec<usize>,
    /// Threads for re-running elites (0 = one per core).
    pub threads: usize,
}

/// Why a log could not be replayed at all.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The log could not be read.
    #[error(transparent)]
    Log(#[from] LogError),
    /// The log contradicts itself (a bug or tampering, not truncation).
    #[error("the log is inconsistent at {at}: {problem}")]
    Inconsistent {
        /// Where (evaluation or iteration).
        at: String,
        /// What does not add up.
        problem: String,
    },
    /// A rebuilt file could not be written or an original not read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The failure.
        source: std::io::Error,
    },
    /// The output folder is the run's own folder (replaying there would overwrite it).
    #[error("--out {0} is the run's own folder; choose another so its files can be compared")]
    OutIsRunDir(PathBuf),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ReplayError + '_ {
    move |source| ReplayError::Io {
        path: path.to_owned(),
        source,
    }
}

fn inconsistent(at: impl Into<String>, problem: impl Into<String>) -> ReplayError {
    ReplayError::Inconsistent {
        at: at.into(),
        problem: problem.into(),
    }
}

/// How a rebuilt file compares with the run's own.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    /// Byte for byte the same.
    Identical,
    /// The log stops early; the rebuilt file is an exact prefix of the run's (rows kept).
    Prefix {
        /// Rows (after the header) rebuilt.
        rows: usize,
    },
    /// Different; the first differing byte.
    Differs {
        /// Byte offset of the first difference.
        at: u64,
        /// Size of the rebuilt file.
        rebuilt: u64,
        /// Size of the run's file.
        original: u64,
    },
    /// The run's file is not beside the log.
    NoOriginal,
    /// Not comparable (e.g. the final archive of a log that stops early).
    NotCompared(&'static str),
}

impl Verdict {
    /// Whether this verdict is a failure.
    pub fn is_failure(&self) -> bool {
        matches!(self, Verdict::Differs { .. })
    }
}

/// One file's comparison.
#[derive(Debug, Clone)]
pub struct FileCheck {
    /// File name.
    pub file: &'static str,
    /// The verdict.
    pub verdict: Verdict,
}

/// One re-run elite.
#[derive(Debug, Clone, PartialEq)]
pub struct CellCheck {
    /// The logged cell.
    pub cell: usize,
    /// The evaluation that put the elite there.
    pub evaluation_id: u64,
    /// Status of the re-run; `None` when the cell holds no elite to re-run.
    pub status: Option<Status>,
    /// The cell the re-run landed in.
    pub landed: Option<usize>,
    /// Whether the re-run's descriptor is bit-identical to the logged one.
    pub same_descriptor: bool,
}

impl CellCheck {
    /// Whether the elite landed in its logged cell with the logged descriptor.
    pub fn passed(&self) -> bool {
        self.landed == Some(self.cell) && self.same_descriptor
    }
}

/// What a replay found.
#[derive(Debug, Clone)]
pub struct ReplayReport {
    /// The log replayed.
    pub log: PathBuf,
    /// Where the rebuilt files are.
    pub out: PathBuf,
    /// The run's budget (from its spec).
    pub budget: u64,
    /// Evaluations read from the log.
    pub evaluations_read: u64,
    /// Evaluations applied (those of complete iterations).
    pub evaluations_applied: u64,
    /// Complete iterations rebuilt.
    pub iterations: u64,
    /// Filled cells of the rebuilt archive.
    pub filled: usize,
    /// Why reading stopped early, when the log is truncated or damaged.
    pub damage: Option<String>,
    /// Whether the log covers the whole run (its budget, with no damage).
    pub complete: bool,
    /// The file comparisons.
    pub files: Vec<FileCheck>,
    /// The re-run elites.
    pub cells: Vec<CellCheck>,
}

impl ReplayReport {
    /// Whether every check passed (a truncated log can pass: its prefix matched).
    pub fn passed(&self) -> bool {
        self.files.iter().all(|f| !f.verdict.is_failure())
            && self.cells.iter().all(CellCheck::passed)
    }
}

impl ReplayReport {
    /// Whether any file was compared or any elite re-run.
    pub fn compared_anything(&self) -> bool {
        !self.cells.is_empty()
            || self.files.iter().any(|f| {
                matches!(
                    f.verdict,
                    Verdict::Identical | Verdict::Prefix { .. } | Verdict::Differs { .. }
                )
            })
    }
}

impl fmt::Display for ReplayReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "log: {}", self.log.display())?;
        match &self.damage {
            Some(damage) => writeln!(
                f,
                "log TRUNCATED or damaged ({damage}); recovered {} evaluations ({} applied, in {} complete iterations) of a budget of {}",
                self.evaluations_read, self.evaluations_applied, self.iterations, self.budget
            )?,
            None if !self.complete => writeln!(
                f,
                "log ends early (run stopped): {} evaluations in {} iterations of a budget of {}",
                self.evaluations_applied, self.iterations, self.budget
            )?,
            None => writeln!(
                f,
                "log complete: {} evaluations in {} iterations",
                self.evaluations_applied, self.iterations
            )?,
        }
        writeln!(
            f,
            "rebuilt archive: {} filled cells; files in {}",
            self.filled,
            self.out.display()
        )?;
        for check in &self.files {
            let text = match &check.verdict {
                Verdict::Identical => "identical to the run's (byte for byte)".to_owned(),
                Verdict::Prefix { rows } => {
                    format!("first {rows} rows identical to the run's (byte for byte)")
                }
                Verdict::Differs {
                    at,
                    rebuilt,
                    original,
                } => format!(
                    "DIFFERS from the run's at byte {at} (rebuilt {rebuilt} bytes, run {original} bytes)"
                ),
                Verdict::NoOriginal => "no run file beside the log to compare".to_owned(),
                Verdict::NotCompared(why) => format!("not compared: {why}"),
            };
            writeln!(f, "  {:<20} {text}", check.file)?;
        }
        for cell in &self.cells {
            let Some(status) = cell.status else {
                writeln!(
                    f,
                    "  cell {:>6}: empty in the rebuilt archive, nothing to re-run -> FAILED",
                    cell.cell
                )?;
                continue;
            };
            writeln!(
                f,
                "  cell {:>6} (evaluation {}): re-run {status:?}, landed in {}, descriptor {} -> {}",
                cell.cell,
                cell.evaluation_id,
                cell.landed.map_or("no cell".to_owned(), |c| c.to_string()),
                if cell.same_descriptor {
                    "bit-identical"
                } else {
                    "DIFFERENT"
                },
                if cell.passed() { "ok" } else { "FAILED" }
            )?;
        }
        write!(
            f,
            "verdict: {}",
            if !self.passed() {
                "FAILED"
            } else if !self.compared_anything() {
                "rebuilt, but nothing to compare it with"
            } else if self.complete {
                "replay reproduces the run"
            } else {
                "replay reproduces the run up to where the log stops"
            }
        )
    }
}

/// The default output folder: `replay/` beside the log.
pub fn default_out(log: &Path) -> PathBuf {
    log.parent()
        .map_or_else(|| PathBuf::from("replay"), |p| p.join("replay"))
}

/// Rebuilds the plain results from the log at `log`, writes them to the output folder,
/// compares them with the run's own files beside the log and re-runs the asked elites.
pub fn replay(log: &Path, options: &ReplayOptions) -> Result<ReplayReport, ReplayError> {
    let mut rebuild: Option<Rebuild> = None;
    let mut pending = Pending::default();
    let end = stream_log_file(log, |message| {
        let Some(state) = rebuild.as_mut() else {
            return match message {
                LogMessage::Spec(spec) => {
                    rebuild = Some(Rebuild::new(spec)?);
                    Ok(())
                }
                _ => Err(inconsistent(
                    "the start of the log",
                    "a message comes before the experiment spec",
                )),
            };
        };
        match message {
            LogMessage::Spec(_) => {}
            LogMessage::Evaluation(e) => {
                state.evaluations_read += 1;
                pending.evaluations.push(e);
            }
            LogMessage::Policy(p) => {
                pending.policies.insert(p.evaluation_id, p);
            }
            LogMessage::Refit(r) => {
                state.refits.insert(r.r#loop, (r.test_loss, r.epochs));
            }
            LogMessage::Iteration(metrics) => {
                state.apply(&metrics, &pending)?;
                pending = Pending::default();
            }
        }
        Ok(())
    })?;
    let Some(Rebuild {
        spec_record,
        spec,
        archive,
        elite_ids,
        records,
        evaluations_read,
        next_id,
        ..
    }) = rebuild
    else {
        return Err(LogError::NotPomsLog(match &end.damage {
            Some(damage) => format!("no experiment spec could be read ({damage})"),
            None => "it has no /spec message".to_owned(),
        })
        .into());
    };
    let complete = end.damage.is_none() && next_id == spec.evals;

    let out = options.out.clone().unwrap_or_else(|| default_out(log));
    let run_dir = log.parent().unwrap_or(Path::new(".")).to_owned();
    std::fs::create_dir_all(&out).map_err(io(&out))?;
    if same_dir(&out, &run_dir) {
        return Err(ReplayError::OutIsRunDir(out));
    }
    let spec_path = out.join("spec.toml");
    std::fs::write(&spec_path, &spec_record.spec_toml).map_err(io(&spec_path))?;
    let coverage_path = out.join("coverage.csv");
    let mut coverage = CoverageCsv::create(&coverage_path).map_err(io(&coverage_path))?;
    for record in &records {
        coverage.write(record).map_err(io(&coverage_path))?;
    }
    drop(coverage);
    let files = ArchiveFiles::in_dir(&out);
    write_archive(&archive, &files).map_err(io(&files.csv))?;

    let mut checks = vec![
        FileCheck {
            file: "spec.toml",
            verdict: compare(&spec_path, &run_dir.join("spec.toml"), false)?,
        },
        FileCheck {
            file: "coverage.csv",
            verdict: compare(&coverage_path, &run_dir.join("coverage.csv"), !complete)?,
        },
    ];
    let originals = ArchiveFiles::in_dir(&run_dir);
    for (file, rebuilt, original) in [
        ("archive.csv", &files.csv, &originals.csv),
        ("archive_params.f32", &files.params, &originals.params),
    ] {
        let verdict = if complete {
            compare(rebuilt, original, false)?
        } else {
            Verdict::NotCompared("the log stops before the end of the run")
        };
        checks.push(FileCheck { file, verdict });
    }

    let cells = verify_cells(&archive, &elite_ids, &spec, options);
    Ok(ReplayReport {
        log: log.to_owned(),
        out,
        budget: spec.evals,
        evaluations_read,
        evaluations_applied: next_id,
        iterations: records.len() as u64,
        filled: archive.filled_count(),
        damage: end.damage,
        complete,
        files: checks,
        cells,
    })
}

/// The messages of the iteration being read, applied when its metrics arrive.
#[derive(Default)]
struct Pending {
    evaluations: Vec<v1::EvaluationRecord>,
    policies: HashMap<u64, v1::PolicyRecord>,
}

/// The archive and coverage curve rebuilt so far.
struct Rebuild {
    spec_record: v1::ExperimentSpecRecord,
    spec: ExperimentSpec,
    param_count: usize,
    archive: GridArchive,
    /// The evaluation that put each cell's elite there.
    elite_ids: HashMap<usize, u64>,
    /// Refits by the loop they opened: (test loss, epochs).
    refits: HashMap<u64, (f64, u64)>,
    records: Vec<IterationRecord>,
    evaluations_read: u64,
    next_id: u64,
    previous_loop: Option<u64>,
}

impl Rebuild {
    fn new(spec_record: v1::ExperimentSpecRecord) -> Result<Self, ReplayError> {
        let spec: ExperimentSpec = toml::from_str(&spec_record.spec_toml)
            .map_err(|e| inconsistent("the spec", format!("spec_toml does not parse: {e}")))?;
        let env = spec.env.spec();
        Ok(Self {
            param_count: env.param_count(),
            archive: GridArchive::new(env.grid),
            spec_record,
            spec,
            elite_ids: HashMap::new(),
            refits: HashMap::new(),
            records: Vec::new(),
            evaluations_read: 0,
            next_id: 0,
            previous_loop: None,
        })
    }

    /// Applies one complete iteration: its evaluations in order, then checks its metrics.
    fn apply(
        &mut self,
        metrics: &v1::IterationMetrics,
        pending: &Pending,
    ) -> Result<(), ReplayError> {
        let at = format!("iteration {}", metrics.iteration);
        if pending.evaluations.is_empty() {
            return Err(inconsistent(at, "no evaluations logged for it"));
        }
        let (mut new_cells, mut replaced, mut failed, mut parameter, mut latent) = (0, 0, 0, 0, 0);
        for e in &pending.evaluations {
            let at = format!("evaluation {}", e.evaluation_id);
            if e.iteration != metrics.iteration {
                return Err(inconsistent(
                    at,
                    format!(
                        "logged for iteration {} among those of iteration {}",
                        e.iteration, metrics.iteration
                    ),
                ));
            }
            if e.evaluation_id != self.next_id {
                return Err(inconsistent(
                    at,
                    format!("expected evaluation {}", self.next_id),
                ));
            }
            self.next_id += 1;
            match v1::Origin::try_from(e.origin) {
                Ok(v1::Origin::ParameterSpace) => parameter += 1,
                Ok(v1::Origin::LatentSpace) => latent += 1,
                Ok(v1::Origin::Fresh) => {}
                _ => return Err(inconsistent(at, format!("unknown origin {}", e.origin))),
            }
            let outcome = v1::InsertionOutcome::try_from(e.outcome)
                .map_err(|_| inconsistent(&at, format!("unknown outcome {}", e.outcome)))?;
            if outcome == v1::InsertionOutcome::Failed {
                failed += 1;
                continue;
            }
            let cell = e
                .cell
                .and_then(|c| usize::try_from(c).ok())
                .ok_or_else(|| inconsistent(&at, "no cell for a successful evaluation"))?;
            if self.archive.cell_of(&e.descriptor) != Some(cell) {
                return Err(inconsistent(
                    at,
                    format!("descriptor is not in cell {cell}"),
                ));
            }
            let filled = self.archive.get(cell).is_some();
            match outcome {
                v1::InsertionOutcome::NewCell | v1::InsertionOutcome::Replaced => {
                    let is_new = outcome == v1::InsertionOutcome::NewCell;
                    if filled == is_new {
                        return Err(inconsistent(
                            at,
                            format!("{outcome:?} but cell {cell} filled: {filled}"),
                        ));
                    }
                    let policy = pending.policies.get(&e.evaluation_id).ok_or_else(|| {
                        inconsistent(&at, "inserted but its parameters are not logged")
                    })?;
                    let params = poms_proto::unpack_f32(&policy.params, self.param_count)
                        .map_err(|err| inconsistent(&at, format!("parameters: {err}")))?;
                    self.archive.place(
                        cell,
                        Elite {
                            params,
                            descriptor: e.descriptor.clone(),
                        },
                    );
                    self.elite_ids.insert(cell, e.evaluation_id);
                    if is_new {
                        new_cells += 1;
                    } else {
                        replaced += 1;
                    }
                }
                _ => {
                    if !filled {
                        return Err(inconsistent(at, format!("kept in empty cell {cell}")));
                    }
                }
            }
        }
        let opens_loop = self.previous_loop != Some(metrics.r#loop);
        self.previous_loop = Some(metrics.r#loop);
        let refit =
            self.refits
                .get(&metrics.r#loop)
                .filter(|_| opens_loop)
                .map(|&(test_loss, epochs)| RefitReport {
                    test_loss,
                    epochs,
                    detail: None,
                });
        let mutated = parameter + latent;
        let record = IterationRecord {
            evaluations: self.next_id,
            loop_index: metrics.r#loop,
            iteration: metrics.iteration,
            filled: self.archive.filled_count(),
            coverage: self.archive.coverage(),
            new_cells,
            replaced,
            failed,
            parameter_space_share: (mutated > 0).then(|| parameter as f64 / mutated as f64),
            refit,
        };
        check_metrics(&record, metrics)?;
        self.records.push(record);
        Ok(())
    }
}

fn check_metrics(record: &IterationRecord, m: &v1::IterationMetrics) -> Result<(), ReplayError> {
    let same = record.evaluations == m.evaluations
        && record.filled as u64 == m.filled
        && record.coverage.to_bits() == m.coverage.to_bits()
        && record.new_cells as u64 == m.new_cells
        && record.replaced as u64 == m.replaced
        && record.failed as u64 == m.failed
        && record.parameter_space_share.map(f64::to_bits)
            == m.parameter_space_share.map(f64::to_bits)
        && record.refit.as_ref().map(|r| r.test_loss.to_bits())
            == m.refit_test_loss.map(f64::to_bits)
        && record.refit.as_ref().map(|r| r.epochs) == m.refit_epochs;
    if same {
        Ok(())
    } else {
        Err(inconsistent(
            format!("iteration {}", m.iteration),
            format!("its evaluations rebuild {record:?} but its metrics say {m:?}"),
        ))
    }
}

fn same_dir(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

/// Compares a rebuilt file with the run's; with `prefix`, a rebuilt file that is a prefix
/// of the run's ending on a line boundary passes as [`Verdict::Prefix`].
fn compare(rebuilt: &Path, original: &Path, prefix: bool) -> Result<Verdict, ReplayError> {
    let new = std::fs::read(rebuilt).map_err(io(rebuilt))?;
    let old = match std::fs::read(original) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Verdict::NoOriginal),
        Err(e) => return Err(io(original)(e)),
    };
    if new == old {
        return Ok(Verdict::Identical);
    }
    if prefix && old.starts_with(&new) && new.last().is_none_or(|b| *b == b'\n') {
        let lines = new.iter().filter(|b| **b == b'\n').count();
        return Ok(Verdict::Prefix {
            rows: lines.saturating_sub(1),
        });
    }
    let at = new
        .iter()
        .zip(&old)
        .position(|(a, b)| a != b)
        .unwrap_or(new.len().min(old.len()));
    Ok(Verdict::Differs {
        at: at as u64,
        rebuilt: new.len() as u64,
        original: old.len() as u64,
    })
}

/// The cells to re-run: the asked ones, then `verify_cells` spread evenly over the filled
/// cells in increasing order.
fn cells_to_verify(archive: &GridArchive, options: &ReplayOptions) -> Vec<usize> {
    let mut filled = archive.filled_cells().to_vec();
    filled.sort_unstable();
    let mut cells = options.cells.clone();
    let k = options.verify_cells.min(filled.len());
    for i in 0..k {
        let cell = filled[i * filled.len() / k];
        if !cells.contains(&cell) {
            cells.push(cell);
        }
    }
    cells
}

fn verify_cells(
    archive: &GridArchive,
    elite_ids: &HashMap<usize, u64>,
    spec: &ExperimentSpec,
    options: &ReplayOptions,
) -> Vec<CellCheck> {
    let cells = cells_to_verify(archive, options);
    let elites: Vec<(usize, &Elite)> = cells
        .iter()
        .filter_map(|c| archive.get(*c).map(|e| (*c, e)))
        .collect();
    let missing = cells
        .iter()
        .filter(|c| archive.get(**c).is_none())
        .map(|c| CellCheck {
            cell: *c,
            evaluation_id: u64::MAX,
            status: None,
            landed: None,
            same_descriptor: false,
        });
    let env = spec.env.spec();
    let batch: Vec<Vec<f32>> = elites.iter().map(|(_, e)| e.params.clone()).collect();
    let threads = if options.threads == 0 {
        std::thread::available_parallelism().map_or(1, usize::from)
    } else {
        options.threads
    };
    let results = poms_envs::evaluate_batch(&env, spec.task_seed, &batch, threads);
    elites
        .iter()
        .zip(results)
        .map(|((cell, elite), rerun)| CellCheck {
            cell: *cell,
            evaluation_id: elite_ids.get(cell).copied().unwrap_or(u64::MAX),
            status: Some(rerun.status),
            landed: (rerun.status == Status::Ok)
                .then(|| archive.cell_of(&rerun.descriptor))
                .flatten(),
            same_descriptor: rerun.descriptor.len() == elite.descriptor.len()
                && rerun
                    .descriptor
                    .iter()
                    .zip(&elite.descriptor)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
        })
        .chain(missing)
        .collect()
}

//! A run carried on to another budget: `run --resume DIR --evals N`, and a sweep asked for
//! more evaluations than the runs in its folder have, continue each run from its last
//! checkpoint instead of running it again from the start.
//!
//! Why the result is that of a run started with the new budget: the budget enters the
//! search only through the size of the last batch (`min(batch_size, remaining)`), and a
//! checkpoint is taken at a loop boundary strictly before the budget is reached, so every
//! iteration before it was a whole batch under any budget at or above its evaluations. The
//! state a checkpoint holds is then the state a run of the new budget has at that point.
//! This is why a finished run keeps its last checkpoint (and the snapshot of the refit that
//! followed it, so that refit is not trained again): for Bipedal-Kicker at 200,000
//! evaluations, 20 MB beside a log of 200–800 MB.

use std::path::{Path, PathBuf};

use poms_proto::v1;

use super::{
    ResultsError, SPEC_FILE, lock_dir, parse_spec, read_checkpoint, read_spec_text, remove_present,
};
use crate::checkpoint::{self, CheckpointError};
use crate::config::ExperimentSpec;
use crate::output::ArchiveFiles;

/// What [`set_budget`] changed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BudgetChange {
    /// The budget `spec.toml` had.
    pub from: u64,
    /// The budget it has now.
    pub to: u64,
    /// Whether the run had finished (its archive export, now removed, was written).
    pub finished: bool,
    /// Evaluations of the checkpoint the run goes on from (`None`: it had none, having
    /// stopped in its initial population, and starts over).
    pub checkpoint_at: Option<u64>,
}

/// Sets the budget (`evals`) of the run in `dir`, finished or interrupted, so that
/// [`super::Interrupted::load`] and [`super::resume_into`] carry it on to `evals` from its
/// last checkpoint. `None` when the budget already is `evals`. A finished run may only
/// grow (a smaller budget would throw its results away), and no run can go back below
/// its checkpoint.
///
/// Crash-safe: the archive export goes first (the folder is then an interrupted run of
/// its old budget, which resumes to the same files it had), `spec.toml` is replaced
/// atomically after it.
pub fn set_budget(dir: &Path, evals: u64) -> Result<Option<BudgetChange>, ResultsError> {
    let _lock = lock_dir(dir)?;
    let Some(plan) = plan(dir, evals)? else {
        return Ok(None);
    };
    let files = ArchiveFiles::in_dir(dir);
    remove_present([files.csv, files.params])?;
    checkpoint::write_atomically(dir, SPEC_FILE, plan.spec_text.as_bytes())?;
    Ok(Some(plan.change))
}

/// What [`set_budget`] would change in `dir`, or why it would refuse, found without
/// writing anything (nor taking the folder's lock): `sweep --status` says it before a
/// sweep acts.
pub fn check_budget(dir: &Path, evals: u64) -> Result<Option<BudgetChange>, ResultsError> {
    Ok(plan(dir, evals)?.map(|plan| plan.change))
}

/// A budget change found possible: what it changes, and the new `spec.toml`.
struct Plan {
    change: BudgetChange,
    spec_text: String,
}

/// The one judgement of [`set_budget`] and [`check_budget`]: `None` when the budget already
/// is `evals`, else the change, or why it is refused.
fn plan(dir: &Path, evals: u64) -> Result<Option<Plan>, ResultsError> {
    let (spec_path, text) = read_spec_text(dir)?;
    let spec = parse_spec(&spec_path, &text)?;
    if spec.evals == evals {
        return Ok(None);
    }
    let refuse = |problem: String| ResultsError::Spec {
        path: spec_path.clone(),
        problem,
    };
    let mut wanted = spec.clone();
    wanted.evals = evals;
    wanted.validate().map_err(|e| refuse(e.to_string()))?;
    let finished = ArchiveFiles::in_dir(dir).csv.exists();
    let checkpoint = match read_checkpoint(dir, &wanted) {
        Ok(checkpoint) => Some(checkpoint),
        Err(CheckpointError::Missing(_)) if !finished => None,
        Err(CheckpointError::Missing(_)) => return Err(ResultsError::NoCheckpoint(dir.to_owned())),
        Err(error) => return Err(error.into()),
    };
    if finished && evals < spec.evals {
        return Err(refuse(format!(
            "evals {evals} is below the {} the run finished with; a smaller budget would \
             throw its results away: start a new run in another folder",
            spec.evals
        )));
    }
    let spec_text = toml::to_string(&wanted).map_err(|e| refuse(e.to_string()))?;
    // The check `Interrupted::load` makes of the new spec: the checkpoint is this run's
    // and the new budget has not been passed.
    if let Some(checkpoint) = &checkpoint {
        check_same_run(&spec_path, &wanted, &spec_text, checkpoint)?;
    }
    Ok(Some(Plan {
        change: BudgetChange {
            from: spec.evals,
            to: evals,
            finished,
            checkpoint_at: checkpoint.as_ref().map(|c| c.evaluations),
        },
        spec_text,
    }))
}

/// The checkpoint in a folder was taken by a run of the folder's spec: the same text, or
/// the same spec but for a budget the checkpoint has not passed.
pub(super) fn check_same_run(
    spec_path: &Path,
    spec: &ExperimentSpec,
    spec_text: &str,
    checkpoint: &v1::Checkpoint,
) -> Result<(), ResultsError> {
    let refuse = |problem: String| {
        Err(ResultsError::Spec {
            path: PathBuf::from(spec_path),
            problem,
        })
    };
    if checkpoint.spec_toml == spec_text {
        return Ok(());
    }
    let Some(mut theirs) = toml::from_str::<ExperimentSpec>(&checkpoint.spec_toml).ok() else {
        return refuse("the checkpoint's own copy of the spec does not parse".into());
    };
    theirs.evals = spec.evals;
    if theirs != *spec {
        return refuse(
            "it was changed after the checkpoint was written (only evals may change); put \
             the original back or start a new run"
                .into(),
        );
    }
    if checkpoint.evaluations > spec.evals {
        return refuse(below_checkpoint(spec.evals, checkpoint.evaluations));
    }
    Ok(())
}

/// Why a budget of `evals` cannot continue a checkpoint taken at `at` evaluations.
fn below_checkpoint(evals: u64, at: u64) -> String {
    format!(
        "evals {evals} is below the {at} evaluations of the run's last checkpoint; a run \
         cannot be carried on to a budget it has passed"
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Algo;
    use crate::driver::Experiment;
    use crate::evaluator::LocalPool;
    use crate::log::{LOG_FILE, read_spec_record};
    use crate::results::{Interrupted, prepare_dir, resume_into, run_into};

    /// Init 100, batches of 50, loops of 3 iterations: checkpoints at 100, 250, 400, 550.
    fn spec(algo: Algo, evals: u64) -> ExperimentSpec {
        ExperimentSpec::tiny(algo, evals, 5, 3)
    }

    fn run(dir: &Path, spec: ExperimentSpec) {
        prepare_dir(dir, false).expect("prepared");
        let mut experiment = Experiment::new(spec).expect("valid");
        run_into(&mut experiment, &mut LocalPool::new(2), dir, &mut ()).expect("runs");
    }

    fn carry_on(dir: &Path) {
        let mut interrupted = Interrupted::load(dir).expect("loads");
        resume_into(&mut interrupted, &mut LocalPool::new(2), dir, &mut ()).expect("resumes");
    }

    fn file(dir: &Path, name: &str) -> Vec<u8> {
        std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
    }

    /// The problem of a refused change (a spec error).
    fn refusal(outcome: Result<Option<BudgetChange>, ResultsError>) -> String {
        match outcome {
            Err(ResultsError::Spec { problem, .. }) => problem,
            other => panic!("{other:?}"),
        }
    }

    const RESULTS: [&str; 4] = [
        "spec.toml",
        "coverage.csv",
        "archive.csv",
        "archive_params.f32",
    ];

    #[test]
    fn a_finished_run_carried_on_ends_as_a_run_started_with_the_larger_budget() {
        // PoMS refits between loops; DDE draws a random arm at every loop's start; 620 ends
        // on a short batch of 20, which the larger budget does not have.
        for algo in [Algo::Poms, Algo::Dde, Algo::MapeIso] {
            let temp = tempfile::tempdir().expect("temp dir");
            let (short, long) = (temp.path().join("short"), temp.path().join("long"));
            run(&short, spec(algo, 620));
            run(&long, spec(algo, 700));
            let change = set_budget(&short, 700).expect("budget set");
            assert_eq!(
                change,
                Some(BudgetChange {
                    from: 620,
                    to: 700,
                    finished: true,
                    checkpoint_at: Some(550),
                })
            );
            assert!(!ArchiveFiles::in_dir(&short).csv.exists());
            carry_on(&short);
            for name in RESULTS {
                assert!(file(&short, name) == file(&long, name), "{algo}: {name}");
            }
            let record = read_spec_record(&short.join(LOG_FILE)).expect("a spec record");
            assert_eq!(
                record.spec_toml.as_bytes(),
                file(&long, "spec.toml"),
                "{algo}: the log says the new budget"
            );
        }
    }

    #[test]
    fn an_interrupted_run_goes_on_to_a_new_budget_but_not_below_its_checkpoint() {
        let temp = tempfile::tempdir().expect("temp dir");
        let (dir, reference) = (temp.path().join("run"), temp.path().join("reference"));
        run(&dir, spec(Algo::Poms, 700));
        run(&reference, spec(Algo::Poms, 600));
        // Interrupted in its last loop: the export is not written yet.
        let files = ArchiveFiles::in_dir(&dir);
        remove_present([files.csv, files.params]).expect("removed");
        let problem = refusal(set_budget(&dir, 500));
        assert!(
            problem.contains("evals 500") && problem.contains("550"),
            "{problem}"
        );
        let change = set_budget(&dir, 600).expect("budget set");
        assert_eq!(change.map(|c| (c.finished, c.to)), Some((false, 600)));
        carry_on(&dir);
        for name in RESULTS {
            assert!(file(&dir, name) == file(&reference, name), "{name}");
        }
    }

    #[test]
    fn a_change_that_would_lose_results_is_refused_and_leaves_the_folder_as_it_was() {
        let temp = tempfile::tempdir().expect("temp dir");
        let dir = temp.path().join("run");
        run(&dir, spec(Algo::MapeIso, 620));
        let before: Vec<Vec<u8>> = RESULTS.iter().map(|name| file(&dir, name)).collect();
        assert_eq!(set_budget(&dir, 620).expect("the same budget"), None);
        let problem = refusal(set_budget(&dir, 600));
        assert!(
            problem.contains("evals 600") && problem.contains("620"),
            "{problem}"
        );
        let problem = refusal(set_budget(&dir, 0));
        assert!(problem.contains("evals"), "{problem}");
        checkpoint::remove(&dir).expect("removed");
        assert!(matches!(
            set_budget(&dir, 800),
            Err(ResultsError::NoCheckpoint(_))
        ));
        let after: Vec<Vec<u8>> = RESULTS.iter().map(|name| file(&dir, name)).collect();
        assert!(before == after, "the folder changed");
    }

    #[test]
    fn a_checkpoint_of_a_spec_that_differs_in_more_than_its_budget_is_refused() {
        let temp = tempfile::tempdir().expect("temp dir");
        let dir = temp.path().join("run");
        run(&dir, spec(Algo::MapeIso, 620));
        let files = ArchiveFiles::in_dir(&dir);
        remove_present([files.csv, files.params]).expect("removed");
        let mut other = spec(Algo::MapeIso, 620);
        other.sigma *= 2.0;
        std::fs::write(dir.join(SPEC_FILE), toml::to_string(&other).expect("toml")).expect("write");
        match Interrupted::load(&dir) {
            Err(ResultsError::Spec { problem, .. }) => {
                assert!(problem.contains("only evals may change"), "{problem}");
            }
            other => panic!("{other:?}"),
        }
    }
}

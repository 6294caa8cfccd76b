//! `keep`: a copy of a run folder small enough to commit, from which `report` makes the
//! same tables: its spec and result files, and its times taken out of the log into a
//! `timing.csv`. The log (~8.7 KB per Bipedal-Kicker evaluation, gigabytes for a long run)
//! and, unless asked for, the archive's parameters are left behind.
//!
//! The times come from the log, or from the run's own `timing.csv` when it was itself kept
//! that way; the file written holds only this run's lines. [`keep_tree`] keeps every run
//! under a folder (a sweep's `--out`), each at the same relative path under the
//! destination.

use std::path::{Path, PathBuf};

use super::ReportError;
use super::runs::{find_run_dirs, read_spec_fields};
use super::timing::{self, RunKey, RunTiming, TIMING_FILE, TIMING_HEADER};

/// The files a kept run holds when the run has them; `spec.toml` and `coverage.csv` it
/// must have.
pub const KEPT_FILES: [&str; 3] = ["spec.toml", "coverage.csv", "archive.csv"];

/// The archive's parameters (`PARAMS` × elites, little-endian f32): kept only when asked.
pub const PARAMS_FILE: &str = "archive_params.f32";

/// Choices of [`keep_run`].
#[derive(Debug, Clone, Copy, Default)]
pub struct KeepOptions {
    /// Also copy [`PARAMS_FILE`] (as large as the archive × the policy size).
    pub with_params: bool,
    /// Replace the kept files of a destination that already holds some.
    pub overwrite: bool,
}

/// What [`keep_run`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Kept {
    /// Every file written, in the order written.
    pub files: Vec<PathBuf>,
    /// Their bytes in all.
    pub bytes: u64,
    /// The run's times, when it had a log or a kept `timing.csv`.
    pub timing: Option<RunTiming>,
}

/// Copies the run in `run` to `dest` (created when missing) as [`KEPT_FILES`], its times as
/// [`TIMING_FILE`] and, with [`KeepOptions::with_params`], [`PARAMS_FILE`]. Refuses a run
/// another process is writing, a destination that is the run itself, and one that already
/// holds any of those files unless [`KeepOptions::overwrite`]; with it, a kept file the run
/// no longer gives (a `timing.csv`, say) is removed rather than left to disagree.
pub fn keep_run(run: &Path, dest: &Path, options: KeepOptions) -> Result<Kept, ReportError> {
    if !run.is_dir() {
        return Err(ReportError::NotADirectory(run.to_owned()));
    }
    let (env, algo, seed, _) = read_spec_fields(run)?;
    if crate::results::in_use(run) {
        return Err(ReportError::Keep {
            path: run.to_owned(),
            problem: "an experiment is still writing it (its .lock is held): keep it once it \
                      has stopped"
                .into(),
        });
    }
    if !run.join("coverage.csv").is_file() {
        return Err(ReportError::Keep {
            path: run.to_owned(),
            problem: "it has no coverage.csv: nothing was evaluated there yet".into(),
        });
    }
    let same_folder = match (run.canonicalize(), dest.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same_folder {
        return Err(ReportError::Keep {
            path: dest.to_owned(),
            problem: "it is the run's own folder: keep the run somewhere else".into(),
        });
    }
    let all_kept = KEPT_FILES.iter().chain([&TIMING_FILE, &PARAMS_FILE]);
    if !options.overwrite
        && let Some(existing) = all_kept.clone().find(|name| dest.join(name).exists())
    {
        return Err(ReportError::Keep {
            path: dest.to_owned(),
            problem: format!(
                "it already holds {existing}: pass --overwrite to replace what it keeps"
            ),
        });
    }
    let key = RunKey {
        env: &env,
        algo: &algo,
        seed,
    };
    let timing = timing::read_timing(run, key)?;
    std::fs::create_dir_all(dest).map_err(|e| ReportError::io(dest, e))?;

    let mut kept = Kept {
        files: Vec::new(),
        bytes: 0,
        timing: None,
    };
    let copy = |name: &str, kept: &mut Kept| -> Result<bool, ReportError> {
        let from = run.join(name);
        if !from.is_file() {
            return Ok(false);
        }
        let to = dest.join(name);
        kept.bytes += std::fs::copy(&from, &to).map_err(|e| ReportError::io(&from, e))?;
        kept.files.push(to);
        Ok(true)
    };
    let mut written = Vec::new();
    for name in KEPT_FILES {
        if copy(name, &mut kept)? {
            written.push(name);
        }
    }
    if options.with_params && copy(PARAMS_FILE, &mut kept)? {
        written.push(PARAMS_FILE);
    }
    if let Some(timing) = &timing {
        let mut text = format!("{TIMING_HEADER}\n");
        timing::write_timing_lines(&mut text, key, timing);
        let to = dest.join(TIMING_FILE);
        std::fs::write(&to, &text).map_err(|e| ReportError::io(&to, e))?;
        kept.bytes += text.len() as u64;
        kept.files.push(to);
        written.push(TIMING_FILE);
    }
    // Overwriting: what this run does not give any more must not stay beside what it does.
    for name in all_kept.filter(|name| !written.contains(name)) {
        let stale = dest.join(name);
        if stale.is_file() {
            std::fs::remove_file(&stale).map_err(|e| ReportError::io(&stale, e))?;
        }
    }
    kept.timing = timing;
    Ok(kept)
}

/// One run of [`keep_tree`]: its folder, where it was to go and what came of it.
#[derive(Debug)]
pub struct TreeKeep {
    /// The run's folder.
    pub run: PathBuf,
    /// Its kept copy's folder.
    pub dest: PathBuf,
    /// What [`keep_run`] wrote, or why it did not.
    pub outcome: Result<Kept, ReportError>,
}

/// Keeps every run under `root` (`root` itself when it is a run) at its path relative to
/// `root` under `dest`, each as [`keep_run`] does; one run refused (still running, say)
/// leaves the others kept. Copies already under `dest` (a `dest` inside `root`) are not
/// kept again. Errs only when `root` cannot be searched or holds no run.
pub fn keep_tree(
    root: &Path,
    dest: &Path,
    options: KeepOptions,
) -> Result<Vec<TreeKeep>, ReportError> {
    // Earlier copies exist only where `dest` already is, strictly inside `root`.
    let copies_inside = match (dest.canonicalize(), root.canonicalize()) {
        (Ok(dest), Ok(root)) if dest != root && dest.starts_with(&root) => Some(dest),
        _ => None,
    };
    let runs: Vec<PathBuf> = find_run_dirs(&[root.to_owned()])?
        .into_iter()
        .filter(|dir| match (&copies_inside, dir.canonicalize()) {
            (Some(copies), Ok(dir)) => !dir.starts_with(copies),
            _ => true,
        })
        .collect();
    if runs.is_empty() {
        return Err(ReportError::NoRuns(root.display().to_string()));
    }
    Ok(runs
        .into_iter()
        .map(|run| {
            // `dest.join("")` would end in a separator: the root run goes to `dest` itself.
            let to = match run.strip_prefix(root) {
                Ok(relative) if !relative.as_os_str().is_empty() => dest.join(relative),
                _ => dest.to_owned(),
            };
            let outcome = keep_run(&run, &to, options);
            TreeKeep {
                run,
                dest: to,
                outcome,
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Algo, ExperimentSpec};
    use crate::driver::Experiment;
    use crate::evaluator::LocalPool;
    use crate::report::{ReportOptions, build_report};

    const OVERWRITE: KeepOptions = KeepOptions {
        with_params: false,
        overwrite: true,
    };

    /// A tiny PoMS run (three refits) in `dir`, with its log.
    fn tiny_run(dir: &Path) {
        let spec = ExperimentSpec::tiny(Algo::Poms, 400, 1, 2);
        crate::results::prepare_dir(dir, false).expect("prepared");
        let mut experiment = Experiment::new(spec).expect("valid");
        crate::results::run_into(&mut experiment, &mut LocalPool::new(2), dir, &mut ())
            .expect("runs");
    }

    /// `report.md` without its first lines, which name the folders it read.
    fn report_body(root: &Path, out: &Path) -> String {
        build_report(&[root.to_owned()], out, &ReportOptions::default()).expect("report");
        let text = std::fs::read_to_string(out.join("report.md")).expect("report.md");
        text.lines()
            .filter(|line| !line.contains(&root.display().to_string()))
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn a_kept_run_reports_as_its_original_without_the_log() {
        let dir = tempfile::tempdir().expect("temp dir");
        let run = dir.path().join("live").join("run");
        tiny_run(&run);
        let dest = dir.path().join("kept").join("run");
        let kept = keep_run(&run, &dest, KeepOptions::default()).expect("kept");
        let names: Vec<String> = kept
            .files
            .iter()
            .filter_map(|f| Some(f.file_name()?.to_str()?.to_owned()))
            .collect();
        assert_eq!(
            names,
            ["spec.toml", "coverage.csv", "archive.csv", "timing.csv"]
        );
        let timing = kept.timing.as_ref().expect("timed from the log");
        assert_eq!(timing.refits.len(), 3);
        assert!(!dest.join(crate::log::LOG_FILE).exists());
        assert!(!dest.join(PARAMS_FILE).exists());
        for name in ["spec.toml", "coverage.csv", "archive.csv"] {
            assert_eq!(
                std::fs::read(run.join(name)).expect("original"),
                std::fs::read(dest.join(name)).expect("kept"),
                "{name}"
            );
        }
        // Same tables, timing rows included (to the microsecond the file keeps, which the
        // table's rounding hides): only the parameter table, which needs
        // archive_params.f32, is missing from the kept one.
        let live = report_body(&dir.path().join("live"), &dir.path().join("r1"));
        let from_kept = report_body(&dir.path().join("kept"), &dir.path().join("r2"));
        let timing_rows = |text: &str| -> Vec<String> {
            text.lines()
                .filter(|l| l.starts_with("| poms"))
                .map(str::to_owned)
                .collect()
        };
        // Coverage, timing and parameter rows from the live run; the first two kept.
        let (live_rows, kept_rows) = (timing_rows(&live), timing_rows(&from_kept));
        assert_eq!(live_rows.len(), 3, "{live}");
        assert_eq!(kept_rows, live_rows[..2], "{from_kept}");

        // Kept again from the kept folder (no log: its timing.csv), with the same times.
        let again = dir.path().join("again");
        let twice = keep_run(&dest, &again, KeepOptions::default()).expect("kept again");
        assert_eq!(
            std::fs::read_to_string(again.join(TIMING_FILE)).expect("timing"),
            std::fs::read_to_string(dest.join(TIMING_FILE)).expect("timing")
        );
        assert_eq!(twice.files.len(), 4);
    }

    #[test]
    fn keeping_refuses_a_full_destination_the_run_itself_and_a_folder_without_results() {
        let dir = tempfile::tempdir().expect("temp dir");
        let run = dir.path().join("run");
        tiny_run(&run);
        let dest = dir.path().join("kept");
        keep_run(&run, &dest, KeepOptions::default()).expect("kept");
        let refused = keep_run(&run, &dest, KeepOptions::default())
            .expect_err("already holds spec.toml")
            .to_string();
        assert!(refused.contains("already holds spec.toml"), "{refused}");
        assert!(refused.contains("--overwrite"), "{refused}");
        let itself = keep_run(&run, &run, OVERWRITE)
            .expect_err("the run's own folder")
            .to_string();
        assert!(itself.contains("the run's own folder"), "{itself}");

        // Overwriting with params adds them; a run that lost its times loses the stale file.
        let with_params = KeepOptions {
            with_params: true,
            overwrite: true,
        };
        keep_run(&run, &dest, with_params).expect("overwritten");
        assert!(dest.join(PARAMS_FILE).is_file());
        std::fs::remove_file(run.join(crate::log::LOG_FILE)).expect("log removed");
        let kept = keep_run(&run, &dest, with_params).expect("overwritten");
        assert_eq!(kept.timing, None);
        assert!(!dest.join(TIMING_FILE).exists());

        let empty = dir.path().join("empty");
        std::fs::create_dir_all(&empty).expect("dir");
        let no_spec = keep_run(&empty, &dir.path().join("x"), KeepOptions::default())
            .expect_err("no spec")
            .to_string();
        assert!(no_spec.contains("spec.toml"), "{no_spec}");
        std::fs::copy(run.join("spec.toml"), empty.join("spec.toml")).expect("spec");
        let no_results = keep_run(&empty, &dir.path().join("x"), KeepOptions::default())
            .expect_err("no coverage")
            .to_string();
        assert!(no_results.contains("no coverage.csv"), "{no_results}");
    }

    #[test]
    fn a_tree_of_runs_is_kept_at_the_same_paths_one_refusal_leaving_the_others() {
        let dir = tempfile::tempdir().expect("temp dir");
        let sweep = dir.path().join("sweep");
        tiny_run(&sweep.join("a"));
        tiny_run(&sweep.join("deeper").join("b"));
        tiny_run(&sweep.join("c"));
        let held = crate::results::lock_dir(&sweep.join("c")).expect("locked");
        let dest = dir.path().join("kept");
        let kept = keep_tree(&sweep, &dest, KeepOptions::default()).expect("searched");
        let outcomes: Vec<(PathBuf, bool)> = kept
            .iter()
            .map(|k| (k.dest.clone(), k.outcome.is_ok()))
            .collect();
        assert_eq!(
            outcomes,
            [
                (dest.join("a"), true),
                (dest.join("c"), false),
                (dest.join("deeper").join("b"), true),
            ]
        );
        assert!(dest.join("deeper/b/timing.csv").is_file());
        assert!(!dest.join("c").exists());
        drop(held);

        // A destination inside the tree: its copies are not kept again.
        let inside = sweep.join("kept");
        let kept = keep_tree(&sweep, &inside, KeepOptions::default()).expect("first");
        assert_eq!(kept.len(), 3);
        let again = keep_tree(&sweep, &inside, OVERWRITE).expect("again");
        assert_eq!(again.len(), 3, "{again:?}");
        assert!(again.iter().all(|k| k.outcome.is_ok()));

        // A single run is a tree of one, kept at the destination itself.
        let one = keep_tree(
            &sweep.join("a"),
            &dir.path().join("one"),
            KeepOptions::default(),
        )
        .expect("one run");
        assert_eq!(one.len(), 1);
        assert_eq!(one[0].dest, dir.path().join("one"));
        assert!(dir.path().join("one/spec.toml").is_file());
        let none = keep_tree(
            &dir.path().join("one/nowhere"),
            &dest,
            KeepOptions::default(),
        );
        assert!(none.is_err());
        // Kept into a folder above the tree: every run is kept, none taken for a copy.
        let above =
            keep_tree(&sweep.join("deeper"), dir.path(), KeepOptions::default()).expect("above");
        assert_eq!(above.len(), 1);
        assert!(above[0].outcome.is_ok(), "{above:?}");
        assert!(dir.path().join("b/spec.toml").is_file());
    }

    #[test]
    fn a_running_experiment_s_folder_is_not_kept() {
        let dir = tempfile::tempdir().expect("temp dir");
        let run = dir.path().join("run");
        tiny_run(&run);
        let _held = crate::results::lock_dir(&run).expect("locked");
        let refused = keep_run(&run, &dir.path().join("kept"), KeepOptions::default())
            .expect_err("in use")
            .to_string();
        assert!(refused.contains("still writing it"), "{refused}");
    }
}

//! `poms-master sweep`: a grid of experiments (algorithms × seeds on one env), run one after
//! the other in this process through the same code path as `run`, one folder each:
//! `OUT/ENV-ALGO-seedS/`; or, with `--master`, submitted all at once to a serving master
//! (see [`super::client::sweep_on_master`]), which skips specs it already finished.
//!
//! Resumable: a folder that already holds a finished run of the same spec (a
//! `coverage.csv` whose last row reaches the budget and an archive export that reads back
//! with as many elites as that row's `filled`) is skipped; a partial one (interrupted run)
//! is resumed from its last checkpoint when it has one of the same spec, and re-run from
//! scratch otherwise. A run of the same spec but another budget is carried to the sweep's
//! budget from its last checkpoint (a finished one only to a larger budget). A finished run
//! of any other spec stops the sweep rather than being overwritten. A folder whose lock
//! another process holds (a `run`, or a second sweep of the same grid) is left to it
//! untouched and the sweep goes on, so sweeps side by side share one grid. What a sweep
//! does with a folder is decided from the folder alone ([`decide`]), which is also what
//! `--status` prints (`super::sweep_status`).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use poms_envs::EnvKind;
use poms_master::config::{Algo, ExperimentSpec, PAPER_SIGMA};
use poms_master::cost::{default_memory_budget, parse_bytes};
use poms_master::report::runs::{Completeness, completeness};

use poms_master::log::LogOptions;
use poms_master::output::ArchiveFiles;
use poms_master::results::budget::{check_budget, set_budget};
use poms_master::results::{ResultsError, in_use, lock_dir, remove_run_files};

use super::run::{execute, resume};
use super::spec_args::ManifoldArgs;

/// Flags of `sweep`; the schedule flags mean what they mean for `run`.
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Environment: striker2d, bipedal-walker, bipedal-kicker, panda-striker.
    #[arg(long, default_value = "striker2d")]
    env: EnvKind,
    /// Algorithms, comma separated (e.g. mape-iso,ps-uniform).
    #[arg(long, value_delimiter = ',', required = true)]
    algos: Vec<Algo>,
    /// Seeds: an inclusive range `1..5` (= 1,2,3,4,5), a list `1,2,7`, or both (`1..3,7`).
    #[arg(long, default_value = "1..5", value_parser = parse_seeds)]
    seeds: Seeds,
    /// Total evaluation budget of every run, initial population included.
    #[arg(long, default_value_t = 1_000_000)]
    evals: u64,
    /// Folder of the sweep; each run goes to OUT/ENV-ALGO-seedS/ (not with --master).
    #[arg(long, required_unless_present = "master", conflicts_with = "master")]
    out: Option<PathBuf>,
    /// Run the grid on this serving master (`poms-master serve`) instead of in this
    /// process: every run is submitted at once, then followed to its end; the results stay
    /// in the master's --results folder.
    #[arg(long)]
    master: Option<String>,
    /// Shared bearer token of --master.
    #[arg(long, env = "POMS_TOKEN", hide_env_values = true, requires = "master")]
    token: Option<String>,
    /// PEM CA certificate to trust for a TLS --master.
    #[arg(long, requires = "master")]
    tls_ca: Option<PathBuf>,
    /// Cores each run may keep busy (0 = every core): its evaluator threads and the most
    /// its refits use; runs go one after the other.
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Size of the initial U(-1, 1) population.
    #[arg(long, default_value_t = 2000)]
    initial_population: u64,
    /// Iterations per loop (manifold methods refit between loops).
    #[arg(long, default_value_t = 100)]
    iterations_per_loop: u64,
    /// Evaluations per iteration.
    #[arg(long, default_value_t = 200)]
    batch_size: u64,
    /// Standard deviation of parameter-space mutation (mape-iso).
    #[arg(long, default_value_t = PAPER_SIGMA, allow_negative_numbers = true)]
    sigma: f64,
    // The manifold methods' flags, as for `run`: they go into the specs of the grid's
    // manifold methods (poms, poms-no-jacobian, poms-pca, dde) only, so the other
    // algorithms' runs stay those of a sweep without them.
    #[command(flatten)]
    manifold: ManifoldArgs,
    /// Print where each run of the grid stands (finished, running in another process,
    /// interrupted, not started) and what a sweep would do with it; run nothing.
    #[arg(long, conflicts_with = "master")]
    status: bool,
    /// Most memory one run may hold (e.g. 8GiB); with --master, the master's own
    /// --max-memory applies instead [default: half the machine's memory, or a container's
    /// memory limit if smaller].
    #[arg(long, env = "POMS_MAX_MEMORY", value_parser = parse_bytes, conflicts_with = "master")]
    max_memory: Option<u64>,
}

/// A list of seeds, in the order given, without repeats.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Seeds(pub Vec<u64>);

/// Parses `1..5` (inclusive), `1,2,7` and mixtures such as `1..3,7`.
pub fn parse_seeds(text: &str) -> Result<Seeds, String> {
    let mut seeds = Vec::new();
    for part in text.split(',').map(str::trim) {
        if part.is_empty() {
            return Err(format!("empty item in seed list `{text}`"));
        }
        let number = |s: &str| {
            s.trim()
                .parse::<u64>()
                .map_err(|e| format!("seed `{s}` in `{text}`: {e}"))
        };
        if let Some((low, high)) = part.split_once("..") {
            let (low, high) = (number(low)?, number(high.trim_start_matches('='))?);
            if low > high {
                return Err(format!(
                    "seed range `{part}` is empty (ranges are inclusive: 1..5)"
                ));
            }
            if high - low >= 100_000 {
                return Err(format!("seed range `{part}` is too long"));
            }
            seeds.extend(low..=high);
        } else {
            seeds.push(number(part)?);
        }
    }
    let mut unique = Vec::with_capacity(seeds.len());
    for s in seeds {
        if !unique.contains(&s) {
            unique.push(s);
        }
    }
    Ok(Seeds(unique))
}

/// What a sweep did with one run of its grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Outcome {
    Ran,
    Skipped,
    Rerun,
    Resumed,
}

/// How many runs a sweep ran, skipped and re-ran.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Tally {
    /// Runs started in an empty folder.
    pub ran: usize,
    /// Finished runs left as they were.
    pub skipped: usize,
    /// Partial runs re-run from scratch.
    pub rerun: usize,
    /// Partial runs resumed from their checkpoint.
    pub resumed: usize,
    /// Runs another process was running (their folder's lock held), left to it.
    pub busy: usize,
}

impl Tally {
    fn count(&mut self, outcome: Outcome) {
        match outcome {
            Outcome::Ran => self.ran += 1,
            Outcome::Skipped => self.skipped += 1,
            Outcome::Rerun => self.rerun += 1,
            Outcome::Resumed => self.resumed += 1,
        }
    }
}

impl SweepArgs {
    fn spec(&self, algo: Algo, seed: u64) -> ExperimentSpec {
        let mut spec = ExperimentSpec::paper(self.env, algo, self.evals, seed);
        spec.initial_population = self.initial_population;
        spec.iterations_per_loop = self.iterations_per_loop;
        spec.batch_size = self.batch_size;
        spec.sigma = self.sigma;
        if algo.uses_manifold() {
            self.manifold.apply(&mut spec.manifold);
        }
        spec
    }

    /// Every (algorithm, seed) spec, algorithm-major, each validated (and, run in this
    /// process, its memory estimate checked) before anything runs.
    fn plan(&self) -> anyhow::Result<Vec<ExperimentSpec>> {
        if self.manifold.any_given() && !self.algos.iter().any(|algo| algo.uses_manifold()) {
            bail!(
                "the manifold flags (--ae-schedule, --latent-spread, ...) change only poms, \
                 poms-no-jacobian, poms-pca and dde, and --algos has none of them"
            );
        }
        let mut plan = Vec::new();
        for &algo in &self.algos {
            for &seed in &self.seeds.0 {
                let spec = self.spec(algo, seed);
                spec.validate()?;
                if self.master.is_none() {
                    spec.check_cost(self.budget())
                        .with_context(|| format!("{}-{}-seed{seed}", spec.env, spec.algo))?;
                }
                plan.push(spec);
            }
        }
        Ok(plan)
    }

    /// Every run of [`SweepArgs::plan`] with its folder under `out`.
    pub(super) fn runs_in(&self, out: &Path) -> anyhow::Result<Vec<(ExperimentSpec, PathBuf)>> {
        Ok(self
            .plan()?
            .into_iter()
            .map(|spec| {
                let dir = out.join(format!("{}-{}-seed{}", spec.env, spec.algo, spec.seed));
                (spec, dir)
            })
            .collect())
    }

    /// The memory budget of one run in this process, bytes.
    fn budget(&self) -> u64 {
        self.max_memory.unwrap_or_else(default_memory_budget)
    }
}

pub fn sweep(args: SweepArgs) -> anyhow::Result<()> {
    let Some(out) = &args.out else {
        let master = args.master.clone().unwrap_or_default();
        let specs = args.plan()?;
        let connection =
            super::client::Connection::new(master.clone(), args.token.clone(), args.tls_ca.clone());
        let tally = super::client::sweep_on_master(&connection, &specs)?;
        println!(
            "sweep done on {master}: {} ({} submitted, {} already running, {} already done)",
            super::runs(specs.len()),
            tally.submitted,
            tally.joined,
            tally.skipped
        );
        return Ok(());
    };
    if args.status {
        return super::sweep_status::print_status(&args, out);
    }
    super::run::limit_refit_cores(args.threads);
    let tally = run_sweep(&args)?;
    println!(
        "sweep done: {} in {} ({} ran, {} skipped as complete, {} resumed, {} re-run from scratch, {} left to another process)",
        super::runs(tally.ran + tally.skipped + tally.rerun + tally.resumed + tally.busy),
        out.display(),
        tally.ran,
        tally.skipped,
        tally.resumed,
        tally.rerun,
        tally.busy
    );
    Ok(())
}

/// Runs every (algorithm, seed) of `args` that is not finished yet and that no other
/// process is running.
pub fn run_sweep(args: &SweepArgs) -> anyhow::Result<Tally> {
    let Some(out) = &args.out else {
        bail!("--out is required to run a sweep in this process");
    };
    let plan = args.runs_in(out)?;
    let total = plan.len();
    let mut tally = Tally::default();
    for (index, (spec, dir)) in plan.into_iter().enumerate() {
        let label = format!("[{}/{total}] {}", index + 1, dir.display());
        match sweep_one(args, spec, &dir, &label) {
            Ok(outcome) => tally.count(outcome),
            // Another sweep (or `run`) holds the folder: its run is left to it, whatever
            // state the folder is in, and this sweep goes on with the rest of its grid.
            Err(error) if held_elsewhere(&error) => {
                println!("{label}: in use by another process, left to it");
                tally.busy += 1;
            }
            Err(error) => return Err(error),
        }
    }
    Ok(tally)
}

/// What a sweep does with one run of its grid, decided from its folder alone (nothing
/// written): [`sweep_one`] acts on it, `sweep --status` prints it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum Decision {
    /// Another process holds the folder: left to it.
    Busy,
    /// A finished run of this spec: skipped.
    Skip {
        /// Its evaluations.
        evaluations: u64,
    },
    /// Nothing there yet: run.
    Run,
    /// Interrupted after a checkpoint of this spec: resumed from it.
    Resume {
        /// Why it is not complete.
        reason: String,
    },
    /// A run of this spec but another budget: its budget is set to the sweep's, then it is
    /// resumed from its checkpoint, or run from its start when it has none.
    CarryOn {
        /// Why it is not complete at the sweep's budget.
        reason: String,
        /// Whether it has a checkpoint to go on from.
        checkpointed: bool,
    },
    /// Interrupted before any checkpoint, damaged, or with a spec that does not read:
    /// cleared and run again.
    Rerun {
        /// Why it is not complete.
        reason: String,
    },
    /// Work the sweep must not throw away (a run of another spec, finished or
    /// checkpointed): the sweep stops, saying this.
    Refuse(String),
}

/// Decides what a sweep does with `dir` for `spec`.
pub(super) fn decide(dir: &Path, spec: &ExperimentSpec) -> Decision {
    // A folder another process is writing is in no state to be judged, let alone cleared.
    if in_use(dir) {
        return Decision::Busy;
    }
    let reason = match completeness(dir, spec.env, spec.evals) {
        Completeness::Missing => return Decision::Run,
        Completeness::Complete { evaluations } => match read_folder_spec(dir) {
            Some(theirs) if theirs == *spec => return Decision::Skip { evaluations },
            // Finished past the sweep's budget: judged below as every budget change is.
            Some(theirs) if same_but_budget(&theirs, spec) => {
                format!("finished at {evaluations} evaluations")
            }
            _ => return Decision::Refuse(finished_other_spec(dir)),
        },
        Completeness::Partial(reason) => reason,
    };
    let theirs = read_folder_spec(dir);
    let checkpointed = poms_master::checkpoint::path_in(dir).exists();
    // An archive export beside a curve that does not match it is a damaged finished run:
    // it is run again rather than trusted.
    let damaged = ArchiveFiles::in_dir(dir).csv.exists();
    match theirs {
        Some(theirs) if theirs == *spec => {
            if checkpointed && !damaged {
                Decision::Resume { reason }
            } else {
                Decision::Rerun { reason }
            }
        }
        // Judged as `set_budget` will judge it when the sweep acts, so that a change it
        // would refuse (below the run's checkpoint, say) is refused here.
        Some(theirs) if same_but_budget(&theirs, spec) => match check_budget(dir, spec.evals) {
            Ok(change) => Decision::CarryOn {
                reason,
                checkpointed: change.map_or(checkpointed, |c| c.checkpoint_at.is_some()),
            },
            Err(error) => Decision::Refuse(cannot_carry_on(spec, &error)),
        },
        Some(_) if damaged => Decision::Refuse(finished_other_spec(dir)),
        // One stopped before its first checkpoint loses at most its initial population.
        Some(_) if checkpointed => Decision::Refuse(format!(
            "{} holds an interrupted run of a different spec, with a checkpoint; resume it \
             (`poms-master run --resume {}`), remove it, or choose another --out",
            dir.display(),
            dir.display()
        )),
        _ => Decision::Rerun { reason },
    }
}

/// Whether `theirs` is `spec` with another budget.
fn same_but_budget(theirs: &ExperimentSpec, spec: &ExperimentSpec) -> bool {
    let mut budget_aside = theirs.clone();
    budget_aside.evals = spec.evals;
    budget_aside == *spec
}

/// The error names the folder or its spec.toml.
fn cannot_carry_on(spec: &ExperimentSpec, error: &ResultsError) -> String {
    format!(
        "the run there cannot be carried on to {} evaluations: {error}",
        spec.evals
    )
}

fn finished_other_spec(dir: &Path) -> String {
    format!(
        "{} holds a finished run of a different spec; remove it or choose another --out",
        dir.display()
    )
}

/// Brings one run of the grid to its end, as [`decide`] says.
fn sweep_one(
    args: &SweepArgs,
    spec: ExperimentSpec,
    dir: &Path,
    label: &str,
) -> anyhow::Result<Outcome> {
    let (outcome, reason) = match decide(dir, &spec) {
        Decision::Busy => return Err(ResultsError::InUse(dir.to_owned()).into()),
        Decision::Refuse(why) => bail!(why),
        Decision::Skip { evaluations } => {
            println!("{label}: complete ({evaluations} evaluations), skipped");
            return Ok(Outcome::Skipped);
        }
        Decision::Run => {
            println!("{label}: running");
            (Outcome::Ran, None)
        }
        Decision::Resume { reason } => return resume_one(args, dir, label, &reason),
        Decision::CarryOn {
            reason,
            checkpointed,
        } => {
            carry_on(dir, &spec, label)?;
            if checkpointed {
                return resume_one(args, dir, label, &reason);
            }
            (Outcome::Rerun, Some(reason))
        }
        Decision::Rerun { reason } => (Outcome::Rerun, Some(reason)),
    };
    if let Some(reason) = reason {
        println!("{label}: partial run ({reason}), re-running from scratch");
        clear_run(dir)?;
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let done = execute(spec, dir, args.threads, LogOptions::default())
        .with_context(|| format!("running {}", dir.display()))?;
    println!(
        "{label}: done, {} evaluations in {:.1} s, coverage {:.2}%",
        done.evaluations,
        done.seconds,
        100.0 * done.coverage
    );
    Ok(outcome)
}

/// Resumes the interrupted run in `dir` from its checkpoint.
fn resume_one(args: &SweepArgs, dir: &Path, label: &str, reason: &str) -> anyhow::Result<Outcome> {
    println!("{label}: partial run ({reason}), resuming from its checkpoint");
    let done = resume(dir, args.threads, args.budget())
        .with_context(|| format!("resuming {}", dir.display()))?;
    println!(
        "{label}: done, {} evaluations ({} now) in {:.1} s, coverage {:.2}%",
        done.evaluations,
        done.ran,
        done.seconds,
        100.0 * done.coverage
    );
    Ok(Outcome::Resumed)
}

/// Whether `error` says that another process holds a results folder's lock.
fn held_elsewhere(error: &anyhow::Error) -> bool {
    error
        .chain()
        .any(|cause| matches!(cause.downcast_ref(), Some(ResultsError::InUse(_))))
}

/// Sets the budget of the run in `dir` (of the sweep's spec but for its budget) to the
/// sweep's, so that it is resumed rather than run again (see
/// [`poms_master::results::budget`]); a finished run that cannot be carried on stops the
/// sweep rather than being overwritten.
fn carry_on(dir: &Path, spec: &ExperimentSpec, label: &str) -> anyhow::Result<()> {
    let change = set_budget(dir, spec.evals).with_context(|| {
        format!(
            "carrying the run in {} on to {} evaluations",
            dir.display(),
            spec.evals
        )
    })?;
    if let Some(change) = change {
        println!(
            "{label}: {} at {} evaluations, carried on to {} from {}",
            if change.finished {
                "finished"
            } else {
                "stopped"
            },
            change.from,
            change.to,
            change.checkpoint_at.map_or_else(
                || "its start".to_owned(),
                |at| format!("its checkpoint at {at}")
            )
        );
    }
    Ok(())
}

/// `dir/spec.toml`, if it reads as a spec.
pub(super) fn read_folder_spec(dir: &Path) -> Option<ExperimentSpec> {
    std::fs::read_to_string(dir.join("spec.toml"))
        .ok()
        .and_then(|text| toml::from_str::<ExperimentSpec>(&text).ok())
}

/// Removes the files of a partial run so that nothing stale survives the re-run, under
/// the folder's lock: never the files of a run another process has just started there.
fn clear_run(dir: &Path) -> anyhow::Result<()> {
    let _lock = lock_dir(dir)?;
    remove_run_files(dir).with_context(|| format!("clearing {}", dir.display()))
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;
    use poms_master::config::{LatentSpread, ManifoldConfig, TrainSchedule};

    #[derive(Debug, Parser)]
    struct Wrapper {
        #[command(flatten)]
        sweep: SweepArgs,
    }

    /// A 2D-Striker sweep of small runs (100 initial policies, batches of 50) into `out`,
    /// with `flags` added.
    fn small_sweep(out: &Path, flags: &[&str]) -> SweepArgs {
        let out = out.to_string_lossy().into_owned();
        let mut argv = vec![
            "sweep",
            "--env",
            "striker2d",
            "--initial-population",
            "100",
            "--batch-size",
            "50",
            "--out",
            &out,
        ];
        argv.extend_from_slice(flags);
        Wrapper::parse_from(argv).sweep
    }

    /// Every file of `dir` but the lock, with its bytes, by name.
    fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
        let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
            .expect("folder")
            .filter_map(Result::ok)
            .filter(|e| e.path().is_file() && e.file_name() != ".lock")
            .map(|e| {
                let bytes = std::fs::read(e.path()).expect("read");
                (e.file_name().to_string_lossy().into_owned(), bytes)
            })
            .collect();
        files.sort();
        files
    }

    #[test]
    fn seeds_parse_ranges_and_lists() {
        assert_eq!(parse_seeds("1..5"), Ok(Seeds(vec![1, 2, 3, 4, 5])));
        assert_eq!(parse_seeds("1,2,7"), Ok(Seeds(vec![1, 2, 7])));
        assert_eq!(parse_seeds("0..2, 7,1"), Ok(Seeds(vec![0, 1, 2, 7])));
        assert_eq!(parse_seeds("3"), Ok(Seeds(vec![3])));
        assert!(parse_seeds("5..1").is_err());
        assert!(parse_seeds("1,,2").is_err());
        assert!(parse_seeds("a..3").is_err());
    }

    #[test]
    fn sweep_skips_finished_runs_and_reruns_partial_ones() {
        let dir = tempfile::tempdir().expect("temp dir");
        let out = dir.path().join("sweep");
        let args = || {
            small_sweep(
                &out,
                &[
                    "--algos",
                    "mape-iso,ps-uniform",
                    "--seeds",
                    "1..2",
                    "--evals",
                    "300",
                    "--threads",
                    "2",
                ],
            )
        };
        let first = run_sweep(&args()).expect("first sweep");
        assert_eq!(
            first,
            Tally {
                ran: 4,
                skipped: 0,
                rerun: 0,
                resumed: 0,
                busy: 0
            }
        );
        for name in [
            "striker2d-mape-iso-seed1",
            "striker2d-mape-iso-seed2",
            "striker2d-ps-uniform-seed1",
            "striker2d-ps-uniform-seed2",
        ] {
            assert!(out.join(name).join("archive.csv").is_file(), "{name}");
        }
        let coverage = out.join("striker2d-mape-iso-seed1").join("coverage.csv");
        let before = std::fs::read(&coverage).expect("coverage");

        let second = run_sweep(&args()).expect("second sweep");
        assert_eq!(
            second,
            Tally {
                ran: 0,
                skipped: 4,
                rerun: 0,
                resumed: 0,
                busy: 0
            }
        );
        assert_eq!(std::fs::read(&coverage).expect("coverage"), before);

        // An interrupted run (no archive export yet) is resumed from the checkpoint the
        // finished run kept, and to the same result.
        std::fs::remove_file(out.join("striker2d-mape-iso-seed1").join("archive.csv"))
            .expect("remove");
        let third = run_sweep(&args()).expect("third sweep");
        assert_eq!(
            third,
            Tally {
                ran: 0,
                skipped: 3,
                rerun: 0,
                resumed: 1,
                busy: 0
            }
        );
        assert_eq!(std::fs::read(&coverage).expect("coverage"), before);

        // A coverage curve cut short beside an archive export is a damaged run: run again.
        let other = out.join("striker2d-ps-uniform-seed2").join("coverage.csv");
        let text = std::fs::read_to_string(&other).expect("coverage");
        let cut: Vec<&str> = text.lines().take(2).collect();
        std::fs::write(&other, cut.join("\n") + "\n").expect("write");
        let fourth = run_sweep(&args()).expect("fourth sweep");
        assert_eq!(
            fourth,
            Tally {
                ran: 0,
                skipped: 3,
                rerun: 1,
                resumed: 0,
                busy: 0
            }
        );
    }

    #[test]
    fn an_interrupted_run_of_another_spec_with_a_checkpoint_stops_the_sweep_untouched() {
        let dir = tempfile::tempdir().expect("temp dir");
        let out = dir.path().join("sweep");
        let args = |sigma: &str| {
            small_sweep(
                &out,
                &[
                    "--algos", "mape-iso", "--seeds", "1", "--evals", "300", "--sigma", sigma,
                ],
            )
        };
        run_sweep(&args("0.1")).expect("first sweep");
        let run = out.join("striker2d-mape-iso-seed1");
        // Interrupted after its last checkpoint: no archive export.
        std::fs::remove_file(run.join("archive.csv")).expect("remove");
        let before = files(&run);
        assert!(before.iter().any(|(name, _)| name == "checkpoint.pb"));
        let error = run_sweep(&args("0.2")).expect_err("refused");
        assert!(
            format!("{error:#}").contains("interrupted run of a different spec"),
            "{error:#}"
        );
        assert!(files(&run) == before, "the folder changed");
        // Its own spec still resumes it.
        let resumed = run_sweep(&args("0.1")).expect("resumed");
        assert_eq!(resumed.resumed, 1);
    }

    #[test]
    fn a_folder_another_process_holds_is_left_to_it_and_the_sweep_goes_on() {
        let dir = tempfile::tempdir().expect("temp dir");
        let out = dir.path().join("sweep");
        let args = || {
            small_sweep(
                &out,
                &["--algos", "mape-iso", "--seeds", "1..2", "--evals", "300"],
            )
        };
        run_sweep(&args()).expect("first sweep");
        // Seed 1 looks like a run stopped before its first checkpoint, which a sweep
        // clears and runs again; seed 2 is gone.
        let held = out.join("striker2d-mape-iso-seed1");
        for file in ["archive.csv", "checkpoint.pb"] {
            std::fs::remove_file(held.join(file)).expect("remove");
        }
        std::fs::remove_dir_all(out.join("striker2d-mape-iso-seed2")).expect("remove");
        let before = files(&held);

        // While another process (here: this lock) runs in seed 1's folder, the sweep
        // leaves it byte for byte and still runs seed 2.
        let lock = lock_dir(&held).expect("lock");
        let tally = run_sweep(&args()).expect("sweep beside a held folder");
        assert_eq!(
            tally,
            Tally {
                ran: 1,
                busy: 1,
                ..Tally::default()
            }
        );
        assert!(files(&held) == before, "the held folder changed");
        assert!(
            out.join("striker2d-mape-iso-seed2")
                .join("archive.csv")
                .is_file()
        );

        // Once it is free, the sweep takes it up as it would have.
        drop(lock);
        let tally = run_sweep(&args()).expect("sweep after");
        assert_eq!(
            tally,
            Tally {
                skipped: 1,
                rerun: 1,
                ..Tally::default()
            }
        );
    }

    #[test]
    fn manifold_flags_go_to_the_manifold_methods_only() {
        let dir = tempfile::tempdir().expect("temp dir");
        let flags = [
            "--algos",
            "poms-no-jacobian,mape-iso,dde",
            "--seeds",
            "1",
            "--ae-schedule",
            "fast",
            "--latent-spread",
            "std",
        ];
        let runs = small_sweep(dir.path(), &flags)
            .runs_in(dir.path())
            .expect("plan");
        let by_algo = |algo: Algo| {
            let (spec, _) = runs
                .iter()
                .find(|(s, _)| s.algo == algo)
                .expect("in the grid");
            spec.manifold.clone()
        };
        for algo in [Algo::PomsNoJacobian, Algo::Dde] {
            let m = by_algo(algo);
            assert_eq!(
                (m.schedule, m.latent_spread),
                (TrainSchedule::Fast, LatentSpread::Std)
            );
        }
        assert_eq!(by_algo(Algo::MapeIso), ManifoldConfig::default());
        let error = small_sweep(
            dir.path(),
            &["--algos", "mape-iso,ps-uniform", "--ae-schedule", "fast"],
        )
        .runs_in(dir.path())
        .expect_err("no manifold method in the grid");
        assert!(error.to_string().contains("--algos has none"), "{error}");
    }

    #[test]
    fn each_state_of_a_folder_gets_its_decision() {
        let dir = tempfile::tempdir().expect("temp dir");
        let out = dir.path().join("sweep");
        let args = |evals: &str, sigma: &str| {
            // Loops of 2 iterations: checkpoints at 100 and 200 evaluations.
            let flags = [
                "--algos",
                "mape-iso",
                "--seeds",
                "1",
                "--iterations-per-loop",
                "2",
            ];
            small_sweep(
                &out,
                &[&flags[..], &["--evals", evals, "--sigma", sigma]].concat(),
            )
        };
        let decision = |evals: &str, sigma: &str| {
            let runs = args(evals, sigma).runs_in(&out).expect("plan");
            decide(&runs[0].1, &runs[0].0)
        };
        assert_eq!(decision("300", "0.1"), Decision::Run);
        run_sweep(&args("300", "0.1")).expect("sweep");
        let run = out.join("striker2d-mape-iso-seed1");
        let finished = files(&run);
        assert_eq!(decision("300", "0.1"), Decision::Skip { evaluations: 300 });
        assert!(matches!(
            decision("400", "0.1"),
            Decision::CarryOn {
                checkpointed: true,
                ..
            }
        ));
        assert!(matches!(
            decision("300", "0.2"),
            Decision::Refuse(why) if why.contains("finished run of a different spec")
        ));
        // A smaller budget would throw a finished run's results away.
        assert!(matches!(
            decision("250", "0.1"),
            Decision::Refuse(why) if why.contains("evals 250 is below the 300 the run finished with")
        ));
        // Deciding writes nothing (a sweep's --status is only this).
        assert!(files(&run) == finished, "deciding changed the folder");

        std::fs::remove_file(run.join("archive.csv")).expect("remove");
        assert!(matches!(decision("300", "0.1"), Decision::Resume { .. }));
        // Interrupted past the sweep's budget: down to it only from a checkpoint before it.
        assert!(matches!(
            decision("250", "0.1"),
            Decision::CarryOn {
                checkpointed: true,
                ..
            }
        ));
        assert!(matches!(
            decision("150", "0.1"),
            Decision::Refuse(why) if why.contains("below the 200 evaluations of the run's last checkpoint")
        ));
        assert!(matches!(
            decision("300", "0.2"),
            Decision::Refuse(why) if why.contains("interrupted run of a different spec")
        ));
        let lock = lock_dir(&run).expect("lock");
        assert_eq!(decision("300", "0.1"), Decision::Busy);
        drop(lock);
        std::fs::remove_file(run.join("checkpoint.pb")).expect("remove");
        assert!(matches!(decision("300", "0.1"), Decision::Rerun { .. }));
    }

    #[test]
    fn a_sweep_with_a_larger_budget_carries_finished_runs_on_and_never_deletes_one() {
        let dir = tempfile::tempdir().expect("temp dir");
        let args = |out: &Path, evals: &str| {
            small_sweep(
                out,
                &[
                    "--algos",
                    "mape-iso",
                    "--seeds",
                    "1..2",
                    "--evals",
                    evals,
                    "--iterations-per-loop",
                    "2",
                    "--threads",
                    "2",
                ],
            )
        };
        let (carried, fresh) = (dir.path().join("carried"), dir.path().join("fresh"));
        run_sweep(&args(&carried, "330")).expect("short sweep");
        let tally = run_sweep(&args(&carried, "500")).expect("carried on");
        assert_eq!(
            tally,
            Tally {
                ran: 0,
                skipped: 0,
                rerun: 0,
                resumed: 2,
                busy: 0
            }
        );
        run_sweep(&args(&fresh, "500")).expect("fresh sweep");
        for run in ["striker2d-mape-iso-seed1", "striker2d-mape-iso-seed2"] {
            for file in [
                "spec.toml",
                "coverage.csv",
                "archive.csv",
                "archive_params.f32",
            ] {
                let read = |root: &Path| std::fs::read(root.join(run).join(file)).expect(file);
                assert!(read(&carried) == read(&fresh), "{run}/{file}");
            }
        }

        // A finished run with no checkpoint to go on from stops the sweep, untouched.
        let seed1 = carried.join("striker2d-mape-iso-seed1");
        poms_master::checkpoint::remove(&seed1).expect("removed");
        let archive = std::fs::read(seed1.join("archive.csv")).expect("archive");
        let error = run_sweep(&args(&carried, "600")).expect_err("refused");
        assert!(format!("{error:#}").contains("no checkpoint"), "{error:#}");
        assert_eq!(
            std::fs::read(seed1.join("archive.csv")).expect("kept"),
            archive
        );
    }
}

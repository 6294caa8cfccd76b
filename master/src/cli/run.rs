//! `poms-master run`: one experiment, start to finish, in this process.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;
use poms_master::config::ExperimentSpec;
use poms_master::cost::{default_memory_budget, parse_bytes};
use poms_master::driver::Experiment;
use poms_master::evaluator::LocalPool;
use poms_master::log::LogOptions;
use poms_master::results;

use super::progress::Progress;
use super::spec_args::SpecArgs;

/// Flags of `run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    #[command(flatten)]
    spec: SpecArgs,
    /// Results folder [default: results/ENV-ALGO-seedSEED].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace the results already in --out.
    #[arg(long)]
    overwrite: bool,
    /// Cores the run may keep busy (0 = every core): its evaluator threads, and the most
    /// its autoencoder refits use (results do not depend on it).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Log the parameters of every evaluation in log.mcap, not only of inserted policies.
    #[arg(long)]
    log_all_params: bool,
    /// Continue the interrupted run in this results folder from its last checkpoint (its
    /// spec, log options and files are the folder's own; of the spec flags only --evals,
    /// which carries the run, finished or not, on to that budget).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["out", "overwrite", "log_all_params"])]
    resume: Option<PathBuf>,
    #[command(flatten)]
    memory: MemoryArgs,
}

/// The memory budget flag of `run`, `sweep` and `serve`.
#[derive(Debug, Clone, Args)]
pub struct MemoryArgs {
    /// Most memory one experiment may hold (e.g. 8GiB, 500MB); a spec whose estimate is
    /// over it is refused before anything starts [default: half the machine's memory, or
    /// a container's memory limit if smaller].
    #[arg(long, env = "POMS_MAX_MEMORY", value_parser = parse_bytes)]
    max_memory: Option<u64>,
}

impl MemoryArgs {
    /// The budget in bytes, the default filled in.
    pub fn budget(&self) -> u64 {
        self.max_memory.unwrap_or_else(default_memory_budget)
    }
}

/// Holds this process's refits to `threads` cores (0: every core, the default). Two runs
/// side by side with `--threads 1` each then keep one core each busy, instead of four
/// threads, two of them refit helpers that spin, sharing two cores.
pub fn limit_refit_cores(threads: usize) {
    if threads > 0 {
        poms_master::manifold::cores::set_refit_cores(threads);
    }
}

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    limit_refit_cores(args.threads);
    if let Some(dir) = &args.resume {
        if args.spec.any_given_but_evals() {
            anyhow::bail!(
                "--resume takes the spec from {}/spec.toml; drop the spec flags (all but \
                 --evals, which sets a new budget)",
                dir.display()
            );
        }
        if let Some(evals) = args.spec.evals()
            && let Some(change) = results::budget::set_budget(dir, evals)?
        {
            println!(
                "{}: budget {} -> {} evaluations{}",
                dir.display(),
                change.from,
                change.to,
                change
                    .checkpoint_at
                    .map(|at| format!(", going on from the checkpoint at {at}"))
                    .unwrap_or_default()
            );
        }
        let done = resume(dir, args.threads, args.memory.budget())?;
        report(&done, dir);
        return Ok(());
    }
    let spec = args.spec.spec()?;
    spec.validate()?;
    spec.check_cost(args.memory.budget())?;
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("results").join(format!("{}-{}-seed{}", spec.env, spec.algo, spec.seed))
    });
    results::prepare_dir(&out, args.overwrite)?;
    let log = LogOptions {
        all_params: args.log_all_params,
    };
    let done = execute(spec, &out, args.threads, log)?;
    report(&done, &out);
    Ok(())
}

fn report(done: &Finished, out: &Path) {
    println!(
        "done: {} evaluations in {:.1} s ({:.0}/s on {} thread{}), coverage {:.2}% ({} of {} cells), results in {}",
        done.evaluations,
        done.seconds,
        done.ran as f64 / done.seconds.max(1e-9),
        done.threads,
        if done.threads == 1 { "" } else { "s" },
        100.0 * done.coverage,
        done.filled,
        done.cells,
        out.display()
    );
}

/// What [`execute`] did.
#[derive(Debug, Clone)]
pub struct Finished {
    /// Evaluations done (in all, for a resumed run).
    pub evaluations: u64,
    /// Evaluations this process ran (fewer than `evaluations` for a resumed run).
    pub ran: u64,
    /// Wall-clock seconds of the search and the export.
    pub seconds: f64,
    /// Evaluator threads.
    pub threads: usize,
    /// Final coverage in `[0, 1]`.
    pub coverage: f64,
    /// Filled cells.
    pub filled: usize,
    /// Total cells.
    pub cells: usize,
}

/// Runs `spec` to completion into the prepared folder `out` on the in-process pool (the
/// one code path of `run` and `sweep`, through [`results::run_into`] like the service).
/// The archive export is written last, so a folder with it and a `coverage.csv` at the
/// budget holds a finished run.
pub fn execute(
    spec: ExperimentSpec,
    out: &Path,
    threads: usize,
    log: LogOptions,
) -> anyhow::Result<Finished> {
    let mut experiment = Experiment::new(spec.clone())?;
    let mut pool = LocalPool::new(threads);
    tracing::info!(
        env = %spec.env, algo = %spec.algo, evals = spec.evals, seed = spec.seed,
        threads = pool.threads(), out = %out.display(), "starting experiment"
    );
    let mut progress = Progress::new(spec.evals);
    experiment.watch_refits(progress.refit_watcher());
    let started = Instant::now();
    let outcome = results::run_into_with(&mut experiment, &mut pool, out, &mut progress, log);
    progress.finish();
    outcome?;
    Ok(finished(&experiment, 0, started, pool.threads()))
}

/// Continues the interrupted run in `dir` from its checkpoint on the in-process pool, once
/// its spec passed the checks a new run's does (`max_memory` bytes the budget).
pub fn resume(dir: &Path, threads: usize, max_memory: u64) -> anyhow::Result<Finished> {
    results::read_spec(dir)?.check_cost(max_memory)?;
    let mut interrupted = results::Interrupted::load(dir)?;
    let spec = interrupted.spec().clone();
    let done = interrupted.experiment.evaluations();
    let mut pool = LocalPool::new(threads);
    tracing::info!(
        env = %spec.env, algo = %spec.algo, evals = spec.evals, seed = spec.seed,
        from = done, threads = pool.threads(), out = %dir.display(), "resuming experiment"
    );
    if interrupted.starts_over() {
        println!(
            "resuming {}: it stopped before its first checkpoint, so it starts over (to the same result)",
            dir.display()
        );
    } else {
        println!(
            "resuming {} at {done} of {} evaluations (loop {})",
            dir.display(),
            spec.evals,
            interrupted.experiment.loop_index()
        );
    }
    let mut progress = Progress::starting_at(spec.evals, done);
    interrupted
        .experiment
        .watch_refits(progress.refit_watcher());
    let started = Instant::now();
    let outcome = results::resume_into(&mut interrupted, &mut pool, dir, &mut progress);
    progress.finish();
    outcome?;
    Ok(finished(
        &interrupted.experiment,
        done,
        started,
        pool.threads(),
    ))
}

fn finished(experiment: &Experiment, before: u64, started: Instant, threads: usize) -> Finished {
    let archive = experiment.archive();
    Finished {
        evaluations: experiment.evaluations(),
        ran: experiment.evaluations() - before,
        seconds: started.elapsed().as_secs_f64(),
        threads,
        coverage: archive.coverage(),
        filled: archive.filled_count(),
        cells: archive.cell_count(),
    }
}

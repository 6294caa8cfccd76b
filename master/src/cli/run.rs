//! `poms-master run`: one experiment, start to finish, in this process.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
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
    /// Evaluator threads (0 = one per core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Log the parameters of every evaluation in log.mcap, not only of inserted policies.
    #[arg(long)]
    log_all_params: bool,
}

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let spec = args.spec.spec();
    let mut experiment = Experiment::new(spec.clone())?;
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("results").join(format!("{}-{}-seed{}", spec.env, spec.algo, spec.seed))
    });
    results::prepare_dir(&out, args.overwrite)?;
    let mut pool = LocalPool::new(args.threads);
    tracing::info!(
        env = %spec.env, algo = %spec.algo, evals = spec.evals, seed = spec.seed,
        threads = pool.threads(), out = %out.display(), "starting experiment"
    );
    let mut progress = Progress::new(spec.evals);
    let started = Instant::now();
    let log = LogOptions {
        all_params: args.log_all_params,
    };
    let outcome = results::run_into_with(&mut experiment, &mut pool, &out, &mut progress, log);
    progress.finish();
    outcome?;
    let seconds = started.elapsed().as_secs_f64();
    let archive = experiment.archive();
    println!(
        "done: {} evaluations in {:.1} s ({:.0}/s on {} threads), coverage {:.2}% ({} of {} cells), results in {}",
        experiment.evaluations(),
        seconds,
        experiment.evaluations() as f64 / seconds.max(1e-9),
        pool.threads(),
        100.0 * archive.coverage(),
        archive.filled_count(),
        archive.cell_count(),
        out.display()
    );
    Ok(())
}

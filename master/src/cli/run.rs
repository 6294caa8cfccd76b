//! `poms-master run`: one experiment, start to finish, in this process.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use poms_envs::EnvKind;
use poms_master::archive::{GridArchive, Insertion};
use poms_master::config::{Algo, ExperimentSpec};
use poms_master::driver::{Experiment, IterationRecord, Observer, ObserverError};
use poms_master::evaluator::LocalPool;
use poms_master::operators::Candidate;
use poms_master::output::{ArchiveFiles, CoverageCsv, write_archive};

use super::progress::Progress;

/// Flags of `run`; the numbers default to the paper's schedule.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Environment: striker2d.
    #[arg(long, default_value = "striker2d")]
    env: EnvKind,
    /// Search algorithm: mape-iso, ps-uniform, ps-glorot.
    #[arg(long, default_value = "mape-iso")]
    algo: Algo,
    /// Total evaluation budget, initial population included (paper: 1,000,000).
    #[arg(long, default_value_t = 1_000_000)]
    evals: u64,
    /// Seed of the search's random streams.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Seed of the task instance (terrain, pushes); defaults to --seed.
    #[arg(long)]
    task_seed: Option<u64>,
    /// Results folder [default: results/ENV-ALGO-seedSEED].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace the results already in --out.
    #[arg(long)]
    overwrite: bool,
    /// Evaluator threads (0 = one per core).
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
    #[arg(long, default_value_t = 0.1, allow_negative_numbers = true)]
    sigma: f64,
}

impl RunArgs {
    fn spec(&self) -> ExperimentSpec {
        ExperimentSpec {
            env: self.env,
            algo: self.algo,
            seed: self.seed,
            task_seed: self.task_seed.unwrap_or(self.seed),
            evals: self.evals,
            initial_population: self.initial_population,
            iterations_per_loop: self.iterations_per_loop,
            batch_size: self.batch_size,
            sigma: self.sigma,
        }
    }
}

/// Forwards each iteration to every observer in turn.
struct Fanout<'a>(Vec<&'a mut dyn Observer>);

impl Observer for Fanout<'_> {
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

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let spec = args.spec();
    let mut experiment = Experiment::new(spec.clone())?;
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("results").join(format!("{}-{}-seed{}", spec.env, spec.algo, spec.seed))
    });
    prepare_out_dir(&out, args.overwrite)?;
    std::fs::write(out.join("spec.toml"), toml::to_string(&spec)?)
        .with_context(|| format!("writing {}", out.join("spec.toml").display()))?;

    let mut pool = LocalPool::new(args.threads);
    tracing::info!(
        env = %spec.env, algo = %spec.algo, evals = spec.evals, seed = spec.seed,
        threads = pool.threads(), out = %out.display(), "starting experiment"
    );
    let coverage_path = out.join("coverage.csv");
    let mut coverage = CoverageCsv::create(&coverage_path)
        .with_context(|| format!("creating {}", coverage_path.display()))?;
    let mut progress = Progress::new(spec.evals);
    let started = Instant::now();
    let outcome = experiment.run(
        &mut pool,
        &mut Fanout(vec![&mut coverage, &mut progress]),
    );
    progress.finish();
    outcome?;
    let seconds = started.elapsed().as_secs_f64();

    let files = ArchiveFiles::in_dir(&out);
    write_archive(experiment.archive(), &files)
        .with_context(|| format!("writing the archive to {}", out.display()))?;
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

/// Creates `out`, refusing to mix a new run into an old one unless told to.
fn prepare_out_dir(out: &Path, overwrite: bool) -> anyhow::Result<()> {
    let has_results = out.join("coverage.csv").exists() || out.join("spec.toml").exists();
    if has_results && !overwrite {
        bail!(
            "{} already holds a run; pass --overwrite to replace it or choose another --out",
            out.display()
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))
}

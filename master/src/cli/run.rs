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
    spec.validate()?;
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("results").join(format!("{}-{}-seed{}", spec.env, spec.algo, spec.seed))
    });
    prepare_out_dir(&out, args.overwrite)?;
    let done = execute(spec, &out, args.threads)?;
    println!(
        "done: {} evaluations in {:.1} s ({:.0}/s on {} threads), coverage {:.2}% ({} of {} cells), results in {}",
        done.evaluations,
        done.seconds,
        done.evaluations as f64 / done.seconds.max(1e-9),
        done.threads,
        100.0 * done.coverage,
        done.filled,
        done.cells,
        out.display()
    );
    Ok(())
}

/// What [`execute`] did.
#[derive(Debug, Clone)]
pub struct Finished {
    /// Evaluations done.
    pub evaluations: u64,
    /// Wall-clock seconds of the search (archive export excluded).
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

/// Runs `spec` to completion into the existing folder `out` (the one code path of `run`
/// and `sweep`): writes `spec.toml`, streams `coverage.csv`, then exports the archive.
/// The archive export is written last, so a folder with it and a `coverage.csv` at the
/// budget holds a finished run.
pub fn execute(spec: ExperimentSpec, out: &Path, threads: usize) -> anyhow::Result<Finished> {
    let mut experiment = Experiment::new(spec.clone())?;
    std::fs::write(out.join("spec.toml"), toml::to_string(&spec)?)
        .with_context(|| format!("writing {}", out.join("spec.toml").display()))?;

    let mut pool = LocalPool::new(threads);
    tracing::info!(
        env = %spec.env, algo = %spec.algo, evals = spec.evals, seed = spec.seed,
        threads = pool.threads(), out = %out.display(), "starting experiment"
    );
    let coverage_path = out.join("coverage.csv");
    let mut coverage = CoverageCsv::create(&coverage_path)
        .with_context(|| format!("creating {}", coverage_path.display()))?;
    let mut progress = Progress::new(spec.evals);
    let started = Instant::now();
    let outcome = experiment.run(&mut pool, &mut Fanout(vec![&mut coverage, &mut progress]));
    progress.finish();
    outcome?;
    let seconds = started.elapsed().as_secs_f64();

    let files = ArchiveFiles::in_dir(out);
    write_archive(experiment.archive(), &files)
        .with_context(|| format!("writing the archive to {}", out.display()))?;
    let archive = experiment.archive();
    Ok(Finished {
        evaluations: experiment.evaluations(),
        seconds,
        threads: pool.threads(),
        coverage: archive.coverage(),
        filled: archive.filled_count(),
        cells: archive.cell_count(),
    })
}

/// Creates `out`, refusing to mix a new run into an old one unless told to.
pub fn prepare_out_dir(out: &Path, overwrite: bool) -> anyhow::Result<()> {
    let has_results = out.join("coverage.csv").exists() || out.join("spec.toml").exists();
    if has_results && !overwrite {
        bail!(
            "{} already holds a run; pass --overwrite to replace it or choose another --out",
            out.display()
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))
}

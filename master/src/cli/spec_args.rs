//! The flags that describe an experiment, shared by `run` and `submit`.

use clap::Args;
use poms_envs::EnvKind;
use poms_master::config::{Algo, ExperimentSpec};

/// What to run; the numbers default to the paper's schedule.
#[derive(Debug, Clone, Args)]
pub struct SpecArgs {
    /// Environment: striker2d, bipedal-walker, bipedal-kicker, panda-striker.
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

impl SpecArgs {
    /// The spec these flags describe (validated later, by the one validator).
    pub fn spec(&self) -> ExperimentSpec {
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

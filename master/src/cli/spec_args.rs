//! The flags that describe an experiment, shared by `run` and `submit`; `sweep` shares the
//! manifold methods' ones ([`ManifoldArgs`]).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use poms_envs::EnvKind;
use poms_master::config::{
    Algo, ExperimentSpec, LatentCovariance, LatentSpread, ManifoldConfig, Mixing, MixingErrors,
    TrainSchedule, parse_name,
};
use poms_master::presets;

/// What to run. The spec starts from `--preset` or `--config` if given (else the paper's
/// schedule and manifold defaults); every flag given explicitly overrides it.
#[derive(Debug, Clone, Args)]
pub struct SpecArgs {
    /// Start from an embedded preset, e.g. striker2d-poms (files in deploy/experiments/).
    #[arg(long, conflicts_with = "config")]
    preset: Option<String>,
    /// Start from an experiment spec TOML file (same format as the presets and spec.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Environment: striker2d, bipedal-walker, bipedal-kicker, panda-striker [default: striker2d].
    #[arg(long)]
    env: Option<EnvKind>,
    /// Search algorithm: mape-iso, mape-isolinedd, dde, poms, poms-no-jacobian, poms-pca,
    /// ps-uniform, ps-glorot [default: mape-iso].
    #[arg(long)]
    algo: Option<Algo>,
    /// Total evaluation budget, initial population included [default: 1,000,000].
    #[arg(long)]
    evals: Option<u64>,
    /// Seed of the search's random streams [default: 0].
    #[arg(long)]
    seed: Option<u64>,
    /// Seed of the task instance (terrain, pushes) [default: --seed].
    #[arg(long)]
    task_seed: Option<u64>,
    /// Size of the initial U(-1, 1) population [default: 2000].
    #[arg(long)]
    initial_population: Option<u64>,
    /// Iterations per loop; manifold methods refit between loops [default: 100].
    #[arg(long)]
    iterations_per_loop: Option<u64>,
    /// Evaluations per iteration [default: 200].
    #[arg(long)]
    batch_size: Option<u64>,
    /// Standard deviation of mape-iso's parameter-space mutation [default: 0.1].
    #[arg(long, allow_negative_numbers = true)]
    sigma: Option<f64>,
    // The manifold methods' flags.
    #[command(flatten)]
    manifold: ManifoldArgs,
}

impl SpecArgs {
    /// The budget given with `--evals`, if any.
    pub fn evals(&self) -> Option<u64> {
        self.evals
    }

    /// Whether any flag describing the spec other than `--evals` was given.
    pub fn any_given_but_evals(&self) -> bool {
        self.preset.is_some()
            || self.config.is_some()
            || self.env.is_some()
            || self.algo.is_some()
            || self.seed.is_some()
            || self.task_seed.is_some()
            || self.initial_population.is_some()
            || self.iterations_per_loop.is_some()
            || self.batch_size.is_some()
            || self.sigma.is_some()
            || self.manifold.any_given()
    }

    /// The spec: the preset or config file (else the paper's schedule), then every flag
    /// given explicitly on top. Validated later, by the one validator.
    pub fn spec(&self) -> anyhow::Result<ExperimentSpec> {
        let mut spec = if let Some(name) = &self.preset {
            presets::load(name)?
        } else if let Some(path) = &self.config {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            presets::parse(&path.display().to_string(), &text)?
        } else {
            ExperimentSpec::paper(EnvKind::Striker2d, Algo::MapeIso, 1_000_000, 0)
        };
        if let Some(v) = self.env {
            spec.env = v;
        }
        if let Some(v) = self.algo {
            spec.algo = v;
        }
        if let Some(v) = self.evals {
            spec.evals = v;
        }
        if let Some(v) = self.seed {
            spec.seed = v;
            spec.task_seed = v;
        }
        if let Some(v) = self.task_seed {
            spec.task_seed = v;
        }
        if let Some(v) = self.initial_population {
            spec.initial_population = v;
        }
        if let Some(v) = self.iterations_per_loop {
            spec.iterations_per_loop = v;
        }
        if let Some(v) = self.batch_size {
            spec.batch_size = v;
        }
        if let Some(v) = self.sigma {
            spec.sigma = v;
        }
        self.manifold.apply(&mut spec.manifold);
        Ok(spec)
    }
}

/// The flags of the manifold methods (PoMS and its variants, DDE), shared by `run`,
/// `submit` and `sweep`.
#[derive(Debug, Clone, Args)]
pub struct ManifoldArgs {
    /// σ_Θ of the PoMS family: a variance in Σ_Z, a standard deviation in parameter space
    /// [default: the env's paper value].
    #[arg(long, allow_negative_numbers = true)]
    sigma_theta: Option<f64>,
    /// Latent covariance: paper (Σ_Z = Jᵀ σ_Θ J) or pinv (Σ_Z = σ_Θ (JᵀJ)⁻¹) [default: paper].
    #[arg(long)]
    latent_covariance: Option<LatentCovariance>,
    /// AE/PCA latent size [default: the env's paper value].
    #[arg(long)]
    latent_size: Option<usize>,
    /// AE hidden width [default: 100].
    #[arg(long)]
    hidden_size: Option<usize>,
    /// AE training schedule: paper, authors (the authors' code) or fast [default: paper].
    #[arg(long, value_parser = parse_name::<TrainSchedule>)]
    ae_schedule: Option<TrainSchedule>,
    /// AE Adam learning rate [default: the schedule's; paper 1e-5].
    #[arg(long)]
    ae_learning_rate: Option<f64>,
    /// AE epochs per refit, at most [default: the schedule's; paper 20,000].
    #[arg(long)]
    ae_max_epochs: Option<u64>,
    /// Region-based mixing's errors: rescored (paper) or at-insertion (authors' code)
    /// [default: rescored].
    #[arg(long, value_parser = parse_name::<MixingErrors>)]
    mixing_errors: Option<MixingErrors>,
    /// region or latent [default: poms, poms-pca region; poms-no-jacobian latent].
    #[arg(long, value_parser = parse_name::<Mixing>)]
    mixing: Option<Mixing>,
    /// PoMS-no-jacobian's latent spread: range (paper) or std (authors' code) [default: range].
    #[arg(long, value_parser = parse_name::<LatentSpread>)]
    latent_spread: Option<LatentSpread>,
}

impl ManifoldArgs {
    /// Whether any of these flags was given.
    pub fn any_given(&self) -> bool {
        self.sigma_theta.is_some()
            || self.latent_covariance.is_some()
            || self.latent_size.is_some()
            || self.hidden_size.is_some()
            || self.ae_schedule.is_some()
            || self.ae_learning_rate.is_some()
            || self.ae_max_epochs.is_some()
            || self.mixing_errors.is_some()
            || self.mixing.is_some()
            || self.latent_spread.is_some()
    }

    /// Sets every field of `m` whose flag was given.
    pub fn apply(&self, m: &mut ManifoldConfig) {
        if let Some(v) = self.sigma_theta {
            m.sigma_theta = Some(v);
        }
        if let Some(v) = self.latent_covariance {
            m.latent_covariance = v;
        }
        if let Some(v) = self.latent_size {
            m.latent_size = Some(v);
        }
        if let Some(v) = self.hidden_size {
            m.hidden_size = v;
        }
        if let Some(v) = self.ae_schedule {
            m.schedule = v;
        }
        if let Some(v) = self.ae_learning_rate {
            m.learning_rate = Some(v);
        }
        if let Some(v) = self.ae_max_epochs {
            m.max_epochs = Some(v);
        }
        if let Some(v) = self.mixing_errors {
            m.mixing_errors = v;
        }
        if let Some(v) = self.mixing {
            m.mixing = Some(v);
        }
        if let Some(v) = self.latent_spread {
            m.latent_spread = v;
        }
    }
}

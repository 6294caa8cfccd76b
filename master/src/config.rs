//! Experiment specs: what to run, validated into a typed form before anything starts.
//!
//! A spec is plain data (serde, TOML on disk) so that the same thing can come from command
//! line flags, a preset file or a gRPC client. [`ExperimentSpec::validate`] is the single
//! gate: every error names the offending field, and a spec that passed it cannot make the
//! driver fail on its numbers.

use std::fmt;
use std::str::FromStr;

use poms_envs::EnvKind;
use serde::{Deserialize, Serialize};

pub use crate::manifold::LatentCovariance;
use crate::manifold::train::TrainConfig;

/// The search algorithms (one operator each; see [`crate::operators`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Algo {
    /// MAP-Elites with isotropic Gaussian mutation in parameter space.
    #[serde(rename = "mape-iso")]
    MapeIso,
    /// Random search: fresh U(-1, 1) policies.
    #[serde(rename = "ps-uniform")]
    PsUniform,
    /// Random search: fresh Glorot-normal policies.
    #[serde(rename = "ps-glorot")]
    PsGlorot,
    /// Policy Manifold Search: AE latent mutation scaled by the decoder Jacobian, with
    /// region-based mixing.
    #[serde(rename = "poms")]
    Poms,
    /// PoMS ablation: latent noise from the spread of the archive's codes, no Jacobian.
    #[serde(rename = "poms-no-jacobian")]
    PomsNoJacobian,
    /// PoMS with PCA in place of the autoencoder.
    #[serde(rename = "poms-pca")]
    PomsPca,
    /// MAP-Elites with the Iso+LineDD (directional) variation.
    #[serde(rename = "mape-isolinedd")]
    MapeIsoLineDd,
    /// Data-driven encoding MAP-Elites (UCB1 over reconstruction crossover and direct operators).
    #[serde(rename = "dde")]
    Dde,
}

impl Algo {
    /// Every algorithm, in a stable order.
    pub const ALL: &'static [Algo] = &[
        Algo::MapeIso,
        Algo::MapeIsoLineDd,
        Algo::Dde,
        Algo::Poms,
        Algo::PomsNoJacobian,
        Algo::PomsPca,
        Algo::PsUniform,
        Algo::PsGlorot,
    ];

    /// The name used on the command line and in specs.
    pub fn name(self) -> &'static str {
        match self {
            Algo::MapeIso => "mape-iso",
            Algo::PsUniform => "ps-uniform",
            Algo::PsGlorot => "ps-glorot",
            Algo::Poms => "poms",
            Algo::PomsNoJacobian => "poms-no-jacobian",
            Algo::PomsPca => "poms-pca",
            Algo::MapeIsoLineDd => "mape-isolinedd",
            Algo::Dde => "dde",
        }
    }
}

impl fmt::Display for Algo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An algorithm name that is not one of [`Algo::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown algorithm `{given}`; expected one of: {known}")]
pub struct UnknownAlgo {
    /// What was asked for.
    pub given: String,
    /// The accepted names, comma separated.
    pub known: String,
}

impl FromStr for Algo {
    type Err = UnknownAlgo;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Algo::ALL
            .iter()
            .copied()
            .find(|a| a.name() == s)
            .ok_or_else(|| UnknownAlgo {
                given: s.to_owned(),
                known: Algo::ALL
                    .iter()
                    .map(|a| a.name())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }
}

/// Everything that determines an experiment's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentSpec {
    /// Environment to search.
    pub env: EnvKind,
    /// Search algorithm.
    pub algo: Algo,
    /// Seed of every random stream of the search.
    pub seed: u64,
    /// Seed of the task instance handed to every rollout (terrain, pushes); fixed for the
    /// whole experiment so that a policy's descriptor is a function of its parameters.
    pub task_seed: u64,
    /// Total evaluation budget, initial population included.
    pub evals: u64,
    /// Size of the initial U(-1, 1) population (paper: 2000).
    pub initial_population: u64,
    /// Iterations per loop; manifold methods refit between loops (paper: 100).
    pub iterations_per_loop: u64,
    /// Evaluations per iteration (paper: 200).
    pub batch_size: u64,
    /// Standard deviation of the isotropic parameter-space mutation θ + N(0, σ² I)
    /// (paper, MAPE-Iso: 0.1).
    pub sigma: f64,
    /// Manifold hyperparameters (poms, poms-no-jacobian, poms-pca, dde); absent in older
    /// specs, which then get the defaults.
    #[serde(default)]
    pub manifold: ManifoldConfig,
}

/// The paper's per-environment PoMS values (Appendix B): (hidden, latent, σ_Θ).
/// Adding an environment is one line here.
pub fn paper_manifold(env: EnvKind) -> (usize, usize, f64) {
    match env {
        EnvKind::Striker2d => (100, 50, 0.1),
        EnvKind::BipedalWalker => (100, 50, 0.1),
        EnvKind::BipedalKicker => (100, 100, 0.01),
        EnvKind::PandaStriker => (100, 50, 0.5),
    }
}

/// Hyperparameters of the learned manifold and of the latent mutation.
///
/// σ_Θ (`sigma_theta`) is used in two ways, as in the authors' code: as a **variance** in
/// the latent covariance (Σ_Z = Jᵀ (σ_Θ I) J for `paper`, σ_Θ (JᵀJ)⁻¹ for `pinv`), and as a
/// **standard deviation** in PoMS's parameter-space branch θ + N(0, σ_Θ² I).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ManifoldConfig {
    /// Hidden width of each AE side (paper: 100).
    pub hidden_size: usize,
    /// Latent size M of the AE or PCA; absent = the env's paper value.
    pub latent_size: Option<usize>,
    /// σ_Θ (variance in Σ_Z, standard deviation in parameter space); absent = the env's
    /// paper value.
    pub sigma_theta: Option<f64>,
    /// `paper` (Σ_Z = Jᵀ σ_Θ J) or `pinv` (Σ_Z = σ_Θ (JᵀJ)⁻¹).
    pub latent_covariance: LatentCovariance,
    /// Adam learning rate (paper: 1e-5).
    pub learning_rate: f64,
    /// Upper bound on epochs per refit (paper: 20,000).
    pub max_epochs: u64,
    /// Minibatch size (paper: 64).
    pub batch_size: usize,
    /// Early stopping: number of recent held-out losses a line is fitted to (paper: 100;
    /// default 20).
    pub stop_window: usize,
    /// Early stopping: stop once that slope is at or above this (0 = no longer falling).
    pub stop_slope: f64,
    /// Share of the archive held out for early stopping (paper: 0.3).
    pub test_share: f64,
}

impl Default for ManifoldConfig {
    /// The measured default schedule (see README "Manifold training"): lr 1e-3, at most 100
    /// epochs, early-stopping window 20 (the paper: lr 1e-5, ≤ 20,000 epochs, window 100).
    fn default() -> Self {
        Self {
            hidden_size: 100,
            latent_size: None,
            sigma_theta: None,
            latent_covariance: LatentCovariance::Paper,
            learning_rate: 1e-3,
            max_epochs: 100,
            batch_size: 64,
            stop_window: 20,
            stop_slope: 0.0,
            test_share: 0.3,
        }
    }
}

impl ManifoldConfig {
    /// The paper's schedule: lr 1e-5 for up to 20,000 epochs, window 100.
    pub fn paper_schedule() -> Self {
        Self {
            learning_rate: 1e-5,
            max_epochs: 20_000,
            stop_window: 100,
            ..Self::default()
        }
    }
}

/// A [`ManifoldConfig`] with the env's defaults filled in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ManifoldSettings {
    /// Hidden width.
    pub hidden_size: usize,
    /// Latent size.
    pub latent_size: usize,
    /// σ_Θ (see [`ManifoldConfig`]).
    pub sigma_theta: f64,
    /// Latent covariance mode.
    pub latent_covariance: LatentCovariance,
    /// Training schedule.
    pub train: TrainConfig,
}

impl ExperimentSpec {
    /// The paper's schedule for `env` and `algo` with the given budget and seed.
    pub fn paper(env: EnvKind, algo: Algo, evals: u64, seed: u64) -> Self {
        Self {
            env,
            algo,
            seed,
            task_seed: seed,
            evals,
            initial_population: 2000,
            iterations_per_loop: 100,
            batch_size: 200,
            sigma: 0.1,
            manifold: ManifoldConfig::default(),
        }
    }

    /// The manifold hyperparameters with the env's paper values for what is unset.
    pub fn manifold_settings(&self) -> ManifoldSettings {
        let (_, latent, sigma) = paper_manifold(self.env);
        let m = &self.manifold;
        ManifoldSettings {
            hidden_size: m.hidden_size,
            latent_size: m.latent_size.unwrap_or(latent),
            sigma_theta: m.sigma_theta.unwrap_or(sigma),
            latent_covariance: m.latent_covariance,
            train: TrainConfig {
                learning_rate: m.learning_rate,
                max_epochs: m.max_epochs,
                batch_size: m.batch_size,
                window: m.stop_window,
                stop_slope: m.stop_slope,
                test_share: m.test_share,
            },
        }
    }

    /// Checks every number; the error names the first field that is wrong.
    pub fn validate(&self) -> Result<(), SpecError> {
        positive("evals", self.evals)?;
        positive("initial_population", self.initial_population)?;
        positive("iterations_per_loop", self.iterations_per_loop)?;
        positive("batch_size", self.batch_size)?;
        if !(self.sigma.is_finite() && self.sigma > 0.0) {
            return Err(SpecError {
                field: "sigma",
                problem: format!("must be a finite number above 0 (got {})", self.sigma),
            });
        }
        self.validate_manifold()
    }

    fn validate_manifold(&self) -> Result<(), SpecError> {
        let m = &self.manifold;
        let settings = self.manifold_settings();
        let params = self.env.spec().param_count();
        positive("manifold.hidden_size", m.hidden_size as u64)?;
        positive("manifold.latent_size", settings.latent_size as u64)?;
        if settings.latent_size >= params {
            return Err(SpecError {
                field: "manifold.latent_size",
                problem: format!(
                    "must be below the policy's {params} parameters (got {})",
                    settings.latent_size
                ),
            });
        }
        finite_positive("manifold.sigma_theta", settings.sigma_theta)?;
        finite_positive("manifold.learning_rate", m.learning_rate)?;
        positive("manifold.max_epochs", m.max_epochs)?;
        positive("manifold.batch_size", m.batch_size as u64)?;
        if m.stop_window < 2 {
            return Err(SpecError {
                field: "manifold.stop_window",
                problem: format!("must be at least 2 to fit a slope (got {})", m.stop_window),
            });
        }
        if !m.stop_slope.is_finite() {
            return Err(SpecError {
                field: "manifold.stop_slope",
                problem: format!("must be finite (got {})", m.stop_slope),
            });
        }
        if !(m.test_share > 0.0 && m.test_share < 1.0) {
            return Err(SpecError {
                field: "manifold.test_share",
                problem: format!("must be strictly between 0 and 1 (got {})", m.test_share),
            });
        }
        Ok(())
    }
}

fn finite_positive(field: &'static str, value: f64) -> Result<(), SpecError> {
    if !(value.is_finite() && value > 0.0) {
        return Err(SpecError {
            field,
            problem: format!("must be a finite number above 0 (got {value})"),
        });
    }
    Ok(())
}

fn positive(field: &'static str, value: u64) -> Result<(), SpecError> {
    if value == 0 {
        return Err(SpecError {
            field,
            problem: "must be at least 1 (got 0)".to_owned(),
        });
    }
    Ok(())
}

/// A spec field with a value that cannot run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid `{field}`: {problem}")]
pub struct SpecError {
    /// The spec field (command-line flag: the same name with `-` for `_`).
    pub field: &'static str,
    /// What is wrong and what would be accepted.
    pub problem: String,
}

#[cfg(test)]
impl ExperimentSpec {
    /// A small 2D-Striker schedule (100 initial policies, batches of 50) with a tiny
    /// autoencoder, for unit tests of the driver and the operators.
    pub(crate) fn tiny(algo: Algo, evals: u64, seed: u64, iterations_per_loop: u64) -> Self {
        let mut spec = Self::paper(poms_envs::EnvKind::Striker2d, algo, evals, seed);
        spec.initial_population = 100;
        spec.batch_size = 50;
        spec.iterations_per_loop = iterations_per_loop;
        spec.manifold.hidden_size = 16;
        spec.manifold.latent_size = Some(4);
        spec.manifold.max_epochs = 5;
        spec.manifold.stop_window = 3;
        spec
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> ExperimentSpec {
        ExperimentSpec::paper(EnvKind::Striker2d, Algo::MapeIso, 1000, 1)
    }

    #[test]
    fn paper_spec_is_valid_and_round_trips_through_toml() {
        let spec = spec();
        spec.validate().expect("valid");
        let text = toml::to_string(&spec).expect("serializes");
        assert!(text.contains("algo = \"mape-iso\""), "{text}");
        assert!(text.contains("env = \"striker2d\""), "{text}");
        let back: ExperimentSpec = toml::from_str(&text).expect("parses");
        assert_eq!(back, spec);
    }

    #[test]
    fn errors_name_the_field() {
        let mut zero_budget = spec();
        zero_budget.evals = 0;
        assert_eq!(zero_budget.validate().expect_err("zero").field, "evals");
        for bad in [-0.1, 0.0, f64::NAN, f64::INFINITY] {
            let mut bad_sigma = spec();
            bad_sigma.sigma = bad;
            let err = bad_sigma.validate().expect_err("bad sigma");
            assert_eq!(err.field, "sigma");
            assert!(err.to_string().contains("sigma"));
        }
        let mut zero_batch = spec();
        zero_batch.batch_size = 0;
        assert_eq!(zero_batch.validate().expect_err("zero").field, "batch_size");
    }

    #[test]
    fn manifold_fields_are_validated_by_name_and_old_specs_parse() {
        let mut bad = spec();
        bad.manifold.latent_size = Some(0);
        assert_eq!(
            bad.validate().expect_err("zero").field,
            "manifold.latent_size"
        );
        bad.manifold.latent_size = Some(100_000);
        assert_eq!(
            bad.validate().expect_err("too big").field,
            "manifold.latent_size"
        );
        let mut bad = spec();
        bad.manifold.sigma_theta = Some(-1.0);
        assert_eq!(
            bad.validate().expect_err("neg").field,
            "manifold.sigma_theta"
        );
        let mut bad = spec();
        bad.manifold.test_share = 1.0;
        assert_eq!(
            bad.validate().expect_err("share").field,
            "manifold.test_share"
        );
        let mut bad = spec();
        bad.manifold.learning_rate = f64::NAN;
        assert_eq!(
            bad.validate().expect_err("lr").field,
            "manifold.learning_rate"
        );
        let old = "env = \"striker2d\"\nalgo = \"mape-iso\"\nseed = 1\ntask_seed = 1\nevals = 10\n\
                   initial_population = 5\niterations_per_loop = 2\nbatch_size = 5\nsigma = 0.1\n";
        let parsed: ExperimentSpec = toml::from_str(old).expect("old spec parses");
        assert_eq!(parsed.manifold, ManifoldConfig::default());
        let settings = parsed.manifold_settings();
        assert_eq!((settings.latent_size, settings.sigma_theta), (50, 0.1));
        let partial: ExperimentSpec =
            toml::from_str(&format!("{old}[manifold]\nlatent_covariance = \"pinv\"\n"))
                .expect("parses");
        assert_eq!(partial.manifold.latent_covariance, LatentCovariance::Pinv);
    }

    #[test]
    fn algo_names_round_trip_and_unknown_lists_the_choices() {
        for algo in Algo::ALL {
            assert_eq!(algo.name().parse::<Algo>(), Ok(*algo));
        }
        let err = "poms-magic".parse::<Algo>().expect_err("unknown");
        assert!(err.to_string().contains("mape-iso"));
    }
}

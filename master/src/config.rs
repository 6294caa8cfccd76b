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
use crate::manifold::train::{TrainConfig, TrainingSet};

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
    /// Data-driven encoding MAP-Elites (UCB over nine mixes of reconstruction crossover and
    /// two direct operators, moving-average values).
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

    /// Whether the algorithm learns a manifold (an autoencoder, or PoMS-PCA's PCA), so
    /// that the spec's `[manifold]` settings change what it does.
    pub fn uses_manifold(self) -> bool {
        matches!(
            self,
            Algo::Poms | Algo::PomsNoJacobian | Algo::PomsPca | Algo::Dde
        )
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

/// MAPE-Iso's mutation width in the paper (Appendix B), a standard deviation.
pub const PAPER_SIGMA: f64 = 0.1;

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
    /// (paper, MAPE-Iso: [`PAPER_SIGMA`]).
    pub sigma: f64,
    /// Manifold hyperparameters (poms, poms-no-jacobian, poms-pca, dde); absent in older
    /// specs, which then get the defaults.
    #[serde(default)]
    pub manifold: ManifoldConfig,
}

/// An [`ExperimentSpec`] as a file or a client may give it: every field optional.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct PartialSpec {
    env: Option<EnvKind>,
    algo: Option<Algo>,
    seed: Option<u64>,
    task_seed: Option<u64>,
    evals: Option<u64>,
    initial_population: Option<u64>,
    iterations_per_loop: Option<u64>,
    batch_size: Option<u64>,
    sigma: Option<f64>,
    /// `ManifoldConfig` fills its own missing fields (`#[serde(default)]`).
    manifold: Option<ManifoldConfig>,
}

impl PartialSpec {
    fn complete(self) -> ExperimentSpec {
        let env = self.env.unwrap_or(EnvKind::Striker2d);
        let algo = self.algo.unwrap_or(Algo::MapeIso);
        let mut spec = ExperimentSpec::defaults(env, algo);
        if let Some(seed) = self.seed {
            spec.seed = seed;
            spec.task_seed = seed;
        }
        spec.task_seed = self.task_seed.unwrap_or(spec.task_seed);
        spec.evals = self.evals.unwrap_or(spec.evals);
        spec.initial_population = self.initial_population.unwrap_or(spec.initial_population);
        spec.iterations_per_loop = self.iterations_per_loop.unwrap_or(spec.iterations_per_loop);
        spec.batch_size = self.batch_size.unwrap_or(spec.batch_size);
        spec.sigma = self.sigma.unwrap_or(spec.sigma);
        spec.manifold = self.manifold.unwrap_or(spec.manifold);
        spec
    }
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

/// How a refit trains the autoencoder: the paper's schedule, the authors' code's, or a short
/// one (docs/algorithms.md, "Manifold training": what each does and where the values come
/// from).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrainSchedule {
    /// The paper's text (Appendix A), the authors' code where the text is silent: Adam lr
    /// 1e-5, ≤ 20,000 epochs, batch 64; the oldest 30% of the training set held out at every
    /// refit; stop after epoch 101 once the slope of the last 100 held-out losses is ≥ 1e-5;
    /// trained on the archive's elites.
    #[default]
    Paper,
    /// As the authors' code runs it: as `paper`, but the first refit holds nothing out and
    /// runs the whole epoch budget, and the training set is one policy per ever-filled cell
    /// (the elite a cell had at the end of the loop that first filled it), never replaced.
    Authors,
    /// A short schedule: lr 1e-3, ≤ 100 epochs, a random 30% held out, stop once the slope of
    /// the last 20 held-out losses is ≥ 0; trained on the archive's elites.
    Fast,
}

/// Which reconstruction error decides a parent's branch in region-based mixing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MixingErrors {
    /// The paper's Algorithm 2: every parent's ‖θ − D(E(θ))‖² under the current model,
    /// against ε_recn, the mean of the same over the archive right after the refit.
    #[default]
    Rescored,
    /// The authors' code: an elite's ‖θ − D(E(θ))‖ (not squared) is stored when it is
    /// inserted, under the model of that moment (a latent child stores 0); ε_recn is the
    /// mean stored error at the start of each loop; at least one child goes each way.
    AtInsertion,
}

/// Whether a PoMS-family operator mixes parameter-space and latent-space children.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mixing {
    /// Region-based mixing on the reconstruction error (the paper's Algorithm 2).
    Region,
    /// Every parent is mutated in latent space (the authors' PoMS-no-jacobian).
    Latent,
}

/// The per-dimension spread that shapes PoMS-no-jacobian's latent noise.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LatentSpread {
    /// The paper's Appendix B: Σ_Z = diag(r_Z), r_Z the range of the training set's latent
    /// codes per dimension (the range is a variance).
    #[default]
    Range,
    /// The authors' code: z' ~ N(z, diag(s²)), s the standard deviation of the codes.
    Std,
}

/// Parses a kebab-case name of one of the spec's enums (for command-line flags).
pub fn parse_name<T: serde::de::DeserializeOwned>(s: &str) -> Result<T, String> {
    use serde::de::IntoDeserializer;
    T::deserialize(IntoDeserializer::<serde::de::value::Error>::into_deserializer(s))
        .map_err(|e| e.to_string())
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
    /// The AE training schedule; the fields below override its values one by one.
    pub schedule: TrainSchedule,
    /// Adam learning rate; absent = the schedule's (paper, authors: 1e-5; fast: 1e-3).
    pub learning_rate: Option<f64>,
    /// Upper bound on epochs per refit; absent = the schedule's (20,000; fast: 100).
    pub max_epochs: Option<u64>,
    /// Minibatch size (paper: 64).
    pub batch_size: usize,
    /// Early stopping: how many recent held-out losses a line is fitted to; absent = the
    /// schedule's (100; fast: 20).
    pub stop_window: Option<usize>,
    /// Early stopping: stop once that slope is at or above this; absent = the schedule's
    /// (1e-5; fast: 0, "no longer falling").
    pub stop_slope: Option<f64>,
    /// Share of the training set held out for early stopping (paper: 0.3).
    pub test_share: f64,
    /// Region-based mixing's reconstruction errors: `rescored` (paper) or `at-insertion`
    /// (authors' code).
    pub mixing_errors: MixingErrors,
    /// `region` or `latent`; absent = the algorithm's (poms, poms-pca: region;
    /// poms-no-jacobian: latent, as the authors ran it).
    pub mixing: Option<Mixing>,
    /// PoMS-no-jacobian's latent spread: `range` (paper) or `std` (authors' code).
    pub latent_spread: LatentSpread,
}

impl Default for ManifoldConfig {
    fn default() -> Self {
        Self {
            hidden_size: 100,
            latent_size: None,
            sigma_theta: None,
            latent_covariance: LatentCovariance::Paper,
            schedule: TrainSchedule::default(),
            learning_rate: None,
            max_epochs: None,
            batch_size: 64,
            stop_window: None,
            stop_slope: None,
            test_share: 0.3,
            mixing_errors: MixingErrors::default(),
            mixing: None,
            latent_spread: LatentSpread::default(),
        }
    }
}

impl TrainSchedule {
    /// The schedule's training values (`batch_size` and `test_share` come from the spec).
    pub fn train_config(self, batch_size: usize, test_share: f64) -> TrainConfig {
        match self {
            TrainSchedule::Paper => TrainConfig::paper(batch_size, test_share),
            TrainSchedule::Authors => TrainConfig::authors(batch_size, test_share),
            TrainSchedule::Fast => TrainConfig::fast(batch_size, test_share),
        }
    }

    /// What the AE trains on under this schedule.
    pub fn training_set(self) -> TrainingSet {
        match self {
            TrainSchedule::Authors => TrainingSet::FirstPerCell,
            TrainSchedule::Paper | TrainSchedule::Fast => TrainingSet::Archive,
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
    /// What the AE trains on.
    pub training_set: TrainingSet,
    /// Region-based mixing's reconstruction errors.
    pub mixing_errors: MixingErrors,
    /// Whether parents are mixed between the two spaces (the algorithm's default filled in).
    pub mixing: Mixing,
    /// PoMS-no-jacobian's latent spread.
    pub latent_spread: LatentSpread,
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
            sigma: PAPER_SIGMA,
            manifold: ManifoldConfig::default(),
        }
    }

    /// The spec a run gets when it names only `env` and `algo`: the paper's schedule,
    /// 1,000,000 evaluations, seed 0.
    pub fn defaults(env: EnvKind, algo: Algo) -> Self {
        Self::paper(env, algo, 1_000_000, 0)
    }

    /// Parses a spec from TOML in which any field may be left out (see
    /// [`ExperimentSpec::from_partial`]); unknown fields and bad values are refused with
    /// the parser's message, which names them.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        let given: PartialSpec = toml::from_str(text).map_err(|e| e.to_string())?;
        Ok(given.complete())
    }

    /// [`ExperimentSpec::from_toml`] of a TOML table: the fields `given` sets, the rest
    /// from [`ExperimentSpec::defaults`] for its env and algorithm (striker2d and mape-iso
    /// when unset); `task_seed` defaults to `seed`, and a `[manifold]` table's missing
    /// fields take their defaults.
    pub fn from_partial(given: toml::Table) -> Result<Self, String> {
        let given: PartialSpec = toml::Value::Table(given)
            .try_into()
            .map_err(|e| e.to_string())?;
        Ok(given.complete())
    }

    /// The manifold hyperparameters with the env's, the algorithm's and the schedule's
    /// values for what is unset.
    pub fn manifold_settings(&self) -> ManifoldSettings {
        let (_, latent, sigma) = paper_manifold(self.env);
        let m = &self.manifold;
        let mut train = m.schedule.train_config(m.batch_size, m.test_share);
        if let Some(v) = m.learning_rate {
            train.learning_rate = v;
        }
        if let Some(v) = m.max_epochs {
            train.max_epochs = v;
        }
        if let Some(v) = m.stop_window {
            train.window = v;
        }
        if let Some(v) = m.stop_slope {
            train.stop_slope = v;
        }
        let default_mixing = match self.algo {
            Algo::PomsNoJacobian => Mixing::Latent,
            _ => Mixing::Region,
        };
        ManifoldSettings {
            hidden_size: m.hidden_size,
            latent_size: m.latent_size.unwrap_or(latent),
            sigma_theta: m.sigma_theta.unwrap_or(sigma),
            latent_covariance: m.latent_covariance,
            train,
            training_set: m.schedule.training_set(),
            mixing_errors: m.mixing_errors,
            mixing: m.mixing.unwrap_or(default_mixing),
            latent_spread: m.latent_spread,
        }
    }

    /// Checks every number; the error names the first field that is wrong.
    ///
    /// Every size has an upper bound (see [`limits`]) so that a spec from a client cannot
    /// make the master allocate without end; what the sizes add up to in memory is checked
    /// against the master's budget by [`ExperimentSpec::check_cost`].
    pub fn validate(&self) -> Result<(), SpecError> {
        bounded("evals", self.evals, limits::MAX_EVALS)?;
        bounded(
            "initial_population",
            self.initial_population,
            limits::MAX_EVALS,
        )?;
        bounded(
            "iterations_per_loop",
            self.iterations_per_loop,
            limits::MAX_EVALS,
        )?;
        bounded("batch_size", self.batch_size, limits::MAX_BATCH_SIZE)?;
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
        bounded(
            "manifold.hidden_size",
            m.hidden_size as u64,
            limits::MAX_HIDDEN_SIZE as u64,
        )?;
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
        let train = settings.train;
        finite_positive("manifold.learning_rate", train.learning_rate)?;
        bounded("manifold.max_epochs", train.max_epochs, limits::MAX_EPOCHS)?;
        bounded(
            "manifold.batch_size",
            m.batch_size as u64,
            limits::MAX_TRAIN_BATCH_SIZE as u64,
        )?;
        if train.window < 2 {
            return Err(SpecError {
                field: "manifold.stop_window",
                problem: format!("must be at least 2 to fit a slope (got {})", train.window),
            });
        }
        bounded(
            "manifold.stop_window",
            train.window as u64,
            limits::MAX_STOP_WINDOW as u64,
        )?;
        if !train.stop_slope.is_finite() {
            return Err(SpecError {
                field: "manifold.stop_slope",
                problem: format!("must be finite (got {})", train.stop_slope),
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

/// Upper bounds on a spec's sizes, checked by [`ExperimentSpec::validate`].
///
/// Each is far above anything the paper or a research variation of it asks for, and low
/// enough that no single field can make the master allocate or loop without end; what the
/// sizes add up to in memory is a separate check against the master's budget
/// ([`ExperimentSpec::check_cost`]), since it depends on the machine.
pub mod limits {
    /// Evaluation budget (and the initial population and iterations per loop, which never
    /// exceed it in effect): 1,000× the paper's 1,000,000. The log numbers its messages
    /// with `u32` sequence numbers, one per evaluation, so 4.29 × 10⁹ is a hard ceiling
    /// anyway; 10⁹ also keeps `coverage.csv` and `log.mcap` within a disk.
    pub const MAX_EVALS: u64 = 1_000_000_000;
    /// Evaluations per iteration: 500× the paper's 200, and `serve`'s default
    /// `--max-batch-size`; a batch is held in memory several times over while in flight.
    pub const MAX_BATCH_SIZE: u64 = 100_000;
    /// Autoencoder hidden width: 40× the paper's 100 and above every policy's parameter
    /// count (≤ 2,180), past which a wider layer only adds cost: the refit and the decoder
    /// Jacobian grow with hidden² (a Gram matrix and its Cholesky factor are H × H).
    pub const MAX_HIDDEN_SIZE: usize = 4096;
    /// Epochs per refit: 50× the paper's 20,000 (each epoch keeps two loss values, and a
    /// refit that long runs for days).
    pub const MAX_EPOCHS: u64 = 1_000_000;
    /// Autoencoder minibatch: above every archive's cell count (≤ 50,000), so any
    /// full-batch training is expressible.
    pub const MAX_TRAIN_BATCH_SIZE: usize = 100_000;
    /// Early-stopping window: as many losses as the longest refit has.
    pub const MAX_STOP_WINDOW: usize = MAX_EPOCHS as usize;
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

/// `value` must be in `1..=max`.
fn bounded(field: &'static str, value: u64, max: u64) -> Result<(), SpecError> {
    positive(field, value)?;
    if value > max {
        return Err(SpecError {
            field,
            problem: format!("must be at most {max} (got {value})"),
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
        spec.manifold.max_epochs = Some(5);
        spec.manifold.stop_window = Some(3);
        spec
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::manifold::train::HeldOut;

    #[test]
    fn a_partial_spec_takes_the_defaults_for_what_it_leaves_out() {
        let spec = ExperimentSpec::from_toml(
            "env = \"bipedal-kicker\"\nalgo = \"poms\"\nevals = 5000\nseed = 7\n[manifold]\nschedule = \"fast\"\n",
        )
        .expect("parses");
        let mut expected = ExperimentSpec::paper(EnvKind::BipedalKicker, Algo::Poms, 5000, 7);
        expected.manifold.schedule = TrainSchedule::Fast;
        assert_eq!(spec, expected);
        assert_eq!(
            ExperimentSpec::from_toml("").expect("empty is the default"),
            ExperimentSpec::defaults(EnvKind::Striker2d, Algo::MapeIso)
        );
        let full = toml::to_string(&expected).expect("serialises");
        assert_eq!(ExperimentSpec::from_toml(&full).expect("full"), expected);
        for (bad, needle) in [
            ("evals = 5\nvelocity = 3", "velocity"),
            ("env = \"mars\"", "env"),
            ("manifold = 3", "manifold"),
            ("[manifold]\nwidth = 3", "width"),
        ] {
            let problem = ExperimentSpec::from_toml(bad).expect_err(bad);
            assert!(problem.contains(needle), "{bad}: {problem}");
        }
    }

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
    fn every_size_has_an_upper_bound_named_in_the_error() {
        let mut wide = ExperimentSpec::paper(EnvKind::Striker2d, Algo::Poms, 1000, 1);
        wide.manifold.hidden_size = 200_000;
        let err = wide.validate().expect_err("too wide");
        assert_eq!(err.field, "manifold.hidden_size");
        assert_eq!(
            err.to_string(),
            "invalid `manifold.hidden_size`: must be at most 4096 (got 200000)"
        );
        wide.manifold.hidden_size = limits::MAX_HIDDEN_SIZE;
        wide.validate().expect("the bound itself is accepted");

        type Edit = fn(&mut ExperimentSpec);
        let cases: [(&str, Edit); 9] = [
            ("evals", |s| s.evals = u64::MAX),
            ("initial_population", |s| s.initial_population = u64::MAX),
            ("iterations_per_loop", |s| {
                s.iterations_per_loop = limits::MAX_EVALS + 1;
            }),
            ("batch_size", |s| s.batch_size = limits::MAX_BATCH_SIZE + 1),
            ("manifold.hidden_size", |s| {
                s.manifold.hidden_size = 4_000_000_000
            }),
            ("manifold.latent_size", |s| {
                s.manifold.latent_size = Some(usize::MAX)
            }),
            ("manifold.max_epochs", |s| {
                s.manifold.max_epochs = Some(u64::MAX)
            }),
            ("manifold.batch_size", |s| {
                s.manifold.batch_size = usize::MAX
            }),
            ("manifold.stop_window", |s| {
                s.manifold.stop_window = Some(usize::MAX)
            }),
        ];
        for (field, edit) in cases {
            let mut bad = spec();
            edit(&mut bad);
            let err = bad.validate().expect_err(field);
            assert_eq!(err.field, field, "{err}");
            assert!(err.to_string().contains("(got "), "{err}");
        }
        // The paper's values and every preset are far inside the bounds.
        for (name, text) in crate::presets::PRESETS {
            let preset = crate::presets::parse(name, text).expect("parses");
            preset.validate().unwrap_or_else(|e| panic!("{name}: {e}"));
        }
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
        bad.manifold.learning_rate = Some(f64::NAN);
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
    fn schedules_and_variants_resolve_as_documented() {
        let poms = ExperimentSpec::paper(EnvKind::Striker2d, Algo::Poms, 1000, 1);
        let s = poms.manifold_settings();
        assert_eq!(
            (s.train.learning_rate, s.train.max_epochs, s.train.window),
            (1e-5, 20_000, 100)
        );
        assert_eq!((s.train.stop_slope, s.train.first_stop_epoch), (1e-5, 102));
        assert_eq!(s.train.held_out, HeldOut::Oldest);
        assert!(s.train.hold_out_first_refit);
        assert_eq!(s.training_set, TrainingSet::Archive);
        assert_eq!(
            (s.mixing, s.mixing_errors, s.latent_spread),
            (Mixing::Region, MixingErrors::Rescored, LatentSpread::Range)
        );
        let mut authors = poms.clone();
        authors.manifold.schedule = TrainSchedule::Authors;
        let a = authors.manifold_settings();
        assert!(!a.train.hold_out_first_refit);
        assert_eq!(a.training_set, TrainingSet::FirstPerCell);
        let mut ablation = poms.clone();
        ablation.algo = Algo::PomsNoJacobian;
        assert_eq!(ablation.manifold_settings().mixing, Mixing::Latent);
        ablation.manifold.mixing = Some(Mixing::Region);
        assert_eq!(ablation.manifold_settings().mixing, Mixing::Region);
        // Explicit values override the schedule's one by one.
        let mut fast = poms;
        fast.manifold.schedule = TrainSchedule::Fast;
        fast.manifold.max_epochs = Some(7);
        let f = fast.manifold_settings().train;
        assert_eq!(
            (f.learning_rate, f.max_epochs, f.held_out),
            (1e-3, 7, HeldOut::Random)
        );
        // Names as on the command line and in TOML.
        assert_eq!(
            parse_name::<TrainSchedule>("authors"),
            Ok(TrainSchedule::Authors)
        );
        assert_eq!(
            parse_name::<MixingErrors>("at-insertion"),
            Ok(MixingErrors::AtInsertion)
        );
        assert_eq!(parse_name::<LatentSpread>("std"), Ok(LatentSpread::Std));
        let err = parse_name::<Mixing>("sometimes").expect_err("unknown");
        assert!(err.contains("region") && err.contains("latent"), "{err}");
        let text = toml::to_string(&fast).expect("serializes");
        assert!(text.contains("schedule = \"fast\""), "{text}");
        assert_eq!(
            toml::from_str::<ExperimentSpec>(&text).expect("parses"),
            fast
        );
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

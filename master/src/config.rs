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
}

impl Algo {
    /// Every algorithm, in a stable order.
    pub const ALL: &'static [Algo] = &[Algo::MapeIso, Algo::PsUniform, Algo::PsGlorot];

    /// The name used on the command line and in specs.
    pub fn name(self) -> &'static str {
        match self {
            Algo::MapeIso => "mape-iso",
            Algo::PsUniform => "ps-uniform",
            Algo::PsGlorot => "ps-glorot",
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
        Ok(())
    }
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
    fn algo_names_round_trip_and_unknown_lists_the_choices() {
        for algo in Algo::ALL {
            assert_eq!(algo.name().parse::<Algo>(), Ok(*algo));
        }
        let err = "poms-magic".parse::<Algo>().expect_err("unknown");
        assert!(err.to_string().contains("mape-iso"));
    }
}

//! `poms.v1.ExperimentSpec` (typed, every field optional) ↔ [`ExperimentSpec`].
//!
//! A typed spec becomes the TOML table it stands for (only the fields it sets) and goes
//! through [`ExperimentSpec::from_partial`], so defaults, the unknown-field check and the
//! error messages are the ones a `spec.toml` gets. Enum values map to the spec's names by
//! their proto names: `TRAIN_SCHEDULE_AT_INSERTION` ↔ `at-insertion` after the prefix.

use poms_proto::v1;

use crate::config::ExperimentSpec;

/// The spec's name of a proto enum value: `ALGO_POMS_NO_JACOBIAN` → `poms-no-jacobian`.
fn name_of(proto_name: &str, prefix: &str) -> Option<String> {
    let rest = proto_name.strip_prefix(prefix)?;
    (rest != "UNSPECIFIED").then(|| rest.to_ascii_lowercase().replace('_', "-"))
}

/// The proto name of the spec's name `name`: `poms-no-jacobian` → `ALGO_POMS_NO_JACOBIAN`.
fn proto_name_of(name: &str, prefix: &str) -> String {
    format!("{prefix}{}", name.to_ascii_uppercase().replace('-', "_"))
}

/// One enum's mapping both ways, through prost's `as_str_name`/`from_str_name`.
macro_rules! enum_names {
    ($to_name:ident, $from_name:ident, $ty:ty, $prefix:literal) => {
        fn $to_name(value: i32) -> Result<String, String> {
            <$ty>::try_from(value)
                .ok()
                .and_then(|v| name_of(v.as_str_name(), $prefix))
                .ok_or_else(|| {
                    format!(
                        "{} is not a value of {} (unset the field for its default)",
                        value,
                        stringify!($ty)
                    )
                })
        }

        fn $from_name(name: &str) -> Option<i32> {
            <$ty>::from_str_name(&proto_name_of(name, $prefix)).map(|v| v as i32)
        }
    };
}

enum_names!(env_name, env_value, v1::Env, "ENV_");
enum_names!(algo_name, algo_value, v1::Algo, "ALGO_");
enum_names!(
    covariance_name,
    covariance_value,
    v1::LatentCovariance,
    "LATENT_COVARIANCE_"
);
enum_names!(
    schedule_name,
    schedule_value,
    v1::TrainSchedule,
    "TRAIN_SCHEDULE_"
);
enum_names!(
    errors_name,
    errors_value,
    v1::MixingErrors,
    "MIXING_ERRORS_"
);
enum_names!(mixing_name, mixing_value, v1::Mixing, "MIXING_");
enum_names!(
    spread_name,
    spread_value,
    v1::LatentSpread,
    "LATENT_SPREAD_"
);

/// The spec a typed message describes, unset fields from the defaults. The error names
/// the field.
pub fn spec_from_wire(wire: &v1::ExperimentSpec) -> Result<ExperimentSpec, String> {
    use toml::Value;
    let mut table = toml::Table::new();
    let mut put = |key: &str, value: Option<Value>| {
        if let Some(value) = value {
            table.insert(key.to_owned(), value);
        }
    };
    let int = |field: &str, v: Option<u64>| -> Result<Option<Value>, String> {
        v.map(|v| {
            i64::try_from(v)
                .map(Value::Integer)
                .map_err(|_| format!("`{field}`: {v} is larger than any spec allows"))
        })
        .transpose()
    };
    let named = |f: fn(i32) -> Result<String, String>, field: &str, v: Option<i32>| {
        v.map(|v| {
            f(v).map(Value::String)
                .map_err(|e| format!("`{field}`: {e}"))
        })
        .transpose()
    };
    put("env", named(env_name, "env", wire.env)?);
    put("algo", named(algo_name, "algo", wire.algo)?);
    put("seed", int("seed", wire.seed)?);
    put("task_seed", int("task_seed", wire.task_seed)?);
    put("evals", int("evals", wire.evals)?);
    put(
        "initial_population",
        int("initial_population", wire.initial_population)?,
    );
    put(
        "iterations_per_loop",
        int("iterations_per_loop", wire.iterations_per_loop)?,
    );
    put("batch_size", int("batch_size", wire.batch_size)?);
    put("sigma", wire.sigma.map(Value::Float));
    if let Some(m) = &wire.manifold {
        let mut manifold = toml::Table::new();
        let mut put = |key: &str, value: Option<Value>| {
            if let Some(value) = value {
                manifold.insert(key.to_owned(), value);
            }
        };
        put("hidden_size", int("manifold.hidden_size", m.hidden_size)?);
        put("latent_size", int("manifold.latent_size", m.latent_size)?);
        put("sigma_theta", m.sigma_theta.map(Value::Float));
        put(
            "latent_covariance",
            named(
                covariance_name,
                "manifold.latent_covariance",
                m.latent_covariance,
            )?,
        );
        put(
            "schedule",
            named(schedule_name, "manifold.schedule", m.schedule)?,
        );
        put("learning_rate", m.learning_rate.map(Value::Float));
        put("max_epochs", int("manifold.max_epochs", m.max_epochs)?);
        put("batch_size", int("manifold.batch_size", m.batch_size)?);
        put("stop_window", int("manifold.stop_window", m.stop_window)?);
        put("stop_slope", m.stop_slope.map(Value::Float));
        put("test_share", m.test_share.map(Value::Float));
        put(
            "mixing_errors",
            named(errors_name, "manifold.mixing_errors", m.mixing_errors)?,
        );
        put("mixing", named(mixing_name, "manifold.mixing", m.mixing)?);
        put(
            "latent_spread",
            named(spread_name, "manifold.latent_spread", m.latent_spread)?,
        );
        table.insert("manifold".to_owned(), Value::Table(manifold));
    }
    ExperimentSpec::from_partial(table)
}

/// The typed form of `spec`: every field set but the manifold ones whose default depends
/// on the env or the algorithm (unset in the spec too).
pub fn spec_to_wire(spec: &ExperimentSpec) -> v1::ExperimentSpec {
    // The spec's own names, as its TOML has them (one source of truth for the spellings).
    let table = toml::Table::try_from(spec).unwrap_or_default();
    let text = |t: &toml::Table, key: &str| t.get(key).and_then(|v| v.as_str()).map(str::to_owned);
    let manifold = table
        .get("manifold")
        .and_then(|v| v.as_table())
        .cloned()
        .unwrap_or_default();
    let m = &spec.manifold;
    v1::ExperimentSpec {
        env: text(&table, "env").and_then(|n| env_value(&n)),
        algo: text(&table, "algo").and_then(|n| algo_value(&n)),
        seed: Some(spec.seed),
        task_seed: Some(spec.task_seed),
        evals: Some(spec.evals),
        initial_population: Some(spec.initial_population),
        iterations_per_loop: Some(spec.iterations_per_loop),
        batch_size: Some(spec.batch_size),
        sigma: Some(spec.sigma),
        manifold: Some(v1::ManifoldSpec {
            hidden_size: Some(m.hidden_size as u64),
            latent_size: m.latent_size.map(|v| v as u64),
            sigma_theta: m.sigma_theta,
            latent_covariance: text(&manifold, "latent_covariance")
                .and_then(|n| covariance_value(&n)),
            schedule: text(&manifold, "schedule").and_then(|n| schedule_value(&n)),
            learning_rate: m.learning_rate,
            max_epochs: m.max_epochs,
            batch_size: Some(m.batch_size as u64),
            stop_window: m.stop_window.map(|v| v as u64),
            stop_slope: m.stop_slope,
            test_share: Some(m.test_share),
            mixing_errors: text(&manifold, "mixing_errors").and_then(|n| errors_value(&n)),
            mixing: text(&manifold, "mixing").and_then(|n| mixing_value(&n)),
            latent_spread: text(&manifold, "latent_spread").and_then(|n| spread_value(&n)),
        }),
    }
}

/// [`spec_to_wire`] with the values the env, the algorithm and the schedule decide filled
/// in too (latent size, σ_Θ, the schedule's learning rate, epochs and stopping rule, the
/// mixing): what the master would run, for the Defaults RPC.
pub fn resolved_to_wire(spec: &ExperimentSpec) -> v1::ExperimentSpec {
    let mut wire = spec_to_wire(spec);
    let settings = spec.manifold_settings();
    if let Some(m) = wire.manifold.as_mut() {
        m.latent_size = Some(settings.latent_size as u64);
        m.sigma_theta = Some(settings.sigma_theta);
        m.learning_rate = Some(settings.train.learning_rate);
        m.max_epochs = Some(settings.train.max_epochs);
        m.stop_window = Some(settings.train.window as u64);
        m.stop_slope = Some(settings.train.stop_slope);
        let mixing = toml::Value::try_from(settings.mixing).ok();
        m.mixing = mixing
            .as_ref()
            .and_then(|v| v.as_str())
            .and_then(mixing_value);
    }
    wire
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Algo, Mixing, MixingErrors, TrainSchedule};
    use poms_envs::EnvKind;

    #[test]
    fn every_spec_survives_the_typed_form() {
        for env in EnvKind::ALL {
            for algo in Algo::ALL {
                let mut spec = ExperimentSpec::paper(*env, *algo, 12_345, 9);
                spec.task_seed = 4;
                spec.manifold.schedule = TrainSchedule::Authors;
                spec.manifold.mixing_errors = MixingErrors::AtInsertion;
                spec.manifold.mixing = Some(Mixing::Latent);
                spec.manifold.max_epochs = Some(77);
                let wire = spec_to_wire(&spec);
                assert!(wire.env.is_some() && wire.algo.is_some(), "{env} {algo}");
                assert_eq!(spec_from_wire(&wire).as_ref(), Ok(&spec), "{env} {algo}");
            }
        }
    }

    #[test]
    fn unset_fields_take_the_defaults_and_bad_values_are_named() {
        let wire = v1::ExperimentSpec {
            env: Some(v1::Env::BipedalKicker as i32),
            algo: Some(v1::Algo::Poms as i32),
            evals: Some(3000),
            ..Default::default()
        };
        assert_eq!(
            spec_from_wire(&wire),
            Ok(ExperimentSpec::paper(
                EnvKind::BipedalKicker,
                Algo::Poms,
                3000,
                0
            ))
        );
        assert_eq!(
            spec_from_wire(&v1::ExperimentSpec::default()),
            Ok(ExperimentSpec::defaults(EnvKind::Striker2d, Algo::MapeIso))
        );
        let bad = v1::ExperimentSpec {
            algo: Some(99),
            ..Default::default()
        };
        let problem = spec_from_wire(&bad).expect_err("refused");
        assert!(
            problem.starts_with("`algo`: 99 is not a value"),
            "{problem}"
        );
        let unspecified = v1::ExperimentSpec {
            env: Some(0),
            ..Default::default()
        };
        assert!(spec_from_wire(&unspecified).is_err());
        let huge = v1::ExperimentSpec {
            evals: Some(u64::MAX),
            ..Default::default()
        };
        assert!(
            spec_from_wire(&huge)
                .expect_err("refused")
                .contains("`evals`")
        );
    }

    #[test]
    fn the_resolved_defaults_run_the_same_experiment() {
        for env in EnvKind::ALL {
            for algo in Algo::ALL {
                let spec = ExperimentSpec::defaults(*env, *algo);
                let resolved = resolved_to_wire(&spec);
                let manifold = resolved.manifold.as_ref().expect("manifold");
                assert!(manifold.latent_size.is_some() && manifold.mixing.is_some());
                let back = spec_from_wire(&resolved).expect("parses");
                assert_eq!(
                    back.manifold_settings(),
                    spec.manifold_settings(),
                    "{env} {algo}"
                );
            }
        }
    }
}

//! Conversions between `poms.v1` wire messages and `poms-envs` domain types.
//!
//! They live in the wire crate (which depends on `poms-envs`, the domain) so that the
//! master and the worker share one definition without the master depending on the worker.

use poms_envs::{EnvKind, EnvSpec, Evaluation, Status};

use crate::v1;

/// The wire value of `kind`.
pub fn env_to_wire(kind: EnvKind) -> v1::Env {
    match kind {
        EnvKind::Striker2d => v1::Env::Striker2d,
        EnvKind::BipedalWalker => v1::Env::BipedalWalker,
        EnvKind::BipedalKicker => v1::Env::BipedalKicker,
        EnvKind::PandaStriker => v1::Env::PandaStriker,
    }
}

/// The env of a wire value, if this build knows it.
pub fn env_from_wire(value: i32) -> Option<EnvKind> {
    match v1::Env::try_from(value).ok()? {
        v1::Env::Striker2d => Some(EnvKind::Striker2d),
        v1::Env::BipedalWalker => Some(EnvKind::BipedalWalker),
        v1::Env::BipedalKicker => Some(EnvKind::BipedalKicker),
        v1::Env::PandaStriker => Some(EnvKind::PandaStriker),
        _ => None,
    }
}

/// The wire form of an evaluation.
pub fn evaluation_to_wire(evaluation: &Evaluation) -> v1::Evaluation {
    let status = match evaluation.status {
        Status::Ok => v1::EvaluationStatus::Ok,
        Status::Diverged => v1::EvaluationStatus::Diverged,
        Status::InvalidInput => v1::EvaluationStatus::InvalidInput,
    };
    v1::Evaluation {
        status: status as i32,
        steps: evaluation.steps,
        descriptor: evaluation.descriptor.clone(),
    }
}

/// Why a wire evaluation is not acceptable for `env`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MalformedEvaluation {
    /// Unknown or unspecified status.
    #[error("unknown evaluation status {0}")]
    Status(i32),
    /// An `OK` evaluation whose descriptor does not fit the env's grid.
    #[error("descriptor has {got} values, the env's grid has {expected} axes")]
    DescriptorLength {
        /// Axes of the grid.
        expected: usize,
        /// Values received.
        got: usize,
    },
    /// A descriptor value is NaN or infinite.
    #[error("descriptor value {0} is not finite")]
    NonFinite(f32),
    /// More steps than the env allows.
    #[error("{got} steps exceeds the env's limit of {limit}")]
    Steps {
        /// Steps reported.
        got: u32,
        /// The env's episode limit.
        limit: u32,
    },
}

/// Checks and converts a wire evaluation for `env`. A failed evaluation's descriptor is
/// dropped; an `OK` one must have one finite value per grid axis.
pub fn evaluation_from_wire(
    env: &EnvSpec,
    wire: &v1::Evaluation,
) -> Result<Evaluation, MalformedEvaluation> {
    let status = match v1::EvaluationStatus::try_from(wire.status) {
        Ok(v1::EvaluationStatus::Ok) => Status::Ok,
        Ok(v1::EvaluationStatus::Diverged) => Status::Diverged,
        Ok(v1::EvaluationStatus::InvalidInput) => Status::InvalidInput,
        _ => return Err(MalformedEvaluation::Status(wire.status)),
    };
    if wire.steps > env.max_steps {
        return Err(MalformedEvaluation::Steps {
            got: wire.steps,
            limit: env.max_steps,
        });
    }
    if status != Status::Ok {
        return Ok(Evaluation {
            status,
            steps: wire.steps,
            descriptor: Vec::new(),
        });
    }
    if wire.descriptor.len() != env.grid.len() {
        return Err(MalformedEvaluation::DescriptorLength {
            expected: env.grid.len(),
            got: wire.descriptor.len(),
        });
    }
    if let Some(bad) = wire.descriptor.iter().find(|d| !d.is_finite()) {
        return Err(MalformedEvaluation::NonFinite(*bad));
    }
    Ok(Evaluation {
        status,
        steps: wire.steps,
        descriptor: wire.descriptor.clone(),
    })
}

/// `major.minor` of a version string; peers must agree on it.
pub fn compatible_versions(a: &str, b: &str) -> bool {
    fn major_minor(v: &str) -> Vec<&str> {
        v.split('.').take(2).collect()
    }
    major_minor(a) == major_minor(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_env_round_trips() {
        for kind in EnvKind::ALL {
            assert_eq!(env_from_wire(env_to_wire(*kind) as i32), Some(*kind));
        }
        assert_eq!(env_from_wire(0), None);
        assert_eq!(env_from_wire(99), None);
    }

    #[test]
    fn malformed_results_are_named() {
        let env = EnvKind::Striker2d.spec();
        let good = v1::Evaluation {
            status: v1::EvaluationStatus::Ok as i32,
            steps: 10,
            descriptor: vec![1.0, 0.0, 0.5],
        };
        assert!(evaluation_from_wire(&env, &good).is_ok());
        let short = v1::Evaluation {
            descriptor: vec![1.0],
            ..good.clone()
        };
        assert!(matches!(
            evaluation_from_wire(&env, &short),
            Err(MalformedEvaluation::DescriptorLength { .. })
        ));
        let nan = v1::Evaluation {
            descriptor: vec![1.0, f32::NAN, 0.5],
            ..good.clone()
        };
        assert!(matches!(
            evaluation_from_wire(&env, &nan),
            Err(MalformedEvaluation::NonFinite(_))
        ));
        let unknown = v1::Evaluation { status: 42, ..good };
        assert_eq!(
            evaluation_from_wire(&env, &unknown),
            Err(MalformedEvaluation::Status(42))
        );
    }

    #[test]
    fn versions_agree_on_major_minor() {
        assert!(compatible_versions("0.1.0", "0.1.7"));
        assert!(!compatible_versions("0.1.0", "0.2.0"));
    }
}

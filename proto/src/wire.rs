//! Conversions between `poms.v1` wire messages and `poms-envs` domain types.
//!
//! They live in the wire crate (which depends on `poms-envs`, the domain) so that the
//! master and the worker share one definition without the master depending on the worker.

use poms_envs::golden::GoldenRollout;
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
    v1::Evaluation {
        status: status_to_wire(evaluation.status) as i32,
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

/// Why a worker cannot run a batch as its header describes it. Checked before anything is
/// allocated for the batch, so a wrong header costs nothing but the message itself.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MalformedBatch {
    /// The env is not one this build knows.
    #[error(
        "batch {batch_id} names env {env}, unknown to this worker; run a worker of the \
         master's version"
    )]
    UnknownEnv {
        /// The batch.
        batch_id: u64,
        /// The wire value.
        env: i32,
    },
    /// The parameters per policy disagree with this build's env.
    #[error(
        "batch {batch_id} has {got} parameters per policy, {env} takes {expected} in this \
         worker; master and worker disagree on the env: run a worker of the master's version"
    )]
    ParamCount {
        /// The batch.
        batch_id: u64,
        /// The env.
        env: EnvKind,
        /// The env's parameter count here.
        expected: usize,
        /// The header's.
        got: u32,
    },
    /// More policies than any batch may hold.
    #[error("batch {batch_id} claims {count} policies, more than the {limit} a batch may hold")]
    TooMany {
        /// The batch.
        batch_id: u64,
        /// The header's count.
        count: u32,
        /// [`crate::MAX_BATCH_POLICIES`].
        limit: u32,
    },
    /// The parameter bytes do not match `count × param_count × 4`.
    #[error(
        "batch {batch_id} carries {got} parameter bytes, its header says {count} × \
         {param_count} f32 values ({expected} bytes)"
    )]
    Length {
        /// The batch.
        batch_id: u64,
        /// Policies in the header.
        count: u32,
        /// Parameters per policy in the header.
        param_count: u32,
        /// Bytes the header implies.
        expected: u64,
        /// Bytes received.
        got: usize,
    },
}

/// Checks a batch's header against this build's envs and its own payload, and returns the
/// env to run it on: a known env, `param_count` equal to the env's, at most
/// [`crate::MAX_BATCH_POLICIES`] policies, and exactly `count × param_count × 4` bytes.
pub fn check_batch(batch: &v1::EvaluationBatch) -> Result<EnvSpec, MalformedBatch> {
    let batch_id = batch.batch_id;
    let kind = env_from_wire(batch.env).ok_or(MalformedBatch::UnknownEnv {
        batch_id,
        env: batch.env,
    })?;
    let env = kind.spec();
    if batch.param_count as usize != env.param_count() {
        return Err(MalformedBatch::ParamCount {
            batch_id,
            env: kind,
            expected: env.param_count(),
            got: batch.param_count,
        });
    }
    if batch.count > crate::MAX_BATCH_POLICIES {
        return Err(MalformedBatch::TooMany {
            batch_id,
            count: batch.count,
            limit: crate::MAX_BATCH_POLICIES,
        });
    }
    // u64 arithmetic: 100,000 × u32::MAX × 4 fits; usize might not on 32-bit targets.
    let expected = u64::from(batch.count) * u64::from(batch.param_count) * 4;
    if batch.params.len() as u64 != expected {
        return Err(MalformedBatch::Length {
            batch_id,
            count: batch.count,
            param_count: batch.param_count,
            expected,
            got: batch.params.len(),
        });
    }
    Ok(env)
}

/// The `Hello` a worker named `worker_id` opens its stream with: its thread count, its
/// package version and its golden rollouts (the master refuses one that differs from its
/// own, see `poms_envs::golden`), with this build's fingerprint. It offers no refits
/// (`golden_refit` 0); a worker that trains them sets its digest.
pub fn hello(worker_id: &str, threads: u32, version: &str, golden: &[GoldenRollout]) -> v1::Hello {
    v1::Hello {
        worker_id: worker_id.to_owned(),
        threads,
        version: version.to_owned(),
        golden: golden.iter().map(golden_to_wire).collect(),
        build: poms_envs::golden::BUILD_FINGERPRINT.to_owned(),
        golden_refit: 0,
    }
}

/// The wire form of a golden rollout.
pub fn golden_to_wire(golden: &GoldenRollout) -> v1::GoldenRollout {
    v1::GoldenRollout {
        env: env_to_wire(golden.env) as i32,
        status: status_to_wire(golden.status) as i32,
        steps: golden.steps,
        descriptor_bits: golden.descriptor_bits.clone(),
    }
}

/// The golden rollouts of a `Hello`, or what is wrong with one of them (an env or a status
/// this build does not know). At most one per env: a repeated env is refused too.
pub fn goldens_from_wire(wire: &[v1::GoldenRollout]) -> Result<Vec<GoldenRollout>, String> {
    let mut goldens: Vec<GoldenRollout> = Vec::with_capacity(wire.len().min(EnvKind::ALL.len()));
    for (i, g) in wire.iter().enumerate() {
        let env =
            env_from_wire(g.env).ok_or_else(|| format!("golden[{i}]: unknown env {}", g.env))?;
        if goldens.iter().any(|known| known.env == env) {
            return Err(format!("golden[{i}]: a second rollout for {}", env.name()));
        }
        let status = status_from_wire(g.status)
            .ok_or_else(|| format!("golden[{i}]: unknown status {}", g.status))?;
        goldens.push(GoldenRollout {
            env,
            status,
            steps: g.steps,
            descriptor_bits: g.descriptor_bits.clone(),
        });
    }
    Ok(goldens)
}

fn status_to_wire(status: Status) -> v1::EvaluationStatus {
    match status {
        Status::Ok => v1::EvaluationStatus::Ok,
        Status::Diverged => v1::EvaluationStatus::Diverged,
        Status::InvalidInput => v1::EvaluationStatus::InvalidInput,
    }
}

fn status_from_wire(value: i32) -> Option<Status> {
    match v1::EvaluationStatus::try_from(value).ok()? {
        v1::EvaluationStatus::Ok => Some(Status::Ok),
        v1::EvaluationStatus::Diverged => Some(Status::Diverged),
        v1::EvaluationStatus::InvalidInput => Some(Status::InvalidInput),
        _ => None,
    }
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
    fn batch_headers_are_checked_before_anything_is_allocated() {
        let env = EnvKind::Striker2d.spec();
        let good = v1::EvaluationBatch {
            batch_id: 7,
            experiment_id: "e".into(),
            env: env_to_wire(EnvKind::Striker2d) as i32,
            task_seed: 0,
            param_count: env.param_count() as u32,
            count: 2,
            params: vec![0u8; 2 * env.param_count() * 4].into(),
        };
        assert_eq!(check_batch(&good).map(|e| e.kind), Ok(EnvKind::Striker2d));
        let unknown = v1::EvaluationBatch {
            env: 99,
            ..good.clone()
        };
        assert!(matches!(
            check_batch(&unknown),
            Err(MalformedBatch::UnknownEnv { env: 99, .. })
        ));
        let wrong_params = v1::EvaluationBatch {
            param_count: 3,
            ..good.clone()
        };
        assert!(matches!(
            check_batch(&wrong_params),
            Err(MalformedBatch::ParamCount { got: 3, .. })
        ));
        let huge = v1::EvaluationBatch {
            count: u32::MAX,
            ..good.clone()
        };
        assert!(matches!(
            check_batch(&huge),
            Err(MalformedBatch::TooMany { .. })
        ));
        let short = v1::EvaluationBatch { count: 3, ..good };
        let error = check_batch(&short).expect_err("3 policies in the bytes of 2");
        assert!(error.to_string().contains("parameter bytes"), "{error}");
    }

    #[test]
    fn versions_agree_on_major_minor() {
        assert!(compatible_versions("0.1.0", "0.1.7"));
        assert!(!compatible_versions("0.1.0", "0.2.0"));
    }
}

//! Golden rollouts: one fixed policy per environment whose result every build must
//! reproduce to the bit.
//!
//! A rollout is a pure function of (env, parameters, task seed) *on one build*: another
//! CPU, libm or physics patch release can move its floats, and then a worker's results
//! silently diverge from the master's. A worker runs these at start-up and reports them
//! when it joins; the master compares them with its own and refuses a worker that differs
//! ([`compare`] names the env and the value). The policies come from a fixed linear
//! congruential generator, not from `rand`, so they never move with a dependency.

use crate::rollout::{Status, rollout};
use crate::spec::EnvKind;

/// Task seed of every golden rollout.
pub const GOLDEN_TASK_SEED: u64 = 0;

/// The build that computed a result: this crate's version, the physics crates' versions
/// as Cargo.lock pinned them, and the target triple (made by `build.rs`).
pub const BUILD_FINGERPRINT: &str = env!("POMS_BUILD_FINGERPRINT");

/// One environment's golden rollout as a build computed it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GoldenRollout {
    /// The environment.
    pub env: EnvKind,
    /// How the episode ended.
    pub status: Status,
    /// Steps simulated.
    pub steps: u32,
    /// The descriptor's values as bits (`f32::to_bits`), so comparing is exact.
    pub descriptor_bits: Vec<u32>,
}

/// `n` U(-1, 1) values from a fixed linear congruential generator picked by `salt` (no
/// dependency on rand's streams, so golden parameters never move with a dependency).
pub fn lcg_params(n: usize, salt: u64) -> Vec<f32> {
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15 ^ salt;
    (0..n)
        .map(|_| {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// The golden policy of `env`: [`lcg_params`] with salt 9, the stream whose 2D-Striker
/// policy strikes the puck (the env tests' golden).
pub fn golden_params(env: EnvKind) -> Vec<f32> {
    lcg_params(env.spec().param_count(), 9)
}

/// Runs the golden rollout of every environment ([`EnvKind::ALL`] order).
pub fn golden_rollouts() -> Vec<GoldenRollout> {
    EnvKind::ALL
        .iter()
        .map(|&env| {
            let evaluation = rollout(&env.spec(), &golden_params(env), GOLDEN_TASK_SEED);
            GoldenRollout {
                env,
                status: evaluation.status,
                steps: evaluation.steps,
                descriptor_bits: evaluation.descriptor.iter().map(|d| d.to_bits()).collect(),
            }
        })
        .collect()
}

/// Checks another build's golden rollouts against `ours`: every env of `ours` must be
/// there with the same status, steps and descriptor bits. The error names the first
/// difference, e.g. `bipedal-walker: descriptor[2] is 0x3f000001 (0.50000006) there,
/// 0x3f000000 (0.5) here`.
pub fn compare(ours: &[GoldenRollout], theirs: &[GoldenRollout]) -> Result<(), String> {
    for mine in ours {
        let name = mine.env.name();
        let Some(other) = theirs.iter().find(|g| g.env == mine.env) else {
            return Err(format!("{name}: no golden rollout reported"));
        };
        if other.status != mine.status {
            return Err(format!(
                "{name}: status {:?} there, {:?} here",
                other.status, mine.status
            ));
        }
        if other.steps != mine.steps {
            return Err(format!(
                "{name}: {} steps there, {} here",
                other.steps, mine.steps
            ));
        }
        if other.descriptor_bits.len() != mine.descriptor_bits.len() {
            return Err(format!(
                "{name}: {} descriptor values there, {} here",
                other.descriptor_bits.len(),
                mine.descriptor_bits.len()
            ));
        }
        for (i, (a, b)) in other
            .descriptor_bits
            .iter()
            .zip(&mine.descriptor_bits)
            .enumerate()
        {
            if a != b {
                return Err(format!(
                    "{name}: descriptor[{i}] is {a:#010x} ({}) there, {b:#010x} ({}) here",
                    f32::from_bits(*a),
                    f32::from_bits(*b)
                ));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_env_has_a_reproducible_golden_rollout() {
        let first = golden_rollouts();
        assert_eq!(first.len(), EnvKind::ALL.len());
        assert_eq!(compare(&first, &golden_rollouts()), Ok(()));
        // The 2D-Striker golden is the env tests' pinned one.
        let striker = &first[0];
        assert_eq!(
            (striker.env, striker.status, striker.steps),
            (EnvKind::Striker2d, Status::Ok, 1000)
        );
        assert_eq!(
            striker.descriptor_bits,
            [0x41200000, 0x3F1AE1C1, 0x3FB16AF4]
        );
    }

    #[test]
    fn one_flipped_bit_is_named_with_its_env_and_index() {
        let ours = golden_rollouts();
        let mut theirs = ours.clone();
        theirs[1].descriptor_bits[0] ^= 1;
        let problem = compare(&ours, &theirs).expect_err("differs");
        assert!(
            problem.starts_with("bipedal-walker: descriptor[0] is 0x"),
            "{problem}"
        );
        theirs.remove(1);
        assert_eq!(
            compare(&ours, &theirs),
            Err("bipedal-walker: no golden rollout reported".to_owned())
        );
    }

    #[test]
    fn the_fingerprint_names_the_physics_crates_and_the_target() {
        assert!(
            BUILD_FINGERPRINT.contains("rapier2d 0."),
            "{BUILD_FINGERPRINT}"
        );
        assert!(
            BUILD_FINGERPRINT.contains("rapier3d 0."),
            "{BUILD_FINGERPRINT}"
        );
        assert!(BUILD_FINGERPRINT.contains("linux") || BUILD_FINGERPRINT.contains('-'));
    }
}

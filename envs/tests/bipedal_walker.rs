//! Bipedal-Walker: pinned sizes, a golden descriptor, determinism, and physics a fake
//! could not pass.

mod common;

use common::lcg_params;
use poms_envs::bipedal::walker::BipedalWalker;
use poms_envs::{EnvKind, Status, Task, rollout, rollout_traced};

const KIND: EnvKind = EnvKind::BipedalWalker;

#[test]
fn sizes_are_pinned() {
    let spec = KIND.spec();
    assert_eq!(spec.param_count(), 2052);
    assert_eq!(spec.cell_count(), 5 * 100 * 10 * 10);
    assert_eq!(spec.cell_count(), 50_000);
    assert_eq!(
        (spec.obs_dim, spec.action_dim, spec.max_steps),
        (26, 4, 500)
    );
    assert_eq!(KIND.name(), "bipedal-walker");
    assert_eq!("bipedal-walker".parse::<EnvKind>(), Ok(KIND));
}

/// Golden test: fixed pseudo-random parameters must keep landing on the same descriptor.
/// If this fails, the physics, the terrain or the policy changed: every stored archive is
/// affected.
#[test]
fn golden_descriptor() {
    let spec = KIND.spec();
    let evaluation = rollout(
        &spec,
        &lcg_params(spec.param_count(), GOLDEN_SALT),
        GOLDEN_SEED,
    );
    assert_eq!(evaluation.status, Status::Ok);
    let bits: Vec<u32> = evaluation.descriptor.iter().map(|d| d.to_bits()).collect();
    assert_eq!(
        (evaluation.steps, bits),
        (GOLDEN.0, GOLDEN.1.to_vec()),
        "steps {} descriptor {:?}",
        evaluation.steps,
        evaluation.descriptor
    );
}

/// Salt 27 is an early one of this stream whose walker stays up for 150 steps, both
/// feet touching the ground part of the time.
const GOLDEN_SALT: u64 = 27;
const GOLDEN_SEED: u64 = 7;
/// Steps and descriptor bits: mean hull y ≈ 5.271, final hull x ≈ 47.860 (started at
/// 46.667), leg contact fractions ≈ 0.340 and 0.281.
const GOLDEN: (u32, [u32; 4]) = (153, [0x40A8A9BB, 0x423F70D1, 0x3EAE0359, 0x3E8FE53B]);

#[test]
fn the_same_call_twice_is_bit_identical() {
    let spec = KIND.spec();
    let params = lcg_params(spec.param_count(), 2);
    let (first, first_trace) = rollout_traced(&spec, &params, 11);
    let (again, again_trace) = rollout_traced(&spec, &params, 11);
    assert_eq!(first, again);
    let bits =
        |t: &Vec<Vec<f32>>| -> Vec<u32> { t.iter().flatten().map(|v| v.to_bits()).collect() };
    assert_eq!(bits(&first_trace), bits(&again_trace));
}

#[test]
fn the_seed_picks_the_terrain() {
    let observe = |seed: u64| {
        let mut observation = [0.0f32; 26];
        BipedalWalker::new(seed).observe(&mut observation);
        observation
    };
    let (a, a_again, b) = (observe(3), observe(3), observe(4));
    assert_eq!(a, a_again);
    // The walker stands on the terrain, so its start height and its lidar differ.
    assert_ne!(a[25], b[25], "hull start y");
    assert_ne!(a[14..24], b[14..24], "lidar");
    // The lidar sees ground: the straight-down ray hits within its range.
    assert!(a[14] > 0.0 && a[14] < 1.0, "down ray fraction {}", a[14]);
}

#[test]
fn a_walker_without_torque_collapses_and_the_episode_ends_early() {
    let spec = KIND.spec();
    let (evaluation, trace) = rollout_traced(&spec, &vec![0.0; spec.param_count()], 0);
    assert_eq!(evaluation.status, Status::Ok);
    assert!(evaluation.steps < 500, "steps {}", evaluation.steps);
    let (start_y, end_y) = (trace[0][1], trace[trace.len() - 1][1]);
    // The hull (half-height 0.3) drops from standing (~5.9) to lying on the ground (~3.6).
    assert!(end_y < start_y - 1.5, "hull y {start_y} -> {end_y}");
    let [mean_y, _, left, right] = evaluation.descriptor[..] else {
        panic!("four descriptor values, got {:?}", evaluation.descriptor);
    };
    assert!(mean_y < start_y, "mean hull y {mean_y}");
    // It falls on its feet first: both lower legs touch the ground for part of the time.
    assert!(left > 0.0 && right > 0.0, "contacts {left} {right}");
}

#[test]
fn motors_reach_their_speed_and_joints_stay_within_limits() {
    let mut walker = BipedalWalker::new(0);
    let mut observation = [0.0f32; 26];
    // Observation indices of (angle, speed / max speed) for hip 0, knee 0, hip 1, knee 1;
    // knee angles are reported + 1.
    let joints = [(4, 5, 0.0), (6, 7, 1.0), (9, 10, 0.0), (11, 12, 1.0)];
    let limits = [(-0.8, 1.1), (-1.6, -0.1), (-0.8, 1.1), (-1.6, -0.1)];
    let mut fastest = [0.0f32; 4];
    for step in 0..40 {
        // Swing every joint one way, then the other.
        let sign = if step < 20 { 1.0 } else { -1.0 };
        walker.step(&[sign, -sign, -sign, sign]);
        walker.observe(&mut observation);
        for (j, ((angle, speed, offset), (low, high))) in joints.iter().zip(limits).enumerate() {
            let angle = observation[*angle] - offset;
            // rapier (like Box2D) enables a limit once the joint reaches it, so a joint can
            // overrun by up to one step's travel at full speed (6 rad/s / 50 = 0.12 rad).
            assert!(
                (low - LIMIT_OVERRUN..=high + LIMIT_OVERRUN).contains(&angle),
                "step {step}: joint {j} at {angle} outside [{low}, {high}]"
            );
            fastest[j] = fastest[j].max(observation[*speed].abs());
        }
    }
    // Each motor gets within 15% of its full speed (4 rad/s hips, 6 rad/s knees); a joint
    // can briefly move faster when the body swings it or a limit pushes it back.
    for (j, speed) in fastest.iter().enumerate() {
        assert!(
            (0.85..2.0).contains(speed),
            "joint {j} peaks at {speed} of full speed"
        );
    }
}

const LIMIT_OVERRUN: f32 = 0.15;

#[test]
fn random_policies_spread_over_every_descriptor_axis() {
    common::assert_random_policies_spread(KIND, 400, 3, 50);
}

#[test]
fn non_finite_or_misshapen_parameters_are_invalid_input() {
    common::assert_bad_params_are_invalid_input(EnvKind::BipedalWalker);
}

#[test]
fn huge_parameters_never_panic() {
    common::assert_huge_params_never_panic(EnvKind::BipedalWalker);
}

//! Bipedal-Kicker: pinned sizes, a golden descriptor, determinism, and physics a fake
//! could not pass.

mod common;

use common::lcg_params;
use poms_envs::bipedal::kicker::{BALL_START_X, BALL_START_Y};
use poms_envs::{EnvKind, Status, rollout, rollout_traced};

const KIND: EnvKind = EnvKind::BipedalKicker;

/// A policy whose action is the constant `bias` (all weights zero).
fn constant_action(bias: [f32; 4]) -> Vec<f32> {
    common::constant_action(EnvKind::BipedalKicker, &bias)
}

#[test]
fn sizes_are_pinned() {
    let spec = KIND.spec();
    assert_eq!(spec.param_count(), 2180);
    assert_eq!(spec.cell_count(), 200 * 50);
    assert_eq!(
        (spec.obs_dim, spec.action_dim, spec.max_steps),
        (30, 4, 500)
    );
    assert_eq!(KIND.name(), "bipedal-kicker");
    assert_eq!("bipedal-kicker".parse::<EnvKind>(), Ok(KIND));
    let [x, y] = spec.grid else {
        panic!("two axes");
    };
    assert_eq!(
        (x.low, x.high, x.bins),
        (f64::from(BALL_START_X), f64::from(BALL_START_X) + 20.0, 200)
    );
    assert_eq!((y.low, y.high, y.bins), (4.0, 7.0, 50));
}

/// Golden test: fixed pseudo-random parameters must keep landing on the same descriptor.
/// If this fails, the physics or the policy changed: every stored archive is affected.
#[test]
fn golden_descriptor() {
    let spec = KIND.spec();
    let evaluation = rollout(&spec, &lcg_params(spec.param_count(), GOLDEN_SALT), 0);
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

/// Salt 10 is the first of this stream whose walker kicks the ball far and lifts it.
const GOLDEN_SALT: u64 = 10;
/// Steps and descriptor bits: final ball x ≈ 58.418 (started at 46.667), max ball y ≈
/// 4.204 (started at 3.687).
const GOLDEN: (u32, [u32; 2]) = (395, [0x4269AC25, 0x408687B6]);

#[test]
fn the_same_call_twice_is_bit_identical_and_the_seed_is_ignored() {
    let spec = KIND.spec();
    let params = lcg_params(spec.param_count(), 2);
    let (first, first_trace) = rollout_traced(&spec, &params, 11);
    let (again, again_trace) = rollout_traced(&spec, &params, 11);
    let other_seed = rollout(&spec, &params, 12);
    assert_eq!(first, again);
    assert_eq!(first, other_seed, "the kicker has no randomness");
    let bits =
        |t: &Vec<Vec<f32>>| -> Vec<u32> { t.iter().flatten().map(|v| v.to_bits()).collect() };
    assert_eq!(bits(&first_trace), bits(&again_trace));
}

#[test]
fn a_lunging_walker_kicks_the_ball_forward_and_up() {
    let spec = KIND.spec();
    // Hips forward, knees bent: the walker topples forward onto the ball.
    let (evaluation, trace) = rollout_traced(&spec, &constant_action(KICK), 0);
    assert_eq!(evaluation.status, Status::Ok);
    let [final_x, max_y] = evaluation.descriptor[..] else {
        panic!("two descriptor values, got {:?}", evaluation.descriptor);
    };
    assert!(
        final_x > BALL_START_X + 5.0,
        "ball x {BALL_START_X} -> {final_x}"
    );
    assert!(
        max_y > BALL_START_Y + 0.1,
        "ball max y {max_y} from {BALL_START_Y}"
    );
    // The episode ended because the ball came to rest, not at the step limit.
    assert!(evaluation.steps < 500, "steps {}", evaluation.steps);
    let last = &trace[trace.len() - 1];
    assert_eq!(last[10], final_x, "the descriptor is the ball's final x");
}

const KICK: [f32; 4] = [0.5, -1.0, 0.5, -1.0];

#[test]
fn a_walker_that_topples_backwards_leaves_the_ball_where_it_lies() {
    let spec = KIND.spec();
    // All motors forward at full torque: the walker folds and falls on its back.
    let (evaluation, trace) = rollout_traced(&spec, &constant_action([1.0; 4]), 0);
    assert_eq!(evaluation.status, Status::Ok);
    let (hull_start, hull_end) = (trace[0][0], trace[trace.len() - 1][0]);
    assert!(
        hull_end < hull_start - 0.5,
        "hull x {hull_start} -> {hull_end}"
    );
    // The ball never starts moving, so the episode runs to the limit and the ball rests
    // where it was dropped, never higher than its drop point.
    assert_eq!(evaluation.steps, 500);
    let [final_x, max_y] = evaluation.descriptor[..] else {
        panic!("two descriptor values, got {:?}", evaluation.descriptor);
    };
    assert!((final_x - BALL_START_X).abs() < 0.05, "ball x {final_x}");
    assert_eq!(max_y, BALL_START_Y);
}

#[test]
fn random_policies_spread_over_every_descriptor_axis() {
    common::assert_random_policies_spread(KIND, 400, 3, 20);
}

#[test]
fn non_finite_or_misshapen_parameters_are_invalid_input() {
    common::assert_bad_params_are_invalid_input(EnvKind::BipedalKicker);
}

#[test]
fn huge_parameters_never_panic() {
    common::assert_huge_params_never_panic(EnvKind::BipedalKicker);
}

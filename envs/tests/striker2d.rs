//! 2D-Striker: pinned sizes, a golden descriptor, and physics a fake could not pass.

mod common;

use common::{cell_of as cell_on, lcg_params};
use poms_envs::{EnvKind, Status, rollout};

/// A policy whose action is the constant `bias` (all weights zero).
fn constant_action(bias: [f32; 3]) -> Vec<f32> {
    common::constant_action(EnvKind::Striker2d, &bias)
}

fn cell_of(descriptor: &[f32]) -> Vec<usize> {
    cell_on(EnvKind::Striker2d, descriptor)
}

#[test]
fn sizes_are_pinned() {
    let spec = EnvKind::Striker2d.spec();
    assert_eq!(spec.param_count(), 1635);
    assert_eq!(spec.cell_count(), 17 * 30 * 30);
    assert_eq!((spec.obs_dim, spec.action_dim), (14, 3));
}

#[test]
fn striker_driven_straight_up_sends_the_puck_into_the_top_wall() {
    let spec = EnvKind::Striker2d.spec();
    let evaluation = rollout(&spec, &constant_action([0.0, 1.0, 0.0]), 0);
    assert_eq!(evaluation.status, Status::Ok);
    let [class, x, y] = evaluation.descriptor[..] else {
        panic!("three descriptor values, got {:?}", evaluation.descriptor);
    };
    // Only the top wall (index 3) is touched: class 1 + 3.
    assert_eq!(class, 4.0);
    // Pushed head-on, the puck stays on the centre line.
    assert!(x.abs() < 1e-3, "x = {x}");
    // The striker pushes the puck up to about y = 0.65 (normalised) by step 100; the puck
    // reaches the top wall (y = 1.45 at contact), loses 90% of its speed there (restitution
    // 0.1) and drifts back down under damping, so it rests in the upper third of the table.
    assert!((0.9..1.45).contains(&y), "y = {y}");
    let cell = cell_of(&evaluation.descriptor);
    assert_eq!(cell[0], 4);
    assert!(cell[2] >= 22, "y bin {}", cell[2]);
}

#[test]
fn a_still_striker_ends_the_episode_when_acting_stops() {
    let spec = EnvKind::Striker2d.spec();
    let evaluation = rollout(&spec, &constant_action([0.0, 0.0, 0.0]), 0);
    assert_eq!(evaluation.status, Status::Ok);
    assert_eq!(evaluation.steps, 100);
    assert_eq!(evaluation.descriptor, vec![0.0, 0.0, 0.0]);
}

#[test]
fn striker_driven_sideways_misses_the_puck() {
    let spec = EnvKind::Striker2d.spec();
    let evaluation = rollout(&spec, &constant_action([1.0, 0.0, 0.0]), 0);
    assert_eq!(evaluation.status, Status::Ok);
    assert_eq!(evaluation.descriptor[0], 0.0, "no wall touched by the puck");
}

#[test]
fn non_finite_or_misshapen_parameters_are_invalid_input() {
    common::assert_bad_params_are_invalid_input(EnvKind::Striker2d);
}

#[test]
fn huge_parameters_never_panic() {
    common::assert_huge_params_never_panic(EnvKind::Striker2d);
}

/// Golden test: fixed pseudo-random parameters must keep landing on the same descriptor.
/// If this fails, the physics or the policy changed: every stored archive is affected.
#[test]
fn golden_descriptor() {
    let spec = EnvKind::Striker2d.spec();
    let params = golden_params(spec.param_count());
    let first = rollout(&spec, &params, 0);
    let again = rollout(&spec, &params, 0);
    assert_eq!(first, again, "rollout is deterministic");
    assert_eq!(first.status, Status::Ok);
    let bits: Vec<u32> = first.descriptor.iter().map(|d| d.to_bits()).collect();
    assert_eq!(
        (first.steps, bits),
        (GOLDEN.0, GOLDEN.1.to_vec()),
        "descriptor {:?}",
        first.descriptor
    );
}

/// Salt 9 is the first of the shared LCG stream whose policy strikes the puck.
fn golden_params(n: usize) -> Vec<f32> {
    lcg_params(n, 9)
}

/// Steps and descriptor bits: class 10 (walls 1 then 3: right, then top), x ≈ 0.605, y ≈ 1.386.
const GOLDEN: (u32, [u32; 3]) = (1000, [0x41200000, 0x3F1AE1C1, 0x3FB16AF4]);

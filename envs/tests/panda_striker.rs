//! Panda-Striker: pinned sizes, kinematics against the simulated multibody, joint
//! tracking and limits, a hit into a wall, a golden descriptor and descriptor diversity.

mod common;

use common::lcg_params;
use poms_envs::panda::PandaStriker;
use poms_envs::panda::kinematics::{self, JOINTS, Q_MAX, Q_MIN, START_EE, START_Q};
use poms_envs::panda::striker::STEP_SECONDS;
use poms_envs::{EnvKind, Status, rollout};

fn spec() -> poms_envs::EnvSpec {
    EnvKind::PandaStriker.spec()
}

/// A policy whose action is the constant `bias` (all weights zero).
fn constant_action(bias: [f32; JOINTS]) -> Vec<f32> {
    common::constant_action(EnvKind::PandaStriker, &bias)
}

fn cell_of(descriptor: &[f32]) -> Vec<usize> {
    common::cell_of(EnvKind::PandaStriker, descriptor)
}

fn to_f64(q: [f32; JOINTS]) -> [f64; JOINTS] {
    q.map(f64::from)
}

#[test]
fn sizes_are_pinned() {
    let spec = spec();
    assert_eq!(spec.param_count(), 2087);
    assert_eq!(spec.cell_count(), 17 * 30 * 30);
    assert_eq!(spec.cell_count(), 15_300);
    assert_eq!((spec.obs_dim, spec.action_dim), (24, 7));
    assert_eq!(spec.max_steps, 1000);
    assert_eq!(
        "panda-striker".parse::<EnvKind>(),
        Ok(EnvKind::PandaStriker)
    );
}

/// Largest distance between each simulated link body's position / axes and the DH frame
/// forward kinematics predicts for the joint coordinates the simulation reports.
fn fk_mismatch(env: &PandaStriker) -> (f64, f64) {
    let q = to_f64(env.arm().positions(env.world()));
    let frames = kinematics::link_frames(&q);
    let (mut pos_err, mut axis_err) = (0.0f64, 0.0f64);
    for (i, handle) in env.arm().links.iter().enumerate() {
        let body = &env.world().bodies[*handle];
        let p = body.translation();
        let d = [p.x, p.y, p.z]
            .iter()
            .zip(frames[i].pos)
            .map(|(a, b)| (f64::from(*a) - b).powi(2))
            .sum::<f64>()
            .sqrt();
        pos_err = pos_err.max(d);
        let rot = body.rotation();
        for (axis, unit) in [
            (0, rapier3d::math::Vector::X),
            (2, rapier3d::math::Vector::Z),
        ] {
            let sim = rot * unit;
            let fk = frames[i].axis(axis);
            let d = [sim.x, sim.y, sim.z]
                .iter()
                .zip(fk)
                .map(|(a, b)| (f64::from(*a) - b).powi(2))
                .sum::<f64>()
                .sqrt();
            axis_err = axis_err.max(d);
        }
    }
    (pos_err, axis_err)
}

#[test]
fn forward_kinematics_matches_the_simulated_links() {
    // The start pose, then three configurations reached by driving all joints.
    let mut env = PandaStriker::new();
    let (p, a) = fk_mismatch(&env);
    assert!(p < 1e-5 && a < 1e-5, "start: {p} m, {a}");
    let commands: [[f32; JOINTS]; 3] = [
        [0.5, -0.3, 0.4, 0.6, -0.8, -0.7, 1.0],
        [-0.9, 0.4, -0.6, -0.3, 0.9, 0.2, -1.2],
        [0.2, 0.5, 0.7, 0.4, 0.3, -0.6, 0.5],
    ];
    for (n, command) in commands.iter().enumerate() {
        for _ in 0..40 {
            env.step_joint_velocities(command);
        }
        let q = env.arm().positions(env.world());
        assert!(
            q.iter()
                .zip(START_Q)
                .any(|(a, b)| (f64::from(*a) - b).abs() > 0.3),
            "the arm moved: {q:?}"
        );
        let (p, a) = fk_mismatch(&env);
        assert!(p < 1e-4 && a < 1e-4, "configuration {n} {q:?}: {p} m, {a}");
    }
    // The flange as simulated agrees with the kinematic flange too.
    let q = to_f64(env.arm().positions(env.world()));
    let fk = kinematics::flange(&q).pos;
    let sim = env.arm().flange_pose(env.world()).translation;
    let d = ((f64::from(sim.x) - fk[0]).powi(2)
        + (f64::from(sim.y) - fk[1]).powi(2)
        + (f64::from(sim.z) - fk[2]).powi(2))
    .sqrt();
    assert!(d < 1e-4, "flange {d} m");
}

#[test]
fn start_pose_puts_the_end_effector_behind_the_ball() {
    let env = PandaStriker::new();
    let ee = env.arm().flange_pose(env.world()).translation;
    let d = ((f64::from(ee.x) - START_EE[0]).powi(2)
        + (f64::from(ee.y) - START_EE[1]).powi(2)
        + (f64::from(ee.z) - START_EE[2]).powi(2))
    .sqrt();
    assert!(d < 0.01, "end effector at {ee:?}, {d} m from the target");
    // The paddle faces the ball: its normal (flange x) is world +y.
    let normal = env.arm().flange_pose(env.world()).rotation * rapier3d::math::Vector::X;
    assert!(normal.y > 0.999, "paddle normal {normal:?}");
    let ball = env.world().bodies[env.ball()].translation();
    assert!((ball.y - 0.55).abs() < 1e-6 && ball.x == 0.0);
}

/// Commands joint `k` alone at `speed` rad/s for `steps` steps from the start pose.
fn drive_joint(k: usize, speed: f32, steps: usize) -> (PandaStriker, [f32; JOINTS]) {
    let mut env = PandaStriker::new();
    let q0 = env.arm().positions(env.world());
    let mut command = [0.0f32; JOINTS];
    command[k] = speed;
    for _ in 0..steps {
        env.step_joint_velocities(&command);
    }
    (env, q0)
}

#[test]
fn each_joint_tracks_a_commanded_velocity_within_5_percent_over_a_second() {
    let steps = (1.0 / STEP_SECONDS).round() as usize; // 61 steps = 1.0065 s
    let seconds = steps as f32 * STEP_SECONDS;
    for k in 0..JOINTS {
        // 1 rad/s towards the farther limit, so no limit is reached within the second.
        let towards_max = Q_MAX[k] - START_Q[k] > START_Q[k] - Q_MIN[k];
        let speed = if towards_max { 1.0 } else { -1.0 };
        let (env, q0) = drive_joint(k, speed, steps);
        let q1 = env.arm().positions(env.world());
        let mean = (q1[k] - q0[k]) / seconds;
        let error = (mean - speed).abs() / speed.abs();
        println!(
            "joint {}: mean velocity {mean:.6} rad/s, error {:.4}%",
            k + 1,
            100.0 * error
        );
        assert!(error < 0.05, "joint {k}: mean velocity {mean}");
        let reported = env.arm().velocities(env.world())[k];
        assert!(
            (reported - speed).abs() < 0.05,
            "joint {k}: reported {reported}"
        );
        for j in (0..JOINTS).filter(|j| *j != k) {
            assert!(
                (q1[j] - q0[j]).abs() < 1e-5,
                "joint {j} moved while {k} was driven"
            );
        }
    }
}

#[test]
fn joints_stop_at_their_limits() {
    for k in 0..JOINTS {
        for towards_max in [false, true] {
            // Full speed for 3.5 s: long enough to reach either limit from the start pose.
            let speed = kinematics::VELOCITY_LIMIT[k] as f32;
            let speed = if towards_max { speed } else { -speed };
            let (env, _) = drive_joint(k, speed, (3.5 / STEP_SECONDS) as usize);
            let q = f64::from(env.arm().positions(env.world())[k]);
            let limit = if towards_max { Q_MAX[k] } else { Q_MIN[k] };
            assert!(
                (q - limit).abs() < 1e-4,
                "joint {k} ended at {q}, limit {limit}"
            );
            assert!(
                q >= Q_MIN[k] - 1e-5 && q <= Q_MAX[k] + 1e-5,
                "joint {k} beyond its limit: {q}"
            );
        }
    }
}

/// The constant action whose joint velocities move the end effector along `direction`
/// (world x, y, z) at the start pose: the pseudo-inverse of the position Jacobian,
/// scaled so the largest action component is `peak`.
fn action_towards(direction: [f64; 3], peak: f64) -> [f32; JOINTS] {
    let h = 1e-6;
    let p0 = kinematics::flange(&START_Q).pos;
    let mut jac = [[0.0; JOINTS]; 3];
    for j in 0..JOINTS {
        let mut q = START_Q;
        q[j] += h;
        let p = kinematics::flange(&q).pos;
        for r in 0..3 {
            jac[r][j] = (p[r] - p0[r]) / h;
        }
    }
    // dq = Jᵀ (J Jᵀ)⁻¹ v, solved by Cramer's rule on the 3 × 3 system.
    let mut m = [[0.0; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            m[r][c] = (0..JOINTS).map(|k| jac[r][k] * jac[c][k]).sum();
        }
    }
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&m);
    let y: [f64; 3] = std::array::from_fn(|i| {
        let mut mi = m;
        for r in 0..3 {
            mi[r][i] = direction[r];
        }
        det(&mi) / d
    });
    let dq: [f64; JOINTS] = std::array::from_fn(|k| (0..3).map(|r| jac[r][k] * y[r]).sum());
    let actions: [f64; JOINTS] = std::array::from_fn(|k| dq[k] / kinematics::VELOCITY_LIMIT[k]);
    let max = actions.iter().fold(0.0f64, |m, a| m.max(a.abs()));
    actions.map(|a| (a / max * peak) as f32)
}

#[test]
fn paddle_driven_forward_hits_the_ball_into_the_far_wall() {
    let action = action_towards([0.0, 1.0, 0.0], 0.5);
    let evaluation = rollout(&spec(), &constant_action(action), 0);
    println!("forward: {evaluation:?}");
    assert_eq!(evaluation.status, Status::Ok);
    assert!(evaluation.steps > 100, "the ball moved: {evaluation:?}");
    let [class, x, y] = evaluation.descriptor[..] else {
        panic!("three descriptor values");
    };
    // Only the far wall (index 3) is touched: class 1 + 3. The ball, pushed straight
    // ahead, bounces off it and rolls to rest in the far half of the tray.
    assert_eq!(class, 4.0);
    assert!(x.abs() < 0.05, "x = {x}");
    assert!((1.0..1.41).contains(&y), "y = {y}");
}

#[test]
fn paddle_swept_diagonally_hits_the_right_wall_then_the_far_wall() {
    let action = action_towards([1.0, 0.4, 0.0], 0.6);
    let evaluation = rollout(&spec(), &constant_action(action), 0);
    println!("diagonal: {evaluation:?}");
    assert_eq!(evaluation.status, Status::Ok);
    // Walls 1 (right, +x) then 3 (far): class 5 + 1 * 3 + 2.
    assert_eq!(evaluation.descriptor[0], 10.0);
    let cell = cell_of(&evaluation.descriptor);
    assert!(cell[1] >= 15, "ball ends on the right half: {cell:?}");
    // A gentler sweep touches only the right wall.
    let action = action_towards([1.0, 0.4, 0.0], 0.3);
    let evaluation = rollout(&spec(), &constant_action(action), 0);
    println!("gentle diagonal: {evaluation:?}");
    assert_eq!(evaluation.descriptor[0], 2.0);
}

#[test]
fn a_still_arm_ends_the_episode_when_acting_stops() {
    let evaluation = rollout(&spec(), &constant_action([0.0; JOINTS]), 0);
    assert_eq!(evaluation.status, Status::Ok);
    assert_eq!(evaluation.steps, 100);
    let [class, x, y] = evaluation.descriptor[..] else {
        panic!("three descriptor values");
    };
    assert_eq!(class, 0.0);
    assert!(
        x.abs() < 1e-4 && (y - 0.55).abs() < 1e-4,
        "ball at ({x}, {y})"
    );
}

#[test]
fn the_arm_holds_still_after_the_acting_phase() {
    let spec = spec();
    let params = lcg_params(spec.param_count(), 0);
    let (evaluation, trace) = poms_envs::rollout_traced(&spec, &params, 0);
    assert!(evaluation.steps > 150, "{evaluation:?}");
    // trace[i] is the state after step i: [ee x, ee y, ball x, ball y].
    assert_ne!(trace[1][..2], trace[100][..2], "the arm moves while acting");
    for points in &trace[100..] {
        let moved = (points[0] - trace[100][0]).hypot(points[1] - trace[100][1]);
        assert!(moved < 1e-6, "the arm holds still: moved {moved} m");
    }
    let last = &trace[trace.len() - 1];
    assert_ne!(
        last[2..],
        trace[100][2..],
        "the ball keeps rolling after step 100"
    );
}

#[test]
fn non_finite_or_misshapen_parameters_are_invalid_input() {
    common::assert_bad_params_are_invalid_input(EnvKind::PandaStriker);
}

#[test]
fn huge_parameters_never_panic() {
    common::assert_huge_params_never_panic(EnvKind::PandaStriker);
}

/// Golden test: fixed pseudo-random parameters must keep landing on the same descriptor.
/// If this fails, the physics or the policy changed: every stored archive is affected.
#[test]
fn golden_descriptor() {
    let spec = spec();
    let params = lcg_params(spec.param_count(), 0);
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

/// Steps and descriptor bits: class 15 (walls 3 then 1: far, then right),
/// x ≈ 0.4465, y ≈ 0.9499.
const GOLDEN: (u32, [u32; 3]) = (705, [0x41700000, 0x3EE49F4F, 0x3F732D4C]);

#[test]
fn random_policies_spread_over_every_descriptor_axis() {
    let spread = common::spread(EnvKind::PandaStriker, 300, 1000);
    let counts = spread.counts();
    println!(
        "ok {}/300, distinct cells {}, distinct bins per axis {counts:?}, classes {:?}",
        spread.ok,
        spread.cells.len(),
        spread.bins[0]
    );
    assert!(spread.ok >= 290, "{} of 300 rollouts ok", spread.ok);
    for (axis, count) in counts.iter().enumerate() {
        assert!(*count > 1, "axis {axis}: {count} bins");
    }
}

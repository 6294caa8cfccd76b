//! The Panda-Striker task: the arm acts for 100 steps, its paddle (hopefully) hits the
//! ball, and the descriptor is which walls of the tray the ball touched and where it came
//! to rest.
//!
//! Layout (metres, world z up, arm base at the origin on the table top z = 0): the ball
//! starts at (0, 0.55) resting on the table, the flange 5 cm behind it at
//! (0, 0.5, 0.01). The tray's walls enclose ball centres x ∈ [-0.46, 0.46],
//! y ∈ [0.32, 1.41]: their inner faces stand one ball radius further out. Walls are 30 cm
//! tall (a ball scooped up by the paddle stays in), the ball has CCD, and the table top
//! extends well beyond the tray all the same. The arm collides with the ball only.
//!
//! Observation (24): joint positions q1..q7 (rad), joint velocities (rad/s), flange
//! position (m), flange orientation as intrinsic XYZ Euler angles (glam's
//! `EulerRot::XYZ`, rad; at the start (π, 0, -π/2), so the first angle sits at the ±π
//! wrap), ball x, y (m) and vx, vy (m/s).
//!
//! Descriptor (raw, binned by the archive): wall-contact class (17, shared with
//! 2D-Striker: 0 left -x, 1 right +x, 2 near -y, 3 far +y), ball x and y at the end.
//!
//! The episode ends as in 2D-Striker: once the ball has moved and its planar speed falls
//! below [`STOP_SPEED`], or when it never moved by the end of the acting phase, or at
//! [`MAX_STEPS`].

use rapier3d::parry::glamx::EulerRot;
use rapier3d::prelude::*;

use super::arm::{Arm, BALL_GROUP, SCENERY_GROUP};
use super::kinematics::{self, JOINTS, VELOCITY_LIMIT};
use crate::scene::spatial::{self, Shown};
use crate::scene::{Pose, Role, Scene, View};
use crate::spec::{DescriptorAxis, EnvKind, EnvSpec};
use crate::task::{StepOutcome, Task};
use crate::wall_contacts::{CLASS_COUNT, WallContacts};

/// Simulation step, seconds.
pub const STEP_SECONDS: f32 = 0.0165;
/// Gravity along world z, m/s².
pub const GRAVITY: f32 = -9.81;
/// Steps during which the policy drives the arm; afterwards it holds still.
pub const ACTING_STEPS: u32 = 100;
/// Episode cap.
pub const MAX_STEPS: u32 = 1000;
/// Planar ball speed (m/s) below which a ball that has moved counts as stopped.
pub const STOP_SPEED: f32 = 0.01;

/// Ball radius, metres.
pub const BALL_RADIUS: f32 = 0.025;
/// Ball start (x, y) on the table.
pub const BALL_START: (f32, f32) = (0.0, 0.55);
/// A solid 52 g ball (density 800 kg/m³).
const BALL_DENSITY: f32 = 800.0;
const BALL_FRICTION: f32 = 0.3;
const BALL_RESTITUTION: f32 = 0.8;
/// Rapier has no rolling resistance; linear and angular damping stand in for it so a
/// struck ball rolls to rest within the episode.
const BALL_LINEAR_DAMPING: f32 = 0.3;
const BALL_ANGULAR_DAMPING: f32 = 0.3;

/// Range of ball centres the descriptor covers (and the walls enclose).
pub const X_RANGE: (f32, f32) = (-0.46, 0.46);
/// See [`X_RANGE`].
pub const Y_RANGE: (f32, f32) = (0.32, 1.41);
const WALL_HALF_THICKNESS: f32 = 0.05;
/// Walls 30 cm tall: the arm passes through them (it collides only with the ball), and a
/// ball scooped up by the paddle stays in the tray.
const WALL_HALF_HEIGHT: f32 = 0.15;
const WALL_RESTITUTION: f32 = 0.8;
const TABLE_FRICTION: f32 = 0.5;

static GRID: [DescriptorAxis; 3] = [
    DescriptorAxis {
        name: "wall_class",
        low: 0.0,
        high: CLASS_COUNT as f64,
        bins: CLASS_COUNT,
    },
    DescriptorAxis {
        name: "ball_x",
        low: X_RANGE.0 as f64,
        high: X_RANGE.1 as f64,
        bins: 30,
    },
    DescriptorAxis {
        name: "ball_y",
        low: Y_RANGE.0 as f64,
        high: Y_RANGE.1 as f64,
        bins: 30,
    },
];

/// The published spec: obs 24, action 7, grid 17 × 30 × 30.
pub fn spec() -> EnvSpec {
    EnvSpec {
        kind: EnvKind::PandaStriker,
        obs_dim: 24,
        action_dim: JOINTS,
        max_steps: MAX_STEPS,
        grid: &GRID,
    }
}

/// One Panda-Striker episode.
pub struct PandaStriker {
    world: PhysicsWorld,
    /// The fixed body holding the table top and the tray's walls (for scenes).
    table: RigidBodyHandle,
    arm: Arm,
    ball: RigidBodyHandle,
    ball_collider: ColliderHandle,
    /// Wall colliders in descriptor order: left (-x), right (+x), near (-y), far (+y).
    walls: [ColliderHandle; 4],
    contacts: WallContacts,
    steps: u32,
    ball_moved: bool,
}

impl std::fmt::Debug for PandaStriker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PandaStriker")
            .field("steps", &self.steps)
            .field("contacts", &self.contacts)
            .finish_non_exhaustive()
    }
}

impl Default for PandaStriker {
    fn default() -> Self {
        Self::new()
    }
}

impl PandaStriker {
    /// The table and arm at the fixed start state.
    pub fn new() -> Self {
        Self::with_configuration(&kinematics::START_Q)
    }

    /// As [`PandaStriker::new`] with the arm starting at `q` (for tests).
    pub fn with_configuration(q: &[f64; JOINTS]) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, GRAVITY);
        world.integration_parameters.dt = STEP_SECONDS;

        let scenery = InteractionGroups::new(SCENERY_GROUP, BALL_GROUP, InteractionTestMode::And);
        let table = world.insert_body(RigidBodyBuilder::fixed());
        world.insert_collider(
            ColliderBuilder::cuboid(1.5, 1.5, 0.05)
                .translation(Vector::new(0.0, 0.6, -0.05))
                .friction(TABLE_FRICTION)
                .collision_groups(scenery),
            Some(table),
        );
        let inner_x = X_RANGE.1 + BALL_RADIUS;
        let (inner_near, inner_far) = (Y_RANGE.0 - BALL_RADIUS, Y_RANGE.1 + BALL_RADIUS);
        let mid_y = 0.5 * (inner_near + inner_far);
        let half_len_y = 0.5 * (inner_far - inner_near) + 2.0 * WALL_HALF_THICKNESS;
        let half_len_x = inner_x + 2.0 * WALL_HALF_THICKNESS;
        let t = WALL_HALF_THICKNESS;
        let wall_shapes = [
            (Vector::new(-inner_x - t, mid_y, 0.0), t, half_len_y),
            (Vector::new(inner_x + t, mid_y, 0.0), t, half_len_y),
            (Vector::new(0.0, inner_near - t, 0.0), half_len_x, t),
            (Vector::new(0.0, inner_far + t, 0.0), half_len_x, t),
        ];
        let walls = wall_shapes.map(|(centre, hx, hy)| {
            world.insert_collider(
                ColliderBuilder::cuboid(hx, hy, WALL_HALF_HEIGHT)
                    .translation(centre + Vector::new(0.0, 0.0, WALL_HALF_HEIGHT))
                    .restitution(WALL_RESTITUTION)
                    .collision_groups(scenery),
                Some(table),
            )
        });

        let arm = Arm::new(&mut world, q);

        let ball_groups = InteractionGroups::new(
            BALL_GROUP,
            SCENERY_GROUP | super::arm::ARM_GROUP,
            InteractionTestMode::And,
        );
        let (ball, ball_collider) = world.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(BALL_START.0, BALL_START.1, BALL_RADIUS))
                .linear_damping(BALL_LINEAR_DAMPING)
                .angular_damping(BALL_ANGULAR_DAMPING)
                // A hard strike sends the ball at up to ~3.7 m/s, 6 cm per step: CCD keeps
                // it from tunnelling through a wall.
                .ccd_enabled(true)
                .can_sleep(false),
            ColliderBuilder::ball(BALL_RADIUS)
                .density(BALL_DENSITY)
                .friction(BALL_FRICTION)
                .restitution(BALL_RESTITUTION)
                .collision_groups(ball_groups),
        );
        Self {
            world,
            table,
            arm,
            ball,
            ball_collider,
            walls,
            contacts: WallContacts::default(),
            steps: 0,
            ball_moved: false,
        }
    }

    /// The physics world (for tests and renders).
    pub fn world(&self) -> &PhysicsWorld {
        &self.world
    }

    /// The arm (for tests and renders).
    pub fn arm(&self) -> &Arm {
        &self.arm
    }

    /// The ball's rigid body.
    pub fn ball(&self) -> RigidBodyHandle {
        self.ball
    }

    /// Commands raw joint velocities (rad/s, still clipped at the joint limits) and
    /// steps once, bypassing the action scaling and the acting phase (for tests).
    pub fn step_joint_velocities(&mut self, velocity: &[f32; JOINTS]) {
        self.arm.command(&mut self.world, velocity);
        self.world.step();
    }

    /// How the bodies are shown in scenes: the table (with the tray), the arm's base and
    /// links (the paddle is on link 7), the ball.
    fn shown(&self) -> Vec<Shown> {
        const LINKS: [&str; JOINTS] = [
            "link 1", "link 2", "link 3", "link 4", "link 5", "link 6", "link 7",
        ];
        let shown = |handle, name, role| Shown { handle, name, role };
        std::iter::once(shown(self.table, "table", Role::Arena))
            .chain(std::iter::once(shown(self.arm.base, "base", Role::Robot)))
            .chain(
                self.arm
                    .links
                    .iter()
                    .zip(LINKS)
                    .map(|(link, name)| shown(*link, name, Role::Robot)),
            )
            .chain(std::iter::once(shown(self.ball, "ball", Role::Object)))
            .collect()
    }

    fn record_wall_contacts(&mut self) {
        for (index, wall) in self.walls.iter().enumerate() {
            let touching = self
                .world
                .contact_pair(self.ball_collider, *wall)
                .is_some_and(|pair| pair.has_any_active_contact());
            if touching {
                self.contacts.touch(index as u8);
            }
        }
    }
}

impl Task for PandaStriker {
    fn observe(&self, observation: &mut [f32]) {
        let q = self.arm.positions(&self.world);
        let qd = self.arm.velocities(&self.world);
        let ee = self.arm.flange_pose(&self.world);
        let (roll, pitch, yaw) = ee.rotation.to_euler(EulerRot::XYZ);
        let ball = &self.world.bodies[self.ball];
        let (p, v) = (ball.translation(), ball.linvel());
        observation[..JOINTS].copy_from_slice(&q);
        observation[JOINTS..2 * JOINTS].copy_from_slice(&qd);
        observation[2 * JOINTS..].copy_from_slice(&[
            ee.translation.x,
            ee.translation.y,
            ee.translation.z,
            roll,
            pitch,
            yaw,
            p.x,
            p.y,
            v.x,
            v.y,
        ]);
    }

    fn step(&mut self, action: &[f32]) -> StepOutcome {
        if self.steps < ACTING_STEPS {
            let command: [f32; JOINTS] =
                std::array::from_fn(|k| action[k].clamp(-1.0, 1.0) * VELOCITY_LIMIT[k] as f32);
            self.arm.command(&mut self.world, &command);
        } else {
            self.arm.freeze(&mut self.world);
        }
        self.world.step();
        self.steps += 1;
        self.record_wall_contacts();

        let ball = &self.world.bodies[self.ball];
        let arm_ok = self
            .arm
            .positions(&self.world)
            .iter()
            .all(|q| q.is_finite());
        if !ball.translation().is_finite() || !ball.linvel().is_finite() || !arm_ok {
            return StepOutcome::Diverged;
        }
        let v = ball.linvel();
        let speed = v.x.hypot(v.y);
        if speed > STOP_SPEED {
            self.ball_moved = true;
        }
        let ball_stopped = self.ball_moved && speed < STOP_SPEED;
        let nothing_moves = !self.ball_moved && self.steps >= ACTING_STEPS;
        if ball_stopped || nothing_moves {
            StepOutcome::Done
        } else {
            StepOutcome::Running
        }
    }

    fn descriptor(&self) -> Vec<f32> {
        let p = self.world.bodies[self.ball].translation();
        vec![f32::from(self.contacts.class()), p.x, p.y]
    }

    fn trace_points(&self) -> Vec<f32> {
        let ee = self.arm.flange_pose(&self.world).translation;
        let p = self.world.bodies[self.ball].translation();
        vec![ee.x, ee.y, p.x, p.y]
    }

    fn scene(&self) -> Scene {
        // The tray's outer faces: a picture shows the whole tray, not the whole table.
        let t = f64::from(2.0 * WALL_HALF_THICKNESS);
        let r = f64::from(BALL_RADIUS);
        let (x0, x1) = (f64::from(X_RANGE.0), f64::from(X_RANGE.1));
        let (y0, y1) = (f64::from(Y_RANGE.0), f64::from(Y_RANGE.1));
        let focus = [[x0 - r - t, y0 - r - t], [x1 + r + t, y1 + r + t]];
        spatial::scene(
            &self.world,
            View::Top,
            STEP_SECONDS,
            &self.shown(),
            Some(focus),
        )
    }

    fn poses(&self, out: &mut Vec<Pose>) {
        spatial::poses(&self.world, &self.shown(), out);
    }
}

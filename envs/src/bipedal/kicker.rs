//! Bipedal-Kicker: the walker on flat ground with a ball in front of it.
//!
//! The walker starts at terrain vertex 95 with no push; a ball is dropped from just above
//! the ground at vertex 100. The walker acts for [`ACTING_STEPS`] steps, then its motors
//! give no torque. The episode ends once the ball, having moved, has come to rest
//! (|vx| ≤ 0.25), or after [`MAX_STEPS`] steps. The task has no randomness: the seed is
//! ignored.
//!
//! Descriptor (grid 200 × 50): the ball's final x over [start, start + 20] and its
//! highest centre y over [4, 7].

use rapier2d::prelude::*;

use super::terrain::Terrain;
use super::walker_body::{WALKER_OBS, WalkerBody, groups};
use super::{FPS, MAX_STEPS, SCALE, TERRAIN_HEIGHT, TERRAIN_STEP};
use crate::scene::planar::{self, Shown};
use crate::scene::{Pose, Role, Scene, View};
use crate::spec::{DescriptorAxis, EnvKind, EnvSpec};
use crate::task::{StepOutcome, Task};

/// Ground friction.
const TERRAIN_FRICTION: f32 = 0.9;
/// Terrain vertex under the hull at the start.
const WALKER_START_VERTEX: f32 = 95.0;
/// Terrain vertex under the ball at the start.
const BALL_START_VERTEX: f32 = 100.0;
/// Ball radius, world units.
pub const BALL_RADIUS: f32 = 10.0 / SCALE;
const BALL_DENSITY: f32 = 0.5;
const BALL_FRICTION: f32 = 0.1;
const BALL_RESTITUTION: f32 = 0.7;
const BALL_LINEAR_DAMPING: f32 = 1.0;
/// Gap under the ball when it is dropped, world units.
const BALL_DROP_GAP: f32 = 0.02;
/// Ball x at the start, world units.
pub const BALL_START_X: f32 = BALL_START_VERTEX * TERRAIN_STEP;
/// Ball centre y at the start, world units.
pub const BALL_START_Y: f32 = TERRAIN_HEIGHT + BALL_RADIUS + BALL_DROP_GAP;
/// Steps during which the policy drives the walker.
pub const ACTING_STEPS: u32 = 100;
/// Horizontal ball speed, world units/s, above which the ball counts as moving and at or
/// below which a ball that has moved counts as at rest.
const REST_SPEED: f32 = 0.25;
/// Length of the final-x descriptor range beyond the ball's start, world units.
const BALL_X_SPAN: f32 = 20.0;
/// Range of the maximum-height descriptor, world units.
const BALL_Y_RANGE: (f64, f64) = (4.0, 7.0);

static GRID: [DescriptorAxis; 2] = [
    DescriptorAxis {
        name: "final_ball_x",
        low: BALL_START_X as f64,
        high: BALL_START_X as f64 + BALL_X_SPAN as f64,
        bins: 200,
    },
    DescriptorAxis {
        name: "max_ball_y",
        low: BALL_Y_RANGE.0,
        high: BALL_Y_RANGE.1,
        bins: 50,
    },
];

/// The published spec: obs 30, action 4, grid 200 × 50.
pub fn spec() -> EnvSpec {
    EnvSpec {
        kind: EnvKind::BipedalKicker,
        obs_dim: WALKER_OBS + 4,
        action_dim: 4,
        max_steps: MAX_STEPS,
        grid: &GRID,
    }
}

/// One Bipedal-Kicker episode.
pub struct BipedalKicker {
    world: PhysicsWorld,
    body: WalkerBody,
    ground: ColliderHandle,
    ball: RigidBodyHandle,
    steps: u32,
    ball_moved: bool,
    max_ball_y: f32,
}

impl std::fmt::Debug for BipedalKicker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BipedalKicker")
            .field("steps", &self.steps)
            .field("ball", &self.world.bodies[self.ball].translation())
            .field("ball_moved", &self.ball_moved)
            .field("max_ball_y", &self.max_ball_y)
            .finish_non_exhaustive()
    }
}

impl Default for BipedalKicker {
    fn default() -> Self {
        Self::new()
    }
}

impl BipedalKicker {
    /// The (only) task instance.
    pub fn new() -> Self {
        let terrain = Terrain::flat();
        let mut world = PhysicsWorld::new();
        super::configure(&mut world);
        let ground = terrain.insert(&mut world, TERRAIN_FRICTION);
        let body = WalkerBody::build(
            &mut world,
            WALKER_START_VERTEX * TERRAIN_STEP,
            TERRAIN_HEIGHT,
        );
        let (ball, _) = world.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(BALL_START_X, BALL_START_Y))
                .linear_damping(BALL_LINEAR_DAMPING)
                .can_sleep(false),
            ColliderBuilder::ball(BALL_RADIUS)
                .density(BALL_DENSITY)
                .friction(BALL_FRICTION)
                .restitution(BALL_RESTITUTION)
                .friction_combine_rule(CoefficientCombineRule::GeometricMean)
                .restitution_combine_rule(CoefficientCombineRule::Max)
                .collision_groups(groups::ball()),
        );
        Self {
            world,
            body,
            ground,
            ball,
            steps: 0,
            ball_moved: false,
            max_ball_y: BALL_START_Y,
        }
    }
}

impl Task for BipedalKicker {
    fn observe(&self, observation: &mut [f32]) {
        self.body
            .observe(&self.world, self.ground, &mut observation[..WALKER_OBS]);
        let ball = &self.world.bodies[self.ball];
        let (p, v) = (ball.translation(), ball.linvel());
        observation[WALKER_OBS..].copy_from_slice(&[p.x, p.y, v.x, v.y]);
    }

    fn step(&mut self, action: &[f32]) -> StepOutcome {
        if self.steps < ACTING_STEPS {
            self.body.drive(&mut self.world, action);
        } else if self.steps == ACTING_STEPS {
            self.body.drive(&mut self.world, &[0.0; 4]);
        }
        self.world.step();
        self.steps += 1;
        let ball = &self.world.bodies[self.ball];
        let (p, v) = (ball.translation(), ball.linvel());
        if !self.body.is_finite(&self.world) || !p.is_finite() || !v.is_finite() {
            return StepOutcome::Diverged;
        }
        self.max_ball_y = self.max_ball_y.max(p.y);
        if v.x.abs() > REST_SPEED {
            self.ball_moved = true;
            StepOutcome::Running
        } else if self.ball_moved {
            StepOutcome::Done
        } else {
            StepOutcome::Running
        }
    }

    fn descriptor(&self) -> Vec<f32> {
        vec![
            self.world.bodies[self.ball].translation().x,
            self.max_ball_y,
        ]
    }

    fn trace_points(&self) -> Vec<f32> {
        let mut points = Vec::with_capacity(12);
        self.body.trace_points(&self.world, &mut points);
        let ball = self.world.bodies[self.ball].translation();
        points.extend([ball.x, ball.y]);
        points
    }

    fn scene(&self) -> Scene {
        planar::scene(&self.world, View::Side, 1.0 / FPS, &self.shown(), None)
    }

    fn poses(&self, out: &mut Vec<Pose>) {
        planar::poses(&self.world, View::Side, &self.shown(), out);
    }
}

impl BipedalKicker {
    fn shown(&self) -> Vec<Shown> {
        let ball = Shown::new(self.ball, "ball", Role::Object);
        super::shown_bodies(&self.world, self.ground, &self.body, Some(ball))
    }
}

//! Bipedal-Walker: the walker on seeded "grass" terrain, free to walk either way.
//!
//! The rollout seed fixes the task instance: a `ChaCha8Rng` (rand_chacha, seeded with
//! `seed_from_u64(seed)`) first draws the terrain (gym's generator), then the start push
//! `U(-5, 5)` N applied to the hull during the first step. The walker starts at vertex 100
//! (mid-terrain). The episode ends after [`MAX_STEPS`] steps, or earlier when the hull
//! touches the ground, leaves the terrain's walkable part, or stops moving.
//!
//! Descriptor (grid 5 × 100 × 10 × 10): the mean hull y over the steps clipped to
//! [4.5, 6.2]; the final hull x over the terrain; the fraction of steps each lower leg
//! touched the ground.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier2d::prelude::*;

use super::terrain::Terrain;
use super::walker_body::{WALKER_OBS, WalkerBody};
use super::{FPS, MAX_STEPS, TERRAIN_END, TERRAIN_STEP};
use crate::scene::planar;
use crate::scene::{Pose, Scene, View};
use crate::spec::{DescriptorAxis, EnvKind, EnvSpec};
use crate::task::{StepOutcome, Task};

/// Ground friction (gym's `FRICTION`).
const TERRAIN_FRICTION: f32 = 2.5;
/// Terrain vertex under the hull at the start.
const START_VERTEX: f32 = 100.0;
/// Largest start push, N (gym's `INITIAL_RANDOM`).
const INITIAL_RANDOM: f32 = 5.0;
/// Terrain vertices at each end that count as off the terrain (gym's `TERRAIN_GRASS`,
/// which gym uses at the far end; mirrored here since the walker may go either way).
const EDGE_VERTICES: f32 = 10.0;
/// Hull speed, world units/s, at or below which the walker counts as stopped.
const STOP_SPEED: f32 = 0.0005;
/// Range of the mean-hull-height descriptor, world units.
const HULL_Y_RANGE: (f32, f32) = (4.5, 6.2);

static GRID: [DescriptorAxis; 4] = [
    DescriptorAxis {
        name: "mean_hull_y",
        low: HULL_Y_RANGE.0 as f64,
        high: HULL_Y_RANGE.1 as f64,
        bins: 5,
    },
    DescriptorAxis {
        name: "final_hull_x",
        low: 0.0,
        high: TERRAIN_END as f64,
        bins: 100,
    },
    DescriptorAxis {
        name: "leg0_contact",
        low: 0.0,
        high: 1.0,
        bins: 10,
    },
    DescriptorAxis {
        name: "leg1_contact",
        low: 0.0,
        high: 1.0,
        bins: 10,
    },
];

/// The published spec: obs 26, action 4, grid 5 × 100 × 10 × 10.
pub fn spec() -> EnvSpec {
    EnvSpec {
        kind: EnvKind::BipedalWalker,
        obs_dim: WALKER_OBS,
        action_dim: 4,
        max_steps: MAX_STEPS,
        grid: &GRID,
    }
}

/// One Bipedal-Walker episode.
pub struct BipedalWalker {
    world: PhysicsWorld,
    body: WalkerBody,
    ground: ColliderHandle,
    steps: u32,
    hull_y_sum: f64,
    leg_contact_steps: [u32; 2],
}

impl std::fmt::Debug for BipedalWalker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BipedalWalker")
            .field("steps", &self.steps)
            .field("hull", &self.body.hull_position(&self.world))
            .field("leg_contact_steps", &self.leg_contact_steps)
            .finish_non_exhaustive()
    }
}

impl BipedalWalker {
    /// The task instance of `seed`: its terrain and start push.
    pub fn new(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let terrain = Terrain::grass(&mut rng);
        let push = rng.random_range(-INITIAL_RANDOM..INITIAL_RANDOM);

        let mut world = PhysicsWorld::new();
        super::configure(&mut world);
        let ground = terrain.insert(&mut world, TERRAIN_FRICTION);
        let x = START_VERTEX * TERRAIN_STEP;
        let ground_y = [x - TERRAIN_STEP, x, x + TERRAIN_STEP]
            .map(|x| terrain.height_at(x))
            .into_iter()
            .fold(f32::MIN, f32::max);
        let body = WalkerBody::build(&mut world, x, ground_y);
        body.push(&mut world, push);
        Self {
            world,
            body,
            ground,
            steps: 0,
            hull_y_sum: 0.0,
            leg_contact_steps: [0; 2],
        }
    }
}

impl Task for BipedalWalker {
    fn observe(&self, observation: &mut [f32]) {
        self.body.observe(&self.world, self.ground, observation);
    }

    fn step(&mut self, action: &[f32]) -> StepOutcome {
        self.body.drive(&mut self.world, action);
        self.world.step();
        if self.steps == 0 {
            self.body.clear_push(&mut self.world);
        }
        self.steps += 1;
        if !self.body.is_finite(&self.world) {
            return StepOutcome::Diverged;
        }
        let hull = self.body.hull_position(&self.world);
        self.hull_y_sum += f64::from(hull.y);
        let contacts = self.body.leg_contacts(&self.world, self.ground);
        for (count, touching) in self.leg_contact_steps.iter_mut().zip(contacts) {
            *count += u32::from(touching);
        }
        let off_terrain = !(EDGE_VERTICES * TERRAIN_STEP
            ..=TERRAIN_END - EDGE_VERTICES * TERRAIN_STEP)
            .contains(&hull.x);
        let fallen = self.body.hull_touches(&self.world, self.ground);
        let stopped = self.body.hull_speed(&self.world) <= STOP_SPEED;
        if fallen || off_terrain || stopped {
            StepOutcome::Done
        } else {
            StepOutcome::Running
        }
    }

    fn descriptor(&self) -> Vec<f32> {
        let steps = self.steps.max(1);
        let hull = self.body.hull_position(&self.world);
        let mean_y = if self.steps == 0 {
            hull.y
        } else {
            (self.hull_y_sum / f64::from(steps)) as f32
        };
        let fraction = |count: u32| count as f32 / steps as f32;
        vec![
            mean_y.clamp(HULL_Y_RANGE.0, HULL_Y_RANGE.1),
            hull.x,
            fraction(self.leg_contact_steps[0]),
            fraction(self.leg_contact_steps[1]),
        ]
    }

    fn trace_points(&self) -> Vec<f32> {
        let mut points = Vec::with_capacity(10);
        self.body.trace_points(&self.world, &mut points);
        points
    }

    fn scene(&self) -> Scene {
        planar::scene(
            &self.world,
            View::Side,
            1.0 / FPS,
            &super::shown_bodies(&self.world, self.ground, &self.body, None),
            None,
        )
    }

    fn poses(&self, out: &mut Vec<Pose>) {
        let shown = super::shown_bodies(&self.world, self.ground, &self.body, None);
        planar::poses(&self.world, View::Side, &shown, out);
    }
}

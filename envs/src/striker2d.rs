//! 2D-Striker: an air-hockey table seen from above (rapier2d, no gravity).
//!
//! A box striker, driven by the policy's velocity commands for the first 100 steps, hits
//! a puck; the descriptor is which walls the puck touched and where it came to rest.
//! Lengths are world units (the arena is 100 × 100); observations and descriptors use
//! the paper's normalised frame, x ∈ [-1, 1], y ∈ [-0.5, 1.5].

use rapier2d::prelude::*;

use crate::scene::planar::{self, Shown};
use crate::scene::{Pose, Role, Scene, View};
use crate::spec::{DescriptorAxis, EnvKind, EnvSpec};
use crate::task::{StepOutcome, Task};
use crate::wall_contacts::{CLASS_COUNT, WallContacts};

/// World units per normalised unit.
const SCALE: f32 = 50.0;
/// Half of the arena's side, world units.
const ARENA_HALF: f32 = 50.0;
const WALL_HALF_THICKNESS: f32 = 5.0;
const STRIKER_HALF_EXTENTS: (f32, f32) = (5.0, 2.5);
const STRIKER_DENSITY: f32 = 5.0;
const STRIKER_FRICTION: f32 = 0.1;
const STRIKER_LINEAR_DAMPING: f32 = 0.05;
const STRIKER_ANGULAR_DAMPING: f32 = 0.5;
/// Puck radius, world units.
pub const PUCK_RADIUS: f32 = 2.5;
const PUCK_DENSITY: f32 = 5.0;
const PUCK_FRICTION: f32 = 0.9;
const PUCK_RESTITUTION: f32 = 0.1;
const PUCK_LINEAR_DAMPING: f32 = 0.05;
/// Normalised start positions.
const PUCK_START: (f32, f32) = (0.0, 0.0);
const STRIKER_START: (f32, f32) = (0.0, -0.3);
/// Simulation step, seconds.
pub const STEP_SECONDS: f32 = 0.04;
/// Steps during which the policy drives the striker.
pub const ACTING_STEPS: u32 = 100;
/// Action → (vx, vy) in world units/s and ω in rad/s.
const ACTION_SCALE: [f32; 3] = [10.0, 10.0, 1.0];
/// Puck speed, normalised units per second, below which a moving puck counts as stopped.
const STOP_SPEED: f32 = 0.009;
/// Episode cap.
pub const MAX_STEPS: u32 = 1000;

/// Puck-centre range of the position descriptor: the arena less the puck radius.
const X_RANGE: (f64, f64) = (
    -1.0 + (PUCK_RADIUS / SCALE) as f64,
    1.0 - (PUCK_RADIUS / SCALE) as f64,
);
const Y_RANGE: (f64, f64) = (
    -0.5 + (PUCK_RADIUS / SCALE) as f64,
    1.5 - (PUCK_RADIUS / SCALE) as f64,
);

static GRID: [DescriptorAxis; 3] = [
    DescriptorAxis {
        name: "wall_class",
        low: 0.0,
        high: CLASS_COUNT as f64,
        bins: CLASS_COUNT,
    },
    DescriptorAxis {
        name: "puck_x",
        low: X_RANGE.0,
        high: X_RANGE.1,
        bins: 30,
    },
    DescriptorAxis {
        name: "puck_y",
        low: Y_RANGE.0,
        high: Y_RANGE.1,
        bins: 30,
    },
];

/// The published spec: obs 14, action 3, grid 17 × 30 × 30.
pub fn spec() -> EnvSpec {
    EnvSpec {
        kind: EnvKind::Striker2d,
        obs_dim: 14,
        action_dim: 3,
        max_steps: MAX_STEPS,
        grid: &GRID,
    }
}

fn to_world(nx: f32, ny: f32) -> Vector {
    Vector::new(nx * SCALE, (ny - 0.5) * SCALE)
}

fn to_normalised(p: Vector) -> (f32, f32) {
    (p.x / SCALE, p.y / SCALE + 0.5)
}

/// One 2D-Striker episode.
pub struct Striker2d {
    world: PhysicsWorld,
    /// The fixed body holding the walls (for scenes).
    table: RigidBodyHandle,
    striker: RigidBodyHandle,
    puck: RigidBodyHandle,
    puck_collider: ColliderHandle,
    /// Wall colliders in descriptor order: left, right, bottom, top.
    walls: [ColliderHandle; 4],
    contacts: WallContacts,
    steps: u32,
    puck_moved: bool,
}

impl std::fmt::Debug for Striker2d {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Striker2d")
            .field("steps", &self.steps)
            .field("contacts", &self.contacts)
            .finish_non_exhaustive()
    }
}

impl Default for Striker2d {
    fn default() -> Self {
        Self::new()
    }
}

impl Striker2d {
    /// The table at its fixed start state.
    pub fn new() -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::ZERO;
        world.integration_parameters.dt = STEP_SECONDS;

        let table = world.insert_body(RigidBodyBuilder::fixed());
        let reach = ARENA_HALF + WALL_HALF_THICKNESS;
        let long = ARENA_HALF + 2.0 * WALL_HALF_THICKNESS;
        let wall_shapes = [
            (Vector::new(-reach, 0.0), WALL_HALF_THICKNESS, long),
            (Vector::new(reach, 0.0), WALL_HALF_THICKNESS, long),
            (Vector::new(0.0, -reach), long, WALL_HALF_THICKNESS),
            (Vector::new(0.0, reach), long, WALL_HALF_THICKNESS),
        ];
        let walls = wall_shapes.map(|(centre, hx, hy)| {
            world.insert_collider(
                ColliderBuilder::cuboid(hx, hy).translation(centre),
                Some(table),
            )
        });

        let (striker, _) = world.insert(
            RigidBodyBuilder::dynamic()
                .translation(to_world(STRIKER_START.0, STRIKER_START.1))
                .linear_damping(STRIKER_LINEAR_DAMPING)
                .angular_damping(STRIKER_ANGULAR_DAMPING)
                .can_sleep(false),
            ColliderBuilder::cuboid(STRIKER_HALF_EXTENTS.0, STRIKER_HALF_EXTENTS.1)
                .density(STRIKER_DENSITY)
                .friction(STRIKER_FRICTION),
        );
        // Box2D, where the task comes from, mixes restitution by max; keep that.
        let (puck, puck_collider) = world.insert(
            RigidBodyBuilder::dynamic()
                .translation(to_world(PUCK_START.0, PUCK_START.1))
                .linear_damping(PUCK_LINEAR_DAMPING)
                .can_sleep(false),
            ColliderBuilder::ball(PUCK_RADIUS)
                .density(PUCK_DENSITY)
                .friction(PUCK_FRICTION)
                .restitution(PUCK_RESTITUTION)
                .restitution_combine_rule(CoefficientCombineRule::Max),
        );
        Self {
            world,
            table,
            striker,
            puck,
            puck_collider,
            walls,
            contacts: WallContacts::default(),
            steps: 0,
            puck_moved: false,
        }
    }

    /// How the bodies are shown in scenes: the table seen from above, walls 6 units tall,
    /// the striker and puck standing on it.
    fn shown(&self) -> [Shown; 3] {
        [
            Shown::new(self.table, "walls", Role::Arena).depth(6.0, 3.0),
            Shown::new(self.striker, "striker", Role::Robot).depth(3.0, 1.5),
            Shown::new(self.puck, "puck", Role::Object).depth(2.0, 1.0),
        ]
    }

    fn puck_speed_normalised(&self) -> f32 {
        self.world.bodies[self.puck].linvel().length() / SCALE
    }

    fn record_wall_contacts(&mut self) {
        for (index, wall) in self.walls.iter().enumerate() {
            let touching = self
                .world
                .contact_pair(self.puck_collider, *wall)
                .is_some_and(|pair| pair.has_any_active_contact());
            if touching {
                self.contacts.touch(index as u8);
            }
        }
    }
}

impl Task for Striker2d {
    fn observe(&self, observation: &mut [f32]) {
        let striker = &self.world.bodies[self.striker];
        let puck = &self.world.bodies[self.puck];
        let (sx, sy) = to_normalised(striker.translation());
        let (px, py) = to_normalised(puck.translation());
        let sv = striker.linvel() / SCALE;
        let pv = puck.linvel() / SCALE;
        observation.copy_from_slice(&[
            sx,
            sy,
            striker.rotation().angle(),
            px,
            py,
            sv.x,
            sv.y,
            striker.angvel(),
            pv.x,
            pv.y,
            px + 1.0,
            1.0 - px,
            py + 0.5,
            1.5 - py,
        ]);
    }

    fn step(&mut self, action: &[f32]) -> StepOutcome {
        let command = if self.steps < ACTING_STEPS {
            [0, 1, 2].map(|i| action[i].clamp(-1.0, 1.0) * ACTION_SCALE[i])
        } else {
            [0.0; 3]
        };
        let striker = &mut self.world.bodies[self.striker];
        striker.set_linvel(Vector::new(command[0], command[1]), true);
        striker.set_angvel(command[2], true);

        self.world.step();
        self.steps += 1;
        self.record_wall_contacts();

        let puck = &self.world.bodies[self.puck];
        if !puck.translation().is_finite() || !puck.linvel().is_finite() {
            return StepOutcome::Diverged;
        }
        let speed = self.puck_speed_normalised();
        if speed > STOP_SPEED {
            self.puck_moved = true;
        }
        let puck_stopped = self.puck_moved && speed < STOP_SPEED;
        let nothing_moves = !self.puck_moved && self.steps >= ACTING_STEPS;
        if puck_stopped || nothing_moves {
            StepOutcome::Done
        } else {
            StepOutcome::Running
        }
    }

    fn descriptor(&self) -> Vec<f32> {
        let (px, py) = to_normalised(self.world.bodies[self.puck].translation());
        vec![f32::from(self.contacts.class()), px, py]
    }

    fn trace_points(&self) -> Vec<f32> {
        let (sx, sy) = to_normalised(self.world.bodies[self.striker].translation());
        let (px, py) = to_normalised(self.world.bodies[self.puck].translation());
        vec![sx, sy, px, py]
    }

    fn scene(&self) -> Scene {
        let outer = f64::from(ARENA_HALF + 2.0 * WALL_HALF_THICKNESS);
        let mut scene = planar::scene(
            &self.world,
            View::Top,
            STEP_SECONDS,
            &self.shown(),
            Some([[-outer, -outer], [outer, outer]]),
        );
        // Traces are in the normalised frame of `to_normalised`.
        scene.trace_scale = 1.0 / f64::from(SCALE);
        scene.trace_offset = [0.0, 0.5];
        scene
    }

    fn poses(&self, out: &mut Vec<Pose>) {
        planar::poses(&self.world, View::Top, &self.shown(), out);
    }
}

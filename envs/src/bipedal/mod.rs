//! Bipedal-Walker and Bipedal-Kicker: gym's BipedalWalker-v3 (non-hardcore) body ported
//! to rapier2d.
//!
//! Units are gym's Box2D world units (pixels / [`SCALE`]); one physics step is
//! 1 / [`FPS`] s with gravity [`GRAVITY`]. The walker (hull, two legs of two links, four
//! revolute velocity motors) is built once in `walker_body` and shared by both tasks:
//! - [`walker`]: the walker on seeded "grass" terrain, starting mid-terrain so it can go
//!   either way; descriptor = mean hull height, final hull x, lower-leg contact fractions.
//! - [`kicker`]: the walker on flat terrain with a ball in front of it; it acts for 100
//!   steps; descriptor = where the ball came to rest and how high it flew.
//!
//! Decisions that differ from gym (and why):
//! - Gym spawns the legs with their hip anchor about half a leg off the hull anchor and the
//!   knee outside its limit, and lets Box2D snap them together. Here the legs are placed
//!   consistently (hip on the hull anchor, knee at its nearest limit, −0.1 rad) with the
//!   feet 5 cm above the ground, so rapier starts from a valid joint state.
//! - Box2D mixes friction by geometric mean and restitution by max; every collider here
//!   asks rapier for the same rules. Gym leaves the legs' friction at Box2D's default 0.2.
//! - Box2D's motor is a hard velocity constraint capped by the max torque; rapier's is a
//!   soft one, made stiff with a large damping factor and the same torque cap.
//! - Gym applies its random start force for one step (Box2D clears forces after a step);
//!   here the same force is applied during the first step, then cleared.
//! - The terrain is one rapier heightfield (gym uses 199 edge fixtures, the same
//!   segments; 199 separate segment colliders measured 10% slower); lidar rays are cast
//!   against that shape only, as gym's callback ignores non-terrain fixtures. The
//!   straight-down ray leans forward by 1e-4 rad (see `lidar`).
//! - The terrain generator is gym's, including its level start pad over the first 20
//!   vertices; since the walker starts at vertex 100 it stands on random terrain.
//! - Solver: gym's Box2D runs 180 velocity and 60 position iterations per step; here
//!   rapier runs 2 substeps × 3 velocity iterations with a corrective-velocity cap of 20
//!   (see the solver constants below for the measured trade-off) and no CCD. Joint limits
//!   hold to ~0.01 rad on average but a heavily loaded knee can overrun by up to ~0.3 rad
//!   for a few steps.
//! - Episode ends that gym does not have (from the paper's authors): the walker also
//!   stops when its hull speed falls to 0.0005, and "leaving the terrain" is mirrored at
//!   both ends (hull within 10 vertices of either end) since it may walk either way.

pub mod kicker;
mod lidar;
mod terrain;
pub mod walker;
mod walker_body;

/// Physics steps per second.
pub const FPS: f32 = 50.0;
/// Gym's pixels per world unit; every gym length below is divided by it.
pub const SCALE: f32 = 30.0;
/// Gravity, world units/s² (downwards).
pub const GRAVITY: f32 = -10.0;
/// Hard limit on episode length, in steps (both tasks).
pub const MAX_STEPS: u32 = 500;
/// Horizontal spacing of terrain vertices, world units.
pub const TERRAIN_STEP: f32 = 14.0 / SCALE;
/// Number of terrain vertices.
pub const TERRAIN_LENGTH: usize = 200;
/// Mean terrain height, world units: gym's viewport height (400 px) / SCALE / 4.
pub const TERRAIN_HEIGHT: f32 = 400.0 / SCALE / 4.0;
/// x of the last terrain vertex, world units.
pub const TERRAIN_END: f32 = (TERRAIN_LENGTH - 1) as f32 * TERRAIN_STEP;

/// The bodies of a bipedal scene: the ground (when its collider has a body), the walker
/// and `extra` (the kicker's ball).
fn shown_bodies(
    world: &rapier2d::prelude::PhysicsWorld,
    ground: rapier2d::prelude::ColliderHandle,
    walker: &walker_body::WalkerBody,
    extra: Option<crate::scene::planar::Shown>,
) -> Vec<crate::scene::planar::Shown> {
    use crate::scene::{Role, planar::Shown};
    let terrain = world.colliders[ground]
        .parent()
        .map(|body| Shown::new(body, "terrain", Role::Arena).depth(2.0, 0.0));
    terrain
        .into_iter()
        .chain(walker.shown())
        .chain(extra)
        .collect()
}

/// The sign of `v` as numpy has it: 0 for 0 (Rust's `signum` gives ±1).
fn sign(v: f32) -> f32 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// rapier solver substeps per physics step (rapier's default is 4), and velocity (PGS)
/// iterations per substep (default 1). Gym's Box2D runs one step of 180 velocity
/// iterations; rapier needs far fewer for the same picture, but too few let the hull's
/// weight push a loaded knee past its limit. Measured over 60 random policies × 200 steps
/// (mean / worst limit overrun, rad; motor speed reached within a step at full action;
/// relative cost): 4×1 default 0.065 / 1.5, 0.87, 1.3; 1×8 0.052 / 1.06, 0.95, 1.0;
/// 2×3 with the corrective-velocity cap below 0.0125 / 0.29, 0.90, 1.0; 4×8 0.003 /
/// 0.09, –, 2+.
const SOLVER_ITERATIONS: usize = 2;
const PGS_ITERATIONS: usize = 3;
/// rapier's cap on the velocity that corrects position errors (joint limits, contact
/// penetration), in length units/s (rapier's default 3). Box2D corrects limits by up to
/// 8° per position iteration; a cap of 3 left knees bent past their limit for many steps.
const MAX_CORRECTIVE_VELOCITY: f32 = 20.0;

/// Sets the step, gravity and solver budget shared by both tasks.
fn configure(world: &mut rapier2d::prelude::PhysicsWorld) {
    world.gravity = rapier2d::prelude::Vector::new(0.0, GRAVITY);
    world.integration_parameters.dt = 1.0 / FPS;
    world.integration_parameters.num_solver_iterations = SOLVER_ITERATIONS;
    world.integration_parameters.num_internal_pgs_iterations = PGS_ITERATIONS;
    // No CCD: at these speeds a body moves well under a leg's width per step.
    world.integration_parameters.max_ccd_substeps = 0;
    world
        .integration_parameters
        .normalized_max_corrective_velocity = MAX_CORRECTIVE_VELOCITY;
}

//! The walker itself, shared by both bipedal tasks: a polygon hull and two legs of two
//! box links each, joined by four revolute impulse joints with limits and velocity
//! motors, and the 26 observation values read off it.

use rapier2d::prelude::*;

use super::lidar::{LIDAR_RAYS, Lidar};
use super::{FPS, SCALE, sign};
use crate::scene::Role;
use crate::scene::planar::Shown;

/// Hull outline in gym pixels (divide by [`SCALE`]), counter-clockwise from the rear top.
const HULL_POLY: [(f32, f32); 5] = [
    (-30.0, 9.0),
    (6.0, 9.0),
    (34.0, 1.0),
    (34.0, -8.0),
    (-30.0, -8.0),
];
const HULL_DENSITY: f32 = 5.0;
const HULL_FRICTION: f32 = 0.1;
/// Hip anchor below the hull centre, world units.
const LEG_DOWN: f32 = -8.0 / SCALE;
/// Upper-leg box width and (both links') length, world units.
const LEG_W: f32 = 8.0 / SCALE;
const LEG_H: f32 = 34.0 / SCALE;
/// Lower-leg box width, world units (gym: 0.8 × LEG_W).
const LOWER_W: f32 = 0.8 * LEG_W;
const LEG_DENSITY: f32 = 1.0;
/// Box2D's default fixture friction, which gym leaves on the legs.
const LEG_FRICTION: f32 = 0.2;
/// Joint limits (child angle minus parent angle), rad.
const HIP_LIMITS: [f32; 2] = [-0.8, 1.1];
const KNEE_LIMITS: [f32; 2] = [-1.6, -0.1];
/// Motor speeds at full action, rad/s.
const SPEED_HIP: f32 = 4.0;
const SPEED_KNEE: f32 = 6.0;
/// Motor torque at |action| = 1, N·m.
const MOTORS_TORQUE: f32 = 80.0;
/// rapier motor damping factor: large, so the torque-capped motor behaves like Box2D's
/// hard velocity motor.
const MOTOR_DAMPING: f32 = 1.0e4;
/// Leg angles at spawn: upper links tilt ±0.05 rad like gym's; the knee sits at its
/// nearest limit.
const SPAWN_HIP_TILT: f32 = 0.05;
const SPAWN_KNEE: f32 = KNEE_LIMITS[1];
/// Gap left under the lowest foot at spawn, world units.
const SPAWN_CLEARANCE: f32 = 0.05;
/// A contact point at most this far apart counts as touching, world units (rapier also
/// keeps speculative contacts a little ahead of impact).
const TOUCH_DISTANCE: f32 = 0.01;
/// Gym's viewport, world units, which scales the velocity observations.
const VIEWPORT_W: f32 = 600.0 / SCALE;
const VIEWPORT_H: f32 = 400.0 / SCALE;

/// Observation values the walker contributes: gym's 24 plus the hull's x, y.
pub(crate) const WALKER_OBS: usize = 26;

/// Collision groups: the walker's parts touch the ground and the ball, never each other.
pub(crate) mod groups {
    use rapier2d::prelude::*;

    const GROUND: Group = Group::GROUP_1;
    const WALKER: Group = Group::GROUP_2;
    const BALL: Group = Group::GROUP_3;

    pub(crate) fn ground() -> InteractionGroups {
        InteractionGroups::new(GROUND, Group::ALL, InteractionTestMode::And)
    }

    pub(crate) fn walker() -> InteractionGroups {
        InteractionGroups::new(WALKER, GROUND.union(BALL), InteractionTestMode::And)
    }

    pub(crate) fn ball() -> InteractionGroups {
        InteractionGroups::new(BALL, GROUND.union(WALKER), InteractionTestMode::And)
    }
}

/// Handles of the walker's parts inside a [`PhysicsWorld`]. Legs and joints are in gym's
/// order: leg 0 is the one spawned tilted back (−0.05 rad), leg 1 tilted forward.
#[derive(Debug, Clone)]
pub(crate) struct WalkerBody {
    hull: RigidBodyHandle,
    hull_collider: ColliderHandle,
    /// upper 0, lower 0, upper 1, lower 1.
    links: [RigidBodyHandle; 4],
    lower_colliders: [ColliderHandle; 2],
    /// hip 0, knee 0, hip 1, knee 1 (the order of the action).
    joints: [ImpulseJointHandle; 4],
    /// The (target speed, max torque) each motor was last given. Touching a joint makes
    /// rapier rebuild its joint constraints, so unchanged settings are not written again.
    motor_settings: [(f32, f32); 4],
    lidar: Lidar,
}

fn walker_material(builder: ColliderBuilder, density: f32, friction: f32) -> ColliderBuilder {
    builder
        .density(density)
        .friction(friction)
        .restitution(0.0)
        .friction_combine_rule(CoefficientCombineRule::GeometricMean)
        .restitution_combine_rule(CoefficientCombineRule::Max)
        .collision_groups(groups::walker())
}

fn dynamic_at(position: Vector, angle: f32) -> RigidBodyBuilder {
    RigidBodyBuilder::dynamic()
        .translation(position)
        .rotation(angle)
        .can_sleep(false)
}

/// `v` rotated by `angle`.
fn rotate(angle: f32, v: Vector) -> Vector {
    let (s, c) = angle.sin_cos();
    Vector::new(c * v.x - s * v.y, s * v.x + c * v.y)
}

fn motor_joint(anchor1: Vector, anchor2: Vector, limits: [f32; 2]) -> RevoluteJointBuilder {
    RevoluteJointBuilder::new()
        .local_anchor1(anchor1)
        .local_anchor2(anchor2)
        .limits(limits)
        .motor_velocity(0.0, MOTOR_DAMPING)
        .motor_max_force(0.0)
        .contacts_enabled(false)
}

impl WalkerBody {
    /// Builds the walker with its hull centred above `x`, the feet just above `ground_y`.
    pub(crate) fn build(world: &mut PhysicsWorld, x: f32, ground_y: f32) -> Self {
        let knee_drop = |tilt: f32| rotate(tilt, Vector::new(0.0, -LEG_H)).y;
        let lowest = [-SPAWN_HIP_TILT, SPAWN_HIP_TILT]
            .map(|tilt| knee_drop(tilt) + knee_drop(tilt + SPAWN_KNEE))
            .into_iter()
            .fold(0.0f32, f32::min);
        let hull_y = ground_y - lowest - LEG_DOWN + SPAWN_CLEARANCE;
        let hull_position = Vector::new(x, hull_y);

        let outline: Vec<Vector> = HULL_POLY
            .iter()
            .map(|(px, py)| Vector::new(px / SCALE, py / SCALE))
            .collect();
        let hull_shape = ColliderBuilder::convex_hull(&outline)
            .expect("the hull outline is a non-degenerate convex polygon");
        let (hull, hull_collider) = world.insert(
            dynamic_at(hull_position, 0.0),
            walker_material(hull_shape, HULL_DENSITY, HULL_FRICTION),
        );

        let mut links = [hull; 4];
        let mut lower_colliders = [hull_collider; 2];
        let mut joints = Vec::with_capacity(4);
        for (leg, tilt) in [-SPAWN_HIP_TILT, SPAWN_HIP_TILT].into_iter().enumerate() {
            let hip = hull_position + Vector::new(0.0, LEG_DOWN);
            let half = Vector::new(0.0, -LEG_H / 2.0);
            let upper_angle = tilt;
            let lower_angle = tilt + SPAWN_KNEE;
            let upper_centre = hip + rotate(upper_angle, half);
            let knee = hip + rotate(upper_angle, 2.0 * half);
            let lower_centre = knee + rotate(lower_angle, half);
            let (upper, _) = world.insert(
                dynamic_at(upper_centre, upper_angle),
                walker_material(
                    ColliderBuilder::cuboid(LEG_W / 2.0, LEG_H / 2.0),
                    LEG_DENSITY,
                    LEG_FRICTION,
                ),
            );
            let (lower, lower_collider) = world.insert(
                dynamic_at(lower_centre, lower_angle),
                walker_material(
                    ColliderBuilder::cuboid(LOWER_W / 2.0, LEG_H / 2.0),
                    LEG_DENSITY,
                    LEG_FRICTION,
                ),
            );
            let top = Vector::new(0.0, LEG_H / 2.0);
            joints.push(world.insert_impulse_joint(
                hull,
                upper,
                motor_joint(Vector::new(0.0, LEG_DOWN), top, HIP_LIMITS),
            ));
            joints.push(world.insert_impulse_joint(
                upper,
                lower,
                motor_joint(-top, top, KNEE_LIMITS),
            ));
            links[2 * leg] = upper;
            links[2 * leg + 1] = lower;
            lower_colliders[leg] = lower_collider;
        }
        let joints = [joints[0], joints[1], joints[2], joints[3]];
        Self {
            hull,
            hull_collider,
            links,
            lower_colliders,
            joints,
            motor_settings: [(0.0, 0.0); 4],
            lidar: Lidar::default(),
        }
    }

    /// Sets the four motors from an action in gym's order (hip 0, knee 0, hip 1, knee 1):
    /// each motor drives towards `speed × sign(a)` with at most `80 × clip(|a|, 0, 1)`
    /// N·m. An all-zero action leaves the joints free.
    pub(crate) fn drive(&mut self, world: &mut PhysicsWorld, action: &[f32]) {
        for (j, (handle, a)) in self.joints.iter().zip(action).enumerate() {
            let speed = if j % 2 == 0 { SPEED_HIP } else { SPEED_KNEE };
            let a = a.clamp(-1.0, 1.0);
            let setting = (speed * sign(a), MOTORS_TORQUE * a.abs());
            if setting == self.motor_settings[j] {
                continue;
            }
            self.motor_settings[j] = setting;
            if let Some(joint) = world.impulse_joints.get_mut(*handle, true) {
                joint
                    .data
                    .set_motor_velocity(JointAxis::AngX, setting.0, MOTOR_DAMPING)
                    .set_motor_max_force(JointAxis::AngX, setting.1);
            }
        }
    }

    /// Gives the hull a horizontal force for the next step (see [`Self::clear_push`]).
    pub(crate) fn push(&self, world: &mut PhysicsWorld, force_x: f32) {
        world.bodies[self.hull].add_force(Vector::new(force_x, 0.0), true);
    }

    /// Removes the force of [`Self::push`].
    pub(crate) fn clear_push(&self, world: &mut PhysicsWorld) {
        world.bodies[self.hull].reset_forces(true);
    }

    /// The hull's centre, world units.
    pub(crate) fn hull_position(&self, world: &PhysicsWorld) -> Vector {
        world.bodies[self.hull].translation()
    }

    /// The hull's speed, world units/s.
    pub(crate) fn hull_speed(&self, world: &PhysicsWorld) -> f32 {
        world.bodies[self.hull].linvel().length()
    }

    /// Does the hull touch `ground`?
    pub(crate) fn hull_touches(&self, world: &PhysicsWorld, ground: ColliderHandle) -> bool {
        touching(world, self.hull_collider, ground)
    }

    /// Does each lower leg touch `ground`?
    pub(crate) fn leg_contacts(&self, world: &PhysicsWorld, ground: ColliderHandle) -> [bool; 2] {
        self.lower_colliders.map(|leg| touching(world, leg, ground))
    }

    /// Are every part's position and velocity finite?
    pub(crate) fn is_finite(&self, world: &PhysicsWorld) -> bool {
        std::iter::once(self.hull).chain(self.links).all(|handle| {
            let body = &world.bodies[handle];
            body.translation().is_finite()
                && body.linvel().is_finite()
                && (*body.rotation() * Vector::X).is_finite()
                && body.angvel().is_finite()
        })
    }

    /// Writes gym's 24 observation values followed by the hull's absolute x, y into
    /// `out[..WALKER_OBS]`: hull angle, 2·ω/FPS, 0.3·vx·(W/SCALE)/FPS, 0.3·vy·(H/SCALE)/FPS;
    /// per leg: hip angle, hip speed / 4, knee angle + 1, knee speed / 6, lower-leg ground
    /// contact (0/1); then the 10 lidar fractions.
    pub(crate) fn observe(&self, world: &PhysicsWorld, ground: ColliderHandle, out: &mut [f32]) {
        let hull = &world.bodies[self.hull];
        let velocity = hull.linvel();
        out[0] = hull.rotation().angle();
        out[1] = 2.0 * hull.angvel() / FPS;
        out[2] = 0.3 * velocity.x * VIEWPORT_W / FPS;
        out[3] = 0.3 * velocity.y * VIEWPORT_H / FPS;
        let contacts = self.leg_contacts(world, ground);
        let parents = [self.hull, self.links[0], self.hull, self.links[2]];
        for (leg, touching) in contacts.into_iter().enumerate() {
            let base = 4 + 5 * leg;
            for link in 0..2 {
                let j = 2 * leg + link;
                let (angle, speed) = joint_state(world, parents[j], self.links[j]);
                let (offset, max_speed) = if link == 0 {
                    (0.0, SPEED_HIP)
                } else {
                    (1.0, SPEED_KNEE)
                };
                out[base + 2 * link] = angle + offset;
                out[base + 2 * link + 1] = speed / max_speed;
            }
            out[base + 4] = if touching { 1.0 } else { 0.0 };
        }
        let position = hull.translation();
        self.lidar.scan(
            &world.colliders[ground],
            position,
            &mut out[14..14 + LIDAR_RAYS],
        );
        out[24] = position.x;
        out[25] = position.y;
    }

    /// How the walker's bodies are shown in scenes (hull, then the links in trace order).
    /// The simulation is planar, so the legs overlap; they are drawn a little apart across
    /// the plane (leg 0 behind the hull's middle, leg 1 in front) so both can be seen.
    pub(crate) fn shown(&self) -> [Shown; 5] {
        const LEG_DEPTH: f32 = 0.2;
        const LEG_OFFSET: f32 = 0.2;
        [
            Shown::new(self.hull, "hull", Role::Robot).depth(0.5, 0.0),
            Shown::new(self.links[0], "upper leg 0", Role::Robot).depth(LEG_DEPTH, LEG_OFFSET),
            Shown::new(self.links[1], "lower leg 0", Role::Robot).depth(LEG_DEPTH, LEG_OFFSET),
            Shown::new(self.links[2], "upper leg 1", Role::Robot).depth(LEG_DEPTH, -LEG_OFFSET),
            Shown::new(self.links[3], "lower leg 1", Role::Robot).depth(LEG_DEPTH, -LEG_OFFSET),
        ]
    }

    /// Hull and link centres, flattened `[x, y, ...]`.
    pub(crate) fn trace_points(&self, world: &PhysicsWorld, out: &mut Vec<f32>) {
        for handle in std::iter::once(self.hull).chain(self.links) {
            let p = world.bodies[handle].translation();
            out.extend([p.x, p.y]);
        }
    }
}

/// Box2D's revolute joint angle and speed: child minus parent.
fn joint_state(
    world: &PhysicsWorld,
    parent: RigidBodyHandle,
    child: RigidBodyHandle,
) -> (f32, f32) {
    let (parent, child) = (&world.bodies[parent], &world.bodies[child]);
    let angle = (parent.rotation().inverse() * *child.rotation()).angle();
    (angle, child.angvel() - parent.angvel())
}

/// Is any contact point between the two colliders (nearly) closed?
pub(crate) fn touching(world: &PhysicsWorld, a: ColliderHandle, b: ColliderHandle) -> bool {
    world.contact_pair(a, b).is_some_and(|pair| {
        pair.manifolds()
            .iter()
            .any(|m| m.points.iter().any(|p| p.dist <= TOUCH_DISTANCE))
    })
}

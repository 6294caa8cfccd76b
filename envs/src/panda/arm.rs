//! The Panda as a rapier3d multibody: a fixed base, seven revolute multibody joints laid
//! out from [`super::kinematics`], capsule colliders along the links and a box paddle at
//! the flange.
//!
//! Decisions:
//! - Each link body's frame is the DH frame of its joint, so the simulated link poses can
//!   be compared one to one with [`kinematics::link_frames`]. A rapier revolute joint
//!   turns about its frames' x axis; both joint frames are therefore rotated so their x
//!   is the DH z.
//! - The joints are *kinematic* multibody joints driven by velocity: every step the arm
//!   writes the seven commanded joint velocities into the multibody's generalized
//!   velocities and rapier integrates the joint coordinates and runs forward kinematics.
//!   This tracks the command exactly. Velocity motors on dynamic joints were measured to
//!   lag and sag (figures in the [`super`] module docs), and rapier panics when a
//!   kinematic joint also carries a motor, so there are no motors. The arm is then
//!   infinitely strong against the ball: the ball is a dynamic body and its contacts
//!   with the paddle and links are solved by rapier as contacts with moving bodies of
//!   infinite mass, which is how a position-controlled arm behaves against a 52 g ball.
//! - rapier never changes a kinematic joint's velocity, so a rapier limit constraint
//!   could not stop it; the limits are not given to rapier and the arm enforces
//!   Franka's limits itself, exactly: the commanded velocity is clipped so that one step
//!   never carries a joint past its limit, i.e. the joint stops at the limit.
//! - Collision groups: the arm touches only the ball. Links never collide with each
//!   other, the table or the walls, so nothing can jam the arm (with kinematic joints
//!   such contacts would not move it anyway, only cost time).
//! - Lengths are metres; the world is z-up with the base at the origin on the table top
//!   (z = 0).

use rapier3d::prelude::*;

use super::kinematics::{self, JOINTS, Q_MAX, Q_MIN};

/// Collision group of the arm's colliders.
pub const ARM_GROUP: Group = Group::GROUP_1;
/// Collision group of the ball.
pub const BALL_GROUP: Group = Group::GROUP_2;
/// Collision group of the table and walls.
pub const SCENERY_GROUP: Group = Group::GROUP_3;

/// Capsule radius of the base and of the link starting at each DH frame.
const BASE_RADIUS: f32 = 0.06;
const LINK_RADIUS: [f32; JOINTS] = [0.06, 0.06, 0.055, 0.055, 0.05, 0.045, 0.03];
/// How far short of the flange the last link's capsule ends (metres).
const HAND_CLEARANCE: f64 = 0.05;
/// Density of the arm's colliders (kg/m³); with kinematic joints it only sets the
/// masses reported by rapier.
const ARM_DENSITY: f32 = 1000.0;
/// Paddle half extents in the flange frame: thin along the flange x (its normal), wide
/// along the flange y, and tall along the flange z (the hand's axis).
pub const PADDLE_HALF_EXTENTS: [f32; 3] = [0.01, 0.06, 0.03];
/// Paddle centre in the flange frame: 2 cm up the hand (flange z points down at the
/// start), so the paddle spans 1 cm below to 5 cm above the flange origin.
pub const PADDLE_CENTRE: [f32; 3] = [0.0, 0.0, -0.02];
const PADDLE_FRICTION: f32 = 0.5;
const PADDLE_RESTITUTION: f32 = 0.5;

fn to_pose(frame: &kinematics::Frame) -> Pose {
    let [x, y, z, w] = frame.quaternion();
    Pose::from_parts(
        Vector::new(
            frame.pos[0] as f32,
            frame.pos[1] as f32,
            frame.pos[2] as f32,
        ),
        Rotation::from_xyzw(x as f32, y as f32, z as f32, w as f32).normalize(),
    )
}

fn to_vector(p: [f64; 3]) -> Vector {
    Vector::new(p[0] as f32, p[1] as f32, p[2] as f32)
}

/// Rotation taking the joint frame's x axis (rapier's revolute axis) onto the DH z.
fn x_to_z() -> Rotation {
    Rotation::from_rotation_y(-std::f32::consts::FRAC_PI_2)
}

/// The arm inside a [`PhysicsWorld`].
#[derive(Debug, Clone)]
pub struct Arm {
    /// The fixed base body (its capsule stands on the table up to joint 1).
    pub base: RigidBodyHandle,
    /// Link bodies, DH frames 1..=7.
    pub links: [RigidBodyHandle; JOINTS],
    /// The paddle collider (on link 7).
    pub paddle: ColliderHandle,
    dt: f32,
    /// Set by [`Arm::freeze`]: the joint positions the arm was frozen at.
    frozen: Option<[f32; JOINTS]>,
}

impl Arm {
    /// Builds the arm in `world` at configuration `q` (radians), at rest.
    pub fn new(world: &mut PhysicsWorld, q: &[f64; JOINTS]) -> Self {
        let groups = InteractionGroups::new(ARM_GROUP, BALL_GROUP, InteractionTestMode::And);
        let frames = kinematics::link_frames(q);
        let base = world.insert_body(RigidBodyBuilder::fixed());
        world.insert_collider(
            ColliderBuilder::capsule_from_endpoints(
                Vector::ZERO,
                Vector::new(0.0, 0.0, kinematics::DH_D[0] as f32),
                BASE_RADIUS,
            )
            .collision_groups(groups),
            Some(base),
        );
        let mut links = [base; JOINTS];
        let mut parent = base;
        for i in 0..JOINTS {
            let body = world.insert_body(
                RigidBodyBuilder::dynamic()
                    .pose(to_pose(&frames[i]))
                    .can_sleep(false),
            );
            // A capsule from this DH origin to the next one; the last link's stops
            // short of the flange so the paddle is the only part of the hand that
            // reaches down to the ball.
            let next = if i + 1 < JOINTS {
                kinematics::joint_offset(i + 1).pos
            } else {
                [0.0, 0.0, kinematics::FLANGE_D - HAND_CLEARANCE]
            };
            let length = next.iter().map(|v| v * v).sum::<f64>().sqrt();
            let shape = if length > 1e-6 {
                ColliderBuilder::capsule_from_endpoints(
                    Vector::ZERO,
                    to_vector(next),
                    LINK_RADIUS[i],
                )
            } else {
                ColliderBuilder::ball(LINK_RADIUS[i])
            };
            world.insert_collider(
                shape.density(ARM_DENSITY).collision_groups(groups),
                Some(body),
            );
            let frame1 = to_pose(&kinematics::joint_offset(i)) * Pose::from_rotation(x_to_z());
            let frame2 = Pose::from_rotation(x_to_z());
            let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                .local_frame1(frame1)
                .local_frame2(frame2)
                .contacts_enabled(false)
                .build();
            // Only a cycle makes rapier refuse a joint, and a fresh chain has none; the
            // multibody is found again through its links, so the handle is not kept.
            let _ = world
                .multibody_joints
                .insert_kinematic(parent, body, joint, true);
            links[i] = body;
            parent = body;
        }
        let flange = Pose::from_translation(Vector::new(0.0, 0.0, kinematics::FLANGE_D as f32));
        let centre = Pose::from_translation(Vector::new(
            PADDLE_CENTRE[0],
            PADDLE_CENTRE[1],
            PADDLE_CENTRE[2],
        ));
        let [hx, hy, hz] = PADDLE_HALF_EXTENTS;
        let paddle = world.insert_collider(
            ColliderBuilder::cuboid(hx, hy, hz)
                .position(flange * centre)
                .density(ARM_DENSITY)
                .friction(PADDLE_FRICTION)
                .restitution(PADDLE_RESTITUTION)
                .collision_groups(groups),
            Some(parent),
        );
        let mut arm = Self {
            base,
            links,
            paddle,
            dt: world.integration_parameters.dt,
            frozen: None,
        };
        arm.set_configuration(world, q);
        arm
    }

    /// Sets the joint coordinates to `q` and the velocities to zero, and moves the link
    /// bodies there (at construction, before any step).
    fn set_configuration(&mut self, world: &mut PhysicsWorld, q: &[f64; JOINTS]) {
        let Some(multibody) = Self::multibody_mut(&mut world.multibody_joints, self.links[0])
        else {
            return;
        };
        // The first forward kinematics fixes the root (a fixed base has no free dof).
        multibody.forward_kinematics(&world.bodies, true);
        let current = Self::coordinates_of(multibody);
        let displacement: Vec<f32> = (0..JOINTS)
            .map(|k| (q[k] - f64::from(current[k])) as f32)
            .collect();
        multibody.apply_displacements(&displacement);
        multibody.generalized_velocity_mut().fill(0.0);
        multibody.forward_kinematics(&world.bodies, true);
        multibody.update_rigid_bodies(&mut world.bodies, true);
    }

    fn multibody(world: &PhysicsWorld, link: RigidBodyHandle) -> Option<&Multibody> {
        let id = world.multibody_joints.rigid_body_link(link)?;
        world.multibody_joints.get_multibody(id.multibody)
    }

    fn multibody_mut(
        joints: &mut MultibodyJointSet,
        link: RigidBodyHandle,
    ) -> Option<&mut Multibody> {
        let id = *joints.rigid_body_link(link)?;
        joints.get_multibody_mut(id.multibody)
    }

    fn coordinates_of(multibody: &Multibody) -> [f32; JOINTS] {
        let mut q = [0.0; JOINTS];
        // Link 0 is the fixed base; links 1..=7 carry one angular coordinate each (AngX).
        for (k, link) in multibody.links().skip(1).take(JOINTS).enumerate() {
            q[k] = link.joint().coords()[3];
        }
        q
    }

    /// Joint positions (radians).
    pub fn positions(&self, world: &PhysicsWorld) -> [f32; JOINTS] {
        if let Some(q) = self.frozen {
            return q;
        }
        Self::multibody(world, self.links[0]).map_or([f32::NAN; JOINTS], Self::coordinates_of)
    }

    /// Joint velocities (rad/s).
    pub fn velocities(&self, world: &PhysicsWorld) -> [f32; JOINTS] {
        if self.frozen.is_some() {
            return [0.0; JOINTS];
        }
        let mut v = [f32::NAN; JOINTS];
        if let Some(mb) = Self::multibody(world, self.links[0]) {
            let gv = mb.generalized_velocity();
            for (k, out) in v.iter_mut().enumerate() {
                *out = gv.get(k).copied().unwrap_or(f32::NAN);
            }
        }
        v
    }

    /// Commands joint velocities (rad/s) for the next step, clipped so that no joint
    /// passes its limit during the step.
    /// Does nothing once the arm is frozen.
    pub fn command(&mut self, world: &mut PhysicsWorld, velocity: &[f32; JOINTS]) {
        if self.frozen.is_some() {
            return;
        }
        let q = self.positions(world);
        let dt = self.dt;
        let Some(multibody) = Self::multibody_mut(&mut world.multibody_joints, self.links[0])
        else {
            return;
        };
        let mut gv = multibody.generalized_velocity_mut();
        for k in 0..JOINTS {
            let low = (Q_MIN[k] as f32 - q[k]) / dt;
            let high = (Q_MAX[k] as f32 - q[k]) / dt;
            gv[k] = velocity[k].clamp(low.min(0.0), high.max(0.0));
        }
    }

    /// Holds the arm still for good: the multibody is dissolved and every link body
    /// becomes a fixed body where it stands.
    ///
    /// Physically this changes nothing (a kinematic arm at zero joint velocity is already
    /// an immovable obstacle for the ball), but rapier rebuilds a multibody's mass matrix
    /// and Jacobians four times per step even when nothing moves; that is most of the
    /// cost of a step, and most steps of an episode come after the acting phase.
    pub fn freeze(&mut self, world: &mut PhysicsWorld) {
        if self.frozen.is_some() {
            return;
        }
        self.frozen = Some(self.positions(world));
        world
            .multibody_joints
            .remove_multibody_articulations(self.links[0], false);
        for link in self.links {
            if let Some(body) = world.bodies.get_mut(link) {
                body.set_body_type(RigidBodyType::Fixed, false);
            }
        }
    }

    /// Whether [`Arm::freeze`] was called.
    pub fn is_frozen(&self) -> bool {
        self.frozen.is_some()
    }

    /// World pose of the flange (end effector).
    pub fn flange_pose(&self, world: &PhysicsWorld) -> Pose {
        let link7 = world.bodies[self.links[JOINTS - 1]].position();
        *link7 * Pose::from_translation(Vector::new(0.0, 0.0, kinematics::FLANGE_D as f32))
    }
}

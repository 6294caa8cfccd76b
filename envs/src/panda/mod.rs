//! Panda-Striker (rapier3d): a 7-DOF Franka Emika Panda arm with a paddle at its flange
//! strikes a ball across a walled tray on a table.
//!
//! - [`kinematics`]: Franka's modified-DH chain, forward kinematics, and the pinned start
//!   pose with the IK solve that produced it.
//! - [`arm`]: the arm as a rapier multibody (kinematic revolute joints, limits, capsule
//!   colliders, paddle) and how it is driven.
//! - [`striker`]: the task (tray, ball, episode rules, observation, descriptor).
//!
//! # How the arm is driven, and why
//!
//! The action (clipped to [-1, 1], scaled by Franka's joint velocity limits) is a target
//! velocity per joint for the first 100 steps. Two ways of making a rapier multibody
//! follow it were measured here (release build, the same chain, gravity on, 1 rad/s on
//! one joint for 61 steps from the start pose):
//!
//! | drive | mean-velocity error | drift of the other joints | steps/s |
//! |---|---:|---:|---:|
//! | dynamic joints, velocity motor, factor 1e3 | 0.9–7.8 % | up to 0.12 rad | ~4–7k |
//! | dynamic joints, velocity motor, factor 1e6 | 0–4.8 % | up to 0.07 rad | ~5–7k |
//! | kinematic joints, generalized velocity set | ≤ 0.003 % | 0 | ~20k+ |
//!
//! Motors lag, sag under gravity and couple the joints; kinematic joints follow the
//! command exactly and are cheaper, so the arm uses kinematic multibody joints (without
//! motors: rapier panics when a kinematic joint also carries one). The ball is still a
//! dynamic body whose contacts with the paddle, the links, the table and the walls are
//! solved by rapier; the arm acts on it like a position-controlled robot, as an
//! immovable moving obstacle. Joint limits, which rapier does not apply to kinematic
//! degrees of freedom, are enforced by the arm exactly (see [`arm`]).
//!
//! After the acting phase the arm holds still; it is then frozen into fixed bodies
//! ([`arm::Arm::freeze`]), which is physically the same obstacle and saves the
//! multibody's per-substep mass-matrix rebuild (most of the cost of a step).

pub mod arm;
pub mod kinematics;
pub mod striker;

pub use striker::{PandaStriker, spec};

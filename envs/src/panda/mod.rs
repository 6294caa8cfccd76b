//! Panda-Striker (rapier3d): a 7-DOF Franka Emika Panda arm with a paddle at its flange
//! strikes a ball across a walled tray on a table.
//!
//! - [`kinematics`]: Franka's modified-DH chain, forward kinematics, and the pinned start
//!   pose with the IK solve that produced it.
//! - [`arm`]: the arm as a rapier multibody (kinematic revolute joints, limits, capsule
//!   colliders, paddle) and how it is driven.
//! - [`striker`]: the task (tray, ball, episode rules, observation, descriptor).

pub mod arm;
pub mod kinematics;
pub mod striker;

pub use striker::{PandaStriker, spec};

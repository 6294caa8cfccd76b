//! One rollout of a policy as something to look at (`poms-master render`, `replay --scene`).
//!
//! - [`foxglove`]: the rollout as a 3D scene over time in an MCAP file, with Foxglove's own
//!   protobuf schemas (`foxglove.SceneUpdate`, `foxglove.FrameTransform`), which the
//!   Foxglove app's 3D panel plays.
//! - [`picture`]: the bodies of one state drawn flat (arena, robot, ball), under the paths
//!   of `render`'s picture and in its filmstrip.
//!
//! Both read a [`poms_envs::scene::SceneTrace`] (every body's shape once, every body's
//! pose at every state), recorded by [`poms_envs::rollout_scene`] without changing the
//! rollout.

pub mod foxglove;
pub mod picture;

use std::path::PathBuf;

use poms_envs::scene::Role;

/// The colour (RGBA in [0, 1]) of a body of `role`, the same in scenes and pictures: grey
/// scenery, a blue robot (Okabe-Ito blue), a vermillion ball or puck.
pub fn role_colour(role: Role) -> [f64; 4] {
    match role {
        Role::Arena => [0.62, 0.62, 0.62, 1.0],
        Role::Robot => [0.0, 0.447, 0.698, 1.0],
        Role::Object => [0.835, 0.369, 0.0, 1.0],
    }
}

/// Why a scene file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The file could not be created or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The failure.
        source: std::io::Error,
    },
    /// The MCAP library failed.
    #[error("writing the MCAP scene: {0}")]
    Mcap(#[from] mcap::McapError),
    /// The rollout has nothing to show (no state, or positions that are not finite).
    #[error("nothing to show: {0}")]
    Empty(String),
}

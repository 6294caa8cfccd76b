//! `poms-envs`: everything a worker needs to score one policy.
//!
//! The crate holds the policy network ([`policy`]), the published shape of each task
//! ([`EnvSpec`]: observation/action sizes, descriptor grid, episode limits), and the one
//! evaluation contract between master and workers, [`rollout`]: a pure, deterministic
//! function from (env, flat parameters, task seed) to an [`Evaluation`].
//!
//! Decisions worth knowing:
//! - Descriptors are returned raw; turning them into grid cells is the archive's job
//!   (master). [`EnvSpec::grid`] publishes the axes so both sides agree.
//! - Bad numbers never panic: non-finite parameters give [`Status::InvalidInput`], a
//!   non-finite action or physics state gives [`Status::Diverged`].
//! - [`golden`]: one fixed rollout per env that every build must reproduce to the bit;
//!   workers report theirs when they join and the master refuses one that differs.
//! - Every task is a real rapier simulation stepped through the same episode loop
//!   ([`rollout`]), so the master and the worker cannot disagree on rules.

pub mod bipedal;
mod executor;
pub mod golden;
pub mod panda;
pub mod policy;
mod rollout;
pub mod scene;
mod spec;
pub mod striker2d;
mod task;
pub mod wall_contacts;

pub use executor::evaluate_batch;
pub use policy::{Policy, PolicyShape};
pub use rollout::{Evaluation, Status, rollout, rollout_scene, rollout_traced};
pub use spec::{DescriptorAxis, EnvKind, EnvSpec, UnknownEnv};
pub use task::{StepOutcome, Task};

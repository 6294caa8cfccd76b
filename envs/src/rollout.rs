//! The evaluation contract: `rollout(env, params, seed) -> Evaluation`.

use std::panic::{AssertUnwindSafe, catch_unwind};

use crate::policy::Policy;
use crate::scene::SceneTrace;
use crate::spec::EnvSpec;
use crate::task::Task;

/// How an evaluation ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Status {
    /// The episode ran to one of its end rules; the descriptor is meaningful.
    Ok,
    /// An action or the physics state became non-finite; the descriptor is not meaningful.
    Diverged,
    /// The parameter vector had the wrong length or a non-finite value; nothing ran.
    InvalidInput,
}

/// The result of one rollout.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// How the episode ended; only [`Status::Ok`] results belong in an archive.
    pub status: Status,
    /// Steps simulated.
    pub steps: u32,
    /// Raw descriptor values, one per axis of [`EnvSpec::grid`] (empty unless `Ok`).
    pub descriptor: Vec<f32>,
}

impl Evaluation {
    fn failed(status: Status, steps: u32) -> Self {
        Self {
            status,
            steps,
            descriptor: Vec::new(),
        }
    }
}

/// Runs one episode of `env` under the policy `params` and returns its descriptor.
///
/// Pure and deterministic: the same `(env, params, seed)` gives a bit-identical
/// [`Evaluation`] on the same build, on any thread. Never panics on bad numbers.
pub fn rollout(env: &EnvSpec, params: &[f32], seed: u64) -> Evaluation {
    run_episode(env, params, seed, |_| {})
}

/// As [`rollout`], and also returns the trace points (see [`crate::Task::trace_points`])
/// after reset and after every step, for renders.
pub fn rollout_traced(env: &EnvSpec, params: &[f32], seed: u64) -> (Evaluation, Vec<Vec<f32>>) {
    let mut trace = Vec::new();
    let evaluation = run_episode(env, params, seed, |task| trace.push(task.trace_points()));
    (evaluation, trace)
}

/// As [`rollout`], and also returns the env's bodies (read after reset) and every body's
/// pose after reset and after every step (see [`crate::scene`]), for 3D scenes and
/// pictures. Reading the scene does not touch the simulation: the evaluation is the one
/// [`rollout`] returns.
pub fn rollout_scene(env: &EnvSpec, params: &[f32], seed: u64) -> (Evaluation, Option<SceneTrace>) {
    let mut trace: Option<SceneTrace> = None;
    let evaluation = run_episode(env, params, seed, |task| {
        let trace = trace.get_or_insert_with(|| SceneTrace {
            scene: task.scene(),
            frames: Vec::new(),
        });
        let mut poses = Vec::with_capacity(trace.scene.bodies.len());
        task.poses(&mut poses);
        trace.frames.push(poses);
    });
    (evaluation, trace)
}

/// Runs one episode; `on_state` sees the task after reset and after every step (only to
/// read it: it gets a shared reference).
fn run_episode(
    env: &EnvSpec,
    params: &[f32],
    seed: u64,
    mut on_state: impl FnMut(&dyn Task),
) -> Evaluation {
    if params.iter().any(|p| !p.is_finite()) {
        return Evaluation::failed(Status::InvalidInput, 0);
    }
    let Ok(mut policy) = Policy::new(env.policy_shape(), params) else {
        return Evaluation::failed(Status::InvalidInput, 0);
    };
    let mut steps = 0u32;
    // rapier is not expected to panic on finite input; should it ever, the evaluation is
    // reported as diverged rather than taking the worker down.
    let outcome = catch_unwind(AssertUnwindSafe(|| {
        let mut task = env.start(seed);
        let mut observation = vec![0.0f32; env.obs_dim];
        let mut action = vec![0.0f32; env.action_dim];
        on_state(&*task);
        while steps < env.max_steps {
            task.observe(&mut observation);
            if observation.iter().any(|o| !o.is_finite()) {
                return (Status::Diverged, Vec::new());
            }
            policy.act(&observation, &mut action);
            if action.iter().any(|a| !a.is_finite()) {
                return (Status::Diverged, Vec::new());
            }
            let step = task.step(&action);
            steps += 1;
            on_state(&*task);
            match step {
                crate::StepOutcome::Running => {}
                crate::StepOutcome::Done => break,
                crate::StepOutcome::Diverged => return (Status::Diverged, Vec::new()),
            }
        }
        let descriptor = task.descriptor();
        let status = if descriptor.iter().all(|d| d.is_finite()) {
            Status::Ok
        } else {
            Status::Diverged
        };
        (status, descriptor)
    }));
    match outcome {
        Ok((Status::Ok, descriptor)) => Evaluation {
            status: Status::Ok,
            steps,
            descriptor,
        },
        Ok((status, _)) => Evaluation::failed(status, steps),
        Err(_) => Evaluation::failed(Status::Diverged, steps),
    }
}

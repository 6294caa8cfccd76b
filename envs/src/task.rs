//! The interface every environment implements so that one episode loop ([`crate::rollout`])
//! drives them all.

/// What a physics step reports to the episode loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepOutcome {
    /// Keep stepping.
    Running,
    /// The episode's own end rule fired.
    Done,
    /// The physics state became non-finite.
    Diverged,
}

/// One episode of one environment, built fresh by [`crate::EnvSpec`] for every rollout.
pub trait Task {
    /// Writes the current observation (length [`crate::EnvSpec::obs_dim`]).
    fn observe(&self, observation: &mut [f32]);
    /// Applies a finite action (length [`crate::EnvSpec::action_dim`]) and advances the
    /// simulation by one step.
    fn step(&mut self, action: &[f32]) -> StepOutcome;
    /// The raw behaviour descriptor of the episode so far (one value per grid axis).
    fn descriptor(&self) -> Vec<f32>;
    /// A short summary of the state for traces and renders: the positions of the
    /// environment's main bodies, flattened as `[x0, y0, x1, y1, ...]` in world units.
    fn trace_points(&self) -> Vec<f32>;
    /// Every body of the episode with its shape, for 3D scenes and pictures (read after
    /// reset; see [`crate::scene`]).
    fn scene(&self) -> crate::scene::Scene;
    /// Appends the current pose of every body of [`Task::scene`], in its order.
    fn poses(&self, out: &mut Vec<crate::scene::Pose>);
}

//! Checking workers' answers: which answers are checked, how two answers are compared,
//! the master's own evaluations, and what an experiment hears when a worker was wrong.
//!
//! A rollout is a pure function of (env, task seed, parameters), so two honest workers of
//! the same build give the same bits, and so does the master (the golden rollouts at join
//! make sure of the build). The [`super::dispatcher::Dispatcher`] holds back a share of
//! every worker's answers ([`Selector`]) until a second evaluation agrees; when two
//! disagree the master's own evaluation decides, because it is the reference the embedded
//! run would use.
//!
//! An answer that was delivered unverified may already be in an archive when its worker is
//! later found wrong. The experiment then goes back to a checkpoint that predates the
//! worker's first unverified answer: a [`Rollback`] carries that point as a *mark*, the
//! evaluations the experiment had at its latest checkpoint when the answer was submitted.

use std::sync::mpsc;

use poms_envs::{EnvSpec, Evaluation};

/// One worker's answer to a chunk, held until it is verified.
#[derive(Debug, Clone)]
pub struct Claim {
    /// The dispatcher's id of the worker.
    pub worker: super::dispatcher::WorkerId,
    /// Its name, for the ban list and the logs.
    pub name: String,
    /// What it answered.
    pub evaluations: Vec<Evaluation>,
}

/// An evaluation the master runs itself: a second opinion or a tie-break on primary
/// chunk `of`.
#[derive(Debug)]
pub struct LocalJob {
    /// The primary chunk's batch id.
    pub of: u64,
    /// Its env.
    pub env: EnvSpec,
    /// Its task seed.
    pub task_seed: u64,
    /// Its packed parameters (little-endian f32, `count × param_count`).
    pub params: prost::bytes::Bytes,
}

/// Runs the master's own evaluations one after the other on this thread until every
/// sender is gone, handing each result to `done(of, evaluations)`.
pub fn run_local_jobs(jobs: &mpsc::Receiver<LocalJob>, mut done: impl FnMut(u64, Vec<Evaluation>)) {
    while let Ok(job) = jobs.recv() {
        let count = job.params.len() / 4 / job.env.param_count().max(1);
        // The master packed these itself (`Dispatcher::submit`): they unpack.
        let Ok(flat) = poms_proto::unpack_f32(&job.params, count * job.env.param_count()) else {
            tracing::error!(
                batch = job.of,
                "a chunk's own parameters do not unpack; skipped"
            );
            continue;
        };
        let policies: Vec<&[f32]> = flat.chunks(job.env.param_count().max(1)).collect();
        let evaluations = poms_envs::evaluate_batch(&job.env, job.task_seed, &policies, 1);
        done(job.of, evaluations);
    }
}

/// Where an experiment must go back to because a worker it took unverified answers from
/// was found wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rollback {
    /// The evaluations at the experiment's latest checkpoint when the worker's first
    /// unverified answer was submitted: a checkpoint at or before it is clean.
    pub mark: u64,
    /// The worker found wrong.
    pub worker: String,
    /// Why.
    pub reason: String,
}

/// What verification cost one experiment.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VerificationStats {
    /// Policies evaluated a second (or third) time; not part of the budget.
    pub evaluations: u64,
    /// Workers found wrong while it ran.
    pub workers_refused: u64,
}

/// Picks the answers to verify: each with probability `share`, from a generator seeded by
/// the clock and the process, so a worker cannot predict which of its answers are checked.
/// Which answers are verified never changes a result, only what verification costs.
#[derive(Debug, Clone, Default)]
pub struct Selector {
    share: f64,
    state: u64,
}

impl Selector {
    /// Verifies `share` (clamped to 0..=1) of the answers.
    pub fn new(share: f64) -> Self {
        let clock = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        Self {
            share: share.clamp(0.0, 1.0),
            state: clock ^ (u64::from(std::process::id()) << 32) ^ 0x9E37_79B9_7F4A_7C15,
        }
    }

    /// Whether to verify the next answer.
    pub fn pick(&mut self) -> bool {
        if self.share >= 1.0 {
            return true;
        }
        // splitmix64
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 / (1u64 << 53) as f64) < self.share
    }
}

/// The first way two answers to the same chunk differ (status, steps or a descriptor
/// value's bits), or `None` when they agree to the bit.
pub fn first_difference(a: &[Evaluation], b: &[Evaluation]) -> Option<String> {
    if a.len() != b.len() {
        return Some(format!("{} evaluations against {}", a.len(), b.len()));
    }
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        if x.status != y.status {
            return Some(format!(
                "policy {i}: status {:?} against {:?}",
                x.status, y.status
            ));
        }
        if x.steps != y.steps {
            return Some(format!("policy {i}: {} steps against {}", x.steps, y.steps));
        }
        if x.descriptor.len() != y.descriptor.len() {
            return Some(format!(
                "policy {i}: {} descriptor values against {}",
                x.descriptor.len(),
                y.descriptor.len()
            ));
        }
        for (k, (p, q)) in x.descriptor.iter().zip(&y.descriptor).enumerate() {
            if p.to_bits() != q.to_bits() {
                return Some(format!("policy {i}: descriptor[{k}] {p} against {q}"));
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use poms_envs::Status;

    fn ok(steps: u32, descriptor: &[f32]) -> Evaluation {
        Evaluation {
            status: Status::Ok,
            steps,
            descriptor: descriptor.to_vec(),
        }
    }

    #[test]
    fn answers_agree_only_to_the_bit() {
        let a = vec![ok(10, &[0.5, 1.0])];
        assert_eq!(first_difference(&a, &a.clone()), None);
        let nudged = vec![ok(10, &[0.5, f32::from_bits(1.0f32.to_bits() + 1)])];
        assert!(
            first_difference(&a, &nudged).is_some_and(|d| d.starts_with("policy 0: descriptor[1]")),
            "{:?}",
            first_difference(&a, &nudged)
        );
        assert!(first_difference(&a, &[ok(11, &[0.5, 1.0])]).is_some());
        assert!(first_difference(&a, &[]).is_some());
    }

    #[test]
    fn the_selector_verifies_about_its_share() {
        let mut all = Selector::new(1.0);
        assert!((0..100).all(|_| all.pick()));
        let mut none = Selector::new(0.0);
        assert!((0..100).all(|_| !none.pick()));
        let mut some = Selector::new(0.25);
        let picked = (0..10_000).filter(|_| some.pick()).count();
        assert!((2_000..3_000).contains(&picked), "{picked} of 10000");
    }
}

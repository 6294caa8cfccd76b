//! The bound a synchronous schedule sets, from an embedded run of the same experiment.
//!
//! The experiment runs embedded (`results::run_into`, its logs and files included) with
//! an evaluator that answers instantly with the simulated results and records each
//! batch's rollout times. What remains between batches is the driver's own serial work
//! (children, insertion, logging, checkpoints, refits), which no number of slots shortens.
//! With `S` slots an iteration's rollouts take at least `max(sum / S, longest)`. So
//!
//! ```text
//! T_bound(S) = serial + Σ_iterations max(sum_i / S, longest_i)
//! U_bound(S) = Σ rollout time / (S · T_bound(S))        (the Amdahl figure)
//! ```
//!
//! `max(sum / S, longest)` needs a clairvoyant dispatcher: one that knows each rollout's
//! duration before it runs. No dispatcher does, so beside it is the **online** bound: the
//! makespan of an ideal list schedule that does not know durations, each slot taking the
//! next child (in candidate order) the instant it is free, with no message costs. The gap
//! between the two is the schedule's (the variance of rollout lengths); the gap between the
//! online bound and the measured time is the service's.
//!
//! The embedded run's files are also the reference every distributed run must equal.

use std::time::{Duration, Instant};

use poms_envs::{EnvSpec, Evaluation};
use poms_master::config::ExperimentSpec;
use poms_master::driver::Experiment;
use poms_master::evaluator::{Evaluator, EvaluatorError};

use super::sim::{self, Distribution, Model};

/// Answers instantly with the simulated results, recording every batch.
struct Instantly<'a> {
    distribution: &'a Distribution,
    model: Model,
    /// Per batch: when it was asked for, when it was answered, its rollout times (s).
    batches: Vec<(Instant, Instant, Vec<f64>)>,
}

impl Evaluator for Instantly<'_> {
    fn evaluate(
        &mut self,
        env: &EnvSpec,
        _task_seed: u64,
        batch: &[Vec<f32>],
    ) -> Result<Vec<Evaluation>, EvaluatorError> {
        let asked = Instant::now();
        let (evaluations, times): (Vec<Evaluation>, Vec<f64>) = batch
            .iter()
            .map(|p| {
                let (evaluation, took) = sim::simulate(env, self.distribution, self.model, p);
                (evaluation, took.as_secs_f64())
            })
            .unzip();
        self.batches.push((asked, Instant::now(), times));
        Ok(evaluations)
    }
}

/// The schedule of one experiment, as the embedded run found it.
#[derive(Debug, Clone)]
pub struct Schedule {
    /// The driver's serial work, seconds.
    pub serial: f64,
    /// Of which before the first batch of each loop (its refit, and that batch's children).
    pub refits: f64,
    /// CPU seconds of this process during the embedded run.
    pub cpu: f64,
    /// Per batch: each child's rollout time in candidate order, seconds.
    pub rollouts: Vec<Vec<f64>>,
    /// Per iteration, from the embedded run's log: seconds since the previous one, and
    /// whether a refit opened it.
    pub iterations: Vec<(f64, bool)>,
    /// Digest of the result files.
    pub digest: u64,
}

impl Schedule {
    /// Total rollout time, slot-seconds.
    pub fn work(&self) -> f64 {
        self.rollouts.iter().flatten().sum()
    }

    /// The shortest wall time `slots` slots could take.
    pub fn bound_seconds(&self, slots: usize) -> f64 {
        self.seconds_with(clairvoyant_makespan, slots)
    }

    /// The shortest wall time `slots` slots could take under online dispatch.
    pub fn online_bound_seconds(&self, slots: usize) -> f64 {
        self.seconds_with(online_makespan, slots)
    }

    /// The serial work plus every batch's rollouts laid out on `slots` by `makespan`.
    fn seconds_with(&self, makespan: fn(&[f64], usize) -> f64, slots: usize) -> f64 {
        self.serial
            + self
                .rollouts
                .iter()
                .map(|times| makespan(times, slots))
                .sum::<f64>()
    }

    /// The best utilisation `slots` slots could reach under online dispatch.
    pub fn online_bound_utilisation(&self, slots: usize) -> f64 {
        self.work() / (slots as f64 * self.online_bound_seconds(slots))
    }

    /// The best utilisation `slots` slots could reach (the Amdahl figure).
    pub fn bound_utilisation(&self, slots: usize) -> f64 {
        self.work() / (slots as f64 * self.bound_seconds(slots))
    }
}

/// Runs `spec` embedded and returns its schedule.
pub fn embedded(
    spec: &ExperimentSpec,
    distribution: &Distribution,
    model: Model,
) -> Result<Schedule, Box<dyn std::error::Error>> {
    let dir = tempfile::tempdir()?;
    let run = dir.path().join("run");
    poms_master::results::prepare_dir(&run, false)?;
    let mut evaluator = Instantly {
        distribution,
        model,
        batches: Vec::new(),
    };
    let mut experiment = Experiment::new(spec.clone())?;
    let cpu_before = super::slots::process_cpu_seconds();
    let started = Instant::now();
    poms_master::results::run_into(&mut experiment, &mut evaluator, &run, &mut ())?;
    let wall = started.elapsed();
    let cpu = super::slots::process_cpu_seconds() - cpu_before;
    let answering: Duration = evaluator
        .batches
        .iter()
        .map(|(asked, answered, _)| *answered - *asked)
        .sum();
    // A loop's refit runs just before its first batch is asked for.
    let initial_batches = spec
        .initial_population
        .min(spec.evals)
        .div_ceil(spec.batch_size.max(1));
    let mut refits = 0.0;
    let mut previous = started;
    for (index, (asked, answered, _)) in evaluator.batches.iter().enumerate() {
        let index = index as u64;
        if index >= initial_batches
            && (index - initial_batches).is_multiple_of(spec.iterations_per_loop.max(1))
        {
            refits += (*asked - previous).as_secs_f64();
        }
        previous = *answered;
    }
    Ok(Schedule {
        serial: (wall - answering).as_secs_f64(),
        refits,
        cpu,
        rollouts: evaluator
            .batches
            .iter()
            .map(|(_, _, times)| times.clone())
            .collect(),
        digest: super::run::digest(&run)?,
        iterations: iteration_times(&run)?,
    })
}

/// Per iteration of the run in `dir`, from its log: the seconds since the previous one
/// (the log's elapsed time at each iteration) and whether a refit opened it.
pub fn iteration_times(
    dir: &std::path::Path,
) -> Result<Vec<(f64, bool)>, Box<dyn std::error::Error>> {
    let mut times = Vec::new();
    let mut last = 0.0;
    poms_master::log::stream_log_file(&dir.join(poms_master::log::LOG_FILE), |message| {
        if let poms_master::log::LogMessage::Iteration(m) = message {
            times.push((m.elapsed_seconds - last, m.refit_epochs.is_some()));
            last = m.elapsed_seconds;
        }
        Ok::<(), poms_master::log::LogError>(())
    })?;
    Ok(times)
}

/// The least makespan of `times` on `slots` slots for a dispatcher that knew every
/// duration: no less than an even share of the work, nor than the longest rollout.
pub fn clairvoyant_makespan(times: &[f64], slots: usize) -> f64 {
    let longest = times.iter().copied().fold(0.0, f64::max);
    (times.iter().sum::<f64>() / slots.max(1) as f64).max(longest)
}

/// The makespan of `times` on `slots` slots when each slot, the moment it is free, takes
/// the next rollout in order (greedy list scheduling, no message costs).
pub fn online_makespan(times: &[f64], slots: usize) -> f64 {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    // Free times as integer nanoseconds, so the heap orders them exactly.
    let mut free: BinaryHeap<Reverse<u64>> = (0..slots.max(1)).map(|_| Reverse(0)).collect();
    let mut makespan = 0u64;
    for &t in times {
        let Some(Reverse(start)) = free.pop() else {
            break;
        };
        let end = start + (t * 1e9).round() as u64;
        makespan = makespan.max(end);
        free.push(Reverse(end));
    }
    makespan as f64 * 1e-9
}

/// Between refits: the measured seconds of the iterations no refit opened (`measured`,
/// from the distributed run's log), the least they could take with `slots` slots (the
/// embedded run's time for the same iterations plus their rollouts' least makespan), and
/// their rollout time (slot-seconds).
pub fn between_refits(schedule: &Schedule, measured: &[(f64, bool)], slots: usize) -> Between {
    let mut between = Between::default();
    for ((&(embedded, refit), times), &(distributed, _)) in schedule
        .iterations
        .iter()
        .zip(&schedule.rollouts)
        .zip(measured)
    {
        if !refit {
            between.took += distributed;
            between.least += embedded + clairvoyant_makespan(times, slots);
            between.least_online += embedded + online_makespan(times, slots);
            between.work += times.iter().sum::<f64>();
        }
    }
    between
}

/// The iterations no refit opened, summed (seconds, slot-seconds for `work`).
#[derive(Debug, Clone, Copy, Default)]
pub struct Between {
    /// Measured.
    pub took: f64,
    /// The clairvoyant bound ([`clairvoyant_makespan`] per iteration).
    pub least: f64,
    /// The online bound ([`online_makespan`] per iteration).
    pub least_online: f64,
    /// Rollout time.
    pub work: f64,
}

/// Checks [`online_makespan`] on hand-made cases (run at the start of `single`: this bench
/// has no test harness).
pub fn check_online_makespan() -> Result<(), String> {
    let cases: [(&[f64], usize, f64); 4] = [
        // Two slots: 3 and 1 start at 0; 2 starts when 1 ends, at 1, and ends at 3.
        (&[3.0, 1.0, 2.0], 2, 3.0),
        // A long child last cannot be balanced: 1 and 1 on two slots, then 4 from 1 to 5.
        (&[1.0, 1.0, 4.0], 2, 5.0),
        // One slot: the sum.
        (&[1.0, 2.0, 3.0], 1, 6.0),
        // More slots than children: the longest.
        (&[1.0, 2.0], 8, 2.0),
    ];
    for (times, slots, want) in cases {
        let got = online_makespan(times, slots);
        if (got - want).abs() > 1e-9 {
            return Err(format!(
                "online_makespan({times:?}, {slots}) = {got}, want {want}"
            ));
        }
    }
    Ok(())
}

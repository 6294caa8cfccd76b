//! `-- measure`: each env's rollout-time distribution, as the simulated slots draw from it.
//!
//! Runs a short real MAPE-Iso search per env (its initial population of U(-1, 1) policies,
//! then children of its elites, so the mix of short and long rollouts is a search's, not
//! only random policies') on one thread, timing every rollout. Writes
//! `benches/data/rollout_times/ENV.csv` (`steps,micros`, one rollout a line, in
//! evaluation order). The figures depend on the machine and its load: the files kept
//! with the bench say where they were taken in their first line.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use poms_envs::{EnvKind, EnvSpec, Evaluation};
use poms_master::config::{Algo, ExperimentSpec};
use poms_master::driver::Experiment;
use poms_master::evaluator::{Evaluator, EvaluatorError};

/// Rollouts timed per env: 1,000 of the initial population, then 1,000 children.
const INITIAL: u64 = 1_000;
const TOTAL: u64 = 2_000;

/// Times every rollout of the batches it evaluates, on the calling thread.
struct Timing {
    samples: Vec<(u32, u64)>,
}

impl Evaluator for Timing {
    fn evaluate(
        &mut self,
        env: &EnvSpec,
        task_seed: u64,
        batch: &[Vec<f32>],
    ) -> Result<Vec<Evaluation>, EvaluatorError> {
        Ok(batch
            .iter()
            .map(|policy| {
                let started = Instant::now();
                let evaluation = poms_envs::rollout(env, policy, task_seed);
                let micros = started.elapsed().as_micros() as u64;
                self.samples.push((evaluation.steps, micros.max(1)));
                evaluation
            })
            .collect())
    }
}

/// Measures every env (or those named) and writes their files under `dir`.
pub fn run(dir: &Path, only: &[String]) -> Result<(), Box<dyn std::error::Error>> {
    std::fs::create_dir_all(dir)?;
    for &kind in EnvKind::ALL {
        if !only.is_empty() && !only.iter().any(|name| name == kind.name()) {
            continue;
        }
        let mut spec = ExperimentSpec::paper(kind, Algo::MapeIso, TOTAL, 1);
        spec.initial_population = INITIAL;
        let mut experiment = Experiment::new(spec)?;
        let mut timing = Timing {
            samples: Vec::new(),
        };
        let started = Instant::now();
        while experiment.step(&mut timing)?.is_some() {}
        let path = dir.join(format!("{}.csv", kind.name()));
        let mut out = std::io::BufWriter::new(std::fs::File::create(&path)?);
        let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
        writeln!(
            out,
            "# {} rollouts of a MAPE-Iso search (seed 1, {INITIAL} initial), one thread, load average {}",
            timing.samples.len(),
            load.split_whitespace().next().unwrap_or("?")
        )?;
        writeln!(out, "steps,micros")?;
        for (steps, micros) in &timing.samples {
            writeln!(out, "{steps},{micros}")?;
        }
        out.flush()?;
        let mut micros: Vec<u64> = timing.samples.iter().map(|s| s.1).collect();
        micros.sort_unstable();
        let q = |p: f64| micros[((micros.len() - 1) as f64 * p) as usize];
        println!(
            "{kind}: {} rollouts in {:.1} s; µs median {} p90 {} p99 {} max {}; mean {:.0} → {}",
            micros.len(),
            started.elapsed().as_secs_f64(),
            q(0.5),
            q(0.9),
            q(0.99),
            q(1.0),
            micros.iter().sum::<u64>() as f64 / micros.len() as f64,
            path.display()
        );
    }
    Ok(())
}

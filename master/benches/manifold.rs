//! Manifold benchmarks (`cargo bench -p poms-master --bench manifold -- [SECTION...]`).
//!
//! Sections (all by default):
//! - `child`: one latent child at walker size (P = 2052, H = 100, M = 50): Jacobian-scaled
//!   Σ_Z, Cholesky, sample, decode; and the analytic Jacobian against burn autodiff.
//! - `refit`: one AE refit on a 10,000-policy archive of walker-sized parameters (synthetic).
//! - `schedules`: the `paper` AE schedule against `fast` on real 2D-Striker archives early
//!   and late in a run (held-out error, time, decoded latent steps), and the cost of the
//!   `authors` schedule's first refit.
//! - `steps`: decoded latent steps under `paper` and `pinv` Σ_Z against the
//!   parameter-space step, AE trained on a real 2D-Striker archive.
//! - `loop`: share of a PoMS loop's wall time spent outside rollouts, paper schedule,
//!   2 evaluator threads (2D-Striker unless POMS_BENCH_ENV says otherwise).
//!
//! A smoke run (under `cargo test`, see `common/mode.rs`) runs every section with tiny
//! archives, 2–3 epochs and short loops: the code paths, not the figures.
//!
//! Environment knobs: POMS_BENCH_PAPER_EPOCHS (cap on the paper and authors schedules'
//! epochs in `schedules`, default their 20,000), POMS_BENCH_LOOPS (loops in `loop`, default 2),
//! POMS_BENCH_REFIT_EPOCHS (epochs timed in `refit`, default 10), POMS_BENCH_COVARIANCE
//! (`paper` or `pinv` in `loop`, default paper), POMS_BENCH_SCHEDULE (the AE schedule in
//! `loop` and `steps`: paper, authors or fast; default paper, whose refits run for minutes
//! to hours: the figures in docs/benchmarks.md use `fast`).

use std::time::Instant;

use poms_envs::{EnvKind, EnvSpec, Evaluation};
use poms_master::config::{Algo, ExperimentSpec, LatentCovariance, TrainSchedule};
use poms_master::driver::Experiment;
use poms_master::evaluator::{Evaluator, EvaluatorError, LocalPool};
use poms_master::manifold::autoencoder::Autoencoder;
use poms_master::manifold::train::{HeldOut, TrainConfig, autodiff_jacobian, train};
use poms_master::manifold::{Manifold, sample_latent};
use poms_master::rng::{Stream, stream};
use rand_distr::{Distribution, StandardNormal};

#[path = "common/mode.rs"]
mod mode;
use mode::{Mode, env_usize};

fn child() {
    let (p, h, m) = (2052, 100, 50);
    let ae = Autoencoder::new(p, h, m, &mut stream(1, Stream::Manifold));
    let mut rng = stream(2, Stream::Operator);
    let parents: Vec<Vec<f32>> = (0..200)
        .map(|_| (0..p).map(|_| StandardNormal.sample(&mut rng)).collect())
        .collect();
    let refs: Vec<&[f32]> = parents.iter().map(Vec::as_slice).collect();
    for mode in [LatentCovariance::Paper, LatentCovariance::Pinv] {
        // As the operator does for one iteration: batched encode + decode (mixing test),
        // per-child Jacobian-scaled sample, batched decode of the moved codes.
        let start = Instant::now();
        let zs = ae.encode_batch(&refs);
        let backs = ae.decode_batch(&zs);
        let t_codec = start.elapsed().as_secs_f64();
        let start = Instant::now();
        let moved: Vec<Vec<f64>> = zs
            .iter()
            .map(|z| sample_latent(&ae, z, 0.1, mode, &mut rng).unwrap_or_else(|| z.clone()))
            .collect();
        let t_sample = start.elapsed().as_secs_f64();
        let start = Instant::now();
        let children = ae.decode_batch(&moved);
        let t_decode = start.elapsed().as_secs_f64();
        let n = parents.len() as f64;
        println!(
            "child[{mode}]: {:.1} µs/child = encode+decode (batched) {:.1} + Jacobian-scaled Σ_Z sample {:.1} + decode (batched) {:.1} (P={p}, H={h}, M={m}, batch 200) [{}]",
            1e6 * (t_codec + t_sample + t_decode) / n,
            1e6 * t_codec / n,
            1e6 * t_sample / n,
            1e6 * t_decode / n,
            children.len() + backs.len()
        );
    }
    let z = ae.encode(&parents[0]);
    let start = Instant::now();
    let jtj = ae.jtj(&z);
    let t_fast = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let jac = ae.jacobian(&z);
    let t_explicit = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let auto = autodiff_jacobian(&ae, &z);
    let t_auto = start.elapsed().as_secs_f64();
    let mut worst = 0.0f64;
    let mut scale = 0.0f64;
    for (pi, row) in auto.iter().enumerate() {
        for (mi, v) in row.iter().enumerate() {
            worst = worst.max((v - jac.at(pi, mi)).abs());
            scale = scale.max(jac.at(pi, mi).abs());
        }
    }
    println!(
        "jacobian: JᵀJ via Gram trick {:.3} ms; explicit J (P×M) {:.3} ms; burn autodiff batched backward {:.1} ms; max |J_analytic − J_autodiff| = {worst:.2e} (max |J| {scale:.2e}); JᵀJ[0,0] = {:.4}",
        t_fast * 1e3,
        t_explicit * 1e3,
        t_auto * 1e3,
        jtj.at(0, 0)
    );
}

/// Policies near a 10-dimensional nonlinear manifold in R^P.
fn synthetic(n: usize, p: usize, seed: u64) -> Vec<Vec<f32>> {
    let mut rng = stream(seed, Stream::Operator);
    let k = 10;
    let basis: Vec<f32> = (0..k * p)
        .map(|_| StandardNormal.sample(&mut rng))
        .collect();
    (0..n)
        .map(|_| {
            let t: Vec<f32> = (0..k).map(|_| StandardNormal.sample(&mut rng)).collect();
            (0..p)
                .map(|j| {
                    let s: f32 = (0..k).map(|i| t[i] * basis[i * p + j]).sum();
                    (0.3 * s).tanh()
                })
                .collect()
        })
        .collect()
}

fn default_train() -> TrainConfig {
    let spec = ExperimentSpec::paper(EnvKind::Striker2d, Algo::Poms, 1, 0);
    spec.manifold_settings().train
}

fn refit(mode: Mode) {
    let (n, p) = (mode.pick(10_000, 300), 2052);
    let data = synthetic(n, p, 3);
    let ae = Autoencoder::new(p, 100, 50, &mut stream(1, Stream::Manifold));
    let epochs = env_usize("POMS_BENCH_REFIT_EPOCHS", mode.pick(10, 2)) as u64;
    for (label, lr) in [("default lr", 1e-3), ("paper lr", 1e-5)] {
        let mut config = default_train();
        config.learning_rate = lr;
        config.max_epochs = epochs;
        let start = Instant::now();
        let (_, report) = train(&ae, &data, &config, &mut stream(1, Stream::Manifold));
        let t = start.elapsed().as_secs_f64();
        println!(
            "refit[{label}]: {n} × {p} archive, lr {}, {} epochs in {t:.1} s ({:.2} s/epoch), held-out ‖θ−θ̂‖² {:.4} (first epoch {:.4})",
            config.learning_rate,
            report.epochs,
            t / report.epochs.max(1) as f64,
            report.test_loss,
            report.test_curve.first().copied().unwrap_or(f64::NAN)
        );
    }
}

/// A real archive: mape-iso on 2D-Striker for `evals` evaluations.
fn striker_archive(evals: u64) -> Vec<Vec<f32>> {
    let spec = ExperimentSpec::paper(EnvKind::Striker2d, Algo::MapeIso, evals, 0);
    let mut experiment = Experiment::new(spec).expect("valid");
    let mut pool = LocalPool::new(2);
    while experiment.step(&mut pool).expect("runs").is_some() {}
    let archive = experiment.archive();
    archive
        .filled_cells()
        .iter()
        .filter_map(|c| archive.get(*c).map(|e| e.params.clone()))
        .collect()
}

/// Decoded latent steps ‖D(z′) − D(E(θ))‖, z′ ~ N(E(θ), Σ_Z) under `paper` Σ_Z with
/// σ_Θ = 0.1, for `count` parents drawn from `data`: (median, 10%, 90%).
fn decoded_steps(ae: &Autoencoder, data: &[Vec<f32>], count: usize) -> (f64, f64, f64) {
    let mut rng = stream(7, Stream::Operator);
    let mut steps: Vec<f64> = (0..count)
        .filter_map(|i| {
            let theta = &data[(i * 7919) % data.len()];
            let z = ae.encode(theta);
            let z2 = sample_latent(ae, &z, 0.1, LatentCovariance::Paper, &mut rng)?;
            let (a, b) = (ae.decode(&z), ae.decode(&z2));
            Some(
                a.iter()
                    .zip(&b)
                    .map(|(x, y)| f64::from(x - y).powi(2))
                    .sum::<f64>()
                    .sqrt(),
            )
        })
        .collect();
    steps.sort_by(f64::total_cmp);
    let q = |f: f64| steps[((steps.len() - 1) as f64 * f).round() as usize];
    (q(0.5), q(0.1), q(0.9))
}

/// The `paper` schedule against `fast` on the same real archives, early and late in a run
/// (2D-Striker mape-iso after 2,000 evaluations, the archive a first refit sees, and after
/// 22,000, one loop later), from the same Glorot initialisation and with the same held-out
/// rows (the oldest 30%): epochs, time, held-out error and decoded latent steps. Then the
/// `authors` schedule's first refit (nothing held out, every epoch) on the early archive.
fn schedules(mode: Mode) {
    let max_epochs = env_usize("POMS_BENCH_PAPER_EPOCHS", mode.pick(20_000, 3)) as u64;
    let (early, late) = mode.pick((2_000, 22_000), (200, 400));
    for evals in [early, late] {
        let data = striker_archive(evals);
        let p = data[0].len();
        println!(
            "schedules: 2D-Striker archive after {evals} mape-iso evaluations: {} policies × {p}; parameter-space step σ_Θ √P = {:.2}",
            data.len(),
            0.1 * (p as f64).sqrt()
        );
        let ae = Autoencoder::new(p, 100, 50, &mut stream(1, Stream::Manifold));
        let paper = TrainSchedule::Paper.train_config(64, 0.3);
        let fast = TrainSchedule::Fast.train_config(64, 0.3);
        let candidates = [
            (
                "paper",
                TrainConfig {
                    max_epochs,
                    ..paper
                },
            ),
            (
                "fast (oldest 30% held out)",
                TrainConfig {
                    held_out: HeldOut::Oldest,
                    max_epochs: mode.pick(fast.max_epochs, 3),
                    ..fast
                },
            ),
        ];
        for (label, config) in candidates {
            let start = Instant::now();
            let (trained, report) = train(&ae, &data, &config, &mut stream(1, Stream::Manifold));
            let t = start.elapsed().as_secs_f64();
            let (median, low, high) = decoded_steps(&trained, &data, 300);
            println!(
                "schedules[{label}, {evals}]: {} epochs in {t:.1} s ({:.1} ms/epoch), held-out ‖θ−θ̂‖² {:.2}; decoded step median {median:.2} (10–90%: {low:.2}–{high:.2})",
                report.epochs,
                1e3 * t / report.epochs.max(1) as f64,
                report.test_loss,
            );
        }
        if evals == early {
            let config = TrainConfig {
                test_share: 0.0,
                max_epochs,
                ..TrainSchedule::Authors.train_config(64, 0.3)
            };
            let start = Instant::now();
            let (trained, report) = train(&ae, &data, &config, &mut stream(1, Stream::Manifold));
            let t = start.elapsed().as_secs_f64();
            let (median, low, high) = decoded_steps(&trained, &data, 300);
            println!(
                "schedules[authors' first refit, {evals}]: {} epochs in {t:.1} s, training ‖θ−θ̂‖² {:.2}; decoded step median {median:.2} (10–90%: {low:.2}–{high:.2})",
                report.epochs, report.test_loss,
            );
        }
    }
}

/// Decoded step sizes: ‖D(z') − D(E(θ))‖ for z' ~ N(E(θ), Σ_Z) under `paper` and `pinv`,
/// against the parameter-space step ‖N(0, σ_Θ² I)‖ ≈ σ_Θ √P, on an AE trained (default
/// schedule) on a real 2D-Striker archive.
fn steps(mode: Mode) {
    let data = striker_archive(mode.pick(12_000, 300));
    let p = data[0].len();
    let mut spec = ExperimentSpec::paper(EnvKind::Striker2d, Algo::Poms, 1, 0);
    spec.manifold.schedule = schedule_knob();
    let settings = spec.manifold_settings();
    let ae = Autoencoder::new(
        p,
        settings.hidden_size,
        settings.latent_size,
        &mut stream(1, Stream::Manifold),
    );
    let mut train_config = settings.train;
    train_config.max_epochs = mode.pick(train_config.max_epochs, 3);
    let (ae, report) = train(&ae, &data, &train_config, &mut stream(1, Stream::Manifold));
    let sigma = settings.sigma_theta;
    let parents: Vec<&[f32]> = data.iter().take(300).map(Vec::as_slice).collect();
    let zs = ae.encode_batch(&parents);
    let centres = ae.decode_batch(&zs);
    let mut rng = stream(9, Stream::Operator);
    let norm = |a: &[f32], b: &[f32]| -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let mut line = format!(
        "steps: AE on {} 2D-Striker elites (held-out {:.2}), σ_Θ = {sigma}, P = {p}, M = {}: parameter-space step σ_Θ√P = {:.3}",
        data.len(),
        report.test_loss,
        settings.latent_size,
        sigma * (p as f64).sqrt()
    );
    for mode in [LatentCovariance::Paper, LatentCovariance::Pinv] {
        let moved: Vec<Vec<f64>> = zs
            .iter()
            .map(|z| sample_latent(&ae, z, sigma, mode, &mut rng).unwrap_or_else(|| z.clone()))
            .collect();
        let children = ae.decode_batch(&moved);
        let mut norms: Vec<f64> = children
            .iter()
            .zip(&centres)
            .map(|(c, d)| norm(c, d))
            .collect();
        norms.sort_by(f64::total_cmp);
        line.push_str(&format!(
            "; {mode}: decoded step median {:.3} (10%: {:.3}, 90%: {:.3})",
            norms[norms.len() / 2],
            norms[norms.len() / 10],
            norms[norms.len() * 9 / 10]
        ));
    }
    println!("{line}");
}

struct Timed<E> {
    inner: E,
    seconds: f64,
}

impl<E: Evaluator> Evaluator for Timed<E> {
    fn evaluate(
        &mut self,
        env: &EnvSpec,
        task_seed: u64,
        batch: &[Vec<f32>],
    ) -> Result<Vec<Evaluation>, EvaluatorError> {
        let start = Instant::now();
        let out = self.inner.evaluate(env, task_seed, batch);
        self.seconds += start.elapsed().as_secs_f64();
        out
    }
}

/// POMS_BENCH_SCHEDULE: the AE schedule of `loop` and `steps` (default: the spec default).
fn schedule_knob() -> TrainSchedule {
    match std::env::var("POMS_BENCH_SCHEDULE") {
        Err(_) => TrainSchedule::default(),
        Ok(name) => poms_master::config::parse_name(&name).unwrap_or_else(|_| {
            eprintln!("POMS_BENCH_SCHEDULE={name}: expected paper, authors or fast");
            std::process::exit(2);
        }),
    }
}

fn poms_loop_share(mode: Mode) {
    let loops = env_usize("POMS_BENCH_LOOPS", 2) as u64;
    // The paper's schedule (2,000 initial, 100 iterations × 200 per loop); a smoke run's
    // loops are 3 iterations × 20 after 40 initial policies, with at most 3 epochs a refit.
    let (initial, iterations, batch) = mode.pick((2_000, 100, 200), (40, 3, 20));
    let evals = initial + loops * iterations * batch;
    let env: EnvKind = std::env::var("POMS_BENCH_ENV")
        .map(|e| e.parse().expect("an env name"))
        .unwrap_or(EnvKind::Striker2d);
    let mut spec = ExperimentSpec::paper(env, Algo::Poms, evals, 0);
    spec.initial_population = initial;
    spec.iterations_per_loop = iterations;
    spec.batch_size = batch;
    if mode == Mode::Smoke {
        spec.manifold.max_epochs = Some(3);
    }
    if let Ok(mode) = std::env::var("POMS_BENCH_COVARIANCE") {
        spec.manifold.latent_covariance = mode.parse().expect("paper or pinv");
    }
    spec.manifold.schedule = schedule_knob();
    let mut experiment = Experiment::new(spec.clone()).expect("valid");
    let mut pool = Timed {
        inner: LocalPool::new(2),
        seconds: 0.0,
    };
    let (mut wall, mut rollouts) = (0.0, 0.0);
    // Outside-rollout time of iterations that open a loop (refit + ask + archive) and of
    // the others (ask + archive), to split the refit out.
    let (mut opening, mut other, mut other_count) = (0.0, 0.0, 0usize);
    let mut refits = Vec::new();
    let (mut latent, mut mutated) = (0usize, 0usize);
    loop {
        let start = Instant::now();
        let before = pool.seconds;
        let Some(step) = experiment.step(&mut pool).expect("runs") else {
            break;
        };
        let (record, candidates) = (step.record, step.candidates);
        if record.loop_index == 0 {
            continue;
        }
        let step_wall = start.elapsed().as_secs_f64();
        let step_rollouts = pool.seconds - before;
        wall += step_wall;
        rollouts += step_rollouts;
        if let Some(r) = &record.refit {
            refits.push((r.epochs, (r.test_loss * 1e4).round() / 1e4));
            opening += step_wall - step_rollouts;
        } else {
            other += step_wall - step_rollouts;
            other_count += 1;
        }
        mutated += candidates.len();
        latent += candidates
            .iter()
            .filter(|c| c.origin == poms_master::operators::Origin::LatentSpace)
            .count();
    }
    let per_iteration = other / other_count.max(1) as f64;
    let refit_seconds = opening - per_iteration * refits.len() as f64;
    println!(
        "loop[{env}, {}]: {loops} PoMS loops of {iterations} × {batch} evaluations, AE schedule {:?}, 2 threads: wall {wall:.1} s, rollouts {rollouts:.1} s, outside rollouts {:.1} s = {:.1}% (refits {refit_seconds:.1} s, children + archive {:.1} ms per iteration); refits (epochs, held-out) {refits:?}; latent children {latent}/{mutated}",
        spec.manifold.latent_covariance,
        spec.manifold.schedule,
        wall - rollouts,
        100.0 * (wall - rollouts) / wall.max(1e-9),
        1e3 * per_iteration
    );
}

fn main() {
    let mode = Mode::detect();
    for section in mode::sections(&["child", "refit", "schedules", "loop", "steps"]) {
        match section {
            "child" => child(),
            "refit" => refit(mode),
            "schedules" => schedules(mode),
            "loop" => poms_loop_share(mode),
            _ => steps(mode),
        }
    }
}

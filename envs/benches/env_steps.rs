//! Steps/s and rollouts/s of every environment on one thread, policy included.
//!
//! Run: `cargo bench -p poms-envs --bench env_steps` (optionally `-- ENV_NAME ...`).
//! A plain harness: one warm-up rollout, then U(-1, 1) policies for at least 3 s per env
//! (a smoke run, under `cargo test`: 3 rollouts per env; see `mode.rs`).

use std::time::{Duration, Instant};

use poms_envs::{EnvKind, rollout};

// The workspace's one bench-mode helper lives with the master's benches.
#[path = "../../master/benches/common/mode.rs"]
mod mode;

fn main() {
    let mode = mode::Mode::detect();
    let names: Vec<&'static str> = EnvKind::ALL.iter().map(|k| k.name()).collect();
    let wanted = mode::sections(&names);
    let (min_time, min_rollouts) = mode.pick((Duration::from_secs(3), 20), (Duration::ZERO, 3));
    println!("| env | rollouts/s | env steps/s | mean steps/rollout |");
    println!("|---|---:|---:|---:|");
    for kind in EnvKind::ALL {
        if !wanted.contains(&kind.name()) {
            continue;
        }
        let spec = kind.spec();
        let mut state: u64 = 42;
        let mut params = vec![0.0f32; spec.param_count()];
        let mut next_policy = |params: &mut Vec<f32>| {
            for p in params.iter_mut() {
                state = state
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                *p = ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0;
            }
        };
        next_policy(&mut params);
        std::hint::black_box(rollout(&spec, &params, 7));
        let (mut rollouts, mut steps) = (0u64, 0u64);
        let start = Instant::now();
        while start.elapsed() < min_time || rollouts < min_rollouts {
            next_policy(&mut params);
            let evaluation = std::hint::black_box(rollout(&spec, &params, 7));
            rollouts += 1;
            steps += u64::from(evaluation.steps);
        }
        let seconds = start.elapsed().as_secs_f64();
        assert!(
            steps >= rollouts,
            "{}: a rollout takes at least one step",
            kind.name()
        );
        println!(
            "| {} | {:.1} | {:.0} | {:.1} |",
            kind.name(),
            rollouts as f64 / seconds,
            steps as f64 / seconds,
            steps as f64 / rollouts as f64
        );
    }
}

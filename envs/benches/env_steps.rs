//! Steps/s and rollouts/s of every environment on one thread, policy included.
//!
//! Run: `cargo bench -p poms-envs --bench env_steps` (optionally `-- ENV_NAME ...`).
//! A plain harness: one warm-up rollout, then U(-1, 1) policies for at least 3 s per env.

use std::time::{Duration, Instant};

use poms_envs::{EnvKind, rollout};

fn main() {
    let wanted: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with('-')).collect();
    println!("| env | rollouts/s | env steps/s | mean steps/rollout |");
    println!("|---|---:|---:|---:|");
    for kind in EnvKind::ALL {
        if !wanted.is_empty() && !wanted.iter().any(|w| w == kind.name()) {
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
        while start.elapsed() < Duration::from_secs(3) || rollouts < 20 {
            next_policy(&mut params);
            let evaluation = std::hint::black_box(rollout(&spec, &params, 7));
            rollouts += 1;
            steps += u64::from(evaluation.steps);
        }
        let seconds = start.elapsed().as_secs_f64();
        println!(
            "| {} | {:.1} | {:.0} | {:.1} |",
            kind.name(),
            rollouts as f64 / seconds,
            steps as f64 / seconds,
            steps as f64 / rollouts as f64
        );
    }
}

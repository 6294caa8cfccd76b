//! The simulated rollout: a deterministic function of a policy's parameter bits.
//!
//! A policy's hash picks one measured rollout of its env (its steps and its duration,
//! scaled by the time scale) and one of `reach` cells of the env's grid (the descriptor is
//! that cell's centre). The same policy gets the same answer on every slot and in the
//! embedded reference run, so results can be compared byte for byte, and `reach` keeps the
//! archive at the size a real search of this length grows, so refits cost what they do.

use std::collections::HashMap;
use std::path::Path;
use std::time::Duration;

use poms_envs::{EnvKind, EnvSpec, Evaluation, Status};

/// The measured rollouts of one env: `(steps, micros)`, in the order they were measured.
#[derive(Debug, Clone)]
pub struct Distribution {
    samples: Vec<(u32, u64)>,
}

impl Distribution {
    /// Reads `steps,micros` lines (a `#` comment line and the header are skipped).
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let mut samples = Vec::new();
        for (number, line) in text.lines().enumerate() {
            if line.starts_with('#') || line.starts_with("steps") || line.trim().is_empty() {
                continue;
            }
            let parsed = line.split_once(',').and_then(|(steps, micros)| {
                Some((steps.trim().parse().ok()?, micros.trim().parse().ok()?))
            });
            match parsed {
                Some(sample) => samples.push(sample),
                None => {
                    return Err(format!(
                        "{}:{}: not `steps,micros`",
                        path.display(),
                        number + 1
                    ));
                }
            }
        }
        if samples.is_empty() {
            return Err(format!("{}: no samples", path.display()));
        }
        Ok(Self { samples })
    }

    /// Mean rollout time, seconds (unscaled).
    pub fn mean_seconds(&self) -> f64 {
        self.samples.iter().map(|s| s.1 as f64).sum::<f64>() / self.samples.len() as f64 / 1e6
    }

    /// The `q` quantile of the rollout time, seconds (unscaled).
    pub fn quantile_seconds(&self, q: f64) -> f64 {
        let mut micros: Vec<u64> = self.samples.iter().map(|s| s.1).collect();
        micros.sort_unstable();
        micros[((micros.len() - 1) as f64 * q.clamp(0.0, 1.0)) as usize] as f64 / 1e6
    }
}

/// Where the measured distributions are kept.
pub fn data_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/data/rollout_times")
}

/// Every env's distribution found under `dir`.
pub fn load_all(dir: &Path) -> Result<HashMap<EnvKind, Distribution>, String> {
    let mut all = HashMap::new();
    for &kind in EnvKind::ALL {
        let path = dir.join(format!("{}.csv", kind.name()));
        if path.exists() {
            all.insert(kind, Distribution::load(&path)?);
        }
    }
    Ok(all)
}

/// How simulated rollouts are drawn.
#[derive(Debug, Clone, Copy)]
pub struct Model {
    /// Rollout durations are the measured ones times this.
    pub time_scale: f64,
    /// Distinct cells a descriptor can land in.
    pub reach: usize,
}

/// SplitMix64's finaliser: a cheap, well-mixed hash step.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A hash of the policy's parameter bits.
pub fn policy_hash(params: &[f32]) -> u64 {
    params
        .iter()
        .fold(0x5eed_u64, |h, p| mix(h ^ u64::from(p.to_bits())))
}

/// The simulated evaluation of `params` and how long its rollout takes.
pub fn simulate(
    env: &EnvSpec,
    distribution: &Distribution,
    model: Model,
    params: &[f32],
) -> (Evaluation, Duration) {
    let hash = policy_hash(params);
    let (steps, micros) = distribution.samples[(hash % distribution.samples.len() as u64) as usize];
    let cells = env.cell_count().max(1);
    let reach = model.reach.clamp(1, cells) as u64;
    // Spread the reachable cells over the grid (a large odd stride), so every axis varies.
    let cell = ((mix(hash) % reach) as u128 * 0x9e37_79b9_u128 % cells as u128) as usize;
    let mut rest = cell;
    let mut descriptor = vec![0.0f32; env.grid.len()];
    for (value, axis) in descriptor.iter_mut().zip(env.grid).rev() {
        let bin = rest % axis.bins;
        rest /= axis.bins;
        *value = (axis.low + (bin as f64 + 0.5) * (axis.high - axis.low) / axis.bins as f64) as f32;
    }
    let evaluation = Evaluation {
        status: Status::Ok,
        steps: steps.min(env.max_steps),
        descriptor,
    };
    (
        evaluation,
        Duration::from_secs_f64(micros as f64 * model.time_scale / 1e6),
    )
}

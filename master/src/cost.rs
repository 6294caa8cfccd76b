//! What an experiment would cost in memory, checked against the master's budget before it
//! starts (`run`, `sweep` and `serve`'s `Submit` alike).
//!
//! [`ExperimentSpec::validate`] bounds every size field on its own; this adds them up. The
//! estimate is deliberately pessimistic: the archive is counted at its full grid (every
//! cell filled), and phases that never overlap in time (a refit, a checkpoint being
//! written) are added rather than maxed, so a spec that passes cannot grow the master past
//! its budget however the search goes. The paper's presets stay well under 4 GiB (the
//! largest, PoMS-PCA on Bipedal-Walker with its 50,000 cells, at about 3.5 GiB).

use std::fmt;

use crate::config::{Algo, ExperimentSpec, TrainSchedule};

/// Bytes of an `f32` and an `f64`.
const F32: u128 = 4;
const F64: u128 = 8;
/// Bookkeeping per archive cell besides the floats: the slot with its two `Vec` headers,
/// the cell's revision and first-filled index, allocator headers.
const CELL_OVERHEAD: u128 = 96;
/// Bookkeeping per policy in flight (ids, status, descriptor, wire framing).
const CANDIDATE_OVERHEAD: u128 = 64;
/// Extra directions the randomised PCA fits beyond the latent size (see manifold::pca).
const PCA_OVERSAMPLING: u128 = 10;

/// The memory an experiment would hold at most, by part, in bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CostEstimate {
    /// The archive at full grid (cells × (params + descriptor) × 4 bytes), twice: the live
    /// one and the snapshot `serve` keeps for `GetArchive`.
    pub archive: u64,
    /// A checkpoint at a loop boundary: the message and its encoding, each about an
    /// archive (and the `authors` training set, when kept).
    pub checkpoint: u64,
    /// The autoencoder: weights, the training copy, Adam's two moments, the gradients and
    /// the copy logged after the refit; the decoder's H × H Gram matrix and its Cholesky
    /// factor. For PCA, its P × M basis.
    pub model: u64,
    /// A refit's data: the training rows copied out of the archive, the held-out set, the
    /// minibatch activations, rescoring the archive (its rows flattened and
    /// reconstructed), the latent codes kept per cell, the loss curves; PCA's centred f64
    /// copy; the `authors` schedule's own training set.
    pub training: u64,
    /// Jacobian work per child: P × M, M × H twice, M × M and the H × H factor.
    pub jacobian: u64,
    /// Batches in flight: the candidates, the batch handed to the evaluator, its wire
    /// chunks and the results.
    pub batches: u64,
}

impl CostEstimate {
    /// Everything added up.
    pub fn total(&self) -> u64 {
        [
            self.archive,
            self.checkpoint,
            self.model,
            self.training,
            self.jacobian,
            self.batches,
        ]
        .iter()
        .fold(0u64, |sum, part| sum.saturating_add(*part))
    }
}

impl fmt::Display for CostEstimate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "about {} (archive at full grid {}, checkpoint {}",
            Bytes(self.total()),
            Bytes(self.archive),
            Bytes(self.checkpoint)
        )?;
        if self.model > 0 {
            write!(
                f,
                ", model {}, refit data {}, Jacobian work {}",
                Bytes(self.model),
                Bytes(self.training),
                Bytes(self.jacobian)
            )?;
        }
        write!(f, ", batches in flight {})", Bytes(self.batches))
    }
}

/// A spec whose estimate is over the master's memory budget.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "the experiment would hold {estimate}, over this master's --max-memory of {}; make the \
     largest part smaller (a smaller env grid, manifold.hidden_size or batch_size) or give \
     the master more (--max-memory)",
    Bytes(*budget)
)]
pub struct CostError {
    /// What the experiment would hold.
    pub estimate: CostEstimate,
    /// The budget it was checked against, bytes.
    pub budget: u64,
}

/// Saturating product, so that any spec (validated or not) gives an answer.
fn product(factors: &[u128]) -> u128 {
    factors.iter().fold(1u128, |p, f| p.saturating_mul(*f))
}

fn bytes(value: u128) -> u64 {
    u64::try_from(value).unwrap_or(u64::MAX)
}

impl ExperimentSpec {
    /// The memory this experiment would hold at most (see [`CostEstimate`]).
    pub fn cost(&self) -> CostEstimate {
        let env = self.env.spec();
        let cells = env.cell_count() as u128;
        let p = env.param_count() as u128;
        let d = env.grid.len() as u128;
        let elite = (p + d) * F32;
        let batch = u128::from(self.batch_size);

        let archive = product(&[2, cells, elite + CELL_OVERHEAD]);
        let mut checkpoint = product(&[2, cells, elite + 32]);
        let batches = product(&[4, batch, p * F32 + CANDIDATE_OVERHEAD]);

        let settings = self.manifold_settings();
        let h = settings.hidden_size as u128;
        let m = settings.latent_size as u128;
        let train = settings.train;
        let rows = product(&[cells, p, F32]);
        let rescoring = rows.saturating_mul(2);
        let codes = product(&[cells, m * F64 + 64]);
        let (model, training, jacobian) = match self.algo {
            Algo::Poms | Algo::PomsNoJacobian | Algo::Dde => {
                let weights = product(&[2, p, h])
                    .saturating_add(product(&[2, h, m]))
                    .saturating_add(3 * h + m + p)
                    .saturating_mul(F32);
                let gram = product(&[2, h, h, F64]);
                let model = weights.saturating_mul(6).saturating_add(gram);
                let minibatch = u128::try_from(train.batch_size)
                    .unwrap_or(u128::MAX)
                    .min(cells);
                let activations = product(&[3, minibatch, 2 * p + 2 * h + m, F32]);
                // The held-out share of the training rows, rounded up to a whole share.
                let held_out = rows.saturating_mul((train.test_share * 100.0).ceil() as u128) / 100;
                let curves = product(&[u128::from(train.max_epochs), 3 * F64]);
                let mut training = rows
                    .saturating_add(held_out)
                    .saturating_add(activations)
                    .saturating_add(rescoring)
                    .saturating_add(codes)
                    .saturating_add(curves);
                if self.manifold.schedule == TrainSchedule::Authors {
                    training = training.saturating_add(rows);
                    checkpoint = checkpoint.saturating_add(rows.saturating_mul(2));
                }
                let jacobian = product(&[p, m, F64])
                    .saturating_add(product(&[2, m, h, F64]))
                    .saturating_add(product(&[m, m, F64]))
                    .saturating_add(product(&[h, h, F64]));
                (model, training, jacobian)
            }
            Algo::PomsPca => {
                let model = product(&[p, m + 2, F64]);
                let workspace = product(&[4, p, m + PCA_OVERSAMPLING, F64]);
                let centred = product(&[cells, p, F64]);
                let training = rows
                    .saturating_add(centred)
                    .saturating_add(workspace)
                    .saturating_add(rescoring)
                    .saturating_add(codes);
                (model, training, product(&[p, m, F64]))
            }
            Algo::MapeIso | Algo::MapeIsoLineDd | Algo::PsUniform | Algo::PsGlorot => (0, 0, 0),
        };
        CostEstimate {
            archive: bytes(archive),
            checkpoint: bytes(checkpoint),
            model: bytes(model),
            training: bytes(training),
            jacobian: bytes(jacobian),
            batches: bytes(batches),
        }
    }

    /// The estimate, or why it is over `budget` bytes: the gate `run`, `sweep` and
    /// `serve`'s `Submit` put after [`ExperimentSpec::validate`].
    pub fn check_cost(&self, budget: u64) -> Result<CostEstimate, CostError> {
        let estimate = self.cost();
        if estimate.total() > budget {
            return Err(CostError { estimate, budget });
        }
        Ok(estimate)
    }
}

/// A byte count shown in binary units with three significant digits (`3.47 GiB`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Bytes(pub u64);

impl fmt::Display for Bytes {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const UNITS: [&str; 7] = ["B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
        let mut value = self.0 as f64;
        let mut unit = 0;
        while value >= 1024.0 && unit + 1 < UNITS.len() {
            value /= 1024.0;
            unit += 1;
        }
        if unit == 0 {
            write!(f, "{} B", self.0)
        } else if value >= 100.0 {
            write!(f, "{value:.0} {}", UNITS[unit])
        } else if value >= 10.0 {
            write!(f, "{value:.1} {}", UNITS[unit])
        } else {
            write!(f, "{value:.2} {}", UNITS[unit])
        }
    }
}

/// Parses a byte count for `--max-memory`: a number with an optional unit, `B`, binary
/// `K`/`KiB`, `M`/`MiB`, `G`/`GiB`, `T`/`TiB` or decimal `KB`, `MB`, `GB`, `TB`
/// (case-insensitive; `8GiB`, `1.5 GB`, `500000000`).
pub fn parse_bytes(text: &str) -> Result<u64, String> {
    let text = text.trim();
    let split = text
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(text.len());
    let (number, unit) = text.split_at(split);
    let scale: f64 = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "k" | "kib" => 1024.0,
        "m" | "mib" => 1024.0 * 1024.0,
        "g" | "gib" => 1024.0 * 1024.0 * 1024.0,
        "t" | "tib" => 1024.0 * 1024.0 * 1024.0 * 1024.0,
        "kb" => 1e3,
        "mb" => 1e6,
        "gb" => 1e9,
        "tb" => 1e12,
        other => {
            return Err(format!(
                "unknown unit `{other}` in `{text}`; use B, KiB, MiB, GiB, TiB (or KB, MB, GB, TB)"
            ));
        }
    };
    let value: f64 = number
        .parse()
        .map_err(|_| format!("`{text}` is not a byte count such as 8GiB or 500MB"))?;
    let bytes = value * scale;
    if !(bytes.is_finite() && bytes >= 1.0 && bytes < u64::MAX as f64) {
        return Err(format!(
            "`{text}` is not a usable memory budget (from 1 byte to 16 EiB)"
        ));
    }
    Ok(bytes as u64)
}

/// Used when the machine's memory cannot be read.
pub const FALLBACK_MEMORY_BUDGET: u64 = 8 << 30;

/// The default `--max-memory`: half the machine's memory (`/proc/meminfo`'s MemTotal),
/// leaving the rest to the OS, the evaluator threads and other experiments; inside a
/// container with a memory limit (cgroup v2 `memory.max`), that limit if it is smaller,
/// whole, since it already is the share its operator gave the master (the Kubernetes
/// manifest's 4 GiB fits every paper preset); [`FALLBACK_MEMORY_BUDGET`] where neither can
/// be read.
pub fn default_memory_budget() -> u64 {
    let total = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|text| mem_total(&text));
    let cgroup = std::fs::read_to_string("/sys/fs/cgroup/memory.max")
        .ok()
        .and_then(|text| text.trim().parse::<u64>().ok());
    budget_from(total, cgroup)
}

/// [`default_memory_budget`] from what was read.
fn budget_from(mem_total: Option<u64>, cgroup_limit: Option<u64>) -> u64 {
    match (mem_total, cgroup_limit) {
        (Some(t), Some(c)) => (t / 2).min(c),
        (Some(t), None) => t / 2,
        (None, Some(c)) => c,
        (None, None) => FALLBACK_MEMORY_BUDGET,
    }
}

/// MemTotal of a `/proc/meminfo` text, bytes.
fn mem_total(meminfo: &str) -> Option<u64> {
    let line = meminfo.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line
        .trim_start_matches("MemTotal:")
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    kib.checked_mul(1024)
}

#[cfg(test)]
mod tests {
    use poms_envs::EnvKind;

    use super::*;
    use crate::presets;

    #[test]
    fn every_paper_preset_fits_in_four_gib() {
        let budget = 4u64 << 30;
        for (name, text) in presets::PRESETS {
            let spec = presets::parse(name, text).expect("preset parses");
            spec.validate().expect("preset is valid");
            let estimate = spec
                .check_cost(budget)
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            assert!(estimate.total() > 0, "{name}");
        }
    }

    #[test]
    fn the_archive_at_full_grid_is_counted() {
        let spec = ExperimentSpec::paper(EnvKind::BipedalWalker, Algo::MapeIso, 1000, 1);
        let estimate = spec.cost();
        // 50,000 cells × 2,052 parameters × 4 bytes, twice (live and snapshot).
        let floats = 2 * 50_000 * 2052 * 4;
        assert!(estimate.archive >= floats && estimate.archive < floats * 11 / 10);
        assert_eq!((estimate.model, estimate.training), (0, 0));

        let small = 64 << 20;
        let error = spec.check_cost(small).expect_err("over a 64 MiB budget");
        let text = error.to_string();
        assert!(text.contains("archive at full grid"), "{text}");
        assert!(text.contains("--max-memory of 64.0 MiB"), "{text}");
        assert!(
            text.starts_with("the experiment would hold about"),
            "{text}"
        );
    }

    #[test]
    fn a_wide_autoencoder_costs_hidden_squared() {
        let mut spec = ExperimentSpec::paper(EnvKind::Striker2d, Algo::Poms, 1000, 1);
        let narrow = spec.cost();
        spec.manifold.hidden_size = 4096;
        let wide = spec.cost();
        assert!(wide.model > 40 * narrow.model, "{narrow} vs {wide}");
        assert!(wide.jacobian >= 4096 * 4096 * 8);
        // Unvalidated sizes still give an answer, the largest there is.
        spec.manifold.hidden_size = usize::MAX;
        assert_eq!(spec.cost().total(), u64::MAX);
        assert!(spec.check_cost(u64::MAX - 1).is_err());
    }

    #[test]
    fn byte_counts_parse_and_print() {
        assert_eq!(parse_bytes("8GiB"), Ok(8 << 30));
        assert_eq!(parse_bytes("8 gib"), Ok(8 << 30));
        assert_eq!(parse_bytes("8G"), Ok(8 << 30));
        assert_eq!(parse_bytes("1.5GB"), Ok(1_500_000_000));
        assert_eq!(parse_bytes("512MiB"), Ok(512 << 20));
        assert_eq!(parse_bytes("1000"), Ok(1000));
        for bad in [
            "",
            "0",
            "-1GiB",
            "8 parsecs",
            "1e30",
            "nan",
            "99999999999TiB",
        ] {
            assert!(parse_bytes(bad).is_err(), "{bad}");
        }
        assert_eq!(Bytes(512).to_string(), "512 B");
        assert_eq!(Bytes(64 << 20).to_string(), "64.0 MiB");
        assert_eq!(Bytes(3 << 30).to_string(), "3.00 GiB");
        assert_eq!(Bytes(u64::MAX).to_string(), "16.0 EiB");
    }

    #[test]
    fn the_default_budget_is_half_the_machine_or_the_containers_limit() {
        assert_eq!(
            mem_total("MemTotal:       24683532 kB\nMemFree: 1 kB\n"),
            Some(24_683_532 * 1024)
        );
        assert_eq!(mem_total("garbage"), None);
        let gib = 1u64 << 30;
        assert_eq!(budget_from(Some(32 * gib), None), 16 * gib);
        assert_eq!(budget_from(Some(32 * gib), Some(4 * gib)), 4 * gib);
        assert_eq!(budget_from(Some(4 * gib), Some(64 * gib)), 2 * gib);
        assert_eq!(budget_from(None, None), FALLBACK_MEMORY_BUDGET);
        let budget = default_memory_budget();
        assert!(budget >= 1 << 20, "{budget}");
    }
}

//! What each environment publishes: sizes, descriptor grid and episode limits.

use std::fmt;
use std::str::FromStr;

use crate::bipedal::{kicker, walker};
use crate::panda;
use crate::policy::PolicyShape;
use crate::striker2d;
use crate::task::Task;

/// The environments PoMS knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EnvKind {
    /// 2D air-hockey striker (rapier2d).
    Striker2d,
    /// gym's BipedalWalker-v3 body on seeded terrain (rapier2d).
    BipedalWalker,
    /// The bipedal walker kicking a ball on flat ground (rapier2d).
    BipedalKicker,
    /// Franka Panda arm striking a ball on a table (rapier3d).
    PandaStriker,
}

impl EnvKind {
    /// Every environment, in a stable order.
    pub const ALL: &'static [EnvKind] = &[
        EnvKind::Striker2d,
        EnvKind::BipedalWalker,
        EnvKind::BipedalKicker,
        EnvKind::PandaStriker,
    ];

    /// The name used on the command line and in specs.
    pub fn name(self) -> &'static str {
        match self {
            EnvKind::Striker2d => "striker2d",
            EnvKind::BipedalWalker => "bipedal-walker",
            EnvKind::BipedalKicker => "bipedal-kicker",
            EnvKind::PandaStriker => "panda-striker",
        }
    }

    /// The published spec of this environment.
    pub fn spec(self) -> EnvSpec {
        match self {
            EnvKind::Striker2d => striker2d::spec(),
            EnvKind::BipedalWalker => walker::spec(),
            EnvKind::BipedalKicker => kicker::spec(),
            EnvKind::PandaStriker => panda::spec(),
        }
    }
}

impl fmt::Display for EnvKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An environment name that is not one of [`EnvKind::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown environment `{given}`; expected one of: {known}")]
pub struct UnknownEnv {
    /// What was asked for.
    pub given: String,
    /// The accepted names, comma separated.
    pub known: String,
}

impl FromStr for EnvKind {
    type Err = UnknownEnv;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        EnvKind::ALL
            .iter()
            .copied()
            .find(|k| k.name() == s)
            .ok_or_else(|| UnknownEnv {
                given: s.to_owned(),
                known: EnvKind::ALL
                    .iter()
                    .map(|k| k.name())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }
}

/// One axis of the descriptor grid: values in `[low, high]` split into `bins` equal bins
/// (values outside are clamped into the end bins).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DescriptorAxis {
    /// Human-readable name, used in exports and plots.
    pub name: &'static str,
    /// Lower edge of the first bin.
    pub low: f64,
    /// Upper edge of the last bin.
    pub high: f64,
    /// Number of bins.
    pub bins: usize,
}

impl DescriptorAxis {
    /// The bin of `value`, clamped into `0..bins`; `None` for a non-finite value.
    ///
    /// Computed as `floor((value - low) * bins / (high - low))` in f64 so that integer
    /// class labels on an axis with `high - low == bins` land exactly in their own bin.
    pub fn bin(&self, value: f32) -> Option<usize> {
        if !value.is_finite() {
            return None;
        }
        let scaled = (f64::from(value) - self.low) * self.bins as f64 / (self.high - self.low);
        let max = (self.bins - 1) as f64;
        Some(scaled.floor().clamp(0.0, max) as usize)
    }
}

/// The published shape of one environment.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvSpec {
    /// Which environment.
    pub kind: EnvKind,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub action_dim: usize,
    /// Hard limit on episode length, in steps.
    pub max_steps: u32,
    /// The descriptor grid, one axis per descriptor value.
    pub grid: &'static [DescriptorAxis],
}

impl EnvSpec {
    /// The policy network this environment is controlled by.
    pub fn policy_shape(&self) -> PolicyShape {
        PolicyShape {
            inputs: self.obs_dim,
            hidden: PolicyShape::PAPER_HIDDEN,
            outputs: self.action_dim,
        }
    }

    /// Number of flat policy parameters.
    pub fn param_count(&self) -> usize {
        self.policy_shape().param_count()
    }

    /// Total number of grid cells.
    pub fn cell_count(&self) -> usize {
        self.grid.iter().map(|a| a.bins).product()
    }

    /// Starts a fresh episode; `seed` picks the task instance where the env has randomness
    /// (terrain, pushes) and is ignored by deterministic ones.
    pub(crate) fn start(&self, seed: u64) -> Box<dyn Task> {
        match self.kind {
            EnvKind::Striker2d => {
                let _ = seed; // 2D-Striker has no randomness.
                Box::new(striker2d::Striker2d::new())
            }
            EnvKind::BipedalWalker => Box::new(walker::BipedalWalker::new(seed)),
            EnvKind::BipedalKicker => Box::new(kicker::BipedalKicker::new()),
            EnvKind::PandaStriker => Box::new(panda::PandaStriker::new()), // deterministic
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for kind in EnvKind::ALL {
            assert_eq!(kind.name().parse::<EnvKind>(), Ok(*kind));
        }
        let err = "walker".parse::<EnvKind>().expect_err("unknown");
        assert!(err.to_string().contains("striker2d"));
    }

    #[test]
    fn class_axis_bins_integers_exactly() {
        let axis = DescriptorAxis {
            name: "class",
            low: 0.0,
            high: 17.0,
            bins: 17,
        };
        for class in 0..17 {
            assert_eq!(axis.bin(class as f32), Some(class));
        }
        assert_eq!(axis.bin(f32::NAN), None);
        assert_eq!(axis.bin(-3.0), Some(0));
        assert_eq!(axis.bin(99.0), Some(16));
    }
}

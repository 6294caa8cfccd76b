//! Helpers shared by the environment test files (each file uses a subset).
#![allow(dead_code)]

use std::collections::BTreeSet;

use poms_envs::{EnvKind, Status, rollout};

/// U(-1, 1) from the fixed generator of the golden rollouts (see `poms_envs::golden`).
pub use poms_envs::golden::lcg_params;

/// A policy of `kind` whose action is the constant `bias` (all weights zero).
pub fn constant_action(kind: EnvKind, bias: &[f32]) -> Vec<f32> {
    let spec = kind.spec();
    assert_eq!(bias.len(), spec.action_dim, "one bias per action");
    let mut params = vec![0.0; spec.param_count()];
    let n = params.len();
    params[n - bias.len()..].copy_from_slice(bias);
    params
}

/// The bin of each descriptor value on `kind`'s grid.
pub fn cell_of(kind: EnvKind, descriptor: &[f32]) -> Vec<usize> {
    kind.spec()
        .grid
        .iter()
        .zip(descriptor)
        .map(|(axis, v)| axis.bin(*v).expect("finite descriptor"))
        .collect()
}

/// NaN, infinite and wrongly sized parameter vectors are `InvalidInput`.
pub fn assert_bad_params_are_invalid_input(kind: EnvKind) {
    let spec = kind.spec();
    let mut params = lcg_params(spec.param_count(), 5);
    params[11] = f32::NAN;
    assert_eq!(rollout(&spec, &params, 0).status, Status::InvalidInput);
    params[11] = f32::INFINITY;
    assert_eq!(rollout(&spec, &params, 0).status, Status::InvalidInput);
    params[11] = f32::NEG_INFINITY;
    assert_eq!(rollout(&spec, &params, 0).status, Status::InvalidInput);
    assert_eq!(rollout(&spec, &params[1..], 0).status, Status::InvalidInput);
}

/// Parameters at ±3e38 (all positive, all negative, alternating) never panic.
pub fn assert_huge_params_never_panic(kind: EnvKind) {
    let spec = kind.spec();
    for pattern in 0..3usize {
        let params: Vec<f32> = (0..spec.param_count())
            .map(|i| match pattern {
                0 => 3e38,
                1 => -3e38,
                _ if i % 2 == 0 => 3e38,
                _ => -3e38,
            })
            .collect();
        let evaluation = rollout(&spec, &params, 0);
        assert!(
            matches!(evaluation.status, Status::Ok | Status::Diverged),
            "{evaluation:?}"
        );
    }
}

/// What `policies` LCG policies (salts from `first_salt`) reach on `kind`.
#[derive(Debug)]
pub struct Spread {
    /// Rollouts that ended `Ok`.
    pub ok: usize,
    /// Distinct cells reached.
    pub cells: BTreeSet<Vec<usize>>,
    /// Distinct bins reached on each axis.
    pub bins: Vec<BTreeSet<usize>>,
}

impl Spread {
    /// Distinct bins per axis.
    pub fn counts(&self) -> Vec<usize> {
        self.bins.iter().map(BTreeSet::len).collect()
    }
}

/// Rolls out `policies` random policies and collects where they land.
pub fn spread(kind: EnvKind, policies: u64, first_salt: u64) -> Spread {
    let spec = kind.spec();
    let mut result = Spread {
        ok: 0,
        cells: BTreeSet::new(),
        bins: vec![BTreeSet::new(); spec.grid.len()],
    };
    for salt in first_salt..first_salt + policies {
        let evaluation = rollout(&spec, &lcg_params(spec.param_count(), salt), 0);
        if evaluation.status != Status::Ok {
            continue;
        }
        result.ok += 1;
        let cell = cell_of(kind, &evaluation.descriptor);
        for (set, bin) in result.bins.iter_mut().zip(&cell) {
            set.insert(*bin);
        }
        result.cells.insert(cell);
    }
    result
}

/// `policies` random policies all end `Ok`, reach at least `min_bins` bins on every axis and
/// at least `min_cells` cells: the descriptor is not stuck on some axis.
pub fn assert_random_policies_spread(
    kind: EnvKind,
    policies: u64,
    min_bins: usize,
    min_cells: usize,
) {
    let spread = spread(kind, policies, 1000);
    assert_eq!(spread.ok, policies as usize, "every random rollout ends Ok");
    let counts = spread.counts();
    eprintln!(
        "{policies} policies: {} cells, distinct bins per axis {counts:?}",
        spread.cells.len()
    );
    for (axis, count) in kind.spec().grid.iter().zip(&counts) {
        assert!(*count >= min_bins, "axis {} fills {count} bins", axis.name);
    }
    assert!(
        spread.cells.len() >= min_cells,
        "{} cells, fewer than {min_cells}",
        spread.cells.len()
    );
}

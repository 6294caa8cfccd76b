//! The golden refit: a small autoencoder refit with pinned inputs whose digest a worker
//! sends in its `Hello`. Training's bits depend on the CPU kernels the build picks
//! (matrixmultiply chooses FMA, AVX or SSE code at run time), so a master hands refits
//! only to workers whose digest equals its own: then a refit trained there is the refit
//! the master would have trained.

use std::sync::OnceLock;

use crate::autoencoder::Autoencoder;
use crate::planted::planted_manifold;
use crate::rng::{Stream, stream};
use crate::snapshot::{FNV_OFFSET, fnv1a};
use crate::train::{TrainConfig, train};

fn compute() -> u64 {
    let rows = planted_manifold(96, 11);
    let ae = Autoencoder::new(60, 16, 3, &mut stream(11, Stream::Manifold));
    // Both held-out schedules' code paths: random rows held out, every epoch run.
    let config = TrainConfig {
        max_epochs: 6,
        first_stop_epoch: 1_000,
        ..TrainConfig::fast(16, 0.25)
    };
    let mut rng = stream(12, Stream::Manifold);
    let (trained, report) = train(&ae, &rows, &config, &mut rng);
    let mut hash = FNV_OFFSET;
    for w in trained.flat_weights() {
        hash = fnv1a(hash, &w.to_bits().to_le_bytes());
    }
    for v in report.test_curve.iter().chain(&report.train_curve) {
        hash = fnv1a(hash, &v.to_bits().to_le_bytes());
    }
    // Never 0, which `Hello.golden_refit` keeps for "cannot refit".
    fnv1a(hash, &rng.get_word_pos().to_le_bytes()).max(1)
}

/// This build's golden refit digest on this CPU (computed once per process, ~10 ms).
pub fn golden_refit_digest() -> u64 {
    static DIGEST: OnceLock<u64> = OnceLock::new();
    *DIGEST.get_or_init(compute)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_digest_repeats_and_is_never_zero() {
        assert_eq!(compute(), compute());
        assert_ne!(golden_refit_digest(), 0);
    }
}

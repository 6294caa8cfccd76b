//! Explicit, documented random streams.
//!
//! Every random choice draws from a ChaCha8 generator seeded from the experiment seed
//! and given its own stream number, so adding draws to one consumer (the operator, say)
//! never shifts another's (the archive's coin flips). rand_chacha's ChaCha8 output is
//! fixed by its algorithm, so streams stay stable across releases.

use rand::SeedableRng;
pub use rand_chacha::ChaCha8Rng;

/// The independent consumers of randomness in an experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// Parent selection, mutations, fresh samples.
    Operator = 1,
    /// Coin flips when a newcomer meets an incumbent.
    Archive = 2,
    /// Manifold training (shuffles, splits, initial weights).
    Manifold = 3,
}

/// The generator for `stream` of the experiment seeded with `seed`.
pub fn stream(seed: u64, stream: Stream) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream as u64);
    rng
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn streams_differ_and_repeat() {
        let a: u64 = stream(7, Stream::Operator).random();
        let b: u64 = stream(7, Stream::Archive).random();
        assert_ne!(a, b);
        assert_eq!(a, stream(7, Stream::Operator).random::<u64>());
    }
}

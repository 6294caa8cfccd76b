//! A planted manifold: known low-dimensional data for tests, benchmarks and the golden
//! refit a worker runs before it is trusted with real ones.

use rand_distr::{Distribution, StandardNormal};

use crate::rng::{Stream, stream};

/// `n` points of a 3-dimensional nonlinear manifold embedded in 60 dimensions (two linear
/// directions and a sine), drawn from `seed`'s Operator stream.
pub fn planted_manifold(n: usize, seed: u64) -> Vec<Vec<f32>> {
    let mut rng = stream(seed, Stream::Operator);
    let basis: Vec<Vec<f32>> = (0..3)
        .map(|_| (0..60).map(|_| StandardNormal.sample(&mut rng)).collect())
        .collect();
    (0..n)
        .map(|_| {
            let t: Vec<f32> = (0..3).map(|_| StandardNormal.sample(&mut rng)).collect();
            (0..60)
                .map(|j| {
                    0.3 * (t[0] * basis[0][j] + t[1] * basis[1][j] + (t[2] * basis[2][j]).sin())
                })
                .collect()
        })
        .collect()
}

//! Fresh policy samples.

use poms_envs::PolicyShape;
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};

use crate::rng::ChaCha8Rng;

/// `n` values from U(-1, 1).
pub fn uniform(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// A Glorot-normal policy: weights of each layer from N(0, 2 / (fan_in + fan_out)),
/// biases zero (the convention of the common deep-learning libraries).
pub fn glorot(shape: PolicyShape, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let mut params = Vec::with_capacity(shape.param_count());
    for (inputs, outputs) in shape.layers() {
        let std_dev = (2.0 / (inputs + outputs) as f32).sqrt();
        params.extend((0..inputs * outputs).map(|_| {
            let z: f32 = StandardNormal.sample(rng);
            z * std_dev
        }));
        params.extend(std::iter::repeat_n(0.0, outputs));
    }
    params
}

/// Adds N(0, σ² I) to `params` in place.
pub fn add_isotropic_noise(params: &mut [f32], sigma: f32, rng: &mut ChaCha8Rng) {
    for p in params {
        let z: f32 = StandardNormal.sample(rng);
        *p += sigma * z;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Stream, stream};

    fn mean_and_var(values: &[f32]) -> (f64, f64) {
        let n = values.len() as f64;
        let mean = values.iter().map(|v| f64::from(*v)).sum::<f64>() / n;
        let var = values
            .iter()
            .map(|v| (f64::from(*v) - mean).powi(2))
            .sum::<f64>()
            / n;
        (mean, var)
    }

    #[test]
    fn uniform_has_the_moments_of_u_minus1_1() {
        let values = uniform(100_000, &mut stream(3, Stream::Operator));
        assert!(values.iter().all(|v| (-1.0..1.0).contains(v)));
        let (mean, var) = mean_and_var(&values);
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0 / 3.0).abs() < 0.01, "var {var}");
    }

    #[test]
    fn glorot_scales_each_layer_and_zeroes_biases() {
        let shape = PolicyShape {
            inputs: 200,
            hidden: 300,
            outputs: 2,
        };
        let params = glorot(shape, &mut stream(3, Stream::Operator));
        assert_eq!(params.len(), shape.param_count());
        let first_weights = &params[..200 * 300];
        let (_, var) = mean_and_var(first_weights);
        assert!((var - 2.0 / 500.0).abs() < 2e-4, "var {var}");
        assert!(params[200 * 300..200 * 300 + 300].iter().all(|b| *b == 0.0));
    }
}

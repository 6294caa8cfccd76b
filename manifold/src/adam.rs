//! Adam, computed exactly as burn's `Adam` computes it, fused into one pass per tensor.
//!
//! burn's optimiser runs an update as about ten whole-tensor operations, each allocating a
//! tensor the size of the parameters: on the AE's 330,000 parameters that was 1.2 ms, 40%
//! of a training step. Here the same f32 operations run in the same order in one pass
//! (0.3 ms), so the results are bit-identical to burn's (the test
//! `matches_burn_adam_to_the_bit` holds this). A refit hands one of its two large tensors'
//! updates to its helper thread ([`Adam::step_on_two`]), which leaves every bit as it is.

use super::helper::Helper;

/// One parameter tensor's first and second moments.
pub type Moments = (Vec<f32>, Vec<f32>);

/// Adam's hyperparameters and its per-tensor moments.
#[derive(Debug, Clone)]
pub struct Adam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    /// Steps taken so far.
    time: i32,
    /// First and second moments, one pair per parameter tensor (empty before step 1).
    moments: Vec<Moments>,
}

/// The per-step scalars of burn's formula.
#[derive(Debug, Clone, Copy)]
struct StepScalars {
    beta_1: f32,
    beta_2: f32,
    one_minus_beta_1: f32,
    one_minus_beta_2: f32,
    /// √(1 − β₂ᵗ) / (1 − β₁ᵗ).
    combined_factor: f32,
    /// ε √(1 − β₂ᵗ).
    epsilon: f32,
    learning_rate: f32,
    first: bool,
}

impl Adam {
    /// A fresh optimiser (no moments yet).
    pub fn new(beta_1: f32, beta_2: f32, epsilon: f32) -> Self {
        Self {
            beta_1,
            beta_2,
            epsilon,
            time: 0,
            moments: Vec::new(),
        }
    }

    /// The steps taken so far and the moments (first, second) of every parameter tensor:
    /// what a refit snapshot keeps so that training continues with the same bits.
    pub fn state(&self) -> (u64, &[Moments]) {
        (u64::try_from(self.time).unwrap_or(0), &self.moments)
    }

    /// An optimiser restored from [`Adam::state`] (the same hyperparameters as the one
    /// that was saved); `None` if `steps` is beyond what a step counter holds, or steps
    /// were taken without moments.
    pub fn restored(
        beta_1: f32,
        beta_2: f32,
        epsilon: f32,
        steps: u64,
        moments: Vec<Moments>,
    ) -> Option<Self> {
        let time = i32::try_from(steps).ok()?;
        if (time == 0) != moments.is_empty() || moments.iter().any(|(m, v)| m.len() != v.len()) {
            return None;
        }
        Some(Self {
            beta_1,
            beta_2,
            epsilon,
            time,
            moments,
        })
    }

    /// Starts the next step for tensors of the sizes of `grads`: the scalars every tensor's
    /// update in this step uses.
    fn begin_step(&mut self, learning_rate: f64, grads: &[impl AsRef<[f32]>]) -> StepScalars {
        let first = self.moments.is_empty();
        if first {
            self.moments = grads
                .iter()
                .map(|g| (vec![0.0; g.as_ref().len()], vec![0.0; g.as_ref().len()]))
                .collect();
        }
        assert_eq!(
            self.moments.len(),
            grads.len(),
            "one gradient per parameter tensor"
        );
        self.time += 1;
        let bias_correction_2 = (1.0 - self.beta_2.powi(self.time)).sqrt();
        StepScalars {
            beta_1: self.beta_1,
            beta_2: self.beta_2,
            one_minus_beta_1: 1.0 - self.beta_1,
            one_minus_beta_2: 1.0 - self.beta_2,
            combined_factor: bias_correction_2 / (1.0 - self.beta_1.powi(self.time)),
            epsilon: self.epsilon * bias_correction_2,
            // burn converts the f64 learning rate to the tensor's element type.
            learning_rate: learning_rate as f32,
            first,
        }
    }

    /// One update of every tensor in `params` with its gradient in `grads` (same order and
    /// lengths at every call).
    pub fn step(&mut self, learning_rate: f64, params: &mut [&mut [f32]], grads: &[&[f32]]) {
        assert_eq!(
            params.len(),
            grads.len(),
            "one gradient per parameter tensor"
        );
        let scalars = self.begin_step(learning_rate, grads);
        for ((param, grad), (m, v)) in params.iter_mut().zip(grads).zip(&mut self.moments) {
            assert_eq!(param.len(), grad.len(), "a gradient the size of its tensor");
            update(scalars, param, grad, m, v);
        }
    }

    /// [`Adam::step`] with tensor `offloaded` updated on `helper` while this thread updates
    /// the others. Every element's update is independent of the others, so the bits are
    /// those of [`Adam::step`].
    pub fn step_on_two<'scope>(
        &mut self,
        helper: &Helper<'scope>,
        learning_rate: f64,
        params: &mut [&mut Vec<f32>],
        mut grads: Vec<Vec<f32>>,
        offloaded: usize,
    ) {
        assert_eq!(
            params.len(),
            grads.len(),
            "one gradient per parameter tensor"
        );
        let scalars = self.begin_step(learning_rate, &grads);
        // Ownership goes to the helper and comes back: no copies.
        let grad = std::mem::take(&mut grads[offloaded]);
        let mut param = std::mem::take(&mut *params[offloaded]);
        let (mut m, mut v) = std::mem::take(&mut self.moments[offloaded]);
        assert_eq!(param.len(), grad.len(), "a gradient the size of its tensor");
        let pending = helper.run(move || {
            update(scalars, &mut param, &grad, &mut m, &mut v);
            (param, m, v)
        });
        for (i, ((param, grad), (m, v))) in params
            .iter_mut()
            .zip(&grads)
            .zip(&mut self.moments)
            .enumerate()
        {
            if i != offloaded {
                assert_eq!(param.len(), grad.len(), "a gradient the size of its tensor");
                update(scalars, param, grad, m, v);
            }
        }
        let Some((param, m, v)) = pending.wait() else {
            panic!("the refit helper thread panicked during an Adam update");
        };
        *params[offloaded] = param;
        self.moments[offloaded] = (m, v);
    }
}

/// burn's update, element by element: m ← β₁m + (1−β₁)g, v ← β₂v + (1−β₂)g²,
/// θ ← θ − lr · (m·c) / (√v + ε'), with m = (1−β₁)g and v = (1−β₂)g² at the first step.
fn update(s: StepScalars, param: &mut [f32], grad: &[f32], m: &mut [f32], v: &mut [f32]) {
    for (((p, g), m), v) in param.iter_mut().zip(grad).zip(m).zip(v) {
        let g = *g;
        if s.first {
            *m = g * s.one_minus_beta_1;
            *v = (g * g) * s.one_minus_beta_2;
        } else {
            *m = *m * s.beta_1 + g * s.one_minus_beta_1;
            *v = *v * s.beta_2 + (g * g) * s.one_minus_beta_2;
        }
        let step = (*m * s.combined_factor) / (v.sqrt() + s.epsilon);
        *p -= step * s.learning_rate;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::{Module, Param};
    use burn::nn::Linear;
    use burn::optim::{AdamConfig, GradientsParams};
    use burn::tensor::{Tensor, TensorData};

    use crate::train::device;

    #[derive(Module, Debug)]
    struct Two {
        a: Linear,
    }

    fn values(n: usize, scale: f32, offset: usize) -> Vec<f32> {
        (0..n)
            .map(|i| ((((i + offset) * 7919) % 1000) as f32 / 1000.0 - 0.5) * scale)
            .collect()
    }

    #[test]
    fn a_step_on_two_threads_is_a_step_on_one() {
        let sizes = [300usize, 7, 500];
        let mut one: Vec<Vec<f32>> = sizes
            .iter()
            .enumerate()
            .map(|(i, n)| values(*n, 0.1, i))
            .collect();
        let mut two = one.clone();
        let (mut adam_one, mut adam_two) =
            (Adam::new(0.9, 0.999, 1e-8), Adam::new(0.9, 0.999, 1e-8));
        std::thread::scope(|scope| {
            let helper = Helper::start(scope);
            for step in 0..4 {
                let grads: Vec<Vec<f32>> = sizes
                    .iter()
                    .enumerate()
                    .map(|(i, n)| values(*n, 1.0, 31 * step + i))
                    .collect();
                let mut params: Vec<&mut [f32]> = one.iter_mut().map(|p| &mut p[..]).collect();
                let slices: Vec<&[f32]> = grads.iter().map(Vec::as_slice).collect();
                adam_one.step(1e-3, &mut params, &slices);
                let mut params: Vec<&mut Vec<f32>> = two.iter_mut().collect();
                adam_two.step_on_two(&helper, 1e-3, &mut params, grads, 2);
            }
        });
        let bits =
            |t: &[Vec<f32>]| -> Vec<u32> { t.iter().flatten().map(|v| v.to_bits()).collect() };
        assert_eq!(bits(&one), bits(&two));
        assert_ne!(
            bits(&one),
            bits(
                &sizes
                    .iter()
                    .enumerate()
                    .map(|(i, n)| values(*n, 0.1, i))
                    .collect::<Vec<_>>()
            )
        );
    }

    #[test]
    fn matches_burn_adam_to_the_bit() {
        let device = device();
        let (inputs, outputs, rows) = (300, 250, 8);
        let mut weight = values(inputs * outputs, 0.1, 0);
        let mut bias = values(outputs, 0.1, 3);
        let x = Tensor::<2>::from_data(
            TensorData::new(values(rows * inputs, 2.0, 11), [rows, inputs]),
            &device,
        );
        let mut net = Two {
            a: Linear {
                weight: Param::from_tensor(Tensor::<2>::from_data(
                    TensorData::new(weight.clone(), [inputs, outputs]),
                    &device,
                )),
                bias: Some(Param::from_tensor(Tensor::<1>::from_data(
                    TensorData::new(bias.clone(), [outputs]),
                    &device,
                ))),
            },
        };
        let mut burn_adam = AdamConfig::new()
            .with_beta_1(0.9)
            .with_beta_2(0.999)
            .with_epsilon(1e-8)
            .init();
        let mut ours = Adam::new(0.9, 0.999, 1e-8);
        for step in 0..6 {
            let y = net.a.forward(x.clone());
            let loss = (y.clone() * y).sum();
            let mut grads = loss.backward();
            let weight_grad = net.a.weight.val().grad_remove(&mut grads);
            let bias_grad = net
                .a
                .bias
                .as_ref()
                .and_then(|b| b.val().grad_remove(&mut grads));
            let (Some(weight_grad), Some(bias_grad)) = (weight_grad, bias_grad) else {
                panic!("both tensors have gradients");
            };
            // Hand the same gradients to burn's optimiser.
            let mut params = GradientsParams::new();
            params.register(net.a.weight.id, weight_grad.clone());
            if let Some(b) = &net.a.bias {
                params.register(b.id, bias_grad.clone());
            }
            let weight_grad = weight_grad
                .into_data()
                .try_into_vec::<f32>()
                .unwrap_or_default();
            let bias_grad = bias_grad
                .into_data()
                .try_into_vec::<f32>()
                .unwrap_or_default();
            assert_eq!(weight_grad.len(), weight.len());
            net = burn_adam.step(1e-3, net, params);
            ours.step(
                1e-3,
                &mut [&mut weight, &mut bias],
                &[&weight_grad, &bias_grad],
            );
            let burn_weight = net.a.weight.val().into_data().try_into_vec::<f32>();
            let burn_bias = net
                .a
                .bias
                .as_ref()
                .map(|b| b.val().into_data().try_into_vec::<f32>());
            assert_eq!(
                burn_weight.ok(),
                Some(weight.clone()),
                "weights at step {step}"
            );
            assert_eq!(
                burn_bias.and_then(Result::ok),
                Some(bias.clone()),
                "biases at step {step}"
            );
        }
    }
}

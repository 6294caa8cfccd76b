//! The policy network shared by every task: a fully connected MLP with two tanh hidden
//! layers and a linear output.
//!
//! Flat parameter layout (the one thing master and workers must agree on): for each layer
//! in order, the weight matrix stored input-major (`w[i * outputs + j]` connects input `i`
//! to output `j`), then that layer's bias vector.

/// Layer sizes of a policy network: observation → hidden → hidden → action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PolicyShape {
    /// Observation (input) size.
    pub inputs: usize,
    /// Width of each of the two hidden layers.
    pub hidden: usize,
    /// Action (output) size.
    pub outputs: usize,
}

impl PolicyShape {
    /// Hidden width used by every task of the paper.
    pub const PAPER_HIDDEN: usize = 32;

    /// The `(inputs, outputs)` of each of the three layers, in parameter order.
    pub fn layers(&self) -> [(usize, usize); 3] {
        [
            (self.inputs, self.hidden),
            (self.hidden, self.hidden),
            (self.hidden, self.outputs),
        ]
    }

    /// Number of flat parameters (weights and biases of all layers).
    pub fn param_count(&self) -> usize {
        self.layers().iter().map(|(i, o)| i * o + o).sum()
    }
}

/// A policy borrowed from a flat parameter slice; evaluating it allocates nothing.
#[derive(Debug)]
pub struct Policy<'a> {
    shape: PolicyShape,
    params: &'a [f32],
    hidden_a: Vec<f32>,
    hidden_b: Vec<f32>,
}

/// The slice given to [`Policy::new`] does not match the shape.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("policy expects {expected} parameters, got {got}")]
pub struct WrongParamCount {
    /// Parameters the shape needs.
    pub expected: usize,
    /// Parameters supplied.
    pub got: usize,
}

impl<'a> Policy<'a> {
    /// Wraps `params`; fails when its length is not [`PolicyShape::param_count`].
    pub fn new(shape: PolicyShape, params: &'a [f32]) -> Result<Self, WrongParamCount> {
        let expected = shape.param_count();
        if params.len() != expected {
            return Err(WrongParamCount {
                expected,
                got: params.len(),
            });
        }
        Ok(Self {
            shape,
            params,
            hidden_a: vec![0.0; shape.hidden],
            hidden_b: vec![0.0; shape.hidden],
        })
    }

    /// Computes the action for `observation` into `action`.
    ///
    /// Panics only on a caller bug (slice lengths not matching the shape).
    pub fn act(&mut self, observation: &[f32], action: &mut [f32]) {
        assert_eq!(observation.len(), self.shape.inputs, "observation size");
        assert_eq!(action.len(), self.shape.outputs, "action size");
        let [l0, l1, l2] = self.shape.layers();
        let mut offset = 0;
        offset = dense(self.params, offset, l0, observation, &mut self.hidden_a);
        self.hidden_a.iter_mut().for_each(|h| *h = h.tanh());
        offset = dense(self.params, offset, l1, &self.hidden_a, &mut self.hidden_b);
        self.hidden_b.iter_mut().for_each(|h| *h = h.tanh());
        dense(self.params, offset, l2, &self.hidden_b, action);
    }
}

/// `out = inputᵀ W + b` for the layer starting at `offset`; returns the next layer's offset.
fn dense(
    params: &[f32],
    offset: usize,
    (inputs, outputs): (usize, usize),
    input: &[f32],
    out: &mut [f32],
) -> usize {
    let weights = &params[offset..offset + inputs * outputs];
    let bias = &params[offset + inputs * outputs..offset + inputs * outputs + outputs];
    out.copy_from_slice(bias);
    for (x, row) in input.iter().zip(weights.chunks_exact(outputs)) {
        for (o, w) in out.iter_mut().zip(row) {
            *o += x * w;
        }
    }
    offset + inputs * outputs + outputs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_input_major_then_bias() {
        // 1 input, hidden 1, 1 output: params = [w0, b0, w1, b1, w2, b2].
        let shape = PolicyShape {
            inputs: 1,
            hidden: 1,
            outputs: 1,
        };
        assert_eq!(shape.param_count(), 6);
        let params = [2.0, 0.5, 1.0, 0.0, 3.0, -1.0];
        let mut policy = Policy::new(shape, &params).expect("size matches");
        let mut action = [0.0];
        policy.act(&[1.0], &mut action);
        let h1 = (2.0f32 * 1.0 + 0.5).tanh();
        let h2 = (1.0 * h1 + 0.0f32).tanh();
        assert!((action[0] - (3.0 * h2 - 1.0)).abs() < 1e-6);
    }

    #[test]
    fn wrong_length_is_an_error() {
        let shape = PolicyShape {
            inputs: 2,
            hidden: 3,
            outputs: 1,
        };
        let err = Policy::new(shape, &[0.0; 4]).expect_err("too short");
        assert_eq!(err.expected, shape.param_count());
    }
}

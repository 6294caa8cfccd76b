//! One minibatch's loss and gradients, computed the way burn's autodiff computes them on the
//! ndarray backend, without the graph.
//!
//! burn defines the training: [`super::train`] used to record every minibatch in burn's
//! autodiff graph and call `backward`. The arithmetic that produces is a fixed sequence of
//! f32 operations (ndarray's `general_mat_mul` for every product, ndarray's `sum` and
//! `sum_axis` for the reductions, and the element-wise chain burn builds ELU and the
//! squared error from); this file performs the same operations on the same operands in the
//! same order, so the loss and every gradient are burn's to the bit (test
//! `matches_burn_autodiff_to_the_bit`). What it saves is burn's work around the arithmetic:
//! recording and locking the graph, allocating every intermediate, and copying each
//! transposed operand before a product (matrixmultiply reads strided operands directly, and
//! its results do not depend on the operands' layout).

use ndarray::linalg::general_mat_mul;
use ndarray::{Array1, Array2, ArrayView2, Axis};

use super::autoencoder::Dense;

/// `a · b` exactly as burn-ndarray's matmul computes it (a zeroed output, α = 1, β = 0).
fn product(a: ArrayView2<'_, f32>, b: ArrayView2<'_, f32>) -> Array2<f32> {
    let mut out = Array2::<f32>::zeros((a.nrows(), b.ncols()));
    general_mat_mul(1.0, &a, &b, 0.0, &mut out);
    out
}

fn weight_view(layer: &Dense) -> ArrayView2<'_, f32> {
    ArrayView2::from_shape((layer.inputs, layer.outputs), &layer.weight)
        .unwrap_or_else(|_| unreachable!("a Dense layer holds inputs × outputs weights"))
}

/// `x W + b` (burn's `linear`: the product, then the bias added to every row).
fn affine(x: ArrayView2<'_, f32>, layer: &Dense) -> Array2<f32> {
    let mut out = product(x, weight_view(layer));
    for mut row in out.rows_mut() {
        for (o, b) in row.iter_mut().zip(&layer.bias) {
            *o += *b;
        }
    }
    out
}

/// burn's `elu` with α = 1: `mask_where(x <= 0, (exp(x) − 1) · 1, x)`. Returns the
/// activation and `exp(x)`, which the backward pass multiplies by.
fn elu(pre: &Array2<f32>) -> (Array2<f32>, Array2<f32>) {
    let exp = pre.mapv(f32::exp);
    let mut out = pre.clone();
    for ((o, x), e) in out.iter_mut().zip(pre).zip(&exp) {
        if *x <= 0.0 {
            *o = (*e - 1.0) * 1.0;
        }
    }
    (out, exp)
}

/// The gradient through burn's ELU: `mask_where`'s two branches (zeros where the mask does
/// not pick them), the `exp` branch multiplied by `exp(x)`, the two contributions summed.
fn elu_backward(grad: &Array2<f32>, pre: &Array2<f32>, exp: &Array2<f32>) -> Array2<f32> {
    let mut out = grad.clone();
    for (((o, g), x), e) in out.iter_mut().zip(grad).zip(pre).zip(exp) {
        let (kept, through_exp) = if *x <= 0.0 { (0.0, *g) } else { (*g, 0.0) };
        *o = kept + (through_exp * 1.0) * *e;
    }
    out
}

/// burn's `linear` backward for the weight and bias: `inputᵀ · grad` and the column sums of
/// `grad`.
fn layer_gradients(input: ArrayView2<'_, f32>, grad: &Array2<f32>) -> (Vec<f32>, Vec<f32>) {
    let weight = product(input.t(), grad.view());
    let bias: Array1<f32> = grad.sum_axis(Axis(0));
    (weight.into_raw_vec_and_offset().0, bias.to_vec())
}

/// The loss `Σ‖D(E(x)) − x‖² / rows` of the minibatch `x` (one policy per row, standard
/// layout) and its gradient for every weight and bias of `layers` (encoder hidden,
/// bottleneck, decoder hidden, output), in [`super::Autoencoder::flat_weights`] order.
pub fn loss_and_gradients(layers: &[Dense; 4], x: ArrayView2<'_, f32>) -> (f32, Vec<Vec<f32>>) {
    let [enc_hidden, enc_latent, dec_hidden, dec_out] = layers;
    let pre_1 = affine(x, enc_hidden);
    let (h_1, exp_1) = elu(&pre_1);
    let z = affine(h_1.view(), enc_latent);
    let pre_3 = affine(z.view(), dec_hidden);
    let (h_3, exp_3) = elu(&pre_3);
    let y = affine(h_3.view(), dec_out);
    let diff = y - x;
    let squared = &diff * &diff;
    let rows = x.nrows() as f32;
    let loss = squared.sum() / rows;

    // d loss / d squared = 1 · (1 / rows); the product rule for diff · diff adds the two
    // equal halves.
    let seed = 1.0f32 * (1.0 / rows);
    let mut grad = diff.mapv(|d| (1.0 * seed) * d);
    grad.mapv_inplace(|half| half + half);
    let (dec_out_w, dec_out_b) = layer_gradients(h_3.view(), &grad);
    let grad = product(grad.view(), weight_view(dec_out).t());
    let grad = elu_backward(&grad, &pre_3, &exp_3);
    let (dec_hidden_w, dec_hidden_b) = layer_gradients(z.view(), &grad);
    let grad = product(grad.view(), weight_view(dec_hidden).t());
    let (enc_latent_w, enc_latent_b) = layer_gradients(h_1.view(), &grad);
    let grad = product(grad.view(), weight_view(enc_latent).t());
    let grad = elu_backward(&grad, &pre_1, &exp_1);
    let (enc_hidden_w, enc_hidden_b) = layer_gradients(x, &grad);
    (
        loss,
        vec![
            enc_hidden_w,
            enc_hidden_b,
            enc_latent_w,
            enc_latent_b,
            dec_hidden_w,
            dec_hidden_b,
            dec_out_w,
            dec_out_b,
        ],
    )
}

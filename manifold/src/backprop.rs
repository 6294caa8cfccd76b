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
//! transposed operand before a product (matrixmultiply reads strided operands directly; its
//! results do not depend on the operands' layout, which the test checks too).
//!
//! Without burn's process-wide graph lock a second thread can help, and
//! [`loss_and_gradients_on_two`] shares a step with the refit's [`Helper`] so that every
//! number is still computed by one thread, in the same order: rows first (each row of the
//! forward and backward pass depends only on its own policy), then the whole-batch weight
//! products, one thread per layer group.

use std::borrow::Cow;
use std::sync::Arc;

use ndarray::linalg::general_mat_mul;
use ndarray::{Array1, Array2, ArrayView2, Axis, s};

use super::autoencoder::Dense;
use super::helper::Helper;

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
/// not pick them), the `exp` branch multiplied by `exp(x)`, the two contributions summed,
/// except that where `x > 0` the unpicked branch's zero is added as a zero rather than
/// multiplied by `exp(x)`. burn multiplies it, and once `x` passes ~88.7 `exp(x)` is
/// infinite in f32 and `0 · ∞` is NaN: the whole model is NaN after the next step (a
/// Bipedal-Kicker PoMS-no-jacobian refit at 200,000 evaluations went so at epoch 90).
/// Wherever `exp(x)` is finite both give the same bits (`g + 0` and `0 + g · e`).
fn elu_backward(grad: &Array2<f32>, pre: &Array2<f32>, exp: &Array2<f32>) -> Array2<f32> {
    let mut out = grad.clone();
    for (((o, g), x), e) in out.iter_mut().zip(grad).zip(pre).zip(exp) {
        *o = if *x <= 0.0 { 0.0 + *g * *e } else { *g + 0.0 };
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

/// What the weight gradients of a minibatch need, computed row by row: each layer's input
/// and the gradient at each layer's output, and the squared errors. Every row depends only
/// on its own policy, so passes over parts of a minibatch, stacked, are the pass over the
/// whole (same bits).
#[derive(Debug)]
struct RowPass {
    h_1: Array2<f32>,
    z: Array2<f32>,
    h_3: Array2<f32>,
    grad_out: Array2<f32>,
    grad_pre_3: Array2<f32>,
    grad_z: Array2<f32>,
    grad_pre_1: Array2<f32>,
    squared: Array2<f32>,
}

/// Forward through the AE and back to the first layer's output, for the rows `x`;
/// `batch_rows` is the whole minibatch's row count (the loss is a mean over it).
fn row_pass(layers: &[Dense; 4], x: ArrayView2<'_, f32>, batch_rows: usize) -> RowPass {
    let [enc_hidden, enc_latent, dec_hidden, dec_out] = layers;
    let pre_1 = affine(x, enc_hidden);
    let (h_1, exp_1) = elu(&pre_1);
    let z = affine(h_1.view(), enc_latent);
    let pre_3 = affine(z.view(), dec_hidden);
    let (h_3, exp_3) = elu(&pre_3);
    let y = affine(h_3.view(), dec_out);
    let diff = y - x;
    let squared = &diff * &diff;

    // d loss / d squared = 1 · (1 / rows); the product rule for diff · diff adds the two
    // equal halves.
    let seed = 1.0f32 * (1.0 / batch_rows as f32);
    let mut grad_out = diff.mapv(|d| (1.0 * seed) * d);
    grad_out.mapv_inplace(|half| half + half);
    let grad_h_3 = product(grad_out.view(), weight_view(dec_out).t());
    let grad_pre_3 = elu_backward(&grad_h_3, &pre_3, &exp_3);
    let grad_z = product(grad_pre_3.view(), weight_view(dec_hidden).t());
    let grad_h_1 = product(grad_z.view(), weight_view(enc_latent).t());
    let grad_pre_1 = elu_backward(&grad_h_1, &pre_1, &exp_1);
    RowPass {
        h_1,
        z,
        h_3,
        grad_out,
        grad_pre_3,
        grad_z,
        grad_pre_1,
        squared,
    }
}

/// A field of the row passes over the parts of a minibatch, over the whole minibatch (the
/// parts' rows one after the other; borrowed when there is one part).
fn whole(parts: &[RowPass], field: fn(&RowPass) -> &Array2<f32>) -> Cow<'_, Array2<f32>> {
    match parts {
        [one] => Cow::Borrowed(field(one)),
        _ => {
            let views: Vec<_> = parts.iter().map(|p| field(p).view()).collect();
            Cow::Owned(
                ndarray::concatenate(Axis(0), &views)
                    .unwrap_or_else(|_| unreachable!("every part has every layer's width")),
            )
        }
    }
}

/// The minibatch loss, Σ squared errors / rows, with burn's one `sum` over all of them.
fn minibatch_loss(parts: &[RowPass]) -> f32 {
    let squared = whole(parts, |p| &p.squared);
    squared.sum() / squared.nrows() as f32
}

/// The first layer's gradients (the input `x` is the whole minibatch).
fn first_gradients(parts: &[RowPass], x: ArrayView2<'_, f32>) -> (Vec<f32>, Vec<f32>) {
    layer_gradients(x, &whole(parts, |p| &p.grad_pre_1))
}

/// The three later layers' gradients, in [`super::Autoencoder::flat_weights`] order from the
/// bottleneck on.
fn later_gradients(parts: &[RowPass]) -> [Vec<f32>; 6] {
    let (enc_latent_w, enc_latent_b) = layer_gradients(
        whole(parts, |p| &p.h_1).view(),
        &whole(parts, |p| &p.grad_z),
    );
    let (dec_hidden_w, dec_hidden_b) = layer_gradients(
        whole(parts, |p| &p.z).view(),
        &whole(parts, |p| &p.grad_pre_3),
    );
    let (dec_out_w, dec_out_b) = layer_gradients(
        whole(parts, |p| &p.h_3).view(),
        &whole(parts, |p| &p.grad_out),
    );
    [
        enc_latent_w,
        enc_latent_b,
        dec_hidden_w,
        dec_hidden_b,
        dec_out_w,
        dec_out_b,
    ]
}

/// `layers` applied to the rows `x`, each followed by burn's ELU where its flag says so:
/// burn's forward pass (the same products, bias additions and ELU as the row pass), used
/// for the held-out loss and for batched encoding and decoding at mutation time.
pub fn forward(x: ArrayView2<'_, f32>, layers: &[(&Dense, bool)]) -> Array2<f32> {
    let mut out = x.to_owned();
    for (layer, activate) in layers {
        out = affine(out.view(), layer);
        if *activate {
            out = elu(&out).0;
        }
    }
    out
}

/// (D(E(x)) − x)², element by element, for the rows `x`.
fn squared_errors(layers: &[Dense; 4], x: ArrayView2<'_, f32>) -> Array2<f32> {
    let [enc_hidden, enc_latent, dec_hidden, dec_out] = layers;
    let path = [
        (enc_hidden, true),
        (enc_latent, false),
        (dec_hidden, true),
        (dec_out, false),
    ];
    let diff = forward(x, &path) - x;
    &diff * &diff
}

/// The mean over the rows of `x` of ‖D(E(x)) − x‖², as burn's `sum` then `div_scalar`
/// compute it: the squared errors of the first half of the rows here and of the second
/// half on `helper`, stacked, then one sum over all of them.
pub fn mean_loss_on_two<'scope>(
    helper: &Helper<'scope>,
    layers: &Arc<[Dense; 4]>,
    x: &Arc<Array2<f32>>,
) -> f32 {
    let rows = x.nrows();
    let half = rows.div_ceil(2);
    let (shared, part) = (Arc::clone(layers), Arc::clone(x));
    let second = helper.run(move || squared_errors(&shared, part.slice(s![half.., ..])));
    let first = squared_errors(layers, x.slice(s![..half, ..]));
    let second = second
        .wait()
        .unwrap_or_else(|| squared_errors(layers, x.slice(s![half.., ..])));
    let all = ndarray::concatenate(Axis(0), &[first.view(), second.view()])
        .unwrap_or_else(|_| unreachable!("both halves are P wide"));
    all.sum() / rows.max(1) as f32
}

/// Every gradient in [`super::Autoencoder::flat_weights`] order.
fn flat(first: (Vec<f32>, Vec<f32>), later: [Vec<f32>; 6]) -> Vec<Vec<f32>> {
    let mut out = Vec::with_capacity(8);
    out.push(first.0);
    out.push(first.1);
    out.extend(later);
    out
}

/// The loss `Σ‖D(E(x)) − x‖² / rows` of the minibatch `x` (one policy per row, standard
/// layout) and its gradient for every weight and bias of `layers` (encoder hidden,
/// bottleneck, decoder hidden, output), in
/// [`super::autoencoder::Autoencoder::flat_weights`] order.
pub fn loss_and_gradients(layers: &[Dense; 4], x: ArrayView2<'_, f32>) -> (f32, Vec<Vec<f32>>) {
    let parts = [row_pass(layers, x, x.nrows())];
    let first = first_gradients(&parts, x);
    (minibatch_loss(&parts), flat(first, later_gradients(&parts)))
}

/// [`loss_and_gradients`] with the work split between this thread and `helper`, with the
/// same bits: the row pass over the first half of the rows here and the second half there,
/// then the first layer's gradient and the loss here and the other layers' there (each
/// product still runs over the whole minibatch, in one call, as on one thread).
pub fn loss_and_gradients_on_two<'scope>(
    helper: &Helper<'scope>,
    layers: &Arc<[Dense; 4]>,
    x: Arc<Array2<f32>>,
) -> (f32, Vec<Vec<f32>>) {
    let rows = x.nrows();
    let half = rows.div_ceil(2);
    if half == rows {
        return loss_and_gradients(layers, x.view());
    }
    let (shared, part) = (Arc::clone(layers), Arc::clone(&x));
    let second = helper.run(move || row_pass(&shared, part.slice(s![half.., ..]), rows));
    let first = row_pass(layers, x.slice(s![..half, ..]), rows);
    let second = second
        .wait()
        .unwrap_or_else(|| row_pass(layers, x.slice(s![half.., ..]), rows));
    // The helper stacks and multiplies what the three later layers need while this thread
    // does the first layer (the other large product) and the loss.
    let parts = Arc::new([first, second]);
    let shared = Arc::clone(&parts);
    let later = helper.run(move || later_gradients(&shared[..]));
    let first = first_gradients(&parts[..], x.view());
    let loss = minibatch_loss(&parts[..]);
    let later = later.wait().unwrap_or_else(|| later_gradients(&parts[..]));
    (loss, flat(first, later))
}

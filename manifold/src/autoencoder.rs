//! The policy autoencoder: P → H (ELU) → M (linear) → H (ELU) → P (linear).
//!
//! The weights live here as plain f32 arrays (Linear layout `[in, out]`, as burn stores
//! them), so encoding, decoding and the decoder Jacobian at mutation time are plain Rust
//! with no autodiff graph (batches go through [`super::backprop::forward`], burn's
//! arithmetic). Training ([`super::train`]) updates them in place with burn's autodiff
//! arithmetic, so weights carry over from one refit to the next.

// Dense linear algebra reads most clearly with explicit indices.
#![allow(clippy::needless_range_loop)]

use rand::RngExt;

use ndarray::ArrayView2;

use super::Manifold;
use super::linalg::{Matrix, cholesky};
use crate::rng::ChaCha8Rng;

/// One dense layer, `y = x W + b` with `W` stored `[inputs, outputs]` row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    /// Input width.
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
    /// `inputs * outputs` weights, row-major `[in, out]`.
    pub weight: Vec<f32>,
    /// `outputs` biases.
    pub bias: Vec<f32>,
}

impl Dense {
    /// Xavier-Glorot uniform weights, U(-l, l) with l = √(6 / (inputs + outputs)), and zero
    /// biases (the paper's Algorithm 1 and the authors' Keras layers), drawn from `rng` so the
    /// network is a function of the experiment seed.
    pub fn glorot(inputs: usize, outputs: usize, rng: &mut ChaCha8Rng) -> Self {
        let limit = (6.0 / (inputs + outputs).max(1) as f32).sqrt();
        let weight = (0..inputs * outputs)
            .map(|_| rng.random_range(-limit..limit))
            .collect();
        Self {
            inputs,
            outputs,
            weight,
            bias: vec![0.0; outputs],
        }
    }

    /// `x W + b` in f64 accumulation.
    pub fn forward(&self, x: &[f64]) -> Vec<f64> {
        let mut y: Vec<f64> = self.bias.iter().map(|b| f64::from(*b)).collect();
        for (i, xi) in x.iter().enumerate() {
            if *xi == 0.0 {
                continue;
            }
            let row = &self.weight[i * self.outputs..(i + 1) * self.outputs];
            for (yo, w) in y.iter_mut().zip(row) {
                *yo += xi * f64::from(*w);
            }
        }
        y
    }
}

/// ELU with α = 1.
pub fn elu(x: f64) -> f64 {
    if x > 0.0 { x } else { x.exp_m1() }
}

/// Derivative of [`elu`].
pub fn elu_derivative(x: f64) -> f64 {
    if x > 0.0 { 1.0 } else { x.exp() }
}

/// The autoencoder's four layers and a cache for the decoder Jacobian.
#[derive(Debug, Clone, PartialEq)]
pub struct Autoencoder {
    /// Encoder hidden layer, P → H.
    pub enc_hidden: Dense,
    /// Encoder bottleneck, H → M (linear).
    pub enc_latent: Dense,
    /// Decoder hidden layer, M → H.
    pub dec_hidden: Dense,
    /// Decoder output, H → P (linear).
    pub dec_out: Dense,
    /// `W_out W_outᵀ` (H × H), so that JᵀJ costs O(H²M) instead of O(PHM) per child.
    out_gram: Matrix,
    /// Lower Cholesky factor R of `out_gram` (R Rᵀ = G + jitter I), for sampling.
    out_gram_factor: Matrix,
}

impl Autoencoder {
    /// A Glorot-initialised autoencoder for `params`-long policies.
    pub fn new(params: usize, hidden: usize, latent: usize, rng: &mut ChaCha8Rng) -> Self {
        let enc_hidden = Dense::glorot(params, hidden, rng);
        let enc_latent = Dense::glorot(hidden, latent, rng);
        let dec_hidden = Dense::glorot(latent, hidden, rng);
        let dec_out = Dense::glorot(hidden, params, rng);
        Self::from_layers(enc_hidden, enc_latent, dec_hidden, dec_out)
    }

    /// Assembles an autoencoder from its layers (after training, say).
    pub fn from_layers(
        enc_hidden: Dense,
        enc_latent: Dense,
        dec_hidden: Dense,
        dec_out: Dense,
    ) -> Self {
        let out_gram = output_gram(&dec_out);
        let h = out_gram.rows;
        let out_gram_factor = cholesky(&out_gram)
            .map(|c| c.lower)
            .unwrap_or_else(|| Matrix::zeros(h, h));
        Self {
            enc_hidden,
            enc_latent,
            dec_hidden,
            dec_out,
            out_gram,
            out_gram_factor,
        }
    }

    /// Every weight and bias, encoder first, each layer's weights `[in, out]` then its
    /// biases (what the log records after a refit).
    pub fn flat_weights(&self) -> Vec<f32> {
        let layers = [
            &self.enc_hidden,
            &self.enc_latent,
            &self.dec_hidden,
            &self.dec_out,
        ];
        let mut out =
            Vec::with_capacity(layers.iter().map(|l| l.weight.len() + l.bias.len()).sum());
        for layer in layers {
            out.extend_from_slice(&layer.weight);
            out.extend_from_slice(&layer.bias);
        }
        out
    }

    /// The autoencoder whose [`Autoencoder::flat_weights`] are `flat`, for `params`-long
    /// policies, `hidden` wide with `latent` codes; `None` when `flat` is not that long.
    pub fn from_flat_weights(
        flat: &[f32],
        params: usize,
        hidden: usize,
        latent: usize,
    ) -> Option<Self> {
        let shapes = [
            (params, hidden),
            (hidden, latent),
            (latent, hidden),
            (hidden, params),
        ];
        let expected = shapes.iter().try_fold(0usize, |sum, (i, o)| {
            sum.checked_add(i.checked_mul(*o)?.checked_add(*o)?)
        })?;
        if flat.len() != expected {
            return None;
        }
        let mut rest = flat;
        let mut take = |n: usize| {
            let (head, tail) = rest.split_at(n);
            rest = tail;
            head.to_vec()
        };
        let [a, b, c, d] = shapes.map(|(inputs, outputs)| Dense {
            inputs,
            outputs,
            weight: take(inputs * outputs),
            bias: take(outputs),
        });
        Some(Self::from_layers(a, b, c, d))
    }

    /// Hidden width.
    pub fn hidden_size(&self) -> usize {
        self.enc_hidden.outputs
    }

    /// Decoder pre-activations `z W3 + b3`.
    fn decoder_pre(&self, z: &[f64]) -> Vec<f64> {
        self.dec_hidden.forward(z)
    }

    /// The Jacobian by the explicit product J = W4ᵀ diag(elu'(W3ᵀz+b3)) W3ᵀ, P × M
    /// (O(PHM); [`Manifold::jtj`] avoids forming it).
    pub fn decoder_jacobian(&self, z: &[f64]) -> Matrix {
        let pre = self.decoder_pre(z);
        let (m, h, p) = (
            self.dec_hidden.inputs,
            self.hidden_size(),
            self.dec_out.outputs,
        );
        let mut jac = Matrix::zeros(p, m);
        // J[p][m] = Σ_h W4[h, p] a_h W3[m, h]
        for hi in 0..h {
            let a = elu_derivative(pre[hi]);
            let col: Vec<f64> = (0..m)
                .map(|mi| a * f64::from(self.dec_hidden.weight[mi * h + hi]))
                .collect();
            let w4 = &self.dec_out.weight[hi * p..(hi + 1) * p];
            for (pi, w) in w4.iter().enumerate() {
                let w = f64::from(*w);
                let row = &mut jac.data[pi * m..(pi + 1) * m];
                for (r, c) in row.iter_mut().zip(&col) {
                    *r += w * c;
                }
            }
        }
        jac
    }
}

/// Fewest rows worth a thread of their own in [`batch_forward`].
const ROWS_PER_THREAD: usize = 32;

/// Threads for batched inference: the cores, as the evaluator's threads sit idle while the
/// operator proposes children (at most 8: the batches are a few hundred rows).
fn inference_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get().min(8))
}

/// Applies `layers` (each optionally followed by ELU) to `rows` (n × layers[0].inputs) as
/// batched f32 matrix products, the rows split over [`inference_threads`] scoped threads.
///
/// Every output row is a function of its input row alone, computed by the same kernels
/// whatever the split (the test `batched_rows_do_not_depend_on_the_split` holds this to the
/// bit), so results do not depend on the machine's core count.
fn batch_forward(rows: Vec<f32>, n: usize, layers: &[(&Dense, bool)]) -> Vec<f32> {
    let threads = inference_threads().min(n / ROWS_PER_THREAD).max(1);
    batch_forward_split(rows, n, layers, threads)
}

fn batch_forward_split(
    rows: Vec<f32>,
    n: usize,
    layers: &[(&Dense, bool)],
    threads: usize,
) -> Vec<f32> {
    let width = layers.first().map_or(0, |(l, _)| l.inputs);
    if threads <= 1 || n < 2 || width == 0 {
        return batch_forward_serial(rows, n, layers);
    }
    let per = n.div_ceil(threads);
    let parts: Vec<Vec<f32>> = std::thread::scope(|scope| {
        let handles: Vec<_> = rows
            .chunks(per * width)
            .map(|chunk| {
                let count = chunk.len() / width;
                scope.spawn(move || batch_forward_serial(chunk.to_vec(), count, layers))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_default())
            .collect()
    });
    parts.concat()
}

/// [`batch_forward`] on the calling thread ([`super::backprop::forward`], burn's arithmetic).
fn batch_forward_serial(rows: Vec<f32>, n: usize, layers: &[(&Dense, bool)]) -> Vec<f32> {
    let Some((first, _)) = layers.first() else {
        return rows;
    };
    match ArrayView2::from_shape((n, first.inputs), &rows) {
        Ok(x) => {
            super::backprop::forward(x, layers)
                .into_raw_vec_and_offset()
                .0
        }
        Err(_) => unreachable!("callers pass n rows of the first layer's width"),
    }
}

fn output_gram(dec_out: &Dense) -> Matrix {
    let (h, p) = (dec_out.inputs, dec_out.outputs);
    let mut g = Matrix::zeros(h, h);
    for i in 0..h {
        let wi = &dec_out.weight[i * p..(i + 1) * p];
        for j in i..h {
            let wj = &dec_out.weight[j * p..(j + 1) * p];
            let v: f64 = wi
                .iter()
                .zip(wj)
                .map(|(a, b)| f64::from(*a) * f64::from(*b))
                .sum();
            *g.at_mut(i, j) = v;
            *g.at_mut(j, i) = v;
        }
    }
    g
}

impl Manifold for Autoencoder {
    fn latent_size(&self) -> usize {
        self.enc_latent.outputs
    }

    fn param_size(&self) -> usize {
        self.enc_hidden.inputs
    }

    fn encode(&self, params: &[f32]) -> Vec<f64> {
        let x: Vec<f64> = params.iter().map(|v| f64::from(*v)).collect();
        let h: Vec<f64> = self.enc_hidden.forward(&x).into_iter().map(elu).collect();
        self.enc_latent.forward(&h)
    }

    fn decode(&self, z: &[f64]) -> Vec<f32> {
        let h: Vec<f64> = self.decoder_pre(z).into_iter().map(elu).collect();
        self.dec_out
            .forward(&h)
            .into_iter()
            .map(|v| v as f32)
            .collect()
    }

    fn jacobian(&self, z: &[f64]) -> Matrix {
        self.decoder_jacobian(z)
    }

    fn jtj_factor_width(&self) -> usize {
        self.hidden_size()
    }

    /// J = W4ᵀ A W3ᵀ, so JᵀJ = (W3 A R)(W3 A R)ᵀ with R Rᵀ = W4 W4ᵀ: F ε = W3 (a ⊙ (R ε)).
    fn jtj_factor_times(&self, z: &[f64], eps: &[f64]) -> Option<Vec<f64>> {
        let pre = self.decoder_pre(z);
        let (m, h) = (self.dec_hidden.inputs, self.hidden_size());
        let r = &self.out_gram_factor;
        let mut v = vec![0.0; h];
        for (i, vi) in v.iter_mut().enumerate() {
            let row = &r.data[i * h..i * h + i + 1];
            *vi = row.iter().zip(eps).map(|(a, b)| a * b).sum::<f64>() * elu_derivative(pre[i]);
        }
        let out: Vec<f64> = (0..m)
            .map(|mi| {
                let w = &self.dec_hidden.weight[mi * h..(mi + 1) * h];
                w.iter().zip(&v).map(|(a, b)| f64::from(*a) * b).sum()
            })
            .collect();
        out.iter().all(|x| x.is_finite()).then_some(out)
    }

    fn encode_batch(&self, params: &[&[f32]]) -> Vec<Vec<f64>> {
        let n = params.len();
        let flat: Vec<f32> = params.iter().flat_map(|p| p.iter().copied()).collect();
        let out = batch_forward(
            flat,
            n,
            &[(&self.enc_hidden, true), (&self.enc_latent, false)],
        );
        out.chunks(self.latent_size().max(1))
            .map(|c| c.iter().map(|v| f64::from(*v)).collect())
            .collect()
    }

    fn decode_batch(&self, zs: &[Vec<f64>]) -> Vec<Vec<f32>> {
        let n = zs.len();
        let flat: Vec<f32> = zs
            .iter()
            .flat_map(|z| z.iter().map(|v| *v as f32))
            .collect();
        let out = batch_forward(flat, n, &[(&self.dec_hidden, true), (&self.dec_out, false)]);
        out.chunks(self.param_size().max(1))
            .map(<[f32]>::to_vec)
            .collect()
    }

    /// JᵀJ = B G Bᵀ with B = W3 diag(elu'(pre)) (M × H) and G = W4 W4ᵀ cached.
    fn jtj(&self, z: &[f64]) -> Matrix {
        let pre = self.decoder_pre(z);
        let (m, h) = (self.dec_hidden.inputs, self.hidden_size());
        let a: Vec<f64> = pre.iter().map(|v| elu_derivative(*v)).collect();
        let mut b = Matrix::zeros(m, h);
        for mi in 0..m {
            for hi in 0..h {
                *b.at_mut(mi, hi) = f64::from(self.dec_hidden.weight[mi * h + hi]) * a[hi];
            }
        }
        // BG (M × H)
        let mut bg = Matrix::zeros(m, h);
        for mi in 0..m {
            let brow = &b.data[mi * h..(mi + 1) * h];
            let out = &mut bg.data[mi * h..(mi + 1) * h];
            for (k, bk) in brow.iter().enumerate() {
                let grow = &self.out_gram.data[k * h..(k + 1) * h];
                for (o, g) in out.iter_mut().zip(grow) {
                    *o += bk * g;
                }
            }
        }
        let mut jtj = Matrix::zeros(m, m);
        for i in 0..m {
            let bgi = &bg.data[i * h..(i + 1) * h];
            for j in i..m {
                let bj = &b.data[j * h..(j + 1) * h];
                let v: f64 = bgi.iter().zip(bj).map(|(x, y)| x * y).sum();
                *jtj.at_mut(i, j) = v;
                *jtj.at_mut(j, i) = v;
            }
        }
        jtj
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Stream, stream};

    #[test]
    fn flat_weights_read_back_into_the_same_autoencoder() {
        let ae = Autoencoder::new(31, 9, 4, &mut stream(2, Stream::Manifold));
        let flat = ae.flat_weights();
        let back = Autoencoder::from_flat_weights(&flat, 31, 9, 4).expect("the right length");
        assert_eq!(back.flat_weights(), flat);
        let x: Vec<f32> = (0..31).map(|i| i as f32 / 31.0).collect();
        assert_eq!(back.decode(&back.encode(&x)), ae.decode(&ae.encode(&x)));
        // Any other shape, or a cut list, is refused.
        assert!(Autoencoder::from_flat_weights(&flat, 31, 9, 5).is_none());
        assert!(Autoencoder::from_flat_weights(&flat[1..], 31, 9, 4).is_none());
        assert!(Autoencoder::from_flat_weights(&flat, usize::MAX, 9, 4).is_none());
    }

    #[test]
    fn batched_rows_do_not_depend_on_the_split() {
        let mut rng = stream(5, Stream::Manifold);
        let ae = Autoencoder::new(301, 37, 7, &mut rng);
        let n = 203;
        let rows: Vec<f32> = (0..n * 301)
            .map(|i| ((i * 7919 % 1000) as f32 / 500.0) - 1.0)
            .collect();
        let layers = [(&ae.enc_hidden, true), (&ae.enc_latent, false)];
        let whole = batch_forward_serial(rows.clone(), n, &layers);
        for threads in [2, 3, 8] {
            let split = batch_forward_split(rows.clone(), n, &layers, threads);
            assert!(
                whole
                    .iter()
                    .zip(&split)
                    .all(|(a, b)| a.to_bits() == b.to_bits())
                    && whole.len() == split.len(),
                "{threads} threads change the bits"
            );
        }
        let one_by_one: Vec<f32> = rows
            .chunks(301)
            .flat_map(|row| batch_forward_serial(row.to_vec(), 1, &layers))
            .collect();
        assert!(
            whole
                .iter()
                .zip(&one_by_one)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "a row alone differs from the same row in a batch"
        );
    }

    fn small() -> Autoencoder {
        Autoencoder::new(40, 12, 5, &mut stream(5, Stream::Manifold))
    }

    #[test]
    fn jacobian_matches_central_finite_differences() {
        let ae = small();
        let z: Vec<f64> = ae.encode(&[0.3f32; 40]);
        let jac = ae.jacobian(&z);
        let eps = 1e-5;
        let mut worst = 0.0f64;
        for m in 0..5 {
            let mut plus = z.clone();
            plus[m] += eps;
            let mut minus = z.clone();
            minus[m] -= eps;
            // Decode in f64 to keep the finite difference clean.
            let dp = decode_f64(&ae, &plus);
            let dm = decode_f64(&ae, &minus);
            for p in 0..40 {
                let fd = (dp[p] - dm[p]) / (2.0 * eps);
                worst = worst.max((fd - jac.at(p, m)).abs());
            }
        }
        assert!(worst < 1e-6, "max |J - FD| = {worst}");
    }

    fn decode_f64(ae: &Autoencoder, z: &[f64]) -> Vec<f64> {
        let h: Vec<f64> = ae.decoder_pre(z).into_iter().map(elu).collect();
        ae.dec_out.forward(&h)
    }

    #[test]
    fn batched_inference_matches_the_f64_path() {
        let ae = small();
        let rows: Vec<Vec<f32>> = (0..7)
            .map(|i| {
                (0..40)
                    .map(|j| ((i * 40 + j) as f32 * 0.37).sin())
                    .collect()
            })
            .collect();
        let refs: Vec<&[f32]> = rows.iter().map(Vec::as_slice).collect();
        let zs = ae.encode_batch(&refs);
        let backs = ae.decode_batch(&zs);
        for (row, (z, back)) in rows.iter().zip(zs.iter().zip(&backs)) {
            let z1 = ae.encode(row);
            assert!(z.iter().zip(&z1).all(|(a, b)| (a - b).abs() < 1e-4));
            let b1 = ae.decode(&z1);
            assert!(back.iter().zip(&b1).all(|(a, b)| (a - b).abs() < 1e-4));
        }
    }

    #[test]
    fn gram_factor_reproduces_jtj() {
        let ae = small();
        let z = vec![0.2, -0.5, 1.0, 0.0, -2.0];
        let jtj = ae.jtj(&z);
        // F Fᵀ = JᵀJ: apply F to every unit vector e_k of R^H and accumulate.
        let h = ae.jtj_factor_width();
        let mut ff_t = Matrix::zeros(5, 5);
        for k in 0..h {
            let mut e = vec![0.0; h];
            e[k] = 1.0;
            let col = ae.jtj_factor_times(&z, &e).expect("finite");
            for i in 0..5 {
                for j in 0..5 {
                    *ff_t.at_mut(i, j) += col[i] * col[j];
                }
            }
        }
        for (a, b) in ff_t.data.iter().zip(&jtj.data) {
            assert!((a - b).abs() < 1e-6 * (1.0 + b.abs()), "{a} vs {b}");
        }
    }

    #[test]
    fn fast_jtj_equals_explicit_product() {
        let ae = small();
        let z = vec![0.2, -0.5, 1.0, 0.0, -2.0];
        let explicit = ae.jacobian(&z).gram();
        let fast = ae.jtj(&z);
        for (a, b) in explicit.data.iter().zip(&fast.data) {
            assert!((a - b).abs() < 1e-9 * (1.0 + a.abs()), "{a} vs {b}");
        }
    }
}

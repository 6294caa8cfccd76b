//! `poms-manifold`: learned policy manifolds and sampling in their latent spaces.
//!
//! Its own crate so that whoever trains a manifold (the master, or a worker it hands a
//! refit to) runs the same code and gets the same bits; it knows nothing of experiments,
//! archives or the network.
//!
//! - [`autoencoder`]: the paper's AE (plain-Rust weights, encode/decode, analytic decoder
//!   Jacobian) and [`train`] (burn's ndarray + autodiff arithmetic);
//! - [`adam`]: burn's Adam fused into one pass per tensor, for [`train`];
//! - [`backprop`]: a minibatch's loss and gradients as burn's autodiff computes them, for
//!   [`train`], on one thread or split over two ([`helper`]) with the same bits;
//! - [`snapshot`]: a refit stopped at an epoch boundary, so an interrupted run continues it;
//! - [`cores`]: the cores all of a process's refits share, so they never oversubscribe it;
//! - [`pca`]: the linear alternative with the same interface;
//! - [`linalg`]: Cholesky with a documented jitter and friends;
//! - here: the [`Manifold`] interface and the Jacobian-scaled latent sampling of PoMS.
//!
//! ## σ_Θ: variance or standard deviation?
//!
//! Following the authors' code, σ_Θ enters the latent covariance as a **variance**:
//! `paper`: Σ_Z = Jᵀ (σ_Θ I) J, `pinv`: Σ_Z = σ_Θ (JᵀJ)⁻¹ (so that J Σ_Z Jᵀ = σ_Θ × the
//! projection onto the decoder's tangent space, i.e. decoded children have *variance* σ_Θ in
//! every tangent direction), while the parameter-space mutation θ + N(0, σ_Θ² I) uses it as a
//! **standard deviation**.

// Dense linear algebra reads most clearly with explicit indices.
#![allow(clippy::needless_range_loop)]

pub mod adam;
pub mod autoencoder;
pub mod backprop;
pub mod cores;
pub mod golden;
pub mod helper;
pub mod linalg;
pub mod pca;
pub mod planted;
pub mod rng;
pub mod snapshot;
pub mod train;
pub mod wire;

use serde::{Deserialize, Serialize};

use linalg::{Matrix, cholesky, standard_normal};

use crate::rng::ChaCha8Rng;

/// An encoder/decoder pair over flat policy parameters.
pub trait Manifold: Send + Sync + std::fmt::Debug {
    /// Latent dimension M.
    fn latent_size(&self) -> usize;
    /// Parameter dimension P.
    fn param_size(&self) -> usize;
    /// z = E(θ).
    fn encode(&self, params: &[f32]) -> Vec<f64>;
    /// θ = D(z).
    fn decode(&self, z: &[f64]) -> Vec<f32>;
    /// ∂D/∂z at z, P × M.
    fn jacobian(&self, z: &[f64]) -> Matrix;
    /// JᵀJ at z, M × M (implementations may avoid forming J).
    fn jtj(&self, z: &[f64]) -> Matrix {
        self.jacobian(z).gram()
    }
    /// Width K of [`Manifold::jtj_factor_times`]'s input.
    fn jtj_factor_width(&self) -> usize {
        self.latent_size()
    }
    /// F ε for some fixed F (M × K) with F Fᵀ = JᵀJ at z (up to the documented jitter).
    /// Default: the Cholesky factor of [`Manifold::jtj`]. `None` if JᵀJ is not finite.
    fn jtj_factor_times(&self, z: &[f64], eps: &[f64]) -> Option<Vec<f64>> {
        Some(cholesky(&self.jtj(z))?.mul(eps))
    }
    /// E(θ) for many policies (implementations may batch the matrix products).
    fn encode_batch(&self, params: &[&[f32]]) -> Vec<Vec<f64>> {
        params.iter().map(|p| self.encode(p)).collect()
    }
    /// D(z) for many codes.
    fn decode_batch(&self, zs: &[Vec<f64>]) -> Vec<Vec<f32>> {
        zs.iter().map(|z| self.decode(z)).collect()
    }
    /// ‖θ − D(E(θ))‖².
    fn reconstruction_error(&self, params: &[f32]) -> f64 {
        let back = self.decode(&self.encode(params));
        params
            .iter()
            .zip(&back)
            .map(|(a, b)| (f64::from(*a) - f64::from(*b)).powi(2))
            .sum()
    }
}

/// How the latent covariance is derived from the decoder Jacobian.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LatentCovariance {
    /// The paper's Σ_Z = Jᵀ (σ_Θ I) J.
    #[default]
    Paper,
    /// Σ_Z = σ_Θ (JᵀJ)⁻¹: decoded children are, to first order, isotropic with variance
    /// σ_Θ within the decoder's tangent space.
    Pinv,
}

impl LatentCovariance {
    /// The name used in specs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            LatentCovariance::Paper => "paper",
            LatentCovariance::Pinv => "pinv",
        }
    }
}

impl std::str::FromStr for LatentCovariance {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "paper" => Ok(Self::Paper),
            "pinv" => Ok(Self::Pinv),
            other => Err(format!(
                "unknown latent covariance `{other}`; expected paper or pinv"
            )),
        }
    }
}

impl std::fmt::Display for LatentCovariance {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The Σ_Z of `mode` at z, with σ_Θ as a variance (see the module docs).
pub fn latent_covariance(
    manifold: &dyn Manifold,
    z: &[f64],
    sigma_theta: f64,
    mode: LatentCovariance,
) -> Option<Matrix> {
    let jtj = manifold.jtj(z);
    match mode {
        LatentCovariance::Paper => Some(jtj.scale(sigma_theta)),
        LatentCovariance::Pinv => {
            let c = cholesky(&jtj)?;
            let m = jtj.rows;
            // (LLᵀ)⁻¹ column by column: x = L⁻ᵀ L⁻¹ e_j.
            let mut inv = Matrix::zeros(m, m);
            for j in 0..m {
                let mut e = vec![0.0; m];
                e[j] = 1.0;
                let y = forward_solve(&c.lower, &e);
                let x = c.solve_upper(&y);
                for i in 0..m {
                    *inv.at_mut(i, j) = x[i];
                }
            }
            Some(inv.scale(sigma_theta))
        }
    }
}

fn forward_solve(l: &Matrix, b: &[f64]) -> Vec<f64> {
    let n = l.rows;
    let mut x = vec![0.0; n];
    for i in 0..n {
        let s: f64 = (0..i).map(|k| l.at(i, k) * x[k]).sum();
        x[i] = (b[i] - s) / l.at(i, i);
    }
    x
}

/// z' ~ N(z, Σ_Z) with Σ_Z of `mode`.
///
/// `paper`: z + √σ_Θ F ε with F Fᵀ = JᵀJ. For the AE, F = W3 diag(elu'(pre)) R with R the
/// Cholesky factor (with the documented jitter) of G = W4 W4ᵀ, computed once per refit, so
/// a child costs O(H² + MH) instead of forming and factorising Σ_Z; for other manifolds F is
/// the Cholesky factor of JᵀJ. `pinv`: z + √σ_Θ L⁻ᵀ ε with L Lᵀ = JᵀJ (+ jitter), one
/// Cholesky factorisation and one triangular solve per child. `None` if Σ_Z is not finite.
pub fn sample_latent(
    manifold: &dyn Manifold,
    z: &[f64],
    sigma_theta: f64,
    mode: LatentCovariance,
    rng: &mut ChaCha8Rng,
) -> Option<Vec<f64>> {
    let m = z.len();
    let step: Vec<f64> = match mode {
        LatentCovariance::Paper => {
            // Σ_Z = σ JᵀJ = (√σ F)(√σ F)ᵀ with F Fᵀ = JᵀJ: step = √σ F ε, ε ~ N(0, I_K).
            let eps = standard_normal(manifold.jtj_factor_width(), rng);
            let s = sigma_theta.sqrt();
            manifold
                .jtj_factor_times(z, &eps)?
                .into_iter()
                .map(|v| v * s)
                .collect()
        }
        LatentCovariance::Pinv => {
            let eps = standard_normal(m, rng);
            // Σ_Z = σ (LLᵀ)⁻¹ = (√σ L⁻ᵀ)(√σ L⁻ᵀ)ᵀ, so step = √σ L⁻ᵀ ε.
            let c = cholesky(&manifold.jtj(z))?;
            let s = sigma_theta.sqrt();
            c.solve_upper(&eps).into_iter().map(|v| v * s).collect()
        }
    };
    let out: Vec<f64> = z.iter().zip(&step).map(|(a, b)| a + b).collect();
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// z' ~ N(z, diag(variances)).
pub fn sample_diagonal(z: &[f64], variances: &[f64], rng: &mut ChaCha8Rng) -> Vec<f64> {
    let eps = standard_normal(z.len(), rng);
    z.iter()
        .zip(variances)
        .zip(eps)
        .map(|((zi, v), e)| zi + v.max(0.0).sqrt() * e)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::autoencoder::Autoencoder;
    use super::*;
    use crate::rng::{Stream, stream};

    fn sample_covariance(samples: &[Vec<f64>], centre: &[f64]) -> Matrix {
        let m = centre.len();
        let mut cov = Matrix::zeros(m, m);
        for s in samples {
            for i in 0..m {
                for j in 0..m {
                    *cov.at_mut(i, j) += (s[i] - centre[i]) * (s[j] - centre[j]);
                }
            }
        }
        cov.scale(1.0 / samples.len() as f64)
    }

    fn check_covariance(mode: LatentCovariance) {
        let ae = Autoencoder::new(25, 10, 3, &mut stream(8, Stream::Manifold));
        let z = vec![0.3, -0.2, 0.7];
        let sigma = 0.1;
        let want = latent_covariance(&ae, &z, sigma, mode).expect("finite");
        let mut rng = stream(3, Stream::Operator);
        let samples: Vec<Vec<f64>> = (0..40_000)
            .map(|_| sample_latent(&ae, &z, sigma, mode, &mut rng).expect("finite"))
            .collect();
        let got = sample_covariance(&samples, &z);
        let scale = want.mean_diagonal();
        for i in 0..3 {
            for j in 0..3 {
                let (w, g) = (want.at(i, j), got.at(i, j));
                // Standard error of a covariance entry at n = 40k is ≈ scale · √(2/n) ≈ 0.007·scale.
                assert!(
                    (w - g).abs() < 0.03 * scale,
                    "{mode:?} Σ[{i},{j}]: want {w}, got {g} (scale {scale})"
                );
            }
        }
    }

    #[test]
    fn samples_have_the_requested_covariance() {
        check_covariance(LatentCovariance::Paper);
        check_covariance(LatentCovariance::Pinv);
    }

    #[test]
    fn pinv_makes_decoded_children_isotropic_in_the_tangent_space() {
        let ae = Autoencoder::new(25, 10, 3, &mut stream(8, Stream::Manifold));
        let z = vec![0.3, -0.2, 0.7];
        let sigma = 0.04;
        let cov = latent_covariance(&ae, &z, sigma, LatentCovariance::Pinv).expect("finite");
        let j = ae.jacobian(&z);
        // Jᵀ (J Σ_Z Jᵀ) J = σ JᵀJ  ⇔  J Σ_Z Jᵀ is σ × the tangent projection.
        let jtj = j.gram();
        let mut lhs = Matrix::zeros(3, 3);
        for a in 0..3 {
            for b in 0..3 {
                *lhs.at_mut(a, b) = (0..3)
                    .flat_map(|k| (0..3).map(move |l| (k, l)))
                    .map(|(k, l)| jtj.at(a, k) * cov.at(k, l) * jtj.at(l, b))
                    .sum();
            }
        }
        for (x, y) in lhs.data.iter().zip(&jtj.data) {
            assert!(
                (x - sigma * y).abs() < 1e-6 * (1.0 + y.abs()),
                "{x} vs {}",
                sigma * y
            );
        }
    }
}

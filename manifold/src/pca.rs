//! PCA over the archive: the linear manifold of `poms-pca`.
//!
//! The top-M principal directions are found by randomized subspace iteration (a block of
//! M + 10 Gaussian vectors from the Manifold stream, a few power passes through the
//! centred data, re-orthonormalised each time) followed by Rayleigh–Ritz on the small
//! projected covariance (cyclic Jacobi). The data matrix is never squared into P × P.

use super::Manifold;
use super::linalg::{Matrix, standard_normal};
use crate::rng::ChaCha8Rng;

/// Power passes of the subspace iteration.
pub const POWER_ITERATIONS: usize = 4;
/// Extra vectors carried alongside the M wanted ones.
pub const OVERSAMPLING: usize = 10;

/// An affine subspace: θ ≈ mean + basis z, with orthonormal basis columns.
#[derive(Debug, Clone, PartialEq)]
pub struct Pca {
    /// Mean policy (length P).
    pub mean: Vec<f64>,
    /// P × M, orthonormal columns, in order of decreasing explained variance.
    pub basis: Matrix,
    /// Variance along each basis direction.
    pub variances: Vec<f64>,
}

impl Pca {
    /// Fits `latent` principal directions of `data` (one policy per row).
    pub fn fit(data: &[Vec<f32>], latent: usize, rng: &mut ChaCha8Rng) -> Self {
        let n = data.len();
        let p = data.first().map_or(0, Vec::len);
        let mut mean = vec![0.0; p];
        for row in data {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += f64::from(*v);
            }
        }
        mean.iter_mut().for_each(|m| *m /= n.max(1) as f64);
        let centred: Vec<Vec<f64>> = data
            .iter()
            .map(|row| {
                row.iter()
                    .zip(&mean)
                    .map(|(v, m)| f64::from(*v) - m)
                    .collect()
            })
            .collect();

        let k = (latent + OVERSAMPLING).min(p.max(1));
        let mut q = Matrix {
            rows: p,
            cols: k,
            data: standard_normal(p * k, rng),
        };
        orthonormalise(&mut q, rng);
        for _ in 0..POWER_ITERATIONS {
            q = covariance_times(&centred, &q);
            orthonormalise(&mut q, rng);
        }
        // Rayleigh–Ritz: T = Qᵀ C Q (k × k), eigenvectors U, basis = Q U.
        let cq = covariance_times(&centred, &q);
        let mut t = Matrix::zeros(k, k);
        for i in 0..k {
            for j in 0..k {
                *t.at_mut(i, j) = (0..p).map(|r| q.at(r, i) * cq.at(r, j)).sum();
            }
        }
        let (values, vectors) = symmetric_eigen(&t);
        let mut order: Vec<usize> = (0..k).collect();
        order.sort_by(|a, b| values[*b].total_cmp(&values[*a]));
        let m = latent.min(k);
        let mut basis = Matrix::zeros(p, latent);
        for (c, &e) in order.iter().take(m).enumerate() {
            for r in 0..p {
                *basis.at_mut(r, c) = (0..k).map(|i| q.at(r, i) * vectors.at(i, e)).sum();
            }
        }
        let variances = order.iter().take(m).map(|&e| values[e].max(0.0)).collect();
        Self {
            mean,
            basis,
            variances,
        }
    }
}

/// (XᵀX / n) Q for the centred rows X, without forming XᵀX.
fn covariance_times(x: &[Vec<f64>], q: &Matrix) -> Matrix {
    let (p, k) = (q.rows, q.cols);
    let mut out = Matrix::zeros(p, k);
    let mut xq = vec![0.0; k];
    for row in x {
        xq.iter_mut().for_each(|v| *v = 0.0);
        for (r, xv) in row.iter().enumerate() {
            let qrow = &q.data[r * k..(r + 1) * k];
            for (a, b) in xq.iter_mut().zip(qrow) {
                *a += xv * b;
            }
        }
        for (r, xv) in row.iter().enumerate() {
            let orow = &mut out.data[r * k..(r + 1) * k];
            for (o, a) in orow.iter_mut().zip(&xq) {
                *o += xv * a;
            }
        }
    }
    out.scale(1.0 / x.len().max(1) as f64)
}

/// Modified Gram-Schmidt on the columns; a column that collapses is replaced by a random one.
fn orthonormalise(q: &mut Matrix, rng: &mut ChaCha8Rng) {
    let (p, k) = (q.rows, q.cols);
    for c in 0..k {
        for attempt in 0..3 {
            for prev in 0..c {
                let dot: f64 = (0..p).map(|r| q.at(r, c) * q.at(r, prev)).sum();
                for r in 0..p {
                    let v = q.at(r, prev);
                    *q.at_mut(r, c) -= dot * v;
                }
            }
            let norm: f64 = (0..p).map(|r| q.at(r, c).powi(2)).sum::<f64>().sqrt();
            if norm > 1e-10 || attempt == 2 {
                let norm = norm.max(1e-300);
                for r in 0..p {
                    *q.at_mut(r, c) /= norm;
                }
                break;
            }
            let fresh = standard_normal(p, rng);
            for (r, v) in fresh.into_iter().enumerate() {
                *q.at_mut(r, c) = v;
            }
        }
    }
}

/// Eigen-decomposition of a small symmetric matrix by cyclic Jacobi rotations:
/// (eigenvalues, eigenvectors as columns).
pub fn symmetric_eigen(a: &Matrix) -> (Vec<f64>, Matrix) {
    let n = a.rows;
    let mut a = a.clone();
    let mut v = Matrix::scaled_identity(n, 1.0);
    for _sweep in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |j| *j != i).map(move |j| (i, j)))
            .map(|(i, j)| a.at(i, j).powi(2))
            .sum();
        let scale: f64 = (0..n).map(|i| a.at(i, i).powi(2)).sum::<f64>();
        if off <= 1e-24 * scale.max(1e-300) {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a.at(p, q);
                if apq.abs() < 1e-300 {
                    continue;
                }
                let theta = (a.at(q, q) - a.at(p, p)) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let akp = a.at(k, p);
                    let akq = a.at(k, q);
                    *a.at_mut(k, p) = c * akp - s * akq;
                    *a.at_mut(k, q) = s * akp + c * akq;
                }
                for k in 0..n {
                    let apk = a.at(p, k);
                    let aqk = a.at(q, k);
                    *a.at_mut(p, k) = c * apk - s * aqk;
                    *a.at_mut(q, k) = s * apk + c * aqk;
                }
                for k in 0..n {
                    let vkp = v.at(k, p);
                    let vkq = v.at(k, q);
                    *v.at_mut(k, p) = c * vkp - s * vkq;
                    *v.at_mut(k, q) = s * vkp + c * vkq;
                }
            }
        }
    }
    ((0..n).map(|i| a.at(i, i)).collect(), v)
}

impl Manifold for Pca {
    fn latent_size(&self) -> usize {
        self.basis.cols
    }

    fn param_size(&self) -> usize {
        self.basis.rows
    }

    fn encode(&self, params: &[f32]) -> Vec<f64> {
        let m = self.basis.cols;
        let mut z = vec![0.0; m];
        for (r, (v, mu)) in params.iter().zip(&self.mean).enumerate() {
            let d = f64::from(*v) - mu;
            let row = &self.basis.data[r * m..(r + 1) * m];
            for (zi, b) in z.iter_mut().zip(row) {
                *zi += d * b;
            }
        }
        z
    }

    fn decode(&self, z: &[f64]) -> Vec<f32> {
        let m = self.basis.cols;
        self.mean
            .iter()
            .enumerate()
            .map(|(r, mu)| {
                let row = &self.basis.data[r * m..(r + 1) * m];
                (mu + row.iter().zip(z).map(|(b, zi)| b * zi).sum::<f64>()) as f32
            })
            .collect()
    }

    /// The decoder is affine: its Jacobian is the basis everywhere.
    fn jacobian(&self, _z: &[f64]) -> Matrix {
        self.basis.clone()
    }

    /// The basis is orthonormal by construction, so JᵀJ = I (checked in the tests).
    fn jtj(&self, _z: &[f64]) -> Matrix {
        Matrix::scaled_identity(self.basis.cols, 1.0)
    }

    /// F = I.
    fn jtj_factor_times(&self, _z: &[f64], eps: &[f64]) -> Option<Vec<f64>> {
        Some(eps.to_vec())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Stream, stream};
    use rand_distr::{Distribution, StandardNormal};

    #[test]
    fn recovers_a_planted_subspace() {
        let (p, m, n) = (80, 4, 500);
        let mut rng = stream(9, Stream::Operator);
        let mut planted = Matrix {
            rows: p,
            cols: m,
            data: standard_normal(p * m, &mut rng),
        };
        orthonormalise(&mut planted, &mut rng);
        let data: Vec<Vec<f32>> = (0..n)
            .map(|_| {
                let t: Vec<f64> = (0..m)
                    .map(|i| {
                        (3.0 - i as f64 * 0.5) * {
                            let z: f64 = StandardNormal.sample(&mut rng);
                            z
                        }
                    })
                    .collect();
                (0..p)
                    .map(|r| {
                        let noise: f64 = StandardNormal.sample(&mut rng);
                        (1.0 + (0..m).map(|c| planted.at(r, c) * t[c]).sum::<f64>() + 0.01 * noise)
                            as f32
                    })
                    .collect()
            })
            .collect();
        let pca = Pca::fit(&data, m, &mut stream(1, Stream::Manifold));
        // Projection of each planted direction onto the found subspace has norm ≈ 1.
        for c in 0..m {
            let proj: f64 = (0..m)
                .map(|k| {
                    (0..p)
                        .map(|r| planted.at(r, c) * pca.basis.at(r, k))
                        .sum::<f64>()
                        .powi(2)
                })
                .sum();
            assert!(proj > 0.999, "planted direction {c} captured {proj}");
        }
        // Orthonormal, and reconstruction is near-exact for points on the subspace.
        let g = pca.basis.gram();
        for i in 0..m {
            for j in 0..m {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((g.at(i, j) - want).abs() < 1e-9);
            }
        }
        let back = pca.decode(&pca.encode(&data[0]));
        let err: f64 = back
            .iter()
            .zip(&data[0])
            .map(|(a, b)| f64::from(a - b).powi(2))
            .sum();
        assert!(err < 0.05, "reconstruction error {err}");
        assert!(pca.variances[0] > pca.variances[m - 1]);
    }
}

//! The small dense linear algebra the latent mutations need, in plain f64.
//!
//! Matrices are row-major `Vec<f64>` with explicit sizes; they are at most latent × latent
//! (≤ a few hundred), so straightforward loops are fast enough and, unlike a parallel BLAS,
//! bit-reproducible.

// Dense linear algebra reads most clearly with explicit indices.
#![allow(clippy::needless_range_loop)]

use rand_distr::{Distribution, StandardNormal};

use crate::rng::ChaCha8Rng;

/// A dense row-major matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct Matrix {
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// `rows * cols` entries, row-major.
    pub data: Vec<f64>,
}

impl Matrix {
    /// The zero matrix.
    pub fn zeros(rows: usize, cols: usize) -> Self {
        Self {
            rows,
            cols,
            data: vec![0.0; rows * cols],
        }
    }

    /// The identity scaled by `scale`.
    pub fn scaled_identity(n: usize, scale: f64) -> Self {
        let mut m = Self::zeros(n, n);
        for i in 0..n {
            m.data[i * n + i] = scale;
        }
        m
    }

    /// Entry (r, c).
    pub fn at(&self, r: usize, c: usize) -> f64 {
        self.data[r * self.cols + c]
    }

    /// Mutable entry (r, c).
    pub fn at_mut(&mut self, r: usize, c: usize) -> &mut f64 {
        &mut self.data[r * self.cols + c]
    }

    /// `selfᵀ self` (cols × cols).
    pub fn gram(&self) -> Matrix {
        let n = self.cols;
        let mut out = Matrix::zeros(n, n);
        for r in 0..self.rows {
            let row = &self.data[r * n..(r + 1) * n];
            for i in 0..n {
                let ri = row[i];
                if ri == 0.0 {
                    continue;
                }
                let out_row = &mut out.data[i * n..(i + 1) * n];
                for (o, rj) in out_row.iter_mut().zip(row) {
                    *o += ri * rj;
                }
            }
        }
        out
    }

    /// Multiplies every entry by `s`.
    pub fn scale(mut self, s: f64) -> Matrix {
        self.data.iter_mut().for_each(|v| *v *= s);
        self
    }

    /// The mean of the diagonal (a square matrix's scale).
    pub fn mean_diagonal(&self) -> f64 {
        let n = self.rows.min(self.cols).max(1);
        (0..self.rows.min(self.cols))
            .map(|i| self.at(i, i))
            .sum::<f64>()
            / n as f64
    }
}

/// A lower-triangular Cholesky factor `L` with `L Lᵀ = A + jitter I`.
#[derive(Debug, Clone, PartialEq)]
pub struct Cholesky {
    /// The factor, row-major, upper triangle zero.
    pub lower: Matrix,
    /// The jitter that was added to the diagonal.
    pub jitter: f64,
}

/// Relative jitter added to the diagonal before factorising: `RELATIVE_JITTER · mean(diag A)`
/// (plus [`ABSOLUTE_JITTER`]), multiplied by 10 until the factorisation succeeds. A rank-
/// deficient Σ_Z (latent directions the decoder ignores) is thus sampled with a variance 1e-9
/// of its typical scale in those directions, which changes nothing measurable in the decoded
/// child while keeping the factor finite.
pub const RELATIVE_JITTER: f64 = 1e-9;
/// Absolute floor of the jitter, for an all-zero matrix.
pub const ABSOLUTE_JITTER: f64 = 1e-12;

/// Cholesky factor of a symmetric positive semi-definite matrix, with the documented jitter.
/// `None` only if the matrix is not square or has non-finite entries.
pub fn cholesky(a: &Matrix) -> Option<Cholesky> {
    if a.rows != a.cols || a.data.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let scale = a.mean_diagonal().abs();
    let mut jitter = RELATIVE_JITTER * scale + ABSOLUTE_JITTER;
    for _ in 0..12 {
        if let Some(lower) = try_cholesky(a, jitter) {
            return Some(Cholesky { lower, jitter });
        }
        jitter *= 10.0;
    }
    None
}

fn try_cholesky(a: &Matrix, jitter: f64) -> Option<Matrix> {
    let n = a.rows;
    let mut l = Matrix::zeros(n, n);
    for i in 0..n {
        for j in 0..=i {
            let mut sum = a.at(i, j);
            if i == j {
                sum += jitter;
            }
            for k in 0..j {
                sum -= l.at(i, k) * l.at(j, k);
            }
            if i == j {
                if sum <= 0.0 || !sum.is_finite() {
                    return None;
                }
                *l.at_mut(i, i) = sum.sqrt();
            } else {
                *l.at_mut(i, j) = sum / l.at(j, j);
            }
        }
    }
    Some(l)
}

impl Cholesky {
    /// `L x`.
    pub fn mul(&self, x: &[f64]) -> Vec<f64> {
        let n = self.lower.rows;
        (0..n)
            .map(|i| (0..=i).map(|k| self.lower.at(i, k) * x[k]).sum())
            .collect()
    }

    /// Solves `Lᵀ x = b` (back substitution).
    pub fn solve_upper(&self, b: &[f64]) -> Vec<f64> {
        let n = self.lower.rows;
        let mut x = b.to_vec();
        for i in (0..n).rev() {
            let mut sum = x[i];
            for k in i + 1..n {
                sum -= self.lower.at(k, i) * x[k];
            }
            x[i] = sum / self.lower.at(i, i);
        }
        x
    }
}

/// `n` standard normal draws in f64.
pub fn standard_normal(n: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    (0..n).map(|_| StandardNormal.sample(rng)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spd() -> Matrix {
        // B Bᵀ + I for a fixed B.
        let b = Matrix {
            rows: 3,
            cols: 3,
            data: vec![1.0, 2.0, 0.5, -1.0, 0.3, 2.0, 0.0, 1.0, -0.7],
        };
        let mut a = Matrix {
            rows: 3,
            cols: 3,
            data: vec![0.0; 9],
        };
        for i in 0..3 {
            for j in 0..3 {
                *a.at_mut(i, j) = (0..3).map(|k| b.at(i, k) * b.at(j, k)).sum::<f64>()
                    + if i == j { 1.0 } else { 0.0 };
            }
        }
        a
    }

    #[test]
    fn cholesky_reconstructs_and_solves() {
        let a = spd();
        let c = cholesky(&a).expect("spd");
        for i in 0..3 {
            for j in 0..3 {
                let v: f64 = (0..3).map(|k| c.lower.at(i, k) * c.lower.at(j, k)).sum();
                assert!((v - a.at(i, j)).abs() < 1e-7);
            }
        }
        // Lᵀ x = b then check.
        let b = [1.0, -2.0, 0.5];
        let x = c.solve_upper(&b);
        for i in 0..3 {
            let v: f64 = (0..3).map(|k| c.lower.at(k, i) * x[k]).sum();
            assert!((v - b[i]).abs() < 1e-9);
        }
    }

    #[test]
    fn singular_matrices_get_a_small_jitter() {
        let mut a = Matrix::zeros(2, 2);
        a.data = vec![1.0, 1.0, 1.0, 1.0];
        let c = cholesky(&a).expect("psd with jitter");
        assert!(c.jitter > 0.0 && c.jitter < 1e-6, "jitter {}", c.jitter);
        assert!(cholesky(&Matrix::zeros(3, 3)).is_some());
    }
}

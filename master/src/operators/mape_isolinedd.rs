//! MAPE-IsoLineDD (Vassiliades & Mouret 2018): θ_i + σ_iso N(0, I) + σ_line N(0, 1)(θ_j − θ_i),
//! θ_j another uniformly chosen elite. Both σ are standard deviations, as in the original
//! paper (σ_iso = 0.01, σ_line = 0.2).

use poms_envs::PolicyShape;
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};

use super::{Candidate, Operator, Origin, selection};
use crate::archive::GridArchive;
use crate::rng::ChaCha8Rng;

/// σ_iso of the paper's MAPE-IsoLineDD (a standard deviation).
pub const ISO_SIGMA: f32 = 0.01;
/// σ_line of the paper's MAPE-IsoLineDD (a standard deviation).
pub const LINE_SIGMA: f32 = 0.2;

/// The directional variation of `parent` towards/away from `other`.
pub fn iso_line_dd(
    parent: &[f32],
    other: &[f32],
    iso_sigma: f32,
    line_sigma: f32,
    rng: &mut ChaCha8Rng,
) -> Vec<f32> {
    let line: f32 = StandardNormal.sample(rng);
    parent
        .iter()
        .zip(other)
        .map(|(a, b)| {
            let iso: f32 = StandardNormal.sample(rng);
            a + iso_sigma * iso + line_sigma * line * (b - a)
        })
        .collect()
}

/// A uniformly drawn filled cell other than `not` (the same one if it is the only one).
pub fn other_elite(archive: &GridArchive, not: usize, rng: &mut ChaCha8Rng) -> usize {
    let filled = archive.filled_cells();
    if filled.len() < 2 {
        return not;
    }
    loop {
        let c = filled[rng.random_range(0..filled.len())];
        if c != not {
            return c;
        }
    }
}

/// The `mape-isolinedd` operator.
#[derive(Debug, Clone)]
pub struct MapeIsoLineDd {
    shape: PolicyShape,
    iso_sigma: f32,
    line_sigma: f32,
}

impl MapeIsoLineDd {
    /// With the given standard deviations.
    pub fn new(shape: PolicyShape, iso_sigma: f32, line_sigma: f32) -> Self {
        Self {
            shape,
            iso_sigma,
            line_sigma,
        }
    }
}

impl Operator for MapeIsoLineDd {
    fn ask(&mut self, archive: &GridArchive, count: usize, rng: &mut ChaCha8Rng) -> Vec<Candidate> {
        let parents = selection::uniform_parents(archive, count, rng);
        if parents.is_empty() {
            return self.initial_population(self.shape, count, rng);
        }
        parents
            .into_iter()
            .filter_map(|cell| {
                let j = other_elite(archive, cell, rng);
                let (a, b) = (archive.get(cell)?, archive.get(j)?);
                Some(Candidate {
                    params: iso_line_dd(&a.params, &b.params, self.iso_sigma, self.line_sigma, rng),
                    parent: Some(cell),
                    origin: Origin::ParameterSpace,
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Stream, stream};

    #[test]
    fn moves_along_the_line_between_two_elites() {
        let a = vec![0.0f32; 200];
        let b: Vec<f32> = (0..200)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let mut rng = stream(1, Stream::Operator);
        let mut ts = Vec::new();
        for _ in 0..2000 {
            let child = iso_line_dd(&a, &b, 0.01, 0.2, &mut rng);
            // Decompose child − a into the component along (b − a) and the rest.
            let dir_norm2: f32 = b.iter().map(|v| v * v).sum();
            let t: f32 = child.iter().zip(&b).map(|(c, d)| c * d).sum::<f32>() / dir_norm2;
            let residual: f32 = child
                .iter()
                .zip(&b)
                .map(|(c, d)| (c - t * d).powi(2))
                .sum::<f32>()
                / 200.0;
            assert!(residual.sqrt() < 0.02, "off-line residual {residual}");
            ts.push(f64::from(t));
        }
        let mean = ts.iter().sum::<f64>() / ts.len() as f64;
        let sd = (ts.iter().map(|t| (t - mean).powi(2)).sum::<f64>() / ts.len() as f64).sqrt();
        assert!(mean.abs() < 0.02, "mean step along the line {mean}");
        assert!((sd - 0.2).abs() < 0.02, "sd along the line {sd}");
    }
}

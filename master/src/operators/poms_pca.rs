//! PoMS-PCA: PoMS with PCA (same latent size) in place of the autoencoder.
//!
//! The PCA decoder is affine, so its Jacobian is the orthonormal basis B everywhere and
//! JᵀJ = I: `paper` gives Σ_Z = σ_Θ I and `pinv` gives the same.

use poms_envs::PolicyShape;

use super::poms::{LatentNoise, LatentSearch, ManifoldKind};
use crate::config::ManifoldSettings;

/// The `poms-pca` operator.
pub fn poms_pca(shape: PolicyShape, settings: ManifoldSettings) -> LatentSearch {
    let noise = LatentNoise::Jacobian(settings.latent_covariance);
    LatentSearch::new(shape, settings, ManifoldKind::Pca, noise)
}

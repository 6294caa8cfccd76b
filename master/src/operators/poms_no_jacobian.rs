//! PoMS-no-jacobian: the PoMS ablation without Jacobian scaling.
//!
//! Same AE as `poms`, but z' ~ N(z, diag(r_Z)) with r_Z the per-dimension spread of the
//! training set's latent codes after the last refit: their range as a variance (paper,
//! Appendix B: Σ_Z = r_Zᵀ I) or, as the authors' code, their standard deviation as one
//! (`latent_spread = "std"`). Every parent goes to latent space (the authors' configuration,
//! `ls_mape_standard`; the paper does not say); `mixing = "region"` mixes as `poms` does.

use poms_envs::PolicyShape;

use super::poms::{LatentNoise, LatentSearch, ManifoldKind};
use crate::config::ManifoldSettings;

/// The `poms-no-jacobian` operator.
pub fn poms_no_jacobian(shape: PolicyShape, settings: ManifoldSettings) -> LatentSearch {
    LatentSearch::new(
        shape,
        settings,
        ManifoldKind::Autoencoder,
        LatentNoise::Spread,
    )
}

//! PoMS-no-jacobian: the PoMS ablation without Jacobian scaling.
//!
//! Same AE and region-based mixing as `poms`, but z' ~ N(z, diag(r_Z)) with r_Z the range
//! of the archive's latent codes per dimension after the last refit (paper, Appendix B:
//! Σ_Z = r_Zᵀ I, the range used as a variance).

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

//! `poms-master`: the side of PoMS that owns experiments.
//!
//! - [`archive`]: the MAP-Elites grid (one elite per cell, coin-flip replacement).
//! - [`operators`]: the search operators behind one [`operators::Operator`] trait
//!   (ask children of the archive, be told outcomes, refit between loops).
//! - [`evaluator`]: the one seam to the physics; the in-process pool here, the gRPC pool
//!   later, and nothing above it knows which one runs.
//! - [`driver`]: the paper's schedule (initial population, loops of iterations, refits),
//!   applying results to the archive in candidate order so runs are a pure function of
//!   their spec and seed.
//! - [`manifold`] (the `poms-manifold` crate, shared with `poms-worker`): the autoencoder
//!   (burn), PCA, the analytic decoder Jacobian and the Jacobian-scaled latent sampling of
//!   PoMS; [`rng`]: the experiment's random streams.
//! - [`config`]: experiment specs, validated into a typed form with errors naming the field;
//!   [`cost`]: what a spec would hold in memory, against the master's budget.
//! - [`output`]: `coverage.csv` and the archive export.
//! - [`report`]: figures and tables from many run folders (`poms-master report`).
//! - [`log`]: the MCAP experiment log (`log.mcap`) and `replay`.
//! - [`checkpoint`]: the search state at loop boundaries, for `run --resume` and a
//!   restarted `serve`.
//! - [`scene`]: one rollout as a Foxglove 3D scene (MCAP) and as pictures (`render`).

pub mod archive;
pub mod checkpoint;
pub mod config;
pub mod cost;
pub mod driver;
pub mod evaluator;
pub mod log;
pub mod operators;
pub mod output;
pub mod presets;
pub mod report;
pub mod results;
pub mod scene;
pub mod service;

pub use poms_manifold as manifold;
pub use poms_manifold::rng;

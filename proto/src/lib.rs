//! `poms-proto`: the `poms.v1` wire protocol between master, workers and clients.
//!
//! Generated with a vendored `protoc` (see `build.rs`); this crate adds what both ends of
//! the wire need, so that neither binary depends on the other:
//! - the packing of parameter vectors, which travel as little-endian f32 bytes rather than
//!   repeated floats (4 bytes a value, no per-value tags, one copy on each side);
//! - [`wire`]: `poms.v1` ↔ `poms-envs` conversions and the checks of what arrives;
//! - [`auth`]: the shared bearer token (its rules, the outgoing interceptor);
//! - the protocol's bounds, [`MAX_WORKER_CREDIT`] and [`MAX_BATCH_POLICIES`];
//! - [`error_text`]: an error and its causes on one line, as both binaries print it.

/// Generated `poms.v1` messages and services.
#[allow(missing_docs, missing_debug_implementations, clippy::all)]
pub mod v1 {
    tonic::include_proto!("poms.v1");
}

/// The serialized FileDescriptorSet of every `poms.v1` file, for schema registration.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/poms_v1_descriptor.bin"));

pub mod auth;
mod error_text;
mod packing;
pub mod wire;

/// Most batches one worker may hold at once (credit granted plus batches in hand); the
/// master caps a larger grant, and the worker clamps `--prefetch` to it. A worker evaluates
/// one batch at a time on all its threads, so batches beyond the next one or two only wait
/// there, and everything a worker holds is stuck until its heartbeat times out if it goes
/// silent; 16 covers a slow link with room to spare.
pub const MAX_WORKER_CREDIT: u32 = 16;

/// Most policies in one `EvaluationBatch`: the largest `batch_size` a spec may ask for
/// (the master's `config::limits`), since a chunk is never larger than its batch. Workers
/// refuse a batch header above it before allocating anything for it.
pub const MAX_BATCH_POLICIES: u32 = 100_000;
pub use error_text::error_text;
pub use packing::{PackingError, pack_f32, unpack_f32};

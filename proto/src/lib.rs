//! `poms-proto`: the `poms.v1` wire protocol between master, workers and clients.
//!
//! Generated with a vendored `protoc` (see `build.rs`); this crate adds only the packing
//! of parameter vectors, which travel as little-endian f32 bytes rather than repeated
//! floats (4 bytes a value, no per-value tags, one copy on each side).

/// Generated `poms.v1` messages and services.
#[allow(missing_docs, missing_debug_implementations, clippy::all)]
pub mod v1 {
    tonic::include_proto!("poms.v1");
}

/// The serialized FileDescriptorSet of every `poms.v1` file, for schema registration.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/poms_v1_descriptor.bin"));

mod packing;
pub use packing::{PackingError, pack_f32, unpack_f32};

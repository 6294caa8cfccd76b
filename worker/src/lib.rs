//! `poms-worker`: the stateless evaluator side of PoMS.
//!
//! A worker receives batches of flat policy parameters and returns one
//! [`poms_envs::Evaluation`] per policy, in order. It holds no algorithm state, so any
//! number of workers can come and go. The same [`evaluate_batch`] executor (in
//! `poms-envs`) backs the master's in-process pool, which is why embedded and distributed
//! runs agree bit for bit.
//!
//! - [`client`]: the worker process: dial the master, hold the stream, evaluate, reconnect.
//! - [`refits`]: autoencoder refits a master hands over (`serve --refits-on-workers`).
//! - [`wire`], [`auth`]: the wire conversions and the bearer token, shared with the master
//!   through `poms-proto` (re-exported here under their old paths).

pub mod client;
pub mod refits;

pub use poms_envs::evaluate_batch;
pub use poms_proto::{auth, wire};

//! `poms-worker`: the stateless evaluator side of PoMS.
//!
//! A worker receives batches of flat policy parameters and returns one
//! [`poms_envs::Evaluation`] per policy, in order. It holds no algorithm state, so any
//! number of workers can come and go. The same [`evaluate_batch`] executor backs the
//! master's in-process pool, which is why embedded and distributed runs agree bit for bit.
//!
//! - [`executor`]: runs a batch of rollouts on N threads.
//! - [`wire`]: `poms.v1` ↔ domain conversions and result validation (shared with the master).
//! - [`client`]: the worker process: dial the master, hold the stream, evaluate, reconnect.
//! - [`auth`]: the shared bearer token on outgoing calls.

pub mod auth;
pub mod client;
mod executor;
pub mod wire;

pub use executor::evaluate_batch;

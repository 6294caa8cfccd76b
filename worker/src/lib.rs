//! `poms-worker`: the stateless evaluator side of PoMS.
//!
//! A worker receives batches of flat policy parameters and returns one
//! [`poms_envs::Evaluation`] per policy, in order. It holds no algorithm state, so any
//! number of workers can come and go. The same [`evaluate_batch`] executor backs the
//! master's in-process pool, which is why embedded and distributed runs agree bit for bit.

mod executor;

pub use executor::evaluate_batch;

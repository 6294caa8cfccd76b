//! Where the replies to one evaluator request go: to the evaluator chunk by chunk, or
//! gathered and handed over together once the last chunk is answered.
//!
//! An experiment thread waits for its whole batch anyway, so waking it for each of the
//! 200 one-policy chunks an iteration is cut into on a master with hundreds of workers
//! costs two context switches per chunk and gains nothing; gathered, it is woken once per
//! batch (or at the first failure, which ends the request).

use std::sync::{Arc, Mutex, mpsc};

use super::dispatcher::ChunkOutcome;

/// The reply side of one request, shared by its chunks.
#[derive(Clone)]
pub(super) enum Reply {
    /// Each chunk's outcome as it comes.
    Each(mpsc::Sender<ChunkOutcome>),
    /// Outcomes held until every chunk has one.
    Gathered(Arc<Mutex<Gather>>),
}

pub(super) struct Gather {
    /// Chunks not answered yet.
    pending: usize,
    held: Vec<ChunkOutcome>,
    to: mpsc::Sender<ChunkOutcome>,
}

impl Reply {
    /// A reply that holds outcomes until all `chunks` have one.
    pub(super) fn gathered(chunks: usize, to: mpsc::Sender<ChunkOutcome>) -> Self {
        Self::Gathered(Arc::new(Mutex::new(Gather {
            pending: chunks,
            held: Vec::with_capacity(chunks),
            to,
        })))
    }

    /// Delivers one chunk's outcome (each chunk's once). The evaluator may have given up
    /// (cancelled): nobody to tell then.
    pub(super) fn send(&self, outcome: ChunkOutcome) {
        match self {
            Self::Each(to) => {
                let _ = to.send(outcome);
            }
            Self::Gathered(gather) => {
                let mut gather = gather.lock().unwrap_or_else(|p| p.into_inner());
                let failed = outcome.is_err();
                gather.held.push(outcome);
                gather.pending = gather.pending.saturating_sub(1);
                // A failure ends the request: what was gathered goes with it, at once.
                if failed || gather.pending == 0 {
                    let held = std::mem::take(&mut gather.held);
                    for outcome in held {
                        let _ = gather.to.send(outcome);
                    }
                }
            }
        }
    }
}

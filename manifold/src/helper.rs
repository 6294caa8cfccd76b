//! The refit's second thread.
//!
//! A refit runs while the evaluator threads wait for the next loop, so the second core is
//! free. One helper thread lives for the whole refit (a spawn costs ~0.1 ms on the VM
//! measured, a third of a minibatch step) and takes pieces through a channel. Both sides
//! spin for up to [`SPIN`] before they sleep: the pieces come every few hundred
//! microseconds, and waking a sleeping vCPU took 0.1–0.4 ms there. Spinning pays only on a
//! core of its own, so a refit starts its helper only on a spare core of the process's
//! refit budget ([`super::cores`]). Without a helper (no spare core, or the OS refuses a
//! thread) the caller computes every piece itself; results never depend on the helper.

use std::sync::mpsc::{self, TryRecvError};
use std::thread::{self, Scope};
use std::time::{Duration, Instant};

use super::cores::Core;

/// How long a side busy-waits for the other before it blocks.
pub const SPIN: Duration = Duration::from_millis(2);

type Job<'scope> = Box<dyn FnOnce() + Send + 'scope>;

/// A helper thread living inside a [`std::thread::scope`].
#[derive(Debug)]
pub struct Helper<'scope> {
    jobs: Option<mpsc::Sender<Job<'scope>>>,
}

/// A piece handed to the helper; [`Pending::wait`] collects its result.
#[derive(Debug)]
pub struct Pending<T> {
    result: mpsc::Receiver<T>,
}

/// The next message of `inbox`: spins for up to [`SPIN`], then blocks. `None` once the
/// sender is gone.
fn receive<T>(inbox: &mpsc::Receiver<T>) -> Option<T> {
    let start = Instant::now();
    let mut spins = 0u32;
    loop {
        match inbox.try_recv() {
            Ok(message) => return Some(message),
            Err(TryRecvError::Disconnected) => return None,
            Err(TryRecvError::Empty) => {}
        }
        spins = spins.wrapping_add(1);
        if spins.is_multiple_of(256) && start.elapsed() > SPIN {
            return inbox.recv().ok();
        }
        std::hint::spin_loop();
    }
}

impl<'scope> Helper<'scope> {
    /// Starts the helper thread in `scope` (or none, if the OS refuses one).
    pub fn start<'env>(scope: &'scope Scope<'scope, 'env>) -> Self {
        Self::spawn(scope, None)
    }

    /// Starts the helper thread on `core`, which it gives back when it ends; without a
    /// core, no thread: the caller computes every piece itself (and nobody spins).
    pub fn start_on<'env>(scope: &'scope Scope<'scope, 'env>, core: Option<Core<'static>>) -> Self {
        match core {
            Some(core) => Self::spawn(scope, Some(core)),
            None => Self { jobs: None },
        }
    }

    fn spawn<'env>(scope: &'scope Scope<'scope, 'env>, core: Option<Core<'static>>) -> Self {
        let (jobs, inbox) = mpsc::channel::<Job<'scope>>();
        let started = thread::Builder::new()
            .name("poms-refit-helper".into())
            .spawn_scoped(scope, move || {
                let _core = core;
                while let Some(job) = receive(&inbox) {
                    job();
                }
            });
        Self {
            jobs: started.ok().map(|_| jobs),
        }
    }

    /// Runs `piece` on the helper thread (on this one if there is no helper).
    pub fn run<T: Send + 'scope>(&self, piece: impl FnOnce() -> T + Send + 'scope) -> Pending<T> {
        let (reply, result) = mpsc::sync_channel(1);
        // `piece` is consumed (and what it captured dropped) before its result is sent.
        let job: Job<'scope> = Box::new(move || {
            let _ = reply.send(piece());
        });
        match &self.jobs {
            Some(jobs) => {
                if let Err(mpsc::SendError(job)) = jobs.send(job) {
                    job();
                }
            }
            None => job(),
        }
        Pending { result }
    }
}

impl<T> Pending<T> {
    /// The piece's result, or `None` if it panicked on the helper thread (the caller then
    /// runs it itself, which raises the panic where it can be seen).
    pub fn wait(self) -> Option<T> {
        receive(&self.result)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pieces_run_on_the_helper_and_come_back_in_order() {
        let data: Vec<u64> = (1..=100).collect();
        let (sums, names) = thread::scope(|scope| {
            let helper = Helper::start(scope);
            let pending: Vec<_> = data
                .chunks(10)
                .map(|chunk| {
                    helper.run(move || {
                        let name = thread::current().name().map(str::to_owned);
                        (chunk.iter().sum::<u64>(), name)
                    })
                })
                .collect();
            pending
                .into_iter()
                .map(|p| p.wait().expect("no panic"))
                .unzip::<_, _, Vec<_>, Vec<_>>()
        });
        assert_eq!(sums[0], 55);
        assert_eq!(sums.iter().sum::<u64>(), 5050);
        assert!(
            names
                .iter()
                .all(|n| n.as_deref() == Some("poms-refit-helper"))
        );
    }
}

//! The cores this process's refits may keep busy, shared by all its experiments.
//!
//! A refit is one thread plus, when a core is spare, a [`Helper`](super::helper::Helper)
//! that busy-waits between pieces. Forty experiments of a sweep refitting at once on a
//! 2-core master made 80 such threads, and profiling found ~45% of the master's CPU
//! spinning in helpers and waiters that had no core of their own while the worker streams
//! starved. So every refit first takes a core from this budget (waiting for one if all
//! are taken) and a helper is started only on a second, spare core when no other refit is
//! waiting. Results never depend on it: a refit is the same pure function with or without
//! a helper, whenever it runs.
//!
//! The budget is process-wide, like a thread pool: it is the machine's cores, not an
//! experiment's setting. [`set_refit_cores`] sizes it (`--refit-threads`); by default it
//! is the cores the OS gives the process.

use std::sync::{Condvar, Mutex, OnceLock};

/// The refits' core budget.
#[derive(Debug)]
pub struct CoreBudget {
    state: Mutex<BudgetState>,
    freed: Condvar,
}

#[derive(Debug)]
struct BudgetState {
    free: usize,
    waiting: usize,
}

/// One core of a [`CoreBudget`], given back when dropped.
#[derive(Debug)]
pub struct Core<'a> {
    budget: &'a CoreBudget,
}

impl CoreBudget {
    /// A budget of `cores` (at least 1).
    pub fn new(cores: usize) -> Self {
        Self {
            state: Mutex::new(BudgetState {
                free: cores.max(1),
                waiting: 0,
            }),
            freed: Condvar::new(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, BudgetState> {
        // The state is two counters updated in one statement each: a panic elsewhere
        // cannot leave it half-written, so a poisoned lock is still consistent.
        self.state
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// A core for a refit's own thread, waiting for one if none is free.
    pub fn take(&self) -> Core<'_> {
        let mut state = self.lock();
        state.waiting += 1;
        while state.free == 0 {
            state = self
                .freed
                .wait(state)
                .unwrap_or_else(|poisoned| poisoned.into_inner());
        }
        state.waiting -= 1;
        state.free -= 1;
        Core { budget: self }
    }

    /// A spare core for a helper: only if one is free and no refit waits for it.
    pub fn take_spare(&self) -> Option<Core<'_>> {
        let mut state = self.lock();
        (state.free > 0 && state.waiting == 0).then(|| {
            state.free -= 1;
            Core { budget: self }
        })
    }

    /// Cores free right now.
    pub fn free(&self) -> usize {
        self.lock().free
    }
}

impl Drop for Core<'_> {
    fn drop(&mut self) {
        self.budget.lock().free += 1;
        self.budget.freed.notify_one();
    }
}

static REFIT_CORES: OnceLock<CoreBudget> = OnceLock::new();

/// Sizes the process's refit budget to `cores`; `false` (and no change) if a refit
/// already used the default one. Call it once, before the first experiment starts.
pub fn set_refit_cores(cores: usize) -> bool {
    REFIT_CORES.set(CoreBudget::new(cores)).is_ok()
}

/// The process's refit budget (the OS's cores for this process unless
/// [`set_refit_cores`] said otherwise).
pub fn refit_cores() -> &'static CoreBudget {
    REFIT_CORES.get_or_init(|| {
        CoreBudget::new(std::thread::available_parallelism().map_or(1, usize::from))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc;
    use std::time::Duration;

    #[test]
    fn a_spare_core_goes_to_a_helper_only_when_no_refit_waits() {
        let budget = CoreBudget::new(2);
        let first = budget.take();
        let helper = budget.take_spare().expect("one core is spare");
        assert!(budget.take_spare().is_none(), "both cores are taken");
        drop(helper);
        assert_eq!(budget.free(), 1);
        drop(first);
        assert_eq!(budget.free(), 2);
    }

    #[test]
    fn a_refit_waits_for_a_core_and_gets_the_one_given_back() {
        let budget = CoreBudget::new(1);
        let held = budget.take();
        let (started, waiting) = mpsc::channel();
        let (done, finished) = mpsc::channel();
        std::thread::scope(|scope| {
            scope.spawn(|| {
                started.send(()).expect("main thread listens");
                let _core = budget.take();
                done.send(()).expect("main thread listens");
            });
            waiting
                .recv_timeout(Duration::from_secs(10))
                .expect("the second refit started");
            // The only core is held: the second refit cannot have it yet.
            assert!(
                finished.recv_timeout(Duration::from_millis(50)).is_err(),
                "the second refit got a core that was not free"
            );
            drop(held);
            finished
                .recv_timeout(Duration::from_secs(10))
                .expect("the freed core went to the waiting refit");
        });
        assert_eq!(budget.free(), 1);
    }
}

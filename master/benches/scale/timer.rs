//! A precise timer for the simulated slots: tokio's timer wheel fires on whole
//! milliseconds, which would add half a millisecond on average to every 2D-Striker
//! rollout (median 0.4 ms). One thread sleeps on a condition variable until the earliest
//! deadline (futex wait, ~0.1 ms late at worst) and fires a oneshot per deadline.

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Instant;

use tokio::sync::oneshot;

struct Pending {
    at: Instant,
    sequence: u64,
    fire: oneshot::Sender<()>,
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        (self.at, self.sequence) == (other.at, other.sequence)
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Pending {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.at, self.sequence).cmp(&(other.at, other.sequence))
    }
}

#[derive(Default)]
struct Queue {
    pending: BinaryHeap<Reverse<Pending>>,
    sequence: u64,
}

/// Deadlines shared by every slot of the child process.
#[derive(Clone)]
pub struct Timer {
    shared: Arc<(Mutex<Queue>, Condvar)>,
}

impl Timer {
    /// Starts the timer thread; it lives as long as the process.
    pub fn start() -> std::io::Result<Self> {
        let timer = Self {
            shared: Arc::new((Mutex::new(Queue::default()), Condvar::new())),
        };
        let shared = Arc::clone(&timer.shared);
        std::thread::Builder::new()
            .name("slot-timer".into())
            .spawn(move || run(&shared))?;
        Ok(timer)
    }

    /// A receiver that fires at `at`.
    pub fn at(&self, at: Instant) -> oneshot::Receiver<()> {
        let (fire, fired) = oneshot::channel();
        let (queue, wake) = &*self.shared;
        let mut queue = queue.lock().unwrap_or_else(|p| p.into_inner());
        queue.sequence += 1;
        let sequence = queue.sequence;
        let earliest = queue.pending.peek().is_none_or(|Reverse(p)| at < p.at);
        queue.pending.push(Reverse(Pending { at, sequence, fire }));
        if earliest {
            wake.notify_one();
        }
        fired
    }
}

fn run(shared: &(Mutex<Queue>, Condvar)) {
    let (queue, wake) = shared;
    let mut queue = queue.lock().unwrap_or_else(|p| p.into_inner());
    loop {
        let now = Instant::now();
        while queue.pending.peek().is_some_and(|Reverse(p)| p.at <= now) {
            if let Some(Reverse(due)) = queue.pending.pop() {
                let _ = due.fire.send(());
            }
        }
        queue = match queue.pending.peek().map(|Reverse(p)| p.at) {
            Some(at) => {
                wake.wait_timeout(queue, at.saturating_duration_since(now))
                    .unwrap_or_else(|p| p.into_inner())
                    .0
            }
            None => wake.wait(queue).unwrap_or_else(|p| p.into_inner()),
        };
    }
}

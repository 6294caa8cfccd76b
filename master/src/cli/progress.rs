//! Progress for people: a bar on a terminal, and stdout lines per loop (its refit, its
//! checkpoint). Without a terminal (under nohup, in a container or a batch job) there is
//! no bar, so a `progress:` line goes to stderr once a minute instead: a `paper` refit can
//! run an hour between two loop lines, and the log should show the run is alive.

use std::io::IsTerminal;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};
use poms_master::archive::{GridArchive, Insertion};
use poms_master::driver::{IterationRecord, Observer, ObserverError};
use poms_master::operators::{Candidate, RefitWatcher};

/// Shows evaluations done, coverage, rate and ETA.
#[derive(Debug)]
pub struct Progress {
    bar: ProgressBar,
    total: u64,
    /// When the bar is not drawn: when the next `progress:` line is due.
    plain: Option<Arc<Heartbeat>>,
}

/// How often a run without a terminal says where it is.
const PLAIN_EVERY: Duration = Duration::from_secs(60);

/// Lets one line through per interval, shared by the iterations and the refit's epochs.
#[derive(Debug)]
struct Heartbeat {
    every: Duration,
    last: Mutex<Instant>,
}

impl Heartbeat {
    fn new(every: Duration, now: Instant) -> Self {
        Self {
            every,
            last: Mutex::new(now),
        }
    }

    /// Whether a line is due at `now`; if so the next one is an interval away.
    fn due(&self, now: Instant) -> bool {
        let Ok(mut last) = self.last.lock() else {
            return false;
        };
        if now.saturating_duration_since(*last) < self.every {
            return false;
        }
        *last = now;
        true
    }
}

impl Progress {
    /// A bar for a run of `total` evaluations, drawn on stderr when it is a terminal.
    pub fn new(total: u64) -> Self {
        Self::starting_at(total, 0)
    }

    /// [`Progress::new`] for a run resumed with `done` evaluations already behind it.
    pub fn starting_at(total: u64, done: u64) -> Self {
        let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
        let style = ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {human_pos}/{human_len} evals · {msg} · {rate} · ETA {eta}",
        )
        .map(|style| {
            // Whole evaluations per second (`{per_sec}` prints four decimals).
            style.with_key("rate", |state: &ProgressState, w: &mut dyn std::fmt::Write| {
                let _ = write!(w, "{:.0} evals/s", state.per_sec());
            })
        })
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
        bar.set_style(style);
        bar.set_position(done);
        let plain = (!std::io::stderr().is_terminal())
            .then(|| Arc::new(Heartbeat::new(PLAIN_EVERY, Instant::now())));
        Self { bar, total, plain }
    }

    /// A watcher that shows a refit's epochs on the bar, so that a long refit (minutes at
    /// the paper's schedule) does not look like a hang; the next iteration puts the
    /// coverage back.
    pub fn refit_watcher(&self) -> RefitWatcher {
        let bar = self.bar.clone();
        let plain = self.plain.clone();
        RefitWatcher::new(move |p| {
            bar.set_message(p.to_string());
            if plain.as_ref().is_some_and(|h| h.due(Instant::now())) {
                eprintln!("progress: {p}");
            }
            std::ops::ControlFlow::Continue(())
        })
    }

    /// Clears the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl Observer for Progress {
    fn checkpointed(&mut self, record: &IterationRecord) -> Result<(), ObserverError> {
        // One stdout line per loop: where a `run --resume` would pick up (and a readiness
        // line for tests that interrupt runs).
        self.bar.suspend(|| {
            println!(
                "checkpoint: loop {} done at {} evaluations, coverage {:.2}%",
                record.loop_index,
                record.evaluations,
                100.0 * record.coverage
            );
        });
        Ok(())
    }

    fn iteration(
        &mut self,
        record: &IterationRecord,
        _: &[Candidate],
        _: &[Insertion],
        _: &GridArchive,
    ) -> Result<(), ObserverError> {
        if let Some(refit) = &record.refit {
            // A refit can take most of a run's time: say what each one cost.
            let (seconds, rows) = refit
                .detail
                .as_ref()
                .map_or((0.0, 0), |d| (d.seconds, d.rows));
            let what = if refit.epochs == 0 {
                "fitted".to_owned()
            } else {
                format!("{} epochs", refit.epochs)
            };
            self.bar.suspend(|| {
                println!(
                    "refit for loop {} on {rows} policies: {what} in {seconds:.1} s, test loss {:.2}",
                    record.loop_index, refit.test_loss
                );
            });
        }
        let state = format!(
            "coverage {:.2}% ({} cells) · loop {}",
            100.0 * record.coverage,
            record.filled,
            record.loop_index
        );
        if self.plain.as_ref().is_some_and(|h| h.due(Instant::now())) {
            eprintln!(
                "progress: {}/{} evaluations · {state}",
                record.evaluations, self.total
            );
        }
        self.bar.set_position(record.evaluations);
        self.bar.set_message(state);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plain_line_is_due_once_per_interval() {
        let start = Instant::now();
        let heartbeat = Heartbeat::new(Duration::from_secs(60), start);
        assert!(!heartbeat.due(start));
        assert!(!heartbeat.due(start + Duration::from_secs(59)));
        assert!(heartbeat.due(start + Duration::from_secs(60)));
        // The next one counts from the line just let through.
        assert!(!heartbeat.due(start + Duration::from_secs(100)));
        assert!(heartbeat.due(start + Duration::from_secs(121)));
        // A clock read taken before the last line is never due.
        assert!(!heartbeat.due(start));
    }
}

//! Progress for people: a bar on a terminal, and stdout lines per loop (its refit, its
//! checkpoint).

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};
use poms_master::archive::{GridArchive, Insertion};
use poms_master::driver::{IterationRecord, Observer, ObserverError};
use poms_master::operators::{Candidate, RefitWatcher};

/// Shows evaluations done, coverage, rate and ETA.
#[derive(Debug)]
pub struct Progress {
    bar: ProgressBar,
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
        Self { bar }
    }

    /// A watcher that shows a refit's epochs on the bar, so that a long refit (minutes at
    /// the paper's schedule) does not look like a hang; the next iteration puts the
    /// coverage back.
    pub fn refit_watcher(&self) -> RefitWatcher {
        let bar = self.bar.clone();
        RefitWatcher::new(move |p| {
            bar.set_message(p.to_string());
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
        self.bar.set_position(record.evaluations);
        self.bar.set_message(format!(
            "coverage {:.2}% ({} cells) · loop {}",
            100.0 * record.coverage,
            record.filled,
            record.loop_index
        ));
        Ok(())
    }
}

//! Progress for people: a bar on a terminal, a log line per loop otherwise.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use poms_master::archive::{GridArchive, Insertion};
use poms_master::driver::{IterationRecord, Observer, ObserverError};
use poms_master::operators::Candidate;

/// Shows evaluations done, coverage, rate and ETA.
#[derive(Debug)]
pub struct Progress {
    bar: ProgressBar,
    last_loop: u64,
}

impl Progress {
    /// A bar for a run of `total` evaluations, drawn on stderr when it is a terminal.
    pub fn new(total: u64) -> Self {
        let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
        let style = ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {human_pos}/{human_len} evals · {msg} · {per_sec} · ETA {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
        bar.set_style(style);
        Self { bar, last_loop: 0 }
    }

    /// Clears the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl Observer for Progress {
    fn iteration(
        &mut self,
        record: &IterationRecord,
        _: &[Candidate],
        _: &[Insertion],
        archive: &GridArchive,
    ) -> Result<(), ObserverError> {
        self.bar.set_position(record.evaluations);
        self.bar.set_message(format!(
            "coverage {:.2}% ({} cells) · loop {}",
            100.0 * record.coverage,
            record.filled,
            record.loop_index
        ));
        if record.loop_index != self.last_loop && self.bar.is_hidden() {
            tracing::info!(
                evaluations = record.evaluations,
                coverage = record.coverage,
                filled = archive.filled_count(),
                "loop {} done",
                self.last_loop
            );
        }
        self.last_loop = record.loop_index;
        Ok(())
    }
}

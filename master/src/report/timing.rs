//! A run's wall-clock figures, from its `log.mcap`: how long it ran and how much of that
//! went to refits. The plain result files hold no times (they are a pure function of the
//! spec); the log does: each iteration's `elapsed_seconds` (active time: a resumed run
//! carries the count on from its checkpoint, so time spent stopped, and work lost to the
//! interruption, is not counted; a refit's training kept in its snapshot is) and each
//! refit's `seconds`.

use std::path::Path;

use super::ReportError;
use crate::log::{LOG_FILE, LogMessage, stream_log_file};

/// What a run's log says about its time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunTiming {
    /// Active wall-clock seconds at the last logged iteration.
    pub wall_seconds: f64,
    /// Seconds of the refits whose time was logged.
    pub refit_seconds: f64,
    /// Refits logged.
    pub refits: usize,
    /// Of which with a logged time (logs of builds before refit times have none).
    pub timed_refits: usize,
    /// Training epochs over all refits.
    pub epochs: u64,
    /// Policies the last refit trained on (0 when not logged): what its cost grew with.
    pub last_rows: u64,
    /// Whether the log ended early (damaged or cut short): figures up to that point.
    pub partial: bool,
}

impl RunTiming {
    /// The share of the wall time spent in refits, when there were refits and every one
    /// was timed.
    pub fn refit_share(&self) -> Option<f64> {
        (self.refits > 0 && self.timed_refits == self.refits && self.wall_seconds > 0.0)
            .then(|| self.refit_seconds / self.wall_seconds)
    }
}

/// `seconds` in the unit that reads best: `42.0 s`, `12.5 min`, `3.20 h`.
pub fn duration(seconds: f64) -> String {
    if seconds < 60.0 {
        format!("{seconds:.1} s")
    } else if seconds < 3600.0 {
        format!("{:.1} min", seconds / 60.0)
    } else {
        format!("{:.2} h", seconds / 3600.0)
    }
}

/// The timing of the run in `dir`, `None` when it has no log.
pub fn read_timing(dir: &Path) -> Result<Option<RunTiming>, ReportError> {
    let path = dir.join(LOG_FILE);
    if !path.is_file() {
        return Ok(None);
    }
    let mut timing = RunTiming::default();
    let end = stream_log_file(&path, |message| {
        match message {
            LogMessage::Iteration(metrics) => timing.wall_seconds = metrics.elapsed_seconds,
            LogMessage::Refit(refit) => {
                timing.refits += 1;
                timing.epochs += refit.epochs;
                timing.last_rows = refit.rows;
                if refit.seconds > 0.0 && refit.seconds.is_finite() {
                    timing.timed_refits += 1;
                    timing.refit_seconds += refit.seconds;
                }
            }
            _ => {}
        }
        Ok::<(), crate::log::LogError>(())
    })
    .map_err(|e| ReportError::Format {
        path: path.clone(),
        problem: e.to_string(),
    })?;
    timing.partial = end.damage.is_some();
    Ok(Some(timing))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Algo, ExperimentSpec};
    use crate::driver::Experiment;
    use crate::evaluator::LocalPool;

    #[test]
    fn durations_read_in_seconds_minutes_or_hours() {
        assert_eq!(duration(6.71), "6.7 s");
        assert_eq!(duration(754.0), "12.6 min");
        assert_eq!(duration(7560.0), "2.10 h");
    }

    #[test]
    fn a_run_s_log_gives_its_wall_time_and_every_refit_s_time_and_epochs() {
        let dir = tempfile::tempdir().expect("temp dir");
        assert_eq!(read_timing(dir.path()).expect("no log is no error"), None);
        let spec = ExperimentSpec::tiny(Algo::Poms, 400, 1, 2);
        crate::results::prepare_dir(dir.path(), false).expect("prepared");
        let mut experiment = Experiment::new(spec).expect("valid");
        crate::results::run_into(&mut experiment, &mut LocalPool::new(2), dir.path(), &mut ())
            .expect("runs");
        let timing = read_timing(dir.path()).expect("reads").expect("has a log");
        // 100 initial, then loops of 2 × 50: three refits, their epochs as coverage.csv has them.
        let coverage = std::fs::read_to_string(dir.path().join("coverage.csv")).expect("csv");
        let epochs: u64 = coverage
            .lines()
            .skip(1)
            .filter_map(|line| line.rsplit(',').next()?.parse::<u64>().ok())
            .sum();
        assert_eq!(
            (timing.refits, timing.timed_refits, timing.epochs),
            (3, 3, epochs)
        );
        assert!(!timing.partial);
        let final_filled: u64 = coverage
            .lines()
            .last()
            .and_then(|line| line.split(',').nth(3)?.parse().ok())
            .expect("filled");
        assert!(
            (1..=final_filled).contains(&timing.last_rows),
            "{}",
            timing.last_rows
        );
        // The refits happen while the log is open: part of the wall time.
        let share = timing.refit_share().expect("every refit timed");
        assert!(share > 0.0 && share <= 1.0, "{share}");
    }
}

//! A run's wall-clock figures: how long it ran and how much of that went to refits.
//!
//! The plain result files hold no times (they are a pure function of the spec); the log
//! does: each iteration's `elapsed_seconds` (active time: a resumed run carries the count
//! on from its checkpoint, so time spent stopped, and work lost to the interruption, is not
//! counted; a refit's training kept in its snapshot is) and each refit's `seconds` and
//! training rows. A run folder kept without its log (the log is by far its largest file)
//! can keep its times in a `timing.csv` instead, the file `report` writes ([`TIMING_FILE`],
//! one line per refit and one for the run); `report` reads it when there is no log.

use std::fmt::Write as _;
use std::path::Path;

use super::ReportError;
use crate::log::{LOG_FILE, LogMessage, stream_log_file};

/// The times of runs as `report` writes them, and as a run folder without its log keeps
/// them.
pub const TIMING_FILE: &str = "timing.csv";

/// Header of [`TIMING_FILE`]: `what` is `refit` (one line per refit, its loop, training
/// rows, epochs and seconds) or `run` (the run's active wall seconds, the other columns
/// empty). Seconds are written to the microsecond; 0 = not logged.
pub const TIMING_HEADER: &str = "env,algo,seed,what,loop,rows,epochs,seconds";

/// One refit's cost.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RefitTime {
    /// The loop it opened.
    pub loop_index: u64,
    /// Policies in its training set (0 when not logged): what its cost grows with.
    pub rows: u64,
    /// Epochs it trained.
    pub epochs: u64,
    /// Wall-clock seconds it took (0 when not logged).
    pub seconds: f64,
}

impl RefitTime {
    /// Whether its time was logged.
    pub fn is_timed(&self) -> bool {
        self.seconds > 0.0 && self.seconds.is_finite()
    }
}

/// What a run's log says about its time.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RunTiming {
    /// Active wall-clock seconds at the last logged iteration.
    pub wall_seconds: f64,
    /// Every refit, in order.
    pub refits: Vec<RefitTime>,
    /// Whether the log ended early (damaged or cut short): figures up to that point.
    pub partial: bool,
}

impl RunTiming {
    /// Training epochs over all refits.
    pub fn epochs(&self) -> u64 {
        self.refits.iter().map(|r| r.epochs).sum()
    }

    /// Seconds of the refits whose time was logged.
    pub fn refit_seconds(&self) -> f64 {
        self.refits
            .iter()
            .filter(|r| r.is_timed())
            .map(|r| r.seconds)
            .sum()
    }

    /// Policies the last refit trained on (0 when not logged).
    pub fn last_rows(&self) -> u64 {
        self.refits.last().map_or(0, |r| r.rows)
    }

    /// The share of the wall time spent in refits, when there were refits and every one
    /// was timed (logs of builds before refit times have none).
    pub fn refit_share(&self) -> Option<f64> {
        (!self.refits.is_empty()
            && self.refits.iter().all(RefitTime::is_timed)
            && self.wall_seconds > 0.0)
            .then(|| self.refit_seconds() / self.wall_seconds)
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

/// Who a run is, as [`TIMING_FILE`] names it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunKey<'a> {
    /// `env` of the spec.
    pub env: &'a str,
    /// `algo` of the spec.
    pub algo: &'a str,
    /// `seed` of the spec.
    pub seed: u64,
}

/// The timing of the run in `dir`: from its log, else from a kept [`TIMING_FILE`] (its
/// lines for `key`); `None` when it has neither.
pub fn read_timing(dir: &Path, key: RunKey<'_>) -> Result<Option<RunTiming>, ReportError> {
    let log = dir.join(LOG_FILE);
    if log.is_file() {
        return read_log_timing(&log).map(Some);
    }
    let kept = dir.join(TIMING_FILE);
    if kept.is_file() {
        let text = std::fs::read_to_string(&kept).map_err(|e| ReportError::io(&kept, e))?;
        return parse_timing(&text, key).map_err(|problem| ReportError::Format {
            path: kept,
            problem,
        });
    }
    Ok(None)
}

fn read_log_timing(path: &Path) -> Result<RunTiming, ReportError> {
    let mut timing = RunTiming::default();
    let end = stream_log_file(path, |message| {
        match message {
            LogMessage::Iteration(metrics) => timing.wall_seconds = metrics.elapsed_seconds,
            LogMessage::Refit(refit) => timing.refits.push(RefitTime {
                loop_index: refit.r#loop,
                rows: refit.rows,
                epochs: refit.epochs,
                seconds: refit.seconds,
            }),
            _ => {}
        }
        Ok::<(), crate::log::LogError>(())
    })
    .map_err(|e| ReportError::Format {
        path: path.to_path_buf(),
        problem: e.to_string(),
    })?;
    timing.partial = end.damage.is_some();
    Ok(timing)
}

/// Appends `timing`'s lines for `key` to a [`TIMING_FILE`] text (header not included).
pub fn write_timing_lines(out: &mut String, key: RunKey<'_>, timing: &RunTiming) {
    let (env, algo, seed) = (csv_field(key.env), csv_field(key.algo), key.seed);
    for r in &timing.refits {
        let _ = writeln!(
            out,
            "{env},{algo},{seed},refit,{},{},{},{:.6}",
            r.loop_index, r.rows, r.epochs, r.seconds
        );
    }
    let _ = writeln!(out, "{env},{algo},{seed},run,,,,{:.6}", timing.wall_seconds);
}

/// The lines of a [`TIMING_FILE`] text for `key`; `None` when it has no `run` line for it.
fn parse_timing(text: &str, key: RunKey<'_>) -> Result<Option<RunTiming>, String> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, header)) if header.trim() == TIMING_HEADER => {}
        _ => return Err(format!("the first line is not `{TIMING_HEADER}`")),
    }
    let mut timing = RunTiming::default();
    let mut has_run_line = false;
    for (index, line) in lines {
        let at = |problem: String| format!("line {}: {problem}", index + 1);
        let fields = split_csv_line(line.trim()).map_err(at)?;
        let [env, algo, seed, what, loop_index, rows, epochs, seconds] =
            fields.iter().map(String::as_str).collect::<Vec<_>>()[..]
        else {
            return Err(at(format!(
                "{} fields, expected 8 ({TIMING_HEADER})",
                fields.len()
            )));
        };
        let seed: u64 = seed
            .parse()
            .map_err(|_| at(format!("seed `{seed}` is not a whole number")))?;
        if (env, algo, seed) != (key.env, key.algo, key.seed) {
            continue;
        }
        let seconds = parse_seconds(seconds).map_err(at)?;
        match what {
            "refit" => {
                let whole = |name: &str, value: &str| {
                    value
                        .parse::<u64>()
                        .map_err(|_| at(format!("{name} `{value}` is not a whole number")))
                };
                timing.refits.push(RefitTime {
                    loop_index: whole("loop", loop_index)?,
                    rows: whole("rows", rows)?,
                    epochs: whole("epochs", epochs)?,
                    seconds,
                });
            }
            "run" => {
                timing.wall_seconds = seconds;
                has_run_line = true;
            }
            other => return Err(at(format!("what `{other}` is neither refit nor run"))),
        }
    }
    Ok(has_run_line.then_some(timing))
}

/// `value` as a CSV field: quoted when it holds a comma or a quote (labels of spec variants
/// such as `poms [authors, at-insertion]` do).
fn csv_field(value: &str) -> std::borrow::Cow<'_, str> {
    if value.contains([',', '"']) {
        format!("\"{}\"", value.replace('"', "\"\"")).into()
    } else {
        value.into()
    }
}

/// The fields of one CSV line as [`csv_field`] writes them.
fn split_csv_line(line: &str) -> Result<Vec<String>, String> {
    let mut fields = Vec::new();
    let mut chars = line.chars().peekable();
    loop {
        let mut field = String::new();
        if chars.peek() == Some(&'"') {
            chars.next();
            loop {
                match chars.next() {
                    Some('"') if chars.peek() == Some(&'"') => {
                        chars.next();
                        field.push('"');
                    }
                    Some('"') => break,
                    Some(c) => field.push(c),
                    None => return Err("a quoted field is not closed".into()),
                }
            }
            if !matches!(chars.peek(), None | Some(',')) {
                return Err("text after a quoted field's closing quote".into());
            }
        } else {
            while let Some(&c) = chars.peek() {
                if c == ',' {
                    break;
                }
                field.push(c);
                chars.next();
            }
        }
        fields.push(field);
        if chars.next().is_none() {
            return Ok(fields);
        }
    }
}

fn parse_seconds(value: &str) -> Result<f64, String> {
    match value.parse::<f64>() {
        Ok(s) if s.is_finite() && s >= 0.0 => Ok(s),
        _ => Err(format!(
            "seconds `{value}` is not a finite number of at least 0"
        )),
    }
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

    const KEY: RunKey<'static> = RunKey {
        env: "striker2d",
        algo: "poms",
        seed: 1,
    };

    #[test]
    fn a_run_s_log_gives_its_wall_time_and_every_refit_s_time_and_epochs() {
        let dir = tempfile::tempdir().expect("temp dir");
        assert_eq!(
            read_timing(dir.path(), KEY).expect("no log is no error"),
            None
        );
        let spec = ExperimentSpec::tiny(Algo::Poms, 400, 1, 2);
        crate::results::prepare_dir(dir.path(), false).expect("prepared");
        let mut experiment = Experiment::new(spec).expect("valid");
        crate::results::run_into(&mut experiment, &mut LocalPool::new(2), dir.path(), &mut ())
            .expect("runs");
        let timing = read_timing(dir.path(), KEY)
            .expect("reads")
            .expect("has a log");
        // 100 initial, then loops of 2 × 50: three refits, their epochs as coverage.csv has them.
        let coverage = std::fs::read_to_string(dir.path().join("coverage.csv")).expect("csv");
        let epochs: Vec<u64> = coverage
            .lines()
            .skip(1)
            .filter_map(|line| line.rsplit(',').next()?.parse::<u64>().ok())
            .collect();
        let logged: Vec<u64> = timing.refits.iter().map(|r| r.epochs).collect();
        assert_eq!(logged, epochs);
        let loops: Vec<u64> = timing.refits.iter().map(|r| r.loop_index).collect();
        assert_eq!(loops, vec![1, 2, 3]);
        assert!(timing.refits.iter().all(RefitTime::is_timed));
        assert!(!timing.partial);
        let final_filled: u64 = coverage
            .lines()
            .last()
            .and_then(|line| line.split(',').nth(3)?.parse().ok())
            .expect("filled");
        assert!(
            (1..=final_filled).contains(&timing.last_rows()),
            "{}",
            timing.last_rows()
        );
        // The refits happen while the log is open: part of the wall time.
        let share = timing.refit_share().expect("every refit timed");
        assert!(share > 0.0 && share <= 1.0, "{share}");

        // Kept without its log, the run's timing.csv gives the same figures back.
        let mut text = format!("{TIMING_HEADER}\n");
        write_timing_lines(&mut text, KEY, &timing);
        std::fs::remove_file(dir.path().join(LOG_FILE)).expect("log removed");
        std::fs::write(dir.path().join(TIMING_FILE), &text).expect("kept");
        let kept = read_timing(dir.path(), KEY).expect("reads").expect("kept");
        assert_eq!(kept.refits.len(), timing.refits.len());
        for (a, b) in kept.refits.iter().zip(&timing.refits) {
            assert_eq!(
                (a.loop_index, a.rows, a.epochs),
                (b.loop_index, b.rows, b.epochs)
            );
            // Written to the microsecond: what comes back is the rounded figure, exactly
            // (a tolerance of half a microsecond fails on float rounding at the boundary).
            assert_eq!(a.seconds, to_the_microsecond(b.seconds), "{a:?} {b:?}");
        }
        assert_eq!(kept.wall_seconds, to_the_microsecond(timing.wall_seconds));
    }

    fn to_the_microsecond(seconds: f64) -> f64 {
        format!("{seconds:.6}").parse().expect("a number")
    }

    #[test]
    fn a_kept_timing_file_gives_only_its_run_s_lines() {
        let text = format!(
            "{TIMING_HEADER}\n\
             striker2d,poms,1,refit,1,152,473,1.25\n\
             striker2d,poms,2,refit,1,160,20,0.5\n\
             striker2d,poms,1,refit,2,1318,11532,2209\n\
             striker2d,poms,1,run,,,,4000.5\n"
        );
        let timing = parse_timing(&text, KEY)
            .expect("valid")
            .expect("has run line");
        assert_eq!(timing.wall_seconds, 4000.5);
        assert_eq!(
            timing.refits,
            vec![
                RefitTime {
                    loop_index: 1,
                    rows: 152,
                    epochs: 473,
                    seconds: 1.25
                },
                RefitTime {
                    loop_index: 2,
                    rows: 1318,
                    epochs: 11532,
                    seconds: 2209.0
                },
            ]
        );
        assert_eq!(timing.epochs(), 12005);
        assert_eq!(timing.last_rows(), 1318);
        let other = RunKey { seed: 3, ..KEY };
        assert_eq!(parse_timing(&text, other).expect("valid"), None);
    }

    #[test]
    fn a_variant_s_label_with_commas_is_quoted_and_read_back() {
        let key = RunKey {
            algo: "poms [authors, at-insertion]",
            ..KEY
        };
        let timing = RunTiming {
            wall_seconds: 12.5,
            refits: vec![RefitTime {
                loop_index: 1,
                rows: 9,
                epochs: 30,
                seconds: 0.25,
            }],
            partial: false,
        };
        let mut text = format!("{TIMING_HEADER}\n");
        write_timing_lines(&mut text, key, &timing);
        assert!(text.contains("striker2d,\"poms [authors, at-insertion]\",1,refit,1,9,30,0.25"));
        assert_eq!(parse_timing(&text, key).expect("valid"), Some(timing));
        assert_eq!(parse_timing(&text, KEY).expect("valid"), None);
        assert!(split_csv_line("a,\"b,c").is_err());
        assert!(split_csv_line("a,\"b\"c,d").is_err());
        assert_eq!(
            split_csv_line("\"say \"\"hi\"\"\",,x").expect("valid"),
            vec!["say \"hi\"", "", "x"]
        );
    }

    #[test]
    fn a_damaged_timing_file_is_refused_with_the_line_and_field() {
        let cases = [
            ("loop,rows\n", "first line"),
            (
                &*format!("{TIMING_HEADER}\nstriker2d,poms,1,refit,1,2\n"),
                "line 2: 6 fields",
            ),
            (
                &*format!("{TIMING_HEADER}\nstriker2d,poms,x,run,,,,1\n"),
                "line 2: seed `x`",
            ),
            (
                &*format!("{TIMING_HEADER}\nstriker2d,poms,1,refit,1,-4,3,1\n"),
                "rows `-4`",
            ),
            (
                &*format!("{TIMING_HEADER}\nstriker2d,poms,1,run,,,,NaN\n"),
                "seconds `NaN`",
            ),
            (
                &*format!("{TIMING_HEADER}\nstriker2d,poms,1,walk,,,,1\n"),
                "what `walk`",
            ),
        ];
        for (text, wanted) in cases {
            let problem = parse_timing(text, KEY).expect_err(text);
            assert!(problem.contains(wanted), "{problem} lacks {wanted}");
        }
    }
}

//! Plain files beside every run: `coverage.csv`, the archive export and the spec.
//!
//! Files in a results folder:
//! - `spec.toml`: the [`crate::config::ExperimentSpec`] that produced the run.
//! - `coverage.csv`: one row per iteration (see [`CoverageCsv`] for the columns).
//! - `archive.csv` + `archive_params.f32`: the final archive (see [`write_archive`]).
//! - `log.mcap`: the experiment log, every evaluation and inserted policy (see
//!   [`crate::log`]); `poms-master replay` rebuilds the files above from it.

mod archive_export;
mod coverage_csv;

pub use archive_export::{ArchiveFiles, read_archive, write_archive};
pub use coverage_csv::CoverageCsv;

//! `poms-master keep RUN --out DEST`: a run folder's results and times without its log,
//! small enough to commit, from which `report` makes the same tables (see
//! [`poms_master::report::keep`]); a folder of runs (a sweep's) is kept run by run at the
//! same relative paths.

use std::path::PathBuf;

use anyhow::{Context as _, bail};
use clap::Args;
use poms_master::report::keep::{KeepOptions, Kept, keep_tree};
use poms_master::report::timing::duration;

/// Flags of `keep`.
#[derive(Debug, Args)]
pub struct KeepArgs {
    /// The run's results folder (with its spec.toml, coverage.csv and, for its times,
    /// log.mcap or a kept timing.csv), or a folder of runs (searched recursively, as
    /// `report` does).
    run: PathBuf,
    /// Where the kept copy goes (created when missing); for a folder of runs, each run at
    /// its path relative to it.
    #[arg(long)]
    out: PathBuf,
    /// Also copy archive_params.f32 (the elites' parameters: archive size × policy size).
    #[arg(long)]
    with_params: bool,
    /// Replace the files of a copy kept there before.
    #[arg(long)]
    overwrite: bool,
}

pub fn keep(args: KeepArgs) -> anyhow::Result<()> {
    let options = KeepOptions {
        with_params: args.with_params,
        overwrite: args.overwrite,
    };
    let kept = keep_tree(&args.run, &args.out, options)
        .with_context(|| format!("nothing kept from {}", args.run.display()))?;
    let mut refused = 0;
    for one in &kept {
        match &one.outcome {
            Ok(files) => println!(
                "kept {} in {}: {}",
                one.run.display(),
                one.dest.display(),
                describe(files)
            ),
            Err(error) => {
                refused += 1;
                eprintln!("error: {} not kept: {error}", one.run.display());
            }
        }
    }
    if refused > 0 {
        bail!("{refused} of {} runs not kept (the others are)", kept.len());
    }
    Ok(())
}

/// The files written, their size and the run's times, for the summary line.
fn describe(kept: &Kept) -> String {
    let names: Vec<String> = kept
        .files
        .iter()
        .filter_map(|f| Some(f.file_name()?.to_string_lossy().into_owned()))
        .collect();
    let times = match &kept.timing {
        Some(timing) => format!(
            "; times: {} active, {} refits{}",
            duration(timing.wall_seconds),
            timing.refits.len(),
            if timing.partial {
                " (its log ends early: up to that point)"
            } else {
                ""
            }
        ),
        None => "; no times (neither a log nor a timing.csv)".into(),
    };
    format!(
        "{} ({:.1} KB){times}",
        names.join(", "),
        kept.bytes as f64 / 1024.0
    )
}

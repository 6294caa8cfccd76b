//! `poms-master keep RUN --out DEST`: a run folder's results and times without its log,
//! small enough to commit, from which `report` makes the same tables (see
//! [`poms_master::report::keep`]).

use std::path::PathBuf;

use anyhow::Context as _;
use clap::Args;
use poms_master::report::keep::{KeepOptions, keep_run};
use poms_master::report::timing::duration;

/// Flags of `keep`.
#[derive(Debug, Args)]
pub struct KeepArgs {
    /// The run's results folder (with its spec.toml, coverage.csv and, for its times,
    /// log.mcap or a kept timing.csv).
    run: PathBuf,
    /// Where the kept copy goes (created when missing).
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
    let kept = keep_run(&args.run, &args.out, options)
        .with_context(|| format!("{} not kept in {}", args.run.display(), args.out.display()))?;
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
    println!(
        "kept {} in {}: {} ({:.1} KB){times}",
        args.run.display(),
        args.out.display(),
        names.join(", "),
        kept.bytes as f64 / 1024.0
    );
    Ok(())
}

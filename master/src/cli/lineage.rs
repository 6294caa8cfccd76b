//! `poms-master lineage`: where a run's parameter-space children come from, loop by loop,
//! how each refit scores the archive it trained on, and how large the children the archive
//! took in are against their parents.

use std::path::PathBuf;

use anyhow::Context as _;
use clap::Args;

/// Flags of `lineage`.
#[derive(Debug, Args)]
pub struct LineageArgs {
    /// The run's log (`log.mcap` in its results folder).
    log: PathBuf,
    /// Also write the tables (markdown) to this file.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn lineage(args: LineageArgs) -> anyhow::Result<()> {
    let lineage = poms_master::log::lineage(&args.log)
        .with_context(|| format!("tallying the log {}", args.log.display()))?;
    let table = lineage.to_string();
    print!("{table}");
    if let Some(out) = &args.out {
        std::fs::write(out, &table).with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(())
}

//! `poms-master report DIR...`: figures and a Markdown table from many run folders (see
//! [`poms_master::report`] for what is written).

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use poms_master::report::at_budgets::MAX_AT;
use poms_master::report::{ReportOptions, build_report};

/// Flags of `report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Folders to search (recursively) for run folders, i.e. folders with a spec.toml.
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    /// Where the figures and report.md go.
    #[arg(long, default_value = "report")]
    out: PathBuf,
    /// Heatmap axes by name, `X,Y` (e.g. puck_x,puck_y); default: each env's last two axes.
    #[arg(long)]
    heatmap_axes: Option<String>,
    /// Numbers of evaluations to also tabulate coverage at, `N,N,...` (e.g.
    /// 50000,100000,200000): runs of other budgets, or still running, compared where all got.
    #[arg(long, value_delimiter = ',')]
    at: Vec<u64>,
}

pub fn report(args: ReportArgs) -> anyhow::Result<()> {
    let heatmap_axes = match &args.heatmap_axes {
        None => None,
        Some(text) => match text.split_once(',') {
            Some((x, y)) if !x.trim().is_empty() && !y.trim().is_empty() => {
                Some((x.trim().to_owned(), y.trim().to_owned()))
            }
            _ => bail!("--heatmap-axes takes two axis names, `X,Y` (got `{text}`)"),
        },
    };
    let mut at = args.at.clone();
    at.sort_unstable();
    at.dedup();
    if at.first() == Some(&0) {
        bail!("--at takes numbers of evaluations of at least 1 (got 0)");
    }
    if at.len() > MAX_AT {
        bail!(
            "--at takes at most {MAX_AT} numbers of evaluations (got {})",
            at.len()
        );
    }
    let options = ReportOptions { heatmap_axes, at };
    let summary = build_report(&args.dirs, &args.out, &options)
        .with_context(|| format!("no report written to {}", args.out.display()))?;
    for note in &summary.notes {
        eprintln!("note: {note}");
    }
    println!(
        "report of {} written to {} ({} files, see {})",
        super::runs(summary.runs),
        args.out.display(),
        summary.files.len(),
        args.out.join("report.md").display()
    );
    Ok(())
}

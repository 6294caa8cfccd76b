//! `poms-master replay`: rebuild a run's results from its MCAP log and check them.

use std::path::PathBuf;

use clap::Args;
use poms_master::log::{ReplayOptions, replay as replay_log};

/// Flags of `replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The run's log (`log.mcap` in its results folder).
    log: PathBuf,
    /// Folder for the rebuilt files [default: replay/ beside the log].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Re-run this many logged elites (spread over the filled cells) and check that each
    /// lands in its logged cell with a bit-identical descriptor.
    #[arg(long, default_value_t = 0)]
    verify_cells: usize,
    /// Re-run the elite of this cell too (repeatable).
    #[arg(long = "cell")]
    cells: Vec<usize>,
    /// Also draw each --cell elite's rollout, from the rebuilt archive, as
    /// OUT/render-cell-CELL.png (as `poms-master render` does).
    #[arg(long, requires = "cells")]
    render: bool,
    /// Also write each --cell elite's rollout, from the rebuilt archive, as a Foxglove 3D
    /// scene OUT/scene-cell-CELL.mcap (as `poms-master render --scene` does).
    #[arg(long, requires = "cells")]
    scene: bool,
    /// Threads for re-running elites (0 = one per core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

pub fn replay(args: ReplayArgs) -> anyhow::Result<()> {
    let options = ReplayOptions {
        out: args.out,
        verify_cells: args.verify_cells,
        cells: args.cells.clone(),
        threads: args.threads,
    };
    let report = replay_log(&args.log, &options)?;
    println!("{report}");
    if args.render || args.scene {
        for cell in &args.cells {
            let outputs = super::render::Outputs {
                picture: args
                    .render
                    .then(|| (report.out.join(format!("render-cell-{cell}.png")), None)),
                scene: args
                    .scene
                    .then(|| report.out.join(format!("scene-cell-{cell}.mcap"))),
            };
            super::render::render_elite(&report.out, *cell, &outputs)?;
        }
    }
    if report.passed() {
        Ok(())
    } else {
        anyhow::bail!("replay does not reproduce the run (see above)")
    }
}

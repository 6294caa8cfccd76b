//! `poms-master sweep --status`: where each run of a grid stands and what a sweep would do
//! with it, read from the folders without writing to them, so a grid that runs for days
//! (or on several machines sharing a folder) can be checked at any time.

use std::path::Path;

use poms_master::report::runs::read_coverage;

use super::sweep::{Decision, SweepArgs, decide, read_folder_spec};

/// Prints one line per run of `args`'s grid under `out`, then a count of each kind.
pub fn print_status(args: &SweepArgs, out: &Path) -> anyhow::Result<()> {
    let runs = args.runs_in(out)?;
    let total = runs.len();
    let mut counts = [0usize; 5];
    for (index, (spec, dir)) in runs.iter().enumerate() {
        let decision = decide(dir, spec);
        let kind = match &decision {
            Decision::Skip { .. } => 0,
            Decision::Busy => 1,
            Decision::Resume { .. } | Decision::CarryOn { .. } | Decision::Rerun { .. } => 2,
            Decision::Run => 3,
            Decision::Refuse(_) => 4,
        };
        counts[kind] += 1;
        println!(
            "[{}/{total}] {}: {}",
            index + 1,
            dir.display(),
            describe(&decision, dir, spec.evals)
        );
    }
    let [complete, busy, partial, missing, refused] = counts;
    println!(
        "status: {} in {}: {complete} complete, {busy} running elsewhere, {partial} to resume, carry on or re-run, {missing} not started, {refused} that stop a sweep",
        super::runs(total),
        out.display()
    );
    Ok(())
}

/// One run's line: its state, how far it got, and what a sweep does with it (to a budget
/// of `budget`).
fn describe(decision: &Decision, dir: &Path, budget: u64) -> String {
    // How far the folder's own run got, against its own budget.
    let at = || {
        let theirs = read_folder_spec(dir).map_or(budget, |spec| spec.evals);
        match read_coverage(dir)
            .ok()
            .and_then(|rows| rows.last().cloned())
        {
            Some(row) => format!(
                "at {} of {theirs} evaluations, coverage {:.2}%",
                row.evaluations,
                100.0 * row.coverage
            ),
            None => format!("at 0 of {theirs} evaluations"),
        }
    };
    match decision {
        Decision::Skip { evaluations } => format!("complete ({evaluations} evaluations), skipped"),
        Decision::Busy => format!("in use by another process, {}: left to it", at()),
        Decision::Run => "not started: a sweep runs it".to_owned(),
        Decision::Resume { reason } => {
            format!(
                "interrupted {} ({reason}): resumed from its checkpoint",
                at()
            )
        }
        Decision::CarryOn { checkpointed, .. } => format!(
            "{}: carried on to {budget} from {}",
            at(),
            if *checkpointed {
                "its checkpoint"
            } else {
                "its start (it has no checkpoint)"
            }
        ),
        Decision::Rerun { reason } => {
            format!("interrupted {} ({reason}): re-run from scratch", at())
        }
        Decision::Refuse(why) => format!("stops a sweep: {why}"),
    }
}

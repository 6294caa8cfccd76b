//! Coverage of every algorithm at chosen numbers of evaluations (`report --at`): runs of
//! different budgets, or still running, compared where all of them have been.

use std::fmt::Write as _;

use super::runs::Run;
use super::stats;

/// Most values `--at` takes: each is a column of the table.
pub const MAX_AT: usize = 24;

/// The coverage (in `[0, 1]`) `run` had after its last iteration that ended at or before
/// `evaluations`; `None` when the run has not got that far, or `evaluations` comes before
/// its first iteration ended.
pub fn coverage_at(run: &Run, evaluations: u64) -> Option<f64> {
    if run.final_evaluations() < evaluations {
        return None;
    }
    run.rows
        .iter()
        .take_while(|row| row.evaluations <= evaluations)
        .last()
        .map(|row| row.coverage)
}

/// Appends the table: one row per algorithm, one column per value of `at`; a cell is the
/// median (and, from two runs on, the range) over the runs that got that far, with how
/// many when not all did. Nothing when `at` is empty.
pub fn write_table(markdown: &mut String, algos: &[(String, Vec<Run>)], at: &[u64]) {
    if at.is_empty() {
        return;
    }
    markdown.push_str(
        "Coverage (%) at a number of evaluations (`--at`): the coverage after each run's last \
         iteration that ended at or before it; median and, in brackets, the range over the runs \
         that got that far.\n\n",
    );
    markdown.push_str("| algorithm |");
    for evaluations in at {
        let _ = write!(markdown, " {evaluations} |");
    }
    markdown.push_str("\n|---|");
    markdown.push_str(&"---:|".repeat(at.len()));
    markdown.push('\n');
    for (algo, runs) in algos {
        let _ = write!(markdown, "| {algo} |");
        for &evaluations in at {
            let values: Vec<f64> = runs
                .iter()
                .filter_map(|run| coverage_at(run, evaluations))
                .map(|coverage| 100.0 * coverage)
                .collect();
            let _ = write!(
                markdown,
                " {} |",
                stats::median_range_cell(&values, runs.len(), 2)
            );
        }
        markdown.push('\n');
    }
    markdown.push('\n');
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::runs::CoverageRow;

    fn run(seed: u64, points: &[(u64, f64)]) -> Run {
        let rows = points
            .iter()
            .map(|&(evaluations, coverage)| CoverageRow {
                evaluations,
                loop_index: None,
                filled: 0,
                coverage,
                parameter_space_share: None,
            })
            .collect();
        Run::with_rows("mape-iso", seed, 1000, rows)
    }

    #[test]
    fn the_coverage_at_a_budget_is_the_last_row_that_ended_at_or_before_it() {
        let r = run(1, &[(200, 0.1), (400, 0.2), (600, 0.3)]);
        assert_eq!(coverage_at(&r, 400), Some(0.2));
        assert_eq!(coverage_at(&r, 599), Some(0.2));
        assert_eq!(coverage_at(&r, 600), Some(0.3));
        // Not reached yet, and before the first iteration ended.
        assert_eq!(coverage_at(&r, 601), None);
        assert_eq!(coverage_at(&r, 100), None);
    }

    #[test]
    fn a_cell_says_how_many_runs_got_that_far() {
        let runs = vec![
            (
                "mape-iso".to_owned(),
                vec![
                    run(1, &[(200, 0.10), (400, 0.20)]),
                    run(2, &[(200, 0.12), (400, 0.26)]),
                    run(3, &[(200, 0.11)]),
                ],
            ),
            ("poms".to_owned(), vec![run(1, &[(200, 0.3)])]),
        ];
        let mut markdown = String::new();
        write_table(&mut markdown, &runs, &[200, 400]);
        let rows: Vec<&str> = markdown.lines().filter(|l| l.starts_with('|')).collect();
        assert_eq!(rows[0], "| algorithm | 200 | 400 |");
        assert_eq!(
            rows[2],
            "| mape-iso | 11.00 (10.00–12.00) | 23.00 (20.00–26.00), 2 of 3 runs |"
        );
        assert_eq!(rows[3], "| poms | 30.00 | — |");

        let mut nothing = String::new();
        write_table(&mut nothing, &runs, &[]);
        assert!(nothing.is_empty());
    }
}

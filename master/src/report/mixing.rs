//! The latent methods' mixing ratio loop by loop (`report.md`'s table beside the figure's
//! panel): the paper reads its curve as "a spike towards parameter space, then a slow
//! decrease", and a table says how fast it falls in figures one can quote and compare.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use super::runs::Run;
use super::stats;

/// The mean of `run`'s mixing ratio (the share of an iteration's mutated children made in
/// parameter space) over the iterations of each loop that logged one, by loop, ascending.
/// Empty when the run's `coverage.csv` has no `loop` column or no ratio.
pub fn loop_means(run: &Run) -> Vec<(u32, f64)> {
    let mut sums: BTreeMap<u32, (f64, usize)> = BTreeMap::new();
    for row in &run.rows {
        let (Some(loop_index), Some(share)) = (row.loop_index, row.parameter_space_share) else {
            continue;
        };
        let entry = sums.entry(loop_index).or_default();
        entry.0 += share;
        entry.1 += 1;
    }
    sums.into_iter()
        .map(|(loop_index, (sum, count))| (loop_index, sum / count as f64))
        .collect()
}

/// One algorithm's column: its name, how many runs it has and their [`loop_means`].
struct Column<'a> {
    algo: &'a str,
    runs: usize,
    means: Vec<Vec<(u32, f64)>>,
}

/// Appends the table: one row per loop, one column per latent algorithm (as in the
/// figure's mixing panel); a cell is the median and, from two runs on, the range over the
/// runs' loop means, with how many runs when not all got that far. An algorithm whose
/// ratio is 0 throughout (it searches in latent space only) is named in a sentence instead
/// of a column of zeros. Nothing when no latent algorithm logged a ratio.
pub fn write_table(markdown: &mut String, algos: &[(String, Vec<Run>)]) {
    let (columns, latent_only): (Vec<Column>, Vec<Column>) = algos
        .iter()
        .filter(|(_, runs)| runs.iter().any(Run::is_latent))
        .map(|(algo, runs)| Column {
            algo,
            runs: runs.len(),
            means: runs.iter().map(loop_means).collect(),
        })
        .filter(|column| column.means.iter().any(|m| !m.is_empty()))
        .partition(|column| column.means.iter().flatten().any(|(_, mean)| *mean > 0.0));
    if !latent_only.is_empty() {
        let names: Vec<String> = latent_only
            .iter()
            .map(|c| format!("`{}`", c.algo))
            .collect();
        let _ = writeln!(
            markdown,
            "Mixing ratio 0 in every loop (every child decoded from the latent space): {}.\n",
            names.join(", ")
        );
    }
    if columns.is_empty() {
        return;
    }
    let mut loops: Vec<u32> = columns
        .iter()
        .flat_map(|column| {
            column
                .means
                .iter()
                .flatten()
                .map(|(loop_index, _)| *loop_index)
        })
        .collect();
    loops.sort_unstable();
    loops.dedup();
    markdown.push_str(
        "Mixing ratio by loop: the mean, over a loop's iterations, of the share of its mutated \
         children made in parameter space (1: all of them, 0: all decoded from the latent \
         space); median over the runs and, in brackets, the range. Which parents those \
         children come from, and how each refit scores the archive: `poms-master lineage \
         RUN/log.mcap`.\n\n",
    );
    markdown.push_str("| loop |");
    for column in &columns {
        let _ = write!(markdown, " {} |", column.algo);
    }
    markdown.push_str("\n|---:|");
    markdown.push_str(&"---:|".repeat(columns.len()));
    markdown.push('\n');
    for loop_index in loops {
        let _ = write!(markdown, "| {loop_index} |");
        for column in &columns {
            let values: Vec<f64> = column
                .means
                .iter()
                .filter_map(|run| {
                    run.iter()
                        .find(|(index, _)| *index == loop_index)
                        .map(|(_, mean)| *mean)
                })
                .collect();
            let _ = write!(
                markdown,
                " {} |",
                stats::median_range_cell(&values, column.runs, 3)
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

    /// A run of `algo` whose rows are `(loop, share)`.
    fn run(algo: &str, seed: u64, rows: &[(u32, Option<f64>)]) -> Run {
        let rows = rows
            .iter()
            .enumerate()
            .map(|(index, &(loop_index, share))| CoverageRow {
                evaluations: 100 * (index as u64 + 1),
                loop_index: Some(loop_index),
                filled: 0,
                coverage: 0.0,
                parameter_space_share: share,
            })
            .collect();
        Run::with_rows(algo, seed, 1000, rows)
    }

    #[test]
    fn a_loop_s_mean_is_over_the_iterations_that_logged_a_ratio() {
        let r = run(
            "poms",
            1,
            &[
                (0, None),
                (0, None),
                (1, Some(0.5)),
                (1, Some(1.0)),
                (1, None),
                (2, Some(0.1)),
            ],
        );
        assert_eq!(loop_means(&r), vec![(1, 0.75), (2, 0.1)]);
        let mut unlooped = r.clone();
        for row in &mut unlooped.rows {
            row.loop_index = None;
        }
        assert!(loop_means(&unlooped).is_empty());
    }

    #[test]
    fn the_table_has_a_row_per_loop_and_a_column_per_latent_algorithm() {
        let algos = vec![
            (
                "mape-iso".to_owned(),
                vec![run("mape-iso", 1, &[(1, Some(1.0)), (2, Some(1.0))])],
            ),
            (
                "poms".to_owned(),
                vec![
                    run("poms", 1, &[(1, Some(0.8)), (2, Some(0.02))]),
                    run("poms", 2, &[(1, Some(0.9)), (2, Some(0.04))]),
                    run("poms", 3, &[(1, Some(0.6))]),
                ],
            ),
            (
                "poms-no-jacobian".to_owned(),
                vec![run(
                    "poms-no-jacobian",
                    1,
                    &[(1, Some(0.0)), (2, Some(0.0))],
                )],
            ),
        ];
        let mut markdown = String::new();
        write_table(&mut markdown, &algos);
        let rows: Vec<&str> = markdown.lines().filter(|l| l.starts_with('|')).collect();
        assert_eq!(rows[0], "| loop | poms |");
        assert_eq!(rows[2], "| 1 | 0.800 (0.600–0.900) |");
        assert_eq!(rows[3], "| 2 | 0.030 (0.020–0.040), 2 of 3 runs |");
        assert_eq!(rows.len(), 4);
        assert!(markdown.starts_with(
            "Mixing ratio 0 in every loop (every child decoded from the latent space): \
             `poms-no-jacobian`.\n"
        ));

        // Only a latent-only algorithm: its sentence, no table.
        let mut sentence = String::new();
        write_table(&mut sentence, &algos[2..]);
        assert!(!sentence.contains('|'));
        assert!(sentence.contains("`poms-no-jacobian`"));

        // Without a latent algorithm there is nothing.
        let mut nothing = String::new();
        write_table(&mut nothing, &algos[..1]);
        assert!(nothing.is_empty());
    }
}

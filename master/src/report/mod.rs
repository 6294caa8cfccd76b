//! `poms-master report`: figures and tables from many run folders.
//!
//! Input: any folders; every folder below them that holds a `spec.toml` is a run (see
//! [`runs`]). Runs are grouped by environment, then by algorithm (the `algo` string of the
//! spec), seeds being the repetitions. Output, in the report folder:
//!
//! - `coverage-ENV.png` / `.svg`: coverage against cumulative evaluations, median and 25–75%
//!   band across seeds per algorithm, and the latent methods' mixing ratio below (the paper's
//!   Figure 3). A latent method is one whose `coverage.csv` has a non-empty
//!   `parameter_space_share` below 1 somewhere (children made in a latent
//!   space) or whose name starts with `poms`.
//! - `heatmap-ENV.png` / `.svg`: the final archive of one seed per algorithm (the seed whose
//!   final coverage is the median of that algorithm's seeds, the lower one on a tie),
//!   projected on two grid axes (the paper's Figure 4). Default axes: the env's last two
//!   (striker2d: puck_x × puck_y, wall_class collapsed); [`ReportOptions::heatmap_axes`]
//!   picks others by name. Colour = how many cells along the collapsed axes are filled.
//! - `report.md`: per env, the final coverage (median, quartiles) per algorithm with the
//!   number of seeds and the budget reached, and one-sided Mann-Whitney U p-values of every
//!   other algorithm against `mape-iso` (alternative: its final coverage is greater); latent
//!   methods are marked. See [`mann_whitney`]. Below it, for runs that kept their
//!   `log.mcap` (or, without it, a `timing.csv`), each run's active wall time and the share
//!   of it its refits took ([`timing`]).
//!   With [`ReportOptions::at`], a table of every algorithm's coverage at those numbers of
//!   evaluations follows the first ([`at_budgets`]): partial runs count up to where they got.
//!   Then the latent methods' mixing ratio, loop by loop ([`mixing`]).
//!   Then each run's final-archive magnitudes, mean and largest |θᵢ| and median ‖θ‖₂
//!   ([`parameters`]).
//! - `refit-cost-ENV.png` / `.svg`: every timed refit's seconds per epoch against its
//!   training rows, with the Theil–Sen line that `report.md` quotes ([`refit_cost`]).
//! - `timing.csv`: those times, one line per refit and one per run, in the format a run
//!   folder kept without its log can hold them ([`timing::TIMING_FILE`]); `keep` writes one
//!   run's ([`keep`]).
//!
//! Quantiles are numpy's default (linear interpolation between order statistics).

pub mod at_budgets;
pub mod keep;
pub mod mann_whitney;
pub mod mixing;
pub mod parameters;
pub mod plots;
pub mod refit_cost;
pub mod runs;
pub mod stats;
pub mod timing;
pub mod trajectory;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use poms_envs::DescriptorAxis;

use self::plots::{AlgoCurves, HeatmapPanel};
use self::refit_cost::CostPoint;
use self::runs::Run;
use self::timing::{RunKey, RunTiming};

/// The baseline every other algorithm is tested against.
pub const BASELINE: &str = "mape-iso";

/// Why a report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The failure.
        source: std::io::Error,
    },
    /// An input is not a folder.
    #[error("{0} is not a folder")]
    NotADirectory(PathBuf),
    /// A run file is not in the expected format.
    #[error("{path}: {problem}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// No run folder was found.
    #[error("no run folders (with a spec.toml) under {0}")]
    NoRuns(String),
    /// Drawing a figure failed.
    #[error("drawing a figure: {0}")]
    Plot(String),
    /// Runs a report would pool as the seeds of one algorithm differ in more than their
    /// seed and budget, or two of them have the same seed.
    #[error(
        "{first} and {second} are both {env}/{algo}, but {problem}: a report pools runs that \
         differ only in seed and budget; report them separately"
    )]
    Pooled {
        /// The env.
        env: String,
        /// The algorithm, with its variant.
        algo: String,
        /// One run folder.
        first: PathBuf,
        /// The other.
        second: PathBuf,
        /// How they differ.
        problem: String,
    },
    /// A run cannot be kept (see [`keep`]) where it was asked to be.
    #[error("{path}: {problem}")]
    Keep {
        /// The run folder or the destination.
        path: PathBuf,
        /// Why not, and what to do.
        problem: String,
    },
    /// The requested heatmap axes are not in the env's grid.
    #[error("heatmap axes {wanted:?} are not two different axes of {env} (axes: {known})")]
    HeatmapAxes {
        /// The env.
        env: String,
        /// What was asked for.
        wanted: (String, String),
        /// The env's axes, comma separated.
        known: String,
    },
}

impl ReportError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Choices of a report.
#[derive(Debug, Clone, Default)]
pub struct ReportOptions {
    /// Axes (by name) of the heatmap projection, `(x, y)`; `None` = the env's last two.
    /// Envs that lack either name are drawn with their default pair.
    pub heatmap_axes: Option<(String, String)>,
    /// Numbers of evaluations to tabulate every algorithm's coverage at (ascending, at most
    /// [`at_budgets::MAX_AT`]); empty: no such table.
    pub at: Vec<u64>,
}

/// What a report wrote.
#[derive(Debug, Clone, Default)]
pub struct ReportSummary {
    /// Number of runs read.
    pub runs: usize,
    /// Every file written.
    pub files: Vec<PathBuf>,
    /// Things the reader should know (runs left out, partial runs).
    pub notes: Vec<String>,
}

/// Reads every run under `roots` and writes the report into `out`.
pub fn build_report(
    roots: &[PathBuf],
    out: &Path,
    options: &ReportOptions,
) -> Result<ReportSummary, ReportError> {
    let dirs = runs::find_run_dirs(roots)?;
    if dirs.is_empty() {
        let names: Vec<String> = roots.iter().map(|r| r.display().to_string()).collect();
        return Err(ReportError::NoRuns(names.join(", ")));
    }
    let mut summary = ReportSummary::default();
    let mut by_env: BTreeMap<String, BTreeMap<String, Vec<Run>>> = BTreeMap::new();
    for dir in &dirs {
        let run = runs::read_run(dir)?;
        if run.rows.is_empty() {
            summary
                .notes
                .push(format!("{}: no coverage rows, left out", dir.display()));
            continue;
        }
        if !run.is_complete() {
            summary.notes.push(format!(
                "{}: partial run ({} of {} evaluations{}), included as it is",
                dir.display(),
                run.final_evaluations(),
                run.budget,
                if run.has_archive {
                    ""
                } else {
                    ", no archive export"
                }
            ));
        }
        by_env
            .entry(run.env.clone())
            .or_default()
            .entry(run.algo.clone())
            .or_default()
            .push(run);
        summary.runs += 1;
    }
    for (env, algos) in &by_env {
        for (algo, list) in algos {
            check_pooled(env, algo, list)?;
        }
    }
    std::fs::create_dir_all(out).map_err(|e| ReportError::io(out, e))?;

    let mut markdown = String::from("# PoMS report\n\n");
    let _ = writeln!(
        markdown,
        "{} runs from {}. Final coverage = coverage after the last iteration of each run, \
         in percent; quartiles by linear interpolation. p = one-sided Mann-Whitney U test of \
         the final coverage against `{BASELINE}` (alternative: the algorithm's coverage is \
         greater); exact null distribution when there are no ties and both samples have at most \
         {} seeds, normal approximation with tie and continuity corrections otherwise. \
         \u{2020} marks latent methods.\n",
        summary.runs,
        roots
            .iter()
            .map(|r| format!("`{}`", r.display()))
            .collect::<Vec<_>>()
            .join(", "),
        mann_whitney::EXACT_MAX_SAMPLE,
    );
    let mut timing_csv = format!("{}\n", timing::TIMING_HEADER);
    for (env, algos) in &mut by_env {
        for list in algos.values_mut() {
            list.sort_by_key(|r| r.seed);
        }
        let algos = order_algorithms(algos);
        write_env_table(&mut markdown, env, &algos, &mut summary);
        at_budgets::write_table(&mut markdown, &algos, &options.at);
        mixing::write_table(&mut markdown, &algos);
        let timings = read_timings(&algos, &mut summary)?;
        write_timing_table(&mut markdown, &timings);
        parameters::write_table(&mut markdown, &algos, &mut summary.notes);
        for (run, timing) in &timings {
            timing::write_timing_lines(&mut timing_csv, run_key(run), timing);
        }
        write_refit_cost(&mut markdown, out, env, &algos, &timings, &mut summary)?;

        let curves: Vec<AlgoCurves> = algos
            .iter()
            .map(|(algo, list)| {
                let refs: Vec<&Run> = list.iter().collect();
                let latent = list.iter().any(Run::is_latent);
                AlgoCurves {
                    algo: algo.clone(),
                    seeds: list.len(),
                    coverage: stats::band(&refs, |r| Some(100.0 * r.coverage)),
                    mixing: if latent {
                        stats::band(&refs, |r| r.parameter_space_share)
                    } else {
                        Vec::new()
                    },
                    latent,
                }
            })
            .collect();
        let stem = out.join(format!("coverage-{}", file_safe(env)));
        plots::coverage_figure(&stem, &format!("{env}: behaviour coverage"), &curves)?;
        summary.files.push(stem.with_extension("png"));
        summary.files.push(stem.with_extension("svg"));
        let _ = writeln!(
            markdown,
            "![coverage {env}](coverage-{0}.png)\n",
            file_safe(env)
        );

        if let Some(written) = write_heatmaps(out, env, &algos, options, &mut summary)? {
            let _ = writeln!(
                markdown,
                "Archives ({written}):\n\n![heatmap {env}](heatmap-{}.png)\n",
                file_safe(env)
            );
        }
    }
    if !summary.notes.is_empty() {
        markdown.push_str("## Notes\n\n");
        for note in &summary.notes {
            let _ = writeln!(markdown, "- {note}");
        }
    }
    let path = out.join(timing::TIMING_FILE);
    std::fs::write(&path, timing_csv).map_err(|e| ReportError::io(&path, e))?;
    summary.files.push(path);
    let path = out.join("report.md");
    std::fs::write(&path, markdown).map_err(|e| ReportError::io(&path, e))?;
    summary.files.push(path);
    Ok(summary)
}

/// The baseline first, then the others by name.
fn order_algorithms(algos: &BTreeMap<String, Vec<Run>>) -> Vec<(String, Vec<Run>)> {
    let mut ordered: Vec<(String, Vec<Run>)> =
        algos.iter().map(|(a, r)| (a.clone(), r.clone())).collect();
    ordered.sort_by_key(|(a, _)| (a != BASELINE, a.clone()));
    ordered
}

fn file_safe(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn write_env_table(
    markdown: &mut String,
    env: &str,
    algos: &[(String, Vec<Run>)],
    summary: &mut ReportSummary,
) {
    let _ = writeln!(markdown, "## {env}\n");
    let _ = writeln!(
        markdown,
        "| algorithm | seeds | evaluations | final coverage median (%) | q25 | q75 | p vs `{BASELINE}` | U | test |"
    );
    markdown.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---|\n");
    let finals =
        |runs: &[Run]| -> Vec<f64> { runs.iter().map(|r| 100.0 * r.final_coverage()).collect() };
    let baseline = algos
        .iter()
        .find(|(a, _)| a == BASELINE)
        .map(|(_, r)| finals(r));
    for (algo, list) in algos {
        let values = finals(list);
        let Some(s) = stats::summary(&values) else {
            continue;
        };
        let evaluations: Vec<u64> = list.iter().map(Run::final_evaluations).collect();
        let (lo, hi) = (
            evaluations.iter().copied().min().unwrap_or(0),
            evaluations.iter().copied().max().unwrap_or(0),
        );
        let evals = if lo == hi {
            lo.to_string()
        } else {
            format!("{lo}–{hi}")
        };
        let latent = list.iter().any(Run::is_latent);
        let name = if latent {
            format!("{algo} \u{2020}")
        } else {
            algo.clone()
        };
        let (p, u, test) = match (&baseline, algo.as_str()) {
            (_, BASELINE) => ("—".to_owned(), "—".to_owned(), "baseline".to_owned()),
            (None, _) => (
                "n/a".to_owned(),
                "—".to_owned(),
                format!("no `{BASELINE}` runs"),
            ),
            (Some(base), _) => {
                match mann_whitney::greater(&values, base, mann_whitney::Method::Auto) {
                    Ok(t) => (
                        format!("{:.4}", t.p),
                        format!("{}", t.u),
                        match t.method {
                            mann_whitney::Method::Exact => "exact".to_owned(),
                            _ if t.ties => "normal, ties".to_owned(),
                            _ => "normal".to_owned(),
                        },
                    ),
                    Err(e) => ("n/a".to_owned(), "—".to_owned(), e.to_string()),
                }
            }
        };
        let _ = writeln!(
            markdown,
            "| {name} | {} | {evals} | {:.2} | {:.2} | {:.2} | {p} | {u} | {test} |",
            list.len(),
            s.median,
            s.q25,
            s.q75
        );
        if list.len() < 2 {
            summary
                .notes
                .push(format!("{env}/{algo}: a single seed, no spread"));
        }
    }
    markdown.push('\n');
}

/// The runs of one line of the report are seeds of one setting: no seed twice (a copy, or
/// two budgets of one run), and nothing but seed and budget differs (two schedules, say).
fn check_pooled(env: &str, algo: &str, runs: &[Run]) -> Result<(), ReportError> {
    let pooled = |first: &Run, second: &Run, problem: String| ReportError::Pooled {
        env: env.to_owned(),
        algo: algo.to_owned(),
        first: first.dir.clone(),
        second: second.dir.clone(),
        problem,
    };
    let mut by_seed: BTreeMap<u64, &Run> = BTreeMap::new();
    for run in runs {
        if let Some(other) = by_seed.insert(run.seed, run) {
            return Err(pooled(other, run, format!("both are seed {}", run.seed)));
        }
    }
    let Some(first) = runs.first() else {
        return Ok(());
    };
    for run in &runs[1..] {
        if let Some((field, theirs, ours)) = first_difference(&first.settings, &run.settings) {
            return Err(pooled(
                first,
                run,
                format!("`{field}` is {theirs} in the one and {ours} in the other"),
            ));
        }
    }
    Ok(())
}

/// The first field (by name) whose value differs between two sorted settings lists, with
/// both values (`unset` where one has no such field).
fn first_difference(
    a: &[(String, String)],
    b: &[(String, String)],
) -> Option<(String, String, String)> {
    let find = |list: &[(String, String)], field: &str| {
        list.iter()
            .find(|(name, _)| name == field)
            .map_or_else(|| "unset".to_owned(), |(_, value)| value.clone())
    };
    let mut fields: Vec<&String> = a.iter().chain(b).map(|(name, _)| name).collect();
    fields.sort();
    fields.dedup();
    fields.into_iter().find_map(|field| {
        let (x, y) = (find(a, field), find(b, field));
        (x != y).then(|| (field.clone(), x, y))
    })
}

fn run_key(run: &Run) -> RunKey<'_> {
    RunKey {
        env: &run.env,
        algo: &run.algo,
        seed: run.seed,
    }
}

/// The timing of every run that has one (a log, or a kept `timing.csv`), in table order.
fn read_timings<'a>(
    algos: &'a [(String, Vec<Run>)],
    summary: &mut ReportSummary,
) -> Result<Vec<(&'a Run, RunTiming)>, ReportError> {
    let mut timings = Vec::new();
    for run in algos.iter().flat_map(|(_, list)| list) {
        if let Some(timing) = timing::read_timing(&run.dir, run_key(run))? {
            if timing.partial {
                summary.notes.push(format!(
                    "{}: its log ends early; its times are up to that point",
                    run.dir.display()
                ));
            }
            timings.push((run, timing));
        }
    }
    Ok(timings)
}

/// Per run with a timing: its active wall time, its refits' time and share, its epochs.
fn write_timing_table(markdown: &mut String, timings: &[(&Run, RunTiming)]) {
    if timings.is_empty() {
        return;
    }
    markdown.push_str(
        "Wall time (active: a resumed run's time stopped is not counted) and the refits' \
         share of it, from each run's `log.mcap` (or its kept `timing.csv`):\n\n",
    );
    markdown.push_str(
        "| algorithm | seed | wall | refits | epochs | refit time | share | last refit's rows |\n",
    );
    markdown.push_str("|---|---:|---:|---:|---:|---:|---:|---:|\n");
    for (run, t) in timings {
        let (refit_time, share) = match t.refit_share() {
            Some(share) => (
                timing::duration(t.refit_seconds()),
                format!("{:.1}%", 100.0 * share),
            ),
            None if t.refits.is_empty() => ("—".to_owned(), "—".to_owned()),
            // Logged by a build that did not time its refits.
            None => ("not logged".to_owned(), "—".to_owned()),
        };
        let rows = match (t.refits.len(), t.last_rows()) {
            (0, _) => "—".to_owned(),
            (_, 0) => "not logged".to_owned(),
            (_, rows) => rows.to_string(),
        };
        let _ = writeln!(
            markdown,
            "| {} | {} | {} | {} | {} | {refit_time} | {share} | {rows} |",
            run.algo,
            run.seed,
            timing::duration(t.wall_seconds),
            t.refits.len(),
            t.epochs()
        );
    }
    markdown.push('\n');
}

/// The refit-cost figure and its line, when some refit was timed.
fn write_refit_cost(
    markdown: &mut String,
    out: &Path,
    env: &str,
    algos: &[(String, Vec<Run>)],
    timings: &[(&Run, RunTiming)],
    summary: &mut ReportSummary,
) -> Result<(), ReportError> {
    let points: Vec<CostPoint> = timings
        .iter()
        .flat_map(|(run, t)| t.refits.iter().filter_map(|r| CostPoint::of(&run.algo, r)))
        .collect();
    if points.is_empty() {
        return Ok(());
    }
    let line = refit_cost::fit(&points);
    let names: Vec<String> = algos.iter().map(|(a, _)| a.clone()).collect();
    let stem = out.join(format!("refit-cost-{}", file_safe(env)));
    plots::refit_cost_figure(
        &stem,
        &format!("{env}: what a refit costs"),
        &names,
        &points,
        line.as_ref(),
    )?;
    summary.files.push(stem.with_extension("png"));
    summary.files.push(stem.with_extension("svg"));
    match line {
        Some(line) => {
            // The `paper` schedule's cap; batch size and held-out share do not change it.
            let cap = crate::manifold::train::TrainConfig::paper(64, 0.3).max_epochs;
            let _ = writeln!(
                markdown,
                "Refit cost: {:.2} ms + {:.1} µs per policy in the training set, per epoch \
                 (Theil–Sen line over {} refits of at least {} epochs, {}–{} policies; \
                 wall-clock, so it is this machine's and its load's): a refit of the \
                 `paper` schedule's most epochs, {cap}, on {} policies ≈ {}.\n",
                1e3 * line.intercept,
                1e6 * line.per_row,
                line.refits,
                refit_cost::MIN_EPOCHS,
                line.rows_range.0,
                line.rows_range.1,
                line.rows_range.1,
                timing::duration(cap as f64 * line.at(line.rows_range.1 as f64)),
            );
        }
        None => markdown
            .push_str("Refit cost: too few training-set sizes for a line (see the figure).\n\n"),
    }
    let _ = writeln!(
        markdown,
        "![refit cost {env}](refit-cost-{}.png)\n",
        file_safe(env)
    );
    Ok(())
}

/// Picks the two axes of the projection: the requested names when the env has both, else
/// the last two axes (a one-axis grid is drawn against itself collapsed to one row).
pub fn projection_axes(
    env: &str,
    grid: &[DescriptorAxis],
    wanted: Option<&(String, String)>,
) -> Result<(usize, usize), ReportError> {
    if let Some((x, y)) = wanted {
        let find = |name: &str| grid.iter().position(|a| a.name == name);
        match (find(x), find(y)) {
            (Some(i), Some(j)) if i != j => return Ok((i, j)),
            (Some(_), Some(_)) => {
                return Err(ReportError::HeatmapAxes {
                    env: env.to_owned(),
                    wanted: (x.clone(), y.clone()),
                    known: grid.iter().map(|a| a.name).collect::<Vec<_>>().join(", "),
                });
            }
            _ => {} // this env lacks them: its default pair
        }
    }
    Ok(match grid.len() {
        0 | 1 => (0, 0),
        n => (n - 2, n - 1),
    })
}

/// Counts, per `(x bin, y bin)`, the filled cells along the other axes.
pub fn project(cells: &[Vec<usize>], grid: &[DescriptorAxis], x: usize, y: usize) -> Vec<Vec<u32>> {
    let (nx, ny) = (grid[x].bins, if x == y { 1 } else { grid[y].bins });
    let mut counts = vec![vec![0u32; ny]; nx];
    for bins in cells {
        let (Some(&i), Some(&j)) = (bins.get(x), if x == y { Some(&0) } else { bins.get(y) })
        else {
            continue;
        };
        if i < nx && j < ny {
            counts[i][j] += 1;
        }
    }
    counts
}

fn write_heatmaps(
    out: &Path,
    env: &str,
    algos: &[(String, Vec<Run>)],
    options: &ReportOptions,
    summary: &mut ReportSummary,
) -> Result<Option<String>, ReportError> {
    let Some(grid) = algos
        .iter()
        .flat_map(|(_, r)| r.iter())
        .find_map(|r| r.grid)
    else {
        summary.notes.push(format!(
            "{env}: environment unknown to this build, no heatmap"
        ));
        return Ok(None);
    };
    if grid.is_empty() {
        return Ok(None);
    }
    let (x, y) = projection_axes(env, grid, options.heatmap_axes.as_ref())?;
    let mut panels = Vec::new();
    for (algo, list) in algos {
        let with_archive: Vec<&Run> = list.iter().filter(|r| r.has_archive).collect();
        let Some(run) = median_run(&with_archive) else {
            summary
                .notes
                .push(format!("{env}/{algo}: no archive export, no heatmap panel"));
            continue;
        };
        panels.push(HeatmapPanel {
            title: format!(
                "{algo}, seed {} ({:.1}%)",
                run.seed,
                100.0 * run.final_coverage()
            ),
            counts: project(&run.cells, grid, x, y),
        });
    }
    if panels.is_empty() {
        return Ok(None);
    }
    let collapsed: Vec<&str> = grid
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != x && *i != y)
        .map(|(_, a)| a.name)
        .collect();
    let collapsed = if collapsed.is_empty() {
        "filled".to_owned()
    } else {
        format!("filled {}", collapsed.join("×"))
    };
    // A one-axis grid gets a dummy single-bin y axis.
    let dummy = DescriptorAxis {
        name: "",
        low: 0.0,
        high: 1.0,
        bins: 1,
    };
    let y_axis = if x == y { &dummy } else { &grid[y] };
    let stem = out.join(format!("heatmap-{}", file_safe(env)));
    plots::heatmap_figure(
        &stem,
        &format!(
            "{env}: final archives, {} × {} (colour: {collapsed} cells)",
            grid[x].name, y_axis.name
        ),
        (&grid[x], y_axis),
        &panels,
    )?;
    summary.files.push(stem.with_extension("png"));
    summary.files.push(stem.with_extension("svg"));
    Ok(Some(format!(
        "median-coverage seed per algorithm, {} × {}, colour = {collapsed} cells",
        grid[x].name, y_axis.name
    )))
}

/// The run whose final coverage is the median (the lower middle one for an even count).
fn median_run<'a>(runs: &[&'a Run]) -> Option<&'a Run> {
    let mut sorted = runs.to_vec();
    sorted.sort_by(|a, b| {
        a.final_coverage()
            .total_cmp(&b.final_coverage())
            .then(a.seed.cmp(&b.seed))
    });
    sorted.get(sorted.len().saturating_sub(1) / 2).copied()
}

#[cfg(test)]
mod tests;

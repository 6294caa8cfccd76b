//! Reading run folders back: `spec.toml`, `coverage.csv` and the archive export.
//!
//! Only what a report needs is read, and by name, so the reader keeps working when other
//! algorithms, environments or spec fields appear: the algorithm is the string in
//! `spec.toml`, and the environment's grid comes from [`EnvKind::spec`] when the
//! environment is known to this build (otherwise the run still enters the curves and the
//! table, but not the heatmaps).

use std::path::{Path, PathBuf};

use poms_envs::{DescriptorAxis, EnvKind};

use super::ReportError;
use crate::output::{ArchiveFiles, read_archive};

/// One row of `coverage.csv`, the columns a report uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoverageRow {
    /// Cumulative evaluations.
    pub evaluations: u64,
    /// The loop the iteration belongs to (0: the initial population), when the file has
    /// a `loop` column.
    pub loop_index: Option<u32>,
    /// Filled cells.
    pub filled: usize,
    /// Coverage in `[0, 1]`.
    pub coverage: f64,
    /// Share of the iteration's mutated children made in parameter space.
    pub parameter_space_share: Option<f64>,
}

/// One run folder, read back.
#[derive(Debug, Clone)]
pub struct Run {
    /// The folder.
    pub dir: PathBuf,
    /// `env` of the spec, as written.
    pub env: String,
    /// `algo` of the spec, as written.
    pub algo: String,
    /// `seed` of the spec.
    pub seed: u64,
    /// `evals` (the budget) of the spec.
    pub budget: u64,
    /// The coverage curve.
    pub rows: Vec<CoverageRow>,
    /// The grid's axes, when the environment is known to this build.
    pub grid: Option<&'static [DescriptorAxis]>,
    /// Bins of every filled cell of the archive export (empty when there is none).
    pub cells: Vec<Vec<usize>>,
    /// Whether the archive export exists.
    pub has_archive: bool,
    /// What must be equal in the runs a report pools as seeds of one algorithm: every
    /// field of the spec but env, algorithm, seeds and budget, as `(name, value)`, sorted.
    pub settings: Vec<(String, String)>,
}

impl Run {
    /// Coverage of the last row (0 for an empty curve).
    pub fn final_coverage(&self) -> f64 {
        self.rows.last().map_or(0.0, |r| r.coverage)
    }

    /// Evaluations of the last row.
    pub fn final_evaluations(&self) -> u64 {
        self.rows.last().map_or(0, |r| r.evaluations)
    }

    /// A run of `algo` in `bipedal-kicker`'s folder `ALGO-seedSEED` with the curve `rows`
    /// and nothing else (no archive, no grid), for the report's unit tests.
    #[cfg(test)]
    pub(crate) fn with_rows(algo: &str, seed: u64, budget: u64, rows: Vec<CoverageRow>) -> Self {
        Self {
            dir: PathBuf::from(format!("{algo}-seed{seed}")),
            env: "bipedal-kicker".into(),
            algo: algo.into(),
            seed,
            budget,
            rows,
            grid: None,
            cells: Vec::new(),
            has_archive: false,
            settings: Vec::new(),
        }
    }

    /// Whether the curve reached the budget and the archive was exported.
    pub fn is_complete(&self) -> bool {
        self.has_archive && self.final_evaluations() >= self.budget
    }

    /// A latent method: its name starts with `poms`, or its curve has a mixing ratio below
    /// 1 somewhere (some children were made in a latent space). A share that is always 1
    /// (as `mape-iso` writes: every child mutated in parameter space) does not count.
    pub fn is_latent(&self) -> bool {
        self.algo.starts_with("poms")
            || self
                .rows
                .iter()
                .any(|r| r.parameter_space_share.is_some_and(|s| s < 1.0))
    }
}

/// Every folder under `roots` (the roots included) that holds a `spec.toml`, sorted.
pub fn find_run_dirs(roots: &[PathBuf]) -> Result<Vec<PathBuf>, ReportError> {
    let mut found = Vec::new();
    for root in roots {
        if !root.is_dir() {
            return Err(ReportError::NotADirectory(root.clone()));
        }
        walk(root, &mut found)?;
    }
    found.sort();
    found.dedup();
    Ok(found)
}

fn walk(dir: &Path, found: &mut Vec<PathBuf>) -> Result<(), ReportError> {
    if dir.join("spec.toml").is_file() {
        found.push(dir.to_path_buf());
        // A run folder holds no nested runs.
        return Ok(());
    }
    let entries = std::fs::read_dir(dir).map_err(|e| ReportError::io(dir, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| ReportError::io(dir, e))?;
        let file_type = entry.file_type().map_err(|e| ReportError::io(dir, e))?;
        if file_type.is_dir() {
            walk(&entry.path(), found)?;
        }
    }
    Ok(())
}

/// The manifold choices that set a run apart from its algorithm's defaults, in a fixed
/// order: `(field, default)`; a run whose spec differs in any is reported as its own line,
/// `poms [authors, at-insertion]`.
const VARIANT_FIELDS: [(&str, &str); 5] = [
    ("schedule", "paper"),
    ("mixing_errors", "rescored"),
    ("mixing", ""),
    ("latent_spread", "range"),
    ("latent_covariance", "paper"),
];

/// Numbers of the manifold table that set a run apart too, when given: `(field, label,
/// the value that is no variant)`; `None` for the fields a run leaves out to take the
/// env's or the schedule's value.
const NUMERIC_VARIANT_FIELDS: [(&str, &str, Option<f64>); 9] = [
    ("sigma_theta", "σ_Θ", None),
    ("latent_size", "latent", None),
    ("hidden_size", "hidden", Some(100.0)),
    ("learning_rate", "lr", None),
    ("max_epochs", "epochs ≤", None),
    ("batch_size", "AE batch", Some(64.0)),
    ("stop_window", "window", None),
    ("stop_slope", "slope", None),
    ("test_share", "held out", Some(0.3)),
];

/// Whether the algorithm named `algo` learns a manifold, so that its spec's manifold table
/// changes what it does (an unknown name does not).
fn learns(algo: &str) -> bool {
    algo.parse::<crate::config::Algo>()
        .is_ok_and(crate::config::Algo::uses_manifold)
}

/// `algo` with its variant, if it has one: a manifold method's (see [`VARIANT_FIELDS`]
/// and [`NUMERIC_VARIANT_FIELDS`]), or MAPE-Iso's σ when it is not the paper's.
fn variant_label(table: &toml::Table, algo: &str) -> String {
    if algo == "mape-iso" {
        return match table.get("sigma").and_then(toml_number) {
            Some(sigma) if sigma != crate::config::PAPER_SIGMA => format!("{algo} [σ {sigma}]"),
            _ => algo.to_owned(),
        };
    }
    let manifold = table.get("manifold").and_then(toml::Value::as_table);
    let (true, Some(manifold)) = (learns(algo), manifold) else {
        return algo.to_owned();
    };
    let choices = VARIANT_FIELDS.iter().filter_map(|(field, default)| {
        let value = manifold.get(*field)?.as_str()?;
        (value != *default).then(|| match *field {
            "mixing" => format!("mixing {value}"),
            "latent_covariance" => format!("{value} Σ_Z"),
            _ => value.to_owned(),
        })
    });
    let numbers = NUMERIC_VARIANT_FIELDS
        .iter()
        .filter_map(|(field, label, plain)| {
            let value = manifold.get(*field)?;
            let number = toml_number(value)?;
            (Some(number) != *plain).then(|| format!("{label} {value}"))
        });
    let differs: Vec<String> = choices.chain(numbers).collect();
    if differs.is_empty() {
        algo.to_owned()
    } else {
        format!("{algo} [{}]", differs.join(", "))
    }
}

/// A TOML number as f64, whether written as a float or an integer (`sigma = 1`).
fn toml_number(value: &toml::Value) -> Option<f64> {
    value
        .as_float()
        .or_else(|| value.as_integer().map(|v| v as f64))
}

/// What must be equal in the runs a report pools as the seeds of one algorithm: every
/// field of the spec but the env, the algorithm, the seeds and the budget, each as
/// `(name, value)`, sorted; the manifold table's fields only for the algorithms that
/// learn one (the others ignore it).
fn pooled_settings(table: &toml::Table) -> Vec<(String, String)> {
    let learner = table
        .get("algo")
        .and_then(toml::Value::as_str)
        .is_some_and(learns);
    let mut settings = Vec::new();
    for (key, value) in table {
        match (key.as_str(), value.as_table()) {
            ("env" | "algo" | "seed" | "task_seed" | "evals", _) => {}
            ("manifold", Some(manifold)) => {
                if learner {
                    for (field, value) in manifold {
                        settings.push((format!("manifold.{field}"), value.to_string()));
                    }
                }
            }
            _ => settings.push((key.clone(), value.to_string())),
        }
    }
    settings.sort();
    settings
}

/// The fields of `spec.toml` a report needs: `(env, algo, seed, evals)`, `algo` with its
/// manifold variant when it has one (`poms [authors, at-insertion]`).
pub fn read_spec_fields(dir: &Path) -> Result<(String, String, u64, u64), ReportError> {
    let (path, table) = read_spec_table(dir)?;
    spec_fields(&path, &table)
}

/// `dir/spec.toml` as a table.
fn read_spec_table(dir: &Path) -> Result<(PathBuf, toml::Table), ReportError> {
    let path = dir.join("spec.toml");
    let text = std::fs::read_to_string(&path).map_err(|e| ReportError::io(&path, e))?;
    let table = text
        .parse()
        .map_err(|e: toml::de::Error| ReportError::Format {
            path: path.clone(),
            problem: e.to_string(),
        })?;
    Ok((path, table))
}

fn spec_fields(
    path: &Path,
    table: &toml::Table,
) -> Result<(String, String, u64, u64), ReportError> {
    let string = |key: &str| {
        table
            .get(key)
            .and_then(toml::Value::as_str)
            .map(str::to_owned)
            .ok_or_else(|| ReportError::Format {
                path: path.to_owned(),
                problem: format!("no string field `{key}`"),
            })
    };
    let integer = |key: &str| {
        table
            .get(key)
            .and_then(toml::Value::as_integer)
            .and_then(|v| u64::try_from(v).ok())
            .ok_or_else(|| ReportError::Format {
                path: path.to_owned(),
                problem: format!("no non-negative integer field `{key}`"),
            })
    };
    let algo = variant_label(table, &string("algo")?);
    Ok((string("env")?, algo, integer("seed")?, integer("evals")?))
}

/// Reads `coverage.csv` of `dir` (columns found by header name; a missing file or an
/// empty curve gives no rows).
pub fn read_coverage(dir: &Path) -> Result<Vec<CoverageRow>, ReportError> {
    let path = dir.join("coverage.csv");
    if !path.is_file() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(&path).map_err(|e| ReportError::io(&path, e))?;
    let bad = |line: usize, problem: String| ReportError::Format {
        path: path.clone(),
        problem: format!("line {line}: {problem}"),
    };
    let mut lines = text.lines();
    let Some(header) = lines.next() else {
        return Ok(Vec::new());
    };
    let columns: Vec<&str> = header.split(',').collect();
    let column = |name: &str| columns.iter().position(|c| *c == name);
    let (Some(evaluations), Some(filled), Some(coverage)) =
        (column("evaluations"), column("filled"), column("coverage"))
    else {
        return Err(bad(
            1,
            format!("header `{header}` lacks evaluations/filled/coverage"),
        ));
    };
    let share = column("parameter_space_share");
    let loop_column = column("loop");
    let mut rows = Vec::new();
    for (index, line) in lines.enumerate() {
        let line_no = index + 2;
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != columns.len() {
            // A row cut short by an interrupted write: the curve ends before it.
            break;
        }
        let field = |i: usize| fields[i].trim();
        let parse_err =
            |name: &str, e: &dyn std::fmt::Display| bad(line_no, format!("{name}: {e}"));
        rows.push(CoverageRow {
            evaluations: field(evaluations)
                .parse()
                .map_err(|e| parse_err("evaluations", &e))?,
            loop_index: match loop_column.map(field) {
                None | Some("") => None,
                Some(v) => Some(v.parse().map_err(|e| parse_err("loop", &e))?),
            },
            filled: field(filled).parse().map_err(|e| parse_err("filled", &e))?,
            coverage: field(coverage)
                .parse()
                .map_err(|e| parse_err("coverage", &e))?,
            parameter_space_share: match share.map(field) {
                None | Some("") => None,
                Some(v) => Some(
                    v.parse()
                        .map_err(|e| parse_err("parameter_space_share", &e))?,
                ),
            },
        });
    }
    Ok(rows)
}

/// Reads the bins of every filled cell from `archive.csv` (the `<axis>_bin` columns),
/// or `None` when there is no export.
pub fn read_archive_bins(dir: &Path, axes: usize) -> Result<Option<Vec<Vec<usize>>>, ReportError> {
    let path = ArchiveFiles::in_dir(dir).csv;
    if !path.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(|e| ReportError::io(&path, e))?;
    let mut cells = Vec::new();
    for (index, line) in text.lines().enumerate().skip(1) {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != 1 + 2 * axes {
            return Err(ReportError::Format {
                path: path.clone(),
                problem: format!(
                    "line {}: {} fields, expected {} for {axes} axes",
                    index + 1,
                    fields.len(),
                    1 + 2 * axes
                ),
            });
        }
        let bins = fields[1..=axes]
            .iter()
            .map(|f| {
                f.trim().parse::<usize>().map_err(|e| ReportError::Format {
                    path: path.clone(),
                    problem: format!("line {}: bin `{f}`: {e}", index + 1),
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        cells.push(bins);
    }
    Ok(Some(cells))
}

/// Reads one run folder.
pub fn read_run(dir: &Path) -> Result<Run, ReportError> {
    let (path, table) = read_spec_table(dir)?;
    let (env, algo, seed, budget) = spec_fields(&path, &table)?;
    let rows = read_coverage(dir)?;
    let grid = env.parse::<EnvKind>().ok().map(|kind| kind.spec().grid);
    let (cells, has_archive) = match grid {
        Some(grid) => match read_archive_bins(dir, grid.len())? {
            Some(cells) => (cells, true),
            None => (Vec::new(), false),
        },
        None => (Vec::new(), ArchiveFiles::in_dir(dir).csv.is_file()),
    };
    Ok(Run {
        dir: dir.to_path_buf(),
        env,
        algo,
        seed,
        budget,
        rows,
        grid,
        cells,
        has_archive,
        settings: pooled_settings(&table),
    })
}

/// How complete a run folder is, for resuming sweeps.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Completeness {
    /// No run has been started here.
    Missing,
    /// Started but not finished; the reason says what is missing.
    Partial(String),
    /// Curve at the budget and a readable archive export that matches it.
    Complete {
        /// Evaluations of the last row.
        evaluations: u64,
    },
}

/// Checks whether `dir` holds a finished run of budget `budget` in env `env`: the last
/// row of `coverage.csv` reaches the budget, and the archive export reads back (params
/// included) with as many elites as the last row's `filled`.
pub fn completeness(dir: &Path, env: EnvKind, budget: u64) -> Completeness {
    if !crate::results::run_files(dir).iter().any(|f| f.exists()) {
        return Completeness::Missing;
    }
    let rows = match read_coverage(dir) {
        Ok(rows) => rows,
        Err(e) => return Completeness::Partial(format!("unreadable coverage.csv ({e})")),
    };
    let Some(last) = rows.last() else {
        return Completeness::Partial("no coverage rows".to_owned());
    };
    if last.evaluations < budget {
        return Completeness::Partial(format!(
            "coverage.csv stops at {} of {budget} evaluations",
            last.evaluations
        ));
    }
    let files = ArchiveFiles::in_dir(dir);
    if !files.csv.is_file() || !files.params.is_file() {
        return Completeness::Partial("no archive export".to_owned());
    }
    match read_archive(&files, env.spec().param_count()) {
        Ok(elites) if elites.len() == last.filled => Completeness::Complete {
            evaluations: last.evaluations,
        },
        Ok(elites) => Completeness::Partial(format!(
            "archive export has {} elites, coverage.csv says {}",
            elites.len(),
            last.filled
        )),
        Err(e) => Completeness::Partial(format!("unreadable archive export ({e})")),
    }
}

//! How large the final archives' policies are, per run, from `archive_params.f32`.
//!
//! A learned manifold's reconstruction loss is absolute, so an archive that drifts to
//! large parameters raises it while the fit is no worse; this table is where such a drift
//! shows, and the figures `docs/results.md` quotes for it come from here. The archive is
//! read with the export's own reader ([`read_archive`]), which checks `archive.csv` and
//! `archive_params.f32` against each other.

use std::fmt::Write as _;

use poms_envs::EnvKind;

use super::runs::Run;
use super::stats::{l2_norm, quantile};
use crate::output::{ArchiveFiles, read_archive};

/// Magnitudes of one archive's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParameterStats {
    /// Policies in the archive.
    pub elites: usize,
    /// Mean of |θᵢ| over every parameter of every policy.
    pub mean_abs: f64,
    /// Largest |θᵢ|.
    pub max_abs: f64,
    /// Median over the policies of ‖θ‖₂.
    pub median_norm: f64,
}

/// The stats of `policies`; `None` for none (or policies without parameters).
pub fn parameter_stats<'a>(
    policies: impl IntoIterator<Item = &'a [f32]>,
) -> Option<ParameterStats> {
    let (mut sum_abs, mut max_abs, mut values) = (0.0f64, 0.0f64, 0usize);
    let mut norms = Vec::new();
    for params in policies {
        for &v in params {
            let v = f64::from(v).abs();
            sum_abs += v;
            max_abs = max_abs.max(v);
        }
        values += params.len();
        norms.push(l2_norm(params));
    }
    if values == 0 {
        return None;
    }
    Some(ParameterStats {
        elites: norms.len(),
        mean_abs: sum_abs / values as f64,
        max_abs,
        median_norm: quantile(&norms, 0.5)?,
    })
}

/// The stats of a run's final archive: `Ok(None)` when it has no export or its env is not
/// known to this build (no parameter count), `Err` with the problem when the export does
/// not read back as one of that env's archives.
fn run_stats(run: &Run) -> Result<Option<ParameterStats>, String> {
    let Ok(env) = run.env.parse::<EnvKind>() else {
        return Ok(None);
    };
    let files = ArchiveFiles::in_dir(&run.dir);
    if !run.has_archive || !files.params.is_file() {
        return Ok(None);
    }
    let elites = read_archive(&files, env.spec().param_count())
        .map_err(|e| format!("{}: {e}", files.params.display()))?;
    Ok(parameter_stats(
        elites.iter().map(|(_, elite)| elite.params.as_slice()),
    ))
}

/// The table of every run's final-archive magnitudes, when some run has an archive; a
/// file that is not an archive of its env is left out with a note.
pub fn write_table(markdown: &mut String, algos: &[(String, Vec<Run>)], notes: &mut Vec<String>) {
    let mut lines = Vec::new();
    for run in algos.iter().flat_map(|(_, list)| list) {
        match run_stats(run) {
            Ok(Some(s)) => lines.push(format!(
                "| {} | {} | {} | {:.3} | {:.1} | {:.1} |",
                run.algo, run.seed, s.elites, s.mean_abs, s.max_abs, s.median_norm
            )),
            Ok(None) => {}
            Err(problem) => notes.push(format!("{problem}; left out of the parameter table")),
        }
    }
    if lines.is_empty() {
        return;
    }
    markdown.push_str(
        "Final archives' parameters (`archive_params.f32`): the mean and the largest |θᵢ| \
         over every parameter of every elite, and the median over the elites of ‖θ‖₂ \
         (the initial policies are U(-1, 1)):\n\n",
    );
    markdown
        .push_str("| algorithm | seed | elites | mean abs(θᵢ) | largest abs(θᵢ) | median ‖θ‖₂ |\n");
    markdown.push_str("|---|---:|---:|---:|---:|---:|\n");
    for line in lines {
        let _ = writeln!(markdown, "{line}");
    }
    markdown.push('\n');
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn magnitudes_of_a_known_archive() {
        // Rows (3, 4), (0, -1), (-6, 8): norms 5, 1, 10.
        let rows: [&[f32]; 3] = [&[3.0, 4.0], &[0.0, -1.0], &[-6.0, 8.0]];
        let stats = parameter_stats(rows).expect("rows");
        assert_eq!(stats.elites, 3);
        assert!((stats.mean_abs - 22.0 / 6.0).abs() < 1e-12);
        assert_eq!(stats.max_abs, 8.0);
        assert_eq!(stats.median_norm, 5.0);
    }

    #[test]
    fn an_empty_archive_has_no_stats() {
        assert_eq!(parameter_stats(std::iter::empty()), None);
    }
}

//! How large the final archives' policies are, per run, from `archive_params.f32`.
//!
//! A learned manifold's reconstruction loss is absolute, so an archive that drifts to
//! large parameters raises it while the fit is no worse; this table is where such a drift
//! shows, and the figures `docs/results.md` quotes for it come from here. Read as a
//! stream, one policy at a time: a 500,000-evaluation archive is ~30 MB.

use std::fmt::Write as _;
use std::io::{BufReader, Read};

use poms_envs::EnvKind;

use super::runs::Run;
use crate::output::ArchiveFiles;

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

/// The stats of `param_count`-wide rows of little-endian f32 read from `bytes`; `None`
/// for no rows. Errors when the length is not a whole number of rows.
pub fn parameter_stats(
    bytes: impl Read,
    param_count: usize,
) -> Result<Option<ParameterStats>, String> {
    let mut reader = BufReader::new(bytes);
    let mut row = vec![0u8; param_count * 4];
    let (mut sum_abs, mut max_abs) = (0.0f64, 0.0f64);
    let mut norms = Vec::new();
    loop {
        let read = read_row(&mut reader, &mut row).map_err(|e| e.to_string())?;
        if read == 0 {
            break;
        }
        if read < row.len() {
            return Err(format!(
                "ends {read} bytes into a policy of {param_count} f32 values ({} bytes): not an \
                 archive of this environment's policies",
                row.len()
            ));
        }
        let mut squares = 0.0f64;
        for value in row.chunks_exact(4) {
            let v = f64::from(f32::from_le_bytes([value[0], value[1], value[2], value[3]]));
            sum_abs += v.abs();
            max_abs = max_abs.max(v.abs());
            squares += v * v;
        }
        norms.push(squares.sqrt());
    }
    let elites = norms.len();
    let Some(median_norm) = super::stats::quantile(&norms, 0.5) else {
        return Ok(None);
    };
    Ok(Some(ParameterStats {
        elites,
        mean_abs: sum_abs / (elites * param_count) as f64,
        max_abs,
        median_norm,
    }))
}

/// Fills `row` as far as the input goes; the bytes read (less than `row.len()` only at
/// the end of the input).
fn read_row(reader: &mut impl Read, row: &mut [u8]) -> std::io::Result<usize> {
    let mut filled = 0;
    while filled < row.len() {
        match reader.read(&mut row[filled..]) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(filled)
}

/// The stats of a run's final archive: `Ok(None)` when it has no export or its env is not
/// known to this build (no parameter count), `Err` with the problem when the file is not
/// one of that env's archives.
fn run_stats(run: &Run) -> Result<Option<ParameterStats>, String> {
    let Ok(env) = run.env.parse::<EnvKind>() else {
        return Ok(None);
    };
    let path = ArchiveFiles::in_dir(&run.dir).params;
    if !run.has_archive || !path.is_file() {
        return Ok(None);
    }
    let file = std::fs::File::open(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    parameter_stats(file, env.spec().param_count()).map_err(|e| format!("{}: {e}", path.display()))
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

    fn bytes(values: &[f32]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    #[test]
    fn magnitudes_of_a_known_archive() {
        // Rows (3, 4), (0, -1), (-6, 8): norms 5, 1, 10.
        let data = bytes(&[3.0, 4.0, 0.0, -1.0, -6.0, 8.0]);
        let stats = parameter_stats(data.as_slice(), 2)
            .expect("reads")
            .expect("rows");
        assert_eq!(stats.elites, 3);
        assert!((stats.mean_abs - 22.0 / 6.0).abs() < 1e-12);
        assert_eq!(stats.max_abs, 8.0);
        assert_eq!(stats.median_norm, 5.0);
    }

    #[test]
    fn an_empty_archive_has_no_stats() {
        assert_eq!(parameter_stats([].as_slice(), 4).expect("reads"), None);
    }

    #[test]
    fn a_file_of_another_width_is_refused() {
        let data = bytes(&[1.0, 2.0, 3.0]);
        let problem = parameter_stats(data.as_slice(), 2).expect_err("a row and a half");
        assert!(
            problem.contains("ends 4 bytes into a policy of 2 f32 values"),
            "{problem}"
        );
    }
}

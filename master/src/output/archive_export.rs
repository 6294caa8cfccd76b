//! The final archive as two files that any tool can read.
//!
//! - `archive.csv`: header `cell,<axis>_bin...,<axis>...`, then one row per elite in
//!   increasing cell order: the row-major cell index, its bin on each descriptor axis and
//!   the raw descriptor values (shortest round-trip decimal form, so they parse back
//!   bit-exactly).
//! - `archive_params.f32`: the elites' parameters, row for row in the same order, each
//!   `param_count` little-endian f32 values and nothing else. In numpy:
//!   `np.fromfile("archive_params.f32", "<f4").reshape(-1, param_count)`.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use crate::archive::{Elite, GridArchive};

/// Paths of the two archive files in a results folder.
#[derive(Debug, Clone)]
pub struct ArchiveFiles {
    /// `archive.csv`.
    pub csv: PathBuf,
    /// `archive_params.f32`.
    pub params: PathBuf,
}

impl ArchiveFiles {
    /// The standard names inside `dir`.
    pub fn in_dir(dir: &Path) -> Self {
        Self {
            csv: dir.join("archive.csv"),
            params: dir.join("archive_params.f32"),
        }
    }
}

/// Writes `archive` to `files`.
pub fn write_archive(archive: &GridArchive, files: &ArchiveFiles) -> std::io::Result<()> {
    let mut csv = BufWriter::new(File::create(&files.csv)?);
    let mut params = BufWriter::new(File::create(&files.params)?);
    let axes = archive.axes();
    let header: Vec<String> = std::iter::once("cell".to_owned())
        .chain(axes.iter().map(|a| format!("{}_bin", a.name)))
        .chain(axes.iter().map(|a| a.name.to_owned()))
        .collect();
    writeln!(csv, "{}", header.join(","))?;
    let mut cells = archive.filled_cells().to_vec();
    cells.sort_unstable();
    for cell in cells {
        let Some(elite) = archive.get(cell) else { continue };
        let fields: Vec<String> = std::iter::once(cell.to_string())
            .chain(archive.bins_of_cell(cell).iter().map(usize::to_string))
            .chain(elite.descriptor.iter().map(f32::to_string))
            .collect();
        writeln!(csv, "{}", fields.join(","))?;
        for p in &elite.params {
            params.write_all(&p.to_le_bytes())?;
        }
    }
    csv.flush()?;
    params.flush()
}

/// Why an archive export could not be read back.
#[derive(Debug, thiserror::Error)]
pub enum ReadArchiveError {
    /// A file could not be read.
    #[error("reading the archive: {0}")]
    Io(#[from] std::io::Error),
    /// The CSV is not in the export format.
    #[error("{path}:{line}: {problem}")]
    Format {
        /// The CSV path.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        problem: String,
    },
}

/// Reads an export back as `(cell, elite)` pairs in file order.
pub fn read_archive(
    files: &ArchiveFiles,
    param_count: usize,
) -> Result<Vec<(usize, Elite)>, ReadArchiveError> {
    let bad = |line: usize, problem: String| ReadArchiveError::Format {
        path: files.csv.clone(),
        line,
        problem,
    };
    let mut lines = BufReader::new(File::open(&files.csv)?).lines();
    let header = lines.next().ok_or_else(|| bad(1, "empty file".into()))??;
    let columns = header.split(',').count();
    if columns < 3 || columns % 2 == 0 || !header.starts_with("cell,") {
        return Err(bad(1, format!("unexpected header `{header}`")));
    }
    let axes = (columns - 1) / 2;
    let mut params = BufReader::new(File::open(&files.params)?);
    let mut buffer = vec![0u8; param_count * 4];
    let mut elites = Vec::new();
    for (index, line) in lines.enumerate() {
        let line_no = index + 2;
        let line = line?;
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != columns {
            return Err(bad(line_no, format!("{} fields, expected {columns}", fields.len())));
        }
        let cell = fields[0]
            .parse()
            .map_err(|e| bad(line_no, format!("cell `{}`: {e}", fields[0])))?;
        let descriptor = fields[1 + axes..]
            .iter()
            .map(|f| f.parse::<f32>().map_err(|e| bad(line_no, format!("value `{f}`: {e}"))))
            .collect::<Result<Vec<_>, _>>()?;
        params.read_exact(&mut buffer).map_err(|e| {
            bad(line_no, format!("archive_params.f32 ends before this row: {e}"))
        })?;
        let values = buffer
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        elites.push((
            cell,
            Elite {
                params: values,
                descriptor,
            },
        ));
    }
    Ok(elites)
}

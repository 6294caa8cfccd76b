//! `coverage.csv`: the coverage curve, one row per iteration, flushed as it goes so an
//! interrupted run keeps every finished iteration.
//!
//! Columns: `evaluations` (cumulative), `loop` (0 = initial population), `iteration`
//! (from 0 over the whole run), `filled` (cells), `coverage` (filled / total), `new_cells`,
//! `replaced`, `failed` (diverged or invalid evaluations), `parameter_space_share` (share
//! of mutated children made in parameter space; empty when none was mutated), `test_loss`
//! and `epochs` (of the refit that opened the loop, on its first row; empty otherwise).
//! No wall-clock values: the file is a pure function of the spec.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use crate::archive::{GridArchive, Insertion};
use crate::driver::{IterationRecord, Observer, ObserverError};
use crate::operators::Candidate;

const HEADER: &str = "evaluations,loop,iteration,filled,coverage,new_cells,replaced,failed,parameter_space_share,test_loss,epochs";

/// Writes `coverage.csv` row by row.
#[derive(Debug)]
pub struct CoverageCsv {
    out: BufWriter<File>,
}

impl CoverageCsv {
    /// Creates (truncates) the file at `path` and writes the header.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let mut out = BufWriter::new(File::create(path)?);
        writeln!(out, "{HEADER}")?;
        out.flush()?;
        Ok(Self { out })
    }

    /// Reopens the file of an interrupted run, keeping its header and first `rows` rows
    /// (those up to the checkpoint) and dropping the rest, then appends from there.
    pub fn resume(path: &Path, rows: u64) -> std::io::Result<Self> {
        let text = std::fs::read_to_string(path)?;
        let mut lines = text.lines();
        if lines.next() != Some(HEADER) {
            return Err(std::io::Error::other(format!(
                "{} does not start with the coverage.csv header",
                path.display()
            )));
        }
        let kept: Vec<&str> = lines.take(rows as usize).collect();
        if kept.len() as u64 != rows {
            return Err(std::io::Error::other(format!(
                "{} holds {} rows, the checkpoint counted {rows}",
                path.display(),
                kept.len()
            )));
        }
        let temporary = path.with_extension("csv.resuming");
        {
            let mut out = BufWriter::new(File::create(&temporary)?);
            writeln!(out, "{HEADER}")?;
            for line in kept {
                writeln!(out, "{line}")?;
            }
            out.flush()?;
            out.get_ref().sync_all()?;
        }
        std::fs::rename(&temporary, path)?;
        let file = std::fs::OpenOptions::new().append(true).open(path)?;
        Ok(Self {
            out: BufWriter::new(file),
        })
    }

    /// Makes every row written so far durable (`fsync`), for a checkpoint.
    pub fn sync(&mut self) -> std::io::Result<()> {
        self.out.flush()?;
        self.out.get_ref().sync_data()
    }

    /// Appends one row and flushes it.
    pub fn write(&mut self, r: &IterationRecord) -> std::io::Result<()> {
        let optional = |v: Option<String>| v.unwrap_or_default();
        writeln!(
            self.out,
            "{},{},{},{},{},{},{},{},{},{},{}",
            r.evaluations,
            r.loop_index,
            r.iteration,
            r.filled,
            r.coverage,
            r.new_cells,
            r.replaced,
            r.failed,
            optional(r.parameter_space_share.map(|s| s.to_string())),
            optional(r.refit.as_ref().map(|f| f.test_loss.to_string())),
            optional(r.refit.as_ref().map(|f| f.epochs.to_string())),
        )?;
        self.out.flush()
    }
}

impl Observer for CoverageCsv {
    fn iteration(
        &mut self,
        record: &IterationRecord,
        _: &[Candidate],
        _: &[Insertion],
        _: &GridArchive,
    ) -> Result<(), ObserverError> {
        Ok(self.write(record)?)
    }
}

//! The refit cache: a folder of refit snapshots named by the digest of each refit's inputs,
//! shared by every run of a process that is given one (`POMS_REFIT_CACHE=DIR`).
//!
//! Why: at the `paper` schedule a Bipedal-Kicker run at 200,000 evaluations spends ~90% of
//! its time in refits, and a refit is a pure function of its inputs (the training rows, the
//! previous weights, the schedule and the Manifold stream). A run that must be made again
//! (its folder lost, or on a machine that is not kept between stretches of work) re-runs
//! its rollouts, which are cheap, and takes each refit whose inputs' digest is in the cache
//! instead of training it: the same bits, since equal inputs give equal outputs. The
//! snapshot of a refit still training is kept here too (every
//! [`super::refit_file::interval`]), so a refit cut off anywhere continues where it was.
//! A file that does not decode or does not fit is ignored and the refit trains; results
//! never depend on the cache, only the time they take.

use std::path::{Path, PathBuf};

use super::CheckpointError;

/// The environment variable naming the cache folder.
pub const CACHE_VARIABLE: &str = "POMS_REFIT_CACHE";

/// The cache folder [`CACHE_VARIABLE`] names, created if it does not exist; `None` when
/// it is unset or empty.
pub fn dir() -> Result<Option<PathBuf>, CheckpointError> {
    let Some(value) = std::env::var_os(CACHE_VARIABLE).filter(|v| !v.is_empty()) else {
        return Ok(None);
    };
    let dir = PathBuf::from(value);
    std::fs::create_dir_all(&dir).map_err(|source| CheckpointError::Io {
        path: dir.clone(),
        source: std::io::Error::new(
            source.kind(),
            format!("{CACHE_VARIABLE} names a folder that cannot be made: {source}"),
        ),
    })?;
    Ok(Some(dir))
}

/// File name, inside a cache folder, of the refit whose inputs' digest is `inputs`.
pub fn file_name(inputs: u64) -> String {
    format!("refit-{inputs:016x}.pb")
}

/// Path of that file in cache folder `cache`.
pub fn path_in(cache: &Path, inputs: u64) -> PathBuf {
    cache.join(file_name(inputs))
}

/// Writes `bytes` as the snapshot of refit `inputs`, atomically; the temporary file is
/// this process's own, so two processes keeping the same refit cannot mix their bytes.
pub fn write(cache: &Path, inputs: u64, bytes: &[u8]) -> Result<(), CheckpointError> {
    let name = file_name(inputs);
    let temporary = format!("{name}.{}.tmp", std::process::id());
    super::write_through(cache, &name, &temporary, bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_refit_s_file_is_named_by_its_whole_digest() {
        assert_eq!(file_name(0x1f), "refit-000000000000001f.pb");
        assert_eq!(file_name(u64::MAX), "refit-ffffffffffffffff.pb");
        let dir = tempfile::tempdir().expect("temp dir");
        write(dir.path(), 7, b"bytes").expect("written");
        assert_eq!(
            std::fs::read(path_in(dir.path(), 7)).expect("read"),
            b"bytes"
        );
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .expect("listed")
            .map(|e| e.expect("entry").file_name())
            .collect();
        assert_eq!(left.len(), 1, "no temporary file is left: {left:?}");
    }
}

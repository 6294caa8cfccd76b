//! Checkpoints: an experiment's whole search state at a loop boundary, in
//! `checkpoint.pb` (a `poms.v1.Checkpoint`) beside its results, so that `run --resume` and
//! a restarted `serve` carry on exactly where it stopped.
//!
//! Why loop boundaries: between loops the only state is the archive, the counters, the
//! random streams and the operator's model (the autoencoder's weights carry over between
//! refits; Adam restarts at every refit, so no optimiser state is needed). A checkpoint is
//! written with a temporary file, `fsync` and `rename`, after the log and `coverage.csv`
//! were flushed to disk, so the file on disk is always a complete earlier checkpoint and
//! everything it points to is on disk too. The one exception to "loop boundaries" is a
//! refit in progress, which can train for hours: [`refit_file`] keeps its snapshot
//! beside the checkpoint (with Adam's state, which a refit does need mid-way).

pub mod codec;
pub mod refit_cache;
pub mod refit_file;

use std::io::Write;
use std::path::{Path, PathBuf};

use poms_proto::v1;
use prost::Message;

/// File name of the checkpoint inside a results folder.
pub const CHECKPOINT_FILE: &str = "checkpoint.pb";

/// The [`v1::Checkpoint::format_version`] this build writes and reads (2: the manifold
/// operators keep stored errors and a training set, DDE a nine-arm moving-average bandit).
pub const FORMAT_VERSION: u32 = 2;

/// Why a checkpoint could not be written, read or restored.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The failure.
        source: std::io::Error,
    },
    /// There is no checkpoint to resume from.
    #[error(
        "{0} holds no checkpoint: the run stopped before its first loop ended (or never \
         started); start it again with --overwrite"
    )]
    Missing(PathBuf),
    /// The file is not a checkpoint.
    #[error("{path} is not a PoMS checkpoint: {source}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// The failure.
        source: prost::DecodeError,
    },
    /// The checkpoint comes from another format version.
    #[error(
        "the checkpoint has format version {found}; this poms-master reads version {FORMAT_VERSION}"
    )]
    Version {
        /// The version in the file.
        found: u32,
    },
    /// The checkpoint does not fit the experiment it is restored into.
    #[error("the checkpoint does not fit this experiment: {0}")]
    Invalid(String),
}

impl From<crate::manifold::wire::WireError> for CheckpointError {
    fn from(error: crate::manifold::wire::WireError) -> Self {
        Self::Invalid(error.0)
    }
}

/// Path of the checkpoint in results folder `dir`.
pub fn path_in(dir: &Path) -> PathBuf {
    dir.join(CHECKPOINT_FILE)
}

/// Writes `checkpoint` to `dir/checkpoint.pb` atomically: a reader (or a crash) sees the
/// previous checkpoint or this one, never a mix.
pub fn write(dir: &Path, checkpoint: &v1::Checkpoint) -> Result<(), CheckpointError> {
    write_atomically(dir, CHECKPOINT_FILE, &checkpoint.encode_to_vec())
}

/// Writes `bytes` to `dir/name` through a temporary file, `fsync` and `rename`.
pub(crate) fn write_atomically(
    dir: &Path,
    name: &str,
    bytes: &[u8],
) -> Result<(), CheckpointError> {
    write_through(dir, name, &format!("{name}.tmp"), bytes)
}

/// [`write_atomically`] through the temporary file `dir/temporary_name`.
pub(crate) fn write_through(
    dir: &Path,
    name: &str,
    temporary_name: &str,
    bytes: &[u8],
) -> Result<(), CheckpointError> {
    let path = dir.join(name);
    let temporary = dir.join(temporary_name);
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| CheckpointError::Io { path, source }
    };
    let mut file = std::fs::File::create(&temporary).map_err(io(&temporary))?;
    file.write_all(bytes).map_err(io(&temporary))?;
    file.sync_all().map_err(io(&temporary))?;
    drop(file);
    std::fs::rename(&temporary, &path).map_err(io(&path))?;
    // Make the rename itself durable.
    if let Ok(folder) = std::fs::File::open(dir) {
        folder.sync_all().ok();
    }
    Ok(())
}

/// Reads `dir/checkpoint.pb`.
pub fn read(dir: &Path) -> Result<v1::Checkpoint, CheckpointError> {
    read_bounded(dir, u64::MAX)
}

/// Reads `dir/checkpoint.pb`, refusing a file over `most` bytes before reading it: a
/// results folder is input like any other, and a stray multi-gigabyte file must not be
/// loaded whole into the master's memory.
pub fn read_bounded(dir: &Path, most: u64) -> Result<v1::Checkpoint, CheckpointError> {
    use std::io::Read;
    let path = path_in(dir);
    let file = match std::fs::File::open(&path) {
        Ok(file) => file,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(CheckpointError::Missing(dir.to_owned()));
        }
        Err(source) => return Err(CheckpointError::Io { path, source }),
    };
    let io = |source| CheckpointError::Io {
        path: path.clone(),
        source,
    };
    let size = file.metadata().map_err(io)?.len();
    if size > most {
        return Err(CheckpointError::Invalid(format!(
            "{} is {size} bytes, more than the {most} a checkpoint of this spec can hold",
            path.display()
        )));
    }
    let mut bytes = Vec::with_capacity(usize::try_from(size).unwrap_or(0));
    file.take(most).read_to_end(&mut bytes).map_err(io)?;
    let checkpoint =
        v1::Checkpoint::decode(bytes.as_slice()).map_err(|source| CheckpointError::Decode {
            path: path.clone(),
            source,
        })?;
    if checkpoint.format_version != FORMAT_VERSION {
        return Err(CheckpointError::Version {
            found: checkpoint.format_version,
        });
    }
    Ok(checkpoint)
}

/// Removes a run's checkpoint (a served run going back to its start).
pub fn remove(dir: &Path) -> Result<(), CheckpointError> {
    remove_file(&path_in(dir))
}

/// Removes `path` if it exists.
fn remove_file(path: &Path) -> Result<(), CheckpointError> {
    match std::fs::remove_file(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(source) => Err(CheckpointError::Io {
            path: path.to_owned(),
            source,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_checkpoint_reads_back_and_a_foreign_file_is_refused() {
        let dir = tempfile::tempdir().expect("temp dir");
        assert!(matches!(read(dir.path()), Err(CheckpointError::Missing(_))));
        let checkpoint = v1::Checkpoint {
            format_version: FORMAT_VERSION,
            spec_toml: "seed = 1\n".into(),
            evaluations: 42,
            ..Default::default()
        };
        write(dir.path(), &checkpoint).expect("written");
        assert_eq!(read(dir.path()).expect("read"), checkpoint);
        assert!(!dir.path().join(format!("{CHECKPOINT_FILE}.tmp")).exists());

        std::fs::write(path_in(dir.path()), b"\xff\xff\xff not protobuf").expect("overwrite");
        assert!(matches!(
            read(dir.path()),
            Err(CheckpointError::Decode { .. })
        ));

        let old = v1::Checkpoint {
            format_version: FORMAT_VERSION + 1,
            ..Default::default()
        };
        write(dir.path(), &old).expect("written");
        assert!(
            matches!(read(dir.path()), Err(CheckpointError::Version { found }) if found == FORMAT_VERSION + 1)
        );
        assert!(matches!(
            read_bounded(dir.path(), 1),
            Err(CheckpointError::Invalid(message)) if message.contains("more than the 1 ")
        ));
        remove(dir.path()).expect("removed");
        remove(dir.path()).expect("removing twice is fine");
    }
}

//! `refit.pb`: the snapshot of the autoencoder refit an experiment is in (or has just
//! finished), beside its `checkpoint.pb`.
//!
//! A checkpoint is written at a loop boundary, before the next loop's refit; at the
//! `paper` schedule that refit may train for hours, and a run killed during it would train
//! it again from its first epoch. So while a refit trains, its snapshot is written here
//! every [`interval`] (and once when it ends); a resumed run finds the snapshot of the
//! refit it is about to run (the digest of the refit's inputs must match) and continues
//! it, with the bits of an uninterrupted refit. The next checkpoint removes the file.
//! A snapshot is a convenience: one that cannot be written or read is reported and the
//! refit trains from its start, with the same results.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use poms_proto::v1;
use prost::Message;

use super::CheckpointError;
use crate::manifold::snapshot::{RefitKeeper, RefitSnapshot};
use crate::manifold::wire::{SnapshotShape, snapshot_from_wire, snapshot_to_wire};
use crate::operators::RefitStore;

/// File name of the refit snapshot inside a results folder.
pub const REFIT_FILE: &str = "refit.pb";

/// The environment variable that sets [`interval`].
pub const INTERVAL_VARIABLE: &str = "POMS_REFIT_SNAPSHOT_SECS";

/// Seconds between snapshots unless [`INTERVAL_VARIABLE`] says otherwise: a Bipedal-Kicker
/// snapshot (P = 2180, H = 100: 5.5 MB with Adam's moments) took ~20 ms to write, `fsync`
/// (9 ms) and rename on the 2-core VM, so once a minute costs a refit ~0.05%.
pub const DEFAULT_INTERVAL_SECS: u64 = 60;

/// Most seconds [`INTERVAL_VARIABLE`] may ask for (a day).
const MAX_INTERVAL_SECS: u64 = 86_400;

/// [`INTERVAL_VARIABLE`] holds something other than whole seconds in range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "{INTERVAL_VARIABLE} is {0:?}: give whole seconds from 0 (after every epoch) to \
     {MAX_INTERVAL_SECS}"
)]
pub struct IntervalError(String);

/// How long a refit trains between snapshots: [`INTERVAL_VARIABLE`] in whole seconds
/// (0: after every epoch), else [`DEFAULT_INTERVAL_SECS`].
pub fn interval() -> Result<Duration, IntervalError> {
    interval_from(std::env::var_os(INTERVAL_VARIABLE).as_deref())
}

fn interval_from(value: Option<&std::ffi::OsStr>) -> Result<Duration, IntervalError> {
    let Some(value) = value else {
        return Ok(Duration::from_secs(DEFAULT_INTERVAL_SECS));
    };
    value
        .to_str()
        .and_then(|text| text.trim().parse::<u64>().ok())
        .filter(|secs| *secs <= MAX_INTERVAL_SECS)
        .map(Duration::from_secs)
        .ok_or_else(|| IntervalError(value.to_string_lossy().into_owned()))
}

/// Path of the refit snapshot in results folder `dir`.
pub fn path_in(dir: &Path) -> PathBuf {
    dir.join(REFIT_FILE)
}

/// Removes `dir`'s refit snapshot (stale once a later checkpoint exists).
pub fn remove(dir: &Path) -> Result<(), CheckpointError> {
    super::remove_file(&path_in(dir))
}

/// The refit snapshots of the experiment in one results folder, and in the
/// [refit cache](super::refit_cache) when there is one.
#[derive(Debug)]
pub struct RefitFile {
    dir: PathBuf,
    cache: Option<PathBuf>,
    interval: Duration,
    /// Whether a failed write was reported already (once per run is enough).
    warned: AtomicBool,
}

impl RefitFile {
    /// Snapshots in `dir`, every `interval` while a refit trains.
    pub fn new(dir: &Path, interval: Duration) -> Self {
        Self {
            dir: dir.to_owned(),
            cache: None,
            interval,
            warned: AtomicBool::new(false),
        }
    }

    /// The same, also kept in and looked up in the refit cache `cache`.
    pub fn with_cache(self, cache: Option<PathBuf>) -> Self {
        Self { cache, ..self }
    }

    /// The snapshot of `shape`'s refit: the folder's `refit.pb` if it is that refit's,
    /// else the cache's file for it; with where it was found.
    fn read(&self, shape: &SnapshotShape) -> Result<Option<(RefitSnapshot, Found)>, String> {
        let own = path_in(&self.dir);
        let own_problem = match read_snapshot(&own, shape) {
            Ok(Some(snapshot)) => return Ok(Some((snapshot, Found::InFolder(own)))),
            Ok(None) => None,
            Err(problem) => Some(format!("{}: {problem}", own.display())),
        };
        let Some(cache) = &self.cache else {
            return own_problem.map_or(Ok(None), Err);
        };
        if let Some(problem) = own_problem {
            tracing::warn!(%problem, "ignoring the refit snapshot; looking in the refit cache");
        }
        let cached = super::refit_cache::path_in(cache, shape.inputs);
        Ok(read_snapshot(&cached, shape)
            .map_err(|problem| format!("{}: {problem}", cached.display()))?
            .map(|snapshot| (snapshot, Found::InCache(cached))))
    }
}

/// Where a refit's snapshot was found.
enum Found {
    /// The run folder's own `refit.pb`.
    InFolder(PathBuf),
    /// The refit cache's file for it (another folder's run of the same refit, or this
    /// folder's when its own file was unreadable).
    InCache(PathBuf),
}

/// The snapshot in `path` if it is one of `shape`'s refit; `None` if there is no file or
/// it is another refit's.
fn read_snapshot(path: &Path, shape: &SnapshotShape) -> Result<Option<RefitSnapshot>, String> {
    use std::io::Read;
    let file = match std::fs::File::open(path) {
        Ok(file) => file,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e.to_string()),
    };
    // Weights and both Adam moments, the rows' indices and the curves, with room for the
    // framing: anything larger is not a snapshot of this refit.
    let weights = (shape.params * shape.hidden * 2 + shape.hidden * shape.latent * 2) as u64;
    let most = 16 * weights + 8 * shape.rows as u64 + 24 * shape.max_epochs + (1 << 20);
    let mut bytes = Vec::new();
    file.take(most + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| e.to_string())?;
    if bytes.len() as u64 > most {
        return Err(format!(
            "it is larger than the {most} bytes this refit's snapshot can take"
        ));
    }
    let message = v1::RefitSnapshot::decode(bytes.as_slice()).map_err(|e| e.to_string())?;
    if message.inputs != shape.inputs {
        // A snapshot of an earlier refit (a run killed after its refit, say): not ours.
        return Ok(None);
    }
    snapshot_from_wire(&message, shape)
        .map(Some)
        .map_err(|e| e.0)
}

impl RefitKeeper for RefitFile {
    fn interval(&self) -> Duration {
        self.interval
    }

    fn keep(&self, snapshot: &RefitSnapshot) {
        let bytes = snapshot_to_wire(snapshot).encode_to_vec();
        let cached = self.cache.as_deref().map_or(Ok(()), |cache| {
            super::refit_cache::write(cache, snapshot.inputs, &bytes)
        });
        let kept = super::write_atomically(&self.dir, REFIT_FILE, &bytes);
        if let Err(error) = kept.and(cached)
            && !self.warned.swap(true, Ordering::Relaxed)
        {
            tracing::warn!(
                %error,
                "could not keep a snapshot of the refit; a run resumed during it will train it \
                 from its start"
            );
        }
    }
}

impl RefitStore for RefitFile {
    fn load(&self, shape: &SnapshotShape) -> Option<RefitSnapshot> {
        match self.read(shape) {
            Ok(Some((snapshot, found))) => {
                match (&found, snapshot.finished) {
                    (Found::InCache(path), true) => {
                        tracing::info!(path = %path.display(), epochs = snapshot.epochs, "the refit is in the refit cache: taken from it, not trained");
                    }
                    (Found::InFolder(path), true) => {
                        tracing::info!(path = %path.display(), epochs = snapshot.epochs, "the refit had finished before the run stopped: taken from its snapshot");
                    }
                    (Found::InFolder(path) | Found::InCache(path), false) => {
                        tracing::info!(path = %path.display(), epoch = snapshot.epochs, max_epochs = shape.max_epochs, "resuming the refit from its snapshot");
                    }
                }
                Some(snapshot)
            }
            Ok(None) => None,
            Err(problem) => {
                tracing::warn!(%problem, "ignoring the refit snapshot; the refit trains from its start");
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::ffi::OsStr;
    use std::ops::ControlFlow;

    use super::*;
    use crate::manifold::autoencoder::Autoencoder;
    use crate::manifold::planted::planted_manifold;
    use crate::manifold::snapshot::refit_inputs;
    use crate::manifold::train::{Resume, TrainConfig, train_resumable};
    use crate::rng::{Stream, stream};

    /// A 3-epoch refit of a 60-parameter autoencoder on a planted manifold.
    fn tiny_refit() -> (
        Autoencoder,
        Vec<Vec<f32>>,
        TrainConfig,
        rand_chacha::ChaCha8Rng,
    ) {
        let ae = Autoencoder::new(60, 8, 2, &mut stream(1, Stream::Manifold));
        let config = TrainConfig {
            max_epochs: 3,
            ..TrainConfig::fast(8, 0.25)
        };
        (
            ae,
            planted_manifold(32, 2),
            config,
            stream(3, Stream::Manifold),
        )
    }

    fn tiny_refit_shape() -> SnapshotShape {
        let (ae, rows, config, rng) = tiny_refit();
        shape_of(&ae, &rows, &config, &rng)
    }

    fn shape_of(
        ae: &Autoencoder,
        rows: &[Vec<f32>],
        config: &TrainConfig,
        rng: &rand_chacha::ChaCha8Rng,
    ) -> SnapshotShape {
        SnapshotShape {
            inputs: refit_inputs(ae, rows, config, rng),
            rows: rows.len(),
            params: 60,
            hidden: 8,
            latent: 2,
            max_epochs: 3,
        }
    }

    /// Trains [`tiny_refit`] to its end with `keeper` keeping its snapshots.
    fn train_tiny_refit(keeper: &dyn RefitKeeper) -> SnapshotShape {
        let (ae, rows, config, rng) = tiny_refit();
        let shape = shape_of(&ae, &rows, &config, &rng);
        train_resumable(
            &ae,
            &rows,
            &config,
            &mut rng.clone(),
            &mut |_| ControlFlow::Continue(()),
            Some(Resume {
                inputs: shape.inputs,
                from: None,
                keeper,
            }),
        );
        shape
    }

    #[test]
    fn the_interval_is_whole_seconds_and_anything_else_is_refused_by_name() {
        assert_eq!(
            interval_from(None).expect("default"),
            Duration::from_secs(60)
        );
        assert_eq!(
            interval_from(Some(OsStr::new("0"))).expect("0"),
            Duration::ZERO
        );
        assert_eq!(
            interval_from(Some(OsStr::new(" 5 "))).expect("5"),
            Duration::from_secs(5)
        );
        for bad in ["-1", "1.5", "soon", "86401"] {
            let error = interval_from(Some(OsStr::new(bad)))
                .expect_err(bad)
                .to_string();
            assert!(
                error.contains(INTERVAL_VARIABLE) && error.contains(bad),
                "{error}"
            );
        }
    }

    #[test]
    fn a_kept_snapshot_is_found_by_its_own_refit_only_and_a_damaged_file_is_ignored() {
        let dir = tempfile::tempdir().expect("temp dir");
        let file = RefitFile::new(dir.path(), Duration::from_secs(3600));
        let shape = tiny_refit_shape();
        assert_eq!(file.load(&shape), None, "nothing kept yet");
        // The interval is an hour: only the finished refit is kept.
        train_tiny_refit(&file);
        let kept = file.load(&shape).expect("found by its refit");
        assert!(kept.finished && kept.epochs == 3);
        assert!(!dir.path().join("refit.pb.tmp").exists());

        let other = SnapshotShape {
            inputs: shape.inputs ^ 1,
            ..shape
        };
        assert_eq!(
            file.load(&other),
            None,
            "another refit's snapshot is not used"
        );
        std::fs::write(path_in(dir.path()), b"not a snapshot").expect("overwrite");
        assert_eq!(file.load(&shape), None, "a damaged file is ignored");
        remove(dir.path()).expect("removed");
        remove(dir.path()).expect("removing twice is fine");
    }

    #[test]
    fn a_refit_kept_with_a_cache_is_found_by_another_folder_s_run_of_it() {
        let (first, second, cache) = (
            tempfile::tempdir().expect("temp dir"),
            tempfile::tempdir().expect("temp dir"),
            tempfile::tempdir().expect("temp dir"),
        );
        let keeper = RefitFile::new(first.path(), Duration::from_secs(3600))
            .with_cache(Some(cache.path().to_owned()));
        let shape = train_tiny_refit(&keeper);
        let own = keeper.load(&shape).expect("kept in its folder");
        remove(first.path()).expect("the folder's own snapshot removed");
        let elsewhere = RefitFile::new(second.path(), Duration::from_secs(3600))
            .with_cache(Some(cache.path().to_owned()));
        let cached = elsewhere.load(&shape).expect("found in the cache");
        assert!(cached.finished && cached.epochs == 3);
        assert_eq!(
            cached, own,
            "the cache holds the folder's snapshot, bit for bit"
        );
        let without_cache = RefitFile::new(second.path(), Duration::from_secs(3600));
        assert_eq!(without_cache.load(&shape), None, "only through the cache");
        let other = SnapshotShape {
            inputs: shape.inputs ^ 1,
            ..shape
        };
        assert_eq!(elsewhere.load(&other), None, "another refit is not in it");
        std::fs::write(
            crate::checkpoint::refit_cache::path_in(cache.path(), shape.inputs),
            b"damaged",
        )
        .expect("overwrite");
        assert_eq!(elsewhere.load(&shape), None, "a damaged file is ignored");
    }
}

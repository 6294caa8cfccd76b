//! Earlier checkpoints of a served experiment, kept so that it can go back to one taken
//! before a worker found wrong sent its first unchecked answer.
//!
//! `checkpoint.pb` holds only the latest loop. Keeping every loop's copy would cost a
//! checkpoint (an archive of policies) per loop, so the history is thinned: the copy of
//! checkpoint number `i` survives while `i` is a multiple of the largest power of two not
//! above half its distance `d` from the newest one. A copy that is dropped stays dropped
//! (the step only grows with `d`), about two copies per power of two remain (so
//! O(log loops) files), and going back to point `t` lands less than `newest − t`
//! checkpoints before it: a rollback at most doubles the work it has to redo. Going back before the first checkpoint starts the run over, which
//! a pure function of its spec allows. The folder is removed when the run ends.

use std::io;
use std::path::{Path, PathBuf};

/// The history's folder inside a run's results folder.
pub const HISTORY_DIR: &str = "checkpoint-history";

/// A run folder's checkpoint history.
#[derive(Debug, Clone)]
pub struct CheckpointHistory {
    run_dir: PathBuf,
    dir: PathBuf,
}

/// One kept copy: its number in the run and the evaluations it was taken at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct Kept {
    ordinal: u64,
    evaluations: u64,
}

impl Kept {
    fn file_name(self) -> String {
        format!("{:06}-{:012}.pb", self.ordinal, self.evaluations)
    }

    fn parse(name: &str) -> Option<Self> {
        let (ordinal, rest) = name.strip_suffix(".pb")?.split_once('-')?;
        Some(Self {
            ordinal: ordinal.parse().ok()?,
            evaluations: rest.parse().ok()?,
        })
    }
}

/// Whether copy `ordinal` is kept when `newest` is the latest.
fn kept(ordinal: u64, newest: u64) -> bool {
    let distance = newest.saturating_sub(ordinal);
    let half = (distance / 2).max(1);
    let step = 1u64 << (63 - half.leading_zeros());
    ordinal.is_multiple_of(step)
}

impl CheckpointHistory {
    /// The history of the run in `run_dir`.
    pub fn of(run_dir: &Path) -> Self {
        Self {
            run_dir: run_dir.to_owned(),
            dir: run_dir.join(HISTORY_DIR),
        }
    }

    fn list(&self) -> io::Result<Vec<Kept>> {
        let entries = match std::fs::read_dir(&self.dir) {
            Ok(entries) => entries,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(e),
        };
        let mut kept: Vec<Kept> = entries
            .filter_map(Result::ok)
            .filter_map(|e| Kept::parse(&e.file_name().to_string_lossy()))
            .collect();
        kept.sort_unstable();
        Ok(kept)
    }

    /// Copies the run's `checkpoint.pb`, just written at `evaluations`, into the history
    /// and drops the copies the thinning rule no longer keeps.
    pub fn record(&self, evaluations: u64) -> io::Result<()> {
        std::fs::create_dir_all(&self.dir)?;
        let existing = self.list()?;
        let ordinal = existing.last().map_or(0, |k| k.ordinal + 1);
        let new = Kept {
            ordinal,
            evaluations,
        };
        let partial = self.dir.join(format!("{}.partial", new.file_name()));
        std::fs::copy(
            self.run_dir.join(crate::checkpoint::CHECKPOINT_FILE),
            &partial,
        )?;
        std::fs::rename(&partial, self.dir.join(new.file_name()))?;
        for old in existing {
            if !kept(old.ordinal, ordinal) {
                std::fs::remove_file(self.dir.join(old.file_name()))?;
            }
        }
        Ok(())
    }

    /// Puts back, as the run's `checkpoint.pb`, the newest kept copy taken at or before
    /// `mark` evaluations, and forgets the newer ones. Returns its evaluations, or `None`
    /// when there is none: then `checkpoint.pb` is removed and the run starts over.
    pub fn restore(&self, mark: u64) -> io::Result<Option<u64>> {
        let all = self.list()?;
        let target = all.iter().rev().find(|k| k.evaluations <= mark).copied();
        for newer in all.iter().filter(|k| Some(**k) > target) {
            std::fs::remove_file(self.dir.join(newer.file_name()))?;
        }
        let checkpoint = self.run_dir.join(crate::checkpoint::CHECKPOINT_FILE);
        match target {
            Some(copy) => {
                let partial = self
                    .run_dir
                    .join(format!("{}.partial", crate::checkpoint::CHECKPOINT_FILE));
                std::fs::copy(self.dir.join(copy.file_name()), &partial)?;
                std::fs::rename(&partial, &checkpoint)?;
                Ok(Some(copy.evaluations))
            }
            None => {
                match std::fs::remove_file(&checkpoint) {
                    Ok(()) => {}
                    Err(e) if e.kind() == io::ErrorKind::NotFound => {}
                    Err(e) => return Err(e),
                }
                Ok(None)
            }
        }
    }

    /// Removes the history (the run ended).
    pub fn remove(&self) -> io::Result<()> {
        match std::fs::remove_dir_all(&self.dir) {
            Err(e) if e.kind() != io::ErrorKind::NotFound => Err(e),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinning_keeps_few_copies_and_never_brings_one_back() {
        let mut alive: Vec<u64> = Vec::new();
        for newest in 0..200u64 {
            let before: Vec<u64> = alive.clone();
            alive.push(newest);
            alive.retain(|&i| kept(i, newest));
            assert!(alive.iter().all(|i| before.contains(i) || *i == newest));
            // Going back to any point t lands no further before it than t is from newest.
            for t in 0..=newest {
                let back = alive.iter().rev().find(|&&k| k <= t).copied().unwrap_or(0);
                assert!(
                    t - back <= newest - t,
                    "t {t}, newest {newest}, back {back}"
                );
            }
        }
        assert!(
            alive.len() <= 16,
            "{} copies after 200 loops: {alive:?}",
            alive.len()
        );
        assert!(alive.contains(&199) && alive.contains(&0));
    }

    #[test]
    fn restore_takes_the_newest_copy_at_or_before_the_mark() {
        let run = std::env::temp_dir().join(format!("poms-history-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&run);
        std::fs::create_dir_all(&run).expect("run dir");
        let history = CheckpointHistory::of(&run);
        let checkpoint = run.join(crate::checkpoint::CHECKPOINT_FILE);
        for evaluations in [1000u64, 2000, 3000, 4000] {
            std::fs::write(&checkpoint, evaluations.to_string()).expect("write");
            history.record(evaluations).expect("record");
        }
        assert_eq!(history.restore(3500).expect("restore"), Some(3000));
        assert_eq!(std::fs::read_to_string(&checkpoint).expect("read"), "3000");
        assert_eq!(history.restore(500).expect("restore"), None);
        assert!(!checkpoint.exists(), "starts over");
        history.remove().expect("remove");
        assert!(!run.join(HISTORY_DIR).exists());
        let _ = std::fs::remove_dir_all(&run);
    }
}

//! The MAP-Elites grid archive.
//!
//! One elite per cell. The paper searches for diversity only, so when a newcomer lands in
//! a filled cell it replaces the incumbent on a fair coin flip drawn from the archive's
//! own random stream.

use poms_envs::{DescriptorAxis, Evaluation, Status};
use rand::RngExt;

use crate::rng::ChaCha8Rng;

/// A policy kept in the archive.
#[derive(Debug, Clone, PartialEq)]
pub struct Elite {
    /// Flat policy parameters.
    pub params: Vec<f32>,
    /// Raw descriptor it produced.
    pub descriptor: Vec<f32>,
}

/// What happened to one candidate offered to the archive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Insertion {
    /// It filled an empty cell.
    NewCell { cell: usize },
    /// It won the coin flip against the incumbent.
    Replaced { cell: usize },
    /// It lost the coin flip; the incumbent stays.
    Kept { cell: usize },
    /// Its evaluation failed (diverged or invalid input); nothing changed.
    Failed,
}

impl Insertion {
    /// The cell it landed in, if the evaluation succeeded.
    pub fn cell(self) -> Option<usize> {
        match self {
            Insertion::NewCell { cell }
            | Insertion::Replaced { cell }
            | Insertion::Kept { cell } => Some(cell),
            Insertion::Failed => None,
        }
    }

    /// Whether the archive now holds this candidate.
    pub fn inserted(self) -> bool {
        matches!(self, Insertion::NewCell { .. } | Insertion::Replaced { .. })
    }
}

/// A grid archive over the descriptor axes of one environment.
#[derive(Debug, Clone)]
pub struct GridArchive {
    axes: Vec<DescriptorAxis>,
    cells: Vec<Option<Elite>>,
    /// Filled cell indices in the order they were first filled: uniform selection draws
    /// from here, and the order is part of the deterministic state.
    filled: Vec<usize>,
    /// Per cell, the number of the change that last wrote it (0: never written), so that
    /// what operators derive from an elite can be memoised until the elite changes.
    revisions: Vec<u64>,
    /// Changes so far.
    changes: u64,
}

impl GridArchive {
    /// An empty archive over `axes` (row-major cell index, first axis slowest).
    pub fn new(axes: &[DescriptorAxis]) -> Self {
        let cell_count = axes.iter().map(|a| a.bins).product();
        Self {
            axes: axes.to_vec(),
            cells: vec![None; cell_count],
            filled: Vec::new(),
            revisions: vec![0; cell_count],
            changes: 0,
        }
    }

    /// The grid's axes.
    pub fn axes(&self) -> &[DescriptorAxis] {
        &self.axes
    }

    /// Total number of cells.
    pub fn cell_count(&self) -> usize {
        self.cells.len()
    }

    /// Number of filled cells.
    pub fn filled_count(&self) -> usize {
        self.filled.len()
    }

    /// Filled cells / total cells.
    pub fn coverage(&self) -> f64 {
        self.filled.len() as f64 / self.cells.len() as f64
    }

    /// Filled cell indices, in the order they were first filled.
    pub fn filled_cells(&self) -> &[usize] {
        &self.filled
    }

    /// The elite of `cell`, if any.
    pub fn get(&self, cell: usize) -> Option<&Elite> {
        self.cells.get(cell).and_then(Option::as_ref)
    }

    /// Which write put the current elite of `cell` there: different for every elite a cell
    /// has held in this archive (0 for a cell never written or off the grid).
    pub fn revision(&self, cell: usize) -> u64 {
        self.revisions.get(cell).copied().unwrap_or(0)
    }

    fn touch(&mut self, cell: usize) {
        self.changes += 1;
        self.revisions[cell] = self.changes;
    }

    /// The bins of `descriptor` on each axis, or `None` when it has the wrong length or a
    /// non-finite value.
    pub fn bins_of(&self, descriptor: &[f32]) -> Option<Vec<usize>> {
        if descriptor.len() != self.axes.len() {
            return None;
        }
        self.axes
            .iter()
            .zip(descriptor)
            .map(|(axis, value)| axis.bin(*value))
            .collect()
    }

    /// The row-major cell index of `descriptor`.
    pub fn cell_of(&self, descriptor: &[f32]) -> Option<usize> {
        let bins = self.bins_of(descriptor)?;
        Some(
            self.axes
                .iter()
                .zip(bins)
                .fold(0, |index, (axis, bin)| index * axis.bins + bin),
        )
    }

    /// The per-axis bins of a cell index (inverse of [`Self::cell_of`]'s indexing).
    pub fn bins_of_cell(&self, mut cell: usize) -> Vec<usize> {
        let mut bins = vec![0; self.axes.len()];
        for (slot, axis) in bins.iter_mut().zip(&self.axes).rev() {
            *slot = cell % axis.bins;
            cell /= axis.bins;
        }
        bins
    }

    /// Puts `elite` into `cell` without a coin flip (replaying a log: the log says who
    /// won). Returns whether the cell was empty; `None` when `cell` is off the grid.
    pub fn place(&mut self, cell: usize, elite: Elite) -> Option<bool> {
        let slot = self.cells.get_mut(cell)?;
        let was_empty = slot.is_none();
        *slot = Some(elite);
        if was_empty {
            self.filled.push(cell);
        }
        self.touch(cell);
        Some(was_empty)
    }

    /// Offers one evaluated candidate. The coin flip is drawn only on a collision, so the
    /// archive's stream advances identically in every run of the same experiment.
    pub fn offer(
        &mut self,
        params: &[f32],
        evaluation: &Evaluation,
        rng: &mut ChaCha8Rng,
    ) -> Insertion {
        if evaluation.status != Status::Ok {
            return Insertion::Failed;
        }
        let Some(cell) = self.cell_of(&evaluation.descriptor) else {
            return Insertion::Failed;
        };
        let elite = || Elite {
            params: params.to_vec(),
            descriptor: evaluation.descriptor.clone(),
        };
        let insertion = match &mut self.cells[cell] {
            slot @ None => {
                *slot = Some(elite());
                self.filled.push(cell);
                Insertion::NewCell { cell }
            }
            Some(incumbent) => {
                if rng.random_bool(0.5) {
                    *incumbent = elite();
                    Insertion::Replaced { cell }
                } else {
                    Insertion::Kept { cell }
                }
            }
        };
        if insertion.inserted() {
            self.touch(cell);
        }
        insertion
    }
}

/// Archives for unit tests: one descriptor axis of 100 cells, [0, 100).
#[cfg(test)]
pub(crate) mod testing {
    use super::*;

    /// The axis of [`line_archive`].
    pub const LINE: [DescriptorAxis; 1] = [DescriptorAxis {
        name: "x",
        low: 0.0,
        high: 100.0,
        bins: 100,
    }];

    /// Offers `params` to cell `cell` of a [`LINE`] archive.
    pub fn offer_at(
        archive: &mut GridArchive,
        cell: usize,
        params: &[f32],
        rng: &mut ChaCha8Rng,
    ) -> Insertion {
        let evaluation = Evaluation {
            status: Status::Ok,
            steps: 1,
            descriptor: vec![cell as f32 + 0.5],
        };
        archive.offer(params, &evaluation, rng)
    }

    /// A [`LINE`] archive with row i in cell i.
    pub fn line_archive(rows: &[Vec<f32>]) -> GridArchive {
        let mut archive = GridArchive::new(&LINE);
        let mut rng = crate::rng::stream(0, crate::rng::Stream::Archive);
        for (cell, row) in rows.iter().enumerate() {
            offer_at(&mut archive, cell, row, &mut rng);
        }
        archive
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Stream, stream};

    const AXES: [DescriptorAxis; 2] = [
        DescriptorAxis {
            name: "a",
            low: 0.0,
            high: 1.0,
            bins: 4,
        },
        DescriptorAxis {
            name: "b",
            low: -1.0,
            high: 1.0,
            bins: 5,
        },
    ];

    fn ok(descriptor: Vec<f32>) -> Evaluation {
        Evaluation {
            status: Status::Ok,
            steps: 1,
            descriptor,
        }
    }

    #[test]
    fn cell_indexing_round_trips() {
        let archive = GridArchive::new(&AXES);
        assert_eq!(archive.cell_count(), 20);
        let cell = archive.cell_of(&[0.6, 0.1]).expect("in range");
        assert_eq!(archive.bins_of_cell(cell), vec![2, 2]);
        assert_eq!(cell, 2 * 5 + 2);
        assert_eq!(archive.cell_of(&[0.6]), None);
        assert_eq!(archive.cell_of(&[f32::NAN, 0.0]), None);
    }

    #[test]
    fn collisions_replace_about_half_the_time() {
        let mut archive = GridArchive::new(&AXES);
        let mut rng = stream(1, Stream::Archive);
        let first = archive.offer(&[0.0], &ok(vec![0.1, 0.1]), &mut rng);
        assert!(matches!(first, Insertion::NewCell { .. }));
        let mut replaced = 0;
        for i in 0..2000 {
            let outcome = archive.offer(&[i as f32], &ok(vec![0.1, 0.1]), &mut rng);
            replaced += usize::from(outcome.inserted());
        }
        assert!((900..1100).contains(&replaced), "replaced {replaced}/2000");
        assert_eq!(archive.filled_count(), 1);
        assert!((archive.coverage() - 0.05).abs() < 1e-12);
    }

    #[test]
    fn failed_evaluations_change_nothing() {
        let mut archive = GridArchive::new(&AXES);
        let mut rng = stream(1, Stream::Archive);
        let failed = Evaluation {
            status: Status::Diverged,
            steps: 3,
            descriptor: vec![],
        };
        assert_eq!(archive.offer(&[1.0], &failed, &mut rng), Insertion::Failed);
        assert_eq!(
            archive.offer(&[1.0], &ok(vec![f32::NAN, 0.0]), &mut rng),
            Insertion::Failed
        );
        assert_eq!(archive.filled_count(), 0);
    }

    #[test]
    fn a_cell_s_revision_changes_exactly_when_its_elite_does() {
        let mut archive = GridArchive::new(&AXES);
        let mut rng = stream(1, Stream::Archive);
        let cell = archive.cell_of(&[0.1, 0.1]).expect("in range");
        assert_eq!(archive.revision(cell), 0);
        archive.offer(&[0.0], &ok(vec![0.1, 0.1]), &mut rng);
        let mut seen = vec![archive.revision(cell)];
        for i in 0..50 {
            let before = archive.revision(cell);
            let outcome = archive.offer(&[i as f32], &ok(vec![0.1, 0.1]), &mut rng);
            let after = archive.revision(cell);
            assert_eq!(
                outcome.inserted(),
                after != before,
                "offer {i}: {outcome:?}"
            );
            if outcome.inserted() {
                assert!(!seen.contains(&after), "revision {after} reused");
                seen.push(after);
            }
        }
        let other = archive.cell_of(&[0.9, 0.9]).expect("in range");
        archive.place(
            other,
            Elite {
                params: vec![1.0],
                descriptor: vec![0.9, 0.9],
            },
        );
        assert!(!seen.contains(&archive.revision(other)));
        assert_eq!(archive.revision(usize::MAX), 0);
    }
}

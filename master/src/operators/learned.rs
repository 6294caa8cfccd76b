//! The learned state shared by the manifold-based operators (PoMS family and DDE): the
//! manifold, what it is trained on, and the reconstruction errors region-based mixing reads.
//!
//! Two readings of the paper sit side by side, chosen in the spec:
//! - training set: the archive's elites at each refit (paper, "all the policy parameters from
//!   the collection"), or one policy per ever-filled cell kept from the first refit after the
//!   cell was filled (the authors' code, `filter_mbd`; schedule `authors`);
//! - mixing errors: every parent re-scored under the current model, squared, against the
//!   archive's mean right after the refit (paper, Algorithm 2), or each elite's L2 error stored
//!   once when it was inserted, 0 for a latent child, against the mean stored error at the
//!   start of the loop (the authors' code, `_get_sample_recn_error`, `ls_mape_mix_region`).

use std::collections::{HashMap, HashSet};
use std::ops::ControlFlow;
use std::sync::Arc;

use poms_proto::{pack_f32, unpack_f32, v1};

use super::{
    Candidate, Origin, RefitDetail, RefitReport, RefitStore, RefitWatcher, RemoteSnapshots,
    RemoteTrainer,
};
use crate::archive::{GridArchive, Insertion};
use crate::checkpoint::{CheckpointError, codec};
use crate::config::{LatentSpread, ManifoldSettings, Mixing, MixingErrors};
use crate::manifold::Manifold;
use crate::manifold::autoencoder::Autoencoder;
use crate::manifold::pca::Pca;
use crate::manifold::snapshot::RefitSnapshot;
use crate::manifold::train::{Resume, TrainingSet, train_resumable};
use crate::manifold::wire::SnapshotShape;
use crate::rng::ChaCha8Rng;

/// Which manifold is learnt.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ManifoldKind {
    /// The autoencoder, trained with burn's arithmetic; weights carry over between refits.
    Autoencoder,
    /// PCA, refit from scratch.
    Pca,
}

/// A parent as the current manifold sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct ParentCode {
    /// z = E(θ).
    pub z: Vec<f64>,
    /// ‖θ − D(E(θ))‖².
    pub squared_error: f64,
}

/// The learned state of one manifold-based operator.
#[derive(Debug, Clone)]
pub struct LearnedManifold {
    kind: ManifoldKind,
    settings: ManifoldSettings,
    params: usize,
    ae: Option<Autoencoder>,
    pca: Option<Pca>,
    /// ε_recn of region-based mixing, set at every refit (see the module docs).
    pub threshold: f64,
    /// Per-dimension variances of PoMS-no-jacobian's latent noise, from the training set's
    /// latent codes at the last refit (their range, or their standard deviation squared).
    pub spread: Vec<f64>,
    /// cell → (the elite's archive revision, its code) under the current manifold. Parents
    /// are drawn from the same archive thousands of times per loop; encoding and decoding
    /// them was most of a PoMS iteration's time outside rollouts. Cleared at every refit.
    codes: HashMap<usize, (u64, ParentCode)>,
    /// `at-insertion` mixing: cell → its elite's stored ‖θ − D(E(θ))‖.
    stored: HashMap<usize, f64>,
    /// `authors` training set: (cell, policy) in the order cells joined it.
    training_set: Vec<(usize, Vec<f32>)>,
    /// The cells of `training_set`.
    training_cells: HashSet<usize>,
    /// Who hears each refit's epochs, if anyone.
    watcher: Option<RefitWatcher>,
    /// Where autoencoder refits are offered before they are trained here, if anywhere.
    trainer: Option<Arc<dyn RemoteTrainer>>,
    /// Where snapshots of autoencoder refits are kept and found, if anywhere.
    store: Option<Arc<dyn RefitStore>>,
}

impl LearnedManifold {
    /// Nothing learnt yet.
    pub fn new(kind: ManifoldKind, settings: ManifoldSettings, params: usize) -> Self {
        Self {
            kind,
            settings,
            params,
            ae: None,
            pca: None,
            threshold: f64::INFINITY,
            spread: Vec::new(),
            codes: HashMap::new(),
            stored: HashMap::new(),
            training_set: Vec::new(),
            training_cells: HashSet::new(),
            watcher: None,
            trainer: None,
            store: None,
        }
    }

    /// Keeps snapshots of every later autoencoder refit in `store`, and continues a refit
    /// from the snapshot of it found there (rather than offering it to a trainer).
    pub fn keep_in(&mut self, store: Arc<dyn RefitStore>) {
        self.store = Some(store);
    }

    /// Offers every later autoencoder refit to `trainer`.
    pub fn train_on(&mut self, trainer: Arc<dyn RemoteTrainer>) {
        self.trainer = Some(trainer);
    }

    /// Reports every later refit's epochs to `watcher`.
    pub fn watch(&mut self, watcher: RefitWatcher) {
        self.watcher = Some(watcher);
    }

    /// The settings this manifold was built with.
    pub fn settings(&self) -> &ManifoldSettings {
        &self.settings
    }

    /// The current manifold, once one has been fit.
    pub fn get(&self) -> Option<&dyn Manifold> {
        match self.kind {
            ManifoldKind::Autoencoder => self.ae.as_ref().map(|m| m as &dyn Manifold),
            ManifoldKind::Pca => self.pca.as_ref().map(|m| m as &dyn Manifold),
        }
    }

    /// The stored error of `cell`'s elite (`at-insertion` mixing), if it has been scored.
    pub fn stored_error(&self, cell: usize) -> Option<f64> {
        self.stored.get(&cell).copied()
    }

    /// The rows the next refit trains on, in order.
    fn training_rows(&mut self, archive: &GridArchive) -> Vec<Vec<f32>> {
        let elites = archive
            .filled_cells()
            .iter()
            .filter_map(|c| archive.get(*c).map(|e| (*c, &e.params)));
        match self.settings.training_set {
            TrainingSet::Archive => elites.map(|(_, p)| p.clone()).collect(),
            TrainingSet::FirstPerCell => {
                for (cell, params) in elites {
                    if self.training_cells.insert(cell) {
                        self.training_set.push((cell, params.clone()));
                    }
                }
                self.training_set.iter().map(|(_, p)| p.clone()).collect()
            }
        }
    }

    /// Refits on the training set; `None` if it holds fewer than two policies.
    pub fn refit(&mut self, archive: &GridArchive, rng: &mut ChaCha8Rng) -> Option<RefitReport> {
        let data = self.training_rows(archive);
        if data.len() < 2 {
            return None;
        }
        let mut report = match self.kind {
            ManifoldKind::Autoencoder => self.train_autoencoder(&data, rng),
            ManifoldKind::Pca => self.fit_pca(&data, rng),
        };
        let scoring = std::time::Instant::now();
        self.codes.clear();
        let cells: Vec<usize> = archive.filled_cells().to_vec();
        let rows: Vec<&[f32]> = cells
            .iter()
            .filter_map(|c| archive.get(*c).map(|e| e.params.as_slice()))
            .collect();
        let archive_codes = self.score(&rows);
        for (cell, code) in cells.iter().zip(&archive_codes) {
            self.codes
                .insert(*cell, (archive.revision(*cell), code.clone()));
        }
        self.spread = match self.settings.training_set {
            TrainingSet::Archive => spread(&archive_codes, self.settings.latent_spread),
            TrainingSet::FirstPerCell => {
                let rows: Vec<&[f32]> = data.iter().map(Vec::as_slice).collect();
                spread(&self.score(&rows), self.settings.latent_spread)
            }
        };
        self.threshold = match self.settings.mixing_errors {
            MixingErrors::Rescored => mean(archive_codes.iter().map(|c| c.squared_error)),
            MixingErrors::AtInsertion => {
                // Elites inserted before any model existed are scored by the first one.
                for (cell, code) in cells.iter().zip(&archive_codes) {
                    self.stored
                        .entry(*cell)
                        .or_insert_with(|| code.squared_error.sqrt());
                }
                mean(cells.iter().filter_map(|c| self.stored.get(c).copied()))
            }
        };
        if report.test_loss.is_nan() {
            // PCA: report the archive's mean squared reconstruction error instead.
            report.test_loss = mean(archive_codes.iter().map(|c| c.squared_error));
        }
        // The refit's time includes scoring the archive under the new model.
        if let Some(detail) = report.detail.as_mut() {
            Arc::make_mut(detail).seconds += scoring.elapsed().as_secs_f64();
        }
        Some(report)
    }

    fn train_autoencoder(&mut self, data: &[Vec<f32>], rng: &mut ChaCha8Rng) -> RefitReport {
        let s = &self.settings;
        let first = self.ae.is_none();
        let current = self
            .ae
            .take()
            .unwrap_or_else(|| Autoencoder::new(self.params, s.hidden_size, s.latent_size, rng));
        let mut config = s.train;
        if first && !config.hold_out_first_refit {
            config.test_share = 0.0;
        }
        let watcher = self.watcher.clone();
        let mut on_epoch = |progress| {
            watcher
                .as_ref()
                .map_or(ControlFlow::Continue(()), |w| w.notify(progress))
        };
        let started = std::time::Instant::now();
        // A refit interrupted earlier continues from its snapshot, here or elsewhere.
        let kept = self.store.as_deref().map(|store| {
            let shape = SnapshotShape::of_refit(&current, data, &config, rng);
            let from = store.load(&shape);
            (store, shape, from)
        });
        let earlier_seconds = kept
            .as_ref()
            .and_then(|(_, _, from)| from.as_ref())
            .map_or(0.0, |snapshot| snapshot.seconds);
        // A refit already finished in its snapshot has nothing left to send anywhere.
        let finished = kept
            .as_ref()
            .and_then(|(_, _, from)| from.as_ref())
            .is_some_and(|from| from.finished);
        let trainer = self.trainer.as_ref().filter(|_| !finished);
        let elsewhere = trainer.and_then(|trainer| {
            let snapshots = kept.as_ref().map(|(store, shape, from)| RemoteSnapshots {
                shape: *shape,
                from: from.as_ref(),
                keeper: *store,
            });
            trainer.train(&current, data, &config, rng, &mut on_epoch, snapshots)
        });
        let (trained, report) = match (elsewhere, kept) {
            (Some((trained, report, after)), kept) => {
                *rng = after;
                if let Some((store, shape, _)) = kept {
                    let seconds = earlier_seconds + started.elapsed().as_secs_f64();
                    store.keep(&RefitSnapshot::finished(
                        shape.inputs,
                        &trained,
                        &report,
                        rng,
                        seconds,
                    ));
                }
                (trained, report)
            }
            (None, kept) => {
                let tried_elsewhere = trainer.is_some();
                let resume = kept.map(|(store, shape, from)| Resume {
                    inputs: shape.inputs,
                    // A worker that went away may have left a later snapshot.
                    from: if tried_elsewhere {
                        store.load(&shape)
                    } else {
                        from
                    },
                    keeper: store,
                });
                train_resumable(&current, data, &config, rng, &mut on_epoch, resume)
            }
        };
        let last = [report.train_curve.last(), report.test_curve.last()];
        if last.into_iter().flatten().any(|loss| !loss.is_finite()) {
            tracing::warn!(
                epoch = report.epochs,
                rows = data.len(),
                "the refit's loss overflowed: it ended at this epoch, with the weights from \
                 before it"
            );
        }
        let detail = RefitDetail {
            train_curve: report.train_curve.iter().map(|v| *v as f32).collect(),
            test_curve: report.test_curve.iter().map(|v| *v as f32).collect(),
            weights: trained.flat_weights(),
            rows: data.len(),
            seconds: earlier_seconds + started.elapsed().as_secs_f64(),
            earlier_seconds,
        };
        self.ae = Some(trained);
        RefitReport {
            test_loss: report.test_loss,
            epochs: report.epochs,
            detail: Some(Arc::new(detail)),
        }
    }

    fn fit_pca(&mut self, data: &[Vec<f32>], rng: &mut ChaCha8Rng) -> RefitReport {
        let started = std::time::Instant::now();
        let pca = Pca::fit(data, self.settings.latent_size, rng);
        let weights = pca
            .mean
            .iter()
            .chain(&pca.basis.data)
            .map(|v| *v as f32)
            .collect();
        self.pca = Some(pca);
        RefitReport {
            test_loss: f64::NAN,
            epochs: 0,
            detail: Some(Arc::new(RefitDetail {
                weights,
                rows: data.len(),
                seconds: started.elapsed().as_secs_f64(),
                ..RefitDetail::default()
            })),
        }
    }

    /// The codes of `rows` under the current manifold (empty without one), in batches: every
    /// row's result is independent of its batch, so batching never changes a bit.
    fn score(&self, rows: &[&[f32]]) -> Vec<ParentCode> {
        self.get()
            .map_or_else(Vec::new, |manifold| score_rows(manifold, rows))
    }

    /// Each parent (cell, archive revision, parameters) as the current manifold sees it;
    /// `None` for all before anything has been fit. Memoised per elite until the next refit.
    pub fn parent_codes(&mut self, parents: &[(usize, u64, &[f32])]) -> Vec<Option<ParentCode>> {
        if self.get().is_none() {
            return vec![None; parents.len()];
        }
        let mut misses: Vec<(usize, u64, &[f32])> = Vec::new();
        for &(cell, revision, params) in parents {
            let known = self.codes.get(&cell).is_some_and(|(r, _)| *r == revision);
            if !known && !misses.iter().any(|(c, _, _)| *c == cell) {
                misses.push((cell, revision, params));
            }
        }
        if !misses.is_empty() {
            let rows: Vec<&[f32]> = misses.iter().map(|(_, _, p)| *p).collect();
            for ((cell, revision, _), code) in misses.iter().zip(self.score(&rows)) {
                self.codes.insert(*cell, (*revision, code));
            }
        }
        parents
            .iter()
            .map(|(cell, _, _)| self.codes.get(cell).map(|(_, code)| code.clone()))
            .collect()
    }

    /// Which parents are mutated in latent space (the rest in parameter space), given their
    /// codes: every parent with a code under `latent` mixing; under `region` mixing, those
    /// that reconstruct well enough (see the module docs for the two error rules).
    pub fn latent_parents(
        &self,
        parents: &[(usize, u64, &[f32])],
        codes: &[Option<ParentCode>],
    ) -> Vec<bool> {
        let with_code = |i: usize| codes.get(i).is_some_and(Option::is_some);
        let latent: Vec<bool> = match (self.settings.mixing, self.settings.mixing_errors) {
            (Mixing::Latent, _) => (0..parents.len()).map(with_code).collect(),
            (Mixing::Region, MixingErrors::Rescored) => codes
                .iter()
                .map(|c| c.as_ref().is_some_and(|c| c.squared_error < self.threshold))
                .collect(),
            (Mixing::Region, MixingErrors::AtInsertion) => {
                let mut high: Vec<bool> = parents
                    .iter()
                    .map(|(cell, _, _)| self.stored.get(cell).is_none_or(|e| *e > self.threshold))
                    .collect();
                // As the authors' code: at least one child goes to parameter space, and
                // (checked after that) at least one to latent space.
                if !high.iter().any(|h| *h)
                    && let Some(first) = high.first_mut()
                {
                    *first = true;
                }
                if high.iter().all(|h| *h)
                    && let Some(last) = high.last_mut()
                {
                    *last = false;
                }
                high.iter()
                    .enumerate()
                    .map(|(i, h)| !h && with_code(i))
                    .collect()
            }
        };
        latent
    }

    /// Hears an iteration's outcomes (candidate order): under `at-insertion` mixing, every
    /// newly inserted elite's error is stored, 0 for a latent child (its parameters are D(z′)
    /// and it carries z′), ‖θ − D(E(θ))‖ under the current model otherwise, and nothing
    /// before any model exists (the next refit scores it).
    pub fn record_insertions(&mut self, candidates: &[Candidate], outcomes: &[Insertion]) {
        if self.settings.mixing_errors != MixingErrors::AtInsertion {
            return;
        }
        let inserted: Vec<(usize, &Candidate)> = candidates
            .iter()
            .zip(outcomes)
            .filter_map(|(c, o)| match o {
                Insertion::NewCell { cell } | Insertion::Replaced { cell } => Some((*cell, c)),
                Insertion::Kept { .. } | Insertion::Failed => None,
            })
            .collect();
        let scored_rows: Vec<&[f32]> = inserted
            .iter()
            .filter(|(_, c)| c.origin != Origin::LatentSpace)
            .map(|(_, c)| c.params.as_slice())
            .collect();
        let mut scores = self.score(&scored_rows).into_iter();
        let has_model = self.get().is_some();
        for (cell, candidate) in inserted {
            let error = if candidate.origin == Origin::LatentSpace {
                Some(0.0)
            } else {
                scores.next().map(|code| code.squared_error.sqrt())
            };
            match error {
                Some(e) if has_model => {
                    self.stored.insert(cell, e);
                }
                _ => {
                    self.stored.remove(&cell);
                }
            }
        }
    }

    /// Writes the learned state into `state` (for a checkpoint).
    pub fn save(&self, state: &mut v1::OperatorState) {
        state.autoencoder = self
            .ae
            .as_ref()
            .map(codec::autoencoder_to_wire)
            .unwrap_or_default();
        state.pca = self.pca.as_ref().map(codec::pca_to_wire);
        state.threshold = Some(self.threshold);
        state.spread = self.spread.clone();
        let mut stored: Vec<v1::StoredError> = self
            .stored
            .iter()
            .map(|(cell, error)| v1::StoredError {
                cell: *cell as u64,
                error: *error,
            })
            .collect();
        stored.sort_by_key(|s| s.cell);
        state.stored_errors = stored;
        state.training_set = self
            .training_set
            .iter()
            .map(|(cell, params)| {
                let mut bytes = Vec::with_capacity(params.len() * 4);
                pack_f32(params, &mut bytes);
                v1::TrainingRow {
                    cell: *cell as u64,
                    params: bytes,
                }
            })
            .collect();
    }

    /// Restores what [`LearnedManifold::save`] wrote.
    pub fn restore(&mut self, state: &v1::OperatorState) -> Result<(), CheckpointError> {
        let s = &self.settings;
        self.ae = if state.autoencoder.is_empty() {
            None
        } else {
            Some(codec::autoencoder_from_wire(
                &state.autoencoder,
                self.params,
                s.hidden_size,
                s.latent_size,
            )?)
        };
        self.pca = state
            .pca
            .as_ref()
            .map(|p| codec::pca_from_wire(p, self.params))
            .transpose()?;
        if self.kind == ManifoldKind::Autoencoder && self.pca.is_some()
            || self.kind == ManifoldKind::Pca && self.ae.is_some()
        {
            return Err(CheckpointError::Invalid(
                "the checkpoint holds another kind of manifold than this algorithm learns".into(),
            ));
        }
        let latent = self.settings.latent_size;
        if !state.spread.is_empty() && state.spread.len() != latent {
            return Err(CheckpointError::Invalid(format!(
                "the latent spread has {} dimensions in the checkpoint, the spec's latent size is {latent}",
                state.spread.len()
            )));
        }
        let cell = |c: u64| {
            usize::try_from(c).map_err(|_| CheckpointError::Invalid("cell index overflows".into()))
        };
        let mut stored = HashMap::with_capacity(state.stored_errors.len());
        for s in &state.stored_errors {
            stored.insert(cell(s.cell)?, s.error);
        }
        let mut training_set = Vec::with_capacity(state.training_set.len());
        let mut training_cells = HashSet::with_capacity(state.training_set.len());
        for row in &state.training_set {
            let c = cell(row.cell)?;
            let params = unpack_f32(&row.params, self.params).map_err(|e| {
                CheckpointError::Invalid(format!("training-set policy of cell {c}: {e}"))
            })?;
            if !training_cells.insert(c) {
                return Err(CheckpointError::Invalid(format!(
                    "cell {c} is twice in the training set"
                )));
            }
            training_set.push((c, params));
        }
        self.threshold = state.threshold.unwrap_or(f64::INFINITY);
        self.spread = state.spread.clone();
        self.stored = stored;
        self.training_set = training_set;
        self.training_cells = training_cells;
        // Rebuilt lazily under the restored manifold (same values: it is a memo).
        self.codes.clear();
        Ok(())
    }
}

/// The per-dimension variances of latent noise from a set of codes.
fn spread(codes: &[ParentCode], rule: LatentSpread) -> Vec<f64> {
    let Some(m) = codes.first().map(|c| c.z.len()) else {
        return Vec::new();
    };
    (0..m)
        .map(|i| {
            let values = codes.iter().map(|c| c.z[i]);
            match rule {
                LatentSpread::Range => {
                    let (low, high) = values
                        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
                            (l.min(v), h.max(v))
                        });
                    (high - low).max(0.0)
                }
                LatentSpread::Std => {
                    let mu = mean(values.clone());
                    mean(values.map(|v| (v - mu).powi(2)))
                }
            }
        })
        .collect()
}

/// Each row as `manifold` sees it: its code and its squared reconstruction error, the
/// figures region-based mixing compares (`poms-master lineage` re-scores with it too).
pub fn score_rows(manifold: &dyn Manifold, rows: &[&[f32]]) -> Vec<ParentCode> {
    let mut out = Vec::with_capacity(rows.len());
    for chunk in rows.chunks(1024) {
        let zs = manifold.encode_batch(chunk);
        let backs = manifold.decode_batch(&zs);
        for ((row, back), z) in chunk.iter().zip(&backs).zip(zs) {
            out.push(ParentCode {
                z,
                squared_error: squared_distance(row, back),
            });
        }
    }
    out
}

/// The mean of `values` (infinite when there are none: no parent is below it), as the
/// mixing threshold ε_recn is set.
pub fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 {
        f64::INFINITY
    } else {
        sum / n as f64
    }
}

/// ‖a − b‖², summed in f64.
pub(crate) fn squared_distance(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrainSchedule;
    use crate::manifold::planted::planted_manifold;
    use crate::rng::{Stream, stream};

    const P: usize = 60;

    fn settings(mixing_errors: MixingErrors, schedule: TrainSchedule) -> ManifoldSettings {
        let mut train = schedule.train_config(16, 0.3);
        train.max_epochs = 3;
        ManifoldSettings {
            hidden_size: 16,
            latent_size: 3,
            sigma_theta: 0.1,
            latent_covariance: crate::manifold::LatentCovariance::Paper,
            train,
            training_set: schedule.training_set(),
            mixing_errors,
            mixing: Mixing::Region,
            latent_spread: LatentSpread::Range,
        }
    }

    use crate::archive::testing::{line_archive as archive_of, offer_at as put};

    fn child(params: Vec<f32>, origin: Origin) -> Candidate {
        Candidate {
            params,
            parent: Some(0),
            origin,
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-4 * (1.0 + b.abs())
    }

    #[test]
    fn at_insertion_errors_are_stored_once_and_a_latent_child_stores_zero() {
        let rows = planted_manifold(30, 1);
        let archive = archive_of(&rows[..20]);
        let mut learned = LearnedManifold::new(
            ManifoldKind::Autoencoder,
            settings(MixingErrors::AtInsertion, TrainSchedule::Fast),
            P,
        );
        // Before any model, nothing can be scored.
        let early = [child(rows[25].clone(), Origin::ParameterSpace)];
        learned.record_insertions(&early, &[Insertion::NewCell { cell: 40 }]);
        assert_eq!(learned.stored_error(40), None);

        let mut rng = stream(1, Stream::Manifold);
        learned.refit(&archive, &mut rng).expect("refits");
        // The first refit scores every elite: ‖θ − D(E(θ))‖, not squared.
        let manifold = learned.get().expect("fit");
        for (cell, row) in rows[..20].iter().enumerate() {
            let want = manifold.reconstruction_error(row).sqrt();
            let got = learned.stored_error(cell).expect("scored");
            assert!(close(got, want), "cell {cell}: {got} vs {want}");
        }
        let mean: f64 = (0..20).filter_map(|c| learned.stored_error(c)).sum::<f64>() / 20.0;
        assert!(close(learned.threshold, mean));

        // A latent child stores 0; a parameter-space child its error under this model.
        let replacing = rows[26].clone();
        let batch = [
            child(rows[27].clone(), Origin::LatentSpace),
            child(replacing.clone(), Origin::ParameterSpace),
            child(rows[28].clone(), Origin::ParameterSpace),
        ];
        let outcomes = [
            Insertion::NewCell { cell: 50 },
            Insertion::Replaced { cell: 3 },
            Insertion::Kept { cell: 4 },
        ];
        let before_4 = learned.stored_error(4);
        learned.record_insertions(&batch, &outcomes);
        assert_eq!(learned.stored_error(50), Some(0.0));
        let want = manifold_error(&learned, &replacing);
        assert!(close(learned.stored_error(3).expect("stored"), want));
        assert_eq!(
            learned.stored_error(4),
            before_4,
            "a child that lost changes nothing"
        );

        // A later refit changes the model but re-scores no one.
        let stored_3 = learned.stored_error(3);
        learned.refit(&archive, &mut rng).expect("refits");
        assert_eq!(learned.stored_error(3), stored_3);
        assert_eq!(learned.stored_error(50), Some(0.0));

        // The latent child is mutated in latent space next time; at least one child goes
        // each way per batch.
        let z_parent = [(50, 0, rows[27].as_slice())];
        let codes = learned.parent_codes(&z_parent);
        assert_eq!(learned.latent_parents(&z_parent, &codes), vec![true]);
        let twice = [(50, 0, rows[27].as_slice()), (50, 0, rows[27].as_slice())];
        let codes = learned.parent_codes(&twice);
        assert_eq!(learned.latent_parents(&twice, &codes), vec![false, true]);
        learned.threshold = -1.0;
        let three: Vec<(usize, u64, &[f32])> = (0..3)
            .map(|c| (c, archive.revision(c), rows[c].as_slice()))
            .collect();
        let codes = learned.parent_codes(&three);
        assert_eq!(
            learned.latent_parents(&three, &codes),
            vec![false, false, true]
        );
    }

    fn manifold_error(learned: &LearnedManifold, params: &[f32]) -> f64 {
        learned
            .get()
            .map_or(f64::NAN, |m| m.reconstruction_error(params).sqrt())
    }

    #[test]
    fn rescored_errors_compare_every_parent_under_the_current_model() {
        let rows = planted_manifold(20, 3);
        let archive = archive_of(&rows);
        let mut learned = LearnedManifold::new(
            ManifoldKind::Autoencoder,
            settings(MixingErrors::Rescored, TrainSchedule::Fast),
            P,
        );
        learned
            .refit(&archive, &mut stream(2, Stream::Manifold))
            .expect("refits");
        let parents: Vec<(usize, u64, &[f32])> = (0..20)
            .map(|c| (c, archive.revision(c), rows[c].as_slice()))
            .collect();
        let codes = learned.parent_codes(&parents);
        let squared: Vec<f64> = rows
            .iter()
            .map(|r| {
                learned
                    .get()
                    .map_or(f64::NAN, |m| m.reconstruction_error(r))
            })
            .collect();
        let mean = squared.iter().sum::<f64>() / 20.0;
        assert!(
            close(learned.threshold, mean),
            "ε_recn is the mean squared error"
        );
        let latent = learned.latent_parents(&parents, &codes);
        for (i, l) in latent.iter().enumerate() {
            if (squared[i] - mean).abs() > 1e-3 * mean {
                assert_eq!(*l, squared[i] < mean, "parent {i}");
            }
        }
        assert!(latent.iter().any(|l| *l) && latent.iter().any(|l| !*l));
    }

    #[test]
    fn the_authors_training_set_keeps_the_first_policy_per_cell() {
        let rows = planted_manifold(30, 4);
        let mut archive = archive_of(&rows[..10]);
        let mut learned = LearnedManifold::new(
            ManifoldKind::Autoencoder,
            settings(MixingErrors::AtInsertion, TrainSchedule::Authors),
            P,
        );
        let mut rng = stream(5, Stream::Manifold);
        learned.refit(&archive, &mut rng).expect("refits");
        // Cell 0's elite is replaced (a coin flip: offered until it is), cell 20 is new.
        let mut archive_rng = stream(6, Stream::Archive);
        let replaced = (10..30).any(|i| {
            matches!(
                put(&mut archive, 0, &rows[i], &mut archive_rng),
                Insertion::Replaced { .. }
            )
        });
        assert!(replaced, "twenty fair coin flips all lost");
        put(&mut archive, 20, &rows[29], &mut archive_rng);
        learned.refit(&archive, &mut rng).expect("refits");
        let cells: Vec<usize> = learned.training_set.iter().map(|(c, _)| *c).collect();
        assert_eq!(cells, [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 20]);
        assert_eq!(
            learned.training_set[0].1, rows[0],
            "cell 0 keeps its first policy"
        );
        assert_ne!(
            archive.get(0).map(|e| e.params.clone()),
            Some(rows[0].clone())
        );
        // Its state survives a checkpoint.
        let mut state = v1::OperatorState::default();
        learned.save(&mut state);
        let mut restored = LearnedManifold::new(
            ManifoldKind::Autoencoder,
            settings(MixingErrors::AtInsertion, TrainSchedule::Authors),
            P,
        );
        restored.restore(&state).expect("restores");
        assert_eq!(restored.training_set, learned.training_set);
        assert_eq!(restored.stored, learned.stored);
    }

    #[test]
    fn the_latent_spread_is_a_range_or_a_variance() {
        let codes: Vec<ParentCode> = [0.0, 1.0, 3.0]
            .iter()
            .map(|z| ParentCode {
                z: vec![*z, 2.0 * z],
                squared_error: 0.0,
            })
            .collect();
        assert_eq!(spread(&codes, LatentSpread::Range), vec![3.0, 6.0]);
        let std = spread(&codes, LatentSpread::Std);
        // Population variance of (0, 1, 3): mean 4/3, squared deviations 16/9, 1/9, 25/9.
        assert!((std[0] - 42.0 / 27.0).abs() < 1e-12 && (std[1] - 4.0 * 42.0 / 27.0).abs() < 1e-12);
    }
}

//! Refit snapshots: an autoencoder refit stopped at an epoch boundary, so that a run
//! killed in the middle of a long refit (the `paper` schedule runs up to 20,000 epochs,
//! up to hours on a large archive) continues it where it was rather than from its first
//! epoch, with the bits of an uninterrupted refit.
//!
//! [`crate::train::train_resumable`] hands a snapshot to a [`RefitKeeper`] every
//! [`RefitKeeper::interval`] and once when the refit ends; whoever resumes finds the
//! snapshot of *this* refit by [`refit_inputs`], a digest of everything the refit reads
//! at its start, and checks it with [`crate::wire::snapshot_from_wire`].

use std::time::Duration;

use prost::Message;

use crate::adam::Moments;
use crate::autoencoder::{Autoencoder, Dense};
use crate::rng::ChaCha8Rng;
use crate::train::{TrainConfig, TrainReport};

/// A refit at an epoch boundary: everything the rest of it reads.
#[derive(Debug, Clone, PartialEq)]
pub struct RefitSnapshot {
    /// [`refit_inputs`] of the refit this came from.
    pub inputs: u64,
    /// Epochs run.
    pub epochs: u64,
    /// Whether the refit has ended; the optimiser and the rows are then empty.
    pub finished: bool,
    /// The layers after `epochs` epochs: encoder hidden, encoder latent, decoder hidden,
    /// decoder output.
    pub layers: [Dense; 4],
    /// Adam's steps so far.
    pub adam_steps: u64,
    /// Adam's (first, second) moments per parameter tensor, each layer's weight then bias.
    pub adam_moments: Vec<Moments>,
    /// The Manifold stream after `epochs` epochs.
    pub rng: ChaCha8Rng,
    /// The training rows in their order after the last shuffle.
    pub train_rows: Vec<usize>,
    /// The held-out rows.
    pub test_rows: Vec<usize>,
    /// The held-out loss after every epoch (empty when nothing is held out).
    pub test_curve: Vec<f64>,
    /// The mean training loss of every epoch.
    pub train_curve: Vec<f64>,
    /// Wall-clock seconds spent training so far, in every process that trained it (not
    /// part of the refit's bits).
    pub seconds: f64,
}

impl RefitSnapshot {
    /// The snapshot of a refit that ended with `trained`, `report` and the stream `rng`
    /// after `seconds` of training (one trained elsewhere, say: nothing of it is left to
    /// run).
    pub fn finished(
        inputs: u64,
        trained: &Autoencoder,
        report: &TrainReport,
        rng: &ChaCha8Rng,
        seconds: f64,
    ) -> Self {
        Self {
            inputs,
            epochs: report.epochs,
            finished: true,
            layers: [
                trained.enc_hidden.clone(),
                trained.enc_latent.clone(),
                trained.dec_hidden.clone(),
                trained.dec_out.clone(),
            ],
            adam_steps: 0,
            adam_moments: Vec::new(),
            rng: rng.clone(),
            train_rows: Vec::new(),
            test_rows: Vec::new(),
            test_curve: report.test_curve.clone(),
            train_curve: report.train_curve.clone(),
            seconds,
        }
    }
}

/// Where a refit's snapshots go.
pub trait RefitKeeper: std::fmt::Debug {
    /// How long a refit trains between snapshots (`Duration::ZERO`: after every epoch).
    fn interval(&self) -> Duration;
    /// Keeps `snapshot` in place of any earlier one. Training goes on whatever happens
    /// here: a snapshot that could not be kept is the keeper's to report.
    fn keep(&self, snapshot: &RefitSnapshot);
}

/// FNV-1a over bytes, from `hash`: stable across Rust releases, unlike `DefaultHasher`.
pub fn fnv1a(hash: u64, bytes: &[u8]) -> u64 {
    bytes.iter().fold(hash, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// FNV-1a's starting value.
pub const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// The digest of a refit's inputs: the model it starts from, its rows, its schedule and
/// the Manifold stream at its start, as the [`crate::wire::refit_job`] they make, encoded.
/// The job's bytes are hashed in the order they would be written, the rows one at a time,
/// so no copy of the training set (tens of MB on a large archive) is made.
pub fn refit_inputs(
    ae: &Autoencoder,
    rows: &[Vec<f32>],
    config: &TrainConfig,
    rng: &ChaCha8Rng,
) -> u64 {
    use poms_proto::v1;
    use prost::encoding::{WireType, encode_key, encode_varint};
    // Fields in tag order, as prost writes them; job_id 0 is not written.
    let model = v1::RefitJob {
        autoencoder: crate::wire::autoencoder_to_wire(ae),
        ..v1::RefitJob::default()
    };
    let mut hash = fnv1a(FNV_OFFSET, &model.encode_to_vec());
    let values: usize = rows.iter().map(Vec::len).sum();
    if values > 0 {
        let mut key = Vec::with_capacity(16);
        // Tag 3: `RefitJob.rows`, every row's floats packed in one field.
        encode_key(3, WireType::LengthDelimited, &mut key);
        encode_varint(4 * values as u64, &mut key);
        hash = fnv1a(hash, &key);
        let mut row_bytes = Vec::new();
        for row in rows {
            row_bytes.clear();
            poms_proto::pack_f32(row, &mut row_bytes);
            hash = fnv1a(hash, &row_bytes);
        }
    }
    let rest = v1::RefitJob {
        schedule: Some(crate::wire::schedule_to_wire(config)),
        rng: Some(crate::wire::rng_to_wire(rng)),
        ..v1::RefitJob::default()
    };
    fnv1a(hash, &rest.encode_to_vec())
}

#[cfg(test)]
mod tests {
    use std::cell::RefCell;
    use std::ops::ControlFlow;

    use poms_proto::v1;
    use prost::Message;

    use super::*;
    use crate::planted::planted_manifold;
    use crate::rng::{Stream, stream};
    use crate::train::{Resume, TrainReport, train, train_resumable};
    use crate::wire::{SnapshotShape, snapshot_from_wire, snapshot_to_wire};

    #[test]
    fn the_inputs_digest_is_that_of_the_encoded_job() {
        let (ae, rows, config) = refit();
        let rng = stream(9, Stream::Manifold);
        let job = crate::wire::refit_job(0, &ae, &rows, &config, &rng);
        assert_eq!(
            refit_inputs(&ae, &rows, &config, &rng),
            fnv1a(FNV_OFFSET, &job.encode_to_vec())
        );
        let one_row_less = &rows[..rows.len() - 1];
        assert_ne!(
            refit_inputs(&ae, one_row_less, &config, &rng),
            refit_inputs(&ae, &rows, &config, &rng)
        );
    }

    /// Keeps every snapshot it is given.
    #[derive(Debug, Default)]
    struct KeepAll(RefCell<Vec<RefitSnapshot>>);

    impl RefitKeeper for KeepAll {
        fn interval(&self) -> Duration {
            Duration::ZERO
        }
        fn keep(&self, snapshot: &RefitSnapshot) {
            self.0.borrow_mut().push(snapshot.clone());
        }
    }

    /// A refit with random rows held out, so that the shuffled order, the split and the
    /// curves all have to come back; it runs its 30 epochs.
    fn refit() -> (Autoencoder, Vec<Vec<f32>>, TrainConfig) {
        let ae = Autoencoder::new(60, 16, 3, &mut stream(21, Stream::Manifold));
        let config = TrainConfig {
            max_epochs: 30,
            window: 4,
            first_stop_epoch: 8,
            ..TrainConfig::fast(16, 0.25)
        };
        (ae, planted_manifold(80, 22), config)
    }

    fn shape_of(
        ae: &Autoencoder,
        rows: &[Vec<f32>],
        config: &TrainConfig,
        rng: &ChaCha8Rng,
    ) -> SnapshotShape {
        SnapshotShape {
            inputs: refit_inputs(ae, rows, config, rng),
            rows: rows.len(),
            params: 60,
            hidden: 16,
            latent: 3,
            max_epochs: config.max_epochs,
        }
    }

    /// The bits of a refit's outcome: weights, report, stream.
    fn bits(
        outcome: &(Autoencoder, TrainReport),
        rng: &ChaCha8Rng,
    ) -> (Vec<u32>, Vec<u64>, Vec<u64>, u64, u128) {
        let (ae, report) = outcome;
        let weights = ae.flat_weights().iter().map(|w| w.to_bits()).collect();
        let curve = |c: &[f64]| c.iter().map(|v| v.to_bits()).collect();
        (
            weights,
            curve(&report.test_curve),
            curve(&report.train_curve),
            report.epochs,
            rng.get_word_pos(),
        )
    }

    fn through_the_wire(snapshot: &RefitSnapshot, shape: &SnapshotShape) -> RefitSnapshot {
        let bytes = snapshot_to_wire(snapshot).encode_to_vec();
        let message = v1::RefitSnapshot::decode(bytes.as_slice()).expect("decodes");
        snapshot_from_wire(&message, shape).expect("fits its own refit")
    }

    #[test]
    fn a_refit_resumed_from_any_of_its_snapshots_ends_with_the_uninterrupted_bits() {
        let (ae, rows, config) = refit();
        resumes_to_the_same_bits(&ae, &rows, &config, 30);
        // Early stopping at its first chance (any slope stops it): the restored curve
        // must stop the resumed refit at the same epoch.
        let stopping = TrainConfig {
            stop_slope: f64::NEG_INFINITY,
            ..config
        };
        resumes_to_the_same_bits(&ae, &rows, &stopping, 8);
    }

    fn resumes_to_the_same_bits(
        ae: &Autoencoder,
        rows: &[Vec<f32>],
        config: &TrainConfig,
        epochs: usize,
    ) {
        let (ae, rows, config) = (ae.clone(), rows.to_vec(), *config);
        let start = stream(23, Stream::Manifold);
        let shape = shape_of(&ae, &rows, &config, &start);

        let mut plain_rng = start.clone();
        let plain = train(&ae, &rows, &config, &mut plain_rng);
        let kept = KeepAll::default();
        let mut rng = start.clone();
        let watched = train_quietly(&ae, &rows, &config, &mut rng, shape.inputs, None, &kept);
        let expected = bits(&plain, &plain_rng);
        assert_eq!(
            bits(&watched, &rng),
            expected,
            "keeping snapshots changes nothing"
        );
        let snapshots = kept.0.into_inner();
        assert_eq!(plain.1.epochs as usize, epochs);
        // One after every epoch but the last, then the finished one.
        assert_eq!(snapshots.len(), epochs);
        assert!(
            snapshots
                .last()
                .is_some_and(|s| s.finished && s.adam_moments.is_empty())
        );
        assert!(snapshots[..epochs - 1].iter().all(|s| !s.finished));

        for snapshot in [
            &snapshots[0],
            &snapshots[epochs / 2],
            &snapshots[epochs - 2],
            &snapshots[epochs - 1],
        ] {
            let restored = through_the_wire(snapshot, &shape);
            assert_eq!(&restored, snapshot);
            let mut heard = Vec::new();
            let resumed_kept = KeepAll::default();
            // The stream the caller passes is replaced by the snapshot's.
            let mut rng = stream(99, Stream::Manifold);
            let resumed = train_resumable(
                &ae,
                &rows,
                &config,
                &mut rng,
                &mut |p| {
                    heard.push(p.epoch);
                    ControlFlow::Continue(())
                },
                Some(Resume {
                    inputs: shape.inputs,
                    from: Some(restored),
                    keeper: &resumed_kept,
                }),
            );
            // The training time carries on from the snapshot's.
            if let Some(last) = resumed_kept.0.borrow().last() {
                assert!(last.seconds >= snapshot.seconds);
            }
            assert_eq!(
                bits(&resumed, &rng),
                expected,
                "resumed at epoch {}",
                snapshot.epochs
            );
            let next = snapshot.epochs + 1;
            let rest: Vec<u64> = if snapshot.finished {
                Vec::new()
            } else {
                (next..=epochs as u64).collect()
            };
            assert_eq!(
                heard, rest,
                "epochs run after resuming at {}",
                snapshot.epochs
            );
        }
    }

    #[test]
    fn a_snapshot_that_cannot_be_this_refit_s_is_passed_over_and_the_refit_starts_afresh() {
        let (ae, rows, config) = refit();
        let start = stream(25, Stream::Manifold);
        let inputs = refit_inputs(&ae, &rows, &config, &start);
        let kept = KeepAll::default();
        let mut rng = start.clone();
        let uninterrupted = train_quietly(&ae, &rows, &config, &mut rng, inputs, None, &kept);
        let expected = bits(&uninterrupted, &rng);
        let good = kept.0.borrow()[3].clone();
        let mut short_rows = good.clone();
        short_rows.train_rows.pop();
        let mut short_moment = good.clone();
        short_moment.adam_moments[2].0.pop();
        let mut no_steps = good;
        no_steps.adam_steps = 0;
        for bad in [short_rows, short_moment, no_steps] {
            let mut rng = start.clone();
            let again = train_quietly(
                &ae,
                &rows,
                &config,
                &mut rng,
                inputs,
                Some(bad),
                &KeepAll::default(),
            );
            assert_eq!(bits(&again, &rng), expected);
        }
    }

    /// [`train_resumable`] with nobody listening to its epochs.
    fn train_quietly(
        ae: &Autoencoder,
        rows: &[Vec<f32>],
        config: &TrainConfig,
        rng: &mut ChaCha8Rng,
        inputs: u64,
        from: Option<RefitSnapshot>,
        keeper: &KeepAll,
    ) -> (Autoencoder, TrainReport) {
        let resume = Resume {
            inputs,
            from,
            keeper,
        };
        train_resumable(
            ae,
            rows,
            config,
            rng,
            &mut |_| ControlFlow::Continue(()),
            Some(resume),
        )
    }

    fn shorten<T>(values: &mut Vec<T>) {
        values.pop();
    }

    #[test]
    fn a_snapshot_of_another_refit_or_of_the_wrong_sizes_is_refused_with_its_field_named() {
        let (ae, rows, config) = refit();
        let start = stream(24, Stream::Manifold);
        let shape = shape_of(&ae, &rows, &config, &start);
        let kept = KeepAll::default();
        let short = TrainConfig {
            max_epochs: 3,
            ..config
        };
        let mut rng = start.clone();
        train_quietly(&ae, &rows, &short, &mut rng, shape.inputs, None, &kept);
        let good = snapshot_to_wire(&kept.0.borrow()[1]);
        assert!(snapshot_from_wire(&good, &shape).is_ok());

        let refused = |change: &dyn Fn(&mut v1::RefitSnapshot), shape: &SnapshotShape| {
            let mut message = good.clone();
            change(&mut message);
            snapshot_from_wire(&message, shape).expect_err("refused").0
        };
        let other_rows = SnapshotShape {
            inputs: refit_inputs(&ae, &rows[1..], &config, &start),
            ..shape
        };
        assert!(refused(&|_| {}, &other_rows).contains("another refit"));
        assert!(refused(&|m| m.format_version = 7, &shape).contains("format version 7"));
        assert!(refused(&|m| m.train_rows[0] = 80, &shape).contains("`train_rows` holds 80"));
        assert!(refused(&|m| m.test_rows[0] = m.train_rows[0], &shape).contains("repeats row"));
        assert!(
            refused(&|m| shorten(&mut m.train_rows), &shape).contains("training set has 80 rows")
        );
        assert!(
            refused(&|m| shorten(&mut m.adam_first_moments[3]), &shape)
                .contains("`adam_first_moments[3]`")
        );
        assert!(
            refused(&|m| shorten(&mut m.adam_second_moments), &shape)
                .contains("Adam moment tensors")
        );
        assert!(refused(&|m| m.adam_steps = 0, &shape).contains("no `adam_steps`"));
        assert!(refused(&|m| m.epochs = 31, &shape).contains("at most 30"));
        assert!(refused(&|m| shorten(&mut m.train_curve), &shape).contains("curves"));
        assert!(refused(&|m| m.test_curve.clear(), &shape).contains("disagree"));
        assert!(refused(&|m| m.autoencoder[1].outputs = 4, &shape).contains("encoder latent"));
        assert!(refused(&|m| m.rng = None, &shape).contains("stream is missing"));
    }
}

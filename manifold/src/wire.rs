//! The manifold's `poms.v1` wire forms: random streams and autoencoders (checkpoints use
//! them too) and refit jobs (`refit.proto`). Every float travels with its exact bits, and
//! whatever arrives is checked before anything is allocated for it: a refit sent to a
//! worker, or read back from one, fails with an error naming the field and the limit.

use bytes::Bytes;
use poms_proto::{pack_f32, unpack_f32, v1};
use rand::SeedableRng;

use crate::adam::Moments;
use crate::autoencoder::{Autoencoder, Dense};
use crate::rng::ChaCha8Rng;
use crate::snapshot::RefitSnapshot;
use crate::train::{HeldOut, TrainConfig, TrainReport};

/// Most rows × parameters in one refit job (the training set a master may hold: 10⁹ f32 is
/// 4 GB, the largest gRPC message).
pub const MAX_REFIT_VALUES: u64 = 1 << 30;

/// Most epochs a refit job may ask for (the paper's schedule runs up to 20,000).
pub const MAX_REFIT_EPOCHS: u64 = 10_000_000;

/// What was wrong with a wire form.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct WireError(pub String);

fn invalid(what: impl Into<String>) -> WireError {
    WireError(what.into())
}

fn packed(values: &[f32]) -> Vec<u8> {
    let mut out = Vec::new();
    pack_f32(values, &mut out);
    out
}

/// A generator's exact position.
pub fn rng_to_wire(rng: &ChaCha8Rng) -> v1::RngState {
    v1::RngState {
        seed: rng.get_seed().to_vec(),
        stream: rng.get_stream(),
        word_pos: rng.get_word_pos().to_le_bytes().to_vec(),
    }
}

/// The generator at the position `state` recorded; `name` names it in errors.
pub fn rng_from_wire(state: Option<&v1::RngState>, name: &str) -> Result<ChaCha8Rng, WireError> {
    let state = state.ok_or_else(|| invalid(format!("the {name} random stream is missing")))?;
    let seed: [u8; 32] = state
        .seed
        .as_slice()
        .try_into()
        .map_err(|_| invalid(format!("the {name} stream's seed is not 32 bytes")))?;
    let word_pos: [u8; 16] = state
        .word_pos
        .as_slice()
        .try_into()
        .map_err(|_| invalid(format!("the {name} stream's position is not 16 bytes")))?;
    let mut rng = ChaCha8Rng::from_seed(seed);
    rng.set_stream(state.stream);
    rng.set_word_pos(u128::from_le_bytes(word_pos));
    Ok(rng)
}

fn dense_to_wire(layer: &Dense) -> v1::DenseLayer {
    v1::DenseLayer {
        inputs: layer.inputs as u32,
        outputs: layer.outputs as u32,
        weight: packed(&layer.weight),
        bias: packed(&layer.bias),
    }
}

fn dense_from_wire(layer: &v1::DenseLayer, name: &str) -> Result<Dense, WireError> {
    let (inputs, outputs) = (layer.inputs as usize, layer.outputs as usize);
    let weight = unpack_f32(&layer.weight, inputs.saturating_mul(outputs))
        .map_err(|e| invalid(format!("autoencoder {name} weights: {e}")))?;
    let bias = unpack_f32(&layer.bias, outputs)
        .map_err(|e| invalid(format!("autoencoder {name} biases: {e}")))?;
    Ok(Dense {
        inputs,
        outputs,
        weight,
        bias,
    })
}

/// The four layers of an autoencoder, encoder first.
pub fn autoencoder_to_wire(ae: &Autoencoder) -> Vec<v1::DenseLayer> {
    [&ae.enc_hidden, &ae.enc_latent, &ae.dec_hidden, &ae.dec_out]
        .into_iter()
        .map(dense_to_wire)
        .collect()
}

/// The autoencoder of [`autoencoder_to_wire`], checked against the expected sizes.
pub fn autoencoder_from_wire(
    layers: &[v1::DenseLayer],
    params: usize,
    hidden: usize,
    latent: usize,
) -> Result<Autoencoder, WireError> {
    let [a, b, c, d] = layers else {
        return Err(invalid(format!(
            "the autoencoder has {} layers, expected 4",
            layers.len()
        )));
    };
    let shapes = [
        (a, "encoder hidden", params, hidden),
        (b, "encoder latent", hidden, latent),
        (c, "decoder hidden", latent, hidden),
        (d, "decoder output", hidden, params),
    ];
    let mut dense = Vec::with_capacity(4);
    for (layer, name, inputs, outputs) in shapes {
        if (layer.inputs as usize, layer.outputs as usize) != (inputs, outputs) {
            return Err(invalid(format!(
                "autoencoder {name} layer is {}×{}, expected {inputs}×{outputs}",
                layer.inputs, layer.outputs
            )));
        }
        dense.push(dense_from_wire(layer, name)?);
    }
    let [enc_hidden, enc_latent, dec_hidden, dec_out]: [Dense; 4] = dense
        .try_into()
        .map_err(|_| invalid("autoencoder layers"))?;
    Ok(Autoencoder::from_layers(
        enc_hidden, enc_latent, dec_hidden, dec_out,
    ))
}

/// The autoencoder of a message whose sizes are its own: P, H and M read from the first
/// two layers, then every layer checked against them.
fn autoencoder_of_its_own_sizes(layers: &[v1::DenseLayer]) -> Result<Autoencoder, WireError> {
    let (Some(first), Some(second)) = (layers.first(), layers.get(1)) else {
        return Err(invalid(format!(
            "the autoencoder has {} layers, expected 4",
            layers.len()
        )));
    };
    let (params, hidden, latent) = (
        first.inputs as usize,
        first.outputs as usize,
        second.outputs as usize,
    );
    if params == 0 || hidden == 0 || latent == 0 {
        return Err(invalid(
            "autoencoder layers must have at least one input and output",
        ));
    }
    autoencoder_from_wire(layers, params, hidden, latent)
}

pub(crate) fn schedule_to_wire(config: &TrainConfig) -> v1::RefitSchedule {
    v1::RefitSchedule {
        learning_rate: config.learning_rate,
        max_epochs: config.max_epochs,
        batch_size: u32::try_from(config.batch_size).unwrap_or(u32::MAX),
        window: u32::try_from(config.window).unwrap_or(u32::MAX),
        stop_slope: config.stop_slope,
        test_share: config.test_share,
        first_stop_epoch: config.first_stop_epoch,
        held_out: match config.held_out {
            HeldOut::Oldest => v1::HeldOutRows::Oldest,
            HeldOut::Random => v1::HeldOutRows::Random,
        } as i32,
    }
}

fn schedule_from_wire(schedule: Option<&v1::RefitSchedule>) -> Result<TrainConfig, WireError> {
    let s = schedule.ok_or_else(|| invalid("refit `schedule` is missing"))?;
    if !(s.learning_rate.is_finite() && s.learning_rate > 0.0) {
        return Err(invalid(
            "refit `schedule.learning_rate` must be a finite number above 0",
        ));
    }
    if !(1..=MAX_REFIT_EPOCHS).contains(&s.max_epochs) {
        return Err(invalid(format!(
            "refit `schedule.max_epochs` must be 1 to {MAX_REFIT_EPOCHS}"
        )));
    }
    if s.batch_size == 0 {
        return Err(invalid("refit `schedule.batch_size` must be at least 1"));
    }
    if s.window < 2 {
        return Err(invalid("refit `schedule.window` must be at least 2"));
    }
    if !s.stop_slope.is_finite() {
        return Err(invalid("refit `schedule.stop_slope` must be finite"));
    }
    if !(0.0..1.0).contains(&s.test_share) {
        return Err(invalid("refit `schedule.test_share` must be in [0, 1)"));
    }
    let held_out = match v1::HeldOutRows::try_from(s.held_out) {
        Ok(v1::HeldOutRows::Oldest) => HeldOut::Oldest,
        Ok(v1::HeldOutRows::Random) => HeldOut::Random,
        _ => {
            return Err(invalid(
                "refit `schedule.held_out` must be OLDEST or RANDOM",
            ));
        }
    };
    Ok(TrainConfig {
        learning_rate: s.learning_rate,
        max_epochs: s.max_epochs,
        batch_size: s.batch_size as usize,
        window: s.window as usize,
        stop_slope: s.stop_slope,
        test_share: s.test_share,
        first_stop_epoch: s.first_stop_epoch,
        held_out,
        // The job's `test_share` is the one this refit uses (the first refit's choice is
        // the master's, made before the job is sent).
        hold_out_first_refit: true,
    })
}

/// A refit, as a master sends it to a worker.
pub fn refit_job(
    job_id: u64,
    ae: &Autoencoder,
    rows: &[Vec<f32>],
    config: &TrainConfig,
    rng: &ChaCha8Rng,
) -> v1::RefitJob {
    let width = ae.enc_hidden.inputs;
    let mut packed_rows = Vec::with_capacity(rows.len() * width * 4);
    for row in rows {
        pack_f32(row, &mut packed_rows);
    }
    v1::RefitJob {
        job_id,
        autoencoder: autoencoder_to_wire(ae),
        rows: Bytes::from(packed_rows),
        schedule: Some(schedule_to_wire(config)),
        rng: Some(rng_to_wire(rng)),
        resume_from: None,
        snapshot_every_seconds: None,
    }
}

/// Longest interval between two snapshots a job may ask for (a day): past it, a worker
/// would keep nothing worth the name.
pub const MAX_SNAPSHOT_EVERY_SECONDS: f64 = 86_400.0;

/// A refit job, checked and unpacked: what [`crate::train::train_watched`] takes.
#[derive(Debug)]
pub struct RefitRequest {
    /// The job's id.
    pub job_id: u64,
    /// The model training starts from.
    pub autoencoder: Autoencoder,
    /// The training rows.
    pub rows: Vec<Vec<f32>>,
    /// The schedule.
    pub config: TrainConfig,
    /// The Manifold stream where the refit starts.
    pub rng: ChaCha8Rng,
    /// Where an earlier attempt stopped, unchecked: [`RefitRequest::snapshot_shape`] is
    /// what it must fit ([`snapshot_from_wire`]).
    pub resume_from: Option<v1::RefitSnapshot>,
    /// How often to send snapshots back; `None`: never.
    pub snapshot_every: Option<std::time::Duration>,
}

impl RefitRequest {
    /// What a snapshot of this refit must look like.
    pub fn snapshot_shape(&self) -> SnapshotShape {
        SnapshotShape::of_refit(&self.autoencoder, &self.rows, &self.config, &self.rng)
    }

    /// Checks and unpacks `job`.
    pub fn from_wire(job: &v1::RefitJob) -> Result<Self, WireError> {
        let autoencoder = autoencoder_of_its_own_sizes(&job.autoencoder)?;
        let width = autoencoder.enc_hidden.inputs;
        let values = job.rows.len() / 4;
        if !job.rows.len().is_multiple_of(4 * width) {
            return Err(invalid(format!(
                "refit `rows` is {} bytes, not a whole number of {width}-parameter rows",
                job.rows.len()
            )));
        }
        if values as u64 > MAX_REFIT_VALUES {
            return Err(invalid(format!(
                "refit `rows` holds {values} values, more than {MAX_REFIT_VALUES}"
            )));
        }
        if values / width < 2 {
            return Err(invalid("refit `rows` must hold at least 2 rows"));
        }
        let rows = job
            .rows
            .chunks_exact(4 * width)
            .map(|row| unpack_f32(row, width).map_err(|e| invalid(format!("refit row: {e}"))))
            .collect::<Result<Vec<_>, _>>()?;
        if rows.iter().flatten().any(|v| !v.is_finite()) {
            return Err(invalid("refit `rows` holds a value that is not finite"));
        }
        let snapshot_every = match job.snapshot_every_seconds {
            None => None,
            Some(s) if s.is_finite() && (0.0..=MAX_SNAPSHOT_EVERY_SECONDS).contains(&s) => {
                Some(std::time::Duration::from_secs_f64(s))
            }
            Some(s) => {
                return Err(invalid(format!(
                    "refit `snapshot_every_seconds` is {s}; it must be from 0 to {MAX_SNAPSHOT_EVERY_SECONDS}"
                )));
            }
        };
        Ok(Self {
            job_id: job.job_id,
            autoencoder,
            rows,
            config: schedule_from_wire(job.schedule.as_ref())?,
            rng: rng_from_wire(job.rng.as_ref(), "refit")?,
            resume_from: job.resume_from.clone(),
            snapshot_every,
        })
    }
}

/// Checks that `train` holds one loss per epoch and `test` one too or none (nothing held
/// out); `whose` begins the error ("the", "the snapshot's").
fn check_curves(epochs: u64, train: &[f64], test: &[f64], whose: &str) -> Result<(), WireError> {
    let epochs = usize::try_from(epochs).unwrap_or(usize::MAX);
    if train.len() != epochs || (!test.is_empty() && test.len() != epochs) {
        return Err(invalid(format!(
            "{whose} curves have {} and {} values for {epochs} epochs",
            train.len(),
            test.len()
        )));
    }
    Ok(())
}

/// A trained refit, as a worker answers it.
pub fn refit_done(
    job_id: u64,
    trained: &Autoencoder,
    report: &TrainReport,
    rng: &ChaCha8Rng,
) -> v1::RefitDone {
    v1::RefitDone {
        job_id,
        error: String::new(),
        autoencoder: autoencoder_to_wire(trained),
        epochs: report.epochs,
        test_curve: report.test_curve.clone(),
        train_curve: report.train_curve.clone(),
        rng: Some(rng_to_wire(rng)),
    }
}

/// The answer to a refit job, checked against the job's model and schedule.
pub fn refit_outcome(
    done: &v1::RefitDone,
    started_from: &Autoencoder,
    config: &TrainConfig,
) -> Result<(Autoencoder, TrainReport, ChaCha8Rng), WireError> {
    if !done.error.is_empty() {
        return Err(invalid(format!(
            "the worker could not train it: {}",
            done.error
        )));
    }
    let trained = autoencoder_from_wire(
        &done.autoencoder,
        started_from.enc_hidden.inputs,
        started_from.enc_hidden.outputs,
        started_from.enc_latent.outputs,
    )?;
    if trained.flat_weights().iter().any(|w| !w.is_finite()) {
        // Training here could end there too; then the master finds it out itself.
        return Err(invalid(
            "the trained autoencoder holds a weight that is not finite",
        ));
    }
    if done.epochs == 0 || done.epochs > config.max_epochs {
        return Err(invalid(format!(
            "`epochs` is {}, the job allowed 1 to {}",
            done.epochs, config.max_epochs
        )));
    }
    check_curves(done.epochs, &done.train_curve, &done.test_curve, "the")?;
    let report = TrainReport {
        epochs: done.epochs,
        test_loss: done
            .test_curve
            .last()
            .or(done.train_curve.last())
            .copied()
            .unwrap_or(f64::NAN),
        test_curve: done.test_curve.clone(),
        train_curve: done.train_curve.clone(),
    };
    let rng = rng_from_wire(done.rng.as_ref(), "refit")?;
    Ok((trained, report, rng))
}

/// The [`v1::RefitSnapshot::format_version`] this build writes and reads.
pub const SNAPSHOT_VERSION: u32 = 1;

/// A refit snapshot's wire form (`refit.pb`).
pub fn snapshot_to_wire(snapshot: &RefitSnapshot) -> v1::RefitSnapshot {
    let rows = |rows: &[usize]| {
        rows.iter()
            .map(|r| u32::try_from(*r).unwrap_or(u32::MAX))
            .collect()
    };
    v1::RefitSnapshot {
        format_version: SNAPSHOT_VERSION,
        inputs: snapshot.inputs,
        epochs: snapshot.epochs,
        finished: snapshot.finished,
        autoencoder: snapshot.layers.iter().map(dense_to_wire).collect(),
        adam_steps: snapshot.adam_steps,
        adam_first_moments: snapshot
            .adam_moments
            .iter()
            .map(|(m, _)| packed(m))
            .collect(),
        adam_second_moments: snapshot
            .adam_moments
            .iter()
            .map(|(_, v)| packed(v))
            .collect(),
        rng: Some(rng_to_wire(&snapshot.rng)),
        train_rows: rows(&snapshot.train_rows),
        test_rows: rows(&snapshot.test_rows),
        test_curve: snapshot.test_curve.clone(),
        train_curve: snapshot.train_curve.clone(),
        seconds: snapshot.seconds,
    }
}

/// What the refit a snapshot is read for looks like: the snapshot must fit it exactly.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SnapshotShape {
    /// [`crate::snapshot::refit_inputs`] of the refit.
    pub inputs: u64,
    /// Its training set's rows.
    pub rows: usize,
    /// Parameters per policy (P), hidden width (H), latent size (M).
    pub params: usize,
    /// Hidden width.
    pub hidden: usize,
    /// Latent size.
    pub latent: usize,
    /// The schedule's most epochs.
    pub max_epochs: u64,
}

impl SnapshotShape {
    /// The shape of the refit that trains `ae` on `rows` under `config` from the stream
    /// `rng` (hashes the rows: [`crate::snapshot::refit_inputs`]).
    pub fn of_refit(
        ae: &Autoencoder,
        rows: &[Vec<f32>],
        config: &TrainConfig,
        rng: &ChaCha8Rng,
    ) -> Self {
        Self {
            inputs: crate::snapshot::refit_inputs(ae, rows, config, rng),
            rows: rows.len(),
            params: ae.enc_hidden.inputs,
            hidden: ae.enc_hidden.outputs,
            latent: ae.enc_latent.outputs,
            max_epochs: config.max_epochs,
        }
    }
}

/// The snapshot in `message`, checked against the refit `shape` describes: a snapshot of
/// another refit, of another format or with any size that does not fit is refused, with
/// the field named.
pub fn snapshot_from_wire(
    message: &v1::RefitSnapshot,
    shape: &SnapshotShape,
) -> Result<RefitSnapshot, WireError> {
    if message.format_version != SNAPSHOT_VERSION {
        return Err(invalid(format!(
            "the snapshot has format version {}; this build reads version {SNAPSHOT_VERSION}",
            message.format_version
        )));
    }
    if message.inputs != shape.inputs {
        return Err(invalid(
            "the snapshot is of another refit (its `inputs` digest differs)",
        ));
    }
    let ae = autoencoder_from_wire(
        &message.autoencoder,
        shape.params,
        shape.hidden,
        shape.latent,
    )?;
    let layers = [ae.enc_hidden, ae.enc_latent, ae.dec_hidden, ae.dec_out];
    if message.epochs > shape.max_epochs {
        return Err(invalid(format!(
            "the snapshot's `epochs` is {}, the schedule runs at most {}",
            message.epochs, shape.max_epochs
        )));
    }
    check_curves(
        message.epochs,
        &message.train_curve,
        &message.test_curve,
        "the snapshot's",
    )?;
    let epochs = message.epochs as usize;
    let rng = rng_from_wire(message.rng.as_ref(), "snapshot")?;
    if !(message.seconds.is_finite() && message.seconds >= 0.0) {
        return Err(invalid(format!(
            "the snapshot's `seconds` is {}, not a finite number from 0",
            message.seconds
        )));
    }
    let (adam_moments, train_rows, test_rows) = if message.finished {
        (Vec::new(), Vec::new(), Vec::new())
    } else {
        let moments = snapshot_moments(message, &layers)?;
        let (train_rows, test_rows) = snapshot_rows(message, shape.rows)?;
        if epochs > 0 && message.test_curve.is_empty() != test_rows.is_empty() {
            return Err(invalid(
                "the snapshot's `test_rows` and `test_curve` disagree on whether rows are held out",
            ));
        }
        (moments, train_rows, test_rows)
    };
    Ok(RefitSnapshot {
        inputs: message.inputs,
        epochs: message.epochs,
        finished: message.finished,
        layers,
        adam_steps: message.adam_steps,
        adam_moments,
        rng,
        train_rows,
        test_rows,
        test_curve: message.test_curve.clone(),
        train_curve: message.train_curve.clone(),
        seconds: message.seconds,
    })
}

/// Adam's moments of an unfinished snapshot: none before the first step, else one pair per
/// parameter tensor of `layers`' sizes.
fn snapshot_moments(
    message: &v1::RefitSnapshot,
    layers: &[Dense; 4],
) -> Result<Vec<Moments>, WireError> {
    let (first, second) = (&message.adam_first_moments, &message.adam_second_moments);
    if message.adam_steps == 0 {
        if first.is_empty() && second.is_empty() {
            return Ok(Vec::new());
        }
        return Err(invalid("the snapshot has Adam moments but no `adam_steps`"));
    }
    if message.adam_steps > i32::MAX as u64 {
        return Err(invalid(format!(
            "the snapshot's `adam_steps` is {}, more than {}",
            message.adam_steps,
            i32::MAX
        )));
    }
    let sizes: Vec<usize> = layers
        .iter()
        .flat_map(|layer| [layer.weight.len(), layer.bias.len()])
        .collect();
    if first.len() != sizes.len() || second.len() != sizes.len() {
        return Err(invalid(format!(
            "the snapshot has {} and {} Adam moment tensors, expected {}",
            first.len(),
            second.len(),
            sizes.len()
        )));
    }
    sizes
        .iter()
        .zip(first.iter().zip(second))
        .enumerate()
        .map(|(i, (size, (m, v)))| {
            let m = unpack_f32(m, *size)
                .map_err(|e| invalid(format!("`adam_first_moments[{i}]`: {e}")))?;
            let v = unpack_f32(v, *size)
                .map_err(|e| invalid(format!("`adam_second_moments[{i}]`: {e}")))?;
            Ok((m, v))
        })
        .collect()
}

/// The training and held-out rows of an unfinished snapshot: together every index of the
/// `rows`-row training set exactly once.
fn snapshot_rows(
    message: &v1::RefitSnapshot,
    rows: usize,
) -> Result<(Vec<usize>, Vec<usize>), WireError> {
    if message.train_rows.len() + message.test_rows.len() != rows {
        return Err(invalid(format!(
            "the snapshot's `train_rows` and `test_rows` hold {} indices, the training set has {rows} rows",
            message.train_rows.len() + message.test_rows.len()
        )));
    }
    let mut seen = vec![false; rows];
    for (field, indices) in [
        ("train_rows", &message.train_rows),
        ("test_rows", &message.test_rows),
    ] {
        for index in indices {
            let slot = seen.get_mut(*index as usize).ok_or_else(|| {
                invalid(format!(
                    "the snapshot's `{field}` holds {index}, the training set has {rows} rows"
                ))
            })?;
            if std::mem::replace(slot, true) {
                return Err(invalid(format!(
                    "the snapshot's `{field}` repeats row {index}"
                )));
            }
        }
    }
    let to_usize = |indices: &[u32]| indices.iter().map(|i| *i as usize).collect();
    Ok((to_usize(&message.train_rows), to_usize(&message.test_rows)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planted::planted_manifold;
    use crate::rng::{Stream, stream};
    use crate::train::train;

    fn small() -> (Autoencoder, Vec<Vec<f32>>, TrainConfig) {
        let ae = Autoencoder::new(60, 16, 3, &mut stream(1, Stream::Manifold));
        let config = TrainConfig {
            max_epochs: 4,
            ..TrainConfig::fast(16, 0.25)
        };
        (ae, planted_manifold(48, 2), config)
    }

    #[test]
    fn a_refit_through_the_wire_gives_the_bits_of_one_trained_here() {
        let (ae, rows, config) = small();
        let rng = stream(5, Stream::Manifold);
        let job = refit_job(9, &ae, &rows, &config, &rng);
        let request = RefitRequest::from_wire(&job).expect("a job we made parses");
        assert_eq!(request.rows, rows);
        assert_eq!(request.config, config);
        let mut remote_rng = request.rng.clone();
        let (remote, remote_report) = train(
            &request.autoencoder,
            &request.rows,
            &request.config,
            &mut remote_rng,
        );
        let done = refit_done(request.job_id, &remote, &remote_report, &remote_rng);
        let (trained, report, rng_after) =
            refit_outcome(&done, &ae, &config).expect("an answer we made parses");

        let mut local_rng = rng.clone();
        let (local, local_report) = train(&ae, &rows, &config, &mut local_rng);
        assert_eq!(trained.flat_weights(), local.flat_weights());
        assert_eq!(report, local_report);
        assert_eq!(rng_after.get_word_pos(), local_rng.get_word_pos());
    }

    #[test]
    fn a_bad_job_is_refused_naming_the_field() {
        let (ae, rows, config) = small();
        let rng = stream(5, Stream::Manifold);
        let good = refit_job(1, &ae, &rows, &config, &rng);
        let cases: Vec<(v1::RefitJob, &str)> = vec![
            (
                v1::RefitJob {
                    rows: good.rows.slice(..good.rows.len() - 4),
                    ..good.clone()
                },
                "whole number",
            ),
            (
                v1::RefitJob {
                    rows: good.rows.slice(..60 * 4),
                    ..good.clone()
                },
                "at least 2 rows",
            ),
            (
                v1::RefitJob {
                    schedule: Some(v1::RefitSchedule {
                        learning_rate: f64::NAN,
                        ..schedule_to_wire(&config)
                    }),
                    ..good.clone()
                },
                "learning_rate",
            ),
            (
                v1::RefitJob {
                    schedule: Some(v1::RefitSchedule {
                        max_epochs: 0,
                        ..schedule_to_wire(&config)
                    }),
                    ..good.clone()
                },
                "max_epochs",
            ),
            (
                v1::RefitJob {
                    autoencoder: good.autoencoder[..3].to_vec(),
                    ..good.clone()
                },
                "3 layers",
            ),
            (
                v1::RefitJob {
                    rng: None,
                    ..good.clone()
                },
                "random stream is missing",
            ),
            (
                v1::RefitJob {
                    snapshot_every_seconds: Some(-1.0),
                    ..good.clone()
                },
                "snapshot_every_seconds",
            ),
            (
                v1::RefitJob {
                    snapshot_every_seconds: Some(f64::INFINITY),
                    ..good.clone()
                },
                "snapshot_every_seconds",
            ),
        ];
        for (job, expected) in cases {
            let problem = RefitRequest::from_wire(&job)
                .expect_err(expected)
                .to_string();
            assert!(
                problem.contains(expected),
                "`{problem}` should name {expected}"
            );
        }
    }

    #[test]
    fn an_answer_that_does_not_fit_the_job_is_refused() {
        let (ae, rows, config) = small();
        let mut rng = stream(5, Stream::Manifold);
        let (trained, report) = train(&ae, &rows, &config, &mut rng);
        let good = refit_done(1, &trained, &report, &rng);
        let too_long = v1::RefitDone {
            epochs: config.max_epochs + 1,
            ..good.clone()
        };
        assert!(refit_outcome(&too_long, &ae, &config).is_err());
        let short_curve = v1::RefitDone {
            train_curve: vec![1.0],
            ..good.clone()
        };
        assert!(refit_outcome(&short_curve, &ae, &config).is_err());
        let mut poisoned = good.clone();
        let mut weights = unpack_f32(&poisoned.autoencoder[0].weight, 60 * 16).expect("packed");
        weights[0] = f32::NAN;
        poisoned.autoencoder[0].weight = packed(&weights);
        let problem = refit_outcome(&poisoned, &ae, &config).expect_err("NaN weight");
        assert!(problem.to_string().contains("not finite"), "{problem}");
        let failed = v1::RefitDone {
            error: "out of memory".into(),
            ..good
        };
        let problem = refit_outcome(&failed, &ae, &config).expect_err("an error");
        assert!(problem.to_string().contains("out of memory"));
    }
}

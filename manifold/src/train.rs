//! Training the autoencoder: burn's arithmetic (ndarray backend, autodiff), without its graph.
//!
//! A minibatch's loss and gradients are those burn's autodiff computes, produced by
//! [`super::backprop`] without recording a graph (test `matches_burn_autodiff_to_the_bit`
//! runs both side by side); the weights live in plain vectors (the [`Dense`] layers) and are
//! updated by [`Adam`] (burn's formula in one fused pass, bit-identical to burn's
//! optimiser); the held-out loss of every epoch is the same forward pass. The work of each
//! step is shared with one [`Helper`] thread in a way that leaves every number computed by
//! one thread in one order, and no product is split inside (burn-ndarray without
//! `multi-threads`, matrixmultiply without threading): a refit is a pure function of the
//! archive, the previous weights and the Manifold random stream, on any machine with the
//! same kernels, and the test `a_refit_s_bits_are_pinned` guards its bits.

use std::ops::ControlFlow;
use std::sync::Arc;

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::activation::elu;
use burn::tensor::{Device, Tensor, TensorData};

use ndarray::Array2;

use super::adam::Adam;
use super::autoencoder::{Autoencoder, Dense};
use super::backprop::{loss_and_gradients_on_two, mean_loss_on_two};
use super::cores::refit_cores;
use super::helper::Helper;
use crate::rng::ChaCha8Rng;
use crate::snapshot::{RefitKeeper, RefitSnapshot};

/// Training schedule of one refit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainConfig {
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Upper bound on epochs.
    pub max_epochs: u64,
    /// Minibatch size.
    pub batch_size: usize,
    /// Early stopping: the number of most recent test losses a line is fitted to.
    pub window: usize,
    /// Early stopping: stop once that line's slope is at or above this value
    /// (0 = "stops being negative").
    pub stop_slope: f64,
    /// Share of the training set held out as the test set; 0 = none (then nothing stops
    /// the refit before `max_epochs`).
    pub test_share: f64,
    /// Early stopping is first considered after this many epochs.
    pub first_stop_epoch: u64,
    /// Which rows are held out.
    pub held_out: HeldOut,
    /// Whether the first refit of a run holds rows out (the authors' code does not).
    pub hold_out_first_refit: bool,
}

impl TrainConfig {
    /// The paper's schedule (Adam lr 1e-5, up to 20,000 epochs, early stopping on the slope
    /// of the last 100 held-out losses from epoch 102 on, the oldest rows held out).
    pub fn paper(batch_size: usize, test_share: f64) -> Self {
        Self {
            learning_rate: 1e-5,
            max_epochs: 20_000,
            batch_size,
            window: 100,
            stop_slope: 1e-5,
            // The authors test `epoch > 100` with epochs counted from 0.
            first_stop_epoch: 102,
            test_share,
            held_out: HeldOut::Oldest,
            hold_out_first_refit: true,
        }
    }

    /// The authors' code: the paper's schedule, but the first refit holds nothing out.
    pub fn authors(batch_size: usize, test_share: f64) -> Self {
        Self {
            hold_out_first_refit: false,
            ..Self::paper(batch_size, test_share)
        }
    }

    /// Ours, for quick runs: lr 1e-3, at most 100 epochs, a 20-loss window from epoch 20,
    /// random rows held out.
    pub fn fast(batch_size: usize, test_share: f64) -> Self {
        Self {
            learning_rate: 1e-3,
            max_epochs: 100,
            window: 20,
            stop_slope: 0.0,
            first_stop_epoch: 20,
            held_out: HeldOut::Random,
            ..Self::paper(batch_size, test_share)
        }
    }
}

/// Which rows of the training set a refit holds out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeldOut {
    /// The first ⌊share · n⌋ rows, the oldest in the training set's order (authors' code).
    Oldest,
    /// A random ⌊share · n⌉ rows, drawn afresh at every refit from the Manifold stream.
    Random,
}

/// What the autoencoder is trained on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrainingSet {
    /// The archive's elites as they are at the refit, in first-filled order (paper).
    Archive,
    /// One policy per ever-filled cell, in first-filled order: the elite a cell had at the
    /// first refit after it was filled, kept when the cell's elite changes (authors' code).
    FirstPerCell,
}

/// What a refit did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainReport {
    /// Epochs run (one whose loss overflowed included: it was undone, and its loss, not
    /// finite, ends the curves).
    pub epochs: u64,
    /// Mean per-policy squared reconstruction error ‖θ − θ̂‖² on the held-out set after
    /// the last epoch.
    pub test_loss: f64,
    /// The held-out loss after every epoch.
    pub test_curve: Vec<f64>,
    /// The mean training minibatch loss of every epoch.
    pub train_curve: Vec<f64>,
}

#[derive(Module, Debug)]
struct Net {
    enc_hidden: Linear,
    enc_latent: Linear,
    dec_hidden: Linear,
    dec_out: Linear,
}

impl Net {
    #[cfg(test)]
    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let h = elu(self.enc_hidden.forward(x), 1.0);
        let z = self.enc_latent.forward(h);
        self.decode(z)
    }

    fn decode(&self, z: Tensor<2>) -> Tensor<2> {
        let h = elu(self.dec_hidden.forward(z), 1.0);
        self.dec_out.forward(h)
    }
}

/// The autodiff ndarray device training runs on.
pub fn device() -> Device {
    #[allow(deprecated)] // the design names burn-ndarray; see DESIGN §10
    Device::ndarray().autodiff()
}

fn to_linear(layer: &Dense, device: &Device) -> Linear {
    let weight = Tensor::<2>::from_data(
        TensorData::new(layer.weight.clone(), [layer.inputs, layer.outputs]),
        device,
    );
    let bias = Tensor::<1>::from_data(TensorData::new(layer.bias.clone(), [layer.outputs]), device);
    Linear {
        weight: Param::from_tensor(weight),
        bias: Some(Param::from_tensor(bias)),
    }
}

/// The network over `layers` (encoder hidden, bottleneck, decoder hidden, output) on
/// `device`.
fn net_of(layers: &[Dense; 4], device: &Device) -> Net {
    Net {
        enc_hidden: to_linear(&layers[0], device),
        enc_latent: to_linear(&layers[1], device),
        dec_hidden: to_linear(&layers[2], device),
        dec_out: to_linear(&layers[3], device),
    }
}

fn layers_of(ae: &Autoencoder) -> [Dense; 4] {
    [
        ae.enc_hidden.clone(),
        ae.enc_latent.clone(),
        ae.dec_hidden.clone(),
        ae.dec_out.clone(),
    ]
}

/// The gradient of every weight and bias of `net` after burn's `backward`, in
/// [`Autoencoder::flat_weights`] order (the reference [`loss_and_gradients`] is held to),
/// taken out of `grads` (taking them, rather than reading, lets burn hand over its buffers
/// without a copy).
#[cfg(test)]
fn layer_gradients(
    net: &Net,
    layers: &[Dense; 4],
    grads: &mut burn::tensor::Gradients,
) -> Vec<Vec<f32>> {
    let linears = [
        &net.enc_hidden,
        &net.enc_latent,
        &net.dec_hidden,
        &net.dec_out,
    ];
    let mut out = Vec::with_capacity(8);
    for (linear, shape) in linears.into_iter().zip(layers) {
        let weight = linear.weight.val().grad_remove(grads);
        out.push(gradient_vec(weight, shape.weight.len()));
        let bias = linear
            .bias
            .as_ref()
            .and_then(|b| b.val().grad_remove(grads));
        out.push(gradient_vec(bias, shape.bias.len()));
    }
    out
}

/// A taken gradient as a vector; every parameter takes part in the loss, so a missing one
/// would be a zero gradient.
#[cfg(test)]
fn gradient_vec<const D: usize>(gradient: Option<Tensor<D>>, len: usize) -> Vec<f32> {
    gradient
        .and_then(|g| g.into_data().try_into_vec::<f32>().ok())
        .unwrap_or_else(|| vec![0.0; len])
}

/// The rows `rows` of `data` as one standard-layout array.
fn rows_array(data: &[Vec<f32>], rows: &[usize]) -> Array2<f32> {
    let width = data.first().map_or(0, Vec::len);
    let mut flat = Vec::with_capacity(rows.len() * width);
    for r in rows {
        flat.extend_from_slice(&data[*r]);
    }
    Array2::from_shape_vec((rows.len(), width), flat)
        .unwrap_or_else(|_| unreachable!("every policy has the archive's parameter count"))
}

#[cfg(test)]
fn rows_tensor(data: &[Vec<f32>], rows: &[usize], device: &Device) -> Tensor<2> {
    let x = rows_array(data, rows);
    let shape = [x.nrows(), x.ncols()];
    Tensor::<2>::from_data(
        TensorData::new(x.into_raw_vec_and_offset().0, shape),
        device,
    )
}

/// Mean over rows of the squared L2 reconstruction error.
#[cfg(test)]
fn loss(net: &Net, x: Tensor<2>) -> Tensor<1> {
    let rows = x.dims()[0].max(1);
    let diff = net.forward(x.clone()) - x;
    (diff.clone() * diff).sum().div_scalar(rows as f64)
}

#[cfg(test)]
fn scalar(t: Tensor<1>) -> f64 {
    t.into_data()
        .try_into_vec::<f32>()
        .ok()
        .and_then(|v| v.first().copied())
        .map_or(f64::NAN, f64::from)
}

/// The least-squares slope of `values` against their index.
pub fn slope(values: &[f64]) -> f64 {
    let n = values.len() as f64;
    if values.len() < 2 {
        return 0.0;
    }
    let mean_x = (n - 1.0) / 2.0;
    let mean_y = values.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (i, y) in values.iter().enumerate() {
        let dx = i as f64 - mean_x;
        sxy += dx * (y - mean_y);
        sxx += dx * dx;
    }
    sxy / sxx
}

/// Early stopping: after the held-out losses `curve` (one per epoch so far), whether the
/// refit stops — once `first_stop_epoch` epochs have run, when the least-squares slope of
/// the last `window` losses is at or above `stop_slope` (the loss no longer falls).
pub fn should_stop(curve: &[f64], config: &TrainConfig) -> bool {
    let window = config.window.max(2);
    curve.len() as u64 >= config.first_stop_epoch
        && curve.len() >= window
        && slope(&curve[curve.len() - window..]) >= config.stop_slope
}

/// How far a refit has got: sent after every epoch to whoever watches (a progress bar).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochProgress {
    /// Epochs done.
    pub epoch: u64,
    /// The schedule's upper bound (early stopping usually ends the refit before it).
    pub max_epochs: u64,
    /// Held-out loss after this epoch (the epoch's training loss when nothing is held out).
    pub test_loss: f64,
    /// Whether `test_loss` is a held-out loss.
    pub held_out: bool,
}

impl std::fmt::Display for EpochProgress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Before the first epoch's report (a refit sent to a worker) there is no loss yet.
        if self.epoch == 0 || !self.test_loss.is_finite() {
            return write!(
                f,
                "refitting the autoencoder: epoch {}/{}, no loss yet",
                self.epoch, self.max_epochs
            );
        }
        let which = if self.held_out {
            "held-out"
        } else {
            "training"
        };
        write!(
            f,
            "refitting the autoencoder: epoch {}/{}, {which} ‖θ−θ̂‖² {:.2}",
            self.epoch, self.max_epochs, self.test_loss
        )
    }
}

/// Trains `ae` on `data` (one policy per row) with a fresh Adam optimiser, returning the
/// trained weights and what happened. `test_share` of the rows is held out for early
/// stopping (which rows: [`HeldOut`]); minibatch order is reshuffled every epoch from `rng`.
pub fn train(
    ae: &Autoencoder,
    data: &[Vec<f32>],
    config: &TrainConfig,
    rng: &mut ChaCha8Rng,
) -> (Autoencoder, TrainReport) {
    train_watched(ae, data, config, rng, &mut |_| ControlFlow::Continue(()))
}

/// The held-out and training rows of an `n`-row training set.
fn split_rows(n: usize, config: &TrainConfig, rng: &mut ChaCha8Rng) -> (Vec<usize>, Vec<usize>) {
    if config.test_share <= 0.0 || n < 2 {
        return (Vec::new(), (0..n).collect());
    }
    match config.held_out {
        HeldOut::Oldest => {
            let test_count = ((n as f64 * config.test_share).floor() as usize).min(n - 1);
            ((0..test_count).collect(), (test_count..n).collect())
        }
        HeldOut::Random => {
            let mut order: Vec<usize> = (0..n).collect();
            shuffle(&mut order, rng);
            let test_count = ((n as f64 * config.test_share).round() as usize).clamp(1, n - 1);
            let (test, train) = order.split_at(test_count);
            (test.to_vec(), train.to_vec())
        }
    }
}

/// [`train`], calling `on_epoch` after every epoch. Continuing changes nothing; `Break`
/// abandons the refit there (for an experiment being cancelled, whose results are thrown
/// away).
pub fn train_watched(
    ae: &Autoencoder,
    data: &[Vec<f32>],
    config: &TrainConfig,
    rng: &mut ChaCha8Rng,
    on_epoch: &mut dyn FnMut(EpochProgress) -> ControlFlow<()>,
) -> (Autoencoder, TrainReport) {
    train_resumable(ae, data, config, rng, on_epoch, None)
}

/// Snapshots of one refit: where they go and where it continues from.
#[derive(Debug)]
pub struct Resume<'a> {
    /// [`crate::snapshot::refit_inputs`] of this refit.
    pub inputs: u64,
    /// Where this refit stopped before, if it did, already checked against this refit
    /// ([`crate::wire::snapshot_from_wire`]).
    pub from: Option<RefitSnapshot>,
    /// Who keeps the snapshots.
    pub keeper: &'a dyn RefitKeeper,
}

/// Adam's β₁, β₂ and ε (the authors' values).
const ADAM: (f32, f32, f32) = (0.9, 0.999, 1e-8);

/// Everything a refit changes from epoch to epoch.
struct Progress {
    layers: Arc<[Dense; 4]>,
    optimiser: Adam,
    train_rows: Vec<usize>,
    test_rows: Vec<usize>,
    curve: Vec<f64>,
    train_curve: Vec<f64>,
    epochs: u64,
    finished: bool,
    /// Seconds of training before this process took the refit up (from its snapshot).
    earlier_seconds: f64,
    /// When this process took it up.
    started: std::time::Instant,
}

impl Progress {
    fn start(
        ae: &Autoencoder,
        data: &[Vec<f32>],
        config: &TrainConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let (test_rows, train_rows) = split_rows(data.len(), config, rng);
        Self {
            layers: Arc::new(layers_of(ae)),
            optimiser: Adam::new(ADAM.0, ADAM.1, ADAM.2),
            train_rows,
            test_rows,
            curve: Vec::new(),
            train_curve: Vec::new(),
            epochs: 0,
            finished: false,
            earlier_seconds: 0.0,
            started: std::time::Instant::now(),
        }
    }

    /// The progress `snapshot` kept, with the stream where it was; `None` (and `rng`
    /// untouched) if it cannot be this refit's: rows or layers of other sizes, or an
    /// optimiser that does not hold together. [`crate::wire::snapshot_from_wire`] refuses
    /// such a snapshot with the field named; this guards the library's other callers.
    fn restore(
        snapshot: RefitSnapshot,
        ae: &Autoencoder,
        data: &[Vec<f32>],
        rng: &mut ChaCha8Rng,
    ) -> Option<Self> {
        let rows = snapshot.train_rows.len() + snapshot.test_rows.len();
        let rows_fit = snapshot.finished
            || (rows == data.len()
                && snapshot
                    .train_rows
                    .iter()
                    .chain(&snapshot.test_rows)
                    .all(|r| *r < data.len()));
        let shapes = |layers: &[Dense; 4]| {
            layers
                .iter()
                .map(|l| (l.inputs, l.outputs))
                .collect::<Vec<_>>()
        };
        let tensor_sizes: Vec<usize> = snapshot
            .layers
            .iter()
            .flat_map(|l| [l.weight.len(), l.bias.len()])
            .collect();
        let moments_fit = snapshot.adam_moments.is_empty()
            || snapshot
                .adam_moments
                .iter()
                .map(|(m, _)| m.len())
                .eq(tensor_sizes.iter().copied());
        if !rows_fit || !moments_fit || shapes(&snapshot.layers) != shapes(&layers_of(ae)) {
            return None;
        }
        // A finished refit takes no more steps.
        let optimiser = if snapshot.finished {
            Adam::new(ADAM.0, ADAM.1, ADAM.2)
        } else {
            Adam::restored(
                ADAM.0,
                ADAM.1,
                ADAM.2,
                snapshot.adam_steps,
                snapshot.adam_moments,
            )?
        };
        *rng = snapshot.rng;
        Some(Self {
            layers: Arc::new(snapshot.layers),
            optimiser,
            train_rows: snapshot.train_rows,
            test_rows: snapshot.test_rows,
            curve: snapshot.test_curve,
            train_curve: snapshot.train_curve,
            epochs: snapshot.epochs,
            finished: snapshot.finished,
            earlier_seconds: snapshot.seconds,
            started: std::time::Instant::now(),
        })
    }

    fn snapshot(&self, inputs: u64, rng: &ChaCha8Rng) -> RefitSnapshot {
        let (adam_steps, moments) = self.optimiser.state();
        let (adam_steps, adam_moments, train_rows, test_rows) = if self.finished {
            (0, Vec::new(), Vec::new(), Vec::new())
        } else {
            (
                adam_steps,
                moments.to_vec(),
                self.train_rows.clone(),
                self.test_rows.clone(),
            )
        };
        RefitSnapshot {
            inputs,
            epochs: self.epochs,
            finished: self.finished,
            layers: (*self.layers).clone(),
            adam_steps,
            adam_moments,
            rng: rng.clone(),
            train_rows,
            test_rows,
            test_curve: self.curve.clone(),
            train_curve: self.train_curve.clone(),
            seconds: self.earlier_seconds + self.started.elapsed().as_secs_f64(),
        }
    }
}

/// [`train_watched`], keeping snapshots with `resume.keeper` (every
/// [`RefitKeeper::interval`] and once at the end, not when `on_epoch` abandons the refit)
/// and continuing from `resume.from`: a refit resumed from any of its snapshots ends with
/// the bits of the uninterrupted one (model, report and stream).
pub fn train_resumable(
    ae: &Autoencoder,
    data: &[Vec<f32>],
    config: &TrainConfig,
    rng: &mut ChaCha8Rng,
    on_epoch: &mut dyn FnMut(EpochProgress) -> ControlFlow<()>,
    resume: Option<Resume<'_>>,
) -> (Autoencoder, TrainReport) {
    let (from, keeper) = match resume {
        Some(Resume {
            inputs,
            from,
            keeper,
        }) => (from, Some((keeper, inputs))),
        None => (None, None),
    };
    let mut progress = from
        .and_then(|snapshot| Progress::restore(snapshot, ae, data, rng))
        .unwrap_or_else(|| Progress::start(ae, data, config, rng));
    let was_finished = progress.finished;
    let held_out = !progress.test_rows.is_empty() || !progress.curve.is_empty();
    let test = Arc::new(rows_array(data, &progress.test_rows));
    let mut abandoned = false;
    let mut last_kept = std::time::Instant::now();
    let cores = refit_cores();
    let _own_core = cores.take();
    std::thread::scope(|scope| {
        let helper = Helper::start_on(scope, cores.take_spare());
        while !progress.finished && progress.epochs < config.max_epochs {
            // The weights this epoch starts from, kept in case it overflows (below).
            let before = Arc::clone(&progress.layers);
            shuffle(&mut progress.train_rows, rng);
            let mut epoch_loss = 0.0;
            for batch in progress.train_rows.chunks(config.batch_size.max(1)) {
                let x = Arc::new(rows_array(data, batch));
                let (loss, gradients) = loss_and_gradients_on_two(&helper, &progress.layers, x);
                epoch_loss += f64::from(loss) * batch.len() as f64;
                // The helper has dropped its handle on the weights: updated in place.
                let mut params: Vec<&mut Vec<f32>> = Arc::make_mut(&mut progress.layers)
                    .iter_mut()
                    .flat_map(|Dense { weight, bias, .. }| [weight, bias])
                    .collect();
                // Tensor 6 (flat_weights order) is the output layer's weight, half of the
                // parameters; the caller updates the other half.
                progress.optimiser.step_on_two(
                    &helper,
                    config.learning_rate,
                    &mut params,
                    gradients,
                    6,
                );
            }
            let epoch_mean = epoch_loss / progress.train_rows.len().max(1) as f64;
            progress.train_curve.push(epoch_mean);
            progress.epochs += 1;
            if held_out {
                progress.curve.push(f64::from(mean_loss_on_two(
                    &helper,
                    &progress.layers,
                    &test,
                )));
            }
            if !epoch_mean.is_finite() || progress.curve.last().is_some_and(|l| !l.is_finite()) {
                // An overflow: this epoch's updates are not numbers, and every later one
                // would stay so. The refit ends with the weights the epoch started from;
                // its curves end on the loss that is not finite, which says why.
                progress.layers = before;
                break;
            }
            let heard = on_epoch(EpochProgress {
                epoch: progress.epochs,
                max_epochs: config.max_epochs,
                test_loss: progress.curve.last().copied().unwrap_or(epoch_mean),
                held_out,
            });
            if heard.is_break() {
                abandoned = true;
                break;
            }
            if held_out && should_stop(&progress.curve, config) {
                break;
            }
            if let Some((keeper, inputs)) = keeper
                && progress.epochs < config.max_epochs
                && last_kept.elapsed() >= keeper.interval()
            {
                keeper.keep(&progress.snapshot(inputs, rng));
                last_kept = std::time::Instant::now();
            }
        }
    });
    progress.finished = true;
    if let Some((keeper, inputs)) = keeper
        && !abandoned
        && !was_finished
    {
        keeper.keep(&progress.snapshot(inputs, rng));
    }
    let Progress {
        layers,
        curve,
        train_curve,
        epochs,
        ..
    } = progress;
    let [enc_hidden, enc_latent, dec_hidden, dec_out] =
        Arc::try_unwrap(layers).unwrap_or_else(|shared| (*shared).clone());
    let trained = Autoencoder::from_layers(enc_hidden, enc_latent, dec_hidden, dec_out);
    let last_finite = |losses: &[f64]| losses.iter().rev().copied().find(|l| l.is_finite());
    let report = TrainReport {
        epochs,
        // The loss of the weights returned: an epoch that overflowed was undone.
        test_loss: last_finite(&curve)
            .or_else(|| last_finite(&train_curve))
            .unwrap_or(f64::NAN),
        test_curve: curve,
        train_curve,
    };
    (trained, report)
}

/// Fisher-Yates with the Manifold stream.
fn shuffle(items: &mut [usize], rng: &mut ChaCha8Rng) {
    use rand::RngExt;
    for i in (1..items.len()).rev() {
        let j = rng.random_range(0..=i);
        items.swap(i, j);
    }
}

/// The decoder Jacobian by burn autodiff: z repeated P times, `sum(D(Z) ⊙ I)` backward
/// once; row p of the gradient is ∂D_p/∂z. A reference for tests and benchmarks.
pub fn autodiff_jacobian(ae: &Autoencoder, z: &[f64]) -> Vec<Vec<f64>> {
    let device = device();
    let net = net_of(&layers_of(ae), &device);
    let (m, p) = (z.len(), ae.dec_out.outputs);
    let mut rep = Vec::with_capacity(m * p);
    for _ in 0..p {
        rep.extend(z.iter().map(|v| *v as f32));
    }
    let zt = Tensor::<2>::from_data(TensorData::new(rep, [p, m]), &device).require_grad();
    let y = net.decode(zt.clone());
    let mut eye = vec![0.0f32; p * p];
    for i in 0..p {
        eye[i * p + i] = 1.0;
    }
    let eye = Tensor::<2>::from_data(TensorData::new(eye, [p, p]), &device);
    let grads = (y * eye).sum().backward();
    let g = zt
        .grad(&grads)
        .and_then(|g| g.into_data().try_into_vec::<f32>().ok())
        .unwrap_or_default();
    g.chunks(m.max(1))
        .map(|row| row.iter().map(|v| f64::from(*v)).collect())
        .collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::Manifold;
    use crate::planted::planted_manifold;
    use crate::rng::{Stream, stream};
    use rand_distr::{Distribution, StandardNormal};

    #[test]
    fn progress_says_when_there_is_no_loss_yet() {
        let waiting = EpochProgress {
            epoch: 0,
            max_epochs: 20_000,
            test_loss: f64::NAN,
            held_out: true,
        };
        assert_eq!(
            waiting.to_string(),
            "refitting the autoencoder: epoch 0/20000, no loss yet"
        );
        let running = EpochProgress {
            epoch: 12,
            test_loss: 3.25,
            ..waiting
        };
        assert_eq!(
            running.to_string(),
            "refitting the autoencoder: epoch 12/20000, held-out ‖θ−θ̂‖² 3.25"
        );
    }

    #[test]
    fn analytic_jacobian_matches_burn_autodiff() {
        let ae = Autoencoder::new(30, 16, 4, &mut stream(2, Stream::Manifold));
        let z = vec![0.4, -1.2, 0.05, 0.9];
        let analytic = ae.jacobian(&z);
        let auto = autodiff_jacobian(&ae, &z);
        let mut worst = 0.0f64;
        for (p, row) in auto.iter().enumerate() {
            for (m, v) in row.iter().enumerate() {
                worst = worst.max((v - analytic.at(p, m)).abs());
            }
        }
        assert_eq!(auto.len(), 30);
        // f32 autodiff vs f64 analytic.
        assert!(worst < 1e-5, "max |J_analytic - J_autodiff| = {worst}");
    }

    /// The tests' schedule: batch 64, no early stop within `max_epochs`, 30% held out.
    fn schedule(learning_rate: f64, max_epochs: u64) -> TrainConfig {
        TrainConfig {
            learning_rate,
            max_epochs,
            batch_size: 64,
            window: 100,
            stop_slope: 0.0,
            test_share: 0.3,
            first_stop_epoch: 100,
            held_out: HeldOut::Random,
            hold_out_first_refit: true,
        }
    }

    /// The epoch at which `curve` (losses by epoch) first stops training under `config`.
    fn stop_epoch(curve: &[f64], config: &TrainConfig) -> Option<usize> {
        (1..=curve.len()).find(|e| should_stop(&curve[..*e], config))
    }

    #[test]
    fn the_paper_s_early_stopping_rule_on_hand_made_curves() {
        let paper = TrainConfig::paper(64, 0.3);
        // Rising from the start: not before epoch 102 (the authors test `epoch > 100`,
        // counting from 0), then at once.
        let rising: Vec<f64> = (0..300).map(|i| i as f64).collect();
        assert_eq!(stop_epoch(&rising, &paper), Some(102));
        // A parabola with its minimum at epoch index 130: the least-squares slope of a
        // quadratic over a window is its derivative at the window's centre, 2 (e − 50.5 − 130)
        // for the 100 losses before epoch e, first ≥ 1e-5 at e = 181.
        let valley: Vec<f64> = (0..400).map(|i| (i as f64 - 130.0).powi(2)).collect();
        assert_eq!(stop_epoch(&valley, &paper), Some(181));
        // Falling, however slowly, or rising by less than 1e-5 per epoch: never.
        let falling: Vec<f64> = (0..500).map(|i| 100.0 - 1e-6 * i as f64).collect();
        assert_eq!(stop_epoch(&falling, &paper), None);
        let creeping: Vec<f64> = (0..500).map(|i| 100.0 + 0.5e-5 * i as f64).collect();
        assert_eq!(stop_epoch(&creeping, &paper), None);
        // The fast schedule looks at 20 losses from epoch 20 on, and stops at slope ≥ 0.
        let fast = TrainConfig::fast(64, 0.3);
        assert_eq!(stop_epoch(&rising, &fast), Some(20));
        assert_eq!(stop_epoch(&creeping, &fast), Some(20));
    }

    #[test]
    fn the_oldest_rows_are_held_out_and_a_refit_without_them_runs_its_budget() {
        let paper = TrainConfig::paper(64, 0.3);
        let (test, train_rows) = split_rows(11, &paper, &mut stream(1, Stream::Manifold));
        assert_eq!(test, vec![0, 1, 2], "⌊0.3 · 11⌋ = 3 oldest rows");
        assert_eq!(train_rows, (3..11).collect::<Vec<_>>());
        // The authors' first refit: nothing held out, no early stopping, every epoch run.
        let data = planted_manifold(40, 2);
        let ae = Autoencoder::new(60, 16, 3, &mut stream(1, Stream::Manifold));
        let config = TrainConfig {
            test_share: 0.0,
            max_epochs: 130,
            learning_rate: 1e-3,
            ..paper
        };
        let (_, report) = train(&ae, &data, &config, &mut stream(1, Stream::Manifold));
        assert_eq!(report.epochs, 130);
        assert!(report.test_curve.is_empty());
        assert_eq!(report.test_loss, report.train_curve[129]);
    }

    /// FNV-1a over the bits of every weight.
    fn weights_fingerprint(ae: &Autoencoder) -> u64 {
        ae.flat_weights()
            .iter()
            .fold(0xcbf2_9ce4_8422_2325, |h, w| {
                (h ^ u64::from(w.to_bits())).wrapping_mul(0x0100_0000_01b3)
            })
    }

    /// Golden bits of one refit (a partial last minibatch included). Training is part of
    /// every manifold result in docs/results.md: a change to its arithmetic (reduction
    /// order, optimiser formula, threading) shows here first. If such a change is intended,
    /// re-run those results before updating these numbers.
    #[test]
    fn a_refit_s_bits_are_pinned() {
        let data = planted_manifold(300, 7);
        // The weights these bits were pinned with (U(±1/√in) weights and biases, the
        // initialisation before Glorot's), so the test keeps guarding the arithmetic alone.
        let rng = &mut stream(3, Stream::Manifold);
        let mut layer = |inputs: usize, outputs: usize| {
            use rand::RngExt;
            let k = 1.0 / (inputs as f32).sqrt();
            let weight = (0..inputs * outputs)
                .map(|_| rng.random_range(-k..k))
                .collect();
            let bias = (0..outputs).map(|_| rng.random_range(-k..k)).collect();
            Dense {
                inputs,
                outputs,
                weight,
                bias,
            }
        };
        let (a, b, c, d) = (layer(60, 32), layer(32, 3), layer(3, 32), layer(32, 60));
        let ae = Autoencoder::from_layers(a, b, c, d);
        let config = schedule(1e-3, 25);
        let (trained, report) = train(&ae, &data, &config, &mut stream(3, Stream::Manifold));
        assert_eq!(report.epochs, 25);
        assert_eq!(
            (
                report.test_loss.to_bits(),
                report.train_curve[24].to_bits(),
                weights_fingerprint(&trained)
            ),
            (
                0x3ff4_e2a8_6000_0000,
                0x3ff4_7f2e_4270_2702,
                0xcedb_f68e_299b_52b7
            ),
            "test loss {}, last train loss {}",
            report.test_loss,
            report.train_curve[24]
        );
    }

    /// The hand-written backward pass is burn autodiff's arithmetic: the loss and every
    /// gradient agree to the bit, for full, partial and one-row minibatches, with and
    /// without negative pre-activations (both ELU branches), at the paper's layer sizes and
    /// at the small test sizes.
    #[test]
    fn matches_burn_autodiff_to_the_bit() {
        let cases = [(60, 32, 3, [64, 17, 1]), (1635, 100, 50, [64, 33, 2])];
        for (seed, (p, h, m, batches)) in cases.into_iter().enumerate() {
            let ae = Autoencoder::new(p, h, m, &mut stream(seed as u64, Stream::Manifold));
            let layers = layers_of(&ae);
            let mut rng = stream(seed as u64 + 10, Stream::Operator);
            for rows in batches {
                let data: Vec<Vec<f32>> = (0..rows)
                    .map(|_| (0..p).map(|_| StandardNormal.sample(&mut rng)).collect())
                    .collect();
                let all: Vec<usize> = (0..rows).collect();
                let device = device();
                let net = net_of(&layers, &device);
                let l = loss(&net, rows_tensor(&data, &all, &device));
                let burn_loss = scalar(l.clone().detach()) as f32;
                let burn_gradients = layer_gradients(&net, &layers, &mut l.backward());
                let x = rows_array(&data, &all);
                let one = crate::backprop::loss_and_gradients(&layers, x.view());
                let shared = Arc::new(layers.clone());
                let (two, held_out) = std::thread::scope(|scope| {
                    let helper = Helper::start(scope);
                    let x = Arc::new(x);
                    let held_out = mean_loss_on_two(&helper, &shared, &x);
                    (loss_and_gradients_on_two(&helper, &shared, x), held_out)
                });
                // The held-out loss is the same forward pass and sum.
                assert_eq!(
                    held_out.to_bits(),
                    burn_loss.to_bits(),
                    "P = {p}, {rows} rows"
                );
                for (way, (ours, gradients)) in [("one thread", one), ("two threads", two)] {
                    let case = format!("{way}, P = {p}, {rows} rows");
                    assert_eq!(ours.to_bits(), burn_loss.to_bits(), "loss, {case}");
                    for (i, (a, b)) in gradients.iter().zip(&burn_gradients).enumerate() {
                        assert_eq!(a.len(), b.len());
                        let differing = a
                            .iter()
                            .zip(b)
                            .filter(|(x, y)| x.to_bits() != y.to_bits())
                            .count();
                        assert_eq!(
                            differing,
                            0,
                            "tensor {i}, {case}: {differing} of {} differ",
                            a.len()
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn a_pre_activation_past_exp_overflow_keeps_the_gradients_finite() {
        // Inputs of 10 through unit weights: every hidden pre-activation is 10 · P = 600,
        // far past f32's exp overflow (~88.7), where burn's ELU gradient is 0 · ∞ = NaN.
        let ae = Autoencoder::new(60, 8, 2, &mut stream(4, Stream::Manifold));
        let mut layers = layers_of(&ae);
        layers[0].weight.iter_mut().for_each(|w| *w = 1.0);
        let x = rows_array(&[vec![10.0; 60], vec![-0.5; 60]], &[0, 1]);
        let (loss, gradients) = crate::backprop::loss_and_gradients(&layers, x.view());
        assert!(loss.is_finite(), "loss {loss}");
        for (i, tensor) in gradients.iter().enumerate() {
            assert!(tensor.iter().all(|g| g.is_finite()), "tensor {i}");
        }
    }

    #[test]
    fn a_refit_whose_loss_overflows_ends_with_the_weights_from_before() {
        // A row whose squared error passes f32's range (~3.4e38): the first epoch's loss
        // is infinite, so nothing of it is kept.
        let ae = Autoencoder::new(60, 8, 2, &mut stream(5, Stream::Manifold));
        let mut rows = planted_manifold(40, 20);
        rows[3] = vec![3.0e19; 60];
        let config = TrainConfig {
            test_share: 0.0,
            ..schedule(1e-3, 50)
        };
        let (trained, report) = train(&ae, &rows, &config, &mut stream(6, Stream::Manifold));
        assert_eq!(report.epochs, 1);
        assert!(report.train_curve.iter().all(|l| !l.is_finite()));
        assert!(report.test_loss.is_nan(), "no epoch of it stood");
        assert_eq!(trained.flat_weights(), ae.flat_weights());
        assert!(trained.flat_weights().iter().all(|w| w.is_finite()));
    }

    #[test]
    fn a_watched_refit_reports_every_epoch_and_trains_the_same() {
        let data = planted_manifold(200, 5);
        let ae = Autoencoder::new(60, 16, 3, &mut stream(4, Stream::Manifold));
        let config = schedule(1e-3, 12);
        let mut seen = Vec::new();
        let watched = train_watched(
            &ae,
            &data,
            &config,
            &mut stream(4, Stream::Manifold),
            &mut |p| {
                seen.push(p);
                ControlFlow::Continue(())
            },
        );
        let plain = train(&ae, &data, &config, &mut stream(4, Stream::Manifold));
        assert_eq!(watched, plain);
        let epochs: Vec<u64> = seen.iter().map(|p| p.epoch).collect();
        assert_eq!(epochs, (1..=12).collect::<Vec<_>>());
        let losses: Vec<f64> = seen.iter().map(|p| p.test_loss).collect();
        assert_eq!(losses, plain.1.test_curve);
        assert!(seen.iter().all(|p| p.max_epochs == 12));

        let (_, stopped) = train_watched(
            &ae,
            &data,
            &config,
            &mut stream(4, Stream::Manifold),
            &mut |p| {
                if p.epoch == 3 {
                    ControlFlow::Break(())
                } else {
                    ControlFlow::Continue(())
                }
            },
        );
        assert_eq!(stopped.epochs, 3);
        assert_eq!(stopped.test_curve, plain.1.test_curve[..3]);
    }

    #[test]
    fn slope_of_a_line() {
        assert!((slope(&[3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        assert!(slope(&[1.0, 1.0, 1.0]).abs() < 1e-12);
    }

    #[test]
    fn held_out_error_falls_on_a_planted_manifold_and_is_deterministic() {
        let data = planted_manifold(600, 4);
        let ae = Autoencoder::new(60, 32, 3, &mut stream(1, Stream::Manifold));
        let config = schedule(3e-3, 60);
        let (trained, report) = train(&ae, &data, &config, &mut stream(1, Stream::Manifold));
        let first = report.test_curve[0];
        let last = report.test_loss;
        // Baseline: variance of the data around its mean (what a constant would achieve).
        let mean: Vec<f64> = (0..60)
            .map(|j| data.iter().map(|r| f64::from(r[j])).sum::<f64>() / data.len() as f64)
            .collect();
        let var: f64 = data
            .iter()
            .map(|r| {
                r.iter()
                    .zip(&mean)
                    .map(|(v, m)| (f64::from(*v) - m).powi(2))
                    .sum::<f64>()
            })
            .sum::<f64>()
            / data.len() as f64;
        assert!(last < 0.2 * first, "test loss {first} -> {last}");
        assert!(last < 0.1 * var, "test loss {last} vs data variance {var}");
        let (again, report2) = train(&ae, &data, &config, &mut stream(1, Stream::Manifold));
        assert_eq!(report, report2);
        assert_eq!(trained, again);
    }
}

//! Refit jobs (`refit.proto`): a master started with `--refits-on-workers` may hand this
//! worker an autoencoder refit. Each runs on a thread of its own with the master's own
//! training code (`poms-manifold`), so the answer has the bits the master's would; the
//! process-wide refit core budget keeps several jobs from crowding each other out. A job
//! may start from a snapshot of an earlier attempt and ask for snapshots back
//! (`RefitKept`), which the master keeps so that losing this worker does not lose the
//! refit.

use std::collections::HashMap;
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use poms_manifold::snapshot::{RefitKeeper, RefitSnapshot};
use poms_manifold::train::{Resume, train_resumable};
use poms_manifold::wire::{RefitRequest, refit_done, snapshot_from_wire, snapshot_to_wire};
use poms_proto::v1::{self, worker_message};
use prost::Message;
use tokio::sync::mpsc;

/// Least time between two progress reports of one job.
const REPORT_EVERY: Duration = Duration::from_millis(250);

/// The jobs this worker is training, by id, with their stop flags.
#[derive(Debug, Clone)]
pub struct Refits {
    running: Arc<Mutex<HashMap<u64, Arc<AtomicBool>>>>,
    /// Largest message the stream carries: a larger snapshot is not sent.
    max_message_bytes: usize,
}

fn message(kind: worker_message::Kind) -> v1::WorkerMessage {
    v1::WorkerMessage { kind: Some(kind) }
}

impl Refits {
    /// No jobs yet; snapshots up to `max_message_bytes` encoded are sent back.
    pub fn new(max_message_bytes: usize) -> Self {
        Self {
            running: Arc::default(),
            max_message_bytes,
        }
    }

    /// Starts training `job` on a thread of its own, reporting to `outbox`; a job that
    /// does not parse is answered with the problem. The job (up to the largest message)
    /// is unpacked on that thread too, not on the stream's task.
    pub fn start(&self, job: v1::RefitJob, outbox: mpsc::Sender<v1::WorkerMessage>) {
        let job_id = job.job_id;
        let stop = Arc::new(AtomicBool::new(false));
        self.lock().insert(job_id, Arc::clone(&stop));
        let running = self.clone();
        let max_message_bytes = self.max_message_bytes;
        let spawned = std::thread::Builder::new()
            .name("poms-refit".into())
            .spawn(move || {
                let done = match RefitRequest::from_wire(&job) {
                    Ok(request) => train(request, &stop, &outbox, max_message_bytes),
                    Err(problem) => {
                        tracing::warn!(job = job_id, %problem, "refit job refused");
                        Some(v1::RefitDone {
                            job_id,
                            error: problem.to_string(),
                            ..v1::RefitDone::default()
                        })
                    }
                };
                running.lock().remove(&job_id);
                if let Some(done) = done {
                    // A closed stream (the session ended) loses the answer; the master
                    // trains the refit itself when the worker goes away.
                    let _ = outbox.blocking_send(message(worker_message::Kind::RefitDone(done)));
                }
            });
        if let Err(error) = spawned {
            self.lock().remove(&job_id);
            tracing::warn!(job = job_id, %error, "no thread for a refit job");
        }
    }

    /// Stops a job; its answer is not sent.
    pub fn cancel(&self, job_id: u64) {
        if let Some(stop) = self.lock().get(&job_id) {
            stop.store(true, Ordering::SeqCst);
        }
    }

    /// Stops every job (the session ended: the master trains them itself).
    pub fn cancel_all(&self) {
        for stop in self.lock().values() {
            stop.store(true, Ordering::SeqCst);
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<u64, Arc<AtomicBool>>> {
        self.running.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// Sends a job's snapshots back to the master at the job's interval.
#[derive(Debug)]
struct SnapshotSender<'a> {
    job_id: u64,
    /// `None`: the job asked for none.
    every: Option<Duration>,
    outbox: &'a mpsc::Sender<v1::WorkerMessage>,
    max_message_bytes: usize,
    /// Whether a snapshot too large to send was already reported.
    warned: AtomicBool,
}

impl RefitKeeper for SnapshotSender<'_> {
    fn interval(&self) -> Duration {
        self.every.unwrap_or(Duration::MAX)
    }

    fn keep(&self, snapshot: &RefitSnapshot) {
        // A finished refit's snapshot is its answer, which `RefitDone` carries.
        if self.every.is_none() || snapshot.finished {
            return;
        }
        let kept = message(worker_message::Kind::RefitKept(v1::RefitKept {
            job_id: self.job_id,
            snapshot: Some(snapshot_to_wire(snapshot)),
        }));
        let bytes = kept.encoded_len();
        if bytes > self.max_message_bytes {
            if !self.warned.swap(true, Ordering::Relaxed) {
                tracing::warn!(
                    job = self.job_id,
                    bytes,
                    limit = self.max_message_bytes,
                    "refit snapshots not sent: larger than the largest message (raise --max-message-mib here and on the master)"
                );
            }
            return;
        }
        // A closed stream: the session ended, and the job with it.
        let _ = self.outbox.blocking_send(kept);
    }
}

/// Trains one job; `None` when it was stopped.
fn train(
    request: RefitRequest,
    stop: &AtomicBool,
    outbox: &mpsc::Sender<v1::WorkerMessage>,
    max_message_bytes: usize,
) -> Option<v1::RefitDone> {
    let shape = request.snapshot_shape();
    let RefitRequest {
        job_id,
        autoencoder,
        rows,
        config,
        mut rng,
        resume_from,
        snapshot_every,
    } = request;
    // A snapshot that does not fit is passed over: training from the start gives the
    // same bits.
    let from = resume_from.and_then(|wire| match snapshot_from_wire(&wire, &shape) {
        Ok(snapshot) => Some(snapshot),
        Err(problem) => {
            tracing::warn!(job = job_id, %problem, "refit snapshot passed over; training from the first epoch");
            None
        }
    });
    tracing::info!(
        job = job_id,
        rows = rows.len(),
        max_epochs = config.max_epochs,
        from_epoch = from.as_ref().map_or(0, |s| s.epochs),
        "refit started"
    );
    let sender = SnapshotSender {
        job_id,
        every: snapshot_every,
        outbox,
        max_message_bytes,
        warned: AtomicBool::new(false),
    };
    let resume = Resume {
        inputs: shape.inputs,
        from,
        keeper: &sender,
    };
    let started = Instant::now();
    let mut last_report = Instant::now();
    let mut on_epoch = |p: poms_manifold::train::EpochProgress| {
        if stop.load(Ordering::SeqCst) {
            return ControlFlow::Break(());
        }
        if last_report.elapsed() >= REPORT_EVERY {
            last_report = Instant::now();
            // Progress is only for people watching: drop it when the stream is busy.
            let _ = outbox.try_send(message(worker_message::Kind::RefitEpoch(v1::RefitEpoch {
                job_id,
                epoch: p.epoch,
                test_loss: p.test_loss,
            })));
        }
        ControlFlow::Continue(())
    };
    let (trained, report) = train_resumable(
        &autoencoder,
        &rows,
        &config,
        &mut rng,
        &mut on_epoch,
        Some(resume),
    );
    if stop.load(Ordering::SeqCst) {
        tracing::info!(job = job_id, "refit stopped");
        return None;
    }
    tracing::info!(
        job = job_id,
        epochs = report.epochs,
        seconds = started.elapsed().as_secs_f64(),
        "refit done"
    );
    Some(refit_done(job_id, &trained, &report, &rng))
}

#[cfg(test)]
mod tests {
    use super::*;
    use poms_manifold::autoencoder::Autoencoder;
    use poms_manifold::planted::planted_manifold;
    use poms_manifold::rng::{Stream, stream};
    use poms_manifold::train::{TrainConfig, train};
    use poms_manifold::wire::{refit_job, refit_outcome};

    #[test]
    fn a_job_is_answered_with_the_bits_of_a_refit_trained_by_the_master() {
        let ae = Autoencoder::new(60, 16, 3, &mut stream(1, Stream::Manifold));
        let rows = planted_manifold(40, 3);
        let config = TrainConfig {
            max_epochs: 3,
            ..TrainConfig::fast(8, 0.25)
        };
        let rng = stream(4, Stream::Manifold);
        let (outbox, mut inbox) = mpsc::channel(64);
        Refits::new(64 << 20).start(refit_job(7, &ae, &rows, &config, &rng), outbox);
        let done = loop {
            match inbox.blocking_recv().and_then(|m| m.kind) {
                Some(worker_message::Kind::RefitDone(done)) => break done,
                Some(_) => {}
                None => panic!("the job ended without an answer"),
            }
        };
        assert_eq!(done.job_id, 7);
        let (trained, report, after) = refit_outcome(&done, &ae, &config).expect("fits");
        let mut local_rng = rng.clone();
        let (local, local_report) = train(&ae, &rows, &config, &mut local_rng);
        assert_eq!(trained.flat_weights(), local.flat_weights());
        assert_eq!(report, local_report);
        assert_eq!(after.get_word_pos(), local_rng.get_word_pos());
    }

    /// Runs `job` on `refits` and returns the snapshots it sent and its answer.
    fn answers(refits: &Refits, job: v1::RefitJob) -> (Vec<v1::RefitKept>, v1::RefitDone) {
        let (outbox, mut inbox) = mpsc::channel(64);
        refits.start(job, outbox);
        let mut kept = Vec::new();
        loop {
            match inbox.blocking_recv().and_then(|m| m.kind) {
                Some(worker_message::Kind::RefitKept(k)) => kept.push(k),
                Some(worker_message::Kind::RefitDone(done)) => return (kept, done),
                Some(_) => {}
                None => panic!("the job ended without an answer"),
            }
        }
    }

    fn six_epochs() -> (Autoencoder, Vec<Vec<f32>>, TrainConfig) {
        let ae = Autoencoder::new(60, 16, 3, &mut stream(1, Stream::Manifold));
        let config = TrainConfig {
            max_epochs: 6,
            ..TrainConfig::fast(8, 0.25)
        };
        (ae, planted_manifold(40, 3), config)
    }

    #[test]
    fn a_job_sends_the_snapshots_it_asks_for_and_continues_from_one_to_the_same_bits() {
        let (ae, rows, config) = six_epochs();
        let rng = stream(4, Stream::Manifold);
        let refits = Refits::new(64 << 20);
        let job = v1::RefitJob {
            snapshot_every_seconds: Some(0.0),
            ..refit_job(7, &ae, &rows, &config, &rng)
        };
        let (kept, whole) = answers(&refits, job.clone());
        let epochs: Vec<u64> = kept
            .iter()
            .map(|k| k.snapshot.as_ref().expect("snapshot").epochs)
            .collect();
        assert_eq!(
            epochs,
            vec![1, 2, 3, 4, 5],
            "every epoch but the finished last"
        );
        assert!(kept.iter().all(|k| k.job_id == 7));

        // A second worker continues from the third snapshot: the same answer, fewer epochs.
        let resumed = v1::RefitJob {
            job_id: 8,
            resume_from: kept[2].snapshot.clone(),
            ..job.clone()
        };
        let (later, done) = answers(&refits, resumed);
        assert_eq!(later.len(), 2, "epochs 4 and 5");
        assert_eq!(v1::RefitDone { job_id: 7, ..done }, whole);

        // Another refit's snapshot is passed over: trained from the start, same answer.
        let mut foreign = kept[2].snapshot.clone().expect("snapshot");
        foreign.inputs ^= 1;
        let (_, done) = answers(
            &refits,
            v1::RefitJob {
                resume_from: Some(foreign),
                snapshot_every_seconds: None,
                ..job
            },
        );
        assert_eq!(done, whole);
    }

    #[test]
    fn a_snapshot_larger_than_the_largest_message_is_not_sent() {
        let (ae, rows, config) = six_epochs();
        let rng = stream(4, Stream::Manifold);
        let job = v1::RefitJob {
            snapshot_every_seconds: Some(0.0),
            ..refit_job(3, &ae, &rows, &config, &rng)
        };
        let (kept, done) = answers(&Refits::new(1024), job);
        assert!(kept.is_empty());
        assert_eq!(done.epochs, 6);
    }

    #[test]
    fn a_job_that_does_not_parse_is_answered_with_the_problem() {
        let (outbox, mut inbox) = mpsc::channel(4);
        Refits::new(64 << 20).start(v1::RefitJob::default(), outbox);
        match inbox.blocking_recv().and_then(|m| m.kind) {
            Some(worker_message::Kind::RefitDone(done)) => {
                assert!(done.error.contains("layers"), "{}", done.error);
            }
            other => panic!("expected an error answer, got {other:?}"),
        }
    }
}

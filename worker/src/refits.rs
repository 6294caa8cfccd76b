//! Refit jobs (`refit.proto`): a master started with `--refits-on-workers` may hand this
//! worker an autoencoder refit. Each runs on a thread of its own with the master's own
//! training code (`poms-manifold`), so the answer has the bits the master's would; the
//! process-wide refit core budget keeps several jobs from crowding each other out.

use std::collections::HashMap;
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use poms_manifold::train::train_watched;
use poms_manifold::wire::{RefitRequest, refit_done};
use poms_proto::v1::{self, worker_message};
use tokio::sync::mpsc;

/// Least time between two progress reports of one job.
const REPORT_EVERY: Duration = Duration::from_millis(250);

/// The jobs this worker is training, by id, with their stop flags.
#[derive(Debug, Default, Clone)]
pub struct Refits {
    running: Arc<Mutex<HashMap<u64, Arc<AtomicBool>>>>,
}

fn message(kind: worker_message::Kind) -> v1::WorkerMessage {
    v1::WorkerMessage { kind: Some(kind) }
}

impl Refits {
    /// Starts training `job` on a thread of its own, reporting to `outbox`; a job that
    /// does not parse is answered with the problem. The job (up to the largest message)
    /// is unpacked on that thread too, not on the stream's task.
    pub fn start(&self, job: v1::RefitJob, outbox: mpsc::Sender<v1::WorkerMessage>) {
        let job_id = job.job_id;
        let stop = Arc::new(AtomicBool::new(false));
        self.lock().insert(job_id, Arc::clone(&stop));
        let running = self.clone();
        let spawned = std::thread::Builder::new()
            .name("poms-refit".into())
            .spawn(move || {
                let done = match RefitRequest::from_wire(&job) {
                    Ok(request) => train(request, &stop, &outbox),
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

/// Trains one job; `None` when it was stopped.
fn train(
    request: RefitRequest,
    stop: &AtomicBool,
    outbox: &mpsc::Sender<v1::WorkerMessage>,
) -> Option<v1::RefitDone> {
    let RefitRequest {
        job_id,
        autoencoder,
        rows,
        config,
        mut rng,
    } = request;
    tracing::info!(
        job = job_id,
        rows = rows.len(),
        max_epochs = config.max_epochs,
        "refit started"
    );
    let started = Instant::now();
    let mut last_report = Instant::now();
    let (trained, report) = train_watched(&autoencoder, &rows, &config, &mut rng, &mut |p| {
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
    });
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
        Refits::default().start(refit_job(7, &ae, &rows, &config, &rng), outbox);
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

    #[test]
    fn a_job_that_does_not_parse_is_answered_with_the_problem() {
        let (outbox, mut inbox) = mpsc::channel(4);
        Refits::default().start(v1::RefitJob::default(), outbox);
        match inbox.blocking_recv().and_then(|m| m.kind) {
            Some(worker_message::Kind::RefitDone(done)) => {
                assert!(done.error.contains("layers"), "{}", done.error);
            }
            other => panic!("expected an error answer, got {other:?}"),
        }
    }
}

//! Refits on workers (`serve --refits-on-workers`): the desk that hands an experiment's
//! autoencoder refit to a worker and brings the answer back.
//!
//! A worker is eligible when its `Hello.golden_refit` equals this master's own digest
//! ([`poms_manifold::golden`]): then its training gives this master's bits. A job goes to
//! the eligible worker running the fewest refits (the lowest id on a tie). The experiment
//! waits for the answer, passing the worker's epoch reports on to its watchers; when the
//! worker answers with an error, an answer that does not fit the job, or goes away, the
//! refit is trained here instead, from the same inputs, so the results never depend on
//! where a refit ran. Answers are taken only from the worker that holds the job.

use std::collections::{BTreeMap, HashMap};
use std::ops::ControlFlow;
use std::sync::Mutex;
use std::sync::mpsc;
use std::time::Duration;

use poms_proto::v1::{self, master_message};
use tokio::sync::mpsc::UnboundedSender;

use super::dispatcher::WorkerId;
use crate::manifold::autoencoder::Autoencoder;
use crate::manifold::train::{EpochProgress, TrainConfig, TrainReport};
use crate::manifold::wire;
use crate::operators::RemoteTrainer;
use crate::rng::ChaCha8Rng;

/// What a job's worker reported.
#[derive(Debug)]
enum Event {
    Epoch(u64, f64),
    Done(Box<v1::RefitDone>),
    Lost(String),
}

#[derive(Debug)]
struct Eligible {
    name: String,
    outbox: UnboundedSender<v1::MasterMessage>,
    running: usize,
}

#[derive(Debug)]
struct Job {
    worker: WorkerId,
    events: mpsc::Sender<Event>,
}

#[derive(Debug, Default)]
struct State {
    /// This master's golden refit digest, once `--refits-on-workers` enabled the desk.
    digest: Option<u64>,
    /// Largest message the worker streams carry, bytes: a larger job is trained here.
    max_job_bytes: usize,
    workers: BTreeMap<WorkerId, Eligible>,
    jobs: HashMap<u64, Job>,
    next_job: u64,
}

/// The refit jobs in flight and the workers that may take them.
#[derive(Debug, Default)]
pub struct RefitDesk {
    state: Mutex<State>,
}

impl RefitDesk {
    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Lets refits go to workers whose golden refit matches this process's, in jobs of
    /// at most `max_job_bytes`.
    pub fn enable(&self, max_job_bytes: usize) {
        let digest = poms_manifold::golden::golden_refit_digest();
        let mut state = self.lock();
        state.digest = Some(digest);
        state.max_job_bytes = max_job_bytes;
    }

    /// Whether refits may go to workers at all.
    pub fn enabled(&self) -> bool {
        self.lock().digest.is_some()
    }

    /// Workers that may take refits now.
    pub fn eligible_workers(&self) -> usize {
        self.lock().workers.len()
    }

    /// A worker joined; it may take refits if the desk is enabled and `golden_refit` is
    /// this master's digest. Returns whether it may.
    pub fn add_worker(
        &self,
        worker: WorkerId,
        name: &str,
        golden_refit: u64,
        outbox: UnboundedSender<v1::MasterMessage>,
    ) -> bool {
        let mut state = self.lock();
        let Some(digest) = state.digest else {
            return false;
        };
        if golden_refit == 0 {
            tracing::info!(worker = %name, "worker takes no refits: it offers none (--no-refits, or a worker older than refits)");
            return false;
        }
        if golden_refit != digest {
            tracing::warn!(worker = %name, "worker takes no refits: its golden refit differs from the master's (its CPU picks other matrix kernels, or another build)");
            return false;
        }
        state.workers.insert(
            worker,
            Eligible {
                name: name.to_owned(),
                outbox,
                running: 0,
            },
        );
        true
    }

    /// A worker left: its jobs are trained by the master instead.
    pub fn remove_worker(&self, worker: WorkerId) {
        let mut state = self.lock();
        state.workers.remove(&worker);
        let lost: Vec<u64> = state
            .jobs
            .iter()
            .filter(|(_, job)| job.worker == worker)
            .map(|(id, _)| *id)
            .collect();
        for id in lost {
            if let Some(job) = state.jobs.remove(&id) {
                let _ = job.events.send(Event::Lost("the worker left".into()));
            }
        }
    }

    /// A worker's progress report; ignored unless it holds the job.
    pub fn epoch(&self, worker: WorkerId, report: &v1::RefitEpoch) {
        let state = self.lock();
        if let Some(job) = state
            .jobs
            .get(&report.job_id)
            .filter(|j| j.worker == worker)
        {
            let _ = job
                .events
                .send(Event::Epoch(report.epoch, report.test_loss));
        }
    }

    /// A worker's answer; returns `false` (and drops it) unless the worker holds the job.
    pub fn done(&self, worker: WorkerId, done: v1::RefitDone) -> bool {
        let mut state = self.lock();
        if state
            .jobs
            .get(&done.job_id)
            .is_none_or(|j| j.worker != worker)
        {
            return false;
        }
        let Some(job) = state.jobs.remove(&done.job_id) else {
            return false;
        };
        if let Some(w) = state.workers.get_mut(&worker) {
            w.running = w.running.saturating_sub(1);
        }
        let _ = job.events.send(Event::Done(Box::new(done)));
        true
    }

    /// Sends a job to the least busy eligible worker; `None` when there is none. The job
    /// (a copy of the training set) is built outside the lock, which worker streams and
    /// other experiments share.
    fn send(
        &self,
        make: impl FnOnce(u64) -> v1::RefitJob,
    ) -> Option<(u64, String, mpsc::Receiver<Event>)> {
        let (job_id, max_job_bytes) = {
            let mut state = self.lock();
            if state.workers.is_empty() {
                return None;
            }
            state.next_job += 1;
            (state.next_job, state.max_job_bytes)
        };
        let job = make(job_id);
        let bytes = prost::Message::encoded_len(&job);
        if bytes > max_job_bytes {
            tracing::warn!(
                bytes,
                limit = max_job_bytes,
                "refit trained here: its job is larger than the largest message (raise --max-message-mib on the master and the workers)"
            );
            return None;
        }
        let message = v1::MasterMessage {
            kind: Some(master_message::Kind::Refit(job)),
        };
        let mut state = self.lock();
        let (&worker, _) = state
            .workers
            .iter()
            .min_by_key(|(id, w)| (w.running, **id))?;
        let eligible = state.workers.get_mut(&worker)?;
        if eligible.outbox.send(message).is_err() {
            return None;
        }
        eligible.running += 1;
        let name = eligible.name.clone();
        let (events, received) = mpsc::channel();
        state.jobs.insert(job_id, Job { worker, events });
        Some((job_id, name, received))
    }

    /// Forgets a job the experiment stopped waiting for and tells its worker to stop.
    fn cancel(&self, job_id: u64) {
        let mut state = self.lock();
        if let Some(job) = state.jobs.remove(&job_id)
            && let Some(w) = state.workers.get_mut(&job.worker)
        {
            w.running = w.running.saturating_sub(1);
            let _ = w.outbox.send(v1::MasterMessage {
                kind: Some(master_message::Kind::RefitCancel(v1::RefitCancel {
                    job_id,
                })),
            });
        }
    }
}

/// How often a waiting experiment looks at its watcher (to notice a cancellation) when
/// the worker reports nothing.
const WATCH_EVERY: Duration = Duration::from_millis(500);

impl RemoteTrainer for RefitDesk {
    fn train(
        &self,
        start: &Autoencoder,
        rows: &[Vec<f32>],
        config: &TrainConfig,
        rng: &ChaCha8Rng,
        on_epoch: &mut dyn FnMut(EpochProgress) -> ControlFlow<()>,
    ) -> Option<(Autoencoder, TrainReport, ChaCha8Rng)> {
        let (job_id, worker, events) =
            self.send(|job_id| wire::refit_job(job_id, start, rows, config, rng))?;
        tracing::info!(worker = %worker, job = job_id, rows = rows.len(), "refit sent to a worker");
        let held_out = config.test_share > 0.0;
        let (mut epoch, mut loss) = (0, f64::NAN);
        loop {
            let event = match events.recv_timeout(WATCH_EVERY) {
                Ok(event) => Some(event),
                Err(mpsc::RecvTimeoutError::Timeout) => None,
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    Some(Event::Lost("the desk forgot the job".into()))
                }
            };
            match event {
                Some(Event::Epoch(e, l)) => (epoch, loss) = (e.min(config.max_epochs), l),
                Some(Event::Done(done)) => {
                    return match wire::refit_outcome(&done, start, config) {
                        Ok(outcome) => Some(outcome),
                        Err(problem) => {
                            tracing::warn!(worker = %worker, job = job_id, %problem, "refit answer refused; training it here");
                            None
                        }
                    };
                }
                Some(Event::Lost(why)) => {
                    tracing::warn!(worker = %worker, job = job_id, "refit lost ({why}); training it here");
                    return None;
                }
                None => {}
            }
            if epoch > 0 || event.is_none() {
                let heard = on_epoch(EpochProgress {
                    epoch,
                    max_epochs: config.max_epochs,
                    test_loss: loss,
                    held_out,
                });
                if heard.is_break() {
                    self.cancel(job_id);
                    return None;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::manifold::planted::planted_manifold;
    use crate::manifold::rng::{Stream, stream};
    use crate::manifold::train::train;
    use tokio::sync::mpsc::{UnboundedReceiver, unbounded_channel};

    type Trained = Option<(Autoencoder, TrainReport, ChaCha8Rng)>;

    fn setup() -> (Arc<RefitDesk>, Autoencoder, Vec<Vec<f32>>, TrainConfig) {
        let desk = Arc::new(RefitDesk::default());
        desk.enable(64 << 20);
        let ae = Autoencoder::new(60, 8, 2, &mut stream(1, Stream::Manifold));
        let config = TrainConfig {
            max_epochs: 2,
            ..TrainConfig::fast(8, 0.25)
        };
        (desk, ae, planted_manifold(24, 1), config)
    }

    fn join(desk: &RefitDesk, worker: WorkerId) -> UnboundedReceiver<v1::MasterMessage> {
        let (outbox, inbox) = unbounded_channel();
        let digest = poms_manifold::golden::golden_refit_digest();
        assert!(desk.add_worker(worker, &format!("w{worker}"), digest, outbox));
        inbox
    }

    /// Starts a refit on another thread, as an experiment thread would.
    fn start(
        desk: &Arc<RefitDesk>,
        ae: &Autoencoder,
        rows: &[Vec<f32>],
        config: &TrainConfig,
    ) -> std::thread::JoinHandle<Trained> {
        let (desk, ae, rows, config) = (Arc::clone(desk), ae.clone(), rows.to_vec(), *config);
        std::thread::spawn(move || {
            let rng = stream(2, Stream::Manifold);
            desk.train(
                &ae,
                &rows,
                &config,
                &rng,
                &mut |_| ControlFlow::Continue(()),
            )
        })
    }

    fn job_of(inbox: &mut UnboundedReceiver<v1::MasterMessage>) -> v1::RefitJob {
        match inbox.blocking_recv().and_then(|m| m.kind) {
            Some(master_message::Kind::Refit(job)) => job,
            other => panic!("expected a refit job, got {other:?}"),
        }
    }

    #[test]
    fn only_a_worker_with_the_master_s_golden_refit_takes_refits() {
        let (desk, ..) = setup();
        let (outbox, _inbox) = unbounded_channel();
        assert!(!desk.add_worker(1, "old", 0, outbox.clone()));
        assert!(!desk.add_worker(2, "other-cpu", 12345, outbox));
        assert_eq!(desk.eligible_workers(), 0);
        let off = RefitDesk::default();
        let (outbox, _inbox) = unbounded_channel();
        let digest = poms_manifold::golden::golden_refit_digest();
        assert!(!off.add_worker(3, "w", digest, outbox), "not enabled");
    }

    #[test]
    fn the_answer_is_taken_from_the_worker_holding_the_job_only() {
        let (desk, ae, rows, config) = setup();
        let mut inbox = join(&desk, 1);
        let _other = join(&desk, 2);
        let waiting = start(&desk, &ae, &rows, &config);
        let job = job_of(&mut inbox);
        let request = poms_manifold::wire::RefitRequest::from_wire(&job).expect("parses");
        let mut rng = request.rng.clone();
        let (trained, report) = train(
            &request.autoencoder,
            &request.rows,
            &request.config,
            &mut rng,
        );
        let answer = wire::refit_done(job.job_id, &trained, &report, &rng);
        assert!(
            !desk.done(2, answer.clone()),
            "worker 2 does not hold the job"
        );
        assert!(desk.done(1, answer.clone()));
        assert!(!desk.done(1, answer), "answered once");
        let (got, got_report, _) = waiting.join().expect("thread").expect("trained remotely");
        assert_eq!(got.flat_weights(), trained.flat_weights());
        assert_eq!(got_report, report);
    }

    #[test]
    fn a_job_whose_worker_leaves_or_fails_is_trained_here() {
        let (desk, ae, rows, config) = setup();
        let mut inbox = join(&desk, 1);
        let waiting = start(&desk, &ae, &rows, &config);
        let _ = job_of(&mut inbox);
        desk.remove_worker(1);
        assert!(
            waiting.join().expect("thread").is_none(),
            "left: train here"
        );

        let mut inbox = join(&desk, 2);
        let waiting = start(&desk, &ae, &rows, &config);
        let job = job_of(&mut inbox);
        let failed = v1::RefitDone {
            job_id: job.job_id,
            error: "no memory".into(),
            ..v1::RefitDone::default()
        };
        assert!(desk.done(2, failed));
        assert!(
            waiting.join().expect("thread").is_none(),
            "failed: train here"
        );
        assert!(
            desk.send(|id| v1::RefitJob {
                job_id: id,
                ..job.clone()
            })
            .is_some()
        );
    }
}

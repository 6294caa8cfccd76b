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
//!
//! When the experiment keeps refit snapshots (`refit.pb`), the job asks for them at the
//! keeper's interval and starts from the kept one if there is one; each snapshot the
//! worker sends is checked against the refit and kept as the master's own. So a worker
//! that goes away in the middle of a long refit costs the epochs since its last snapshot,
//! not the refit: the master continues from that snapshot.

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
use crate::operators::{RemoteSnapshots, RemoteTrainer};
use crate::rng::ChaCha8Rng;

/// What a job's worker reported.
#[derive(Debug)]
enum Event {
    Epoch(u64, f64),
    /// A snapshot is waiting in the job's `snapshot` slot.
    Kept,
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
    /// The latest snapshot the experiment has not taken yet: a newer one replaces it, so
    /// a worker that sends faster than the experiment keeps costs one snapshot of memory.
    snapshot: Option<Box<v1::RefitSnapshot>>,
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

    /// A worker's snapshot of a job's refit; returns `false` (and drops it) unless the
    /// worker holds the job.
    pub fn kept(&self, worker: WorkerId, kept: v1::RefitKept) -> bool {
        let mut state = self.lock();
        let Some(job) = state
            .jobs
            .get_mut(&kept.job_id)
            .filter(|j| j.worker == worker)
        else {
            return false;
        };
        if let Some(snapshot) = kept.snapshot
            && job.snapshot.replace(Box::new(snapshot)).is_none()
        {
            let _ = job.events.send(Event::Kept);
        }
        true
    }

    /// Takes the snapshot waiting for job `job_id`, if any.
    fn take_snapshot(&self, job_id: u64) -> Option<Box<v1::RefitSnapshot>> {
        self.lock().jobs.get_mut(&job_id)?.snapshot.take()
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
        state.jobs.insert(
            job_id,
            Job {
                worker,
                events,
                snapshot: None,
            },
        );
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
        snapshots: Option<RemoteSnapshots<'_>>,
    ) -> Option<(Autoencoder, TrainReport, ChaCha8Rng)> {
        let (job_id, worker, events) = self.send(|job_id| v1::RefitJob {
            resume_from: snapshots.and_then(|s| s.from).map(wire::snapshot_to_wire),
            snapshot_every_seconds: snapshots.map(|s| s.keeper.interval().as_secs_f64()),
            ..wire::refit_job(job_id, start, rows, config, rng)
        })?;
        let from_epoch = snapshots.and_then(|s| s.from).map_or(0, |s| s.epochs);
        tracing::info!(worker = %worker, job = job_id, rows = rows.len(), from_epoch, "refit sent to a worker");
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
            let heard_nothing = event.is_none();
            match event {
                Some(Event::Epoch(e, l)) => (epoch, loss) = (e.min(config.max_epochs), l),
                Some(Event::Kept) => {
                    if let Some(snapshot) = self.take_snapshot(job_id) {
                        keep(&snapshot, snapshots, &worker, job_id);
                    }
                }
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
            if epoch > 0 || heard_nothing {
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

/// Keeps a worker's snapshot of job `job_id` when it is one of this refit (checked as a
/// `refit.pb` is) and not a finished one (the answer carries that).
fn keep(
    snapshot: &v1::RefitSnapshot,
    snapshots: Option<RemoteSnapshots<'_>>,
    worker: &str,
    job_id: u64,
) {
    let Some(snapshots) = snapshots else {
        tracing::warn!(worker = %worker, job = job_id, "refit snapshot the job did not ask for; dropped");
        return;
    };
    match wire::snapshot_from_wire(snapshot, &snapshots.shape) {
        Ok(snapshot) if !snapshot.finished => snapshots.keeper.keep(&snapshot),
        Ok(_) => {
            tracing::warn!(worker = %worker, job = job_id, "finished refit snapshot dropped: the answer carries it");
        }
        Err(problem) => {
            tracing::warn!(worker = %worker, job = job_id, %problem, "refit snapshot refused");
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::manifold::planted::planted_manifold;
    use crate::manifold::rng::{Stream, stream};
    use crate::manifold::snapshot::{RefitKeeper, RefitSnapshot};
    use crate::manifold::train::{Resume, train, train_resumable};
    use crate::manifold::wire::SnapshotShape;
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
                None,
            )
        })
    }

    /// Keeps every snapshot it is given.
    #[derive(Debug, Default)]
    struct KeepAll(Mutex<Vec<RefitSnapshot>>);

    impl RefitKeeper for KeepAll {
        fn interval(&self) -> Duration {
            Duration::ZERO
        }
        fn keep(&self, snapshot: &RefitSnapshot) {
            self.0.lock().expect("lock").push(snapshot.clone());
        }
    }

    impl KeepAll {
        fn epochs(&self) -> Vec<u64> {
            self.0
                .lock()
                .expect("lock")
                .iter()
                .map(|s| s.epochs)
                .collect()
        }
    }

    /// The refit of [`setup`] with 6 epochs, trained here, and every snapshot of it.
    fn snapshots_of(
        ae: &Autoencoder,
        rows: &[Vec<f32>],
    ) -> (TrainConfig, SnapshotShape, Vec<RefitSnapshot>) {
        let config = TrainConfig {
            max_epochs: 6,
            ..TrainConfig::fast(8, 0.25)
        };
        let rng = stream(2, Stream::Manifold);
        let shape = SnapshotShape::of_refit(ae, rows, &config, &rng);
        let all = KeepAll::default();
        let resume = Resume {
            inputs: shape.inputs,
            from: None,
            keeper: &all,
        };
        train_resumable(
            ae,
            rows,
            &config,
            &mut rng.clone(),
            &mut |_| ControlFlow::Continue(()),
            Some(resume),
        );
        let kept = all.0.into_inner().expect("lock");
        // Epochs 1 to 5, then the finished refit at epoch 6.
        assert_eq!(kept.len(), 6);
        assert!(kept[5].finished && !kept[4].finished);
        (config, shape, kept)
    }

    fn kept_message(job_id: u64, snapshot: &RefitSnapshot) -> v1::RefitKept {
        v1::RefitKept {
            job_id,
            snapshot: Some(wire::snapshot_to_wire(snapshot)),
        }
    }

    #[test]
    fn a_worker_s_snapshots_are_kept_and_the_job_starts_from_the_kept_one() {
        let (desk, ae, rows, _) = setup();
        let (config, shape, all) = snapshots_of(&ae, &rows);
        let mut inbox = join(&desk, 1);
        let keeper = Arc::new(KeepAll::default());
        let waiting = {
            let (desk, ae, rows, keeper) = (
                Arc::clone(&desk),
                ae.clone(),
                rows.clone(),
                Arc::clone(&keeper),
            );
            let from = all[1].clone();
            std::thread::spawn(move || {
                let snapshots = RemoteSnapshots {
                    shape,
                    from: Some(&from),
                    keeper: &*keeper,
                };
                let rng = stream(2, Stream::Manifold);
                desk.train(
                    &ae,
                    &rows,
                    &config,
                    &rng,
                    &mut |_| ControlFlow::Continue(()),
                    Some(snapshots),
                )
            })
        };
        let job = job_of(&mut inbox);
        assert_eq!(
            job.snapshot_every_seconds,
            Some(0.0),
            "the keeper's interval"
        );
        assert_eq!(job.resume_from, Some(wire::snapshot_to_wire(&all[1])));
        assert!(
            !desk.kept(2, kept_message(job.job_id, &all[3])),
            "not worker 2's job"
        );
        assert!(desk.kept(1, kept_message(job.job_id, &all[3])));
        // Bounded wait for the experiment thread to keep it.
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        while keeper.epochs().is_empty() {
            assert!(std::time::Instant::now() < deadline, "never kept");
            std::thread::sleep(Duration::from_millis(1));
        }
        assert_eq!(keeper.epochs(), vec![4]);
        desk.remove_worker(1);
        assert!(
            waiting.join().expect("thread").is_none(),
            "left: train here"
        );
        assert_eq!(
            keeper.0.lock().expect("lock").as_slice(),
            &all[3..4],
            "the worker's snapshot, bit for bit"
        );
    }

    #[test]
    fn a_newer_snapshot_replaces_one_the_experiment_has_not_taken() {
        let (desk, ae, rows, _) = setup();
        let (_, _, all) = snapshots_of(&ae, &rows);
        let _inbox = join(&desk, 1);
        let (job_id, _, events) = desk
            .send(|id| {
                wire::refit_job(
                    id,
                    &ae,
                    &rows,
                    &TrainConfig::fast(8, 0.25),
                    &stream(2, Stream::Manifold),
                )
            })
            .expect("sent");
        assert!(desk.kept(1, kept_message(job_id, &all[0])));
        assert!(desk.kept(1, kept_message(job_id, &all[2])));
        assert!(matches!(events.try_recv(), Ok(Event::Kept)));
        assert!(events.try_recv().is_err(), "one notice for both");
        let taken = desk.take_snapshot(job_id).expect("waiting");
        assert_eq!(*taken, wire::snapshot_to_wire(&all[2]));
        assert!(desk.take_snapshot(job_id).is_none());
    }

    #[test]
    fn only_an_unfinished_snapshot_of_this_refit_is_kept() {
        let (_, ae, rows, _) = setup();
        let (_, shape, all) = snapshots_of(&ae, &rows);
        let keeper = KeepAll::default();
        let snapshots = RemoteSnapshots {
            shape,
            from: None,
            keeper: &keeper,
        };
        let other = RefitSnapshot {
            inputs: shape.inputs ^ 1,
            ..all[2].clone()
        };
        keep(&wire::snapshot_to_wire(&other), Some(snapshots), "w", 1);
        keep(&wire::snapshot_to_wire(&all[5]), Some(snapshots), "w", 1);
        keep(&wire::snapshot_to_wire(&all[2]), None, "w", 1);
        assert!(
            keeper.epochs().is_empty(),
            "another refit's, a finished one, one not asked for"
        );
        keep(&wire::snapshot_to_wire(&all[2]), Some(snapshots), "w", 1);
        assert_eq!(keeper.epochs(), vec![3]);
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

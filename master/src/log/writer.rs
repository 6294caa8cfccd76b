//! Writing `log.mcap` as a run goes.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::Path;
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use mcap::records::MessageHeader;
use mcap::{Compression, WriteOptions, Writer};
use poms_envs::{Evaluation, Status};
use poms_proto::v1;
use prost::Message as _;

use super::reader::{Flow, RawMessage, stream_raw};
use super::{LogError, topics};
use crate::archive::{GridArchive, Insertion};
use crate::config::ExperimentSpec;
use crate::driver::{IterationRecord, Observer, ObserverError};
use crate::log::SequencedChannel as Channel;
use crate::operators::{Candidate, Origin, RefitReport};

/// File name of the log inside a results folder.
pub const LOG_FILE: &str = "log.mcap";

/// What goes into the log beyond the default.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LogOptions {
    /// Log the parameters of every evaluation, not only of inserted policies.
    pub all_params: bool,
}

/// Writes the experiment log; an [`Observer`] of the run.
///
/// Messages of an iteration are written once it is back: its refit (if the iteration opens
/// a loop with one), its evaluations in candidate order, the policies taken in (or all of
/// them), then its metrics. A new loop first closes the current chunk, so a crash loses at
/// most the loop in progress.
///
/// Encoding, compressing and writing happen on a thread of the log's own (~2 ms for an
/// iteration of 200, a third of an experiment's serial work between rollouts), so the
/// next iteration's children go out meanwhile. At most four iterations wait for it;
/// [`LogWriter::sync`] (at checkpoints) and [`LogWriter::finish`] wait for all of them. A
/// write that fails is reported by the next call.
pub struct LogWriter {
    jobs: Option<SyncSender<Job>>,
    thread: Option<JoinHandle<Result<(), LogError>>>,
    options: LogOptions,
    pending: Vec<Evaluation>,
    opened: Instant,
    last_iteration: Instant,
}

/// Iterations that may wait for the log thread before the experiment waits for it.
const QUEUED_ITERATIONS: usize = 4;

/// Work for the log thread.
enum Job {
    Iteration(Box<IterationJob>),
    /// Flush and `fsync`; the position goes back on the channel.
    Sync(mpsc::Sender<Result<v1::LogPosition, LogError>>),
}

/// One iteration to log, with its times taken when it came back.
struct IterationJob {
    record: IterationRecord,
    candidates: Vec<Candidate>,
    evaluations: Vec<Evaluation>,
    outcomes: Vec<Insertion>,
    times: IterationTimes,
}

/// When an iteration came back, for its metrics record.
#[derive(Debug, Clone, Copy)]
struct IterationTimes {
    /// Wall clock, Unix nanoseconds (the messages' log time).
    time_ns: u64,
    /// Seconds since the previous iteration came back.
    seconds: f64,
    /// Seconds since the log was opened.
    elapsed: f64,
}

/// The file side of the log: what the log thread owns.
struct LogFile {
    writer: Writer<BufWriter<File>>,
    /// A second handle on the file, to `fsync` it at checkpoints.
    file: File,
    spec: Channel,
    evaluations: Channel,
    policies: Channel,
    iterations: Channel,
    refits: Channel,
    options: LogOptions,
    operator: String,
    current_loop: u64,
}

impl std::fmt::Debug for LogWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogWriter")
            .field("options", &self.options)
            .finish_non_exhaustive()
    }
}

/// Wall-clock nanoseconds since the Unix epoch (0 if the clock is before it).
fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

impl LogWriter {
    /// Creates (truncates) the log at `path` and writes the spec record.
    pub fn create(
        path: &Path,
        spec: &ExperimentSpec,
        spec_toml: &str,
        options: LogOptions,
    ) -> Result<Self, LogError> {
        Self::start(
            LogFile::create(path, spec, spec_toml, options)?,
            Instant::now(),
        )
    }

    /// Continues the log at `path` of an interrupted run from a checkpoint: the messages
    /// the checkpoint counted (`position`) are copied, with their original times and
    /// sequence numbers, into a new file that then replaces the old one, and writing goes
    /// on from there. Messages written after the checkpoint (the loop that was cut short)
    /// are dropped: the resumed run writes them again. The spec record is given
    /// `spec_toml`, the folder's spec now (a run carried on to a larger budget).
    pub fn resume(
        path: &Path,
        spec: &ExperimentSpec,
        spec_toml: &str,
        position: &v1::LogPosition,
    ) -> Result<Self, LogError> {
        let file = LogFile::resume(path, spec, spec_toml, position)?;
        // The checkpoint is a file: an elapsed time that is no duration (negative,
        // infinite, NaN, beyond `Duration`) restarts the clock rather than panicking.
        let opened = Duration::try_from_secs_f64(position.elapsed_seconds)
            .ok()
            .and_then(|elapsed| Instant::now().checked_sub(elapsed))
            .unwrap_or_else(Instant::now);
        Self::start(file, opened)
    }

    fn start(file: LogFile, opened: Instant) -> Result<Self, LogError> {
        let (jobs, inbox) = mpsc::sync_channel(QUEUED_ITERATIONS);
        let options = file.options;
        let thread = std::thread::Builder::new()
            .name("poms-log".into())
            .spawn(move || file.serve(&inbox))
            .map_err(|source| LogError::Io {
                path: LOG_FILE.into(),
                source,
            })?;
        Ok(Self {
            jobs: Some(jobs),
            thread: Some(thread),
            options,
            pending: Vec::new(),
            opened,
            last_iteration: Instant::now(),
        })
    }

    /// Hands `job` to the log thread; if it has stopped, its error.
    fn send(&mut self, job: Job) -> Result<(), LogError> {
        let sent = self.jobs.as_ref().map(|jobs| jobs.send(job));
        match sent {
            Some(Ok(())) => Ok(()),
            _ => Err(self.stopped()),
        }
    }

    /// Why the log thread stopped (it only stops on an error, or when told to finish).
    fn stopped(&mut self) -> LogError {
        self.jobs = None;
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(Err(error))) => error,
            Some(Err(_)) => LogError::Writer("the log thread panicked".into()),
            Some(Ok(Ok(()))) | None => {
                LogError::Writer("the log was already closed after an earlier error".into())
            }
        }
    }

    /// Logs one finished iteration (on the log thread: a failure is reported by the next
    /// call, [`Self::sync`] or [`Self::finish`]).
    pub fn write_iteration(
        &mut self,
        record: &IterationRecord,
        candidates: &[Candidate],
        evaluations: &[Evaluation],
        outcomes: &[Insertion],
    ) -> Result<(), LogError> {
        // A refit resumed from its snapshot brings training done before the interruption:
        // kept work, so the active time counts it (else its share could pass 100%).
        let earlier = record
            .refit
            .as_ref()
            .and_then(|r| r.detail.as_ref())
            .and_then(|d| Duration::try_from_secs_f64(d.earlier_seconds).ok());
        if let Some(opened) = earlier.and_then(|e| self.opened.checked_sub(e)) {
            self.opened = opened;
        }
        let now = Instant::now();
        let times = IterationTimes {
            time_ns: now_ns(),
            seconds: now.duration_since(self.last_iteration).as_secs_f64(),
            elapsed: now.duration_since(self.opened).as_secs_f64(),
        };
        self.last_iteration = now;
        self.send(Job::Iteration(Box::new(IterationJob {
            record: record.clone(),
            candidates: candidates.to_vec(),
            evaluations: evaluations.to_vec(),
            outcomes: outcomes.to_vec(),
            times,
        })))
    }

    /// Waits for every queued iteration, closes the current chunk and makes everything
    /// written so far durable (`fsync`); returns how much the log holds, for a checkpoint.
    pub fn sync(&mut self) -> Result<v1::LogPosition, LogError> {
        let (reply, position) = mpsc::channel();
        self.send(Job::Sync(reply))?;
        match position.recv() {
            Ok(Ok(mut position)) => {
                position.elapsed_seconds = self.opened.elapsed().as_secs_f64();
                Ok(position)
            }
            Ok(Err(error)) => Err(error),
            Err(_) => Err(self.stopped()),
        }
    }

    /// Waits for every queued iteration, then closes the last chunk and writes the summary
    /// and footer.
    pub fn finish(mut self) -> Result<(), LogError> {
        self.jobs = None;
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(LogError::Writer("the log thread panicked".into())),
            None => Ok(()),
        }
    }
}

impl LogFile {
    /// Creates (truncates) the log at `path` and writes the spec record.
    fn create(
        path: &Path,
        spec: &ExperimentSpec,
        spec_toml: &str,
        options: LogOptions,
    ) -> Result<Self, LogError> {
        let mut log = Self::open(path, spec, options)?;
        let env = spec.env.spec();
        let record = v1::ExperimentSpecRecord {
            spec_toml: spec_toml.to_owned(),
            env: spec.env.name().to_owned(),
            algo: spec.algo.name().to_owned(),
            seed: spec.seed,
            task_seed: spec.task_seed,
            param_count: u32::try_from(env.param_count()).unwrap_or(u32::MAX),
            cell_count: GridArchive::new(env.grid).cell_count() as u64,
            all_params: options.all_params,
            writer_version: env!("CARGO_PKG_VERSION").to_owned(),
        };
        let mut channel = log.spec;
        log.write(&mut channel, now_ns(), &record)?;
        log.spec = channel;
        log.writer.flush()?;
        Ok(log)
    }

    /// [`LogWriter::resume`]'s file side.
    fn resume(
        path: &Path,
        spec: &ExperimentSpec,
        spec_toml: &str,
        position: &v1::LogPosition,
    ) -> Result<Self, LogError> {
        let io = |path: &Path| {
            let path = path.to_owned();
            move |source| LogError::Io { path, source }
        };
        let old = File::open(path).map_err(io(path))?;
        let temporary = path.with_extension("mcap.resuming");
        let options = LogOptions {
            all_params: position.all_params,
        };
        let mut log = Self::open(&temporary, spec, options)?;
        let wanted = [
            (topics::SPEC, position.spec),
            (topics::EVALUATIONS, position.evaluations),
            (topics::POLICIES, position.policies),
            (topics::ITERATIONS, position.iterations),
            (topics::REFITS, position.refits),
        ];
        let mut copy = |raw: RawMessage<'_>| -> Result<Flow, LogError> {
            let Some((_, keep)) = wanted.iter().find(|(topic, _)| *topic == raw.topic) else {
                return Ok(Flow::Continue);
            };
            let mut channel = log.channel(raw.topic);
            if raw.header.sequence < *keep && raw.header.sequence == channel.sequence {
                let header = MessageHeader {
                    channel_id: channel.id,
                    ..*raw.header
                };
                let respecified = (raw.topic == topics::SPEC)
                    .then(|| v1::ExperimentSpecRecord::decode(raw.data).ok())
                    .flatten()
                    .filter(|record| record.spec_toml != spec_toml)
                    .map(|record| {
                        v1::ExperimentSpecRecord {
                            spec_toml: spec_toml.to_owned(),
                            ..record
                        }
                        .encode_to_vec()
                    });
                let data = respecified.as_deref().unwrap_or(raw.data);
                log.writer.write_to_known_channel(&header, data)?;
                channel.sequence += 1;
                log.set_channel(raw.topic, channel);
            }
            Ok(Flow::Continue)
        };
        let end = stream_raw(BufReader::with_capacity(1 << 20, old), path, &mut copy)?;
        for (topic, keep) in wanted {
            let copied = log.channel(topic).sequence;
            if copied != keep {
                return Err(LogError::Resume(format!(
                    "{} holds {copied} messages on {topic} before the checkpoint, which counted \
                     {keep}{}",
                    path.display(),
                    end.damage.map(|d| format!(" ({d})")).unwrap_or_default()
                )));
            }
        }
        log.sync()?;
        std::fs::rename(&temporary, path).map_err(io(path))?;
        Ok(log)
    }

    /// The log thread: writes jobs in order until the experiment side hangs up, then
    /// finishes the file. Stops at the first failed write (the error is the thread's
    /// result).
    fn serve(mut self, jobs: &Receiver<Job>) -> Result<(), LogError> {
        while let Ok(job) = jobs.recv() {
            match job {
                Job::Iteration(job) => self.write_iteration(&job)?,
                Job::Sync(reply) => {
                    let _ = reply.send(self.sync());
                }
            }
        }
        self.writer.finish()?;
        Ok(())
    }

    /// Opens a new file at `path` with the channels registered and nothing written.
    fn open(path: &Path, spec: &ExperimentSpec, options: LogOptions) -> Result<Self, LogError> {
        let io = |source| LogError::Io {
            path: path.to_owned(),
            source,
        };
        let file = File::create(path).map_err(io)?;
        let handle = file.try_clone().map_err(io)?;
        let mut writer = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            // Level 1: the records are mostly float parameters, which zstd's default level
            // (3) shrank only 0.3% more, at ~11% of a busy master's CPU (sweep profile).
            .compression_level(1)
            .compression_threads(0)
            .profile("poms")
            .create(BufWriter::new(file))?;
        let mut channel = |message: &str, topic: &str| -> Result<Channel, LogError> {
            let schema = writer.add_schema(
                &format!("poms.v1.{message}"),
                "protobuf",
                poms_proto::FILE_DESCRIPTOR_SET,
            )?;
            let id = writer.add_channel(schema, topic, "protobuf", &BTreeMap::new())?;
            Ok(Channel::new(id))
        };
        let spec_channel = channel("ExperimentSpecRecord", topics::SPEC)?;
        let evaluations = channel("EvaluationRecord", topics::EVALUATIONS)?;
        let policies = channel("PolicyRecord", topics::POLICIES)?;
        let iterations = channel("IterationMetrics", topics::ITERATIONS)?;
        let refits = channel("ManifoldRefit", topics::REFITS)?;
        Ok(Self {
            writer,
            file: handle,
            spec: spec_channel,
            evaluations,
            policies,
            iterations,
            refits,
            options,
            operator: spec.algo.name().to_owned(),
            current_loop: 0,
        })
    }

    fn channel(&self, topic: &str) -> Channel {
        match topic {
            topics::SPEC => self.spec,
            topics::EVALUATIONS => self.evaluations,
            topics::POLICIES => self.policies,
            topics::ITERATIONS => self.iterations,
            _ => self.refits,
        }
    }

    fn set_channel(&mut self, topic: &str, channel: Channel) {
        match topic {
            topics::SPEC => self.spec = channel,
            topics::EVALUATIONS => self.evaluations = channel,
            topics::POLICIES => self.policies = channel,
            topics::ITERATIONS => self.iterations = channel,
            _ => self.refits = channel,
        }
    }

    /// Closes the current chunk and makes everything written so far durable (`fsync`);
    /// returns how much the log holds (`elapsed_seconds` is the experiment side's to fill).
    fn sync(&mut self) -> Result<v1::LogPosition, LogError> {
        self.writer.flush()?;
        self.file.sync_data().map_err(|source| LogError::Io {
            path: "log.mcap".into(),
            source,
        })?;
        Ok(v1::LogPosition {
            spec: self.spec.sequence,
            evaluations: self.evaluations.sequence,
            policies: self.policies.sequence,
            iterations: self.iterations.sequence,
            refits: self.refits.sequence,
            elapsed_seconds: 0.0,
            coverage_rows: 0,
            all_params: self.options.all_params,
        })
    }

    fn write(
        &mut self,
        channel: &mut Channel,
        time_ns: u64,
        message: &impl prost::Message,
    ) -> Result<(), LogError> {
        let header = channel.next_header(time_ns);
        self.writer
            .write_to_known_channel(&header, &message.encode_to_vec())?;
        Ok(())
    }

    /// Logs a refit of a learned model that opened a loop (see [`refit_record`]).
    fn write_refit(&mut self, refit: &v1::ManifoldRefit) -> Result<(), LogError> {
        let mut channel = self.refits;
        let result = self.write(&mut channel, now_ns(), refit);
        self.refits = channel;
        result
    }

    /// Logs one finished iteration.
    fn write_iteration(&mut self, job: &IterationJob) -> Result<(), LogError> {
        let IterationJob {
            record,
            candidates,
            evaluations,
            outcomes,
            times,
        } = job;
        let time = times.time_ns;
        if record.loop_index != self.current_loop {
            // Close the previous loop's chunk so a crash keeps it.
            self.writer.flush()?;
            self.current_loop = record.loop_index;
        }
        if let Some(report) = &record.refit {
            self.write_refit(&refit_record(record.loop_index, report))?;
        }
        let first_id = record.evaluations - candidates.len() as u64;
        let mut evaluation_channel = self.evaluations;
        let mut policy_channel = self.policies;
        for (index, ((candidate, evaluation), outcome)) in
            candidates.iter().zip(evaluations).zip(outcomes).enumerate()
        {
            let evaluation_id = first_id + index as u64;
            let message = v1::EvaluationRecord {
                evaluation_id,
                r#loop: record.loop_index,
                iteration: record.iteration,
                parent_cell: candidate.parent.map(|c| c as u64),
                operator: self.operator.clone(),
                origin: origin_to_wire(candidate.origin) as i32,
                descriptor: evaluation.descriptor.clone(),
                cell: outcome.cell().map(|c| c as u64),
                outcome: outcome_to_wire(*outcome) as i32,
                steps: evaluation.steps,
                status: status_to_wire(evaluation.status) as i32,
            };
            self.write(&mut evaluation_channel, time, &message)?;
            if outcome.inserted() || self.options.all_params {
                let policy = v1::PolicyRecord {
                    evaluation_id,
                    cell: outcome.cell().map(|c| c as u64),
                    inserted: outcome.inserted(),
                    params: packed(&candidate.params),
                };
                self.write(&mut policy_channel, time, &policy)?;
            }
        }
        self.evaluations = evaluation_channel;
        self.policies = policy_channel;

        let seconds = times.seconds;
        let metrics = v1::IterationMetrics {
            evaluations: record.evaluations,
            r#loop: record.loop_index,
            iteration: record.iteration,
            filled: record.filled as u64,
            coverage: record.coverage,
            new_cells: record.new_cells as u64,
            replaced: record.replaced as u64,
            failed: record.failed as u64,
            parameter_space_share: record.parameter_space_share,
            refit_test_loss: record.refit.as_ref().map(|r| r.test_loss),
            refit_epochs: record.refit.as_ref().map(|r| r.epochs),
            evaluations_per_second: if seconds > 0.0 {
                candidates.len() as f64 / seconds
            } else {
                0.0
            },
            elapsed_seconds: times.elapsed,
        };
        let mut channel = self.iterations;
        let result = self.write(&mut channel, time, &metrics);
        self.iterations = channel;
        result
    }
}

/// The [`v1::ManifoldRefit`] logged for a refit that opened `loop_index`: its loss, epochs,
/// loss curves and the model's weights after it.
pub fn refit_record(loop_index: u64, report: &RefitReport) -> v1::ManifoldRefit {
    let detail = report.detail.as_deref();
    let pack = |values: Option<&Vec<f32>>| values.map(|v| packed(v)).unwrap_or_default();
    v1::ManifoldRefit {
        r#loop: loop_index,
        test_loss: report.test_loss,
        epochs: report.epochs,
        train_loss_curve: pack(detail.map(|d| &d.train_curve)),
        test_loss_curve: pack(detail.map(|d| &d.test_curve)),
        weights: pack(detail.map(|d| &d.weights)),
        seconds: detail.map_or(0.0, |d| d.seconds),
        rows: detail.map_or(0, |d| d.rows as u64),
    }
}

impl Observer for LogWriter {
    fn evaluated(
        &mut self,
        _: &IterationRecord,
        evaluations: &[Evaluation],
    ) -> Result<(), ObserverError> {
        self.pending = evaluations.to_vec();
        Ok(())
    }

    fn iteration(
        &mut self,
        record: &IterationRecord,
        candidates: &[Candidate],
        outcomes: &[Insertion],
        _: &GridArchive,
    ) -> Result<(), ObserverError> {
        let evaluations = std::mem::take(&mut self.pending);
        if evaluations.len() != candidates.len() {
            return Err(format!(
                "the log heard {} evaluations for {} candidates of iteration {}",
                evaluations.len(),
                candidates.len(),
                record.iteration
            )
            .into());
        }
        Ok(self.write_iteration(record, candidates, &evaluations, outcomes)?)
    }
}

fn packed(values: &[f32]) -> Vec<u8> {
    let mut out = Vec::new();
    poms_proto::pack_f32(values, &mut out);
    out
}

pub(crate) fn origin_to_wire(origin: Origin) -> v1::Origin {
    match origin {
        Origin::Fresh => v1::Origin::Fresh,
        Origin::ParameterSpace => v1::Origin::ParameterSpace,
        Origin::LatentSpace => v1::Origin::LatentSpace,
    }
}

pub(crate) fn outcome_to_wire(outcome: Insertion) -> v1::InsertionOutcome {
    match outcome {
        Insertion::NewCell { .. } => v1::InsertionOutcome::NewCell,
        Insertion::Replaced { .. } => v1::InsertionOutcome::Replaced,
        Insertion::Kept { .. } => v1::InsertionOutcome::Kept,
        Insertion::Failed => v1::InsertionOutcome::Failed,
    }
}

fn status_to_wire(status: Status) -> v1::EvaluationStatus {
    match status {
        Status::Ok => v1::EvaluationStatus::Ok,
        Status::Diverged => v1::EvaluationStatus::Diverged,
        Status::InvalidInput => v1::EvaluationStatus::InvalidInput,
    }
}

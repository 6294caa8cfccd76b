//! The simulated worker slots, run in a child process (`scale --slots-child ...`) so that
//! their CPU does not mix with the master's.
//!
//! The slots are workers of `worker_threads` threads each (one by default), each a worker
//! connection speaking the real protocol: a `Hello` with this build's true golden rollouts
//! (so it passes the master's join check honestly) and its thread count, credit for
//! `prefetch` batches per thread (at most 16) like `poms-worker`, a result and one more
//! credit per batch, and heartbeats; refit jobs go to `poms-worker`'s own trainer. It
//! "runs" a batch by giving each policy, in order, to its earliest free thread for that
//! policy's simulated rollout time (one thread: the sum of the batch's times); the batch is
//! answered when its last policy ends. Its clocks are virtual: a policy starts when its
//! thread's previous one ended (or when the batch arrived, if the thread was idle), so the
//! timer's granularity does not add up across back-to-back batches.
//!
//! The child ends when its standard input closes, then prints one line:
//! `STATS evaluations batches busy_seconds cpu_seconds`, one `BINS` line of busy
//! slot-seconds per bin of `bin_ms` since the parent's origin (UNIX nanoseconds) and, when
//! asked for phases of `phase_batch` policies, a `PHASES` line (`scale/phases.rs`).

use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use poms_proto::v1::workers_client::WorkersClient;
use poms_proto::v1::{self, master_message, worker_message};
use tokio::sync::mpsc;
use tokio::time::Instant;
use tokio_stream::wrappers::ReceiverStream;

use super::phases::{self, ChunkTimes};
use super::sim::{self, Distribution, Model};
use super::timer::Timer;

/// What the child was asked to run.
#[derive(Debug, Clone)]
pub struct ChildArgs {
    pub url: String,
    pub slots: usize,
    pub model: Model,
    pub prefetch: u32,
    /// UNIX nanoseconds the busy-time bins count from.
    pub origin_ns: u128,
    pub bin_ms: u64,
    /// Threads of each simulated worker; `slots / worker_threads` workers.
    pub worker_threads: usize,
    /// Policies per batch of the one experiment whose phases to report; 0: none.
    pub phase_batch: usize,
}

#[derive(Default)]
struct Totals {
    evaluations: u64,
    batches: u64,
    busy: f64,
    bins: Vec<f64>,
    chunks: Vec<ChunkTimes>,
}

impl Totals {
    /// Adds the busy interval `[start, end)` (seconds since the origin) to the bins of
    /// `bin_seconds`, in whole nanoseconds so no bin edge is missed to rounding.
    fn add(&mut self, start: f64, end: f64, bin_seconds: f64) {
        self.busy += end - start;
        let nanos = |t: f64| (t.max(0.0) * 1e9) as u64;
        let (mut t, end, width) = (nanos(start), nanos(end), nanos(bin_seconds).max(1));
        while t < end {
            let bin = (t / width) as usize;
            let bin_end = ((t / width + 1) * width).min(end);
            if self.bins.len() <= bin {
                self.bins.resize(bin + 1, 0.0);
            }
            self.bins[bin] += (bin_end - t) as f64 / 1e9;
            t = bin_end;
        }
    }
}

fn message(kind: worker_message::Kind) -> v1::WorkerMessage {
    v1::WorkerMessage { kind: Some(kind) }
}

/// Seconds since the origin of `instant`, through the offset between the two clocks.
struct Clock {
    instant: Instant,
    origin_offset: f64,
}

impl Clock {
    fn new(origin_ns: u128) -> Self {
        let now_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        Self {
            instant: Instant::now(),
            origin_offset: (now_ns as f64 - origin_ns as f64) / 1e9,
        }
    }

    fn seconds(&self, at: Instant) -> f64 {
        self.origin_offset + at.saturating_duration_since(self.instant).as_secs_f64()
    }
}

async fn slot(
    args: Arc<ChildArgs>,
    index: usize,
    distributions: Arc<std::collections::HashMap<poms_envs::EnvKind, Distribution>>,
    totals: Arc<Mutex<Totals>>,
    clock: Arc<Clock>,
    timer: Timer,
) -> Result<(), String> {
    // As poms-worker dials: no Nagle delay on the small result and credit messages.
    let channel = tonic::transport::Endpoint::from_shared(args.url.clone())
        .map_err(|e| format!("slot {index}: {e}"))?
        .tcp_nodelay(true)
        .connect()
        .await
        .map_err(|e| format!("slot {index}: connect: {e}"))?;
    const MAX_MESSAGE_BYTES: usize = 64 << 20;
    let mut client = WorkersClient::new(channel)
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    // The worker's own refit trainer: snapshots and cancels as a real worker handles them.
    let refits = poms_worker::refits::Refits::new(MAX_MESSAGE_BYTES);
    let (tx, rx) = mpsc::channel(64);
    let threads = args.worker_threads.max(1);
    let mut hello = poms_proto::wire::hello(
        &format!("sim{index}"),
        u32::try_from(threads).unwrap_or(u32::MAX),
        env!("CARGO_PKG_VERSION"),
        &poms_envs::golden::golden_rollouts(),
    );
    if super::refits_on_workers()? {
        hello.golden_refit = poms_manifold::golden::golden_refit_digest();
    }
    let _ = tx.send(message(worker_message::Kind::Hello(hello))).await;
    let credit = args
        .prefetch
        .saturating_mul(u32::try_from(threads).unwrap_or(u32::MAX))
        .min(poms_proto::MAX_WORKER_CREDIT);
    let _ = tx
        .send(message(worker_message::Kind::Credit(v1::Credit {
            batches: credit,
        })))
        .await;
    let mut inbound = client
        .join(ReceiverStream::new(rx))
        .await
        .map_err(|e| format!("slot {index}: join refused: {e}"))?
        .into_inner();
    let bin_seconds = args.bin_ms as f64 / 1000.0;
    // When each thread is next free (virtual time).
    let mut lanes = vec![Instant::now(); threads];
    // Batches answered when their timers fire, in whatever order they end.
    let (answered, mut answers) = mpsc::unbounded_channel::<v1::EvaluationResult>();
    let mut heartbeat = tokio::time::interval(Duration::from_millis(500));
    let mut credit_in_results = false;
    // Per chunk in hand: its size, arrival and simulated work, for the phases.
    let mut in_hand: std::collections::HashMap<u64, (usize, f64, f64)> = Default::default();
    loop {
        tokio::select! {
            message = inbound.message() => match message {
                Ok(Some(v1::MasterMessage { kind: Some(master_message::Kind::Batch(batch)) })) => {
                    let (result, durations) = answer(&batch, &distributions, args.model)?;
                    let now = Instant::now();
                    let work: Duration = durations.iter().sum();
                    let mut end = now;
                    {
                        let mut totals = totals.lock().unwrap_or_else(|p| p.into_inner());
                        for took in durations {
                            let lane = (0..threads).min_by_key(|&i| lanes[i]).unwrap_or(0);
                            let start = lanes[lane].max(now);
                            lanes[lane] = start + took;
                            end = end.max(lanes[lane]);
                            totals.add(clock.seconds(start), clock.seconds(lanes[lane]), bin_seconds);
                        }
                    }
                    in_hand.insert(
                        batch.batch_id,
                        (batch.count as usize, clock.seconds(now), work.as_secs_f64()),
                    );
                    let done = timer.at(end.into_std());
                    let answered = answered.clone();
                    tokio::spawn(async move {
                        let _ = done.await;
                        let _ = answered.send(result);
                    });
                }
                Ok(Some(v1::MasterMessage { kind: Some(master_message::Kind::Refit(job)) })) => {
                    refits.start(job, tx.clone());
                }
                Ok(Some(v1::MasterMessage { kind: Some(master_message::Kind::RefitCancel(cancel)) })) => {
                    refits.cancel(cancel.job_id);
                }
                Ok(Some(v1::MasterMessage { kind: Some(master_message::Kind::Welcome(welcome)) })) => {
                    credit_in_results = welcome.credit_in_results;
                }
                Ok(Some(_)) => {}
                Ok(None) | Err(_) => return Ok(()),
            },
            Some(mut result) = answers.recv() => {
                {
                    let mut totals = totals.lock().unwrap_or_else(|p| p.into_inner());
                    totals.evaluations += result.evaluations.len() as u64;
                    totals.batches += 1;
                    if let Some((count, arrived, work)) = in_hand.remove(&result.batch_id) {
                        totals.chunks.push(ChunkTimes {
                            id: result.batch_id,
                            count,
                            worker: index,
                            arrived,
                            answered: clock.seconds(Instant::now()),
                            work,
                        });
                    }
                }
                // As poms-worker: the next credit inside the result when the master takes it.
                result.credit = u32::from(credit_in_results);
                if tx.send(message(worker_message::Kind::Result(result))).await.is_err()
                    || (!credit_in_results
                        && tx.send(message(worker_message::Kind::Credit(v1::Credit { batches: 1 }))).await.is_err())
                {
                    return Ok(());
                }
            }
            _ = heartbeat.tick() => {
                if tx.send(message(worker_message::Kind::Heartbeat(v1::Heartbeat {}))).await.is_err() {
                    return Ok(());
                }
            }
        }
    }
}

/// The simulated result of `batch` and each of its rollouts' durations.
fn answer(
    batch: &v1::EvaluationBatch,
    distributions: &std::collections::HashMap<poms_envs::EnvKind, Distribution>,
    model: Model,
) -> Result<(v1::EvaluationResult, Vec<Duration>), String> {
    let env = poms_proto::wire::check_batch(batch)
        .map_err(|e| format!("batch {}: {e}", batch.batch_id))?;
    let distribution = distributions
        .get(&env.kind)
        .ok_or_else(|| format!("no measured rollout times for {}", env.kind))?;
    let values = poms_proto::unpack_f32(&batch.params, batch.count as usize * env.param_count())
        .map_err(|e| format!("batch {}: {e}", batch.batch_id))?;
    let mut took = Vec::with_capacity(batch.count as usize);
    let evaluations = values
        .chunks_exact(env.param_count().max(1))
        .map(|policy| {
            let (evaluation, duration) = sim::simulate(&env, distribution, model, policy);
            took.push(duration);
            poms_proto::wire::evaluation_to_wire(&evaluation)
        })
        .collect();
    Ok((
        v1::EvaluationResult {
            batch_id: batch.batch_id,
            experiment_id: batch.experiment_id.clone(),
            evaluations,
            credit: 0,
        },
        took,
    ))
}

/// CPU seconds this process has used (user + system), from `/proc/self/stat`.
pub fn process_cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return f64::NAN;
    };
    // Fields after the command name (which may hold spaces) start after the last ')'.
    let Some(rest) = stat.rsplit_once(')').map(|(_, rest)| rest) else {
        return f64::NAN;
    };
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the whole line: 11 and 12 after the name.
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|f| f.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    (ticks(11) + ticks(12)) / 100.0
}

/// The child process's main: runs the slots until standard input closes.
pub fn child_main(args: ChildArgs) -> Result<(), Box<dyn std::error::Error>> {
    let distributions = Arc::new(sim::load_all(&sim::data_dir())?);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let args = Arc::new(args);
    let totals = Arc::new(Mutex::new(Totals::default()));
    let clock = Arc::new(Clock::new(args.origin_ns));
    let timer = Timer::start()?;
    for index in 0..args.slots / args.worker_threads.max(1) {
        let (args, distributions, totals, clock, timer) = (
            Arc::clone(&args),
            Arc::clone(&distributions),
            Arc::clone(&totals),
            Arc::clone(&clock),
            timer.clone(),
        );
        runtime.spawn(async move {
            if let Err(problem) = slot(args, index, distributions, totals, clock, timer).await {
                eprintln!("{problem}");
            }
        });
    }
    // The parent closes our standard input when the measurement is over.
    let mut sink = String::new();
    while std::io::stdin().read_line(&mut sink).is_ok_and(|n| n > 0) {
        sink.clear();
    }
    runtime.shutdown_timeout(Duration::from_millis(200));
    let totals = totals.lock().unwrap_or_else(|p| p.into_inner());
    println!(
        "STATS {} {} {:.6} {:.3}",
        totals.evaluations,
        totals.batches,
        totals.busy,
        process_cpu_seconds()
    );
    let bins: Vec<String> = totals.bins.iter().map(|b| format!("{b:.4}")).collect();
    println!("BINS {}", bins.join(" "));
    if args.phase_batch > 0
        && let Some(found) = phases::phases(&totals.chunks, args.slots, args.phase_batch)
    {
        println!("{}", found.to_line());
    }
    Ok(())
}

//! One measurement: a real master (dispatcher, worker streams, Experiments API, experiment
//! threads, results folders and logs) in this process, `slots` simulated slots in a child
//! process, a set of experiments submitted over gRPC and followed to the end.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use poms_master::config::ExperimentSpec;
use poms_master::service::dispatcher::{Counters, Dispatcher};
use poms_master::service::{ServeConfig, serve_with_dispatcher};
use poms_proto::v1;
use poms_proto::v1::experiments_client::ExperimentsClient;

use super::phases::Phases;
use super::sim::Model;
use super::slots::process_cpu_seconds;

/// Busy-time bins the child reports, milliseconds.
pub const BIN_MS: u64 = 50;

/// What one measurement found.
#[derive(Debug, Clone)]
pub struct Point {
    pub slots: usize,
    /// Evaluations of all experiments.
    pub evaluations: u64,
    /// From the first submission to the last experiment's end, seconds.
    pub wall: f64,
    /// Until the first experiment ended (every experiment still running), seconds.
    pub first_done: f64,
    /// Simulated rollout time the slots spent, slot-seconds.
    pub busy: f64,
    /// Busy slot-seconds per [`BIN_MS`] bin since the first submission.
    pub bins: Vec<f64>,
    /// CPU seconds of this process (the master) over the measurement.
    pub master_cpu: f64,
    /// CPU seconds of the slots' process.
    pub slots_cpu: f64,
    /// Evaluations the slots answered.
    pub answered: u64,
    /// Batches the slots answered.
    pub batches: u64,
    pub counters: Counters,
    /// Per experiment id, a digest of its result files.
    pub digests: BTreeMap<String, u64>,
    /// Per experiment id, its iterations' times from its log (see
    /// [`super::bound::iteration_times`]).
    pub iterations: BTreeMap<String, Vec<(f64, bool)>>,
    /// The one experiment's rollout phases, when asked for (`phase_batch`).
    pub phases: Option<Phases>,
}

impl Point {
    pub fn utilisation(&self) -> f64 {
        self.busy / (self.slots as f64 * self.wall)
    }

    /// Utilisation while every experiment was still running.
    pub fn steady_utilisation(&self) -> f64 {
        let bin = BIN_MS as f64 / 1000.0;
        let bins = ((self.first_done / bin) as usize).min(self.bins.len());
        if bins == 0 {
            return self.utilisation();
        }
        self.bins[..bins].iter().sum::<f64>() / (self.slots as f64 * bins as f64 * bin)
    }

    pub fn rate(&self) -> f64 {
        self.evaluations as f64 / self.wall
    }

    /// Master CPU per evaluation, microseconds.
    pub fn cpu_per_evaluation(&self) -> f64 {
        1e6 * self.master_cpu / self.evaluations as f64
    }
}

fn unix_ns() -> u128 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos())
}

/// The slots' child process; it stops when its standard input closes.
fn spawn_slots(
    url: &str,
    slots: usize,
    model: Model,
    prefetch: u32,
    worker_threads: usize,
    origin_ns: u128,
    phase_batch: usize,
) -> std::io::Result<Child> {
    Command::new(std::env::current_exe()?)
        .args([
            "--slots-child",
            url,
            &slots.to_string(),
            &model.time_scale.to_string(),
            &model.reach.to_string(),
            &prefetch.to_string(),
            &origin_ns.to_string(),
            &BIN_MS.to_string(),
            &worker_threads.to_string(),
            &phase_batch.to_string(),
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
}

/// What the slots' process reports: evaluations, batches, busy slot-seconds, its CPU
/// seconds, the busy bins and, when asked for, the phases.
type SlotsReport = (u64, u64, f64, f64, Vec<f64>, Option<Phases>);

/// The child's report lines, after closing its input.
fn finish_slots(mut child: Child) -> Result<SlotsReport, String> {
    drop(child.stdin.take());
    let stdout = child.stdout.take().ok_or("no child stdout")?;
    let mut stats = None;
    let mut bins = Vec::new();
    let mut phases = None;
    for line in BufReader::new(stdout).lines() {
        let line = line.map_err(|e| e.to_string())?;
        if let Some(rest) = line.strip_prefix("STATS ") {
            let f: Vec<&str> = rest.split_whitespace().collect();
            let num = |i: usize| {
                f.get(i)
                    .and_then(|v| v.parse::<f64>().ok())
                    .unwrap_or(f64::NAN)
            };
            stats = Some((num(0) as u64, num(1) as u64, num(2), num(3)));
        } else if let Some(rest) = line.strip_prefix("BINS") {
            bins = rest
                .split_whitespace()
                .filter_map(|v| v.parse().ok())
                .collect();
        } else if let Some(rest) = line.strip_prefix("PHASES ") {
            phases = Phases::parse(rest);
        }
    }
    let status = child.wait().map_err(|e| e.to_string())?;
    let (evaluations, batches, busy, cpu) = stats.ok_or(format!(
        "the slots' process ended ({status}) without its figures"
    ))?;
    Ok((evaluations, batches, busy, cpu, bins, phases))
}

/// FNV-1a over the run's result files (pure functions of the spec).
pub fn digest(dir: &Path) -> Result<u64, String> {
    let mut hash = 0xcbf2_9ce4_8422_2325_u64;
    for name in ["coverage.csv", "archive.csv", "archive_params.f32"] {
        let bytes =
            std::fs::read(dir.join(name)).map_err(|e| format!("{}/{name}: {e}", dir.display()))?;
        for byte in bytes.iter().chain(name.as_bytes()) {
            hash = (hash ^ u64::from(*byte)).wrapping_mul(0x0100_0000_01b3);
        }
    }
    Ok(hash)
}

/// Runs `specs` on a fresh master with `slots` simulated slots.
pub fn measure(
    specs: &[ExperimentSpec],
    slots: usize,
    model: Model,
    prefetch: u32,
    worker_threads: usize,
    max_chunk: usize,
    phase_batch: usize,
) -> Result<Point, Box<dyn std::error::Error>> {
    if worker_threads == 0 || !slots.is_multiple_of(worker_threads) {
        return Err(format!(
            "{slots} slots cannot be cut into workers of {worker_threads} threads \
             (POMS_BENCH_WORKER_THREADS must divide every slot count)"
        )
        .into());
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let results = tempfile::tempdir()?;
    let dispatcher = Arc::new(Dispatcher::new());
    let listener = runtime.block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))?;
    let url = format!("http://{}", listener.local_addr()?);
    let mut config = ServeConfig::new(results.path().to_owned());
    config.verify_share = 0.0;
    config.refits_on_workers = super::refits_on_workers()?;
    config.limits.max_chunk = max_chunk;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = runtime.spawn(serve_with_dispatcher(
        config,
        Arc::clone(&dispatcher),
        listener,
        async {
            let _ = stopped.await;
        },
    ));
    let origin_ns = unix_ns();
    let child = spawn_slots(
        &url,
        slots,
        model,
        prefetch,
        worker_threads,
        origin_ns,
        phase_batch,
    )?;
    let deadline = Instant::now() + Duration::from_secs(60);
    while (dispatcher.worker_threads() as usize) < slots {
        if Instant::now() > deadline {
            return Err(format!(
                "{} of {slots} slots joined in 60 s",
                dispatcher.worker_threads()
            )
            .into());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let cpu_before = process_cpu_seconds();
    let started = Instant::now();
    let started_offset = (unix_ns() - origin_ns) as f64 / 1e9;
    let (ends, first_done) = runtime.block_on(submit_and_follow(&url, specs))?;
    let wall = started.elapsed().as_secs_f64();
    let master_cpu = process_cpu_seconds() - cpu_before;
    let counters = dispatcher.counters();
    let (answered, batches, busy, slots_cpu, mut bins, phases) = finish_slots(child)?;
    let _ = stop.send(());
    let _ = runtime.block_on(async { tokio::time::timeout(Duration::from_secs(10), server).await });
    // Bins count from the child's origin; the measurement started a little later.
    let skip = (started_offset / (BIN_MS as f64 / 1000.0)) as usize;
    bins.drain(..skip.min(bins.len()));
    let mut digests = BTreeMap::new();
    let mut iterations = BTreeMap::new();
    let mut evaluations = 0;
    for (id, progress) in &ends {
        if progress.state != v1::ExperimentState::Done as i32 {
            return Err(format!(
                "experiment {id} ended {:?}: {}",
                progress.state, progress.error
            )
            .into());
        }
        evaluations += progress.evaluations;
        digests.insert(id.clone(), digest(&results.path().join(id))?);
        iterations.insert(
            id.clone(),
            super::bound::iteration_times(&results.path().join(id))?,
        );
    }
    Ok(Point {
        slots,
        evaluations,
        wall,
        first_done,
        busy,
        bins,
        master_cpu,
        slots_cpu,
        answered,
        batches,
        counters,
        digests,
        iterations,
        phases,
    })
}

/// Submits every spec, then waits for each to end; returns their final progress by id and
/// the seconds from the first submission to the first experiment's end.
async fn submit_and_follow(
    url: &str,
    specs: &[ExperimentSpec],
) -> Result<(BTreeMap<String, v1::Progress>, f64), Box<dyn std::error::Error>> {
    let mut client = ExperimentsClient::connect(url.to_owned()).await?;
    let started = Instant::now();
    let mut ids = Vec::new();
    for spec in specs {
        let response = client
            .submit(v1::SubmitRequest {
                spec_toml: toml::to_string(spec)?,
                spec: None,
            })
            .await?;
        ids.push(response.into_inner().experiment_id);
    }
    let mut watchers = tokio::task::JoinSet::new();
    for id in ids {
        let mut client = client.clone();
        watchers.spawn(async move {
            let mut stream = client
                .watch(v1::ExperimentRef {
                    experiment_id: id.clone(),
                })
                .await?
                .into_inner();
            let mut last = None;
            while let Some(progress) = stream.message().await? {
                let terminal = poms_master::service::registry::is_terminal(progress.state);
                last = Some(progress);
                if terminal {
                    break;
                }
            }
            let progress = last.ok_or_else(|| tonic::Status::internal("no progress"))?;
            Ok::<_, tonic::Status>((id, progress, Instant::now()))
        });
    }
    let mut ends = BTreeMap::new();
    let mut first_done = f64::INFINITY;
    while let Some(joined) = watchers.join_next().await {
        let (id, progress, at) = joined??;
        first_done = first_done.min(at.duration_since(started).as_secs_f64());
        ends.insert(id, progress);
    }
    Ok((ends, first_done))
}

/// Where a point's figures go as a CSV row.
pub fn csv_row(
    scenario: &str,
    point: &Point,
    bound: Option<(f64, f64)>,
    between: Option<super::bound::Between>,
) -> String {
    format!(
        "{scenario},{},{},{:.3},{:.1},{:.4},{:.4},{:.2},{:.3},{:.3},{},{},{},{}",
        point.slots,
        point.evaluations,
        point.wall,
        point.rate(),
        point.utilisation(),
        point.steady_utilisation(),
        point.cpu_per_evaluation(),
        point.slots_cpu,
        point.first_done,
        bound.map_or_else(String::new, |b| format!("{:.4}", b.0)),
        bound.map_or_else(String::new, |b| format!("{:.4}", b.1)),
        between.map_or_else(String::new, |b| format!("{:.4}", b.least / b.took)),
        between.map_or_else(String::new, |b| format!("{:.4}", b.least_online / b.took)),
    )
}

/// The header of [`csv_row`].
pub const CSV_HEADER: &str = "scenario,slots,evaluations,wall_s,evaluations_per_s,utilisation,steady_utilisation,master_cpu_us_per_eval,slots_cpu_s,first_done_s,bound_utilisation,online_bound_utilisation,between_refits_bound_over_measured,between_refits_online_bound_over_measured";

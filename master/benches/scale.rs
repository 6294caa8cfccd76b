//! Scale by simulation: how busy hundreds of workers are on one master.
//!
//! Run: `cargo bench -p poms-master --bench scale [-- SECTION...]`, sections:
//! - `single`: one PoMS experiment at the paper's schedule (2,000 initial policies, then
//!   loops of 100 iterations of 200 children, a refit before each loop), from 1 to 512
//!   slots, with the bound its synchronous schedule sets and the online bound (no
//!   dispatcher knows a rollout's length before it runs; see `scale/bound.rs`) beside the
//!   measured utilisation, and where its rollout phases go (`scale/phases.rs`: the
//!   dispatcher's fan-out, the round trip to a worker's next chunk);
//! - `sweep`: 40 experiments at once (the 8 algorithms × seeds 1–5) of 4,000 evaluations,
//!   rollouts ×20, from 64 to 512 slots: where the master runs out of CPU;
//! - `paper-sweep`: the same 40 at 20,000 evaluations each (one loop of the paper's 100
//!   iterations after the initial 2,000: the paper's refit density), rollouts ×100, on 512
//!   slots: a sweep whose demand fits the master's CPU on this machine;
//! - `measure [ENV...]`: re-measures the rollout-time distributions the slots draw from,
//!   into `benches/data/rollout_times/ENV.csv` (not run by default).
//!
//! `single`, `sweep` and `paper-sweep` run by default. Each point is a real master in this process
//! (dispatcher, worker streams, Experiments API, experiment threads, results folders and
//! MCAP logs on a temporary folder) and `S` simulated slots in a child process (this bench
//! re-executed with a hidden `--slots-child`, so the master's CPU figure is its own),
//! over real gRPC on loopback. A slot is a single-thread worker: it joins with this build's
//! true golden rollouts, takes batches on credit like `poms-worker` and "runs" each by
//! waiting its rollouts' measured durations (`scale/sim.rs`: a policy's parameter bits
//! pick one measured rollout and a descriptor, so results are a function of the spec).
//! Verification is off (`verify_share` 0): it re-runs a share of rollouts, so with it the
//! same figures hold for `1 + share` times the rollouts.
//!
//! Checked at every point: every experiment ends `done`; each batch sent was answered and
//! accepted exactly once (none dropped, rejected or re-queued) and the slots answered
//! exactly the budgets' evaluations; every experiment's `coverage.csv`, `archive.csv`
//! and `archive_params.f32` are byte-identical at every slot count, and for `single` to
//! the embedded run of the same experiment.
//!
//! Figures: evaluations/s, slot utilisation (simulated rollout time / (slots × wall);
//! for the sweep also "steady", up to the first experiment's end, before the tail where
//! fewer experiments are left than slots can serve), master CPU per evaluation (this
//! process's user + system time over the run / evaluations: it includes the experiments'
//! own work, refits too; the embedded run's CPU is printed for comparison). Written as a
//! table to stdout and, with the figure `scale.png`, as `scale.csv` to POMS_BENCH_OUT.
//!
//! Knobs (environment):
//! - POMS_BENCH_SMOKE=1 (or any run without cargo bench's `--bench`, as `cargo test` makes;
//!   `benches/common/mode.rs`): a tiny run (slots 1 and 8, a few hundred evaluations, 8
//!   experiments in the sweep, refits of 2 epochs, rollouts at measured speed) that still
//!   checks every invariant, in seconds;
//! - POMS_BENCH_ENV: the env (default striker2d);
//! - POMS_BENCH_SLOTS / POMS_BENCH_SWEEP_SLOTS: comma-separated slot counts;
//! - POMS_BENCH_TIME_SCALE: rollout durations in `single` are the measured ones times this
//!   (default 1: real speed);
//! - POMS_BENCH_SWEEP_TIME_SCALE: the same for `sweep` (default 20: at real 2D-Striker
//!   speed 512 slots would ask ~500,000 evaluations/s of a 2-core master; see
//!   docs/benchmarks.md, "Scale (simulated workers)");
//! - POMS_BENCH_LOOPS: loops after the initial population in `single` (default 2);
//! - POMS_BENCH_SWEEP_EVALS: each sweep experiment's budget (default 4,000);
//! - POMS_BENCH_PAPER_SWEEP_SLOTS / _EVALS / _TIME_SCALE: the same for `paper-sweep`
//!   (defaults 512, 20,000, 100);
//! - POMS_BENCH_SCHEDULE: the AE schedule of the manifold methods (default fast);
//! - POMS_BENCH_REACH: cells a simulated descriptor can land in (default 1,500);
//! - POMS_BENCH_PREFETCH: batches a worker holds per thread (default 2, as `poms-worker`;
//!   at most 16 in all);
//! - POMS_BENCH_WORKER_THREADS: rollout threads of each simulated worker (default 1): the
//!   slots are then `slots / threads` workers, each running a batch's rollouts on its
//!   earliest free threads, as `poms-worker` does;
//! - POMS_BENCH_MAX_CHUNK: the master's `--max-chunk` (default 256);
//! - POMS_BENCH_REFITS_ON_WORKERS=1: the master runs with `--refits-on-workers` and the
//!   slots train the autoencoder refits they are sent, for real (default 0: the master
//!   trains them);
//! - POMS_BENCH_OUT: folder for `scale.csv` and `scale.png` (default docs/benchmarks;
//!   a temporary folder under POMS_BENCH_SMOKE).

#[path = "scale/bound.rs"]
mod bound;
#[path = "scale/measure.rs"]
mod measure;
#[path = "common/mode.rs"]
mod mode;
#[path = "scale/phases.rs"]
mod phases;
#[path = "scale/plot.rs"]
mod plot;
#[path = "scale/run.rs"]
mod run;
#[path = "scale/sim.rs"]
mod sim;
#[path = "scale/slots.rs"]
mod slots;
#[path = "scale/timer.rs"]
mod timer;

use std::io::Write;
use std::path::PathBuf;

use poms_envs::EnvKind;
use poms_master::config::{Algo, ExperimentSpec, TrainSchedule};

type Error = Box<dyn std::error::Error>;

fn slot_list(name: &str, default: &[usize]) -> Result<Vec<usize>, Error> {
    match std::env::var(name) {
        Ok(value) => value
            .split(',')
            .map(|s| {
                s.trim()
                    .parse::<usize>()
                    .map_err(|_| format!("{name}: `{s}` is not a slot count").into())
            })
            .collect(),
        Err(_) => Ok(default.to_vec()),
    }
}

/// POMS_BENCH_REFITS_ON_WORKERS=1: the master runs with `--refits-on-workers` and the
/// slots train the refits they are sent for real (their CPU is then the child's, not the
/// master's). An environment knob, so the child (which inherits it) and the master agree.
fn refits_on_workers() -> Result<bool, String> {
    Ok(mode::knob("POMS_BENCH_REFITS_ON_WORKERS", 0u8)? == 1)
}

/// Everything the sections share.
struct Settings {
    smoke: bool,
    env: EnvKind,
    model: sim::Model,
    sweep_model: sim::Model,
    prefetch: u32,
    /// Rollout threads of each simulated worker (slots = workers × threads).
    worker_threads: usize,
    max_chunk: usize,
    schedule: TrainSchedule,
    out: PathBuf,
}

impl Settings {
    /// The manifold settings every spec of the bench gets.
    fn shape(&self, spec: &mut ExperimentSpec) {
        spec.manifold.schedule = self.schedule;
        if self.smoke {
            spec.manifold.max_epochs = Some(2);
        }
    }
}

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--slots-child") {
        return child(&args[1..]);
    }
    let positional = mode::positional_args();
    // `measure` rewrites the data the slots draw from: only when asked, never by default.
    if positional.first().map(String::as_str) == Some("measure") {
        return measure::run(&sim::data_dir(), &positional[1..]);
    }
    let sections = mode::sections(&["single", "sweep", "paper-sweep"]);
    let smoke = mode::Mode::detect() == mode::Mode::Smoke;
    let env: EnvKind = mode::knob::<String>("POMS_BENCH_ENV", "striker2d".into())?.parse()?;
    let schedule: TrainSchedule = poms_master::config::parse_name(&mode::knob::<String>(
        "POMS_BENCH_SCHEDULE",
        "fast".into(),
    )?)
    .map_err(|e| format!("POMS_BENCH_SCHEDULE: {e}"))?;
    let temp = tempfile::tempdir()?;
    let out = if smoke {
        temp.path().to_owned()
    } else {
        mode::knob(
            "POMS_BENCH_OUT",
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs/benchmarks"),
        )?
    };
    let reach = mode::knob("POMS_BENCH_REACH", 1500)?;
    let settings = Settings {
        smoke,
        env,
        model: sim::Model {
            time_scale: mode::knob("POMS_BENCH_TIME_SCALE", 1.0)?,
            reach,
        },
        sweep_model: sim::Model {
            time_scale: mode::knob(
                "POMS_BENCH_SWEEP_TIME_SCALE",
                if smoke { 1.0 } else { 20.0 },
            )?,
            reach,
        },
        prefetch: mode::knob("POMS_BENCH_PREFETCH", 2)?,
        worker_threads: mode::knob("POMS_BENCH_WORKER_THREADS", 1)?,
        max_chunk: mode::knob("POMS_BENCH_MAX_CHUNK", 256)?,
        schedule,
        out,
    };
    let distributions = sim::load_all(&sim::data_dir())?;
    let distribution = distributions.get(&env).ok_or_else(|| {
        format!("no measured rollout times for {env}: run the bench's `measure` section")
    })?;
    println!(
        "{env}: measured rollouts median {:.2} ms, p90 {:.2} ms, max {:.2} ms, mean {:.2} ms; a slot runs {:.0} rollouts/s (single, ×{}), {:.1} (sweep, ×{})",
        1e3 * distribution.quantile_seconds(0.5),
        1e3 * distribution.quantile_seconds(0.9),
        1e3 * distribution.quantile_seconds(1.0),
        1e3 * distribution.mean_seconds(),
        1.0 / (distribution.mean_seconds() * settings.model.time_scale),
        settings.model.time_scale,
        1.0 / (distribution.mean_seconds() * settings.sweep_model.time_scale),
        settings.sweep_model.time_scale,
    );
    let mut csv = vec![run::CSV_HEADER.to_owned()];
    let mut lines = Vec::new();
    if sections.contains(&"single") {
        single(&settings, distribution, &mut csv, &mut lines)?;
    }
    let cases: [(&str, MakeCase); 2] = [
        ("sweep", SweepCase::short),
        ("paper-sweep", SweepCase::paper),
    ];
    for (section, case) in cases {
        if sections.contains(&section) {
            sweep(&settings, &case(&settings)?, &mut csv, &mut lines)?;
        }
    }
    std::fs::create_dir_all(&settings.out)?;
    let mut file = std::fs::File::create(settings.out.join("scale.csv"))?;
    writeln!(file, "{}", csv.join("\n"))?;
    let title = format!("{env}: slot utilisation on one master (2 shared cores)");
    plot::utilisation(&settings.out.join("scale.png"), &title, &lines)?;
    println!("wrote {}/scale.csv and scale.png", settings.out.display());
    Ok(())
}

/// The hidden child mode:
/// `--slots-child URL SLOTS SCALE REACH PREFETCH ORIGIN_NS BIN_MS THREADS`.
fn child(args: &[String]) -> Result<(), Error> {
    let arg = |i: usize| {
        args.get(i)
            .cloned()
            .ok_or_else(|| format!("--slots-child: argument {i} missing"))
    };
    slots::child_main(slots::ChildArgs {
        url: arg(0)?,
        slots: arg(1)?.parse()?,
        model: sim::Model {
            time_scale: arg(2)?.parse()?,
            reach: arg(3)?.parse()?,
        },
        prefetch: arg(4)?.parse()?,
        origin_ns: arg(5)?.parse()?,
        bin_ms: arg(6)?.parse()?,
        worker_threads: arg(7)?.parse()?,
        phase_batch: arg(8)?.parse()?,
    })
}

/// Checks what must hold at every point, whatever the timing.
fn check(point: &run::Point, specs: &[ExperimentSpec]) -> Result<(), Error> {
    let budget: u64 = specs.iter().map(|s| s.evals).sum();
    let c = point.counters;
    let problems = [
        (
            point.evaluations != budget,
            format!("{} evaluations for budgets of {budget}", point.evaluations),
        ),
        (
            point.answered != budget,
            format!(
                "the slots answered {} evaluations for budgets of {budget}",
                point.answered
            ),
        ),
        (
            c.sent != c.accepted || c.accepted != point.batches,
            format!(
                "{} batches sent, {} accepted, {} answered",
                c.sent, c.accepted, point.batches
            ),
        ),
        (
            c.dropped + c.rejected + c.requeued + c.failed > 0,
            format!(
                "batches dropped {}, rejected {}, re-queued {}, failed {}",
                c.dropped, c.rejected, c.requeued, c.failed
            ),
        ),
    ];
    for (wrong, problem) in problems {
        if wrong {
            return Err(format!("{} slots: {problem}", point.slots).into());
        }
    }
    Ok(())
}

/// `bound`: the clairvoyant and the online bound's utilisation.
fn row(name: &str, point: &run::Point, bound: Option<(f64, f64)>, between: Option<bound::Between>) {
    println!(
        "| {name} | {} | {:.0} | {:.1}% | {} | {:.1} | {:.2} | {:.1} s |",
        point.slots,
        point.rate(),
        100.0 * point.utilisation(),
        match (bound, between) {
            (Some((b, online)), Some(between)) => format!(
                "bound {:.1}% (online {:.1}%): measured/bound {:.2} (online {:.2}); between refits {:.2}, online {:.2} ({:.1} s, least {:.1} s, online {:.1} s)",
                100.0 * b,
                100.0 * online,
                point.utilisation() / b,
                point.utilisation() / online,
                between.least / between.took,
                between.least_online / between.took,
                between.took,
                between.least,
                between.least_online
            ),
            _ => format!("steady {:.1}%", 100.0 * point.steady_utilisation()),
        },
        point.cpu_per_evaluation(),
        point.master_cpu / point.wall,
        point.wall,
    );
}

const TABLE_HEADER: &str = "| scenario | slots | evaluations/s | utilisation | bound / steady | master CPU µs/eval | master cores busy | wall |\n|---|---:|---:|---:|---|---:|---:|---:|";

fn single(
    settings: &Settings,
    distribution: &sim::Distribution,
    csv: &mut Vec<String>,
    lines: &mut Vec<plot::Line>,
) -> Result<(), Error> {
    let mut spec;
    let slots = if settings.smoke {
        spec = ExperimentSpec::paper(settings.env, Algo::Poms, 500, 1);
        spec.initial_population = 200;
        spec.batch_size = 50;
        spec.iterations_per_loop = 3;
        slot_list("POMS_BENCH_SLOTS", &[1, 8])?
    } else {
        let loops: u64 = mode::knob("POMS_BENCH_LOOPS", 2)?;
        spec = ExperimentSpec::paper(settings.env, Algo::Poms, 2000 + loops * 100 * 200, 1);
        slot_list("POMS_BENCH_SLOTS", &[1, 2, 4, 8, 16, 32, 64, 128, 256, 512])?
    };
    settings.shape(&mut spec);
    bound::check_online_makespan()?;
    phases::check_phases()?;
    let schedule = bound::embedded(&spec, distribution, settings.model)?;
    println!(
        "\nsingle: {} {} evaluations embedded: serial work {:.2} s ({:.2} s of it refits, {:.1} ms per other iteration; CPU {:.2} s), rollouts {:.1} slot-s",
        spec.algo,
        spec.evals,
        schedule.serial,
        schedule.refits,
        1e3 * (schedule.serial - schedule.refits) / schedule.rollouts.len().max(1) as f64,
        schedule.cpu,
        schedule.work()
    );
    println!("{TABLE_HEADER}");
    let (mut measured, mut bounds) = (Vec::new(), Vec::new());
    let (mut between_measured, mut between_bound) = (Vec::new(), Vec::new());
    let mut between_online = Vec::new();
    for &s in &slots {
        let point = run::measure(
            std::slice::from_ref(&spec),
            s,
            settings.model,
            settings.prefetch,
            settings.worker_threads,
            settings.max_chunk,
            usize::try_from(spec.batch_size)?,
        )?;
        check(&point, std::slice::from_ref(&spec))?;
        let digest = point.digests.values().next().copied();
        if digest != Some(schedule.digest) {
            return Err(format!("{s} slots: the results differ from the embedded run's").into());
        }
        let b = schedule.bound_utilisation(s);
        let online = schedule.online_bound_utilisation(s);
        let between = point
            .iterations
            .values()
            .next()
            .map(|measured| bound::between_refits(&schedule, measured, s));
        row("single", &point, Some((b, online)), between);
        if let Some(measured) = point.iterations.values().next() {
            let quantiles = |times: &[(f64, bool)]| {
                let mut t: Vec<f64> = times.iter().filter(|x| !x.1).map(|x| 1e3 * x.0).collect();
                t.sort_by(f64::total_cmp);
                let q = |p: f64| {
                    t.get(((t.len().max(1) - 1) as f64 * p) as usize)
                        .copied()
                        .unwrap_or(0.0)
                };
                format!(
                    "median {:.1} ms, p90 {:.1}, max {:.1}",
                    q(0.5),
                    q(0.9),
                    q(1.0)
                )
            };
            println!(
                "|  | | | | iterations between refits: {} (embedded {}) | | | |",
                quantiles(measured),
                quantiles(&schedule.iterations)
            );
        }
        if let Some(p) = point.phases {
            println!(
                "|  | | | | rollout phases ({} batches, medians, slots' clock): first chunk in to last answer out {:.2} ms, the same chunks on ideal slots {:.2} ms; first round out in {:.2} ms; a worker's next chunk {:.2} ms after its answer | | | |",
                p.count,
                1e3 * p.span,
                1e3 * p.ideal,
                1e3 * p.first_round,
                1e3 * p.refill
            );
        }
        csv.push(run::csv_row("single", &point, Some((b, online)), between));
        measured.push((s, point.utilisation()));
        bounds.push((s, b));
        if let Some(b) = between {
            between_measured.push((s, b.work / (s as f64 * b.took)));
            between_bound.push((s, b.work / (s as f64 * b.least)));
            between_online.push((s, b.work / (s as f64 * b.least_online)));
        }
    }
    lines.push(plot::Line {
        label: format!(
            "one PoMS experiment ({} evaluations, rollouts ×{}), measured",
            spec.evals, settings.model.time_scale
        ),
        points: measured,
        colour: plot::colour(0),
        dashed: false,
    });
    lines.push(plot::Line {
        label: "one PoMS experiment, bound of its synchronous schedule".into(),
        points: bounds,
        colour: plot::colour(0),
        dashed: true,
    });
    lines.push(plot::Line {
        label: "same, iterations between refits, measured".into(),
        points: between_measured,
        colour: plot::colour(3),
        dashed: false,
    });
    lines.push(plot::Line {
        label: "same, iterations between refits, bound".into(),
        points: between_bound,
        colour: plot::colour(3),
        dashed: true,
    });
    lines.push(plot::Line {
        label: "same, iterations between refits, online bound (durations unknown)".into(),
        points: between_online,
        colour: plot::colour(6),
        dashed: true,
    });
    Ok(())
}

/// Builds a sweep scenario from the settings.
type MakeCase = fn(&Settings) -> Result<SweepCase, Error>;

/// One sweep scenario: the 40 experiments at some budget and rollout speed.
struct SweepCase {
    /// Scenario name in the table and CSV.
    name: &'static str,
    /// Each experiment's budget.
    evals: u64,
    model: sim::Model,
    slots: Vec<usize>,
    /// First plot colour of its two lines.
    colour: usize,
}

impl SweepCase {
    /// `sweep`: a short budget (4,000) at rollouts ×20, from 64 to 512 slots.
    fn short(settings: &Settings) -> Result<Self, Error> {
        Ok(Self {
            name: "sweep",
            evals: if settings.smoke {
                200
            } else {
                mode::knob("POMS_BENCH_SWEEP_EVALS", 4000)?
            },
            model: settings.sweep_model,
            slots: slot_list(
                "POMS_BENCH_SWEEP_SLOTS",
                if settings.smoke {
                    &[1, 8]
                } else {
                    &[64, 128, 256, 512]
                },
            )?,
            colour: 1,
        })
    }

    /// `paper-sweep`: 20,000 evaluations each (2,000 initial, then one loop of the paper's
    /// 100 iterations: the paper's refit density) at rollouts ×100, on 512 slots.
    fn paper(settings: &Settings) -> Result<Self, Error> {
        Ok(Self {
            name: "paper-sweep",
            evals: if settings.smoke {
                200
            } else {
                mode::knob("POMS_BENCH_PAPER_SWEEP_EVALS", 20_000)?
            },
            model: sim::Model {
                time_scale: if settings.smoke {
                    1.0
                } else {
                    mode::knob("POMS_BENCH_PAPER_SWEEP_TIME_SCALE", 100.0)?
                },
                reach: settings.model.reach,
            },
            slots: slot_list(
                "POMS_BENCH_PAPER_SWEEP_SLOTS",
                if settings.smoke { &[8] } else { &[512] },
            )?,
            colour: 4,
        })
    }
}

fn sweep(
    settings: &Settings,
    case: &SweepCase,
    csv: &mut Vec<String>,
    lines: &mut Vec<plot::Line>,
) -> Result<(), Error> {
    let (seeds, slots, evals, initial) = if settings.smoke {
        (1..=1, &case.slots, case.evals, 100)
    } else {
        (1..=5, &case.slots, case.evals, 2000)
    };
    let mut specs = Vec::new();
    for seed in seeds {
        for &algo in Algo::ALL {
            let mut spec = ExperimentSpec::paper(settings.env, algo, evals, seed);
            spec.initial_population = initial;
            if settings.smoke {
                spec.batch_size = 50;
                spec.iterations_per_loop = 1;
            }
            settings.shape(&mut spec);
            specs.push(spec);
        }
    }
    // The algorithms' own CPU (children, insertion, refits, logs), from embedded runs of
    // one seed of each, so the master's figure can be split into theirs and the service's.
    let distributions = sim::load_all(&sim::data_dir())?;
    let distribution = distributions
        .get(&settings.env)
        .ok_or_else(|| format!("no measured rollout times for {}", settings.env))?;
    let seeds = specs.len() / Algo::ALL.len();
    let mut own_cpu = 0.0;
    for spec in specs.iter().filter(|s| s.seed == 1) {
        own_cpu += bound::embedded(spec, distribution, case.model)?.cpu * seeds as f64;
    }
    let budget: u64 = specs.iter().map(|s| s.evals).sum();
    let own = 1e6 * own_cpu / budget as f64;
    println!(
        "\n{}: {} experiments of {evals} evaluations, rollouts ×{}; the algorithms' own work embedded (seed 1 of each, × {seeds}): {own:.1} µs CPU per evaluation",
        case.name,
        specs.len(),
        case.model.time_scale
    );
    println!("{TABLE_HEADER}");
    let (mut whole, mut steady) = (Vec::new(), Vec::new());
    let mut reference = None;
    for &s in slots {
        let point = run::measure(
            &specs,
            s,
            case.model,
            settings.prefetch,
            settings.worker_threads,
            settings.max_chunk,
            0,
        )?;
        check(&point, &specs)?;
        match &reference {
            None => reference = Some(point.digests.clone()),
            Some(digests) if *digests != point.digests => {
                return Err(format!(
                    "{}, {s} slots: the sweep's results differ from those at {} slots",
                    case.name, slots[0]
                )
                .into());
            }
            Some(_) => {}
        }
        row(case.name, &point, None, None);
        println!(
            "|  | | | | service (master − algorithms' own): {:.1} µs CPU per evaluation | | | |",
            point.cpu_per_evaluation() - own
        );
        csv.push(run::csv_row(case.name, &point, None, None));
        whole.push((s, point.utilisation()));
        steady.push((s, point.steady_utilisation()));
    }
    lines.push(plot::Line {
        label: format!(
            "{}: {} experiments of {evals} (rollouts ×{}), until the first ends",
            case.name,
            specs.len(),
            case.model.time_scale
        ),
        points: steady,
        colour: plot::colour(case.colour),
        dashed: false,
    });
    lines.push(plot::Line {
        label: format!("{}: whole run (with its tail)", case.name),
        points: whole,
        colour: plot::colour(case.colour + 1),
        dashed: false,
    });
    Ok(())
}

//! The MCAP log of a real (small, embedded) run: readable by generic tooling from its own
//! schemas, complete, replayable bit for bit, and robust to truncation and damage.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use poms_envs::EnvKind;
use poms_master::config::{Algo, ExperimentSpec};
use poms_master::driver::Experiment;
use poms_master::evaluator::LocalPool;
use poms_master::log::replay::Verdict;
use poms_master::log::{self, LOG_FILE, LogOptions, ReplayOptions, replay};
use poms_master::results::{self, Fanout};
use prost_reflect::DynamicMessage;

mod common;

const RUN_FILES: [&str; 4] = [
    "spec.toml",
    "coverage.csv",
    "archive.csv",
    "archive_params.f32",
];

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("poms-log-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

fn small_spec(evals: u64) -> ExperimentSpec {
    let mut spec = ExperimentSpec::paper(EnvKind::Striker2d, Algo::MapeIso, evals, 7);
    spec.initial_population = 300;
    spec.batch_size = 100;
    spec.iterations_per_loop = 2;
    spec
}

fn run(dir: &Path, spec: ExperimentSpec, options: LogOptions) {
    let mut experiment = Experiment::new(spec).expect("valid spec");
    results::prepare_dir(dir, true).expect("prepare");
    results::run_into_with(
        &mut experiment,
        &mut LocalPool::new(2),
        dir,
        &mut Fanout::default(),
        options,
    )
    .expect("run");
}

/// One 950-evaluation run shared by the tests (loops of 300, 200, 200, 200, 50).
fn the_run() -> &'static Path {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = scratch("run");
        run(&dir, small_spec(950), LogOptions::default());
        dir
    })
}

/// Copies the run's plain files beside `log_bytes` in a new folder, as a run would leave.
fn run_dir_with_log(name: &str, log_bytes: &[u8]) -> PathBuf {
    let dir = scratch(name);
    for file in RUN_FILES {
        std::fs::copy(the_run().join(file), dir.join(file)).expect("copy");
    }
    std::fs::write(dir.join(LOG_FILE), log_bytes).expect("write log");
    dir
}

/// Decodes every message with nothing but the file's own registered schemas.
fn generic_messages(bytes: &[u8]) -> Vec<(String, u32, u64, DynamicMessage)> {
    common::decode_with_own_schemas(bytes)
        .into_iter()
        .map(|d| (d.topic, d.sequence, d.log_time, d.message))
        .collect()
}

fn field_u64(message: &DynamicMessage, name: &str) -> u64 {
    message
        .get_field_by_name(name)
        .and_then(|v| v.as_u64())
        .unwrap_or_else(|| panic!("field {name}"))
}

#[test]
fn every_evaluation_is_logged_once_and_decodes_from_the_files_own_schemas() {
    let bytes = std::fs::read(the_run().join(LOG_FILE)).expect("log");
    let messages = generic_messages(&bytes);
    let mut ids = Vec::new();
    let mut inserted = 0;
    let mut policies = 0;
    let mut iterations = 0;
    let mut sequences: HashMap<String, u32> = HashMap::new();
    for (topic, sequence, log_time, message) in &messages {
        let expected = sequences.entry(topic.clone()).or_insert(0);
        assert_eq!(
            sequence, expected,
            "sequence numbers count each channel from 0"
        );
        *expected += 1;
        // Wall-clock nanoseconds since the epoch, after 2020.
        assert!(*log_time > 1_577_836_800_000_000_000, "{log_time}");
        match topic.as_str() {
            "/spec" => {
                let toml = message.get_field_by_name("spec_toml").expect("spec_toml");
                assert!(toml.as_str().expect("string").contains("mape-iso"));
                assert_eq!(field_u64(message, "seed"), 7);
            }
            "/evaluations" => {
                ids.push(field_u64(message, "evaluation_id"));
                let outcome = message
                    .get_field_by_name("outcome")
                    .and_then(|v| v.as_enum_number())
                    .expect("outcome");
                inserted += u64::from(outcome == 1 || outcome == 2);
            }
            "/policies" => {
                policies += 1;
                let params = message.get_field_by_name("params").expect("params");
                let bytes = params.as_bytes().expect("bytes");
                assert_eq!(bytes.len() % 4, 0);
                assert!(!bytes.is_empty());
            }
            "/iterations" => iterations += 1,
            other => panic!("unexpected topic {other}"),
        }
    }
    assert_eq!(
        ids,
        (0..950).collect::<Vec<u64>>(),
        "ids 0..N-1 once each, in order"
    );
    assert_eq!(policies, inserted, "one policy per inserted evaluation");
    assert_eq!(iterations, 10);
    let coverage_rows = std::fs::read_to_string(the_run().join("coverage.csv"))
        .expect("coverage")
        .lines()
        .count();
    assert_eq!(coverage_rows, 11, "header + one row per iteration");
}

#[test]
fn all_params_logs_every_evaluation() {
    let dir = scratch("all-params");
    let mut spec = small_spec(250);
    spec.initial_population = 200;
    run(&dir, spec, LogOptions { all_params: true });
    let contents = log::read_log_file(&dir.join(LOG_FILE)).expect("reads");
    assert!(contents.damage.is_none());
    assert_eq!(contents.evaluations.len(), 250);
    let ids: Vec<u64> = contents.policies.iter().map(|p| p.evaluation_id).collect();
    assert_eq!(ids, (0..250).collect::<Vec<u64>>());
    assert!(contents.spec.expect("spec").all_params);
    let report = replay(&dir.join(LOG_FILE), &ReplayOptions::default()).expect("replays");
    assert!(report.passed() && report.complete, "{report}");
}

#[test]
fn replay_reproduces_the_run_bit_for_bit_and_reruns_elites() {
    let out = scratch("replay-lib");
    let options = ReplayOptions {
        out: Some(out.clone()),
        verify_cells: 4,
        cells: Vec::new(),
        threads: 2,
    };
    let report = replay(&the_run().join(LOG_FILE), &options).expect("replays");
    assert!(report.complete && report.damage.is_none(), "{report}");
    assert_eq!(report.evaluations_applied, 950);
    for check in &report.files {
        assert_eq!(
            check.verdict,
            Verdict::Identical,
            "{}: {report}",
            check.file
        );
    }
    for file in RUN_FILES {
        let rebuilt = std::fs::read(out.join(file)).expect("rebuilt");
        let original = std::fs::read(the_run().join(file)).expect("original");
        assert!(rebuilt == original, "{file} differs");
    }
    assert_eq!(report.cells.len(), 4);
    assert!(report.cells.iter().all(|c| c.passed()), "{report}");
    assert!(report.passed());
}

#[test]
fn replay_through_the_binary() {
    let out = scratch("replay-bin");
    let output = Command::new(env!("CARGO_BIN_EXE_poms-master"))
        .arg("replay")
        .arg(the_run().join(LOG_FILE))
        .arg("--out")
        .arg(&out)
        .args(["--verify-cells", "2", "--threads", "2"])
        .output()
        .expect("runs the binary");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert_eq!(
        stdout
            .matches("identical to the run's (byte for byte)")
            .count(),
        4,
        "{stdout}"
    );
    assert!(
        stdout.contains("verdict: replay reproduces the run"),
        "{stdout}"
    );
    for file in RUN_FILES {
        let rebuilt = std::fs::read(out.join(file)).expect("rebuilt");
        let original = std::fs::read(the_run().join(file)).expect("original");
        assert!(rebuilt == original, "{file} differs");
    }

    // A file of another format: a clear error, exit code 1, no panic.
    let output = Command::new(env!("CARGO_BIN_EXE_poms-master"))
        .arg("replay")
        .arg(the_run().join("coverage.csv"))
        .output()
        .expect("runs the binary");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("not an MCAP file"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn truncated_logs_recover_what_their_complete_chunks_hold() {
    let bytes = std::fs::read(the_run().join(LOG_FILE)).expect("log");
    let len = bytes.len();
    let cuts = [
        0,
        3,
        8,
        40,
        400,
        4000,
        len / 5,
        len / 3,
        len / 2,
        2 * len / 3,
        len - 2000,
        len - 100,
        len - 1,
    ];
    let mut partial = 0;
    for (n, cut) in cuts.into_iter().enumerate() {
        let dir = run_dir_with_log(&format!("cut{n}"), &bytes[..cut]);
        let options = ReplayOptions {
            out: Some(dir.join("replay")),
            ..ReplayOptions::default()
        };
        match replay(&dir.join(LOG_FILE), &options) {
            Ok(report) if report.complete => {
                // Only the summary section after the data end was cut: nothing is lost.
                assert!(cut > len / 2, "cut at {cut}: {report}");
                assert!(report.damage.is_none() && report.passed(), "{report}");
                assert!(report.files.iter().all(|f| f.verdict == Verdict::Identical));
            }
            Ok(report) => {
                let text = report.to_string();
                assert!(report.damage.is_some(), "cut at {cut}: {text}");
                assert!(!report.complete, "cut at {cut}");
                assert!(text.contains("TRUNCATED"), "{text}");
                // What was recovered is right: coverage.csv is a prefix of the run's.
                assert!(report.passed(), "cut at {cut}: {text}");
                let coverage = &report.files[1];
                assert!(
                    matches!(
                        coverage.verdict,
                        Verdict::Prefix { .. } | Verdict::Identical
                    ),
                    "cut at {cut}: {text}"
                );
                if report.evaluations_applied > 0 && report.evaluations_applied < 950 {
                    partial += 1;
                }
            }
            Err(error) => {
                let text = error.to_string();
                assert!(
                    text.contains("not an MCAP file") || text.contains("not a PoMS experiment log"),
                    "cut at {cut}: {text}"
                );
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
    assert!(
        partial >= 3,
        "several cuts should recover part of the run ({partial})"
    );
}

#[test]
fn corrupted_logs_and_other_files_never_panic() {
    let bytes = std::fs::read(the_run().join(LOG_FILE)).expect("log");
    let len = bytes.len();
    let mut damaged_reports = 0;
    for n in 0..48 {
        let at = 9 + n * (len - 10) / 48;
        let mut corrupt = bytes.clone();
        corrupt[at] ^= 0x5a;
        corrupt[(at + 1).min(len - 1)] ^= 0xff;
        let dir = run_dir_with_log(&format!("flip{n}"), &corrupt);
        let options = ReplayOptions {
            out: Some(dir.join("replay")),
            ..ReplayOptions::default()
        };
        match replay(&dir.join(LOG_FILE), &options) {
            Ok(report) => {
                if report.damage.is_some() {
                    damaged_reports += 1;
                    assert!(!report.complete);
                }
                // Whatever was rebuilt from a damaged file never claims a full match it
                // does not have.
                if report.complete {
                    assert!(report.passed(), "flip at {at}: {report}");
                }
            }
            Err(error) => assert!(!error.to_string().is_empty()),
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
    assert!(
        damaged_reports > 10,
        "flips in chunks are detected ({damaged_reports})"
    );

    for (name, content) in [
        ("empty", Vec::new()),
        ("text", b"evaluations,loop\n1,2\n".to_vec()),
        (
            "params",
            std::fs::read(the_run().join("archive_params.f32")).expect("params"),
        ),
    ] {
        let dir = scratch(&format!("other-{name}"));
        let path = dir.join("log.mcap");
        std::fs::write(&path, content).expect("write");
        let error = replay(&path, &ReplayOptions::default()).expect_err("not a log");
        assert!(error.to_string().contains("not an MCAP file"), "{error}");
        let error = log::read_log_file(&path).expect_err("not a log");
        assert!(error.to_string().contains("not an MCAP file"), "{error}");
    }
}

#[test]
fn refits_are_logged_and_replayed_into_the_coverage_columns() {
    use poms_envs::{Evaluation, Status};
    use poms_master::archive::Insertion;
    use poms_master::driver::IterationRecord;
    use poms_master::operators::{Candidate, Origin, RefitReport};
    use poms_master::output::CoverageCsv;

    let dir = scratch("refit");
    let mut spec = small_spec(4);
    spec.initial_population = 2;
    spec.batch_size = 2;
    let spec_toml = toml::to_string(&spec).expect("toml");
    std::fs::write(dir.join("spec.toml"), &spec_toml).expect("spec");
    let mut writer = log::LogWriter::create(
        &dir.join(LOG_FILE),
        &spec,
        &spec_toml,
        LogOptions::default(),
    )
    .expect("log");
    let mut coverage = CoverageCsv::create(&dir.join("coverage.csv")).expect("csv");
    let cells = poms_master::archive::GridArchive::new(spec.env.spec().grid).cell_count();
    for (iteration, origin, refit) in [
        (0u64, Origin::Fresh, None),
        (
            1,
            Origin::LatentSpace,
            Some(RefitReport {
                test_loss: 0.125,
                epochs: 7,
                detail: None,
            }),
        ),
    ] {
        let record = IterationRecord {
            evaluations: 2 * (iteration + 1),
            loop_index: iteration,
            iteration,
            filled: 0,
            coverage: 0.0 / cells as f64,
            new_cells: 0,
            replaced: 0,
            failed: 2,
            parameter_space_share: (origin != Origin::Fresh).then_some(0.0),
            refit,
        };
        let candidates = vec![
            Candidate {
                params: vec![0.5; 3],
                parent: None,
                origin,
            };
            2
        ];
        let evaluations = vec![
            Evaluation {
                status: Status::Diverged,
                steps: 3,
                descriptor: Vec::new(),
            };
            2
        ];
        writer
            .write_iteration(&record, &candidates, &evaluations, &[Insertion::Failed; 2])
            .expect("writes");
        coverage.write(&record).expect("row");
    }
    writer.finish().expect("finish");
    drop(coverage);

    let contents = log::read_log_file(&dir.join(LOG_FILE)).expect("reads");
    assert_eq!(contents.refits.len(), 1);
    assert_eq!(contents.refits[0].r#loop, 1);
    assert_eq!(contents.refits[0].epochs, 7);
    let options = ReplayOptions {
        out: Some(dir.join("replay")),
        ..ReplayOptions::default()
    };
    let report = replay(&dir.join(LOG_FILE), &options).expect("replays");
    assert_eq!(report.files[1].verdict, Verdict::Identical, "{report}");
    let rows = std::fs::read_to_string(dir.join("replay/coverage.csv")).expect("rebuilt");
    assert!(
        rows.lines().nth(2).expect("row 2").ends_with(",0.125,7"),
        "{rows}"
    );
}

#[test]
fn a_poms_run_logs_each_refit_s_loss_curves_and_weights() {
    let dir = scratch("refit-weights");
    let mut spec = small_spec(600);
    spec.algo = poms_master::config::Algo::Poms;
    spec.initial_population = 200;
    spec.batch_size = 100;
    spec.iterations_per_loop = 2;
    spec.manifold.hidden_size = 8;
    spec.manifold.latent_size = Some(3);
    spec.manifold.max_epochs = Some(4);
    spec.manifold.stop_window = Some(50);
    run(&dir, spec.clone(), LogOptions::default());
    let contents = log::read_log_file(&dir.join(LOG_FILE)).expect("reads");
    let p = spec.env.spec().param_count();
    let (h, m) = (8, 3);
    let weights = p * h + h + h * m + m + m * h + h + h * p + p;
    assert_eq!(contents.refits.len(), 2, "two loops, two refits");
    for refit in &contents.refits {
        assert_eq!(refit.epochs, 4);
        assert_eq!(refit.weights.len(), 4 * weights, "loop {}", refit.r#loop);
        assert_eq!(refit.train_loss_curve.len(), 4 * 4);
        let test = poms_proto::unpack_f32(&refit.test_loss_curve, 4).expect("4 epochs");
        assert_eq!(test[3], refit.test_loss as f32);
        let train = poms_proto::unpack_f32(&refit.train_loss_curve, 4).expect("4 epochs");
        assert!(train.iter().all(|v| v.is_finite() && *v > 0.0), "{train:?}");
    }
    assert_ne!(
        contents.refits[0].weights, contents.refits[1].weights,
        "the second refit trained further"
    );
}

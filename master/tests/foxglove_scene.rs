//! The Foxglove scene of a rollout (`render --scene`, `replay --scene`): every message
//! decodes, with nothing but the mcap reader and prost-reflect, against the schemas the
//! file registers (Foxglove's own `foxglove.SceneUpdate` and `foxglove.FrameTransform`),
//! and what it holds is the rollout: one update per state at the simulated time, the
//! bodies' shapes, and a ball or puck that moves to where the evaluation says it stopped.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;

use poms_envs::scene::SceneTrace;
use poms_envs::{EnvKind, Evaluation, Status, rollout, rollout_scene};
use poms_master::scene::foxglove::{METADATA_NAME, WORLD_FRAME, topics, write_scene};
use prost_reflect::{DynamicMessage, ReflectMessage, Value};

mod common;
use common::{Decoded, decode_with_own_schemas};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("poms-scene-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// Policy `seed`'s parameters: a fixed pseudo-random draw in [-1, 1) (splitmix64), so
/// the test needs no archive.
fn params(env: EnvKind, seed: u64) -> Vec<f32> {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03;
    (0..env.spec().param_count())
        .map(|_| {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            ((z >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// Where the env's object (puck, ball; for the walker its hull) ends, from the descriptor,
/// as a world point of the scene (x, y, z).
fn resting_place(env: EnvKind, evaluation: &Evaluation) -> Option<[f64; 3]> {
    let d: Vec<f64> = evaluation
        .descriptor
        .iter()
        .map(|v| f64::from(*v))
        .collect();
    match env {
        // Normalised frame: world x = 50 x, world y = 50 (y - 0.5).
        EnvKind::Striker2d => Some([50.0 * d[1], 50.0 * (d[2] - 0.5), f64::NAN]),
        EnvKind::PandaStriker => Some([d[1], d[2], f64::NAN]),
        EnvKind::BipedalKicker => Some([d[0], f64::NAN, f64::NAN]),
        EnvKind::BipedalWalker => Some([d[1], f64::NAN, f64::NAN]),
    }
}

/// The frame whose motion is the behaviour.
fn object_frame(env: EnvKind) -> &'static str {
    match env {
        EnvKind::Striker2d => "puck",
        EnvKind::BipedalWalker => "hull",
        EnvKind::BipedalKicker | EnvKind::PandaStriker => "ball",
    }
}

/// The first of a fixed list of policies whose object moves at least `distance` (there is
/// always one among the first 64: the test fails otherwise).
fn moving_rollout(env: EnvKind, distance: f64) -> (Vec<f32>, Evaluation, SceneTrace) {
    for seed in 0..64 {
        let params = params(env, seed);
        let (evaluation, trace) = rollout_scene(&env.spec(), &params, 0);
        let trace = trace.expect("finite parameters run");
        if evaluation.status != Status::Ok {
            continue;
        }
        let object = trace
            .scene
            .bodies
            .iter()
            .position(|b| b.name.replace(' ', "_") == object_frame(env))
            .expect("the object is a body of the scene");
        let start = trace.frames[0][object].position;
        let end = trace.frames[trace.frames.len() - 1][object].position;
        let moved = (0..3)
            .map(|i| (end[i] - start[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        if moved >= distance {
            return (params, evaluation, trace);
        }
    }
    panic!("none of 64 policies moves the {env} {}", object_frame(env));
}

fn field<'a>(message: &'a DynamicMessage, name: &str) -> std::borrow::Cow<'a, Value> {
    message
        .get_field_by_name(name)
        .unwrap_or_else(|| panic!("{} has a field {name}", message.descriptor().full_name()))
}

fn list(message: &DynamicMessage, name: &str) -> Vec<DynamicMessage> {
    field(message, name)
        .as_list()
        .unwrap_or_else(|| panic!("{name} is repeated"))
        .iter()
        .map(|v| v.as_message().expect("a message").clone())
        .collect()
}

fn text(message: &DynamicMessage, name: &str) -> String {
    field(message, name).as_str().expect("a string").to_owned()
}

fn number(message: &DynamicMessage, name: &str) -> f64 {
    field(message, name).as_f64().expect("a double")
}

fn vector(message: &DynamicMessage, name: &str) -> [f64; 3] {
    let v = field(message, name);
    let v = v.as_message().expect("a message");
    [number(v, "x"), number(v, "y"), number(v, "z")]
}

/// Nanoseconds of a `timestamp` field (a `google.protobuf.Timestamp` in Foxglove's schemas).
fn stamp(message: &DynamicMessage) -> u64 {
    let t = field(message, "timestamp");
    let t = t.as_message().expect("a timestamp");
    let seconds = field(t, "seconds").as_i64().expect("int64 seconds");
    let nanos = field(t, "nanos").as_i32().expect("int32 nanos");
    u64::try_from(seconds).expect("after 1970") * 1_000_000_000
        + u64::try_from(nanos).expect("non-negative nanoseconds")
}

/// Primitives of a decoded `SceneEntity`, by kind.
fn primitives(entity: &DynamicMessage) -> BTreeMap<&'static str, usize> {
    [
        "cubes",
        "spheres",
        "cylinders",
        "triangles",
        "lines",
        "arrows",
        "texts",
        "models",
    ]
    .into_iter()
    .map(|kind| (kind, list(entity, kind).len()))
    .collect()
}

/// Checks the scene file of one rollout against the rollout; returns the decoded messages.
fn check_scene(env: EnvKind, path: &Path, trace: &SceneTrace, evaluation: &Evaluation) {
    let bytes = std::fs::read(path).expect("the scene file");
    let messages = decode_with_own_schemas(&bytes);
    let states = trace.frames.len();
    assert_eq!(states as u32, evaluation.steps + 1, "reset and every step");
    let fixed: Vec<&str> = trace
        .scene
        .bodies
        .iter()
        .filter(|b| b.fixed)
        .map(|b| b.name.as_str())
        .collect();
    let moving: Vec<String> = trace
        .scene
        .bodies
        .iter()
        .filter(|b| !b.fixed)
        .map(|b| b.name.replace(' ', "_"))
        .collect();
    assert!(!fixed.is_empty(), "{env}: the arena is in the scene");
    assert!(!moving.is_empty(), "{env}: something moves");

    // Per channel: its schema, and sequence numbers counting from 0.
    let mut sequences: HashMap<&str, u32> = HashMap::new();
    for m in &messages {
        let expected = match m.topic.as_str() {
            topics::ARENA | topics::BODIES => "foxglove.SceneUpdate",
            topics::TRANSFORMS => "foxglove.FrameTransform",
            other => panic!("unexpected topic {other}"),
        };
        assert_eq!(m.schema, expected, "{}", m.topic);
        let next = sequences.entry(m.topic.as_str()).or_insert(0);
        assert_eq!(m.sequence, *next, "{} sequence", m.topic);
        *next += 1;
    }

    // The arena: once, at time 0, the fixed bodies in the world frame.
    let arena: Vec<&Decoded> = messages
        .iter()
        .filter(|m| m.topic == topics::ARENA)
        .collect();
    assert_eq!(arena.len(), 1, "{env}: one arena update");
    assert_eq!(arena[0].log_time, 0);
    let entities = list(&arena[0].message, "entities");
    assert_eq!(entities.len(), fixed.len(), "{env}: every fixed body");
    for entity in &entities {
        assert_eq!(text(entity, "frame_id"), WORLD_FRAME);
        let shapes: usize = primitives(entity).values().sum();
        assert!(shapes > 0, "{env}: {} has a shape", text(entity, "id"));
    }

    // The moving bodies: one update per state at the simulated time, every moving body in
    // its own frame, with its shape.
    let bodies: Vec<&Decoded> = messages
        .iter()
        .filter(|m| m.topic == topics::BODIES)
        .collect();
    assert_eq!(bodies.len(), states, "{env}: one update per state");
    let dt = trace.scene.step_seconds;
    for (k, update) in bodies.iter().enumerate() {
        let expected = (k as f64 * dt * 1e9).round() as u64;
        assert_eq!(
            update.log_time, expected,
            "{env}: state {k} at its simulated time"
        );
        if k > 0 {
            assert!(update.log_time > bodies[k - 1].log_time, "times increase");
        }
        let entities = list(&update.message, "entities");
        assert_eq!(
            entities.len(),
            moving.len(),
            "{env}: state {k} shows every moving body"
        );
        for (entity, frame) in entities.iter().zip(&moving) {
            assert_eq!(&text(entity, "frame_id"), frame);
            assert_eq!(&text(entity, "id"), frame);
            assert_eq!(stamp(entity), expected);
            assert!(field(entity, "frame_locked").as_bool().expect("a bool"));
            let kinds = primitives(entity);
            assert!(
                kinds.values().sum::<usize>() > 0,
                "{env}: {frame} has a shape"
            );
            for cylinder in list(entity, "cylinders") {
                // A cylinder of scale 0 at either end would be drawn as a cone.
                assert_eq!(number(&cylinder, "bottom_scale"), 1.0);
                assert_eq!(number(&cylinder, "top_scale"), 1.0);
            }
            for triangles in list(entity, "triangles") {
                assert_eq!(list(&triangles, "points").len() % 3, 0, "whole triangles");
            }
        }
    }

    // The transforms: per state one per moving body, world → body, at the state's time.
    let transforms: Vec<&Decoded> = messages
        .iter()
        .filter(|m| m.topic == topics::TRANSFORMS)
        .collect();
    assert_eq!(transforms.len(), states * moving.len(), "{env}: transforms");
    let mut object_path = Vec::new();
    for (i, t) in transforms.iter().enumerate() {
        let (state, body) = (i / moving.len(), i % moving.len());
        assert_eq!(t.log_time, bodies[state].log_time);
        assert_eq!(stamp(&t.message), t.log_time);
        assert_eq!(text(&t.message, "parent_frame_id"), WORLD_FRAME);
        assert_eq!(text(&t.message, "child_frame_id"), moving[body]);
        let q = field(&t.message, "rotation");
        let q = q.as_message().expect("a quaternion");
        let norm: f64 = ["x", "y", "z", "w"]
            .iter()
            .map(|c| number(q, c).powi(2))
            .sum();
        assert!(
            (norm - 1.0).abs() < 1e-5,
            "{env}: a unit quaternion, |q|² = {norm}"
        );
        if moving[body] == object_frame(env) {
            object_path.push(vector(&t.message, "translation"));
        }
    }
    assert_eq!(object_path.len(), states);

    // The behaviour: the object moves, and ends where the evaluation says.
    let (start, end) = (object_path[0], object_path[states - 1]);
    let moved = (0..3)
        .map(|i| (end[i] - start[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(moved > 0.0, "{env}: the {} moves", object_frame(env));
    let rest = resting_place(env, evaluation).expect("a descriptor");
    for (axis, (want, got)) in rest.iter().zip(end).enumerate() {
        if want.is_finite() {
            assert!(
                (want - got).abs() < 1e-3 * want.abs().max(1.0),
                "{env}: axis {axis} of the {} ends at {got}, the descriptor says {want}",
                object_frame(env)
            );
        }
    }

    // What was rolled out, as the file's metadata.
    let summary = mcap::Summary::read(&bytes)
        .expect("a summary")
        .expect("the file has a summary section");
    let index = summary
        .metadata_indexes
        .iter()
        .find(|i| i.name == METADATA_NAME)
        .expect("the rollout's metadata record");
    let metadata = mcap::read::metadata(&bytes, index).expect("readable metadata");
    assert_eq!(
        metadata.metadata.get("env").map(String::as_str),
        Some(env.name())
    );
}

#[test]
fn every_env_plays_as_a_foxglove_scene_decoded_from_its_own_schemas() {
    let dir = scratch("envs");
    for &env in EnvKind::ALL {
        // Moves of at least a tenth of the env's scale (m for the Panda, units otherwise).
        let distance = match env {
            EnvKind::PandaStriker => 0.05,
            EnvKind::Striker2d => 5.0,
            _ => 0.5,
        };
        let (params, evaluation, trace) = moving_rollout(env, distance);
        // Reading the scene does not change the rollout.
        assert_eq!(rollout(&env.spec(), &params, 0), evaluation, "{env}");
        let path = dir.join(format!("{env}.mcap"));
        let metadata = BTreeMap::from([("env".to_owned(), env.name().to_owned())]);
        let summary = write_scene(&path, &trace, &metadata).expect("scene written");
        assert_eq!(summary.states, trace.frames.len());
        check_scene(env, &path, &trace, &evaluation);
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn render_writes_the_scene_and_a_filmstrip_from_a_parameter_file() {
    let dir = scratch("cli");
    let env = EnvKind::BipedalKicker;
    let (params, evaluation, trace) = moving_rollout(env, 0.5);
    let policy = dir.join("policy.f32");
    let bytes: Vec<u8> = params.iter().flat_map(|p| p.to_le_bytes()).collect();
    std::fs::write(&policy, bytes).expect("policy file");
    let (scene, png) = (dir.join("kick.mcap"), dir.join("kick.png"));
    let output = Command::new(env!("CARGO_BIN_EXE_poms-master"))
        .args(["render", "--env", env.name(), "--params"])
        .arg(&policy)
        .arg("--out")
        .arg(&png)
        .args(["--frames", "5", "--scene"])
        .arg(&scene)
        .output()
        .expect("poms-master runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "render failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(stdout.contains("Foxglove scene"), "{stdout}");
    check_scene(env, &scene, &trace, &evaluation);
    // The filmstrip: five panels side by side, so much wider than high.
    let png = std::fs::read(&png).expect("the filmstrip");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let width = u32::from_be_bytes([png[16], png[17], png[18], png[19]]);
    let height = u32::from_be_bytes([png[20], png[21], png[22], png[23]]);
    assert!(width >= 5 * height / 2, "{width} × {height}");
    let too_many = Command::new(env!("CARGO_BIN_EXE_poms-master"))
        .args(["render", "--env", env.name(), "--params"])
        .arg(&policy)
        .args(["--frames", "99"])
        .output()
        .expect("poms-master runs");
    assert!(
        !too_many.status.success(),
        "--frames beyond the limit is refused"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// The backticked message paths (`/topic.field` or `/topic.field[i]`) of the Foxglove
/// section of docs/formats.md.
fn documented_plot_paths() -> Vec<String> {
    let page = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/formats.md");
    let text = std::fs::read_to_string(&page).expect("docs/formats.md");
    let start = text.find("\n## Foxglove").expect("a Foxglove section");
    let section = &text[start + 1..];
    let section = &section[..section[1..].find("\n## ").map_or(section.len(), |e| e + 1)];
    section
        .split('`')
        .skip(1)
        .step_by(2)
        .filter(|s| s.starts_with('/') && s.contains('.') && !s.contains(' '))
        .map(str::to_owned)
        .collect()
}

/// The value at a documented path in one message (`field` or `field[i]`), if present.
fn value_at(message: &DynamicMessage, path: &str) -> Option<Value> {
    let (name, index) = match path.split_once('[') {
        Some((name, rest)) => (name, rest.trim_end_matches(']').parse::<usize>().ok()),
        None => (path, None),
    };
    let field = message.descriptor().get_field_by_name(name)?;
    if field.supports_presence() && !message.has_field(&field) {
        return None; // an optional field this message leaves out
    }
    let value = message.get_field(&field).into_owned();
    match index {
        Some(i) => value.as_list()?.get(i).cloned(),
        None => Some(value),
    }
}

#[test]
fn the_plot_paths_the_docs_name_are_numbers_in_a_real_log() {
    use poms_master::config::{Algo, ExperimentSpec, TrainSchedule};
    use poms_master::driver::Experiment;
    use poms_master::evaluator::LocalPool;
    use poms_master::log::{LOG_FILE, LogOptions};
    use poms_master::results::{self, Fanout};

    let paths = documented_plot_paths();
    assert!(
        paths.iter().any(|p| p == "/iterations.coverage"),
        "the docs name the coverage path: {paths:?}"
    );
    // A PoMS run with one refit, so every documented topic has messages.
    let dir = scratch("plot-paths");
    let mut spec = ExperimentSpec::paper(EnvKind::Striker2d, Algo::Poms, 150, 3);
    spec.initial_population = 100;
    spec.batch_size = 25;
    spec.iterations_per_loop = 2;
    spec.manifold.schedule = TrainSchedule::Fast;
    let mut experiment = Experiment::new(spec).expect("a valid spec");
    results::prepare_dir(&dir, true).expect("results folder");
    results::run_into_with(
        &mut experiment,
        &mut LocalPool::new(2),
        &dir,
        &mut Fanout::default(),
        LogOptions::default(),
    )
    .expect("the run");
    let messages = decode_with_own_schemas(&std::fs::read(dir.join(LOG_FILE)).expect("log.mcap"));
    for path in &paths {
        let (topic, field) = path.split_at(path.find('.').expect("topic.field"));
        let field = &field[1..];
        let of_topic: Vec<&Decoded> = messages.iter().filter(|m| m.topic == topic).collect();
        assert!(
            !of_topic.is_empty(),
            "{path}: the log has no {topic} message"
        );
        let numbers = of_topic
            .iter()
            .filter_map(|m| value_at(&m.message, field))
            .filter(|v| {
                matches!(
                    v,
                    Value::F64(_)
                        | Value::F32(_)
                        | Value::U64(_)
                        | Value::U32(_)
                        | Value::I64(_)
                        | Value::I32(_)
                )
            })
            .count();
        assert!(
            numbers > 0,
            "{path}: no message of {topic} has a number there"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn replay_writes_the_scene_of_a_logged_elite() {
    use poms_master::config::{Algo, ExperimentSpec};
    use poms_master::driver::Experiment;
    use poms_master::evaluator::LocalPool;
    use poms_master::log::{LOG_FILE, LogOptions};
    use poms_master::results::{self, Fanout};

    let dir = scratch("replay");
    let mut spec = ExperimentSpec::paper(EnvKind::Striker2d, Algo::MapeIso, 300, 5);
    spec.initial_population = 200;
    spec.batch_size = 100;
    let mut experiment = Experiment::new(spec).expect("a valid spec");
    results::prepare_dir(&dir, true).expect("results folder");
    results::run_into_with(
        &mut experiment,
        &mut LocalPool::new(2),
        &dir,
        &mut Fanout::default(),
        LogOptions::default(),
    )
    .expect("the run");
    // The last row of the archive: a puck that moved (cell 0 is the untouched puck).
    let archive = std::fs::read_to_string(dir.join("archive.csv")).expect("archive.csv");
    let cell = archive
        .lines()
        .last()
        .and_then(|row| row.split(',').next())
        .expect("an elite")
        .to_owned();
    let output = Command::new(env!("CARGO_BIN_EXE_poms-master"))
        .arg("replay")
        .arg(dir.join(LOG_FILE))
        .args(["--cell", &cell, "--scene"])
        .output()
        .expect("poms-master runs");
    assert!(
        output.status.success(),
        "replay failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let scene = dir.join("replay").join(format!("scene-cell-{cell}.mcap"));
    let messages = decode_with_own_schemas(&std::fs::read(&scene).expect("the scene file"));
    let count = |topic: &str| messages.iter().filter(|m| m.topic == topic).count();
    assert_eq!(count(topics::ARENA), 1);
    assert!(count(topics::BODIES) > 1, "a state per step");
    // Striker and puck move: two transforms per state.
    assert_eq!(count(topics::TRANSFORMS), 2 * count(topics::BODIES));
    assert!(
        !dir.join("replay")
            .join(format!("render-cell-{cell}.png"))
            .exists(),
        "--scene alone draws no picture"
    );
    std::fs::remove_dir_all(&dir).ok();
}

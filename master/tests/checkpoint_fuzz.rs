//! Restoring a checkpoint never panics: the checkpoints of real interrupted runs (the
//! archive only, an autoencoder, PCA, DDE's bandit), with bytes flipped, cut, inserted
//! or overwritten, with fields set to hostile values after decoding, and random bytes,
//! are read back by `Interrupted::load` (what `run --resume` and a restarted `serve` do)
//! and end in an experiment or an error. Fixed case counts keep it to seconds.

mod common;
use common::{apply, byte_mutation};
use std::path::PathBuf;
use std::sync::OnceLock;

use poms_master::checkpoint::CHECKPOINT_FILE;
use poms_master::config::{Algo, ExperimentSpec};
use poms_master::driver::{Experiment, IterationRecord, Observer, ObserverError};
use poms_master::evaluator::LocalPool;
use poms_master::results::{self, Interrupted};
use poms_proto::v1;
use proptest::prelude::*;
use prost::Message;

fn scratch(name: &str) -> PathBuf {
    common::scratch("checkpoint-fuzz", name)
}

/// Stops a run right after its first checkpoint, as a kill would.
struct StopAtFirstCheckpoint;

impl Observer for StopAtFirstCheckpoint {
    fn checkpointed(&mut self, _: &IterationRecord) -> Result<(), ObserverError> {
        Err("stopped after the first checkpoint".into())
    }
}

fn spec(algo: Algo) -> ExperimentSpec {
    let mut spec = ExperimentSpec::paper(poms_envs::EnvKind::Striker2d, algo, 600, 3);
    spec.initial_population = 100;
    spec.batch_size = 50;
    spec.iterations_per_loop = 2;
    spec.manifold.hidden_size = 16;
    spec.manifold.latent_size = Some(4);
    spec.manifold.max_epochs = Some(3);
    spec.manifold.stop_window = Some(2);
    spec
}

/// Interrupted folders (spec, log, coverage, checkpoint after the second loop) and their
/// spec text and checkpoint bytes, made once.
fn interrupted() -> &'static [(PathBuf, Vec<u8>)] {
    static RUNS: OnceLock<Vec<(PathBuf, Vec<u8>)>> = OnceLock::new();
    RUNS.get_or_init(|| {
        [Algo::MapeIso, Algo::Poms, Algo::PomsPca, Algo::Dde]
            .into_iter()
            .map(|algo| {
                let dir = scratch(&format!("{algo}"));
                let mut experiment = Experiment::new(spec(algo)).expect("valid spec");
                results::prepare_dir(&dir, true).expect("prepare");
                let stopped = results::run_into(
                    &mut experiment,
                    &mut LocalPool::new(2),
                    &dir,
                    &mut StopAtFirstCheckpoint,
                );
                assert!(stopped.is_err(), "the observer stops the run");
                let bytes = std::fs::read(dir.join(CHECKPOINT_FILE)).expect("a checkpoint");
                Interrupted::load(&dir).expect("the real checkpoint restores");
                (dir, bytes)
            })
            .collect()
    })
}

/// Loads `bytes` as the checkpoint of a copy of interrupted folder `which` (one copy per
/// property, `tag`, since properties run on parallel threads).
fn load_as_checkpoint(which: usize, bytes: &[u8], tag: &str) {
    let (source, _) = &interrupted()[which % interrupted().len()];
    let name = source.file_name().and_then(|n| n.to_str()).unwrap_or("run");
    let dir = source.with_file_name(format!("{name}-{tag}"));
    if !dir.exists() {
        std::fs::create_dir_all(&dir).expect("case dir");
        for entry in std::fs::read_dir(source).expect("source") {
            let path = entry.expect("entry").path();
            if path.is_file() {
                std::fs::copy(&path, dir.join(path.file_name().expect("name"))).expect("copy");
            }
        }
    }
    std::fs::write(dir.join(CHECKPOINT_FILE), bytes).expect("write");
    // Ok or Err are both fine; a panic fails the property.
    let _ = Interrupted::load(&dir);
}

/// A hostile value for one field of a decoded checkpoint.
#[derive(Debug, Clone)]
enum FieldMutation {
    Counter {
        which: u8,
        value: u64,
    },
    ElitesCut {
        keep: usize,
    },
    EliteCell {
        index: usize,
        cell: u64,
    },
    EliteParams {
        index: usize,
        len: usize,
    },
    EliteDescriptor {
        index: usize,
        value: f32,
        len: usize,
    },
    Rng {
        which: u8,
        seed_len: usize,
        word_len: usize,
    },
    Layer {
        index: usize,
        inputs: u32,
        outputs: u32,
        weight_len: usize,
    },
    Pca {
        rows: u32,
        cols: u32,
        basis_len: usize,
    },
    Bandit {
        counts: usize,
        values: usize,
        last_arm: Option<u64>,
    },
    Stored {
        cell: u64,
        error: f64,
    },
    Training {
        cell: u64,
        len: usize,
    },
    Log {
        which: u8,
        value: u32,
    },
}

fn hostile_u64() -> impl Strategy<Value = u64> {
    prop_oneof![
        Just(0),
        Just(1),
        Just(u64::MAX),
        Just(u64::from(u32::MAX) + 1),
        any::<u64>(),
        0..10_000u64
    ]
}

fn hostile_len() -> impl Strategy<Value = usize> {
    prop_oneof![Just(0), Just(1), 0..4096usize]
}

fn field_mutation() -> impl Strategy<Value = FieldMutation> {
    prop_oneof![
        (0..4u8, hostile_u64()).prop_map(|(which, value)| FieldMutation::Counter { which, value }),
        hostile_len().prop_map(|keep| FieldMutation::ElitesCut { keep }),
        (any::<usize>(), hostile_u64())
            .prop_map(|(index, cell)| FieldMutation::EliteCell { index, cell }),
        (any::<usize>(), hostile_len())
            .prop_map(|(index, len)| FieldMutation::EliteParams { index, len }),
        (
            any::<usize>(),
            prop_oneof![
                Just(f32::NAN),
                Just(f32::INFINITY),
                Just(-1e30f32),
                any::<f32>()
            ],
            0..6usize
        )
            .prop_map(|(index, value, len)| FieldMutation::EliteDescriptor {
                index,
                value,
                len
            }),
        (0..3u8, 0..64usize, 0..32usize).prop_map(|(which, seed_len, word_len)| {
            FieldMutation::Rng {
                which,
                seed_len,
                word_len,
            }
        }),
        (
            any::<usize>(),
            any::<u32>(),
            prop_oneof![Just(0u32), Just(u32::MAX), 0..64u32],
            hostile_len()
        )
            .prop_map(
                |(index, inputs, outputs, weight_len)| FieldMutation::Layer {
                    index,
                    inputs,
                    outputs,
                    weight_len
                }
            ),
        (
            any::<u32>(),
            prop_oneof![Just(0u32), Just(u32::MAX), 0..64u32],
            hostile_len()
        )
            .prop_map(|(rows, cols, basis_len)| FieldMutation::Pca {
                rows,
                cols,
                basis_len
            }),
        (0..20usize, 0..20usize, proptest::option::of(hostile_u64())).prop_map(
            |(counts, values, last_arm)| FieldMutation::Bandit {
                counts,
                values,
                last_arm
            }
        ),
        (
            hostile_u64(),
            prop_oneof![Just(f64::NAN), Just(-1.0), any::<f64>()]
        )
            .prop_map(|(cell, error)| FieldMutation::Stored { cell, error }),
        (hostile_u64(), hostile_len())
            .prop_map(|(cell, len)| FieldMutation::Training { cell, len }),
        (0..5u8, any::<u32>()).prop_map(|(which, value)| FieldMutation::Log { which, value }),
    ]
}

fn mutate_fields(checkpoint: &mut v1::Checkpoint, mutation: &FieldMutation) {
    match mutation {
        FieldMutation::Counter { which, value } => match which {
            0 => checkpoint.evaluations = *value,
            1 => checkpoint.loop_index = *value,
            2 => checkpoint.iteration = *value,
            _ => checkpoint.iterations_in_loop = *value,
        },
        FieldMutation::ElitesCut { keep } => checkpoint.elites.truncate(*keep),
        FieldMutation::EliteCell { index, cell } => {
            let n = checkpoint.elites.len().max(1);
            if let Some(e) = checkpoint.elites.get_mut(index % n) {
                e.cell = *cell;
            }
        }
        FieldMutation::EliteParams { index, len } => {
            let n = checkpoint.elites.len().max(1);
            if let Some(e) = checkpoint.elites.get_mut(index % n) {
                e.params = vec![0x7f; *len];
            }
        }
        FieldMutation::EliteDescriptor { index, value, len } => {
            let n = checkpoint.elites.len().max(1);
            if let Some(e) = checkpoint.elites.get_mut(index % n) {
                e.descriptor = vec![*value; *len];
            }
        }
        FieldMutation::Rng {
            which,
            seed_len,
            word_len,
        } => {
            let rng = match which {
                0 => &mut checkpoint.operator_rng,
                1 => &mut checkpoint.archive_rng,
                _ => &mut checkpoint.manifold_rng,
            };
            let rng = rng.get_or_insert_with(Default::default);
            rng.seed = vec![1; *seed_len];
            rng.word_pos = vec![0xff; *word_len];
        }
        FieldMutation::Layer {
            index,
            inputs,
            outputs,
            weight_len,
        } => {
            let operator = checkpoint.operator.get_or_insert_with(Default::default);
            let n = operator.autoencoder.len().max(1);
            if let Some(layer) = operator.autoencoder.get_mut(index % n) {
                layer.inputs = *inputs;
                layer.outputs = *outputs;
                layer.weight = vec![0; *weight_len];
            } else {
                operator.autoencoder.push(v1::DenseLayer {
                    inputs: *inputs,
                    outputs: *outputs,
                    weight: vec![0; *weight_len],
                    bias: Default::default(),
                });
            }
        }
        FieldMutation::Pca {
            rows,
            cols,
            basis_len,
        } => {
            let operator = checkpoint.operator.get_or_insert_with(Default::default);
            let pca = operator.pca.get_or_insert_with(Default::default);
            pca.rows = *rows;
            pca.cols = *cols;
            pca.basis = vec![0.5; *basis_len];
        }
        FieldMutation::Bandit {
            counts,
            values,
            last_arm,
        } => {
            let operator = checkpoint.operator.get_or_insert_with(Default::default);
            let bandit = operator.bandit.get_or_insert_with(Default::default);
            bandit.counts = vec![u64::MAX; *counts];
            bandit.values = vec![f64::NAN; *values];
            bandit.last_arm = *last_arm;
        }
        FieldMutation::Stored { cell, error } => {
            let operator = checkpoint.operator.get_or_insert_with(Default::default);
            operator.stored_errors.push(v1::StoredError {
                cell: *cell,
                error: *error,
            });
        }
        FieldMutation::Training { cell, len } => {
            let operator = checkpoint.operator.get_or_insert_with(Default::default);
            operator.training_set.push(v1::TrainingRow {
                cell: *cell,
                params: vec![0; *len],
            });
        }
        FieldMutation::Log { which, value } => {
            let log = checkpoint.log.get_or_insert_with(Default::default);
            match which {
                0 => log.evaluations = *value,
                1 => log.policies = *value,
                2 => log.iterations = *value,
                3 => log.refits = *value,
                _ => log.spec = *value,
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_checkpoint_bytes_never_panic(
        which in 0..4usize,
        mutations in proptest::collection::vec(byte_mutation(), 1..8),
    ) {
        let mut bytes = interrupted()[which].1.clone();
        for mutation in &mutations {
            apply(&mut bytes, mutation);
        }
        load_as_checkpoint(which, &bytes, "bytes");
    }

    #[test]
    fn hostile_checkpoint_fields_never_panic(
        which in 0..4usize,
        mutations in proptest::collection::vec(field_mutation(), 1..4),
    ) {
        let mut checkpoint = v1::Checkpoint::decode(interrupted()[which].1.as_slice()).expect("a real checkpoint decodes");
        for mutation in &mutations {
            mutate_fields(&mut checkpoint, mutation);
        }
        let bytes = checkpoint.encode_to_vec();
        load_as_checkpoint(which, &bytes, "fields");
    }

    #[test]
    fn random_bytes_never_panic(which in 0..4usize, bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
        load_as_checkpoint(which, &bytes, "random");
    }
}

//! The MCAP log reader never panics: the log of a real run (as written, zstd chunks with
//! CRCs, and rewritten without compression or CRCs so that damage reaches the message
//! decoding), with bytes flipped, cut, inserted or removed, and random bytes, read by
//! `read_log` and `read_spec_record` (what `replay` and `report` use), end in contents
//! (with the damage named) or an error. Fixed case counts keep it to seconds.

mod common;
use common::{apply, byte_mutation};
use std::path::PathBuf;
use std::sync::OnceLock;

use poms_master::config::{Algo, ExperimentSpec};
use poms_master::driver::Experiment;
use poms_master::evaluator::LocalPool;
use poms_master::log::{self, LOG_FILE};
use poms_master::results::{self, Fanout};
use proptest::prelude::*;

fn scratch(name: &str) -> PathBuf {
    common::scratch("log-fuzz", name)
}

/// The same messages in an MCAP file without compression or CRCs.
fn plain_copy(bytes: &[u8]) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    {
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .calculate_chunk_crcs(false)
            .calculate_data_section_crc(false)
            .calculate_summary_section_crc(false)
            .create(&mut out)
            .expect("writer");
        for message in mcap::MessageStream::new(bytes).expect("a real log") {
            writer
                .write(&message.expect("a real message"))
                .expect("write");
        }
        writer.finish().expect("finish");
    }
    out.into_inner()
}

/// Logs of a small PoMS run (evaluations, policies, iterations and refits): as written,
/// and plain.
fn logs() -> &'static [Vec<u8>; 2] {
    static LOGS: OnceLock<[Vec<u8>; 2]> = OnceLock::new();
    LOGS.get_or_init(|| {
        let dir = scratch("run");
        let mut spec = ExperimentSpec::paper(poms_envs::EnvKind::Striker2d, Algo::Poms, 400, 2);
        spec.initial_population = 100;
        spec.batch_size = 50;
        spec.iterations_per_loop = 2;
        spec.manifold.hidden_size = 16;
        spec.manifold.latent_size = Some(4);
        spec.manifold.max_epochs = Some(3);
        spec.manifold.stop_window = Some(2);
        let mut experiment = Experiment::new(spec).expect("valid spec");
        results::prepare_dir(&dir, true).expect("prepare");
        results::run_into(
            &mut experiment,
            &mut LocalPool::new(2),
            &dir,
            &mut Fanout::default(),
        )
        .expect("run");
        let written = std::fs::read(dir.join(LOG_FILE)).expect("log.mcap");
        let plain = plain_copy(&written);
        for bytes in [&written, &plain] {
            let contents = log::read_log(bytes).expect("a real log reads");
            assert!(contents.damage.is_none(), "{:?}", contents.damage);
            assert!(!contents.evaluations.is_empty() && !contents.refits.is_empty());
        }
        let _ = std::fs::remove_dir_all(&dir);
        [written, plain]
    })
}

fn read_every_way(bytes: &[u8], file: &std::path::Path) {
    // Ok (with damage named) or Err are both fine; a panic fails the property.
    let _ = log::read_log(bytes);
    std::fs::write(file, bytes).expect("write");
    let _ = log::read_log_file(file);
    let _ = log::read_spec_record(file);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_logs_never_panic(
        plain in any::<bool>(),
        mutations in proptest::collection::vec(byte_mutation(), 1..8),
    ) {
        let mut bytes = logs()[usize::from(plain)].clone();
        for mutation in &mutations {
            apply(&mut bytes, mutation);
        }
        read_every_way(&bytes, &scratch_file("mutated"));
    }

    #[test]
    fn random_bytes_never_panic(
        magic in any::<bool>(),
        tail in proptest::collection::vec(any::<u8>(), 0..4096),
    ) {
        // With the MCAP magic in front, the reader gets past the first check.
        let mut bytes = if magic { b"\x89MCAP0\r\n".to_vec() } else { Vec::new() };
        bytes.extend_from_slice(&tail);
        read_every_way(&bytes, &scratch_file("random"));
    }
}

/// One file per property (properties run on parallel threads).
fn scratch_file(tag: &str) -> PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| scratch("cases"))
        .join(format!("{tag}.mcap"))
}

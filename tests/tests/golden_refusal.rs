//! A worker whose golden rollout differs from the master's by one bit (simulated with the
//! worker's test-only `--perturb-golden`) is refused at join: the worker stops with the
//! env and the value named, the master logs why, and an honest worker still joins.

use poms_tests::{Server, temp_dir};

#[test]
fn a_worker_whose_golden_rollout_differs_is_refused_at_join() {
    let dir = temp_dir("golden-refusal");
    let server = Server::start(&dir, "127.0.0.1:0", &[]);
    let mut odd = server.worker(&dir, "odd", &["--perturb-golden", "bipedal-walker"]);
    let (clean, _) = odd.wait_exit();
    assert!(!clean, "a refused worker exits with an error");
    let worker_log = std::fs::read_to_string(dir.join("odd.log")).expect("worker log");
    assert!(
        worker_log.contains("incompatible master")
            && worker_log.contains("golden rollout differs")
            && worker_log.contains("bipedal-walker: descriptor[0] is 0x"),
        "{worker_log}"
    );
    let master_log = std::fs::read_to_string(dir.join("master.log")).expect("master log");
    assert!(
        master_log.contains("worker refused") && master_log.contains("worker odd's golden"),
        "{master_log}"
    );

    let mut honest = server.worker(&dir, "honest", &[]);
    honest.wait_for_line("connected to");
    let (clean, lines) = honest.terminate();
    assert!(clean, "{lines:?}");
}

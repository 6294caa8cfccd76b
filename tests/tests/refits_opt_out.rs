//! `poms-worker --no-refits`: a worker that opts out gets no refit job from a master
//! started with `--refits-on-workers`; the master trains the refits itself.

use poms_tests::{Server, master_output, poms_spec, submit_spec, temp_dir};

#[test]
fn a_worker_started_with_no_refits_trains_none() {
    let dir = temp_dir("refits-opt-out");
    let server = Server::start(&dir, "127.0.0.1:0", &["--refits-on-workers"]);
    let mut worker = server.worker(&dir, "w0", &["--no-refits"]);
    worker.wait_for_line("connected to");
    let spec = poms_spec("800", "2", &["--ae-schedule", "fast"]);
    let id = submit_spec(&server.url, &spec);
    let watched = master_output(&["watch", "--master", &server.url, &id]);
    let stdout = String::from_utf8_lossy(&watched.stdout);
    assert!(
        watched.status.success() && stdout.contains("800/800 evals"),
        "{stdout}"
    );
    let (clean, _) = worker.terminate();
    assert!(clean, "worker exit");
    let master_log = std::fs::read_to_string(dir.join("master.log")).expect("master log");
    assert!(
        master_log.contains("it offers none") && !master_log.contains("refit sent"),
        "the opted-out worker was sent no refit:\n{master_log}"
    );
    let worker_log = std::fs::read_to_string(dir.join("w0.log")).expect("worker log");
    assert!(!worker_log.contains("refit started"), "{worker_log}");
    std::fs::remove_dir_all(&dir).ok();
}

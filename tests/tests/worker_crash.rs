//! `kill -9` of one of three workers mid-experiment: the run completes with the exact
//! evaluation count and the same archive as a fault-free run.

use poms_tests::{
    Process, Server, assert_same_results, binary, embedded_reference, submit, temp_dir,
};

#[test]
fn a_killed_worker_s_batches_are_redone_elsewhere() {
    let dir = temp_dir("worker-crash");
    let embedded = embedded_reference(&dir, "3000", "8");
    let server = Server::start(
        &dir,
        "127.0.0.1:0",
        &["--heartbeat-ms", "200", "--heartbeat-timeout-ms", "2000"],
    );
    let mut workers: Vec<_> = (0..3)
        .map(|i| server.worker(&dir, &format!("w{i}"), &[]))
        .collect();
    for worker in &mut workers {
        worker.wait_for_line("connected to");
    }
    let id = submit(&server.url, "3000", "8", &[]);
    let _ = binary("poms-master");
    let mut watcher = Process::start(
        "poms-master",
        &["watch", "--master", &server.url, &id],
        None,
    );
    // Kill a worker once the search loops are under way (after the initial population).
    watcher.wait_for_line(" · loop 1");
    workers[1].kill();
    let last = watcher.wait_for_line(" · 3000/3000 evals");
    let (ok, lines) = watcher.wait_exit();
    assert!(ok, "watch: {lines:?}");
    assert!(
        lines.iter().chain([&last]).any(|l| l.contains(" done ")),
        "{lines:?}"
    );
    assert_same_results(&embedded, &server.results.join(&id));
    std::fs::remove_dir_all(&dir).ok();
}

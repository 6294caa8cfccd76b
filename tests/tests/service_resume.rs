//! A serving master killed with SIGKILL mid-experiment and started again on the same
//! results folder resumes the experiment from its last checkpoint, under the same id, and
//! finishes with the same files as an embedded run.

use poms_tests::{
    Process, Server, assert_same_results, embedded_reference, free_port, submit, temp_dir, watch,
};

#[test]
fn a_restarted_master_resumes_its_interrupted_experiment() {
    let dir = temp_dir("service-resume");
    let embedded = embedded_reference(&dir, "4000", "6");
    let listen = format!("127.0.0.1:{}", free_port());
    let mut server = Server::start(&dir, &listen, &[]);
    let mut worker = server.worker(&dir, "w", &["--max-backoff-secs", "0.2"]);
    worker.wait_for_line("connected to");
    let id = submit(&server.url, "4000", "6", &[]);
    let mut watcher = Process::start(
        "poms-master",
        &["watch", "--master", &server.url, &id],
        None,
    );
    // Loop 2 under way: the checkpoint of loop 1 is on disk.
    watcher.wait_for_line(" · loop 2");
    server.process.kill();
    drop(watcher);
    let folder = server.results.join(&id);
    assert!(folder.join("checkpoint.pb").is_file());
    assert!(
        !folder.join("archive.csv").exists(),
        "killed before the end"
    );

    let restarted = Server::start(&dir, &listen, &[]);
    let (done, last) = watch(&restarted.url, &id, &[]);
    assert!(done, "the resumed experiment did not finish: {last}");
    assert_same_results(&embedded, &folder);
    let (stopped, _) = worker.terminate();
    assert!(stopped);
    std::fs::remove_dir_all(&dir).ok();
}

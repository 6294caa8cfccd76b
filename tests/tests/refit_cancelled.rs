//! `cancel` while a worker trains an experiment's refit: the worker is told to stop
//! (`RefitCancel`), the experiment ends `cancelled` without waiting for the refit, and
//! the master does not train it either.

use poms_tests::{
    Server, master, master_output, poms_spec, submit_spec, temp_dir, wait_for_file_text,
};

#[test]
fn cancelling_an_experiment_stops_its_refit_on_the_worker() {
    let dir = temp_dir("refit-cancelled");
    let server = Server::start(&dir, "127.0.0.1:0", &["--refits-on-workers"]);
    let mut worker = server.worker(&dir, "w0", &[]);
    worker.wait_for_line("connected to");
    // The authors' first refit runs every one of its epochs: minutes, unless stopped.
    let spec = poms_spec(
        "1200",
        "6",
        &["--ae-schedule", "authors", "--ae-max-epochs", "1000000"],
    );
    let id = submit_spec(&server.url, &spec);
    wait_for_file_text(&dir.join("w0.log"), "refit started");
    master(&["cancel", "--master", &server.url, &id]);
    let watched = master_output(&["watch", "--master", &server.url, &id]);
    let stdout = String::from_utf8_lossy(&watched.stdout);
    assert!(stdout.contains("cancelled"), "watch: {stdout}");
    wait_for_file_text(&dir.join("w0.log"), "refit stopped");

    let (clean, _) = worker.terminate();
    assert!(clean, "worker exit");
    let worker_log = std::fs::read_to_string(dir.join("w0.log")).expect("worker log");
    assert!(!worker_log.contains("refit done"), "{worker_log}");
    std::fs::remove_dir_all(&dir).ok();
}

//! `serve --refits-on-workers`: a PoMS experiment's autoencoder refits are trained by the
//! worker, and the results are the embedded run's, bit for bit.

use poms_tests::{
    Server, assert_same_results, embedded_run, master_output, poms_spec, submit_spec, temp_dir,
};

/// Quick refits; two loops after the initial population, so two refits.
fn spec() -> Vec<String> {
    poms_spec("1200", "3", &["--ae-schedule", "fast"])
}

#[test]
fn refits_trained_on_a_worker_give_the_embedded_results() {
    let dir = temp_dir("refits-on-workers");
    let spec = spec();
    let embedded = embedded_run(&dir, &spec);

    let server = Server::start(&dir, "127.0.0.1:0", &["--refits-on-workers"]);
    let mut worker = server.worker(&dir, "w0", &[]);
    worker.wait_for_line("connected to");
    let id = submit_spec(&server.url, &spec);
    let watched = master_output(&["watch", "--master", &server.url, &id]);
    let stdout = String::from_utf8_lossy(&watched.stdout);
    assert!(watched.status.success(), "watch: {stdout}");
    assert!(stdout.contains("1200/1200 evals"), "{stdout}");
    assert_same_results(&embedded, &server.results.join(&id));

    let (clean, _) = worker.terminate();
    assert!(clean, "worker exit");
    // Two loops after the initial population: two refits, both trained by the worker.
    let worker_log = std::fs::read_to_string(dir.join("w0.log")).expect("worker log");
    assert_eq!(
        worker_log.matches("refit done").count(),
        2,
        "the worker trained every refit:\n{worker_log}"
    );
    let master_log = std::fs::read_to_string(dir.join("master.log")).expect("master log");
    assert!(
        !master_log.contains("training it here"),
        "no refit fell back to the master:\n{master_log}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

//! `serve --refits-on-workers`: the worker training a refit is killed (`kill -9`) in the
//! middle of it; the master trains that refit itself, a second worker takes the next one,
//! and the results are the embedded run's, bit for bit.

use poms_tests::{
    Server, assert_same_results, embedded_run, master_output, poms_long_first_refit_spec,
    submit_spec, temp_dir, wait_for_file_text,
};

#[test]
fn a_refit_whose_worker_dies_is_trained_by_the_master() {
    let dir = temp_dir("refit-worker-killed");
    let spec = poms_long_first_refit_spec();
    let embedded = embedded_run(&dir, &spec);

    let server = Server::start(&dir, "127.0.0.1:0", &["--refits-on-workers"]);
    let mut doomed = server.worker(&dir, "w0", &[]);
    doomed.wait_for_line("connected to");
    let id = submit_spec(&server.url, &spec);
    wait_for_file_text(&dir.join("w0.log"), "refit started");
    doomed.kill();
    let mut survivor = server.worker(&dir, "w1", &[]);
    survivor.wait_for_line("connected to");

    let watched = master_output(&["watch", "--master", &server.url, &id]);
    let stdout = String::from_utf8_lossy(&watched.stdout);
    assert!(watched.status.success(), "watch: {stdout}");
    assert!(stdout.contains("1200/1200 evals"), "{stdout}");
    assert_same_results(&embedded, &server.results.join(&id));

    let (clean, _) = survivor.terminate();
    assert!(clean, "worker exit");
    let master_log = std::fs::read_to_string(dir.join("master.log")).expect("master log");
    assert!(
        master_log.contains("refit lost") && master_log.contains("training it here"),
        "the master trained the killed worker's refit itself:\n{master_log}"
    );
    let doomed_log = std::fs::read_to_string(dir.join("w0.log")).expect("w0 log");
    assert!(
        !doomed_log.contains("refit done"),
        "killed before it finished:\n{doomed_log}"
    );
    let survivor_log = std::fs::read_to_string(dir.join("w1.log")).expect("w1 log");
    assert_eq!(
        survivor_log.matches("refit done").count(),
        1,
        "the second refit went to the surviving worker:\n{survivor_log}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

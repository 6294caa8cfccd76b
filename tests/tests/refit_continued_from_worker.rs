//! `serve --refits-on-workers` with refit snapshots: the worker training a long refit sends
//! a snapshot of it every second, which the master keeps as the experiment's `refit.pb`;
//! the worker is killed (`kill -9`) and the master continues that refit from the worker's
//! last snapshot, not from its first epoch. The results are the embedded run's, bit for bit.

use poms_tests::{
    Server, assert_same_results, embedded_run, master_output, poms_long_first_refit_spec,
    submit_spec, temp_dir, wait_for_file,
};

#[test]
fn a_refit_continues_from_its_dead_worker_s_last_snapshot() {
    let dir = temp_dir("refit-continued-from-worker");
    let spec = poms_long_first_refit_spec();
    let embedded = embedded_run(&dir, &spec);

    let every_second = [("POMS_REFIT_SNAPSHOT_SECS".to_owned(), "1".to_owned())];
    let server =
        Server::start_with_env(&dir, "127.0.0.1:0", &["--refits-on-workers"], &every_second);
    let mut doomed = server.worker(&dir, "w0", &[]);
    doomed.wait_for_line("connected to");
    let id = submit_spec(&server.url, &spec);
    // Only the worker trains the first refit: its snapshot is what the master kept.
    wait_for_file(&server.results.join(&id).join("refit.pb"));
    doomed.kill();
    // The rollouts need a worker; the refit the dead one held stays the master's.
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
        "the master trained the killed worker's refit:\n{master_log}"
    );
    let resumed = master_log
        .lines()
        .find(|line| line.contains("resuming the refit from its snapshot"))
        .unwrap_or_else(|| panic!("the master continued the worker's refit:\n{master_log}"));
    assert!(
        !resumed.contains("epoch=0 "),
        "from a later epoch than the first: {resumed}"
    );
    let doomed_log = std::fs::read_to_string(dir.join("w0.log")).expect("w0 log");
    assert!(
        !doomed_log.contains("refit done"),
        "killed before it finished:\n{doomed_log}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

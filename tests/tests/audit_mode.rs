//! `--verify-share 1`: every answer is evaluated a second time before it is used (by the
//! other worker, or by the master), the extra evaluations are counted apart from the
//! budget, and the results are the embedded run's.

use poms_tests::{
    Server, assert_same_results, embedded_reference, master_output, submit, temp_dir, watch,
};

#[test]
fn auditing_every_answer_costs_one_evaluation_each_and_changes_nothing() {
    let dir = temp_dir("audit-mode");
    let embedded = embedded_reference(&dir, "2000", "4");
    let run_dir = dir.join("served");
    std::fs::create_dir_all(&run_dir).expect("dir");
    let server = Server::start(&run_dir, "127.0.0.1:0", &["--verify-share", "1"]);
    let workers = server.connected_workers(&run_dir, 2);
    let id = submit(&server.url, "2000", "4", &[]);
    let (done, last) = watch(&server.url, &id, &[]);
    assert!(done, "{last}");
    assert_same_results(&embedded, &server.results.join(&id));
    let output = master_output(&["status", "--master", &server.url, &id]);
    let line = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        line.contains("2000/2000 evals")
            && line.contains("verified with 2000 extra evals, 0 rollbacks"),
        "every one of the 2000 evaluations was checked once: {line}"
    );
    for worker in workers {
        let (clean, lines) = worker.terminate();
        assert!(clean, "{lines:?}");
    }
}

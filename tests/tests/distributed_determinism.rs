//! The same spec and seed give bit-identical results embedded, with 1 worker and with 3.

use poms_tests::{Server, assert_same_results, embedded_reference, submit, temp_dir, watch};

#[test]
fn embedded_one_worker_and_three_workers_agree_bit_for_bit() {
    let dir = temp_dir("distributed-determinism");
    let embedded = embedded_reference(&dir, "1600", "5");
    for workers in [1, 3] {
        let run_dir = dir.join(format!("workers{workers}"));
        std::fs::create_dir_all(&run_dir).expect("dir");
        let server = Server::start(&run_dir, "127.0.0.1:0", &[]);
        let mut pool: Vec<_> = (0..workers)
            .map(|i| server.worker(&run_dir, &format!("w{i}"), &[]))
            .collect();
        for worker in &mut pool {
            worker.wait_for_line("connected to");
        }
        let id = submit(&server.url, "1600", "5", &[]);
        let (done, last) = watch(&server.url, &id, &[]);
        assert!(done, "{workers} workers: {last}");
        assert!(last.contains("1600/1600 evals"), "{last}");
        assert_same_results(&embedded, &server.results.join(&id));
        for worker in pool {
            let (clean, lines) = worker.terminate();
            assert!(clean, "worker exit: {lines:?}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

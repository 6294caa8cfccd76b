//! A worker started before its master, and one that joins mid-experiment, both get work.

use std::net::TcpListener;

use poms_tests::{Process, Server, start_worker, submit, temp_dir};

fn batches_done(lines: &[String]) -> u64 {
    lines
        .iter()
        .find_map(|l| l.split("stopped after ").nth(1))
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no summary line in {lines:?}"))
}

#[test]
fn early_and_late_workers_both_get_batches() {
    let dir = temp_dir("late-workers");
    // Reserve a port, release it, and point the early worker at it before the master runs.
    let port = TcpListener::bind("127.0.0.1:0")
        .expect("bind")
        .local_addr()
        .expect("addr")
        .port();
    let url = format!("http://127.0.0.1:{port}");
    let mut early = start_worker(&dir, &url, "early", &["--max-backoff-secs", "0.2"]);
    let listen = format!("127.0.0.1:{port}");
    let server = Server::start(&dir, &listen, &[]);
    early.wait_for_line("connected to");
    let id = submit(&server.url, "4000", "2", &[]);
    let mut watcher = Process::start(
        "poms-master",
        &["watch", "--master", &server.url, &id],
        None,
    );
    watcher.wait_for_line(" · loop 1");
    let mut late = server.worker(&dir, "late", &[]);
    late.wait_for_line("connected to");
    watcher.wait_for_line(" done ");
    let (early_ok, early_lines) = early.terminate();
    let (late_ok, late_lines) = late.terminate();
    assert!(early_ok && late_ok);
    assert!(batches_done(&early_lines) > 0, "{early_lines:?}");
    assert!(batches_done(&late_lines) > 0, "{late_lines:?}");
    std::fs::remove_dir_all(&dir).ok();
}

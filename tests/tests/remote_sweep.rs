//! `sweep --master`: a grid submitted to a serving master runs side by side on its workers,
//! each run ends with the files an embedded run of its spec writes, and a second sweep of
//! the same grid submits nothing, also after the master restarted.

use poms_tests::{Server, assert_same_results, master, temp_dir};

const GRID: [&str; 12] = [
    "--env",
    "striker2d",
    "--algos",
    "mape-iso,ps-uniform",
    "--seeds",
    "1..2",
    "--evals",
    "800",
    "--initial-population",
    "200",
    "--batch-size",
    "100",
];

#[test]
fn a_sweep_on_a_master_runs_every_spec_once() {
    let dir = temp_dir("remote-sweep");
    let server = Server::start(&dir, "127.0.0.1:0", &[]);
    let workers = server.connected_workers(&dir, 2);
    let mut args = vec!["sweep", "--master", &server.url];
    args.extend(GRID);
    let first = master(&args);
    let stdout = String::from_utf8_lossy(&first.stdout);
    assert!(
        stdout.contains("4 runs (4 submitted, 0 already running, 0 already done)"),
        "{stdout}"
    );

    // The same grid again: everything is already done on the master.
    let second = master(&args);
    let stdout = String::from_utf8_lossy(&second.stdout);
    assert!(
        stdout.contains("4 runs (0 submitted, 0 already running, 4 already done)"),
        "{stdout}"
    );

    // A master started again on the same results folder knows what the last one finished.
    let (stopped, _) = server.process.terminate();
    assert!(stopped, "the master stops on SIGTERM");
    let server = Server::start(&dir, "127.0.0.1:0", &[]);
    let mut args = vec!["sweep", "--master", &server.url];
    args.extend(GRID);
    let third = master(&args);
    let stdout = String::from_utf8_lossy(&third.stdout);
    assert!(
        stdout.contains("4 runs (0 submitted, 0 already running, 4 already done)"),
        "after a restart: {stdout}"
    );
    let listed = master(&["list", "--master", &server.url]);
    assert_eq!(
        String::from_utf8_lossy(&listed.stdout)
            .lines()
            .filter(|l| l.contains(" done "))
            .count(),
        4
    );

    // Each run is the embedded run of its spec.
    let embedded = dir.join("embedded");
    let mut args = vec![
        "sweep",
        "--out",
        embedded.to_str().expect("utf-8 path"),
        "--threads",
        "2",
    ];
    args.extend(GRID);
    master(&args);
    for name in [
        "striker2d-mape-iso-seed1",
        "striker2d-mape-iso-seed2",
        "striker2d-ps-uniform-seed1",
        "striker2d-ps-uniform-seed2",
    ] {
        assert_same_results(
            &embedded.join(name),
            &server.results.join(format!("{name}-1")),
        );
    }
    for worker in workers {
        let (stopped, _) = worker.terminate();
        assert!(stopped);
    }
    std::fs::remove_dir_all(&dir).ok();
}

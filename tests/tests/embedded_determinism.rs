//! An embedded run is a pure function of its spec: 1 and 2 evaluator threads give
//! bit-identical results folders.

use poms_tests::{assert_same_results, master, temp_dir};

#[test]
fn one_and_two_threads_give_identical_files() {
    let root = temp_dir("embedded-determinism");
    let mut outputs = Vec::new();
    for threads in ["1", "2"] {
        let out = root.join(format!("threads{threads}"));
        let out_str = out.to_string_lossy().into_owned();
        master(&[
            "run",
            "--env",
            "striker2d",
            "--algo",
            "mape-iso",
            "--evals",
            "1500",
            "--seed",
            "11",
            "--initial-population",
            "500",
            "--batch-size",
            "100",
            "--iterations-per-loop",
            "4",
            "--threads",
            threads,
            "--out",
            &out_str,
        ]);
        outputs.push(out);
    }
    // Every run file non-empty and byte-identical between 1 and 2 threads.
    assert_same_results(&outputs[0], &outputs[1]);
    let coverage = std::fs::read_to_string(outputs[0].join("coverage.csv")).expect("csv");
    assert_eq!(
        coverage.lines().count(),
        1 + 15,
        "header + one row per iteration"
    );
    assert!(coverage.starts_with("evaluations,loop,iteration,filled,coverage"));
    let last = coverage.lines().last().expect("rows");
    assert!(last.starts_with("1500,"), "{last}");
    std::fs::remove_dir_all(&root).ok();
}

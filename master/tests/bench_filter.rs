//! The benches' smoke runs under `cargo test -- FILTER` follow libtest's rule for a test
//! named after the bench (`master/benches/common/mode.rs`).

#[path = "../benches/common/mode.rs"]
mod mode;

fn selects(name: &str, args: &[&str]) -> bool {
    let args: Vec<String> = args.iter().map(|a| (*a).to_owned()).collect();
    mode::libtest_selects(name, &args)
}

#[test]
fn no_filter_runs_every_bench() {
    assert!(selects("dispatch", &[]));
    assert!(selects("dispatch", &["--nocapture", "--test-threads", "2"]));
}

#[test]
fn a_name_filter_runs_only_the_benches_it_names() {
    assert!(!selects("dispatch", &["refit_file"]));
    assert!(selects("dispatch", &["patch"]));
    assert!(selects("dispatch", &["refit_file", "dispatch"]));
    assert!(!selects("dispatch", &["--exact", "patch"]));
    assert!(selects("dispatch", &["--exact", "dispatch"]));
}

#[test]
fn a_flag_value_is_not_a_filter() {
    assert!(selects(
        "scale",
        &["--test-threads", "1", "--color", "never"]
    ));
    assert!(!selects("scale", &["--skip", "scale"]));
    assert!(selects("scale", &["--skip", "dispatch"]));
}

#[test]
fn only_ignored_tests_leave_the_smoke_runs_out() {
    assert!(!selects("manifold", &["--ignored"]));
}

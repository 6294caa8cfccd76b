//! A run made again with `POMS_REFIT_CACHE` takes every refit from the cache the first run
//! filled, trains none, and ends with the same files; without a cache it trains them.

use poms_tests::{assert_same_results, paper_schedule_poms_spec, run_with_env, temp_dir};

/// 1,600 evaluations: the initial 400 and three refits at the `paper` schedule.
fn spec() -> Vec<String> {
    paper_schedule_poms_spec("1600", "8", "300")
}

fn run(spec: &[String], out: &str, cache: &str) -> String {
    let mut args = vec!["run"];
    args.extend(spec.iter().map(String::as_str));
    args.extend(["--threads", "2", "--out", out]);
    let output = run_with_env(
        "poms-master",
        &args,
        &[("POMS_REFIT_CACHE".to_owned(), cache.to_owned())],
    );
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert!(output.status.success(), "{stderr}");
    stderr
}

#[test]
fn a_run_made_again_with_the_cache_trains_no_refit_and_ends_with_the_same_files() {
    let dir = temp_dir("refit-cache");
    let (first, again, uncached, cache) = (
        dir.join("first"),
        dir.join("again"),
        dir.join("uncached"),
        dir.join("cache"),
    );
    let path = |p: &std::path::Path| p.to_string_lossy().into_owned();
    let spec = spec();

    let trained = run(&spec, &path(&first), &path(&cache));
    assert!(!trained.contains("in the refit cache"), "{trained}");
    let kept: Vec<String> = std::fs::read_dir(&cache)
        .expect("the cache folder was made")
        .map(|entry| {
            entry
                .expect("entry")
                .file_name()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    assert_eq!(kept.len(), 3, "one file per refit: {kept:?}");
    assert!(
        kept.iter()
            .all(|name| name.starts_with("refit-") && name.ends_with(".pb")),
        "{kept:?}"
    );

    let replayed = run(&spec, &path(&again), &path(&cache));
    assert_eq!(
        replayed
            .matches("the refit is in the refit cache: taken from it, not trained")
            .count(),
        3,
        "{replayed}"
    );
    assert_same_results(&first, &again);

    // An empty value is no cache: the refits train, to the same files.
    let without = run(&spec, &path(&uncached), "");
    assert!(!without.contains("in the refit cache"), "{without}");
    assert_same_results(&first, &uncached);
    std::fs::remove_dir_all(&dir).ok();
}

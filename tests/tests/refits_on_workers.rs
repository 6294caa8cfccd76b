//! `serve --refits-on-workers`: a PoMS experiment's autoencoder refits are trained by the
//! worker, and the results are the embedded run's, bit for bit.

use poms_tests::{Server, assert_same_results, master, master_output, small_spec, temp_dir};

/// The distributed tests' small spec with PoMS in place of MAPE-Iso and quick refits:
/// two loops after the initial population, so two refits.
fn spec() -> Vec<String> {
    let mut spec: Vec<String> = small_spec("1200", "3")
        .into_iter()
        .map(|arg| if arg == "mape-iso" { "poms".to_owned() } else { arg })
        .collect();
    spec.extend(["--ae-schedule".to_owned(), "fast".to_owned()]);
    spec
}

#[test]
fn refits_trained_on_a_worker_give_the_embedded_results() {
    let dir = temp_dir("refits-on-workers");
    let embedded = dir.join("embedded");
    let embedded_arg = embedded.to_string_lossy().into_owned();
    let spec = spec();
    let mut run = vec!["run"];
    run.extend(spec.iter().map(String::as_str));
    run.extend(["--out", &embedded_arg, "--threads", "2"]);
    master(&run);

    let server = Server::start(&dir, "127.0.0.1:0", &["--refits-on-workers"]);
    let mut worker = server.worker(&dir, "w0", &[]);
    worker.wait_for_line("connected to");
    let mut submit = vec!["submit", "--master", &server.url];
    submit.extend(spec.iter().map(String::as_str));
    let id = String::from_utf8_lossy(&master(&submit).stdout)
        .trim()
        .to_owned();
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

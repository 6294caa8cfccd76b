//! With a token set, a client and a worker without it are refused and nothing starts.

use poms_tests::{Server, master, master_output, small_spec, temp_dir};

#[test]
fn clients_and_workers_without_the_token_are_refused() {
    let dir = temp_dir("auth");
    let server = Server::start(
        &dir,
        "127.0.0.1:0",
        &["--token", "correct-horse-battery-staple"],
    );
    let spec = small_spec("500", "1");
    for token in [None, Some("wrong-but-long-enough-token")] {
        let mut args: Vec<&str> = vec!["submit", "--master", &server.url];
        args.extend(spec.iter().map(String::as_str));
        if let Some(t) = token {
            args.extend(["--token", t]);
        }
        let output = master_output(&args);
        assert!(!output.status.success());
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            stderr.contains("Unauthenticated") || stderr.contains("authentication"),
            "{stderr}"
        );
    }
    let mut worker = server.worker(&dir, "intruder", &[]);
    let (ok, _) = worker.wait_exit();
    assert!(!ok, "a worker without the token must exit with an error");
    let log = std::fs::read_to_string(dir.join("intruder.log")).expect("worker log");
    assert!(log.contains("UNAUTHENTICATED"), "{log}");
    let listing = master(&[
        "list",
        "--master",
        &server.url,
        "--token",
        "correct-horse-battery-staple",
    ]);
    assert_eq!(
        String::from_utf8_lossy(&listing.stdout).trim(),
        "no experiments"
    );
    std::fs::remove_dir_all(&dir).ok();
}

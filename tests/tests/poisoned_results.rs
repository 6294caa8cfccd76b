//! A master started on a results folder holding poisoned experiment folders (a garbage
//! spec.toml, a spec past the bounds, a damaged checkpoint, and an experiment marked
//! FAILED by an earlier master) comes up healthy, lists the failed one as failed with its
//! reason, and resumes none of them.

use poms_tests::{Server, master, temp_dir};

const SPEC: &str = poms_tests::SMALL_SPEC;

#[test]
fn poisoned_folders_do_not_stop_the_master_and_are_not_resumed() {
    let dir = temp_dir("poisoned-results");
    let results = dir.join("results");
    let folder = |name: &str, spec: &str| {
        let path = results.join(name);
        std::fs::create_dir_all(&path).expect("folder");
        std::fs::write(path.join("spec.toml"), spec).expect("spec");
        path
    };
    let poisoned = [
        folder("garbage", "\u{0}\u{7f} = [[[ not toml"),
        folder(
            "too-wide",
            &SPEC.replace("mape-iso", "poms").replace(
                "sigma = 0.1\n",
                "sigma = 0.1\n[manifold]\nhidden_size = 4000000000\n",
            ),
        ),
        {
            let damaged = folder("damaged", SPEC);
            std::fs::write(damaged.join("checkpoint.pb"), b"\xff\xff\xff\xff").expect("write");
            damaged
        },
        {
            let failed = folder("failed-before", SPEC);
            std::fs::write(failed.join("FAILED"), "the disk was full\n").expect("marker");
            failed
        },
    ];

    let server = Server::start(&dir, "127.0.0.1:0", &[]);
    master(&["health", "--master", &server.url, "--timeout-secs", "10"]);
    let listing = master(&["list", "--master", &server.url]);
    let listing = String::from_utf8_lossy(&listing.stdout).into_owned();
    let lines: Vec<&str> = listing.lines().collect();
    assert_eq!(lines.len(), 1, "{listing}");
    assert!(lines[0].starts_with("failed-before failed"), "{listing}");
    assert!(lines[0].contains("error: the disk was full"), "{listing}");
    let status = master(&["status", "--master", &server.url, "failed-before"]);
    assert!(String::from_utf8_lossy(&status.stdout).contains("failed"));
    for path in &poisoned {
        for file in ["coverage.csv", "log.mcap", "archive.csv"] {
            assert!(
                !path.join(file).exists(),
                "{} was started: it has {file}",
                path.display()
            );
        }
    }
    assert!(
        std::fs::read(poisoned[2].join("checkpoint.pb")).expect("kept") == b"\xff\xff\xff\xff",
        "the damaged checkpoint was touched"
    );
    let (stopped, _) = server.process.terminate();
    assert!(stopped, "the master did not stop cleanly");
    std::fs::remove_dir_all(&dir).ok();
}

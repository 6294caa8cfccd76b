//! Tokens anyone could know are refused by the master, the worker and the client alike,
//! with the way to make a real one: the placeholder of the committed example files and
//! anything shorter than 16 bytes. A token sent in the clear to another machine is warned
//! about (once); one sent to this machine is not.

use poms_tests::{free_port, master_output, read_env_file, run_with_env, temp_dir, workspace_root};

/// The placeholder token of `deploy/poms.env.example`, checked to be the one in the
/// Kubernetes Secret example too.
fn placeholder() -> String {
    let root = workspace_root();
    let env = read_env_file(&root.join("deploy/poms.env.example"));
    let (_, token) = env
        .into_iter()
        .find(|(name, _)| name == "POMS_TOKEN")
        .expect("the example env file sets POMS_TOKEN");
    let secret = std::fs::read_to_string(root.join("deploy/k8s/secret.example.yaml"))
        .expect("secret.example.yaml");
    assert!(
        secret.contains(&format!("POMS_TOKEN: {token}")),
        "the Secret example uses the same placeholder"
    );
    token
}

fn assert_refused(what: &str, output: &std::process::Output) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{what} accepted a bad token");
    assert!(
        stderr.contains("openssl rand -hex 16"),
        "{what} does not say how to make a token: {stderr}"
    );
}

#[test]
fn placeholder_and_short_tokens_are_refused_everywhere() {
    let dir = temp_dir("token-rules");
    let results = dir.join("results").to_string_lossy().into_owned();
    let url = format!("http://127.0.0.1:{}", free_port());
    for token in [placeholder(), "s3cret".to_owned()] {
        let serve = master_output(&[
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--results",
            &results,
            "--token",
            &token,
        ]);
        assert_refused("serve", &serve);
        // Through the environment as docker-compose and Kubernetes give it.
        let env = [("POMS_TOKEN".to_owned(), token.clone())];
        let worker = run_with_env("poms-worker", &["--master", &url], &env);
        assert_refused("poms-worker", &worker);
        let client = run_with_env("poms-master", &["list", "--master", &url], &env);
        assert_refused("list", &client);
    }
    assert!(
        !dir.join("results").exists(),
        "nothing was created for a refused serve"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_token_in_the_clear_to_another_machine_is_warned_about_once() {
    let token = "0123456789abcdef0123456789abcdef";
    let warning = "travels without TLS";
    // `.invalid` never resolves (RFC 2606), so the call fails fast after the warning.
    let remote = master_output(&[
        "list",
        "--master",
        "http://poms-test.invalid:50051",
        "--token",
        token,
    ]);
    assert!(!remote.status.success());
    let stderr = String::from_utf8_lossy(&remote.stderr);
    assert_eq!(stderr.matches(warning).count(), 1, "{stderr}");
    let local_url = format!("http://127.0.0.1:{}", free_port());
    let local = master_output(&["list", "--master", &local_url, "--token", token]);
    assert!(!local.status.success(), "nothing listens there");
    let stderr = String::from_utf8_lossy(&local.stderr);
    assert!(!stderr.contains(warning), "{stderr}");
}

//! TLS end to end: a master serving with a certificate, a worker and clients that trust it
//! through `--tls-ca`, one experiment run to the end over `https://`; a client that does not
//! trust the certificate, and one speaking plain HTTP/2, are refused.

use poms_tests::{Server, master_output, submit, temp_dir, watch};

#[test]
fn an_experiment_runs_over_tls_and_untrusting_clients_are_refused() {
    let dir = temp_dir("tls");
    let certified = rcgen::generate_simple_self_signed(vec!["127.0.0.1".to_owned()])
        .expect("a self-signed certificate");
    let (cert, key) = (dir.join("cert.pem"), dir.join("key.pem"));
    std::fs::write(&cert, certified.cert.pem()).expect("cert.pem");
    std::fs::write(&key, certified.signing_key.serialize_pem()).expect("key.pem");
    let (cert_arg, key_arg) = (
        cert.to_string_lossy().into_owned(),
        key.to_string_lossy().into_owned(),
    );

    let server = Server::start(
        &dir,
        "127.0.0.1:0",
        &["--tls-cert", &cert_arg, "--tls-key", &key_arg],
    );
    let https = server.url.replace("http://", "https://");
    let mut worker = poms_tests::start_worker(&dir, &https, "w", &["--tls-ca", &cert_arg]);
    worker.wait_for_line("connected to");

    let id = submit(&https, "1000", "3", &["--tls-ca", &cert_arg]);
    let (done, last) = watch(&https, &id, &["--tls-ca", &cert_arg]);
    assert!(done, "over TLS: {last}");
    assert!(server.results.join(&id).join("archive.csv").is_file());

    let untrusting = master_output(&["list", "--master", &https]);
    assert!(
        !untrusting.status.success(),
        "a client without the CA was let in"
    );
    let plaintext = master_output(&["list", "--master", &server.url]);
    assert!(
        !plaintext.status.success(),
        "a plain HTTP/2 client was served"
    );
    let (stopped, _) = worker.terminate();
    assert!(stopped);
    std::fs::remove_dir_all(&dir).ok();
}

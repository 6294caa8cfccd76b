//! A spec with an unknown env, a zero budget or a NaN sigma is refused with
//! INVALID_ARGUMENT naming the field, and nothing starts.

use poms_tests::{Server, master, master_output, temp_dir};

const GOOD: &str = poms_tests::SMALL_SPEC;

#[test]
fn bad_specs_are_refused_naming_the_field() {
    let dir = temp_dir("invalid-spec");
    let server = Server::start(&dir, "127.0.0.1:0", &[]);
    let cases = [
        (GOOD.replace("\"striker2d\"", "\"moon-lander\""), "env"),
        (GOOD.replace("evals = 500", "evals = 0"), "evals"),
        (GOOD.replace("sigma = 0.1", "sigma = nan"), "sigma"),
    ];
    for (index, (spec, field)) in cases.iter().enumerate() {
        let path = dir.join(format!("spec{index}.toml"));
        std::fs::write(&path, spec).expect("write spec");
        let path_arg = path.to_string_lossy().into_owned();
        let output = master_output(&["submit", "--master", &server.url, "--spec-file", &path_arg]);
        assert!(!output.status.success(), "{field}: accepted");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            stderr.contains("InvalidArgument") || stderr.contains("invalid argument"),
            "{stderr}"
        );
        assert!(stderr.contains(field), "{field}: {stderr}");
    }
    let listing = master(&["list", "--master", &server.url]);
    assert_eq!(
        String::from_utf8_lossy(&listing.stdout).trim(),
        "no experiments"
    );
    let started = std::fs::read_dir(&server.results)
        .map(|d| d.count())
        .unwrap_or(0);
    assert_eq!(started, 0, "a results folder was created");
    std::fs::remove_dir_all(&dir).ok();
}

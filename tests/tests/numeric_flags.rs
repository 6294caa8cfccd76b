//! Numeric flags that are no duration or size (1e30 seconds, infinity, NaN, a negative
//! count) are refused with an error naming the flag, never a panic.

use poms_tests::{master_output, run_with_env};

#[test]
fn out_of_range_numeric_flags_are_refused_not_panicked_on() {
    for value in ["1e30", "inf", "NaN", "-1", "0"] {
        let flag = format!("--timeout-secs={value}");
        let output = master_output(&["health", &flag]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "health {value}: {stderr}");
        assert!(stderr.contains("--timeout-secs"), "{stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    // Past a day is refused too: the back-off doubles, and would overflow a Duration.
    for value in ["1e30", "1e19", "86401", "inf", "NaN", "-1", "0"] {
        let flag = format!("--max-backoff-secs={value}");
        let output = run_with_env("poms-worker", &[&flag], &[]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "worker {value}: {stderr}");
        assert!(stderr.contains("--max-backoff-secs"), "{stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    for value in ["0", "-1GiB", "8 parsecs", "99999999999TiB"] {
        let flag = format!("--max-memory={value}");
        let output = master_output(&["serve", &flag, "--listen", "127.0.0.1:0"]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            !output.status.success(),
            "serve --max-memory {value}: {stderr}"
        );
        assert!(stderr.contains("--max-memory"), "{stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    let output = master_output(&["serve", "--max-message-mib", "18446744073709551615"]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("--max-message-mib must be at most"),
        "{stderr}"
    );
}

//! One line for an error and its causes, as both binaries print it before they exit.
//!
//! Our error types (and tonic's, burn's) put their cause in their own message and also
//! return it as their `source`, so printing the whole chain repeats it
//! ("invalid URI: invalid URI"). The line keeps a cause only when the text so far does
//! not already hold it.

use std::error::Error;

/// `error`'s message followed by each cause its message does not already say, joined by
/// `": "`.
pub fn error_text(error: &(dyn Error + 'static)) -> String {
    let mut text = error.to_string();
    let mut cause = error.source();
    while let Some(next) = cause {
        let said = next.to_string();
        if !text.contains(&said) {
            text.push_str(": ");
            text.push_str(&said);
        }
        cause = next.source();
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    enum Outer {
        #[error("bad address: {0}")]
        Says(#[source] Inner),
        #[error("bad address")]
        Hides(#[source] Inner),
    }

    #[derive(Debug, thiserror::Error)]
    #[error("invalid URI")]
    struct Inner(#[source] std::io::Error);

    fn inner() -> Inner {
        Inner(std::io::Error::other("no authority"))
    }

    #[test]
    fn a_cause_the_message_already_says_is_not_repeated() {
        assert_eq!(
            error_text(&Outer::Says(inner())),
            "bad address: invalid URI: no authority"
        );
    }

    #[test]
    fn a_cause_the_message_leaves_out_is_added() {
        assert_eq!(
            error_text(&Outer::Hides(inner())),
            "bad address: invalid URI: no authority"
        );
    }

    #[test]
    fn an_error_without_a_cause_is_its_message() {
        assert_eq!(error_text(&inner().0), "no authority");
    }
}

//! Server side of the shared bearer token.

use std::sync::Arc;

use tonic::{Request, Status};

/// Checks `authorization: Bearer TOKEN` on every call when a token is configured.
#[derive(Debug, Clone)]
pub struct RequireToken {
    expected: Option<Arc<[u8]>>,
}

impl RequireToken {
    /// `None` lets every call through (a master on a trusted loopback, say).
    pub fn new(token: Option<&str>) -> Self {
        Self {
            expected: token.map(|t| Arc::from(format!("Bearer {t}").into_bytes())),
        }
    }

    /// The interceptor function.
    pub fn check(&self, request: Request<()>) -> Result<Request<()>, Status> {
        let Some(expected) = &self.expected else {
            return Ok(request);
        };
        let given = request
            .metadata()
            .get("authorization")
            .map(|v| v.as_bytes())
            .unwrap_or_default();
        if constant_time_eq(given, expected) {
            Ok(request)
        } else {
            Err(Status::unauthenticated(
                "missing or wrong bearer token (set --token or POMS_TOKEN)",
            ))
        }
    }
}

/// Compares without an early exit, so response time does not leak the matching prefix.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_right_token_passes() {
        let guard = RequireToken::new(Some("s3cret"));
        let mut good = Request::new(());
        good.metadata_mut()
            .insert("authorization", "Bearer s3cret".parse().expect("ascii"));
        assert!(guard.check(good).is_ok());
        let mut wrong = Request::new(());
        wrong
            .metadata_mut()
            .insert("authorization", "Bearer nope".parse().expect("ascii"));
        let status = guard.check(wrong).expect_err("wrong token");
        assert_eq!(status.code(), tonic::Code::Unauthenticated);
        assert!(guard.check(Request::new(())).is_err(), "missing token");
        assert!(RequireToken::new(None).check(Request::new(())).is_ok());
    }
}

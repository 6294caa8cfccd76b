//! The shared bearer token: the rules every token must meet, the interceptor that attaches
//! it to outgoing calls, and the warning when it would travel in the clear.
//!
//! Master, workers and clients all check a token with [`check_token`] before using it, so a
//! token that one side refuses is refused by every side with the same message.

use std::net::IpAddr;
use std::sync::Once;

use tonic::metadata::MetadataValue;
use tonic::service::Interceptor;
use tonic::{Request, Status};

/// The placeholder of `deploy/poms.env.example` and `deploy/k8s/secret.example.yaml`: a
/// deployment that still uses it has a token anyone who read the repository knows.
pub const EXAMPLE_TOKEN: &str = "change-me-to-a-long-random-string";

/// Shortest token accepted, bytes: 16 bytes of `openssl rand -hex 16` are 64 random bits
/// at the least, far beyond guessing over the network; shorter ones tend to be words.
pub const MIN_TOKEN_BYTES: usize = 16;

/// How to make a token, quoted by every refusal.
const HOW_TO_MAKE_ONE: &str = "make one with `openssl rand -hex 16` and give the same value \
                               to the master, the workers and the clients (--token or POMS_TOKEN)";

/// Why a token is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TokenError {
    /// The placeholder of the example env file.
    #[error("the token is the placeholder of deploy/poms.env.example; {HOW_TO_MAKE_ONE}")]
    Placeholder,
    /// Too short to resist guessing.
    #[error(
        "the token is {bytes} bytes, shorter than the {MIN_TOKEN_BYTES} required; {HOW_TO_MAKE_ONE}"
    )]
    TooShort {
        /// Its length.
        bytes: usize,
    },
    /// It cannot travel in an HTTP/2 header.
    #[error(
        "the token must be printable ASCII without spaces at either end (it travels in an \
         HTTP/2 header); {HOW_TO_MAKE_ONE}"
    )]
    NotAscii,
}

/// Checks that `token` may be used: not the example placeholder, at least
/// [`MIN_TOKEN_BYTES`] long, printable ASCII.
pub fn check_token(token: &str) -> Result<(), TokenError> {
    if token == EXAMPLE_TOKEN {
        return Err(TokenError::Placeholder);
    }
    if token.len() < MIN_TOKEN_BYTES {
        return Err(TokenError::TooShort { bytes: token.len() });
    }
    if token.trim() != token || !token.bytes().all(|b| b.is_ascii_graphic() || b == b' ') {
        return Err(TokenError::NotAscii);
    }
    Ok(())
}

/// Adds `authorization: Bearer TOKEN` to every request when a token is set.
#[derive(Debug, Clone, Default)]
pub struct BearerToken {
    header: Option<MetadataValue<tonic::metadata::Ascii>>,
}

impl BearerToken {
    /// A token interceptor; `None` sends no header. Fails if [`check_token`] refuses the
    /// token.
    pub fn new(token: Option<&str>) -> Result<Self, TokenError> {
        let header = token
            .map(|t| {
                check_token(t)?;
                format!("Bearer {t}")
                    .parse()
                    .map_err(|_| TokenError::NotAscii)
            })
            .transpose()?;
        Ok(Self { header })
    }
}

impl Interceptor for BearerToken {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        if let Some(header) = &self.header {
            request
                .metadata_mut()
                .insert("authorization", header.clone());
        }
        Ok(request)
    }
}

/// Whether `host` (a URL's host, brackets allowed around IPv6) names this machine.
fn is_loopback_host(host: &str) -> bool {
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host.eq_ignore_ascii_case("localhost")
        || host.parse::<IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

/// Whether a call to `url` with a token would carry the token in the clear over a network:
/// a plain `http://` URL to a host other than this machine.
pub fn token_in_clear_to(url: &str) -> bool {
    let Ok(uri) = url.parse::<tonic::codegen::http::Uri>() else {
        return false; // the endpoint refuses it with its own error
    };
    uri.scheme_str() == Some("http") && uri.host().is_some_and(|host| !is_loopback_host(host))
}

/// Whether a server listening on `address` without TLS receives tokens in the clear from
/// other machines.
pub fn token_in_clear_on(address: std::net::SocketAddr) -> bool {
    !address.ip().is_loopback()
}

static WARNED: Once = Once::new();

/// Logs (once per process, at warn level) that the token travels without TLS, with `where_`
/// naming the address. Call it when [`token_in_clear_to`] or [`token_in_clear_on`] holds.
pub fn warn_token_in_clear(where_: &str) {
    WARNED.call_once(|| {
        tracing::warn!(
            "the bearer token travels without TLS {where_}: anyone on the network path can \
             read it and use it; serve TLS (--tls-cert/--tls-key on the master, https:// and \
             --tls-ca on workers and clients) or keep the traffic on a trusted network"
        );
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placeholder_short_and_unprintable_tokens_are_refused_with_the_fix() {
        assert_eq!(check_token(EXAMPLE_TOKEN), Err(TokenError::Placeholder));
        assert_eq!(
            check_token("correct-horse"),
            Err(TokenError::TooShort { bytes: 13 })
        );
        assert_eq!(check_token(" 0123456789abcdef"), Err(TokenError::NotAscii));
        assert_eq!(check_token("0123456789abcdéf"), Err(TokenError::NotAscii));
        assert!(check_token("0123456789abcdef").is_ok());
        for error in [
            TokenError::Placeholder,
            TokenError::TooShort { bytes: 3 },
            TokenError::NotAscii,
        ] {
            assert!(
                error.to_string().contains("openssl rand -hex 16"),
                "{error}"
            );
        }
        assert!(BearerToken::new(Some("short")).is_err());
        assert!(BearerToken::new(Some("0123456789abcdef")).is_ok());
        assert!(BearerToken::new(None).is_ok());
    }

    #[test]
    fn only_plain_http_to_another_machine_is_in_the_clear() {
        assert!(token_in_clear_to("http://master:50051"));
        assert!(token_in_clear_to("http://10.0.0.7:50051"));
        assert!(!token_in_clear_to("https://master:50051"));
        assert!(!token_in_clear_to("http://127.0.0.1:50051"));
        assert!(!token_in_clear_to("http://localhost:50051"));
        assert!(!token_in_clear_to("http://[::1]:50051"));
        assert!(!token_in_clear_to("not a url"));
        let on = |s: &str| token_in_clear_on(s.parse().expect("address"));
        assert!(on("0.0.0.0:50051"));
        assert!(on("[::]:50051"));
        assert!(!on("127.0.0.1:0"));
        assert!(!on("[::1]:50051"));
    }
}

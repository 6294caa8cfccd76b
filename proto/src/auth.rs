//! The shared bearer token, attached to every outgoing call.

use tonic::metadata::MetadataValue;
use tonic::service::Interceptor;
use tonic::{Request, Status};

/// Adds `authorization: Bearer TOKEN` to every request when a token is set.
#[derive(Debug, Clone, Default)]
pub struct BearerToken {
    header: Option<MetadataValue<tonic::metadata::Ascii>>,
}

impl BearerToken {
    /// A token interceptor; `None` sends no header. Fails if the token is not printable
    /// ASCII (it travels in an HTTP/2 header).
    pub fn new(token: Option<&str>) -> Result<Self, InvalidToken> {
        let header = token
            .map(|t| format!("Bearer {t}").parse().map_err(|_| InvalidToken))
            .transpose()?;
        Ok(Self { header })
    }
}

/// A token with characters an HTTP header cannot carry.
#[derive(Debug, Clone, Copy, thiserror::Error)]
#[error("the token must be printable ASCII without spaces at either end")]
pub struct InvalidToken;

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

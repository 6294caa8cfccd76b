//! The `Experiments` gRPC service over the [`Registry`].

use std::pin::Pin;
use std::sync::Arc;

use poms_proto::v1;
use tokio::sync::mpsc;
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};

use super::registry::{Registry, SubmitError, is_terminal};

/// Elites per `ArchivePage`.
const PAGE: usize = 256;

/// Serves experiment submission and monitoring.
#[derive(Debug, Clone)]
pub struct ExperimentsApi {
    registry: Arc<Registry>,
}

impl ExperimentsApi {
    /// The API over `registry`.
    pub fn new(registry: Arc<Registry>) -> Self {
        Self { registry }
    }

    fn entry(&self, reference: &v1::ExperimentRef) -> Result<Arc<super::registry::Entry>, Status> {
        self.registry.get(&reference.experiment_id).ok_or_else(|| {
            Status::not_found(format!("no experiment `{}`", reference.experiment_id))
        })
    }
}

/// Longest status message sent: a parser's error can quote a long line of the spec, and
/// a status travels in an HTTP/2 header.
const MAX_MESSAGE_CHARS: usize = 2000;

/// `message`, cut to [`MAX_MESSAGE_CHARS`] characters.
fn bounded_message(message: &str) -> String {
    match message.char_indices().nth(MAX_MESSAGE_CHARS) {
        Some((end, _)) => format!("{}… (cut)", &message[..end]),
        None => message.to_owned(),
    }
}

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>>;

#[tonic::async_trait]
impl v1::experiments_server::Experiments for ExperimentsApi {
    type WatchStream = BoxStream<v1::Progress>;
    type GetArchiveStream = BoxStream<v1::ArchivePage>;

    async fn submit(
        &self,
        request: Request<v1::SubmitRequest>,
    ) -> Result<Response<v1::SubmitResponse>, Status> {
        let registry = Arc::clone(&self.registry);
        let request = request.into_inner();
        let typed = match request.spec {
            Some(_) if !request.spec_toml.is_empty() => {
                return Err(Status::invalid_argument(
                    "send the spec either as `spec_toml` or as `spec`, not both",
                ));
            }
            Some(wire) => Some(super::spec_wire::spec_from_wire(&wire).map_err(|e| {
                Status::invalid_argument(bounded_message(&format!("invalid spec: {e}")))
            })?),
            None => None,
        };
        let spec_toml = request.spec_toml;
        let entry = tokio::task::spawn_blocking(move || match typed {
            Some(spec) => registry.submit_spec(spec),
            None => registry.submit(&spec_toml),
        })
        .await
        .map_err(|e| Status::internal(e.to_string()))?
        .map_err(|error| {
            let message = bounded_message(&error.to_string());
            match error {
                SubmitError::TooLarge { .. } | SubmitError::Parse(_) | SubmitError::Invalid(_) => {
                    Status::invalid_argument(message)
                }
                SubmitError::TooCostly(_) => Status::resource_exhausted(message),
                SubmitError::Results(_) => Status::internal(message),
            }
        })?;
        Ok(Response::new(v1::SubmitResponse {
            experiment_id: entry.id.clone(),
        }))
    }

    async fn watch(
        &self,
        request: Request<v1::ExperimentRef>,
    ) -> Result<Response<Self::WatchStream>, Status> {
        let mut updates = self.entry(request.get_ref())?.subscribe();
        let (tx, rx) = mpsc::channel(16);
        tokio::spawn(async move {
            loop {
                let progress = updates.borrow_and_update().clone();
                let terminal = is_terminal(progress.state);
                if tx.send(Ok(progress)).await.is_err() || terminal {
                    break;
                }
                if updates.changed().await.is_err() {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn defaults(
        &self,
        request: Request<v1::DefaultsRequest>,
    ) -> Result<Response<v1::ExperimentSpec>, Status> {
        let request = request.into_inner();
        let wire = v1::ExperimentSpec {
            env: request.env,
            algo: request.algo,
            ..Default::default()
        };
        let spec = super::spec_wire::spec_from_wire(&wire)
            .map_err(|e| Status::invalid_argument(bounded_message(&e)))?;
        Ok(Response::new(super::spec_wire::resolved_to_wire(&spec)))
    }

    async fn status(
        &self,
        request: Request<v1::ExperimentRef>,
    ) -> Result<Response<v1::Progress>, Status> {
        Ok(Response::new(self.entry(request.get_ref())?.progress()))
    }

    async fn list(
        &self,
        _: Request<v1::ListRequest>,
    ) -> Result<Response<v1::ListResponse>, Status> {
        Ok(Response::new(v1::ListResponse {
            experiments: self.registry.list().iter().map(|e| e.progress()).collect(),
        }))
    }

    async fn cancel(
        &self,
        request: Request<v1::ExperimentRef>,
    ) -> Result<Response<v1::Progress>, Status> {
        let entry = self.entry(request.get_ref())?;
        entry.cancel();
        Ok(Response::new(entry.progress()))
    }

    async fn get_archive(
        &self,
        request: Request<v1::ExperimentRef>,
    ) -> Result<Response<Self::GetArchiveStream>, Status> {
        let entry = self.entry(request.get_ref())?;
        let archive = entry.archive().ok_or_else(|| {
            Status::unavailable(
                "no archive yet: the first snapshot is taken after the initial population",
            )
        })?;
        let param_count = entry.spec.env.spec().param_count() as u32;
        let (tx, rx) = mpsc::channel(4);
        tokio::spawn(async move {
            let mut cells = archive.filled_cells().to_vec();
            cells.sort_unstable();
            let total = cells.len() as u64;
            for page_cells in cells.chunks(PAGE) {
                let mut page = v1::ArchivePage {
                    param_count,
                    descriptor_len: archive.axes().len() as u32,
                    total,
                    ..Default::default()
                };
                for cell in page_cells {
                    if let Some(elite) = archive.get(*cell) {
                        page.cells.push(*cell as u64);
                        page.descriptors.extend_from_slice(&elite.descriptor);
                        poms_proto::pack_f32(&elite.params, &mut page.params);
                    }
                }
                if tx.send(Ok(page)).await.is_err() {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_messages_are_cut() {
        assert_eq!(bounded_message("short"), "short");
        let long = "é".repeat(10 * MAX_MESSAGE_CHARS);
        let cut = bounded_message(&long);
        assert!(cut.chars().count() < MAX_MESSAGE_CHARS + 10);
        assert!(cut.ends_with("(cut)"));
    }
}

//! The `Experiments` gRPC service over the [`Registry`].

use std::pin::Pin;
use std::sync::Arc;

use poms_proto::v1;
use tokio::sync::mpsc;
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};

use super::registry::{Registry, SubmitError, is_terminal};
use crate::archive::GridArchive;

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
            let pages = archive_pages(&archive, param_count);
            for page in pages {
                if tx.send(Ok(page)).await.is_err() {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }
}

/// The archive as `GetArchive` pages: ascending cells, at most [`PAGE`] elites each, every
/// page carrying the total. An empty archive is one page with no elites, so a client
/// always learns the total and the row sizes.
fn archive_pages(archive: &GridArchive, param_count: u32) -> Vec<v1::ArchivePage> {
    let mut cells = archive.filled_cells().to_vec();
    cells.sort_unstable();
    let total = cells.len() as u64;
    let empty_page = || v1::ArchivePage {
        param_count,
        descriptor_len: archive.axes().len() as u32,
        total,
        ..Default::default()
    };
    if cells.is_empty() {
        return vec![empty_page()];
    }
    cells
        .chunks(PAGE)
        .map(|page_cells| {
            let mut page = empty_page();
            for cell in page_cells {
                if let Some(elite) = archive.get(*cell) {
                    page.cells.push(*cell as u64);
                    page.descriptors.extend_from_slice(&elite.descriptor);
                    poms_proto::pack_f32(&elite.params, &mut page.params);
                }
            }
            page
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::archive::testing::{LINE, offer_at};
    use crate::rng::{Stream as RngStream, stream};

    #[test]
    fn an_empty_archive_is_one_page_with_its_total() {
        let pages = archive_pages(&GridArchive::new(&LINE), 3);
        assert_eq!(pages.len(), 1);
        assert_eq!(
            (
                pages[0].total,
                pages[0].param_count,
                pages[0].descriptor_len
            ),
            (0, 3, 1)
        );
        assert!(pages[0].cells.is_empty() && pages[0].params.is_empty());
    }

    #[test]
    fn pages_hold_ascending_cells_and_every_elite_once() {
        let mut archive = GridArchive::new(&LINE);
        let mut rng = stream(1, RngStream::Archive);
        for cell in [99, 3, 50, 0] {
            offer_at(&mut archive, cell, &[cell as f32, 1.0], &mut rng);
        }
        let pages = archive_pages(&archive, 2);
        assert_eq!(pages.len(), 1);
        assert_eq!(pages[0].cells, vec![0, 3, 50, 99]);
        assert_eq!(pages[0].total, 4);
        assert_eq!(pages[0].params.len(), 4 * 2 * 4);
        assert_eq!(&pages[0].params[8..12], &3.0f32.to_le_bytes());
    }

    #[test]
    fn long_messages_are_cut() {
        assert_eq!(bounded_message("short"), "short");
        let long = "é".repeat(10 * MAX_MESSAGE_CHARS);
        let cut = bounded_message(&long);
        assert!(cut.chars().count() < MAX_MESSAGE_CHARS + 10);
        assert!(cut.ends_with("(cut)"));
    }
}

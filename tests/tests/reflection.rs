//! Server reflection answers both protocol versions: `grpc.reflection.v1` (grpcurl) and
//! `v1alpha` (grpcio's reflection client and the tools built on it), without the token,
//! listing the poms.v1 services.

use poms_tests::{Server, WAIT, temp_dir};
use tokio::time::timeout;
use tonic_reflection::pb::{v1, v1alpha};

async fn channel(url: &str) -> tonic::transport::Channel {
    timeout(
        WAIT,
        tonic::transport::Endpoint::from_shared(url.to_owned())
            .expect("url")
            .connect(),
    )
    .await
    .expect("connect in time")
    .expect("connect")
}

const TOKEN: &str = "reflection-test-token-0123456789abcdef";

async fn services_v1(url: &str) -> Vec<String> {
    let mut client = v1::server_reflection_client::ServerReflectionClient::new(channel(url).await);
    let request = v1::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(v1::server_reflection_request::MessageRequest::ListServices(
            String::new(),
        )),
    };
    let mut answers = timeout(
        WAIT,
        client.server_reflection_info(tokio_stream::iter([request])),
    )
    .await
    .expect("answered in time")
    .expect("v1 answers")
    .into_inner();
    match timeout(WAIT, answers.message())
        .await
        .expect("in time")
        .expect("a message")
    {
        Some(v1::ServerReflectionResponse {
            message_response:
                Some(v1::server_reflection_response::MessageResponse::ListServicesResponse(list)),
            ..
        }) => list.service.into_iter().map(|s| s.name).collect(),
        other => panic!("not a service list: {other:?}"),
    }
}

async fn services_v1alpha(url: &str) -> Vec<String> {
    let mut client =
        v1alpha::server_reflection_client::ServerReflectionClient::new(channel(url).await);
    let request = v1alpha::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(
            v1alpha::server_reflection_request::MessageRequest::ListServices(String::new()),
        ),
    };
    let mut answers = timeout(
        WAIT,
        client.server_reflection_info(tokio_stream::iter([request])),
    )
    .await
    .expect("answered in time")
    .expect("v1alpha answers")
    .into_inner();
    match timeout(WAIT, answers.message())
        .await
        .expect("in time")
        .expect("a message")
    {
        Some(v1alpha::ServerReflectionResponse {
            message_response:
                Some(v1alpha::server_reflection_response::MessageResponse::ListServicesResponse(list)),
            ..
        }) => list.service.into_iter().map(|s| s.name).collect(),
        other => panic!("not a service list: {other:?}"),
    }
}

#[test]
fn reflection_answers_v1_and_v1alpha_without_the_token() {
    let dir = temp_dir("reflection");
    let server = Server::start(&dir, "127.0.0.1:0", &["--token", TOKEN]);
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    for services in [
        runtime.block_on(services_v1(&server.url)),
        runtime.block_on(services_v1alpha(&server.url)),
    ] {
        for expected in [
            "poms.v1.Experiments",
            "poms.v1.Workers",
            "grpc.health.v1.Health",
        ] {
            assert!(
                services.iter().any(|s| s == expected),
                "{expected} not in {services:?}"
            );
        }
    }
}

//! A hostile worker (a raw gRPC client with the right token) beside an honest
//! `poms-worker`: it claims billions of threads, asks for unbounded credit, answers with
//! the wrong number of evaluations and descriptors of the wrong length, sends results for
//! batches it never held, a second hello, the wrong version, a credit before its hello,
//! and bytes that are not protobuf. It holds at most the credit cap, is disconnected after
//! three bad results in a row, every refusal is logged naming it, and the experiment ends
//! byte-identical to the embedded run.

use bytes::{Buf, BufMut};
use poms_proto::auth::BearerToken;
use poms_proto::v1::workers_client::WorkersClient;
use poms_proto::v1::{self, master_message, worker_message};
use poms_tests::{Server, WAIT, assert_same_results, embedded_reference, submit, temp_dir, watch};
use prost::Message;
use tokio::sync::mpsc;
use tokio::time::timeout;
use tokio_stream::wrappers::ReceiverStream;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::transport::{Channel, Endpoint};

const TOKEN: &str = "hostile-worker-test-token-0123456789";
/// A batch id no master hands out in a test's lifetime.
const STRANGER: u64 = 1 << 60;

fn kind(kind: worker_message::Kind) -> v1::WorkerMessage {
    v1::WorkerMessage { kind: Some(kind) }
}

fn hello(name: &str, threads: u32, version: &str) -> v1::WorkerMessage {
    // Honest golden rollouts: this worker passes the join checks, then misbehaves.
    kind(worker_message::Kind::Hello(poms_proto::wire::hello(
        name,
        threads,
        version,
        &poms_envs::golden::golden_rollouts(),
    )))
}

fn credit(batches: u32) -> v1::WorkerMessage {
    kind(worker_message::Kind::Credit(v1::Credit { batches }))
}

fn result(batch: &v1::EvaluationBatch, evaluations: usize, axes: usize) -> v1::WorkerMessage {
    kind(worker_message::Kind::Result(v1::EvaluationResult {
        batch_id: batch.batch_id,
        experiment_id: batch.experiment_id.clone(),
        evaluations: (0..evaluations)
            .map(|_| v1::Evaluation {
                status: v1::EvaluationStatus::Ok as i32,
                steps: 1,
                descriptor: vec![0.5; axes],
            })
            .collect(),
        credit: 0,
    }))
}

async fn channel(url: &str) -> Channel {
    timeout(
        WAIT,
        Endpoint::from_shared(url.to_owned())
            .expect("url")
            .connect(),
    )
    .await
    .expect("connect in time")
    .expect("connect")
}

async fn client(
    url: &str,
) -> WorkersClient<tonic::service::interceptor::InterceptedService<Channel, BearerToken>> {
    let token = BearerToken::new(Some(TOKEN)).expect("a valid token");
    WorkersClient::with_interceptor(channel(url).await, token)
}

/// Opens a stream that first sends `first`; returns the sender (for more) and the
/// master's answer.
async fn join(
    url: &str,
    first: Vec<v1::WorkerMessage>,
) -> (
    mpsc::Sender<v1::WorkerMessage>,
    Result<tonic::Streaming<v1::MasterMessage>, tonic::Status>,
) {
    let (tx, rx) = mpsc::channel(64);
    for message in first {
        tx.send(message).await.expect("queued");
    }
    let mut client = client(url).await;
    let answer = timeout(WAIT, client.join(ReceiverStream::new(rx)))
        .await
        .expect("answered in time")
        .map(tonic::Response::into_inner);
    (tx, answer)
}

/// Reads the stream to its end (bounded by [`WAIT`]): the batches it carried and whether
/// it ended with an error status.
async fn drain(
    stream: &mut tonic::Streaming<v1::MasterMessage>,
) -> (Vec<v1::EvaluationBatch>, bool) {
    let mut batches = Vec::new();
    loop {
        match timeout(WAIT, stream.message())
            .await
            .expect("the master ends the stream in time")
        {
            Ok(Some(v1::MasterMessage {
                kind: Some(master_message::Kind::Batch(b)),
            })) => batches.push(b),
            Ok(Some(_)) => {}
            Ok(None) => return (batches, false),
            Err(_) => return (batches, true),
        }
    }
}

/// Bytes as they are: lets the test put anything on the wire as a gRPC message.
#[derive(Debug, Clone, Copy, Default)]
struct Raw;

impl Encoder for Raw {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(&mut self, item: Vec<u8>, dst: &mut EncodeBuf<'_>) -> Result<(), tonic::Status> {
        dst.put_slice(&item);
        Ok(())
    }
}

impl Decoder for Raw {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, tonic::Status> {
        let bytes = src.copy_to_bytes(src.remaining());
        Ok(Some(bytes.to_vec()))
    }
}

impl Codec for Raw {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = Raw;
    type Decoder = Raw;
    fn encoder(&mut self) -> Raw {
        Raw
    }
    fn decoder(&mut self) -> Raw {
        Raw
    }
}

/// A valid hello, then bytes that are no `WorkerMessage`: the master drops the stream
/// with an error and serves on.
async fn garbage_on_the_wire(url: &str) {
    let mut grpc = tonic::client::Grpc::new(channel(url).await);
    timeout(WAIT, grpc.ready())
        .await
        .expect("ready in time")
        .expect("ready");
    let messages = vec![
        hello("hostile-garbage", 1, env!("CARGO_PKG_VERSION")).encode_to_vec(),
        vec![0xff; 64],
    ];
    let mut request = tonic::Request::new(tokio_stream::iter(messages));
    request.metadata_mut().insert(
        "authorization",
        format!("Bearer {TOKEN}").parse().expect("ascii"),
    );
    let path = tonic::codegen::http::uri::PathAndQuery::from_static("/poms.v1.Workers/Join");
    let answer = timeout(WAIT, grpc.streaming(request, path, Raw))
        .await
        .expect("answered in time");
    if let Ok(response) = answer {
        let mut stream = response.into_inner();
        while let Ok(Some(_)) = timeout(WAIT, stream.message())
            .await
            .expect("ended in time")
        {}
    }
}

/// `text` without ANSI colour sequences (the log is coloured when stderr is a file, too).
fn without_colours(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            // ESC [ parameters letter
            for c in chars.by_ref() {
                if c.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

#[test]
fn a_hostile_worker_neither_stops_nor_changes_an_experiment() {
    let dir = temp_dir("hostile-worker");
    let embedded = embedded_reference(&dir, "1200", "5");
    let run_dir = dir.join("served");
    std::fs::create_dir_all(&run_dir).expect("dir");
    let server = Server::start(&run_dir, "127.0.0.1:0", &["--token", TOKEN]);
    let url = server.url.clone();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let version = env!("CARGO_PKG_VERSION");

    // Protocol violations that need no batches, before any experiment exists.
    runtime.block_on(async {
        let (_, answer) = join(&url, vec![credit(5)]).await;
        let status = answer.expect_err("a credit before the hello is refused");
        assert_eq!(status.code(), tonic::Code::InvalidArgument, "{status}");

        let (_, answer) = join(&url, vec![hello("hostile-old", 1, "0.0.1")]).await;
        let status = answer.expect_err("another version is refused");
        assert_eq!(status.code(), tonic::Code::FailedPrecondition, "{status}");

        let (_tx, answer) = join(
            &url,
            vec![
                hello("hostile-twice", 1, version),
                hello("hostile-twice", 1, version),
            ],
        )
        .await;
        let (batches, _) = drain(&mut answer.expect("joined")).await;
        assert!(batches.is_empty());

        garbage_on_the_wire(&url).await;
    });

    // The hostile worker of the experiment: billions of threads, unbounded credit.
    let (hostile_tx, mut hostile) = runtime.block_on(async {
        let (tx, answer) = join(
            &url,
            vec![hello("hostile", u32::MAX, version), credit(u32::MAX)],
        )
        .await;
        let mut stream = answer.expect("joined");
        match timeout(WAIT, stream.message())
            .await
            .expect("welcome in time")
        {
            Ok(Some(v1::MasterMessage {
                kind: Some(master_message::Kind::Welcome(_)),
            })) => {}
            other => panic!("no welcome: {other:?}"),
        }
        // Asking again while holding nothing buys no more than the cap either.
        tx.send(credit(u32::MAX)).await.expect("sent");
        (tx, stream)
    });
    let mut honest = server.worker(&run_dir, "honest", &["--token", TOKEN]);
    honest.wait_for_line("connected to");

    let id = submit(&url, "1200", "5", &["--token", TOKEN]);

    let cap = poms_proto::MAX_WORKER_CREDIT as usize;
    runtime.block_on(async {
        let mut held = Vec::new();
        while held.len() < 2 {
            match timeout(WAIT, hostile.message())
                .await
                .expect("batches in time")
            {
                Ok(Some(v1::MasterMessage {
                    kind: Some(master_message::Kind::Batch(b)),
                })) => held.push(b),
                Ok(Some(_)) => {}
                other => panic!("the hostile worker lost its stream early: {other:?}"),
            }
        }
        let axes = poms_envs::EnvKind::Striker2d.spec().grid.len();
        // One evaluation too many, then descriptors one axis short, then a stranger's id:
        // three bad results in a row.
        hostile_tx
            .send(result(&held[0], held[0].count as usize + 1, axes))
            .await
            .expect("sent");
        hostile_tx
            .send(result(&held[1], held[1].count as usize, axes - 1))
            .await
            .expect("sent");
        let stranger = v1::EvaluationBatch {
            batch_id: STRANGER,
            ..held[0].clone()
        };
        hostile_tx
            .send(result(&stranger, stranger.count as usize, axes))
            .await
            .expect("sent");
        let (more, _) = drain(&mut hostile).await;
        assert!(
            held.len() + more.len() <= cap,
            "the hostile worker held {} batches, more than the cap of {cap}",
            held.len() + more.len()
        );
    });

    let (done, last) = watch(&url, &id, &["--token", TOKEN]);
    assert!(done, "{last}");
    assert!(last.contains("1200/1200 evals"), "{last}");
    assert_same_results(&embedded, &server.results.join(&id));
    let (clean, lines) = honest.terminate();
    assert!(clean, "honest worker exit: {lines:?}");
    drop(hostile_tx);

    let log =
        without_colours(&std::fs::read_to_string(run_dir.join("master.log")).expect("master log"));
    for needle in [
        "credit capped",
        "malformed result rejected",
        "evaluations for a batch of",
        "descriptor has",
        "result for a batch this worker does not hold",
        &format!("batch={STRANGER}"),
        "worker=hostile",
        "worker disconnected: 3 bad results in a row",
        "a second hello",
        "failed to decode",
    ] {
        assert!(
            log.contains(needle),
            "the master log lacks `{needle}`:\n{log}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

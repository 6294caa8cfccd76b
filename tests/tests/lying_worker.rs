//! A lying worker beside honest ones: a raw gRPC client with the right token and honest
//! golden rollouts, which answers its first two batches truthfully and then returns
//! well-formed but made-up descriptors. With `--verify-share 0.1` some of its lies are
//! used before one is checked; it is caught, disconnected and refused when it comes back,
//! the experiment goes back to a checkpoint before its first unchecked answer, and the
//! finished folder is byte-identical to the embedded run.

use poms_proto::auth::BearerToken;
use poms_proto::v1::workers_client::WorkersClient;
use poms_proto::v1::{self, master_message, worker_message};
use poms_tests::{
    Server, WAIT, assert_same_results, embedded_reference, master_output, submit, temp_dir, watch,
};
use tokio::sync::mpsc;
use tokio::time::timeout;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::Endpoint;

const TOKEN: &str = "lying-worker-test-token-0123456789";
/// Most batches the liar answers before the test gives up on it being caught.
const MAX_BATCHES: usize = 100_000;

fn kind(kind: worker_message::Kind) -> v1::WorkerMessage {
    v1::WorkerMessage { kind: Some(kind) }
}

fn hello(name: &str) -> v1::WorkerMessage {
    kind(worker_message::Kind::Hello(poms_proto::wire::hello(
        name,
        1,
        env!("CARGO_PKG_VERSION"),
        &poms_envs::golden::golden_rollouts(),
    )))
}

/// The batch's real rollouts, or (when `lie`) the same with every descriptor's second
/// value moved by 0.05: still in range, so the policies land in other cells.
fn answer(batch: &v1::EvaluationBatch, lie: bool) -> v1::WorkerMessage {
    let env = poms_proto::wire::env_from_wire(batch.env)
        .expect("a known env")
        .spec();
    let flat = poms_proto::unpack_f32(&batch.params, (batch.count * batch.param_count) as usize)
        .expect("parameters");
    let evaluations = flat
        .chunks(batch.param_count as usize)
        .map(|params| {
            let mut evaluation = poms_proto::wire::evaluation_to_wire(&poms_envs::rollout(
                &env,
                params,
                batch.task_seed,
            ));
            if lie && let Some(value) = evaluation.descriptor.get_mut(1) {
                *value += 0.05;
            }
            evaluation
        })
        .collect();
    kind(worker_message::Kind::Result(v1::EvaluationResult {
        batch_id: batch.batch_id,
        experiment_id: batch.experiment_id.clone(),
        evaluations,
        credit: 0,
    }))
}

async fn join(
    url: &str,
    name: &str,
) -> (
    mpsc::Sender<v1::WorkerMessage>,
    Result<tonic::Streaming<v1::MasterMessage>, tonic::Status>,
) {
    let (tx, rx) = mpsc::channel(64);
    tx.send(hello(name)).await.expect("queued");
    tx.send(kind(worker_message::Kind::Credit(v1::Credit {
        batches: 2,
    })))
    .await
    .expect("queued");
    let channel = timeout(
        WAIT,
        Endpoint::from_shared(url.to_owned())
            .expect("url")
            .connect(),
    )
    .await
    .expect("connect in time")
    .expect("connect");
    let token = BearerToken::new(Some(TOKEN)).expect("a valid token");
    let mut client = WorkersClient::with_interceptor(channel, token);
    let answer = timeout(WAIT, client.join(ReceiverStream::new(rx)))
        .await
        .expect("answered in time")
        .map(tonic::Response::into_inner);
    (tx, answer)
}

/// Answers batches (two honestly, then lies) until the master ends the stream; returns
/// how many it answered and how many of them were lies.
async fn lie_until_caught(url: String) -> (usize, usize) {
    let (tx, joined) = join(&url, "liar").await;
    let mut stream = joined.expect("the liar passes the join checks");
    let (mut answered, mut lies) = (0, 0);
    while answered < MAX_BATCHES {
        match timeout(WAIT, stream.message()).await {
            Ok(Ok(Some(v1::MasterMessage {
                kind: Some(master_message::Kind::Batch(batch)),
            }))) => {
                let lie = answered >= 2;
                if tx.send(answer(&batch, lie)).await.is_err() {
                    break;
                }
                let credit = kind(worker_message::Kind::Credit(v1::Credit { batches: 1 }));
                if tx.send(credit).await.is_err() {
                    break;
                }
                answered += 1;
                lies += usize::from(lie);
            }
            Ok(Ok(Some(_))) => {}
            // The master ended the stream (caught), or nothing came for WAIT.
            _ => break,
        }
    }
    (answered, lies)
}

#[test]
fn a_lying_worker_is_caught_and_the_results_are_the_embedded_run_s() {
    let dir = temp_dir("lying-worker");
    let embedded = embedded_reference(&dir, "8000", "3");
    let run_dir = dir.join("served");
    std::fs::create_dir_all(&run_dir).expect("dir");
    let server = Server::start(
        &run_dir,
        "127.0.0.1:0",
        &["--token", TOKEN, "--verify-share", "0.1"],
    );
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let liar = runtime.spawn(lie_until_caught(server.url.clone()));
    let mut honest: Vec<_> = ["h0", "h1"]
        .iter()
        .map(|name| server.worker(&run_dir, name, &["--token", TOKEN]))
        .collect();
    for worker in &mut honest {
        worker.wait_for_line("connected to");
    }

    let id = submit(&server.url, "8000", "3", &["--token", TOKEN]);
    let (done, last) = watch(&server.url, &id, &["--token", TOKEN]);
    assert!(done, "{last}");
    assert!(last.contains("8000/8000 evals"), "{last}");
    let (answered, lies) = runtime
        .block_on(async { timeout(WAIT, liar).await })
        .expect("the liar's task ends")
        .expect("the liar's task did not panic");
    assert!(
        lies > 0,
        "the liar answered {answered} batches and never lied"
    );
    assert_same_results(&embedded, &server.results.join(&id));
    assert!(
        !server.results.join(&id).join("checkpoint-history").exists(),
        "the checkpoint history is removed at the end"
    );

    // It is refused when it comes back under its name.
    let status = runtime
        .block_on(join(&server.url, "liar"))
        .1
        .expect_err("refused at join");
    assert_eq!(status.code(), tonic::Code::FailedPrecondition, "{status}");
    assert!(
        status
            .message()
            .contains("refused for the rest of this master's life"),
        "{status}"
    );

    // `status` says what verification cost and, if lies were used, the rollback.
    let output = master_output(&["status", "--master", &server.url, "--token", TOKEN, &id]);
    let line = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(line.contains("verified with"), "{line}");
    if !line.contains(" 0 rollbacks") {
        assert!(
            line.contains("note: worker liar was found returning wrong results"),
            "{line}"
        );
    }
    let log = std::fs::read_to_string(run_dir.join("master.log")).expect("master log");
    assert!(log.contains("worker condemned"), "{log}");
    for worker in honest {
        let (clean, lines) = worker.terminate();
        assert!(clean, "honest worker exit: {lines:?}");
    }
}

//! Dispatch capacity: evaluations per second the master's dispatcher and gRPC layer
//! sustain when workers answer instantly (a bench-only no-op worker, not a user feature).
//!
//! Run: `cargo bench -p poms-master --bench dispatch [-- WORKERS]` (default 4 workers).
//! A real server listens on 127.0.0.1:0; WORKERS in-process clients speak the real
//! protocol (hello, credit, results) but return canned descriptors without simulating.
//! The evaluator side submits 2D-Striker-sized batches of 200 policies through the same
//! `RemotePool` an experiment uses, for 5 s (a smoke run, under `cargo test`: 20 batches;
//! see `common/mode.rs`).

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use poms_envs::EnvKind;
use poms_master::evaluator::Evaluator;
use poms_master::service::dispatcher::Dispatcher;
use poms_master::service::remote_pool::RemotePool;
use poms_master::service::{ServeConfig, serve_with_dispatcher};
use poms_proto::v1::workers_client::WorkersClient;
use poms_proto::v1::{self, master_message, worker_message};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

fn message(kind: worker_message::Kind) -> v1::WorkerMessage {
    v1::WorkerMessage { kind: Some(kind) }
}

async fn noop_worker(url: String, name: String) {
    let Ok(mut client) = WorkersClient::connect(url).await else {
        eprintln!("{name}: cannot connect");
        return;
    };
    let (tx, rx) = mpsc::channel(1024);
    let _ = tx
        .send(message(worker_message::Kind::Hello(
            poms_proto::wire::hello(
                &name,
                1,
                env!("CARGO_PKG_VERSION"),
                // The master checks these at join; a no-op worker reports the true ones.
                &poms_envs::golden::golden_rollouts(),
            ),
        )))
        .await;
    let _ = tx
        .send(message(worker_message::Kind::Credit(v1::Credit {
            batches: 4,
        })))
        .await;
    let Ok(response) = client.join(ReceiverStream::new(rx)).await else {
        return;
    };
    let mut inbound = response.into_inner();
    // As poms-worker: the next credit inside each result when the master takes it.
    let mut credit_in_results = false;
    while let Ok(Some(m)) = inbound.message().await {
        if let Some(master_message::Kind::Welcome(welcome)) = &m.kind {
            credit_in_results = welcome.credit_in_results;
        }
        if let Some(master_message::Kind::Batch(batch)) = m.kind {
            let evaluations = (0..batch.count)
                .map(|i| v1::Evaluation {
                    status: v1::EvaluationStatus::Ok as i32,
                    steps: 1,
                    descriptor: vec![(i % 17) as f32, 0.0, 0.5],
                })
                .collect();
            let result = v1::EvaluationResult {
                batch_id: batch.batch_id,
                experiment_id: batch.experiment_id,
                evaluations,
                credit: u32::from(credit_in_results),
            };
            if tx
                .send(message(worker_message::Kind::Result(result)))
                .await
                .is_err()
                || (!credit_in_results
                    && tx
                        .send(message(worker_message::Kind::Credit(v1::Credit {
                            batches: 1,
                        })))
                        .await
                        .is_err())
            {
                break;
            }
        }
    }
}

#[path = "common/mode.rs"]
mod mode;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mode = mode::Mode::detect();
    let workers: usize = match mode::positional_args().first() {
        None => 4,
        Some(a) => match a.parse() {
            Ok(n) if n > 0 => n,
            _ => return Err(format!("WORKERS is a whole number above 0, not `{a}`").into()),
        },
    };
    let (min_time, min_batches) = mode.pick((Duration::from_secs(5), 1), (Duration::ZERO, 20));
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let dispatcher = Arc::new(Dispatcher::new());
    let listener = runtime.block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))?;
    let url = format!("http://{}", listener.local_addr()?);
    let config = ServeConfig::new(std::env::temp_dir().join("poms-dispatch-bench"));
    runtime.spawn(serve_with_dispatcher(
        config,
        Arc::clone(&dispatcher),
        listener,
        std::future::pending(),
    ));
    for i in 0..workers {
        runtime.spawn(noop_worker(url.clone(), format!("noop{i}")));
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    while dispatcher.worker_count() < workers {
        assert!(Instant::now() < deadline, "workers did not connect");
        std::thread::sleep(Duration::from_millis(10));
    }

    let env = EnvKind::Striker2d.spec();
    let batch: Vec<Vec<f32>> = (0..200)
        .map(|i| vec![i as f32 * 1e-3; env.param_count()])
        .collect();
    let mut pool = RemotePool::new(
        Arc::clone(&dispatcher),
        "bench".into(),
        Arc::new(AtomicBool::new(false)),
        256,
        Arc::new(std::sync::atomic::AtomicU64::new(0)),
    );
    pool.evaluate(&env, 0, &batch)?; // warm-up
    let started = Instant::now();
    let (mut evaluations, mut batches) = (0usize, 0usize);
    while started.elapsed() < min_time || batches < min_batches {
        let answered = pool.evaluate(&env, 0, &batch)?.len();
        assert_eq!(
            answered,
            batch.len(),
            "every policy of a batch is answered once"
        );
        evaluations += answered;
        batches += 1;
    }
    let seconds = started.elapsed().as_secs_f64();
    println!("| no-op workers | batch | evaluations/s | params MB/s |");
    println!("|---:|---:|---:|---:|");
    println!(
        "| {workers} | 200 | {:.0} | {:.0} |",
        evaluations as f64 / seconds,
        evaluations as f64 * env.param_count() as f64 * 4.0 / seconds / 1e6
    );
    Ok(())
}

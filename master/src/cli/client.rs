//! Client subcommands: talk to a running `poms-master serve`.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use poms_master::manifold::train::EpochProgress;
use poms_proto::auth::{self, BearerToken};
use poms_proto::v1;
use poms_proto::v1::experiments_client::ExperimentsClient;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};

use super::spec_args::SpecArgs;

/// How to reach the master.
#[derive(Debug, Clone, Args)]
pub struct Connection {
    /// The master's URL (https:// when it serves TLS).
    #[arg(long, env = "POMS_MASTER", default_value = "http://127.0.0.1:50051")]
    master: String,
    /// Shared bearer token.
    #[arg(long, env = "POMS_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// PEM CA certificate to trust for a TLS master.
    #[arg(long, env = "POMS_TLS_CA")]
    tls_ca: Option<PathBuf>,
}

type Client = ExperimentsClient<InterceptedService<Channel, BearerToken>>;

/// A channel to the master at `master`, trusting the PEM CA `tls_ca` for TLS if given.
pub async fn connect(master: &str, tls_ca: Option<&std::path::Path>) -> anyhow::Result<Channel> {
    let mut endpoint = Endpoint::from_shared(master.to_owned())
        .with_context(|| format!("bad --master URL `{master}`"))?
        .connect_timeout(Duration::from_secs(10));
    if let Some(ca) = tls_ca {
        let pem = std::fs::read(ca).with_context(|| format!("reading {}", ca.display()))?;
        endpoint = endpoint
            .tls_config(ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem)))?;
    }
    endpoint
        .connect()
        .await
        .with_context(|| format!("cannot reach the master at {master}"))
}

impl Connection {
    /// A connection to `master`.
    pub fn new(master: String, token: Option<String>, tls_ca: Option<PathBuf>) -> Self {
        Self {
            master,
            token,
            tls_ca,
        }
    }

    async fn client(&self) -> anyhow::Result<Client> {
        let token = BearerToken::new(self.token.as_deref())?;
        if self.token.is_some() && auth::token_in_clear_to(&self.master) {
            auth::warn_token_in_clear(&format!("to {}", self.master));
        }
        let channel = connect(&self.master, self.tls_ca.as_deref()).await?;
        Ok(
            ExperimentsClient::with_interceptor(channel, token)
                .max_decoding_message_size(256 << 20),
        )
    }
}

/// Flags of `submit`.
#[derive(Debug, Args)]
pub struct SubmitArgs {
    #[command(flatten)]
    connection: Connection,
    #[command(flatten)]
    spec: SpecArgs,
    /// Send this spec TOML file as is instead of the spec flags (the master validates it).
    #[arg(long)]
    spec_file: Option<PathBuf>,
    /// Keep watching the experiment until it ends.
    #[arg(long)]
    watch: bool,
}

/// Flags of the subcommands that name one experiment.
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    #[command(flatten)]
    connection: Connection,
    /// The experiment id printed by `submit`.
    experiment_id: String,
}

/// Flags of `list`.
#[derive(Debug, Args)]
pub struct ListArgs {
    #[command(flatten)]
    connection: Connection,
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")
}

fn status_error(status: tonic::Status) -> anyhow::Error {
    anyhow::anyhow!("{}: {}", status.code(), status.message())
}

fn state_name(state: i32) -> &'static str {
    match v1::ExperimentState::try_from(state) {
        Ok(v1::ExperimentState::Running) => "running",
        Ok(v1::ExperimentState::Done) => "done",
        Ok(v1::ExperimentState::Failed) => "failed",
        Ok(v1::ExperimentState::Cancelled) => "cancelled",
        _ => "unknown",
    }
}

fn print_progress(p: &v1::Progress) {
    let share = p
        .parameter_space_share
        .map(|s| format!(" · parameter-space share {s:.2}"))
        .unwrap_or_default();
    let refit = p
        .refit
        .as_ref()
        .map(|r| {
            let epoch = EpochProgress {
                epoch: r.epoch,
                max_epochs: r.max_epochs,
                test_loss: r.test_loss,
                held_out: r.held_out,
            };
            format!(" · {epoch}")
        })
        .unwrap_or_default();
    let error = if p.error.is_empty() {
        String::new()
    } else {
        format!(" · error: {}", p.error)
    };
    let checked = if p.verification_evaluations > 0 || p.rollbacks > 0 {
        format!(
            " · verified with {} extra evals, {} rollbacks",
            p.verification_evaluations, p.rollbacks
        )
    } else {
        String::new()
    };
    let notes: String = p.notes.iter().map(|n| format!(" · note: {n}")).collect();
    println!(
        "{} {} {} {} · {}/{} evals · coverage {:.2}% ({} cells) · loop {}{share}{refit}{checked}{error}{notes}",
        p.experiment_id,
        state_name(p.state),
        p.env,
        p.algo,
        p.evaluations,
        p.budget,
        100.0 * p.coverage,
        p.filled,
        p.r#loop,
    );
}

async fn watch_until_done(client: &mut Client, experiment_id: String) -> anyhow::Result<()> {
    wait_done(client, experiment_id, true).await.map(drop)
}

/// Follows an experiment to its end (printing every update if `verbose`); its last
/// progress, or an error unless it ended `done`.
async fn wait_done(
    client: &mut Client,
    experiment_id: String,
    verbose: bool,
) -> anyhow::Result<v1::Progress> {
    let mut stream = client
        .watch(v1::ExperimentRef { experiment_id })
        .await
        .map_err(status_error)?
        .into_inner();
    let mut last = None;
    while let Some(progress) = stream.message().await.map_err(status_error)? {
        if verbose {
            print_progress(&progress);
        }
        last = Some(progress);
    }
    match last {
        Some(p) if p.state == v1::ExperimentState::Done as i32 => Ok(p),
        Some(p) => bail!(
            "experiment {} ended {}",
            p.experiment_id,
            state_name(p.state)
        ),
        None => bail!("the master closed the watch without any progress"),
    }
}

/// Submits one spec; the experiment's id.
async fn submit_spec(client: &mut Client, spec_toml: String) -> anyhow::Result<String> {
    Ok(client
        .submit(v1::SubmitRequest {
            spec_toml,
            spec: None,
        })
        .await
        .map_err(status_error)?
        .into_inner()
        .experiment_id)
}

/// What [`sweep_on_master`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RemoteTally {
    /// Runs submitted now.
    pub submitted: usize,
    /// Runs the master had already finished (same spec), left as they are.
    pub skipped: usize,
    /// Runs the master was already running (same spec), waited for.
    pub joined: usize,
}

/// Runs every spec of a sweep on a serving master: all are submitted at once (the master
/// runs them side by side on its workers), then each is followed to its end. A spec the
/// master already ran to the end, or is running, is not submitted again.
pub fn sweep_on_master(
    connection: &Connection,
    specs: &[poms_master::config::ExperimentSpec],
) -> anyhow::Result<RemoteTally> {
    runtime()?.block_on(async {
        let mut client = connection.client().await?;
        let known = client
            .list(v1::ListRequest {})
            .await
            .map_err(status_error)?
            .into_inner()
            .experiments;
        let mut tally = RemoteTally::default();
        let mut waiting = Vec::new();
        for spec in specs {
            let spec_toml = toml::to_string(spec)?;
            let label = format!("{}-{}-seed{}", spec.env, spec.algo, spec.seed);
            let same = known.iter().find(|p| {
                p.spec_toml == spec_toml
                    && (p.state == v1::ExperimentState::Done as i32
                        || p.state == v1::ExperimentState::Running as i32)
            });
            match same {
                Some(p) if p.state == v1::ExperimentState::Done as i32 => {
                    println!(
                        "{label}: done on the master as {}, skipped",
                        p.experiment_id
                    );
                    tally.skipped += 1;
                }
                Some(p) => {
                    println!(
                        "{label}: already running on the master as {}",
                        p.experiment_id
                    );
                    waiting.push(p.experiment_id.clone());
                    tally.joined += 1;
                }
                None => {
                    let id = submit_spec(&mut client, spec_toml).await?;
                    println!("{label}: submitted as {id}");
                    waiting.push(id);
                    tally.submitted += 1;
                }
            }
        }
        for id in waiting {
            let last = wait_done(&mut client, id, false).await?;
            println!(
                "{}: done, coverage {:.2}%, results in the master's --results folder under that id",
                last.experiment_id,
                100.0 * last.coverage,
            );
        }
        Ok(tally)
    })
}

pub fn submit(args: SubmitArgs) -> anyhow::Result<()> {
    let spec_toml = match &args.spec_file {
        Some(path) => {
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?
        }
        None => {
            let spec = args.spec.spec()?;
            spec.validate()?;
            toml::to_string(&spec)?
        }
    };
    runtime()?.block_on(async {
        let mut client = args.connection.client().await?;
        let id = submit_spec(&mut client, spec_toml).await?;
        println!("{id}");
        if args.watch {
            watch_until_done(&mut client, id).await?;
        }
        Ok(())
    })
}

pub fn watch(args: ExperimentArgs) -> anyhow::Result<()> {
    runtime()?.block_on(async {
        let mut client = args.connection.client().await?;
        watch_until_done(&mut client, args.experiment_id).await
    })
}

pub fn status(args: ExperimentArgs) -> anyhow::Result<()> {
    print_one(args, false)
}

pub fn cancel(args: ExperimentArgs) -> anyhow::Result<()> {
    print_one(args, true)
}

/// `status` and `cancel`: one call naming an experiment, its progress printed.
fn print_one(args: ExperimentArgs, cancel: bool) -> anyhow::Result<()> {
    runtime()?.block_on(async {
        let mut client = args.connection.client().await?;
        let reference = v1::ExperimentRef {
            experiment_id: args.experiment_id,
        };
        let response = if cancel {
            client.cancel(reference).await
        } else {
            client.status(reference).await
        };
        let progress = response.map_err(status_error)?.into_inner();
        print_progress(&progress);
        if cancel && poms_master::service::registry::is_terminal(progress.state) {
            // Cancelling an ended experiment is not an error (a script may cancel a list
            // of them), but it did nothing, and the user should know.
            eprintln!(
                "{} had already ended: nothing to cancel",
                progress.experiment_id
            );
        }
        Ok(())
    })
}

pub fn list(args: ListArgs) -> anyhow::Result<()> {
    runtime()?.block_on(async {
        let mut client = args.connection.client().await?;
        let list = client
            .list(v1::ListRequest {})
            .await
            .map_err(status_error)?
            .into_inner();
        if list.experiments.is_empty() {
            println!("no experiments");
        }
        list.experiments.iter().for_each(print_progress);
        Ok(())
    })
}

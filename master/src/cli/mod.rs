//! Subcommands of `poms-master`.

mod client;
mod health;
mod keep;
mod lineage;
mod progress;
mod render;
mod replay;
mod report;
mod run;
mod serve;
mod spec_args;
mod sweep;
mod sweep_status;

use clap::{Parser, Subcommand, ValueEnum};

/// Policy Manifold Search: Quality-Diversity search of neural policies.
#[derive(Debug, Parser)]
#[command(name = "poms-master", version, about, long_about = None)]
struct Cli {
    /// Log line format (filter with RUST_LOG, e.g. RUST_LOG=poms_master=debug).
    #[arg(long, value_enum, default_value_t = LogFormat::Text, env = "POMS_LOG_FORMAT", global = true)]
    log_format: LogFormat,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum LogFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object per line (for containers and log collectors).
    Json,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run one experiment to completion in this process (in-process evaluator pool).
    Run(run::RunArgs),
    /// Serve experiments over gRPC to clients, evaluated by `poms-worker`s that dial in.
    Serve(serve::ServeArgs),
    /// Submit an experiment to a running master; prints its id.
    Submit(client::SubmitArgs),
    /// Follow an experiment's progress until it ends.
    Watch(client::ExperimentArgs),
    /// Show an experiment's latest progress.
    Status(client::ExperimentArgs),
    /// List a master's experiments.
    List(client::ListArgs),
    /// Stop an experiment (its results folder keeps what was done).
    Cancel(client::ExperimentArgs),
    /// Run a grid of experiments (algorithms × seeds), skipping the finished ones.
    Sweep(sweep::SweepArgs),
    /// Coverage curves, archive heatmaps and Mann-Whitney tests from many run folders.
    Report(report::ReportArgs),
    /// Copy a run folder's results and times (out of its log, into a timing.csv) without
    /// the log: small enough to commit, and `report` makes the same tables from it.
    Keep(keep::KeepArgs),
    /// Rebuild a run's coverage.csv and archive from its log.mcap alone and compare them
    /// with the run's own files; optionally re-run logged elites.
    Replay(replay::ReplayArgs),
    /// Tally, loop by loop, how the parents of a run's parameter-space children were made,
    /// re-score each refit's archive under its weights, and size the inserted children
    /// against their parents (from its log.mcap): why a latent method's mixing ratio
    /// moves, and whether its archive drifts to larger policies.
    Lineage(lineage::LineageArgs),
    /// Draw one rollout (an archived elite or a parameter file) as a PNG of body paths.
    Render(render::RenderArgs),
    /// Probe a master's gRPC health (exit 0 when SERVING), for container healthchecks.
    Health(health::HealthArgs),
}

/// Parses the command line, runs the subcommand, and maps errors to exit code 1 (2 for
/// usage errors, from clap).
pub fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    init_logging(cli.log_format);
    // The commands that run experiments check it before any work starts rather than at
    // the first experiment's first refit.
    let runs_experiments = matches!(
        cli.command,
        Command::Run(_) | Command::Serve(_) | Command::Sweep(_)
    );
    if let (true, Err(error)) = (
        runs_experiments,
        poms_master::checkpoint::refit_file::interval(),
    ) {
        eprintln!("error: {error}");
        return std::process::ExitCode::FAILURE;
    }
    if let (true, Err(error)) = (
        runs_experiments,
        poms_master::checkpoint::refit_cache::dir(),
    ) {
        eprintln!("error: {error}");
        return std::process::ExitCode::FAILURE;
    }
    let result = match cli.command {
        Command::Run(args) => run::run(args),
        Command::Serve(args) => serve::serve_command(args),
        Command::Submit(args) => client::submit(args),
        Command::Watch(args) => client::watch(args),
        Command::Status(args) => client::status(args),
        Command::List(args) => client::list(args),
        Command::Cancel(args) => client::cancel(args),
        Command::Sweep(args) => sweep::sweep(args),
        Command::Report(args) => report::report(args),
        Command::Keep(args) => keep::keep(args),
        Command::Replay(args) => replay::replay(args),
        Command::Lineage(args) => lineage::lineage(args),
        Command::Render(args) => render::render(args),
        Command::Health(args) => health::health(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {}", poms_proto::error_text(error.as_ref()));
            std::process::ExitCode::FAILURE
        }
    }
}

/// "1 run", "8 runs": the count of runs in a summary line (sweep, its status, report).
fn runs(count: usize) -> String {
    if count == 1 {
        "1 run".to_owned()
    } else {
        format!("{count} runs")
    }
}

fn init_logging(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,poms_master=info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        // Colours only on a terminal: a log redirected to a file stays plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr);
    match format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
}

/// Resolves on SIGTERM or SIGINT (Ctrl-C).
async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        if let (Ok(mut term), Ok(mut int)) = (
            signal(SignalKind::terminate()),
            signal(SignalKind::interrupt()),
        ) {
            tokio::select! {
                _ = term.recv() => {}
                _ = int.recv() => {}
            }
            return;
        }
    }
    let _ = tokio::signal::ctrl_c().await;
}

#[cfg(test)]
mod tests {
    #[test]
    fn one_run_is_not_counted_as_runs() {
        assert_eq!(super::runs(1), "1 run");
        assert_eq!(super::runs(0), "0 runs");
        assert_eq!(super::runs(12), "12 runs");
    }
}

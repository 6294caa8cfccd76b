//! Subcommands of `poms-master`.

mod progress;
mod report;
mod run;
mod sweep;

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
    /// Run a grid of experiments (algorithms × seeds), skipping the finished ones.
    Sweep(sweep::SweepArgs),
    /// Coverage curves, archive heatmaps and Mann-Whitney tests from many run folders.
    Report(report::ReportArgs),
}

/// Parses the command line, runs the subcommand, and maps errors to exit code 1 (2 for
/// usage errors, from clap).
pub fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    init_logging(cli.log_format);
    let result = match cli.command {
        Command::Run(args) => run::run(args),
        Command::Sweep(args) => sweep::sweep(args),
        Command::Report(args) => report::report(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn init_logging(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,poms_master=info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
}

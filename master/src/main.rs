//! `poms-master`: command-line entry point. Arguments are parsed by clap, validated into
//! typed specs by the library, and errors leave through `anyhow` with their context.

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}

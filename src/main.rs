//! `depthpilot`: the daemon (`run`, the default) and its tools. Thin: every command's logic lives
//! in the library.

use clap::{Parser, Subcommand};
use depthpilot::cli::{run_command, Exit, RunArgs};

#[derive(Debug, Parser)]
#[command(name = "depthpilot", version, about = "MAVLink depth autopilot with the improved MPC of Yao et al. (2018)")]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the daemon between a ground station and a vehicle (the default).
    Run(RunArgs),
}

fn main() {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            std::process::exit(code);
        }
    };
    init_tracing();
    let result: Result<(), Exit> = match cli.command {
        None => run_command(RunArgs::default()),
        Some(Command::Run(args)) => run_command(args),
    };
    if let Err(e) = result {
        eprintln!("depthpilot: {}", e.message);
        std::process::exit(e.code);
    }
}

fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_env("DEPTHPILOT_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

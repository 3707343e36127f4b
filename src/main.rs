//! `depthpilot`: the daemon (`run`, the default) and its tools. Thin: every command's logic lives
//! in the library.

use clap::{Parser, Subcommand};
use depthpilot::shell::cli::{run_command, Exit, RunArgs};
use depthpilot::tools::{analyze, autotune, calibrate, experiment, identify, stability, tune};

/// MAVLink depth autopilot with the improved MPC of Yao et al. (2018)
#[derive(Debug, Parser)]
#[command(name = "depthpilot", version)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the daemon between a ground station and a vehicle (the default).
    Run(Box<RunArgs>),
    /// Reproduce the paper's Tables 1-4 (and go beyond them) in the bundled simulator.
    Experiment(experiment::ExperimentArgs),
    /// Measure the look-ahead N on a vehicle (paper section 4.2).
    Calibrate(calibrate::CalibrateArgs),
    /// Fit the heave model m_z, f, f_q from a log or an excitation run.
    Identify(Box<identify::IdentifyArgs>),
    /// Sweep e1, e2, N and alpha in the lockstep simulator.
    Tune(tune::TuneArgs),
    /// Identify, tune in simulation, verify on the vehicle and write the settings, in one command.
    Autotune(Box<autotune::AutotuneArgs>),
    /// The paper's metrics and a plot for a CSV log or tlog.
    Analyze(analyze::AnalyzeArgs),
    /// Closed-loop eigenvalues of the unconstrained MPC per alpha (paper eq. 12-13, Fig. 2).
    Stability(stability::StabilityArgs),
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
        Some(Command::Run(args)) => run_command(*args),
        Some(Command::Experiment(args)) => experiment::run(args),
        Some(Command::Calibrate(args)) => calibrate::run(args),
        Some(Command::Identify(args)) => identify::run(*args),
        Some(Command::Tune(args)) => tune::run(args),
        Some(Command::Autotune(args)) => autotune::run(*args),
        Some(Command::Analyze(args)) => analyze::run(args),
        Some(Command::Stability(args)) => stability::run(args),
    };
    if let Err(e) = result {
        eprintln!("depthpilot: {}", e.message);
        std::process::exit(e.code);
    }
}

fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_env("DEPTHPILOT_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    use std::io::IsTerminal;
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        // Colour codes only for a person at a terminal, not in journald or a file.
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr)
        .try_init();
}

//! Command-line front of `depthpilot run` (and the default command): arguments, configuration,
//! start-up, signals. Exit codes: 0 success, 2 bad arguments or configuration, 1 runtime failure.

use std::path::PathBuf;

use clap::Args;
use depthpilot_link::LinkAddress;
use depthpilot_sim::SimConfig;

use crate::mission::{file::load_mission_file, MissionLimits};
use crate::params::file::{load_config, parse_param_arg, startup_store};
use crate::shell::persist::{MISSION_FILE, PARAMS_FILE};
use crate::shell::run::{run, RunOptions};

/// The address forms every link accepts, for `--help`.
pub const ADDRESS_HELP: &str = "Link addresses:
  udpin:HOST:PORT     listen for UDP (answers the last sender)
  udpout:HOST:PORT    send UDP to HOST:PORT (QGroundControl listens on udpout:127.0.0.1:14550)
  tcpin:HOST:PORT     accept TCP clients (one at a time; the next is accepted when it leaves)
  tcpout:HOST:PORT    connect over TCP, reconnecting when the link drops (alias tcp:HOST:PORT)
  serial:DEVICE:BAUD  a serial port, e.g. serial:/dev/ttyACM0:115200
  sim:                the bundled simulator in this process (vehicle only; --speedup applies)";

/// `depthpilot run` arguments.
#[derive(Debug, Clone, Args)]
#[command(after_help = ADDRESS_HELP)]
pub struct RunArgs {
    /// TOML configuration file; the parameter table is its schema.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The vehicle link.
    #[arg(long, value_name = "ADDR", default_value = "sim:")]
    pub vehicle: LinkAddress,
    /// A ground-station link (repeatable).
    #[arg(long = "gcs", value_name = "ADDR")]
    pub gcs: Vec<LinkAddress>,
    /// Speed-up of the embedded simulator (vehicle `sim:`).
    #[arg(long, value_name = "X", default_value_t = 1.0)]
    pub speedup: f64,
    /// A QGC `.plan` or `QGC WPL 110` mission loaded at start.
    #[arg(long, value_name = "FILE")]
    pub mission: Option<PathBuf>,
    /// Directory for the run's `.tlog` and step CSV.
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
    /// Directory where parameters set from a GCS and the mission persist
    /// [default: $XDG_STATE_HOME/depthpilot or ~/.local/state/depthpilot].
    #[arg(long, value_name = "DIR")]
    pub state_dir: Option<PathBuf>,
    /// Do not persist anything.
    #[arg(long)]
    pub no_state: bool,
    /// Override a parameter (repeatable).
    #[arg(long = "param", value_name = "NAME=VALUE")]
    pub params: Vec<String>,
    /// A parameter of the embedded simulator, e.g. SIM_BUOY=-2 (repeatable).
    #[arg(long = "sim-param", value_name = "NAME=VALUE")]
    pub sim_params: Vec<String>,
    /// Seed of the embedded simulator.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Do not print the live status line.
    #[arg(long)]
    pub quiet: bool,
    /// MAVLink 2 signing on the GCS links: a 32-byte key as 64 hex digits, or a file holding
    /// them (or 32 raw bytes). Commands, PARAM_SET, MISSION_* and setpoints must then be signed.
    #[arg(long, value_name = "HEX64|FILE")]
    pub signing_key: Option<String>,
}

impl Default for RunArgs {
    fn default() -> Self {
        Self {
            config: None,
            vehicle: LinkAddress::Sim,
            gcs: Vec::new(),
            speedup: 1.0,
            mission: None,
            log_dir: None,
            state_dir: None,
            no_state: false,
            params: Vec::new(),
            sim_params: Vec::new(),
            seed: 1,
            quiet: false,
            signing_key: None,
        }
    }
}

fn default_state_dir() -> Option<PathBuf> {
    if let Some(dir) = std::env::var_os("XDG_STATE_HOME").filter(|d| !d.is_empty()) {
        return Some(PathBuf::from(dir).join("depthpilot"));
    }
    std::env::var_os("HOME").map(|home| PathBuf::from(home).join(".local/state/depthpilot"))
}

/// A failure with its exit code.
#[derive(Debug)]
pub struct Exit {
    /// 2 for bad arguments or configuration, 1 for runtime failures.
    pub code: i32,
    /// One line.
    pub message: String,
}

/// Bad arguments or configuration: exit code 2.
pub fn bad(message: impl Into<String>) -> Exit {
    Exit {
        code: 2,
        message: message.into(),
    }
}

/// A runtime failure: exit code 1.
pub fn failed(message: impl Into<String>) -> Exit {
    Exit {
        code: 1,
        message: message.into(),
    }
}

/// Simulator settings from `--seed` and `--sim-param`.
pub fn sim_config(seed: u64, sim_params: &[String]) -> Result<SimConfig, Exit> {
    let mut config = SimConfig::new(seed);
    for arg in sim_params {
        let (name, value) = arg
            .split_once('=')
            .ok_or_else(|| bad(format!("--sim-param {arg}: expected NAME=VALUE")))?;
        let value: f64 = value
            .trim()
            .parse()
            .map_err(|_| bad(format!("--sim-param {arg}: {value:?} is not a number")))?;
        config
            .set_param(name.trim(), value)
            .map_err(|e| bad(format!("--sim-param {arg}: {e}")))?;
    }
    Ok(config)
}

/// Writes `text` to stdout. A reader that went away (`| head -c 600`) is not an error: the rest
/// of the output is just not wanted, where `println!` would panic with "Broken pipe".
pub fn print_out(text: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = out.write_all(text.as_bytes()).and_then(|()| out.flush());
}

/// A mission file's error, naming the file (a read error names it already).
fn mission_error(path: &std::path::Path, e: &crate::mission::file::MissionFileError) -> String {
    match e {
        crate::mission::file::MissionFileError::Io { .. } => e.to_string(),
        _ => format!("{}: {e}", path.display()),
    }
}

/// Runs `depthpilot run` to completion (Ctrl-C or SIGTERM).
pub fn run_command(mut args: RunArgs) -> Result<(), Exit> {
    if !(args.speedup.is_finite() && args.speedup > 0.0 && args.speedup <= 1000.0) {
        return Err(bad(format!(
            "--speedup {}: must be in (0, 1000]",
            args.speedup
        )));
    }
    if args.gcs.is_empty() {
        args.gcs.push(
            "udpout:127.0.0.1:14550"
                .parse()
                .expect("valid default address"),
        );
    }
    if args.gcs.contains(&LinkAddress::Sim) {
        return Err(bad("--gcs sim: is not a ground station".to_string()));
    }
    if let Some((_, twice)) = args
        .gcs
        .iter()
        .enumerate()
        .find(|(i, a)| args.gcs[..*i].contains(a))
    {
        // Two links on one address: the second cannot bind, or the GCS would get every frame twice.
        return Err(bad(format!("--gcs {twice} given twice")));
    }
    let state_dir = if args.no_state {
        None
    } else {
        args.state_dir.clone().or_else(default_state_dir)
    };
    let config = match &args.config {
        Some(path) => {
            load_config(path, &[])
                .map_err(|e| bad(e.to_string()))?
                .params
        }
        None => Vec::new(),
    };
    let cli: Vec<_> = args
        .params
        .iter()
        .map(|arg| parse_param_arg(arg).map_err(|e| bad(e.to_string())))
        .collect::<Result<_, _>>()?;
    let state_file = state_dir.as_ref().map(|d| d.join(PARAMS_FILE));
    let (store, warnings) =
        startup_store(&config, state_file.as_deref(), &cli).map_err(|e| bad(e.to_string()))?;
    for warning in warnings {
        eprintln!("warning: {warning}");
    }
    let limits = MissionLimits {
        max_depth: store.snapshot().dp_max_depth,
        ..MissionLimits::default()
    };
    let mission = match (&args.mission, &state_dir) {
        (Some(path), _) => {
            Some(load_mission_file(path, &limits).map_err(|e| bad(mission_error(path, &e)))?)
        }
        (None, Some(dir)) if dir.join(MISSION_FILE).exists() => {
            let path = dir.join(MISSION_FILE);
            match load_mission_file(&path, &limits) {
                Ok(m) => Some(m),
                Err(e) => {
                    eprintln!(
                        "warning: stored mission ignored: {}",
                        mission_error(&path, &e)
                    );
                    None
                }
            }
        }
        _ => None,
    };
    let sim = sim_config(args.seed, &args.sim_params)?;
    let signing_key = match &args.signing_key {
        Some(arg) => {
            let key = depthpilot_link::signing::SigningKey::from_arg(arg).map_err(bad)?;
            if key.0 == [0; 32] {
                // pymavlink's and QGC's examples use it; anyone could sign with it.
                return Err(bad(
                    "--signing-key: an all-zero key protects nothing; use 32 random bytes",
                ));
            }
            Some(key)
        }
        None => None,
    };
    if signing_key.is_some() {
        println!("signing: GCS links require MAVLink 2 signed commands");
    }
    if let Some(dir) = &state_dir {
        println!("state: {}", dir.display());
    }
    let options = RunOptions {
        vehicle: args.vehicle.clone(),
        gcs: args.gcs.clone(),
        speedup: args.speedup,
        sim,
        mission,
        log_dir: args.log_dir.clone(),
        state_dir,
        status_line: !args.quiet,
        signing_key,
    };
    // One thread: the loop is a single task moving small frames; a multi-thread runtime only added
    // cross-thread wake-ups (measured: loopback median 80 us vs 200 us, CPU at 6 Hz 0.4 % vs 0.9 %).
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| Exit {
            code: 1,
            message: format!("tokio runtime: {e}"),
        })?;
    runtime
        .block_on(run(options, store, shutdown_signal()))
        .map_err(|message| Exit { code: 1, message })
}

/// Completes on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

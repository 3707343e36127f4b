//! `depthpilot-sim`: the bundled ArduSub-like simulator as its own process, behind one MAVLink
//! link, in real time or sped up. Exit codes: 0 on Ctrl-C/SIGTERM, 2 bad arguments, 1 runtime
//! failure (e.g. the listen address cannot be bound).

use std::process::ExitCode;

use clap::{CommandFactory, FromArgMatches, Parser};
use depthpilot_link::{ByteLink, LinkAddress};
use depthpilot_sim::serve::{serve, ServeConfig};
use depthpilot_sim::{param_table, SimConfig, SimVehicle, Simulator};

/// ArduSub-compatible heave simulator (UVIC-I plant of Yao et al. 2018) behind a MAVLink link
#[derive(Debug, Parser)]
#[command(name = "depthpilot-sim", version)]
struct Args {
    /// Link to serve: udpin:H:P, udpout:H:P, tcpin:H:P, tcpout:H:P (alias tcp:H:P),
    /// serial:DEV:BAUD.
    #[arg(long, value_name = "ADDR", default_value = "tcpin:127.0.0.1:5760",
          value_parser = parse_listen)]
    listen: LinkAddress,
    /// Simulated seconds per wall second (1 = real time).
    #[arg(long, value_name = "X", default_value_t = 1.0, value_parser = parse_speedup)]
    speedup: f64,
    /// Seed of every random process (disturbance, sensor noise, spikes).
    #[arg(long, value_name = "N", default_value_t = 0)]
    seed: u64,
    /// Vehicle preset: uvic (the paper's UVIC-I, default) or bluerov2 (ArduSub SITL's BlueROV2,
    /// fitted to its logs); --param values apply on top.
    #[arg(long, value_name = "NAME", default_value = "uvic", value_parser = parse_vehicle)]
    vehicle: SimVehicle,
    /// Set a parameter at boot (repeatable); the table is below.
    #[arg(long = "param", value_name = "NAME=VALUE", value_parser = parse_param)]
    params: Vec<(String, f64)>,
}

fn parse_listen(s: &str) -> Result<LinkAddress, String> {
    match s.parse::<LinkAddress>() {
        Ok(LinkAddress::Sim) => {
            Err("sim: is the in-process simulator; give a network or serial address".into())
        }
        Ok(a) => Ok(a),
        Err(e) => Err(e.problem.to_string()),
    }
}

fn parse_vehicle(s: &str) -> Result<SimVehicle, String> {
    SimVehicle::from_name(s).ok_or_else(|| {
        let names: Vec<&str> = SimVehicle::ALL.iter().map(|v| v.name()).collect();
        format!("unknown vehicle `{s}` (known: {})", names.join(", "))
    })
}

fn parse_speedup(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 && x <= 10_000.0 => Ok(x),
        _ => Err("expected a number in (0, 10000]".into()),
    }
}

fn parse_param(s: &str) -> Result<(String, f64), String> {
    let (name, value) = s
        .split_once('=')
        .ok_or_else(|| "expected NAME=VALUE".to_string())?;
    let value: f64 = value
        .trim()
        .parse()
        .map_err(|_| format!("`{value}` is not a number"))?;
    // Validate against the table here so a bad name or value is a usage error (exit 2).
    SimConfig::default()
        .set_param(name.trim(), value)
        .map_err(|e| e.to_string())?;
    Ok((name.trim().to_string(), value))
}

/// The parameter table for `--help`: one line per parameter, name first, unit in brackets.
fn parameter_help() -> String {
    let mut text = String::from(
        "Parameters (--param NAME=VALUE at boot, or PARAM_SET over MAVLink; [-] = no unit):\n",
    );
    for p in param_table() {
        let unit = if p.unit.is_empty() { "-" } else { p.unit };
        text.push_str(&format!(
            "  {:<16} [{}] default {} ({} .. {}): {}\n",
            p.name, unit, p.default, p.min, p.max, p.description
        ));
    }
    text
}

fn parse_args() -> Result<Args, ExitCode> {
    let command = Args::command().after_help(parameter_help());
    let matches = match command.try_get_matches() {
        Ok(m) => m,
        Err(e) if e.use_stderr() => {
            // One line: clap's reason without the usage block.
            let rendered = e.to_string();
            eprintln!(
                "{}",
                rendered.lines().next().unwrap_or("error: bad arguments")
            );
            return Err(ExitCode::from(2));
        }
        Err(e) => {
            // --help / --version.
            let _ = e.print();
            return Err(ExitCode::SUCCESS);
        }
    };
    Args::from_arg_matches(&matches).map_err(|e| {
        eprintln!("{}", e.to_string().lines().next().unwrap_or("error"));
        ExitCode::from(2)
    })
}

async fn shutdown_signal() {
    use tokio::signal::unix::{signal, SignalKind};
    let mut term = signal(SignalKind::terminate()).ok();
    let terminated = async {
        match term.as_mut() {
            Some(t) => {
                t.recv().await;
            }
            None => std::future::pending::<()>().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        () = terminated => {}
    }
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(code) => return code,
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();

    let mut config = SimConfig::for_vehicle(args.seed, args.vehicle);
    for (name, value) in &args.params {
        if let Err(e) = config.set_param(name, *value) {
            eprintln!("error: --param {name}={value}: {e}");
            return ExitCode::from(2);
        }
    }
    let serve_config = ServeConfig {
        speedup: args.speedup,
        ..ServeConfig::default()
    };
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: cannot start the runtime: {e}");
            return ExitCode::from(1);
        }
    };
    runtime.block_on(async move {
        let link = match ByteLink::open(&args.listen).await {
            Ok(l) => l,
            Err(e) => {
                eprintln!("error: cannot open {}: {e}", args.listen);
                return ExitCode::from(1);
            }
        };
        let shown = match (&args.listen, link.local_addr()) {
            (LinkAddress::TcpIn(_), Some(a)) => LinkAddress::TcpIn(a),
            (LinkAddress::UdpIn(_), Some(a)) => LinkAddress::UdpIn(a),
            (other, _) => other.clone(),
        };
        // Tests and scripts read this line for the bound address (port 0 resolved).
        println!(
            "depthpilot-sim: MAVLink on {shown} (speedup {}, seed {})",
            args.speedup, args.seed
        );
        let mut sim = Simulator::new(config);
        match serve(&mut sim, link, &serve_config, shutdown_signal()).await {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: link {shown} failed: {e}");
                ExitCode::from(1)
            }
        }
    })
}

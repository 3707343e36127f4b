//! Helpers for the black-box tests of the root crate: the venv python and a running daemon.
#![allow(dead_code)]

pub mod fuzz;
pub mod python;

/// What the tests' ground station sends the daemon's autopilot (system 1).
pub mod gcs {
    use depthpilot::analysis::gcs_client;
    use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage};

    // Not every test binary sends one (dead_code covers the functions, not a re-export).
    #[allow(unused_imports)]
    pub use depthpilot::analysis::gcs_client::heartbeat as gcs_heartbeat;

    /// The daemon's system id (SYSID_THISMAV's default).
    pub const DAEMON: u8 = 1;

    /// A COMMAND_LONG with parameters 1 and 2.
    pub fn command(command: MavCmd, p1: f32, p2: f32) -> MavMessage {
        gcs_client::command(DAEMON, command, p1, p2)
    }

    /// A depth target in GUIDED.
    pub fn depth_target(depth: f32) -> MavMessage {
        gcs_client::depth_target(DAEMON, f64::from(depth))
    }
}

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Arc, Mutex};

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

/// The venv python (see [`python::venv_python`]).
pub fn python() -> PathBuf {
    python::venv_python(&workspace())
}

/// Runs `depthpilot ARGS` to completion.
pub fn depthpilot(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_depthpilot"))
        .args(args)
        .output()
        .expect("run depthpilot")
}

/// The thrust map of ArduSub SITL's thrusters (and the simulator's BlueROV2 preset), as a
/// user's config has it.
pub const ARDUSUB_THRUST: [&str; 6] = [
    "--param",
    "THR_EXPO=1",
    "--param",
    "THR_FMAX=103",
    "--param",
    "THR_DEADBAND=0.0625",
];

/// `depthpilot autotune` of `vehicle` writing `config`, stateless, through
/// [`ARDUSUB_THRUST`], with `extra`.
pub fn autotune_args<'a>(vehicle: &'a str, config: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let config = config.to_str().expect("UTF-8 path");
    let mut args = vec![
        "autotune",
        "--vehicle",
        vehicle,
        "--write",
        config,
        "--no-state",
    ];
    args.extend(extra);
    args.extend(ARDUSUB_THRUST);
    args
}

/// Runs `depthpilot ARGS`: (exit code, stdout, stderr).
pub fn depthpilot_text(args: &[&str]) -> (i32, String, String) {
    let out = depthpilot(args);
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The JSON report a tool prints as its last stdout line; panics unless it exited 0.
pub fn json_report(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "exit {:?}: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.lines().last().unwrap_or_default())
        .unwrap_or_else(|e| panic!("not JSON ({e}): {text}"))
}

/// A fresh, empty directory for one test: `<tmp>/dp-<name>-<pid>`.
pub fn tempdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dp-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create the test directory");
    dir
}

/// Runs `depthpilot ARGS` and asserts it refuses them as bad input: exit code 2 and a one-line
/// message (clap's own usage errors start with `error:` and may add usage lines).
pub fn assert_refused(args: &[&str]) {
    let out = depthpilot(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert!(
        lines.len() == 1 || lines[0].starts_with("error:"),
        "{args:?}: {err}"
    );
}

/// The parameters a daemon persisted in the state directory `dir` (`params.state`), once it has
/// written them; a file it wrote must load without a warning.
pub fn persisted_params(dir: &Path) -> Option<depthpilot::params::ParamStore> {
    let path = dir.join(depthpilot::shell::persist::PARAMS_FILE);
    if !path.exists() {
        return None;
    }
    let mut store = depthpilot::params::ParamStore::new();
    let warnings = depthpilot::params::file::load_state(&mut store, &path);
    assert!(warnings.is_empty(), "{warnings:?}");
    Some(store)
}

/// Waits (up to 10 s) until the parameters persisted in `dir` satisfy `done`.
pub fn wait_for_persisted(dir: &Path, done: impl Fn(&depthpilot::params::ParamStore) -> bool) {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    loop {
        let store = persisted_params(dir);
        if store.as_ref().is_some_and(&done) {
            return;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the daemon's persisted parameters never got there: {:?}",
            store.map(|s| s.snapshot())
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}

/// A path for a scratch file of this test process: `<tmp>/dp-scratch-<pid>/<name>`.
pub fn scratch_file(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dp-scratch-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("create the scratch directory");
    dir.join(name)
}

/// A file of the ArduSub SITL fixtures (tests/fixtures/ardusub-sitl).
pub fn fixture(name: &str) -> PathBuf {
    workspace().join("tests/fixtures/ardusub-sitl").join(name)
}

/// A `depthpilot run` process; SIGTERMed on drop.
pub struct DaemonProcess {
    pub child: Child,
    /// The GCS link as bound (port 0 resolved), e.g. `tcpin:127.0.0.1:40123`.
    pub gcs: String,
    /// Every stdout line after the GCS link line.
    pub stdout: Arc<Mutex<Vec<String>>>,
    /// Every stderr line (also echoed to the test's stderr).
    pub stderr: Arc<Mutex<Vec<String>>>,
}

/// Keeps reading `lines` (so the process never blocks on its pipe), optionally echoing them to
/// the test's stderr.
fn collect_lines(
    lines: impl Iterator<Item = std::io::Result<String>> + Send + 'static,
    echo: bool,
) -> Arc<Mutex<Vec<String>>> {
    let collected = Arc::new(Mutex::new(Vec::new()));
    let sink = Arc::clone(&collected);
    std::thread::spawn(move || {
        for line in lines.map_while(Result::ok) {
            if echo {
                eprintln!("{line}");
            }
            sink.lock().unwrap().push(line);
        }
    });
    collected
}

impl DaemonProcess {
    /// Starts `depthpilot run --gcs <gcs> <args>` and waits for it to print its GCS link.
    pub fn start(gcs: &str, args: &[&str]) -> DaemonProcess {
        let mut child = Command::new(env!("CARGO_BIN_EXE_depthpilot"))
            .arg("run")
            .args(["--gcs", gcs, "--quiet"])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn depthpilot");
        let stderr = collect_lines(
            BufReader::new(child.stderr.take().expect("stderr")).lines(),
            true,
        );
        let stdout = child.stdout.take().expect("stdout");
        let mut lines = BufReader::new(stdout).lines();
        let gcs = loop {
            let line = lines
                .next()
                .expect("depthpilot exited before opening its GCS link")
                .expect("read stdout");
            if let Some(rest) = line.strip_prefix("GCS link ") {
                break rest
                    .split_whitespace()
                    .next()
                    .unwrap_or_default()
                    .to_string();
            }
        };
        // Keep draining stdout so the daemon never blocks on a full pipe.
        let stdout = collect_lines(lines, false);
        DaemonProcess {
            child,
            gcs,
            stdout,
            stderr,
        }
    }

    /// The stdout and stderr lines so far that contain `fragment`.
    pub fn lines_with(&self, fragment: &str) -> Vec<String> {
        let out = self.stdout.lock().unwrap().clone();
        let err = self.stderr.lock().unwrap().clone();
        out.into_iter()
            .chain(err)
            .filter(|l| l.contains(fragment))
            .collect()
    }

    /// The pymavlink URL of the GCS link (`tcp:` for `tcpin:`, `udpout:` for `udpin:`).
    pub fn url(&self) -> String {
        let (scheme, rest) = self.gcs.split_once(':').expect("scheme");
        match scheme {
            "tcpin" => format!("tcp:{rest}"),
            "udpin" => format!("udpout:{rest}"),
            other => panic!("no client URL for {other}"),
        }
    }

    /// Sends SIGTERM and waits; returns the exit code.
    pub fn terminate(&mut self) -> Option<i32> {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        self.child.wait().ok().and_then(|s| s.code())
    }
}

impl Drop for DaemonProcess {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A `depthpilot-sim` process (the simulator's own binary) serving `tcpin:127.0.0.1:0`; killed
/// on drop. Its package is not this one, so cargo builds it first (a no-op when up to date).
pub struct SimProcess {
    pub child: Child,
    /// The bound TCP address, `127.0.0.1:PORT`.
    pub address: String,
}

impl SimProcess {
    pub fn start(args: &[&str]) -> SimProcess {
        let mut child = Command::new(sim_binary())
            .args(["--listen", "tcpin:127.0.0.1:0"])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn depthpilot-sim");
        let mut lines = BufReader::new(child.stdout.take().expect("stdout")).lines();
        let line = lines
            .next()
            .expect("depthpilot-sim exited before listening")
            .expect("read stdout");
        // "depthpilot-sim: MAVLink on tcpin:127.0.0.1:PORT (...)"
        let address = line
            .split_whitespace()
            .find_map(|w| w.strip_prefix("tcpin:"))
            .unwrap_or_else(|| panic!("no address in {line:?}"))
            .to_string();
        std::thread::spawn(move || for _ in lines.by_ref() {});
        SimProcess { child, address }
    }

    /// Sends a signal (`STOP`, `CONT`, ...) to the simulator.
    pub fn signal(&self, signal: &str) {
        let status = Command::new("kill")
            .args([&format!("-{signal}"), &self.child.id().to_string()])
            .status()
            .expect("run kill");
        assert!(status.success(), "kill -{signal}");
    }
}

impl Drop for SimProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The `depthpilot-sim` binary next to `depthpilot`, built with the same profile.
fn sim_binary() -> PathBuf {
    static BUILD: std::sync::Once = std::sync::Once::new();
    let depthpilot = Path::new(env!("CARGO_BIN_EXE_depthpilot"));
    let profile = depthpilot
        .parent()
        .and_then(|d| d.file_name())
        .and_then(|n| n.to_str())
        .unwrap_or("debug");
    BUILD.call_once(|| {
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
        let status = Command::new(cargo)
            .args([
                "build",
                "--quiet",
                "-p",
                "depthpilot-sim",
                "--bin",
                "depthpilot-sim",
            ])
            .args([
                "--profile",
                if profile == "release" {
                    "release"
                } else {
                    "test"
                },
            ])
            .current_dir(workspace())
            .status()
            .expect("run cargo build -p depthpilot-sim");
        assert!(status.success(), "cargo build -p depthpilot-sim failed");
    });
    depthpilot.with_file_name("depthpilot-sim")
}

/// Runs a script from tests/python with the venv python; returns (success, output).
pub fn run_python(script: &str, args: &[&str]) -> (bool, String) {
    let out = Command::new(python())
        .arg(workspace().join("tests/python").join(script))
        .args(args)
        .current_dir(workspace().join("tests/python"))
        .output()
        .expect("run python");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// A simulator served on tcpin as `depthpilot-sim` serves it (one client at a time, reconnects
/// allowed), in a thread of this test process; returns the bound address.
pub fn served_sim(config: depthpilot_sim::SimConfig, speedup: f64) -> std::net::SocketAddr {
    use depthpilot_link::{ByteLink, LinkAddress};
    use depthpilot_sim::serve::{serve, ServeConfig};
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        runtime.block_on(async move {
            let link = ByteLink::open(&"tcpin:127.0.0.1:0".parse::<LinkAddress>().unwrap())
                .await
                .unwrap();
            tx.send(link.local_addr().unwrap()).unwrap();
            let mut sim = depthpilot_sim::Simulator::new(config);
            let config = ServeConfig {
                speedup,
                ..ServeConfig::default()
            };
            let _ = serve(&mut sim, link, &config, std::future::pending::<()>()).await;
        });
    });
    rx.recv_timeout(std::time::Duration::from_secs(5)).unwrap()
}

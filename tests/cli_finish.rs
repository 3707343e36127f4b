//! Small things a user of the real binary meets: output into a pipe that closes early (a report,
//! and the running daemon's status lines), log
//! colours off a terminal, mission errors that name the file, readable values in messages,
//! refused duplicate links and all-zero signing keys, one "link up" per UDP sender, and the
//! the systemd unit in docs/cli.md.

mod common;

use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::process::{Command, Output, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::{assert_refused, depthpilot_text, scratch_file, workspace};

const BIN: &str = env!("CARGO_BIN_EXE_depthpilot");

/// `depthpilot run` on the embedded simulator with no state and a UDP GCS port, then `more`.
fn sim_run<'a>(more: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "run",
        "--vehicle",
        "sim:",
        "--no-state",
        "--gcs",
        "udpin:127.0.0.1:0",
    ];
    args.extend_from_slice(more);
    args
}

/// Runs `depthpilot ARGS`; SIGTERMs it after `limit`.
fn run_for(args: &[&str], env: &[(&str, &str)], limit: Duration) -> Output {
    let mut child = Command::new(BIN)
        .args(args)
        .envs(env.iter().copied())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn depthpilot");
    let deadline = Instant::now() + limit;
    while child.try_wait().expect("wait").is_none() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    child.wait_with_output().expect("output")
}

#[test]
fn stability_json_into_a_reader_that_closed_exits_0_without_a_panic() {
    let mut child = Command::new(BIN)
        .args(["stability", "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    // The reader goes away before the sweep is done, as `| head -c 600` does after 600 bytes.
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("wait");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "stderr: {err}");
    assert!(
        !err.contains("panicked") && !err.contains("Broken pipe"),
        "{err}"
    );
}

#[test]
fn run_into_a_reader_that_closed_keeps_flying_and_exits_0_on_sigterm() {
    // `depthpilot run | head -3`: the reader goes away after the first lines; the daemon must
    // not panic on the next status line (it did: "failed printing to stdout").
    let mut child = Command::new(BIN)
        .args(sim_run(&["--speedup", "10"]))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn depthpilot");
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut first = String::new();
    stdout.read_line(&mut first).expect("a first line");
    drop(stdout);
    std::thread::sleep(Duration::from_secs(3));
    assert_eq!(child.try_wait().expect("wait"), None, "the daemon stopped");
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let out = child.wait_with_output().expect("output");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "stderr: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn logs_on_a_pipe_have_no_colour_codes() {
    // SIGTERM makes the daemon log "depthpilot stopping: neutral thrust" at INFO.
    let out = run_for(
        &sim_run(&["--speedup", "10", "--quiet"]),
        &[("DEPTHPILOT_LOG", "info")],
        Duration::from_secs(2),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("stopping"), "the shutdown was logged: {err}");
    assert!(!err.contains('\x1b'), "no ANSI escape codes: {err:?}");
}

#[test]
fn mission_file_errors_name_the_file_and_read_well() {
    let plan = scratch_file("v99.plan");
    std::fs::write(
        &plan,
        r#"{"fileType": "Plan", "version": 1, "mission": {"version": 99, "items": []}}"#,
    )
    .unwrap();
    let wpl = scratch_file("bad.waypoints");
    std::fs::write(&wpl, "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t0\t0\tx\t1\n").unwrap();
    for (file, reason) in [
        (&plan, "mission version 99 not supported"),
        (&wpl, "WPL line"),
    ] {
        let path = file.to_str().unwrap();
        let args = sim_run(&["--mission", path]);
        assert_refused(&args);
        let (_, _, err) = depthpilot_text(&args);
        assert!(
            err.contains(path) && err.contains(reason),
            "names {path} and says {reason:?}: {err}"
        );
        assert!(!err.contains("Some("), "{err}");
    }
}

#[test]
fn refused_parameter_values_read_as_the_sender_wrote_them() {
    // PARAM_SET carries REAL32: 0.6 arrives as 0.6000000238418579.
    let mut store = depthpilot::params::ParamStore::new();
    let e = store.set("MPC_E1", f64::from(0.6f32)).unwrap_err();
    let text = e.to_string();
    assert!(text.starts_with("MPC_E1 = 0.6: "), "{text}");
    let e = store.set("MPC_P", 2.5).unwrap_err();
    assert!(e.to_string().starts_with("MPC_P = 2.5: "), "{e}");
}

#[test]
fn tune_names_its_objective_in_words() {
    let (code, out, err) = depthpilot_text(&["tune", "--quick"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("chosen (best MAE): "), "{out}");
}

#[test]
fn the_same_gcs_address_twice_is_a_usage_error() {
    assert_refused(&[
        "run",
        "--vehicle",
        "sim:",
        "--no-state",
        "--gcs",
        "udpin:127.0.0.1:14651",
        "--gcs",
        "udpin:127.0.0.1:14651",
    ]);
}

#[test]
fn an_all_zero_signing_key_is_refused() {
    let zero = "0".repeat(64);
    let out = run_for(
        &sim_run(&["--signing-key", &zero]),
        &[],
        Duration::from_secs(10),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "refused at once: {err}");
    assert!(err.contains("all-zero"), "{err}");
}

#[test]
fn two_senders_on_one_udpin_link_are_announced_once_each() {
    let mut child = Command::new(BIN)
        .args(sim_run(&["--quiet"]))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    let (tx, rx) = mpsc::channel();
    let stdout = child.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let port = loop {
        let line = rx.recv_timeout(Duration::from_secs(20)).expect("GCS link");
        if let Some(rest) = line.strip_prefix("GCS link udpin:") {
            break rest.split_whitespace().next().unwrap().to_string();
        }
    };
    let target = port.to_string();
    let senders = [
        UdpSocket::bind("127.0.0.1:0").unwrap(),
        UdpSocket::bind("127.0.0.1:0").unwrap(),
    ];
    for round in 0..8 {
        senders[round % 2].send_to(b"not mavlink", &target).unwrap();
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(500));
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let _ = child.wait();
    let lines: Vec<String> = rx.try_iter().collect();
    let ups: Vec<&String> = lines.iter().filter(|l| l.contains("link up")).collect();
    assert_eq!(ups.len(), 2, "one per sender, not per switch: {lines:?}");
}

/// `key=value` lines of one `[section]` of the unit in docs/cli.md.
fn section<'a>(unit: &'a str, name: &str) -> Vec<(&'a str, &'a str)> {
    let header = format!("[{name}]");
    unit.lines()
        .skip_while(|l| l.trim() != header)
        .skip(1)
        .take_while(|l| !l.starts_with('['))
        .filter(|l| !l.trim_start().starts_with('#'))
        .filter_map(|l| l.split_once('='))
        .collect()
}

fn values<'a>(entries: &[(&'a str, &'a str)], key: &str) -> Vec<&'a str> {
    entries
        .iter()
        .filter(|(k, _)| *k == key)
        .flat_map(|(_, v)| v.split_whitespace())
        .collect()
}

#[test]
fn the_readme_systemd_unit_waits_for_its_device_and_network() {
    let readme = std::fs::read_to_string(workspace().join("docs/cli.md")).unwrap();
    let start = readme
        .find("# /etc/systemd/system/depthpilot.service")
        .expect("the unit");
    let unit = &readme[start..start + readme[start..].find("```").unwrap()];
    let (u, service, install) = (
        section(unit, "Unit"),
        section(unit, "Service"),
        section(unit, "Install"),
    );
    let after = values(&u, "After");
    let wants = values(&u, "Wants");
    // After= alone only orders; without Wants= nothing pulls the network target in.
    for target in after.iter().filter(|t| t.ends_with(".target")) {
        assert!(wants.contains(target), "After={target} without Wants=");
    }
    let exec = unit
        .split("ExecStart=")
        .nth(1)
        .unwrap()
        .replace("\\\n", " ");
    let device = exec
        .split_whitespace()
        .find_map(|a| a.strip_prefix("serial:"))
        .and_then(|a| a.rsplit_once(':'))
        .map(|(dev, _)| dev)
        .expect("a serial vehicle");
    // systemd's name for the device unit: /dev/ttyACM0 -> dev-ttyACM0.device.
    let unit_name = format!(
        "{}.device",
        device.trim_start_matches('/').replace('/', "-")
    );
    assert!(after.contains(&unit_name.as_str()), "After={unit_name}");
    assert!(
        values(&u, "Requires").contains(&unit_name.as_str())
            || values(&u, "BindsTo").contains(&unit_name.as_str()),
        "the unit waits for {unit_name}"
    );
    assert!(
        values(&install, "WantedBy").contains(&unit_name.as_str()),
        "a device that appears late starts it"
    );
    let restart_sec: f64 = values(&service, "RestartSec")
        .first()
        .expect("RestartSec")
        .parse()
        .unwrap();
    let burst_window = values(&u, "StartLimitIntervalSec");
    // systemd's default start limit is 5 starts in 10 s.
    assert!(
        restart_sec * 5.0 > 10.0 || burst_window == ["0"],
        "restarts cannot exhaust the start limit"
    );
}

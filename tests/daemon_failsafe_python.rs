//! The failsafes black-box: the real `depthpilot` binary against its embedded simulator at 10x,
//! with the simulator's fault schedule given by `--sim-param`, driven by a pymavlink ground
//! station (tests/python/daemon_failsafes.py): GCS heartbeat lost, depth frozen, vehicle link
//! closed. Each must give its action with a STATUSTEXT, and clear.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{run_python, DaemonProcess, SimProcess};

/// Simulator seconds (vehicle time) of the scheduled faults. The script checks it reaches each
/// one only after the previous part is done (connect + settle + GCS loss take ~60-90 sim s).
const FREEZE_AT: f64 = 130.0;
const FREEZE_LEN: f64 = 5.0;
const LINK_AT: f64 = 160.0;
/// 40 sim s = 4 wall s at 10x: longer than FS_VEH_TIMEOUT (3 s, wall clock).
const LINK_LEN: f64 = 40.0;
/// FS_GCS_TIMEOUT for the run [wall s].
const GCS_TIMEOUT: f64 = 1.5;

#[test]
fn pymavlink_sees_gcs_loss_frozen_depth_and_link_loss_failsafes() {
    let sim_params = [
        format!("SIM_FRZ_T={FREEZE_AT}"),
        format!("SIM_FRZ_LEN={FREEZE_LEN}"),
        format!("SIM_LINK_T={LINK_AT}"),
        format!("SIM_LINK_LEN={LINK_LEN}"),
    ];
    let gcs_timeout = format!("FS_GCS_TIMEOUT={GCS_TIMEOUT}");
    let mut args = vec![
        "--vehicle",
        "sim:",
        "--speedup",
        "10",
        "--no-state",
        "--param",
        &gcs_timeout,
    ];
    for p in &sim_params {
        args.extend(["--sim-param", p.as_str()]);
    }
    let mut daemon = DaemonProcess::start("tcpin:127.0.0.1:0", &args);
    let (freeze_at, freeze_len, link_at, link_len, timeout) = (
        FREEZE_AT.to_string(),
        FREEZE_LEN.to_string(),
        LINK_AT.to_string(),
        LINK_LEN.to_string(),
        GCS_TIMEOUT.to_string(),
    );
    let (ok, output) = run_python(
        "daemon_failsafes.py",
        &[
            "--url",
            &daemon.url(),
            "--speedup",
            "10",
            "--gcs-timeout",
            &timeout,
            "--freeze-at",
            &freeze_at,
            "--freeze-len",
            &freeze_len,
            "--link-at",
            &link_at,
            "--link-len",
            &link_len,
        ],
    );
    println!("{output}");
    assert!(ok, "daemon_failsafes.py failed:\n{output}");
    assert_eq!(daemon.terminate(), Some(0), "SIGTERM gives a clean exit 0");
}

/// Runs a tests/python script against `daemon`; asserts it passed.
fn script_passes(script: &str, daemon: &DaemonProcess, args: &[&str]) {
    let url = daemon.url();
    let mut all = vec!["--url", url.as_str()];
    all.extend_from_slice(args);
    let (ok, output) = run_python(script, &all);
    println!("{output}");
    assert!(ok, "{script} failed:\n{output}");
}

#[test]
fn without_a_vehicle_the_ground_station_sees_no_healthy_system() {
    // Nobody answers at port 1: the link keeps reconnecting, no vehicle heartbeat ever.
    let absent = DaemonProcess::start(
        "tcpin:127.0.0.1:0",
        &[
            "--vehicle",
            "tcp:127.0.0.1:1",
            "--no-state",
            "--param",
            "FS_VEH_TIMEOUT=2",
        ],
    );
    script_passes("daemon_no_vehicle.py", &absent, &["--expect", "absent"]);
    let present = DaemonProcess::start("tcpin:127.0.0.1:0", &["--vehicle", "sim:", "--no-state"]);
    script_passes("daemon_no_vehicle.py", &present, &["--expect", "present"]);
}

#[test]
fn a_depth_gap_in_auto_holds_the_depth_on_return_and_the_mission_resumes() {
    let speedup = "5";
    let sim = SimProcess::start(&["--speedup", speedup, "--seed", "3"]);
    let vehicle = format!("tcpout:{}", sim.address);
    let mut daemon =
        DaemonProcess::start("tcpin:127.0.0.1:0", &["--vehicle", &vehicle, "--no-state"]);
    let pid = sim.child.id().to_string();
    script_passes(
        "daemon_depth_gap.py",
        &daemon,
        &["--sim-pid", &pid, "--gap", "6", "--speedup", speedup],
    );
    assert_eq!(daemon.terminate(), Some(0));
}

#[test]
fn an_unwritable_state_dir_warns_once_keeps_the_change_and_saves_when_repaired() {
    let dir = common::tempdir("state-blocked");
    // A regular file where the state directory's parent should be: refused even for root.
    let blocker = dir.join("blocker");
    std::fs::write(&blocker, b"not a directory").unwrap();
    let state = blocker.join("state");
    let state_arg = state.to_str().unwrap();
    let mut daemon = DaemonProcess::start(
        "tcpin:127.0.0.1:0",
        &[
            "--vehicle",
            "sim:",
            "--speedup",
            "10",
            "--state-dir",
            state_arg,
        ],
    );
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while daemon.lines_with("is not writable").is_empty() && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(
        daemon.lines_with("is not writable").len(),
        1,
        "checked at start, one warning"
    );
    script_passes(
        "daemon_state_dir.py",
        &daemon,
        &["--blocker", blocker.to_str().unwrap()],
    );
    common::wait_for_persisted(&state, |p| (p.snapshot().pilot_speed - 0.35).abs() < 1e-6);
    assert!(state
        .join(depthpilot::shell::persist::MISSION_FILE)
        .exists());
    // Before: a WARN line per tick and file (hundreds a second) for as long as it lasted.
    let warnings: Vec<String> = daemon
        .lines_with("WARN")
        .into_iter()
        .filter(|l| l.contains("state") || l.contains("saving"))
        .collect();
    assert!(warnings.len() <= 3, "{warnings:#?}");
    assert_eq!(daemon.terminate(), Some(0));
}

/// A pty standing in for a USB serial adapter at a fixed path (a udev symlink): the daemon opens
/// the path, the test relays the pty's other end to a simulator over TCP. "Unplugging" closes
/// the pty and removes the path; "plugging in" makes a new pty (another /dev/pts number, as
/// re-enumeration gives another ttyACM number) behind the same path.
struct SerialAdapter {
    unplug: Option<tokio::sync::oneshot::Sender<()>>,
}

impl SerialAdapter {
    fn plug(path: &std::path::Path, sim: &str) -> SerialAdapter {
        use std::os::fd::AsRawFd;
        use tokio_serial::SerialPort;
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (unplug, unplugged) = tokio::sync::oneshot::channel::<()>();
        let (link, sim) = (path.to_path_buf(), sim.to_string());
        std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            runtime.block_on(async move {
                let (mut master, slave) = tokio_serial::SerialStream::pair().expect("pty pair");
                // Else the daemon and the scripts spawned meanwhile inherit the pty and keep
                // it open after the "unplug", so it never hangs up.
                for fd in [master.as_raw_fd(), slave.as_raw_fd()] {
                    // SAFETY: fcntl on fds these streams own; no memory is involved.
                    assert_eq!(
                        unsafe { libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC) },
                        0
                    );
                }
                let device = slave.name().expect("pty name");
                let _ = std::fs::remove_file(&link);
                std::os::unix::fs::symlink(&device, &link).unwrap();
                let mut tcp = tokio::net::TcpStream::connect(&sim).await.unwrap();
                ready_tx.send(device).unwrap();
                tokio::select! {
                    _ = tokio::io::copy_bidirectional(&mut master, &mut tcp) => {}
                    _ = unplugged => {}
                }
                let _ = std::fs::remove_file(&link);
                // Dropping both ends hangs up the pty under the daemon.
                drop((master, slave, tcp));
            });
        });
        let device = ready_rx
            .recv_timeout(Duration::from_secs(5))
            .expect("pty up");
        eprintln!("serial adapter: {} -> {device}", path.display());
        SerialAdapter {
            unplug: Some(unplug),
        }
    }

    fn unplug(&mut self) {
        if let Some(tx) = self.unplug.take() {
            let _ = tx.send(());
        }
    }
}

impl Drop for SerialAdapter {
    fn drop(&mut self) {
        self.unplug();
    }
}

#[test]
fn a_serial_vehicle_link_is_reopened_by_path_after_the_device_comes_back() {
    let sim = SimProcess::start(&[]);
    let dir = common::tempdir("serial-replug");
    let path = dir.join("ttyACM0");
    let mut adapter = SerialAdapter::plug(&path, &sim.address);
    let vehicle = format!("serial:{}:115200", path.display());
    let mut daemon =
        DaemonProcess::start("tcpin:127.0.0.1:0", &["--vehicle", &vehicle, "--no-state"]);
    let mut script = Command::new(common::python())
        .arg(common::workspace().join("tests/python/daemon_serial_replug.py"))
        .args(["--url", &daemon.url()])
        .current_dir(common::workspace().join("tests/python"))
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("run python");
    let mut lines = BufReader::new(script.stdout.take().unwrap()).lines();
    let mut output = String::new();
    for line in lines.by_ref() {
        let line = line.unwrap();
        output.push_str(&line);
        output.push('\n');
        if line == "READY" {
            break;
        }
    }
    adapter.unplug();
    // Longer than FS_VEH_TIMEOUT, several reopen attempts with backoff.
    std::thread::sleep(Duration::from_secs(5));
    let _adapter = SerialAdapter::plug(&path, &sim.address);
    for line in lines {
        output.push_str(&line.unwrap());
        output.push('\n');
    }
    let ok = script.wait().unwrap().success();
    println!("{output}");
    assert!(ok, "daemon_serial_replug.py failed:\n{output}");
    assert_eq!(daemon.lines_with("reopening").len(), 1, "said once");
    assert!(
        daemon.lines_with("serial device closed").is_empty(),
        "no closed device read over and over"
    );
    assert_eq!(daemon.terminate(), Some(0));
}

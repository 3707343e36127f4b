//! The run logs of the real binary (`depthpilot run --log-dir DIR`): a short pymavlink flight
//! (GUIDED, arm, a depth target) against the embedded simulator at 20x, then the daemon is stopped
//! and pymavlink reads the `.tlog` while Python's csv module reads the step CSV. See
//! tests/python/read_tlog.py for what is checked.

mod common;

use std::path::{Path, PathBuf};

use common::{run_python, DaemonProcess};

fn fresh_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("depthpilot-logs-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// The daemon on the embedded simulator at 20x, logging into `dir`.
fn start_logging(dir: &Path) -> DaemonProcess {
    DaemonProcess::start(
        "tcpin:127.0.0.1:0",
        &[
            "--vehicle",
            "sim:",
            "--speedup",
            "20",
            "--no-state",
            "--log-dir",
            dir.to_str().expect("utf-8 path"),
        ],
    )
}

fn start_and_fly(dir: &Path, seconds: &str) -> DaemonProcess {
    let daemon = start_logging(dir);
    let (ok, output) = run_python(
        "read_tlog.py",
        &[
            "fly",
            "--url",
            &daemon.url(),
            "--target",
            "1.0",
            "--seconds",
            seconds,
            "--speedup",
            "20",
        ],
    );
    println!("{output}");
    assert!(ok, "the flight failed:\n{output}");
    daemon
}

fn check_logs(dir: &Path, killed: bool) {
    let mut args = vec![
        "check",
        "--dir",
        dir.to_str().expect("utf-8 path"),
        "--target",
        "1.0",
    ];
    if killed {
        args.push("--killed");
    }
    let (ok, output) = run_python("read_tlog.py", &args);
    println!("{output}");
    assert!(ok, "read_tlog.py check failed:\n{output}");
    assert!(output.contains("PASS"), "the script reports PASS");
}

#[test]
fn sigterm_leaves_a_complete_tlog_and_step_csv() {
    let dir = fresh_dir("term");
    let mut daemon = start_and_fly(&dir, "60");
    assert_eq!(daemon.terminate(), Some(0), "SIGTERM gives a clean exit 0");
    check_logs(&dir, false);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sigkill_leaves_logs_readable_up_to_the_last_flush() {
    let dir = fresh_dir("kill");
    let mut daemon = start_and_fly(&dir, "40");
    // Mid-stream: the writer is flushing once a second while frames keep coming.
    std::thread::sleep(std::time::Duration::from_millis(1500));
    daemon.child.kill().expect("SIGKILL");
    daemon.child.wait().expect("reap");
    check_logs(&dir, true);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A small tmpfs mounted for one test (unmounted on drop), or None where mounting is not
/// allowed (not root).
struct SmallDisk(PathBuf);

impl SmallDisk {
    fn mount(name: &str, size: &str) -> Option<SmallDisk> {
        let dir = fresh_dir(name);
        std::fs::create_dir_all(&dir).expect("mount point");
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir)
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            eprintln!("skipped: cannot mount a tmpfs here (needs root)");
            return None;
        }
        Some(SmallDisk(dir))
    }

    /// Writes until the disk is full.
    fn fill(&self) {
        use std::io::Write;
        let mut f = std::fs::File::create(self.0.join("filler")).expect("filler");
        while f.write_all(&[0u8; 4096]).is_ok() {}
        let _ = f.sync_all();
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).status();
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn logs_on_a_full_disk_stop_the_start_and_leave_no_files() {
    let Some(disk) = SmallDisk::mount("full", "64k") else {
        return;
    };
    let logs = disk.0.join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    disk.fill();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_depthpilot"))
        .args(["run", "--vehicle", "sim:", "--no-state", "--quiet"])
        .args(["--gcs", "udpin:127.0.0.1:0", "--log-dir"])
        .arg(&logs)
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("cannot create logs"), "{err}");
    let left: Vec<_> = std::fs::read_dir(&logs).unwrap().collect();
    assert!(left.is_empty(), "no empty log files left: {left:?}");
}

#[test]
fn a_disk_that_fills_mid_run_is_told_to_the_gcs_and_the_run_goes_on() {
    use std::io::Read;
    let Some(disk) = SmallDisk::mount("fills", "256k") else {
        return;
    };
    let mut daemon = start_logging(&disk.0);
    let addr = daemon.gcs.trim_start_matches("tcpin:").to_string();
    let mut stream = std::net::TcpStream::connect(&addr).expect("connect");
    stream
        .set_read_timeout(Some(std::time::Duration::from_millis(200)))
        .unwrap();
    let mut parser = depthpilot_link::FrameParser::new();
    let (mut told_at, mut heartbeats_after) = (None, 0);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    let mut buf = [0u8; 4096];
    while std::time::Instant::now() < deadline && heartbeats_after < 3 {
        if let Ok(n) = stream.read(&mut buf) {
            parser.push(&buf[..n]);
        }
        while let Some(frame) = parser.next_frame() {
            match frame.message {
                mavlink::dialects::ardupilotmega::MavMessage::STATUSTEXT(s) => {
                    let text = String::from_utf8_lossy(&s.text[..]).into_owned();
                    if text.contains("Logs stopped") {
                        println!("STATUSTEXT {}", text.trim_end_matches('\0'));
                        told_at.get_or_insert(std::time::Instant::now());
                    }
                }
                mavlink::dialects::ardupilotmega::MavMessage::HEARTBEAT(_) if told_at.is_some() => {
                    heartbeats_after += 1;
                }
                _ => {}
            }
        }
    }
    assert!(told_at.is_some(), "the GCS was told the logs stopped");
    assert!(heartbeats_after >= 3, "the daemon keeps running");
    assert_eq!(daemon.terminate(), Some(0), "and stops cleanly");
}

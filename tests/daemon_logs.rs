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

fn start_and_fly(dir: &Path, seconds: &str) -> DaemonProcess {
    let daemon = DaemonProcess::start(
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
    );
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

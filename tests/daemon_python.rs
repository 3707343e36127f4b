//! The real `depthpilot` binary driven by real clients (pymavlink, MAVProxy) as users drive it,
//! against the embedded simulator at 10x speed-up. Telemetry goes out once per control step of
//! vehicle time: at 20x that was 11,000 messages a second, and the script's reader fell seconds
//! behind on a busy 2-core box (a 3 s wait for a STATUSTEXT timed out); at 10x it passed 3 of 3
//! beside two busy loops.

mod common;

use common::{run_python, workspace, DaemonProcess};

#[test]
fn pymavlink_session_params_mission_modes_setpoints_and_bad_input() {
    let mut daemon = DaemonProcess::start(
        "tcpin:127.0.0.1:0",
        &["--vehicle", "sim:", "--speedup", "10", "--no-state"],
    );
    let mission = workspace().join("mission/triangle.waypoints");
    let (ok, output) = run_python(
        "daemon_flight.py",
        &[
            "--url",
            &daemon.url(),
            "--mission",
            mission.to_str().unwrap(),
            "--speedup",
            "10",
        ],
    );
    println!("{output}");
    assert!(ok, "daemon_flight.py failed:\n{output}");
    assert_eq!(daemon.terminate(), Some(0), "SIGTERM gives a clean exit 0");
}

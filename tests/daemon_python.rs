//! The real `depthpilot` binary driven by real clients (pymavlink, MAVProxy) as users drive it,
//! against the embedded simulator at 20x speed-up.

mod common;

use common::{run_python, workspace, DaemonProcess};

#[test]
fn pymavlink_session_params_mission_modes_setpoints_and_bad_input() {
    let mut daemon = DaemonProcess::start(
        "tcpin:127.0.0.1:0",
        &["--vehicle", "sim:", "--speedup", "20", "--no-state"],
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
            "20",
        ],
    );
    println!("{output}");
    assert!(ok, "daemon_flight.py failed:\n{output}");
    assert_eq!(daemon.terminate(), Some(0), "SIGTERM gives a clean exit 0");
}

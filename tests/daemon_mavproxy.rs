//! MAVProxy, a real ground station, drives the real `depthpilot` binary headless: `param set` and
//! `wp load` of the paper's triangle (QGC WPL 110); pymavlink then reads both back after MAVProxy
//! has left the link. See tests/python/mavproxy_session.py.

mod common;

use common::{run_python, workspace, DaemonProcess};

#[test]
fn mavproxy_wp_load_and_param_set_non_interactive() {
    // Real time, as MAVProxy flies a vehicle. Telemetry goes out once per control step of vehicle
    // time, so at speed-up 10 it is 5,600 messages a second: MAVProxy fell seconds behind on a
    // busy 2-core box and answered mission requests too late (an upload cancelled after 8 s).
    let mut daemon = DaemonProcess::start(
        "tcpin:127.0.0.1:0",
        &["--vehicle", "sim:", "--speedup", "1", "--no-state"],
    );
    let mission = workspace().join("mission/triangle.waypoints");
    let (ok, output) = run_python(
        "mavproxy_session.py",
        &[
            "--url",
            &daemon.url(),
            "--mission",
            mission.to_str().expect("utf-8 path"),
        ],
    );
    println!("{output}");
    assert!(ok, "mavproxy_session.py failed:\n{output}");
    assert!(output.contains("PASS"), "the script reports PASS");
    assert_eq!(daemon.terminate(), Some(0), "SIGTERM gives a clean exit 0");
}

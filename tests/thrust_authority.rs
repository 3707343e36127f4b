//! THR_FULL black-box: the real daemon against the bundled simulator served on TCP, the vehicle's
//! JS_THR_GAIN read with pymavlink before and after the daemon ran.

mod common;

use std::process::Command;
use std::time::Duration;

use depthpilot_sim::SimConfig;

fn js_thr_gain(addr: std::net::SocketAddr) -> f64 {
    let (ok, text) =
        common::run_python("vehicle_param.py", &[&format!("tcp:{addr}"), "JS_THR_GAIN"]);
    assert!(ok, "{text}");
    text.split_whitespace()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no value in {text:?}"))
}

/// Runs the daemon on the vehicle for a few seconds (long enough to connect, read and set the
/// gain), then stops it cleanly (SIGTERM) or not (SIGKILL).
fn fly(addr: std::net::SocketAddr, extra: &[&str], clean: bool) {
    let vehicle = format!("tcpout:{addr}");
    let mut args = vec!["--vehicle", vehicle.as_str(), "--no-state"];
    args.extend_from_slice(extra);
    let mut daemon = common::DaemonProcess::start("tcpin:127.0.0.1:0", &args);
    std::thread::sleep(Duration::from_secs(5));
    if clean {
        assert_eq!(daemon.terminate(), Some(0));
    } else {
        let _ = Command::new("kill")
            .args(["-KILL", &daemon.child.id().to_string()])
            .status();
        let _ = daemon.child.wait();
    }
    // The simulator notices the closed client before the next one connects.
    std::thread::sleep(Duration::from_millis(500));
}

#[test]
fn thr_full_sets_js_thr_gain_for_the_pilot_gain_and_restores_it_on_a_clean_exit() {
    let addr = common::served_sim(SimConfig::new(5), 1.0);
    assert_eq!(js_thr_gain(addr), 1.0, "ArduSub's default");
    // THR_FULL 0: the vehicle's value is left alone.
    fly(addr, &["--param", "THR_FULL=0"], false);
    assert_eq!(js_thr_gain(addr), 1.0);
    // Default (THR_FULL 1), clean exit: set while flying, then restored.
    fly(addr, &[], true);
    assert_eq!(js_thr_gain(addr), 1.0, "restored at SIGTERM");
    // Killed: nothing restores it, which shows what the daemon had set: 1 / pilot gain 0.5.
    fly(addr, &[], false);
    assert_eq!(js_thr_gain(addr), 2.0, "set at connect");
}

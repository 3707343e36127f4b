//! The failsafes black-box: the real `depthpilot` binary against its embedded simulator at 10x,
//! with the simulator's fault schedule given by `--sim-param`, driven by a pymavlink ground
//! station (tests/python/daemon_failsafes.py): GCS heartbeat lost, depth frozen, vehicle link
//! closed. Each must give its action with a STATUSTEXT, and clear.

mod common;

use common::{run_python, DaemonProcess};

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

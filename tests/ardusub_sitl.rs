//! `depthpilot experiment ardusub` and the daemon against the real ArduSub firmware (SITL),
//! whose `run.sh` the test command passes in `DEPTHPILOT_ARDUSUB` when it is present. Without it
//! the flight test says it was skipped and passes; the bad-input contract is checked always.

mod common;

use std::process::Command;

use common::{depthpilot_text, json_report, tempdir};

/// The SITL's run.sh, or None (and a clear note) when absent.
fn sitl() -> Option<String> {
    match std::env::var("DEPTHPILOT_ARDUSUB") {
        Ok(path) if !path.is_empty() => Some(path),
        _ => {
            eprintln!("skipped: no ArduSub SITL (DEPTHPILOT_ARDUSUB unset)");
            None
        }
    }
}

/// Exit code 2 with a one-line message containing `needle`.
fn refused_with(args: &[&str], needle: &str) {
    let (code, _, err) = depthpilot_text(args);
    assert_eq!(code, 2, "{args:?}: {err}");
    assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
    assert!(err.contains(needle), "{args:?}: {err}");
}

#[test]
fn experiment_ardusub_refuses_bad_input_before_booting_anything() {
    // No --sitl and no DEPTHPILOT_ARDUSUB: says how to point it at the SITL.
    let out = Command::new(env!("CARGO_BIN_EXE_depthpilot"))
        .args(["experiment", "ardusub"])
        .env_remove("DEPTHPILOT_ARDUSUB")
        .output()
        .expect("run depthpilot");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--sitl") && err.contains("DEPTHPILOT_ARDUSUB"),
        "{err}"
    );
    refused_with(
        &["experiment", "ardusub", "--sitl", "/nonexistent/run.sh"],
        "is not a file",
    );
    // Any existing file passes the path check, so the other checks are reached without a SITL.
    let file = env!("CARGO_BIN_EXE_depthpilot");
    let base = ["experiment", "ardusub", "--sitl", file];
    let with = |extra: &[&'static str]| -> Vec<&str> {
        base.iter().copied().chain(extra.iter().copied()).collect()
    };
    refused_with(&with(&["--speedup", "0"]), "--speedup");
    refused_with(&with(&["--speedup", "NaN"]), "--speedup");
    refused_with(&with(&["--profiles", "step,square"]), "square");
    refused_with(&with(&["--controllers", "pid"]), "pid");
    refused_with(&with(&["--duration", "1"]), "--duration");
    refused_with(&with(&["--param", "MPC_NOPE=1"]), "MPC_NOPE");
    refused_with(&with(&["--param", "MPC_TC=-1"]), "MPC_TC");
    refused_with(&with(&["--depthpilot-mode", "loiter"]), "--depthpilot-mode");
    // The paper experiment does not take the ArduSub options.
    refused_with(
        &["experiment", "paper", "--sitl", file],
        "experiment ardusub only",
    );
    refused_with(
        &["experiment", "paper", "--depthpilot-mode", "auto"],
        "experiment ardusub only",
    );
}

#[test]
fn depthpilot_flies_a_guided_step_on_ardusub_sitl_and_keeps_it_in_manual() {
    let Some(sitl) = sitl() else {
        return;
    };
    let out_dir = tempdir("ardusub-step");
    let out = Command::new(env!("CARGO_BIN_EXE_depthpilot"))
        .args(["experiment", "ardusub", "--sitl", &sitl, "--speedup", "5"])
        .args(["--profiles", "step", "--controllers", "depthpilot"])
        .args(["--duration", "60", "--json", "--out"])
        .arg(&out_dir)
        .output()
        .expect("run depthpilot");
    eprintln!("{}", String::from_utf8_lossy(&out.stderr));
    let report = json_report(&out);
    let run = &report["runs"][0];
    eprintln!("{run}");
    assert_eq!(run["controller"], "depthpilot");
    // Connected, armed (retried while ArduSub refuses, with its reason shown), and ArduSub stayed
    // in MANUAL the whole time depthpilot flew it.
    let attempts = run["arm_attempts"].as_u64().unwrap();
    assert!(attempts >= 1, "{run}");
    if attempts > 1 {
        assert!(
            !run["arm_refusals"].as_array().unwrap().is_empty(),
            "retried without a reason: {run}"
        );
    }
    assert_eq!(run["manual_kept"], true, "{run}");
    assert_eq!(run["vehicle_modes"], serde_json::json!([19]), "{run}");
    // Scored on ArduSub's LOCAL_POSITION_NED at the rate the observer asked for.
    assert!(run["rate_hz"].as_f64().unwrap() > 15.0, "{run}");
    // The hold at 1 m, then the 1 m step tracked: within 10 cm of 2 m over the last 5 s.
    let hold_mae = run["hold_mae_m"].as_f64().unwrap();
    assert!(hold_mae < 0.1, "hold at 1 m: MAE {hold_mae} m");
    let csv = std::fs::read_to_string(out_dir.join("ardusub_step_depthpilot.csv")).unwrap();
    let tail: Vec<f64> = csv
        .lines()
        .skip(1)
        .filter_map(|l| {
            let cols: Vec<f64> = l.split(',').filter_map(|c| c.parse().ok()).collect();
            (cols.len() == 4 && cols[0] >= 55.0).then_some(cols[3].abs())
        })
        .collect();
    assert!(tail.len() > 50, "{} samples in the last 5 s", tail.len());
    let mean = tail.iter().sum::<f64>() / tail.len() as f64;
    assert!(mean < 0.1, "after the step: mean |error| {mean} m");
    assert!(out_dir.join("ardusub_step.svg").exists());
    let _ = std::fs::remove_dir_all(&out_dir);
}

#[test]
fn depthpilot_flies_an_uploaded_sinusoid_mission_in_auto_on_ardusub_sitl() {
    let Some(sitl) = sitl() else {
        return;
    };
    let out_dir = tempdir("ardusub-auto");
    let out = Command::new(env!("CARGO_BIN_EXE_depthpilot"))
        .args(["experiment", "ardusub", "--sitl", &sitl, "--speedup", "5"])
        .args(["--profiles", "sinusoid", "--controllers", "depthpilot"])
        .args(["--depthpilot-mode", "auto", "--param", "DEPTH_SOURCE=3"])
        .args(["--duration", "30", "--json", "--out"])
        .arg(&out_dir)
        .output()
        .expect("run depthpilot");
    let err = String::from_utf8_lossy(&out.stderr);
    eprintln!("{err}");
    let report = json_report(&out);
    let run = &report["runs"][0];
    eprintln!("{run}");
    assert_eq!(run["mode"], "auto", "{run}");
    assert_eq!(run["manual_kept"], true, "{run}");
    // The daemon took the mission over its GCS link and flew it in AUTO to its end.
    assert!(err.contains("Mission accepted"), "{err}");
    assert!(err.contains("Mode AUTO"), "{err}");
    assert!(err.contains("Mission complete"), "{err}");
    // Scored from MISSION_START: the mission's own sinusoid, tracked within centimetres.
    let mae = run["mae_m"].as_f64().unwrap();
    assert!(mae < 0.03, "MAE {mae} m");
    let _ = std::fs::remove_dir_all(&out_dir);
}

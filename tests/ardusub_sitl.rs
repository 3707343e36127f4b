//! `depthpilot experiment ardusub` and the daemon against the real ArduSub firmware (SITL),
//! whose `run.sh` the test command passes in `DEPTHPILOT_ARDUSUB` when it is present. Without it
//! the flight test says it was skipped and passes; the bad-input contract is checked always.

mod common;

use std::process::Command;

use common::{autotune_args, depthpilot_text, json_report, run_python, tempdir, DaemonProcess};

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
    refused_with(
        &with(&["--config", "/nonexistent/vehicle.toml"]),
        "vehicle.toml",
    );
    let dir = tempdir("ardusub-config");
    let bad_config = dir.join("bad.toml");
    std::fs::write(&bad_config, "MPC_NOPE = 1\n").unwrap();
    let bad = bad_config.to_str().unwrap();
    refused_with(
        &["experiment", "ardusub", "--sitl", file, "--config", bad],
        "MPC_NOPE",
    );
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

/// `experiment ardusub` of depthpilot flying `profile` for `duration` s on SITL at 5x, with
/// `extra`, its files in `out_dir`: the JSON report and what it printed on stderr.
fn fly_depthpilot(
    sitl: &str,
    profile: &str,
    duration: u32,
    extra: &[&str],
    out_dir: &std::path::Path,
) -> (serde_json::Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_depthpilot"))
        .args(["experiment", "ardusub", "--sitl", sitl, "--speedup", "5"])
        .args(["--profiles", profile, "--controllers", "depthpilot"])
        .args(extra)
        .args(["--duration", &duration.to_string(), "--json", "--out"])
        .arg(out_dir)
        .output()
        .expect("run depthpilot");
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    eprintln!("{err}");
    let report = json_report(&out);
    eprintln!("{}", report["runs"][0]);
    (report, err)
}

#[test]
fn depthpilot_flies_a_guided_step_on_ardusub_sitl_and_keeps_it_in_manual() {
    let Some(sitl) = sitl() else {
        return;
    };
    let out_dir = tempdir("ardusub-step");
    // The shipped BlueROV2 config: the defaults are UVIC-I's (135 kg), and on this 9 kg vehicle
    // they held 10-18 cm shallow of the target in a slow swing.
    let config = shipped_config();
    let extra: Vec<&str> = config.iter().map(String::as_str).collect();
    let (report, _) = fly_depthpilot(&sitl, "step", 60, &extra, &out_dir);
    let run = &report["runs"][0];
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

/// `--config` with the shipped BlueROV2 config (what autotune chose on ArduSub SITL; the
/// daemon's defaults are tuned for UVIC-I).
fn shipped_config() -> [String; 2] {
    let path = common::workspace().join("config/bluerov2-ardusub.toml");
    ["--config".to_string(), path.to_str().unwrap().to_string()]
}

#[test]
fn depthpilot_flies_an_uploaded_sinusoid_mission_in_auto_on_ardusub_sitl() {
    let Some(sitl) = sitl() else {
        return;
    };
    let out_dir = tempdir("ardusub-auto");
    let config = shipped_config();
    let mut extra = vec!["--depthpilot-mode", "auto"];
    extra.extend(config.iter().map(String::as_str));
    let (report, err) = fly_depthpilot(&sitl, "sinusoid", 30, &extra, &out_dir);
    let run = &report["runs"][0];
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

/// A fresh ArduSub SITL boot on its own instance, killed on drop.
struct Sitl {
    child: std::process::Child,
    port: u16,
}

impl Sitl {
    /// Boots on instance `base` + (pid mod 50): tests of this file running at once take
    /// different bases.
    fn boot(run_sh: &str, speedup: &str, base: u32) -> Sitl {
        let instance = base + std::process::id() % 50;
        let dir = tempdir(&format!("ardusub-autotune-{instance}"));
        let child = Command::new(run_sh)
            .args(["-I", &instance.to_string(), "--speedup", speedup, "--dir"])
            .arg(dir.join("sitl"))
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("start ArduSub SITL");
        Sitl {
            child,
            port: 5760 + 10 * instance as u16,
        }
    }
}

impl Drop for Sitl {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// autotune on ArduSub SITL: right after boot ArduSub refuses to arm and autotune says why
/// (exit 1, nothing written); then the whole run: it waits for the EKF's LOCAL_POSITION_NED,
/// excites, identifies through the quadratic thrust curve, tunes, verifies and writes a config
/// in ArduSub's own depth frame.
#[test]
fn autotune_checks_and_tunes_on_ardusub_sitl() {
    let Some(run_sh) = sitl() else {
        return;
    };
    // The excitation's holds run on the wall clock: real time.
    let sitl = Sitl::boot(&run_sh, "1", 40);
    let vehicle = format!("tcpout:127.0.0.1:{}", sitl.port);
    let dir = tempdir("ardusub-autotune");
    let config = dir.join("ardusub.toml");
    let args = autotune_args(&vehicle, &config, &["--arm-timeout", "1", "--quiet"]);
    let (mut code, _, mut err) = depthpilot_text(&args);
    if err.contains("no vehicle heartbeat") {
        // A boot slow under load: once more.
        (code, _, err) = depthpilot_text(&args);
    }
    eprintln!("{err}");
    assert_eq!(code, 1, "{err}");
    let last = err.trim().lines().last().unwrap_or_default();
    assert!(last.contains("not armed"), "{err}");
    assert!(!config.exists());
    // The whole run.
    let record = dir.join("excitation.tlog");
    let args = autotune_args(
        &vehicle,
        &config,
        &["--record", record.to_str().unwrap(), "--json"],
    );
    let (code, out, err) = depthpilot_text(&args);
    eprintln!("{err}\n{out}");
    // The checks, the excitation, the identification (validated on 10 s segments when the
    // open-loop simulation of a near-integrating heave drifts), the tuning and the verification
    // pass on ArduSub: a fast, well-damped step (chosen on tracking alone it took 4.5 s with
    // 49 % overshoot), in ArduSub's frame, with the quadratic drag in the prediction.
    assert_eq!(code, 0, "{err}");
    let j: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(j["depth_source"], "LOCAL_POSITION_NED", "{j}");
    let v = &j["verification"];
    assert!(v["settling_s"].as_f64().unwrap() <= 3.0, "{j}");
    assert!(v["overshoot_percent"].as_f64().unwrap() < 10.0, "{j}");
    let text = std::fs::read_to_string(&config).unwrap();
    assert!(text.contains("DEPTH_SOURCE = 3"), "{text}");
    assert!(text.contains("THR_EXPO = 1"), "{text}");
    assert!(text.contains("MDL_DRAGQ = "), "{text}");
    // The excitation flew in ArduSub's own frame at a rate worth fitting, and through the
    // quadratic curve it gives SITL's quadratic drag and a short lag.
    let mut fit = vec!["identify", record.to_str().unwrap(), "--json"];
    fit.extend(["--depth-source", "local", "--expo", "1", "--fmax", "103"]);
    fit.extend(["--deadband", "0.0625"]);
    let (code, out, err) = depthpilot_text(&fit);
    assert_eq!(code, 0, "{err}");
    let j: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    eprintln!("{j}");
    assert!(
        j["source"].as_str().unwrap().contains("LOCAL_POSITION_NED"),
        "{j}"
    );
    assert!(j["f_q"].as_f64().unwrap() < -30.0, "{j}");
    let delay = j["lag_s"].as_f64().unwrap() + j["delay_s"].as_f64().unwrap();
    assert!(delay < 0.2, "{j}");
    assert!(j["r2"].as_f64().unwrap() > 0.99, "{j}");
}

/// The daemon on ArduSub with the bundled model (UVIC-I's) tells the operator once to run
/// autotune or load the shipped BlueROV2 config; with that config it says nothing.
#[test]
fn on_ardusub_sitl_the_bundled_model_hints_at_autotune_and_the_shipped_config_does_not() {
    let Some(run_sh) = sitl() else {
        return;
    };
    let sitl = Sitl::boot(&run_sh, "5", 140);
    let vehicle = format!("tcpout:127.0.0.1:{}", sitl.port);
    let config = common::workspace().join("config/bluerov2-ardusub.toml");
    let config = config.to_str().unwrap();
    for (args, expect) in [
        (vec!["--vehicle", &vehicle, "--no-state"], "hint"),
        (
            vec!["--vehicle", &vehicle, "--no-state", "--config", config],
            "none",
        ),
    ] {
        let mut daemon = DaemonProcess::start("tcpin:127.0.0.1:0", &args);
        // The first daemon also waits for SITL's boot.
        let (ok, output) = run_python(
            "daemon_model_hint.py",
            &[
                "--url",
                &daemon.url(),
                "--expect",
                expect,
                "--seconds",
                "60",
            ],
        );
        println!("{output}");
        assert!(ok, "{expect}: daemon_model_hint.py failed:\n{output}");
        let logged = daemon.lines_with("depthpilot autotune").len();
        assert_eq!(
            logged,
            usize::from(expect == "hint"),
            "logged once or not at all"
        );
        assert_eq!(daemon.terminate(), Some(0));
    }
}

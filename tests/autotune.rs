//! `depthpilot autotune`: the whole chain on the bundled simulator's BlueROV2 preset (checks,
//! excitation, identification through the quadratic thrust curve, tuning in simulation, the
//! verification flight, the written config and the state `--apply` saves), and each refusal.

mod common;

use common::{
    assert_refused, autotune_args, depthpilot_text, persisted_params, tempdir, ARDUSUB_THRUST,
};
use depthpilot::params::ParamId;

/// The real-time test below (a served simulator on the wall clock) must not share the cores with
/// the simulation stage of the others (which takes every core): under that load its vehicle's
/// depth stream stalled and the excitation aborted on the depth failsafe.
static REAL_TIME: std::sync::RwLock<()> = std::sync::RwLock::new(());

fn autotune(extra: &[&str]) -> (i32, String, String) {
    let _shared = REAL_TIME.read().unwrap_or_else(|e| e.into_inner());
    let mut args = vec![
        "autotune",
        "--vehicle",
        "sim:",
        "--sim-vehicle",
        "bluerov2",
        "--duration",
        "60",
    ];
    args.extend(ARDUSUB_THRUST);
    args.extend(extra);
    depthpilot_text(&args)
}

fn value(text: &str, name: &str) -> Option<f64> {
    text.lines().find_map(|l| {
        let (k, v) = l.split_once('=')?;
        (k.trim() == name).then(|| v.trim().parse().ok())?
    })
}

#[test]
fn whole_chain_on_the_bluerov2_preset_writes_a_verified_config() {
    let dir = tempdir("autotune-write");
    let config = dir.join("bluerov2.toml");
    let (code, out, err) = autotune(&["--write", config.to_str().unwrap(), "--no-state", "--json"]);
    assert_eq!(code, 0, "{err}");
    let j: serde_json::Value =
        serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"));
    // The preset: 5.5 kg, quadratic drag 66 N s^2/m^2, 0.05 s lag, 0.1 s sensor delay.
    let m = &j["model"];
    let num = |k: &str| m[k].as_f64().unwrap_or_else(|| panic!("{k}: {j}"));
    assert!((4.0..8.0).contains(&num("m_z")), "{j}");
    assert!(num("f_q") < -40.0, "{j}");
    assert!(
        (0.08..0.25).contains(&(num("lag_s") + num("delay_s"))),
        "{j}"
    );
    assert_eq!(j["depth_source"], "LOCAL_POSITION_NED", "{j}");
    // Verified inside the stated bounds: the vehicle flies as the identified model predicts.
    let v = &j["verification"];
    let predicted = j["predicted"]["sine_mae_m"].as_f64().unwrap();
    let mae = v["sine_mae_m"].as_f64().unwrap();
    assert!(v["settling_s"].as_f64().unwrap() <= 10.0, "{j}");
    // Tuned for a fast, well-damped step as well as tracking (on ArduSub SITL the settings
    // chosen on tracking alone took 4.5 s with 49 % overshoot).
    assert!(v["settling_s"].as_f64().unwrap() <= 3.0, "{j}");
    assert!(v["overshoot_percent"].as_f64().unwrap() < 10.0, "{j}");
    assert!(mae <= 0.08 && mae <= 2.0 * predicted + 0.005, "{j}");
    // Every stage reported its wall time.
    for stage in [
        "excite_wall_s",
        "identify_wall_s",
        "tune_wall_s",
        "verify_wall_s",
    ] {
        assert!(j["stages"][stage].as_f64().is_some(), "{stage}: {j}");
    }
    // The config loads as `depthpilot run --config` loads it and carries the vehicle's settings.
    let text = std::fs::read_to_string(&config).unwrap();
    let loaded = depthpilot::params::file::load_config(&config, &[])
        .unwrap_or_else(|e| panic!("{e}: {text}"));
    let get = |id: ParamId| {
        loaded
            .params
            .iter()
            .find(|(i, _)| *i == id)
            .map(|(_, v)| *v)
            .unwrap_or_else(|| panic!("{}: {text}", id.name()))
    };
    assert_eq!(get(ParamId::DEPTH_SOURCE), 3.0, "{text}");
    assert_eq!(get(ParamId::THR_EXPO), 1.0, "{text}");
    assert_eq!(get(ParamId::MPC_MODEL), 1.0, "{text}");
    assert!(value(&text, "MDL_MZ").is_some(), "{text}");
    // The quadratic drag goes into the prediction; full thrust, the horizon in seconds.
    assert!(get(ParamId::MDL_DRAGQ) > 40.0, "{text}");
    assert_eq!(get(ParamId::MPC_U_MAX), 103.0, "{text}");
    assert!(get(ParamId::MPC_HORIZON) > 0.0, "{text}");
}

#[test]
fn apply_saves_the_settings_in_the_state_directory_run_loads() {
    let dir = tempdir("autotune-apply");
    let (code, out, err) = autotune(&["--apply", "--state-dir", dir.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("params.state"), "{out}");
    let store = persisted_params(&dir).unwrap_or_else(|| panic!("no params.state: {err}"));
    let p = store.snapshot();
    assert_eq!(p.thr_expo, 1.0);
    assert!(p.mdl_mz > 3.0 && p.mdl_mz < 9.0, "{}", p.mdl_mz);
}

/// A verification bound the flight cannot meet: refused after the flight, nothing written.
#[test]
fn a_verification_worse_than_the_bound_writes_nothing() {
    let dir = tempdir("autotune-bound");
    let config = dir.join("never.toml");
    let (code, _, err) = autotune(&[
        "--write",
        config.to_str().unwrap(),
        "--no-state",
        "--max-mae",
        "0.0001",
    ]);
    assert_eq!(code, 1, "{err}");
    let last = err.trim().lines().last().unwrap_or_default();
    assert!(
        last.contains("verification worse than the bound") && last.contains("--max-mae"),
        "{err}"
    );
    assert!(!config.exists());
}

#[test]
fn a_vehicle_that_will_not_arm_is_refused_with_its_reason() {
    let dir = tempdir("autotune-arm");
    let config = dir.join("never.toml");
    let (code, _, err) = autotune(&[
        "--write",
        config.to_str().unwrap(),
        "--no-state",
        "--sim-param",
        "SIM_ARM_WAIT=600",
        "--arm-timeout",
        "2",
    ]);
    assert_eq!(code, 1, "{err}");
    let last = err.trim().lines().last().unwrap_or_default();
    assert!(
        last.contains("autotune")
            && last.contains("not armed")
            && last.contains("vehicle says: Arm:"),
        "{err}"
    );
    assert!(!config.exists());
}

#[test]
fn bad_arguments_exit_2_with_one_line() {
    let w = ["--write", "/tmp/dp-autotune-never.toml"];
    for extra in [
        vec![],
        vec!["--write", "/tmp/x.toml", "--apply"],
        vec!["--apply", "--no-state"],
        vec![w[0], w[1], "--band", "0.2:2"],
        vec![w[0], w[1], "--band", "1:12"],
        vec![w[0], w[1], "--band", "2:1"],
        vec![w[0], w[1], "--max-mae", "nan"],
        vec![w[0], w[1], "--duration", "5"],
        vec![w[0], w[1], "--sim-vehicle", "submarine"],
        vec![w[0], w[1], "--param", "THR_EXPO=3"],
    ] {
        let mut args = vec!["autotune", "--vehicle", "sim:"];
        args.extend(extra);
        assert_refused(&args);
    }
    assert!(!std::path::Path::new(w[1]).exists());
}

/// The vehicle's HEARTBEAT custom_mode, read as a ground station on `address` (tcp).
fn vehicle_mode(address: &str) -> Option<u32> {
    use depthpilot_link::{FramedLink, LinkAddress};
    use mavlink::dialects::ardupilotmega::{MavMessage, MavType};
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let addr: LinkAddress = format!("tcpout:{address}").parse().unwrap();
        let mut link = FramedLink::open(&addr, 254, 190).await.ok()?;
        let deadline = tokio::time::Instant::now() + std::time::Duration::from_secs(10);
        while tokio::time::Instant::now() < deadline {
            let Ok(Ok(frame)) =
                tokio::time::timeout(std::time::Duration::from_secs(1), link.recv()).await
            else {
                continue;
            };
            if let MavMessage::HEARTBEAT(hb) = frame.message {
                if hb.mavtype != MavType::MAV_TYPE_GCS {
                    return Some(hb.custom_mode);
                }
            }
        }
        None
    })
}

/// Ctrl-C during the excitation of a vehicle on a real link (`depthpilot-sim` serving the
/// BlueROV2 preset): exit 1 saying so, nothing written, the vehicle left in MANUAL.
#[test]
fn ctrl_c_during_the_excitation_leaves_the_vehicle_in_manual_and_writes_nothing() {
    let _alone = REAL_TIME.write().unwrap_or_else(|e| e.into_inner());
    let sim = common::SimProcess::start(&["--vehicle", "bluerov2"]);
    let dir = tempdir("autotune-int");
    let config = dir.join("never.toml");
    let vehicle = format!("tcpout:{}", sim.address);
    let args = autotune_args(&vehicle, &config, &["--quiet"]);
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_depthpilot"))
        .args(&args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Connected, armed and exciting by now (the excitation lasts 90 s).
    std::thread::sleep(std::time::Duration::from_secs(12));
    let status = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("interrupted") && err.contains("neutral"),
        "{err}"
    );
    assert!(!config.exists());
    assert_eq!(vehicle_mode(&sim.address), Some(19), "{err}");
}

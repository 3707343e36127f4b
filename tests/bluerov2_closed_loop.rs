//! The daemon flying the simulator's BlueROV2 preset (a fast vehicle, quadratic thrusters) in
//! lockstep through encoded MAVLink: THR_FULL at connect, arming, a GUIDED depth step, the hold.

mod common;

use common::gcs::command;
use depthpilot::analysis::lockstep::Lockstep;
use depthpilot::autopilot::Mode;
use depthpilot::params::ParamStore;
use depthpilot_sim::{SimConfig, SimVehicle};
use mavlink::dialects::ardupilotmega::MavCmd;

/// Advances `seconds` with a 1 Hz GCS heartbeat; returns every 0.1 s the true depth in the frame
/// of the daemon's depth source (GLOBAL_POSITION_INT, its random datum included).
fn fly(rig: &mut Lockstep, seconds: f64) -> Vec<f64> {
    let mut depths = Vec::new();
    let steps = (seconds / 0.1).round() as usize;
    for i in 0..steps {
        if i % 10 == 0 {
            rig.gcs_send(&depthpilot::analysis::gcs_client::heartbeat());
        }
        rig.advance(0.1);
        depths.push(rig.sim.truth().z + rig.sim.gpi_offset());
    }
    depths
}

#[test]
fn daemon_steps_and_holds_depth_on_the_bluerov2_preset() {
    // The thrust chain of the preset (two 51.48 N thrusters, 25 us deadband) and a slow, damped
    // heave model (the preset's own 5.5 kg / 13 N s/m limit-cycles by +-0.4 m: the MPC's model
    // has no thruster lag yet); everything else at the daemon's defaults.
    let mut params = ParamStore::new();
    for (name, value) in [
        ("THR_FMAX", 102.96),
        ("THR_DEADBAND", 0.0625),
        ("MDL_MZ", 10.0),
        ("MDL_F", 30.0),
        ("MDL_FQ", 0.0),
        ("MPC_U_MAX", 25.0),
    ] {
        params.set(name, value).unwrap();
    }

    let mut rig = Lockstep::new(params, SimConfig::for_vehicle(11, SimVehicle::BlueRov2));
    fly(&mut rig, 3.0);
    // THR_FULL (default on): JS_THR_GAIN is 1 / pilot gain 0.5.
    assert_eq!(rig.sim.param("JS_THR_GAIN"), Some(2.0));
    rig.gcs_send(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
    fly(&mut rig, 1.0);
    assert!(rig.daemon.armed());
    rig.gcs_send(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 4.0));
    assert_eq!(rig.daemon.mode(), Mode::Guided);
    rig.gcs_send(&depthpilot::analysis::gcs_client::depth_target(1, 1.0));
    fly(&mut rig, 30.0);
    let target = 2.0;
    rig.gcs_send(&depthpilot::analysis::gcs_client::depth_target(1, target));
    let step = fly(&mut rig, 30.0);
    let hold = &step[step.len() - 100..];
    let mean = hold.iter().sum::<f64>() / hold.len() as f64;
    let spread = hold.iter().fold(0.0f64, |m, z| m.max((z - mean).abs()));
    let settle = step
        .iter()
        .rposition(|z| (z - target).abs() > 0.05)
        .map_or(0.0, |i| (i + 1) as f64 * 0.1);
    eprintln!(
        "1 m step: settled (5 cm) after {settle:.1} s; last 10 s mean {mean:.3} m, max deviation {spread:.3} m; {}",
        rig.daemon.status_line()
    );
    assert!((mean - target).abs() < 0.03, "held {mean}");
    assert!(spread < 0.05, "no limit cycle: {spread}");
    assert!(settle < 25.0, "settling {settle}");
}

/// The README's ArduSub settings before quadratic drag entered the prediction (linear drag fitted
/// near rest, a calm weight, 60 N).
const LINEAR_DRAG: [(&str, f64); 16] = [
    ("DEPTH_SOURCE", 3.0),
    ("THR_EXPO", 1.0),
    ("THR_FMAX", 103.0),
    ("THR_DEADBAND", 0.0625),
    ("MPC_MODEL", 1.0),
    ("MDL_MZ", 10.0),
    ("MDL_F", 20.0),
    ("MDL_FQ", 0.0),
    ("MDL_LAG", 0.1),
    ("MDL_DELAY", 0.1),
    ("MPC_TC", 0.05),
    ("MPC_HORIZON", 3.0),
    ("MPC_ALPHA_MODE", 0.0),
    ("MPC_ALPHA", 0.05),
    ("MPC_U_MAX", 60.0),
    ("MPC_DU_MAX", 15.0),
];

/// What changes with the quadratic drag in the prediction: README's ArduSub settings, except
/// the lag, which is the preset's 0.05 s here (SITL did best with 0.02 s).
const QUADRATIC_DRAG: [(&str, f64); 10] = [
    ("MDL_DRAGQ", 66.0),
    ("MDL_MZ", 6.0),
    ("MDL_F", 2.0),
    ("MDL_LAG", 0.05),
    ("MPC_TC", 0.02),
    ("MPC_M", 20.0),
    ("MPC_HORIZON", 1.5),
    ("MPC_ALPHA", 0.01),
    ("MPC_U_MAX", 100.0),
    ("MPC_DU_MAX", 12.0),
];

/// A GUIDED 1 m step (1 -> 2 m) on the BlueROV2 preset, scored in the frame the daemon holds
/// (LOCAL_POSITION_NED): settling to 5 cm [s], overshoot [m] and the std over the last 5 s [m].
fn step_1_to_2_m(settings: &[&[(&str, f64)]]) -> (f64, f64, f64) {
    let mut params = ParamStore::new();
    for (name, value) in settings.iter().flat_map(|s| s.iter()) {
        params.set(name, *value).unwrap();
    }
    let mut rig = Lockstep::new(params, SimConfig::for_vehicle(5, SimVehicle::BlueRov2));
    fly(&mut rig, 3.0);
    rig.gcs_send(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
    fly(&mut rig, 1.0);
    rig.gcs_send(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 4.0));
    rig.gcs_send(&depthpilot::analysis::gcs_client::depth_target(1, 1.0));
    fly(&mut rig, 20.0);
    rig.gcs_send(&depthpilot::analysis::gcs_client::depth_target(1, 2.0));
    let mut depths = Vec::new();
    for _ in 0..300 {
        rig.advance(0.05);
        depths.push(rig.sim.truth().z + rig.sim.ekf_offset());
    }
    let settle = depths
        .iter()
        .rposition(|z| (z - 2.0).abs() > 0.05)
        .map_or(0.0, |i| (i + 1) as f64 * 0.05);
    let overshoot = depths.iter().fold(0.0f64, |m, z| m.max(z - 2.0));
    let tail = &depths[depths.len() - 100..];
    let mean = tail.iter().sum::<f64>() / tail.len() as f64;
    let std = (tail.iter().map(|z| (z - mean).powi(2)).sum::<f64>() / tail.len() as f64).sqrt();
    (settle, overshoot, std)
}

#[test]
fn quadratic_drag_in_the_prediction_steps_fast_without_overshoot() {
    let (settle_lin, over_lin, std_lin) = step_1_to_2_m(&[&LINEAR_DRAG]);
    let (settle, over, std) = step_1_to_2_m(&[&LINEAR_DRAG, &QUADRATIC_DRAG]);
    // The same settings with the drag taken out of the prediction (linear drag at its value at
    // 0.5 m/s instead).
    let no_drag = [("MDL_DRAGQ", 0.0), ("MDL_F", 35.0)];
    let (settle_nd, over_nd, std_nd) = step_1_to_2_m(&[&LINEAR_DRAG, &QUADRATIC_DRAG, &no_drag]);
    eprintln!("same without MDL_DRAGQ: {settle_nd:.2} s, {over_nd:.3} m, {std_nd:.4} m");
    eprintln!(
        "linear drag: settled in {settle_lin:.2} s, overshoot {over_lin:.3} m, hold std {std_lin:.4} m; \
         quadratic drag: {settle:.2} s, {over:.3} m, {std:.4} m"
    );
    assert!(settle < 2.0, "settling {settle} s");
    assert!(settle < 0.7 * settle_lin, "{settle} vs {settle_lin} s");
    assert!(
        settle < 0.7 * settle_nd,
        "{settle} vs {settle_nd} s without the drag"
    );
    assert!(over < 0.03, "overshoot {over} m");
    assert!(std < 0.01, "no limit cycle: std {std} m");
}

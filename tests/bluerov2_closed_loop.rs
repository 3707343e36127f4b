//! The daemon flying the simulator's BlueROV2 preset (a fast vehicle, quadratic thrusters) in
//! lockstep through encoded MAVLink: THR_FULL at connect, arming, a GUIDED depth step, the hold.

use depthpilot::analysis::lockstep::Lockstep;
use depthpilot::autopilot::Mode;
use depthpilot::params::ParamStore;
use depthpilot_sim::{SimConfig, SimVehicle};
use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage};

fn command(command: MavCmd, p1: f32, p2: f32) -> MavMessage {
    depthpilot::analysis::gcs_client::command(1, command, p1, p2)
}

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

//! The daemon core flying the real simulator in lockstep, through encoded MAVLink frames:
//! modes, arming through the vehicle, depth setpoints, bumpless entry and the failsafes.

use depthpilot::autopilot::Mode;
use depthpilot::lockstep::Lockstep;
use depthpilot::params::ParamStore;
use depthpilot_sim::SimConfig;
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, MavState, MavType, COMMAND_LONG_DATA,
    HEARTBEAT_DATA, SET_POSITION_TARGET_GLOBAL_INT_DATA,
};

fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: mavlink::dialects::ardupilotmega::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn command(command: MavCmd, p1: f32, p2: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p1,
        param2: p2,
        command,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    })
}

fn depth_target(depth: f32) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
        alt: -depth,
        target_system: 1,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        type_mask: mavlink::dialects::ardupilotmega::PositionTargetTypemask::from_bits_truncate(
            0b1101_1111_1000,
        ),
        ..Default::default()
    })
}

/// The ACK results for `cmd` among the messages the GCS received.
fn acks(rig: &mut Lockstep, cmd: MavCmd) -> Vec<MavResult> {
    rig.take_gcs_messages()
        .into_iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == cmd => Some(a.result),
            _ => None,
        })
        .collect()
}

/// Advances while keeping a 1 Hz GCS heartbeat going.
fn fly(rig: &mut Lockstep, seconds: f64) {
    let mut left = seconds;
    while left > 0.0 {
        let dt = left.min(1.0);
        rig.gcs_send(&gcs_heartbeat());
        rig.advance(dt);
        left -= dt;
    }
}

fn rig() -> Lockstep {
    Lockstep::new(ParamStore::new(), SimConfig::new(7))
}

#[test]
fn arms_through_the_vehicle_holds_depth_and_steps_to_a_target() {
    let mut rig = rig();
    fly(&mut rig, 3.0);
    rig.take_gcs_messages();
    rig.gcs_send(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
    fly(&mut rig, 1.0);
    assert_eq!(
        acks(&mut rig, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
        vec![MavResult::MAV_RESULT_ACCEPTED]
    );
    assert!(rig.daemon.armed(), "the vehicle reports armed");
    // Dive in MANUAL isn't needed: GUIDED from the surface, then a 2 m target.
    rig.gcs_send(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 4.0));
    assert_eq!(
        acks(&mut rig, MavCmd::MAV_CMD_DO_SET_MODE),
        vec![MavResult::MAV_RESULT_ACCEPTED]
    );
    assert_eq!(rig.daemon.mode(), Mode::Guided);
    rig.gcs_send(&depth_target(2.0));
    fly(&mut rig, 60.0);
    let z = rig.sim.truth().z;
    eprintln!(
        "after 60 s GUIDED: depth {z:.3} m, status {}",
        rig.daemon.status_line()
    );
    assert!((z - 2.0).abs() < 0.05, "GUIDED 2 m target reached: {z}");
    // ALT_HOLD entry is bumpless: the depth moves less than 0.1 m over the next seconds.
    rig.gcs_send(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 2.0));
    assert_eq!(
        acks(&mut rig, MavCmd::MAV_CMD_DO_SET_MODE),
        vec![MavResult::MAV_RESULT_ACCEPTED]
    );
    let before = rig.sim.truth().z;
    let mut worst: f64 = 0.0;
    for _ in 0..50 {
        fly(&mut rig, 0.2);
        worst = worst.max((rig.sim.truth().z - before).abs());
    }
    assert!(worst < 0.1, "bumpless ALT_HOLD entry moved {worst} m");
}

#[test]
fn depth_modes_are_refused_without_depth_and_unknown_modes_unsupported() {
    let mut rig = rig();
    // Before any telemetry arrived.
    rig.gcs_send(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 2.0));
    assert_eq!(
        acks(&mut rig, MavCmd::MAV_CMD_DO_SET_MODE),
        vec![MavResult::MAV_RESULT_DENIED]
    );
    assert_eq!(rig.daemon.mode(), Mode::Manual);
    fly(&mut rig, 2.0);
    rig.take_gcs_messages();
    rig.gcs_send(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 16.0));
    assert_eq!(
        acks(&mut rig, MavCmd::MAV_CMD_DO_SET_MODE),
        vec![MavResult::MAV_RESULT_UNSUPPORTED]
    );
    // Disarmed selection of a depth mode is allowed (QGC's Start Mission sets GUIDED first).
    rig.gcs_send(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 2.0));
    assert_eq!(
        acks(&mut rig, MavCmd::MAV_CMD_DO_SET_MODE),
        vec![MavResult::MAV_RESULT_ACCEPTED]
    );
    rig.gcs_send(&command(MavCmd::MAV_CMD_DO_SET_MODE, 0.0, 2.0));
    assert_eq!(
        acks(&mut rig, MavCmd::MAV_CMD_DO_SET_MODE),
        vec![MavResult::MAV_RESULT_FAILED],
        "no custom-mode flag"
    );
    rig.gcs_send(&command(MavCmd::MAV_CMD_DO_TRIGGER_CONTROL, 0.0, 0.0));
    assert_eq!(
        acks(&mut rig, MavCmd::MAV_CMD_DO_TRIGGER_CONTROL),
        vec![MavResult::MAV_RESULT_UNSUPPORTED]
    );
}

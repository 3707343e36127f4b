//! The daemon core flying the real simulator in lockstep, through encoded MAVLink frames:
//! modes, arming through the vehicle, depth setpoints, bumpless entry and the failsafes.

mod common;

use common::gcs::{command, depth_target, gcs_heartbeat};
use depthpilot::analysis::lockstep::Lockstep;
use depthpilot::autopilot::Mode;
use depthpilot::params::ParamStore;
use depthpilot_sim::SimConfig;
use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage, MavResult};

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

fn gcs_header() -> mavlink::MavHeader {
    mavlink::MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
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

fn sticks(x: i16, y: i16, z: i16, r: i16, buttons: u16) -> MavMessage {
    MavMessage::MANUAL_CONTROL(mavlink::dialects::ardupilotmega::MANUAL_CONTROL_DATA {
        x,
        y,
        z,
        r,
        buttons,
        target: 1,
        ..Default::default()
    })
}

/// The MANUAL_CONTROL frames the daemon sent the vehicle since capture was last drained.
fn sent_to_vehicle(
    rig: &mut Lockstep,
) -> Vec<mavlink::dialects::ardupilotmega::MANUAL_CONTROL_DATA> {
    let mut parser = depthpilot_link::FrameParser::new();
    for (_, bytes) in rig.capture.as_mut().unwrap().drain(..) {
        parser.push(&bytes);
    }
    std::iter::from_fn(|| parser.next_frame())
        .filter(|f| f.header.system_id == 255)
        .filter_map(|f| match f.message {
            MavMessage::MANUAL_CONTROL(m) => Some(m),
            _ => None,
        })
        .collect()
}

/// The pilot's joystick: x, y, r and buttons pass through in every mode; in MANUAL z too, at once;
/// in ALT_HOLD a z stick outside the deadband moves the target at up to PILOT_SPEED.
#[test]
fn pilot_sticks_pass_through_and_move_the_depth_target() {
    let mut rig = rig();
    rig.capture = Some(Vec::new());
    fly(&mut rig, 3.0);
    rig.gcs_send(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
    fly(&mut rig, 1.0);
    sent_to_vehicle(&mut rig);
    // MANUAL: full control at once.
    rig.gcs_send(&sticks(120, -340, 300, 55, 0b101));
    let first = sent_to_vehicle(&mut rig).pop().expect("forwarded at once");
    assert_eq!(
        (first.x, first.y, first.z, first.r, first.buttons),
        (120, -340, 300, 55, 0b101)
    );
    let start = rig.sim.truth().z;
    for _ in 0..50 {
        rig.gcs_send(&sticks(120, -340, 300, 55, 0b101));
        fly(&mut rig, 0.1);
    }
    assert!(
        rig.sim.truth().z > start + 0.05,
        "z = 300 descends in MANUAL"
    );
    // A GCS other than SYSID_MYGCS is ignored, as ArduSub does.
    sent_to_vehicle(&mut rig);
    rig.gcs_send_as(245, 190, &sticks(0, 0, 1000, 0, 0));
    fly(&mut rig, 0.3);
    assert!(sent_to_vehicle(&mut rig).iter().all(|m| m.z != 1000));
    // ALT_HOLD: the target moves with the stick, x/y/r/buttons still pass through.
    rig.gcs_send(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 2.0));
    fly(&mut rig, 2.0);
    let target_before = rig.daemon.last_step().unwrap().z_d;
    for _ in 0..50 {
        // Full down stick (z = 0) for 5 s: 0.2 m/s deeper at PILOT_SPEED's default.
        rig.gcs_send(&sticks(7, 8, 0, 9, 1));
        fly(&mut rig, 0.1);
    }
    let target_after = rig.daemon.last_step().unwrap().z_d;
    let moved = target_after - target_before;
    assert!(
        (0.8..=1.05).contains(&moved),
        "target moved down {moved} m in 5 s"
    );
    let last = sent_to_vehicle(&mut rig).pop().unwrap();
    assert_eq!((last.x, last.y, last.r, last.buttons), (7, 8, 9, 1));
    assert_ne!(
        last.z, 0,
        "in ALT_HOLD z is the MPC's thrust, not the stick"
    );
    // Inside the deadband the target stays.
    for _ in 0..30 {
        rig.gcs_send(&sticks(0, 0, 560, 0, 0));
        fly(&mut rig, 0.1);
    }
    assert_eq!(rig.daemon.last_step().unwrap().z_d, target_after);
}

/// A lockstep rig driven as `depthpilot run --vehicle sim:` drives it: real wall readings.
struct WallClocked {
    rig: Lockstep,
    wall: f64,
    last_beat: f64,
    speedup: f64,
}

impl WallClocked {
    /// Flies `sim_seconds`, one catch-up per `wall_step` of wall time, GCS heartbeats at 5 Hz.
    fn run(&mut self, sim_seconds: f64, wall_step: f64) {
        let end = self.rig.time() + sim_seconds;
        while self.rig.time() < end - 1e-9 {
            self.wall += wall_step;
            if self.wall - self.last_beat >= 0.2 {
                self.last_beat = self.wall;
                self.send(&gcs_heartbeat());
            }
            let slice = (wall_step * self.speedup).min(end - self.rig.time());
            self.rig.advance_with_wall(slice, Some(self.wall));
        }
    }

    fn send(&mut self, message: &MavMessage) {
        self.rig.gcs_receive(self.wall, &gcs_header(), message);
    }
}

#[test]
fn a_stalled_process_does_not_make_its_embedded_vehicle_stale() {
    // `depthpilot run --vehicle sim: --speedup 10`: the daemon's liveness clock is the real wall
    // clock, FS_DEPTH_TIMEOUT 1 s of vehicle time is 0.1 s of it. The process is not scheduled
    // for 0.4 s (a loaded machine), then catches up 2.5 s of simulated time at once.
    let speedup = 10.0;
    let mut f = WallClocked {
        rig: Lockstep::with_speedup(ParamStore::new(), SimConfig::new(7), speedup),
        wall: 0.0,
        last_beat: f64::NEG_INFINITY,
        speedup,
    };
    f.run(3.0, 0.005);
    f.send(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
    f.run(1.0, 0.005);
    f.send(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 2.0));
    f.run(5.0, 0.005);
    assert_eq!(f.rig.daemon.mode(), Mode::AltHold);
    f.rig.take_gcs_messages();
    // Stalls: each a catch-up of 4 s simulated after 0.4 s of wall, at varied phases of the
    // 50 Hz depth stream (the old failure needed a first slice without a sample).
    // Every other stall ends with a mode change that arrives before the catch-up: the depth is
    // still fresh on the rig's clock, so it is accepted.
    let mut seen = Vec::new();
    for k in 0..20 {
        if k % 2 == 1 {
            f.wall += 0.4;
            let mode = if k % 4 == 1 { 4.0 } else { 2.0 };
            f.send(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, mode));
            f.rig.advance_with_wall(4.0, Some(f.wall));
        } else {
            f.run(4.0, 0.4);
        }
        f.run(0.013 * f64::from(k), 0.005);
        seen.extend(f.rig.take_gcs_messages());
    }
    f.run(3.0, 0.005);
    seen.extend(f.rig.take_gcs_messages());
    let refused: Vec<_> = seen
        .iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_ACK(a) if a.result != MavResult::MAV_RESULT_ACCEPTED => {
                Some((a.command, a.result))
            }
            _ => None,
        })
        .collect();
    let texts: Vec<String> = seen
        .iter()
        .filter_map(|m| match m {
            MavMessage::STATUSTEXT(t) => Some(String::from_utf8_lossy(&t.text.to_vec()).into()),
            _ => None,
        })
        .collect();
    assert!(
        refused.is_empty(),
        "refused after a stall: {refused:?} {texts:?}"
    );
    assert!(
        !texts.iter().any(|t| t.contains("Failsafe")),
        "no failsafe from a stall: {texts:?}"
    );
    assert!(matches!(f.rig.daemon.mode(), Mode::AltHold | Mode::Guided));
}

#[test]
fn a_new_sysid_thismav_applies_at_restart_for_every_service() {
    // Found by the cargo-fuzz target gcs_bytes: commands used to follow the new id at once while
    // parameters and missions (and the links' framing) kept the old one.
    let mut rig = rig();
    fly(&mut rig, 2.0);
    rig.gcs_send(&depthpilot::analysis::gcs_client::param_set(
        1,
        "SYSID_THISMAV",
        5.0,
        mavlink::dialects::ardupilotmega::MavParamType::MAV_PARAM_TYPE_INT32,
    ));
    fly(&mut rig, 1.0);
    assert_eq!(rig.daemon.params().snapshot().sysid_thismav, 5, "stored");
    assert_eq!(rig.daemon.system_id(), 1, "in use until a restart");
    rig.take_gcs_messages();
    rig.gcs_send(&depthpilot::analysis::gcs_client::command(
        5,
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        0.0,
        0.0,
    ));
    fly(&mut rig, 0.5);
    assert!(
        acks(&mut rig, MavCmd::MAV_CMD_REQUEST_MESSAGE).is_empty(),
        "not ours yet"
    );
    rig.gcs_send(&command(MavCmd::MAV_CMD_REQUEST_MESSAGE, 0.0, 0.0));
    fly(&mut rig, 0.5);
    assert_eq!(
        acks(&mut rig, MavCmd::MAV_CMD_REQUEST_MESSAGE),
        vec![MavResult::MAV_RESULT_ACCEPTED]
    );
    rig.gcs_send(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 2.0));
    fly(&mut rig, 0.5);
    assert_eq!(
        rig.daemon.mode(),
        Mode::AltHold,
        "modes still answer to sysid 1"
    );
}

/// A GCS changing a parameter the controller does not depend on (a failsafe timeout) in flight
/// must not rebuild the controller: a rebuild drops the Kalman filter's disturbance estimate,
/// which is what holds a heavy vehicle up, and it has to be learnt again.
#[test]
fn an_unrelated_parameter_change_in_flight_keeps_the_controller_state() {
    let mut store = ParamStore::new();
    // A slow disturbance model: at the default EST_DIST_NOISE 20 the estimate wanders by a few N
    // in 0.2 s on its own, which would hide a reset.
    for (name, value) in [
        ("MPC_MODEL", 1.0),
        ("MPC_TC", 0.05),
        ("MPC_HORIZON", 4.0),
        ("EST_DIST_NOISE", 1.0),
    ] {
        store.set(name, value).unwrap();
    }
    let mut sim = SimConfig::new(7);
    sim.set_param("SIM_BUOY", 12.0).unwrap();
    let mut rig = Lockstep::new(store, sim);
    fly(&mut rig, 3.0);
    rig.gcs_send(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
    fly(&mut rig, 1.0);
    rig.gcs_send(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 4.0));
    rig.gcs_send(&depth_target(2.0));
    fly(&mut rig, 120.0);
    let disturbance = |rig: &Lockstep| {
        let step = rig.daemon.last_step().expect("the MPC is flying");
        step.estimate
            .disturbance
            .expect("the Kalman filter estimates a disturbance")
    };
    let before = disturbance(&rig);
    assert!(
        before.abs() > 5.0,
        "a heavy vehicle: disturbance {before:.1} N"
    );
    for timeout in [4.0f32, 3.0, 5.0] {
        rig.gcs_send(&depthpilot::analysis::gcs_client::param_set(
            1,
            "FS_GCS_TIMEOUT",
            timeout,
            mavlink::dialects::ardupilotmega::MavParamType::MAV_PARAM_TYPE_REAL32,
        ));
        rig.advance(0.2);
        let after = disturbance(&rig);
        assert!(
            (after - before).abs() < 1.0,
            "FS_GCS_TIMEOUT {timeout}: the disturbance estimate went from {before:.1} to {after:.1} N"
        );
    }
}

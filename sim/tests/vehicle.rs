//! The simulator's MAVLink face, driven through the lockstep API with real encoded frames.

mod common;

use common::*;
use depthpilot_sim::thrusters::steady_force_from_manual_z;
use depthpilot_sim::{modes, Fault, HeaveParams, HeaveState, SimConfig, Simulator};
use mavlink::dialects::ardupilotmega::*;
use mavlink::{MavlinkVersion, Message};

fn count<F: Fn(&MavMessage) -> bool>(msgs: &[MavMessage], f: F) -> usize {
    msgs.iter().filter(|m| f(m)).count()
}

fn run_collect(sim: &mut Simulator, seconds: f64) -> Vec<MavMessage> {
    sim.drain_output();
    sim.advance(seconds);
    decode(&sim.drain_output())
        .into_iter()
        .map(|(_, m)| m)
        .collect()
}

fn heartbeats(msgs: &[MavMessage]) -> Vec<HEARTBEAT_DATA> {
    msgs.iter()
        .filter_map(|m| match m {
            MavMessage::HEARTBEAT(h) => Some(h.clone()),
            _ => None,
        })
        .collect()
}

fn param_values(msgs: &[MavMessage]) -> Vec<PARAM_VALUE_DATA> {
    msgs.iter()
        .filter_map(|m| match m {
            MavMessage::PARAM_VALUE(p) => Some(p.clone()),
            _ => None,
        })
        .collect()
}

fn param_set(name: &str, value: f32) -> MavMessage {
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: 1,
        target_component: 1,
        param_id: name.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

#[test]
fn heartbeat_is_ardusub_shaped_and_one_hertz() {
    let mut sim = Simulator::new(quiet_config(1));
    let msgs = run_collect(&mut sim, 10.0);
    let hb = heartbeats(&msgs);
    assert!((10..=11).contains(&hb.len()), "{}", hb.len());
    assert_eq!(hb[0].mavtype, MavType::MAV_TYPE_SUBMARINE);
    assert_eq!(hb[0].autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
    assert_eq!(hb[0].base_mode.bits(), 0x51);
    assert_eq!(hb[0].custom_mode, modes::MANUAL);
    assert_eq!(hb[0].system_status, MavState::MAV_STATE_STANDBY);
}

#[test]
fn default_stream_rates_follow_ardusub() {
    let mut sim = Simulator::new(quiet_config(2));
    let msgs = run_collect(&mut sim, 10.0);
    let gpi = count(&msgs, |m| matches!(m, MavMessage::GLOBAL_POSITION_INT(_)));
    let vfr = count(&msgs, |m| matches!(m, MavMessage::VFR_HUD(_)));
    let sp2 = count(&msgs, |m| matches!(m, MavMessage::SCALED_PRESSURE2(_)));
    let sys = count(&msgs, |m| matches!(m, MavMessage::SYS_STATUS(_)));
    let gain = count(
        &msgs,
        |m| matches!(m, MavMessage::NAMED_VALUE_FLOAT(n) if n.name.to_str().unwrap() == "PilotGain" && n.value == 0.5),
    );
    assert!((30..=31).contains(&gpi), "GLOBAL_POSITION_INT {gpi}");
    assert!((100..=101).contains(&vfr), "VFR_HUD {vfr}");
    assert!((20..=21).contains(&sp2), "SCALED_PRESSURE2 {sp2}");
    assert!((20..=21).contains(&sys), "SYS_STATUS {sys}");
    assert!((10..=11).contains(&gain), "PilotGain {gain}");
}

#[test]
fn arming_acks_and_sends_heartbeat_at_once() {
    let mut sim = Simulator::new(quiet_config(3));
    sim.advance(1.0);
    let replies = send(
        &mut sim,
        &command_long(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0., 0., 0., 0., 0., 0.],
        ),
    );
    let a = acks(&replies);
    assert_eq!(a[0].result, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(a[0].target_system, 255);
    assert_eq!(a[0].target_component, 190);
    assert_eq!(heartbeats(&replies)[0].base_mode.bits(), 0xD1);
    let replies = send(
        &mut sim,
        &command_long(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [f32::NAN, 0., 0., 0., 0., 0., 0.],
        ),
    );
    assert_eq!(acks(&replies)[0].result, MavResult::MAV_RESULT_DENIED);
    assert!(sim.armed());
}

#[test]
fn manual_control_from_gcs_descends() {
    let mut sim = Simulator::new(quiet_config(4));
    arm(&mut sim);
    fly(&mut sim, 300, 255, 10.0);
    // z = 300 at gain 0.5 is output -0.2; after the deadband and the trim the steady speed is
    // the root of f v - f_q v^2 = u.
    let u = steady_force_from_manual_z(300, 0.5, &sim.thruster_params()) + sim.buoyancy_force();
    let p = HeaveParams::default();
    let expected = (p.f - (p.f * p.f - 4.0 * p.f_q * u).sqrt()) / (2.0 * p.f_q);
    assert!(
        (sim.truth().v - expected).abs() / expected < 0.01,
        "speed {} vs {expected}",
        sim.truth().v
    );
}

#[test]
fn manual_control_from_other_sysid_or_target_is_ignored() {
    for (sysid, target) in [(1u8, 1u8), (245, 1), (255, 2)] {
        let mut sim = Simulator::new(quiet_config(5));
        arm(&mut sim);
        let bytes = frame(sysid, 190, &manual_control(300, target));
        for _ in 0..50 {
            sim.receive_bytes(&bytes);
            sim.advance(0.04);
        }
        assert_eq!(sim.truth().z, 0.0, "from {sysid} to {target}");
        assert_eq!(sim.output_command(), 0.0);
    }
}

#[test]
fn invalid_manual_control_axis_is_ignored() {
    let mut sim = Simulator::new(quiet_config(6));
    arm(&mut sim);
    fly(&mut sim, 300, 255, 1.0);
    let before = sim.output_command();
    sim.receive_bytes(&frame(255, 190, &manual_control(i16::MAX, 1)));
    assert_eq!(sim.output_command(), before);
}

#[test]
fn silence_makes_thrust_neutral_after_three_seconds_and_disarms() {
    let mut sim = Simulator::new(quiet_config(7));
    arm(&mut sim);
    fly(&mut sim, 300, 255, 2.0);
    assert!(sim.output_command() < 0.0);
    sim.drain_output();
    sim.advance(2.9);
    assert!(sim.armed(), "still armed just before the timeout");
    assert!(sim.output_command() < 0.0);
    sim.advance(0.2);
    assert!(!sim.armed());
    assert_eq!(sim.output_command(), 0.0);
    let msgs: Vec<_> = decode(&sim.drain_output())
        .into_iter()
        .map(|(_, m)| m)
        .collect();
    assert!(msgs.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(t) if t.text.to_str().unwrap() == "Lost manual control")));
}

#[test]
fn pilot_failsafe_warn_only_keeps_armed_but_neutral() {
    let mut cfg = quiet_config(8);
    cfg.set_param("FS_PILOT_INPUT", 1.0).unwrap();
    let mut sim = Simulator::new(cfg);
    arm(&mut sim);
    fly(&mut sim, 300, 255, 1.0);
    sim.advance(3.5);
    assert!(sim.armed());
    assert!(sim.pilot_failsafe());
    assert_eq!(sim.output_command(), 0.0);
    fly(&mut sim, 300, 255, 0.2);
    assert!(!sim.pilot_failsafe());
    assert!(sim.output_command() < 0.0);
}

#[test]
fn gcs_failsafe_disarms_after_heartbeat_loss() {
    let mut cfg = quiet_config(9);
    cfg.set_param("FS_PILOT_INPUT", 0.0).unwrap();
    let mut sim = Simulator::new(cfg);
    send(&mut sim, &gcs_heartbeat());
    arm(&mut sim);
    sim.advance(4.5);
    assert!(sim.armed());
    sim.advance(1.0);
    assert!(!sim.armed());
    assert!(sim.gcs_failsafe());
    // A heartbeat from another sysid does not count.
    let mut sim2 = Simulator::new(quiet_config(9));
    sim2.receive_bytes(&frame(245, 190, &gcs_heartbeat()));
    sim2.advance(10.0);
    assert!(!sim2.gcs_failsafe());
}

#[test]
fn unknown_commands_are_answered_unsupported() {
    let mut sim = Simulator::new(quiet_config(10));
    let replies = send(
        &mut sim,
        &command_long(MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0; 7]),
    );
    let a = acks(&replies);
    assert_eq!(a.len(), 1);
    assert_eq!(a[0].command, MavCmd::MAV_CMD_NAV_TAKEOFF);
    assert_eq!(a[0].result, MavResult::MAV_RESULT_UNSUPPORTED);
    // A command id the dialect does not know (hand-built COMMAND_LONG with id 60000).
    let mut bytes = frame(
        255,
        190,
        &command_long(MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0; 7]),
    );
    // Payload starts after the 10-byte v2 header; command is at payload offset 28.
    bytes[10 + 28..10 + 30].copy_from_slice(&60000u16.to_le_bytes());
    let crc_at = bytes.len() - 2;
    let crc = mavlink::calculate_crc(&bytes[1..crc_at], MavMessage::extra_crc(76));
    bytes[crc_at..].copy_from_slice(&crc.to_le_bytes());
    sim.drain_output();
    sim.receive_bytes(&bytes);
    let out = sim.drain_output();
    // rust-mavlink cannot decode MAV_CMD 60000, so check the raw COMMAND_ACK frame.
    assert_eq!(out[0], 0xFD);
    assert_eq!(u32::from_le_bytes([out[7], out[8], out[9], 0]), 77);
    assert_eq!(u16::from_le_bytes([out[10], out[11]]), 60000);
    assert_eq!(out[12], MavResult::MAV_RESULT_UNSUPPORTED as u8);
    let len = out[1] as usize;
    let crc = mavlink::calculate_crc(&out[1..10 + len], MavMessage::extra_crc(77));
    assert_eq!(u16::from_le_bytes([out[10 + len], out[11 + len]]), crc);
}

#[test]
fn mode_changes_ack_and_heartbeat() {
    let mut sim = Simulator::new(quiet_config(11));
    let replies = send(
        &mut sim,
        &command_long(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 2.0, 0., 0., 0., 0., 0.]),
    );
    assert_eq!(acks(&replies)[0].result, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(heartbeats(&replies)[0].custom_mode, modes::ALT_HOLD);
    assert_eq!(sim.mode(), modes::ALT_HOLD);
    // GUIDED needs a position estimate: FAILED, mode unchanged.
    let replies = send(
        &mut sim,
        &command_long(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 4.0, 0., 0., 0., 0., 0.]),
    );
    assert_eq!(acks(&replies)[0].result, MavResult::MAV_RESULT_FAILED);
    assert_eq!(sim.mode(), modes::ALT_HOLD);
    // Without CUSTOM_MODE_ENABLED: FAILED.
    let replies = send(
        &mut sim,
        &command_long(MavCmd::MAV_CMD_DO_SET_MODE, [0.0, 19.0, 0., 0., 0., 0., 0.]),
    );
    assert_eq!(acks(&replies)[0].result, MavResult::MAV_RESULT_FAILED);
    // SET_MODE message: no ack, mode changes.
    #[allow(deprecated)]
    let set_mode = MavMessage::SET_MODE(SET_MODE_DATA {
        custom_mode: 19,
        target_system: 1,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    });
    let replies = send(&mut sim, &set_mode);
    assert!(acks(&replies).is_empty());
    assert_eq!(sim.mode(), modes::MANUAL);
}

#[test]
fn param_set_is_echoed_and_bad_values_refused() {
    let mut sim = Simulator::new(quiet_config(12));
    let replies = send(&mut sim, &param_set("JS_GAIN", 0.8));
    let pv = param_values(&replies);
    assert_eq!(pv.len(), 1);
    assert_eq!(pv[0].param_id.to_str().unwrap(), "JS_GAIN");
    assert_eq!(pv[0].param_value, 0.8);
    assert_eq!(pv[0].param_type, MavParamType::MAV_PARAM_TYPE_REAL32);
    assert_eq!(sim.param("JS_GAIN"), Some(f64::from(0.8f32)));
    for bad in [f32::NAN, f32::INFINITY, 5.0, -1.0] {
        let pv = param_values(&send(&mut sim, &param_set("JS_GAIN", bad)));
        assert_eq!(pv.len(), 1, "refusal still echoes");
        assert_eq!(pv[0].param_value, 0.8, "unchanged after {bad}");
    }
    // Integer parameters: C-cast INT32, rounded.
    let pv = param_values(&send(&mut sim, &param_set("MAV_GCS_SYSID", 200.4)));
    assert_eq!(pv[0].param_type, MavParamType::MAV_PARAM_TYPE_INT32);
    assert_eq!(pv[0].param_value, 200.0);
    // Unknown names get no answer.
    assert!(param_values(&send(&mut sim, &param_set("NO_SUCH", 1.0))).is_empty());
}

#[test]
fn param_list_and_read_cover_the_table() {
    let mut sim = Simulator::new(quiet_config(13));
    let list = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 0,
    });
    let pv = param_values(&send(&mut sim, &list));
    let n = depthpilot_sim::param_table().len();
    assert_eq!(pv.len(), n);
    for (i, p) in pv.iter().enumerate() {
        assert_eq!(p.param_index as usize, i);
        assert_eq!(p.param_count as usize, n);
        assert_eq!(
            p.param_id.to_str().unwrap(),
            depthpilot_sim::param_table()[i].name
        );
    }
    let read = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 1,
        param_id: "SIM_THR_TAU".into(),
    });
    let pv = param_values(&send(&mut sim, &read));
    assert_eq!(pv[0].param_value, 0.2);
}

#[test]
fn message_interval_gives_100_hz_depth_and_refuses_altitude() {
    let mut sim = Simulator::new(quiet_config(14));
    let replies = send(
        &mut sim,
        &command_long(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [33.0, 10_000.0, 0., 0., 0., 0., 0.],
        ),
    );
    assert_eq!(acks(&replies)[0].result, MavResult::MAV_RESULT_ACCEPTED);
    let msgs = run_collect(&mut sim, 2.0);
    let gpi: Vec<u32> = msgs
        .iter()
        .filter_map(|m| match m {
            MavMessage::GLOBAL_POSITION_INT(g) => Some(g.time_boot_ms),
            _ => None,
        })
        .collect();
    assert!((199..=201).contains(&gpi.len()), "{}", gpi.len());
    assert!(gpi[1..].windows(2).all(|w| w[1] - w[0] == 10), "{gpi:?}");
    let replies = send(
        &mut sim,
        &command_long(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [141.0, 10_000.0, 0., 0., 0., 0., 0.],
        ),
    );
    assert_eq!(acks(&replies)[0].result, MavResult::MAV_RESULT_FAILED);
    // -1 disables.
    send(
        &mut sim,
        &command_long(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [33.0, -1.0, 0., 0., 0., 0., 0.],
        ),
    );
    let msgs = run_collect(&mut sim, 2.0);
    assert_eq!(
        count(&msgs, |m| matches!(m, MavMessage::GLOBAL_POSITION_INT(_))),
        0
    );
}

#[test]
#[allow(deprecated)]
fn request_data_stream_sets_group_rates() {
    let mut sim = Simulator::new(quiet_config(15));
    let req = MavMessage::REQUEST_DATA_STREAM(REQUEST_DATA_STREAM_DATA {
        req_message_rate: 20,
        target_system: 1,
        target_component: 1,
        req_stream_id: MavDataStream::MAV_DATA_STREAM_POSITION,
        start_stop: 1,
    });
    send(&mut sim, &req);
    let msgs = run_collect(&mut sim, 5.0);
    let gpi = count(&msgs, |m| matches!(m, MavMessage::GLOBAL_POSITION_INT(_)));
    assert!((100..=101).contains(&gpi), "{gpi}");
}

#[test]
fn request_message_answers_autopilot_version() {
    let mut sim = Simulator::new(quiet_config(16));
    let replies = send(
        &mut sim,
        &command_long(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [148.0, 0., 0., 0., 0., 0., 0.],
        ),
    );
    assert_eq!(acks(&replies)[0].result, MavResult::MAV_RESULT_ACCEPTED);
    let v = replies
        .iter()
        .find_map(|m| match m {
            MavMessage::AUTOPILOT_VERSION(v) => Some(v.clone()),
            _ => None,
        })
        .expect("AUTOPILOT_VERSION");
    assert!(v
        .capabilities
        .contains(MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST));
    assert!(v
        .capabilities
        .contains(MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2));
    let replies = send(
        &mut sim,
        &command_long(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [141.0, 0., 0., 0., 0., 0., 0.],
        ),
    );
    assert_eq!(acks(&replies)[0].result, MavResult::MAV_RESULT_FAILED);
}

#[test]
fn telemetry_reports_depth_in_sim_time_with_documented_offsets() {
    let mut cfg = quiet_config(17);
    cfg.set_param("SIM_BUOY", 0.0).unwrap();
    cfg.set_param("SIM_DEPTH_QUANT", 0.0).unwrap();
    cfg.initial = HeaveState { z: 4.0, v: 0.0 };
    let mut sim = Simulator::new(cfg);
    let msgs = run_collect(&mut sim, 3.0);
    let mut gpi = None;
    let mut vfr = None;
    let mut lpn = None;
    let mut sp2 = None;
    for m in &msgs {
        match m {
            MavMessage::GLOBAL_POSITION_INT(g) => gpi = Some(g.clone()),
            MavMessage::VFR_HUD(v) => vfr = Some(v.clone()),
            MavMessage::LOCAL_POSITION_NED(l) => lpn = Some(l.clone()),
            MavMessage::SCALED_PRESSURE2(p) => sp2 = Some(p.clone()),
            _ => {}
        }
    }
    let (gpi, vfr, lpn, sp2) = (gpi.unwrap(), vfr.unwrap(), lpn.unwrap(), sp2.unwrap());
    assert_eq!(gpi.relative_alt, -(4000 - 20), "EKF source offset -2 cm");
    assert!(
        (vfr.alt + 4.03).abs() < 1e-5,
        "VFR_HUD offset +3 cm: {}",
        vfr.alt
    );
    assert!((lpn.z - 3.98).abs() < 1e-5);
    let depth = (f64::from(sp2.press_abs) * 100.0 - 101325.0) / (997.0 * 9.80665);
    assert!((depth - 4.0).abs() < 0.002, "{depth}");
    assert!(gpi.time_boot_ms <= 3000 && gpi.time_boot_ms >= 2600);
}

#[test]
fn same_seed_same_inputs_give_identical_bytes() {
    let run = |seed: u64| {
        let mut sim = Simulator::new(SimConfig::new(seed));
        let mut out = Vec::new();
        sim.receive_bytes(&frame(255, 190, &gcs_heartbeat()));
        sim.receive_bytes(&frame(
            255,
            190,
            &command_long(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0., 0., 0., 0., 0., 0.],
            ),
        ));
        for i in 0..500 {
            let z = if i < 250 { 200 } else { 650 };
            sim.receive_bytes(&frame(255, 190, &manual_control(z, 1)));
            sim.advance(0.04);
            sim.drain_output_into(&mut out);
        }
        (out, sim.truth())
    };
    let (a, ta) = run(42);
    let (b, tb) = run(42);
    let (c, _) = run(43);
    assert!(a.len() > 10_000);
    assert_eq!(a, b);
    assert_eq!(ta, tb);
    assert_ne!(a, c, "another seed gives other noise");
}

#[test]
fn advance_chunking_does_not_change_the_result() {
    let mut a = Simulator::new(SimConfig::new(3));
    let mut b = Simulator::new(SimConfig::new(3));
    a.advance(5.0);
    for _ in 0..500 {
        b.advance(0.01);
    }
    assert_eq!(a.truth(), b.truth());
    assert_eq!(a.drain_output(), b.drain_output());
}

#[test]
fn garbage_partial_and_v1_frames_are_handled() {
    let mut sim = Simulator::new(quiet_config(18));
    arm(&mut sim);
    // Garbage, a corrupted frame, then a good frame split byte by byte.
    sim.receive_bytes(&[0x00, 0xFD, 0x05, 0xFE, 0x01, 0x02, 0xFF]);
    let mut bad = frame(255, 190, &manual_control(0, 1));
    let n = bad.len();
    bad[n - 1] ^= 0xFF;
    sim.receive_bytes(&bad);
    assert_eq!(sim.output_command(), 0.0, "bad CRC ignored");
    let good = frame_v(MavlinkVersion::V1, 255, 190, &manual_control(300, 1));
    for b in &good {
        sim.receive_bytes(std::slice::from_ref(b));
    }
    assert!(
        sim.output_command() < 0.0,
        "v1 frame in single bytes accepted"
    );
    sim.advance(1.0);
    assert!(sim.armed());
}

#[test]
fn althold_holds_and_steps_depth_like_a_sane_pid() {
    let mut cfg = SimConfig::new(19);
    cfg.initial = HeaveState { z: 2.0, v: 0.0 };
    let mut sim = Simulator::new(cfg);
    sim.advance(0.5);
    send(
        &mut sim,
        &command_long(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 2.0, 0., 0., 0., 0., 0.]),
    );
    arm(&mut sim);
    fly(&mut sim, 500, 255, 20.0);
    assert!(
        (sim.truth().z - 2.0).abs() < 0.05,
        "holds 2 m: {}",
        sim.truth().z
    );
    let target = MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
        alt: -3.0,
        target_system: 1,
        target_component: 1,
        type_mask: PositionTargetTypemask::from_bits_truncate(0xFFF8),
        coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        ..Default::default()
    });
    send(&mut sim, &target);
    assert!((sim.althold_target() - 3.0).abs() < 1e-9);
    let mut max_z: f64 = 0.0;
    let mut settle = None;
    for i in 0..(40 * 25) {
        fly(&mut sim, 500, 255, 0.04);
        let z = sim.truth().z;
        max_z = max_z.max(z);
        if (z - 3.0).abs() > 0.05 {
            settle = None;
        } else if settle.is_none() {
            settle = Some(i as f64 * 0.04);
        }
    }
    let settle = settle.expect("settles within 5 cm");
    eprintln!(
        "ALT_HOLD 1 m step: overshoot {:.3} m, 5 cm settling {settle:.1} s",
        max_z - 3.0
    );
    assert!(max_z - 3.0 < 0.15, "overshoot {}", max_z - 3.0);
    assert!(settle < 20.0, "settling {settle}");
    // Out-of-range or NaN targets are refused.
    let mut bad = target.clone();
    if let MavMessage::SET_POSITION_TARGET_GLOBAL_INT(t) = &mut bad {
        t.alt = f32::NAN;
    }
    send(&mut sim, &bad);
    assert!((sim.althold_target() - 3.0).abs() < 1e-9);
}

#[test]
fn telemetry_dropout_window_silences_output() {
    let mut sim = Simulator::new(quiet_config(20));
    sim.advance(1.0);
    sim.inject(Fault::TelemetryDropout { duration_s: 2.0 })
        .unwrap();
    assert!(run_collect(&mut sim, 1.9).is_empty());
    assert!(!run_collect(&mut sim, 1.0).is_empty());
    assert!(sim
        .inject(Fault::TelemetryDropout {
            duration_s: f64::NAN
        })
        .is_err());
}

#[test]
fn frozen_depth_and_spikes_and_nan() {
    let mut cfg = quiet_config(21);
    cfg.set_param("JS_GAIN", 1.0).unwrap();
    let mut sim = Simulator::new(cfg);
    arm(&mut sim);
    fly(&mut sim, 0, 255, 3.0);
    sim.inject(Fault::FreezeDepth { duration_s: 1.0 }).unwrap();
    sim.advance(0.02);
    let frozen = sim.depth_reading().depth;
    fly(&mut sim, 0, 255, 0.8);
    assert_eq!(sim.depth_reading().depth, frozen);
    fly(&mut sim, 0, 255, 0.4);
    assert!(
        sim.depth_reading().depth > frozen + 0.05,
        "unfrozen and moving"
    );

    sim.inject(Fault::DepthSpike { metres: 0.5 }).unwrap();
    sim.advance(0.01);
    let spike = sim.depth_reading().depth - sim.truth().z;
    assert!((spike - 0.5).abs() < 0.05, "spike {spike}");
    sim.advance(0.01);
    assert!((sim.depth_reading().depth - sim.truth().z).abs() < 0.05);

    sim.drain_output();
    send(
        &mut sim,
        &command_long(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [33.0, 10_000.0, 0., 0., 0., 0., 0.],
        ),
    );
    send(
        &mut sim,
        &command_long(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [74.0, 10_000.0, 0., 0., 0., 0., 0.],
        ),
    );
    sim.advance(0.005);
    sim.drain_output();
    sim.inject(Fault::NanDepth).unwrap();
    let msgs = run_collect(&mut sim, 0.01);
    assert!(sim.depth_reading().depth.is_nan());
    assert!(msgs
        .iter()
        .any(|m| matches!(m, MavMessage::VFR_HUD(v) if v.alt.is_nan())));
    assert_eq!(
        count(&msgs, |m| matches!(m, MavMessage::GLOBAL_POSITION_INT(_))),
        0
    );
    sim.advance(0.01);
    assert!(sim.depth_reading().depth.is_finite(), "one NaN only");
}

#[test]
fn link_closed_then_reopened() {
    let mut sim = Simulator::new(quiet_config(22));
    arm(&mut sim);
    fly(&mut sim, 300, 255, 1.0);
    sim.inject(Fault::LinkClosed { duration_s: 1.0 }).unwrap();
    assert!(!sim.link_up());
    // Commands are not heard meanwhile, and nothing comes out.
    let replies = send(
        &mut sim,
        &command_long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7]),
    );
    assert!(replies.is_empty());
    assert!(sim.armed());
    sim.advance(1.0);
    assert!(sim.link_up());
    let replies = send(
        &mut sim,
        &command_long(MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0; 7]),
    );
    assert_eq!(acks(&replies).len(), 1);
}

#[test]
fn buoyancy_step_changes_trim() {
    let mut sim = Simulator::new(quiet_config(23));
    assert_eq!(sim.buoyancy_force(), -2.0);
    sim.inject(Fault::BuoyancyStep { newtons: 5.0 }).unwrap();
    assert_eq!(sim.buoyancy_force(), 3.0);
    sim.advance(5.0);
    assert!(sim.truth().z > 0.05, "now heavy, it sinks");
    // The same by parameter, scheduled.
    let mut cfg = quiet_config(23);
    cfg.set_param("SIM_BUOY_STEP", 5.0).unwrap();
    cfg.set_param("SIM_BUOY_STEP_T", 2.0).unwrap();
    let mut sim = Simulator::new(cfg);
    sim.advance(1.9);
    assert_eq!(sim.truth().z, 0.0);
    sim.advance(3.0);
    assert!(sim.truth().z > 0.02);
}

#[test]
fn reboot_resets_boot_time_and_disarms() {
    let mut sim = Simulator::new(quiet_config(24));
    arm(&mut sim);
    sim.advance(0.5);
    let replies = send(
        &mut sim,
        &command_long(
            MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
            [1.0, 0., 0., 0., 0., 0., 0.],
        ),
    );
    assert_eq!(
        acks(&replies)[0].result,
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    send(
        &mut sim,
        &command_long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7]),
    );
    sim.advance(2.0);
    let replies = send(
        &mut sim,
        &command_long(
            MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
            [1.0, 0., 0., 0., 0., 0., 0.],
        ),
    );
    assert_eq!(acks(&replies)[0].result, MavResult::MAV_RESULT_ACCEPTED);
    assert!(sim.time_boot_ms() < 10);
    assert!(sim.time_s() > 2.0);
}

#[test]
#[allow(deprecated)]
fn command_int_mission_list_and_message_interval_query() {
    let mut sim = Simulator::new(quiet_config(25));
    let arm_int = MavMessage::COMMAND_INT(COMMAND_INT_DATA {
        param1: 1.0,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    let replies = send(&mut sim, &arm_int);
    assert_eq!(acks(&replies)[0].result, MavResult::MAV_RESULT_ACCEPTED);
    assert!(sim.armed());
    // Commands for another system are not ours: no answer, no effect.
    let mut other = arm_int.clone();
    if let MavMessage::COMMAND_INT(c) = &mut other {
        c.target_system = 7;
        c.param1 = 0.0;
    }
    assert!(acks(&send(&mut sim, &other)).is_empty());
    assert!(sim.armed());
    let list = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    });
    let replies = send(&mut sim, &list);
    assert!(replies.iter().any(
        |m| matches!(m, MavMessage::MISSION_COUNT(c) if c.count == 0 && c.target_system == 255)
    ));
    let replies = send(
        &mut sim,
        &command_long(
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL,
            [74.0, 0., 0., 0., 0., 0., 0.],
        ),
    );
    assert!(replies
        .iter()
        .any(|m| matches!(m, MavMessage::MESSAGE_INTERVAL(i) if i.message_id == 74 && i.interval_us == 100_000)));
}

mod fuzz {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, rng_seed: proptest::test_runner::RngSeed::Fixed(2018), ..ProptestConfig::default() })]

        /// Random bytes (with MAVLink start markers sprinkled in) never panic, never change the
        /// vehicle's state, and the simulator keeps streaming.
        #[test]
        fn garbage_never_panics_or_changes_state(
            chunks in proptest::collection::vec(
                proptest::collection::vec(prop_oneof![Just(0xFDu8), Just(0xFEu8), any::<u8>()], 0..300),
                1..8,
            )
        ) {
            let mut sim = Simulator::new(quiet_config(26));
            let params_before = sim.params().clone();
            for c in &chunks {
                sim.receive_bytes(c);
                sim.advance(0.1);
            }
            prop_assert!(!sim.armed());
            prop_assert_eq!(sim.mode(), modes::MANUAL);
            prop_assert_eq!(sim.params(), &params_before);
            prop_assert!(sim.truth().z.is_finite());
            sim.drain_output();
            let msgs = run_collect(&mut sim, 1.5);
            prop_assert!(!heartbeats(&msgs).is_empty());
        }
    }
}

/// The newest LOCAL_POSITION_NED.z and GLOBAL_POSITION_INT depth (m, down) after `seconds`.
fn ekf_and_gpi_depth(sim: &mut Simulator, seconds: f64) -> (f64, f64) {
    let msgs = run_collect(sim, seconds);
    let lpn = msgs.iter().rev().find_map(|m| match m {
        MavMessage::LOCAL_POSITION_NED(d) => Some(f64::from(d.z)),
        _ => None,
    });
    let gpi = msgs.iter().rev().find_map(|m| match m {
        MavMessage::GLOBAL_POSITION_INT(d) => Some(-f64::from(d.relative_alt) / 1000.0),
        _ => None,
    });
    (
        lpn.expect("LOCAL_POSITION_NED"),
        gpi.expect("GLOBAL_POSITION_INT"),
    )
}

#[test]
fn datum_offsets_are_seeded_per_boot_and_home_moves_at_arming() {
    let cfg = |seed| {
        let mut c = quiet_config(seed);
        c.set_param("SIM_OFS_RND", 0.05).unwrap();
        c
    };
    // At rest on the surface the readings are the datums themselves.
    let mut a = Simulator::new(cfg(1));
    let (lpn_a, gpi_a) = ekf_and_gpi_depth(&mut a, 2.0);
    let mut same = Simulator::new(cfg(1));
    assert_eq!(ekf_and_gpi_depth(&mut same, 2.0), (lpn_a, gpi_a), "seeded");
    assert!((lpn_a - a.ekf_offset()).abs() < 1e-3 && (gpi_a - a.gpi_offset()).abs() < 1e-3);
    let offsets: Vec<f64> = (2..8)
        .map(|s| Simulator::new(cfg(s)).ekf_offset())
        .collect();
    // SIM_OFS_GPI (-0.02) plus at most SIM_OFS_RND.
    assert!(offsets.iter().all(|o| (o + 0.02).abs() <= 0.05));
    assert!(
        offsets.windows(2).any(|w| (w[0] - w[1]).abs() > 0.005),
        "differ per seed: {offsets:?}"
    );
    // Arming sets home: relative_alt moves, the EKF frame does not.
    let ekf = a.ekf_offset();
    let gpi = a.gpi_offset();
    arm(&mut a);
    assert_eq!(a.ekf_offset(), ekf);
    assert_ne!(a.gpi_offset(), gpi);
    // A reboot draws a new EKF origin.
    a.reboot();
    assert_ne!(a.ekf_offset(), ekf);
    // Off (the UVIC-I default): constant offsets only.
    let plain = Simulator::new(quiet_config(1));
    assert_eq!(plain.ekf_offset(), plain.gpi_offset());
}

/// ALT_HOLD's output jitter while holding 2 m at `speed_bw` (SIM_AH_SPD_BW) with a noisy sensor,
/// and the largest depth error.
fn althold_jitter(speed_bw: f32) -> (f64, f64) {
    let mut cfg = SimConfig::new(23);
    cfg.initial = HeaveState { z: 2.0, v: 0.0 };
    let mut sim = Simulator::new(cfg);
    sim.advance(0.5);
    for (name, value) in [("SIM_DEPTH_NOISE", 0.01), ("SIM_AH_SPD_BW", speed_bw)] {
        let echo = param_values(&send(&mut sim, &param_set(name, value)));
        assert_eq!(echo.last().map(|p| p.param_value), Some(value), "{name}");
    }
    send(
        &mut sim,
        &command_long(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 2.0, 0., 0., 0., 0., 0.]),
    );
    arm(&mut sim);
    fly(&mut sim, 500, 255, 10.0);
    let (mut last, mut jumps, mut worst) = (sim.output_command(), Vec::new(), 0.0_f64);
    for _ in 0..500 {
        fly(&mut sim, 500, 255, 0.04);
        jumps.push(sim.output_command() - last);
        last = sim.output_command();
        worst = worst.max((sim.truth().z - 2.0).abs());
    }
    let rms = (jumps.iter().map(|j| j * j).sum::<f64>() / jumps.len() as f64).sqrt();
    (rms, worst)
}

#[test]
fn althold_can_estimate_its_speed_from_the_noisy_depth_alone() {
    // The EKF's speed carries none of the sensor's noise; the observer's is made of it, so the
    // output jitters more, and the hold still holds.
    let (ekf_jitter, ekf_worst) = althold_jitter(0.0);
    let (observer_jitter, observer_worst) = althold_jitter(50.0);
    eprintln!(
        "ALT_HOLD hold, 1 cm noise: output jitter {ekf_jitter:.4} (EKF speed) vs \
         {observer_jitter:.4} (observer at 50 rad/s), worst error {ekf_worst:.3} / \
         {observer_worst:.3} m"
    );
    assert!(
        observer_jitter > 2.0 * ekf_jitter,
        "{observer_jitter} vs {ekf_jitter}"
    );
    assert!(
        observer_worst < 0.05,
        "observer hold: worst error {observer_worst} m"
    );
    // Out of range is refused and changes nothing.
    let mut sim = Simulator::new(SimConfig::new(1));
    let echo = param_values(&send(&mut sim, &param_set("SIM_AH_SPD_BW", 400.0)));
    assert_eq!(echo.last().map(|p| p.param_value), Some(0.0), "{echo:?}");
}

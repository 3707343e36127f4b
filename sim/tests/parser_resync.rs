//! The simulator's MAVLink input after line garbage: a command right behind garbage full of
//! start bytes is answered at once (no waiting for the bytes a false start claims), through the
//! shared `link::FrameParser`.

mod common;

use common::*;
use depthpilot_sim::Simulator;
use mavlink::dialects::ardupilotmega::*;

/// Garbage ending in a MAVLink 1 start byte that claims a 263-byte HEARTBEAT (as measured
/// against the daemon's GCS port).
fn garbage() -> Vec<u8> {
    let mut g: Vec<u8> = (0..=255u8).cycle().take(256 * 20).collect();
    g.extend_from_slice(b"\xfd\x09\x00\x00");
    g.extend_from_slice(&[0u8; 40]);
    g
}

#[test]
fn a_command_behind_garbage_is_answered_at_once() {
    let mut sim = Simulator::new(quiet_config(3));
    sim.receive_bytes(&garbage());
    sim.advance(0.01);
    sim.drain_output();
    let arm = command_long(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0., 0., 0., 0., 0., 0.],
    );
    let replies = send(&mut sim, &arm);
    let a = acks(&replies);
    assert_eq!(a.len(), 1, "{replies:?}");
    assert_eq!(a[0].result, MavResult::MAV_RESULT_ACCEPTED);
    assert!(sim.armed());
}

#[test]
fn garbage_is_counted_in_sys_status_errors_comm() {
    let mut sim = Simulator::new(quiet_config(3));
    let mut bad = frame(255, 190, &gcs_heartbeat());
    let n = bad.len();
    bad[n - 1] ^= 0x5A;
    for _ in 0..3 {
        sim.receive_bytes(&bad);
    }
    sim.receive_bytes(&frame(255, 190, &gcs_heartbeat()));
    let mut errors = None;
    for _ in 0..300 {
        sim.advance(0.01);
        for (_, m) in decode(&sim.drain_output()) {
            if let MavMessage::SYS_STATUS(s) = m {
                errors = Some(s.errors_comm);
            }
        }
        if errors.is_some() {
            break;
        }
    }
    assert_eq!(errors, Some(3));
}

//! Test helpers: encode pilot/GCS frames with rust-mavlink's own writer and decode the simulator's
//! output with its own reader, so the tests do not trust the simulator's wire code.
#![allow(dead_code, unused_imports)]

use depthpilot_sim::{SimConfig, Simulator};
use mavlink::dialects::ardupilotmega::*;
use mavlink::{MavHeader, MavlinkReader, MavlinkVersion};

/// Quiet configuration: no noise, no disturbance, so tests can use tight tolerances.
pub fn quiet_config(seed: u64) -> SimConfig {
    let mut cfg = SimConfig::new(seed);
    cfg.set_param("SIM_DIST_SIGMA", 0.0).unwrap();
    cfg.set_param("SIM_DEPTH_NOISE", 0.0).unwrap();
    cfg
}

pub fn frame(sysid: u8, compid: u8, msg: &MavMessage) -> Vec<u8> {
    frame_v(MavlinkVersion::V2, sysid, compid, msg)
}

pub fn frame_v(version: MavlinkVersion, sysid: u8, compid: u8, msg: &MavMessage) -> Vec<u8> {
    let mut out = Vec::new();
    let header = MavHeader {
        system_id: u32::from(sysid),
        component_id: compid,
        sequence: 0,
    };
    mavlink::write_versioned_msg(&mut out, version, header, msg).unwrap();
    out
}

pub fn decode(bytes: &[u8]) -> Vec<(MavHeader, MavMessage)> {
    let mut reader = MavlinkReader::new(std::io::Cursor::new(bytes.to_vec()));
    let mut out = Vec::new();
    while let Ok(m) = reader.read_message::<MavMessage>(MavlinkVersion::V2) {
        out.push(m);
    }
    out
}

pub fn manual_control(z: i16, target: u8) -> MavMessage {
    MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
        x: 0,
        y: 0,
        z,
        r: 0,
        buttons: 0,
        target,
        ..Default::default()
    })
}

pub fn command_long(command: MavCmd, p: [f32; 7]) -> MavMessage {
    depthpilot_link::messages::command_long((1, 1), command, p, 0)
}

pub use depthpilot_link::messages::gcs_heartbeat;

/// Sends a GCS (255/190) frame and returns the decoded replies.
pub fn send(sim: &mut Simulator, msg: &MavMessage) -> Vec<MavMessage> {
    sim.drain_output();
    sim.receive_bytes(&frame(255, 190, msg));
    decode(&sim.drain_output())
        .into_iter()
        .map(|(_, m)| m)
        .collect()
}

pub fn acks(msgs: &[MavMessage]) -> Vec<COMMAND_ACK_DATA> {
    msgs.iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_ACK(a) => Some(a.clone()),
            _ => None,
        })
        .collect()
}

pub fn arm(sim: &mut Simulator) {
    let replies = send(
        sim,
        &command_long(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0., 0., 0., 0., 0., 0.],
        ),
    );
    let a = acks(&replies);
    assert_eq!(a.len(), 1);
    assert_eq!(a[0].result, MavResult::MAV_RESULT_ACCEPTED);
    assert!(sim.armed());
}

/// Streams MANUAL_CONTROL `z` at 25 Hz from `sysid` for `seconds`.
pub fn fly(sim: &mut Simulator, z: i16, sysid: u8, seconds: f64) {
    let steps = (seconds * 25.0).round() as usize;
    let bytes = frame(sysid, 190, &manual_control(z, 1));
    for _ in 0..steps {
        sim.receive_bytes(&bytes);
        sim.advance(0.04);
    }
}

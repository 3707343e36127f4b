//! TEMPORARY (removed before report): byte-exact output capture for the wire -> link refactor.
mod common;
use common::*;
use depthpilot_sim::{SimConfig, Simulator};
use mavlink::dialects::ardupilotmega::*;
use mavlink::MavlinkVersion;

fn unknown_cmd(msgid: u32) -> Vec<u8> {
    use mavlink::Message;
    let msg = if msgid == 76 {
        command_long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0., 0., 0., 0., 0., 0.])
    } else {
        MavMessage::COMMAND_INT(COMMAND_INT_DATA { target_system: 1, target_component: 1,
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, ..Default::default() })
    };
    let mut b = frame(255, 190, &msg);
    let len = b[1] as usize;
    let mut payload = b[10..10 + len].to_vec();
    payload.resize(35, 0);
    payload[28..30].copy_from_slice(&65000u16.to_le_bytes());
    let mut plen = payload.len();
    while plen > 1 && payload[plen - 1] == 0 { plen -= 1; }
    b.truncate(10);
    b[1] = plen as u8;
    b.extend_from_slice(&payload[..plen]);
    let crc = mavlink::calculate_crc(&b[1..], MavMessage::extra_crc(msgid));
    b.extend_from_slice(&crc.to_le_bytes());
    b
}

fn signed(msg: &MavMessage) -> Vec<u8> {
    use mavlink::Message;
    let mut b = frame(255, 190, msg);
    b[2] = 1;
    let n = b.len();
    let crc = mavlink::calculate_crc(&b[1..n - 2], MavMessage::extra_crc(msg.message_id()));
    b[n - 2..].copy_from_slice(&crc.to_le_bytes());
    b.extend_from_slice(&[7u8; 13]);
    b
}

#[test]
fn capture() {
    use mavlink::Message;
    let mut cfg = SimConfig::new(42);
    cfg.set_param("SIM_DROP_T", 3.0).unwrap();
    cfg.set_param("SIM_DROP_LEN", 1.0).unwrap();
    let mut sim = Simulator::new(cfg);
    let mut all = Vec::new();
    let hb = frame(255, 190, &gcs_heartbeat());
    let arm = frame(255, 190, &command_long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0., 0., 0., 0., 0., 0.]));
    let mode = frame_v(MavlinkVersion::V1, 255, 190, &command_long(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 2.0, 0., 0., 0., 0., 0.]));
    let mut bad = frame(255, 190, &gcs_heartbeat());
    let n = bad.len();
    bad[n - 1] ^= 0x55;
    for step in 0..600 {
        let t = step as f64 * 0.01;
        if step % 100 == 0 { sim.receive_bytes(&hb); }
        if step % 4 == 0 { sim.receive_bytes(&frame(255, 190, &manual_control(400 + (step % 200) as i16, 1))); }
        match step {
            10 => sim.receive_bytes(&arm),
            20 => { sim.receive_bytes(&mode[..5]); }
            21 => { sim.receive_bytes(&mode[5..]); }
            30 => sim.receive_bytes(&unknown_cmd(76)),
            31 => sim.receive_bytes(&unknown_cmd(75)),
            40 => sim.receive_bytes(&signed(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA { target_system: 1, target_component: 1, param_index: 3, ..Default::default() }))),
            50 => { sim.receive_bytes(&[1, 2, 3, 4, 0x10, 0x20]); sim.receive_bytes(&bad); }
            60 => sim.receive_bytes(&frame(255, 190, &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA { target_system: 1, target_component: 1 }))),
            150 => sim.receive_bytes(&frame(255, 190, &MavMessage::PARAM_SET(PARAM_SET_DATA { target_system: 1, target_component: 1, param_id: "MAV_SYSID".into(), param_value: 3.0, param_type: MavParamType::MAV_PARAM_TYPE_INT32 }))),
            160 => { let mut b = unknown_cmd(76); let len = b[1] as usize; b[10+30] = 3; let crc = mavlink::calculate_crc(&b[1..10+len], MavMessage::extra_crc(76)); b[10+len..10+len+2].copy_from_slice(&crc.to_le_bytes()); sim.receive_bytes(&b); }
            310 => sim.receive_bytes(&unknown_cmd(76)),
            320 => sim.receive_bytes(&frame(255, 190, &command_long(MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, [1.0, 0., 0., 0., 0., 0., 0.]))),
            _ => {}
        }
        let _ = t;
        sim.advance(0.01);
        sim.drain_output_into(&mut all);
    }
    let path = std::env::var("GOLDEN_OUT").unwrap_or_else(|_| "/tmp/dedup/out.bin".into());
    std::fs::write(&path, &all).unwrap();
    eprintln!("{} bytes, {} frames", all.len(), decode(&all).len());
}

#[test]
fn summarize() {
    use depthpilot_sim::link::{FrameParser, Parsed};
    let Ok(all) = std::fs::read("/tmp/dedup/before.bin") else { return };
    let mut p = FrameParser::new();
    p.push(&all);
    let mut names = std::collections::BTreeMap::new();
    let mut seqs = Vec::new();
    while let Some(x) = p.next_parsed() {
        match x {
            Parsed::Frame(f) => { use mavlink::Message; *names.entry(format!("{}/{}", f.message.message_name(), f.header.system_id)).or_insert(0) += 1; seqs.push(f.header.sequence); }
            Parsed::Undecodable(r) => { *names.entry(format!("RAW{:?}/{}", r.command(), r.header.system_id)).or_insert(0) += 1; eprintln!("raw {:?}", r); seqs.push(r.header.sequence); }
        }
    }
    eprintln!("{names:?}\n{:?}\npending {}", seqs.windows(2).filter(|w| w[1] != w[0].wrapping_add(1)).map(|w| (w[0], w[1])).collect::<Vec<_>>(), p.pending());
}

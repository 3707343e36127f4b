//! Shared fuzz corpus of tests/fuzz_daemon.rs and tests/fuzz_blackbox.rs: a seeded generator of
//! GCS-side frames of every message the daemon handles, and byte-level mutations of them.
//!
//! The corpus is built so that no frame in it is a valid state-changing command for our vehicle:
//! every state-changing message (COMMAND_*, SET_MODE, PARAM_SET, MISSION_* writes,
//! SET_POSITION_TARGET_*, MANUAL_CONTROL) is addressed to another system (target 2..=254), or to
//! us with a value that must be refused (PARAM_SET of NaN/inf, a NaN/inf depth target). Messages
//! that only read (PARAM_REQUEST_READ, MISSION_REQUEST_LIST, FTP, HEARTBEAT) may be addressed to
//! us. Byte mutations break the CRC in all but ~1/65536 of the cases; [`changes_state_for_us`]
//! is the oracle the in-process harness uses to count (and withhold) the rare CRC-valid survivor.
#![allow(deprecated)]

use depthpilot_link::FrameEncoder;
use mavlink::dialects::ardupilotmega::*;
use mavlink::Message;

/// Our vehicle's system id (SYSID_THISMAV default).
pub const OURS: u8 = 1;

/// A small seeded PRNG (xorshift64*): deterministic on every platform.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
    pub fn u8(&mut self) -> u8 {
        self.next_u64() as u8
    }
    pub fn u16(&mut self) -> u16 {
        self.next_u64() as u16
    }
    pub fn i32(&mut self) -> i32 {
        self.next_u64() as i32
    }
    pub fn chance(&mut self, p: f64) -> bool {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 <= p
    }
    /// A float that is often special: NaN, +-inf, 0, -0, huge, tiny, or ordinary.
    pub fn f32(&mut self) -> f32 {
        match self.below(10) {
            0 => f32::NAN,
            1 => f32::INFINITY,
            2 => f32::NEG_INFINITY,
            3 => 0.0,
            4 => -0.0,
            5 => f32::MAX,
            6 => f32::MIN_POSITIVE,
            7 => f32::from_bits(self.next_u64() as u32),
            _ => (self.below(4000) as f32 - 2000.0) / 100.0,
        }
    }
    /// A target system that is not us and not broadcast.
    pub fn other_target(&mut self) -> u8 {
        2 + self.below(253) as u8
    }
}

fn param_id(rng: &mut Rng) -> [u8; 16] {
    const NAMES: [&str; 8] = [
        "MPC_ALPHA_MODE",
        "REF_LOOKAHEAD_N",
        "REF_PREVIEW",
        "EST_MODE",
        "SYSID_MYGCS",
        "FS_GCS_ENABLE",
        "NOT_A_PARAM",
        "",
    ];
    let mut id = [0u8; 16];
    if rng.chance(0.15) {
        for b in id.iter_mut() {
            *b = rng.u8();
        }
    } else {
        let name = NAMES[rng.below(NAMES.len())].as_bytes();
        id[..name.len()].copy_from_slice(name);
    }
    id
}

const COMMANDS: [MavCmd; 10] = [
    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
    MavCmd::MAV_CMD_DO_SET_MODE,
    MavCmd::MAV_CMD_MISSION_START,
    MavCmd::MAV_CMD_REQUEST_MESSAGE,
    MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
    MavCmd::MAV_CMD_DO_CHANGE_SPEED,
    MavCmd::MAV_CMD_NAV_WAYPOINT,
    MavCmd::MAV_CMD_DO_SET_HOME,
    MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
    MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
];

/// One GCS-side message of a randomly chosen kind, never a valid state-changing command for us
/// (see the module doc).
pub fn message(rng: &mut Rng) -> MavMessage {
    let other = rng.other_target();
    match rng.below(20) {
        0 => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: rng.next_u64() as u32,
            mavtype: if rng.chance(0.5) {
                MavType::MAV_TYPE_GCS
            } else {
                MavType::MAV_TYPE_SUBMARINE
            },
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::from_bits_truncate(rng.u8()),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }),
        1 => MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: rng.f32(),
            param2: rng.f32(),
            param3: rng.f32(),
            param4: rng.f32(),
            param5: rng.f32(),
            param6: rng.f32(),
            param7: rng.f32(),
            command: COMMANDS[rng.below(COMMANDS.len())],
            target_system: other,
            target_component: if rng.chance(0.5) { 0 } else { 1 },
            confirmation: rng.u8(),
        }),
        2 => MavMessage::COMMAND_INT(COMMAND_INT_DATA {
            param1: rng.f32(),
            param2: rng.f32(),
            param3: rng.f32(),
            param4: rng.f32(),
            x: rng.i32(),
            y: rng.i32(),
            z: rng.f32(),
            command: COMMANDS[rng.below(COMMANDS.len())],
            target_system: other,
            target_component: if rng.chance(0.5) { 0 } else { 1 },
            frame: MavFrame::MAV_FRAME_GLOBAL,
            current: rng.u8(),
            autocontinue: rng.u8(),
        }),
        3 => MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: rng.f32(),
            target_system: other,
            target_component: 1,
            param_id: param_id(rng).into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
        4 => {
            // To us, but a value that must be refused.
            let value = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][rng.below(3)];
            MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: value,
                target_system: OURS,
                target_component: 1,
                param_id: param_id(rng).into(),
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            })
        }
        5 => MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: if rng.chance(0.5) {
                -1
            } else {
                rng.u16() as i16
            },
            target_system: if rng.chance(0.5) { OURS } else { other },
            target_component: 1,
            param_id: param_id(rng).into(),
        }),
        6 => MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: other,
            target_component: 1,
        }),
        7 => MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: if rng.chance(0.7) {
                rng.below(8) as u16
            } else {
                rng.u16()
            },
            target_system: other,
            target_component: 1,
            ..Default::default()
        }),
        8 => MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            param1: rng.f32(),
            param2: rng.f32(),
            param3: rng.f32(),
            param4: rng.f32(),
            x: rng.i32(),
            y: rng.i32(),
            z: rng.f32(),
            seq: rng.u16() % 8,
            command: [
                MavCmd::MAV_CMD_NAV_WAYPOINT,
                MavCmd::MAV_CMD_DO_CHANGE_SPEED,
                MavCmd::MAV_CMD_NAV_LOITER_TIME,
                MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
                MavCmd::MAV_CMD_DO_JUMP,
            ][rng.below(5)],
            target_system: other,
            target_component: 1,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            current: rng.u8(),
            autocontinue: 1,
            ..Default::default()
        }),
        9 => MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: if rng.chance(0.3) { OURS } else { other },
            target_component: 1,
            ..Default::default()
        }),
        10 => MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq: rng.u16(),
            target_system: other,
            target_component: 1,
            ..Default::default()
        }),
        11 => MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: other,
            target_component: 1,
            ..Default::default()
        }),
        12 => MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
            seq: rng.u16(),
            target_system: other,
            target_component: 1,
        }),
        13 => MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: other,
            target_component: 1,
            ..Default::default()
        }),
        14 => MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
            alt: rng.f32(),
            lat_int: rng.i32(),
            lon_int: rng.i32(),
            target_system: other,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            type_mask: PositionTargetTypemask::from_bits_truncate(rng.u16()),
            ..Default::default()
        }),
        15 => {
            // To us, but a depth that must be refused.
            let alt = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][rng.below(3)];
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
                alt,
                target_system: OURS,
                target_component: 1,
                coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                type_mask: PositionTargetTypemask::from_bits_truncate(0b1101_1111_1000),
                ..Default::default()
            })
        }
        16 => MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            x: rng.f32(),
            y: rng.f32(),
            z: rng.f32(),
            target_system: other,
            target_component: 1,
            coordinate_frame: if rng.chance(0.5) {
                MavFrame::MAV_FRAME_LOCAL_NED
            } else {
                MavFrame::MAV_FRAME_LOCAL_OFFSET_NED
            },
            type_mask: PositionTargetTypemask::from_bits_truncate(rng.u16()),
            ..Default::default()
        }),
        17 => MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            x: rng.u16() as i16,
            y: rng.u16() as i16,
            z: rng.u16() as i16,
            r: rng.u16() as i16,
            buttons: rng.u16(),
            target: other,
            ..Default::default()
        }),
        18 => MavMessage::SET_MODE(SET_MODE_DATA {
            custom_mode: rng.next_u64() as u32 % 20,
            target_system: other,
            base_mode: MavModeFlag::from_bits_truncate(rng.u8()),
        }),
        _ => {
            let mut payload = [0u8; 251];
            for b in payload.iter_mut().take(rng.below(252)) {
                *b = rng.u8();
            }
            MavMessage::FILE_TRANSFER_PROTOCOL(FILE_TRANSFER_PROTOCOL_DATA {
                target_network: 0,
                target_system: [0, OURS, other][rng.below(3)],
                target_component: [0, 1, 190][rng.below(3)],
                payload,
            })
        }
    }
}

/// Appends a CRC-valid MAVLink 2 frame the dialect cannot decode: a COMMAND_LONG, COMMAND_INT or
/// MISSION_ITEM_INT whose command id is not in MAV_CMD (the daemon answers UNSUPPORTED or
/// refuses the item), addressed to us, to broadcast or to another system.
pub fn undecodable_frame(rng: &mut Rng, sysid: u8, compid: u8, sequence: u8, out: &mut Vec<u8>) {
    // Ids in 62000..65535 are not in the ardupilotmega MAV_CMD enum.
    let command = (62_000 + rng.below(3_535) as u16).to_le_bytes();
    let target = [OURS, 0, rng.other_target()][rng.below(3)];
    let (msgid, mut payload): (u32, Vec<u8>) = match rng.below(3) {
        0 => (76, vec![0; 33]),
        1 => (75, vec![0; 35]),
        _ => (73, vec![0; 38]),
    };
    for b in payload.iter_mut().take(28) {
        *b = rng.u8();
    }
    match msgid {
        73 => {
            payload[28] = rng.below(8) as u8;
            payload[30..32].copy_from_slice(&command);
            payload[32] = target;
            payload[33] = 1;
            payload[34] = 3;
        }
        _ => {
            payload[28..30].copy_from_slice(&command);
            payload[30] = target;
            payload[31] = [0, 1][rng.below(2)];
        }
    }
    let len = payload.iter().rposition(|&b| b != 0).map_or(1, |i| i + 1);
    let start = out.len();
    out.extend_from_slice(&[
        mavlink::MAV_STX_V2,
        len as u8,
        0,
        0,
        sequence,
        sysid,
        compid,
        msgid as u8,
        0,
        0,
    ]);
    out.extend_from_slice(&payload[..len]);
    let crc = mavlink::calculate_crc(&out[start + 1..], MavMessage::extra_crc(msgid));
    out.extend_from_slice(&crc.to_le_bytes());
}

/// Appends one fuzz item to `out`: a corpus frame as encoded (MAVLink 2, 1 in 8 MAVLink 1, 1
/// in 8 undecodable; sometimes from our GCS's sysid 255, sometimes from others), mutated (byte flips, truncation, splices), or plain
/// garbage. `scratch` is reused.
pub fn fuzz_bytes(
    rng: &mut Rng,
    encoder: &mut FrameEncoder,
    scratch: &mut Vec<u8>,
    out: &mut Vec<u8>,
) {
    scratch.clear();
    let sysid = if rng.chance(0.5) { 255 } else { rng.u8() };
    let compid = rng.u8();
    match rng.below(8) {
        0 => undecodable_frame(rng, sysid, compid, encoder.next_sequence(), scratch),
        1 => {
            let header = mavlink::MavHeader {
                system_id: u32::from(sysid),
                component_id: compid,
                sequence: encoder.next_sequence(),
            };
            mavlink::write_v1_msg(scratch, header, &message(rng)).expect("a MAVLink 1 frame");
        }
        _ => {
            encoder.encode_as(sysid, compid, &message(rng), scratch);
        }
    }
    match rng.below(8) {
        // Intact: a well-formed frame of the corpus.
        0 | 1 => out.extend_from_slice(scratch),
        // A few byte flips anywhere (header, payload or CRC).
        2 | 3 => {
            for _ in 0..1 + rng.below(3) {
                let i = rng.below(scratch.len());
                scratch[i] ^= 1 << rng.below(8);
            }
            out.extend_from_slice(scratch);
        }
        // Random bytes written over a span.
        4 => {
            let i = rng.below(scratch.len());
            let n = 1 + rng.below(scratch.len() - i);
            for b in &mut scratch[i..i + n] {
                *b = rng.u8();
            }
            out.extend_from_slice(scratch);
        }
        // Truncated.
        5 => {
            let n = rng.below(scratch.len());
            out.extend_from_slice(&scratch[..n]);
        }
        // Spliced: the head of this frame and the tail of another.
        6 => {
            let cut = rng.below(scratch.len());
            let mut other = Vec::new();
            encoder.encode_as(sysid, compid, &message(rng), &mut other);
            let from = rng.below(other.len());
            out.extend_from_slice(&scratch[..cut]);
            out.extend_from_slice(&other[from..]);
        }
        // Garbage, often with start bytes in it.
        _ => {
            for _ in 0..rng.below(64) {
                let b = if rng.chance(0.1) {
                    [0xFD, 0xFE][rng.below(2)]
                } else {
                    rng.u8()
                };
                out.push(b);
            }
        }
    }
}

/// `message` re-addressed to `target` (our system id or broadcast 0): for fuzzing the services'
/// state machines with frames they must act on or refuse.
pub fn addressed_to(mut message: MavMessage, target: u8) -> MavMessage {
    match &mut message {
        MavMessage::COMMAND_LONG(c) => c.target_system = target,
        MavMessage::COMMAND_INT(c) => c.target_system = target,
        MavMessage::SET_MODE(m) => m.target_system = target,
        MavMessage::PARAM_SET(p) => p.target_system = target,
        MavMessage::PARAM_REQUEST_READ(p) => p.target_system = target,
        MavMessage::PARAM_REQUEST_LIST(p) => p.target_system = target,
        MavMessage::MISSION_COUNT(m) => m.target_system = target,
        MavMessage::MISSION_ITEM_INT(m) => m.target_system = target,
        MavMessage::MISSION_REQUEST_LIST(m) => m.target_system = target,
        MavMessage::MISSION_REQUEST_INT(m) => m.target_system = target,
        MavMessage::MISSION_CLEAR_ALL(m) => m.target_system = target,
        MavMessage::MISSION_SET_CURRENT(m) => m.target_system = target,
        MavMessage::MISSION_ACK(m) => m.target_system = target,
        MavMessage::SET_POSITION_TARGET_GLOBAL_INT(m) => m.target_system = target,
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) => m.target_system = target,
        MavMessage::MANUAL_CONTROL(m) => m.target = target,
        MavMessage::FILE_TRANSFER_PROTOCOL(m) => m.target_system = target,
        _ => {}
    }
    message
}

/// The oracle: whether a decoded frame would be a valid state-changing command for our vehicle
/// (which the corpus never contains intact; only a mutation surviving the CRC by chance could).
pub fn changes_state_for_us(message: &MavMessage) -> bool {
    let us = |t: u8| t == OURS || t == 0;
    match message {
        MavMessage::COMMAND_LONG(c) => us(c.target_system),
        MavMessage::COMMAND_INT(c) => us(c.target_system),
        MavMessage::SET_MODE(m) => us(m.target_system),
        MavMessage::PARAM_SET(p) => us(p.target_system) && p.param_value.is_finite(),
        MavMessage::MISSION_COUNT(m) => us(m.target_system),
        MavMessage::MISSION_ITEM_INT(m) => us(m.target_system),
        MavMessage::MISSION_ITEM(m) => us(m.target_system),
        MavMessage::MISSION_CLEAR_ALL(m) => us(m.target_system),
        MavMessage::MISSION_SET_CURRENT(m) => us(m.target_system),
        MavMessage::MISSION_WRITE_PARTIAL_LIST(m) => us(m.target_system),
        MavMessage::SET_POSITION_TARGET_GLOBAL_INT(m) => us(m.target_system) && m.alt.is_finite(),
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) => us(m.target_system) && m.z.is_finite(),
        MavMessage::MANUAL_CONTROL(m) => us(m.target),
        // Read-only, or not a GCS service at all.
        _ => false,
    }
}

/// The mission of tests/fuzz_daemon.rs: 1.0 m, 1.6 m, 1.2 m, held 12 s each, 0.1 m/s between.
pub fn mission() -> depthpilot::mission::Mission {
    mission_of(3)
}

/// `waypoints` waypoints cycling through 1.0, 1.6, 1.2, 1.8 and 1.4 m, each held 12 s, at
/// 0.1 m/s between (about 17 s a waypoint).
pub fn mission_of(waypoints: usize) -> depthpilot::mission::Mission {
    use depthpilot::mission::item::{SPEED_TYPE_CLIMB, SPEED_TYPE_DESCENT};
    use depthpilot::mission::{Mission, MissionItem, MissionLimits};
    const DEPTHS: [f64; 5] = [1.0, 1.6, 1.2, 1.8, 1.4];
    let mut items = vec![
        MissionItem::home(),
        MissionItem::change_speed(1, SPEED_TYPE_CLIMB, 0.1),
        MissionItem::change_speed(2, SPEED_TYPE_DESCENT, 0.1),
    ];
    for k in 0..waypoints {
        items.push(MissionItem::waypoint(
            3 + k as u16,
            DEPTHS[k % DEPTHS.len()],
            12.0,
        ));
    }
    Mission::new(items, &MissionLimits::default()).expect("a valid mission")
}

//! Structured: the input (decoded with `arbitrary`) is a sequence of valid MAVLink frames from our
//! GCS or other systems, with fuzzed fields, sometimes as MAVLink 1, unsigned on a keyed link, or
//! with a byte flipped or cut, plus whole mission uploads and downloads played by a reactive
//! ground station, and time passing. Every GCS service state machine (mission transfer, params,
//! commands, modes, setpoints, pilot input) is driven in and out of its states, and on top of the
//! invariants of `depthpilot_fuzz::Harness` (checked after every frame and tick):
//! - an upload the vehicle ACCEPTED leaves a mission of the uploaded item count; any other end
//!   (refusal, cancel, timeout, another system's upload) keeps the old mission;
//! - a download addressed to us returns the stored mission: its count and, item by item, the
//!   sequence number and command.
#![no_main]
#![allow(deprecated)]

use arbitrary::{Arbitrary, Unstructured};
use depthpilot::params::{ParamId, PARAM_COUNT};
use depthpilot_fuzz::{Harness, Start, GCS, OURS};
use depthpilot_link::messages;
use libfuzzer_sys::fuzz_target;
use mavlink::dialects::ardupilotmega::*;

/// At most this many steps per input, and no new step after this much simulated time [s]
/// (bounds the cost of one run).
const MAX_STEPS: usize = 48;
const MAX_TIME: f64 = 40.0;

#[derive(Arbitrary, Debug)]
enum From {
    Gcs,
    GcsComp(u8),
    Other(u8, u8),
}

impl From {
    fn ids(&self) -> (u8, u8) {
        match *self {
            From::Gcs => GCS,
            From::GcsComp(c) => (GCS.0, c),
            From::Other(s, c) => (s, c),
        }
    }
}

#[derive(Arbitrary, Debug, Clone, Copy)]
enum Target {
    Us,
    UsComp0,
    Broadcast,
    UsComp(u8),
    Other(u8, u8),
}

impl Target {
    fn ids(self) -> (u8, u8) {
        match self {
            Target::Us => (OURS, 1),
            Target::UsComp0 => (OURS, 0),
            Target::Broadcast => (0, 0),
            Target::UsComp(c) => (OURS, c),
            Target::Other(s, c) => (s, c),
        }
    }
}

/// A float that is often special or in the range the services care about.
#[derive(Arbitrary, Debug, Clone, Copy)]
enum F {
    Small(i16),
    Depth(u8),
    Int(u8),
    Bits(u32),
    Nan,
    Inf,
    NegInf,
    Zero,
    NegZero,
    Max,
}

impl F {
    fn get(self) -> f32 {
        match self {
            F::Small(v) => f32::from(v) / 100.0,
            F::Depth(v) => f32::from(v) / 20.0,
            F::Int(v) => f32::from(v),
            F::Bits(b) => f32::from_bits(b),
            F::Nan => f32::NAN,
            F::Inf => f32::INFINITY,
            F::NegInf => f32::NEG_INFINITY,
            F::Zero => 0.0,
            F::NegZero => -0.0,
            F::Max => f32::MAX,
        }
    }
}

#[derive(Arbitrary, Debug)]
enum Name {
    Known(u8),
    Typo(u8, u8, u8),
    Raw([u8; 16]),
    Empty,
}

impl Name {
    fn id(&self) -> [u8; 16] {
        let mut id = [0u8; 16];
        match self {
            Name::Known(i) => {
                let n = ParamId::ALL[usize::from(*i) % PARAM_COUNT]
                    .name()
                    .as_bytes();
                id[..n.len()].copy_from_slice(n);
            }
            Name::Typo(i, at, b) => {
                let n = ParamId::ALL[usize::from(*i) % PARAM_COUNT]
                    .name()
                    .as_bytes();
                id[..n.len()].copy_from_slice(n);
                id[usize::from(*at) % 16] = *b;
            }
            Name::Raw(raw) => id = *raw,
            Name::Empty => {}
        }
        id
    }
}

const COMMANDS: [MavCmd; 16] = [
    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
    MavCmd::MAV_CMD_DO_SET_MODE,
    MavCmd::MAV_CMD_MISSION_START,
    MavCmd::MAV_CMD_REQUEST_MESSAGE,
    MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
    MavCmd::MAV_CMD_DO_CHANGE_ALTITUDE,
    MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT,
    MavCmd::MAV_CMD_NAV_LAND,
    MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MavCmd::MAV_CMD_DO_CHANGE_SPEED,
    MavCmd::MAV_CMD_NAV_WAYPOINT,
    MavCmd::MAV_CMD_DO_SET_HOME,
    MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
    MavCmd::MAV_CMD_DO_MOTOR_TEST,
    MavCmd::MAV_CMD_REQUEST_PROTOCOL_VERSION,
];

const ITEM_COMMANDS: [MavCmd; 10] = [
    MavCmd::MAV_CMD_NAV_WAYPOINT,
    MavCmd::MAV_CMD_DO_CHANGE_SPEED,
    MavCmd::MAV_CMD_NAV_LOITER_TIME,
    MavCmd::MAV_CMD_NAV_LOITER_UNLIM,
    MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MavCmd::MAV_CMD_DO_JUMP,
    MavCmd::MAV_CMD_NAV_LAND,
    MavCmd::MAV_CMD_CONDITION_DELAY,
    MavCmd::MAV_CMD_DO_SET_HOME,
    MavCmd::MAV_CMD_NAV_DELAY,
];

const FRAMES: [MavFrame; 8] = [
    MavFrame::MAV_FRAME_GLOBAL,
    MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MavFrame::MAV_FRAME_GLOBAL_INT,
    MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MavFrame::MAV_FRAME_LOCAL_NED,
    MavFrame::MAV_FRAME_LOCAL_OFFSET_NED,
    MavFrame::MAV_FRAME_MISSION,
    MavFrame::MAV_FRAME_BODY_FRD,
];

const MISSION_TYPES: [MavMissionType; 4] = [
    MavMissionType::MAV_MISSION_TYPE_MISSION,
    MavMissionType::MAV_MISSION_TYPE_FENCE,
    MavMissionType::MAV_MISSION_TYPE_RALLY,
    MavMissionType::MAV_MISSION_TYPE_ALL,
];

fn pick<T: Copy, const N: usize>(list: &[T; N], i: u8) -> T {
    list[usize::from(i) % N]
}

/// A mission type, mostly MISSION.
fn mission_type(i: u8) -> MavMissionType {
    if i < 192 {
        MavMissionType::MAV_MISSION_TYPE_MISSION
    } else {
        pick(&MISSION_TYPES, i)
    }
}

#[derive(Arbitrary, Debug, Clone)]
struct Item {
    /// Some(seq) overrides the sequence number the request asked for.
    seq: Option<u16>,
    command: u8,
    frame: u8,
    p: [F; 4],
    x: i32,
    y: i32,
    z: F,
    current: u8,
    autocontinue: bool,
    float: bool,
}

impl Item {
    fn message(&self, seq: u16, target: (u8, u8), mission_type: MavMissionType) -> MavMessage {
        let seq = self.seq.unwrap_or(seq);
        let command = pick(&ITEM_COMMANDS, self.command);
        let frame = pick(&FRAMES, self.frame);
        let [p1, p2, p3, p4] = self.p.map(F::get);
        // MISSION_ITEM and MISSION_ITEM_INT share every field but the type of x and y.
        macro_rules! item {
            ($wire:ident, $x:expr, $y:expr) => {
                $wire {
                    param1: p1,
                    param2: p2,
                    param3: p3,
                    param4: p4,
                    x: $x,
                    y: $y,
                    z: self.z.get(),
                    seq,
                    command,
                    target_system: target.0,
                    target_component: target.1,
                    frame,
                    current: self.current,
                    autocontinue: u8::from(self.autocontinue),
                    mission_type,
                }
            };
        }
        if self.float {
            let (x, y) = (self.x as f32 / 1e7, self.y as f32 / 1e7);
            MavMessage::MISSION_ITEM(item!(MISSION_ITEM_DATA, x, y))
        } else {
            MavMessage::MISSION_ITEM_INT(item!(MISSION_ITEM_INT_DATA, self.x, self.y))
        }
    }
}

#[derive(Arbitrary, Debug)]
enum Msg {
    Heartbeat {
        gcs: bool,
        base: u8,
        custom: u8,
    },
    ParamSet {
        to: Target,
        name: Name,
        value: F,
        int32: bool,
    },
    ParamRequestRead {
        to: Target,
        index: i16,
        name: Name,
    },
    ParamRequestList {
        to: Target,
    },
    CommandLong {
        to: Target,
        command: u8,
        p: [F; 7],
        confirmation: u8,
    },
    CommandInt {
        to: Target,
        command: u8,
        p: [F; 4],
        x: i32,
        y: i32,
        z: F,
        frame: u8,
    },
    SetMode {
        to: Target,
        base: u8,
        custom: u8,
    },
    DepthGlobal {
        to: Target,
        alt: F,
        mask: u16,
        frame: u8,
    },
    DepthLocal {
        to: Target,
        z: F,
        mask: u16,
        frame: u8,
    },
    ManualControl {
        to: Target,
        x: i16,
        y: i16,
        z: i16,
        r: i16,
        buttons: u16,
    },
    MissionCount {
        to: Target,
        count: u16,
        mission_type: u8,
    },
    MissionItem {
        to: Target,
        seq: u16,
        item: Item,
        mission_type: u8,
    },
    MissionRequestList {
        to: Target,
        mission_type: u8,
    },
    MissionRequestInt {
        to: Target,
        seq: u16,
        mission_type: u8,
        legacy: bool,
    },
    MissionAck {
        to: Target,
        result: u8,
        mission_type: u8,
    },
    MissionClearAll {
        to: Target,
        mission_type: u8,
    },
    MissionSetCurrent {
        to: Target,
        seq: u16,
    },
    Ftp {
        to: Target,
        payload: Vec<u8>,
    },
}

const RESULTS: [MavMissionResult; 4] = [
    MavMissionResult::MAV_MISSION_ACCEPTED,
    MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
    MavMissionResult::MAV_MISSION_ERROR,
    MavMissionResult::MAV_MISSION_DENIED,
];

impl Msg {
    fn message(&self) -> MavMessage {
        match self {
            Msg::Heartbeat { gcs, base, custom } => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: u32::from(*custom),
                mavtype: if *gcs {
                    MavType::MAV_TYPE_GCS
                } else {
                    MavType::MAV_TYPE_SUBMARINE
                },
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::from_bits_truncate(*base),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }),
            Msg::ParamSet {
                to,
                name,
                value,
                int32,
            } => MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: value.get(),
                target_system: to.ids().0,
                target_component: to.ids().1,
                param_id: name.id().into(),
                param_type: if *int32 {
                    MavParamType::MAV_PARAM_TYPE_INT32
                } else {
                    MavParamType::MAV_PARAM_TYPE_REAL32
                },
            }),
            Msg::ParamRequestRead { to, index, name } => {
                MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                    param_index: *index,
                    target_system: to.ids().0,
                    target_component: to.ids().1,
                    param_id: name.id().into(),
                })
            }
            Msg::ParamRequestList { to } => {
                MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                    target_system: to.ids().0,
                    target_component: to.ids().1,
                })
            }
            Msg::CommandLong {
                to,
                command,
                p,
                confirmation,
            } => messages::command_long(
                to.ids(),
                pick(&COMMANDS, *command),
                p.map(F::get),
                *confirmation,
            ),
            Msg::CommandInt {
                to,
                command,
                p,
                x,
                y,
                z,
                frame,
            } => {
                let p = p.map(F::get);
                MavMessage::COMMAND_INT(COMMAND_INT_DATA {
                    param1: p[0],
                    param2: p[1],
                    param3: p[2],
                    param4: p[3],
                    x: *x,
                    y: *y,
                    z: z.get(),
                    command: pick(&COMMANDS, *command),
                    target_system: to.ids().0,
                    target_component: to.ids().1,
                    frame: pick(&FRAMES, *frame),
                    current: 0,
                    autocontinue: 0,
                })
            }
            Msg::SetMode { to, base, custom } => MavMessage::SET_MODE(SET_MODE_DATA {
                custom_mode: u32::from(*custom) % 24,
                target_system: to.ids().0,
                base_mode: MavModeFlag::from_bits_truncate(*base),
            }),
            Msg::DepthGlobal {
                to,
                alt,
                mask,
                frame,
            } => MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
                alt: alt.get(),
                target_system: to.ids().0,
                target_component: to.ids().1,
                coordinate_frame: pick(&FRAMES, *frame),
                type_mask: PositionTargetTypemask::from_bits_truncate(*mask),
                ..Default::default()
            }),
            Msg::DepthLocal { to, z, mask, frame } => {
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                    z: z.get(),
                    target_system: to.ids().0,
                    target_component: to.ids().1,
                    coordinate_frame: pick(&FRAMES, *frame),
                    type_mask: PositionTargetTypemask::from_bits_truncate(*mask),
                    ..Default::default()
                })
            }
            Msg::ManualControl {
                to,
                x,
                y,
                z,
                r,
                buttons,
            } => MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
                x: *x,
                y: *y,
                z: *z,
                r: *r,
                buttons: *buttons,
                target: to.ids().0,
                ..Default::default()
            }),
            Msg::MissionCount {
                to,
                count,
                mission_type: t,
            } => MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count: *count % 512,
                target_system: to.ids().0,
                target_component: to.ids().1,
                mission_type: mission_type(*t),
                opaque_id: 0,
            }),
            Msg::MissionItem {
                to,
                seq,
                item,
                mission_type: t,
            } => item.message(*seq % 64, to.ids(), mission_type(*t)),
            Msg::MissionRequestList {
                to,
                mission_type: t,
            } => MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
                target_system: to.ids().0,
                target_component: to.ids().1,
                mission_type: mission_type(*t),
            }),
            Msg::MissionRequestInt {
                to,
                seq,
                mission_type: t,
                legacy,
            } => {
                if *legacy {
                    MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
                        seq: *seq,
                        target_system: to.ids().0,
                        target_component: to.ids().1,
                        mission_type: mission_type(*t),
                    })
                } else {
                    MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                        seq: *seq,
                        target_system: to.ids().0,
                        target_component: to.ids().1,
                        mission_type: mission_type(*t),
                    })
                }
            }
            Msg::MissionAck {
                to,
                result,
                mission_type: t,
            } => MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: to.ids().0,
                target_component: to.ids().1,
                mavtype: pick(&RESULTS, *result),
                mission_type: mission_type(*t),
                opaque_id: 0,
            }),
            Msg::MissionClearAll {
                to,
                mission_type: t,
            } => MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
                target_system: to.ids().0,
                target_component: to.ids().1,
                mission_type: mission_type(*t),
            }),
            Msg::MissionSetCurrent { to, seq } => {
                MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
                    seq: *seq % 16,
                    target_system: to.ids().0,
                    target_component: to.ids().1,
                })
            }
            Msg::Ftp { to, payload } => {
                let mut data = [0u8; 251];
                let n = payload.len().min(251);
                data[..n].copy_from_slice(&payload[..n]);
                MavMessage::FILE_TRANSFER_PROTOCOL(FILE_TRANSFER_PROTOCOL_DATA {
                    target_network: 0,
                    target_system: to.ids().0,
                    target_component: to.ids().1,
                    payload: data,
                })
            }
        }
    }
}

/// How a frame goes on the wire.
#[derive(Arbitrary, Debug)]
enum Wire {
    V2,
    V1,
    /// Without the signature on a keyed link (as a stranger would send it).
    Unsigned,
    Flip {
        at: u16,
        bit: u8,
    },
    Cut(u16),
    Twice,
}

#[derive(Arbitrary, Debug)]
enum Step {
    Send {
        from: From,
        msg: Msg,
        wire: Wire,
    },
    Wait(u8),
    Upload {
        from: From,
        to: Target,
        /// None: as many items as listed.
        count: Option<u8>,
        items: Vec<Item>,
        /// Requests (by sequence number) whose answer is lost.
        lose: u16,
        /// Cancel (GCS MISSION_ACK) instead of answering this request.
        cancel_at: Option<u8>,
        /// Stop answering after this many items (the upload times out).
        give_up: Option<u8>,
    },
    Download {
        from: From,
        to: Target,
        legacy: bool,
    },
}

fn send_wire(h: &mut Harness, from: (u8, u8), msg: &MavMessage, wire: &Wire) -> Vec<MavMessage> {
    let mut bytes = Vec::new();
    match wire {
        Wire::V2 => h.encode(from, msg, &mut bytes),
        Wire::V1 => {
            let header = mavlink::MavHeader {
                system_id: u32::from(from.0),
                component_id: from.1,
                sequence: 0,
            };
            if mavlink::write_v1_msg(&mut bytes, header, msg).is_err() {
                return Vec::new();
            }
        }
        Wire::Unsigned => {
            depthpilot_link::FrameEncoder::new(from.0, from.1).encode(msg, &mut bytes);
        }
        Wire::Flip { at, bit } => {
            h.encode(from, msg, &mut bytes);
            let i = usize::from(*at) % bytes.len();
            bytes[i] ^= 1 << (bit % 8);
        }
        Wire::Cut(n) => {
            h.encode(from, msg, &mut bytes);
            bytes.truncate(usize::from(*n) % bytes.len());
        }
        Wire::Twice => {
            h.encode(from, msg, &mut bytes);
            let again = bytes.clone();
            bytes.extend_from_slice(&again);
        }
    }
    if std::env::var_os("DEPTHPILOT_FUZZ_VERBOSE").is_some() {
        eprintln!("  wire {:02x?}", bytes);
    }
    h.push(&bytes)
}

fn acks_to(replies: &[MavMessage], from: (u8, u8)) -> Option<MavMissionResult> {
    replies.iter().find_map(|m| match m {
        MavMessage::MISSION_ACK(a) if (a.target_system, a.target_component) == from => {
            Some(a.mavtype)
        }
        _ => None,
    })
}

/// Requests for items addressed to `from`, in order.
fn requests_to(replies: &[MavMessage], from: (u8, u8)) -> Vec<u16> {
    replies
        .iter()
        .filter_map(|m| match m {
            MavMessage::MISSION_REQUEST_INT(r) if (r.target_system, r.target_component) == from => {
                Some(r.seq)
            }
            MavMessage::MISSION_REQUEST(r) if (r.target_system, r.target_component) == from => {
                Some(r.seq)
            }
            _ => None,
        })
        .collect()
}

#[allow(clippy::too_many_arguments)]
fn upload(
    h: &mut Harness,
    from: (u8, u8),
    to: Target,
    count: Option<u8>,
    items: &[Item],
    lose: u16,
    cancel_at: Option<u8>,
    give_up: Option<u8>,
) {
    let count = count.map_or(items.len().min(255) as u16, u16::from);
    let before = format!("{:?}", h.rig.daemon.missions().mission());
    let mission_type = MavMissionType::MAV_MISSION_TYPE_MISSION;
    let start = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count,
        target_system: to.ids().0,
        target_component: to.ids().1,
        mission_type,
        opaque_id: 0,
    });
    let mut replies = h.send(from, &start);
    let (ts, tc) = to.ids();
    if !((ts == OURS || ts == 0) && (tc == 1 || tc == 0)) {
        assert!(
            replies.is_empty() || acks_to(&replies, from).is_none(),
            "{replies:?}"
        );
        let after = format!("{:?}", h.rig.daemon.missions().mission());
        assert_eq!(
            after, before,
            "an upload to another system changed the mission"
        );
        return;
    }
    let mut answered = 0u16;
    let mut result = None;
    let t0 = h.time();
    // The daemon times an upload out after 8 s of silence; give it 12 s in all.
    while h.time() - t0 < 12.0 {
        if let Some(r) = acks_to(&replies, from) {
            result = Some(r);
            break;
        }
        let mut next = Vec::new();
        for seq in requests_to(&replies, from) {
            if cancel_at.is_some_and(|c| u16::from(c) == seq) {
                let cancel = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                    target_system: OURS,
                    target_component: 1,
                    mavtype: MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                    mission_type,
                    opaque_id: 0,
                });
                next.extend(h.send(from, &cancel));
                continue;
            }
            if give_up.is_some_and(|g| answered >= u16::from(g)) {
                continue;
            }
            if lose & (1 << (seq % 16)) != 0 && answered.is_multiple_of(3) {
                answered = answered.saturating_add(1);
                continue;
            }
            answered = answered.saturating_add(1);
            if items.is_empty() {
                continue;
            }
            let item = &items[usize::from(seq) % items.len()];
            let m = item.message(seq, (OURS, 1), mission_type);
            next.extend(h.send(from, &m));
        }
        // Time passes every round, so a GCS and a vehicle that keep answering each other
        // (out-of-sequence items re-requested at once) still reach the timeout.
        let wait = if next.is_empty() { 0.1 } else { 0.02 };
        next.extend(h.advance_collect(wait));
        replies = next;
    }
    let after = format!("{:?}", h.rig.daemon.missions().mission());
    match result {
        Some(MavMissionResult::MAV_MISSION_ACCEPTED) if count > 0 => {
            let len = h.rig.daemon.missions().mission().len();
            assert_eq!(
                len,
                usize::from(count),
                "accepted mission of {count} has {len} items"
            );
        }
        Some(MavMissionResult::MAV_MISSION_ACCEPTED) => {}
        _ => assert_eq!(
            after, before,
            "upload ended {result:?} but the mission changed"
        ),
    }
}

fn download(h: &mut Harness, from: (u8, u8), to: Target, legacy: bool) {
    let mission = h.rig.daemon.missions().mission().clone();
    let (ts, tc) = to.ids();
    let ours = (ts == OURS || ts == 0) && (tc == 1 || tc == 0);
    let list = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
        target_system: ts,
        target_component: tc,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    });
    if std::env::var_os("DEPTHPILOT_FUZZ_VERBOSE").is_some() {
        eprintln!("parser before the download: {:?}", h.parser_stats());
    }
    let replies = h.send(from, &list);
    let count = replies.iter().find_map(|m| match m {
        MavMessage::MISSION_COUNT(c) if (c.target_system, c.target_component) == from => {
            Some(c.count)
        }
        _ => None,
    });
    if !ours {
        assert_eq!(count, None, "answered a download for another system");
        return;
    }
    let Some(count) = count else {
        panic!(
            "no MISSION_COUNT for a download from {from:?} to {to:?}: {replies:?}, parser {:?}",
            h.parser_stats()
        );
    };
    assert_eq!(usize::from(count), mission.len(), "download count");
    for seq in 0..count.min(64) {
        let request = if legacy {
            MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
                seq,
                target_system: ts,
                target_component: tc,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            })
        } else {
            MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: ts,
                target_component: tc,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            })
        };
        let replies = h.send(from, &request);
        let want = &mission.items()[usize::from(seq)];
        let got = replies.iter().find_map(|m| match m {
            MavMessage::MISSION_ITEM_INT(i) => Some((i.seq, i.command as u16)),
            MavMessage::MISSION_ITEM(i) => Some((i.seq, i.command as u16)),
            _ => None,
        });
        assert_eq!(
            got,
            Some((seq, want.command)),
            "download item {seq}: {replies:?}"
        );
    }
    let ack = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: ts,
        target_component: tc,
        mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    });
    h.send(from, &ack);
}

/// Decodes and runs one input: start, signing and simulator seed, then steps until the bytes
/// run out (each step takes what its fields need, so a longer input is a longer session).
fn run(data: &[u8]) -> arbitrary::Result<()> {
    let mut u = Unstructured::new(data);
    let start = match u8::arbitrary(&mut u)? % 3 {
        0 => Start::Cold,
        1 => Start::Idle,
        _ => Start::Flying,
    };
    let signing = bool::arbitrary(&mut u)?;
    let seed = u8::arbitrary(&mut u)?;
    let verbose = std::env::var_os("DEPTHPILOT_FUZZ_VERBOSE").is_some();
    if verbose {
        eprintln!("start {start:?}, signing {signing}, seed {seed}");
    }
    let mut h = Harness::new(start, signing, u64::from(seed));
    let mut steps = 0;
    while !u.is_empty() && steps < MAX_STEPS && h.time() <= MAX_TIME {
        steps += 1;
        let step = Step::arbitrary(&mut u)?;
        if verbose {
            eprintln!("t = {:.2}: {step:?}", h.time());
        }
        match step {
            Step::Send { from, msg, wire } => {
                send_wire(&mut h, from.ids(), &msg.message(), &wire);
                h.advance(0.01);
            }
            Step::Wait(n) => h.advance(0.05 * f64::from(n % 40 + 1)),
            Step::Upload {
                from,
                to,
                count,
                items,
                lose,
                cancel_at,
                give_up,
            } => upload(
                &mut h,
                from.ids(),
                to,
                count,
                &items,
                lose,
                cancel_at,
                give_up,
            ),
            Step::Download { from, to, legacy } => download(&mut h, from.ids(), to, legacy),
        }
    }
    h.finish();
    if verbose {
        eprintln!(
            "{start:?}, {steps} steps, {:.1} s, {} frames delivered, mode {:?}, mission of {}",
            h.time(),
            h.delivered,
            h.rig.daemon.mode(),
            h.rig.daemon.missions().mission().len()
        );
    }
    Ok(())
}

fuzz_target!(|data: &[u8]| {
    // Running out of bytes mid-step just ends the input.
    let _ = run(data);
});

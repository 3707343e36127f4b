//! The rig both libFuzzer targets drive: the daemon flying the simulator (`Lockstep`), fed GCS
//! bytes through the shell's own `GcsPort` (optionally keyed: signing filter, raw UNSUPPORTED
//! answers), with invariant checks after every frame and every tick.
//!
//! A broken invariant panics, which libFuzzer reports as a crash with the input saved.
//!
//! Checked:
//! - the daemon sends a HEARTBEAT at least every 1.5 s of simulated time;
//! - every COMMAND_LONG / COMMAND_INT addressed to our autopilot gets exactly one final
//!   COMMAND_ACK of that command, addressed to its sender, within 2 s (none unasked for);
//! - a PARAM_SET to us of a known name gets exactly one PARAM_VALUE of that parameter, carrying
//!   its stored value; an unknown name gets a STATUSTEXT and no PARAM_VALUE; a non-finite value
//!   never changes the table; a PARAM_REQUEST_READ of a known parameter gets its PARAM_VALUE;
//! - every parameter always holds a value its own validation accepts (finite, in range);
//! - the mission only changes in a step that sent a MISSION_ACK(ACCEPTED), and the values an
//!   accepted mission uses (depths, holds, speeds) are finite;
//! - every control step's desired depth, reference and force are finite, the desired depth in
//!   [-0.5, DP_MAX_DEPTH]; the simulated vehicle's depth stays finite;
//! - the port's UNSUPPORTED answer to each undecodable command it refuses, as sent on the wire,
//!   parses back as a COMMAND_ACK of that command id, to its sender.
//!
//! "Us" is the booted SYSID_THISMAV (1): the parameter applies at restart (README).
//! DEPTHPILOT_FUZZ_VERBOSE=1 makes the targets print what they send and do (for a crash's
//! input: `target/x86_64-unknown-linux-gnu/release/<target> <input>`).
#![allow(deprecated)]

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use depthpilot::autopilot::Mode;
use depthpilot::analysis::lockstep::Lockstep;
use depthpilot::daemon::port::{GcsPort, GcsSide, Refusal};
use depthpilot::daemon::{Daemon, Outgoing, AUTOPILOT_COMPID};
use depthpilot::params::{self, ParamId, ParamStore, PARAM_COUNT};
use depthpilot_link::signing::{self, Signer, SigningKey, TICKS_PER_S};
use depthpilot_link::{FrameEncoder, FrameParser, Parsed};
use depthpilot_sim::SimConfig;
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavMessage, MavMissionResult, MavResult, MavType, MISSION_ITEM_INT_DATA,
};
use mavlink::MavHeader;

/// Our vehicle's system id (SYSID_THISMAV default, as booted).
pub const OURS: u8 = 1;
/// The operator's ground station (SYSID_MYGCS default) and its component.
pub const GCS: (u8, u8) = (255, 190);
/// The signing key of the fuzzed links.
pub const KEY: [u8; 32] = [0x5a; 32];
/// Signing clock at simulated time 0: 2026-01-01 in signing ticks (10 us since 2015).
pub const CLOCK_BASE: u64 = 347_068_800 * TICKS_PER_S;

/// How the rig starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// Daemon and simulator at time 0, no vehicle seen yet.
    Cold,
    /// One second flown with our GCS present (vehicle seen, disarmed, MANUAL).
    Idle,
    /// Armed and flying the three-waypoint mission in AUTO.
    Flying,
}

/// A COMMAND_* whose final ACK is due.
#[derive(Debug, Clone, Copy)]
struct Due {
    command: MavCmd,
    to: (u8, u8),
    deadline: f64,
}

/// The fuzzed daemon, its link and its oracles.
pub struct Harness {
    pub rig: Lockstep,
    /// The GCS link's port, as the shell has it (home between pushes).
    port: Option<GcsPort>,
    /// Signs frames the harness sends when the link has a key (so they pass the verifier).
    signer: Option<Signer>,
    encoder: FrameEncoder,
    clock: Arc<AtomicU64>,
    /// During a push: what the daemon sent the GCS, and the commands the port was asked to
    /// refuse raw.
    replies: Vec<MavMessage>,
    refused: Vec<(u16, (u8, u8))>,
    last_heartbeat: f64,
    due: Vec<Due>,
    /// Frames that reached the daemon (`on_gcs`), for the targets' diagnostics.
    pub delivered: u64,
}

/// The port hands frames to the harness, which passes them on with its oracles. The daemon
/// answers mission items itself and returns the commands the port must refuse.
impl GcsSide for Harness {
    fn daemon(&mut self) -> &mut Daemon {
        &mut self.rig.daemon
    }

    fn on_frame(&mut self, wall: f64, frame: &Parsed, out: &mut Vec<Outgoing>) -> Option<Refusal> {
        let raw = match frame {
            Parsed::Frame(f) => {
                let replies = self.deliver(&f.header, &f.message);
                self.replies.extend(replies);
                return None;
            }
            Parsed::Undecodable(raw) => raw,
        };
        let before = mission_fingerprint(&self.rig);
        let mut mine = Vec::new();
        let refuse = self.rig.daemon.on_gcs_undecodable(wall, raw, &mut mine);
        self.refused.extend(refuse);
        let replies: Vec<MavMessage> = mine.iter().map(|o| o.message.clone()).collect();
        self.check_mission_change(&before, &replies);
        self.observe(&replies);
        self.replies.extend(replies);
        out.extend(mine);
        refuse
    }
}

fn mission_fingerprint(rig: &Lockstep) -> String {
    format!("{:?}", rig.daemon.missions().mission())
}

/// The mission of tests/fuzz_daemon.rs: 1.0, 1.6, 1.2 m, held 12 s, 0.1 m/s between.
pub fn mission() -> depthpilot::mission::Mission {
    use depthpilot::mission::item::{SPEED_TYPE_CLIMB, SPEED_TYPE_DESCENT};
    use depthpilot::mission::{Mission, MissionItem, MissionLimits};
    let items = vec![
        MissionItem::home(),
        MissionItem::change_speed(1, SPEED_TYPE_CLIMB, 0.1),
        MissionItem::change_speed(2, SPEED_TYPE_DESCENT, 0.1),
        MissionItem::waypoint(3, 1.0, 12.0),
        MissionItem::waypoint(4, 1.6, 12.0),
        MissionItem::waypoint(5, 1.2, 12.0),
    ];
    Mission::new(items, &MissionLimits::default()).expect("a valid mission")
}

impl Harness {
    /// Longest allowed simulated time between two daemon heartbeats [s].
    const HEARTBEAT_GAP: f64 = 1.5;
    /// Longest allowed simulated time before a command's final ACK [s] (vehicle timeout 1.2 s).
    const ACK_DEADLINE: f64 = 2.0;

    /// A rig started as `start`; with `signing`, the GCS link has [`KEY`] (as `--signing-key`).
    pub fn new(start: Start, signing: bool, seed: u64) -> Harness {
        let clock = Arc::new(AtomicU64::new(CLOCK_BASE));
        let read = {
            let clock = clock.clone();
            Arc::new(move || clock.load(Ordering::Relaxed)) as signing::Clock
        };
        let mut port = GcsPort::new(1, OURS, AUTOPILOT_COMPID);
        let mut signer = None;
        if signing {
            port = port.with_signing(&SigningKey(KEY), read.clone());
            // Link id 7: its own signing stream, apart from the seeds' (link 0).
            signer = Some(Signer::new(SigningKey(KEY), 7, read));
        }
        let mut h = Harness {
            rig: Lockstep::new(ParamStore::new(), SimConfig::new(seed)),
            port: Some(port),
            signer,
            encoder: FrameEncoder::new(GCS.0, GCS.1),
            clock,
            replies: Vec::new(),
            refused: Vec::new(),
            last_heartbeat: 0.0,
            due: Vec::new(),
            delivered: 0,
        };
        match start {
            Start::Cold => {}
            Start::Idle => {
                h.trusted(&depthpilot::analysis::gcs_client::heartbeat());
                h.advance(1.0);
            }
            Start::Flying => {
                h.trusted(&depthpilot::analysis::gcs_client::heartbeat());
                h.advance(1.0);
                h.rig.daemon.load_mission(mission());
                let arm = depthpilot::analysis::gcs_client::command(
                    OURS,
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    1.0,
                    0.0,
                );
                h.trusted(&arm);
                h.trusted(&depthpilot::analysis::gcs_client::heartbeat());
                h.advance(0.5);
                let start = depthpilot::analysis::gcs_client::command(
                    OURS,
                    MavCmd::MAV_CMD_MISSION_START,
                    0.0,
                    0.0,
                );
                h.trusted(&start);
                assert!(h.rig.daemon.armed(), "setup: armed");
                assert_eq!(h.rig.daemon.mode(), Mode::Auto, "setup: mission started");
            }
        }
        h
    }

    /// What the GCS link's parser has seen, and the signing refusals (unsigned, bad signature,
    /// replay), for diagnostics.
    pub fn parser_stats(&self) -> String {
        let port = self.port.as_ref().expect("the port is home between pushes");
        let rejects = port.rejects().map(|r| {
            use signing::Reject::*;
            (r.get(Unsigned), r.get(BadSignature), r.get(Replay))
        });
        format!("{:?}, signing rejects {rejects:?}", port.parser_stats())
    }

    /// Simulated time [s].
    pub fn time(&self) -> f64 {
        self.rig.time()
    }

    /// Sends `message` from our GCS the way a real client would: encoded (and signed on a keyed
    /// link) and through the parser, so it is checked like any other frame.
    pub fn trusted(&mut self, message: &MavMessage) -> Vec<MavMessage> {
        self.send(GCS, message)
    }

    /// As [`Harness::trusted`], from `from`.
    pub fn send(&mut self, from: (u8, u8), message: &MavMessage) -> Vec<MavMessage> {
        let mut bytes = Vec::new();
        self.encode(from, message, &mut bytes);
        if std::env::var_os("DEPTHPILOT_FUZZ_VERBOSE").is_some() {
            eprintln!("  send {:02x?}", bytes);
        }
        self.push(&bytes)
    }

    /// Appends `message` from `from` as a MAVLink 2 frame, signed when the link has a key.
    pub fn encode(&mut self, from: (u8, u8), message: &MavMessage, out: &mut Vec<u8>) {
        let start = out.len();
        self.encoder.encode_as(from.0, from.1, message, out);
        if let Some(signer) = self.signer.as_mut() {
            signer.sign(out, start);
        }
    }

    /// Bytes from the GCS link, through the port into the daemon. Returns what the daemon sent
    /// the GCS meanwhile.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<MavMessage> {
        let mut port = self.port.take().expect("the port is home between pushes");
        let (mut out, mut wire) = (Vec::new(), Vec::new());
        let wall = self.time();
        port.receive(wall, bytes, self, &mut out, &mut wire, None);
        self.port = Some(port);
        self.check_raw_acks(&wire);
        std::mem::take(&mut self.replies)
    }

    /// The port's COMMAND_ACK(UNSUPPORTED)s on the wire: one per refused command, in order, each
    /// a frame that parses back as a COMMAND_ACK (id 77) of that command, to its sender.
    fn check_raw_acks(&mut self, wire: &[u8]) {
        let refused = std::mem::take(&mut self.refused);
        let mut back = FrameParser::new();
        back.push(wire);
        let acks: Vec<Parsed> = std::iter::from_fn(|| back.next_parsed()).collect();
        assert_eq!(acks.len(), refused.len(), "UNSUPPORTED acks {wire:02x?} for {refused:?}");
        let result = MavResult::MAV_RESULT_UNSUPPORTED as u8;
        for (ack, (command, sender)) in acks.into_iter().zip(refused) {
            match ack {
                Parsed::Undecodable(raw) => {
                    assert_eq!(raw.message_id, 77, "UNSUPPORTED ack is not a COMMAND_ACK");
                    let at = |i: usize| raw.payload.get(i).copied().unwrap_or(0);
                    assert_eq!(u16::from_le_bytes([at(0), at(1)]), command, "ack command");
                    assert_eq!(at(2), result, "ack result");
                    assert_eq!((at(8), at(9)), sender, "ack target");
                }
                Parsed::Frame(f) => match f.message {
                    MavMessage::COMMAND_ACK(a) => {
                        assert_eq!(a.command as u16, command, "ack command");
                        assert_eq!(a.result, MavResult::MAV_RESULT_UNSUPPORTED, "ack result");
                        assert_eq!((a.target_system, a.target_component), sender, "ack target");
                    }
                    other => panic!("UNSUPPORTED ack decodes as {other:?}"),
                },
            }
        }
    }

    /// One decoded frame into the daemon (`on_gcs`), with the per-frame oracles.
    fn deliver(&mut self, header: &MavHeader, message: &MavMessage) -> Vec<MavMessage> {
        self.delivered += 1;
        let sender = (header.system_id.min(255) as u8, header.component_id);
        let params_before = self.rig.daemon.params().revision();
        let mission_before = mission_fingerprint(&self.rig);
        let wall = self.time();
        self.rig.gcs_receive(wall, header, message);
        let replies = self.rig.take_gcs_messages();
        let to_us = |ts: u8, tc: u8| (ts == OURS || ts == 0) && (tc == AUTOPILOT_COMPID || tc == 0);
        match message {
            MavMessage::PARAM_SET(p) if to_us(p.target_system, p.target_component) => {
                let name = param_name(&p.param_id[..]);
                let values: Vec<_> = replies
                    .iter()
                    .filter_map(|m| match m {
                        MavMessage::PARAM_VALUE(v) => Some(v),
                        _ => None,
                    })
                    .collect();
                match name.and_then(params::find) {
                    Some(id) => {
                        assert_eq!(values.len(), 1, "PARAM_SET {id:?}: {replies:?}");
                        assert_eq!(values[0].param_index as usize, id.index());
                        let stored = self.rig.daemon.params().value(id) as f32;
                        assert_eq!(
                            values[0].param_value.to_bits(),
                            stored.to_bits(),
                            "PARAM_VALUE of {id:?} is not the stored value"
                        );
                    }
                    None => {
                        assert!(values.is_empty(), "unknown PARAM_SET echoed: {replies:?}");
                        assert!(
                            replies
                                .iter()
                                .any(|m| matches!(m, MavMessage::STATUSTEXT(_))),
                            "unknown PARAM_SET without STATUSTEXT"
                        );
                    }
                }
                if !p.param_value.is_finite() {
                    assert_eq!(
                        self.rig.daemon.params().revision(),
                        params_before,
                        "a non-finite PARAM_SET changed the table"
                    );
                }
            }
            MavMessage::PARAM_REQUEST_READ(p) if to_us(p.target_system, p.target_component) => {
                let id = if p.param_index >= 0 {
                    ParamId::from_index(p.param_index as usize)
                } else {
                    param_name(&p.param_id[..]).and_then(params::find)
                };
                let values = replies
                    .iter()
                    .filter(|m| matches!(m, MavMessage::PARAM_VALUE(_)))
                    .count();
                assert_eq!(
                    values,
                    usize::from(id.is_some()),
                    "PARAM_REQUEST_READ {p:?}"
                );
            }
            MavMessage::COMMAND_LONG(c)
                if self.command_to_us(c.target_system, c.target_component) =>
            {
                self.expect_ack(c.command, sender);
            }
            MavMessage::COMMAND_INT(c)
                if self.command_to_us(c.target_system, c.target_component) =>
            {
                self.expect_ack(c.command, sender);
            }
            _ => {}
        }
        self.check_mission_change(&mission_before, &replies);
        self.observe(&replies);
        self.check_state();
        replies
    }

    fn command_to_us(&self, ts: u8, tc: u8) -> bool {
        (ts == OURS || ts == 0) && (tc == AUTOPILOT_COMPID || tc == 0)
    }

    fn expect_ack(&mut self, command: MavCmd, to: (u8, u8)) {
        self.due.push(Due {
            command,
            to,
            deadline: self.time() + Self::ACK_DEADLINE,
        });
    }

    fn check_mission_change(&self, before: &str, replies: &[MavMessage]) {
        if mission_fingerprint(&self.rig) != before {
            let accepted = replies.iter().any(|m| {
                matches!(m, MavMessage::MISSION_ACK(a) if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED)
            });
            assert!(
                accepted,
                "the mission changed without MISSION_ACK(ACCEPTED): {replies:?}"
            );
        }
    }

    /// Heartbeats and COMMAND_ACKs among the daemon's GCS output.
    fn observe(&mut self, replies: &[MavMessage]) {
        let now = self.time();
        for m in replies {
            match m {
                MavMessage::HEARTBEAT(hb) if hb.mavtype == MavType::MAV_TYPE_SUBMARINE => {
                    self.last_heartbeat = now;
                }
                MavMessage::COMMAND_ACK(a) if a.result != MavResult::MAV_RESULT_IN_PROGRESS => {
                    let to = (a.target_system, a.target_component);
                    let Some(i) = self
                        .due
                        .iter()
                        .position(|d| d.command == a.command && d.to == to)
                    else {
                        panic!("COMMAND_ACK nobody asked for: {a:?} (due {:?})", self.due);
                    };
                    self.due.remove(i);
                }
                _ => {}
            }
        }
        assert!(
            now - self.last_heartbeat <= Self::HEARTBEAT_GAP + 1e-9,
            "no daemon HEARTBEAT for {:.3} s",
            now - self.last_heartbeat
        );
        if let Some(d) = self.due.iter().find(|d| now > d.deadline) {
            panic!("no COMMAND_ACK for {d:?} by t = {now:.3}");
        }
    }

    /// Everything that must hold at all times.
    fn check_state(&mut self) {
        let store = self.rig.daemon.params();
        for id in ParamId::ALL.iter().take(PARAM_COUNT) {
            let v = store.value(*id);
            match params::validate(*id, v) {
                Ok(stored) => assert_eq!(stored.to_bits(), v.to_bits(), "{id:?} = {v}"),
                Err(e) => panic!("parameter {id:?} holds an invalid value {v}: {e:?}"),
            }
        }
        for item in self.rig.daemon.missions().mission().items().iter().skip(1) {
            let depth = item.target_depth().unwrap_or(0.0);
            let used = [depth, item.hold_s(), item.speed_change().unwrap_or(0.0)];
            assert!(used.iter().all(|v| v.is_finite()), "{item:?}");
        }
        let max = store.snapshot().dp_max_depth;
        for s in self.rig.daemon.take_steps() {
            assert!(
                s.z_d.is_finite() && s.z_ref.is_finite() && s.u.is_finite(),
                "{s:?}"
            );
            assert!(
                (-0.5..=max + 1e-9).contains(&s.z_d),
                "z_d {} (max {max})",
                s.z_d
            );
        }
        assert!(self.rig.sim.truth().z.is_finite(), "vehicle depth");
    }

    /// Advances simulated time, checking the daemon's output as it goes.
    pub fn advance(&mut self, duration: f64) {
        self.advance_collect(duration);
    }

    /// Messages the daemon sends while `duration` passes (checked as by [`Harness::advance`]).
    pub fn advance_collect(&mut self, duration: f64) -> Vec<MavMessage> {
        let end = self.time() + duration;
        let mut all = Vec::new();
        while self.time() < end - 1e-9 {
            let dt = 0.05f64.min(end - self.time());
            let before = mission_fingerprint(&self.rig);
            self.rig.advance(dt);
            self.clock.store(
                CLOCK_BASE + (self.time() * TICKS_PER_S as f64) as u64,
                Ordering::Relaxed,
            );
            let out = self.rig.take_gcs_messages();
            self.check_mission_change(&before, &out);
            self.observe(&out);
            self.check_state();
            all.extend(out);
        }
        all
    }

    /// The end of an input: our GCS keeps talking for a while, every ACK must have come, and
    /// the daemon must still heartbeat.
    pub fn finish(&mut self) {
        for _ in 0..3 {
            self.trusted(&depthpilot::analysis::gcs_client::heartbeat());
            self.advance(0.8);
        }
        assert!(self.due.is_empty(), "ACKs still due: {:?}", self.due);
    }
}

/// A param_id as a name: up to the first NUL, if UTF-8.
pub fn param_name(id: &[u8]) -> Option<&str> {
    let end = id.iter().position(|&b| b == 0).unwrap_or(id.len());
    std::str::from_utf8(&id[..end]).ok()
}

/// A MISSION_ITEM_INT with every field given.
#[allow(clippy::too_many_arguments)]
pub fn item_int(
    seq: u16,
    command: MavCmd,
    params: [f32; 4],
    x: i32,
    y: i32,
    z: f32,
) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        x,
        y,
        z,
        seq,
        command,
        target_system: OURS,
        target_component: AUTOPILOT_COMPID,
        autocontinue: 1,
        ..Default::default()
    }
}

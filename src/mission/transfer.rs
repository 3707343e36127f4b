//! The mission transfer protocol (vehicle side) as a pure state machine: messages and time in,
//! messages and events out. The shell routes `Outgoing::to` and turns events into STATUSTEXT,
//! profile rebuilds and persistence.
//!
//! Behaviour (mavlink.io mission service, ArduPilot's MissionItemProtocol, QGC's PlanManager):
//! - Upload: MISSION_COUNT -> MISSION_REQUEST_INT(0..n-1) -> MISSION_ITEM_INT (or legacy
//!   MISSION_ITEM) -> MISSION_ACK. Each item is validated on arrival, so a refusal names the bad
//!   item; the new mission replaces the old one only after the last item (atomic). A refused,
//!   cancelled (GCS MISSION_ACK) or timed-out upload keeps the old mission.
//! - Out-of-sequence items are dropped: one past the expected item gets the expected one
//!   re-requested at once; one already received (a slow GCS answering a repeated request) gets
//!   nothing, since the request for the expected one is already out. Without an item the
//!   request is repeated every `rerequest_s` (ArduPilot: 1 s, under QGC's 1.5 s and within
//!   MAVSDK's retry budget); after `upload_timeout_s` of silence (ArduPilot: 8 s) the upload is
//!   cancelled with MAV_MISSION_OPERATION_CANCELLED.
//! - One upload at a time: a second GCS gets MAV_MISSION_DENIED; the same GCS sending a new
//!   MISSION_COUNT restarts its upload. Downloads are served from the accepted mission at any
//!   time (uploads are atomic, so it is always consistent).
//! - If the final ACK is lost and the GCS resends the last item, the final ACK is repeated.
//! - Download: MISSION_REQUEST_LIST -> MISSION_COUNT (opaque_id = mission id) ->
//!   MISSION_REQUEST_INT -> MISSION_ITEM_INT. Legacy MISSION_REQUEST is answered with MISSION_ITEM
//!   as ArduPilot does (scripts written for ArduPilot wait for it), or with MISSION_ITEM_INT as
//!   mavlink.io recommends if `legacy_request_answer_int` is set.
//! - Fence and rally: MISSION_COUNT 0 on download, COUNT 0 / CLEAR_ALL accepted, any other upload
//!   MAV_MISSION_UNSUPPORTED.
//! - MISSION_CLEAR_ALL clears (DENIED while another GCS uploads); MISSION_SET_CURRENT is checked
//!   and reported as an event (the shell broadcasts MISSION_CURRENT or a STATUSTEXT).
//! - Messages addressed to another system/component are ignored; so are calls with a non-finite
//!   `now` (a NaN time must not wedge the timeouts).

#![allow(deprecated)] // MISSION_ITEM, MISSION_REQUEST, MISSION_SET_CURRENT: still sent by GCSs

use mavlink::dialects::ardupilotmega::{
    MavMessage, MavMissionResult, MavMissionType, MISSION_ACK_DATA, MISSION_COUNT_DATA,
    MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA,
};
use mavlink::MessageData;

use super::item::{validate_item, Mission, MissionItem, MissionLimits, MissionRefusal};

/// A MAVLink (sysid, compid) pair.
pub type Peer = (u8, u8);

/// A message to send to `to` (its target fields are already set to `to`).
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    pub to: Peer,
    pub msg: MavMessage,
}

/// What the shell must act on.
#[derive(Debug, Clone, PartialEq)]
pub enum MissionEvent {
    /// The accepted mission changed (upload accepted, COUNT 0, CLEAR_ALL): rebuild the profile,
    /// persist it, bump MISSION_CURRENT.mission_id.
    Changed { change_count: u64, mission_id: u32 },
    /// An upload was refused (MISSION_ACK with `refusal.result` sent); old mission kept.
    UploadRefused { from: Peer, refusal: MissionRefusal },
    /// An upload ended without a mission (timeout or GCS cancel); old mission kept.
    UploadCancelled { from: Peer, reason: &'static str },
    /// A GCS tried to upload while another one was uploading (DENIED sent).
    UploadDenied { from: Peer, busy_with: Peer },
    /// MISSION_SET_CURRENT accepted: restart the profile at `seq`, broadcast MISSION_CURRENT.
    SetCurrent { seq: u16 },
    /// MISSION_SET_CURRENT refused: broadcast a STATUSTEXT with `reason`.
    SetCurrentRefused { seq: u16, reason: String },
}

/// Output of `handle` / `poll`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Reply {
    pub out: Vec<Outgoing>,
    pub events: Vec<MissionEvent>,
}

impl Reply {
    fn send(&mut self, to: Peer, msg: MavMessage) {
        self.out.push(Outgoing { to, msg });
    }
}

/// A MISSION_ITEM_INT decoded from its payload without the dialect's enum checks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawMissionItem {
    pub item: MissionItem,
    /// (target_system, target_component) of the message.
    pub target: Peer,
    pub mission_type: MavMissionType,
}

impl RawMissionItem {
    /// MAVLink message id of MISSION_ITEM_INT.
    pub const MSG_ID: u32 = MISSION_ITEM_INT_DATA::ID;

    /// Decodes a MISSION_ITEM_INT payload (MAVLink 2 trims trailing zeros: shorter payloads are
    /// zero-padded). `None` if it is longer than the message or its mission_type is unknown.
    pub fn decode(payload: &[u8]) -> Option<Self> {
        let mut p = [0u8; 38];
        p.get_mut(..payload.len())?.copy_from_slice(payload);
        let f32_at = |i: usize| f64::from(f32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]));
        let i32_at = |i: usize| i32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
        let u16_at = |i: usize| u16::from_le_bytes([p[i], p[i + 1]]);
        let mission_type = <MavMissionType as num_traits::FromPrimitive>::from_u8(p[37])?;
        Some(Self {
            item: MissionItem {
                param1: f32_at(0),
                param2: f32_at(4),
                param3: f32_at(8),
                param4: f32_at(12),
                x: i32_at(16),
                y: i32_at(20),
                z: f32_at(24),
                seq: u16_at(28),
                command: u16_at(30),
                frame: p[34],
                current: p[35] != 0,
                autocontinue: p[36] != 0,
            },
            target: (p[32], p[33]),
            mission_type,
        })
    }
}

/// Settings of the transfer service.
#[derive(Debug, Clone, PartialEq)]
pub struct TransferConfig {
    /// Our (sysid, compid): messages must target it (or 0 = broadcast).
    pub own: Peer,
    /// Re-request the expected item after this long without it, s.
    pub rerequest_s: f64,
    /// Cancel an upload after this long without any item, s.
    pub upload_timeout_s: f64,
    /// Largest MISSION_COUNT accepted (MAV_MISSION_NO_SPACE above).
    pub max_items: u16,
    /// Answer legacy MISSION_REQUEST with MISSION_ITEM_INT instead of MISSION_ITEM.
    pub legacy_request_answer_int: bool,
    /// Validation limits (DP_MAX_DEPTH ...).
    pub limits: MissionLimits,
}

impl Default for TransferConfig {
    fn default() -> Self {
        Self {
            own: (1, 1),
            rerequest_s: 1.0,
            upload_timeout_s: 8.0,
            max_items: 2000,
            legacy_request_answer_int: false,
            limits: MissionLimits::default(),
        }
    }
}

#[derive(Debug, Clone)]
struct Upload {
    from: Peer,
    count: u16,
    items: Vec<MissionItem>,
    last_rx: f64,
    last_request: f64,
}

#[derive(Debug, Clone, Copy)]
struct Finished {
    from: Peer,
    count: u16,
    result: MavMissionResult,
    opaque_id: u32,
}

/// The mission transfer service; holds the accepted mission.
#[derive(Debug, Clone)]
pub struct MissionService {
    cfg: TransferConfig,
    mission: Mission,
    change_count: u64,
    upload: Option<Upload>,
    last_finished: Option<Finished>,
}

fn ack(
    to: Peer,
    result: MavMissionResult,
    mission_type: MavMissionType,
    opaque_id: u32,
) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: to.0,
        target_component: to.1,
        mavtype: result,
        mission_type,
        opaque_id,
    })
}

fn request(to: Peer, seq: u16) -> MavMessage {
    MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq,
        target_system: to.0,
        target_component: to.1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    })
}

fn count_msg(to: Peer, count: u16, mission_type: MavMissionType, opaque_id: u32) -> MavMessage {
    MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count,
        target_system: to.0,
        target_component: to.1,
        mission_type,
        opaque_id,
    })
}

const MISSION: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;

impl MissionService {
    pub fn new(cfg: TransferConfig) -> Self {
        Self {
            cfg,
            mission: Mission::empty(),
            change_count: 0,
            upload: None,
            last_finished: None,
        }
    }

    /// Starts with `mission` (e.g. from `--mission FILE` or the persisted state) without counting
    /// it as a change.
    pub fn with_mission(cfg: TransferConfig, mission: Mission) -> Self {
        Self {
            mission,
            ..Self::new(cfg)
        }
    }

    /// The accepted mission.
    pub fn mission(&self) -> &Mission {
        &self.mission
    }

    /// Increments whenever the accepted mission changes.
    pub fn change_count(&self) -> u64 {
        self.change_count
    }

    /// True while an upload is in progress.
    pub fn upload_in_progress(&self) -> bool {
        self.upload.is_some()
    }

    pub fn config(&self) -> &TransferConfig {
        &self.cfg
    }

    /// New limits (DP_MAX_DEPTH changed). They apply to later uploads; whether the accepted
    /// mission still fits is for the caller to check with `Mission::revalidate`.
    pub fn set_limits(&mut self, limits: MissionLimits) {
        self.cfg.limits = limits;
    }

    /// Replaces the mission locally (e.g. `--mission` at start, a file load command); counts as
    /// a change. Refused while an upload is in progress.
    pub fn replace_mission(&mut self, mission: Mission) -> Result<MissionEvent, &'static str> {
        if self.upload.is_some() {
            return Err("a mission upload is in progress");
        }
        Ok(self.accept(mission))
    }

    /// Checks a set-current request (MISSION_SET_CURRENT or MAV_CMD_DO_SET_MISSION_CURRENT).
    pub fn set_current(&self, seq: u16) -> MissionEvent {
        let refuse = |reason: String| MissionEvent::SetCurrentRefused { seq, reason };
        if self.mission.len() <= 1 {
            return refuse("no mission".into());
        }
        let Some(item) = self.mission.items().get(usize::from(seq)) else {
            return refuse(format!(
                "item {seq} beyond the mission's {} items",
                self.mission.len()
            ));
        };
        if seq == 0 || !item.is_nav() {
            return refuse(format!("item {seq} is not a waypoint / nav item"));
        }
        MissionEvent::SetCurrent { seq }
    }

    fn accept(&mut self, mission: Mission) -> MissionEvent {
        self.mission = mission;
        self.change_count += 1;
        MissionEvent::Changed {
            change_count: self.change_count,
            mission_id: self.mission.id(),
        }
    }

    fn addressed_to_us(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == self.cfg.own.0 || target_system == 0)
            && (target_component == self.cfg.own.1 || target_component == 0)
    }

    /// Handles one received message from `from`.
    pub fn handle(&mut self, now: f64, from: Peer, msg: &MavMessage) -> Reply {
        let mut r = Reply::default();
        if !now.is_finite() {
            return r;
        }
        match msg {
            MavMessage::MISSION_COUNT(d)
                if self.addressed_to_us(d.target_system, d.target_component) =>
            {
                self.on_count(now, from, d.count, d.mission_type, &mut r)
            }
            MavMessage::MISSION_ITEM_INT(d)
                if self.addressed_to_us(d.target_system, d.target_component) =>
            {
                let item = Ok(MissionItem::from_mavlink_int(d));
                self.on_item(now, from, d.seq, d.mission_type, item, &mut r)
            }
            MavMessage::MISSION_ITEM(d)
                if self.addressed_to_us(d.target_system, d.target_component) =>
            {
                let item = MissionItem::from_mavlink_float(d);
                self.on_item(now, from, d.seq, d.mission_type, item, &mut r)
            }
            MavMessage::MISSION_REQUEST_LIST(d)
                if self.addressed_to_us(d.target_system, d.target_component) =>
            {
                let msg = if d.mission_type == MISSION {
                    count_msg(from, self.mission.len() as u16, MISSION, self.mission.id())
                } else if d.mission_type == MavMissionType::MAV_MISSION_TYPE_ALL {
                    ack(
                        from,
                        MavMissionResult::MAV_MISSION_UNSUPPORTED,
                        d.mission_type,
                        0,
                    )
                } else {
                    // Fence / rally: none, reported as an empty plan (QGC's expectation).
                    count_msg(from, 0, d.mission_type, 0)
                };
                r.send(from, msg);
            }
            MavMessage::MISSION_REQUEST_INT(d)
                if self.addressed_to_us(d.target_system, d.target_component) =>
            {
                self.on_request(from, d.seq, d.mission_type, true, &mut r)
            }
            MavMessage::MISSION_REQUEST(d)
                if self.addressed_to_us(d.target_system, d.target_component) =>
            {
                let int = self.cfg.legacy_request_answer_int;
                self.on_request(from, d.seq, d.mission_type, int, &mut r)
            }
            // A GCS's MISSION_ACK ends a download (nothing to do) or cancels its own upload.
            MavMessage::MISSION_ACK(d)
                if self.addressed_to_us(d.target_system, d.target_component)
                    && d.mission_type == MISSION
                    && self.upload.as_ref().is_some_and(|u| u.from == from) =>
            {
                self.upload = None;
                r.events.push(MissionEvent::UploadCancelled {
                    from,
                    reason: "cancelled by the ground station",
                });
            }
            MavMessage::MISSION_CLEAR_ALL(d)
                if self.addressed_to_us(d.target_system, d.target_component) =>
            {
                self.on_clear(from, d.mission_type, &mut r)
            }
            // Partial writes would break atomic replacement; partial reads are not needed by QGC,
            // MAVSDK or MAVProxy's `wp` commands. Both are answered, never ignored.
            MavMessage::MISSION_WRITE_PARTIAL_LIST(d)
                if self.addressed_to_us(d.target_system, d.target_component) =>
            {
                let res = MavMissionResult::MAV_MISSION_UNSUPPORTED;
                r.send(from, ack(from, res, d.mission_type, 0));
            }
            MavMessage::MISSION_REQUEST_PARTIAL_LIST(d)
                if self.addressed_to_us(d.target_system, d.target_component) =>
            {
                let res = MavMissionResult::MAV_MISSION_UNSUPPORTED;
                r.send(from, ack(from, res, d.mission_type, 0));
            }
            MavMessage::MISSION_SET_CURRENT(d)
                if self.addressed_to_us(d.target_system, d.target_component) =>
            {
                r.events.push(self.set_current(d.seq));
            }
            _ => {}
        }
        r
    }

    /// Handles a MISSION_ITEM_INT decoded by `RawMissionItem::decode` because the dialect could
    /// not parse it (a command or frame number it does not know): it gets the specific refusal
    /// (MAV_MISSION_UNSUPPORTED / _FRAME) instead of being dropped and timing out.
    pub fn handle_raw_item(&mut self, now: f64, from: Peer, raw: &RawMissionItem) -> Reply {
        let mut r = Reply::default();
        if now.is_finite() && self.addressed_to_us(raw.target.0, raw.target.1) {
            let it = raw.item;
            self.on_item(now, from, it.seq, raw.mission_type, Ok(it), &mut r);
        }
        r
    }

    /// Timeouts and re-requests; call it regularly (e.g. every 100 ms).
    pub fn poll(&mut self, now: f64) -> Reply {
        let mut r = Reply::default();
        if !now.is_finite() {
            return r;
        }
        let Some(up) = self.upload.as_mut() else {
            return r;
        };
        if now - up.last_rx >= self.cfg.upload_timeout_s {
            let from = up.from;
            self.upload = None;
            r.send(
                from,
                ack(
                    from,
                    MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                    MISSION,
                    0,
                ),
            );
            r.events.push(MissionEvent::UploadCancelled {
                from,
                reason: "timed out waiting for mission items",
            });
        } else if now - up.last_request >= self.cfg.rerequest_s {
            up.last_request = now;
            let seq = up.items.len() as u16;
            r.send(up.from, request(up.from, seq));
        }
        r
    }

    fn on_count(
        &mut self,
        now: f64,
        from: Peer,
        count: u16,
        mission_type: MavMissionType,
        r: &mut Reply,
    ) {
        use MavMissionResult as R;
        if mission_type != MISSION {
            // Fence / rally: only "nothing" can be stored.
            let res = if count == 0 && mission_type != MavMissionType::MAV_MISSION_TYPE_ALL {
                R::MAV_MISSION_ACCEPTED
            } else {
                R::MAV_MISSION_UNSUPPORTED
            };
            r.send(from, ack(from, res, mission_type, 0));
            return;
        }
        if let Some(up) = &self.upload {
            if up.from != from {
                r.send(from, ack(from, R::MAV_MISSION_DENIED, MISSION, 0));
                r.events.push(MissionEvent::UploadDenied {
                    from,
                    busy_with: up.from,
                });
                return;
            }
            // Same GCS: it restarts (e.g. its COUNT was resent); drop the partial upload.
            self.upload = None;
        }
        if count > self.cfg.max_items {
            let refusal = MissionRefusal {
                seq: 0,
                result: R::MAV_MISSION_NO_SPACE,
                reason: format!("{count} items, at most {} fit", self.cfg.max_items),
            };
            r.send(from, ack(from, refusal.result, MISSION, 0));
            r.events.push(MissionEvent::UploadRefused { from, refusal });
            return;
        }
        if count == 0 {
            // An empty upload clears the mission (mavlink.io).
            let ev = self.accept(Mission::empty());
            self.finish(from, 0, R::MAV_MISSION_ACCEPTED, r);
            r.events.push(ev);
            return;
        }
        self.upload = Some(Upload {
            from,
            count,
            items: Vec::with_capacity(usize::from(count)),
            last_rx: now,
            last_request: now,
        });
        r.send(from, request(from, 0));
    }

    fn finish(&mut self, from: Peer, count: u16, result: MavMissionResult, r: &mut Reply) {
        let opaque_id = if result == MavMissionResult::MAV_MISSION_ACCEPTED {
            self.mission.id()
        } else {
            0
        };
        self.last_finished = Some(Finished {
            from,
            count,
            result,
            opaque_id,
        });
        r.send(from, ack(from, result, MISSION, opaque_id));
    }

    fn refuse_upload(&mut self, from: Peer, refusal: MissionRefusal, r: &mut Reply) {
        self.upload = None;
        let count = usize::from(refusal.seq) + 1;
        self.finish(
            from,
            count.min(usize::from(u16::MAX)) as u16,
            refusal.result,
            r,
        );
        r.events.push(MissionEvent::UploadRefused { from, refusal });
    }

    fn on_item(
        &mut self,
        now: f64,
        from: Peer,
        seq: u16,
        mission_type: MavMissionType,
        item: Result<MissionItem, MavMissionResult>,
        r: &mut Reply,
    ) {
        use MavMissionResult as R;
        if mission_type != MISSION {
            r.send(from, ack(from, R::MAV_MISSION_UNSUPPORTED, mission_type, 0));
            return;
        }
        let Some(up) = self.upload.as_mut() else {
            // Our final ACK may have been lost: repeat it for a resent last item.
            match self.last_finished {
                Some(f) if f.from == from && f.count > 0 && seq == f.count - 1 => {
                    r.send(from, ack(from, f.result, MISSION, f.opaque_id));
                }
                _ => r.send(from, ack(from, R::MAV_MISSION_ERROR, MISSION, 0)),
            }
            return;
        };
        if up.from != from {
            r.send(from, ack(from, R::MAV_MISSION_DENIED, MISSION, 0));
            return;
        }
        let expected = up.items.len() as u16;
        if seq > expected {
            // Skipped ahead: drop it and ask again for the one we need (mavlink.io).
            up.last_request = now;
            r.send(from, request(from, expected));
            return;
        }
        if seq < expected {
            // One we have: the answer to an earlier request of ours, while the request for the
            // one we need is already out (and the timer repeats it). Asking again for each such
            // echo made a GCS slower than the re-request interval answer every request twice,
            // then four times: MAVProxy behind a sped-up telemetry stream took 5 s per item.
            return;
        }
        let checked = item
            .map_err(|result| MissionRefusal {
                seq,
                result,
                reason: "x/y not representable".into(),
            })
            .and_then(|it| validate_item(&it, &self.cfg.limits).map(|()| it));
        let item = match checked {
            Ok(it) => it,
            Err(refusal) => return self.refuse_upload(from, refusal, r),
        };
        up.items.push(item);
        up.last_rx = now;
        if up.items.len() < usize::from(up.count) {
            up.last_request = now;
            r.send(from, request(from, expected + 1));
            return;
        }
        let Some(done) = self.upload.take() else {
            return;
        };
        match Mission::new(done.items, &self.cfg.limits) {
            Ok(m) => {
                let ev = self.accept(m);
                self.finish(from, done.count, R::MAV_MISSION_ACCEPTED, r);
                r.events.push(ev);
            }
            Err(refusal) => self.refuse_upload(from, refusal, r),
        }
    }

    fn on_request(
        &mut self,
        from: Peer,
        seq: u16,
        mission_type: MavMissionType,
        int: bool,
        r: &mut Reply,
    ) {
        let item = if mission_type == MISSION {
            self.mission.items().get(usize::from(seq))
        } else {
            None
        };
        let msg = match item {
            Some(it) if int => MavMessage::MISSION_ITEM_INT(it.to_mavlink_int(from, MISSION)),
            Some(it) => MavMessage::MISSION_ITEM(it.to_mavlink_float(from, MISSION)),
            None => ack(
                from,
                MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
                mission_type,
                0,
            ),
        };
        r.send(from, msg);
    }

    fn on_clear(&mut self, from: Peer, mission_type: MavMissionType, r: &mut Reply) {
        use MavMissionResult as R;
        if mission_type == MavMissionType::MAV_MISSION_TYPE_FENCE
            || mission_type == MavMissionType::MAV_MISSION_TYPE_RALLY
        {
            r.send(from, ack(from, R::MAV_MISSION_ACCEPTED, mission_type, 0));
            return;
        }
        if let Some(up) = &self.upload {
            if up.from != from {
                r.send(from, ack(from, R::MAV_MISSION_DENIED, mission_type, 0));
                r.events.push(MissionEvent::UploadDenied {
                    from,
                    busy_with: up.from,
                });
                return;
            }
            self.upload = None;
        }
        if !self.mission.is_empty() {
            let ev = self.accept(Mission::empty());
            r.events.push(ev);
        }
        r.send(from, ack(from, R::MAV_MISSION_ACCEPTED, mission_type, 0));
    }
}

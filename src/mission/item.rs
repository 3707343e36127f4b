//! Mission items, their MAVLink conversions and their validation.
//!
//! Items are stored with raw command / frame numbers (so a file can name a command the MAVLink
//! dialect does not know and still get a precise refusal) and f64 parameters (so files round-trip
//! exactly; MAVLink's f32 values convert to f64 and back without loss).
//!
//! Semantics (docs/mavlink.md), seq 0 is the home position as on ArduPilot and is never executed:
//! - `NAV_WAYPOINT` 16 and `NAV_LOITER_TIME` 19: go to depth `-z`, then hold `param1` seconds.
//!   Frames: `GLOBAL_RELATIVE_ALT` 3 and `GLOBAL_RELATIVE_ALT_INT` 6 only (altitude relative to
//!   home = the surface, negative = depth). `GLOBAL` 0 / `GLOBAL_INT` 5 are refused with
//!   `MAV_MISSION_UNSUPPORTED_FRAME`: an altitude above mean sea level has no defined relation to
//!   depth without the surface's MSL altitude, which this vehicle does not know. x/y (lat/lon)
//!   are kept for round trips but do not affect the depth profile.
//! - `NAV_DELAY` 93: wait `param1` seconds at the current depth (`param1 = -1`, "time of day",
//!   is refused with `INVALID_PARAM1`).
//! - `DO_CHANGE_SPEED` 178: `param1` 2 = climb, 3 = descent (0/1, horizontal speeds, are accepted
//!   and ignored); `param2` m/s, 0 = step, -1 = no change, -2 = back to the default (REF_VSPEED).
//! - `NAV_RETURN_TO_LAUNCH` 20 and `NAV_LAND` 21: go to the surface (depth 0) at the climb speed,
//!   no hold; later items still run.
//! - Non-positional commands accept any frame. Parameters that are not used (acceptance radius,
//!   yaw, ...) are stored as sent, NaN included (QGC sends yaw = NaN).

// MISSION_ITEM (float) is deprecated but GCSs still send it; we must accept and answer it.
#![allow(deprecated)]

use std::fmt;

use mavlink::dialects::ardupilotmega::{
    MavCmd, MavFrame, MavMissionResult, MavMissionType, SpeedType, MISSION_ITEM_DATA,
    MISSION_ITEM_INT_DATA,
};
use num_traits::FromPrimitive;

/// `pub const NAME: wire = Enum::VARIANT as wire;` per pair: the dialect's numbers, typed as the
/// wire carries them.
macro_rules! wire_numbers {
    ($wire:ty, $dialect:ident: $($name:ident = $variant:ident),+ $(,)?) => {
        $(pub const $name: $wire = $dialect::$variant as $wire;)+
    };
}

/// MAV_CMD numbers this module knows, from the dialect (the wire carries them as u16).
pub mod cmd {
    use mavlink::dialects::ardupilotmega::MavCmd;

    wire_numbers!(u16, MavCmd:
        NAV_WAYPOINT = MAV_CMD_NAV_WAYPOINT, NAV_LOITER_TIME = MAV_CMD_NAV_LOITER_TIME,
        NAV_RETURN_TO_LAUNCH = MAV_CMD_NAV_RETURN_TO_LAUNCH, NAV_LAND = MAV_CMD_NAV_LAND,
        NAV_DELAY = MAV_CMD_NAV_DELAY, DO_CHANGE_SPEED = MAV_CMD_DO_CHANGE_SPEED,
    );
}

/// MAV_FRAME numbers this module knows, from the dialect (the wire carries them as u8).
pub mod frame {
    use mavlink::dialects::ardupilotmega::MavFrame;

    wire_numbers!(u8, MavFrame:
        GLOBAL = MAV_FRAME_GLOBAL, LOCAL_NED = MAV_FRAME_LOCAL_NED, MISSION = MAV_FRAME_MISSION,
        GLOBAL_RELATIVE_ALT = MAV_FRAME_GLOBAL_RELATIVE_ALT, LOCAL_ENU = MAV_FRAME_LOCAL_ENU,
        GLOBAL_INT = MAV_FRAME_GLOBAL_INT,
        GLOBAL_RELATIVE_ALT_INT = MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        LOCAL_OFFSET_NED = MAV_FRAME_LOCAL_OFFSET_NED,
        GLOBAL_TERRAIN_ALT = MAV_FRAME_GLOBAL_TERRAIN_ALT,
        GLOBAL_TERRAIN_ALT_INT = MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    );
}

/// A [`MissionItem`] from MISSION_ITEM or MISSION_ITEM_INT `d` (the fields they share) with
/// `x`, `y` in the int32 representation.
macro_rules! item_from_wire {
    ($d:expr, $x:expr, $y:expr) => {
        MissionItem {
            seq: $d.seq,
            frame: $d.frame as u8,
            command: $d.command as u16,
            current: $d.current != 0,
            autocontinue: $d.autocontinue != 0,
            param1: f64::from($d.param1),
            param2: f64::from($d.param2),
            param3: f64::from($d.param3),
            param4: f64::from($d.param4),
            x: $x,
            y: $y,
            z: f64::from($d.z),
        }
    };
}

/// MISSION_ITEM or MISSION_ITEM_INT (`$wire`) of `item` addressed to `target`, with `x`, `y` as
/// that message carries them.
macro_rules! item_to_wire {
    ($wire:ident, $item:expr, $target:expr, $mission_type:expr, $x:expr, $y:expr) => {
        $wire {
            param1: $item.param1 as f32,
            param2: $item.param2 as f32,
            param3: $item.param3 as f32,
            param4: $item.param4 as f32,
            x: $x,
            y: $y,
            z: $item.z as f32,
            seq: $item.seq,
            command: $item.mav_cmd().unwrap_or(MavCmd::DEFAULT),
            target_system: $target.0,
            target_component: $target.1,
            frame: $item.mav_frame().unwrap_or(MavFrame::DEFAULT),
            current: u8::from($item.current),
            autocontinue: u8::from($item.autocontinue),
            mission_type: $mission_type,
        }
    };
}

/// DO_CHANGE_SPEED `param1` values for vertical speeds (the dialect's SPEED_TYPE).
pub const SPEED_TYPE_CLIMB: f64 = SpeedType::SPEED_TYPE_CLIMB_SPEED as u32 as f64;
pub const SPEED_TYPE_DESCENT: f64 = SpeedType::SPEED_TYPE_DESCENT_SPEED as u32 as f64;
/// DO_CHANGE_SPEED `param2` sentinels.
pub const SPEED_NO_CHANGE: f64 = -1.0;
pub const SPEED_DEFAULT: f64 = -2.0;

/// Longest hold / delay accepted, s (one day): a larger value is a typo, not a plan.
pub const MAX_HOLD_S: f64 = 86_400.0;

/// One mission item, as MISSION_ITEM_INT carries it (x/y are the int32 fields: degE7 for global
/// frames, m * 1e4 for local frames, as-is for MAV_FRAME_MISSION). Equality treats NaN as equal
/// to NaN (QGC sends yaw = NaN), so the same mission compares equal to itself.
#[derive(Debug, Clone, Copy)]
pub struct MissionItem {
    pub seq: u16,
    pub frame: u8,
    pub command: u16,
    pub current: bool,
    pub autocontinue: bool,
    pub param1: f64,
    pub param2: f64,
    pub param3: f64,
    pub param4: f64,
    pub x: i32,
    pub y: i32,
    pub z: f64,
}

impl PartialEq for MissionItem {
    fn eq(&self, o: &Self) -> bool {
        let same = |a: f64, b: f64| a == b || (a.is_nan() && b.is_nan());
        (
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.x,
            self.y,
        ) == (
            o.seq,
            o.frame,
            o.command,
            o.current,
            o.autocontinue,
            o.x,
            o.y,
        ) && same(self.param1, o.param1)
            && same(self.param2, o.param2)
            && same(self.param3, o.param3)
            && same(self.param4, o.param4)
            && same(self.z, o.z)
    }
}

impl MissionItem {
    /// A home item (seq 0) at the surface, as ArduPilot stores it.
    pub fn home() -> Self {
        Self {
            seq: 0,
            frame: frame::GLOBAL,
            command: cmd::NAV_WAYPOINT,
            current: false,
            autocontinue: true,
            param1: 0.0,
            param2: 0.0,
            param3: 0.0,
            param4: 0.0,
            x: 0,
            y: 0,
            z: 0.0,
        }
    }

    /// A waypoint to `depth` m (z = -depth, frame GLOBAL_RELATIVE_ALT) holding `hold_s` seconds.
    pub fn waypoint(seq: u16, depth: f64, hold_s: f64) -> Self {
        Self {
            seq,
            frame: frame::GLOBAL_RELATIVE_ALT,
            command: cmd::NAV_WAYPOINT,
            param1: hold_s,
            z: -depth,
            ..Self::home()
        }
    }

    /// DO_CHANGE_SPEED of the climb (`SPEED_TYPE_CLIMB`) or descent (`SPEED_TYPE_DESCENT`) speed.
    pub fn change_speed(seq: u16, speed_type: f64, speed: f64) -> Self {
        Self {
            seq,
            frame: frame::MISSION,
            command: cmd::DO_CHANGE_SPEED,
            param1: speed_type,
            param2: speed,
            param3: -1.0,
            ..Self::home()
        }
    }

    /// Scale between the int32 x/y fields and the float (degrees / metres) representation.
    pub fn xy_scale(frame: u8) -> f64 {
        match frame {
            frame::GLOBAL
            | frame::GLOBAL_RELATIVE_ALT
            | frame::GLOBAL_INT
            | frame::GLOBAL_RELATIVE_ALT_INT
            | frame::GLOBAL_TERRAIN_ALT
            | frame::GLOBAL_TERRAIN_ALT_INT => 1e7,
            frame::MISSION => 1.0,
            _ => 1e4,
        }
    }

    /// x as degrees (global frames) or metres (local frames).
    pub fn x_float(&self) -> f64 {
        f64::from(self.x) / Self::xy_scale(self.frame)
    }

    /// y as degrees (global frames) or metres (local frames).
    pub fn y_float(&self) -> f64 {
        f64::from(self.y) / Self::xy_scale(self.frame)
    }

    /// Converts a float x/y (degrees / metres) into the int32 field; `None` if not representable.
    pub fn xy_to_int(value: f64, frame: u8) -> Option<i32> {
        let scaled = (value * Self::xy_scale(frame)).round();
        if scaled.is_finite() && scaled >= f64::from(i32::MIN) && scaled <= f64::from(i32::MAX) {
            Some(scaled as i32)
        } else {
            None
        }
    }

    /// From MISSION_ITEM_INT (lossless).
    pub fn from_mavlink_int(d: &MISSION_ITEM_INT_DATA) -> Self {
        item_from_wire!(d, d.x, d.y)
    }

    /// From the deprecated float MISSION_ITEM: x/y are scaled to the int32 representation.
    pub fn from_mavlink_float(d: &MISSION_ITEM_DATA) -> Result<Self, MavMissionResult> {
        let frame = d.frame as u8;
        let x = Self::xy_to_int(f64::from(d.x), frame)
            .ok_or(MavMissionResult::MAV_MISSION_INVALID_PARAM5_X)?;
        let y = Self::xy_to_int(f64::from(d.y), frame)
            .ok_or(MavMissionResult::MAV_MISSION_INVALID_PARAM6_Y)?;
        Ok(item_from_wire!(d, x, y))
    }

    /// The command as the dialect's enum (`None` if the dialect does not know the number).
    pub fn mav_cmd(&self) -> Option<MavCmd> {
        MavCmd::from_u16(self.command)
    }

    /// The frame as the dialect's enum (`None` if the dialect does not know the number).
    pub fn mav_frame(&self) -> Option<MavFrame> {
        MavFrame::from_u8(self.frame)
    }

    /// As MISSION_ITEM_INT addressed to `target` (sysid, compid). Numbers unknown to the dialect
    /// (only possible for an unvalidated item) fall back to the enum defaults.
    pub fn to_mavlink_int(
        &self,
        target: (u8, u8),
        mission_type: MavMissionType,
    ) -> MISSION_ITEM_INT_DATA {
        item_to_wire!(
            MISSION_ITEM_INT_DATA,
            self,
            target,
            mission_type,
            self.x,
            self.y
        )
    }

    /// As the deprecated float MISSION_ITEM (what ArduPilot answers to MISSION_REQUEST).
    pub fn to_mavlink_float(
        &self,
        target: (u8, u8),
        mission_type: MavMissionType,
    ) -> MISSION_ITEM_DATA {
        let (x, y) = (self.x_float() as f32, self.y_float() as f32);
        item_to_wire!(MISSION_ITEM_DATA, self, target, mission_type, x, y)
    }

    /// True for the commands that take time and that MISSION_CURRENT / MISSION_ITEM_REACHED
    /// report (everything supported except DO_CHANGE_SPEED).
    pub fn is_nav(&self) -> bool {
        matches!(
            self.command,
            cmd::NAV_WAYPOINT
                | cmd::NAV_LOITER_TIME
                | cmd::NAV_DELAY
                | cmd::NAV_RETURN_TO_LAUNCH
                | cmd::NAV_LAND
        )
    }

    /// Target depth of a positional item (m, + down), `None` for the others.
    pub fn target_depth(&self) -> Option<f64> {
        match self.command {
            cmd::NAV_WAYPOINT | cmd::NAV_LOITER_TIME => Some(-self.z),
            cmd::NAV_RETURN_TO_LAUNCH | cmd::NAV_LAND => Some(0.0),
            _ => None,
        }
    }

    /// Hold / wait time at the item, s.
    pub fn hold_s(&self) -> f64 {
        match self.command {
            cmd::NAV_WAYPOINT | cmd::NAV_LOITER_TIME | cmd::NAV_DELAY => self.param1,
            _ => 0.0,
        }
    }

    /// The vertical speed a DO_CHANGE_SPEED sets (`param2`: m/s or a `SPEED_*` sentinel),
    /// `None` for the other items.
    pub fn speed_change(&self) -> Option<f64> {
        (self.command == cmd::DO_CHANGE_SPEED).then_some(self.param2)
    }
}

/// What validation checks against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionLimits {
    /// Deepest depth a mission may ask for, m (DP_MAX_DEPTH).
    pub max_depth: f64,
    /// Fastest vertical speed DO_CHANGE_SPEED may set, m/s.
    pub max_vspeed: f64,
}

impl Default for MissionLimits {
    fn default() -> Self {
        Self {
            max_depth: 10.0,
            max_vspeed: 5.0,
        }
    }
}

/// Why an item (and so the whole mission) was refused: the MISSION_ACK code and a one-line reason.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionRefusal {
    pub seq: u16,
    pub result: MavMissionResult,
    pub reason: String,
}

impl fmt::Display for MissionRefusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "item {}: {} ({:?})", self.seq, self.reason, self.result)
    }
}

impl std::error::Error for MissionRefusal {}

fn refuse(seq: u16, result: MavMissionResult, reason: String) -> Result<(), MissionRefusal> {
    Err(MissionRefusal {
        seq,
        result,
        reason,
    })
}

/// Checks one item at its position. Seq 0 (home) is only checked for being representable.
pub fn validate_item(item: &MissionItem, limits: &MissionLimits) -> Result<(), MissionRefusal> {
    use MavMissionResult as R;
    let seq = item.seq;
    if item.mav_cmd().is_none() {
        return refuse(
            seq,
            R::MAV_MISSION_UNSUPPORTED,
            format!("unknown command {}", item.command),
        );
    }
    if item.mav_frame().is_none() {
        return refuse(
            seq,
            R::MAV_MISSION_UNSUPPORTED_FRAME,
            format!("unknown frame {}", item.frame),
        );
    }
    if seq == 0 {
        // Home: ArduPilot overwrites it with the vehicle's home; nothing here executes it.
        return Ok(());
    }
    let hold_ok = |v: f64| v.is_finite() && (0.0..=MAX_HOLD_S).contains(&v);
    match item.command {
        cmd::NAV_WAYPOINT | cmd::NAV_LOITER_TIME => {
            if item.frame != frame::GLOBAL_RELATIVE_ALT
                && item.frame != frame::GLOBAL_RELATIVE_ALT_INT
            {
                return refuse(
                    seq,
                    R::MAV_MISSION_UNSUPPORTED_FRAME,
                    format!(
                        "frame {} not supported for depth: use 3 or 6 (relative to the surface)",
                        item.frame
                    ),
                );
            }
            if !hold_ok(item.param1) {
                return refuse(
                    seq,
                    R::MAV_MISSION_INVALID_PARAM1,
                    format!("hold time {} s invalid", item.param1),
                );
            }
            let depth = -item.z;
            if !depth.is_finite() || depth < 0.0 {
                return refuse(
                    seq,
                    R::MAV_MISSION_INVALID_PARAM7,
                    format!("depth {depth} m is above the surface or not a number"),
                );
            }
            if depth > limits.max_depth {
                return refuse(
                    seq,
                    R::MAV_MISSION_INVALID_PARAM7,
                    format!(
                        "depth {depth} m deeper than DP_MAX_DEPTH {} m",
                        limits.max_depth
                    ),
                );
            }
        }
        cmd::NAV_DELAY => {
            if !hold_ok(item.param1) {
                return refuse(
                    seq,
                    R::MAV_MISSION_INVALID_PARAM1,
                    format!(
                        "delay {} s invalid (time of day not supported)",
                        item.param1
                    ),
                );
            }
        }
        cmd::DO_CHANGE_SPEED => {
            let kind = item.param1;
            if !(kind == 0.0
                || kind == 1.0
                || kind == SPEED_TYPE_CLIMB
                || kind == SPEED_TYPE_DESCENT)
            {
                return refuse(
                    seq,
                    R::MAV_MISSION_INVALID_PARAM1,
                    format!("speed type {kind} invalid"),
                );
            }
            let v = item.param2;
            let sentinel = v == SPEED_NO_CHANGE || v == SPEED_DEFAULT;
            if !(sentinel || (v.is_finite() && (0.0..=limits.max_vspeed).contains(&v))) {
                return refuse(
                    seq,
                    R::MAV_MISSION_INVALID_PARAM2,
                    format!(
                        "speed {v} m/s invalid (0..{} m/s, -1 or -2)",
                        limits.max_vspeed
                    ),
                );
            }
        }
        cmd::NAV_RETURN_TO_LAUNCH | cmd::NAV_LAND => {}
        other => {
            return refuse(
                seq,
                R::MAV_MISSION_UNSUPPORTED,
                format!("command {other} not supported"),
            );
        }
    }
    Ok(())
}

/// A validated mission: items[i].seq == i, item 0 is home. Empty = no mission.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Mission {
    items: Vec<MissionItem>,
}

impl Mission {
    /// The empty mission.
    pub fn empty() -> Self {
        Self::default()
    }

    /// Validates every item (in order, first refusal wins) and the sequence numbers.
    pub fn new(items: Vec<MissionItem>, limits: &MissionLimits) -> Result<Self, MissionRefusal> {
        if items.len() > usize::from(u16::MAX) {
            return Err(MissionRefusal {
                seq: u16::MAX,
                result: MavMissionResult::MAV_MISSION_NO_SPACE,
                reason: format!("{} items, at most {} fit", items.len(), u16::MAX),
            });
        }
        for (i, item) in items.iter().enumerate() {
            if usize::from(item.seq) != i {
                return Err(MissionRefusal {
                    seq: item.seq,
                    result: MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
                    reason: format!("item at position {i} has seq {}", item.seq),
                });
            }
            validate_item(item, limits)?;
        }
        Ok(Self { items })
    }

    /// Checks the mission again, e.g. after DP_MAX_DEPTH changed.
    pub fn revalidate(&self, limits: &MissionLimits) -> Result<(), MissionRefusal> {
        self.items.iter().try_for_each(|i| validate_item(i, limits))
    }

    pub fn items(&self) -> &[MissionItem] {
        &self.items
    }

    /// Item count including home (what MISSION_COUNT carries).
    pub fn len(&self) -> usize {
        self.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Items after home (what MISSION_CURRENT.total carries).
    pub fn total_without_home(&self) -> u16 {
        self.items.len().saturating_sub(1) as u16
    }

    pub fn home(&self) -> Option<&MissionItem> {
        self.items.first()
    }

    /// Content hash (FNV-1a over every field), used as the MAVLink opaque mission id; 0 only for
    /// the empty mission.
    pub fn id(&self) -> u32 {
        if self.items.is_empty() {
            return 0;
        }
        let mut h: u32 = 0x811c_9dc5;
        let mut eat = |bytes: &[u8]| {
            for b in bytes {
                h ^= u32::from(*b);
                h = h.wrapping_mul(0x0100_0193);
            }
        };
        for it in &self.items {
            eat(&it.seq.to_le_bytes());
            eat(&[it.frame, u8::from(it.current), u8::from(it.autocontinue)]);
            eat(&it.command.to_le_bytes());
            for p in [it.param1, it.param2, it.param3, it.param4, it.z] {
                eat(&p.to_bits().to_le_bytes());
            }
            eat(&it.x.to_le_bytes());
            eat(&it.y.to_le_bytes());
        }
        h.max(1)
    }
}

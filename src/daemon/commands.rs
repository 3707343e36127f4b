//! The command service (COMMAND_LONG / COMMAND_INT / SET_MODE) and depth setpoints
//! (SET_POSITION_TARGET_*). Every command addressed to us gets exactly one COMMAND_ACK.

// SET_MODE, REQUEST_AUTOPILOT_CAPABILITIES and the *_INT frames are deprecated, but ground
// stations and scripts still send them.
#![allow(deprecated)]

use mavlink::dialects::ardupilotmega::{
    MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, MavSeverity, PositionTargetTypemask,
    ALTITUDE_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, MISSION_CURRENT_DATA,
    NAMED_VALUE_FLOAT_DATA, SYS_STATUS_DATA, VFR_HUD_DATA,
};
use mavlink::MessageData;

use super::services;
use super::vehicle::PendingCommand;
use super::{Daemon, Link, Outgoing, AUTOPILOT_COMPID};
use crate::autopilot::Mode;
use crate::daemon::gcs;
use crate::daemon::vehicle;
use crate::mission::transfer::MissionEvent;

/// How long a command forwarded to the vehicle may wait for the vehicle's ACK [s]; QGC gives up
/// after about 1.5 s.
const VEHICLE_COMMAND_TIMEOUT: f64 = 1.2;

/// The seven float parameters and the ids of a COMMAND_LONG or COMMAND_INT.
struct Command {
    command: MavCmd,
    params: [f32; 7],
    target_system: u8,
    target_component: u8,
    /// COMMAND_INT's frame, None for COMMAND_LONG.
    frame: Option<MavFrame>,
}

impl Daemon {
    pub(super) fn command_message(
        &mut self,
        wall: f64,
        sender: (u8, u8),
        message: &MavMessage,
        out: &mut Vec<Outgoing>,
    ) {
        let command = match message {
            MavMessage::COMMAND_LONG(c) => Command {
                command: c.command,
                params: [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ],
                target_system: c.target_system,
                target_component: c.target_component,
                frame: None,
            },
            MavMessage::COMMAND_INT(c) => Command {
                command: c.command,
                // x and y are scaled integers; no command we take uses them as numbers.
                params: [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ],
                target_system: c.target_system,
                target_component: c.target_component,
                frame: Some(c.frame),
            },
            MavMessage::SET_MODE(m) => {
                // No acknowledgement exists for SET_MODE; a refusal is told by STATUSTEXT.
                if m.target_system == self.system_id {
                    let result =
                        self.set_mode_from(wall, m.base_mode.bits().into(), m.custom_mode, out);
                    if result != MavResult::MAV_RESULT_ACCEPTED {
                        tracing::debug!("SET_MODE {} refused: {result:?}", m.custom_mode);
                    }
                }
                return;
            }
            _ => return,
        };
        if !(command.target_system == self.system_id || command.target_system == 0)
            || !(command.target_component == AUTOPILOT_COMPID || command.target_component == 0)
        {
            // Not for our component: the addressed component answers, not us.
            return;
        }
        if let Some(result) = self.execute(wall, sender, &command, out) {
            out.push(Outgoing {
                link: Link::Gcs,
                message: gcs::command_ack(command.command, result, sender.0, sender.1),
            });
        }
    }

    /// Runs one command; None when the ACK comes later (forwarded to the vehicle).
    fn execute(
        &mut self,
        wall: f64,
        sender: (u8, u8),
        c: &Command,
        out: &mut Vec<Outgoing>,
    ) -> Option<MavResult> {
        let p = c.params;
        Some(match c.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => return self.arm_disarm(wall, sender, p, out),
            MavCmd::MAV_CMD_DO_SET_MODE => self.set_mode_from(wall, p[0] as u32, p[1] as u32, out),
            MavCmd::MAV_CMD_MISSION_START => self.mission_start(wall, p, out),
            MavCmd::MAV_CMD_REQUEST_MESSAGE => return self.request_message(sender, p, out),
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                out.push(ack_first(c.command, sender));
                out.push(Outgoing {
                    link: Link::Gcs,
                    message: gcs::autopilot_version(services::UID),
                });
                return None;
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => self.set_message_interval(p),
            MavCmd::MAV_CMD_DO_CHANGE_ALTITUDE => self.change_altitude(c, out),
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT => {
                if !(p[0].is_finite()
                    && p[0] >= 0.0
                    && p[0] <= f32::from(u16::MAX)
                    && p[0].fract() == 0.0)
                {
                    return Some(MavResult::MAV_RESULT_DENIED);
                }
                let event = self.missions.set_current(p[0] as u16);
                let accepted = matches!(event, MissionEvent::SetCurrent { .. });
                self.mission_event(wall, event, out);
                if accepted {
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_DENIED
                }
            }
            MavCmd::MAV_CMD_NAV_LAND | MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => {
                self.mode_result(wall, Mode::Surface, out)
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        })
    }

    fn arm_disarm(
        &mut self,
        wall: f64,
        sender: (u8, u8),
        p: [f32; 7],
        out: &mut Vec<Outgoing>,
    ) -> Option<MavResult> {
        if p[0] != 0.0 && p[0] != 1.0 {
            return Some(MavResult::MAV_RESULT_DENIED);
        }
        let Some(target) = self.view.sysid else {
            self.say(
                out,
                MavSeverity::MAV_SEVERITY_WARNING,
                "Arming refused: no vehicle",
            );
            return Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
        };
        if self.vehicle.pending_command.is_some() {
            return Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
        }
        if p[0] == 1.0 && self.mode().is_depth_mode() && !self.fresh_depth(wall) {
            self.say(
                out,
                MavSeverity::MAV_SEVERITY_WARNING,
                "Arming refused: no fresh depth",
            );
            return Some(MavResult::MAV_RESULT_DENIED);
        }
        // The vehicle decides; its ACK is relayed to the requester.
        out.push(Outgoing {
            link: Link::Vehicle,
            message: vehicle::command(target, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, p),
        });
        self.vehicle.pending_command = Some(PendingCommand {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            requester: sender,
            deadline: wall + VEHICLE_COMMAND_TIMEOUT,
        });
        None
    }

    /// DO_SET_MODE / SET_MODE: ArduSub takes only custom modes.
    fn set_mode_from(
        &mut self,
        wall: f64,
        base_mode: u32,
        custom_mode: u32,
        out: &mut Vec<Outgoing>,
    ) -> MavResult {
        if base_mode & MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as u32 == 0 {
            return MavResult::MAV_RESULT_FAILED;
        }
        match Mode::from_custom_mode(custom_mode) {
            Some(mode) => self.mode_result(wall, mode, out),
            None => {
                self.say(
                    out,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("Mode {custom_mode} not supported"),
                );
                MavResult::MAV_RESULT_UNSUPPORTED
            }
        }
    }

    fn mode_result(&mut self, wall: f64, mode: Mode, out: &mut Vec<Outgoing>) -> MavResult {
        match self.enter_mode(wall, mode, out) {
            Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
            Err(why) => {
                self.say(out, MavSeverity::MAV_SEVERITY_WARNING, &why);
                MavResult::MAV_RESULT_DENIED
            }
        }
    }

    fn mission_start(&mut self, wall: f64, p: [f32; 7], out: &mut Vec<Outgoing>) -> MavResult {
        // As ArduSub: whole missions only, and armed.
        if p[0] != 0.0 || p[1] != 0.0 {
            self.say(
                out,
                MavSeverity::MAV_SEVERITY_WARNING,
                "Mission start: only whole missions",
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        if !self.view.armed {
            self.say(
                out,
                MavSeverity::MAV_SEVERITY_WARNING,
                "Mission start refused: disarmed",
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        self.mode_result(wall, Mode::Auto, out)
    }

    fn request_message(
        &mut self,
        sender: (u8, u8),
        p: [f32; 7],
        out: &mut Vec<Outgoing>,
    ) -> Option<MavResult> {
        let id = p[0];
        let message = match id as u32 {
            _ if !id.is_finite() || id < 0.0 || id.fract() != 0.0 => {
                return Some(MavResult::MAV_RESULT_DENIED)
            }
            0 => self.own_heartbeat(),
            1 => self.own_sys_status(),
            42 => self.mission_current(),
            148 => gcs::autopilot_version(services::UID),
            242 => gcs::home_position(),
            436 => gcs::current_mode(self.mode()),
            435 => {
                let index = p[1];
                if index == 0.0 {
                    out.push(ack_first(MavCmd::MAV_CMD_REQUEST_MESSAGE, sender));
                    out.extend((1..=Mode::ALL.len()).filter_map(gcs::available_mode).map(
                        |message| Outgoing {
                            link: Link::Gcs,
                            message,
                        },
                    ));
                    return None;
                }
                match (index >= 1.0 && index.fract() == 0.0)
                    .then(|| gcs::available_mode(index as usize))
                    .flatten()
                {
                    Some(m) => m,
                    None => return Some(MavResult::MAV_RESULT_DENIED),
                }
            }
            _ => return Some(MavResult::MAV_RESULT_UNSUPPORTED),
        };
        out.push(ack_first(MavCmd::MAV_CMD_REQUEST_MESSAGE, sender));
        out.push(Outgoing {
            link: Link::Gcs,
            message,
        });
        None
    }

    /// depthpilot streams its depth messages once per control step and the rest at 1 Hz; it
    /// accepts "default" (0) for those and refuses custom rates it does not implement.
    fn set_message_interval(&mut self, p: [f32; 7]) -> MavResult {
        let (id, interval) = (p[0], p[1]);
        if !id.is_finite() || !interval.is_finite() {
            return MavResult::MAV_RESULT_DENIED;
        }
        // The messages depthpilot streams at fixed rates.
        const STREAMED: [u32; 7] = [
            HEARTBEAT_DATA::ID,
            SYS_STATUS_DATA::ID,
            GLOBAL_POSITION_INT_DATA::ID,
            VFR_HUD_DATA::ID,
            ALTITUDE_DATA::ID,
            MISSION_CURRENT_DATA::ID,
            NAMED_VALUE_FLOAT_DATA::ID,
        ];
        match id as u32 {
            id if STREAMED.contains(&id) && interval == 0.0 => MavResult::MAV_RESULT_ACCEPTED,
            id if STREAMED.contains(&id) => MavResult::MAV_RESULT_DENIED,
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    /// DO_CHANGE_ALTITUDE: p1 = altitude relative to the surface (negative = depth).
    fn change_altitude(&mut self, c: &Command, out: &mut Vec<Outgoing>) -> MavResult {
        if let Some(frame) = c.frame {
            if !matches!(
                frame,
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
                    | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                    | MavFrame::MAV_FRAME_GLOBAL
                    | MavFrame::MAV_FRAME_GLOBAL_INT
            ) {
                return MavResult::MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME;
            }
        }
        let depth = -f64::from(c.params[0]);
        match self.accept_depth_target(depth, "DO_CHANGE_ALTITUDE", out) {
            Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
            Err(result) => result,
        }
    }

    /// Validates and applies a depth target for ALT_HOLD / GUIDED, ramped from where their
    /// target is now.
    fn accept_depth_target(
        &mut self,
        depth: f64,
        what: &str,
        out: &mut Vec<Outgoing>,
    ) -> Result<(), MavResult> {
        if !matches!(self.mode(), Mode::AltHold | Mode::Guided) {
            self.say(
                out,
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("{what} needs ALT_HOLD or GUIDED"),
            );
            return Err(MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
        }
        if !self.valid_target(depth) {
            let max = self.snapshot.dp_max_depth;
            self.say(
                out,
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("{what} refused: depth {depth:.2} not in 0..{max:.1}"),
            );
            return Err(MavResult::MAV_RESULT_DENIED);
        }
        let t = self.vehicle_time();
        if let Some(hold) = self.active.setpoint_target() {
            hold.setpoint(depth, t, &self.snapshot);
        }
        Ok(())
    }

    pub(super) fn setpoint_message(
        &mut self,
        _wall: f64,
        message: &MavMessage,
        out: &mut Vec<Outgoing>,
    ) {
        let (target_system, type_mask, depth, what) = match message {
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(m) => {
                // ArduSub: alt above home, negative = depth; only z is used for depth.
                (
                    m.target_system,
                    m.type_mask,
                    -f64::from(m.alt),
                    "Position target",
                )
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) => {
                if m.target_system != self.system_id {
                    // For another system: not ours to judge, not even its frame.
                    return;
                }
                let depth = match m.coordinate_frame {
                    MavFrame::MAV_FRAME_LOCAL_NED => f64::from(m.z),
                    MavFrame::MAV_FRAME_LOCAL_OFFSET_NED => {
                        // Outside the hold modes the setpoint is refused whatever its depth.
                        let target = self.active.setpoint_target().map_or(0.0, |h| h.target());
                        target + f64::from(m.z)
                    }
                    _ => {
                        self.say(
                            out,
                            MavSeverity::MAV_SEVERITY_WARNING,
                            "Position target: frame not supported",
                        );
                        return;
                    }
                };
                (m.target_system, m.type_mask, depth, "Position target")
            }
            _ => return,
        };
        if target_system != self.system_id {
            return;
        }
        if type_mask.contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE) {
            return;
        }
        // No ACK exists for these messages; a refusal is told by STATUSTEXT and changes nothing.
        let _ = self.accept_depth_target(depth, what, out);
    }
}

/// The COMMAND_ACK(ACCEPTED) that must precede a requested message.
fn ack_first(command: MavCmd, sender: (u8, u8)) -> Outgoing {
    Outgoing {
        link: Link::Gcs,
        message: gcs::command_ack(command, MavResult::MAV_RESULT_ACCEPTED, sender.0, sender.1),
    }
}

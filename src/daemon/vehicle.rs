//! What depthpilot knows of the vehicle, from its telemetry, and the messages it sends the vehicle as
//! its pilot. Pure: messages and times are passed in.
//!
//! Vehicle time is the `time_boot_ms` of the vehicle's messages. VFR_HUD carries none, so a VFR_HUD
//! depth is stamped with the newest `time_boot_ms` seen on the link (documented offset of up to one
//! message period).

use depthpilot_link::messages;
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavMessage, MavModeFlag, MavParamType, MavType, SubMode, GLOBAL_POSITION_INT_DATA,
    LOCAL_POSITION_NED_DATA, MANUAL_CONTROL_DATA, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
    SCALED_PRESSURE2_DATA, VFR_HUD_DATA,
};
use mavlink::MessageData;

/// ArduSub's MANUAL custom mode, which depthpilot keeps the vehicle in.
pub const VEHICLE_MANUAL_MODE: u32 = SubMode::SUB_MODE_MANUAL as u32;

/// Standard gravity used to turn pressure into depth [m/s^2].
const GRAVITY: f64 = 9.80665;

pub use crate::params::DepthSource;

impl DepthSource {
    /// MAVLink message id to request at a high rate.
    pub fn message_id(self) -> u32 {
        match self {
            DepthSource::GlobalPositionInt => GLOBAL_POSITION_INT_DATA::ID,
            DepthSource::VfrHud => VFR_HUD_DATA::ID,
            DepthSource::ScaledPressure2 => SCALED_PRESSURE2_DATA::ID,
            DepthSource::LocalPositionNed => LOCAL_POSITION_NED_DATA::ID,
        }
    }

    /// Message name, for status lines.
    pub fn name(self) -> &'static str {
        match self {
            DepthSource::GlobalPositionInt => GLOBAL_POSITION_INT_DATA::NAME,
            DepthSource::VfrHud => VFR_HUD_DATA::NAME,
            DepthSource::ScaledPressure2 => SCALED_PRESSURE2_DATA::NAME,
            DepthSource::LocalPositionNed => LOCAL_POSITION_NED_DATA::NAME,
        }
    }
}

/// A command forwarded to the vehicle whose ACK is relayed to the requester.
pub(crate) struct PendingCommand {
    pub(crate) command: MavCmd,
    pub(crate) requester: (u8, u8),
    /// Wall time after which the requester is told FAILED.
    pub(crate) deadline: f64,
}

/// What depthpilot asked of the vehicle and last sent it, as its pilot.
pub(crate) struct VehicleLink {
    /// Wall and vehicle time of the last MANUAL_CONTROL, and its z.
    pub(crate) manual_control_wall: f64,
    pub(crate) manual_control_t: f64,
    pub(crate) last_z: i16,
    /// Wall time the depth stream was last asked for.
    pub(crate) streams_requested_at: Option<f64>,
    /// Wall time MANUAL was last asked for.
    pub(crate) mode_requested_at: f64,
    pub(crate) pending_command: Option<PendingCommand>,
    /// The surface pressure taken from the first reading when DEPTH_P0 is 0 [hPa].
    pub(crate) pressure_zero: Option<f64>,
}

impl Default for VehicleLink {
    fn default() -> Self {
        Self {
            manual_control_wall: f64::NEG_INFINITY,
            manual_control_t: f64::NEG_INFINITY,
            last_z: crate::control::thrust::NEUTRAL_Z,
            streams_requested_at: None,
            mode_requested_at: f64::NEG_INFINITY,
            pending_command: None,
            pressure_zero: None,
        }
    }
}

/// Conversion constants for a pressure depth source.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PressureModel {
    /// Absolute pressure at the surface [hPa].
    pub surface_hpa: f64,
    /// Water density [kg/m^3].
    pub density: f64,
}

/// One depth measurement in vehicle time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthSample {
    /// Vehicle time [s].
    pub t: f64,
    /// Depth [m, + down]. May be non-finite if the vehicle sent garbage; the estimator refuses it.
    pub depth: f64,
}

/// The vehicle as seen from its telemetry.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleView {
    /// System id of the vehicle's autopilot (from its HEARTBEAT).
    pub sysid: Option<u8>,
    /// Armed bit of the last autopilot HEARTBEAT.
    pub armed: bool,
    /// custom_mode of the last autopilot HEARTBEAT.
    pub custom_mode: Option<u32>,
    /// Wall time of the last autopilot HEARTBEAT [s].
    pub last_heartbeat: Option<f64>,
    /// Wall time of the last message of any kind [s].
    pub last_message: Option<f64>,
    /// Pilot gain the vehicle publishes (NAMED_VALUE_FLOAT PilotGain).
    pub pilot_gain: Option<f64>,
    /// Newest vehicle time seen [s].
    pub vehicle_time: Option<f64>,
}

impl Default for VehicleView {
    fn default() -> Self {
        Self::new()
    }
}

impl VehicleView {
    /// Nothing heard yet.
    pub fn new() -> Self {
        Self {
            sysid: None,
            armed: false,
            custom_mode: None,
            last_heartbeat: None,
            last_message: None,
            pilot_gain: None,
            vehicle_time: None,
        }
    }

    /// Takes in one message from the vehicle link; returns the depth sample if the message is the
    /// configured depth source.
    pub fn observe(
        &mut self,
        wall: f64,
        sender_sysid: u8,
        sender_compid: u8,
        message: &MavMessage,
        source: DepthSource,
        pressure: PressureModel,
    ) -> Option<DepthSample> {
        self.last_message = Some(wall);
        if let Some(t) = time_boot_ms(message) {
            let t = f64::from(t) / 1000.0;
            self.vehicle_time = Some(t);
        }
        match message {
            MavMessage::HEARTBEAT(hb)
                if sender_compid == 1 && hb.mavtype != MavType::MAV_TYPE_GCS =>
            {
                self.sysid = Some(sender_sysid);
                self.armed = hb
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                self.custom_mode = Some(hb.custom_mode);
                self.last_heartbeat = Some(wall);
                None
            }
            MavMessage::NAMED_VALUE_FLOAT(nv)
                if nv.name.to_str().map(|s| s.trim_end_matches('\0')) == Ok("PilotGain") =>
            {
                let gain = f64::from(nv.value);
                if gain.is_finite() && gain > 0.0 && gain <= 1.0 {
                    self.pilot_gain = Some(gain);
                }
                None
            }
            _ => depth_of(message, source, pressure, self.vehicle_time),
        }
    }
}

fn time_boot_ms(message: &MavMessage) -> Option<u32> {
    Some(match message {
        MavMessage::GLOBAL_POSITION_INT(m) => m.time_boot_ms,
        MavMessage::LOCAL_POSITION_NED(m) => m.time_boot_ms,
        MavMessage::SCALED_PRESSURE2(m) => m.time_boot_ms,
        MavMessage::ATTITUDE(m) => m.time_boot_ms,
        MavMessage::NAMED_VALUE_FLOAT(m) => m.time_boot_ms,
        MavMessage::SYSTEM_TIME(m) => m.time_boot_ms,
        _ => return None,
    })
}

fn depth_of(
    message: &MavMessage,
    source: DepthSource,
    pressure: PressureModel,
    vehicle_time: Option<f64>,
) -> Option<DepthSample> {
    let (t_ms, depth) = match (source, message) {
        (DepthSource::GlobalPositionInt, MavMessage::GLOBAL_POSITION_INT(m)) => {
            (m.time_boot_ms, -f64::from(m.relative_alt) / 1000.0)
        }
        (DepthSource::LocalPositionNed, MavMessage::LOCAL_POSITION_NED(m)) => {
            (m.time_boot_ms, f64::from(m.z))
        }
        (DepthSource::ScaledPressure2, MavMessage::SCALED_PRESSURE2(m)) => {
            let pascal = (f64::from(m.press_abs) - pressure.surface_hpa) * 100.0;
            (m.time_boot_ms, pascal / (pressure.density * GRAVITY))
        }
        (DepthSource::VfrHud, MavMessage::VFR_HUD(m)) => {
            return vehicle_time.map(|t| DepthSample {
                t,
                depth: -f64::from(m.alt),
            })
        }
        _ => return None,
    };
    Some(DepthSample {
        t: f64::from(t_ms) / 1000.0,
        depth,
    })
}

/// The pilot's stick state, as passed through to the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PilotSticks {
    /// Forward (+) / back.
    pub x: i16,
    /// Right (+) / left.
    pub y: i16,
    /// Vertical, 0..1000 with 500 neutral.
    pub z: i16,
    /// Yaw, clockwise +.
    pub r: i16,
    /// Buttons 0..15.
    pub buttons: u16,
}

impl PilotSticks {
    /// All axes neutral, no buttons.
    pub const NEUTRAL: PilotSticks = PilotSticks {
        x: 0,
        y: 0,
        z: 500,
        r: 0,
        buttons: 0,
    };
}

/// MANUAL_CONTROL for the vehicle: the pilot's x, y, r, buttons and the computed `z`.
pub fn manual_control(target: u8, sticks: PilotSticks, z: i16) -> MavMessage {
    MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
        x: sticks.x,
        y: sticks.y,
        z: z.clamp(0, 1000),
        r: sticks.r,
        buttons: sticks.buttons,
        target,
        ..Default::default()
    })
}

/// The GCS heartbeat depthpilot sends the vehicle (it is the vehicle's ground station).
pub fn gcs_heartbeat() -> MavMessage {
    messages::gcs_heartbeat_with(
        MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED | MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
    )
}

/// A COMMAND_LONG to the vehicle's autopilot.
pub fn command(target: u8, command: MavCmd, params: [f32; 7]) -> MavMessage {
    messages::command_long((target, 1), command, params, 0)
}

/// Asks the vehicle for MANUAL mode (DO_SET_MODE p1 = custom flag, p2 = 19).
pub fn set_manual_mode(target: u8) -> MavMessage {
    command(
        target,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, VEHICLE_MANUAL_MODE as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// Asks the vehicle to stream `message_id` every `interval_us` microseconds.
pub fn set_message_interval(target: u8, message_id: u32, interval_us: f32) -> MavMessage {
    command(
        target,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [message_id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// PARAM_SET of `name` (at most 16 characters) to `target_system`'s autopilot: `value` as it goes
/// on the wire (integers as float values, as QGC and MAVProxy send them), with its type.
pub fn param_set(
    target_system: u8,
    name: &str,
    value: f32,
    param_type: MavParamType,
) -> MavMessage {
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system,
        target_component: 1,
        param_id: name.into(),
        param_type,
    })
}

/// PARAM_REQUEST_READ of `name` (by name: index -1) from `target_system`'s autopilot.
pub fn param_request_read(target_system: u8, name: &str) -> MavMessage {
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system,
        target_component: 1,
        param_id: name.into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{
        MavAutopilot, MavState, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, SCALED_PRESSURE2_DATA,
        VFR_HUD_DATA,
    };

    const PRESSURE: PressureModel = PressureModel {
        surface_hpa: 1013.25,
        density: 1000.0,
    };

    #[test]
    fn depth_sources_convert_units_and_time() {
        let mut view = VehicleView::new();
        let gpi = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: 12_500,
            relative_alt: -1_234,
            ..Default::default()
        });
        let s = view
            .observe(0.0, 1, 1, &gpi, DepthSource::GlobalPositionInt, PRESSURE)
            .unwrap();
        assert_eq!(
            s,
            DepthSample {
                t: 12.5,
                depth: 1.234
            }
        );
        // Not the configured source: no sample, but vehicle time advances.
        assert!(view
            .observe(0.0, 1, 1, &gpi, DepthSource::VfrHud, PRESSURE)
            .is_none());
        let hud = MavMessage::VFR_HUD(VFR_HUD_DATA {
            alt: -2.5,
            ..Default::default()
        });
        let s = view
            .observe(0.0, 1, 1, &hud, DepthSource::VfrHud, PRESSURE)
            .unwrap();
        assert_eq!(
            s,
            DepthSample {
                t: 12.5,
                depth: 2.5
            }
        );
        let sp2 = MavMessage::SCALED_PRESSURE2(SCALED_PRESSURE2_DATA {
            time_boot_ms: 13_000,
            press_abs: (1013.25 + 98.0665) as f32,
            ..Default::default()
        });
        let s = view
            .observe(0.0, 1, 1, &sp2, DepthSource::ScaledPressure2, PRESSURE)
            .unwrap();
        assert_eq!(s.t, 13.0);
        assert!((s.depth - 1.0).abs() < 1e-4, "{}", s.depth);
    }

    #[test]
    fn heartbeat_from_autopilot_sets_armed_and_mode_but_gcs_heartbeat_does_not() {
        let mut view = VehicleView::new();
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 19,
            mavtype: MavType::MAV_TYPE_SUBMARINE,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        view.observe(3.0, 7, 1, &hb, DepthSource::VfrHud, PRESSURE);
        assert_eq!(view.sysid, Some(7));
        assert!(view.armed);
        assert_eq!(view.custom_mode, Some(19));
        let mut other = VehicleView::new();
        other.observe(
            3.0,
            255,
            190,
            &gcs_heartbeat(),
            DepthSource::VfrHud,
            PRESSURE,
        );
        assert_eq!(other.sysid, None);
    }
}

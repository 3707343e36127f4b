//! Messages depthpilot shows a ground station: its ArduSub-personality identity (HEARTBEAT,
//! AUTOPILOT_VERSION, AVAILABLE_MODES), acknowledgements and status text. Pure builders.

use crate::autopilot::Mode;
use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavModeProperty, MavProtocolCapability,
    MavResult, MavSeverity, MavStandardMode, MavState, MavSysStatusSensor, MavType, MissionState,
    ALTITUDE_DATA, AUTOPILOT_VERSION_DATA, AVAILABLE_MODES_DATA, COMMAND_ACK_DATA,
    CURRENT_MODE_DATA, FILE_TRANSFER_PROTOCOL_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA,
    HOME_POSITION_DATA, MISSION_CURRENT_DATA, NAMED_VALUE_FLOAT_DATA, STATUSTEXT_DATA,
    SYS_STATUS_DATA, VFR_HUD_DATA,
};

/// depthpilot's own version, as AUTOPILOT_VERSION.flight_sw_version encodes it
/// (major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_DEV 0).
pub const FLIGHT_SW_VERSION: u32 = 1 << 16;

/// What depthpilot really implements, for AUTOPILOT_VERSION.capabilities.
pub fn capabilities() -> MavProtocolCapability {
    MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
}

/// HEARTBEAT.system_status: CRITICAL while a failsafe is latched, UNINIT until the vehicle's
/// first heartbeat (its state is unknown), else ACTIVE when armed, STANDBY when not.
pub fn system_state(failsafe: bool, armed: bool, vehicle_heard: bool) -> MavState {
    match (failsafe, vehicle_heard, armed) {
        (true, _, _) => MavState::MAV_STATE_CRITICAL,
        (false, false, _) => MavState::MAV_STATE_UNINIT,
        (false, true, true) => MavState::MAV_STATE_ACTIVE,
        (false, true, false) => MavState::MAV_STATE_STANDBY,
    }
}

/// The vehicle heartbeat: SUBMARINE, ARDUPILOTMEGA, ArduSub base_mode bits and custom mode.
pub fn heartbeat(mode: Mode, armed: bool, system_status: MavState) -> MavMessage {
    let mut base_mode = MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
        | MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if mode.guided_flag() {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
    }
    if armed {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: mode.custom_mode(),
        mavtype: MavType::MAV_TYPE_SUBMARINE,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode,
        system_status,
        mavlink_version: 3,
    })
}

/// AUTOPILOT_VERSION with the capability bits above and a stable uid.
pub fn autopilot_version(uid: u64) -> MavMessage {
    let mut custom = [0u8; 8];
    custom.copy_from_slice(b"dpilot01");
    MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
        capabilities: capabilities(),
        uid,
        flight_sw_version: FLIGHT_SW_VERSION,
        flight_custom_version: custom,
        ..Default::default()
    })
}

/// AVAILABLE_MODES entry `index` (1-based), or None when out of range.
pub fn available_mode(index: usize) -> Option<MavMessage> {
    let mode = *Mode::ALL.get(index.checked_sub(1)?)?;
    let standard_mode = match mode.standard_mode() {
        4 => MavStandardMode::MAV_STANDARD_MODE_ALTITUDE_HOLD,
        6 => MavStandardMode::MAV_STANDARD_MODE_MISSION,
        _ => MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD,
    };
    let properties = if mode == Mode::Auto {
        MavModeProperty::MAV_MODE_PROPERTY_AUTO_MODE
    } else {
        MavModeProperty::empty()
    };
    Some(MavMessage::AVAILABLE_MODES(AVAILABLE_MODES_DATA {
        custom_mode: mode.custom_mode(),
        properties,
        number_modes: Mode::ALL.len() as u8,
        mode_index: index as u8,
        standard_mode,
        mode_name: mode.name().into(),
    }))
}

/// COMMAND_ACK addressed back to the requester.
pub fn command_ack(command: MavCmd, result: MavResult, to_sysid: u8, to_compid: u8) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: 0,
        target_system: to_sysid,
        target_component: to_compid,
    })
}

/// Characters one STATUSTEXT frame carries.
pub const STATUSTEXT_LEN: usize = 50;
/// Longest text sent, in chunks of [`STATUSTEXT_LEN`]; anything longer is cut.
pub const STATUSTEXT_MAX_CHUNKS: usize = 4;

/// STATUSTEXT frames for `text` (non-ASCII characters dropped). A text that fits one frame goes
/// as one with `id` 0. A longer one goes as MAVLink 2 chunks of 50 characters sharing the
/// non-zero `id`, `chunk_seq` 0, 1, ...: a chunk shorter than 50 (NUL-terminated) ends the text,
/// so one that fills its last chunk gets an empty final chunk. QGC and MAVProxy reassemble them.
pub fn status_texts(severity: MavSeverity, text: &str, id: u16) -> Vec<MavMessage> {
    let ascii: Vec<u8> = text
        .chars()
        .filter(char::is_ascii)
        .take(STATUSTEXT_LEN * STATUSTEXT_MAX_CHUNKS)
        .map(|c| c as u8)
        .collect();
    let frame = |chunk: &[u8], id: u16, chunk_seq: u8| {
        let mut text = [0u8; STATUSTEXT_LEN];
        text[..chunk.len()].copy_from_slice(chunk);
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text.into(),
            id,
            chunk_seq,
        })
    };
    if ascii.len() <= STATUSTEXT_LEN {
        return vec![frame(&ascii, 0, 0)];
    }
    let id = id.max(1);
    let mut chunks: Vec<&[u8]> = ascii.chunks(STATUSTEXT_LEN).collect();
    if ascii.len().is_multiple_of(STATUSTEXT_LEN) && chunks.len() < STATUSTEXT_MAX_CHUNKS {
        chunks.push(&[]);
    }
    chunks
        .iter()
        .enumerate()
        .map(|(seq, chunk)| frame(chunk, id, seq as u8))
        .collect()
}

/// CURRENT_MODE for `mode`.
pub fn current_mode(mode: Mode) -> MavMessage {
    let Some(MavMessage::AVAILABLE_MODES(entry)) = Mode::ALL
        .iter()
        .position(|m| *m == mode)
        .and_then(|i| available_mode(i + 1))
    else {
        return MavMessage::CURRENT_MODE(CURRENT_MODE_DATA::default());
    };
    MavMessage::CURRENT_MODE(CURRENT_MODE_DATA {
        custom_mode: mode.custom_mode(),
        intended_custom_mode: mode.custom_mode(),
        standard_mode: entry.standard_mode,
    })
}

/// Depth and heave speed as a vehicle reports them; all depth messages agree by construction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthReport {
    /// Vehicle time [ms].
    pub time_boot_ms: u32,
    /// Depth [m, + down].
    pub depth: f64,
    /// Heave speed [m/s, + down].
    pub speed: f64,
}

fn saturating_i32(x: f64) -> i32 {
    if x.is_finite() {
        x.round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
    } else {
        0
    }
}

fn saturating_i16(x: f64) -> i16 {
    if x.is_finite() {
        x.round().clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    } else {
        0
    }
}

/// GLOBAL_POSITION_INT: `relative_alt` = -depth in mm, `vz` = heave speed in cm/s (down +).
pub fn global_position(report: DepthReport) -> MavMessage {
    let alt_mm = saturating_i32(-report.depth * 1000.0);
    MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: report.time_boot_ms,
        alt: alt_mm,
        relative_alt: alt_mm,
        vz: saturating_i16(report.speed * 100.0),
        hdg: u16::MAX,
        ..Default::default()
    })
}

/// VFR_HUD: `alt` = -depth, `climb` = -speed.
pub fn vfr_hud(report: DepthReport, throttle_percent: u16) -> MavMessage {
    MavMessage::VFR_HUD(VFR_HUD_DATA {
        alt: -report.depth as f32,
        climb: -report.speed as f32,
        throttle: throttle_percent.min(100),
        ..Default::default()
    })
}

/// ALTITUDE: local and relative altitude = -depth.
pub fn altitude(report: DepthReport) -> MavMessage {
    let alt = -report.depth as f32;
    MavMessage::ALTITUDE(ALTITUDE_DATA {
        time_usec: u64::from(report.time_boot_ms) * 1000,
        altitude_monotonic: alt,
        altitude_amsl: alt,
        altitude_local: alt,
        altitude_relative: alt,
        altitude_terrain: f32::NAN,
        bottom_clearance: f32::NAN,
    })
}

/// NAMED_VALUE_FLOAT `name` (<= 10 chars) at vehicle time.
pub fn named_value(time_boot_ms: u32, name: &str, value: f64) -> MavMessage {
    MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
        time_boot_ms,
        value: value as f32,
        name: name.into(),
    })
}

/// What SYS_STATUS reports healthy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Health {
    /// Depth samples are arriving and good (the vehicle's pressure sensor).
    pub depth_sensor: bool,
    /// The MPC can hold depth: controller built, depth sensor and vehicle link good.
    pub depth_control: bool,
    /// The vehicle link is up: its thrusters take our commands.
    pub vehicle_link: bool,
}

/// SYS_STATUS: the depth sensor (ABSOLUTE_PRESSURE), depth control (Z_ALTITUDE_CONTROL) and the
/// vehicle's thrusters behind the link (MOTOR_OUTPUTS), present and enabled, healthy as `health`
/// says. GEOFENCE is healthy and not present: depthpilot has no fence (a present bit makes ground
/// stations announce one), and with nothing to breach ArduPilot reports it healthy; a clear
/// health bit reads as a breach (MAVProxy says "fence breach" on connect).
pub fn sys_status(health: Health, drop_rate_comm: u16) -> MavMessage {
    let present = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
    let mut healthy = MavSysStatusSensor::MAV_SYS_STATUS_GEOFENCE;
    for (ok, bit) in [
        (
            health.depth_sensor,
            MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
        ),
        (
            health.depth_control,
            MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL,
        ),
        (
            health.vehicle_link,
            MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
        ),
    ] {
        if ok {
            healthy |= bit;
        }
    }
    MavMessage::SYS_STATUS(SYS_STATUS_DATA {
        onboard_control_sensors_present: present,
        onboard_control_sensors_enabled: present,
        onboard_control_sensors_health: healthy,
        voltage_battery: u16::MAX,
        current_battery: -1,
        battery_remaining: -1,
        drop_rate_comm,
        ..Default::default()
    })
}

/// MISSION_CURRENT: `total` excludes home; `u16::MAX` when there is no mission.
pub fn mission_current(
    seq: u16,
    items_without_home: Option<u16>,
    state: MissionState,
    mission_id: u32,
) -> MavMessage {
    MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
        seq,
        total: items_without_home.unwrap_or(u16::MAX),
        mission_state: state,
        mission_mode: 0,
        mission_id,
        fence_id: 0,
        rally_points_id: 0,
    })
}

/// HOME_POSITION at the surface: depth 0 is home's altitude.
pub fn home_position() -> MavMessage {
    MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        q: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    })
}

/// MAVLink FTP opcode of a NAK reply.
const FTP_NAK: u8 = 129;
/// MAVLink FTP error "file not found".
const FTP_ERR_FILE_NOT_FOUND: u8 = 10;

/// The NAK(FileNotFound) answer to any MAVLink FTP request, so QGC and MAVProxy fall back to the
/// parameter protocol at once.
pub fn ftp_nak(request: &FILE_TRANSFER_PROTOCOL_DATA, to_sysid: u8, to_compid: u8) -> MavMessage {
    let header = &request.payload;
    let seq = u16::from_le_bytes([header[0], header[1]]).wrapping_add(1);
    let mut payload = [0u8; 251];
    payload[0..2].copy_from_slice(&seq.to_le_bytes());
    payload[2] = header[2]; // session
    payload[3] = FTP_NAK;
    payload[4] = 1; // size: one error byte
    payload[5] = header[3]; // the opcode being answered
    payload[12] = FTP_ERR_FILE_NOT_FOUND;
    MavMessage::FILE_TRANSFER_PROTOCOL(FILE_TRANSFER_PROTOCOL_DATA {
        target_network: 0,
        target_system: to_sysid,
        target_component: to_compid,
        payload,
    })
}

/// Net thrust as VFR_HUD throttle: |u| over the available maximum, in percent.
pub fn throttle_percent(u: f64, u_max: f64) -> u16 {
    if u.is_finite() && u_max > 0.0 {
        (100.0 * (u.abs() / u_max).min(1.0)).round() as u16
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heartbeat_matches_ardusub_bits() {
        let standby = system_state(false, false, true);
        let MavMessage::HEARTBEAT(hb) = heartbeat(Mode::Manual, false, standby) else {
            unreachable!()
        };
        assert_eq!(hb.base_mode.bits(), 0x51);
        assert_eq!(hb.custom_mode, 19);
        assert_eq!(hb.system_status, MavState::MAV_STATE_STANDBY);
        let MavMessage::HEARTBEAT(hb) = heartbeat(Mode::Manual, true, standby) else {
            unreachable!()
        };
        assert_eq!(hb.base_mode.bits(), 0xD1);
        let critical = system_state(true, true, true);
        let MavMessage::HEARTBEAT(hb) = heartbeat(Mode::Auto, true, critical) else {
            unreachable!()
        };
        assert_eq!(hb.base_mode.bits(), 0xD9);
        assert_eq!(hb.system_status, MavState::MAV_STATE_CRITICAL);
        assert_eq!(hb.mavtype, MavType::MAV_TYPE_SUBMARINE);
        assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
    }

    #[test]
    fn available_modes_are_one_based_and_bounded() {
        assert!(available_mode(0).is_none());
        assert!(available_mode(Mode::ALL.len() + 1).is_none());
        let Some(MavMessage::AVAILABLE_MODES(m)) = available_mode(2) else {
            unreachable!()
        };
        assert_eq!(m.custom_mode, 2);
        assert_eq!(m.number_modes, 5);
        assert_eq!(
            m.standard_mode,
            MavStandardMode::MAV_STANDARD_MODE_ALTITUDE_HOLD
        );
    }

    #[test]
    fn depth_reports_use_ardusub_signs() {
        let report = DepthReport {
            time_boot_ms: 1500,
            depth: 1.234,
            speed: 0.05,
        };
        let MavMessage::GLOBAL_POSITION_INT(g) = global_position(report) else {
            unreachable!()
        };
        assert_eq!((g.relative_alt, g.vz, g.time_boot_ms), (-1234, 5, 1500));
        let MavMessage::VFR_HUD(h) = vfr_hud(report, 150) else {
            unreachable!()
        };
        assert_eq!((h.alt, h.climb, h.throttle), (-1.234f32, -0.05f32, 100));
        let nan = DepthReport {
            depth: f64::NAN,
            ..report
        };
        let MavMessage::GLOBAL_POSITION_INT(g) = global_position(nan) else {
            unreachable!()
        };
        assert_eq!(g.relative_alt, 0);
    }

    #[test]
    fn ftp_requests_get_a_file_not_found_nak() {
        let mut request = FILE_TRANSFER_PROTOCOL_DATA::default();
        request.payload[0..2].copy_from_slice(&7u16.to_le_bytes());
        request.payload[3] = 4; // OpenFileRO
        let MavMessage::FILE_TRANSFER_PROTOCOL(reply) = ftp_nak(&request, 255, 190) else {
            unreachable!()
        };
        assert_eq!(u16::from_le_bytes([reply.payload[0], reply.payload[1]]), 8);
        assert_eq!(reply.payload[3], 129);
        assert_eq!(reply.payload[5], 4);
        assert_eq!(reply.payload[12], 10);
        assert_eq!((reply.target_system, reply.target_component), (255, 190));
    }

    fn chunks(text: &str, id: u16) -> Vec<(String, u16, u8)> {
        status_texts(MavSeverity::MAV_SEVERITY_INFO, text, id)
            .into_iter()
            .map(|m| {
                let MavMessage::STATUSTEXT(s) = m else {
                    unreachable!()
                };
                let bytes = &s.text[..];
                let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
                (
                    String::from_utf8(bytes[..end].to_vec()).unwrap(),
                    s.id,
                    s.chunk_seq,
                )
            })
            .collect()
    }

    #[test]
    fn status_texts_fit_one_frame_or_go_in_numbered_chunks() {
        assert_eq!(chunks("Mode GUIDED", 7), [("Mode GUIDED".into(), 0, 0)]);
        assert_eq!(chunks(&"x".repeat(50), 7), [("x".repeat(50), 0, 0)]);
        let long = format!("{}{}", "a".repeat(50), "b".repeat(30));
        assert_eq!(
            chunks(&long, 7),
            [("a".repeat(50), 7, 0), ("b".repeat(30), 7, 1)]
        );
        // A text that fills its chunks ends with an empty one, so receivers know it is whole.
        assert_eq!(
            chunks(&"c".repeat(100), 9),
            [
                ("c".repeat(50), 9, 0),
                ("c".repeat(50), 9, 1),
                (String::new(), 9, 2)
            ]
        );
        // id 0 means "not chunked": a chunked text never uses it.
        assert!(chunks(&"d".repeat(60), 0).iter().all(|c| c.1 == 1));
        let cut = chunks(&"e".repeat(1000), 3);
        assert_eq!(cut.len(), STATUSTEXT_MAX_CHUNKS);
        assert_eq!(cut.iter().map(|c| c.0.len()).sum::<usize>(), 200);
        assert_eq!(chunks("d\u{e9}pth", 1)[0].0, "dpth");
    }
}

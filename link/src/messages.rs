//! Messages every ground-station role sends, built once: the daemon towards its vehicle, the
//! tools and experiments towards the daemon, the simulator's tests and the fuzz targets.

use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavState, MavType, COMMAND_LONG_DATA,
    HEARTBEAT_DATA,
};

/// A ground station's HEARTBEAT (type GCS, autopilot INVALID, state ACTIVE) with `base_mode`.
pub fn gcs_heartbeat_with(base_mode: MavModeFlag) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// A ground station's HEARTBEAT with no mode flags.
pub fn gcs_heartbeat() -> MavMessage {
    gcs_heartbeat_with(MavModeFlag::empty())
}

/// A COMMAND_LONG of `command` with all seven parameters to `target` (system, component).
pub fn command_long(
    target: (u8, u8),
    command: MavCmd,
    params: [f32; 7],
    confirmation: u8,
) -> MavMessage {
    let [param1, param2, param3, param4, param5, param6, param7] = params;
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1,
        param2,
        param3,
        param4,
        param5,
        param6,
        param7,
        command,
        target_system: target.0,
        target_component: target.1,
        confirmation,
    })
}

//! Messages a ground station sends to an autopilot: what the lockstep experiments, the tools that
//! act as depthpilot's ground station (`calibrate`, `tune`, `identify --excite`) and the tests send.
//! One set of builders, so every caller speaks the same MAVLink.

use depthpilot_link::messages;
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavFrame, MavMessage, MavModeFlag, PositionTargetTypemask,
    SET_POSITION_TARGET_GLOBAL_INT_DATA,
};

/// A ground station's HEARTBEAT (type GCS, autopilot INVALID).
pub use messages::gcs_heartbeat as heartbeat;

/// A COMMAND_LONG with parameters 1 and 2 to `target_system`'s autopilot (compid 1).
pub fn command(target_system: u8, command: MavCmd, p1: f32, p2: f32) -> MavMessage {
    let params = [p1, p2, 0.0, 0.0, 0.0, 0.0, 0.0];
    messages::command_long((target_system, 1), command, params, 0)
}

/// DO_SET_MODE's param1: the mode is a custom (ArduSub) mode.
pub const CUSTOM_MODE_ENABLED: f32 = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;

/// DO_SET_MODE to ArduSub custom mode `custom_mode` (`SubMode`'s numbers, as
/// [`Mode::custom_mode`](crate::autopilot::Mode::custom_mode) gives them).
pub fn set_mode(target_system: u8, custom_mode: u32) -> MavMessage {
    command(
        target_system,
        MavCmd::MAV_CMD_DO_SET_MODE,
        CUSTOM_MODE_ENABLED,
        custom_mode as f32,
    )
}

/// SET_POSITION_TARGET_GLOBAL_INT with only the altitude valid: `alt = -depth`, as ArduSub takes
/// depth targets.
pub fn depth_target(target_system: u8, depth: f64) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
        alt: -(depth as f32),
        target_system,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        // Position only (ignore velocity, acceleration, yaw, yaw rate).
        type_mask: PositionTargetTypemask::from_bits_truncate(0b1101_1111_1000),
        ..Default::default()
    })
}

/// The depth target ArduSub's ALT_HOLD takes from a ground station: SET_POSITION_TARGET_GLOBAL_INT
/// in frame GLOBAL_INT (5) with only z valid (type_mask 3579), `alt = -depth`.
#[allow(deprecated)] // MAV_FRAME_GLOBAL_INT: the number ArduSub's own ground stations send.
pub fn ardusub_depth_target(target_system: u8, depth: f64) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
        alt: -(depth as f32),
        target_system,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_INT,
        type_mask: PositionTargetTypemask::from_bits_truncate(3579),
        ..Default::default()
    })
}

pub use crate::daemon::vehicle::{param_request_read, param_set};

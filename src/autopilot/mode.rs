//! Flight modes with ArduSub's custom-mode numbers, so ground stations show and set them as for ArduSub.

use mavlink::dialects::ardupilotmega::{MavStandardMode, SubMode};

/// The modes depthpilot offers to a ground station (ArduSub numbering, `ArduSub/mode.h`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mode {
    /// Pilot passthrough: the GCS joystick drives the vehicle directly.
    Manual,
    /// Hold the depth at entry; SET_POSITION_TARGET_GLOBAL_INT z and the z stick retarget it.
    AltHold,
    /// Depth setpoints from the GCS (SET_POSITION_TARGET_*, DO_CHANGE_ALTITUDE).
    Guided,
    /// The mission's depth profile z_d(t), timed from mission start.
    Auto,
    /// Climb to the surface, then neutral thrust.
    Surface,
}

impl Mode {
    /// Every mode, in the order AVAILABLE_MODES lists them.
    pub const ALL: [Mode; 5] = [
        Mode::Manual,
        Mode::AltHold,
        Mode::Guided,
        Mode::Auto,
        Mode::Surface,
    ];

    /// ArduSub custom_mode number.
    pub fn custom_mode(self) -> u32 {
        (match self {
            Mode::Manual => SubMode::SUB_MODE_MANUAL,
            Mode::AltHold => SubMode::SUB_MODE_ALT_HOLD,
            Mode::Guided => SubMode::SUB_MODE_GUIDED,
            Mode::Auto => SubMode::SUB_MODE_AUTO,
            Mode::Surface => SubMode::SUB_MODE_SURFACE,
        }) as u32
    }

    /// The mode for an ArduSub custom_mode number, if depthpilot offers it.
    pub fn from_custom_mode(number: u32) -> Option<Mode> {
        Mode::ALL.into_iter().find(|m| m.custom_mode() == number)
    }

    /// Upper-case name, as ArduPilot and pymavlink's mode mapping spell it.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Manual => "MANUAL",
            Mode::AltHold => "ALT_HOLD",
            Mode::Guided => "GUIDED",
            Mode::Auto => "AUTO",
            Mode::Surface => "SURFACE",
        }
    }

    /// Whether the MPC flies the vertical axis in this mode.
    pub fn is_depth_mode(self) -> bool {
        !matches!(self, Mode::Manual)
    }

    /// MAV_STANDARD_MODE for AVAILABLE_MODES (4 altitude hold, 6 mission, 0 non-standard).
    pub fn standard_mode(self) -> u8 {
        (match self {
            Mode::AltHold => MavStandardMode::MAV_STANDARD_MODE_ALTITUDE_HOLD,
            Mode::Auto => MavStandardMode::MAV_STANDARD_MODE_MISSION,
            _ => MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD,
        }) as u8
    }

    /// Whether ArduSub sets MAV_MODE_FLAG_GUIDED_ENABLED in this mode's heartbeat.
    pub fn guided_flag(self) -> bool {
        matches!(self, Mode::Guided | Mode::Auto)
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn custom_mode_numbers_round_trip_and_unknown_are_none() {
        for m in Mode::ALL {
            assert_eq!(Mode::from_custom_mode(m.custom_mode()), Some(m));
        }
        assert_eq!(Mode::from_custom_mode(19), Some(Mode::Manual));
        assert_eq!(Mode::from_custom_mode(2), Some(Mode::AltHold));
        for unknown in [0, 1, 7, 16, 20, 21, 30, 1000] {
            assert_eq!(Mode::from_custom_mode(unknown), None);
        }
    }
}

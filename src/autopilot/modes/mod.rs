//! The flight modes as behaviour, in ArduSub's `Mode` class pattern: each mode's file says when
//! it may be entered (`init`, which can refuse with the reason the ground station is told), where
//! its depth target comes from (`run`, once per control step) and what it leaves behind (`exit`).
//! Pure: vehicle time, the depth estimate and the pilot's stick come in as arguments.

pub mod alt_hold;
pub mod auto;
pub mod guided;
pub mod manual;
pub mod surface;

pub use alt_hold::{AltHold, DepthHold};
pub use auto::{Auto, MissionCursor, MissionRun, Progress};
pub use guided::Guided;
pub use manual::Manual;
pub use surface::{Surface, SURFACED_DEPTH};

use super::Mode;
use crate::control::reference::DepthProfile;
use crate::mission::Mission;
use crate::params::Params;

/// What a mode's entry check sees.
#[derive(Clone, Copy)]
pub struct Entry<'a> {
    /// Vehicle time [s].
    pub t: f64,
    /// Estimated depth (0 before any) [m].
    pub depth: f64,
    /// Depth telemetry is fresh and the depth failsafe is clear.
    pub fresh_depth: bool,
    /// The depth controller is built, or why not.
    pub controller: Result<(), &'a str>,
    pub params: &'a Params,
    /// The accepted mission and where AUTO starts it.
    pub mission: &'a Mission,
    pub cursor: MissionCursor,
}

/// One control step as a mode sees it.
#[derive(Clone, Copy)]
pub struct Tick<'a> {
    /// Vehicle time [s].
    pub t: f64,
    /// Estimated depth, if any [m].
    pub depth: Option<f64>,
    /// The pilot's throttle stick (MANUAL_CONTROL.z, 500 = centre; centred when the pilot is
    /// silent).
    pub stick_z: i16,
    pub params: &'a Params,
}

/// What a mode asks of the vertical axis for one control step.
pub enum Demand<'a> {
    /// The pilot's throttle stick, passed through.
    Pilot,
    /// The MPC tracks this depth profile (vehicle time).
    Track(&'a dyn DepthProfile),
    /// Neutral thrust.
    Neutral,
}

/// What leaving a mode asks of its owner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    Nothing,
    /// The MPC takes the vertical axis over from the pilot: it starts from the thrust last sent.
    HandOver,
}

/// The mode being flown, with its own state.
pub enum ActiveMode {
    Manual(Manual),
    AltHold(AltHold),
    Guided(Guided),
    Auto(Auto),
    Surface(Surface),
}

/// The depth modes' common entry check: fresh depth, then a controller to fly with.
fn depth_mode_check(mode: Mode, entry: &Entry) -> Result<(), String> {
    if !entry.fresh_depth {
        return Err(format!("{} refused: no fresh depth", mode.name()));
    }
    entry
        .controller
        .map_err(|why| format!("{} refused: controller not built ({why})", mode.name()))
}

impl ActiveMode {
    /// `mode` entered now, or the reason it refuses.
    pub fn init(mode: Mode, entry: &Entry) -> Result<ActiveMode, String> {
        Ok(match mode {
            Mode::Manual => ActiveMode::Manual(Manual::init()),
            Mode::AltHold => ActiveMode::AltHold(AltHold::init(mode, entry)?),
            Mode::Guided => ActiveMode::Guided(Guided::init(mode, entry)?),
            Mode::Auto => ActiveMode::Auto(Auto::init(entry)?),
            Mode::Surface => ActiveMode::Surface(Surface::init(entry)?),
        })
    }

    /// Which mode this is.
    pub fn mode(&self) -> Mode {
        match self {
            ActiveMode::Manual(_) => Mode::Manual,
            ActiveMode::AltHold(_) => Mode::AltHold,
            ActiveMode::Guided(_) => Mode::Guided,
            ActiveMode::Auto(_) => Mode::Auto,
            ActiveMode::Surface(_) => Mode::Surface,
        }
    }

    /// One control step while the vehicle can be flown (armed, link up). A depth mode that
    /// cannot fly asks for neutral thrust, MANUAL for the stick.
    pub fn run(&mut self, tick: &Tick, can_fly: bool) -> Demand<'_> {
        match self {
            ActiveMode::Manual(m) => m.run(),
            _ if !can_fly => Demand::Neutral,
            ActiveMode::AltHold(m) | ActiveMode::Guided(m) => m.run(tick),
            ActiveMode::Auto(m) => m.run(),
            ActiveMode::Surface(m) => m.run(tick),
        }
    }

    /// Leaves this mode for `next`.
    pub fn exit(self, next: Mode) -> Exit {
        match self {
            ActiveMode::Manual(m) => m.exit(next),
            ActiveMode::Auto(m) => m.exit(),
            ActiveMode::AltHold(_) | ActiveMode::Guided(_) | ActiveMode::Surface(_) => {
                Exit::Nothing
            }
        }
    }

    /// The target that ground-station depth setpoints move (ALT_HOLD and GUIDED).
    pub fn setpoint_target(&mut self) -> Option<&mut DepthHold> {
        match self {
            ActiveMode::AltHold(m) | ActiveMode::Guided(m) => Some(m),
            _ => None,
        }
    }

    /// The mission being flown (AUTO).
    pub fn mission_run(&self) -> Option<&MissionRun> {
        match self {
            ActiveMode::Auto(m) => Some(&m.run),
            _ => None,
        }
    }

    /// The mission being flown, to advance or restart it (AUTO).
    pub fn auto_mut(&mut self) -> Option<&mut Auto> {
        match self {
            ActiveMode::Auto(m) => Some(m),
            _ => None,
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::params::ParamStore;

    /// An entry check's input: fresh depth at 2 m, a controller, no mission.
    pub(crate) fn entry<'a>(params: &'a Params, mission: &'a Mission) -> Entry<'a> {
        Entry {
            t: 10.0,
            depth: 2.0,
            fresh_depth: true,
            controller: Ok(()),
            params,
            mission,
            cursor: MissionCursor::default(),
        }
    }

    pub(crate) fn params() -> Params {
        ParamStore::new().snapshot()
    }

    #[test]
    fn every_depth_mode_needs_fresh_depth_and_a_controller_and_manual_nothing() {
        let (p, mission) = (params(), Mission::default());
        for mode in Mode::ALL {
            let stale = Entry {
                fresh_depth: false,
                ..entry(&p, &mission)
            };
            let unbuilt = Entry {
                controller: Err("MPC_P 0"),
                ..entry(&p, &mission)
            };
            if mode == Mode::Manual {
                assert!(ActiveMode::init(mode, &stale).is_ok());
                assert!(ActiveMode::init(mode, &unbuilt).is_ok());
                continue;
            }
            let name = mode.name();
            assert_eq!(
                ActiveMode::init(mode, &stale).err().unwrap(),
                format!("{name} refused: no fresh depth")
            );
            assert_eq!(
                ActiveMode::init(mode, &unbuilt).err().unwrap(),
                format!("{name} refused: controller not built (MPC_P 0)")
            );
        }
    }

    #[test]
    fn only_the_hold_modes_take_setpoints_and_only_manual_hands_over() {
        let (p, mission) = (params(), Mission::default());
        for mode in [Mode::Manual, Mode::AltHold, Mode::Guided, Mode::Surface] {
            let mut active = ActiveMode::init(mode, &entry(&p, &mission)).unwrap();
            assert_eq!(active.mode(), mode);
            assert_eq!(
                active.setpoint_target().is_some(),
                matches!(mode, Mode::AltHold | Mode::Guided)
            );
            assert!(active.mission_run().is_none());
            let exit = active.exit(Mode::Guided);
            assert_eq!(exit == Exit::HandOver, mode == Mode::Manual, "{mode}");
        }
        let manual = ActiveMode::init(Mode::Manual, &entry(&p, &mission)).unwrap();
        assert_eq!(manual.exit(Mode::Manual), Exit::Nothing);
    }

    #[test]
    fn a_depth_mode_that_cannot_fly_asks_for_neutral_and_manual_for_the_stick() {
        let (p, mission) = (params(), Mission::default());
        let tick = Tick {
            t: 10.0,
            depth: Some(2.0),
            stick_z: 900,
            params: &p,
        };
        let mut hold = ActiveMode::init(Mode::AltHold, &entry(&p, &mission)).unwrap();
        assert!(matches!(hold.run(&tick, false), Demand::Neutral));
        assert!(matches!(hold.run(&tick, true), Demand::Track(_)));
        let mut manual = ActiveMode::init(Mode::Manual, &entry(&p, &mission)).unwrap();
        assert!(matches!(manual.run(&tick, false), Demand::Pilot));
        assert!(matches!(manual.run(&tick, true), Demand::Pilot));
    }
}

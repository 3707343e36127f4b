//! ALT_HOLD (Depth Hold): holds the depth the vehicle is at on entry.
//!
//! - Entry: fresh depth and a built controller.
//! - Target: the depth at entry; the throttle stick outside PILOT_Z_DZ moves it at up to
//!   PILOT_SPEED (stick up = shallower), as ArduSub's Depth Hold; ground-station position
//!   targets retarget it too.
//! - Exit: nothing to undo.

use super::{depth_mode_check, Demand, Entry, Tick};
use crate::autopilot::{Mode, TargetRamp};
use crate::control::reference::DepthProfile;

/// The target of the hold modes (ALT_HOLD, GUIDED).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthHold {
    pub(super) target: TargetRamp,
}

impl DepthHold {
    /// `mode` (ALT_HOLD or GUIDED) entered: holding the depth the vehicle is at.
    pub fn init(mode: Mode, entry: &Entry) -> Result<Self, String> {
        depth_mode_check(mode, entry)?;
        Ok(Self {
            target: TargetRamp::hold(entry.depth, entry.t),
        })
    }

    /// The depth the target ramps to [m].
    pub fn target(&self) -> f64 {
        self.target.target()
    }

    /// The throttle stick's share of one control step.
    fn stick(&mut self, tick: &Tick) {
        let p = tick.params;
        let stick = i32::from(tick.stick_z) - 500;
        let deadband = i32::from(p.pilot_z_dz).min(499);
        if stick.abs() <= deadband {
            return;
        }
        let fraction = f64::from(stick.abs() - deadband) / f64::from(500 - deadband);
        let rate = -fraction.min(1.0) * p.pilot_speed * f64::from(stick.signum());
        let from = self.target.depth_at(tick.t);
        let to = (from + rate * p.mpc_tc).clamp(0.0, p.dp_max_depth);
        self.target = TargetRamp::hold(to, tick.t);
    }

    /// One control step: the stick moves the target, the MPC tracks it.
    pub fn run(&mut self, tick: &Tick) -> Demand<'_> {
        self.stick(tick);
        Demand::Track(&self.target)
    }
}

/// ALT_HOLD's state: its target.
pub type AltHold = DepthHold;

#[cfg(test)]
mod tests {
    use super::super::tests::{entry, params};
    use super::*;
    use crate::mission::Mission;

    fn tracked(demand: Demand, t: f64) -> f64 {
        match demand {
            Demand::Track(profile) => profile.depth_at(t),
            _ => panic!("not tracking"),
        }
    }

    #[test]
    fn holds_the_entry_depth_and_the_stick_moves_it_outside_the_deadband() {
        let (p, mission) = (params(), Mission::default());
        let mut m = AltHold::init(Mode::AltHold, &entry(&p, &mission)).unwrap();
        let tick = |stick_z| Tick {
            t: 11.0,
            depth: Some(2.0),
            stick_z,
            params: &p,
        };
        assert_eq!(tracked(m.run(&tick(500)), 11.0), 2.0);
        let inside = 500 + p.pilot_z_dz as i16;
        assert_eq!(tracked(m.run(&tick(inside)), 11.0), 2.0);
        // Full stick up: shallower by PILOT_SPEED for one control period.
        let up = tracked(m.run(&tick(1000)), 11.0);
        assert!(
            (up - (2.0 - p.pilot_speed * p.mpc_tc)).abs() < 1e-12,
            "{up}"
        );
        let down = tracked(m.run(&tick(0)), 11.0);
        assert!((down - 2.0).abs() < 1e-12, "{down}");
        let stale = Entry {
            fresh_depth: false,
            ..entry(&p, &mission)
        };
        let refused = AltHold::init(Mode::AltHold, &stale);
        assert_eq!(refused.unwrap_err(), "ALT_HOLD refused: no fresh depth");
    }
}

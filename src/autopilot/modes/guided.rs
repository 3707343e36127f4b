//! GUIDED: depth setpoints from the ground station.
//!
//! - Entry: fresh depth and a built controller.
//! - Target: the depth at entry until a setpoint (SET_POSITION_TARGET_*, DO_CHANGE_ALTITUDE)
//!   retargets it, ramped at REF_VSPEED; the throttle stick moves it as in ALT_HOLD.
//! - Exit: nothing to undo.

use super::{depth_mode_check, Demand, DepthHold, Entry, Tick};
use crate::autopilot::Mode;

/// GUIDED's state: its target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Guided {
    pub(super) hold: DepthHold,
}

impl Guided {
    pub fn init(entry: &Entry) -> Result<Self, String> {
        depth_mode_check(Mode::Guided, entry)?;
        Ok(Self {
            hold: DepthHold::at(entry.depth, entry.t),
        })
    }

    pub fn run(&mut self, tick: &Tick) -> Demand<'_> {
        self.hold.run(tick)
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{entry, params};
    use super::*;
    use crate::mission::Mission;

    #[test]
    fn a_setpoint_ramps_from_the_entry_depth() {
        let (p, mission) = (params(), Mission::default());
        let mut m = Guided::init(&entry(&p, &mission)).unwrap();
        m.hold.setpoint(5.0, 10.0, &p);
        assert_eq!(m.hold.target(), 5.0);
        let tick = Tick {
            t: 10.0 + 1e6,
            depth: Some(2.0),
            stick_z: 500,
            params: &p,
        };
        let Demand::Track(profile) = m.run(&tick) else {
            panic!("not tracking");
        };
        assert_eq!(profile.depth_at(tick.t), 5.0);
        let refused = Guided::init(&Entry {
            controller: Err("bad params"),
            ..entry(&p, &mission)
        });
        assert_eq!(
            refused.unwrap_err(),
            "GUIDED refused: controller not built (bad params)"
        );
    }
}

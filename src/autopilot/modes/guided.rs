//! GUIDED: depth setpoints from the ground station.
//!
//! - Entry: fresh depth and a built controller.
//! - Target: the depth at entry until a setpoint (SET_POSITION_TARGET_*, DO_CHANGE_ALTITUDE)
//!   retargets it, ramped at REF_VSPEED; the throttle stick moves it as in ALT_HOLD.
//! - Exit: nothing to undo.

use super::DepthHold;
use crate::params::Params;

/// GUIDED's state: its target.
pub type Guided = DepthHold;

impl DepthHold {
    /// A depth setpoint at vehicle time `t`, ramped at REF_VSPEED (a stream on a line is
    /// followed when REF_STREAM is on). The caller has checked `depth`.
    pub fn setpoint(&mut self, depth: f64, t: f64, params: &Params) {
        if params.ref_stream {
            self.target.retarget_streamed(depth, t, params.ref_vspeed);
        } else {
            self.target.retarget(depth, t, params.ref_vspeed);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{entry, params};
    use super::*;
    use crate::autopilot::modes::{Demand, Entry, Tick};
    use crate::autopilot::Mode;
    use crate::mission::Mission;

    #[test]
    fn a_setpoint_ramps_from_the_entry_depth() {
        let (p, mission) = (params(), Mission::default());
        let mut m = Guided::init(Mode::Guided, &entry(&p, &mission)).unwrap();
        m.setpoint(5.0, 10.0, &p);
        assert_eq!(m.target(), 5.0);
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
        let unbuilt = Entry {
            controller: Err("bad params"),
            ..entry(&p, &mission)
        };
        let refused = Guided::init(Mode::Guided, &unbuilt);
        assert_eq!(
            refused.unwrap_err(),
            "GUIDED refused: controller not built (bad params)"
        );
    }
}

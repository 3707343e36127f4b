//! SURFACE: climbs to the surface, then neutral thrust.
//!
//! - Entry: fresh depth and a built controller.
//! - Target: a ramp from the depth at entry to 0 at the faster of PILOT_SPEED and REF_VSPEED;
//!   once the vehicle and the ramp are both above [`SURFACED_DEPTH`], neutral thrust.
//! - Exit: nothing to undo.

use super::{depth_mode_check, Demand, Entry, Tick};
use crate::autopilot::{Mode, TargetRamp};
use crate::control::reference::DepthProfile;

/// Depth at which SURFACE counts as surfaced and thrust goes neutral [m]. ArduSub's at-surface
/// depth is 0.10 m; the MPC's depth envelope (0 <= predicted depth) keeps the vehicle about 0.1 m
/// below the surface (measured 0.08-0.12 m in the simulator), so a smaller value never trips and
/// SURFACE would hover just below the surface with thrust. The (positively buoyant) vehicle floats
/// the last centimetres on neutral thrust.
pub const SURFACED_DEPTH: f64 = 0.15;

/// SURFACE's state: the climb.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Surface {
    target: TargetRamp,
}

impl Surface {
    pub fn init(entry: &Entry) -> Result<Self, String> {
        depth_mode_check(Mode::Surface, entry)?;
        let p = entry.params;
        let mut target = TargetRamp::hold(entry.depth, entry.t);
        target.retarget(0.0, entry.t, p.pilot_speed.max(p.ref_vspeed));
        Ok(Self { target })
    }

    pub fn run(&mut self, tick: &Tick) -> Demand<'_> {
        let surfaced = tick.depth.is_some_and(|d| d <= SURFACED_DEPTH)
            && self.target.depth_at(tick.t) <= SURFACED_DEPTH;
        if surfaced {
            Demand::Neutral
        } else {
            Demand::Track(&self.target)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{entry, params};
    use super::*;
    use crate::mission::Mission;

    #[test]
    fn climbs_from_the_entry_depth_then_goes_neutral_at_the_surface() {
        let (p, mission) = (params(), Mission::default());
        let mut m = Surface::init(&entry(&p, &mission)).unwrap();
        let speed = p.pilot_speed.max(p.ref_vspeed);
        let tick = |t, depth| Tick {
            t,
            depth: Some(depth),
            stick_z: 500,
            params: &p,
        };
        let Demand::Track(profile) = m.run(&tick(11.0, 2.0)) else {
            panic!("not climbing");
        };
        assert!((profile.depth_at(11.0) - (2.0 - speed)).abs() < 1e-9);
        let arrived = 10.0 + 2.0 / speed + 1.0;
        assert!(matches!(m.run(&tick(arrived, 0.5)), Demand::Track(_)));
        assert!(matches!(m.run(&tick(arrived, 0.1)), Demand::Neutral));
        let refused = Surface::init(&Entry {
            fresh_depth: false,
            ..entry(&p, &mission)
        });
        assert_eq!(refused.unwrap_err(), "SURFACE refused: no fresh depth");
    }
}

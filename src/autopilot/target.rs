//! The depth target of ALT_HOLD, GUIDED and SURFACE as a profile in vehicle time: a change of
//! target ramps from the depth the profile had at that moment at a vertical speed (REF_VSPEED; a
//! step when 0), so look-ahead and preview see the ramp just as they see a mission leg.

use crate::control::reference::DepthProfile;

/// A ramp from `from` (at `t0`) to `to` at `speed` m/s, then a hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetRamp {
    from: f64,
    to: f64,
    t0: f64,
    speed: f64,
}

impl TargetRamp {
    /// Holding `depth` from time `t0` on.
    pub fn hold(depth: f64, t0: f64) -> Self {
        Self {
            from: depth,
            to: depth,
            t0,
            speed: 0.0,
        }
    }

    /// Retargets to `to` at time `t`, starting from where the profile is at `t`.
    /// `speed` <= 0 or non-finite means a step.
    pub fn retarget(&mut self, to: f64, t: f64, speed: f64) {
        let from = self.depth_at(t);
        *self = Self {
            from,
            to,
            t0: t,
            speed: if speed.is_finite() && speed > 0.0 {
                speed
            } else {
                0.0
            },
        };
    }

    /// The final depth of the ramp.
    pub fn target(&self) -> f64 {
        self.to
    }
}

impl DepthProfile for TargetRamp {
    fn depth_at(&self, t: f64) -> f64 {
        if self.speed == 0.0 || t >= self.t0 + (self.to - self.from).abs() / self.speed {
            return if t < self.t0 { self.from } else { self.to };
        }
        let travelled = (t - self.t0).max(0.0) * self.speed;
        self.from + travelled.copysign(self.to - self.from)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_and_ramp() {
        let mut ramp = TargetRamp::hold(1.0, 0.0);
        assert_eq!(ramp.depth_at(5.0), 1.0);
        ramp.retarget(2.0, 10.0, 0.0);
        assert_eq!(ramp.depth_at(9.0), 1.0);
        assert_eq!(ramp.depth_at(10.0), 2.0);
        ramp.retarget(1.0, 20.0, 0.1);
        assert!((ramp.depth_at(25.0) - 1.5).abs() < 1e-12);
        assert_eq!(ramp.depth_at(30.0), 1.0);
        assert_eq!(ramp.depth_at(100.0), 1.0);
        // Retarget mid-ramp starts where the ramp is.
        ramp.retarget(3.0, 40.0, 0.2);
        ramp.retarget(0.0, 45.0, 0.2);
        assert!((ramp.depth_at(45.0) - 2.0).abs() < 1e-12);
        assert!((ramp.depth_at(50.0) - 1.0).abs() < 1e-12);
        assert_eq!(ramp.target(), 0.0);
    }
}

//! The depth target of ALT_HOLD, GUIDED and SURFACE as a profile in vehicle time: a change of
//! target ramps from the depth the profile had at that moment at a vertical speed (REF_VSPEED; a
//! step when 0), so look-ahead and preview see the ramp just as they see a mission leg.
//!
//! A ground station that streams setpoints along a path (a script tracking a profile at a few Hz)
//! gives no preview: the controller would chase each point after it arrives. When the recent
//! setpoints lie on a line (at least [`TREND_MIN_POINTS`], gaps under [`TREND_MAX_GAP`] s, within
//! [`TREND_MAX_RESIDUAL`] m of it), the target continues along that line for up to
//! [`TREND_HORIZON`] s after the newest one, then holds: preview sees where the stream is going,
//! as a mission leg would show it. A step (a point off the line) starts the history afresh.

use crate::control::reference::DepthProfile;

/// Setpoints on a line needed before the stream is extrapolated.
pub const TREND_MIN_POINTS: usize = 4;
/// Longest gap between streamed setpoints [s].
pub const TREND_MAX_GAP: f64 = 0.5;
/// Largest distance of a setpoint from the fitted line [m].
pub const TREND_MAX_RESIDUAL: f64 = 0.005;
/// How far past the newest setpoint the line is followed [s].
pub const TREND_HORIZON: f64 = 1.0;
/// Setpoints kept for the fit.
const TREND_HISTORY: usize = 8;

/// A ramp from `from` (at `t0`) to `to` at `speed` m/s, then a hold; or, for a stream of
/// setpoints on a line, `to` continued at `slope` m/s for up to [`TREND_HORIZON`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetRamp {
    from: f64,
    to: f64,
    t0: f64,
    speed: f64,
    slope: f64,
    /// Recent setpoints (time, depth), oldest first; `len` of them are valid.
    history: [(f64, f64); TREND_HISTORY],
    len: usize,
}

impl TargetRamp {
    /// Holding `depth` from time `t0` on.
    pub fn hold(depth: f64, t0: f64) -> Self {
        Self {
            from: depth,
            to: depth,
            t0,
            speed: 0.0,
            slope: 0.0,
            history: [(0.0, 0.0); TREND_HISTORY],
            len: 0,
        }
    }

    /// Like [`Self::retarget`], for a setpoint from a ground station's stream: when the recent
    /// setpoints lie on a line (see the module docs) and there is no ramp speed, the target
    /// follows that line for [`TREND_HORIZON`] past `t`.
    pub fn retarget_streamed(&mut self, to: f64, t: f64, speed: f64) {
        let (history, mut len) = (self.history, self.len);
        self.retarget(to, t, speed);
        if len > 0 && t - history[len - 1].0 > TREND_MAX_GAP {
            len = 0;
        }
        let mut points = [(0.0, 0.0); TREND_HISTORY];
        let keep = len.min(TREND_HISTORY - 1);
        points[..keep].copy_from_slice(&history[len - keep..len]);
        points[keep] = (t, to);
        let n = keep + 1;
        let slope = if self.speed == 0.0 {
            line_slope(&points[..n])
        } else {
            None
        };
        match slope {
            Some(slope) => {
                self.slope = slope;
                self.history = points;
                self.len = n;
            }
            // Off the line (or too few points yet): start afresh from this point.
            None if n >= TREND_MIN_POINTS => {
                self.history[0] = (t, to);
                self.len = 1;
            }
            None => {
                self.history = points;
                self.len = n;
            }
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
            ..Self::hold(to, t)
        };
    }

    /// The final depth of the ramp.
    pub fn target(&self) -> f64 {
        self.to
    }
}

/// The slope of the least-squares line through `points` when there are enough of them and all
/// lie within [`TREND_MAX_RESIDUAL`] of it.
fn line_slope(points: &[(f64, f64)]) -> Option<f64> {
    if points.len() < TREND_MIN_POINTS {
        return None;
    }
    let n = points.len() as f64;
    let (mt, mz) = points
        .iter()
        .fold((0.0, 0.0), |(a, b), (t, z)| (a + t / n, b + z / n));
    let (stt, stz) = points.iter().fold((0.0, 0.0), |(a, b), (t, z)| {
        (a + (t - mt) * (t - mt), b + (t - mt) * (z - mz))
    });
    if stt.is_nan() || stt <= 0.0 {
        return None;
    }
    let slope = stz / stt;
    let on_line = points
        .iter()
        .all(|(t, z)| (z - mz - slope * (t - mt)).abs() <= TREND_MAX_RESIDUAL);
    (on_line && slope.is_finite()).then_some(slope)
}

impl DepthProfile for TargetRamp {
    fn depth_at(&self, t: f64) -> f64 {
        if self.slope != 0.0 && t >= self.t0 {
            return self.to + self.slope * (t - self.t0).min(TREND_HORIZON);
        }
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

    #[test]
    fn a_stream_on_a_line_is_followed_and_a_step_is_not() {
        let mut ramp = TargetRamp::hold(1.0, 0.0);
        // 6 Hz setpoints descending at 0.05 m/s.
        for k in 0..6 {
            let t = k as f64 / 6.0;
            ramp.retarget_streamed(1.0 + 0.05 * t, t, 0.0);
        }
        let (t_last, z_last) = (5.0 / 6.0, 1.0 + 0.05 * 5.0 / 6.0);
        assert!((ramp.depth_at(t_last + 0.5) - (z_last + 0.025)).abs() < 1e-9);
        // Followed for TREND_HORIZON, then held.
        assert!((ramp.depth_at(t_last + 5.0) - (z_last + 0.05 * TREND_HORIZON)).abs() < 1e-9);
        // A 1 m step is off the line: a plain step, no slope.
        ramp.retarget_streamed(2.0, 1.0, 0.0);
        assert_eq!(ramp.depth_at(3.0), 2.0);
        // A ramp speed (REF_VSPEED) keeps the ramp.
        let mut ramp = TargetRamp::hold(1.0, 0.0);
        for k in 0..6 {
            let t = k as f64 / 6.0;
            ramp.retarget_streamed(1.0 + 0.05 * t, t, 0.1);
        }
        assert!((ramp.depth_at(5.0) - ramp.target()).abs() < 1e-12);
        // A gap longer than TREND_MAX_GAP restarts the history.
        let mut ramp = TargetRamp::hold(1.0, 0.0);
        for k in 0..3 {
            ramp.retarget_streamed(1.0 + 0.01 * k as f64, k as f64 * 0.2, 0.0);
        }
        ramp.retarget_streamed(1.03, 2.0, 0.0);
        assert_eq!(ramp.depth_at(2.5), 1.03);
    }
}

//! Vertical-force anomaly watch: the Kalman estimator's disturbance force `d` (buoyancy, tether,
//! thruster bias, unmodelled damping) against a slowly following trim. A buoyancy change, a
//! tether pull or a thruster that stopped pushing while loaded moves `d` quickly; the trim
//! follows with a 30 s time constant, so the deviation shows the change and then fades once the
//! force is steady again. Pure: vehicle time is passed in.

/// Time constant with which the trim follows the disturbance estimate [s].
pub const TRIM_TIME_CONSTANT: f64 = 30.0;
/// After a reset the trim just follows the estimate for this long (estimator settling) [s].
pub const WARM_UP: f64 = 10.0;

/// Trim of the disturbance force and the deviation from it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ForceMonitor {
    /// (time of the first sample since reset, time of the last sample, trim [N]).
    state: Option<(f64, f64, f64)>,
}

impl ForceMonitor {
    /// Forgets the trim (entering a depth mode, a new controller).
    pub fn reset(&mut self) {
        self.state = None;
    }

    /// The trim force [N, + down], once seen.
    pub fn trim(&self) -> Option<f64> {
        self.state.map(|(_, _, trim)| trim)
    }

    /// Feeds the disturbance estimate `d` [N] at vehicle time `t` [s]; returns its deviation from
    /// the trim once warmed up. Non-finite input and time that does not advance change nothing.
    pub fn update(&mut self, t: f64, d: f64) -> Option<f64> {
        if !(t.is_finite() && d.is_finite()) {
            return None;
        }
        let Some((first, last, trim)) = self.state else {
            self.state = Some((t, t, d));
            return None;
        };
        if t <= last {
            return None;
        }
        if t - first < WARM_UP {
            self.state = Some((first, t, d));
            return None;
        }
        let deviation = d - trim;
        let follow = 1.0 - (-(t - last) / TRIM_TIME_CONSTANT).exp();
        self.state = Some((first, t, trim + follow * deviation));
        Some(deviation)
    }
}

/// Whether the anomaly is (still) present: it trips above `threshold` and clears below half of
/// it, so a deviation hovering at the threshold does not chatter. `threshold <= 0` is off.
pub fn force_anomaly(deviation: Option<f64>, threshold: f64, active: bool) -> bool {
    let Some(deviation) = deviation else {
        return false;
    };
    threshold > 0.0 && deviation.abs() > if active { 0.5 * threshold } else { threshold }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_shows_then_fades_as_the_trim_follows() {
        let mut m = ForceMonitor::default();
        let mut t = 0.0;
        while t < 60.0 {
            assert!(m.update(t, 2.0).is_none_or(|d| d.abs() < 1e-9));
            t += 0.1;
        }
        let first = m.update(t, 12.0).unwrap();
        assert!((first - 10.0).abs() < 1e-9, "{first}");
        let mut tripped_for = 0.0;
        let mut active = false;
        for _ in 0..1200 {
            t += 0.1;
            active = force_anomaly(m.update(t, 12.0), 6.0, active);
            if active {
                tripped_for += 0.1;
            }
        }
        // 10 N decays below 3 N after 30 ln(10/3) = 36 s.
        assert!((tripped_for - 36.1_f64).abs() < 0.5, "{tripped_for}");
        assert!((m.trim().unwrap() - 12.0).abs() < 0.2);
    }

    #[test]
    fn warm_up_bad_input_and_off() {
        let mut m = ForceMonitor::default();
        assert_eq!(m.update(0.0, 50.0), None);
        assert_eq!(m.update(5.0, -50.0), None, "still warming up");
        assert_eq!(m.update(f64::NAN, 1.0), None);
        assert_eq!(m.update(6.0, f64::INFINITY), None);
        assert_eq!(m.update(4.0, 1.0), None, "time going back");
        assert_eq!(m.trim(), Some(-50.0));
        assert!(m.update(11.0, -40.0).is_some());
        assert!(!force_anomaly(Some(100.0), 0.0, false));
        assert!(!force_anomaly(None, 6.0, true));
        assert!(force_anomaly(Some(-6.5), 6.0, false));
        assert!(!force_anomaly(Some(5.0), 6.0, false));
        assert!(force_anomaly(Some(5.0), 6.0, true));
        m.reset();
        assert_eq!(m.trim(), None);
    }
}

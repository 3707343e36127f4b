//! Vertical-force anomaly watch: the Kalman estimator's disturbance force `d` (buoyancy, tether,
//! thruster bias, unmodelled damping) against a slowly following trim. A buoyancy change, a
//! tether pull or a thruster that stopped pushing while loaded moves `d` quickly; the trim
//! follows with a 30 s time constant, so the deviation shows the change and then fades once the
//! force is steady again. Pure: vehicle time is passed in.
//!
//! A manoeuvre moves `d` too: whatever the model gets wrong about thrust and damping (a thrust
//! scale off by half, quadratic drag, lag) shows up as force while the thrusters work hard. So
//! while the target moves faster than [`MANOEUVRE_SPEED`] (a step, a ramp, the stick, or one the
//! MPC's horizon already sees coming), and after entering a depth mode, the watch pauses with
//! its trim kept, and resumes once the depth has settled at the target. A force change during the manoeuvre is still reported then,
//! against the trim from before it.

/// Time constant with which the trim follows the disturbance estimate [s].
pub const TRIM_TIME_CONSTANT: f64 = 30.0;
/// The estimate is smoothed with this time constant before it is compared with the trim: a
/// fast disturbance estimate (the controller's offset-free input) carries newtons of noise
/// that are not a change of force [s].
pub const SMOOTHING_TIME_CONSTANT: f64 = 2.0;
/// After a reset the trim just follows the estimate for this long (estimator settling) [s].
pub const WARM_UP: f64 = 10.0;
/// The target moving faster than this is a manoeuvre [m/s]. The paper's slow profiles (0.016 m/s
/// sinusoid, 0.01 m/s triangle) stay watched; steps, REF_VSPEED ramps and the stick do not.
pub const MANOEUVRE_SPEED: f64 = 0.02;
/// After a manoeuvre the watch resumes once the depth has stayed this close to the target ... [m]
pub const SETTLED_BAND: f64 = 0.1;
/// ... for this long [s] ...
pub const SETTLED_FOR: f64 = 10.0;
/// ... or at the latest this long after the target stopped moving (a vehicle that cannot reach
/// its target is what the watch is for) [s].
pub const SETTLE_TIMEOUT: f64 = 60.0;

/// One control step as the watch sees it.
#[derive(Debug, Clone, Copy)]
pub struct Step<'a> {
    /// Vehicle time [s].
    pub t: f64,
    /// Estimated disturbance force [N, + down].
    pub disturbance: f64,
    /// Estimated depth [m].
    pub depth: f64,
    /// Desired depth now [m].
    pub z_d: f64,
    /// The reference the MPC tracks over its horizon, one value per control period [m].
    pub reference: &'a [f64],
    /// Control period [s].
    pub tc: f64,
}

/// Where the watch stands after a manoeuvre.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pause {
    /// The last time the target moved [s].
    moved: f64,
    /// Since when the depth has been within [`SETTLED_BAND`] of the target [s].
    settled: Option<f64>,
}

/// Trim of the disturbance force and the deviation from it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ForceMonitor {
    /// (time of the first sample since reset, time of the last sample, trim [N]).
    state: Option<(f64, f64, f64)>,
    /// (time of the last sample, the smoothed estimate [N]).
    smoothed: Option<(f64, f64)>,
    /// The previous step's time, desired depth and first reference value.
    last_target: Option<(f64, f64, f64)>,
    pause: Option<Pause>,
}

impl ForceMonitor {
    /// Forgets the trim (entering a depth mode, a new controller).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// A step where the force is not watched (the surface layer): the trim is forgotten, the
    /// target still followed, so a manoeuvre that started there is one when the watch starts.
    pub fn unwatched(&mut self, step: Step) {
        self.state = None;
        self.smoothed = None;
        if step.t.is_finite() && step.z_d.is_finite() && step.depth.is_finite() {
            self.manoeuvring(&step);
        }
    }

    /// The trim force [N, + down], once seen.
    pub fn trim(&self) -> Option<f64> {
        self.state.map(|(_, _, trim)| trim)
    }

    /// Paused for a manoeuvre: nothing to report, an active warning stays as it is.
    pub fn paused(&self) -> bool {
        self.pause.is_some()
    }

    /// Feeds one control step; returns the deviation of `d` from the trim once warmed up and
    /// not paused for a manoeuvre. Non-finite input and time that does not advance change
    /// nothing.
    pub fn update(&mut self, step: Step) -> Option<f64> {
        let Step {
            t, disturbance: d, ..
        } = step;
        if !(t.is_finite() && d.is_finite() && step.depth.is_finite() && step.z_d.is_finite()) {
            return None;
        }
        if self.last_target.is_some_and(|(last, _, _)| t <= last) {
            return None;
        }
        let smoothed = match self.smoothed {
            Some((last, s)) if t > last => {
                s + (1.0 - (-(t - last) / SMOOTHING_TIME_CONSTANT).exp()) * (d - s)
            }
            _ => d,
        };
        self.smoothed = Some((t, smoothed));
        if self.manoeuvring(&step) {
            // The trim is kept (its clock moves on, so it does not jump on resuming); a warm-up
            // under way starts again after the manoeuvre.
            self.state = match self.state {
                Some((first, _, trim)) if t - first >= WARM_UP => Some((first, t, trim)),
                _ => None,
            };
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
        let follow = 1.0 - (-(t - last) / TRIM_TIME_CONSTANT).exp();
        self.state = Some((first, t, trim + follow * (d - trim)));
        Some(smoothed - trim)
    }

    /// Whether this step is part of a manoeuvre (the target moves, or the depth has not yet
    /// settled after it moved), updating the pause.
    fn manoeuvring(&mut self, step: &Step) -> bool {
        let r0 = step.reference.first().copied().unwrap_or(step.z_d);
        let (lo, hi) = step
            .reference
            .iter()
            .filter(|r| r.is_finite())
            .fold((r0, r0), |(lo, hi), &r| (lo.min(r), hi.max(r)));
        // The horizon's spread over its length, and the jump since the last step.
        let horizon = step.reference.len() as f64 * step.tc;
        let mut speed = if horizon > 0.0 {
            (hi - lo) / horizon
        } else {
            0.0
        };
        match self.last_target {
            Some((last, z_d, r)) => {
                let jump = (step.z_d - z_d).abs().max((r0 - r).abs());
                speed = speed.max(jump / (step.t - last));
            }
            // Entering a depth mode counts as a manoeuvre: the vehicle may be far from the
            // target (a dive from the surface).
            None => speed = f64::INFINITY,
        }
        self.last_target = Some((step.t, step.z_d, r0));
        if speed > MANOEUVRE_SPEED {
            self.pause = Some(Pause {
                moved: step.t,
                settled: None,
            });
            return true;
        }
        let Some(pause) = &mut self.pause else {
            return false;
        };
        if (step.depth - step.z_d).abs() > SETTLED_BAND {
            pause.settled = None;
        } else if pause.settled.is_none() {
            pause.settled = Some(step.t);
        }
        let settled = pause.settled.is_some_and(|s| step.t - s >= SETTLED_FOR);
        if settled || step.t - pause.moved >= SETTLE_TIMEOUT {
            self.pause = None;
            return false;
        }
        true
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

    const TC: f64 = 0.1;

    /// Holding 1 m with a flat reference.
    fn hold(m: &mut ForceMonitor, t: f64, d: f64) -> Option<f64> {
        at(m, t, d, 1.0, 1.0, &[1.0; 10])
    }

    fn at(m: &mut ForceMonitor, t: f64, d: f64, depth: f64, z_d: f64, r: &[f64]) -> Option<f64> {
        m.update(Step {
            t,
            disturbance: d,
            depth,
            z_d,
            reference: r,
            tc: TC,
        })
    }

    #[test]
    fn a_step_shows_then_fades_as_the_trim_follows() {
        let mut m = ForceMonitor::default();
        let mut t = 0.0;
        while t < 60.0 {
            assert!(hold(&mut m, t, 2.0).is_none_or(|d| d.abs() < 1e-9));
            t += 0.1;
        }
        // Smoothed: one step shows a twentieth of it, 2 s most of it.
        let first = hold(&mut m, t, 12.0).unwrap();
        assert!(first > 0.0 && first < 1.0, "{first}");
        let mut tripped_for = 0.0;
        let mut peak = 0.0f64;
        let mut active = false;
        for _ in 0..1200 {
            t += 0.1;
            let d = hold(&mut m, t, 12.0);
            peak = peak.max(d.unwrap_or(0.0));
            active = force_anomaly(d, 6.0, active);
            if active {
                tripped_for += 0.1;
            }
        }
        // The deviation is about 10 (exp(-t/30) - exp(-t/2)): it peaks near 7.7 N, trips at 2.2 s
        // and clears below 3 N at 30 ln(10/3) = 36.1 s.
        assert!(peak > 7.0, "{peak}");
        assert!((tripped_for - 33.9_f64).abs() < 1.0, "{tripped_for}");
        assert!((m.trim().unwrap() - 12.0).abs() < 0.2);
    }

    #[test]
    fn warm_up_bad_input_and_off() {
        let mut m = ForceMonitor::default();
        // Entering: paused until settled (at once here) for SETTLED_FOR, then the warm-up.
        assert_eq!(hold(&mut m, 0.0, 50.0), None);
        assert!(m.paused());
        assert_eq!(hold(&mut m, 0.1, 50.0), None);
        assert_eq!(hold(&mut m, 10.1, 50.0), None);
        assert!(!m.paused());
        assert_eq!(hold(&mut m, 15.0, -50.0), None, "still warming up");
        assert_eq!(hold(&mut m, f64::NAN, 1.0), None);
        assert_eq!(hold(&mut m, 16.0, f64::INFINITY), None);
        assert_eq!(hold(&mut m, 14.0, 1.0), None, "time going back");
        assert_eq!(at(&mut m, 16.0, 1.0, f64::NAN, 1.0, &[1.0]), None);
        assert_eq!(m.trim(), Some(-50.0));
        assert!(hold(&mut m, 21.0, -40.0).is_some());
        assert!(!force_anomaly(Some(100.0), 0.0, false));
        assert!(!force_anomaly(None, 6.0, true));
        assert!(force_anomaly(Some(-6.5), 6.0, false));
        assert!(!force_anomaly(Some(5.0), 6.0, false));
        assert!(force_anomaly(Some(5.0), 6.0, true));
        m.reset();
        assert_eq!(m.trim(), None);
    }

    #[test]
    fn a_manoeuvre_pauses_the_watch_with_the_trim_kept_until_the_depth_settles() {
        let mut m = ForceMonitor::default();
        let mut t = 0.0;
        while t < 30.0 {
            hold(&mut m, t, -4.0);
            t += TC;
        }
        // A step the horizon sees coming (full preview): paused before the target moves.
        let ahead: Vec<f64> = (0..10).map(|i| if i < 8 { 1.0 } else { 2.0 }).collect();
        assert_eq!(at(&mut m, t, -4.0, 1.0, 1.0, &ahead), None);
        assert!(m.paused());
        // Travelling with 12 N of model error, then in the band: paused until settled.
        let start = t;
        while t < start + 20.0 {
            t += TC;
            let depth = 1.0 + 0.8 * (t - start) / 20.0;
            assert_eq!(at(&mut m, t, -16.0, depth, 2.0, &[2.0; 10]), None);
        }
        let arrived = t;
        while t < arrived + SETTLED_FOR - 0.5 {
            t += TC;
            assert_eq!(at(&mut m, t, -4.5, 2.05, 2.0, &[2.0; 10]), None);
        }
        assert!((m.trim().unwrap() + 4.0).abs() < 1e-9, "trim kept");
        while m.paused() {
            t += TC;
            at(&mut m, t, -4.5, 2.05, 2.0, &[2.0; 10]);
        }
        assert!(t - arrived < SETTLED_FOR + 1.0, "{}", t - arrived);
        t += TC;
        let d = at(&mut m, t, -4.5, 2.05, 2.0, &[2.0; 10]).unwrap();
        // The smoothing still holds e^-5 of the travel's 12 N extra.
        assert!((d + 0.5).abs() < 0.1, "{d}");
        // A buoyancy change during a manoeuvre shows once the depth settles.
        t += TC;
        at(&mut m, t, -4.5, 2.0, 1.0, &[1.0; 10]);
        assert!(m.paused(), "a jump of the desired depth");
        let start = t;
        while m.paused() {
            t += TC;
            at(&mut m, t, 6.0, 1.0, 1.0, &[1.0; 10]);
        }
        assert!((t - start - SETTLED_FOR).abs() < 0.5);
        t += TC;
        let d = at(&mut m, t, 6.0, 1.0, 1.0, &[1.0; 10]).unwrap();
        assert!(force_anomaly(Some(d), 6.0, false), "{d}");
        // A vehicle that never settles: resumed SETTLE_TIMEOUT after the target stopped.
        t += TC;
        at(&mut m, t, 6.0, 1.0, 3.0, &[3.0; 10]);
        let start = t;
        while m.paused() {
            t += TC;
            at(&mut m, t, 6.0, 1.0, 3.0, &[3.0; 10]);
        }
        assert!((t - start - SETTLE_TIMEOUT).abs() < 0.5, "{}", t - start);
    }

    #[test]
    fn slow_profiles_stay_watched_and_a_warm_up_restarts_after_a_manoeuvre() {
        let mut m = ForceMonitor::default();
        let mut t = 0.0;
        // 0.015 m/s ramp (the paper's sinusoid at its steepest).
        let mut seen = 0;
        while t < 60.0 {
            let z = 1.0 + 0.015 * t;
            let r: Vec<f64> = (0..10).map(|i| z + 0.015 * TC * i as f64).collect();
            seen += usize::from(at(&mut m, t, 1.0, z, z, &r).is_some());
            assert!(!m.paused() || t < SETTLED_FOR + 0.5, "{t}");
            t += TC;
        }
        // Entering: SETTLED_FOR paused, WARM_UP, then every step.
        assert!(seen > 350, "{seen}");
        // A dive from the surface layer (unwatched) is a manoeuvre when the watch starts.
        m.reset();
        m.unwatched(Step {
            t,
            disturbance: 0.0,
            depth: 0.0,
            z_d: 0.0,
            reference: &[0.0; 10],
            tc: TC,
        });
        t += TC;
        m.unwatched(Step {
            t,
            disturbance: 0.0,
            depth: 0.0,
            z_d: 1.0,
            reference: &[1.0; 10],
            tc: TC,
        });
        t += 5.0;
        assert_eq!(at(&mut m, t, 9.0, 0.5, 1.0, &[1.0; 10]), None);
        assert!(m.paused());
        // A manoeuvre during the warm-up: the warm-up starts over after it.
        m.reset();
        hold(&mut m, t, 1.0);
        t += 5.0;
        at(&mut m, t, 30.0, 1.0, 2.0, &[2.0; 10]);
        assert_eq!(m.trim(), None);
    }
}

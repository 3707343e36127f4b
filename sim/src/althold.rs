//! ALT_HOLD: a simple depth hold shaped like ArduSub's (AC_PosControl z): a P loop turns the depth
//! error into a velocity target, a PI loop on the velocity error gives the vertical output.
//! It is the baseline the MPC is compared with on the same plant, so it is tuned like a sensible
//! ArduSub setup for this vehicle (defaults in the parameter table):
//!
//! - `SIM_AH_POS_P = 1.0 1/s`: ArduSub's `PSC_POSZ_P` default; a 1 m error asks for 1 m/s, which
//!   the speed limit (`PILOT_SPEED_UP/DN`, 50 cm/s) and the thrusters cap, so big steps are flown
//!   near full thrust and the last decimetres are an exponential approach with tau ~1 s.
//! - `SIM_AH_VEL_P = 5.0 s/m`: with `SIM_THR_MAX = 80 N` that is 400 N per m/s of velocity error,
//!   which moves the velocity pole from f/m_z = 1.6 to (215 + 400)/135 = 4.6 rad/s, faster than the
//!   depth loop and still below the 0.2 s thruster lag (5 rad/s) and the 0.1 s sensor delay.
//! - `SIM_AH_VEL_I = 2.0 1/m`, limit 0.5: removes the trim (2 N buoyancy plus the 0.06 deadband)
//!   within a few seconds; integration stops while the output saturates (anti-windup).
//!
//! Measured on the default plant (seed 19, noise and disturbance on): a 1 m step from 2 m to 3 m
//! overshoots 3.4 cm and stays within 5 cm after 4.0 s. Like ArduSub, ALT_HOLD drives the motors
//! directly, so it has the full `SIM_THR_MAX` while MANUAL has `JS_GAIN` of it. The controller
//! holds the EKF depth (LOCAL_POSITION_NED, `Simulator::ekf_offset` from the truth).
//!
//! Pilot input in ALT_HOLD is a climb-rate request, as on ArduSub: the stick's PWM offset
//! `0.8 * JS_GAIN * (z - 500)` us inside `THR_DZ` holds depth; beyond it the rate rises linearly
//! to `PILOT_SPEED_UP` (up) / `PILOT_SPEED_DN` (down) at 400 us, and the target follows the vehicle.
//! Everything here is pure: the caller passes measurements and the step.

/// Gains and limits (SI units; output is the normalised vertical output, positive DOWN here).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AltHoldGains {
    /// Depth error -> velocity target [1/s].
    pub pos_p: f64,
    /// Velocity error -> output [s/m].
    pub vel_p: f64,
    /// Integral of velocity error -> output [1/m].
    pub vel_i: f64,
    /// Integrator limit (output units).
    pub vel_imax: f64,
    /// Ascent speed limit [m/s].
    pub speed_up: f64,
    /// Descent speed limit [m/s].
    pub speed_down: f64,
}

/// Controller state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AltHold {
    /// Depth target [m, + down].
    pub target: f64,
    integ: f64,
}

impl AltHold {
    /// Starts holding `depth` with an empty integrator.
    pub fn new(depth: f64) -> Self {
        Self {
            target: if depth.is_finite() {
                depth.max(0.0)
            } else {
                0.0
            },
            integ: 0.0,
        }
    }

    /// Integrator value (output units).
    pub fn integrator(&self) -> f64 {
        self.integ
    }

    /// One control step of `dt` seconds. `climb_request` is `Some(rate)` [m/s, + DOWN] while the
    /// pilot asks for a rate (the target then follows the vehicle), `None` to hold the target.
    /// Returns the vertical output in [-1, 1], positive DOWN. A non-finite measurement holds the
    /// previous integrator and returns the integrator alone (no derivative of garbage).
    pub fn step(
        &mut self,
        depth: f64,
        speed: f64,
        climb_request: Option<f64>,
        dt: f64,
        g: &AltHoldGains,
        max_depth: f64,
    ) -> f64 {
        if !depth.is_finite() || !speed.is_finite() {
            return self.integ.clamp(-1.0, 1.0);
        }
        let v_target = match climb_request {
            Some(rate) => {
                self.target = depth.clamp(0.0, max_depth);
                rate
            }
            None => g.pos_p * (self.target - depth),
        }
        .clamp(-g.speed_up, g.speed_down);
        let err = v_target - speed;
        let unsat = g.vel_p * err + self.integ;
        let saturated_same_way = (unsat >= 1.0 && err > 0.0) || (unsat <= -1.0 && err < 0.0);
        if !saturated_same_way {
            self.integ = (self.integ + g.vel_i * err * dt).clamp(-g.vel_imax, g.vel_imax);
        }
        (g.vel_p * err + self.integ).clamp(-1.0, 1.0)
    }
}

/// A heave-speed estimate from depth samples alone: the critically damped second-order observer
/// z' = v + 2 w (y - z), v' = w^2 (y - z), stepped once per sample. Its speed answers the depth
/// through w^2 s / (s + w)^2, so sensor noise is rolled off above `w` instead of differentiated.
/// `SIM_AH_SPD_BW` > 0 makes ALT_HOLD's velocity loop read it in place of the EKF's speed: a
/// baseline then sees only the noisy, delayed depth samples the daemon sees, nothing of the
/// IMU-aided speed the EKF would give it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SpeedObserver {
    depth: f64,
    speed: f64,
    started: bool,
}

impl SpeedObserver {
    /// Takes one depth sample `dt` seconds after the last; `bandwidth` in rad/s. A non-finite
    /// sample is skipped (the estimate coasts on its speed).
    pub fn update(&mut self, depth: f64, dt: f64, bandwidth: f64) {
        if !self.started {
            if depth.is_finite() {
                *self = SpeedObserver {
                    depth,
                    speed: 0.0,
                    started: true,
                };
            }
            return;
        }
        let predicted = self.depth + self.speed * dt;
        if !depth.is_finite() || bandwidth.is_nan() || bandwidth <= 0.0 {
            self.depth = predicted;
            return;
        }
        // Discrete steady-state gains of the same poles: both at exp(-w dt).
        let pole = (-bandwidth * dt).exp();
        let depth_gain = 1.0 - pole * pole;
        let speed_gain = (1.0 - pole) * (1.0 - pole) / dt;
        let innovation = depth - predicted;
        self.depth = predicted + depth_gain * innovation;
        self.speed += speed_gain * innovation;
    }

    /// The speed estimate [m/s, + down].
    pub fn speed(&self) -> f64 {
        self.speed
    }
}

/// ArduSub's pilot climb rate [m/s, + DOWN] for MANUAL_CONTROL `z` in ALT_HOLD, or `None` inside the
/// deadzone. `deadzone_us` is `THR_DZ`, speeds in m/s.
pub fn pilot_climb_request(
    z: i16,
    gain: f64,
    deadzone_us: f64,
    speed_up: f64,
    speed_down: f64,
) -> Option<f64> {
    let pwm = (0.8 * gain * (f64::from(z) - 500.0)).clamp(-400.0, 400.0);
    let span = (400.0 - deadzone_us).max(1.0);
    if pwm > deadzone_us {
        Some(-speed_up * (pwm - deadzone_us) / span)
    } else if pwm < -deadzone_us {
        Some(speed_down * (-pwm - deadzone_us) / span)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// The observer follows a constant dive speed from noisy samples, and a wider bandwidth passes
    /// more of the noise: what the fair baseline's search trades.
    #[test]
    fn the_speed_observer_tracks_a_dive_from_noisy_depth_alone() {
        let dt = 0.01;
        let noise = Normal::new(0.0, 0.003).unwrap();
        let spread = |bandwidth: f64| {
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let mut observer = SpeedObserver::default();
            let mut errors = Vec::new();
            for k in 0..3000 {
                let t = k as f64 * dt;
                observer.update(1.0 + 0.3 * t + noise.sample(&mut rng), dt, bandwidth);
                if t > 10.0 {
                    errors.push(observer.speed() - 0.3);
                }
            }
            let mean = errors.iter().sum::<f64>() / errors.len() as f64;
            let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
            (mean, rms)
        };
        let (slow_mean, slow_rms) = spread(3.0);
        let (fast_mean, fast_rms) = spread(20.0);
        assert!(slow_mean.abs() < 0.01, "bias at 3 rad/s: {slow_mean}");
        assert!(fast_mean.abs() < 0.01, "bias at 20 rad/s: {fast_mean}");
        assert!(slow_rms < 0.02, "noise at 3 rad/s: {slow_rms} m/s");
        assert!(fast_rms > 2.0 * slow_rms, "{fast_rms} vs {slow_rms} m/s");
        // A missing sample coasts instead of jumping.
        let mut observer = SpeedObserver::default();
        for k in 0..500 {
            observer.update(0.3 * k as f64 * dt, dt, 5.0);
        }
        let before = observer.speed();
        observer.update(f64::NAN, dt, 5.0);
        assert_eq!(observer.speed(), before);
    }
}

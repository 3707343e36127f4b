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

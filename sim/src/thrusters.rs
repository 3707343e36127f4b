//! Four vertical thrusters sharing one total maximum force, with deadband and first-order lag.
//!
//! # Default sizing (README text)
//!
//! The paper's UVIC-I tops out at about 0.15 m/s in heave. With its identified damping the steady
//! speed `v` under a net force `u` obeys `f v - f_q v^2 = u`, so 0.15 m/s needs
//! `214.95 * 0.15 - 41.90 * 0.0225 = 31.3 N` of net force. ArduSub's default pilot gain
//! (`JS_GAIN = 0.5`) halves the stick, so we give the four vertical thrusters `SIM_THR_MAX = 80 N`
//! together (20 N each) at full output: at gain 0.5 a full stick then gives
//! `80 * (0.5 - 0.06) / 0.94 = 37 N` net, enough for the paper's 31 N plus the 2 N trim
//! (`SIM_BUOY`) and the random disturbance, so a saturated vehicle reaches about 0.16 m/s down and
//! 0.19 m/s up, the paper's envelope. At `JS_GAIN = 1` the vehicle has twice that authority.
//!
//! The command is ArduSub's normalised vertical output `c` in [-1, 1], positive = UP. In MANUAL
//! and STABILIZE, `c = JS_GAIN * (z - 500) / 500` for MANUAL_CONTROL `z` in 0..1000 (ArduSub sends
//! `z` to the throttle channel as `1500 + 0.8 * JS_GAIN * (z - 500)` us, and the motors see
//! `(pwm - 1500) / 400`). The ESC/thruster deadband (`SIM_THR_DB = 0.06`, i.e. +-24 us around
//! 1500 us) reproduces what ArduSub SITL shows: nothing happens for 438 < z < 562 at gain 0.5.
//! Outside the deadband the force rises linearly from zero to full:
//! `F_up = SIM_THR_MAX * sign(c) * (|c| - db) / (1 - db)`, shared equally by the four thrusters.
//! Each thruster follows its command with a first-order lag (`SIM_THR_TAU = 0.2 s`, typical of a
//! T200 thruster spinning up in water). A failed thruster (`SIM_THR_FAIL`) gives no force, so the
//! vehicle loses a quarter of its vertical authority.
//!
//! `JS_THR_GAIN` multiplies the throttle channel on top of `JS_GAIN` (as on ArduSub), so callers
//! pass the product as the gain. `SIM_THR_CURVE = 1` replaces the linear curve by the one of
//! ArduSub's SITL submarine: `F_up = SIM_THR_MAX * c |c|` for `|c|` above the deadband, nothing
//! inside it (the BlueROV2 preset: two 51.48 N thrusters, deadband 25 us).

/// Number of vertical thrusters.
pub const THRUSTER_COUNT: usize = 4;

/// Static thruster configuration (from the parameter table).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrusterParams {
    /// Total force of all thrusters at full output [N].
    pub max_force: f64,
    /// Lag time constant [s]; 0 = no lag.
    pub tau: f64,
    /// Deadband as a fraction of full output.
    pub deadband: f64,
    /// Quadratic curve `c |c|` outside the deadband instead of the linear one.
    pub quadratic: bool,
}

impl Default for ThrusterParams {
    fn default() -> Self {
        Self {
            max_force: 80.0,
            tau: 0.2,
            deadband: 0.06,
            quadratic: false,
        }
    }
}

/// Steady (after the lag) upward force fraction in [-1, 1] of one thruster for output `c`, on the
/// curve `p` selects.
#[inline]
pub fn thrust_shape(c: f64, p: &ThrusterParams) -> f64 {
    if !p.quadratic {
        return deadband_shape(c, p.deadband);
    }
    let c = if c.is_finite() {
        c.clamp(-1.0, 1.0)
    } else {
        0.0
    };
    if c.abs() <= p.deadband {
        0.0
    } else {
        c * c.abs()
    }
}

/// Steady (after the lag) upward force fraction in [-1, 1] of one thruster for output `c`.
#[inline]
pub fn deadband_shape(c: f64, deadband: f64) -> f64 {
    let c = if c.is_finite() {
        c.clamp(-1.0, 1.0)
    } else {
        0.0
    };
    let mag = c.abs();
    if mag <= deadband || deadband >= 1.0 {
        0.0
    } else {
        c.signum() * (mag - deadband) / (1.0 - deadband)
    }
}

/// ArduSub MANUAL mapping of MANUAL_CONTROL `z` (0..1000, 500 neutral, above 500 = up) to the
/// normalised vertical output `c` in [-1, 1] (positive up); `gain` is `JS_GAIN * JS_THR_GAIN`
/// (the clamp is ArduSub's 1100..1900 us).
#[inline]
pub fn manual_z_to_output(z: i16, gain: f64) -> f64 {
    (gain * (f64::from(z) - 500.0) / 500.0).clamp(-1.0, 1.0)
}

/// Steady vertical force [N, + DOWN, the plant's sign] that MANUAL_CONTROL `z` produces with all
/// four thrusters healthy. Useful for a thrust map on the pilot side.
pub fn steady_force_from_manual_z(z: i16, gain: f64, p: &ThrusterParams) -> f64 {
    -p.max_force * thrust_shape(manual_z_to_output(z, gain), p)
}

/// The MANUAL_CONTROL `z` that gives (as closely as 1/1000 steps allow) the steady force `force`
/// [N, + down]: the inverse of [`steady_force_from_manual_z`], deadband compensated. Forces beyond
/// what the gain allows saturate at z = 0 or 1000; NaN gives neutral 500.
pub fn manual_z_for_force(force: f64, gain: f64, p: &ThrusterParams) -> i16 {
    if !force.is_finite() || p.max_force <= 0.0 || gain <= 0.0 {
        return 500;
    }
    let frac_up = (-force / p.max_force).clamp(-1.0, 1.0);
    if frac_up == 0.0 {
        return 500;
    }
    let c = if p.quadratic {
        frac_up.signum() * frac_up.abs().sqrt().max(p.deadband + 1e-9)
    } else {
        frac_up.signum() * (p.deadband + frac_up.abs() * (1.0 - p.deadband))
    };
    let z = 500.0 + c * 500.0 / gain;
    z.round().clamp(0.0, 1000.0) as i16
}

/// Thruster bank state: one lagged force per thruster.
#[derive(Debug, Clone, PartialEq)]
pub struct Thrusters {
    /// Current upward force of each thruster [N].
    force_up: [f64; THRUSTER_COUNT],
    /// Failed thruster index 0..3, if any.
    failed: Option<usize>,
}

impl Default for Thrusters {
    fn default() -> Self {
        Self::new()
    }
}

impl Thrusters {
    /// All thrusters healthy and still.
    pub fn new() -> Self {
        Self {
            force_up: [0.0; THRUSTER_COUNT],
            failed: None,
        }
    }

    /// Fails thruster `index` (0-based, `None` = all healthy). A failed thruster stops at once.
    pub fn set_failed(&mut self, index: Option<usize>) {
        self.failed = index.filter(|&i| i < THRUSTER_COUNT);
        if let Some(i) = self.failed {
            self.force_up[i] = 0.0;
        }
    }

    /// The failed thruster (0-based), if any.
    pub fn failed(&self) -> Option<usize> {
        self.failed
    }

    /// Advances the lag by `dt` with output command `c` (positive up) held constant.
    /// `lag_factor` is `1 - exp(-dt / tau)` (1 for no lag), precomputed by the caller.
    #[inline]
    pub fn step(&mut self, c: f64, p: &ThrusterParams, lag_factor: f64) {
        let target = p.max_force / THRUSTER_COUNT as f64 * thrust_shape(c, p);
        for (i, f) in self.force_up.iter_mut().enumerate() {
            let t = if Some(i) == self.failed { 0.0 } else { target };
            *f += (t - *f) * lag_factor;
        }
    }

    /// Total vertical force [N, + DOWN, the plant's sign].
    #[inline]
    pub fn force_down(&self) -> f64 {
        -self.force_up.iter().sum::<f64>()
    }

    /// Output fraction of the bank in [-1, 1] (positive up), for VFR_HUD.throttle.
    pub fn output_fraction(&self, p: &ThrusterParams) -> f64 {
        if p.max_force <= 0.0 {
            0.0
        } else {
            (self.force_up.iter().sum::<f64>() / p.max_force).clamp(-1.0, 1.0)
        }
    }
}

/// `1 - exp(-dt / tau)`, the exact first-order-hold lag factor (1 when `tau` is 0).
pub fn lag_factor(dt: f64, tau: f64) -> f64 {
    if tau <= 0.0 {
        1.0
    } else {
        1.0 - (-dt / tau).exp()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_map_round_trips() {
        let p = ThrusterParams::default();
        for f in [-15.0, -5.0, -0.5, 0.5, 3.0, 17.0] {
            let z = manual_z_for_force(f, 0.5, &p);
            let back = steady_force_from_manual_z(z, 0.5, &p);
            assert!((back - f).abs() < 0.1, "{f} -> {z} -> {back}");
        }
        assert_eq!(manual_z_for_force(f64::NAN, 0.5, &p), 500);
    }

    #[test]
    fn quadratic_curve_has_a_pwm_deadband_and_round_trips() {
        let p = ThrusterParams {
            max_force: 102.96,
            tau: 0.1,
            deadband: 0.0625,
            quadratic: true,
        };
        // SITL: z = 300 at gain 0.5 is 1580 us, o = 0.2: 102.96 * 0.04 N down.
        assert!((steady_force_from_manual_z(300, 0.5, &p) - 4.1184).abs() < 1e-9);
        // Nothing for 1475 < pwm < 1525, i.e. 438 < z < 562 at gain 0.5.
        assert_eq!(steady_force_from_manual_z(440, 0.5, &p), 0.0);
        assert_eq!(steady_force_from_manual_z(560, 0.5, &p), 0.0);
        assert!(steady_force_from_manual_z(437, 0.5, &p) > 0.0);
        // JS_THR_GAIN 2 at gain 0.5: z = 1000 reaches 1900 us, the full force.
        assert!((steady_force_from_manual_z(1000, 1.0, &p) + 102.96).abs() < 1e-9);
        for f in [-20.0, -3.0, 1.0, 4.0, 30.0] {
            let z = manual_z_for_force(f, 1.0, &p);
            let back = steady_force_from_manual_z(z, 1.0, &p);
            assert!((back - f).abs() < 0.25, "{f} -> {z} -> {back}");
        }
    }
}

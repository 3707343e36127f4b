//! The thrust map: net vertical force u [N, + down] to MANUAL_CONTROL.z and back.
//!
//! ArduSub in MANUAL turns `z` (0..1000, 500 neutral, above 500 = up) into the throttle PWM
//! `1500 + (z - 500) * 0.8 * gain * JS_THR_GAIN` (clamped to 1100..1900), i.e. a normalised
//! vertical thrust `t = (pwm - 1500) / 400 = gain * JS_THR_GAIN * (z - 500) / 500` in -1..1. The
//! thrusters ignore |t| below a deadband `db` (in PWM terms: `400 db` us around 1500) and above it
//! give `F_up = F_full * (|t| - db) / (1 - db)` (sign kept). The map inverts that chain, so the MPC
//! can think in newtons: deadband compensation is the `db +` term, the pilot gain is read from the
//! vehicle's NAMED_VALUE_FLOAT `PilotGain` and JS_THR_GAIN from its parameter.

/// Parameters of the force <-> stick chain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrustMap {
    /// Net vertical force of all vertical thrusters at normalised thrust 1 [N].
    pub full_force: f64,
    /// ArduSub's pilot gain (JS_GAIN), 0 < gain <= 1.
    pub pilot_gain: f64,
    /// Thruster deadband in normalised thrust, 0 <= db < 1.
    pub deadband: f64,
    /// The vehicle's JS_THR_GAIN (throttle-only gain, ArduSub 0.5..4; 1 = none).
    pub throttle_gain: f64,
    /// Shape of the thrust curve above the deadband, 0..1: 0 linear in |t| (from 0 at the
    /// deadband edge), 1 quadratic `F_full t|t|` (ArduSub SITL's thrusters, and propellers in
    /// general: thrust grows with the square of speed), as ArduPilot's MOT_THST_EXPO.
    pub expo: f64,
}

/// MANUAL_CONTROL.z that means "no vertical thrust".
pub const NEUTRAL_Z: i16 = 500;

impl ThrustMap {
    /// Largest |u| the vehicle can produce at the current pilot gain [N].
    pub fn max_force(&self) -> f64 {
        if !self.is_valid() {
            return 0.0;
        }
        self.full_force * self.curve(self.scale().min(1.0))
    }

    /// Force fraction of full at normalised thrust magnitude `x` (0..1).
    fn curve(&self, x: f64) -> f64 {
        if x <= self.deadband {
            return 0.0;
        }
        let linear = (x - self.deadband) / (1.0 - self.deadband);
        (1.0 - self.expo) * linear + self.expo * x * x
    }

    /// The normalised thrust magnitude whose force fraction is `f` (> 0), the inverse of
    /// [`Self::curve`] above the deadband.
    fn inverse(&self, f: f64) -> f64 {
        let c = (1.0 - self.expo) / (1.0 - self.deadband);
        if self.expo <= 0.0 {
            return self.deadband + f / c;
        }
        // expo x^2 + c x - (c db + f) = 0, the positive root.
        let x =
            (-c + (c * c + 4.0 * self.expo * (c * self.deadband + f)).sqrt()) / (2.0 * self.expo);
        x.max(self.deadband)
    }

    /// Normalised thrust per unit of (z - 500) / 500.
    fn scale(&self) -> f64 {
        self.pilot_gain * self.throttle_gain
    }

    fn is_valid(&self) -> bool {
        self.full_force.is_finite()
            && self.full_force > 0.0
            && self.pilot_gain.is_finite()
            && self.pilot_gain > 0.0
            && self.throttle_gain.is_finite()
            && self.throttle_gain > 0.0
            && self.deadband.is_finite()
            && (0.0..1.0).contains(&self.deadband)
            && (0.0..=1.0).contains(&self.expo)
    }

    /// MANUAL_CONTROL.z for a net downward force `u_down` [N], clamped to 0..1000.
    /// A non-finite force or an invalid map gives neutral.
    pub fn z_for_force(&self, u_down: f64) -> i16 {
        if !u_down.is_finite() || !self.is_valid() || u_down == 0.0 {
            return NEUTRAL_Z;
        }
        let up = -u_down;
        let magnitude = self.inverse(up.abs() / self.full_force);
        let thrust = magnitude.min(1.0).copysign(up);
        let z = 500.0 + 500.0 * thrust / self.scale();
        z.round().clamp(0.0, 1000.0) as i16
    }

    /// The net downward force [N] that MANUAL_CONTROL.z produces (the forward chain).
    pub fn force_for_z(&self, z: i16) -> f64 {
        if !self.is_valid() {
            return 0.0;
        }
        // ArduSub's PWM clamp (1100..1900 us) is |t| <= 1.
        let thrust =
            (self.scale() * (f64::from(z.clamp(0, 1000)) - 500.0) / 500.0).clamp(-1.0, 1.0);
        -(self.full_force * self.curve(thrust.abs())).copysign(thrust)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> ThrustMap {
        ThrustMap {
            full_force: 80.0,
            pilot_gain: 0.5,
            deadband: 0.062,
            throttle_gain: 1.0,
            expo: 0.0,
        }
    }

    #[test]
    fn quadratic_curve_matches_ardusub_sitl_and_round_trips() {
        // SITL: 2 x 51.48 N o|o| with o = (pwm - 1500) / 400, nothing for |o| <= 0.0625.
        let m = ThrustMap {
            full_force: 102.96,
            deadband: 0.0625,
            expo: 1.0,
            ..map()
        };
        // z = 300 at pilot gain 0.5: o = 0.2, 4.12 N down.
        assert!((m.force_for_z(300) - 102.96 * 0.04).abs() < 1e-9);
        assert!((m.max_force() - 102.96 * 0.25).abs() < 1e-9);
        for &u in &[0.5, 2.0, 4.12, -7.0, 20.0, -25.0] {
            let back = m.force_for_z(m.z_for_force(u));
            // One stick count is 1 us of PWM; at 4 N that is ~0.1 N.
            assert!((back - u).abs() < 0.02 * u.abs() + 0.15, "{u} -> {back}");
        }
        // Mixed curve: continuous inverse.
        let half = ThrustMap { expo: 0.5, ..m };
        for &u in &[1.0, 5.0, -12.0] {
            let back = half.force_for_z(half.z_for_force(u));
            assert!((back - u).abs() < 0.02 * u.abs() + 0.15, "{u} -> {back}");
        }
    }

    #[test]
    fn neutral_and_direction() {
        let m = map();
        assert_eq!(m.z_for_force(0.0), 500);
        assert!(m.z_for_force(10.0) < 500, "down force is below neutral");
        assert!(m.z_for_force(-10.0) > 500, "up force is above neutral");
        assert_eq!(m.z_for_force(f64::NAN), 500);
        assert_eq!(m.z_for_force(f64::INFINITY), 500);
    }

    #[test]
    fn deadband_is_compensated_at_the_edge() {
        let m = map();
        // The smallest force already jumps past the deadband: 500 - 62.
        assert_eq!(m.z_for_force(1e-6), 438);
        assert_eq!(m.z_for_force(-1e-6), 562);
        assert_eq!(m.force_for_z(450), 0.0);
        assert_eq!(m.force_for_z(550), 0.0);
    }

    #[test]
    fn round_trip_within_one_stick_count() {
        let m = map();
        let step = m.full_force * 0.5 / 500.0 / (1.0 - m.deadband);
        let mut u = -m.max_force();
        while u <= m.max_force() {
            let back = m.force_for_z(m.z_for_force(u));
            assert!((back - u).abs() <= step, "u {u} back {back}");
            u += 0.37;
        }
    }

    #[test]
    fn clamps_and_reports_max_force() {
        let m = map();
        assert_eq!(m.z_for_force(1e6), 0);
        assert_eq!(m.z_for_force(-1e6), 1000);
        let expected = 80.0 * (0.5 - 0.062) / (1.0 - 0.062);
        assert!((m.max_force() - expected).abs() < 1e-12);
        assert!((m.force_for_z(0) - expected).abs() < 1e-9);
        let bad = ThrustMap {
            pilot_gain: 0.0,
            ..m
        };
        assert_eq!(bad.max_force(), 0.0);
        assert_eq!(bad.z_for_force(5.0), 500);
    }

    #[test]
    fn throttle_gain_follows_ardusub_pwm_mapping() {
        // JS_THR_GAIN 2 at pilot gain 0.5: z = 0 is 1100 us, the full force; the deadband is
        // the same PWM band, so half as many z counts wide.
        let m = ThrustMap {
            throttle_gain: 2.0,
            ..map()
        };
        assert!((m.max_force() - 80.0).abs() < 1e-12);
        assert!((m.force_for_z(0) - 80.0).abs() < 1e-9);
        assert_eq!(m.z_for_force(1e-6), 469);
        assert_eq!(m.force_for_z(470), 0.0);
        assert_eq!(m.z_for_force(1e6), 0);
        // Beyond the clamp (JS_THR_GAIN 4): no more force than full.
        let m4 = ThrustMap {
            throttle_gain: 4.0,
            ..map()
        };
        assert!((m4.force_for_z(0) - 80.0).abs() < 1e-9);
        assert!((m4.max_force() - 80.0).abs() < 1e-12);
        assert_eq!(m4.z_for_force(1e6), 250);
    }
}

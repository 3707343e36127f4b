//! The heave model and its exact zero-order-hold discretisation (paper eq. 1-4, 16).
//!
//! Continuous model, depth `z` positive down, net vertical force `u` positive down:
//!
//! ```text
//! m_z z'' + (f - f_q |z'|) z' = u
//! ```
//!
//! Around a heave speed `v_lin` the damping is replaced by a linear coefficient `d`, and with
//! `a = d / m_z` the zero-order hold over a control period `Tc` is exact (eq. 4):
//!
//! ```text
//! A = [[1, (1 - e^{-a Tc}) / a], [0, e^{-a Tc}]]
//! B = [(e^{-a Tc} + a Tc - 1) / (a^2 m_z), (1 - e^{-a Tc}) / d]
//! C = [1, 0]
//! ```
//!
//! # Which damping coefficient
//!
//! The damping *force* is `D(v) = (f - f_q |v|) v`. Two linear coefficients are defensible:
//!
//! - [`Linearisation::Secant`], `d = f - f_q |v_lin|`: the paper's wording ("damping
//!   f - f_q|v|"), and the one that reproduces its claim that A and B change by less than 1 % over
//!   |v| <= 0.15 m/s (0.78 % on A22 at 0.15 m/s). This is what [`HeaveModel::discretize`] uses.
//! - [`Linearisation::Tangent`], `d = D'(v_lin) = f - 2 f_q |v_lin|`: the Jacobian. Strictly this is
//!   the right coefficient for the MPC's *incremental* model (`dx(k+1) = A dx(k) + B du(k)` is a
//!   statement about small perturbations), but it moves A22 by 1.6 % at 0.15 m/s.
//!
//! Measured against the nonlinear plant (`tests/plant_vs_model.rs`): the secant model reproduces
//! the steady speed under a constant thrust exactly (`u = (f - f_q|v|) v`), the tangent model
//! predicts the response to small thrust changes around that speed ~20x better. At `v_lin = 0`,
//! where the controller is linearised by default, both are `f` and the choice does not matter.
//! [`HeaveModel::discretize_with`] offers both.
//!
//! Small `a Tc` is evaluated with series expansions so that `d -> 0` (a double integrator) stays
//! accurate instead of cancelling catastrophically.

use nalgebra::{Matrix2, RowVector2, Vector2};

/// Continuous heave-model coefficients.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeaveModel {
    /// Mass including added mass in heave [kg].
    pub m_z: f64,
    /// Linear damping [N s/m].
    pub f: f64,
    /// Quadratic damping correction [N s^2/m^2]; the damping is `f - f_q |v|`.
    pub f_q: f64,
}

/// How the speed-dependent damping is linearised at `v_lin` (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Linearisation {
    /// `d = f - f_q |v_lin|` (the paper's convention).
    #[default]
    Secant,
    /// `d = f - 2 f_q |v_lin|`, the slope of the damping force.
    Tangent,
}

/// The discrete-time model `x(k+1) = A x(k) + B u(k)`, `y = C x`, with `x = [depth, heave speed]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiscreteModel {
    /// State transition.
    pub a: Matrix2<f64>,
    /// Input vector [m/N, m/(s N)].
    pub b: Vector2<f64>,
    /// Output row (depth).
    pub c: RowVector2<f64>,
    /// Control period [s].
    pub tc: f64,
}

/// Why a model could not be discretised.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// A coefficient, the period or the linearisation speed is NaN or infinite.
    #[error("model parameter `{0}` is not finite")]
    NonFinite(&'static str),
    /// `m_z <= 0`.
    #[error("heave mass m_z must be positive, got {0}")]
    NonPositiveMass(f64),
    /// `Tc <= 0`.
    #[error("control period must be positive, got {0} s")]
    NonPositivePeriod(f64),
    /// The linearised damping is negative (unstable open loop: `f_q |v| > f`), which the heave
    /// model does not describe.
    #[error("linearised damping {0} N s/m is negative")]
    NegativeDamping(f64),
}

impl HeaveModel {
    /// The identified UVIC-I vehicle (paper eq. 16).
    pub fn uvic1() -> Self {
        Self {
            m_z: 135.0727,
            f: 214.9528,
            f_q: 41.8985,
        }
    }

    /// The linear damping coefficient at `v_lin` under the given linearisation [N s/m].
    pub fn damping_at(&self, v_lin: f64, lin: Linearisation) -> f64 {
        match lin {
            Linearisation::Secant => self.f - self.f_q * v_lin.abs(),
            Linearisation::Tangent => self.f - 2.0 * self.f_q * v_lin.abs(),
        }
    }

    /// Exact ZOH discretisation for period `tc` [s], linearised at heave speed `v_lin` [m/s] with
    /// the paper's secant damping `f - f_q |v_lin|`.
    pub fn discretize(&self, tc: f64, v_lin: f64) -> Result<DiscreteModel, ModelError> {
        self.discretize_with(tc, v_lin, Linearisation::Secant)
    }

    /// Exact ZOH discretisation with an explicit choice of damping linearisation.
    pub fn discretize_with(
        &self,
        tc: f64,
        v_lin: f64,
        lin: Linearisation,
    ) -> Result<DiscreteModel, ModelError> {
        for (name, v) in [
            ("m_z", self.m_z),
            ("f", self.f),
            ("f_q", self.f_q),
            ("tc", tc),
            ("v_lin", v_lin),
        ] {
            if !v.is_finite() {
                return Err(ModelError::NonFinite(name));
            }
        }
        if self.m_z <= 0.0 {
            return Err(ModelError::NonPositiveMass(self.m_z));
        }
        if tc <= 0.0 {
            return Err(ModelError::NonPositivePeriod(tc));
        }
        let d = self.damping_at(v_lin, lin);
        if d < 0.0 {
            return Err(ModelError::NegativeDamping(d));
        }
        let m = self.m_z;
        let a = d / m;
        let s = a * tc;
        let e = (-s).exp();
        // phi1 = (1 - e^{-s}) / s, phi2 = (e^{-s} + s - 1) / s^2, both evaluated without
        // cancellation; then A12 = Tc phi1, A22 = e^{-s}, B1 = Tc^2 phi2 / m, B2 = Tc phi1 / m.
        let (phi1, phi2) = if s < 1e-3 {
            (
                1.0 - s / 2.0 + s * s / 6.0 - s * s * s / 24.0,
                0.5 - s / 6.0 + s * s / 24.0 - s * s * s / 120.0,
            )
        } else {
            (-(-s).exp_m1() / s, (e + s - 1.0) / (s * s))
        };
        Ok(DiscreteModel {
            a: Matrix2::new(1.0, tc * phi1, 0.0, e),
            b: Vector2::new(tc * tc * phi2 / m, tc * phi1 / m),
            c: RowVector2::new(1.0, 0.0),
            tc,
        })
    }
}

impl Default for HeaveModel {
    fn default() -> Self {
        Self::uvic1()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TC: f64 = 0.166667;

    fn round_to(x: f64, digits: i32) -> f64 {
        let k = 10f64.powi(digits);
        (x * k).round() / k
    }

    #[test]
    fn paper_printed_a_and_b_to_printed_digits() {
        let dm = HeaveModel::uvic1().discretize(TC, 0.0).unwrap();
        assert_eq!(round_to(dm.a[(0, 0)], 4), 1.0);
        assert_eq!(round_to(dm.a[(0, 1)], 4), 0.1464);
        assert_eq!(round_to(dm.a[(1, 0)], 4), 0.0);
        assert_eq!(round_to(dm.a[(1, 1)], 4), 0.7670);
        assert_eq!(round_to(dm.b[0], 4), 0.0001);
        assert_eq!(round_to(dm.b[1], 4), 0.0011);
    }

    #[test]
    fn exact_b_for_uvic1_without_quadratic_damping() {
        let model = HeaveModel {
            m_z: 135.0727,
            f: 214.9528,
            f_q: 0.0,
        };
        let dm = model.discretize(TC, 0.0).unwrap();
        assert!(
            (dm.b[0] - 9.4307e-5).abs() < 0.00005e-5,
            "B1 = {:e}",
            dm.b[0]
        );
        assert!(
            (dm.b[1] - 1.0838e-3).abs() < 0.00005e-3,
            "B2 = {:e}",
            dm.b[1]
        );
    }

    fn max_rel_change(a: &DiscreteModel, b: &DiscreteModel) -> f64 {
        let mut worst: f64 = 0.0;
        for (x, y) in a.a.iter().zip(b.a.iter()).chain(a.b.iter().zip(b.b.iter())) {
            if x.abs() > 0.0 {
                worst = worst.max(((y - x) / x).abs());
            }
        }
        worst
    }

    #[test]
    fn secant_model_changes_less_than_one_percent_up_to_max_heave_speed() {
        let m = HeaveModel::uvic1();
        let base = m.discretize(TC, 0.0).unwrap();
        for i in 0..=30 {
            let v = -0.15 + 0.01 * i as f64;
            let dm = m.discretize(TC, v).unwrap();
            let change = max_rel_change(&base, &dm);
            assert!(change < 0.01, "v = {v}: change {change}");
        }
        // The tangent moves further (this is why the default is the secant).
        let tangent = m.discretize_with(TC, 0.15, Linearisation::Tangent).unwrap();
        let change = max_rel_change(&base, &tangent);
        assert!(change > 0.01 && change < 0.02, "tangent change {change}");
    }

    #[test]
    fn small_damping_matches_double_integrator() {
        let m = HeaveModel {
            m_z: 100.0,
            f: 1e-9,
            f_q: 0.0,
        };
        let dm = m.discretize(0.1, 0.0).unwrap();
        assert!((dm.a[(0, 1)] - 0.1).abs() < 1e-12);
        assert!((dm.b[0] - 0.5 * 0.01 / 100.0).abs() < 1e-15);
        assert!((dm.b[1] - 0.1 / 100.0).abs() < 1e-15);
        // Continuity across the series switch.
        let just_above = HeaveModel {
            m_z: 1.0,
            f: 1.0001e-2,
            f_q: 0.0,
        }
        .discretize(0.1, 0.0)
        .unwrap();
        let just_below = HeaveModel {
            m_z: 1.0,
            f: 0.9999e-2,
            f_q: 0.0,
        }
        .discretize(0.1, 0.0)
        .unwrap();
        assert!(max_rel_change(&just_above, &just_below) < 1e-4);
    }

    #[test]
    fn bad_parameters_are_refused() {
        let m = HeaveModel::uvic1();
        assert_eq!(
            m.discretize(f64::NAN, 0.0),
            Err(ModelError::NonFinite("tc"))
        );
        assert_eq!(
            m.discretize(TC, f64::INFINITY),
            Err(ModelError::NonFinite("v_lin"))
        );
        assert!(matches!(
            m.discretize(0.0, 0.0),
            Err(ModelError::NonPositivePeriod(_))
        ));
        assert!(matches!(
            HeaveModel { m_z: 0.0, ..m }.discretize(TC, 0.0),
            Err(ModelError::NonPositiveMass(_))
        ));
        assert!(matches!(
            m.discretize(TC, 10.0),
            Err(ModelError::NegativeDamping(_))
        ));
    }
}

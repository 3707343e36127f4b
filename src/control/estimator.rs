//! Depth and heave-speed estimation from depth samples: the paper's differencing and a Kalman
//! filter on `[depth, speed, disturbance force]`.
//!
//! Both implement [`HeaveEstimator`]. Time is passed in; the estimators never read a clock.
//! Conventions: depth `z` and force `u` positive down; `update(t, depth, u)` takes the force `u`
//! that was held over the interval ending at `t` (the last command sent), and `predict(t, u)` does
//! the same without a measurement. Samples must arrive with strictly increasing time; a NaN/inf
//! time, depth or force, or a time that does not increase, is refused with an
//! [`EstimatorError`] and leaves the state untouched.
//!
//! # Differencing ([`DifferencingEstimator`], the paper)
//!
//! `v_k = (z_k - z_{k-1}) / (t_k - t_{k-1})`, depth passed through; the first sample gives
//! `v = 0`. With 3 mm sensor noise at 10 Hz the speed noise is `sqrt(2) 0.003 / 0.1 ≈ 0.04 m/s`.
//!
//! # Kalman filter ([`KalmanEstimator`])
//!
//! Model (the heave model linearised at `v = 0`, plus an unknown force `d` — buoyancy, tether,
//! thruster bias and the unmodelled quadratic damping all land there):
//!
//! ```text
//! z' = v,   m_z v' = u + d - f v + w_f,   d' = w_d
//! ```
//!
//! with white force noise `w_f` (PSD `q_force` [N^2 s]) and a random-walk disturbance
//! (PSD `q_disturbance` [N^2/s]). For any step `h` the transition is exact (`a = f / m_z`,
//! `e = exp(-a h)`):
//!
//! ```text
//! Phi = [[1, (1 - e)/a, (h - (1 - e)/a)/(a m_z)],
//!        [0,  e,        (1 - e)/(a m_z)        ],
//!        [0,  0,         1                     ]],   Gamma = Phi[.., 2] (u enters like d)
//! ```
//!
//! and the process covariance `Q(h) = ∫_0^h Phi(s) L Qc L^T Phi(s)^T ds` is computed exactly by
//! Van Loan's method (the 6x6 matrix exponential of `[[-F, L Qc L^T], [0, F^T]] h`). Irregular
//! sample times simply use the actual `h`; the last `(h, Phi, Gamma, Q)` is cached so a regular
//! rate costs no exponential. Steps longer than `max_substep` are split into equal sub-steps so
//! that a long dropout never exponentiates a badly scaled matrix.
//!
//! Measurement `y = z + n`, `n ~ N(0, sigma_z^2)`, updated in Joseph form (keeps `P` symmetric
//! positive semi-definite). Dropouts: [`HeaveEstimator::predict`] propagates without a
//! measurement; the estimate's `age` is the time since the last accepted sample, and `stale` is
//! set once `age > stale_after`. During long gaps the covariance is bounded: a diagonal entry
//! above its cap is brought to the cap by scaling its row and column (a congruence with a
//! diagonal matrix, so `P` stays positive semi-definite). A gap is propagated for at most
//! `reinit_after` seconds, and the first sample after a longer gap re-initialises depth and speed
//! from the measurement (keeping the disturbance estimate).

use thiserror::Error;

// Private nalgebra aliases: the public API is plain f64.
type M3 = nalgebra::Matrix3<f64>;
type V3 = nalgebra::Vector3<f64>;
type M6 = nalgebra::SMatrix<f64, 6, 6>;

/// One estimate of the vertical state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Depth [m], positive down.
    pub depth: f64,
    /// Heave speed [m/s], positive down.
    pub speed: f64,
    /// Estimated disturbance force [N, + down], for estimators that have one.
    pub disturbance: Option<f64>,
    /// Time since the last accepted depth sample [s].
    pub age: f64,
    /// `age` exceeds the estimator's `stale_after`.
    pub stale: bool,
}

/// Why a sample or a configuration was refused.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum EstimatorError {
    /// Time, depth or force was NaN or infinite; the state is unchanged.
    #[error("non-finite sample (t = {t}, depth = {depth}, u = {u}); state unchanged")]
    NonFinite {
        /// Sample time [s].
        t: f64,
        /// Depth [m] (NaN for `predict`).
        depth: f64,
        /// Force [N].
        u: f64,
    },
    /// Time did not increase; the state is unchanged.
    #[error("time does not increase ({t} after {previous}); state unchanged")]
    NonMonotonicTime {
        /// The refused time [s].
        t: f64,
        /// The last time the estimator advanced to [s].
        previous: f64,
    },
    /// `predict` before any sample has been accepted.
    #[error("no depth sample accepted yet")]
    NotInitialised,
    /// A configuration value is not usable.
    #[error("invalid estimator configuration: {0}")]
    InvalidConfig(&'static str),
}

/// A depth/heave-speed estimator fed with depth samples and the commanded force.
pub trait HeaveEstimator {
    /// Accepts the depth sample `depth` taken at `t`, with `u` the force held since the previous
    /// call. Returns the estimate at `t`.
    fn update(&mut self, t: f64, depth: f64, u: f64) -> Result<Estimate, EstimatorError>;
    /// Advances to `t` without a measurement (a dropout), `u` held since the previous call.
    fn predict(&mut self, t: f64, u: f64) -> Result<Estimate, EstimatorError>;
    /// The latest estimate, if any sample has been accepted.
    fn estimate(&self) -> Option<Estimate>;
    /// Forgets everything; the next sample initialises the estimator again.
    fn reset(&mut self);
}

fn check_finite(t: f64, depth: f64, u: f64) -> Result<(), EstimatorError> {
    if t.is_finite() && depth.is_finite() && u.is_finite() {
        Ok(())
    } else {
        Err(EstimatorError::NonFinite { t, depth, u })
    }
}

fn check_finite_predict(t: f64, u: f64) -> Result<(), EstimatorError> {
    if t.is_finite() && u.is_finite() {
        Ok(())
    } else {
        Err(EstimatorError::NonFinite {
            t,
            depth: f64::NAN,
            u,
        })
    }
}

fn check_increasing(t: f64, previous: Option<f64>) -> Result<(), EstimatorError> {
    match previous {
        Some(previous) if t <= previous => Err(EstimatorError::NonMonotonicTime { t, previous }),
        _ => Ok(()),
    }
}

// ---------------------------------------------------------------------------------------------
// Differencing
// ---------------------------------------------------------------------------------------------

/// The paper's estimator: depth as measured, speed by backward difference.
#[derive(Debug, Clone, PartialEq)]
pub struct DifferencingEstimator {
    stale_after: f64,
    /// Last accepted sample `(t, depth)` and the speed computed then.
    last: Option<(f64, f64, f64)>,
    /// Time the estimator was last advanced to (sample or prediction).
    now: Option<f64>,
}

impl DifferencingEstimator {
    /// An estimator whose estimates are flagged stale `stale_after` seconds after a sample.
    pub fn new(stale_after: f64) -> Result<Self, EstimatorError> {
        if !(stale_after.is_finite() && stale_after > 0.0) {
            return Err(EstimatorError::InvalidConfig(
                "stale_after must be finite and > 0",
            ));
        }
        Ok(Self {
            stale_after,
            last: None,
            now: None,
        })
    }

    fn at(&self, now: f64) -> Option<Estimate> {
        self.last.map(|(t, depth, speed)| {
            let age = now - t;
            Estimate {
                depth,
                speed,
                disturbance: None,
                age,
                stale: age > self.stale_after,
            }
        })
    }
}

impl HeaveEstimator for DifferencingEstimator {
    fn update(&mut self, t: f64, depth: f64, u: f64) -> Result<Estimate, EstimatorError> {
        check_finite(t, depth, u)?;
        check_increasing(t, self.now)?;
        let speed = match self.last {
            Some((t_prev, z_prev, _)) => (depth - z_prev) / (t - t_prev),
            None => 0.0,
        };
        self.last = Some((t, depth, speed));
        self.now = Some(t);
        Ok(Estimate {
            depth,
            speed,
            disturbance: None,
            age: 0.0,
            stale: false,
        })
    }

    fn predict(&mut self, t: f64, u: f64) -> Result<Estimate, EstimatorError> {
        check_finite_predict(t, u)?;
        if self.last.is_none() {
            return Err(EstimatorError::NotInitialised);
        }
        check_increasing(t, self.now)?;
        self.now = Some(t);
        self.at(t).ok_or(EstimatorError::NotInitialised)
    }

    fn estimate(&self) -> Option<Estimate> {
        self.now.and_then(|now| self.at(now))
    }

    fn reset(&mut self) {
        self.last = None;
        self.now = None;
    }
}

// ---------------------------------------------------------------------------------------------
// Kalman filter
// ---------------------------------------------------------------------------------------------

/// Settings of [`KalmanEstimator`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KalmanConfig {
    /// Heave mass incl. added mass [kg].
    pub m_z: f64,
    /// Linear damping [N s/m] (the model at `v = 0`).
    pub f: f64,
    /// Depth-sensor noise standard deviation [m].
    pub sigma_depth: f64,
    /// PSD of the white force noise on the heave dynamics [N^2 s].
    pub q_force: f64,
    /// PSD of the disturbance random walk [N^2 / s].
    pub q_disturbance: f64,
    /// Initial speed standard deviation [m/s].
    pub initial_speed_sigma: f64,
    /// Initial disturbance guess [N] and its standard deviation [N].
    pub initial_disturbance: f64,
    /// Standard deviation of the initial disturbance guess [N].
    pub initial_disturbance_sigma: f64,
    /// Caps on the standard deviations of depth [m], speed [m/s] and disturbance [N] during
    /// dropouts.
    pub max_sigma: [f64; 3],
    /// Estimates older than this [s] are flagged stale.
    pub stale_after: f64,
    /// Longest single propagation step [s]; longer steps are split.
    pub max_substep: f64,
    /// Gaps longer than this [s] are not propagated beyond it, and the next sample after such a
    /// gap re-initialises depth and speed (the disturbance estimate is kept).
    pub reinit_after: f64,
}

impl KalmanConfig {
    /// Defaults for a vehicle with heave mass `m_z` and damping `f`: 3 mm depth noise (the
    /// paper's sensor), `q_force = 4 N^2 s`, `q_disturbance = 1 N^2/s`, stale after 1 s.
    pub fn new(m_z: f64, f: f64) -> Self {
        Self {
            m_z,
            f,
            sigma_depth: 0.003,
            q_force: 4.0,
            q_disturbance: 1.0,
            initial_speed_sigma: 0.2,
            initial_disturbance: 0.0,
            initial_disturbance_sigma: 20.0,
            max_sigma: [10.0, 2.0, 100.0],
            stale_after: 1.0,
            max_substep: 0.5,
            reinit_after: 30.0,
        }
    }

    /// Defaults for the heave model of [`crate::control::model`] (its linear damping `f`).
    pub fn from_model(model: &crate::control::model::HeaveModel) -> Self {
        Self::new(model.m_z, model.f)
    }

    fn validate(&self) -> Result<(), EstimatorError> {
        let pos = |x: f64| x.is_finite() && x > 0.0;
        let nonneg = |x: f64| x.is_finite() && x >= 0.0;
        let checks: [(bool, &'static str); 11] = [
            (pos(self.m_z), "m_z must be finite and > 0"),
            (pos(self.f), "f must be finite and > 0"),
            (pos(self.sigma_depth), "sigma_depth must be finite and > 0"),
            (nonneg(self.q_force), "q_force must be finite and >= 0"),
            (
                nonneg(self.q_disturbance),
                "q_disturbance must be finite and >= 0",
            ),
            (
                pos(self.initial_speed_sigma),
                "initial_speed_sigma must be > 0",
            ),
            (
                self.initial_disturbance.is_finite() && pos(self.initial_disturbance_sigma),
                "initial disturbance and its sigma must be finite (sigma > 0)",
            ),
            (
                self.max_sigma.iter().all(|&s| pos(s)),
                "max_sigma must be > 0",
            ),
            (pos(self.stale_after), "stale_after must be finite and > 0"),
            (pos(self.max_substep), "max_substep must be finite and > 0"),
            (
                pos(self.reinit_after),
                "reinit_after must be finite and > 0",
            ),
        ];
        match checks.iter().find(|(ok, _)| !ok) {
            Some(&(_, why)) => Err(EstimatorError::InvalidConfig(why)),
            None => Ok(()),
        }
    }
}

/// The discretised model for one step length.
#[derive(Debug, Clone, Copy, PartialEq)]
struct StepModel {
    h: f64,
    phi: M3,
    gamma: V3,
    q: M3,
}

/// Kalman filter on `[depth, speed, disturbance]`; see the module docs.
#[derive(Debug, Clone, PartialEq)]
pub struct KalmanEstimator {
    config: KalmanConfig,
    x: V3,
    p: M3,
    /// Time of the state, and of the last accepted measurement.
    now: Option<f64>,
    last_measurement: f64,
    cache: Option<StepModel>,
}

impl KalmanEstimator {
    /// A filter with a validated configuration.
    pub fn new(config: KalmanConfig) -> Result<Self, EstimatorError> {
        config.validate()?;
        Ok(Self {
            config,
            x: V3::zeros(),
            p: M3::zeros(),
            now: None,
            last_measurement: 0.0,
            cache: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &KalmanConfig {
        &self.config
    }

    /// Standard deviations of depth [m], speed [m/s] and disturbance [N], once initialised.
    pub fn sigmas(&self) -> Option<[f64; 3]> {
        self.now.map(|_| {
            [
                self.p[(0, 0)].sqrt(),
                self.p[(1, 1)].sqrt(),
                self.p[(2, 2)].sqrt(),
            ]
        })
    }

    /// The exact discretisation for step `h` (closed-form `Phi`, Van Loan `Q`).
    fn step_model(&self, h: f64) -> StepModel {
        let KalmanConfig {
            m_z,
            f,
            q_force,
            q_disturbance,
            ..
        } = self.config;
        let a = f / m_z;
        let e = (-a * h).exp();
        // (1 - e)/a and (h - (1 - e)/a)/a, by series when a h is tiny to avoid cancellation.
        let ah = a * h;
        let (one_minus_e_over_a, rest_over_a) = if ah < 1e-4 {
            (
                h * (1.0 - ah / 2.0 + ah * ah / 6.0),
                h * h * (0.5 - ah / 6.0 + ah * ah / 24.0),
            )
        } else {
            let g = -(-ah).exp_m1() / a;
            (g, (h - g) / a)
        };
        let phi = M3::new(
            1.0,
            one_minus_e_over_a,
            rest_over_a / m_z,
            0.0,
            e,
            one_minus_e_over_a / m_z,
            0.0,
            0.0,
            1.0,
        );
        let gamma = V3::new(rest_over_a / m_z, one_minus_e_over_a / m_z, 0.0);

        // Van Loan: exp([[-F, G], [0, F^T]] h) = [[., Phi^-1 Q], [0, Phi^T]], G = L Qc L^T.
        let mut big = M6::zeros();
        let fmat = M3::new(0.0, 1.0, 0.0, 0.0, -a, 1.0 / m_z, 0.0, 0.0, 0.0);
        let gmat = M3::from_diagonal(&V3::new(0.0, q_force / (m_z * m_z), q_disturbance));
        big.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-fmat * h));
        big.fixed_view_mut::<3, 3>(0, 3).copy_from(&(gmat * h));
        big.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(fmat.transpose() * h));
        let ex = big.exp();
        let upper_right: M3 = ex.fixed_view::<3, 3>(0, 3).into_owned();
        let q = phi * upper_right;
        let q = 0.5 * (q + q.transpose());
        StepModel { h, phi, gamma, q }
    }

    fn cached_step(&mut self, h: f64) -> StepModel {
        match self.cache {
            Some(m) if m.h == h => m,
            _ => {
                let m = self.step_model(h);
                self.cache = Some(m);
                m
            }
        }
    }

    /// Propagates state and covariance by `dt` with force `u`, in sub-steps of at most
    /// `max_substep`, then applies the covariance caps.
    fn propagate(&mut self, dt: f64, u: f64) {
        // Beyond `reinit_after` the model carries no information worth the exponentials, and an
        // unbounded step would overflow them.
        let dt = dt.min(self.config.reinit_after);
        let pieces = (dt / self.config.max_substep).ceil().max(1.0) as usize;
        let h = dt / pieces as f64;
        let m = self.cached_step(h);
        let mut x = self.x;
        let mut p = self.p;
        for _ in 0..pieces {
            x = m.phi * x + m.gamma * u;
            p = m.phi * p * m.phi.transpose() + m.q;
            Self::cap(&mut p, &self.config.max_sigma);
        }
        self.x = x;
        self.p = 0.5 * (p + p.transpose());
    }

    /// Scales row and column `i` so that `P_ii <= max_sigma_i^2`; keeps `P` PSD.
    fn cap(p: &mut M3, max_sigma: &[f64; 3]) {
        for (i, &s) in max_sigma.iter().enumerate() {
            let limit = s * s;
            if p[(i, i)] > limit {
                let k = (limit / p[(i, i)]).sqrt();
                for j in 0..3 {
                    p[(i, j)] *= k;
                    p[(j, i)] *= k;
                }
            }
        }
    }

    fn current(&self, now: f64) -> Estimate {
        let age = now - self.last_measurement;
        Estimate {
            depth: self.x[0],
            speed: self.x[1],
            disturbance: Some(self.x[2]),
            age,
            stale: age > self.config.stale_after,
        }
    }
}

impl HeaveEstimator for KalmanEstimator {
    fn update(&mut self, t: f64, depth: f64, u: f64) -> Result<Estimate, EstimatorError> {
        check_finite(t, depth, u)?;
        check_increasing(t, self.now)?;
        let c = self.config;
        let r = c.sigma_depth * c.sigma_depth;
        let after_long_gap = self.now.is_some() && t - self.last_measurement > c.reinit_after;
        if self.now.is_none() || after_long_gap {
            let (d, d_var) = if after_long_gap {
                (self.x[2], self.p[(2, 2)])
            } else {
                (c.initial_disturbance, c.initial_disturbance_sigma.powi(2))
            };
            self.x = V3::new(depth, 0.0, d);
            self.p = M3::from_diagonal(&V3::new(r, c.initial_speed_sigma.powi(2), d_var));
        } else {
            self.propagate(t - self.now.unwrap_or(t), u);
            // Scalar measurement of depth: K = P H^T / (H P H^T + R), Joseph-form covariance.
            let innovation = depth - self.x[0];
            let s = self.p[(0, 0)] + r;
            let k: V3 = self.p.column(0) / s;
            self.x += k * innovation;
            let mut i_kh = M3::identity();
            i_kh.set_column(0, &(V3::new(1.0, 0.0, 0.0) - k));
            let p = i_kh * self.p * i_kh.transpose() + k * k.transpose() * r;
            self.p = 0.5 * (p + p.transpose());
        }
        self.now = Some(t);
        self.last_measurement = t;
        Ok(self.current(t))
    }

    fn predict(&mut self, t: f64, u: f64) -> Result<Estimate, EstimatorError> {
        check_finite_predict(t, u)?;
        let Some(now) = self.now else {
            return Err(EstimatorError::NotInitialised);
        };
        check_increasing(t, Some(now))?;
        self.propagate(t - now, u);
        self.now = Some(t);
        Ok(self.current(t))
    }

    fn estimate(&self) -> Option<Estimate> {
        self.now.map(|now| self.current(now))
    }

    fn reset(&mut self) {
        self.x = V3::zeros();
        self.p = M3::zeros();
        self.now = None;
        self.cache = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::test_support::gauss;
    use depthpilot_sim::plant::{HeaveParams, HeaveState};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn paper_config() -> KalmanConfig {
        let p = HeaveParams::default();
        KalmanConfig::new(p.m_z, p.f)
    }

    /// One simulated run: true states, noisy samples, and the force held before each sample.
    struct Run {
        truth: Vec<HeaveState>,
        measured: Vec<f64>,
        forces: Vec<f64>,
    }

    /// The nonlinear plant under `force(t)` plus a constant `disturbance`, sampled at `times`
    /// with 3 mm noise; the force is held between samples.
    fn simulate(times: &[f64], disturbance: f64, seed: u64, force: impl Fn(f64) -> f64) -> Run {
        let plant = HeaveParams::default();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut s = HeaveState { z: 1.0, v: 0.0 };
        let mut run = Run {
            truth: Vec::new(),
            measured: Vec::new(),
            forces: Vec::new(),
        };
        let mut t_prev = times[0];
        let mut u = force(t_prev);
        for &t in times {
            s = plant.advance(s, u + disturbance, t - t_prev, 1e-3);
            run.truth.push(s);
            run.measured.push(s.z + 0.003 * gauss(&mut rng));
            run.forces.push(u);
            u = force(t);
            t_prev = t;
        }
        run
    }

    fn force_profile(t: f64) -> f64 {
        12.0 * (0.15 * t).sin() + 6.0 * (0.41 * t).cos()
    }

    fn rms(xs: impl Iterator<Item = f64>) -> f64 {
        let (sum, n) = xs.fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
        (sum / n as f64).sqrt()
    }

    #[test]
    fn kalman_converges_to_a_constant_disturbance() {
        let times: Vec<f64> = (0..1200).map(|k| k as f64 * 0.1).collect();
        let d = -9.0;
        let run = simulate(&times, d, 1, force_profile);
        let mut kf = KalmanEstimator::new(paper_config()).unwrap();
        let mut last = Vec::new();
        for (k, &t) in times.iter().enumerate() {
            let e = kf.update(t, run.measured[k], run.forces[k]).unwrap();
            if t >= 90.0 {
                last.push(e.disturbance.unwrap());
            }
        }
        let mean = last.iter().sum::<f64>() / last.len() as f64;
        assert!((mean - d).abs() < 1.0, "mean disturbance estimate {mean}");
        let spread = rms(last.iter().map(|x| x - mean));
        eprintln!("disturbance: true {d} N, estimate mean {mean:.3} N, spread {spread:.3} N");
        assert!(spread < 1.5, "disturbance estimate spread {spread} N");
    }

    #[test]
    fn kalman_speed_is_much_quieter_than_differencing_at_10_hz() {
        let times: Vec<f64> = (0..1200).map(|k| k as f64 * 0.1).collect();
        let run = simulate(&times, 4.0, 2, force_profile);
        let mut kf = KalmanEstimator::new(paper_config()).unwrap();
        let mut diff = DifferencingEstimator::new(1.0).unwrap();
        let (mut kf_err, mut diff_err) = (Vec::new(), Vec::new());
        for (k, &t) in times.iter().enumerate() {
            let a = kf.update(t, run.measured[k], run.forces[k]).unwrap();
            let b = diff.update(t, run.measured[k], run.forces[k]).unwrap();
            if t >= 20.0 {
                kf_err.push(a.speed - run.truth[k].v);
                diff_err.push(b.speed - run.truth[k].v);
            }
        }
        let (kf_rms, diff_rms) = (rms(kf_err.into_iter()), rms(diff_err.into_iter()));
        eprintln!("speed rms error: kalman {kf_rms:.5} m/s, differencing {diff_rms:.5} m/s");
        assert!(
            diff_rms > 0.03,
            "differencing noise should be ~0.042, got {diff_rms}"
        );
        assert!(
            kf_rms < 0.2 * diff_rms,
            "kalman {kf_rms} vs differencing {diff_rms}"
        );
    }

    #[test]
    fn nan_and_non_monotonic_samples_leave_the_state_unchanged() {
        let mut kf = KalmanEstimator::new(paper_config()).unwrap();
        let mut diff = DifferencingEstimator::new(1.0).unwrap();
        for k in 0..20 {
            let t = k as f64 * 0.1;
            kf.update(t, 1.0 + 0.01 * t, 2.0).unwrap();
            diff.update(t, 1.0 + 0.01 * t, 2.0).unwrap();
        }
        let (kf_before, diff_before) = (kf.clone(), diff.clone());
        let bad = [
            (2.0, f64::NAN, 0.0),
            (2.0, f64::INFINITY, 0.0),
            (2.0, 1.0, f64::NAN),
            (f64::NAN, 1.0, 0.0),
            (f64::INFINITY, 1.0, 0.0),
        ];
        for (t, z, u) in bad {
            assert!(matches!(
                kf.update(t, z, u),
                Err(EstimatorError::NonFinite { .. })
            ));
            assert!(matches!(
                diff.update(t, z, u),
                Err(EstimatorError::NonFinite { .. })
            ));
        }
        assert!(matches!(
            kf.predict(2.0, f64::NAN),
            Err(EstimatorError::NonFinite { .. })
        ));
        for t in [1.9, 1.0, -5.0] {
            assert!(matches!(
                kf.update(t, 1.0, 0.0),
                Err(EstimatorError::NonMonotonicTime { .. })
            ));
            assert!(matches!(
                diff.update(t, 1.0, 0.0),
                Err(EstimatorError::NonMonotonicTime { .. })
            ));
            assert!(matches!(
                kf.predict(t, 0.0),
                Err(EstimatorError::NonMonotonicTime { .. })
            ));
        }
        assert_eq!(kf, kf_before);
        assert_eq!(diff, diff_before);
        // And the filter carries on normally afterwards.
        assert!(kf.update(2.0, 1.02, 2.0).unwrap().depth.is_finite());
    }

    #[test]
    fn dropouts_predict_bound_covariance_and_flag_staleness() {
        let times: Vec<f64> = (0..600).map(|k| k as f64 * 0.1).collect();
        let run = simulate(&times, -5.0, 3, force_profile);
        let mut kf = KalmanEstimator::new(paper_config()).unwrap();
        assert_eq!(kf.predict(0.0, 0.0), Err(EstimatorError::NotInitialised));
        let mut sigma_before_gap = 0.0;
        let mut worst_gap_error: f64 = 0.0;
        let mut worst_after: f64 = 0.0;
        for (k, &t) in times.iter().enumerate() {
            let in_gap = (30.0..33.0).contains(&t);
            if in_gap {
                // 3 s without depth: predict with the known command.
                let e = kf.predict(t, run.forces[k]).unwrap();
                worst_gap_error = worst_gap_error.max((e.depth - run.truth[k].z).abs());
                assert_eq!(e.stale, e.age > 1.0);
            } else {
                let e = kf.update(t, run.measured[k], run.forces[k]).unwrap();
                assert_eq!(e.age, 0.0);
                assert!(!e.stale);
                if t > 29.9 && t < 30.0 {
                    sigma_before_gap = kf.sigmas().unwrap()[0];
                }
                if t > 36.0 {
                    worst_after = worst_after.max((e.depth - run.truth[k].z).abs());
                }
            }
            if (32.85..32.95).contains(&t) {
                let e = kf.estimate().unwrap();
                // The last sample before the gap was at 29.9 s.
                assert!(e.stale && (e.age - 3.0).abs() < 1e-9, "{e:?}");
                assert!(kf.sigmas().unwrap()[0] > 3.0 * sigma_before_gap);
            }
        }
        eprintln!(
            "3 s dropout: worst depth error {worst_gap_error:.4} m, after {worst_after:.4} m"
        );
        // With the model and the command the 3 s gap costs centimetres, not decimetres.
        assert!(worst_gap_error < 0.05, "gap error {worst_gap_error}");
        assert!(worst_after < 0.01, "error after recovery {worst_after}");

        // A very long gap keeps the covariance finite and under its caps.
        let cfg = kf.config().max_sigma;
        let e = kf.predict(10_000.0, 0.0).unwrap();
        assert!(e.stale && e.depth.is_finite() && e.speed.is_finite());
        let s = kf.sigmas().unwrap();
        for i in 0..3 {
            assert!(s[i].is_finite() && s[i] <= cfg[i] * (1.0 + 1e-12), "{s:?}");
        }
        // The sample after a gap longer than reinit_after re-initialises depth and speed.
        let recovered = kf.update(10_000.1, 2.0, 0.0).unwrap();
        assert_eq!((recovered.depth, recovered.speed), (2.0, 0.0));
        assert!(!recovered.stale);
        // An absurd gap neither overflows nor produces NaN.
        let e = kf.predict(1e300, 50.0).unwrap();
        assert!(e.depth.is_finite() && e.speed.is_finite() && e.disturbance.unwrap().is_finite());
        assert!(kf.sigmas().unwrap().iter().all(|s| s.is_finite()));
    }

    #[test]
    fn irregular_sample_times_track_the_plant() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut times = vec![0.0];
        while *times.last().unwrap() < 120.0 {
            let dt = rng.gen_range(0.03..0.25);
            times.push(times.last().unwrap() + dt);
        }
        let run = simulate(&times, 3.0, 5, force_profile);
        let mut kf = KalmanEstimator::new(paper_config()).unwrap();
        let (mut z_err, mut v_err) = (Vec::new(), Vec::new());
        for (k, &t) in times.iter().enumerate() {
            let e = kf.update(t, run.measured[k], run.forces[k]).unwrap();
            if t > 20.0 {
                z_err.push(e.depth - run.truth[k].z);
                v_err.push(e.speed - run.truth[k].v);
            }
        }
        let (z_rms, v_rms) = (rms(z_err.into_iter()), rms(v_err.into_iter()));
        eprintln!("irregular dt: depth rms {z_rms:.5} m, speed rms {v_rms:.5} m/s");
        assert!(z_rms < 0.003, "depth rms {z_rms}");
        assert!(v_rms < 0.008, "speed rms {v_rms}");
    }

    #[test]
    fn discretisation_is_exact_for_any_step() {
        let kf = KalmanEstimator::new(paper_config()).unwrap();
        for h in [1e-6, 0.05, 0.1667, 0.4] {
            let one = kf.step_model(2.0 * h);
            let half = kf.step_model(h);
            // Semigroup: two half steps equal one full step, for Phi, Gamma and Q.
            let phi2 = half.phi * half.phi;
            let gamma2 = half.phi * half.gamma + half.gamma;
            let q2 = half.phi * half.q * half.phi.transpose() + half.q;
            let scale = one.q.norm().max(1e-300);
            assert!((phi2 - one.phi).norm() < 1e-12, "phi at h = {h}");
            assert!((gamma2 - one.gamma).norm() < 1e-14, "gamma at h = {h}");
            assert!((q2 - one.q).norm() / scale < 1e-8, "Q at h = {h}");
        }
        // The depth/speed block of Phi, Gamma is the paper's A, B at Tc = 0.166667 s.
        let m = kf.step_model(0.166667);
        assert!((m.gamma[0] - 9.4307e-5).abs() < 5e-9, "{}", m.gamma[0]);
        assert!((m.gamma[1] - 1.0838e-3).abs() < 5e-8, "{}", m.gamma[1]);
        assert!((m.phi[(0, 1)] - 0.1464).abs() < 5e-5);
        assert!((m.phi[(1, 1)] - 0.7670).abs() < 5e-5);
    }

    #[test]
    fn bad_configuration_is_refused() {
        let mut c = paper_config();
        c.sigma_depth = 0.0;
        assert!(matches!(
            KalmanEstimator::new(c),
            Err(EstimatorError::InvalidConfig(_))
        ));
        let mut c = paper_config();
        c.m_z = f64::NAN;
        assert!(KalmanEstimator::new(c).is_err());
        assert!(DifferencingEstimator::new(0.0).is_err());
    }

    #[test]
    fn differencing_matches_the_paper_formula_and_resets() {
        let mut d = DifferencingEstimator::new(0.5).unwrap();
        assert_eq!(d.update(0.0, 1.0, 0.0).unwrap().speed, 0.0);
        let e = d.update(0.25, 1.05, 0.0).unwrap();
        assert!((e.speed - 0.2).abs() < 1e-12);
        assert_eq!(e.depth, 1.05);
        let e = d.predict(1.0, 0.0).unwrap();
        assert!(e.stale && (e.age - 0.75).abs() < 1e-12);
        let e = d.update(1.25, 1.15, 0.0).unwrap();
        assert!((e.speed - 0.1).abs() < 1e-12 && !e.stale);
        d.reset();
        assert_eq!(d.estimate(), None);
        assert_eq!(d.update(0.0, 3.0, 0.0).unwrap().speed, 0.0);
    }

    #[test]
    fn estimators_work_behind_the_trait() {
        let mut all: Vec<Box<dyn HeaveEstimator>> = vec![
            Box::new(DifferencingEstimator::new(1.0).unwrap()),
            Box::new(KalmanEstimator::new(paper_config()).unwrap()),
        ];
        for est in all.iter_mut() {
            est.update(0.0, 1.0, 0.0).unwrap();
            est.update(0.1, 1.0, 0.0).unwrap();
            assert!((est.estimate().unwrap().depth - 1.0).abs() < 1e-3);
            est.reset();
            assert!(est.estimate().is_none());
        }
    }
}

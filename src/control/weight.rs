//! The control-increment weight `Gu = alpha * I_m` (paper eq. 10-11), fixed or scheduled on the
//! depth error.
//!
//! Paper eq. 11, with `e` the current depth error and `e2 > e1 > 0`:
//!
//! ```text
//! alpha(e) = 0                          if |e| >= e2      (large error: increments are free, fast)
//! alpha(e) = (e2 - |e|) / (e2 - e1)     if e1 < |e| < e2  (linear blend)
//! alpha(e) = 1                          if |e| <= e1      (small error: full penalty, calm)
//! ```
//!
//! Choice: the schedule's top value is a parameter `alpha_max` (the calm value), so
//! `alpha(e) = alpha_max * eq11(e)`. With `alpha_max = 1` this is exactly the paper; a deployment
//! that uses `MPC_ALPHA` as its fixed weight passes `MPC_ALPHA` as `alpha_max`, so switching
//! `MPC_ALPHA_MODE` between fixed and scheduled changes only what happens at large errors.
//!
//! The MPC cost is `||Y - R||^2 + ||alpha dU||^2`, so the Hessian carries `alpha^2`; this module
//! only returns `alpha`.
//!
//! Bad input: constructors refuse non-finite or negative weights and `e2 <= e1` / `e1 <= 0` with a
//! [`WeightError`]. [`AlphaSchedule::alpha`] never returns NaN: a NaN error gives the calm value
//! (the most conservative weight), an infinite error gives the large-error value.

use thiserror::Error;

/// Why a weight schedule was refused.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum WeightError {
    /// A weight was NaN, infinite or negative.
    #[error("weight alpha must be finite and >= 0, got {0}")]
    InvalidAlpha(f64),
    /// The error thresholds do not satisfy `e2 > e1 > 0` (both finite).
    #[error("error thresholds must satisfy e2 > e1 > 0 (finite), got e1 = {e1}, e2 = {e2}")]
    InvalidThresholds {
        /// Lower threshold [m].
        e1: f64,
        /// Upper threshold [m].
        e2: f64,
    },
}

/// The shape of a validated schedule (read it with [`AlphaSchedule::mode`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AlphaMode {
    /// The same alpha at every error (the paper's "fixed Gu").
    Fixed {
        /// The weight.
        alpha: f64,
    },
    /// Paper eq. 11 scaled by `alpha_max`.
    ErrorScheduled {
        /// Below this |error| [m] the weight is `alpha_max`.
        e1: f64,
        /// Above this |error| [m] the weight is 0.
        e2: f64,
        /// The calm (small-error) weight; 1 in the paper.
        alpha_max: f64,
    },
}

/// A validated alpha schedule. Build it with [`AlphaSchedule::fixed`],
/// [`AlphaSchedule::error_scheduled`] or [`AlphaSchedule::from_params`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlphaSchedule {
    mode: AlphaMode,
}

fn check_alpha(alpha: f64) -> Result<f64, WeightError> {
    if alpha.is_finite() && alpha >= 0.0 {
        Ok(alpha)
    } else {
        Err(WeightError::InvalidAlpha(alpha))
    }
}

impl AlphaSchedule {
    /// A fixed weight `alpha >= 0`.
    pub fn fixed(alpha: f64) -> Result<Self, WeightError> {
        Ok(Self {
            mode: AlphaMode::Fixed {
                alpha: check_alpha(alpha)?,
            },
        })
    }

    /// The error-scheduled weight of eq. 11 with top value `alpha_max` (1 for the paper).
    pub fn error_scheduled(e1: f64, e2: f64, alpha_max: f64) -> Result<Self, WeightError> {
        let alpha_max = check_alpha(alpha_max)?;
        if !(e1.is_finite() && e2.is_finite() && e1 > 0.0 && e2 > e1) {
            return Err(WeightError::InvalidThresholds { e1, e2 });
        }
        Ok(Self {
            mode: AlphaMode::ErrorScheduled { e1, e2, alpha_max },
        })
    }

    /// The paper's schedule: `e1`, `e2` with top value 1.
    pub fn paper(e1: f64, e2: f64) -> Result<Self, WeightError> {
        Self::error_scheduled(e1, e2, 1.0)
    }

    /// From the parameter table: `scheduled = MPC_ALPHA_MODE == 1`, `alpha = MPC_ALPHA` (the fixed
    /// weight, and the calm value of the schedule), `e1 = MPC_E1`, `e2 = MPC_E2`.
    pub fn from_params(scheduled: bool, alpha: f64, e1: f64, e2: f64) -> Result<Self, WeightError> {
        if scheduled {
            Self::error_scheduled(e1, e2, alpha)
        } else {
            Self::fixed(alpha)
        }
    }

    /// The validated shape.
    pub fn mode(&self) -> AlphaMode {
        self.mode
    }

    /// The largest alpha this schedule can return (its calm value).
    pub fn alpha_max(&self) -> f64 {
        match self.mode {
            AlphaMode::Fixed { alpha } => alpha,
            AlphaMode::ErrorScheduled { alpha_max, .. } => alpha_max,
        }
    }

    /// The weight for depth error `error` [m] (either sign). Never NaN: a NaN error gives the calm
    /// value.
    pub fn alpha(&self, error: f64) -> f64 {
        match self.mode {
            AlphaMode::Fixed { alpha } => alpha,
            AlphaMode::ErrorScheduled { e1, e2, alpha_max } => {
                if error.is_nan() {
                    return alpha_max;
                }
                let e = error.abs();
                if e <= e1 {
                    alpha_max
                } else if e >= e2 {
                    0.0
                } else {
                    alpha_max * (e2 - e) / (e2 - e1)
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq11_regions_and_linear_blend() {
        let s = AlphaSchedule::paper(0.05, 0.5).unwrap();
        assert_eq!(s.alpha(0.0), 1.0);
        assert_eq!(s.alpha(0.05), 1.0);
        assert_eq!(s.alpha(-0.04), 1.0);
        assert_eq!(s.alpha(0.5), 0.0);
        assert_eq!(s.alpha(-3.0), 0.0);
        // Midpoint of [e1, e2] is alpha = 0.5, for both signs of the error.
        assert!((s.alpha(0.275) - 0.5).abs() < 1e-12);
        assert!((s.alpha(-0.275) - 0.5).abs() < 1e-12);
        // (e2 - |e|) / (e2 - e1) at |e| = 0.14: 0.36 / 0.45 = 0.8.
        assert!((s.alpha(0.14) - 0.8).abs() < 1e-12);
    }

    #[test]
    fn schedule_is_monotone_and_continuous() {
        let s = AlphaSchedule::error_scheduled(0.1, 0.3, 2.0).unwrap();
        let mut prev = s.alpha(0.0);
        for i in 1..=4000 {
            let e = i as f64 * 1e-4;
            let a = s.alpha(e);
            assert!(a <= prev + 1e-15, "not non-increasing at e = {e}");
            assert!(
                (prev - a).abs() < 2.0 * 1e-4 / 0.2 + 1e-12,
                "jump at e = {e}"
            );
            assert!((0.0..=2.0).contains(&a));
            prev = a;
        }
    }

    #[test]
    fn alpha_max_scales_the_top() {
        let s = AlphaSchedule::from_params(true, 0.3, 0.05, 0.5).unwrap();
        assert_eq!(s.alpha(0.01), 0.3);
        assert!((s.alpha(0.275) - 0.15).abs() < 1e-12);
        assert_eq!(s.alpha_max(), 0.3);
        let f = AlphaSchedule::from_params(false, 0.3, f64::NAN, f64::NAN).unwrap();
        assert_eq!(f.alpha(10.0), 0.3);
        assert_eq!(f.mode(), AlphaMode::Fixed { alpha: 0.3 });
    }

    #[test]
    fn non_finite_error_never_gives_nan() {
        let s = AlphaSchedule::paper(0.05, 0.5).unwrap();
        assert_eq!(s.alpha(f64::NAN), 1.0);
        assert_eq!(s.alpha(f64::INFINITY), 0.0);
        assert_eq!(s.alpha(f64::NEG_INFINITY), 0.0);
        assert_eq!(AlphaSchedule::fixed(0.0).unwrap().alpha(f64::NAN), 0.0);
    }

    #[test]
    fn bad_parameters_are_refused() {
        let bad = [
            (0.5, 0.05),
            (0.1, 0.1),
            (0.0, 0.5),
            (-0.1, 0.5),
            (f64::NAN, 0.5),
            (0.05, f64::INFINITY),
        ];
        for (e1, e2) in bad {
            assert!(
                matches!(
                    AlphaSchedule::paper(e1, e2),
                    Err(WeightError::InvalidThresholds { .. })
                ),
                "e1 = {e1}, e2 = {e2}"
            );
        }
        assert!(matches!(
            AlphaSchedule::fixed(-1.0),
            Err(WeightError::InvalidAlpha(_))
        ));
        assert!(matches!(
            AlphaSchedule::fixed(f64::NAN),
            Err(WeightError::InvalidAlpha(_))
        ));
        assert!(matches!(
            AlphaSchedule::error_scheduled(0.05, 0.5, f64::INFINITY),
            Err(WeightError::InvalidAlpha(_))
        ));
    }
}

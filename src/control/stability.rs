//! Closed-loop eigenvalues of the unconstrained MPC over the weight alpha (paper eq. 12-13, Fig. 2).
//!
//! Without active constraints the receding-horizon law is linear (eq. 8):
//!
//! ```text
//! du(k) = Kmpc (R - Sx dx(k) - Ic y(k)),   Kmpc = first row of (Su'Su + alpha^2 I)^-1 Su'
//! ```
//!
//! Write `Kx = Kmpc Sx` (1 x 2) and `Ky = Kmpc Ic` (scalar). Two matrices are reported:
//!
//! - **Paper** (eq. 13): `A - B Kmpc (Sx + Ic C)` (2 x 2). It follows from substituting
//!   `y(k) = y(k-1) + C dx(k)` and treating `y(k-1)` as an input, so it leaves out the coupling
//!   through the embedded integrator.
//! - **Full closed loop** (3 x 3) on the state `[dx(k); y(k)]` of the integrator-embedded model:
//!
//!   ```text
//!   dx(k+1) = (A - B Kx) dx(k) - B Ky y(k)           + B Kmpc R
//!   y(k+1)  = C (A - B Kx) dx(k) + (1 - C B Ky) y(k) + C B Kmpc R
//!   ```
//!
//!   For the true linear plant this is the whole loop: the physical state `[x(k-1); u(k-1)]` maps
//!   one-to-one onto `[dx(k); y(k)]`. The loop is asymptotically stable iff all three eigenvalues
//!   lie inside the unit circle.
//!
//! Everything here is pure; the SVG drawing lives with the other figures, outside the core.

use nalgebra::{Complex, DMatrix, Matrix2, Matrix3, RowVector2};

use super::augmented::{AugmentedModel, PredictionState};
use super::mpc::{Mpc, MpcError};

/// Eigenvalues of both closed-loop matrices at one alpha.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StabilityPoint {
    /// The weight alpha.
    pub alpha: f64,
    /// Eigenvalues of the paper's `A - B Kmpc (Sx + Ic C)`.
    pub paper: [Complex<f64>; 2],
    /// Eigenvalues of the full 3 x 3 closed loop on `[dx; y]`.
    pub closed_loop: [Complex<f64>; 3],
}

impl StabilityPoint {
    /// Largest |lambda| of the paper's matrix.
    pub fn paper_max_abs(&self) -> f64 {
        self.paper.iter().map(|c| c.norm()).fold(0.0, f64::max)
    }

    /// Largest |lambda| of the full closed loop.
    pub fn closed_loop_max_abs(&self) -> f64 {
        self.closed_loop
            .iter()
            .map(|c| c.norm())
            .fold(0.0, f64::max)
    }

    /// Whether the full closed loop is asymptotically stable.
    pub fn is_stable(&self) -> bool {
        self.closed_loop_max_abs() < 1.0
    }
}

/// The feedback gains `(Kx, Ky)` of the unconstrained law at `alpha`.
pub fn feedback_gains(mpc: &Mpc, alpha: f64) -> Result<(RowVector2<f64>, f64), MpcError> {
    let k = mpc.kmpc(alpha)?;
    let sx = mpc.sx();
    let kx = RowVector2::new(
        k.iter().zip(sx.column(0).iter()).map(|(a, b)| a * b).sum(),
        k.iter().zip(sx.column(1).iter()).map(|(a, b)| a * b).sum(),
    );
    let ky = k.iter().sum();
    Ok((kx, ky))
}

/// The paper's 2 x 2 matrix `A - B Kmpc (Sx + Ic C)` at `alpha`.
pub fn paper_matrix(mpc: &Mpc, alpha: f64) -> Result<Matrix2<f64>, MpcError> {
    let (kx, ky) = feedback_gains(mpc, alpha)?;
    let dm = mpc.model().ok_or(MpcError::InvalidConfig(
        "the paper's matrices need an MPC built from the paper's model",
    ))?;
    Ok(dm.a - dm.b * (kx + dm.c * ky))
}

/// The full 3 x 3 closed-loop matrix on `[dx; y]` at `alpha`.
pub fn closed_loop_matrix(mpc: &Mpc, alpha: f64) -> Result<Matrix3<f64>, MpcError> {
    let (kx, ky) = feedback_gains(mpc, alpha)?;
    let dm = mpc.model().ok_or(MpcError::InvalidConfig(
        "the paper's matrices need an MPC built from the paper's model",
    ))?;
    let top = dm.a - dm.b * kx; // 2 x 2
    let top_y = -dm.b * ky; // 2 x 1
    let bottom = dm.c * top; // 1 x 2
    let bottom_y = 1.0 - (dm.c * dm.b)[0] * ky;
    Ok(Matrix3::new(
        top[(0, 0)],
        top[(0, 1)],
        top_y[0],
        top[(1, 0)],
        top[(1, 1)],
        top_y[1],
        bottom[0],
        bottom[1],
        bottom_y,
    ))
}

fn eig2(m: &Matrix2<f64>) -> [Complex<f64>; 2] {
    let tr = m.trace();
    let det = m.determinant();
    let disc = tr * tr / 4.0 - det;
    if disc >= 0.0 {
        let s = disc.sqrt();
        [
            Complex::new(tr / 2.0 + s, 0.0),
            Complex::new(tr / 2.0 - s, 0.0),
        ]
    } else {
        let s = (-disc).sqrt();
        [Complex::new(tr / 2.0, s), Complex::new(tr / 2.0, -s)]
    }
}

/// Eigenvalues of both matrices at `alpha`.
pub fn analyze(mpc: &Mpc, alpha: f64) -> Result<StabilityPoint, MpcError> {
    if !alpha.is_finite() {
        return Err(MpcError::NonFinite("alpha"));
    }
    if alpha < 0.0 {
        return Err(MpcError::NegativeAlpha(alpha));
    }
    let paper = eig2(&paper_matrix(mpc, alpha)?);
    let full = closed_loop_matrix(mpc, alpha)?.complex_eigenvalues();
    let mut closed_loop = [full[0], full[1], full[2]];
    closed_loop.sort_by(|a, b| b.norm().total_cmp(&a.norm()));
    Ok(StabilityPoint {
        alpha,
        paper,
        closed_loop,
    })
}

/// The closed loop of the unconstrained MPC built on an [`AugmentedModel`] (thruster lag, dead
/// time), on the true linear plant, as a matrix on the state
/// `[x(k); commands in flight c_1..c_nd; u(k-1)]` (`x = [z, v]` or `[z, v, F]`):
///
/// ```text
/// u(k)   = u(k-1) - Kmpc Phi xi(k)        (R = 0, disturbance 0: the free response is Phi xi)
/// x(k+1) = A x(k) + B c_1   (or B u(k) without dead time)
/// c_j(k+1) = c_{j+1}(k),  c_nd(k+1) = u(k),  u(k)(k+1) = u(k)
/// ```
///
/// `mpc` must have been built from `model`'s step response. With an exact Kalman estimate the
/// estimator's poles are separate (separation principle), so these are the loop's control poles.
pub fn augmented_closed_loop(
    mpc: &Mpc,
    model: &AugmentedModel,
    alpha: f64,
) -> Result<DMatrix<f64>, MpcError> {
    let k = mpc.kmpc(alpha)?;
    let p = mpc.config().p;
    let n = model.states();
    let nd = model.delay_steps();
    let dim = n + nd + 1;
    // Phi column by column: the free response is linear in the state when the disturbance is 0.
    let mut phi = DMatrix::<f64>::zeros(p, dim);
    let mut free = vec![0.0; p];
    let mut in_flight = vec![0.0; nd];
    for col in 0..dim {
        let unit = |i: usize| if i == col { 1.0 } else { 0.0 };
        let state = PredictionState {
            depth: unit(0),
            speed: unit(1),
            thrust: if n == 3 { unit(2) } else { 0.0 },
            disturbance: 0.0,
        };
        for (j, c) in in_flight.iter_mut().enumerate() {
            *c = unit(n + j);
        }
        model.free_response(&state, &in_flight, unit(dim - 1), &mut free);
        for (i, f) in free.iter().enumerate() {
            phi[(i, col)] = *f;
        }
    }
    // u(k) = h xi
    let g = k.transpose() * &phi;
    let mut h = -g;
    h[(0, dim - 1)] += 1.0;
    let (a, b, _) = model.matrices();
    let mut cl = DMatrix::<f64>::zeros(dim, dim);
    for r in 0..n {
        for c in 0..n {
            cl[(r, c)] = a[(r, c)];
        }
        if nd >= 1 {
            cl[(r, n)] += b[r];
        } else {
            for c in 0..dim {
                cl[(r, c)] += b[r] * h[(0, c)];
            }
        }
    }
    for j in 0..nd.saturating_sub(1) {
        cl[(n + j, n + j + 1)] = 1.0;
    }
    for c in 0..dim {
        if nd >= 1 {
            cl[(n + nd - 1, c)] = h[(0, c)];
        }
        cl[(dim - 1, c)] = h[(0, c)];
    }
    Ok(cl)
}

/// Largest |lambda| of [`augmented_closed_loop`] at `alpha`.
pub fn augmented_max_abs(mpc: &Mpc, model: &AugmentedModel, alpha: f64) -> Result<f64, MpcError> {
    if !alpha.is_finite() {
        return Err(MpcError::NonFinite("alpha"));
    }
    Ok(augmented_closed_loop(mpc, model, alpha)?
        .complex_eigenvalues()
        .iter()
        .map(|c| c.norm())
        .fold(0.0, f64::max))
}

/// `n + 1` evenly spaced alphas over [0, 1] (n >= 1).
pub fn alpha_grid(n: usize) -> Vec<f64> {
    let n = n.max(1);
    (0..=n).map(|i| i as f64 / n as f64).collect()
}

/// [`analyze`] for each alpha.
pub fn sweep(mpc: &Mpc, alphas: &[f64]) -> Result<Vec<StabilityPoint>, MpcError> {
    alphas.iter().map(|&a| analyze(mpc, a)).collect()
}

/// A plain-text table: alpha, max |lambda| of the paper's matrix, of the full loop, stable?.
pub fn format_table(points: &[StabilityPoint]) -> String {
    let mut s =
        String::from("alpha    max|lambda| paper (eq. 13)    max|lambda| full loop    stable\n");
    for p in points {
        s.push_str(&format!(
            "{:<8.3} {:<29.6} {:<24.6} {}\n",
            p.alpha,
            p.paper_max_abs(),
            p.closed_loop_max_abs(),
            if p.is_stable() { "yes" } else { "no" }
        ));
    }
    s
}

/// The sweep as JSON: `{"points": [{"alpha", "paper_max_abs", "closed_loop_max_abs", "stable",
/// "paper": [[re, im], ..], "closed_loop": [[re, im], ..]}, ..]}`.
pub fn to_json(points: &[StabilityPoint]) -> serde_json::Value {
    let pairs = |v: &[Complex<f64>]| -> Vec<[f64; 2]> { v.iter().map(|c| [c.re, c.im]).collect() };
    serde_json::json!({
        "points": points.iter().map(|p| serde_json::json!({
            "alpha": p.alpha,
            "paper_max_abs": p.paper_max_abs(),
            "closed_loop_max_abs": p.closed_loop_max_abs(),
            "stable": p.is_stable(),
            "paper": pairs(&p.paper),
            "closed_loop": pairs(&p.closed_loop),
        })).collect::<Vec<_>>()
    })
}

#[cfg(test)]
mod augmented_tests {
    use super::*;
    use crate::control::augmented::AugmentedModel;
    use crate::control::model::HeaveModel;
    use crate::control::mpc::MpcConfig;

    #[test]
    fn augmented_matrix_reproduces_the_unconstrained_closed_loop() {
        let heave = HeaveModel {
            m_z: 20.0,
            f: 60.0,
            f_q: 0.0,
        };
        let aug = AugmentedModel::new(&heave, 0.3, 0.08, 0.04).unwrap();
        let cfg = MpcConfig {
            p: 50,
            m: 6,
            u_max: 1e9,
            du_max: 1e9,
            max_depth: None,
        };
        let mut mpc = Mpc::from_step_response(&aug.step_response(cfg.p), cfg).unwrap();
        let alpha = 0.02;
        let cl = augmented_closed_loop(&mpc, &aug, alpha).unwrap();
        let nd = aug.delay_steps();
        // Fly the linear plant with the MPC from 0.3 m, reference 0, and compare state by state.
        let (a, b, _) = aug.matrices();
        let mut x = nalgebra::DVector::from_vec(vec![0.3, 0.0, 0.0]);
        let mut in_flight = vec![0.0; nd];
        let mut u_prev = 0.0;
        mpc.reset([0.3, 0.0], 0.0).unwrap();
        let mut xi = nalgebra::DVector::from_vec(vec![0.3, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let r = vec![0.0; cfg.p];
        let mut free = vec![0.0; cfg.p];
        for step in 0..60 {
            let state = PredictionState {
                depth: x[0],
                speed: x[1],
                thrust: x[2],
                disturbance: 0.0,
            };
            aug.free_response(&state, &in_flight, u_prev, &mut free);
            let u = mpc.step_free(&free, &r, alpha).unwrap().u;
            let applied = in_flight[0];
            in_flight.remove(0);
            in_flight.push(u);
            u_prev = u;
            x = a * &x + b * applied;
            xi = &cl * &xi;
            let sim = [x[0], x[1], x[2], in_flight[0], in_flight[1], u_prev];
            for (i, v) in sim.iter().enumerate() {
                assert!(
                    (xi[i] - v).abs() < 1e-6 * (1.0 + v.abs()),
                    "step {step} state {i}"
                );
            }
        }
        assert!(augmented_max_abs(&mpc, &aug, alpha).unwrap() < 1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::super::model::HeaveModel;
    use super::super::mpc::MpcConfig;
    use super::*;
    use nalgebra::{DVector, Vector2, Vector3};

    fn paper_mpc() -> Mpc {
        let dm = HeaveModel::uvic1().discretize(0.166667, 0.0).unwrap();
        Mpc::new(
            &dm,
            MpcConfig {
                u_max: 1e9,
                du_max: 1e9,
                ..MpcConfig::default()
            },
        )
        .unwrap()
    }

    #[test]
    fn full_matrix_reproduces_the_unconstrained_closed_loop() {
        let mut mpc = paper_mpc();
        let dm = *mpc.model().unwrap();
        for &alpha in &[1.0, 0.3, 0.05] {
            let phi = closed_loop_matrix(&mpc, alpha).unwrap();
            // Linear plant from rest at 0.4 m, reference 0: xi = [dx; y].
            let mut x = Vector2::new(0.4, 0.0);
            mpc.reset([x[0], x[1]], 0.0).unwrap();
            let mut u = 0.0;
            let mut xi = Vector3::new(0.0, 0.0, 0.4);
            let r = vec![0.0; 80];
            for k in 0..40 {
                let out = mpc.step([x[0], x[1]], &r, alpha).unwrap();
                let x_next = dm.a * x + dm.b * out.u;
                u = out.u;
                let xi_next = phi * xi;
                let dx = x_next - x;
                let measured = Vector3::new(dx[0], dx[1], x_next[0]);
                assert!(
                    (measured - xi_next).norm() <= 1e-9 * (1.0 + xi_next.norm()),
                    "alpha {alpha}, step {k}: {measured:?} vs {xi_next:?}"
                );
                x = x_next;
                xi = xi_next;
            }
            assert!(u.is_finite());
        }
    }

    #[test]
    fn loop_is_stable_over_alpha_and_eigenvalues_move_with_alpha() {
        let mpc = paper_mpc();
        let points = sweep(&mpc, &alpha_grid(20)).unwrap();
        assert_eq!(points.len(), 21);
        for p in &points {
            assert!(
                p.is_stable(),
                "alpha {}: {}",
                p.alpha,
                p.closed_loop_max_abs()
            );
            assert!(p.paper_max_abs() < 1.0);
        }
        // A heavier increment weight gives a slower loop.
        assert!(points[20].closed_loop_max_abs() > points[1].closed_loop_max_abs());
        // Kmpc applied to Ep reproduces the closed form's first element.
        let k = mpc.kmpc(0.5).unwrap();
        let ep = DVector::from_element(80, 0.1);
        let closed = mpc.closed_form_du([0.0, 0.0], &[0.1; 80], 0.5).unwrap();
        assert!((k.dot(&ep) - closed[0]).abs() < 1e-9 * closed[0].abs());
    }

    #[test]
    fn bad_alpha_is_refused_and_json_is_complete() {
        let mpc = paper_mpc();
        assert!(analyze(&mpc, f64::NAN).is_err());
        assert!(analyze(&mpc, -1.0).is_err());
        let points = sweep(&mpc, &[0.0, 1.0]).unwrap();
        let json = to_json(&points);
        assert_eq!(json["points"].as_array().unwrap().len(), 2);
        assert_eq!(
            json["points"][1]["closed_loop"].as_array().unwrap().len(),
            3
        );
        assert!(format_table(&points).lines().count() == 3);
    }
}

//! The paper's integrator-embedded MPC (eq. 5-9) with its constraints solved inside the QP.
//!
//! # Prediction
//!
//! With `dx(k) = x(k) - x(k-1)`, `du(k) = u(k) - u(k-1)` and the current output `y(k)` (depth),
//! the prediction over `p` steps with `m` free increments is
//!
//! ```text
//! Y = Sx dx(k) + Ic y(k) + Su dU,      Sx row i = sum_{l=1..i} C A^l,   Ic = [1 .. 1]'
//! Su(i, j) = sum_{l=1..i-j+1} C A^{l-1} B   (i >= j, 1-based)
//! ```
//!
//! # Cost and QP
//!
//! `J = ||Y - R||^2 + ||alpha dU||^2` (eq. 7, `Gu = alpha I`), i.e. the QP in `dU`
//!
//! ```text
//! H = Su'Su + alpha^2 I,    g = -Su'(R - Sx dx - Ic y)
//! ```
//!
//! (plus the eigenvalue floor described below, inactive for the paper's sizes) with the
//! constraints, as rows of the QP ([`crate::control::qp`]):
//!
//! - `m` rows `-u_max <= u(k-1) + sum_{l<=j} du_l <= u_max` (thrust over the control horizon),
//! - `m` rows `|du_j| <= du_max` (slew),
//! - optionally `p` rows `0 <= y_hat_i <= max_depth - e_i` (depth envelope over the prediction
//!   horizon; `e_i` is the margin a push needs, [`Mpc::envelope_margin`]).
//!
//! Rows are scaled to unit Euclidean norm so that "most violated" compares distances in `dU`
//! space (N) across rows of different units. Without active constraints the solution is the closed
//! form of eq. 7/8 ([`Mpc::closed_form_du`]); the receding horizon applies the first element.
//!
//! # Conditioning at alpha -> 0
//!
//! `Su'Su` is nearly singular: its columns are shifted step responses, and for the paper's
//! p = 80, m = 8, Tc = 1/6 s its eigenvalues run from 0.63 down to 5e-11 (condition ~1e10);
//! at alpha = 0 the unconstrained gain is ~1e4 N/m. What is done about it:
//!
//! - No rescaling of `dU`: a uniform scale does not change the condition number; the
//!   ill-conditioning is collinearity of the columns of Su, not units. The constraint rows are
//!   normalised instead (see above).
//! - The Hessian is never factorised per step. [`Mpc::new`] takes the SVD `Su = U S V'` once, so
//!   `H(alpha) = V diag(s_i^2 + alpha^2) V'` exactly, and the QP's inverse factor is
//!   `J0 = V diag(s_i^2 + alpha^2)^-1/2` (`J0' H J0 = I`, what the dual active set needs; see
//!   [`QpSolver::set_inverse_factor`]). A change of alpha costs m^2 multiplications and m square
//!   roots. Singular values from the SVD of Su are accurate to `eps * s_max`, so the smallest
//!   eigenvalue `s_min^2` is known to ~1e-10 relative, far better than from the formed `Su'Su`
//!   (~3e-6); the solver then works with `J = J0 Q`, never with `H^-1`.
//! - Eigenvalue floor: `s_i^2 + alpha^2` below [`EIG_FLOOR_REL`] (1e-13) of `s_max^2` is raised to
//!   it, which bounds the condition number by 1e13 for any p, m, Tc (rank-deficient Su included).
//!   For the paper's sizes the floor is inactive (smallest ratio 8e-11), so the QP is exactly
//!   eq. 7 at every alpha; the lift in use is reported by [`Mpc::regularisation`] and is a function
//!   of alpha and the model only, never of history.
//! - The thrust constraints bound the answer whatever the gain; that is what makes alpha = 0 sane.
//!
//! # Status and bad input
//!
//! NaN/inf in `x`, the reference or `alpha`, a negative alpha or a reference of the wrong length
//! return an [`MpcError`]; the internal state (`x(k-1)`, `u(k-1)`, warm start) is then unchanged and
//! [`Mpc::last_u`] is the command to keep. A solved step returns [`MpcOutput`] with a
//! [`SolveStatus`]:
//!
//! - `Optimal`: all constraints respected at the optimum.
//! - `EnvelopeInfeasible`: the depth envelope cannot be met (e.g. the vehicle is already outside
//!   it, or cannot stop in time); the step was re-solved without the envelope rows that even
//!   the hardest braking (all thrust away from the edge, at the slew limit) leaves outside, or,
//!   should that fail too, with thrust and slew limits only.
//! - `BoundsInfeasible`: even thrust and slew limits cannot both hold (|u(k-1)| exceeds `u_max` by
//!   more than `du_max`, e.g. after `u_max` was lowered); the thrust moves by `du_max` towards the
//!   thrust box — the nearest feasible thrust.
//! - `MaxIterations`: the QP iteration bound was hit; the first increment of the last iterate is
//!   clamped into the thrust and slew limits.
//!
//! No allocation happens in [`Mpc::step`]: the matrices are built once in [`Mpc::new`]; a change of
//! alpha rescales the `m x m` inverse factor in the preallocated workspace.

use nalgebra::{DMatrix, DVector};

use super::model::DiscreteModel;
use super::qp::{dot, DenseQp, QpError, QpSolver, QpStatus};

/// Eigenvalues of the Hessian below this fraction of the largest eigenvalue of `Su'Su` are raised to
/// it (bounds the condition number by 1e13; inactive for the paper's sizes, whose smallest
/// eigenvalue is 8e-11 of the largest).
pub const EIG_FLOOR_REL: f64 = 1e-13;

/// Room an envelope row must leave the hardest braking to be kept when the envelope cannot be
/// met [m], so that plan stays feasible through rounding.
const ENVELOPE_SLACK: f64 = 1e-6;

/// Horizons and limits of the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcConfig {
    /// Prediction horizon [steps].
    pub p: usize,
    /// Control horizon [steps], `1 <= m <= p`.
    pub m: usize,
    /// Thrust limit |u| <= u_max [N].
    pub u_max: f64,
    /// Slew limit |du| <= du_max per control period [N].
    pub du_max: f64,
    /// Optional depth envelope 0 <= y_hat <= max_depth over the prediction horizon [m].
    pub max_depth: Option<f64>,
}

impl Default for MpcConfig {
    /// The paper's horizons (p = 80, m = 8) with a 32 N thrust limit and a 16 N/step slew limit.
    fn default() -> Self {
        Self {
            p: 80,
            m: 8,
            u_max: 32.0,
            du_max: 16.0,
            max_depth: None,
        }
    }
}

/// How a step was solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolveStatus {
    /// Optimal with every constraint respected.
    Optimal,
    /// The depth envelope was infeasible; solved without the steps even the hardest braking
    /// leaves outside it (or, failing that, with thrust and slew limits only).
    EnvelopeInfeasible,
    /// Thrust and slew limits contradict each other; thrust moved towards the box by `du_max`.
    BoundsInfeasible,
    /// The iteration bound was reached; first increment clamped into the limits.
    MaxIterations,
}

/// The result of one control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcOutput {
    /// Thrust to apply now, u(k) [N].
    pub u: f64,
    /// Increment applied, du(k) = u(k) - u(k-1) [N].
    pub du: f64,
    /// How the QP ended.
    pub status: SolveStatus,
    /// QP iterations (both solves, if the envelope fallback ran).
    pub iterations: u32,
    /// Constraints active at the solution.
    pub active: usize,
}

/// Why the controller refused to build or to step.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum MpcError {
    /// A configuration value is out of range.
    #[error("invalid MPC configuration: {0}")]
    InvalidConfig(&'static str),
    /// NaN or infinity in an input.
    #[error("MPC input `{0}` is not finite")]
    NonFinite(&'static str),
    /// The weight alpha is negative.
    #[error("MPC weight alpha must be >= 0, got {0}")]
    NegativeAlpha(f64),
    /// The reference must hold one value per prediction step.
    #[error("reference has {got} values, the prediction horizon needs {expected}")]
    ReferenceLength {
        /// Required length (p).
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// The QP could not be set up (Hessian not positive definite even with regularisation).
    #[error("QP setup failed: {0}")]
    Qp(#[from] QpError),
}

/// The receding-horizon controller, with all matrices and the QP workspace built once.
#[derive(Debug, Clone)]
pub struct Mpc {
    cfg: MpcConfig,
    /// The paper's model, when the prediction was built from it (else from a step response).
    model: Option<DiscreteModel>,
    /// Su, p x m row-major.
    su: Vec<f64>,
    /// Sx, p x 2 row-major.
    sx: Vec<f64>,
    /// Su'Su, m x m.
    sutsu: Vec<f64>,
    /// Su'Sx, m x 2.
    sut_sx: Vec<f64>,
    /// Su'Ic, m.
    sut_ic: Vec<f64>,
    /// 1 / ||Su row i||, for the envelope rows.
    env_scale: Vec<f64>,
    /// First prediction step thrust can influence (after the dead time).
    env_first: usize,
    qp: DenseQp,
    solver: QpSolver,
    /// Right singular vectors of Su (column-major, column i at i*m..).
    v: Vec<f64>,
    /// Eigenvalues of Su'Su (squared singular values of Su).
    lambda: Vec<f64>,
    lambda_max: f64,
    /// Inverse factor for the current alpha (column-major).
    j0: Vec<f64>,
    factored_alpha: Option<f64>,
    regularisation: f64,
    x_prev: Option<[f64; 2]>,
    u_prev: f64,
    /// Free response of the last step (prediction with dU = 0), length p.
    free: Vec<f64>,
    /// Scratch: R - free, length p.
    error: Vec<f64>,
    planned: Vec<f64>,
    /// Scratch: the increments of an extreme plan, length m.
    extreme: Vec<f64>,
    /// Depth response y(k+1..k+p) to a unit disturbance force from step k on; zero (no
    /// margin, the paper's envelope) until [`Mpc::set_push_response`].
    push_response: Vec<f64>,
    /// Steps from a push to the first braking increment.
    reaction_steps: usize,
    /// How far above `max_depth` each predicted depth is held, length p
    /// ([`Mpc::envelope_margin`]).
    env_margin: Vec<f64>,
}

fn check_config(cfg: &MpcConfig) -> Result<(), MpcError> {
    if cfg.p == 0 || cfg.m == 0 {
        return Err(MpcError::InvalidConfig("horizons p and m must be >= 1"));
    }
    if cfg.m > cfg.p {
        return Err(MpcError::InvalidConfig(
            "control horizon m must not exceed p",
        ));
    }
    check_limits(cfg.u_max, cfg.du_max, cfg.max_depth)
}

fn check_limits(u_max: f64, du_max: f64, max_depth: Option<f64>) -> Result<(), MpcError> {
    if !(u_max.is_finite() && u_max > 0.0) {
        return Err(MpcError::InvalidConfig("u_max must be finite and > 0"));
    }
    if !(du_max.is_finite() && du_max > 0.0) {
        return Err(MpcError::InvalidConfig("du_max must be finite and > 0"));
    }
    if let Some(d) = max_depth {
        if !(d.is_finite() && d > 0.0) {
            return Err(MpcError::InvalidConfig("max_depth must be finite and > 0"));
        }
    }
    Ok(())
}

impl Mpc {
    /// Builds the prediction matrices and the QP workspace for `model` and `cfg`.
    pub fn new(model: &DiscreteModel, cfg: MpcConfig) -> Result<Mpc, MpcError> {
        check_config(&cfg)?;
        if model
            .a
            .iter()
            .chain(model.b.iter())
            .chain(model.c.iter())
            .any(|v| !v.is_finite())
        {
            return Err(MpcError::NonFinite("model"));
        }
        let p = cfg.p;
        // Markov parameters h_l = C A^(l-1) B and the rows C A^l.
        let mut markov = vec![0.0; p];
        let mut ca_pow = vec![[0.0; 2]; p + 1];
        let mut ak = nalgebra::Matrix2::<f64>::identity();
        for l in 0..=p {
            let ca = model.c * ak;
            ca_pow[l] = [ca[0], ca[1]];
            if l < p {
                markov[l] = (ca * model.b)[0];
            }
            ak = model.a * ak;
        }
        let mut step_resp = vec![0.0; p];
        let mut acc = 0.0;
        for i in 0..p {
            acc += markov[i];
            step_resp[i] = acc;
        }
        let mut sx = vec![0.0; p * 2];
        let (mut s0, mut s1) = (0.0, 0.0);
        for i in 0..p {
            s0 += ca_pow[i + 1][0];
            s1 += ca_pow[i + 1][1];
            sx[2 * i] = s0;
            sx[2 * i + 1] = s1;
        }
        Self::build(cfg, Some(*model), &step_resp, sx)
    }

    /// Builds the controller from the depth response to a unit thrust step held from step k on
    /// (`step_resp[i]` = y(k+1+i), length p): any linear model, e.g. with thruster lag and dead
    /// time ([`crate::control::augmented`]). Its steps take the free response from the caller
    /// ([`Mpc::step_free`]).
    pub fn from_step_response(step_resp: &[f64], cfg: MpcConfig) -> Result<Mpc, MpcError> {
        check_config(&cfg)?;
        if step_resp.len() != cfg.p {
            return Err(MpcError::InvalidConfig(
                "step response length must equal the prediction horizon",
            ));
        }
        if step_resp.iter().any(|v| !v.is_finite()) {
            return Err(MpcError::NonFinite("model"));
        }
        Self::build(cfg, None, step_resp, vec![0.0; cfg.p * 2])
    }

    fn build(
        cfg: MpcConfig,
        model: Option<DiscreteModel>,
        step_resp: &[f64],
        sx: Vec<f64>,
    ) -> Result<Mpc, MpcError> {
        let (p, m) = (cfg.p, cfg.m);
        let mut su = vec![0.0; p * m];
        for i in 0..p {
            for j in 0..m.min(i + 1) {
                su[i * m + j] = step_resp[i - j];
            }
        }
        let mut sutsu = vec![0.0; m * m];
        let mut sut_sx = vec![0.0; m * 2];
        let mut sut_ic = vec![0.0; m];
        for a in 0..m {
            for b in 0..m {
                sutsu[a * m + b] = (0..p).map(|i| su[i * m + a] * su[i * m + b]).sum();
            }
            for c in 0..2 {
                sut_sx[a * 2 + c] = (0..p).map(|i| su[i * m + a] * sx[i * 2 + c]).sum();
            }
            sut_ic[a] = (0..p).map(|i| su[i * m + a]).sum();
        }
        let env_scale = (0..p)
            .map(|i| {
                let norm = su[i * m..(i + 1) * m]
                    .iter()
                    .map(|v| v * v)
                    .sum::<f64>()
                    .sqrt();
                if norm > 0.0 {
                    1.0 / norm
                } else {
                    0.0
                }
            })
            .collect::<Vec<_>>();
        // Rows inside the dead time have no thrust influence: the depth there is already decided,
        // so they carry no envelope constraint.
        let env_first = env_scale.iter().position(|&s| s != 0.0).unwrap_or(p);
        if env_first == p || env_scale.iter().any(|s| !s.is_finite()) {
            return Err(MpcError::InvalidConfig(
                "model has no thrust influence on depth (C B = 0)",
            ));
        }

        let max_rows = 2 * m + p - env_first;
        let mut qp = DenseQp::new(m, max_rows);
        // Fixed rows: thrust (cumulative sums), slew (identity), envelope (scaled Su rows).
        for j in 0..m {
            let scale = 1.0 / ((j + 1) as f64).sqrt();
            let row = qp.row_mut(j);
            for (l, v) in row.iter_mut().enumerate() {
                *v = if l <= j { scale } else { 0.0 };
            }
            qp.row_mut(m + j)[j] = 1.0;
        }
        for i in env_first..p {
            let s = env_scale[i];
            for j in 0..m {
                qp.row_mut(2 * m + i - env_first)[j] = su[i * m + j] * s;
            }
        }
        qp.set_rows(max_rows);
        qp.set_unit_rows_from(2 * m);
        if !qp.rows_finite() {
            return Err(MpcError::NonFinite("model"));
        }
        let solver = QpSolver::new(m, max_rows);
        // Spectrum of Su'Su from the SVD of Su: singular values are accurate to eps * sigma_max, so
        // the small eigenvalues come out far more accurately than from an eigensolve of Su'Su.
        let svd = DMatrix::from_row_slice(p, m, &su).svd(false, true);
        let v_t = svd.v_t.ok_or(MpcError::InvalidConfig("SVD of Su failed"))?;
        let mut v = vec![0.0; m * m];
        let mut lambda = vec![0.0; m];
        for i in 0..m {
            lambda[i] = svd.singular_values[i] * svd.singular_values[i];
            for k in 0..m {
                v[i * m + k] = v_t[(i, k)];
            }
        }
        let lambda_max = lambda.iter().fold(0.0, |a: f64, b| a.max(*b));
        if !(lambda_max > 0.0 && lambda_max.is_finite()) {
            return Err(MpcError::InvalidConfig("prediction matrix Su is zero"));
        }
        Ok(Mpc {
            cfg,
            model,
            su,
            sx,
            sutsu,
            sut_sx,
            sut_ic,
            env_scale,
            env_first,
            qp,
            solver,
            v,
            lambda,
            lambda_max,
            j0: vec![0.0; m * m],
            factored_alpha: None,
            regularisation: 0.0,
            x_prev: None,
            u_prev: 0.0,
            free: vec![0.0; p],
            error: vec![0.0; p],
            planned: vec![0.0; m],
            extreme: vec![0.0; m],
            push_response: vec![0.0; p],
            reaction_steps: 1,
            env_margin: vec![0.0; p],
        }
        .with_envelope_margin())
    }

    fn with_envelope_margin(mut self) -> Self {
        self.update_envelope_margin();
        self
    }

    /// The depth response to a unit disturbance force held from step k on (y(k+1..k+p)) and the
    /// steps before the controller can see a push (at least 1; the depth reading's delay): with
    /// them the envelope keeps a margin against a push ([`Mpc::envelope_margin`]).
    pub fn set_push_response(
        &mut self,
        response: &[f64],
        reaction_steps: usize,
    ) -> Result<(), MpcError> {
        if response.len() != self.cfg.p {
            return Err(MpcError::InvalidConfig(
                "push response length must equal the prediction horizon",
            ));
        }
        if response.iter().any(|v| !v.is_finite()) {
            return Err(MpcError::NonFinite("push response"));
        }
        self.push_response.copy_from_slice(response);
        self.reaction_steps = reaction_steps.max(1);
        self.update_envelope_margin();
        Ok(())
    }

    /// How far above `max_depth` each predicted depth is held [m], length p.
    pub fn envelope_margin(&self) -> &[f64] {
        &self.env_margin
    }

    /// A push of half the thrust limit arriving at step k moves the vehicle `push * g(i)`; from
    /// the step it can be seen the thrust brakes at the slew limit towards the full limit (the
    /// other half stops it). The margin of step i is the deepest this reaches by then, so the
    /// envelope holds against such a push arriving at any time; it grows from 0 over the first
    /// steps, so a vehicle inside the margin is brought back without a jolt.
    fn update_envelope_margin(&mut self) {
        let (p, m) = (self.cfg.p, self.cfg.m);
        let (u_max, du_max) = (self.cfg.u_max, self.cfg.du_max);
        let push = 0.5 * u_max;
        let mut deepest: f64 = 0.0;
        for i in 0..p {
            let mut y = push * self.push_response[i];
            let mut u = 0.0;
            for j in self.reaction_steps..=i {
                let du = (-u_max - u).max(-du_max);
                if du == 0.0 {
                    break;
                }
                u += du;
                y += du * self.su[(i - j) * m];
            }
            deepest = deepest.max(y);
            self.env_margin[i] = deepest;
        }
    }

    /// The configuration in use.
    pub fn config(&self) -> &MpcConfig {
        &self.cfg
    }

    /// The paper's discrete model the prediction was built from (`None` when it was built from a
    /// step response).
    pub fn model(&self) -> Option<&DiscreteModel> {
        self.model.as_ref()
    }

    /// Changes thrust, slew and depth limits without rebuilding the prediction.
    pub fn set_limits(
        &mut self,
        u_max: f64,
        du_max: f64,
        max_depth: Option<f64>,
    ) -> Result<(), MpcError> {
        check_limits(u_max, du_max, max_depth)?;
        self.cfg.u_max = u_max;
        self.cfg.du_max = du_max;
        self.cfg.max_depth = max_depth;
        self.update_envelope_margin();
        self.solver.clear_warm_start();
        Ok(())
    }

    /// Bounds the QP iterations per solve (default `4 (2m + p)`, at least 50). A solve that hits
    /// the bound returns [`SolveStatus::MaxIterations`] with a clamped first increment.
    pub fn set_qp_iteration_limit(&mut self, max_iter: u32) {
        self.solver.max_iter = max_iter.max(1);
    }

    /// Bumpless entry: takes `x` as x(k-1) and `u_prev` as u(k-1), forgets the warm start.
    pub fn reset(&mut self, x: [f64; 2], u_prev: f64) -> Result<(), MpcError> {
        if !(x[0].is_finite() && x[1].is_finite()) {
            return Err(MpcError::NonFinite("x"));
        }
        if !u_prev.is_finite() {
            return Err(MpcError::NonFinite("u_prev"));
        }
        self.x_prev = Some(x);
        self.u_prev = u_prev;
        self.solver.clear_warm_start();
        self.planned.fill(0.0);
        Ok(())
    }

    /// The last applied thrust u(k-1) (the command to keep when a step is refused).
    pub fn last_u(&self) -> f64 {
        self.u_prev
    }

    /// The largest eigenvalue lift of the Hessian's floor for the last alpha (0 unless needed).
    pub fn regularisation(&self) -> f64 {
        self.regularisation
    }

    /// The planned increments dU of the last step (length m).
    pub fn planned_du(&self) -> &[f64] {
        &self.planned
    }

    /// The QP of the last step (Hessian, gradient, scaled rows and bounds), e.g. to cross-check it
    /// with another solver.
    pub fn last_qp(&self) -> &DenseQp {
        &self.qp
    }

    /// The QP solver workspace of the last step (solution and multipliers).
    pub fn solver(&self) -> &QpSolver {
        &self.solver
    }

    /// Writes the predicted depths y_hat(k+1..k+p) of the last plan into `out` (length p).
    pub fn predicted_outputs(&self, out: &mut [f64]) {
        let m = self.cfg.m;
        for (i, o) in out.iter_mut().enumerate().take(self.cfg.p) {
            *o = self.free[i] + dot(&self.su[i * m..(i + 1) * m], &self.planned);
        }
    }

    /// Su as a p x m matrix.
    pub fn su(&self) -> DMatrix<f64> {
        DMatrix::from_row_slice(self.cfg.p, self.cfg.m, &self.su)
    }

    /// Sx as a p x 2 matrix.
    pub fn sx(&self) -> DMatrix<f64> {
        DMatrix::from_row_slice(self.cfg.p, 2, &self.sx)
    }

    /// Ic, p ones.
    pub fn ic(&self) -> DVector<f64> {
        DVector::from_element(self.cfg.p, 1.0)
    }

    fn check_inputs(&self, x: [f64; 2], reference: &[f64], alpha: f64) -> Result<(), MpcError> {
        if !(x[0].is_finite() && x[1].is_finite()) {
            return Err(MpcError::NonFinite("x"));
        }
        if reference.len() != self.cfg.p {
            return Err(MpcError::ReferenceLength {
                expected: self.cfg.p,
                got: reference.len(),
            });
        }
        if reference.iter().any(|r| !r.is_finite()) {
            return Err(MpcError::NonFinite("reference"));
        }
        // alpha^2 enters the Hessian: refuse values whose square overflows as well.
        if !(alpha * alpha).is_finite() {
            return Err(MpcError::NonFinite("alpha"));
        }
        if alpha < 0.0 {
            return Err(MpcError::NegativeAlpha(alpha));
        }
        Ok(())
    }

    fn dx_of(&self, x: [f64; 2]) -> [f64; 2] {
        match self.x_prev {
            Some(prev) => [x[0] - prev[0], x[1] - prev[1]],
            None => [0.0, 0.0],
        }
    }

    /// Prepares the QP for `alpha`: `H = V diag(lambda_i + alpha^2) V'` is known from the SVD of
    /// Su, so the inverse factor `J0 = V diag(lambda_i + alpha^2)^-1/2` costs m^2 multiplications and
    /// m square roots instead of a factorisation. Eigenvalues below the floor are raised to it.
    fn factor_for(&mut self, alpha: f64) -> Result<(), MpcError> {
        if self.factored_alpha == Some(alpha) {
            return Ok(());
        }
        self.factored_alpha = None;
        let m = self.cfg.m;
        let a2 = alpha * alpha;
        let floor = EIG_FLOOR_REL * self.lambda_max;
        let mut reg: f64 = 0.0;
        self.qp.h.copy_from_slice(&self.sutsu);
        for i in 0..m {
            let lam = self.lambda[i] + a2;
            let eff = lam.max(floor);
            let lift = eff - lam;
            reg = reg.max(lift);
            let s = 1.0 / eff.sqrt();
            let v = &self.v[i * m..(i + 1) * m];
            for (o, vk) in self.j0[i * m..(i + 1) * m].iter_mut().zip(v) {
                *o = vk * s;
            }
            self.qp.h[i * m + i] += a2;
            if lift > 0.0 {
                // Keep the recorded Hessian equal to the one the factor describes.
                for r in 0..m {
                    for c in 0..m {
                        self.qp.h[r * m + c] += lift * v[r] * v[c];
                    }
                }
            }
        }
        self.solver.set_inverse_factor(&self.j0)?;
        self.regularisation = reg;
        self.factored_alpha = Some(alpha);
        Ok(())
    }

    /// One receding-horizon step.
    ///
    /// `x` is the measured or estimated `[depth, heave speed]` at time k, `reference` is
    /// R(k+1..k+p) (length p), `alpha` the increment weight (`Gu = alpha I`). Returns the thrust to
    /// apply; x(k) and u(k) are kept for the next step. On error nothing changes. Before the first
    /// [`Mpc::reset`], x(k-1) is taken equal to x(k) (dx = 0) and u(k-1) = 0.
    pub fn step(
        &mut self,
        x: [f64; 2],
        reference: &[f64],
        alpha: f64,
    ) -> Result<MpcOutput, MpcError> {
        self.check_inputs(x, reference, alpha)?;
        if self.model.is_none() {
            return Err(MpcError::InvalidConfig(
                "built from a step response: step with step_free",
            ));
        }
        self.factor_for(alpha)?;
        let (p, m) = (self.cfg.p, self.cfg.m);
        let dx = self.dx_of(x);
        let y = x[0];
        // g = -Su'R + Su'Sx dx + Su'Ic y
        for j in 0..m {
            self.qp.g[j] =
                self.sut_sx[2 * j] * dx[0] + self.sut_sx[2 * j + 1] * dx[1] + self.sut_ic[j] * y;
        }
        sub_su_t_r(&self.su, m, reference, &mut self.qp.g);
        for i in 0..p {
            self.free[i] = self.sx[2 * i] * dx[0] + self.sx[2 * i + 1] * dx[1] + y;
        }
        let out = self.solve()?;
        self.x_prev = Some(x);
        Ok(out)
    }

    /// One receding-horizon step in position form: `free` is the predicted depth y(k+1..k+p) with
    /// every future increment zero (the caller's model: state, commands in flight, disturbance),
    /// `reference` R(k+1..k+p). The cost and constraints are those of [`Mpc::step`]. On error
    /// nothing changes.
    pub fn step_free(
        &mut self,
        free: &[f64],
        reference: &[f64],
        alpha: f64,
    ) -> Result<MpcOutput, MpcError> {
        if free.len() != self.cfg.p {
            return Err(MpcError::ReferenceLength {
                expected: self.cfg.p,
                got: free.len(),
            });
        }
        if free.iter().any(|v| !v.is_finite()) {
            return Err(MpcError::NonFinite("free response"));
        }
        self.check_inputs([free[0], 0.0], reference, alpha)?;
        self.factor_for(alpha)?;
        let m = self.cfg.m;
        // g = -Su'(R - free)
        self.free.copy_from_slice(free);
        for ((e, r), f) in self.error.iter_mut().zip(reference).zip(free) {
            *e = r - f;
        }
        self.qp.g[..m].fill(0.0);
        sub_su_t_r(&self.su, m, &self.error, &mut self.qp.g);
        self.solve()
    }

    /// Constraint bounds for the gradient already in the QP and the free response in `self.free`,
    /// then the solve, its fallbacks and the receding-horizon update of u(k-1).
    fn solve(&mut self) -> Result<MpcOutput, MpcError> {
        let (p, m) = (self.cfg.p, self.cfg.m);
        let (u_max, du_max, u_prev) = (self.cfg.u_max, self.cfg.du_max, self.u_prev);
        for j in 0..m {
            let scale = 1.0 / ((j + 1) as f64).sqrt();
            self.qp.lo[j] = (-u_max - u_prev) * scale;
            self.qp.hi[j] = (u_max - u_prev) * scale;
            self.qp.lo[m + j] = -du_max;
            self.qp.hi[m + j] = du_max;
        }
        let mut rows = 2 * m;
        if let Some(max_depth) = self.cfg.max_depth {
            for i in self.env_first..p {
                let base = self.free[i];
                let s = self.env_scale[i];
                let row = rows + i - self.env_first;
                self.qp.lo[row] = (0.0 - base) * s;
                self.qp.hi[row] = (max_depth - self.env_margin[i] - base) * s;
            }
            rows += p - self.env_first;
        }
        self.qp.set_rows(rows);
        let mut info = self.solver.solve(&self.qp, true)?;
        let mut iterations = info.iterations;
        let mut status = match info.status {
            QpStatus::Optimal => SolveStatus::Optimal,
            QpStatus::MaxIterations => SolveStatus::MaxIterations,
            QpStatus::Infeasible => SolveStatus::BoundsInfeasible,
        };
        if let (QpStatus::Infeasible, Some(max_depth)) = (info.status, self.cfg.max_depth) {
            // Dropping the whole envelope here would forget it exactly when a breach is
            // predicted (a push at the limit, a noisy disturbance estimate): only the steps
            // that cannot be kept inside are dropped. At the surface (a vehicle floating above
            // 0 m) the whole envelope goes, as before: keeping its rows there made every step
            // at the surface a long active-set solve, and the soak's daemon saturated a core
            // at 1000x (49 mission cycles in a day instead of 225).
            let deep =
                (self.env_first..self.cfg.p).any(|i| self.free[i] > max_depth - self.env_margin[i]);
            if deep {
                self.relax_envelope(max_depth);
            } else {
                self.qp.set_rows(2 * m);
            }
            info = self.solver.solve(&self.qp, true)?;
            iterations += info.iterations;
            // Only the partly relaxed envelope can still fail on its rows; thrust and slew
            // limits alone were just solved when `deep` is false.
            if deep && info.status == QpStatus::Infeasible {
                self.qp.set_rows(2 * m);
                info = self.solver.solve(&self.qp, true)?;
                iterations += info.iterations;
            }
            status = match info.status {
                QpStatus::Optimal => SolveStatus::EnvelopeInfeasible,
                QpStatus::MaxIterations => SolveStatus::MaxIterations,
                QpStatus::Infeasible => SolveStatus::BoundsInfeasible,
            };
        }
        let du = match status {
            SolveStatus::Optimal | SolveStatus::EnvelopeInfeasible => {
                self.planned.copy_from_slice(self.solver.x());
                self.planned[0]
            }
            SolveStatus::MaxIterations => {
                self.planned.copy_from_slice(self.solver.x());
                let lo = (-u_max - u_prev).max(-du_max);
                let hi = (u_max - u_prev).min(du_max);
                self.planned[0].clamp(lo.min(hi), hi.max(lo))
            }
            SolveStatus::BoundsInfeasible => {
                self.planned.fill(0.0);
                (u_prev.clamp(-u_max, u_max) - u_prev).clamp(-du_max, du_max)
            }
        };
        if status == SolveStatus::BoundsInfeasible {
            self.planned[0] = du;
        }
        let u = u_prev + du;
        self.u_prev = u;
        Ok(MpcOutput {
            u,
            du,
            status,
            iterations,
            active: info.active,
        })
    }

    /// Drops the envelope rows set by [`Mpc::solve`] that no plan can meet: those the hardest
    /// braking (all thrust away from the edge, as fast as the slew allows) still leaves outside.
    /// With a step response that never falls, that plan is the shallowest (deepest) at every
    /// step at once, so it meets every row kept: the controller brakes as it must to be back
    /// inside as soon as it can be.
    fn relax_envelope(&mut self, max_depth: f64) {
        let (p, m) = (self.cfg.p, self.cfg.m);
        let (u_max, du_max) = (self.cfg.u_max, self.cfg.du_max);
        for target in [-u_max, u_max] {
            let mut u = self.u_prev;
            for du in self.extreme.iter_mut() {
                *du = (target - u).clamp(-du_max, du_max);
                u += *du;
            }
            for i in self.env_first..p {
                let reached = self.free[i] + dot(&self.su[i * m..(i + 1) * m], &self.extreme);
                let row = 2 * m + i - self.env_first;
                if target < 0.0 && reached + ENVELOPE_SLACK > max_depth - self.env_margin[i] {
                    self.qp.hi[row] = f64::INFINITY;
                } else if target > 0.0 && reached - ENVELOPE_SLACK < 0.0 {
                    self.qp.lo[row] = f64::NEG_INFINITY;
                }
            }
        }
    }

    /// The unconstrained optimum of eq. 7, `(Su'Su + alpha^2 I)^-1 Su' Ep`, for the same inputs as
    /// [`Mpc::step`] (using the stored x(k-1)); allocates, meant for tests and analysis.
    pub fn closed_form_du(
        &self,
        x: [f64; 2],
        reference: &[f64],
        alpha: f64,
    ) -> Result<DVector<f64>, MpcError> {
        self.check_inputs(x, reference, alpha)?;
        let dx = self.dx_of(x);
        let su = self.su();
        let sx = self.sx();
        let ep = DVector::from_column_slice(reference)
            - sx * DVector::from_column_slice(&dx)
            - self.ic() * x[0];
        let h = su.transpose() * &su + DMatrix::identity(self.cfg.m, self.cfg.m) * (alpha * alpha);
        let rhs = su.transpose() * ep;
        h.lu()
            .solve(&rhs)
            .ok_or(MpcError::Qp(QpError::NotPositiveDefinite { index: 0 }))
    }

    /// Kmpc: the first row of `(Su'Su + alpha^2 I)^-1 Su'` (length p), the unconstrained gain of
    /// eq. 12 (allocates).
    pub fn kmpc(&self, alpha: f64) -> Result<DVector<f64>, MpcError> {
        if !alpha.is_finite() {
            return Err(MpcError::NonFinite("alpha"));
        }
        let su = self.su();
        let h = su.transpose() * &su + DMatrix::identity(self.cfg.m, self.cfg.m) * (alpha * alpha);
        let full = h
            .lu()
            .solve(&su.transpose())
            .ok_or(MpcError::Qp(QpError::NotPositiveDefinite { index: 0 }))?;
        Ok(full.row(0).transpose())
    }
}

/// `out -= Su' r` for row-major `Su` (p x m), in blocks of 8 columns whose accumulators stay in
/// registers (a column-by-column dot product is one long serial dependency chain).
fn sub_su_t_r(su: &[f64], m: usize, r: &[f64], out: &mut [f64]) {
    let mut jb = 0;
    while jb < m {
        let w = (m - jb).min(8);
        let mut acc = [0.0f64; 8];
        if w == 8 {
            for (i, ri) in r.iter().enumerate() {
                let start = i * m + jb;
                if let Ok(row) = <&[f64; 8]>::try_from(&su[start..start + 8]) {
                    for k in 0..8 {
                        acc[k] += row[k] * ri;
                    }
                }
            }
        } else {
            for (i, ri) in r.iter().enumerate() {
                let start = i * m + jb;
                for (a, s) in acc.iter_mut().zip(&su[start..start + w]) {
                    *a += s * ri;
                }
            }
        }
        for (o, a) in out[jb..jb + w].iter_mut().zip(&acc) {
            *o -= a;
        }
        jb += 8;
    }
}

#[cfg(test)]
mod tests {
    use super::super::model::HeaveModel;
    use super::*;

    fn paper_mpc(cfg: MpcConfig) -> Mpc {
        let dm = HeaveModel::uvic1().discretize(0.166667, 0.0).unwrap();
        Mpc::new(&dm, cfg).unwrap()
    }

    #[test]
    fn prediction_matches_simulated_increment_model() {
        let mpc = paper_mpc(MpcConfig {
            p: 12,
            m: 4,
            ..MpcConfig::default()
        });
        let dm = *mpc.model().unwrap();
        let dx0 = nalgebra::Vector2::new(0.01, -0.02);
        let y0 = 1.3;
        let du = [3.0, -1.0, 0.5, 2.0];
        let mut dx = dx0;
        let mut y = y0;
        let pred = mpc.sx() * DVector::from_column_slice(dx0.as_slice())
            + mpc.ic() * y0
            + mpc.su() * DVector::from_column_slice(&du);
        for i in 0..12 {
            let dui = if i < 4 { du[i] } else { 0.0 };
            dx = dm.a * dx + dm.b * dui;
            y += (dm.c * dx)[0];
            assert!((pred[i] - y).abs() < 1e-12, "step {i}: {} vs {y}", pred[i]);
        }
    }

    #[test]
    fn long_control_horizon_at_alpha_zero_uses_the_floor_and_stays_bounded() {
        let cfg = MpcConfig {
            p: 200,
            m: 40,
            ..MpcConfig::default()
        };
        let mut mpc = paper_mpc(cfg);
        mpc.reset([1.0, 0.0], 0.0).unwrap();
        let r = vec![2.0; 200];
        let out = mpc.step([1.0, 0.0], &r, 0.0).unwrap();
        assert_eq!(out.status, SolveStatus::Optimal);
        assert!(
            mpc.regularisation() > 0.0,
            "floor should be active for m = 40"
        );
        assert!(out.u.abs() <= cfg.u_max + 1e-9 && out.u > 0.0);
        // With alpha = 1 the floor is not needed.
        let out = mpc.step([1.0, 0.0], &r, 1.0).unwrap();
        assert_eq!(out.status, SolveStatus::Optimal);
        assert_eq!(mpc.regularisation(), 0.0);
    }

    #[test]
    fn bad_config_and_inputs_are_refused() {
        let dm = HeaveModel::uvic1().discretize(0.166667, 0.0).unwrap();
        for cfg in [
            MpcConfig {
                m: 0,
                ..MpcConfig::default()
            },
            MpcConfig {
                m: 90,
                ..MpcConfig::default()
            },
            MpcConfig {
                u_max: f64::NAN,
                ..MpcConfig::default()
            },
            MpcConfig {
                max_depth: Some(-1.0),
                ..MpcConfig::default()
            },
        ] {
            assert!(matches!(
                Mpc::new(&dm, cfg),
                Err(MpcError::InvalidConfig(_))
            ));
        }
        let mut mpc = Mpc::new(&dm, MpcConfig::default()).unwrap();
        let r = vec![1.0; 80];
        assert_eq!(
            mpc.step([f64::NAN, 0.0], &r, 1.0),
            Err(MpcError::NonFinite("x"))
        );
        assert_eq!(
            mpc.step([0.0, 0.0], &r[..79], 1.0),
            Err(MpcError::ReferenceLength {
                expected: 80,
                got: 79
            })
        );
        assert_eq!(
            mpc.step([0.0, 0.0], &r, -0.1),
            Err(MpcError::NegativeAlpha(-0.1))
        );
    }
}

//! A small dense convex QP solver for the MPC: Goldfarb-Idnani dual active set.
//!
//! Problem ([`DenseQp`]), with `n` variables and `rows` two-sided constraint rows:
//!
//! ```text
//! minimise   1/2 x' H x + g' x
//! subject to lo_i <= a_i' x <= hi_i        (lo_i may be -inf, hi_i may be +inf)
//! ```
//!
//! `H` must be symmetric positive definite. Each row side is a one-sided constraint `n' x >= b`
//! (`n = a_i, b = lo_i` or `n = -a_i, b = -hi_i`).
//!
//! # Method
//!
//! Goldfarb & Idnani (1983), in the form of quadprog / eiquadprog: `H = L L'` (Cholesky), the
//! iteration starts at the unconstrained minimum `-H^-1 g`, which is dual feasible, and keeps
//! `J = L^-T Q` and an upper-triangular `R` with `Q' L^-1 N = [R; 0]` for the active normals `N`.
//! Each iteration takes the most violated constraint and moves primal and dual variables along
//! `z = J2 J2' n` and `r = R^-1 J1' n`, dropping constraints whose multiplier reaches zero (partial
//! step) or adding the new one (full step, Givens rotations on `J` and `R`). Every iterate is dual
//! feasible, so the first primal-feasible one is optimal; a constraint whose normal cannot be
//! separated from the active ones while no dual step is possible proves infeasibility.
//!
//! # Warm start
//!
//! The active set of the previous solve is kept. With warm start, those constraints are put in the
//! working set first (as equalities), the equality-constrained minimiser is computed directly from
//! `J` and `R` (`x = x_unc + J1 R^-T c`, `u = R^-1 R^-T c`, `c = b - N' x_unc`), and constraints with
//! negative multipliers are dropped until the point is dual feasible; the ordinary iteration then
//! continues from there. In receding-horizon use the active set rarely changes between steps, so
//! a solve is typically one factorisation, a few rank-one updates and one pass over the rows.
//!
//! # Conditioning
//!
//! [`QpSolver::factorize`] is a Cholesky with a pivot guard: a pivot below
//! `PIVOT_REL * max(diag H)` (1e-13) is refused with [`QpError::NotPositiveDefinite`] rather than
//! producing a meaningless factor; the caller decides how to regularise. A caller that knows a
//! better factor can hand it over with [`QpSolver::set_inverse_factor`] (the MPC passes
//! `V diag(lambda + alpha^2)^-1/2` from an SVD, see `mpc`). Feasibility is judged with the
//! tolerance `feas_tol * (1 + |bound|)`. The iteration never forms `H^-1`; it works with the
//! orthogonal-times-triangular factor `J`, the numerically stable choice for a Hessian with
//! condition number ~1e10. Linear dependence of a new constraint on the active ones is judged
//! relative to its norm in the `J` basis (1e-12).
//!
//! # Status
//!
//! [`QpStatus::Optimal`]: KKT point within tolerances. [`QpStatus::MaxIterations`]: the
//! iteration bound was hit; the returned `x` is the last (dual-feasible, possibly primal-infeasible)
//! iterate. [`QpStatus::Infeasible`]: no point satisfies the constraints (or `lo > hi` on a row);
//! `x` is meaningless. No allocation happens in [`QpSolver::factorize`] or [`QpSolver::solve`].

/// Relative pivot guard of the Cholesky factorisation.
pub const PIVOT_REL: f64 = 1e-13;

/// Problem data of a dense QP with a fixed capacity of constraint rows.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseQp {
    n: usize,
    max_rows: usize,
    rows: usize,
    /// Rows from this one on have unit Euclidean norm (see [`DenseQp::set_unit_rows_from`]).
    unit_from: usize,
    /// Hessian, `n x n`, row-major, symmetric.
    pub h: Vec<f64>,
    /// Linear term, length `n`.
    pub g: Vec<f64>,
    /// Constraint rows, `max_rows x n`, row-major; only the first `rows` are used.
    pub a: Vec<f64>,
    /// Lower bounds, length `max_rows` (`-inf` for none).
    pub lo: Vec<f64>,
    /// Upper bounds, length `max_rows` (`+inf` for none).
    pub hi: Vec<f64>,
}

impl DenseQp {
    /// An all-zero problem with `n` variables and room for `max_rows` rows (none in use).
    pub fn new(n: usize, max_rows: usize) -> Self {
        Self {
            n,
            max_rows,
            rows: 0,
            unit_from: max_rows,
            h: vec![0.0; n * n],
            g: vec![0.0; n],
            a: vec![0.0; max_rows * n],
            lo: vec![f64::NEG_INFINITY; max_rows],
            hi: vec![f64::INFINITY; max_rows],
        }
    }

    /// Number of variables.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Number of rows in use.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Capacity of constraint rows.
    pub fn max_rows(&self) -> usize {
        self.max_rows
    }

    /// Sets the number of rows in use (clamped to the capacity).
    pub fn set_rows(&mut self, rows: usize) {
        self.rows = rows.min(self.max_rows);
    }

    /// Declares that rows `start..` have unit Euclidean norm. Then `|a_i' x| <= ||x||` bounds
    /// their slacks, and the solver evaluates them only when one of them could be the most
    /// violated row: the MPC's depth-envelope rows (195 of 235 at the defaults, rarely active)
    /// were almost half the solve.
    pub fn set_unit_rows_from(&mut self, start: usize) {
        self.unit_from = start;
    }

    /// Row `i` of the constraint matrix.
    pub fn row(&self, i: usize) -> &[f64] {
        &self.a[i * self.n..(i + 1) * self.n]
    }

    /// Mutable row `i` of the constraint matrix.
    pub fn row_mut(&mut self, i: usize) -> &mut [f64] {
        &mut self.a[i * self.n..(i + 1) * self.n]
    }

    /// `1/2 x' H x + g' x`.
    pub fn objective(&self, x: &[f64]) -> f64 {
        let n = self.n;
        let mut v = 0.0;
        for i in 0..n {
            v += self.g[i] * x[i] + 0.5 * x[i] * dot(&self.h[i * n..(i + 1) * n], x);
        }
        v
    }

    /// Whether every entry of the rows in use is finite.
    pub fn rows_finite(&self) -> bool {
        self.a[..self.rows * self.n].iter().all(|v| v.is_finite())
    }

    /// Largest constraint violation of `x` (0 when feasible).
    pub fn max_violation(&self, x: &[f64]) -> f64 {
        (0..self.rows)
            .map(|i| {
                let v = dot(self.row(i), x);
                (self.lo[i] - v).max(v - self.hi[i]).max(0.0)
            })
            .fold(0.0, f64::max)
    }
}

/// Outcome of a solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpStatus {
    /// The KKT conditions hold within tolerance.
    Optimal,
    /// The iteration bound was reached; `x` is the last dual-feasible iterate.
    MaxIterations,
    /// The constraints have no common point.
    Infeasible,
}

/// Status and counters of a solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QpInfo {
    /// How the solve ended.
    pub status: QpStatus,
    /// Dual active-set iterations (each adds or drops one constraint).
    pub iterations: u32,
    /// Number of active constraints at the end.
    pub active: usize,
}

/// Why a solve could not even start.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum QpError {
    /// Sizes of the problem and the solver do not match.
    #[error("QP dimensions do not match the solver workspace")]
    DimensionMismatch,
    /// The Hessian is not (numerically) positive definite: pivot `index` failed the guard.
    #[error("QP Hessian is not positive definite (pivot {index})")]
    NotPositiveDefinite {
        /// Index of the failing pivot.
        index: usize,
    },
    /// NaN or infinity in the Hessian, the gradient or a constraint row, or NaN in a bound.
    #[error("QP data contains NaN or infinity")]
    NonFinite,
    /// [`QpSolver::solve`] called before a successful [`QpSolver::factorize`].
    #[error("QP Hessian has not been factorised")]
    NotFactorized,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct Act {
    row: usize,
    upper: bool,
}

const INACTIVE: u8 = 0;
const ACTIVE: u8 = 1;
const EXCLUDED: u8 = 2;

/// Workspace of the dual active-set solver, built once for `n` variables and `max_rows` rows.
#[derive(Debug, Clone)]
pub struct QpSolver {
    n: usize,
    max_rows: usize,
    /// Iteration bound per solve.
    pub max_iter: u32,
    /// Feasibility tolerance (scaled by `1 + |bound|`).
    pub feas_tol: f64,
    factored: bool,
    /// `J0` with `J0 J0' = H^-1`, column-major: `L^-T` after [`QpSolver::factorize`] (stored as
    /// `L^-1` row-major, the same numbers), or whatever [`QpSolver::set_inverse_factor`] was given.
    j0: Vec<f64>,
    /// Working `J`, column-major (column `j` at `j*n..`).
    j: Vec<f64>,
    /// `R`, column `k` at `k*n..`, upper triangular.
    r: Vec<f64>,
    x_unc: Vec<f64>,
    x: Vec<f64>,
    d: Vec<f64>,
    z: Vec<f64>,
    rv: Vec<f64>,
    np: Vec<f64>,
    u: Vec<f64>,
    act: Vec<Act>,
    q: usize,
    state: Vec<u8>,
    warm: Vec<Act>,
    warm_len: usize,
    /// First unit-norm row of the current solve and the smallest distance of their bounds from 0.
    unit_from: usize,
    unit_margin: f64,
}

/// Dot product with four independent accumulators (a plain `sum()` is one serial dependency
/// chain, which dominated the step time).
#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let mut ca = a.chunks_exact(4);
    let mut cb = b.chunks_exact(4);
    for (x, y) in (&mut ca).zip(&mut cb) {
        acc[0] += x[0] * y[0];
        acc[1] += x[1] * y[1];
        acc[2] += x[2] * y[2];
        acc[3] += x[3] * y[3];
    }
    let mut tail = 0.0;
    for (x, y) in ca.remainder().iter().zip(cb.remainder()) {
        tail += x * y;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// The iteration bound a new workspace starts with: four passes over every variable and row.
fn default_iteration_limit(n: usize, max_rows: usize) -> u32 {
    (4 * (n + max_rows)).max(50) as u32
}

impl QpSolver {
    /// The iteration bound this workspace was built with (MPC_QP_ITER 0 keeps it).
    pub fn default_iteration_limit(&self) -> u32 {
        default_iteration_limit(self.n, self.max_rows)
    }

    /// A workspace for problems with `n` variables and up to `max_rows` rows.
    pub fn new(n: usize, max_rows: usize) -> Self {
        Self {
            n,
            max_rows,
            max_iter: default_iteration_limit(n, max_rows),
            feas_tol: 1e-10,
            factored: false,
            j0: vec![0.0; n * n],
            j: vec![0.0; n * n],
            r: vec![0.0; n * n],
            x_unc: vec![0.0; n],
            x: vec![0.0; n],
            d: vec![0.0; n],
            z: vec![0.0; n],
            rv: vec![0.0; n],
            np: vec![0.0; n],
            u: vec![0.0; n + 1],
            act: vec![Act::default(); n + 1],
            q: 0,
            state: vec![INACTIVE; max_rows],
            warm: vec![Act::default(); n + 1],
            warm_len: 0,
            unit_from: max_rows,
            unit_margin: f64::NEG_INFINITY,
        }
    }

    /// Number of variables.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Factorises the Hessian (row-major `n x n`, symmetric) for the following solves.
    pub fn factorize(&mut self, h: &[f64]) -> Result<(), QpError> {
        let n = self.n;
        self.factored = false;
        if h.len() != n * n {
            return Err(QpError::DimensionMismatch);
        }
        if h.iter().any(|v| !v.is_finite()) {
            return Err(QpError::NonFinite);
        }
        let max_diag = (0..n).map(|i| h[i * n + i]).fold(0.0, f64::max);
        // Cholesky L (lower, row-major), built in self.j as scratch.
        let l = &mut self.j;
        for i in 0..n {
            for k in 0..=i {
                let mut s = h[i * n + k];
                for p in 0..k {
                    s -= l[i * n + p] * l[k * n + p];
                }
                if i == k {
                    if s.is_nan() || s <= PIVOT_REL * max_diag || s <= 0.0 {
                        return Err(QpError::NotPositiveDefinite { index: i });
                    }
                    l[i * n + i] = s.sqrt();
                } else {
                    l[i * n + k] = s / l[k * n + k];
                }
            }
            for k in i + 1..n {
                l[i * n + k] = 0.0;
            }
        }
        // L^-1 by forward substitution, column by column.
        let linv = &mut self.j0;
        linv.fill(0.0);
        for c in 0..n {
            for i in c..n {
                let mut s = if i == c { 1.0 } else { 0.0 };
                for k in c..i {
                    s -= l[i * n + k] * linv[k * n + c];
                }
                linv[i * n + c] = s / l[i * n + i];
            }
        }
        self.factored = true;
        Ok(())
    }

    /// Sets the inverse factor directly instead of factorising: `j0` is `n x n` column-major with
    /// `J0' H J0 = I` (e.g. `V diag(lambda)^-1/2` from an eigendecomposition `H = V diag(lambda) V'`).
    /// This lets a caller whose Hessian changes only by a multiple of the identity skip the
    /// factorisation (see `mpc`).
    pub fn set_inverse_factor(&mut self, j0: &[f64]) -> Result<(), QpError> {
        self.factored = false;
        if j0.len() != self.n * self.n {
            return Err(QpError::DimensionMismatch);
        }
        if j0.iter().any(|v| !v.is_finite()) {
            return Err(QpError::NonFinite);
        }
        self.j0.copy_from_slice(j0);
        self.factored = true;
        Ok(())
    }

    /// Drops the remembered active set (the next warm solve starts cold).
    pub fn clear_warm_start(&mut self) {
        self.warm_len = 0;
    }

    /// The solution (or last iterate) of the most recent solve.
    pub fn x(&self) -> &[f64] {
        &self.x
    }

    /// Signed multiplier per row, so that `H x + g = sum_i lambda_i a_i` with `lambda_i >= 0` for an
    /// active lower bound, `<= 0` for an active upper bound and 0 for inactive rows.
    pub fn row_multipliers(&self, out: &mut [f64]) {
        out.fill(0.0);
        for k in 0..self.q {
            let a = self.act[k];
            if a.row < out.len() {
                out[a.row] = if a.upper { -self.u[k] } else { self.u[k] };
            }
        }
    }

    /// Number of constraints in the active set.
    pub fn active_len(&self) -> usize {
        self.q
    }

    /// Solves `qp` with the last factorised Hessian (which must be `qp.h`). With `warm`, the
    /// active set of the previous solve is tried first.
    ///
    /// `g` and the bounds are validated on every solve; the constraint rows are not (they are fixed
    /// in receding-horizon use): check them once with [`DenseQp::rows_finite`]. Non-finite rows give
    /// a meaningless result, never a panic.
    pub fn solve(&mut self, qp: &DenseQp, warm: bool) -> Result<QpInfo, QpError> {
        let n = self.n;
        if qp.n != n || qp.max_rows > self.max_rows || qp.rows > self.max_rows {
            return Err(QpError::DimensionMismatch);
        }
        if !self.factored {
            return Err(QpError::NotFactorized);
        }
        if qp.g.iter().any(|v| !v.is_finite()) {
            return Err(QpError::NonFinite);
        }
        let rows = qp.rows;
        if qp.lo[..rows]
            .iter()
            .chain(&qp.hi[..rows])
            .any(|v| v.is_nan())
        {
            return Err(QpError::NonFinite);
        }
        self.q = 0;
        self.state[..rows].fill(INACTIVE);
        let contradictory = (0..rows).any(|i| {
            qp.lo[i] > qp.hi[i] || qp.lo[i] == f64::INFINITY || qp.hi[i] == f64::NEG_INFINITY
        });
        if contradictory {
            self.warm_len = 0;
            return Ok(QpInfo {
                status: QpStatus::Infeasible,
                iterations: 0,
                active: 0,
            });
        }

        self.unit_from = qp.unit_from.min(rows);
        self.unit_margin = qp.lo[self.unit_from..rows]
            .iter()
            .zip(&qp.hi[self.unit_from..rows])
            .fold(f64::INFINITY, |m, (lo, hi)| m.min(-lo).min(*hi));

        // Unconstrained minimum x = -J0 J0' g; J = J0.
        self.x_unc.fill(0.0);
        for i in 0..n {
            let col = &self.j0[i * n..(i + 1) * n];
            let w = dot(col, &qp.g);
            for (xk, c) in self.x_unc.iter_mut().zip(col) {
                *xk -= c * w;
            }
        }
        self.x.copy_from_slice(&self.x_unc);
        self.j.copy_from_slice(&self.j0);

        if warm && self.warm_len > 0 {
            self.apply_warm_start(qp);
        }
        let info = self.iterate(qp);
        self.warm_len = self.q;
        self.warm[..self.q].copy_from_slice(&self.act[..self.q]);
        Ok(info)
    }

    fn load_normal(&mut self, qp: &DenseQp, a: Act) -> f64 {
        let row = qp.row(a.row);
        if a.upper {
            for (o, v) in self.np.iter_mut().zip(row) {
                *o = -v;
            }
            -qp.hi[a.row]
        } else {
            self.np.copy_from_slice(row);
            qp.lo[a.row]
        }
    }

    /// d = J' np.
    fn compute_d(&mut self) {
        let n = self.n;
        for jc in 0..n {
            self.d[jc] = dot(&self.j[jc * n..(jc + 1) * n], &self.np);
        }
    }

    /// z = J2 d2 (primal direction).
    fn compute_z(&mut self) {
        let n = self.n;
        self.z.fill(0.0);
        for jc in self.q..n {
            let dj = self.d[jc];
            let col = &self.j[jc * n..(jc + 1) * n];
            for (zk, c) in self.z.iter_mut().zip(col) {
                *zk += c * dj;
            }
        }
    }

    /// rv = R^-1 d1 (negative dual direction).
    fn compute_r(&mut self) {
        let n = self.n;
        for i in (0..self.q).rev() {
            let mut s = self.d[i];
            for k in i + 1..self.q {
                s -= self.r[k * n + i] * self.rv[k];
            }
            self.rv[i] = s / self.r[i * n + i];
        }
    }

    /// Rotates `d = J' n` so that `d[q+1..] = 0`, applying the same rotations to J, and writes
    /// `d[..=q]` as column q of R. Returns false (R untouched) if the new normal is numerically
    /// dependent on the active ones (`|d[q]|` below 1e-12 of `|d|`); J stays valid either way.
    fn add_constraint(&mut self) -> bool {
        let n = self.n;
        let q = self.q;
        let dnorm2: f64 = self.d.iter().map(|v| v * v).sum();
        for jc in (q + 1..n).rev() {
            let cc = self.d[jc - 1];
            let ss = self.d[jc];
            let h = cc.hypot(ss);
            if h == 0.0 {
                continue;
            }
            self.d[jc] = 0.0;
            let (mut c, mut s) = (cc / h, ss / h);
            if c < 0.0 {
                c = -c;
                s = -s;
                self.d[jc - 1] = -h;
            } else {
                self.d[jc - 1] = h;
            }
            let (left, right) = self.j.split_at_mut(jc * n);
            let col0 = &mut left[(jc - 1) * n..];
            let col1 = &mut right[..n];
            for (a, b) in col0.iter_mut().zip(col1.iter_mut()) {
                let t1 = *a;
                let t2 = *b;
                *a = c * t1 + s * t2;
                *b = s * t1 - c * t2;
            }
        }
        if q >= n {
            return false;
        }
        let dq = self.d[q];
        if dq * dq <= 1e-24 * dnorm2 || dq == 0.0 {
            return false;
        }
        self.r[q * n..q * n + q + 1].copy_from_slice(&self.d[..q + 1]);
        true
    }

    /// Removes active constraint at position `k`; the pending entry at `q` (if any) shifts down.
    fn delete_constraint(&mut self, k: usize) {
        let n = self.n;
        let q = self.q;
        for i in k..q - 1 {
            self.act[i] = self.act[i + 1];
            self.u[i] = self.u[i + 1];
            self.r.copy_within((i + 1) * n..(i + 2) * n, i * n);
        }
        self.act[q - 1] = self.act[q];
        self.u[q - 1] = self.u[q];
        self.u[q] = 0.0;
        self.r[(q - 1) * n..q * n].fill(0.0);
        self.q = q - 1;
        let q = self.q;
        for jc in k..q {
            let cc = self.r[jc * n + jc];
            let ss = self.r[jc * n + jc + 1];
            let h = cc.hypot(ss);
            if h == 0.0 {
                continue;
            }
            let (mut c, mut s) = (cc / h, ss / h);
            self.r[jc * n + jc + 1] = 0.0;
            if c < 0.0 {
                self.r[jc * n + jc] = -h;
                c = -c;
                s = -s;
            } else {
                self.r[jc * n + jc] = h;
            }
            for col in jc + 1..q {
                let t1 = self.r[col * n + jc];
                let t2 = self.r[col * n + jc + 1];
                self.r[col * n + jc] = c * t1 + s * t2;
                self.r[col * n + jc + 1] = s * t1 - c * t2;
            }
            let (left, right) = self.j.split_at_mut((jc + 1) * n);
            let col0 = &mut left[jc * n..];
            let col1 = &mut right[..n];
            for (a, b) in col0.iter_mut().zip(col1.iter_mut()) {
                let t1 = *a;
                let t2 = *b;
                *a = c * t1 + s * t2;
                *b = s * t1 - c * t2;
            }
        }
    }

    /// Puts the remembered active set in the working set and moves to its dual-feasible minimiser.
    fn apply_warm_start(&mut self, qp: &DenseQp) {
        for w in 0..self.warm_len {
            let a = self.warm[w];
            if a.row >= qp.rows || self.state[a.row] != INACTIVE || self.q >= self.n {
                continue;
            }
            let bound = if a.upper { qp.hi[a.row] } else { qp.lo[a.row] };
            if !bound.is_finite() {
                continue;
            }
            self.load_normal(qp, a);
            self.compute_d();
            if self.add_constraint() {
                self.act[self.q] = a;
                self.state[a.row] = ACTIVE;
                self.q += 1;
            }
        }
        let n = self.n;
        // Solve for x and u; drop the most negative multiplier until all are >= 0.
        while self.q > 0 {
            let q = self.q;
            // c = b - N' x_unc, w = R^-T c (forward), u = R^-1 w (backward).
            for i in 0..q {
                let a = self.act[i];
                let b = self.load_normal(qp, a);
                let c = b - dot(&self.np, &self.x_unc);
                let mut s = c;
                for k in 0..i {
                    s -= self.r[i * n + k] * self.d[k];
                }
                self.d[i] = s / self.r[i * n + i];
            }
            for i in (0..q).rev() {
                let mut s = self.d[i];
                for k in i + 1..q {
                    s -= self.r[k * n + i] * self.u[k];
                }
                self.u[i] = s / self.r[i * n + i];
            }
            let mut worst = 0.0;
            let mut worst_k = usize::MAX;
            for k in 0..q {
                if self.u[k] < worst {
                    worst = self.u[k];
                    worst_k = k;
                }
            }
            if worst_k == usize::MAX {
                // x = x_unc + J1 w
                self.x.copy_from_slice(&self.x_unc);
                for jc in 0..q {
                    let w = self.d[jc];
                    let col = &self.j[jc * n..(jc + 1) * n];
                    for (xk, c) in self.x.iter_mut().zip(col) {
                        *xk += c * w;
                    }
                }
                return;
            }
            self.state[self.act[worst_k].row] = INACTIVE;
            // No pending constraint here: give delete_constraint a harmless slot at q.
            self.act[q] = Act::default();
            self.u[q] = 0.0;
            self.delete_constraint(worst_k);
        }
        self.x.copy_from_slice(&self.x_unc);
    }

    /// The most violated inactive row side among `range`, if its slack is below `best`.
    fn most_violated(
        &self,
        qp: &DenseQp,
        range: std::ops::Range<usize>,
        mut best: f64,
        mut pick: Option<Act>,
    ) -> (f64, Option<Act>) {
        for i in range {
            if self.state[i] != INACTIVE {
                continue;
            }
            let v = dot(qp.row(i), &self.x);
            let lo = qp.lo[i];
            let hi = qp.hi[i];
            let s_lo = v - lo;
            if s_lo < -self.feas_tol * (1.0 + lo.abs()) && s_lo < best {
                best = s_lo;
                pick = Some(Act {
                    row: i,
                    upper: false,
                });
            }
            let s_hi = hi - v;
            if s_hi < -self.feas_tol * (1.0 + hi.abs()) && s_hi < best {
                best = s_hi;
                pick = Some(Act {
                    row: i,
                    upper: true,
                });
            }
        }
        (best, pick)
    }

    fn iterate(&mut self, qp: &DenseQp) -> QpInfo {
        let n = self.n;
        let rows = qp.rows;
        let mut iterations: u32 = 0;
        loop {
            // Step 1: the most violated constraint side.
            // The unit-norm rows come last and are scanned only if one of them could be picked:
            // each of their slacks is at least `unit_margin - ||x||` (`|a_i' x| <= ||x||`), so
            // when that is not below the best slack so far none of them is (the factors cover
            // rounding). The pick is the same as with every row scanned.
            let (mut best, mut pick) = self.most_violated(qp, 0..self.unit_from, 0.0, None);
            if self.unit_from < rows {
                let bound =
                    self.unit_margin * (1.0 - 1e-12) - dot(&self.x, &self.x).sqrt() * (1.0 + 1e-9);
                if bound < best {
                    (best, pick) = self.most_violated(qp, self.unit_from..rows, best, pick);
                }
            }
            let Some(p) = pick else {
                return QpInfo {
                    status: QpStatus::Optimal,
                    iterations,
                    active: self.q,
                };
            };
            let mut slack = best;
            self.u[self.q] = 0.0;
            self.act[self.q] = p;
            // Step 2: move until p is satisfied (full step) or the dual step drops constraints.
            loop {
                iterations += 1;
                if iterations > self.max_iter {
                    return QpInfo {
                        status: QpStatus::MaxIterations,
                        iterations,
                        active: self.q,
                    };
                }
                self.load_normal(qp, p);
                self.compute_d();
                self.compute_z();
                self.compute_r();
                let q = self.q;
                let mut t1 = f64::INFINITY;
                let mut drop_k = usize::MAX;
                for k in 0..q {
                    if self.rv[k] > 0.0 {
                        let t = self.u[k] / self.rv[k];
                        if t < t1 {
                            t1 = t;
                            drop_k = k;
                        }
                    }
                }
                let dnorm2: f64 = self.d.iter().map(|v| v * v).sum();
                let d2norm2: f64 = self.d[q..].iter().map(|v| v * v).sum();
                let zn = dot(&self.z, &self.np);
                let t2 = if d2norm2 > 1e-24 * dnorm2 && zn > 0.0 {
                    -slack / zn
                } else {
                    f64::INFINITY
                };
                let t = t1.min(t2);
                if t == f64::INFINITY {
                    return QpInfo {
                        status: QpStatus::Infeasible,
                        iterations,
                        active: self.q,
                    };
                }
                if t2 == f64::INFINITY {
                    // Dual step only: drop the blocking constraint and retry the same p.
                    for k in 0..q {
                        self.u[k] -= t * self.rv[k];
                    }
                    self.u[q] += t;
                    self.state[self.act[drop_k].row] = INACTIVE;
                    self.delete_constraint(drop_k);
                    continue;
                }
                for k in 0..n {
                    self.x[k] += t * self.z[k];
                }
                for k in 0..q {
                    self.u[k] -= t * self.rv[k];
                }
                self.u[q] += t;
                if t == t2 {
                    if self.add_constraint() {
                        self.state[p.row] = ACTIVE;
                        self.q += 1;
                    } else {
                        // Numerically dependent: p is satisfied now; keep it out of the set.
                        self.state[p.row] = EXCLUDED;
                        self.u[q] = 0.0;
                    }
                    break;
                }
                self.state[self.act[drop_k].row] = INACTIVE;
                self.delete_constraint(drop_k);
                let b = self.load_normal(qp, p);
                slack = dot(&self.np, &self.x) - b;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn solve(qp: &DenseQp) -> (QpInfo, Vec<f64>) {
        let mut s = QpSolver::new(qp.n(), qp.max_rows());
        s.factorize(&qp.h).unwrap();
        let info = s.solve(qp, false).unwrap();
        (info, s.x().to_vec())
    }

    #[test]
    fn unconstrained_minimum() {
        let mut qp = DenseQp::new(2, 0);
        qp.h = vec![2.0, 0.5, 0.5, 1.0];
        qp.g = vec![-1.0, 1.0];
        let (info, x) = solve(&qp);
        assert_eq!(info.status, QpStatus::Optimal);
        // H x = -g
        assert!((2.0 * x[0] + 0.5 * x[1] - 1.0).abs() < 1e-12);
        assert!((0.5 * x[0] + x[1] + 1.0).abs() < 1e-12);
    }

    #[test]
    fn box_constrained_minimum() {
        // min (x0-3)^2 + (x1+3)^2, -1 <= x <= 1, and x0 + x1 >= 0.5
        let mut qp = DenseQp::new(2, 3);
        qp.h = vec![2.0, 0.0, 0.0, 2.0];
        qp.g = vec![-6.0, 6.0];
        qp.set_rows(3);
        qp.row_mut(0).copy_from_slice(&[1.0, 0.0]);
        qp.row_mut(1).copy_from_slice(&[0.0, 1.0]);
        qp.row_mut(2).copy_from_slice(&[1.0, 1.0]);
        qp.lo[..3].copy_from_slice(&[-1.0, -1.0, 0.5]);
        qp.hi[..3].copy_from_slice(&[1.0, 1.0, f64::INFINITY]);
        let (info, x) = solve(&qp);
        assert_eq!(info.status, QpStatus::Optimal);
        assert!(
            (x[0] - 1.0).abs() < 1e-12 && (x[1] + 0.5).abs() < 1e-12,
            "{x:?}"
        );
    }

    #[test]
    fn infeasible_rows_are_reported() {
        let mut qp = DenseQp::new(1, 2);
        qp.h = vec![1.0];
        qp.set_rows(2);
        qp.row_mut(0)[0] = 1.0;
        qp.row_mut(1)[0] = 1.0;
        qp.lo[..2].copy_from_slice(&[1.0, f64::NEG_INFINITY]);
        qp.hi[..2].copy_from_slice(&[f64::INFINITY, 0.0]);
        let (info, _) = solve(&qp);
        assert_eq!(info.status, QpStatus::Infeasible);
        qp.lo[1] = 2.0; // lo > hi on one row
        let (info, _) = solve(&qp);
        assert_eq!(info.status, QpStatus::Infeasible);
    }

    #[test]
    fn indefinite_and_nan_are_refused() {
        let mut s = QpSolver::new(2, 0);
        assert_eq!(
            s.factorize(&[1.0, 2.0, 2.0, 1.0]),
            Err(QpError::NotPositiveDefinite { index: 1 })
        );
        assert_eq!(
            s.factorize(&[f64::NAN, 0.0, 0.0, 1.0]),
            Err(QpError::NonFinite)
        );
        let qp = DenseQp::new(2, 0);
        assert_eq!(s.solve(&qp, false), Err(QpError::NotFactorized));
    }
}

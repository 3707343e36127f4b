//! Least-squares identification of the heave model (paper eq. 16), pure:
//!
//! `m_z a + (f - f_q |v|) v = u + b`
//!
//! from a record of (t, depth, u): `u` the commanded net vertical force [N, + down] and `b` a
//! constant force (net buoyancy and any offset of the force scale; + down).
//!
//! Method (equation error with modulating functions): depth is resampled on a uniform grid and
//! every signal is convolved with one smooth kernel `g` of half-width `h` (`(1 - (s/h)^2)^4`,
//! zero with its first three derivatives at `+-h`). Integration by parts gives exactly
//! `z * g' = z' * g` and `z * g'' = z'' * g`, so the filtered speed and acceleration come from the
//! depth itself, without differentiating noise, and the linear part of the equation holds for
//! the filtered signals as it does for the raw ones (no smoothing bias). The quadratic term is
//! filtered as `(|v| v) * g` with `v = z * g'`. The fit is then a linear least-squares problem in
//! `(m_z, f, f_q, b)`.
//!
//! Actuator dynamics: the command reaches the water through thruster lag and the depth reading
//! comes late, so `u` is passed through a first-order lag `tau` and a dead time `delay` before the
//! fit. A grid search picks, per lag, the dead time with the best least-squares R^2; the lag is
//! then chosen by the R^2 of an instrumental-variable refit (instruments: the regressors of the
//! fitted model's own simulated, noise-free response, which removes the bias sensor noise puts
//! on f_q), refined on a half-step neighbourhood, and the final coefficients are IV estimates.
//! An optional piecewise-linear force b(t) (`drift_knots`) absorbs slow disturbances.

/// What to fit and how.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// Resampling step [s]; None = the median depth interval, clamped to 5..100 ms.
    pub dt: Option<f64>,
    /// Kernel half-width h [s].
    pub half_width: f64,
    /// Half-width of the (narrower) kernel that estimates the speed inside the quadratic term [s].
    pub speed_half_width: f64,
    /// Largest dead time tried [s] (0 = none).
    pub max_delay: f64,
    /// Largest first-order lag tried [s] (0 = none).
    pub max_tau: f64,
    /// Grid step of the lag search [s].
    pub tau_step: f64,
    /// Fit the quadratic damping f_q (else f_q = 0).
    pub quadratic: bool,
    /// Fit a constant force b (else b = 0).
    pub offset: bool,
    /// Knot spacing [s] of a slowly varying force b(t) (piecewise linear, for currents and
    /// other slow disturbances) fitted in the final pass instead of the constant; None = constant.
    pub drift_knots: Option<f64>,
    /// Choose the final (lag, dead time) by the simulated-depth error instead of R^2.
    pub select_by_output_error: bool,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            dt: None,
            half_width: 1.0,
            speed_half_width: 0.25,
            // Wide enough for real ESCs and sensor pipelines.
            max_delay: 0.5,
            max_tau: 1.0,
            tau_step: 0.025,
            quadratic: true,
            offset: true,
            drift_knots: None,
            select_by_output_error: false,
        }
    }
}

/// Uniformly sampled data ready for the fit.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// Time [s], uniform with step `dt`.
    pub t: Vec<f64>,
    /// Depth [m, + down].
    pub depth: Vec<f64>,
    /// Commanded force [N, + down] (held).
    pub u: Vec<f64>,
    /// Step [s].
    pub dt: f64,
}

/// The identified model.
#[derive(Debug, Clone, PartialEq)]
pub struct HeaveFit {
    /// Mass incl. added mass [force unit s^2/m].
    pub m_z: f64,
    /// Linear damping [force unit s/m].
    pub f: f64,
    /// Quadratic damping correction [force unit s^2/m^2]; damping is f - f_q|v|.
    pub f_q: f64,
    /// Constant force, + down [force unit].
    pub offset: f64,
    /// Dead time of the input found by the search [s].
    pub delay: f64,
    /// First-order input lag found by the search [s].
    pub tau: f64,
    /// R^2 of the (filtered) force equation.
    pub r2: f64,
    /// Samples in the regression.
    pub samples: usize,
    /// Resampling step [s].
    pub dt: f64,
    /// The slowly varying force b(t) per dataset sample when a drift was fitted (else empty;
    /// `offset` is then its mean).
    pub drift: Vec<f64>,
}

/// Why a fit failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// Not enough data.
    #[error("too few samples to fit ({0}; need at least {1})")]
    TooFewSamples(usize, usize),
    /// The regressors are degenerate (no excitation).
    #[error("the data do not excite the model (singular least-squares problem)")]
    Singular,
    /// A value is not finite or an option is out of range.
    #[error("invalid input: {0}")]
    Invalid(String),
}

/// Resamples a depth series (linear interpolation) and a force series (zero-order hold) onto a
/// uniform grid over their common span, limited to `[from, to]`.
pub fn resample(
    depth_t: &[f64],
    depth: &[f64],
    u_t: &[f64],
    u: &[f64],
    window: (f64, f64),
    dt: Option<f64>,
) -> Result<Dataset, FitError> {
    if depth_t.len() != depth.len() || u_t.len() != u.len() {
        return Err(FitError::Invalid("series lengths differ".into()));
    }
    let ok = |t: &[f64], v: &[f64]| {
        t.iter().chain(v).all(|x| x.is_finite()) && t.windows(2).all(|w| w[1] >= w[0])
    };
    if !ok(depth_t, depth) || !ok(u_t, u) {
        return Err(FitError::Invalid("non-finite or unsorted samples".into()));
    }
    if depth_t.len() < 10 || u_t.is_empty() {
        return Err(FitError::TooFewSamples(depth_t.len().min(u_t.len()), 10));
    }
    let dt = match dt {
        Some(dt) if dt.is_finite() && dt > 0.0 => dt,
        Some(dt) => return Err(FitError::Invalid(format!("dt {dt}"))),
        None => {
            let mut d: Vec<f64> = depth_t
                .windows(2)
                .map(|w| w[1] - w[0])
                .filter(|d| *d > 0.0)
                .collect();
            d.sort_by(f64::total_cmp);
            d.get(d.len() / 2)
                .copied()
                .unwrap_or(0.01)
                .clamp(0.005, 0.1)
        }
    };
    let start = depth_t[0].max(u_t[0]).max(window.0);
    let end = depth_t[depth_t.len() - 1].min(window.1);
    if end.is_nan() || start.is_nan() || end <= start {
        return Err(FitError::TooFewSamples(0, 10));
    }
    let n = ((end - start) / dt).floor() as usize + 1;
    let mut data = Dataset {
        t: Vec::with_capacity(n),
        depth: Vec::with_capacity(n),
        u: Vec::with_capacity(n),
        dt,
    };
    for i in 0..n {
        let t = start + i as f64 * dt;
        let z = crate::analysis::tlog::interpolate(depth_t, depth, t).unwrap_or(f64::NAN);
        let k = u_t.partition_point(|&x| x <= t + 1e-9);
        let uu = if k == 0 { u[0] } else { u[k - 1] };
        data.t.push(t);
        data.depth.push(z);
        data.u.push(uu);
    }
    Ok(data)
}

/// The kernel and its first two derivatives at offsets k*dt, k = -H..=H, times dt.
fn kernel(h: f64, dt: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let half = (h / dt).floor() as i64;
    let mut g = Vec::new();
    let mut g1 = Vec::new();
    let mut g2 = Vec::new();
    for k in -half..=half {
        let x = k as f64 * dt / h;
        let q = (1.0 - x * x).max(0.0);
        g.push(q.powi(4) * dt);
        g1.push(-8.0 * x * q.powi(3) / h * dt);
        g2.push((-8.0 * q.powi(3) + 48.0 * x * x * q.powi(2)) / (h * h) * dt);
    }
    let norm: f64 = g.iter().sum();
    for v in g.iter_mut().chain(g1.iter_mut()).chain(g2.iter_mut()) {
        *v /= norm;
    }
    (g, g1, g2)
}

/// `(y * w)[i] = sum_k w[k] y[i - (k - H)]` for the centred samples i in H..n-H; others NaN.
fn convolve(y: &[f64], w: &[f64]) -> Vec<f64> {
    let half = w.len() / 2;
    let n = y.len();
    let mut out = vec![f64::NAN; n];
    if n < w.len() {
        return out;
    }
    for (i, o) in out.iter_mut().enumerate().take(n - half).skip(half) {
        let mut s = 0.0;
        for (k, wk) in w.iter().enumerate() {
            // s = offset k - half; y(t - s)
            s += wk * y[i + half - k];
        }
        *o = s;
    }
    out
}

/// First-order lag (time constant `tau`, 0 = none) of a held input.
pub fn lag(u: &[f64], tau: f64, dt: f64) -> Vec<f64> {
    if tau <= 0.0 || u.is_empty() {
        return u.to_vec();
    }
    let a = 1.0 - (-dt / tau).exp();
    let mut y = u[0];
    u.iter()
        .map(|&x| {
            y += a * (x - y);
            y
        })
        .collect()
}

/// The held input sampled between steps: a held value acts over [t_i, t_i+1), so the point
/// value at t_i that a convolution needs is the mean of the two neighbouring holds.
fn midpoints(u: &[f64]) -> Vec<f64> {
    let mut prev = u.first().copied().unwrap_or(0.0);
    u.iter()
        .map(|&x| {
            let m = 0.5 * (x + prev);
            prev = x;
            m
        })
        .collect()
}

struct Filtered {
    a: Vec<f64>,
    v: Vec<f64>,
    q: Vec<f64>,
}

/// R^2 of a fit with residual sum of squares `ss_res` against `target` at `rows`.
fn r_squared(ss_res: f64, target: &[f64], rows: std::ops::Range<usize>) -> f64 {
    let n = rows.len() as f64;
    let mean = rows.clone().map(|i| target[i]).sum::<f64>() / n;
    let ss_tot: f64 = rows.map(|i| (target[i] - mean).powi(2)).sum();
    if ss_tot > 0.0 {
        1.0 - ss_res.max(0.0) / ss_tot
    } else {
        f64::NAN
    }
}

/// Least squares on fixed regressors at fixed rows, by one thin QR factorisation (nalgebra) that
/// every candidate target reuses: the (lag, dead time) search only changes the target.
struct LeastSquares {
    q: nalgebra::DMatrix<f64>,
    r: nalgebra::DMatrix<f64>,
    rows: std::ops::Range<usize>,
}

impl LeastSquares {
    fn new(cols: &[&[f64]], rows: std::ops::Range<usize>) -> Option<LeastSquares> {
        let a = nalgebra::DMatrix::from_fn(rows.len(), cols.len(), |i, j| cols[j][rows.start + i]);
        if a.iter().any(|x| !x.is_finite()) {
            return None;
        }
        let qr = a.qr();
        let r = qr.r();
        // Rank check on R's diagonal: no excitation of a column means no fit.
        let scale = r.diagonal().iter().fold(0.0f64, |m, d| m.max(d.abs()));
        if r.diagonal()
            .iter()
            .any(|d| d.abs() <= 1e-10 * scale.max(1e-300))
        {
            return None;
        }
        Some(LeastSquares { q: qr.q(), r, rows })
    }

    /// Coefficients and R^2 for `target` (indexed like the columns).
    fn solve(&self, target: &[f64]) -> Option<(Vec<f64>, f64)> {
        let y = nalgebra::DVector::from_fn(self.rows.len(), |i, _| target[self.rows.start + i]);
        let qty = self.q.tr_mul(&y);
        let x = self.r.solve_upper_triangular(&qty)?;
        let ss_res = y.norm_squared() - qty.norm_squared();
        let r2 = r_squared(ss_res, target, self.rows.clone());
        x.iter()
            .all(|v| v.is_finite())
            .then(|| (x.iter().copied().collect(), r2))
    }
}

/// Instrumental-variable estimate: solves the square system `Z' X x = Z' y` (instruments `inst`,
/// one per column of `cols`) by QR; R^2 of `y - X x`.
fn regress_iv(
    cols: &[&[f64]],
    inst: &[&[f64]],
    target: &[f64],
    rows: std::ops::Range<usize>,
) -> Option<(Vec<f64>, f64)> {
    let p = cols.len();
    let zx = nalgebra::DMatrix::from_fn(p, p, |r, c| {
        rows.clone().map(|i| inst[r][i] * cols[c][i]).sum::<f64>()
    });
    let zy = nalgebra::DVector::from_fn(p, |r, _| {
        rows.clone().map(|i| inst[r][i] * target[i]).sum::<f64>()
    });
    let x = zx.qr().solve(&zy)?;
    if x.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let ss_res: f64 = rows
        .clone()
        .map(|i| {
            let fit: f64 = (0..p).map(|c| x[c] * cols[c][i]).sum();
            (target[i] - fit).powi(2)
        })
        .sum();
    Some((x.iter().copied().collect(), r_squared(ss_res, target, rows)))
}

/// Fits the model to `data`.
pub fn fit(data: &Dataset, opts: &FitOptions) -> Result<HeaveFit, FitError> {
    let dt = data.dt;
    for (name, v) in [
        ("half_width", opts.half_width),
        ("speed_half_width", opts.speed_half_width),
        ("max_delay", opts.max_delay),
        ("max_tau", opts.max_tau),
        ("tau_step", opts.tau_step),
    ] {
        if !v.is_finite() || v < 0.0 {
            return Err(FitError::Invalid(format!("{name} {v}")));
        }
    }
    if opts.half_width < 2.0 * dt {
        return Err(FitError::Invalid(format!(
            "kernel half-width {} s is under two samples of {} s",
            opts.half_width, dt
        )));
    }
    if data.depth.iter().chain(&data.u).any(|x| !x.is_finite()) {
        return Err(FitError::Invalid("non-finite samples".into()));
    }
    let (g, g1, g2) = kernel(opts.half_width, dt);
    let half = g.len() / 2;
    let max_shift = (opts.max_delay / dt).round() as usize;
    let n = data.depth.len();
    let first = half + max_shift;
    let last = n.saturating_sub(half);
    let need = 8 * g.len();
    if last <= first || last - first < need {
        return Err(FitError::TooFewSamples(n, 2 * first + need));
    }
    let hv = opts.speed_half_width.clamp(2.0 * dt, opts.half_width);
    let (_, gv, _) = kernel(hv, dt);
    let half_v = gv.len() / 2;
    let v_est = convolve(&data.depth, &gv);
    let vv: Vec<f64> = v_est
        .iter()
        .enumerate()
        .map(|(i, &v)| {
            // Edge samples, which the valid window never reaches after filtering, get the nearest
            // valid speed so the second convolution stays finite.
            let v = if v.is_finite() {
                v
            } else {
                v_est[i.clamp(half_v, n - half_v - 1)]
            };
            -v.abs() * v
        })
        .collect();
    let filt = Filtered {
        a: convolve(&data.depth, &g2),
        v: convolve(&data.depth, &g1),
        q: convolve(&vv, &g),
    };
    let ones = vec![-1.0; n];
    let mut cols: Vec<&[f64]> = vec![&filt.a, &filt.v];
    if opts.quadratic {
        cols.push(&filt.q);
    }
    if opts.offset {
        cols.push(&ones);
    }
    // Rows where every filtered signal is valid, including the quadratic term's double support.
    let rows = (first + half).min(last)..last.saturating_sub(half).max(first);
    if rows.len() < need {
        return Err(FitError::TooFewSamples(n, 2 * (first + half) + need));
    }
    let taus: Vec<f64> = if opts.max_tau > 0.0 && opts.tau_step > 0.0 {
        let steps = (opts.max_tau / opts.tau_step).round() as usize;
        (0..=steps).map(|k| k as f64 * opts.tau_step).collect()
    } else {
        vec![0.0]
    };
    let ls = LeastSquares::new(&cols, rows.clone());
    // The regression target of a dead time: the filtered, lagged input `u_f` shifted by a
    // fractional number of samples, from its first row on; None when too few rows are left.
    let shifted = |delay: f64, u_f: &[f64]| -> Option<(usize, Vec<f64>)> {
        let s = delay / dt;
        let k = s.floor() as usize;
        let w = s - k as f64;
        let start = rows.start.max(k + 1 + half);
        if start >= rows.end || rows.end - start < need {
            return None;
        }
        let mut target = vec![0.0; n];
        for i in start..rows.end {
            target[i] = (1.0 - w) * u_f[i - k] + w * u_f[i - k - 1];
        }
        Some((start, target))
    };
    // One candidate (lag, dead time).
    let eval = |tau: f64, delay: f64, u_f: &[f64]| -> Option<(Vec<f64>, f64)> {
        let (start, target) = shifted(delay, u_f)?;
        // The rows leave room for the longest dead time, so they are the factorised ones.
        if start != rows.start {
            return None;
        }
        let _ = tau;
        ls.as_ref()?
            .solve(&target)
            .filter(|(x, r2)| x[0] > 0.0 && r2.is_finite())
    };
    let filtered_input = |tau: f64| convolve(&midpoints(&lag(&data.u, tau, dt)), &g);
    let mut best: Option<(f64, f64, Vec<f64>, f64)> = None;
    let consider =
        |tau: f64, delay: f64, u_f: &[f64], best: &mut Option<(f64, f64, Vec<f64>, f64)>| {
            if let Some((x, r2)) = eval(tau, delay, u_f) {
                if best.as_ref().is_none_or(|b| r2 > b.3) {
                    *best = Some((tau, delay, x, r2));
                }
            }
        };
    let mut per_tau = Vec::new();
    for &tau in &taus {
        let u_f = filtered_input(tau);
        let mut best_here = None;
        for shift in 0..=max_shift {
            consider(tau, shift as f64 * dt, &u_f, &mut best_here);
        }
        if let Some(b) = best_here {
            if best
                .as_ref()
                .is_none_or(|a: &(f64, f64, Vec<f64>, f64)| b.3 > a.3)
            {
                best = Some(b.clone());
            }
            per_tau.push(b);
        }
    }
    let (tau0, delay0, x, r2) = best.ok_or(FitError::Singular)?;
    let start_fit = HeaveFit {
        m_z: x[0],
        f: x[1],
        f_q: if opts.quadratic { x[2] } else { 0.0 },
        offset: if opts.offset { x[cols.len() - 1] } else { 0.0 },
        delay: delay0,
        tau: tau0,
        r2,
        samples: rows.len(),
        dt,
        drift: Vec::new(),
    };
    // Final passes at a chosen (lag, dead time): instrumental variables, the instruments being
    // the regressors of the model's own simulated (noise-free) response, so sensor noise does
    // not bias the fit (f_q is sensitive to it); plus the optional slowly varying force.
    let drift_cols: Vec<Vec<f64>> = match opts.drift_knots {
        Some(spacing) if opts.offset && spacing > 0.0 => {
            let t0 = data.t[0];
            let span = data.t[n - 1] - t0;
            let knots = (span / spacing).ceil().max(1.0) as usize;
            let step = span / knots as f64;
            (0..=knots)
                .map(|j| {
                    let tj = t0 + j as f64 * step;
                    let hat: Vec<f64> = data
                        .t
                        .iter()
                        .map(|&t| -(1.0 - (t - tj).abs() / step).max(0.0))
                        .collect();
                    convolve(&hat, &g)
                })
                .collect()
        }
        _ => Vec::new(),
    };
    let refine = |init: &HeaveFit, passes: usize| -> Option<HeaveFit> {
        let (tau, delay) = (init.tau, init.delay);
        let u_f = filtered_input(tau);
        let (start, target) = shifted(delay, &u_f)?;
        let mut result = init.clone();
        for _ in 0..passes {
            let (z_sim, v_sim) = simulate_states(&result, data);
            if z_sim.iter().any(|z| !z.is_finite()) {
                return None;
            }
            let vv: Vec<f64> = v_sim.iter().map(|v| -v.abs() * v).collect();
            let q_sim = convolve(&vv, &g);
            let a_sim = convolve(&z_sim, &g2);
            let v_sim_f = convolve(&z_sim, &g1);
            let mut cols2: Vec<&[f64]> = vec![&filt.a, &filt.v];
            let mut inst: Vec<&[f64]> = vec![&a_sim, &v_sim_f];
            if opts.quadratic {
                cols2.push(&q_sim);
                inst.push(&q_sim);
            }
            if drift_cols.is_empty() {
                if opts.offset {
                    cols2.push(&ones);
                    inst.push(&ones);
                }
            } else {
                cols2.extend(drift_cols.iter().map(|c| c.as_slice()));
                inst.extend(drift_cols.iter().map(|c| c.as_slice()));
            }
            let (x, r2) = regress_iv(&cols2, &inst, &target, start..rows.end)?;
            if !(x[0] > 0.0 && r2.is_finite()) {
                return None;
            }
            result.m_z = x[0];
            result.f = x[1];
            let mut next = 2;
            if opts.quadratic {
                result.f_q = x[2];
                next = 3;
            }
            if drift_cols.is_empty() {
                if opts.offset {
                    result.offset = x[next];
                }
            } else {
                let coef = &x[next..];
                result.drift = (0..n)
                    .map(|i| {
                        -drift_cols
                            .iter()
                            .zip(coef)
                            .map(|(c, b)| c[i.clamp(half, n - half - 1)] * b)
                            .sum::<f64>()
                    })
                    .collect();
                result.offset = result.drift.iter().sum::<f64>() / n as f64;
            }
            result.r2 = r2;
        }
        Some(result)
    };
    // Choose (lag, dead time) near the grid optimum by the output error of the refined model
    // (the simulated depth against the measured one): equation error alone is pulled by noise.
    let score = |fit: &HeaveFit| agreement(&data.depth, &simulate(fit, data)).1;
    // The lag: per grid lag, the best dead time refined once by instrumental variables; the lag
    // whose IV fit explains the data best wins (plain least squares is pulled by noise toward
    // lags that trade against the mass).
    // A lag and the body's own time constant m_z/f are nearly interchangeable in a linear model
    // (two first-order stages in series), so a wide lag range holds a mirror optimum: the
    // smallest lag whose residual is within twice the best one is taken, the body keeping the
    // dynamics that the data do not assign to the thruster (on the bundled simulator the
    // mirror of its 0.2 s lag fits with 0.6 times the residual of the truth).
    let (tau0, delay0, start_fit) = if per_tau.len() > 1 {
        let mut scored: Vec<(f64, HeaveFit)> = Vec::new();
        for (tau, delay, x, r2) in &per_tau {
            let init = HeaveFit {
                m_z: x[0],
                f: x[1],
                f_q: if opts.quadratic { x[2] } else { 0.0 },
                offset: if opts.offset { x[cols.len() - 1] } else { 0.0 },
                delay: *delay,
                tau: *tau,
                r2: *r2,
                ..start_fit.clone()
            };
            if let Some(fit) = refine(&init, 1) {
                if fit.r2.is_finite() {
                    scored.push((fit.r2, init));
                }
            }
        }
        let best = scored.iter().fold(f64::NEG_INFINITY, |m, p| m.max(p.0));
        let pick = scored
            .into_iter()
            .filter(|p| 1.0 - p.0 <= 2.0 * (1.0 - best) + 1e-12)
            .min_by(|a, b| a.1.tau.total_cmp(&b.1.tau));
        match pick {
            Some((_, init)) => (init.tau, init.delay, init),
            None => (tau0, delay0, start_fit),
        }
    } else {
        (tau0, delay0, start_fit)
    };
    let tau_step = if taus.len() > 1 { opts.tau_step } else { 0.0 };
    let mut chosen: Option<(f64, HeaveFit)> = None;
    for j in -2i32..=2 {
        let tau = tau0 + f64::from(j) * tau_step / 2.0;
        if tau < 0.0 || tau > opts.max_tau + 1e-9 || (tau_step == 0.0 && j != 0) {
            continue;
        }
        for q in -2i32..=2 {
            let delay = delay0 + f64::from(q) * dt / 2.0;
            if delay < 0.0 || delay > opts.max_delay + 1e-9 || (max_shift == 0 && q != 0) {
                continue;
            }
            let init = HeaveFit {
                tau,
                delay,
                ..start_fit.clone()
            };
            if let Some(fit) = refine(&init, 2) {
                let e = if opts.select_by_output_error {
                    score(&fit)
                } else {
                    -fit.r2
                };
                if e.is_finite() && chosen.as_ref().is_none_or(|c| e < c.0) {
                    chosen = Some((e, fit));
                }
            }
        }
    }
    let result = match chosen {
        Some((_, fit)) => refine(&fit, 2).unwrap_or(fit),
        None => start_fit,
    };
    Ok(result)
}

/// The depth the fitted model gives when driven by the same (lagged, delayed) input from the
/// measured initial depth and speed, on the dataset grid. With a fitted drift, b(t) drives it
/// too.
pub fn simulate(fit: &HeaveFit, data: &Dataset) -> Vec<f64> {
    simulate_states(fit, data).0
}

/// Depth and speed of the simulated model (see [`simulate`]).
pub fn simulate_states(fit: &HeaveFit, data: &Dataset) -> (Vec<f64>, Vec<f64>) {
    let n = data.depth.len();
    if n == 0 {
        return (Vec::new(), Vec::new());
    }
    let dt = data.dt;
    let shift = (fit.delay / dt).max(0.0);
    let (k, w) = (shift.floor() as usize, shift - shift.floor());
    let u = lag(&data.u, fit.tau, dt);
    // Initial speed: a least-squares slope over the first 0.25 s.
    let m = ((0.25 / dt).round() as usize).clamp(1, n - 1);
    let speed0 = if n > 2 {
        let tm = (m as f64) / 2.0;
        let num: f64 = (0..=m).map(|i| (i as f64 - tm) * data.depth[i]).sum();
        let den: f64 = (0..=m).map(|i| (i as f64 - tm).powi(2)).sum();
        num / den / dt
    } else {
        0.0
    };
    let (mut z, mut v) = (data.depth[0], speed0);
    let mut zs = Vec::with_capacity(n);
    let mut vs = Vec::with_capacity(n);
    for i in 0..n {
        zs.push(z);
        vs.push(v);
        let b = fit.drift.get(i).copied().unwrap_or(fit.offset);
        let accel = |v: f64, force: f64| (force + b - (fit.f - fit.f_q * v.abs()) * v) / fit.m_z;
        let force = (1.0 - w) * u[i.saturating_sub(k)] + w * u[i.saturating_sub(k + 1)];
        // RK4 with the force held over the step.
        let k1 = accel(v, force);
        let k2 = accel(v + 0.5 * dt * k1, force);
        let k3 = accel(v + 0.5 * dt * k2, force);
        let k4 = accel(v + dt * k3, force);
        z += dt * (v + dt / 6.0 * (k1 + k2 + k3));
        v += dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        if !z.is_finite() || !v.is_finite() {
            zs.resize(n, f64::NAN);
            vs.resize(n, f64::NAN);
            break;
        }
    }
    (zs, vs)
}

/// R^2 and RMSE of `model` against `measured` (finite pairs only).
pub fn agreement(measured: &[f64], model: &[f64]) -> (f64, f64) {
    let pairs: Vec<(f64, f64)> = measured
        .iter()
        .zip(model)
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .map(|(&a, &b)| (a, b))
        .collect();
    if pairs.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = pairs.len() as f64;
    let mean = pairs.iter().map(|p| p.0).sum::<f64>() / n;
    let ss_res: f64 = pairs.iter().map(|p| (p.0 - p.1).powi(2)).sum();
    let ss_tot: f64 = pairs.iter().map(|p| (p.0 - mean).powi(2)).sum();
    let r2 = if ss_tot > 0.0 {
        1.0 - ss_res / ss_tot
    } else {
        f64::NAN
    };
    (r2, (ss_res / n).sqrt())
}

/// The speed range the data set flies [m/s]: the 99th percentile of |speed|, the speed being the
/// depth filtered by the derivative of a kernel of half-width `half_width`.
pub fn speed_flown(data: &Dataset, half_width: f64) -> f64 {
    let h = half_width.max(2.0 * data.dt);
    let (_, g1, _) = kernel(h, data.dt);
    let mut v: Vec<f64> = convolve(&data.depth, &g1)
        .into_iter()
        .filter(|v| v.is_finite())
        .map(f64::abs)
        .collect();
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[(v.len() - 1) * 99 / 100]
}

/// White noise of a depth record [m] from its raw samples: the median absolute second difference
/// (robust to steps and outliers; a smooth motion adds almost nothing to it) scaled to a standard
/// deviation, `sigma = 1.4826 MAD / sqrt(6)`. Quantisation counts as noise.
pub fn sensor_noise(depth: &[f64]) -> f64 {
    let mut d2: Vec<f64> = depth
        .windows(3)
        .map(|w| (w[2] - 2.0 * w[1] + w[0]).abs())
        .filter(|d| d.is_finite())
        .collect();
    if d2.is_empty() {
        return f64::NAN;
    }
    d2.sort_by(f64::total_cmp);
    let median = d2[d2.len() / 2];
    1.4826 * median / 6f64.sqrt()
}

/// What makes `fit` unphysical, or sits where the search cannot tell (empty = physical): mass or
/// damping not positive over the speeds flown (`0..=speed`), lag or dead time at the upper end of
/// the range searched.
pub fn problems(fit: &HeaveFit, speed: f64, opts: &FitOptions) -> Vec<String> {
    let mut out = Vec::new();
    if fit.m_z.is_nan() || fit.m_z <= 0.0 {
        out.push(format!("mass m_z {:.3} is not positive", fit.m_z));
    }
    let damping_low = fit.f;
    let damping_high = fit.f - fit.f_q * speed;
    // Pure quadratic drag (f = 0, f_q < 0: a propeller-driven body) fits with f a little either
    // side of zero; only a clearly negative damping at rest is unphysical.
    let at_rest_floor = -0.05 * damping_high.abs();
    if !(damping_low > at_rest_floor && damping_high > 0.0) {
        out.push(format!(
            "damping f - f_q|v| is not positive over the speeds flown (0..{speed:.2} m/s: {damping_low:.3} .. {damping_high:.3})"
        ));
    }
    if opts.max_tau > 0.0 && fit.tau >= opts.max_tau - 0.5 * opts.tau_step.max(1e-9) {
        out.push(format!(
            "thruster lag {:.3} s is at the end of the range searched (max-lag {} s)",
            fit.tau, opts.max_tau
        ));
    }
    if opts.max_delay > 0.0 && fit.delay >= opts.max_delay - 0.5 * fit.dt {
        out.push(format!(
            "dead time {:.3} s is at the end of the range searched (max-delay {} s)",
            fit.delay, opts.max_delay
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Noise-free plant with lag, delay and an offset force: the fit recovers it.
    #[test]
    fn recovers_a_noise_free_plant() {
        let truth = HeaveFit {
            m_z: 135.07,
            f: 214.95,
            f_q: 41.90,
            offset: -2.0,
            delay: 0.1,
            tau: 0.2,
            r2: 1.0,
            samples: 0,
            dt: 0.01,
            drift: Vec::new(),
        };
        let n = 9000;
        let mut u = Vec::with_capacity(n);
        let mut level = 25.0;
        let mut state = 12345u64;
        let mut hold = 0;
        for _ in 0..n {
            if hold == 0 {
                level = -level;
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                hold = 100 + (state >> 33) as usize % 300;
            }
            hold -= 1;
            u.push(level);
        }
        let data0 = Dataset {
            t: (0..n).map(|i| i as f64 * 0.01).collect(),
            depth: vec![2.0; n],
            u: u.clone(),
            dt: 0.01,
        };
        let depth = simulate(&truth, &data0);
        let data = Dataset { depth, ..data0 };
        let got = fit(&data, &FitOptions::default()).unwrap();
        for (name, a, b) in [
            ("m", got.m_z, truth.m_z),
            ("f", got.f, truth.f),
            ("fq", got.f_q, truth.f_q),
        ] {
            assert!((a - b).abs() / b < 0.02, "{name}: {a} vs {b} ({got:?})");
        }
        assert!((got.offset - truth.offset).abs() < 0.3, "{got:?}");
        assert!(got.r2 > 0.999, "{got:?}");
        let (r2, _) = agreement(&data.depth, &simulate(&got, &data));
        assert!(r2 > 0.99, "{r2}");
    }

    #[test]
    fn flat_data_is_refused_not_a_panic() {
        let data = Dataset {
            t: (0..2000).map(|i| i as f64 * 0.01).collect(),
            depth: vec![1.0; 2000],
            u: vec![0.0; 2000],
            dt: 0.01,
        };
        assert!(fit(&data, &FitOptions::default()).is_err());
        let short = Dataset {
            t: vec![0.0; 5],
            depth: vec![1.0; 5],
            u: vec![0.0; 5],
            dt: 0.01,
        };
        assert!(matches!(
            fit(&short, &FitOptions::default()),
            Err(FitError::TooFewSamples(..))
        ));
    }
}

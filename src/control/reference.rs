//! The reference handed to the MPC, `R(k+1) = [r(k+1) .. r(k+p)]`, built from a depth profile
//! `z_d(t)`; the look-ahead step count `N` measured from a sinusoid run; and an online adaptation
//! of `N` (the paper's future work).
//!
//! # Reference modes ([`ReferenceMode`], [`build_reference`])
//!
//! With control period `Tc`, current time `t` and prediction horizon `p = out.len()`:
//!
//! ```text
//! Setpoint          r_i = z_d(t)                      i = 1..p   (conventional tracking)
//! LookAhead { N }   r_i = z_d(t + N Tc)               i = 1..p   (paper section 4: re-planning)
//! Preview { N }     r_i = z_d(t + (i + N) Tc)         i = 1..p   (full preview, not in the paper)
//! ```
//!
//! The look-ahead multiplies the reference by `e^{N Tc s}` and leaves the closed-loop poles alone
//! (paper eq. 14-15). The builder writes into a caller slice and does not allocate. A non-finite
//! profile value, time or period is refused with a [`ReferenceError`]; the slice's contents are
//! then unspecified and the caller must not hand them to the solver.
//!
//! # N from a sinusoid run ([`estimate_lag`], paper section 4.2)
//!
//! For a desired sinusoid around the equilibrium depth `z0`, each desired peak at `t3` is bracketed
//! by the two times `t1 < t2` at which the *vehicle* crosses `z0`; a lag `dt` shifts both crossings
//! by `dt`, so
//!
//! ```text
//! dt = (t1 + t2) / 2 - t3,      N = round(dt / Tc)
//! ```
//!
//! Robustness: the recorded depth is smoothed by a short centred moving average, crossings are
//! detected with a hysteresis band around `z0` (a crossing counts only once the signal has left the
//! band on the other side, so noise near `z0` cannot create extra crossings) and timed by linear
//! interpolation between the two samples that straddle `z0`. Troughs count as peaks too. Each
//! half-wave of the vehicle (between consecutive crossings) is matched to the nearest desired
//! extremum of the same sign; a half-wave touching the start or end of the record is not complete
//! and is skipped. No complete half-wave gives [`LagError::NoCompletePeak`].
//!
//! # Online N ([`LookAheadAdapter`])
//!
//! A vehicle that follows its reference with gain `g` and lag `L` seconds gives
//! `z(t) ≈ z0 + g (z_d(t + N Tc - L) - z0)`, so the tracking error against the *un-shifted*
//! profile is, to first order in the shift,
//!
//! ```text
//! e(t) = z_d(t) - z(t) ≈ (1 - g)(z_d(t) - z0) + g (L - N Tc) z_d'(t)
//! y(t) := e(t) + N Tc z_d'(t) ≈ Lhat z_d'(t) + (1 - g) z_d(t) + b,   Lhat = g L + (1 - g) N Tc
//! ```
//!
//! `y` removes the `N` in use, so evidence gathered under different `N` stays consistent. The
//! adapter fits `y ≈ theta . [z_d', z_d, 1]` by exponentially forgotten least squares
//! (`S <- lambda S + phi phi^T`, `s <- lambda s + phi y`, `lambda = exp(-Tc / forgetting_time)`)
//! and reads the lag as `theta_0`. The gain and offset regressors matter: over a forgetting
//! window shorter than the period, `(1 - g)(z_d - z0)` is not orthogonal to `z_d'` and would
//! bias a one-parameter fit by seconds. The fixed point of `N Tc <- Lhat` is `N Tc = L` for any
//! `0 < g <= 1`, which is the phase alignment that removes the lag. The solve adds a prior
//! `w (theta_0 - N Tc)^2` with `w = min_excitation` (and a negligible one on the other two), so
//! when the data cannot separate the lag from the offset (a constant-slope leg, a hold) the
//! estimate stays at the `N` in use instead of jumping.
//!
//! Bounds and rate limit: samples with `|z_d'|` below `min_slope` (holds carry no lag
//! information) or above `max_slope` (a step), or with `|e|` above `max_error` (a transient),
//! are not used. `N` moves only when the data's information on the lag (`1 / [(S + W)^-1]_00`)
//! is at least twice the prior's, only when `theta_0 / Tc` is more than `0.5 + deadband` steps
//! from the current `N`, by at most one step per update, and always inside `[n_min, n_max]`.
//! The slope is the profile's central difference over `Tc`. No allocation per update.

use thiserror::Error;

/// A desired depth as a function of time, `z_d(t)` [m, positive down], `t` in seconds.
pub trait DepthProfile {
    /// The desired depth at time `t`.
    fn depth_at(&self, t: f64) -> f64;
}

impl<F: Fn(f64) -> f64> DepthProfile for F {
    fn depth_at(&self, t: f64) -> f64 {
        self(t)
    }
}

/// How `R(k+1..k+p)` is drawn from the profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReferenceMode {
    /// `r_i = z_d(t)`: the conventional tracking of the paper.
    Setpoint,
    /// `r_i = z_d(t + n Tc)`, constant over the horizon: the paper's re-planning.
    LookAhead {
        /// Look-ahead steps `N`.
        n: usize,
    },
    /// `r_i = z_d(t + (i + n) Tc)` for `i = 1..p`: the full preview.
    Preview {
        /// Extra look-ahead steps `N` on top of the horizon index.
        n: usize,
    },
}

impl ReferenceMode {
    /// The look-ahead steps in use (0 for setpoint).
    pub fn lookahead_steps(&self) -> usize {
        match *self {
            ReferenceMode::Setpoint => 0,
            ReferenceMode::LookAhead { n } | ReferenceMode::Preview { n } => n,
        }
    }

    /// The same kind of reference with `N = n`. Setpoint is look-ahead with `N = 0`, so a
    /// non-preview mode becomes [`ReferenceMode::LookAhead`] for `n > 0` and
    /// [`ReferenceMode::Setpoint`] for `n = 0` (as [`ReferenceMode::from_params`]); preview stays
    /// preview. This is how an online `N` (see [`LookAheadAdapter`]) is applied.
    pub fn with_lookahead(self, n: usize) -> Self {
        match self {
            ReferenceMode::Preview { .. } => ReferenceMode::Preview { n },
            ReferenceMode::Setpoint | ReferenceMode::LookAhead { .. } => {
                Self::from_params(false, n)
            }
        }
    }

    /// From the parameter table: `REF_PREVIEW` (0/1) and `REF_LOOKAHEAD_N`. `N = 0` without
    /// preview is the setpoint mode.
    pub fn from_params(preview: bool, n: usize) -> Self {
        match (preview, n) {
            (true, n) => ReferenceMode::Preview { n },
            (false, 0) => ReferenceMode::Setpoint,
            (false, n) => ReferenceMode::LookAhead { n },
        }
    }
}

/// Why a reference could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum ReferenceError {
    /// The time `t` was NaN or infinite.
    #[error("reference time must be finite, got {0}")]
    NonFiniteTime(f64),
    /// The control period was not finite and > 0.
    #[error("control period must be finite and > 0, got {0}")]
    InvalidPeriod(f64),
    /// The profile returned a NaN or infinite depth.
    #[error("depth profile is not finite at t = {t}: {value}")]
    NonFiniteProfile {
        /// Where the profile was evaluated [s].
        t: f64,
        /// What it returned.
        value: f64,
    },
}

fn sample<P: DepthProfile + ?Sized>(profile: &P, t: f64) -> Result<f64, ReferenceError> {
    let value = profile.depth_at(t);
    if value.is_finite() {
        Ok(value)
    } else {
        Err(ReferenceError::NonFiniteProfile { t, value })
    }
}

/// Fills `out` (length `p`) with `R(k+1..k+p)` for time `t` and period `tc`; see the module docs.
/// Returns `out[0]`-equivalent: the first reference value (the one published as `DP_ZREF`), or
/// the setpoint/look-ahead value when `out` is empty. No allocation.
pub fn build_reference<P: DepthProfile + ?Sized>(
    profile: &P,
    mode: ReferenceMode,
    t: f64,
    tc: f64,
    out: &mut [f64],
) -> Result<f64, ReferenceError> {
    if !t.is_finite() {
        return Err(ReferenceError::NonFiniteTime(t));
    }
    if !(tc.is_finite() && tc > 0.0) {
        return Err(ReferenceError::InvalidPeriod(tc));
    }
    match mode {
        ReferenceMode::Setpoint | ReferenceMode::LookAhead { .. } => {
            let n = mode.lookahead_steps() as f64;
            let r = sample(profile, t + n * tc)?;
            out.fill(r);
            Ok(r)
        }
        ReferenceMode::Preview { n } => {
            let first = sample(profile, t + (1 + n) as f64 * tc)?;
            for (i, slot) in out.iter_mut().enumerate() {
                // i is 0-based here: r_{i+1} = z_d(t + (i + 1 + N) Tc).
                *slot = sample(profile, t + (i + 1 + n) as f64 * tc)?;
            }
            Ok(first)
        }
    }
}

// ---------------------------------------------------------------------------------------------
// N from a recorded sinusoid run (section 4.2)
// ---------------------------------------------------------------------------------------------

/// The desired sinusoid `z_d(t) = offset + amplitude * sin(2 pi t / period + phase)`.
/// The paper's is `amplitude = 0.5, period = 200, offset = 1.5, phase = 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sinusoid {
    /// Amplitude [m] (> 0).
    pub amplitude: f64,
    /// Period [s] (> 0).
    pub period: f64,
    /// Equilibrium depth `z0` [m].
    pub offset: f64,
    /// Phase [rad].
    pub phase: f64,
}

impl Sinusoid {
    /// The paper's trajectory, eq. 18: `0.5 sin(pi t / 100) + 1.5`.
    pub fn paper() -> Self {
        Self {
            amplitude: 0.5,
            period: 200.0,
            offset: 1.5,
            phase: 0.0,
        }
    }

    /// The desired depth at `t`.
    pub fn depth(&self, t: f64) -> f64 {
        self.offset + self.amplitude * (std::f64::consts::TAU * t / self.period + self.phase).sin()
    }

    /// The desired extremum nearest to `t` on the given side: `deep = true` for the maxima of
    /// `z_d` (deepest points, `sin = +1`), `false` for the minima.
    fn nearest_extremum(&self, t: f64, deep: bool) -> f64 {
        use std::f64::consts::{FRAC_PI_2, TAU};
        let base = if deep { FRAC_PI_2 } else { -FRAC_PI_2 };
        // Phase of t measured from the chosen extremum, in periods.
        let k = ((TAU * t / self.period + self.phase - base) / TAU).round();
        (base + k * TAU - self.phase) * self.period / TAU
    }
}

impl DepthProfile for Sinusoid {
    fn depth_at(&self, t: f64) -> f64 {
        self.depth(t)
    }
}

/// How the crossings are detected; [`LagOptions::default`] suits depth sensors of a few mm noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LagOptions {
    /// Centred moving-average window in samples (1 = no smoothing; even values are rounded up).
    pub smoothing_window: usize,
    /// Hysteresis half-band around `z0`, as a fraction of the amplitude.
    pub hysteresis_fraction: f64,
}

impl Default for LagOptions {
    fn default() -> Self {
        Self {
            smoothing_window: 5,
            hysteresis_fraction: 0.1,
        }
    }
}

/// The lag measured at one desired peak.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeakLag {
    /// Vehicle crossing of `z0` before the peak [s].
    pub t1: f64,
    /// Vehicle crossing of `z0` after the peak [s].
    pub t2: f64,
    /// The desired peak time [s].
    pub t3: f64,
    /// `(t1 + t2) / 2 - t3` [s].
    pub dt: f64,
    /// `round(dt / Tc)`, 0 when the vehicle leads.
    pub n: usize,
    /// Whether this was a deep peak (maximum of depth) or a shallow one.
    pub deep: bool,
}

/// The lag of a whole run: per peak and the mean over peaks.
#[derive(Debug, Clone, PartialEq)]
pub struct LagEstimate {
    /// Every complete peak, in time order.
    pub peaks: Vec<PeakLag>,
    /// Mean of the per-peak `dt` [s].
    pub dt: f64,
    /// `round(dt / Tc)`, 0 when the vehicle leads (`dt < 0`).
    pub n: usize,
}

/// Why a lag could not be measured.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum LagError {
    /// Time and depth slices differ in length.
    #[error("time and depth records differ in length ({times} vs {depths})")]
    LengthMismatch {
        /// Samples of time.
        times: usize,
        /// Samples of depth.
        depths: usize,
    },
    /// A sample was NaN/infinite, or time did not increase.
    #[error("sample {index} is not finite or time does not increase")]
    BadSample {
        /// Index of the offending sample.
        index: usize,
    },
    /// Sinusoid, period or options not usable (non-finite, amplitude/period/Tc <= 0, ...).
    #[error("invalid sinusoid, control period or options")]
    InvalidParameters,
    /// The record holds no complete half-wave around a desired peak.
    #[error("no complete peak in the record (need two equilibrium crossings around a peak)")]
    NoCompletePeak,
}

/// Crossings of `level` with hysteresis `band` in the (already smoothed) signal; each entry is
/// `(time, deeper)`, `deeper` when the signal goes to greater depth.
///
/// A crossing is confirmed when the signal leaves the band on the side opposite to the last
/// confirmed one. It is timed by a least-squares line through every sample from the last one
/// outside the band on the old side to the first one outside on the new side; that uses the whole
/// passage through the band, so noise moves the time far less than a single interpolated sample
/// pair would. A degenerate fit falls back to interpolating the last straddling pair.
fn crossings(t: &[f64], z: &[f64], level: f64, band: f64) -> Vec<(f64, bool)> {
    let mut out = Vec::new();
    let mut side: Option<bool> = None;
    let mut last_outside = 0usize;
    for i in 0..z.len() {
        let now = if z[i] > level + band {
            Some(true)
        } else if z[i] < level - band {
            Some(false)
        } else {
            None
        };
        let Some(now) = now else { continue };
        if side.is_some_and(|prev| prev != now) {
            if let Some(tc) = fit_crossing(&t[last_outside..=i], &z[last_outside..=i], level) {
                out.push((tc, now));
            }
        }
        side = Some(now);
        last_outside = i;
    }
    out
}

/// Time at which the least-squares line through `(t, z)` reaches `level`, kept inside the span.
fn fit_crossing(t: &[f64], z: &[f64], level: f64) -> Option<f64> {
    let n = t.len() as f64;
    let t_mean = t.iter().sum::<f64>() / n;
    let z_mean = z.iter().sum::<f64>() / n;
    let (mut stz, mut stt) = (0.0, 0.0);
    for (&ti, &zi) in t.iter().zip(z) {
        stz += (ti - t_mean) * (zi - z_mean);
        stt += (ti - t_mean) * (ti - t_mean);
    }
    let (first, last) = (t[0], t[t.len() - 1]);
    let slope = stz / stt;
    let fitted = t_mean + (level - z_mean) / slope;
    if slope.is_finite() && slope != 0.0 && fitted.is_finite() {
        return Some(fitted.clamp(first, last));
    }
    // Fall back to the last pair that straddles the level.
    (1..t.len()).rev().find_map(|k| {
        let (a, b) = (z[k - 1] - level, z[k] - level);
        (a * b <= 0.0 && a != b).then(|| t[k - 1] + a / (a - b) * (t[k] - t[k - 1]))
    })
}

/// Measures the vehicle's lag behind a desired sinusoid from a recorded run (`times`, `depths`
/// sampled together, time increasing) per paper section 4.2, and `N = round(dt / tc)`.
/// Offline analysis: allocates.
pub fn estimate_lag(
    times: &[f64],
    depths: &[f64],
    desired: &Sinusoid,
    tc: f64,
    options: &LagOptions,
) -> Result<LagEstimate, LagError> {
    if times.len() != depths.len() {
        return Err(LagError::LengthMismatch {
            times: times.len(),
            depths: depths.len(),
        });
    }
    let params_ok = desired.amplitude.is_finite()
        && desired.amplitude > 0.0
        && desired.period.is_finite()
        && desired.period > 0.0
        && desired.offset.is_finite()
        && desired.phase.is_finite()
        && tc.is_finite()
        && tc > 0.0
        && options.smoothing_window >= 1
        && options.hysteresis_fraction.is_finite()
        && (0.0..1.0).contains(&options.hysteresis_fraction);
    if !params_ok {
        return Err(LagError::InvalidParameters);
    }
    for i in 0..times.len() {
        let bad_time = !times[i].is_finite() || (i > 0 && times[i] <= times[i - 1]);
        if bad_time || !depths[i].is_finite() {
            return Err(LagError::BadSample { index: i });
        }
    }

    // Centred moving average; the window shrinks symmetrically at the ends.
    let half = options.smoothing_window / 2;
    let smoothed: Vec<f64> = (0..depths.len())
        .map(|i| {
            let h = half.min(i).min(depths.len() - 1 - i);
            let window = &depths[i - h..=i + h];
            window.iter().sum::<f64>() / window.len() as f64
        })
        .collect();

    let band = options.hysteresis_fraction * desired.amplitude;
    let cross = crossings(times, &smoothed, desired.offset, band);

    let mut peaks = Vec::new();
    for pair in cross.windows(2) {
        let ((t1, rising1), (t2, _)) = (pair[0], pair[1]);
        // Between a downward crossing into depth (rising = deeper) and the next crossing the
        // vehicle is on the deep side: that half-wave belongs to a deep peak.
        let deep = rising1;
        let mid = 0.5 * (t1 + t2);
        let t3 = desired.nearest_extremum(mid, deep);
        let dt = mid - t3;
        peaks.push(PeakLag {
            t1,
            t2,
            t3,
            dt,
            n: steps_for_lag(dt, tc),
            deep,
        });
    }
    if peaks.is_empty() {
        return Err(LagError::NoCompletePeak);
    }
    let dt = peaks.iter().map(|p| p.dt).sum::<f64>() / peaks.len() as f64;
    Ok(LagEstimate {
        n: steps_for_lag(dt, tc),
        dt,
        peaks,
    })
}

/// `round(dt / tc)`, 0 for a lead (dt < 0), saturating.
fn steps_for_lag(dt: f64, tc: f64) -> usize {
    let n = (dt / tc).round();
    if n.is_finite() && n > 0.0 {
        n.min(usize::MAX as f64) as usize
    } else {
        0
    }
}

// ---------------------------------------------------------------------------------------------
// Online N adaptation
// ---------------------------------------------------------------------------------------------

/// Settings of [`LookAheadAdapter`]; see the module docs for what each bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdapterConfig {
    /// Control period `Tc` [s].
    pub tc: f64,
    /// Smallest `N`.
    pub n_min: usize,
    /// Largest `N`.
    pub n_max: usize,
    /// Forgetting time constant [s]; `lambda = exp(-Tc / forgetting_time)`.
    pub forgetting_time: f64,
    /// Slopes below this [m/s] carry no lag information and are skipped.
    pub min_slope: f64,
    /// Slopes above this [m/s] are steps, not trajectories, and are skipped.
    pub max_slope: f64,
    /// Errors above this [m] are transients and are skipped.
    pub max_error: f64,
    /// Weight [m^2/s^2] of the prior that holds the lag at the `N` in use; `N` moves only once
    /// the data's information on the lag exceeds it.
    pub min_excitation: f64,
    /// Extra dead band [steps] beyond the rounding half step before `N` moves.
    pub deadband: f64,
}

impl AdapterConfig {
    /// Defaults for control period `tc` and bounds `[n_min, n_max]`: 30 s forgetting, slopes in
    /// [1 mm/s, 0.5 m/s], errors below 0.5 m, 0.1 step dead band, and an excitation threshold
    /// equal to 10 s of a 5 mm/s slope.
    pub fn new(tc: f64, n_min: usize, n_max: usize) -> Self {
        Self {
            tc,
            n_min,
            n_max,
            forgetting_time: 30.0,
            min_slope: 1e-3,
            max_slope: 0.5,
            max_error: 0.5,
            min_excitation: (10.0 / tc) * 25e-6,
            deadband: 0.1,
        }
    }

    fn validate(&self) -> Result<(), AdapterError> {
        let positive = |x: f64| x.is_finite() && x > 0.0;
        let ok = positive(self.tc)
            && self.n_min <= self.n_max
            && positive(self.forgetting_time)
            && self.min_slope.is_finite()
            && self.min_slope >= 0.0
            && positive(self.max_slope)
            && self.max_slope > self.min_slope
            && positive(self.max_error)
            && self.min_excitation.is_finite()
            && self.min_excitation >= 0.0
            && self.deadband.is_finite()
            && self.deadband >= 0.0;
        if ok {
            Ok(())
        } else {
            Err(AdapterError::InvalidConfig)
        }
    }
}

/// Why the adapter refused a configuration or a sample.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum AdapterError {
    /// The configuration is not usable (non-finite, `n_min > n_max`, ...).
    #[error("invalid look-ahead adapter configuration")]
    InvalidConfig,
    /// Time, depth or the profile near `t` was NaN/infinite; the state is unchanged.
    #[error("non-finite time, depth or profile value; sample ignored")]
    NonFinite,
    /// Time did not increase; the state is unchanged.
    #[error("time did not increase ({t} after {previous})")]
    NonMonotonicTime {
        /// The refused time [s].
        t: f64,
        /// The last accepted time [s].
        previous: f64,
    },
}

/// Online adaptation of the look-ahead steps `N` from the tracking error; pure, time passed in.
#[derive(Debug, Clone, PartialEq)]
pub struct LookAheadAdapter {
    config: AdapterConfig,
    lambda: f64,
    n: usize,
    /// Forgotten normal matrix of the regressors `[z_d', z_d, 1]` (symmetric).
    s_mat: [[f64; 3]; 3],
    /// Forgotten `sum phi y`.
    s_vec: [f64; 3],
    /// `theta_0` of the last solve [s], and the data's information on it.
    lag: Option<f64>,
    last_t: Option<f64>,
}

/// Prior weight on the gain and offset coefficients: only there to keep the solve regular.
const NUISANCE_PRIOR: f64 = 1e-9;

/// Solves the symmetric positive definite 3x3 system `m x = b`; also returns `[m^-1]_00`.
fn solve3(m: &[[f64; 3]; 3], b: &[f64; 3]) -> Option<([f64; 3], f64)> {
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if !(det.is_finite() && det > 0.0) {
        return None;
    }
    // Adjugate / determinant; fine for a 3x3 that the prior keeps positive definite.
    let inv = [
        [
            m[1][1] * m[2][2] - m[1][2] * m[2][1],
            m[0][2] * m[2][1] - m[0][1] * m[2][2],
            m[0][1] * m[1][2] - m[0][2] * m[1][1],
        ],
        [
            m[1][2] * m[2][0] - m[1][0] * m[2][2],
            m[0][0] * m[2][2] - m[0][2] * m[2][0],
            m[0][2] * m[1][0] - m[0][0] * m[1][2],
        ],
        [
            m[1][0] * m[2][1] - m[1][1] * m[2][0],
            m[0][1] * m[2][0] - m[0][0] * m[2][1],
            m[0][0] * m[1][1] - m[0][1] * m[1][0],
        ],
    ];
    let mut x = [0.0; 3];
    for (i, xi) in x.iter_mut().enumerate() {
        *xi = (inv[i][0] * b[0] + inv[i][1] * b[1] + inv[i][2] * b[2]) / det;
    }
    let inv00 = inv[0][0] / det;
    (x.iter().all(|v| v.is_finite()) && inv00 > 0.0).then_some((x, inv00))
}

impl LookAheadAdapter {
    /// An adapter starting at `n_initial` (clamped to the bounds).
    pub fn new(config: AdapterConfig, n_initial: usize) -> Result<Self, AdapterError> {
        config.validate()?;
        Ok(Self {
            lambda: (-config.tc / config.forgetting_time).exp(),
            n: n_initial.clamp(config.n_min, config.n_max),
            s_mat: [[0.0; 3]; 3],
            s_vec: [0.0; 3],
            lag: None,
            last_t: None,
            config,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &AdapterConfig {
        &self.config
    }

    /// The look-ahead steps to use now.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The current lag estimate `theta_0` [s], once an informative sample has been seen.
    pub fn lag_estimate(&self) -> Option<f64> {
        self.lag
    }

    /// Forgets the estimate and restarts at `n` (clamped).
    pub fn reset(&mut self, n: usize) {
        self.n = n.clamp(self.config.n_min, self.config.n_max);
        self.s_mat = [[0.0; 3]; 3];
        self.s_vec = [0.0; 3];
        self.lag = None;
        self.last_t = None;
    }

    /// One control step at time `t` with measured depth `depth`, while the look-ahead in use is
    /// `self.n()`. Returns the `N` for the next step. Bad input leaves the state untouched.
    pub fn update<P: DepthProfile + ?Sized>(
        &mut self,
        t: f64,
        depth: f64,
        profile: &P,
    ) -> Result<usize, AdapterError> {
        if !(t.is_finite() && depth.is_finite()) {
            return Err(AdapterError::NonFinite);
        }
        if let Some(previous) = self.last_t {
            if t <= previous {
                return Err(AdapterError::NonMonotonicTime { t, previous });
            }
        }
        let c = self.config;
        let h = c.tc;
        let (z_d, before, after) = (
            profile.depth_at(t),
            profile.depth_at(t - h),
            profile.depth_at(t + h),
        );
        if !(z_d.is_finite() && before.is_finite() && after.is_finite()) {
            return Err(AdapterError::NonFinite);
        }
        self.last_t = Some(t);
        let slope = (after - before) / (2.0 * h);
        let error = z_d - depth;
        let informative =
            slope.abs() >= c.min_slope && slope.abs() <= c.max_slope && error.abs() <= c.max_error;
        if !informative {
            // Old evidence still fades with time, so a hold does not freeze a stale estimate.
            for row in self.s_mat.iter_mut() {
                row.iter_mut().for_each(|v| *v *= self.lambda);
            }
            self.s_vec.iter_mut().for_each(|v| *v *= self.lambda);
            return Ok(self.n);
        }

        let shift = self.n as f64 * c.tc;
        let y = error + shift * slope;
        let phi = [slope, z_d, 1.0];
        for i in 0..3 {
            for j in 0..3 {
                self.s_mat[i][j] = self.lambda * self.s_mat[i][j] + phi[i] * phi[j];
            }
            self.s_vec[i] = self.lambda * self.s_vec[i] + phi[i] * y;
        }

        // Prior: theta_0 ~ the shift in use (weight min_excitation), the others ~ 0 (negligible).
        let prior = c.min_excitation.max(f64::MIN_POSITIVE);
        let mut m = self.s_mat;
        m[0][0] += prior;
        m[1][1] += NUISANCE_PRIOR;
        m[2][2] += NUISANCE_PRIOR;
        let mut b = self.s_vec;
        b[0] += prior * shift;
        let Some((theta, inv00)) = solve3(&m, &b) else {
            return Ok(self.n);
        };
        self.lag = Some(theta[0]);
        let information = 1.0 / inv00 - prior;
        if information >= prior {
            let gap = theta[0] / c.tc - self.n as f64;
            if gap > 0.5 + c.deadband && self.n < c.n_max {
                self.n += 1;
            } else if gap < -(0.5 + c.deadband) && self.n > c.n_min {
                self.n -= 1;
            }
        }
        Ok(self.n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::test_support::gauss;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    const TC: f64 = 1.0 / 6.0;

    #[test]
    fn three_modes_fill_the_horizon() {
        let profile = |t: f64| 2.0 * t;
        let mut out = [0.0; 4];
        let r = build_reference(&profile, ReferenceMode::Setpoint, 1.0, 0.5, &mut out).unwrap();
        assert_eq!(out, [2.0; 4]);
        assert_eq!(r, 2.0);
        build_reference(
            &profile,
            ReferenceMode::LookAhead { n: 3 },
            1.0,
            0.5,
            &mut out,
        )
        .unwrap();
        assert_eq!(out, [5.0; 4]);
        let r = build_reference(
            &profile,
            ReferenceMode::Preview { n: 2 },
            1.0,
            0.5,
            &mut out,
        )
        .unwrap();
        // r_i = 2 (1 + (i + 2) 0.5), i = 1..4.
        assert_eq!(out, [5.0, 6.0, 7.0, 8.0]);
        assert_eq!(r, 5.0);
        let r = build_reference(
            &profile,
            ReferenceMode::Preview { n: 0 },
            0.0,
            0.5,
            &mut out,
        )
        .unwrap();
        assert_eq!(out, [1.0, 2.0, 3.0, 4.0]);
        assert_eq!(r, 1.0);
    }

    #[test]
    fn non_finite_inputs_are_refused() {
        let mut out = [0.0; 3];
        let nan_later = |t: f64| if t > 1.2 { f64::NAN } else { 1.0 };
        assert!(matches!(
            build_reference(
                &nan_later,
                ReferenceMode::Preview { n: 0 },
                1.0,
                0.1,
                &mut out
            ),
            Err(ReferenceError::NonFiniteProfile { .. })
        ));
        assert!(build_reference(&nan_later, ReferenceMode::Setpoint, 1.0, 0.1, &mut out).is_ok());
        assert!(matches!(
            build_reference(
                &nan_later,
                ReferenceMode::LookAhead { n: 5 },
                1.0,
                0.1,
                &mut out
            ),
            Err(ReferenceError::NonFiniteProfile { .. })
        ));
        let inf = |_: f64| f64::INFINITY;
        assert!(build_reference(&inf, ReferenceMode::Setpoint, 0.0, 0.1, &mut out).is_err());
        let one = |_: f64| 1.0;
        assert!(matches!(
            build_reference(&one, ReferenceMode::Setpoint, f64::NAN, 0.1, &mut out),
            Err(ReferenceError::NonFiniteTime(_))
        ));
        for tc in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                build_reference(&one, ReferenceMode::Setpoint, 0.0, tc, &mut out),
                Err(ReferenceError::InvalidPeriod(_))
            ));
        }
    }

    #[test]
    fn mode_helpers() {
        assert_eq!(
            ReferenceMode::from_params(false, 0),
            ReferenceMode::Setpoint
        );
        assert_eq!(
            ReferenceMode::from_params(false, 30),
            ReferenceMode::LookAhead { n: 30 }
        );
        assert_eq!(
            ReferenceMode::from_params(true, 0),
            ReferenceMode::Preview { n: 0 }
        );
        assert_eq!(
            ReferenceMode::LookAhead { n: 3 }.with_lookahead(7),
            ReferenceMode::LookAhead { n: 7 }
        );
        assert_eq!(ReferenceMode::Preview { n: 4 }.lookahead_steps(), 4);
        assert_eq!(
            ReferenceMode::Setpoint.with_lookahead(5),
            ReferenceMode::LookAhead { n: 5 }
        );
        assert_eq!(
            ReferenceMode::LookAhead { n: 5 }.with_lookahead(0),
            ReferenceMode::Setpoint
        );
        assert_eq!(
            ReferenceMode::Preview { n: 5 }.with_lookahead(0),
            ReferenceMode::Preview { n: 0 }
        );
    }

    /// A noisy vehicle record that follows the paper's sinusoid `lag` seconds late, with a gain
    /// below one (as a real closed loop has).
    fn lagged_run(lag: f64, sigma: f64, duration: f64, seed: u64) -> (Vec<f64>, Vec<f64>) {
        let s = Sinusoid::paper();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = (duration / 0.1) as usize;
        let times: Vec<f64> = (0..n).map(|i| i as f64 * 0.1).collect();
        let depths = times
            .iter()
            .map(|&t| s.offset + 0.9 * (s.depth(t - lag) - s.offset) + sigma * gauss(&mut rng))
            .collect();
        (times, depths)
    }

    #[test]
    fn lag_from_a_noisy_sinusoid_run() {
        let s = Sinusoid::paper();
        // (lag, N, complete half-waves). In 0..420 s the desired peaks are at 50, 150, 250, 350 s;
        // the first half-wave counts only if the record starts outside the hysteresis band
        // (with a 2 s lag it starts 0.03 m from z0, inside the 0.05 m band).
        for (lag, expect_n, expect_peaks) in [(5.0, 30, 4), (2.0, 12, 3), (8.3, 50, 4)] {
            let (t, z) = lagged_run(lag, 0.003, 420.0, 7);
            let est = estimate_lag(&t, &z, &s, TC, &LagOptions::default()).unwrap();
            assert!((est.dt - lag).abs() < 0.1, "lag {lag}: dt = {}", est.dt);
            assert_eq!(est.n, expect_n);
            assert_eq!(est.peaks.len(), expect_peaks, "{:?}", est.peaks);
            for p in &est.peaks {
                assert!((p.dt - lag).abs() < 0.2, "{p:?}");
                let periods_from_deep_peak = (p.t3 - 50.0) / 200.0;
                let at_deep_peak =
                    (periods_from_deep_peak - periods_from_deep_peak.round()).abs() < 1e-6;
                assert_eq!(p.deep, at_deep_peak, "{p:?}");
            }
        }
    }

    #[test]
    fn lag_tolerates_heavy_noise_near_equilibrium() {
        let s = Sinusoid::paper();
        let (t, z) = lagged_run(5.0, 0.02, 420.0, 11);
        let est = estimate_lag(&t, &z, &s, TC, &LagOptions::default()).unwrap();
        assert_eq!(est.peaks.len(), 4, "spurious crossings: {:?}", est.peaks);
        assert!((est.dt - 5.0).abs() < 0.3, "dt = {}", est.dt);
    }

    #[test]
    fn lag_needs_a_complete_peak() {
        let s = Sinusoid::paper();
        // 0..90 s: the vehicle crosses z0 once (going deeper at t = lag); the half-wave around
        // the deep peak at 50 s is still open at the end of the record.
        let (t, z) = lagged_run(5.0, 0.003, 90.0, 3);
        assert_eq!(
            estimate_lag(&t, &z, &s, TC, &LagOptions::default()),
            Err(LagError::NoCompletePeak)
        );
        assert!(matches!(
            estimate_lag(&t, &z[1..], &s, TC, &LagOptions::default()),
            Err(LagError::LengthMismatch { .. })
        ));
        let mut bad = z.clone();
        bad[10] = f64::NAN;
        assert_eq!(
            estimate_lag(&t, &bad, &s, TC, &LagOptions::default()),
            Err(LagError::BadSample { index: 10 })
        );
        let mut back = t.clone();
        back[20] = back[19];
        assert_eq!(
            estimate_lag(&back, &z, &s, TC, &LagOptions::default()),
            Err(LagError::BadSample { index: 20 })
        );
        assert_eq!(
            estimate_lag(&t, &z, &s, 0.0, &LagOptions::default()),
            Err(LagError::InvalidParameters)
        );
    }

    #[test]
    fn adapter_converges_to_the_lag_within_bounds_and_rate() {
        let s = Sinusoid::paper();
        let lag = 5.0;
        let config = AdapterConfig::new(TC, 0, 60);
        let mut adapter = LookAheadAdapter::new(config, 0).unwrap();
        let mut prev = adapter.n();
        for k in 0..(400.0 / TC) as usize {
            let t = k as f64 * TC;
            let n = adapter.n() as f64;
            // The vehicle follows the shifted reference z_d(t + N Tc) with lag `lag`.
            let depth = s.offset + 0.9 * (s.depth(t + n * TC - lag) - s.offset);
            let next = adapter.update(t, depth, &s).unwrap();
            assert!(next.abs_diff(prev) <= 1);
            assert!(next <= 60);
            prev = next;
        }
        assert!(
            adapter.n().abs_diff(30) <= 1,
            "n = {}, lag = {:?}",
            adapter.n(),
            adapter.lag_estimate()
        );
        let est = adapter.lag_estimate().unwrap();
        assert!((est - lag).abs() < 0.3, "lag estimate {est}");
    }

    #[test]
    fn adapter_respects_n_max_and_rejects_bad_samples() {
        let s = Sinusoid::paper();
        let mut adapter = LookAheadAdapter::new(AdapterConfig::new(TC, 2, 10), 0).unwrap();
        assert_eq!(adapter.n(), 2);
        for k in 0..2400 {
            let t = k as f64 * TC;
            adapter.update(t, s.depth(t - 5.0), &s).unwrap();
        }
        assert_eq!(adapter.n(), 10);
        let before = adapter.clone();
        assert_eq!(
            adapter.update(f64::NAN, 1.0, &s),
            Err(AdapterError::NonFinite)
        );
        assert_eq!(
            adapter.update(1e6, f64::INFINITY, &s),
            Err(AdapterError::NonFinite)
        );
        assert!(matches!(
            adapter.update(1.0, 1.0, &s),
            Err(AdapterError::NonMonotonicTime { .. })
        ));
        let nan_profile = |_: f64| f64::NAN;
        assert_eq!(
            adapter.update(1e6, 1.0, &nan_profile),
            Err(AdapterError::NonFinite)
        );
        assert_eq!(adapter, before);
        assert_eq!(
            LookAheadAdapter::new(AdapterConfig::new(TC, 5, 4), 0),
            Err(AdapterError::InvalidConfig)
        );
    }

    #[test]
    fn adapter_holds_n_on_a_constant_profile() {
        let mut adapter = LookAheadAdapter::new(AdapterConfig::new(TC, 0, 60), 17).unwrap();
        let hold = |_: f64| 2.0;
        for k in 0..600 {
            adapter.update(k as f64 * TC, 1.9, &hold).unwrap();
        }
        assert_eq!(adapter.n(), 17);
        assert_eq!(adapter.lag_estimate(), None);
    }
}

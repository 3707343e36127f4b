//! The heave model of a real vehicle for the MPC's prediction: the paper's `m_z z'' + f z' = F`
//! plus what `identify` finds on a thruster-driven vehicle (a BlueROV2 on ArduSub):
//!
//! ```text
//! m_z z'' + f z' = F + w          F: thrust actually acting, w: disturbance (buoyancy, tether)
//! tau F' = u(t - D) - F           tau: thruster/ESC lag, D: dead time (link, ESC, sensor)
//! ```
//!
//! Why: on a vehicle whose velocity time constant `m_z / f` is tens of milliseconds the 0.3 s
//! thruster lag is the dominant dynamic, and a prediction without it is about two control periods
//! out of phase, which is a limit cycle. The paper's model is the special case `tau = 0`, `D = 0`.
//!
//! Discretised exactly (zero-order hold over `Tc`, matrix exponential) with state
//! `x = [z, v, F]` (or `[z, v]` when `tau = 0`). The dead time is rounded to whole control periods
//! `nd`: the command computed at step k acts over step `k + nd`, so the first `nd` predicted steps are
//! fixed by the commands already sent. The prediction is in position form: from the estimated state,
//! the commands in flight, the last command held and the estimated disturbance held constant over
//! the horizon (offset-free MPC); the effect of the free increments is the step response, which
//! is what [`crate::control::mpc::Mpc::from_step_response`] turns into the QP.
//!
//! A vehicle with quadratic drag (`(f + c|v|) v`, a BlueROV2: most of its drag at 0.5-1 m/s) gets
//! [`AugmentedModel::with_quadratic_drag`]: the free response integrates the drag as it is, so
//! the prediction knows how soon the vehicle stops, and the step response is the tangent model
//! at a given speed (the controller keeps one per speed band).

use nalgebra::{DMatrix, DVector};

use super::model::{HeaveModel, ModelError};

/// A lag below this is no lag: the thrust acts at once [s].
const MIN_LAG: f64 = 1e-4;
/// Integration steps per control period of the free response with quadratic drag.
const DRAG_SUBSTEPS: usize = 8;

/// The drag the free response integrates: `m_z v' = F + w - (f + c|v|) v`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct QuadraticDrag {
    m_z: f64,
    f: f64,
    c: f64,
}

/// The discrete augmented model for one control period.
#[derive(Debug, Clone, PartialEq)]
pub struct AugmentedModel {
    /// State transition over one period, `x = [z, v]` or `[z, v, F]`.
    a: DMatrix<f64>,
    /// Input column for the command acting over the period.
    b: DVector<f64>,
    /// Input column for the disturbance force.
    bw: DVector<f64>,
    /// Dead time in control periods.
    delay_steps: usize,
    /// Thruster lag [s] (0: none).
    lag: f64,
    /// Control period [s].
    tc: f64,
    /// Quadratic drag integrated by the free response (None: the linear matrices).
    drag: Option<QuadraticDrag>,
}

/// The state a prediction starts from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PredictionState {
    /// Depth [m].
    pub depth: f64,
    /// Heave speed [m/s].
    pub speed: f64,
    /// Thrust acting now [N] (ignored without lag).
    pub thrust: f64,
    /// Disturbance force, held over the horizon [N].
    pub disturbance: f64,
}

impl AugmentedModel {
    /// Discretises `heave` (linear damping `f`, linearised at rest) with thruster lag `lag` [s] and
    /// dead time `delay` [s] (rounded to periods) for period `tc` [s].
    pub fn new(heave: &HeaveModel, lag: f64, delay: f64, tc: f64) -> Result<Self, ModelError> {
        for (name, v) in [
            ("m_z", heave.m_z),
            ("f", heave.f),
            ("lag", lag),
            ("delay", delay),
            ("tc", tc),
        ] {
            if !v.is_finite() {
                return Err(ModelError::NonFinite(name));
            }
        }
        if heave.m_z <= 0.0 {
            return Err(ModelError::NonPositiveMass(heave.m_z));
        }
        if tc <= 0.0 {
            return Err(ModelError::NonPositivePeriod(tc));
        }
        if heave.f < 0.0 {
            return Err(ModelError::NegativeDamping(heave.f));
        }
        let lagged = lag >= MIN_LAG;
        let n = if lagged { 3 } else { 2 };
        // Continuous system [x; u; w] with u and w held: exp of the (n + 2) block matrix gives
        // A, B and Bw of the zero-order hold at once.
        let dim = n + 2;
        let mut mc = DMatrix::<f64>::zeros(dim, dim);
        mc[(0, 1)] = 1.0;
        mc[(1, 1)] = -heave.f / heave.m_z;
        if lagged {
            mc[(1, 2)] = 1.0 / heave.m_z;
            mc[(2, 2)] = -1.0 / lag;
            mc[(2, n)] = 1.0 / lag;
        } else {
            mc[(1, n)] = 1.0 / heave.m_z;
        }
        mc[(1, n + 1)] = 1.0 / heave.m_z;
        let e = (mc * tc).exp();
        let a = e.view((0, 0), (n, n)).into_owned();
        let b = e.view((0, n), (n, 1)).column(0).into_owned();
        let bw = e.view((0, n + 1), (n, 1)).column(0).into_owned();
        if a.iter()
            .chain(b.iter())
            .chain(bw.iter())
            .any(|v| !v.is_finite())
        {
            return Err(ModelError::NonFinite("discretisation"));
        }
        Ok(Self {
            a,
            b,
            bw,
            delay_steps: (delay.max(0.0) / tc).round() as usize,
            lag: if lagged { lag } else { 0.0 },
            tc,
            drag: None,
        })
    }

    /// The model with drag `(f + drag_q |v|) v`: its step response is the tangent model at heave
    /// speed `v_lin` (damping `f + 2 drag_q |v_lin|`), its free response integrates the drag.
    /// `drag_q = 0` is [`AugmentedModel::new`].
    pub fn with_quadratic_drag(
        heave: &HeaveModel,
        drag_q: f64,
        v_lin: f64,
        lag: f64,
        delay: f64,
        tc: f64,
    ) -> Result<Self, ModelError> {
        if !drag_q.is_finite() {
            return Err(ModelError::NonFinite("drag_q"));
        }
        if !v_lin.is_finite() {
            return Err(ModelError::NonFinite("v_lin"));
        }
        if drag_q < 0.0 {
            return Err(ModelError::NegativeDamping(drag_q));
        }
        if drag_q == 0.0 {
            return Self::new(heave, lag, delay, tc);
        }
        let tangent = HeaveModel {
            f: heave.f + 2.0 * drag_q * v_lin.abs(),
            ..*heave
        };
        let mut model = Self::new(&tangent, lag, delay, tc)?;
        model.drag = Some(QuadraticDrag {
            m_z: heave.m_z,
            f: heave.f,
            c: drag_q,
        });
        Ok(model)
    }

    /// Dead time in control periods.
    pub fn delay_steps(&self) -> usize {
        self.delay_steps
    }

    /// Thruster lag [s] (0: none).
    pub fn lag(&self) -> f64 {
        self.lag
    }

    /// Control period [s].
    pub fn tc(&self) -> f64 {
        self.tc
    }

    /// Number of plant states (2 without lag, 3 with).
    pub fn states(&self) -> usize {
        self.a.nrows()
    }

    /// State transition, input and disturbance columns of one period.
    pub fn matrices(&self) -> (&DMatrix<f64>, &DVector<f64>, &DVector<f64>) {
        (&self.a, &self.b, &self.bw)
    }

    /// Depth response y(k+1..k+p) to a unit command step from step k on, from rest (zero for the
    /// first `nd` steps): column j of Su is this shifted down by j.
    pub fn step_response(&self, p: usize) -> Vec<f64> {
        let n = self.states();
        let mut x = DVector::<f64>::zeros(n);
        let mut out = Vec::with_capacity(p);
        for i in 0..p {
            let u = if i >= self.delay_steps { 1.0 } else { 0.0 };
            x = &self.a * &x + &self.b * u;
            out.push(x[0]);
        }
        out
    }

    /// Depth response y(k+1..k+p) to a unit disturbance force held from step k on, from rest: a
    /// push acts at once, without the thrust's lag and dead time.
    pub fn disturbance_response(&self, p: usize) -> Vec<f64> {
        let mut x = DVector::<f64>::zeros(self.states());
        (0..p)
            .map(|_| {
                x = &self.a * &x + &self.bw;
                x[0]
            })
            .collect()
    }

    /// Free response y(k+1..k+p) into `out`: from `state`, with `in_flight` the commands sent
    /// and not yet acting (oldest first, length `nd`), then `u_prev` held, and the disturbance
    /// held. Allocation-free.
    pub fn free_response(
        &self,
        state: &PredictionState,
        in_flight: &[f64],
        u_prev: f64,
        out: &mut [f64],
    ) {
        if let Some(drag) = self.drag {
            self.free_response_with_drag(&drag, state, in_flight, u_prev, out);
            return;
        }
        // Fixed 3-state arrays (a 2-state model padded with zeros, which adds exact zeros): the
        // loop unrolls with no bounds checks or slice copies. It was a third of the step.
        let n = self.states();
        let mut a = [[0.0; 3]; 3];
        let (mut b, mut bw) = ([0.0; 3], [0.0; 3]);
        for (r, row) in a.iter_mut().enumerate().take(n) {
            b[r] = self.b[r];
            bw[r] = self.bw[r] * state.disturbance;
            for (c, v) in row.iter_mut().enumerate().take(n) {
                *v = self.a[(r, c)];
            }
        }
        let mut x = [
            state.depth,
            state.speed,
            if n == 3 { state.thrust } else { 0.0 },
        ];
        for (i, o) in out.iter_mut().enumerate() {
            let u = in_flight.get(i).copied().unwrap_or(u_prev);
            let mut next = [0.0; 3];
            for r in 0..3 {
                let mut acc = b[r] * u + bw[r];
                for c in 0..3 {
                    acc += a[r][c] * x[c];
                }
                next[r] = acc;
            }
            x = next;
            *o = x[0];
        }
    }

    /// The free response with quadratic drag: the lagged thrust exactly, the speed semi-implicitly
    /// (stable however strong the drag), [`DRAG_SUBSTEPS`] per period.
    fn free_response_with_drag(
        &self,
        drag: &QuadraticDrag,
        state: &PredictionState,
        in_flight: &[f64],
        u_prev: f64,
        out: &mut [f64],
    ) {
        let h = self.tc / DRAG_SUBSTEPS as f64;
        let decay = if self.lag > 0.0 {
            (-h / self.lag).exp()
        } else {
            0.0
        };
        // Mean of the lagged thrust over a substep, as a fraction of (thrust - u).
        let mean_rest = if self.lag > 0.0 {
            self.lag / h * (1.0 - decay)
        } else {
            0.0
        };
        let (mut z, mut v) = (state.depth, state.speed);
        // Without lag `decay` and `mean_rest` are 0: the command acts at once.
        let mut thrust = state.thrust;
        // h / m_z once: two of the three divisions per substep were on the speed's dependency
        // chain, and this loop was 44 % of a tune run on a quadratic-drag model.
        let hm = h / drag.m_z;
        for (i, o) in out.iter_mut().enumerate() {
            let u = in_flight.get(i).copied().unwrap_or(u_prev);
            for _ in 0..DRAG_SUBSTEPS {
                let force = u + (thrust - u) * mean_rest;
                thrust = u + (thrust - u) * decay;
                let damping = drag.f + drag.c * v.abs();
                let v_new = (v + hm * (force + state.disturbance)) / (1.0 + hm * damping);
                z += 0.5 * h * (v + v_new);
                v = v_new;
            }
            *o = z;
        }
    }
}

/// The thrust acting on the vehicle, reconstructed from the commands sent: the dead time and the
/// first-order lag applied to the command history, exactly in continuous time, so the estimator
/// sees the force that acts between two depth samples whatever their spacing.
#[derive(Debug, Clone)]
pub struct ThrustTracker {
    lag: f64,
    delay: f64,
    /// Commands with the vehicle time they were sent, oldest first; the first entry is the one in
    /// force at `t` (after the dead time).
    commands: std::collections::VecDeque<(f64, f64)>,
    /// Thrust acting at `t` [N].
    thrust: f64,
    /// Time the thrust is known for [s].
    t: Option<f64>,
}

impl ThrustTracker {
    /// A tracker for thruster lag `lag` [s] and dead time `delay` [s].
    pub fn new(lag: f64, delay: f64) -> Self {
        Self {
            lag: if lag >= MIN_LAG { lag } else { 0.0 },
            delay: delay.max(0.0),
            commands: std::collections::VecDeque::with_capacity(64),
            thrust: 0.0,
            t: None,
        }
    }

    /// Starts over with `u` acting (and commanded) since before `t`.
    pub fn reset(&mut self, t: f64, u: f64) {
        self.commands.clear();
        self.commands.push_back((f64::NEG_INFINITY, u));
        self.thrust = u;
        self.t = Some(t);
    }

    /// Records that `u` was commanded at vehicle time `t`.
    pub fn command(&mut self, t: f64, u: f64) {
        if self.t.is_none() {
            self.reset(t, u);
            return;
        }
        if let Some(&(last_t, _)) = self.commands.back() {
            if t < last_t {
                return;
            }
        }
        // Bounded: a command older than the dead time that has a successor can be folded in.
        if self.commands.len() >= 1024 {
            self.commands.pop_front();
        }
        self.commands.push_back((t, u));
    }

    /// Advances to `t` and returns the mean thrust over the interval since the last call [N]
    /// (the constant force that moves the vehicle as the real one did).
    pub fn advance(&mut self, t: f64) -> f64 {
        let Some(t0) = self.t else {
            return self.thrust;
        };
        if t <= t0 {
            return self.thrust;
        }
        let mut now = t0;
        let mut integral = 0.0;
        while now < t {
            // Command acting at `now` (after the dead time) and when the next one takes over.
            while self.commands.len() > 1 && self.commands[1].0 + self.delay <= now {
                self.commands.pop_front();
            }
            let u = self.commands.front().map_or(0.0, |c| c.1);
            let until = self
                .commands
                .get(1)
                .map_or(t, |c| (c.0 + self.delay).min(t))
                .max(now);
            let h = until - now;
            if h <= 0.0 {
                break;
            }
            if self.lag > 0.0 {
                let decay = (-h / self.lag).exp();
                integral += u * h + (self.thrust - u) * self.lag * (1.0 - decay);
                self.thrust = u + (self.thrust - u) * decay;
            } else {
                integral += u * h;
                self.thrust = u;
            }
            now = until;
        }
        self.t = Some(t);
        integral / (t - t0)
    }

    /// Thrust acting at the last advanced time [N].
    pub fn thrust(&self) -> f64 {
        self.thrust
    }

    /// The last `n` commands sent (oldest first) into `out`, padded at the front with the oldest
    /// known one: the commands in flight over the dead time.
    pub fn last_commands(&self, out: &mut [f64]) {
        let n = out.len();
        let len = self.commands.len();
        for (i, o) in out.iter_mut().enumerate() {
            let back = n - i; // 1 = newest
            *o = if back <= len {
                self.commands[len - back].1
            } else {
                self.commands.front().map_or(0.0, |c| c.1)
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::model::HeaveModel;

    fn uvic() -> HeaveModel {
        HeaveModel::uvic1()
    }

    /// A heave model with linear damping only.
    fn linear(m_z: f64, f: f64) -> HeaveModel {
        HeaveModel { m_z, f, f_q: 0.0 }
    }

    #[test]
    fn without_lag_and_delay_it_is_the_papers_zoh_model() {
        let tc = 1.0 / 6.0;
        let aug = AugmentedModel::new(&uvic(), 0.0, 0.0, tc).unwrap();
        let paper = uvic().discretize(tc, 0.0).unwrap();
        let (a, b, _) = aug.matrices();
        for r in 0..2 {
            assert!((b[r] - paper.b[r]).abs() < 1e-12 * paper.b[r].abs().max(1e-9));
            for c in 0..2 {
                assert!((a[(r, c)] - paper.a[(r, c)]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn step_response_is_delayed_and_lag_slows_it() {
        let tc = 0.05;
        let plain = AugmentedModel::new(&uvic(), 0.0, 0.0, tc).unwrap();
        let lagged = AugmentedModel::new(&uvic(), 0.3, 0.1, tc).unwrap();
        assert_eq!(lagged.delay_steps(), 2);
        let (sp, sl) = (plain.step_response(40), lagged.step_response(40));
        assert_eq!(sl[0], 0.0);
        assert_eq!(sl[1], 0.0);
        assert!(sl[2] > 0.0);
        for i in 2..40 {
            assert!(sl[i] < sp[i], "lag must slow the response at step {i}");
        }
    }

    #[test]
    fn free_response_matches_a_fine_simulation_with_lag_delay_and_disturbance() {
        let heave = linear(20.0, 60.0);
        let (lag, tc) = (0.3, 0.04);
        let aug = AugmentedModel::new(&heave, lag, 0.08, tc).unwrap();
        let start = state(1.0, 0.05, 4.0, -3.0);
        let (out, fine) = free_and_fine(&aug, &heave, 0.0, &start, &[6.0, -2.0], 1.5, 30);
        for (i, (o, z)) in out.iter().zip(&fine).enumerate() {
            assert!((o - z).abs() < 1e-5, "step {i}: {o} vs {z}");
        }
    }

    fn state(depth: f64, speed: f64, thrust: f64, disturbance: f64) -> PredictionState {
        PredictionState {
            depth,
            speed,
            thrust,
            disturbance,
        }
    }

    /// `aug`'s free response over `steps` periods, and the depth at the end of each period by
    /// Euler at 10 us of `heave` with drag `(f + c|v|) v` and `aug`'s lag and period.
    fn free_and_fine(
        aug: &AugmentedModel,
        heave: &HeaveModel,
        c: f64,
        start: &PredictionState,
        in_flight: &[f64],
        u_prev: f64,
        steps: usize,
    ) -> (Vec<f64>, Vec<f64>) {
        let mut out = vec![0.0; steps];
        aug.free_response(start, in_flight, u_prev, &mut out);
        let (lag, tc) = (aug.lag(), aug.tc());
        let (mut z, mut v, mut f) = (start.depth, start.speed, start.thrust);
        let h = 1e-5;
        let per = (tc / h).round() as usize;
        let fine = (0..steps)
            .map(|i| {
                let u = in_flight.get(i).copied().unwrap_or(u_prev);
                for _ in 0..per {
                    let acc = (f + start.disturbance - (heave.f + c * v.abs()) * v) / heave.m_z;
                    z += v * h;
                    v += acc * h;
                    f += (u - f) / lag * h;
                }
                z
            })
            .collect();
        (out, fine)
    }

    #[test]
    fn free_response_with_quadratic_drag_matches_a_fine_simulation() {
        // BlueROV2-like: light, almost all drag quadratic, moving fast with a lagging thrust.
        let heave = linear(6.0, 2.0);
        let (c, lag, tc) = (66.0, 0.05, 0.05);
        // Linearised at 0.5 m/s for the QP; the free response must not depend on that.
        let aug = AugmentedModel::with_quadratic_drag(&heave, c, 0.5, lag, 0.1, tc).unwrap();
        assert_eq!(aug.delay_steps(), 2);
        let start = state(1.2, 0.9, 60.0, -0.6);
        let in_flight = [40.0, -20.0];
        let (out, fine) = free_and_fine(&aug, &heave, c, &start, &in_flight, -5.0, 40);
        for (i, (o, z)) in out.iter().zip(&fine).enumerate() {
            assert!((o - z).abs() < 1e-3, "step {i}: {o} vs {z}");
        }
        // The linear model at rest thinks the vehicle coasts much further.
        let linear = AugmentedModel::new(&heave, lag, 0.1, tc).unwrap();
        let mut coast = vec![0.0; 40];
        linear.free_response(&start, &in_flight, -5.0, &mut coast);
        assert!(coast[39] - out[39] > 0.3, "{} vs {}", coast[39], out[39]);
    }

    #[test]
    fn free_response_with_drag_equals_the_integration_with_its_divisions_within_round_off() {
        let heave = linear(7.97, 0.1);
        let (c, lag, tc) = (63.0, 0.075, 0.02);
        let aug = AugmentedModel::with_quadratic_drag(&heave, c, 0.35, lag, 0.04, tc).unwrap();
        let start = state(1.3, -0.7, -40.0, 2.5);
        let in_flight = [60.0, -80.0];
        let mut out = vec![0.0; 200];
        aug.free_response(&start, &in_flight, 25.0, &mut out);
        // The integration as first written: (v + h (F + w) / m) / (1 + h (f + c|v|) / m).
        let h = tc / DRAG_SUBSTEPS as f64;
        let decay = (-h / lag).exp();
        let mean_rest = lag / h * (1.0 - decay);
        let (mut z, mut v, mut thrust) = (start.depth, start.speed, start.thrust);
        for (i, o) in out.iter().enumerate() {
            let u = in_flight.get(i).copied().unwrap_or(25.0);
            for _ in 0..DRAG_SUBSTEPS {
                let force = u + (thrust - u) * mean_rest;
                thrust = u + (thrust - u) * decay;
                let damping = heave.f + c * v.abs();
                let v_new = (v + h * (force + start.disturbance) / heave.m_z)
                    / (1.0 + h * damping / heave.m_z);
                z += 0.5 * h * (v + v_new);
                v = v_new;
            }
            assert!(
                (o - z).abs() <= 1e-12 * (1.0 + z.abs()),
                "step {i}: {o} vs {z}"
            );
        }
    }

    #[test]
    fn quadratic_drag_linearises_the_step_response_at_the_given_speed() {
        let heave = linear(6.0, 2.0);
        let at_rest = AugmentedModel::with_quadratic_drag(&heave, 66.0, 0.0, 0.05, 0.1, 0.05);
        let plain = AugmentedModel::new(&heave, 0.05, 0.1, 0.05).unwrap();
        assert_eq!(
            at_rest.unwrap().step_response(30),
            plain.step_response(30),
            "no drag at rest: the linear model"
        );
        let fast = AugmentedModel::with_quadratic_drag(&heave, 66.0, -0.8, 0.05, 0.1, 0.05)
            .unwrap()
            .step_response(30);
        let tangent = AugmentedModel::new(
            &HeaveModel {
                f: 2.0 + 2.0 * 66.0 * 0.8,
                ..heave
            },
            0.05,
            0.1,
            0.05,
        )
        .unwrap()
        .step_response(30);
        assert_eq!(fast, tangent, "the tangent at |v|, whichever the sign");
        // Without drag it is exactly the linear model, free response included.
        let none = AugmentedModel::with_quadratic_drag(&heave, 0.0, 0.7, 0.05, 0.1, 0.05);
        assert_eq!(none.unwrap(), plain);
        for (c, v) in [(-1.0, 0.0), (f64::NAN, 0.0), (66.0, f64::INFINITY)] {
            assert!(AugmentedModel::with_quadratic_drag(&heave, c, v, 0.05, 0.1, 0.05).is_err());
        }
    }

    #[test]
    fn tracker_applies_delay_and_lag_and_averages_the_interval() {
        let mut tr = ThrustTracker::new(0.2, 0.1);
        tr.reset(0.0, 0.0);
        tr.command(0.0, 10.0);
        // Nothing acts before the dead time.
        assert_eq!(tr.advance(0.1), 0.0);
        let mean = tr.advance(0.3);
        let expect_end = 10.0 * (1.0 - (-1.0f64).exp());
        assert!((tr.thrust() - expect_end).abs() < 1e-9);
        let expect_mean = 10.0 - 10.0 * 0.2 * (1.0 - (-1.0f64).exp()) / 0.2;
        assert!((mean - expect_mean).abs() < 1e-9, "{mean} vs {expect_mean}");
        let mut last = [0.0; 3];
        tr.command(0.3, 5.0);
        tr.last_commands(&mut last);
        assert_eq!(last, [10.0, 10.0, 5.0]);
    }
}

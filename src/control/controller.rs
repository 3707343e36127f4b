//! One depth control step, assembled from the pure control core: estimator -> reference (with
//! look-ahead, preview or online N) -> weight alpha(e) -> constrained MPC. Time comes in as vehicle
//! time; nothing here reads a clock.

use crate::control::augmented::{AugmentedModel, PredictionState, ThrustTracker};
use crate::control::estimator::{
    DifferencingEstimator, EstimatorError, HeaveEstimator, KalmanConfig, KalmanEstimator,
};
use crate::control::model::{DiscreteModel, HeaveModel};
use crate::control::mpc::{Mpc, MpcConfig, MpcError, SolveStatus};
use crate::control::reference::{
    build_reference, AdapterConfig, DepthProfile, LookAheadAdapter, ReferenceError, ReferenceMode,
};
use crate::control::weight::{AlphaSchedule, WeightError};
use crate::params::{EstimatorKind, Params, PredictionKind};

/// Why the controller could not be built or could not step.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControllerError {
    /// The estimator refused its configuration.
    #[error("estimator: {0}")]
    Estimator(#[from] EstimatorError),
    /// The model parameters do not discretise.
    #[error("model: {0}")]
    Model(String),
    /// The MPC refused its configuration or its inputs.
    #[error("mpc: {0}")]
    Mpc(#[from] MpcError),
    /// The weight schedule refused its parameters.
    #[error("weight: {0}")]
    Weight(#[from] WeightError),
    /// The reference could not be built (non-finite profile).
    #[error("reference: {0}")]
    Reference(#[from] ReferenceError),
    /// No depth estimate yet.
    #[error("no depth estimate yet")]
    NoEstimate,
}

/// A depth sample further than this from the last one, beyond what the vehicle can move in the
/// time between them, is a spike [m].
pub const SPIKE_MARGIN: f64 = 0.15;
/// Heave speed no vehicle of this class reaches [m/s] (UVIC-I: 0.15 m/s; BlueROV2: ~1 m/s).
pub const SPIKE_SPEED: f64 = 1.5;
/// Refusals in a row after which a jump is taken as real.
pub const SPIKE_MAX_REJECTS: u32 = 5;

/// Why a depth sample was refused.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SampleError {
    /// NaN, infinite or out of time order.
    #[error("{0}")]
    Estimator(#[from] EstimatorError),
    /// A jump no vehicle can make: a sensor spike.
    #[error("depth jumped {jump:.2} m: a sensor spike")]
    Spike {
        /// Size of the jump [m].
        jump: f64,
    },
}

/// The estimate the controller works from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Vehicle time of the last accepted sample [s].
    pub t: f64,
    /// Depth [m].
    pub depth: f64,
    /// Heave speed [m/s, + down].
    pub speed: f64,
    /// Disturbance force [N, + down], from estimators that have one (Kalman).
    pub disturbance: Option<f64>,
}

/// What one control step produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// Vehicle time of the step [s].
    pub t: f64,
    /// Estimated depth and speed used.
    pub estimate: Estimate,
    /// Desired depth at t (before look-ahead).
    pub z_d: f64,
    /// First reference value handed to the MPC.
    pub z_ref: f64,
    /// Thrust to apply [N, + down].
    pub u: f64,
    /// Weight used.
    pub alpha: f64,
    /// Look-ahead steps used.
    pub n: usize,
    /// How the QP ended.
    pub status: SolveStatus,
}

enum Estimator {
    Differencing(DifferencingEstimator),
    // Boxed: the filter's matrices would make every controller as large as the biggest variant.
    Kalman(Box<KalmanEstimator>),
}

impl Estimator {
    fn as_dyn(&mut self) -> &mut dyn HeaveEstimator {
        match self {
            Estimator::Differencing(e) => e,
            Estimator::Kalman(e) => e.as_mut(),
        }
    }
}

/// What the MPC predicts with.
enum Prediction {
    /// The paper's integrator-embedded model, fed `[depth, speed]`.
    Paper,
    /// Lag, dead time and disturbance (MPC_MODEL 1): the free response is computed here.
    Augmented(Box<AugmentedPrediction>),
}

/// Heave speeds [m/s] at which the step response is linearised when there is quadratic drag
/// (MDL_DRAGQ): each step uses the MPC of the one nearest the estimated speed.
const DRAG_SPEEDS: [f64; 7] = [0.0, 0.1, 0.2, 0.35, 0.5, 0.7, 1.0];

struct AugmentedPrediction {
    model: AugmentedModel,
    /// Quadratic drag [N s^2/m^2], taken out of the force the estimator sees so that its
    /// disturbance is not the drag of the moment.
    drag_q: f64,
    /// With quadratic drag, the MPC of each of [`DRAG_SPEEDS`]; the active one is moved out to
    /// `DepthController::mpc` (None here). Empty without drag.
    bands: Vec<Option<Mpc>>,
    active: usize,
    /// The thrust acting on the vehicle, from the commands sent.
    tracker: ThrustTracker,
    /// Scratch: commands in flight over the dead time.
    in_flight: Vec<f64>,
    /// Scratch: free response over the horizon.
    free: Vec<f64>,
}

/// Estimator, reference, weight and MPC for one parameter set. Rebuilt when a parameter that
/// shapes the prediction changes; everything per step works in preallocated buffers.
pub struct DepthController {
    tc: f64,
    mpc: Mpc,
    prediction: Prediction,
    schedule: AlphaSchedule,
    reference_mode: ReferenceMode,
    /// How late the depth reading is [s]: the reference is drawn this much earlier, so the
    /// predicted reading tracks the profile as late as it sees the vehicle.
    reading_delay: f64,
    adapter: Option<LookAheadAdapter>,
    estimator: Estimator,
    reference: Vec<f64>,
    estimate: Option<Estimate>,
    /// Newest sample not yet given to a differencing estimator.
    pending_sample: Option<(f64, f64)>,
    /// Consecutive samples refused as spikes.
    spike_rejects: u32,
    next_step: Option<f64>,
    u: f64,
}

impl DepthController {
    /// Builds the controller from the parameters; `u_limit` is the thrust the vehicle can give at
    /// its current pilot gain (the MPC uses the smaller of it and MPC_U_MAX).
    pub fn new(params: &Params, u_limit: f64) -> Result<Self, ControllerError> {
        let model = HeaveModel {
            m_z: params.mdl_mz,
            f: params.mdl_f,
            f_q: params.mdl_fq,
        };
        let cfg = mpc_config(params, u_limit);
        let (mut mpc, prediction) = match params.mpc_model {
            PredictionKind::Paper => {
                let discrete: DiscreteModel = model
                    .discretize(params.mpc_tc, 0.0)
                    .map_err(|e| ControllerError::Model(e.to_string()))?;
                (Mpc::new(&discrete, cfg)?, Prediction::Paper)
            }
            PredictionKind::Augmented => {
                let build = |v_lin: f64| {
                    AugmentedModel::with_quadratic_drag(
                        &model,
                        params.mdl_dragq,
                        v_lin,
                        params.mdl_lag,
                        params.mdl_delay,
                        params.mpc_tc,
                    )
                    .map_err(|e| ControllerError::Model(e.to_string()))
                };
                // The envelope's margin against a push: it acts at once, not as the lagged,
                // delayed thrust does, and is seen one sample after the reading shows it.
                let seen_after = 1 + (reading_delay(params) / params.mpc_tc).round() as usize;
                let mpc_of = |model: &AugmentedModel| -> Result<Mpc, ControllerError> {
                    let mut mpc = Mpc::from_step_response(&model.step_response(cfg.p), cfg)?;
                    mpc.set_push_response(&model.disturbance_response(cfg.p), seen_after)?;
                    Ok(mpc)
                };
                let aug = build(0.0)?;
                let mpc = mpc_of(&aug)?;
                let mut bands = Vec::new();
                if params.mdl_dragq > 0.0 {
                    bands.push(None);
                    for &v_lin in &DRAG_SPEEDS[1..] {
                        let mut band = mpc_of(&build(v_lin)?)?;
                        band.set_qp_iteration_limit(qp_iteration_limit(params, &band));
                        bands.push(Some(band));
                    }
                }
                let prediction = Prediction::Augmented(Box::new(AugmentedPrediction {
                    drag_q: params.mdl_dragq,
                    bands,
                    active: 0,
                    tracker: ThrustTracker::new(aug.lag(), aug.delay_steps() as f64 * aug.tc()),
                    in_flight: vec![0.0; aug.delay_steps()],
                    free: vec![0.0; cfg.p],
                    model: aug,
                }));
                (mpc, prediction)
            }
        };
        mpc.set_qp_iteration_limit(qp_iteration_limit(params, &mpc));
        let schedule = alpha_schedule(params)?;
        let reference_mode = ReferenceMode::from_params(params.ref_preview, params.ref_lookahead_n);
        let adapter = if params.ref_n_adapt {
            let cfg = AdapterConfig::new(params.mpc_tc, 0, 200.min(params.prediction_steps() * 2));
            Some(
                LookAheadAdapter::new(cfg, params.ref_lookahead_n)
                    .map_err(|e| ControllerError::Model(e.to_string()))?,
            )
        } else {
            None
        };
        let stale_after = params.fs_depth_timeout;
        let estimator = match params.est_mode {
            EstimatorKind::Differencing => {
                Estimator::Differencing(DifferencingEstimator::new(stale_after)?)
            }
            EstimatorKind::Kalman => {
                let mut config = KalmanConfig::from_model(&model);
                config.sigma_depth = params.est_depth_noise;
                // EST_ACC_NOISE is the spread of unmodelled acceleration over one control
                // period; as a force PSD that is (m_z sigma_a)^2 Tc.
                config.q_force = (model.m_z * params.est_acc_noise).powi(2) * params.mpc_tc;
                config.q_disturbance = params.est_dist_noise.powi(2);
                config.stale_after = stale_after;
                Estimator::Kalman(Box::new(KalmanEstimator::new(config)?))
            }
        };
        Ok(Self {
            tc: params.mpc_tc,
            mpc,
            prediction,
            schedule,
            reference_mode,
            reading_delay: reading_delay(params),
            adapter,
            estimator,
            reference: vec![0.0; params.prediction_steps()],
            estimate: None,
            pending_sample: None,
            spike_rejects: 0,
            next_step: None,
            u: 0.0,
        })
    }

    /// Applies the parameters that need no rebuild, keeping the estimator's state and the MPC's
    /// prediction: thrust and slew limits (also after a pilot-gain change moves `u_limit`), the
    /// depth envelope, the QP iteration bound, the weight schedule and the reference mode. Every
    /// other parameter the controller reads is flagged `rebuild` in the table. On an error
    /// nothing is changed.
    pub fn retune(&mut self, params: &Params, u_limit: f64) -> Result<(), ControllerError> {
        let schedule = alpha_schedule(params)?;
        let cfg = mpc_config(params, u_limit);
        self.mpc.set_limits(cfg.u_max, cfg.du_max, cfg.max_depth)?;
        self.mpc
            .set_qp_iteration_limit(qp_iteration_limit(params, &self.mpc));
        if let Prediction::Augmented(aug) = &mut self.prediction {
            for mpc in aug.bands.iter_mut().flatten() {
                mpc.set_limits(cfg.u_max, cfg.du_max, cfg.max_depth)?;
                mpc.set_qp_iteration_limit(qp_iteration_limit(params, mpc));
            }
        }
        self.schedule = schedule;
        let reference_mode = ReferenceMode::from_params(params.ref_preview, params.ref_lookahead_n);
        if reference_mode.lookahead_steps() != self.reference_mode.lookahead_steps() {
            // A look-ahead set from the ground station restarts the online adaptation there.
            if let Some(adapter) = &mut self.adapter {
                adapter.reset(reference_mode.lookahead_steps());
            }
        }
        self.reference_mode = reference_mode;
        self.reading_delay = reading_delay(params);
        Ok(())
    }

    /// Takes one depth sample. The Kalman filter takes every sample (with the thrust commanded
    /// last); differencing, as the paper does it, takes one per control period, because
    /// differencing 3 mm noise over a 20 ms sample gap would give 0.2 m/s of speed noise.
    pub fn observe(&mut self, t: f64, depth: f64) -> Result<(), SampleError> {
        if !(t.is_finite() && depth.is_finite()) {
            return Err(EstimatorError::NonFinite {
                t,
                depth,
                u: self.u,
            }
            .into());
        }
        self.gate_spike(t, depth)?;
        match self.estimator {
            Estimator::Kalman(_) => self.feed(t, depth)?,
            Estimator::Differencing(_) if self.estimate.is_none() => self.feed(t, depth)?,
            Estimator::Differencing(_) => {
                if self.pending_sample.is_some_and(|(last, _)| t <= last)
                    || self.estimate.is_some_and(|e| t <= e.t)
                {
                    return Err(EstimatorError::NonMonotonicTime {
                        t,
                        previous: self.estimate.map_or(t, |e| e.t),
                    }
                    .into());
                }
                self.pending_sample = Some((t, depth));
            }
        }
        Ok(())
    }

    /// Refuses a sample that jumps further from the last accepted one than the vehicle can move
    /// (a sensor spike). A jump that persists is real (a new depth source, a moved sensor): after
    /// [`SPIKE_MAX_REJECTS`] refusals in a row the sample is taken.
    fn gate_spike(&mut self, t: f64, depth: f64) -> Result<(), SampleError> {
        let last = self
            .pending_sample
            .or(self.estimate.map(|e| (e.t, e.depth)));
        let Some((last_t, last_depth)) = last else {
            return Ok(());
        };
        let jump = (depth - last_depth).abs();
        let plausible = SPIKE_MARGIN + SPIKE_SPEED * (t - last_t).abs();
        if jump > plausible && self.spike_rejects < SPIKE_MAX_REJECTS {
            self.spike_rejects += 1;
            return Err(SampleError::Spike { jump });
        }
        self.spike_rejects = 0;
        Ok(())
    }

    fn feed(&mut self, t: f64, depth: f64) -> Result<(), EstimatorError> {
        // The force that moved the vehicle since the last sample: the command itself for the
        // paper's model, the lagged and delayed thrust for the augmented one.
        let force = match &mut self.prediction {
            Prediction::Paper => self.u,
            Prediction::Augmented(aug) => {
                let v = self.estimate.map_or(0.0, |e| e.speed);
                aug.tracker.advance(t) - aug.drag_q * v * v.abs()
            }
        };
        let e = self.estimator.as_dyn().update(t, depth, force)?;
        self.estimate = Some(Estimate {
            t,
            depth: e.depth,
            speed: e.speed,
            disturbance: e.disturbance,
        });
        Ok(())
    }

    /// Hands a waiting sample to a differencing estimator (at a control step).
    fn take_pending(&mut self) {
        if let Some((t, depth)) = self.pending_sample.take() {
            // Validated in `observe`; a refusal leaves the previous estimate in place.
            let _ = self.feed(t, depth);
        }
    }

    /// The latest estimate (for differencing: as of the last control step or first sample).
    pub fn estimate(&self) -> Option<Estimate> {
        self.estimate
    }

    /// Time of the newest accepted sample.
    pub fn last_sample_time(&self) -> Option<f64> {
        self.pending_sample
            .map(|(t, _)| t)
            .or(self.estimate.map(|e| e.t))
    }

    /// Whether vehicle time `t` has reached the next control step.
    pub fn is_due(&self, t: f64) -> bool {
        match self.next_step {
            None => true,
            // A millisecond of slack: time_boot_ms is quantised.
            Some(next) => t >= next - 1e-3,
        }
    }

    fn advance_schedule(&mut self, t: f64) {
        self.next_step = Some(match self.next_step {
            Some(next) if t - next < self.tc => next + self.tc,
            _ => t + self.tc,
        });
    }

    /// Bumpless entry: the MPC continues from the current estimate and thrust `u_now`.
    pub fn reset(&mut self, u_now: f64) {
        let u_now = if u_now.is_finite() { u_now } else { 0.0 };
        if let Some(e) = self.estimate {
            // Non-finite values never reach here: the estimator refuses them.
            let _ = self.mpc.reset([e.depth, e.speed], u_now);
        }
        if let Some(adapter) = &mut self.adapter {
            adapter.reset(self.reference_mode.lookahead_steps());
        }
        self.u = u_now;
    }

    /// The thrust last commanded [N].
    pub fn last_u(&self) -> f64 {
        self.u
    }

    /// The reference the last step handed to the MPC, one value per control period [m].
    pub fn reference(&self) -> &[f64] {
        &self.reference
    }

    /// Records that the vehicle is being driven by something else (pilot, neutral) with thrust
    /// `u`, so the estimator's model input stays right and the next entry is bumpless.
    pub fn track_external(&mut self, t: f64, u: f64) {
        self.take_pending();
        self.u = if u.is_finite() { u } else { 0.0 };
        if let Prediction::Augmented(aug) = &mut self.prediction {
            aug.tracker.command(t, self.u);
        }
        self.advance_schedule(t);
    }

    /// One control step at vehicle time `t`, tracking `profile`. On error the previous thrust is
    /// kept and nothing else changes.
    pub fn step(
        &mut self,
        t: f64,
        profile: &dyn DepthProfile,
    ) -> Result<StepOutcome, ControllerError> {
        self.take_pending();
        let estimate = self.estimate.ok_or(ControllerError::NoEstimate)?;
        let mode = match &self.adapter {
            Some(adapter) => self.reference_mode_with(adapter.n()),
            None => self.reference_mode,
        };
        let z_d = profile.depth_at(t);
        let z_ref = build_reference(
            profile,
            mode,
            t - self.reading_delay,
            self.tc,
            &mut self.reference,
        )?;
        if !z_d.is_finite() {
            return Err(ReferenceError::NonFiniteProfile { t, value: z_d }.into());
        }
        let alpha = self.schedule.alpha(z_ref - estimate.depth);
        let out = match &mut self.prediction {
            Prediction::Paper => {
                self.mpc
                    .step([estimate.depth, estimate.speed], &self.reference, alpha)?
            }
            Prediction::Augmented(aug) => {
                if !aug.bands.is_empty() {
                    let band = nearest_speed_band(estimate.speed);
                    if band != aug.active {
                        if let Some(next) = aug.bands[band].take() {
                            aug.bands[aug.active] = Some(std::mem::replace(&mut self.mpc, next));
                            aug.active = band;
                            // Finite: the estimator refuses non-finite samples.
                            let _ = self.mpc.reset([estimate.depth, estimate.speed], self.u);
                        }
                    }
                }
                let state = PredictionState {
                    depth: estimate.depth,
                    speed: estimate.speed,
                    thrust: aug.tracker.thrust(),
                    disturbance: estimate.disturbance.unwrap_or(0.0),
                };
                aug.tracker.last_commands(&mut aug.in_flight);
                aug.model
                    .free_response(&state, &aug.in_flight, self.u, &mut aug.free);
                let out = self.mpc.step_free(&aug.free, &self.reference, alpha)?;
                aug.tracker.command(t, out.u);
                out
            }
        };
        if let Some(adapter) = &mut self.adapter {
            // A refused sample only skips one adaptation update.
            let _ = adapter.update(t, estimate.depth, profile);
        }
        self.u = out.u;
        self.advance_schedule(t);
        Ok(StepOutcome {
            t,
            estimate,
            z_d,
            z_ref,
            u: out.u,
            alpha,
            n: mode.lookahead_steps(),
            status: out.status,
        })
    }

    fn reference_mode_with(&self, n: usize) -> ReferenceMode {
        match self.reference_mode {
            // Online adaptation turns the setpoint mode into look-ahead with the adapted N.
            ReferenceMode::Setpoint => ReferenceMode::LookAhead { n },
            other => other.with_lookahead(n),
        }
    }
}

/// The part of the modelled dead time that is the depth reading's own delay (MDL_SENS_DELAY, at
/// most MDL_DELAY; MPC_MODEL 1 only). The prediction is of the reading, which shows the vehicle
/// that late: compared with z_d(t + i Tc) it would put the vehicle that far ahead of the profile.
fn reading_delay(params: &Params) -> f64 {
    match params.mpc_model {
        PredictionKind::Paper => 0.0,
        PredictionKind::Augmented => params.mdl_sens_delay.clamp(0.0, params.mdl_delay.max(0.0)),
    }
}

/// Index of the entry of [`DRAG_SPEEDS`] nearest to |speed|.
fn nearest_speed_band(speed: f64) -> usize {
    let s = speed.abs();
    let mut best = 0;
    for (i, v) in DRAG_SPEEDS.iter().enumerate() {
        if (v - s).abs() < (DRAG_SPEEDS[best] - s).abs() {
            best = i;
        }
    }
    best
}

/// The weight schedule of MPC_ALPHA_MODE, MPC_ALPHA, MPC_E1 and MPC_E2.
fn alpha_schedule(params: &Params) -> Result<AlphaSchedule, ControllerError> {
    Ok(AlphaSchedule::from_params(
        params.mpc_alpha_scheduled,
        params.mpc_alpha,
        params.mpc_e1,
        params.mpc_e2,
    )?)
}

/// MPC_QP_ITER, or the solver's own bound for this problem size when it is 0.
fn qp_iteration_limit(params: &Params, mpc: &Mpc) -> u32 {
    match params.mpc_qp_iter {
        0 => mpc.solver().default_iteration_limit(),
        n => n as u32,
    }
}

fn mpc_config(params: &Params, u_limit: f64) -> MpcConfig {
    let u_max = params.mpc_u_max.min(u_limit).max(0.1);
    MpcConfig {
        p: params.prediction_steps(),
        m: params.control_steps(),
        u_max,
        du_max: params.mpc_du_max,
        max_depth: params.mpc_envelope.then_some(params.dp_max_depth),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::ParamStore;

    #[test]
    fn the_speed_band_is_the_nearest_linearisation_speed_either_way() {
        assert_eq!(nearest_speed_band(0.0), 0);
        assert_eq!(nearest_speed_band(0.04), 0);
        assert_eq!(nearest_speed_band(-0.8), 5);
        assert_eq!(nearest_speed_band(0.8), 5);
        assert_eq!(nearest_speed_band(3.0), DRAG_SPEEDS.len() - 1);
    }

    #[test]
    fn the_qp_iteration_bound_comes_from_mpc_qp_iter_and_retunes_in_place() {
        let mut store = ParamStore::new();
        let mut c = DepthController::new(&store.snapshot(), 30.0).unwrap();
        let automatic = c.mpc.solver().default_iteration_limit();
        assert_eq!(c.mpc.solver().max_iter, automatic);
        store.set("MPC_QP_ITER", 7.0).unwrap();
        store.set("MPC_ALPHA_MODE", 0.0).unwrap();
        c.retune(&store.snapshot(), 30.0).unwrap();
        assert_eq!(c.mpc.solver().max_iter, 7);
        assert!(matches!(
            c.schedule.mode(),
            crate::control::weight::AlphaMode::Fixed { .. }
        ));
        assert_eq!(
            DepthController::new(&store.snapshot(), 30.0)
                .unwrap()
                .mpc
                .solver()
                .max_iter,
            7
        );
    }

    #[test]
    fn spikes_are_refused_but_a_lasting_jump_is_taken() {
        let params = ParamStore::new().snapshot();
        let mut c = DepthController::new(&params, 30.0).unwrap();
        c.observe(0.0, 1.0).unwrap();
        c.observe(0.02, 1.001).unwrap();
        // A 0.5 m jump in 20 ms is a spike; the next sample back at 1 m is fine.
        assert!(matches!(
            c.observe(0.04, 1.5),
            Err(SampleError::Spike { .. })
        ));
        c.observe(0.06, 1.002).unwrap();
        assert!((c.estimate().unwrap().depth - 1.0).abs() < 0.01);
        // A jump that stays is real: taken after SPIKE_MAX_REJECTS refusals.
        let mut t = 0.08;
        for _ in 0..SPIKE_MAX_REJECTS {
            assert!(c.observe(t, 3.0).is_err());
            t += 0.02;
        }
        c.observe(t, 3.0).unwrap();
        // NaN is refused as before and does not count as a spike.
        assert!(matches!(
            c.observe(t + 0.02, f64::NAN),
            Err(SampleError::Estimator(_))
        ));
    }
}

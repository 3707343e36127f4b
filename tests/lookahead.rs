//! Closed-loop tests of the look-ahead re-planning (paper section 4) on the nonlinear heave plant.
//!
//! Loop: the paper's MPC (Tc = 1/6 s, p = 80, m = 8, fixed alpha = 1) drives
//! `depthpilot_sim::plant` (RK4, ~1 ms sub-steps) through a first-order thruster lag (0.2 s); the
//! depth reaches the controller 0.1 s late with 3 mm noise (seeded) and goes through the Kalman
//! estimator. Those lags are what the look-ahead has to remove. The desired trajectory is the
//! paper's sinusoid `z_d = 0.5 sin(pi t / 100) + 1.5`, the error is `z_d(t) - z(t)` of the true
//! depth, averaged over the whole run.

use std::collections::VecDeque;

use depthpilot::control::estimator::{HeaveEstimator, KalmanConfig, KalmanEstimator};
use depthpilot::control::model::HeaveModel;
use depthpilot::control::mpc::{Mpc, MpcConfig};
use depthpilot::control::reference::{
    build_reference, estimate_lag, AdapterConfig, LagOptions, LookAheadAdapter, ReferenceMode,
    Sinusoid,
};
use depthpilot::control::weight::AlphaSchedule;
use depthpilot_sim::plant::{HeaveParams, HeaveState};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const TC: f64 = 1.0 / 6.0;
const THRUSTER_TAU: f64 = 0.2;
const SENSOR_DELAY: f64 = 0.1;
const SENSOR_SIGMA: f64 = 0.003;
const DURATION: f64 = 400.0;

/// How N is chosen during a run.
#[derive(Clone, Copy, Debug)]
enum LookAhead {
    Fixed(ReferenceMode),
    /// Online adaptation starting from this N, look-ahead (constant over the horizon) mode.
    Adaptive {
        start: usize,
    },
}

struct RunResult {
    mean_abs_error: f64,
    std_error: f64,
    times: Vec<f64>,
    /// What the controller saw (delayed, noisy): what an experimenter would record.
    measured: Vec<f64>,
    final_n: usize,
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
    let u2: f64 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Depth at time `t` from the sub-step history (linear interpolation).
fn delayed_depth(history: &VecDeque<(f64, f64)>, t: f64) -> f64 {
    let mut prev = history[0];
    for &(ti, zi) in history.iter() {
        if ti >= t {
            if ti == prev.0 {
                return zi;
            }
            return prev.1 + (zi - prev.1) * (t - prev.0) / (ti - prev.0);
        }
        prev = (ti, zi);
    }
    prev.1
}

fn run_sinusoid(look_ahead: LookAhead, seed: u64) -> RunResult {
    let desired = Sinusoid::paper();
    let params = HeaveParams::default();
    let model = HeaveModel {
        m_z: params.m_z,
        f: params.f,
        f_q: params.f_q,
    };
    let discrete = model.discretize(TC, 0.0).expect("paper model discretises");
    let cfg = MpcConfig {
        p: 80,
        m: 8,
        ..MpcConfig::default()
    };
    let mut mpc = Mpc::new(&discrete, cfg).expect("paper MPC builds");
    let alpha = AlphaSchedule::fixed(1.0).unwrap();
    let mut estimator = KalmanEstimator::new(KalmanConfig::from_model(&model)).unwrap();
    let mut adapter = match look_ahead {
        LookAhead::Adaptive { start } => {
            Some(LookAheadAdapter::new(AdapterConfig::new(TC, 0, 90), start).unwrap())
        }
        LookAhead::Fixed(_) => None,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);

    let z0 = desired.depth(0.0);
    let mut state = HeaveState { z: z0, v: 0.0 };
    let mut thrust = 0.0;
    let mut command = 0.0;
    let mut history: VecDeque<(f64, f64)> = VecDeque::from([(-1.0, z0), (0.0, z0)]);
    mpc.reset([z0, 0.0], 0.0).unwrap();
    let mut reference = vec![0.0; cfg.p];

    let steps = (DURATION / TC).round() as usize;
    let substeps = (TC / 1e-3).ceil() as usize;
    let h = TC / substeps as f64;
    let lag_factor = 1.0 - (-h / THRUSTER_TAU).exp();
    let mut result = RunResult {
        mean_abs_error: 0.0,
        std_error: 0.0,
        times: Vec::with_capacity(steps),
        measured: Vec::with_capacity(steps),
        final_n: 0,
    };
    let mut errors = Vec::with_capacity(steps);
    for k in 0..steps {
        let t = k as f64 * TC;
        errors.push(desired.depth(t) - state.z);

        let measured = delayed_depth(&history, t - SENSOR_DELAY) + SENSOR_SIGMA * gauss(&mut rng);
        result.times.push(t);
        result.measured.push(measured);
        let estimate = estimator.update(t, measured, command).unwrap();

        let mode = match (look_ahead, adapter.as_mut()) {
            (LookAhead::Fixed(mode), _) => mode,
            (LookAhead::Adaptive { .. }, Some(adapter)) => {
                let n = adapter.update(t, estimate.depth, &desired).unwrap();
                ReferenceMode::LookAhead { n }
            }
            (LookAhead::Adaptive { .. }, None) => unreachable!("adapter built above"),
        };
        result.final_n = mode.lookahead_steps();
        build_reference(&desired, mode, t, TC, &mut reference).unwrap();
        let a = alpha.alpha(desired.depth(t) - estimate.depth);
        command = mpc
            .step([estimate.depth, estimate.speed], &reference, a)
            .unwrap()
            .u;

        // Plant over one control period: thruster lag, then RK4 with the thrust held per
        // sub-step.
        for i in 0..substeps {
            thrust += (command - thrust) * lag_factor;
            state = params.rk4_step(state, thrust, h);
            history.push_back((t + (i + 1) as f64 * h, state.z));
        }
        while history.len() > 2 && history[1].0 < t + TC - 2.0 * SENSOR_DELAY {
            history.pop_front();
        }
    }
    let n = errors.len() as f64;
    let mean = errors.iter().sum::<f64>() / n;
    result.mean_abs_error = errors.iter().map(|e| e.abs()).sum::<f64>() / n;
    result.std_error = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
    result
}

#[test]
fn look_ahead_30_lowers_the_mean_absolute_error_on_the_paper_sinusoid() {
    let conventional = run_sinusoid(LookAhead::Fixed(ReferenceMode::Setpoint), 1);
    let look_ahead = run_sinusoid(LookAhead::Fixed(ReferenceMode::LookAhead { n: 30 }), 1);
    let preview = run_sinusoid(LookAhead::Fixed(ReferenceMode::Preview { n: 0 }), 1);
    eprintln!(
        "sinusoid MAE / std [m]: N = 0 {:.5} / {:.5}, N = 30 {:.5} / {:.5} ({:+.1} %), \
         preview N = 0 {:.5} / {:.5}",
        conventional.mean_abs_error,
        conventional.std_error,
        look_ahead.mean_abs_error,
        look_ahead.std_error,
        100.0 * (look_ahead.mean_abs_error / conventional.mean_abs_error - 1.0),
        preview.mean_abs_error,
        preview.std_error,
    );
    assert!(
        look_ahead.mean_abs_error < 0.85 * conventional.mean_abs_error,
        "N = 30: {} vs N = 0: {}",
        look_ahead.mean_abs_error,
        conventional.mean_abs_error
    );
    assert!(look_ahead.std_error < conventional.std_error);
}

#[test]
fn n_measured_from_a_sinusoid_run_removes_most_of_the_lag() {
    // The paper's procedure (section 4.2): track with N = 0, measure dt = (t1 + t2)/2 - t3 from
    // the recorded depth, then use N = round(dt / Tc).
    let conventional = run_sinusoid(LookAhead::Fixed(ReferenceMode::Setpoint), 2);
    let lag = estimate_lag(
        &conventional.times,
        &conventional.measured,
        &Sinusoid::paper(),
        TC,
        &LagOptions::default(),
    )
    .expect("a 400 s run holds complete peaks");
    let tuned = run_sinusoid(LookAhead::Fixed(ReferenceMode::LookAhead { n: lag.n }), 2);
    eprintln!(
        "measured lag dt = {:.3} s over {} peaks -> N = {}; MAE {:.5} -> {:.5} m",
        lag.dt,
        lag.peaks.len(),
        lag.n,
        conventional.mean_abs_error,
        tuned.mean_abs_error
    );
    assert!(lag.dt > 0.5, "the loop lags: dt = {}", lag.dt);
    assert!(
        tuned.mean_abs_error < 0.7 * conventional.mean_abs_error,
        "tuned {} vs conventional {}",
        tuned.mean_abs_error,
        conventional.mean_abs_error
    );
}

#[test]
fn online_n_adaptation_beats_a_fixed_wrong_n() {
    for wrong in [0usize, 60] {
        let fixed = run_sinusoid(LookAhead::Fixed(ReferenceMode::LookAhead { n: wrong }), 3);
        let adaptive = run_sinusoid(LookAhead::Adaptive { start: wrong }, 3);
        eprintln!(
            "start N = {wrong}: fixed MAE {:.5} m, adaptive MAE {:.5} m, final N = {}",
            fixed.mean_abs_error, adaptive.mean_abs_error, adaptive.final_n
        );
        assert!(
            adaptive.mean_abs_error < 0.8 * fixed.mean_abs_error,
            "start N = {wrong}: adaptive {} vs fixed {}",
            adaptive.mean_abs_error,
            fixed.mean_abs_error
        );
        assert_ne!(adaptive.final_n, wrong, "N never moved");
        if wrong == 0 {
            // The online estimate lands where the paper's offline measurement of this loop does.
            let offline = estimate_lag(
                &fixed.times,
                &fixed.measured,
                &Sinusoid::paper(),
                TC,
                &LagOptions::default(),
            )
            .unwrap();
            eprintln!("offline N = {} (dt = {:.3} s)", offline.n, offline.dt);
            assert!(
                adaptive.final_n.abs_diff(offline.n) <= 4,
                "online N = {}, offline N = {}",
                adaptive.final_n,
                offline.n
            );
        }
    }
}

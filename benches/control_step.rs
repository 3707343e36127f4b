//! The daemon's control step at the default parameters (MPC_TC 0.02 s, P = 200, M = 20,
//! MPC_MODEL 1, Kalman estimator, depth envelope on), and where its time goes.
//!
//! A closed loop of [`DepthController`] against a lagged, delayed heave plant with sensor noise
//! (1 -> 4 -> 1 m steps, a buoyancy change, holds near the surface and near DP_MAX_DEPTH) is
//! recorded once; then each part is timed step by step over replays of it:
//!
//! - `observe_us`: one depth sample into the controller (thrust tracker, Kalman update),
//! - `step_us`: one whole [`DepthController::step`] (reference, weight, free response, QP),
//! - `free_us`: the free response over the horizon alone ([`AugmentedModel::free_response`]),
//! - `qp_us`: [`Mpc::step_free`] alone (gradient `Su'(R - free)`, bounds, the dual active-set
//!   solve with its warm start) on the recorded free responses and references,
//! - `qp_no_envelope_us`: the same with the envelope off (the 180 depth rows not checked).
//!
//! Medians over individually timed calls, timer overhead subtracted. The last line prints them
//! with each part's share of `step_us` (`cargo bench --bench control_step`).

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::Criterion;
use depthpilot::control::augmented::{AugmentedModel, PredictionState, ThrustTracker};
use depthpilot::control::controller::DepthController;
use depthpilot::control::model::HeaveModel;
use depthpilot::control::mpc::{Mpc, MpcConfig};
use depthpilot::params::{ParamStore, Params};

const FLIGHT_S: f64 = 240.0;

fn target(t: f64) -> f64 {
    match t {
        t if t < 40.0 => 1.0,
        t if t < 90.0 => 4.0,
        t if t < 130.0 => 1.0,
        t if t < 170.0 => 0.03,
        t if t < 210.0 => 9.97,
        _ => 7.0,
    }
}

/// What one control step was given.
struct Record {
    t: f64,
    reading: f64,
    state: PredictionState,
    in_flight: Vec<f64>,
    u_prev: f64,
    free: Vec<f64>,
    reference: Vec<f64>,
    alpha: f64,
}

fn model(params: &Params) -> AugmentedModel {
    let heave = HeaveModel {
        m_z: params.mdl_mz,
        f: params.mdl_f,
        f_q: params.mdl_fq,
    };
    AugmentedModel::new(&heave, params.mdl_lag, params.mdl_delay, params.mpc_tc).unwrap()
}

fn mpc_config(params: &Params, envelope: bool) -> MpcConfig {
    MpcConfig {
        p: params.prediction_steps(),
        m: params.control_steps(),
        u_max: params.mpc_u_max,
        du_max: params.mpc_du_max,
        max_depth: envelope.then_some(params.dp_max_depth),
    }
}

/// Flies the closed loop once and records every step's inputs.
fn record(params: &Params) -> Vec<Record> {
    let tc = params.mpc_tc;
    let aug = model(params);
    let mut controller = DepthController::new(params, params.mpc_u_max).unwrap();
    let mut tracker = ThrustTracker::new(aug.lag(), aug.delay_steps() as f64 * tc);
    let plant_heave = HeaveModel {
        m_z: params.mdl_mz * 1.2,
        f: params.mdl_f * 0.8,
        f_q: 0.0,
    };
    let plant = AugmentedModel::new(&plant_heave, params.mdl_lag * 1.3, 0.0, tc).unwrap();
    let (a, b, bw) = plant.matrices();
    let delay = aug.delay_steps();
    let mut x = nalgebra::DVector::from_vec(vec![1.0, 0.0, 0.0]);
    let mut queue = std::collections::VecDeque::from(vec![0.0; delay]);
    let mut noise: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut out = Vec::new();
    let mut u_prev = 0.0;
    for k in 0..(FLIGHT_S / tc).round() as usize {
        let t = k as f64 * tc;
        noise ^= noise << 13;
        noise ^= noise >> 7;
        noise ^= noise << 17;
        let reading = x[0] + 0.002 * ((noise >> 11) as f64 / (1u64 << 53) as f64 - 0.5);
        controller.observe(t, reading).unwrap();
        tracker.advance(t);
        let e = controller.estimate().unwrap();
        let state = PredictionState {
            depth: e.depth,
            speed: e.speed,
            thrust: tracker.thrust(),
            disturbance: e.disturbance.unwrap_or(0.0),
        };
        let mut in_flight = vec![0.0; delay];
        tracker.last_commands(&mut in_flight);
        let mut free = vec![0.0; params.prediction_steps()];
        aug.free_response(&state, &in_flight, u_prev, &mut free);
        let outcome = controller.step(t, &target).unwrap();
        tracker.command(t, outcome.u);
        out.push(Record {
            t,
            reading,
            state,
            in_flight,
            u_prev,
            free,
            reference: controller.reference().to_vec(),
            alpha: outcome.alpha,
        });
        u_prev = outcome.u;
        queue.push_back(outcome.u);
        let acting = queue.pop_front().unwrap();
        let buoyancy = if t < 60.0 { 2.0 } else { -8.0 };
        x = a * &x + b * acting + bw * buoyancy;
    }
    out
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn timer_overhead() -> f64 {
    let mut samples: Vec<f64> = (0..10_000)
        .map(|_| {
            let t = Instant::now();
            black_box(());
            t.elapsed().as_secs_f64()
        })
        .collect();
    median(&mut samples)
}

/// Median of `f` over every record, `passes` times, in microseconds.
fn median_us(records: &[Record], passes: usize, overhead: f64, mut f: impl FnMut(&Record)) -> f64 {
    let mut samples = Vec::with_capacity(records.len() * passes);
    for _ in 0..passes {
        for r in records {
            let t = Instant::now();
            f(r);
            samples.push(t.elapsed().as_secs_f64());
        }
    }
    ((median(&mut samples) - overhead) * 1e6).max(0.0)
}

/// Median observe and step times of the whole controller over the recorded readings [us].
fn controller_us(params: &Params, records: &[Record], passes: usize, overhead: f64) -> (f64, f64) {
    let (mut observe, mut step) = (Vec::new(), Vec::new());
    for _ in 0..passes {
        let mut c = DepthController::new(params, params.mpc_u_max).unwrap();
        for r in records {
            let t = Instant::now();
            black_box(c.observe(r.t, r.reading)).unwrap();
            observe.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            black_box(c.step(r.t, &target)).unwrap();
            step.push(t.elapsed().as_secs_f64());
        }
    }
    (
        (median(&mut observe) - overhead).max(0.0) * 1e6,
        (median(&mut step) - overhead).max(0.0) * 1e6,
    )
}

fn replay_qp(mpc: &mut Mpc, records: &[Record]) {
    mpc.reset([1.0, 0.0], 0.0).unwrap();
    for r in records {
        black_box(mpc.step_free(&r.free, &r.reference, r.alpha).unwrap());
    }
}

fn main() {
    let params = ParamStore::new().snapshot();
    let records = record(&params);
    let aug = model(&params);
    let step_resp = aug.step_response(params.prediction_steps());
    let mut mpc = Mpc::from_step_response(&step_resp, mpc_config(&params, true)).unwrap();
    let mut mpc_plain = Mpc::from_step_response(&step_resp, mpc_config(&params, false)).unwrap();
    let mut free = vec![0.0; params.prediction_steps()];

    let mut c = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .sample_size(10)
        .configure_from_args();
    {
        let mut g = c.benchmark_group("control_step_defaults");
        g.throughput(criterion::Throughput::Elements(records.len() as u64));
        g.bench_function("controller_flight_x12000", |b| {
            b.iter(|| {
                let mut ctl = DepthController::new(&params, params.mpc_u_max).unwrap();
                for r in &records {
                    ctl.observe(r.t, r.reading).unwrap();
                    black_box(ctl.step(r.t, &target).unwrap());
                }
            })
        });
        g.bench_function("qp_step_free_x12000", |b| {
            b.iter(|| replay_qp(&mut mpc, &records))
        });
        g.bench_function("free_response_x12000", |b| {
            b.iter(|| {
                for r in &records {
                    aug.free_response(&r.state, &r.in_flight, r.u_prev, &mut free);
                    black_box(&free);
                }
            })
        });
        g.finish();
    }
    c.final_summary();

    let overhead = timer_overhead();
    let (observe_us, step_us) = controller_us(&params, &records, 5, overhead);
    let free_us = median_us(&records, 5, overhead, |r| {
        aug.free_response(&r.state, &r.in_flight, r.u_prev, &mut free);
        black_box(&free);
    });
    let qp_median = |mpc: &mut Mpc| {
        let mut samples = Vec::new();
        for _ in 0..5 {
            mpc.reset([1.0, 0.0], 0.0).unwrap();
            for r in &records {
                let t = Instant::now();
                black_box(mpc.step_free(&r.free, &r.reference, r.alpha).unwrap());
                samples.push(t.elapsed().as_secs_f64());
            }
        }
        ((median(&mut samples) - overhead) * 1e6).max(0.0)
    };
    let qp_us = qp_median(&mut mpc);
    let qp_plain_us = qp_median(&mut mpc_plain);
    println!(
        "observe_us={observe_us:.3} step_us={step_us:.3} free_us={free_us:.3} ({:.0} % of step) \
         qp_us={qp_us:.3} ({:.0} %) qp_no_envelope_us={qp_plain_us:.3} ({:.0} %) steps={}",
        100.0 * free_us / step_us,
        100.0 * qp_us / step_us,
        100.0 * qp_plain_us / step_us,
        records.len()
    );
}

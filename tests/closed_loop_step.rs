//! Closed loop on the nonlinear plant (RK4, 1 ms sub-steps): a 1 m depth step.
//!
//! The controller sees the true plant state at each control instant (estimation is tested
//! elsewhere) and holds its thrust over the period (zero-order hold), as the vehicle would.

use depthpilot::control::model::HeaveModel;
use depthpilot::control::mpc::{Mpc, MpcConfig, SolveStatus};
use depthpilot_sim::plant::{HeaveParams, HeaveState};

const TC: f64 = 0.166667;
const SIM_DT: f64 = 0.001;

/// Paper eq. 11 (written out here so this test does not depend on `control::weight`).
fn eq11(error: f64, e1: f64, e2: f64) -> f64 {
    let e = error.abs();
    if e >= e2 {
        0.0
    } else if e <= e1 {
        1.0
    } else {
        (e2 - e) / (e2 - e1)
    }
}

struct Run {
    depth: Vec<f64>,
    thrust: Vec<f64>,
}

fn run_step(cfg: MpcConfig, weight: impl Fn(f64) -> f64, seconds: f64) -> Run {
    let dm = HeaveModel::uvic1().discretize(TC, 0.0).unwrap();
    let mut mpc = Mpc::new(&dm, cfg).unwrap();
    let plant = HeaveParams::default();
    let mut s = HeaveState { z: 1.0, v: 0.0 };
    mpc.reset([s.z, s.v], 0.0).unwrap();
    let target = 2.0;
    let reference = vec![target; cfg.p];
    let steps = (seconds / TC).round() as usize;
    let mut run = Run {
        depth: Vec::with_capacity(steps),
        thrust: Vec::with_capacity(steps),
    };
    for _ in 0..steps {
        let alpha = weight(target - s.z);
        let out = mpc.step([s.z, s.v], &reference, alpha).unwrap();
        assert_eq!(out.status, SolveStatus::Optimal);
        run.depth.push(s.z);
        run.thrust.push(out.u);
        s = plant.advance(s, out.u, TC, SIM_DT);
    }
    run
}

/// Time after the step until |error| stays within 5 % of the 1 m step.
fn settling_time(depth: &[f64], target: f64) -> Option<f64> {
    let last_outside = depth.iter().rposition(|z| (z - target).abs() > 0.05)?;
    if last_outside + 1 >= depth.len() {
        return None;
    }
    Some((last_outside + 1) as f64 * TC)
}

#[test]
fn fixed_alpha_one_settles_on_the_nonlinear_plant() {
    let cfg = MpcConfig::default();
    let run = run_step(cfg, |_| 1.0, 90.0);
    let ts = settling_time(&run.depth, 2.0).expect("never settled");
    eprintln!("fixed alpha = 1: settling time {ts:.2} s");
    assert!(ts < 60.0, "settling time {ts}");
    let final_error = (run.depth.last().unwrap() - 2.0).abs();
    assert!(final_error < 0.005, "final error {final_error}");
    let overshoot = run.depth.iter().fold(0.0f64, |m, z| m.max(z - 2.0));
    assert!(overshoot < 0.05, "overshoot {overshoot}");
    assert!(run.thrust.iter().all(|u| u.abs() <= cfg.u_max + 1e-9));
}

#[test]
fn scheduled_weight_settles_faster_than_fixed_with_32_newton_limit() {
    let cfg = MpcConfig {
        u_max: 32.0,
        ..MpcConfig::default()
    };
    let fixed = run_step(cfg, |_| 1.0, 90.0);
    let scheduled = run_step(cfg, |e| eq11(e, 0.05, 0.5), 90.0);
    let ts_fixed = settling_time(&fixed.depth, 2.0).expect("fixed never settled");
    let ts_sched = settling_time(&scheduled.depth, 2.0).expect("scheduled never settled");
    eprintln!(
        "1 m step, u_max 32 N: fixed alpha = 1 settles in {ts_fixed:.2} s, \
         scheduled (e1 0.05, e2 0.5) in {ts_sched:.2} s"
    );
    assert!(
        ts_sched < 0.8 * ts_fixed,
        "scheduled {ts_sched} s vs fixed {ts_fixed} s"
    );
    // The scheduled run actually uses the thrust range and respects it.
    let peak = scheduled.thrust.iter().fold(0.0f64, |m, u| m.max(u.abs()));
    assert!(
        peak > 0.9 * cfg.u_max && peak <= cfg.u_max + 1e-9,
        "peak {peak}"
    );
    let final_error = (scheduled.depth.last().unwrap() - 2.0).abs();
    assert!(final_error < 0.005, "final error {final_error}");
}

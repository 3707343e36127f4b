//! One MPC step (paper p = 80, m = 8) with alpha changing every step, with the 16 thrust/slew rows
//! and with the 80-row depth envelope added, against clarabel on the same QPs.
//!
//! The inputs are a recorded closed loop (1 m steps 0 -> 1 -> 2 -> 1 m on the linear model, 32 N
//! thrust limit), so warm starts, saturation and quiet phases occur as in use. The run ends with one
//! line: `mpc_step_us=<median> mpc_envelope_us=<median> clarabel_us=<median> ratio=<..>`, where the
//! medians are over individually timed steps (timer overhead subtracted) and clarabel solves each
//! 16-row QP from scratch with default settings (it has no warm start).

use std::hint::black_box;
use std::time::{Duration, Instant};

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT};
use criterion::Criterion;
use depthpilot::control::model::HeaveModel;
use depthpilot::control::mpc::{Mpc, MpcConfig};
use depthpilot::control::qp::DenseQp;

#[path = "support/timing.rs"]
mod timing;
use timing::{median, timer_overhead};

const TC: f64 = 0.166667;

struct Record {
    x: [f64; 2],
    reference: Vec<f64>,
    alpha: f64,
}

fn target(t: f64) -> f64 {
    if t < 2.0 {
        0.0
    } else if t < 100.0 {
        1.0
    } else if t < 200.0 {
        2.0
    } else {
        1.0
    }
}

/// Runs the closed loop once and records what the controller was given at each step.
fn record(cfg: MpcConfig) -> (Vec<Record>, Vec<DenseQp>) {
    let dm = HeaveModel::uvic1().discretize(TC, 0.0).unwrap();
    let mut mpc = Mpc::new(&dm, cfg).unwrap();
    mpc.reset([0.0, 0.0], 0.0).unwrap();
    let mut x = nalgebra::Vector2::new(0.0, 0.0);
    let mut records = Vec::new();
    let mut qps = Vec::new();
    for k in 0..1800 {
        let t = k as f64 * TC;
        let reference: Vec<f64> = (1..=cfg.p).map(|_| target(t)).collect();
        // A different alpha every step, covering the scheduled range down to 0.
        let alpha = (0.5 + 0.5 * (0.37 * k as f64).sin()).clamp(0.0, 1.0);
        let out = mpc.step([x[0], x[1]], &reference, alpha).unwrap();
        if k % 5 == 0 {
            qps.push(mpc.last_qp().clone());
        }
        records.push(Record {
            x: [x[0], x[1]],
            reference,
            alpha,
        });
        x = dm.a * x + dm.b * out.u;
    }
    (records, qps)
}

fn replay(mpc: &mut Mpc, records: &[Record]) {
    mpc.reset([0.0, 0.0], 0.0).unwrap();
    for r in records {
        black_box(mpc.step(r.x, &r.reference, r.alpha).unwrap());
    }
}

fn clarabel_solve(qp: &DenseQp) -> Vec<f64> {
    let n = qp.n();
    let p_dense: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| if j >= i { qp.h[i * n + j] } else { 0.0 })
                .collect()
        })
        .collect();
    let p = CscMatrix::from(&p_dense);
    let mut a_rows = Vec::new();
    let mut b = Vec::new();
    for i in 0..qp.rows() {
        a_rows.push(qp.row(i).to_vec());
        b.push(qp.hi[i]);
        a_rows.push(qp.row(i).iter().map(|v| -v).collect());
        b.push(-qp.lo[i]);
    }
    let a = CscMatrix::from(&a_rows);
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .build()
        .unwrap();
    let mut solver = DefaultSolver::new(&p, &qp.g, &a, &b, &[NonnegativeConeT(b.len())], settings);
    solver.solve();
    solver.solution.x
}

/// Median time of one step [us] over `passes` replays of the recorded sequence.
fn median_step_us(mpc: &mut Mpc, records: &[Record], passes: usize, overhead: f64) -> f64 {
    let mut samples = Vec::with_capacity(records.len() * passes);
    for _ in 0..passes {
        mpc.reset([0.0, 0.0], 0.0).unwrap();
        for r in records {
            let t = Instant::now();
            black_box(mpc.step(black_box(r.x), &r.reference, r.alpha).unwrap());
            samples.push(t.elapsed().as_secs_f64());
        }
    }
    ((median(&mut samples) - overhead) * 1e6).max(0.0)
}

fn main() {
    let base = MpcConfig::default();
    let envelope = MpcConfig {
        max_depth: Some(2.05),
        ..base
    };
    let dm = HeaveModel::uvic1().discretize(TC, 0.0).unwrap();
    let (rec_base, qps_base) = record(base);
    let (rec_env, qps_env) = record(envelope);
    let mut mpc_base = Mpc::new(&dm, base).unwrap();
    let mut mpc_env = Mpc::new(&dm, envelope).unwrap();

    let mut c = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .sample_size(20)
        .configure_from_args();
    let steps = rec_base.len() as u64;
    {
        let mut g = c.benchmark_group("mpc");
        g.throughput(criterion::Throughput::Elements(steps));
        g.bench_function("step_16_rows_x1800", |b| {
            b.iter(|| replay(&mut mpc_base, &rec_base))
        });
        g.bench_function("step_envelope_x1800", |b| {
            b.iter(|| replay(&mut mpc_env, &rec_env))
        });
        g.finish();
    }
    {
        let mut g = c.benchmark_group("clarabel");
        g.throughput(criterion::Throughput::Elements(qps_base.len() as u64));
        g.sample_size(10);
        g.bench_function("qp_16_rows_x360", |b| {
            b.iter(|| {
                for qp in &qps_base {
                    black_box(clarabel_solve(qp));
                }
            })
        });
        g.finish();
    }
    c.final_summary();

    let overhead = timer_overhead();
    let mpc_step_us = median_step_us(&mut mpc_base, &rec_base, 20, overhead);
    let mpc_envelope_us = median_step_us(&mut mpc_env, &rec_env, 20, overhead);
    let mut clarabel = Vec::new();
    let mut clarabel_env = Vec::new();
    for _ in 0..3 {
        for qp in &qps_base {
            let t = Instant::now();
            black_box(clarabel_solve(qp));
            clarabel.push(t.elapsed().as_secs_f64());
        }
        for qp in &qps_env {
            let t = Instant::now();
            black_box(clarabel_solve(qp));
            clarabel_env.push(t.elapsed().as_secs_f64());
        }
    }
    let clarabel_us = (median(&mut clarabel) - overhead) * 1e6;
    let clarabel_env_us = (median(&mut clarabel_env) - overhead) * 1e6;
    println!(
        "clarabel_envelope_us={clarabel_env_us:.1} timer_overhead_us={:.3}",
        overhead * 1e6
    );
    println!(
        "mpc_step_us={mpc_step_us:.3} mpc_envelope_us={mpc_envelope_us:.3} clarabel_us={clarabel_us:.1} ratio={:.0}",
        clarabel_us / mpc_step_us
    );
}

//! The constrained MPC and its QP solver: constraints, KKT conditions, agreement with clarabel,
//! the closed form of eq. 7/8, bad input, infeasibility fallbacks and allocation-free steps.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use depthpilot::control::model::HeaveModel;
use depthpilot::control::mpc::{Mpc, MpcConfig, MpcError, SolveStatus};
use depthpilot::control::qp::{DenseQp, QpSolver, QpStatus};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed, TestRunner};

// Counts allocations made by the current thread, to show that a step allocates nothing.
struct CountingAlloc;
thread_local! {
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
}
#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

const TC: f64 = 0.166667;

fn model() -> depthpilot::control::model::DiscreteModel {
    HeaveModel::uvic1().discretize(TC, 0.0).unwrap()
}

/// Solves a [`DenseQp`] with clarabel: rows become `a x <= hi` and `-a x <= -lo`.
///
/// An interior-point `x` is only accurate to about `sqrt(tol * cond)` along the Hessian's flat
/// directions (cond ~1e10 here), so, as OSQP does, clarabel's answer is polished: the constraints
/// clarabel itself reports active (multiplier above slack) are solved as equalities with a direct
/// KKT solve, and the polished point is used if it is primal and dual feasible.
/// Returns (status, x, objective, polished).
fn clarabel_solve(qp: &DenseQp) -> (SolverStatus, Vec<f64>, f64, bool) {
    let n = qp.n();
    let mut p_dense = vec![vec![0.0; n]; n];
    for (i, row) in p_dense.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            if j >= i {
                *v = qp.h[i * n + j];
            }
        }
    }
    let p = CscMatrix::from(&p_dense);
    let mut a_rows = Vec::new();
    let mut b = Vec::new();
    for i in 0..qp.rows() {
        if qp.hi[i].is_finite() {
            a_rows.push(qp.row(i).to_vec());
            b.push(qp.hi[i]);
        }
        if qp.lo[i].is_finite() {
            a_rows.push(qp.row(i).iter().map(|v| -v).collect::<Vec<_>>());
            b.push(-qp.lo[i]);
        }
    }
    let a = CscMatrix::from(&a_rows);
    let cones = [NonnegativeConeT(b.len())];
    // Tight tolerances without equilibration first (equilibration struggles with wide envelope
    // bounds far from the solution), looser and clarabel's defaults as fallbacks.
    let mut solver = None;
    for (tol, equilibrate) in [(1e-10, false), (1e-8, false), (1e-8, true)] {
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .tol_gap_abs(tol)
            .tol_gap_rel(tol)
            .tol_feas(tol)
            .equilibrate_enable(equilibrate)
            .max_iter(400)
            .build()
            .unwrap();
        let mut s = DefaultSolver::new(&p, &qp.g, &a, &b, &cones, settings);
        s.solve();
        let done = s.solution.status == SolverStatus::Solved;
        solver = Some(s);
        if done {
            break;
        }
    }
    let solver = solver.unwrap();
    let x_raw = solver.solution.x.clone();
    let status = solver.solution.status;
    let z = &solver.solution.z;
    let s = &solver.solution.s;
    let act: Vec<usize> = (0..b.len()).filter(|&k| z[k] > s[k]).collect();
    let q = act.len();
    let mut kkt = nalgebra::DMatrix::<f64>::zeros(n + q, n + q);
    let mut rhs = nalgebra::DVector::<f64>::zeros(n + q);
    for i in 0..n {
        for j in 0..n {
            kkt[(i, j)] = qp.h[i * n + j];
        }
        rhs[i] = -qp.g[i];
    }
    for (c, &k) in act.iter().enumerate() {
        for j in 0..n {
            kkt[(n + c, j)] = a_rows[k][j];
            kkt[(j, n + c)] = a_rows[k][j];
        }
        rhs[n + c] = b[k];
    }
    if let Some(sol) = kkt.lu().solve(&rhs) {
        let xp: Vec<f64> = sol.iter().take(n).copied().collect();
        let dual_ok = sol.iter().skip(n).all(|nu| *nu >= -1e-9);
        let primal_ok =
            qp.max_violation(&xp) <= 1e-9 * (1.0 + qp.g.iter().fold(0.0f64, |m, v| m.max(v.abs())));
        if dual_ok && primal_ok && xp.iter().all(|v| v.is_finite()) {
            let obj = qp.objective(&xp);
            return (status, xp, obj, true);
        }
    }
    let obj = qp.objective(&x_raw);
    (status, x_raw, obj, false)
}

fn h_norm(qp: &DenseQp, d: &[f64]) -> f64 {
    let n = qp.n();
    let mut s = 0.0;
    for i in 0..n {
        for j in 0..n {
            s += d[i] * qp.h[i * n + j] * d[j];
        }
    }
    s.max(0.0).sqrt()
}

#[derive(Debug, Clone)]
struct Instance {
    p: usize,
    m: usize,
    u_max: f64,
    du_max: f64,
    max_depth: Option<f64>,
    depth: f64,
    speed: f64,
    prev_delta: (f64, f64),
    u_prev_frac: f64,
    ref_level: f64,
    ref_slope: f64,
    alphas: Vec<f64>,
}

fn alpha_strategy() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(0.0),
        1e-6..1e-2f64,
        1e-2..1.0f64,
        Just(1.0),
        1.0..3.0f64,
    ]
}

fn instance_strategy() -> impl Strategy<Value = Instance> {
    (
        (prop_oneof![Just(80usize), 5usize..=80], 1usize..=8),
        (5.0..80.0f64, 0.5..40.0f64, prop::option::of(1.5..6.0f64)),
        (0.0..5.0f64, -0.3..0.3f64, (-0.05..0.05f64, -0.05..0.05f64)),
        (-1.2..1.2f64, 0.0..5.0f64, -0.05..0.05f64),
        prop::collection::vec(alpha_strategy(), 1..5),
    )
        .prop_map(
            |(
                (p, m),
                (u_max, du_max, max_depth),
                (depth, speed, prev_delta),
                (u_prev_frac, ref_level, ref_slope),
                alphas,
            )| Instance {
                p,
                m: m.min(p),
                u_max,
                du_max,
                max_depth,
                depth,
                speed,
                prev_delta,
                u_prev_frac,
                ref_level,
                ref_slope,
                alphas,
            },
        )
}

#[derive(Default)]
struct Coverage {
    qps: Cell<usize>,
    with_active: Cell<usize>,
    small_alpha_active: Cell<usize>,
    envelope_active: Cell<usize>,
    infeasible: Cell<usize>,
    polished: Cell<usize>,
}

fn bump(c: &Cell<usize>) {
    c.set(c.get() + 1);
}

/// Checks one solved step: physical constraints, KKT conditions of the QP and clarabel agreement.
fn check_step(
    mpc: &Mpc,
    out: &depthpilot::control::mpc::MpcOutput,
    u_prev: f64,
    alpha: f64,
    cov: &Coverage,
) -> Result<(), TestCaseError> {
    let cfg = *mpc.config();
    let tol = 1e-7;
    // Thrust and slew are respected by the applied command in every status.
    prop_assert!(
        out.du.abs() <= cfg.du_max + tol,
        "slew {} > {}",
        out.du,
        cfg.du_max
    );
    if out.status != SolveStatus::BoundsInfeasible {
        prop_assert!(out.u.abs() <= cfg.u_max + tol, "thrust {}", out.u);
    } else {
        bump(&cov.infeasible);
        prop_assert!(u_prev.abs() > cfg.u_max + cfg.du_max);
        prop_assert!(out.u.abs() < u_prev.abs());
        return Ok(());
    }
    prop_assert!(out.status != SolveStatus::MaxIterations);
    let planned = mpc.planned_du();
    let mut u = u_prev;
    for du in planned {
        u += du;
        prop_assert!(du.abs() <= cfg.du_max + tol);
        prop_assert!(u.abs() <= cfg.u_max + tol, "planned thrust {u}");
    }
    if let (Some(max_depth), SolveStatus::Optimal) = (cfg.max_depth, out.status) {
        let mut y = vec![0.0; cfg.p];
        mpc.predicted_outputs(&mut y);
        for yi in y {
            prop_assert!(yi >= -1e-7 && yi <= max_depth + 1e-7, "envelope {yi}");
        }
    }
    if out.status == SolveStatus::EnvelopeInfeasible {
        bump(&cov.infeasible);
    }

    // KKT of the QP actually solved.
    let qp = mpc.last_qp();
    let n = qp.n();
    let x = mpc.solver().x();
    prop_assert!(qp.max_violation(x) <= 1e-8 * (1.0 + cfg.u_max));
    let mut lambda = vec![0.0; qp.rows()];
    mpc.solver().row_multipliers(&mut lambda);
    let mut scale: f64 = 1.0;
    for i in 0..n {
        let hx: f64 = (0..n).map(|j| qp.h[i * n + j] * x[j]).sum();
        let at_l: f64 = (0..qp.rows()).map(|r| qp.row(r)[i] * lambda[r]).sum();
        scale = scale.max(qp.g[i].abs()).max(hx.abs());
        let resid = hx + qp.g[i] - at_l;
        prop_assert!(
            resid.abs() <= 1e-8 * scale.max(hx.abs() + qp.g[i].abs()),
            "stationarity {resid} (row {i})"
        );
    }
    for (r, &l) in lambda.iter().enumerate() {
        let v: f64 = qp.row(r).iter().zip(x).map(|(a, b)| a * b).sum();
        if l > 0.0 {
            prop_assert!((v - qp.lo[r]).abs() <= 1e-8 * (1.0 + qp.lo[r].abs()));
        } else if l < 0.0 {
            prop_assert!((v - qp.hi[r]).abs() <= 1e-8 * (1.0 + qp.hi[r].abs()));
        }
    }
    let active = lambda.iter().filter(|l| **l != 0.0).count();
    if active > 0 {
        bump(&cov.with_active);
        if alpha < 1e-2 {
            bump(&cov.small_alpha_active);
        }
        if lambda.len() > 2 * n && lambda[2 * n..].iter().any(|l| *l != 0.0) {
            bump(&cov.envelope_active);
        }
    }

    // A cold solve of the same QP (Cholesky of the formed Hessian, no warm start) agrees with the
    // warm-started one from the SVD factor.
    let mut cold = QpSolver::new(n, qp.max_rows());
    if cold.factorize(&qp.h).is_ok() {
        let info = cold.solve(qp, false).unwrap();
        prop_assert_eq!(info.status, QpStatus::Optimal);
        let xmax = x.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        for (a, b) in x.iter().zip(cold.x()) {
            prop_assert!((a - b).abs() <= 1e-6 * xmax, "warm {a} vs cold {b}");
        }
    }

    // Clarabel on the same QP: same optimum.
    let (status, xc, obj_c, polished) = clarabel_solve(qp);
    if polished {
        bump(&cov.polished);
    }
    let obj = qp.objective(x);
    prop_assert!(
        matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved),
        "clarabel status {status:?}"
    );
    let xmax = x.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    let dist = x
        .iter()
        .zip(&xc)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    let diff: Vec<f64> = x.iter().zip(&xc).map(|(a, b)| a - b).collect();
    if polished {
        prop_assert!(
            dist <= 1e-6 * xmax,
            "distance {dist} (x = {x:?}, clarabel {xc:?})"
        );
    } else {
        // Unpolished interior point: agreement in the metric the problem defines.
        prop_assert!(
            h_norm(qp, &diff) <= 1e-6 * xmax.sqrt(),
            "H-norm distance {} (x = {x:?}, clarabel {xc:?})",
            h_norm(qp, &diff)
        );
    }
    // Objective agreement relative to its terms (a gradient-sized floor for x pinned near 0).
    let obj_scale: f64 = x
        .iter()
        .zip(&qp.g)
        .map(|(a, b)| b.abs() * (1.0 + a.abs()))
        .sum::<f64>();
    prop_assert!(
        (obj - obj_c).abs() <= 1e-9 * obj_scale || obj <= obj_c,
        "objective {obj} vs clarabel {obj_c}, x {x:?} xc {xc:?} g {:?} status {:?} polished {polished}",
        qp.g,
        out.status
    );
    bump(&cov.qps);
    Ok(())
}

#[test]
fn constrained_steps_satisfy_kkt_and_agree_with_clarabel() {
    let config = Config {
        cases: 1000,
        rng_seed: RngSeed::Fixed(0x5eed_2018),
        failure_persistence: None,
        ..Config::default()
    };
    let mut runner = TestRunner::new(config);
    let cov = Coverage::default();
    let dm = model();
    runner
        .run(&instance_strategy(), |inst| {
            let cfg = MpcConfig {
                p: inst.p,
                m: inst.m,
                u_max: inst.u_max,
                du_max: inst.du_max,
                max_depth: inst.max_depth,
            };
            let mut mpc = Mpc::new(&dm, cfg).unwrap();
            let x_prev = [
                inst.depth - inst.prev_delta.0,
                inst.speed - inst.prev_delta.1,
            ];
            let mut u_prev = inst.u_prev_frac * inst.u_max;
            mpc.reset(x_prev, u_prev).unwrap();
            let mut x = nalgebra::Vector2::new(inst.depth, inst.speed);
            for (k, &alpha) in inst.alphas.iter().enumerate() {
                let reference: Vec<f64> = (1..=inst.p)
                    .map(|i| inst.ref_level + inst.ref_slope * (i + k) as f64)
                    .collect();
                let out = mpc.step([x[0], x[1]], &reference, alpha).unwrap();
                check_step(&mpc, &out, u_prev, alpha, &cov)?;
                u_prev = out.u;
                x = dm.a * x + dm.b * out.u;
            }
            Ok(())
        })
        .unwrap();
    let qps = cov.qps.get();
    eprintln!(
        "QPs checked against clarabel: {qps} (polished {}), with active constraints {}, of those \
         alpha < 0.01: {}, envelope active {}, infeasible fallbacks {}",
        cov.polished.get(),
        cov.with_active.get(),
        cov.small_alpha_active.get(),
        cov.envelope_active.get(),
        cov.infeasible.get()
    );
    assert!(qps >= 1000);
    assert!(cov.with_active.get() >= qps / 4);
    assert!(cov.small_alpha_active.get() >= 100);
    assert!(cov.envelope_active.get() >= 50);
}

fn step_reference(p: usize, level: f64) -> Vec<f64> {
    vec![level; p]
}

#[test]
fn without_active_constraints_the_step_equals_the_closed_form() {
    let dm = model();
    let cfg = MpcConfig {
        u_max: 1e6,
        du_max: 1e6,
        ..MpcConfig::default()
    };
    let mut checked = 0;
    for &alpha in &[1.0, 0.5, 0.2, 0.1, 0.05, 2.0] {
        for &(depth, speed, target) in &[(1.0, 0.0, 1.2), (0.5, 0.05, 0.4), (2.0, -0.1, 2.0)] {
            let mut mpc = Mpc::new(&dm, cfg).unwrap();
            mpc.reset([depth - 0.004, speed + 0.002], 3.0).unwrap();
            let r = step_reference(cfg.p, target);
            let closed = mpc.closed_form_du([depth, speed], &r, alpha).unwrap();
            let out = mpc.step([depth, speed], &r, alpha).unwrap();
            assert_eq!(out.status, SolveStatus::Optimal);
            assert_eq!(out.active, 0);
            for (a, b) in mpc.planned_du().iter().zip(closed.iter()) {
                assert!((a - b).abs() <= 1e-9, "alpha {alpha}: {a} vs {b}");
            }
            assert!((out.du - closed[0]).abs() <= 1e-9);
            // Kmpc reproduces the first increment (eq. 8).
            let k = mpc.kmpc(alpha).unwrap();
            let ep: Vec<f64> = (0..cfg.p)
                .map(|i| {
                    let sx = mpc.sx();
                    r[i] - sx[(i, 0)] * 0.004 - sx[(i, 1)] * -0.002 - depth
                })
                .collect();
            let du_k: f64 = k.iter().zip(&ep).map(|(a, b)| a * b).sum();
            assert!((du_k - closed[0]).abs() <= 1e-8 * (1.0 + closed[0].abs()));
            checked += 1;
        }
    }
    assert_eq!(checked, 18);
}

#[test]
fn alpha_zero_is_well_posed_and_matches_closed_form_relatively() {
    let dm = model();
    let cfg = MpcConfig {
        u_max: 1e9,
        du_max: 1e9,
        ..MpcConfig::default()
    };
    let mut mpc = Mpc::new(&dm, cfg).unwrap();
    mpc.reset([1.0, 0.0], 0.0).unwrap();
    let r = step_reference(cfg.p, 1.01);
    let closed = mpc.closed_form_du([1.0, 0.0], &r, 0.0).unwrap();
    let out = mpc.step([1.0, 0.0], &r, 0.0).unwrap();
    assert_eq!(out.status, SolveStatus::Optimal);
    assert_eq!(mpc.regularisation(), 0.0);
    // The unconstrained gain at alpha = 0 is of order 1e4 N per metre.
    let gain = out.du / 0.01;
    assert!(gain > 1e3 && gain < 1e6, "gain {gain}");
    assert!((out.du - closed[0]).abs() <= 1e-5 * closed[0].abs());

    // With realistic limits the same situation is tame.
    let mut limited = Mpc::new(&dm, MpcConfig::default()).unwrap();
    limited.reset([1.0, 0.0], 0.0).unwrap();
    let out = limited.step([1.0, 0.0], &r, 0.0).unwrap();
    assert_eq!(out.status, SolveStatus::Optimal);
    assert!(out.u.abs() <= 32.0 + 1e-9 && out.u > 0.0);
}

#[test]
fn nan_inputs_leave_state_unchanged() {
    let dm = model();
    let mut mpc = Mpc::new(&dm, MpcConfig::default()).unwrap();
    mpc.reset([1.0, 0.0], 2.0).unwrap();
    let r = step_reference(80, 1.5);
    let first = mpc.step([1.0, 0.0], &r, 0.5).unwrap();
    let snapshot = mpc.clone();
    let mut bad_r = r.clone();
    bad_r[40] = f64::NAN;
    assert_eq!(
        mpc.step([1.0, 0.0], &bad_r, 0.5),
        Err(MpcError::NonFinite("reference"))
    );
    assert_eq!(
        mpc.step([1.0, f64::INFINITY], &r, 0.5),
        Err(MpcError::NonFinite("x"))
    );
    assert_eq!(
        mpc.step([1.0, 0.0], &r, f64::NAN),
        Err(MpcError::NonFinite("alpha"))
    );
    assert_eq!(mpc.last_u(), first.u);
    let a = mpc.step([1.01, 0.01], &r, 0.5).unwrap();
    let b = snapshot.clone().step([1.01, 0.01], &r, 0.5).unwrap();
    assert_eq!(a, b);
}

#[test]
fn unreachable_envelope_falls_back_to_thrust_limits() {
    let dm = model();
    let cfg = MpcConfig {
        max_depth: Some(2.0),
        ..MpcConfig::default()
    };
    let mut mpc = Mpc::new(&dm, cfg).unwrap();
    // Diving at 0.5 m/s, 1 cm above the floor of the envelope: 32 N cannot stop it in time.
    mpc.reset([1.99 - 0.5 * TC, 0.5], 0.0).unwrap();
    let r = step_reference(80, 1.0);
    let out = mpc.step([1.99, 0.5], &r, 1.0).unwrap();
    assert_eq!(out.status, SolveStatus::EnvelopeInfeasible);
    // Nearest feasible: full upward thrust within slew.
    assert!(out.u < 0.0 && out.u.abs() <= 32.0 + 1e-9);
    assert!(out.du.abs() <= cfg.du_max + 1e-9);

    // Inside the envelope and reachable: the envelope holds while tracking a reference below it.
    let mut mpc = Mpc::new(&dm, cfg).unwrap();
    mpc.reset([1.5, 0.0], 0.0).unwrap();
    let deep = step_reference(80, 2.5);
    let out = mpc.step([1.5, 0.0], &deep, 0.0).unwrap();
    assert_eq!(out.status, SolveStatus::Optimal);
    let mut y = vec![0.0; 80];
    mpc.predicted_outputs(&mut y);
    assert!(y.iter().all(|v| *v <= 2.0 + 1e-7));
    assert!(y.iter().any(|v| *v > 1.99), "plan should ride the envelope");
}

#[test]
fn a_breach_the_thrust_cannot_stop_in_time_brakes_at_the_slew_limit() {
    // Holding at the floor of the envelope, diving at 5 cm/s after a push: the next steps are
    // out of reach, the later ones are not. Dropping the whole envelope would leave only the
    // tracking (weight 1) to act; keeping the reachable steps brakes as hard as the slew allows.
    let dm = model();
    let cfg = MpcConfig {
        max_depth: Some(2.0),
        du_max: 4.0,
        ..MpcConfig::default()
    };
    let mut mpc = Mpc::new(&dm, cfg).unwrap();
    mpc.reset([1.999 - 0.05 * TC, 0.05], 0.0).unwrap();
    let out = mpc
        .step([1.999, 0.05], &step_reference(80, 2.0), 1.0)
        .unwrap();
    assert_eq!(out.status, SolveStatus::EnvelopeInfeasible);
    assert!(out.du <= -0.99 * cfg.du_max, "du {}", out.du);
}

#[test]
fn contradictory_limits_move_thrust_towards_the_box() {
    let dm = model();
    let mut mpc = Mpc::new(&dm, MpcConfig::default()).unwrap();
    mpc.reset([1.0, 0.0], 60.0).unwrap();
    let r = step_reference(80, 1.0);
    let out = mpc.step([1.0, 0.0], &r, 1.0).unwrap();
    assert_eq!(out.status, SolveStatus::BoundsInfeasible);
    assert!((out.u - (60.0 - 16.0)).abs() < 1e-12);
    let out = mpc.step([1.0, 0.0], &r, 1.0).unwrap();
    assert_eq!(out.status, SolveStatus::Optimal);
    assert!(out.u <= 32.0 + 1e-9);
}

#[test]
fn iteration_bound_keeps_the_command_within_limits() {
    let dm = model();
    let mut mpc = Mpc::new(&dm, MpcConfig::default()).unwrap();
    mpc.set_qp_iteration_limit(1);
    mpc.reset([0.0, 0.0], 0.0).unwrap();
    // A large step at alpha = 0 saturates several thrust rows: more than one iteration is needed.
    let r = step_reference(80, 3.0);
    let out = mpc.step([0.0, 0.0], &r, 0.0).unwrap();
    assert_eq!(out.status, SolveStatus::MaxIterations);
    assert!(out.u.abs() <= 32.0 + 1e-9 && out.du.abs() <= 16.0 + 1e-9);
    mpc.set_qp_iteration_limit(1000);
    let out = mpc.step([0.0, 0.0], &r, 0.0).unwrap();
    assert_eq!(out.status, SolveStatus::Optimal);
    assert!(out.iterations >= 1);
}

#[test]
fn a_step_allocates_nothing() {
    let dm = model();
    let cfg = MpcConfig {
        max_depth: Some(10.0),
        ..MpcConfig::default()
    };
    let mut mpc = Mpc::new(&dm, cfg).unwrap();
    mpc.reset([0.0, 0.0], 0.0).unwrap();
    let r = step_reference(80, 1.0);
    let mut x = nalgebra::Vector2::new(0.0, 0.0);
    let before = ALLOCS.with(|c| c.get());
    let mut statuses = 0;
    for k in 0..200 {
        let alpha = (k % 10) as f64 / 10.0;
        let out = mpc.step([x[0], x[1]], &r, alpha).unwrap();
        x = dm.a * x + dm.b * out.u;
        statuses += usize::from(out.status == SolveStatus::Optimal);
    }
    let after = ALLOCS.with(|c| c.get());
    assert_eq!(after - before, 0, "allocations during 200 steps");
    assert_eq!(statuses, 200);
}

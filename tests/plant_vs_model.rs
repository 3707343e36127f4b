//! The nonlinear plant (RK4, 1 ms), sampled at Tc under a zero-order-hold thrust, against the
//! exact ZOH model of `control::model`.

use depthpilot::control::model::{DiscreteModel, HeaveModel, Linearisation};
use depthpilot_sim::plant::{HeaveParams, HeaveState};
use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const TC: f64 = 0.166667;
const SIM_DT: f64 = 0.001;

fn model_of(plant: &HeaveParams) -> HeaveModel {
    HeaveModel {
        m_z: plant.m_z,
        f: plant.f,
        f_q: plant.f_q,
    }
}

#[test]
fn plant_matches_zoh_model_at_small_speeds() {
    let plant = HeaveParams::default();
    let dm = model_of(&plant).discretize(TC, 0.0).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut s = HeaveState { z: 1.0, v: 0.0 };
    let mut x = Vector2::new(1.0, 0.0);
    let mut max_speed: f64 = 0.0;
    let mut max_depth_err: f64 = 0.0;
    let mut max_speed_err: f64 = 0.0;
    for _ in 0..600 {
        // +-2 N keeps |v| below ~0.01 m/s, where f_q |v| is < 0.2 % of f.
        let u = rng.gen_range(-2.0..2.0);
        s = plant.advance(s, u, TC, SIM_DT);
        x = dm.a * x + dm.b * u;
        max_speed = max_speed.max(s.v.abs());
        max_depth_err = max_depth_err.max((s.z - x[0]).abs());
        max_speed_err = max_speed_err.max((s.v - x[1]).abs());
    }
    eprintln!(
        "max |v| {max_speed:.4} m/s, max depth error {max_depth_err:.2e} m, speed error {max_speed_err:.2e} m/s"
    );
    assert!(max_speed > 0.003 && max_speed < 0.015);
    assert!(
        max_speed_err < 0.01 * max_speed,
        "speed error {max_speed_err}"
    );
    assert!(max_depth_err < 1e-3, "depth error {max_depth_err}");
}

#[test]
fn single_step_agrees_to_integration_accuracy_without_quadratic_damping() {
    let plant = HeaveParams {
        f_q: 0.0,
        ..HeaveParams::default()
    };
    let dm = model_of(&plant).discretize(TC, 0.0).unwrap();
    let s0 = HeaveState { z: 0.3, v: 0.12 };
    let s1 = plant.advance(s0, 17.0, TC, SIM_DT);
    let x1 = dm.a * Vector2::new(s0.z, s0.v) + dm.b * 17.0;
    assert!((s1.z - x1[0]).abs() < 1e-10, "{} vs {}", s1.z, x1[0]);
    assert!((s1.v - x1[1]).abs() < 1e-10, "{} vs {}", s1.v, x1[1]);
}

fn steady_force(plant: &HeaveParams, v: f64) -> f64 {
    (plant.f - plant.f_q * v.abs()) * v
}

/// Speed deviation response to a thrust step `du` from steady speed `v0`, plant vs model.
fn perturbation_error(plant: &HeaveParams, dm: &DiscreteModel, v0: f64, du: f64) -> f64 {
    let u0 = steady_force(plant, v0);
    let mut s = HeaveState { z: 0.0, v: v0 };
    let mut dv = 0.0;
    let mut worst: f64 = 0.0;
    for _ in 0..30 {
        s = plant.advance(s, u0 + du, TC, SIM_DT);
        dv = dm.a[(1, 1)] * dv + dm.b[1] * du;
        worst = worst.max(((s.v - v0) - dv).abs());
    }
    worst
}

#[test]
fn secant_gives_exact_steady_speed_and_tangent_the_local_dynamics() {
    let plant = HeaveParams::default();
    let model = model_of(&plant);
    let v0 = 0.1;
    let secant = model
        .discretize_with(TC, v0, Linearisation::Secant)
        .unwrap();
    let tangent = model
        .discretize_with(TC, v0, Linearisation::Tangent)
        .unwrap();
    // Steady speed under constant thrust: v = B2 u / (1 - A22).
    let u0 = steady_force(&plant, v0);
    let v_secant = secant.b[1] * u0 / (1.0 - secant.a[(1, 1)]);
    let v_tangent = tangent.b[1] * u0 / (1.0 - tangent.a[(1, 1)]);
    assert!(
        (v_secant - v0).abs() < 1e-12,
        "secant steady speed {v_secant}"
    );
    assert!(
        (v_tangent - v0).abs() > 1e-3,
        "tangent steady speed {v_tangent}"
    );
    // Small perturbations around v0 follow the tangent.
    let e_secant = perturbation_error(&plant, &secant, v0, 1.0);
    let e_tangent = perturbation_error(&plant, &tangent, v0, 1.0);
    eprintln!("perturbation response error: secant {e_secant:.2e}, tangent {e_tangent:.2e} m/s");
    assert!(e_tangent < 0.2 * e_secant);
}

//! Physics of the simulated vehicle: steady speed, boundaries, thrusters (lag, deadband, failure),
//! the sensor model, against analytic values.

mod common;

use common::*;
use depthpilot_sim::thrusters::{
    deadband_shape, manual_z_for_force, steady_force_from_manual_z, ThrusterParams,
};
use depthpilot_sim::{HeaveParams, HeaveState, Simulator};

/// Positive root of f v - f_q v^2 = u (descending, u > 0).
fn analytic_speed(p: &HeaveParams, u: f64) -> f64 {
    (p.f - (p.f * p.f - 4.0 * p.f_q * u).sqrt()) / (2.0 * p.f_q)
}

#[test]
fn steady_heave_speed_matches_analytic_within_one_percent() {
    let p = HeaveParams::default();
    for u in [5.0, 15.0, 31.3] {
        let mut s = HeaveState::default();
        // 60 s is > 30 time constants (m_z / f = 0.63 s).
        for _ in 0..(60 * 400) {
            s = p.rk4_step(s, u, 1.0 / 400.0);
        }
        let v = analytic_speed(&p, u);
        assert!((s.v - v).abs() / v < 0.01, "u={u}: {} vs {v}", s.v);
    }
}

#[test]
fn vehicle_steady_descent_matches_analytic_with_thrusters_and_trim() {
    let mut cfg = quiet_config(1);
    cfg.set_param("JS_GAIN", 1.0).unwrap();
    cfg.set_param("SIM_BOTTOM", 100.0).unwrap();
    let mut sim = Simulator::new(cfg);
    arm(&mut sim);
    fly(&mut sim, 0, 255, 40.0);
    // Full down stick at gain 1: all of SIM_THR_MAX down, minus the buoyancy.
    let max = sim.param("SIM_THR_MAX").unwrap();
    let expected = analytic_speed(&HeaveParams::default(), max + sim.buoyancy_force());
    let v = sim.truth().v;
    assert!((v - expected).abs() / expected < 0.01, "{v} vs {expected}");
    assert!((sim.thrust_force() - max).abs() < 1e-6);
}

#[test]
fn vehicle_cannot_rise_above_surface_or_sink_below_bottom() {
    let mut cfg = quiet_config(2);
    cfg.set_param("SIM_BOTTOM", 1.0).unwrap();
    cfg.set_param("JS_GAIN", 1.0).unwrap();
    let mut sim = Simulator::new(cfg);
    arm(&mut sim);
    fly(&mut sim, 1000, 255, 5.0);
    assert_eq!(sim.truth().z, 0.0);
    assert!(sim.truth().v >= 0.0);
    fly(&mut sim, 0, 255, 20.0);
    assert_eq!(sim.truth().z, 1.0);
    assert!(sim.truth().v <= 0.0);
}

#[test]
fn positively_buoyant_vehicle_rises_at_neutral_and_floats() {
    let mut cfg = quiet_config(3);
    cfg.initial = HeaveState { z: 2.0, v: 0.0 };
    let mut sim = Simulator::new(cfg);
    arm(&mut sim);
    fly(&mut sim, 500, 255, 10.0);
    let expected = -analytic_speed(&HeaveParams::default(), 2.0);
    assert!(
        (sim.truth().v - expected).abs() < 1e-3 * 0.01 + 1e-5,
        "{}",
        sim.truth().v
    );
    assert!(sim.truth().z < 2.0);
}

#[test]
fn thruster_lag_is_first_order_with_tau() {
    let mut sim = Simulator::new(quiet_config(4));
    arm(&mut sim);
    let bytes = frame(255, 190, &manual_control(0, 1));
    sim.receive_bytes(&bytes);
    // One time constant after the step the force is 63.2 % of its final value.
    sim.advance(0.2);
    let final_force = steady_force_from_manual_z(0, 0.5, &ThrusterParams::default());
    let ratio = sim.thrust_force() / final_force;
    assert!((ratio - (1.0 - (-1.0f64).exp())).abs() < 0.01, "{ratio}");
    sim.advance(2.0);
    assert!((sim.thrust_force() - final_force).abs() < 1e-3);
}

#[test]
fn deadband_matches_ardusub_sitl_at_gain_half() {
    let p = ThrusterParams::default();
    for z in [440, 450, 500, 550, 560] {
        assert_eq!(steady_force_from_manual_z(z, 0.5, &p), 0.0, "z={z}");
    }
    assert!(
        steady_force_from_manual_z(430, 0.5, &p) > 0.0,
        "below 438 pushes down"
    );
    assert!(
        steady_force_from_manual_z(570, 0.5, &p) < 0.0,
        "above 562 pushes up"
    );
    assert_eq!(deadband_shape(1.0, 0.06), 1.0);
    // The inverse map lands outside the deadband.
    assert!(manual_z_for_force(1.0, 0.5, &p) < 438);
    // In the simulator: inside the deadband nothing happens.
    let mut sim = Simulator::new(quiet_config(5));
    arm(&mut sim);
    fly(&mut sim, 445, 255, 2.0);
    assert_eq!(sim.thrust_force(), 0.0);
}

#[test]
fn failed_thruster_loses_a_quarter_of_the_force() {
    let mut sim = Simulator::new(quiet_config(6));
    arm(&mut sim);
    fly(&mut sim, 0, 255, 3.0);
    let full = sim.thrust_force();
    sim.inject(depthpilot_sim::Fault::FailThruster(2)).unwrap();
    fly(&mut sim, 0, 255, 3.0);
    assert!(
        (sim.thrust_force() - 0.75 * full).abs() < 1e-3,
        "{} vs {full}",
        sim.thrust_force()
    );
    assert!(sim.inject(depthpilot_sim::Fault::FailThruster(9)).is_err());
}

#[test]
fn depth_sensor_is_delayed_and_quantised() {
    let mut cfg = quiet_config(7);
    cfg.set_param("JS_GAIN", 1.0).unwrap();
    let mut sim = Simulator::new(cfg);
    arm(&mut sim);
    fly(&mut sim, 0, 255, 10.0);
    let v = sim.truth().v;
    let reading = sim.depth_reading().depth;
    // 0.1 s behind the truth while descending at constant speed; 1 mm steps.
    let expected = sim.truth().z - v * 0.1;
    assert!(
        (reading - expected).abs() < 0.0006 + 0.01 * v,
        "{reading} vs {expected}"
    );
    assert!(((reading * 1000.0).round() - reading * 1000.0).abs() < 1e-6);
}

#[test]
fn depth_noise_has_the_configured_sigma() {
    let mut cfg = SimConfig::new(8);
    cfg.set_param("SIM_DIST_SIGMA", 0.0).unwrap();
    cfg.set_param("SIM_DEPTH_QUANT", 0.0).unwrap();
    cfg.initial = HeaveState { z: 3.0, v: 0.0 };
    cfg.set_param("SIM_BUOY", 0.0).unwrap();
    let mut sim = Simulator::new(cfg);
    let mut sum = 0.0;
    let mut sum2 = 0.0;
    let n = 2000;
    for _ in 0..n {
        sim.advance(0.01);
        let e = sim.depth_reading().depth - sim.truth().z;
        sum += e;
        sum2 += e * e;
    }
    let mean = sum / n as f64;
    let sigma = (sum2 / n as f64 - mean * mean).sqrt();
    assert!((sigma - 0.003).abs() < 0.0003, "sigma {sigma}");
    assert!(mean.abs() < 0.0003, "mean {mean}");
}

use depthpilot_sim::SimConfig;

/// Paper eq. 4: ZOH discretisation of m_z z'' + f z' = u at period `tc`.
fn zoh(p: &HeaveParams, tc: f64) -> ([[f64; 2]; 2], [f64; 2]) {
    let a = p.f / p.m_z;
    let e = (-a * tc).exp();
    (
        [[1.0, (1.0 - e) / a], [0.0, e]],
        [(e + a * tc - 1.0) / (a * a * p.m_z), (1.0 - e) / p.f],
    )
}

#[test]
fn plant_sampled_at_tc_matches_the_zoh_model_at_small_speeds() {
    let p = HeaveParams::default();
    let tc = 1.0 / 6.0;
    let (a, b) = zoh(&p, tc);
    // The paper's numbers.
    assert!((a[0][1] - 0.1464).abs() < 1e-4 && (a[1][1] - 0.7670).abs() < 1e-4);
    assert!((b[0] - 9.4307e-5).abs() < 1e-8 && (b[1] - 1.0838e-3).abs() < 1e-7);
    // A small-force input sequence keeps |v| < 0.02 m/s, where f_q |v| is < 0.4 % of f.
    let mut s = HeaveState::default();
    let (mut z, mut v) = (0.0, 0.0);
    let mut max_v: f64 = 0.0;
    let mut max_z: f64 = 0.0;
    let mut max_err: f64 = 0.0;
    for k in 0..120 {
        let u = 3.0 * ((k as f64) * 0.3).sin();
        s = p.advance(s, u, tc, 1.0 / 400.0);
        let (z1, v1) = (z + a[0][1] * v + b[0] * u, a[1][1] * v + b[1] * u);
        z = z1;
        v = v1;
        max_v = max_v.max(s.v.abs());
        max_z = max_z.max(s.z.abs());
        max_err = max_err.max((s.z - z).abs());
    }
    assert!(max_v < 0.02, "speeds stay small: {max_v}");
    assert!(
        max_err < 0.01 * max_z,
        "ZOH error {max_err} vs range {max_z}"
    );
}

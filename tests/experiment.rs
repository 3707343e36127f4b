//! `depthpilot experiment`: the scenario rig (lockstep daemon + simulator) on shortened cases,
//! and the command's JSON and bad-input contract.

mod common;

use std::process::Command;

use common::json_report;
use depthpilot::analysis::scenario::{self, Profile, Scenario};

fn short_sinusoid() -> Profile {
    Profile::Sinusoid { duration: 120.0 }
}

#[test]
fn look_ahead_lowers_the_error_on_a_short_sinusoid_and_runs_are_deterministic() {
    let n0 = scenario::run(&Scenario::paper(short_sinusoid(), true, 0).seed(11)).unwrap();
    let n54 = scenario::run(&Scenario::paper(short_sinusoid(), true, 54).seed(11)).unwrap();
    let (a, b) = (
        n0.error_stats(20.0, 120.0).unwrap(),
        n54.error_stats(20.0, 120.0).unwrap(),
    );
    eprintln!(
        "short sinusoid MAE: N=0 {:.4} m, N=54 {:.4} m",
        a.mae, b.mae
    );
    assert!(b.mae < 0.7 * a.mae, "look-ahead: {} vs {}", b.mae, a.mae);
    // Records cover the profile at the control rate, re-zeroed at mission start.
    assert!(
        (n0.steps.len() as f64 - 120.0 * 6.0).abs() < 10.0,
        "{}",
        n0.steps.len()
    );
    assert!(n0.steps[0].t >= 0.0 && n0.steps[0].t < 0.2);
    assert_eq!(n0.steps.len(), n0.tracked.len());
    assert!(n0.steps.iter().all(|s| s.mode == "AUTO"));
    assert!(
        (n0.steps[0].z_d - 1.5).abs() < 0.01,
        "profile starts at 1.5 m"
    );
    assert!(n54.steps.iter().all(|s| s.n == 54));
    // Same seed, same records; another seed differs.
    let again = scenario::run(&Scenario::paper(short_sinusoid(), true, 0).seed(11)).unwrap();
    // (solve_us is the wall-clock solve time; everything else must match exactly.)
    let key = |r: &scenario::ScenarioRun| -> Vec<(f64, f64, f64, f64, f64, usize)> {
        r.steps
            .iter()
            .zip(&r.tracked)
            .map(|(s, z)| (s.t, s.depth, s.z_ref, s.u, *z, s.n))
            .collect()
    };
    assert_eq!(key(&again), key(&n0));
    let other = scenario::run(&Scenario::paper(short_sinusoid(), true, 0).seed(12)).unwrap();
    assert_ne!(other.tracked, n0.tracked);
}

#[test]
fn pid_baseline_tracks_and_bad_params_are_refused() {
    let pid = scenario::run_pid_baseline(&Scenario::new(short_sinusoid()).seed(5)).unwrap();
    let s = pid.error_stats(20.0, 120.0).unwrap();
    eprintln!("PID short sinusoid MAE {:.4} m", s.mae);
    assert!(s.mae < 0.05, "{}", s.mae);
    assert!(pid.steps.iter().all(|r| r.mode == "PID"));
    let bad = Scenario::new(short_sinusoid()).param("MPC_NOPE", 1.0);
    assert!(matches!(
        scenario::run(&bad),
        Err(scenario::ScenarioError::Param(_))
    ));
    let bad_sim = Scenario::new(short_sinusoid()).sim_param("SIM_THR_TAU", 99.0);
    assert!(scenario::run(&bad_sim).is_err());
}

#[test]
fn a_buoyancy_step_is_scheduled_relative_to_profile_start() {
    let case = Scenario::paper(
        Profile::Setpoint {
            from: Some(1.0),
            depth: 1.0,
            duration: 60.0,
        },
        true,
        0,
    )
    .buoyancy_step(10.0, 20.0)
    .seed(2);
    let run = scenario::run(&case).unwrap();
    let before = run.error_stats(10.0, 19.0).unwrap();
    let after = run.error_stats(20.0, 30.0).unwrap();
    eprintln!(
        "max error before {:.4}, after the step {:.4}",
        before.max, after.max
    );
    assert!(
        after.max > before.max + 0.01,
        "the step pushes the vehicle down"
    );
    let late = run.error_stats(45.0, 60.0).unwrap();
    eprintln!("late max error {:.4}", late.max);
    assert!(
        late.max < 0.7 * after.max,
        "and the integrator recovers: {}",
        late.max
    );
}

#[test]
fn the_command_prints_documented_json_and_refuses_unknown_names() {
    let exe = env!("CARGO_BIN_EXE_depthpilot");
    let bad = Command::new(exe)
        .args(["experiment", "nope"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(stderr.contains("unknown experiment"), "{stderr}");

    let dir = std::env::temp_dir().join(format!("depthpilot-exp-{}", std::process::id()));
    let out = Command::new(exe)
        .args(["experiment", "paper", "--json", "--seed", "3", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    let v = json_report(&out);
    for key in [
        "experiment",
        "seed",
        "wall_s",
        "runs_wall_s",
        "sim_s",
        "flown_s",
        "speedup",
        "workers",
        "out_dir",
        "calibration",
        "table1",
        "table2",
        "table3",
        "table4",
        "best",
        "cases",
        "targets",
    ] {
        assert!(v.get(key).is_some(), "missing key {key}");
    }
    assert_eq!(v["seed"], 3);
    let n = v["calibration"]["n"].as_u64().unwrap();
    assert!((40..=75).contains(&n), "calibrated N {n}");
    assert_eq!(v["table1"]["steps"].as_array().unwrap().len(), 3);
    for t in ["table3", "table4"] {
        let n0 = v[t]["n0"]["mae_m"].as_f64().unwrap();
        let ncal = v[t]["ncal"]["mae_m"].as_f64().unwrap();
        assert!(ncal < n0, "{t}: calibrated look-ahead {ncal} vs N=0 {n0}");
    }
    let targets = v["targets"].as_array().unwrap();
    assert_eq!(targets.len(), 9);
    assert!(targets
        .iter()
        .all(|t| t["met"].is_boolean() && t["measured"].is_number()));
    for file in [
        "summary.csv",
        "fig8_step.svg",
        "fig10_sinusoid.svg",
        "fig11_triangle.svg",
        "sinusoid-sched-n0.csv",
    ] {
        assert!(dir.join(file).is_file(), "{file} written");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

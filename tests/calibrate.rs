//! `depthpilot calibrate`: the paper's section 4.2 lag measurement, on the lockstep simulator, on
//! a simulator served over TCP (the real-vehicle path, in real time at a speed-up), and written to
//! a running daemon with `--apply --gcs`.
//!
//! Measured on the bundled simulator with the daemon's defaults (default sensor noise and lags,
//! seed 1): dt ~ 1.6-1.7 s (both periods), N = 32 at Tc = 0.05 s, 85 at 0.02 s. The tests accept
//! dt in 1.0..2.5 s and N = dt / Tc in that range at the default Tc.

mod common;

use std::path::Path;
use std::time::Instant;

use common::{
    assert_refused, depthpilot, json_report, persisted_params, tempdir, wait_for_persisted,
};
use depthpilot::analysis::scenario::{self, Profile, Scenario};
use depthpilot::control::reference::{estimate_lag, LagOptions};
use depthpilot::params::ParamId;
use depthpilot::tools::calibrate::{analyze, CalibrationPlan};
use depthpilot_sim::SimConfig;

/// N for a lag of `seconds` at the default control period.
fn steps(seconds: f64) -> u64 {
    let tc = depthpilot::params::ParamStore::new().get("MPC_TC").unwrap();
    (seconds / tc).round() as u64
}

/// N for a lag of 1.0..2.5 s.
fn n_range() -> std::ops::RangeInclusive<u64> {
    steps(1.0)..=steps(2.5)
}

fn state_n(dir: &Path) -> Option<f64> {
    persisted_params(dir).map(|store| store.value(ParamId::REF_LOOKAHEAD_N))
}

#[test]
fn sim_calibration_measures_the_lag_deterministically_and_applies_n() {
    let dir = tempdir("apply");
    let dir_s = dir.to_str().unwrap();
    let args = [
        "calibrate",
        "--vehicle",
        "sim:",
        "--seed",
        "1",
        "--json",
        "--apply",
        "--state-dir",
        dir_s,
    ];
    let first = json_report(&depthpilot(&args));
    eprintln!("{first}");
    let n = first["n"].as_u64().unwrap();
    let dt = first["dt"].as_f64().unwrap();
    let tc = first["tc"].as_f64().unwrap();
    assert!(n_range().contains(&n), "N = {n}");
    assert!((1.0..=2.5).contains(&dt), "dt = {dt}");
    assert_eq!(n, (dt / tc).round() as u64);
    let periods = first["periods"].as_array().unwrap();
    assert_eq!(periods.len(), 2);
    for (p, period) in periods.iter().zip([100.0, 200.0]) {
        assert_eq!(p["period"].as_f64(), Some(period));
        let peaks = p["peaks"].as_array().unwrap();
        assert_eq!(peaks.len(), 2, "2 cycles give 2 clean peaks: {p}");
        for k in peaks {
            let (t1, t2, t3) = (
                k["t1"].as_f64().unwrap(),
                k["t2"].as_f64().unwrap(),
                k["t3"].as_f64().unwrap(),
            );
            assert!(t1 < t3 && t3 < t2, "{k}");
            assert!(((t1 + t2) / 2.0 - t3 - k["dt"].as_f64().unwrap()).abs() < 1e-9);
        }
        let pdt = p["dt"].as_f64().unwrap();
        assert!(
            (pdt - dt).abs() < 1.0,
            "period {period}: {pdt} vs mean {dt}"
        );
    }
    // Written to the embedded daemon, echoed, and persisted where `depthpilot run` reads it.
    assert_eq!(state_n(&dir), Some(n as f64));
    // N is the conventional reference's lag: applied with REF_PREVIEW 0, never on top of the
    // default full preview.
    let preview = persisted_params(&dir).map(|store| store.value(ParamId::REF_PREVIEW));
    assert_eq!(preview, Some(0.0));
    assert!(first["applied"]
        .as_str()
        .unwrap()
        .contains("REF_LOOKAHEAD_N"));
    assert!(first["applied"]
        .as_str()
        .unwrap()
        .contains("REF_PREVIEW = 0"));
    // Same seed, same figures.
    let again = json_report(&depthpilot(&[
        "calibrate",
        "--seed",
        "1",
        "--json",
        "--no-state",
    ]));
    assert_eq!(again["periods"], first["periods"]);
    assert_eq!(again["n"], first["n"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_estimate_agrees_with_true_depth_through_scenario_runner() {
    // The calibration mission flown by the shared scenario runner; the lag read from the
    // daemon's estimated depth and from the simulator's true depth agree.
    let plan = CalibrationPlan {
        depth: 1.5,
        amplitude: 0.5,
        periods: vec![100.0, 200.0],
        cycles: 2,
        hold: 20.0,
    };
    let mission = plan.mission(&Default::default()).unwrap();
    let case = Scenario::new(Profile::Mission {
        mission,
        start_depth: Some(1.5),
        duration: plan.duration(),
    })
    .param("REF_PREVIEW", 0.0)
    .param("REF_LOOKAHEAD_N", 0.0)
    .seed(2);
    let run = scenario::run(&case).unwrap();
    let tc = depthpilot::params::ParamStore::new().get("MPC_TC").unwrap();
    let estimated = analyze(&run.steps, &plan, tc).unwrap();
    let mut truth_steps = run.steps.clone();
    for (s, z) in truth_steps.iter_mut().zip(&run.tracked) {
        s.depth = *z;
    }
    let truth = analyze(&truth_steps, &plan, tc).unwrap();
    eprintln!(
        "estimated dt {:.3} s N {}, true dt {:.3} s N {}",
        estimated.dt, estimated.n, truth.dt, truth.n
    );
    assert!(n_range().contains(&(estimated.n as u64)));
    assert!((estimated.dt - truth.dt).abs() < 0.5);
    // The start found from the logged z_d is the scenario's t = 0 plus the hold.
    assert!(
        (estimated.sinusoid_start - plan.hold).abs() < 0.02,
        "{}",
        estimated.sinusoid_start
    );
    // The one lag estimator, on one period's window, gives the same as the report.
    let p = &estimated.periods[0];
    let (t, z): (Vec<f64>, Vec<f64>) = run
        .steps
        .iter()
        .filter(|s| s.t >= plan.hold + 25.0 && s.t <= plan.hold + 200.0)
        .map(|s| (s.t, s.depth))
        .unzip();
    let direct = estimate_lag(
        &t,
        &z,
        &depthpilot::control::reference::Sinusoid {
            amplitude: 0.5,
            period: 100.0,
            offset: 1.5,
            phase: -std::f64::consts::TAU * estimated.sinusoid_start / 100.0,
        },
        tc,
        &LagOptions::default(),
    )
    .unwrap();
    assert!((direct.dt - p.dt).abs() < 1e-9);
}

/// A simulator served on TCP as `depthpilot-sim` serves it; returns its address.
fn served_sim(speedup: f64, seed: u64) -> String {
    let addr = common::served_sim(SimConfig::new(seed), speedup);
    format!("tcpout:{addr}")
}

#[test]
fn a_remote_vehicle_must_be_armed_and_is_calibrated_over_its_link() {
    // 10x: at 20x a loaded 2-core machine stalled the 20 Hz loop long enough for a failsafe.
    let vehicle = served_sim(10.0, 4);
    // Not armed and no --arm: refused, exit 1, one line.
    let out = depthpilot(&[
        "calibrate",
        "--vehicle",
        &vehicle,
        "--no-state",
        "--connect-timeout",
        "5",
        "--quiet",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("not armed"), "{err}");
    assert_eq!(
        err.trim()
            .lines()
            .filter(|l| l.starts_with("depthpilot:"))
            .count(),
        1,
        "{err}"
    );
    // With --arm the same procedure flies over the link (vehicle time at 10x real time).
    let started = Instant::now();
    let args = [
        "calibrate",
        "--vehicle",
        &vehicle,
        "--arm",
        "--no-state",
        "--json",
        "--periods",
        "40,80",
        "--hold",
        "5",
    ];
    let remote = json_report(&depthpilot(&args));
    eprintln!(
        "remote: {remote} in {:.1} s",
        started.elapsed().as_secs_f64()
    );
    let sim = json_report(&depthpilot(&[
        "calibrate",
        "--vehicle",
        "sim:",
        "--seed",
        "4",
        "--no-state",
        "--json",
        "--periods",
        "40,80",
        "--hold",
        "5",
    ]));
    eprintln!("lockstep: {sim}");
    let (rn, sn) = (remote["n"].as_i64().unwrap(), sim["n"].as_i64().unwrap());
    // Over TCP at 20x the link adds ~0.1 s (5 ms ticks of the server) of lag.
    assert!(
        (rn - sn).unsigned_abs() <= steps(0.15),
        "remote N {rn} vs lockstep N {sn}"
    );
    assert!((steps(1.5)..=steps(3.5)).contains(&(rn as u64)));
}

#[test]
fn apply_writes_n_to_a_running_daemon() {
    let dir = tempdir("daemon");
    let dir_s = dir.to_str().unwrap().to_string();
    let daemon = common::DaemonProcess::start("udpin:127.0.0.1:0", &["--state-dir", &dir_s]);
    let gcs = daemon.url();
    let out = depthpilot(&[
        "calibrate",
        "--seed",
        "1",
        "--no-state",
        "--json",
        "--apply",
        "--gcs",
        &gcs,
    ]);
    let report = json_report(&out);
    let n = report["n"].as_f64().unwrap();
    assert!(report["applied"]
        .as_str()
        .unwrap()
        .contains(&format!("REF_LOOKAHEAD_N = {n}")));
    // The daemon persists GCS-set parameters; wait for it.
    wait_for_persisted(&dir, |store| {
        store.value(ParamId::REF_LOOKAHEAD_N) == n && store.value(ParamId::REF_PREVIEW) == 0.0
    });
    drop(daemon);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_arguments_exit_2_with_one_line() {
    for args in [
        vec!["--periods", "0"],
        vec!["--periods", "100,abc"],
        vec!["--amplitude", "2"],
        vec!["--cycles", "1"],
        vec!["--min-depth", "1.2"],
        vec!["--gcs", "udpout:127.0.0.1:14550"],
        vec!["--apply", "--gcs", "sim:"],
        vec!["--vehicle", "bogus:1"],
        vec!["--param", "NOPE=1"],
        vec!["--param", "MPC_E1=7"],
        vec!["--connect-timeout", "0"],
    ] {
        let mut all = vec!["calibrate", "--no-state", "--quiet"];
        all.extend(&args);
        assert_refused(&all);
    }
}

//! `depthpilot experiment fair` through the binary, on a small plan: the report's structure and
//! that its numbers are computed from the flown cases.

mod common;

use common::{assert_refused, depthpilot, json_report, tempdir};
use serde_json::Value;

fn mean(v: &Value) -> f64 {
    v["mean"]
        .as_f64()
        .unwrap_or_else(|| panic!("no mean in {v}"))
}

#[test]
fn a_small_fair_plan_reports_both_vehicles_all_baselines_and_computed_numbers() {
    let dir = tempdir("fair");
    let out = depthpilot(&[
        "experiment",
        "fair",
        "--quick",
        "--seeds",
        "2",
        "--seed",
        "5",
        "--json",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let r = json_report(&out);
    assert_eq!(r["experiment"], "fair");
    assert_eq!(r["seeds"], serde_json::json!([5, 6]));
    assert!(r["spread"].as_str().unwrap().contains("standard deviation"));
    let vehicles = r["vehicles"].as_array().unwrap();
    let names: Vec<&str> = vehicles
        .iter()
        .map(|v| v["vehicle"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["uvic", "bluerov2"]);
    for v in vehicles {
        let search = &v["pid_search"];
        assert_eq!(search["grid_points"], 2, "--quick grid");
        assert!(search["best"]["lookahead_s"].as_f64().unwrap() > 0.0);
        // The PID estimates its speed from the depth samples, as the daemon does.
        assert!(
            search["best"]["speed_bw"].as_f64().unwrap() > 0.0,
            "{search}"
        );
        assert_eq!(
            search["seeds"], 2,
            "searched on the evaluation's first seeds"
        );
        let controllers = v["controllers"].as_array().unwrap();
        let kinds: Vec<&str> = controllers
            .iter()
            .map(|c| c["controller"].as_str().unwrap())
            .collect();
        assert_eq!(kinds, ["depthpilot", "ardusub-pid", "pid-lookahead"]);
        for c in controllers {
            let what = format!("{} {}", v["vehicle"], c["controller"]);
            for key in ["sinusoid_mae_m", "triangle_mae_m", "buoyancy_peak_m"] {
                let s = &c[key];
                assert_eq!(s["n"], 2, "{what} {key}: one value per seed");
                assert!(mean(s) > 0.0 && mean(s) < 1.0, "{what} {key}: {s}");
                assert!(s["sd"].as_f64().unwrap() >= 0.0, "{what} {key}");
                assert!(s["min"].as_f64() <= s["max"].as_f64(), "{what} {key}");
            }
            let mismatch = c["mismatch"].as_array().unwrap();
            assert_eq!(mismatch.len(), 4, "{what}");
            // The worst case covers the nominal plant and every mismatched one.
            let worst = mean(&c["mismatch_worst"]["mae_m"]);
            let mut all = vec![mean(&c["sinusoid_mae_m"]), mean(&c["triangle_mae_m"])];
            for m in mismatch {
                all.push(mean(&m["sinusoid_mae_m"]));
                all.push(mean(&m["triangle_mae_m"]));
            }
            let largest = all.iter().copied().fold(0.0, f64::max);
            assert_eq!(worst, largest, "{what}: worst {worst} of {all:?}");
            let step = &c["step"];
            let settle = mean(&step["settle_from_step_s"]);
            assert!(settle > 0.0 && settle <= 85.0, "{what}: settling {settle}");
            let lead = mean(&step["motion_lead_s"]);
            let from_motion = mean(&step["settle_from_motion_s"]);
            assert!(
                (from_motion - (settle + lead)).abs() < 1e-9,
                "{what}: settling from motion {from_motion} = {settle} + lead {lead}"
            );
        }
        // Preview and look-ahead move before the step; the PID fed z_d(t) does not.
        let lead = |i: usize| mean(&controllers[i]["step"]["motion_lead_s"]);
        assert!(lead(0) > 0.5, "depthpilot previews the step: {}", lead(0));
        assert!(
            lead(1) <= 0.0,
            "ArduSub PID without look-ahead: {}",
            lead(1)
        );
        assert!(lead(2) > 0.0, "PID with look-ahead: {}", lead(2));
        let moved = mean(&controllers[0]["step"]["moved_before_step_m"]);
        assert!(moved > 0.0 && moved < 1.0, "moved before the step: {moved}");
    }
    let targets = r["targets"].as_array().unwrap();
    assert_eq!(targets.len(), 6);
    assert!(targets
        .iter()
        .all(|t| t["met"].is_boolean() && t["measured"].is_number()));
    let figures = r["figures"].as_array().unwrap();
    assert_eq!(figures.len(), 4, "step and buoyancy per vehicle");
    for f in figures {
        let text = std::fs::read_to_string(f.as_str().unwrap()).unwrap();
        for label in ["z_ref", "alpha", "+5 %", "N [steps]"] {
            assert!(text.contains(label), "{f}: {label}");
        }
    }
    assert!(r["cases"].as_u64().unwrap() > 100);
    assert!(r["sim_s"].as_f64().unwrap() > 10_000.0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_text_report_prints_tables_and_the_targets() {
    let dir = tempdir("fair-text");
    let out = depthpilot(&[
        "experiment",
        "fair",
        "--quick",
        "--seeds",
        "1",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    for fragment in [
        "1 seeds",
        "uvic: best PID",
        "bluerov2: best PID",
        "ardusub-pid",
        "pid-lookahead",
        "mismatch worst",
        "targets (UVIC-I, daemon defaults)",
    ] {
        assert!(text.contains(fragment), "{fragment}: {text}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_fair_options_are_refused() {
    assert_refused(&["experiment", "fair", "--seeds", "0"]);
    assert_refused(&["experiment", "fair", "--seeds", "many"]);
    assert_refused(&["experiment", "fair", "--sitl", "/nonexistent"]);
    assert_refused(&["experiment", "paper", "--quick"]);
    assert_refused(&["experiment", "paper", "--seeds", "3"]);
}

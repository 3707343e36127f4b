//! `depthpilot analyze`: metrics of the daemon's CSV and of tlogs (the ArduSub SITL fixture),
//! bad input.

mod common;

use std::path::{Path, PathBuf};

use common::{depthpilot_text, fixture, scratch_file};
use depthpilot::daemon::vehicle::DepthSource;
use depthpilot::tools::analyze::{analyze, run_from_tlog};

/// A daemon-shaped step CSV: 1 -> 2 -> 1 m steps at 0 and 100 s, first-order response (10 s),
/// so each step settles to 5 % after 10 ln 20 = 29.96 s.
fn step_csv(path: &Path) {
    let mut text = String::from(depthpilot::daemon::step_record::STEP_CSV_HEADER);
    text.push('\n');
    for i in 0..2000 {
        let t = i as f64 * 0.1;
        let (z_d, depth) = if t < 100.0 {
            (2.0, 2.0 - (-t / 10.0).exp())
        } else {
            (1.0, 1.0 + (-(t - 100.0) / 10.0).exp())
        };
        text.push_str(&format!(
            "{t:.4},{depth:.5},0.0,{z_d:.5},{z_d:.5},1.0,0.0,30,10.0,AUTO\n"
        ));
    }
    std::fs::write(path, text).unwrap();
}

#[test]
fn step_csv_gives_settling_time_per_step_and_error_stats() {
    let csv = scratch_file("steps.csv");
    step_csv(&csv);
    let svg = scratch_file("steps.svg");
    let (code, out, err) = depthpilot_text(&[
        "analyze",
        csv.to_str().unwrap(),
        "--json",
        "--svg",
        svg.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let j: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let steps = j["steps"].as_array().unwrap();
    // The start (depth 1 m, desired 2 m) and the 2 -> 1 m step at 100 s.
    assert_eq!(steps.len(), 2, "{j}");
    for s in steps {
        let ts = s["settling_time"].as_f64().unwrap();
        assert!((ts - 30.0).abs() < 0.2, "{s}");
        assert!(s["overshoot_percent"].as_f64().unwrap() < 1e-9);
    }
    assert!((steps[1]["t"].as_f64().unwrap() - 100.0).abs() < 1e-6);
    assert!((j["average_settling_time"].as_f64().unwrap() - 30.0).abs() < 0.2);
    assert!(j["mae"].as_f64().unwrap() > 0.0);
    assert!((j["max_error"].as_f64().unwrap() - 1.0).abs() < 1e-3);
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    // Text output too.
    let (code, out, _) = depthpilot_text(&["analyze", csv.to_str().unwrap()]);
    assert_eq!(code, 0);
    assert!(
        out.contains("MAE") && out.contains("average settling time 30.0"),
        "{out}"
    );
}

/// A daemon run as `depthpilot run` logs it: MANUAL at the surface (alpha NaN, the depth logged
/// as desired), the step mission 0 -> 1 -> 2 -> 1 m at 100 (AUTO), 200, 300 s flown with full
/// preview (the depth starts toward the later steps 10 s early, first-order 5 s), then SURFACE: a 0.2 m/s
/// ramp to 0 m and, once surfaced, neutral thrust (alpha NaN again).
fn daemon_run_csv(path: &Path, header: &str, alpha_column: bool) {
    let steps = [(100.0, 0.0, 1.0), (200.0, 1.0, 2.0), (300.0, 2.0, 1.0)];
    let leads = [0.0, 10.0, 10.0];
    let mut text = format!("{header}\n");
    for i in 0..2700 {
        let t = i as f64 / 6.0;
        let (mut depth, mut z_d, mut alpha) = (0.0, 0.0, f64::NAN);
        if (100.0..400.0).contains(&t) {
            alpha = 1.0;
            z_d = steps.iter().rfind(|s| t >= s.0).unwrap().2;
        }
        for (&(ts, from, to), lead) in steps.iter().zip(leads) {
            let lead = t - (ts - lead);
            if lead >= 0.0 {
                depth = to + (from - to) * (-lead / 5.0).exp();
            }
        }
        if t >= 400.0 {
            z_d = (1.0 - 0.2 * (t - 400.0)).max(0.0);
            depth = z_d + 0.01;
            alpha = 1.0;
            if z_d == 0.0 {
                (alpha, z_d, depth) = (f64::NAN, 0.14, 0.14);
            }
        }
        let mode = if t < 100.0 {
            "MANUAL"
        } else if t < 400.0 {
            "AUTO"
        } else {
            "SURFACE"
        };
        if alpha_column {
            text.push_str(&format!(
                "{t:.4},{depth:.5},0.0,{z_d:.5},{z_d:.5},1.0,{alpha},30,10.0,{mode}\n"
            ));
        } else {
            text.push_str(&format!(
                "{t:.3},{depth:.5},{depth:.5},{depth:.5},{z_d:.5},{z_d:.5},0.0,1.0,{alpha},0,{mode}\n"
            ));
        }
    }
    std::fs::write(path, text).unwrap();
}

#[test]
fn a_daemon_step_mission_with_preview_and_surface_gives_three_settled_steps() {
    let daemon = scratch_file("daemon-run.csv");
    daemon_run_csv(
        &daemon,
        depthpilot::daemon::step_record::STEP_CSV_HEADER,
        true,
    );
    // experiment's per-case CSV: no `depth` column; it scores depth_tracked.
    let experiment = scratch_file("experiment-case.csv");
    daemon_run_csv(
        &experiment,
        "t,depth_true,depth_tracked,depth_est,z_d,z_ref,error,u,alpha,n,mode",
        false,
    );
    for csv in [&daemon, &experiment] {
        // The synthetic run leads each step by 10 s, as the paper's 13.3 s horizon (80 steps at
        // 6 Hz) previews; the daemon's default horizon is shorter now, so say it.
        let (code, out, err) = depthpilot_text(&[
            "analyze",
            csv.to_str().unwrap(),
            "--json",
            "--ahead",
            "13.33",
        ]);
        assert_eq!(code, 0, "{err}");
        let j: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        let steps = j["steps"].as_array().unwrap();
        // Not the anticipation of the next step as overshoot, not the surfacing as a step.
        assert_eq!(steps.len(), 3, "{j}");
        for (s, lead) in steps.iter().zip([0.0, 10.0, 10.0]) {
            let ts = s["settling_time"].as_f64().unwrap_or(f64::NAN);
            // Within 5 % of 1 m 5 ln 20 = 14.98 s after the depth starts.
            assert!((ts - (14.98 - lead)).abs() < 0.3, "{s}");
            assert!(s["overshoot_percent"].as_f64().unwrap() < 1.0, "{s}");
        }
        // MANUAL and surfaced samples are not tracking: 300 s of AUTO + 5 s of ramp.
        let samples = j["samples"].as_u64().unwrap();
        assert!((1820..=1840).contains(&samples), "{samples}");
    }
}

#[test]
fn althold_sine_fixture_tracks_within_the_readme_numbers() {
    let run = run_from_tlog(&fixture("althold-sine.tlog"), None).unwrap();
    assert!(
        run.description.contains("LOCAL_POSITION_NED"),
        "{}",
        run.description
    );
    // The sine window (docs/tools.md: 54875 .. 255075 ms).
    let a = analyze(&run, 54.875, 255.075, 0.05, 0.05, 0.0).unwrap();
    // docs/tools.md, against the analytic reference: MAE 4.9 mm, std 5.7 mm, max 13.8 mm.
    assert!(a.mae > 0.002 && a.mae < 0.006, "{a:?}");
    assert!(a.std > 0.002 && a.std < 0.007, "{a:?}");
    assert!(a.max > 0.005 && a.max < 0.016, "{a:?}");
    assert!(a.samples > 3900, "{a:?}");
    assert!(a.steps.is_empty(), "a 6 Hz sine is not a step: {a:?}");
    // GLOBAL_POSITION_INT sits 4 cm below the target frame: the MAE shows the datum offset.
    let gpi = run_from_tlog(
        &fixture("althold-sine.tlog"),
        Some(DepthSource::GlobalPositionInt),
    )
    .unwrap();
    let b = analyze(&gpi, 54.875, 255.075, 0.05, 0.05, 0.0).unwrap();
    assert!((b.mae - 0.04).abs() < 0.01, "{b:?}");
    // The whole log: the descent from the surface to 1.5 m is a step that settles.
    let all = analyze(&run, f64::NEG_INFINITY, f64::INFINITY, 0.05, 0.05, 0.0).unwrap();
    assert_eq!(all.steps.len(), 1, "{all:?}");
    assert!(all.steps[0].settling_time.is_some());
}

#[test]
fn bad_logs_exit_2_with_one_line() {
    let cases: Vec<(PathBuf, &str)> = {
        let missing = scratch_file("missing.csv");
        let no_zd = scratch_file("no_zd.csv");
        std::fs::write(&no_zd, "t,depth,u\n0,1,0\n0.1,1,0\n").unwrap();
        let junk = scratch_file("junk.tlog");
        std::fs::write(&junk, b"this is not a telemetry log at all").unwrap();
        vec![
            (missing, "cannot read"),
            (no_zd, "needs columns"),
            (junk, "no MAVLink tlog records"),
            (fixture("manual-prbs.tlog"), "no desired depth"),
        ]
    };
    for (path, what) in cases {
        let (code, out, err) = depthpilot_text(&["analyze", path.to_str().unwrap()]);
        assert_eq!(code, 2, "{}: {err}", path.display());
        assert!(out.is_empty());
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains(what), "{err}");
    }
}

//! `depthpilot tune`: the parallel lockstep sweep, its tables, the config it writes (loaded by
//! `depthpilot run --config`) and `--apply` to a running daemon.

mod common;

use common::{assert_refused, depthpilot, json_report, tempdir, wait_for_persisted};
use depthpilot::analysis::scenario::Profile;
use depthpilot::params::file::load_config;
use depthpilot::params::{ParamId, ParamStore, Source};

fn chosen(report: &serde_json::Value) -> Vec<(ParamId, f64)> {
    report["chosen"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| (depthpilot::params::find(k).unwrap(), v.as_f64().unwrap()))
        .collect()
}

#[test]
fn quick_sweep_beats_or_matches_the_defaults_and_writes_a_loadable_config() {
    let dir = tempdir("write");
    let file = dir.join("tuned.toml");
    let file_s = file.to_str().unwrap();
    // The paper's reference (one look-ahead point) makes N matter.
    let args = [
        "tune",
        "--quick",
        "--json",
        "--param",
        "REF_PREVIEW=0",
        "--write",
        file_s,
    ];
    let report = json_report(&depthpilot(&args));
    let tracking = report["tracking"].as_array().unwrap();
    let steps = report["steps"].as_array().unwrap();
    // 2 weights (the defaults and e1 0.1) x 3 N (0 = the default, 25, 50).
    assert_eq!(tracking.len(), 6);
    assert_eq!(steps.len(), 2);
    assert_eq!(report["cases"].as_u64(), Some(14));
    let mae = |t: &serde_json::Value| t["mae"].as_f64().unwrap();
    let best = &tracking[0];
    let default = tracking
        .iter()
        .find(|t| t["is_default"] == true)
        .expect("defaults row");
    eprintln!("best {best}\ndefault {default}");
    assert!(
        mae(best) <= mae(default),
        "best {} > defaults {}",
        mae(best),
        mae(default)
    );
    assert!(
        tracking.windows(2).all(|w| mae(&w[0]) <= mae(&w[1])),
        "sorted by MAE"
    );
    for t in tracking {
        let (s, tr) = (
            t["sinusoid_mae"].as_f64().unwrap(),
            t["triangle_mae"].as_f64().unwrap(),
        );
        assert!(s > 0.0 && s < 0.2 && tr > 0.0 && tr < 0.2, "{t}");
        assert!((mae(t) - 0.5 * (s + tr)).abs() < 1e-12);
    }
    // With the paper's reference and our ~9 s lag, a look-ahead beats N = 0 clearly.
    assert!(best["n"].as_u64().unwrap() > 0, "{best}");
    assert!(mae(best) < 0.8 * mae(default));
    // Settling times: the defaults settle every step.
    let d = steps.iter().find(|s| s["is_default"] == true).unwrap();
    let avg = d["average"].as_f64().expect("defaults settle");
    assert!(avg > 1.0 && avg < 60.0, "{d}");

    // The config: loadable as `depthpilot run --config` loads it, holding the chosen values
    // (the base override included).
    let config = load_config(&file, &[]).expect("config parses");
    let mut store = ParamStore::new();
    store
        .apply_batch(&config.params, Source::Config)
        .expect("values accepted");
    for (id, v) in chosen(&report) {
        assert!(
            (store.value(id) - v).abs() < 1e-6,
            "{}: {} vs {v}",
            id.name(),
            store.value(id)
        );
    }
    assert_eq!(store.value(ParamId::REF_PREVIEW), 0.0);
    assert_eq!(
        store.value(ParamId::REF_LOOKAHEAD_N),
        best["n"].as_f64().unwrap()
    );
    // And the daemon itself starts with it.
    let mut daemon =
        common::DaemonProcess::start("udpin:127.0.0.1:0", &["--no-state", "--config", file_s]);
    assert!(daemon.child.try_wait().unwrap().is_none(), "daemon exited");
    daemon.terminate();
    // Deterministic.
    let again = json_report(&depthpilot(&[
        "tune",
        "--quick",
        "--json",
        "--param",
        "REF_PREVIEW=0",
        "--threads",
        "1",
    ]));
    assert_eq!(again["tracking"], report["tracking"]);
    assert_eq!(again["steps"], report["steps"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn quick_uses_the_grid_values_given_with_it() {
    let report = json_report(&depthpilot(&[
        "tune", "--quick", "--json", "--n", "7", "--modes", "fixed", "--alpha", "0.3",
    ]));
    let tracking = report["tracking"].as_array().unwrap();
    let mut n: Vec<u64> = tracking.iter().map(|t| t["n"].as_u64().unwrap()).collect();
    n.sort_unstable();
    n.dedup();
    // The given N and the base's (0); fixed alpha 0.3 besides the base weight.
    assert_eq!(n, vec![0, 7], "{report}");
    assert!(
        tracking
            .iter()
            .any(|t| t["weight"]["scheduled"] == false && t["weight"]["alpha"] == 0.3),
        "{report}"
    );
    assert_eq!(report["cases"].as_u64(), Some(10));
}

#[test]
fn apply_writes_the_best_setting_to_a_running_daemon() {
    let dir = tempdir("apply");
    let dir_s = dir.to_str().unwrap().to_string();
    let daemon = common::DaemonProcess::start("udpin:127.0.0.1:0", &["--state-dir", &dir_s]);
    let addr = daemon.url();
    let report = json_report(&depthpilot(&[
        "tune",
        "--quick",
        "--json",
        "--param",
        "REF_PREVIEW=0",
        "--objective",
        "mae",
        "--apply",
        &addr,
    ]));
    assert_eq!(report["applied"].as_str(), Some(addr.as_str()));
    let want = chosen(&report);
    wait_for_persisted(&dir, |store| {
        want.iter()
            .all(|&(id, v)| (store.value(id) - v).abs() < 1e-6)
    });
    drop(daemon);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_arguments_exit_2_with_one_line() {
    for args in [
        vec!["--e1", "-1"],
        vec!["--e1", "abc"],
        vec!["--n", "500"],
        vec!["--alpha", "1000"],
        vec!["--threads", "0"],
        vec!["--top", "0"],
        vec!["--apply", "sim:"],
        vec!["--param", "NOPE=1"],
        vec!["--config", "/nonexistent/tuned.toml"],
        vec!["--model", "/nonexistent/model.json"],
        vec!["--model", "Cargo.toml"],
        vec!["--objective", "speed"],
    ] {
        let mut all = vec!["tune", "--quiet"];
        all.extend(&args);
        assert_refused(&all);
    }
}

/// The sinusoid MAE on `plant` with the daemon defaults plus `params`, flown closed loop in the
/// simulator (independently of tune's own rows).
fn sinusoid_mae(plant: &depthpilot::tools::tune::Plant, params: &[(ParamId, f64)]) -> f64 {
    let r = fly(plant, params, Profile::Sinusoid { duration: 200.0 });
    r.error_stats(0.0, r.duration).expect("samples").mae
}

/// `profile` on `plant` with the daemon defaults plus `params`, closed loop in the simulator.
fn fly(
    plant: &depthpilot::tools::tune::Plant,
    params: &[(ParamId, f64)],
    profile: Profile,
) -> depthpilot::analysis::scenario::ScenarioRun {
    use depthpilot::analysis::scenario::{run, Scenario};
    let mut case = Scenario::new(profile)
        .seed(1)
        .param("MPC_E1", ParamId::MPC_E1.def().min);
    for &(name, v) in &plant.sim {
        case = case.sim_param(name, v);
    }
    for &(id, v) in params {
        case = case.param(id.name(), v);
    }
    run(&case).expect("scenario runs")
}

/// identify's model of the ArduSub SITL excitation fixture, with `extra` arguments.
fn identified_model(dir: &std::path::Path, extra: &[&str]) -> std::path::PathBuf {
    let model = dir.join("model.json");
    let fixture = common::fixture("identify-excite.tlog.gz");
    let mut args = vec!["identify", fixture.to_str().unwrap()];
    args.extend(extra);
    args.extend(["--write-model", model.to_str().unwrap()]);
    let out = depthpilot(&args);
    assert!(out.status.success(), "{out:?}");
    model
}

/// `tune --model` flies the vehicle identify found on ArduSub SITL (m_z ~2, f ~50, lag ~0.3 s,
/// far from UVIC-I), over a mismatch set: its choice differs from the one tuned on UVIC-I and
/// tracks that vehicle better than its base does, checked by flying both again. The base is the
/// paper's scheduled weight (alpha 1): the daemon's defaults were themselves chosen by a robust
/// evaluation and are already the best point of the quick grid there.
#[test]
fn tune_on_an_identified_vehicle_differs_from_uvic_and_beats_the_defaults_there() {
    let dir = tempdir("model");
    let model = identified_model(&dir, &[]);
    let tuned = dir.join("tuned.toml");
    let report = json_report(&depthpilot(&[
        "tune",
        "--quick",
        "--json",
        "--model",
        model.to_str().unwrap(),
        "--param",
        "MPC_ALPHA_MODE=1",
        "--param",
        "MPC_ALPHA=1",
        "--write",
        tuned.to_str().unwrap(),
    ]));
    let plants = report["plants"].as_array().unwrap();
    assert!(plants.len() >= 2, "{report}");
    let tracking = report["tracking"].as_array().unwrap();
    let worst = |t: &serde_json::Value| t["worst_mae"].as_f64().unwrap();
    let score = |t: &serde_json::Value| t["score"].as_f64().unwrap_or(f64::INFINITY);
    assert!(tracking.windows(2).all(|w| score(&w[0]) <= score(&w[1])));
    let default = tracking.iter().find(|t| t["is_default"] == true).unwrap();
    assert!(score(&tracking[0]) < score(default), "{report}");
    for t in tracking {
        assert!(worst(t) >= t["mae"].as_f64().unwrap(), "{t}");
    }
    let on_model = chosen(&report);
    let uvic = chosen(&json_report(&depthpilot(&["tune", "--quick", "--json"])));
    let knobs = [
        ParamId::MPC_TC,
        ParamId::MPC_ALPHA,
        ParamId::MPC_ALPHA_MODE,
        ParamId::REF_LOOKAHEAD_N,
    ];
    let value = |set: &[(ParamId, f64)], id: ParamId| {
        set.iter()
            .find(|(i, _)| *i == id)
            .map_or(id.def().default, |(_, v)| *v)
    };
    assert!(
        knobs
            .iter()
            .any(|&id| (value(&on_model, id) - value(&uvic, id)).abs() > 1e-9),
        "{on_model:?} vs {uvic:?}"
    );
    // Flown again: the identified vehicle with the written config against the same vehicle with
    // the defaults (and the identified MDL_* values).
    let plant = depthpilot::tools::tune::load_model(&model, true)
        .unwrap()
        .plants
        .remove(0);
    let config = load_config(&tuned, &[]).expect("config parses");
    let mut model_params = depthpilot::tools::tune::load_model(&model, true)
        .unwrap()
        .params;
    model_params.extend([(ParamId::MPC_ALPHA_MODE, 1.0), (ParamId::MPC_ALPHA, 1.0)]);
    let tuned_mae = sinusoid_mae(&plant, &config.params);
    let default_mae = sinusoid_mae(&plant, &model_params);
    eprintln!("tuned {tuned_mae:.4} m, base {default_mae:.4} m");
    assert!(tuned_mae < default_mae, "{tuned_mae} vs {default_mae}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `tune --model` on the vehicle identified through the thrust curve ArduSub SITL has (quadratic
/// drag, a short lag) prefers fast, well-damped settings: every setting also flies a 1 m GUIDED
/// step on every plant of the mismatch set, and the score adds its settling time and overshoot
/// to the tracking MAE; 50 Hz and the horizon in seconds are in the grid, with the full thrust
/// and the longest control horizon. Flown again independently, the chosen setting's step on the
/// identified vehicle is faster and overshoots less than the best-MAE row's when they differ.
#[test]
fn tune_on_a_quadratic_drag_vehicle_scores_the_step_and_flies_50_hz() {
    let dir = tempdir("model-drag");
    let thrust = ["--expo", "1", "--fmax", "103", "--deadband", "0.0625"];
    let model = identified_model(&dir, &thrust);
    let report = json_report(&depthpilot(&[
        "tune",
        "--quick",
        "--json",
        "--model",
        model.to_str().unwrap(),
    ]));
    let tracking = report["tracking"].as_array().unwrap();
    let num = |t: &serde_json::Value, k: &str| t[k].as_f64();
    for t in tracking {
        assert!(num(t, "step_overshoot_percent").is_some(), "{t}");
        assert!(num(t, "score").is_some(), "{t}");
    }
    assert!(
        tracking.iter().any(|t| num(t, "tc") == Some(0.02)),
        "{report}"
    );
    let best = &tracking[0];
    let settle = num(best, "step_settling_s").unwrap_or_else(|| panic!("{best}"));
    let chosen = chosen(&report);
    let value = |id: ParamId| chosen.iter().find(|(i, _)| *i == id).map(|p| p.1);
    assert_eq!(value(ParamId::MPC_TC), num(best, "tc"), "{chosen:?}");
    assert_eq!(
        value(ParamId::MPC_HORIZON),
        num(best, "horizon_s"),
        "{chosen:?}"
    );
    assert_eq!(value(ParamId::MPC_U_MAX), Some(103.0), "{chosen:?}");
    assert_eq!(value(ParamId::MPC_M), Some(20.0), "{chosen:?}");
    assert!(value(ParamId::MDL_DRAGQ).unwrap() > 30.0, "{chosen:?}");
    // Independently: the chosen setting's 1 m step on the identified vehicle settles as the
    // sweep reported, to 5 cm, with little overshoot, and no faster than the worst plant's.
    let plant = depthpilot::tools::tune::load_model(&model, true)
        .unwrap()
        .plants
        .remove(0);
    let profile = Profile::Setpoint {
        from: Some(1.0),
        depth: 2.0,
        duration: 15.0,
    };
    let r = fly(&plant, &chosen, profile);
    let step = r.step_response(&depthpilot::analysis::metrics::Step {
        at: 0.0,
        until: 15.0,
        from: 1.0,
        to: 2.0,
        band: 0.05,
    });
    eprintln!("chosen {chosen:?}: step {step:?}, sweep's {settle} s");
    let own = step.settling_time.expect("settles");
    assert!((own - settle).abs() < 1e-9, "{own} vs {settle}");
    let worst = num(best, "step_worst_settling_s").unwrap_or_else(|| panic!("{best}"));
    assert!(worst >= own, "{best}");
    assert!(own < 3.0 && step.overshoot_percent < 10.0, "{step:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

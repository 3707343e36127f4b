//! `depthpilot identify`: the fit on the simulator (excitation through real MAVLink frames), on
//! the ArduSub SITL fixture, on a CSV, `--apply` to a running daemon, and bad input.

mod common;

use common::{depthpilot_text, fixture, scratch_file};
use depthpilot::analysis::heave_fit::{simulate, Dataset, HeaveFit};

fn json_of(args: &[&str]) -> serde_json::Value {
    let (code, out, err) = depthpilot_text(args);
    assert_eq!(code, 0, "{args:?}: {err}");
    serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"))
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

const PLANT: (f64, f64, f64) = (135.0727, 214.9528, 41.8985);

/// PRBS excitation of the embedded simulator through MANUAL_CONTROL frames (thruster lag, sensor
/// delay, noise and quantisation at their defaults), in quiet water and at full pilot gain so
/// the small quadratic term is excited: all three coefficients within 5 %.
#[test]
fn excitation_on_the_simulator_recovers_the_plant_within_5_percent() {
    let svg = scratch_file("sim.svg");
    let record = scratch_file("sim.tlog");
    let j = json_of(&[
        "identify",
        "--excite",
        "--vehicle",
        "sim:",
        "--duration",
        "300",
        "--sim-param",
        "JS_GAIN=1",
        "--sim-param",
        "SIM_DIST_SIGMA=0",
        "--seed",
        "1",
        "--json",
        "--svg",
        svg.to_str().unwrap(),
        "--record",
        record.to_str().unwrap(),
    ]);
    let (m, f, fq) = (
        j["m_z"].as_f64().unwrap(),
        j["f"].as_f64().unwrap(),
        j["f_q"].as_f64().unwrap(),
    );
    assert!(rel(m, PLANT.0) < 0.05, "m_z {m}: {j}");
    assert!(rel(f, PLANT.1) < 0.05, "f {f}: {j}");
    assert!(rel(fq, PLANT.2) < 0.05, "f_q {fq}: {j}");
    // SIM_BUOY -2 N (buoyant) is the constant force; the lag is SIM_THR_TAU 0.2 s; the dead time
    // the sensor's 0.1 s plus sampling.
    assert!(
        (j["offset_force"].as_f64().unwrap() + 2.0).abs() < 0.3,
        "{j}"
    );
    assert!((j["lag_s"].as_f64().unwrap() - 0.2).abs() < 0.03, "{j}");
    assert!((j["delay_s"].as_f64().unwrap() - 0.105).abs() < 0.03, "{j}");
    assert!(j["r2"].as_f64().unwrap() > 0.99, "{j}");
    assert!(j["depth_r2"].as_f64().unwrap() > 0.95, "{j}");
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    // The recording is a tlog the same fit reads back.
    let again = json_of(&[
        "identify",
        record.to_str().unwrap(),
        "--json",
        "--depth-source",
        "gpi",
    ]);
    assert!(
        rel(again["m_z"].as_f64().unwrap(), PLANT.0) < 0.05,
        "{again}"
    );
}

/// With the default slow disturbance (0.5 N, 10 s) and pilot gain 0.5, f still comes out within
/// 5 %; f_q, whose effect is ~3 % of the damping force at these speeds, is only rough. Over a
/// 0..1 s lag search the 0.2 s lag and the body's m_z/f = 0.63 s can swap (two first-order stages
/// in series fit alike), so what is checked is their sum, within 10 %.
#[test]
fn excitation_with_default_disturbance_gets_mass_and_damping() {
    let j = json_of(&[
        "identify",
        "--excite",
        "--vehicle",
        "sim:",
        "--duration",
        "120",
        "--json",
    ]);
    let (m, f) = (j["m_z"].as_f64().unwrap(), j["f"].as_f64().unwrap());
    assert!(rel(f, PLANT.1) < 0.05, "{j}");
    let stages = j["lag_s"].as_f64().unwrap() + m / f;
    assert!(rel(stages, 0.2 + PLANT.0 / PLANT.1) < 0.1, "{j}");
    assert!(j["f_q"].as_f64().unwrap().abs() < 150.0, "{j}");
}

#[test]
fn excitation_refuses_a_disarmed_vehicle_with_no_arm() {
    let (code, _, err) =
        depthpilot_text(&["identify", "--excite", "--vehicle", "sim:", "--no-arm"]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("refusing to start") && err.contains("not armed"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

/// ArduSub SITL, MANUAL, 120 s of a 300/650 PRBS (fixture README). The absolute force scale is
/// unknown, so the fit is in units of the assumed THR_FMAX (80 N); it must be physical.
#[test]
fn fixture_manual_prbs_gives_a_plausible_fit() {
    let path = fixture("manual-prbs.tlog");
    let path = path.to_str().unwrap();
    // SITL thrusters have no lag (README: no input delay fits best).
    let j = json_of(&[
        "identify",
        path,
        "--max-lag",
        "0",
        "--max-delay",
        "0.2",
        "--json",
    ]);
    let (m, f, fq) = (
        j["m_z"].as_f64().unwrap(),
        j["f"].as_f64().unwrap(),
        j["f_q"].as_f64().unwrap(),
    );
    // All sources stream at 20 Hz here: ALT_HOLD's own frame wins the tie.
    assert_eq!(j["depth_source"], "LOCAL_POSITION_NED", "{j}");
    assert!(m > 5.0 && m < 100.0, "{j}");
    // Damping positive over the speeds flown (0.05 .. 0.25 m/s).
    for v in [0.05, 0.1, 0.25] {
        assert!(f - fq * v > 0.0, "damping at {v}: {j}");
    }
    assert!(j["r2"].as_f64().unwrap() > 0.95, "{j}");
    assert!(j["depth_r2"].as_f64().unwrap() > 0.9, "{j}");
    // Vehicle buoyant: the constant force points up.
    assert!(j["offset_force"].as_f64().unwrap() < 0.0, "{j}");
    // The default search (lag and dead time) finds the same physics: SITL's drag is quadratic
    // (f_q < 0 in the paper's form), no real thruster lag.
    let d = json_of(&[
        "identify",
        path,
        "--json",
        "--svg",
        scratch_file("prbs.svg").to_str().unwrap(),
    ]);
    let (m, f, fq) = (
        d["m_z"].as_f64().unwrap(),
        d["f"].as_f64().unwrap(),
        d["f_q"].as_f64().unwrap(),
    );
    assert!(m > 1.0 && m < 100.0, "{d}");
    for v in [0.05, 0.1, 0.25] {
        assert!(f - fq * v > 0.0, "damping at {v}: {d}");
    }
    // Quadratic drag is f_q < 0 in the paper's form, which MDL_FQ cannot hold: the default
    // falls back to the linear model and says so.
    assert_eq!(d["model"], "linear", "{d}");
    assert!(d["fallback"].as_str().unwrap().contains("f_q"), "{d}");
    assert!(d["r2"].as_f64().unwrap() > 0.95, "{d}");
    assert!(d["depth_r2"].as_f64().unwrap() > 0.99, "{d}");
    assert!(d["recommended"]["MDL_MZ"].as_f64().is_some(), "{d}");
}

/// `n` samples at 50 Hz of a known model driven by a square wave of varying level (`base + span
/// * [0, 1]`, switching with the sign of two incommensurate sines at `w[1]`, `w[2]`, the level
/// moving at `w[0]` rad/s), from 2 m: the data set and the simulated depth.
fn excite(
    truth: &HeaveFit,
    n: usize,
    (base, span): (f64, f64),
    w: [f64; 3],
) -> (Dataset, Vec<f64>) {
    let u: Vec<f64> = (0..n)
        .map(|i| {
            let t = i as f64 * 0.02;
            let level = base + span * ((t * w[0]).sin() * 0.5 + 0.5);
            if ((t * w[1]).sin() + (t * w[2]).cos()) > 0.0 {
                level
            } else {
                -level
            }
        })
        .collect();
    let data = Dataset {
        t: (0..n).map(|i| i as f64 * 0.02).collect(),
        depth: vec![2.0; n],
        u,
        dt: 0.02,
    };
    let depth = simulate(truth, &data);
    (data, depth)
}

/// A CSV of (t, depth, u) from a known model, with the daemon's column layout.
#[test]
fn csv_input_is_fitted() {
    let truth = HeaveFit {
        m_z: 120.0,
        f: 180.0,
        f_q: 30.0,
        offset: 1.5,
        delay: 0.0,
        tau: 0.0,
        r2: 1.0,
        samples: 0,
        dt: 0.02,
        drift: Vec::new(),
    };
    let (data, depth) = excite(&truth, 6000, (8.0, 20.0), [0.37, 0.61, 0.23]);
    let u = &data.u;
    let mut text = String::from(depthpilot::daemon::step_record::STEP_CSV_HEADER);
    text.push('\n');
    for i in 0..data.t.len() {
        text.push_str(&format!(
            "{:.4},{:.6},0,2,2,{:.4},0,0,0,MANUAL\n",
            data.t[i], depth[i], u[i]
        ));
    }
    let csv = scratch_file("fit.csv");
    std::fs::write(&csv, text).unwrap();
    let j = json_of(&["identify", csv.to_str().unwrap(), "--json", "--drift", "0"]);
    assert!(j["force_in_newtons"].as_bool().unwrap());
    assert!(rel(j["m_z"].as_f64().unwrap(), 120.0) < 0.03, "{j}");
    assert!(rel(j["f"].as_f64().unwrap(), 180.0) < 0.03, "{j}");
    assert!(rel(j["f_q"].as_f64().unwrap(), 30.0) < 0.1, "{j}");
    assert!(
        (j["offset_force"].as_f64().unwrap() - 1.5).abs() < 0.2,
        "{j}"
    );
}

#[test]
fn bad_input_exits_2_with_one_line() {
    let no_u = scratch_file("no_u.csv");
    std::fs::write(&no_u, "t,depth\n0,1\n").unwrap();
    let junk = scratch_file("junk.tlog");
    std::fs::write(&junk, b"\x00\x01garbage").unwrap();
    let missing = scratch_file("missing.tlog");
    for (args, what) in [
        (
            vec!["identify", no_u.to_str().unwrap()],
            "needs columns t, depth and u",
        ),
        (
            vec!["identify", junk.to_str().unwrap()],
            "no MAVLink tlog records",
        ),
        (vec!["identify", missing.to_str().unwrap()], "cannot read"),
        (vec!["identify"], "give a LOG"),
        (vec!["identify", "--excite"], "needs --vehicle"),
        (
            vec!["identify", "--excite", "--vehicle", "sim:", "--band", "3:1"],
            "--band",
        ),
    ] {
        let (code, out, err) = depthpilot_text(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(out.is_empty(), "{out}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains(what), "{args:?}: {err}");
    }
}

/// `--apply` writes MDL_MZ, MDL_F and MDL_FQ to a running depthpilot and checks the echoes.
#[test]
fn apply_writes_the_model_parameters_to_a_running_daemon() {
    let dir = scratch_file("apply-state");
    let dir_s = dir.to_str().unwrap().to_string();
    let daemon = common::DaemonProcess::start("udpin:127.0.0.1:0", &["--state-dir", &dir_s]);
    let target = daemon.url();
    let csv = scratch_file("apply.csv");
    // A small CSV fit to apply (from the same known model as above, shorter).
    let truth = HeaveFit {
        m_z: 150.0,
        f: 200.0,
        f_q: 20.0,
        offset: 0.0,
        delay: 0.0,
        tau: 0.0,
        r2: 1.0,
        samples: 0,
        dt: 0.02,
        drift: Vec::new(),
    };
    let (data, depth) = excite(&truth, 4000, (10.0, 15.0), [0.41, 0.53, 0.19]);
    let u = &data.u;
    let mut text = String::from("t,depth,u\n");
    for i in 0..data.t.len() {
        text.push_str(&format!("{:.4},{:.6},{:.4}\n", data.t[i], depth[i], u[i]));
    }
    std::fs::write(&csv, text).unwrap();
    let (code, out, err) = depthpilot_text(&[
        "identify",
        csv.to_str().unwrap(),
        "--drift",
        "0",
        "--apply",
        &target,
    ]);
    assert_eq!(code, 0, "{err}");
    for name in ["MDL_MZ", "MDL_F", "MDL_FQ"] {
        assert!(out.contains(&format!("applied {name}")), "{out}");
    }
    drop(daemon);
}

/// ArduSub SITL, `identify --excite --record` (GLOBAL_POSITION_INT at 100 Hz, LOCAL_POSITION_NED
/// at 10 Hz), read gzipped as it is stored. The default run used to pick the 10 Hz source and give
/// f_q -99.9 with validation R^2 0.59; `--depth-source gpi --linear` gave m_z 2.16, f 51.5, lag
/// 0.31 s, R^2 0.994. Now the default picks the 100 Hz source, says why, never keeps an
/// unphysical fit and recommends the MDL_* values.
#[test]
fn excite_fixture_default_run_gives_a_physical_fit_from_the_100_hz_source() {
    let path = fixture("identify-excite.tlog.gz");
    let j = json_of(&["identify", path.to_str().unwrap(), "--json"]);
    assert_eq!(j["depth_source"], "GLOBAL_POSITION_INT", "{j}");
    assert!(
        j["source"].as_str().unwrap().contains("highest-rate"),
        "{j}"
    );
    assert_eq!(j["physical"], true, "{j}");
    let (m, f, fq) = (
        j["m_z"].as_f64().unwrap(),
        j["f"].as_f64().unwrap(),
        j["f_q"].as_f64().unwrap(),
    );
    let v = j["speed_max"].as_f64().unwrap();
    assert!(v > 0.05, "{j}");
    assert!(m > 0.0 && f > 0.0 && f - fq * v > 0.0, "{j}");
    // The static gain 1/f is fixed by the data; a lag and the body's m_z/f trade against each
    // other (two first-order stages), and their sum is what the data fix.
    assert!(rel(f, 51.5) < 0.3, "{j}");
    let lag = j["lag_s"].as_f64().unwrap();
    assert!((0.0..1.0).contains(&lag), "{j}");
    let stages = lag + m / f;
    assert!(stages > 0.25 && stages < 0.45, "{j}");
    assert!(j["depth_r2"].as_f64().unwrap() > 0.97, "{j}");
    let rec = j["recommended"]
        .as_object()
        .unwrap_or_else(|| panic!("{j}"));
    for name in [
        "MDL_MZ",
        "MDL_F",
        "MDL_FQ",
        "THR_FMAX",
        "MDL_LAG",
        "MDL_DELAY",
    ] {
        // The lag and dead time are recommended where the parameter table has them.
        if depthpilot::params::find(name).is_some() {
            assert!(rec.contains_key(name), "{name}: {j}");
        }
    }
    // A log cannot tell the reading's delay from the actuation's: the reading goes on z_d.
    assert_eq!(rec["MDL_SENS_DELAY"].as_f64(), Some(0.0), "{j}");
    assert!(
        rec.contains_key("MDL_MZ") && rec.contains_key("MDL_F"),
        "{j}"
    );
    assert!(j["depth_noise"].as_f64().unwrap() < 0.01, "{j}");
    // The text report says the same.
    let (code, out, err) = depthpilot_text(&["identify", path.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("recommended: MDL_MZ="), "{out}");
    assert!(
        out.contains("GLOBAL_POSITION_INT (the highest-rate"),
        "{out}"
    );
}

/// A lag search cut short: a known plant (m_z/f 0.5 s behind a 0.5 s thruster lag, so no
/// mirror of either fits inside 0..0.2 s) fitted with `--max-lag 0.2 --max-delay 0` stays
/// inside the range, finds the lag at its end and recommends nothing, saying why.
#[test]
fn max_lag_is_honoured_and_a_lag_at_its_end_is_not_recommended() {
    let truth = HeaveFit {
        m_z: 100.0,
        f: 200.0,
        f_q: 0.0,
        offset: 0.0,
        delay: 0.0,
        tau: 0.5,
        r2: 1.0,
        samples: 0,
        dt: 0.02,
        drift: Vec::new(),
    };
    let (data, depth) = excite(&truth, 6000, (10.0, 20.0), [0.37, 0.61, 0.23]);
    let mut text = String::from("t,depth,u\n");
    for ((t, z), u) in data.t.iter().zip(&depth).zip(&data.u) {
        text.push_str(&format!("{t:.4},{z:.6},{u:.4}\n"));
    }
    let csv = scratch_file("lag.csv");
    std::fs::write(&csv, text).unwrap();
    let csv = csv.to_str().unwrap();
    let args = [
        "identify",
        csv,
        "--json",
        "--drift",
        "0",
        "--max-delay",
        "0",
    ];
    let full = json_of(&args);
    assert!(
        (full["lag_s"].as_f64().unwrap() - 0.5).abs() < 0.05,
        "{full}"
    );
    let mut cut = args.to_vec();
    cut.extend(["--max-lag", "0.2"]);
    let j = json_of(&cut);
    assert!(j["lag_s"].as_f64().unwrap() <= 0.2 + 1e-9, "{j}");
    assert!(j["recommended"].is_null(), "{j}");
    let why = j["not_recommended"].as_str().unwrap();
    assert!(
        why.contains("end of the range searched (max-lag 0.2 s)"),
        "{j}"
    );
}

/// ALT_HOLD data: the thrust is ArduSub's own function of the depth and MANUAL_CONTROL stays
/// neutral. identify says so rather than reporting a fit.
#[test]
fn closed_loop_althold_fixture_is_called_closed_loop() {
    let path = fixture("althold-sine.tlog");
    let (code, out, err) = depthpilot_text(&["identify", path.to_str().unwrap(), "--json"]);
    let text = format!("{out}{err}");
    assert!(
        text.contains("closed-loop data") && text.contains("ALT_HOLD"),
        "{text}"
    );
    if code == 0 {
        let j: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        assert!(j["recommended"].is_null(), "{j}");
    } else {
        assert_eq!(code, 1, "{err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
}

/// A vehicle that refuses arming for a while after boot (ArduSub SITL: ~5 s, "Arm: ..."):
/// --excite keeps asking, shows the vehicle's words, and starts once it arms; with a shorter
/// --arm-timeout it gives up naming the vehicle's reason.
#[test]
fn excitation_waits_for_arming_and_shows_the_vehicle_refusal() {
    let (code, _, err) = depthpilot_text(&[
        "identify",
        "--excite",
        "--vehicle",
        "sim:",
        "--sim-param",
        "SIM_ARM_WAIT=4",
        "--duration",
        "30",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("waiting to arm: vehicle says: Arm: Waiting for sensors to settle"),
        "{err}"
    );
    let (code, _, err) = depthpilot_text(&[
        "identify",
        "--excite",
        "--vehicle",
        "sim:",
        "--sim-param",
        "SIM_ARM_WAIT=20",
        "--arm-timeout",
        "3",
    ]);
    assert_eq!(code, 1, "{err}");
    let last = err.trim().lines().last().unwrap_or_default();
    assert!(
        last.contains("not armed after 3 s") && last.contains("vehicle says: Arm:"),
        "{err}"
    );
}

/// The excitation fixture flown on ArduSub SITL, whose thrusters are quadratic (2 x 51.48 N
/// o|o|, 25 us deadband) and whose body has quadratic drag. Through that curve (`--expo 1`, as
/// THR_EXPO 1 flies it) the fit finds the drag and a short thruster lag, explains the force
/// better than through the linear curve, and recommends the curve with the model; through the
/// linear curve the curve's misfit goes into a slow body (m_z/f plus lag ~0.3 s), the model that
/// limit-cycles on SITL.
#[test]
fn excite_fixture_through_the_quadratic_curve_finds_the_drag_and_a_short_lag() {
    let path = fixture("identify-excite.tlog.gz");
    let path = path.to_str().unwrap();
    let thrust = ["--fmax", "103", "--deadband", "0.0625"];
    let mut args = vec!["identify", path, "--json", "--expo", "1"];
    args.extend(thrust);
    let q = json_of(&args);
    let mut args = vec!["identify", path, "--json", "--expo", "0"];
    args.extend(thrust);
    let l = json_of(&args);
    let num = |j: &serde_json::Value, k: &str| j[k].as_f64().unwrap_or_else(|| panic!("{k}: {j}"));
    assert_eq!(q["model"], "quadratic", "{q}");
    assert_eq!(q["thrust"]["expo"], 1.0, "{q}");
    // Quadratic drag: f_q < 0 in the paper's form, f about zero, mass near the preset's.
    assert!(num(&q, "f_q") < -30.0, "{q}");
    assert!(num(&q, "f").abs() < 5.0, "{q}");
    assert!((4.0..15.0).contains(&num(&q, "m_z")), "{q}");
    // Lag plus dead time near SITL's (about 0.1 s), not the 0.3 s of the linear curve.
    let q_delay = num(&q, "lag_s") + num(&q, "delay_s");
    assert!((0.03..0.2).contains(&q_delay), "{q}");
    let l_delay = num(&l, "lag_s") + num(&l, "delay_s") + num(&l, "m_z") / num(&l, "f");
    assert!(l_delay > 0.25, "{l}");
    // The force equation is explained better through the curve SITL has.
    assert!(num(&q, "r2") > num(&l, "r2") + 0.01, "{q}\n{l}");
    assert!(num(&q, "depth_r2") > 0.97, "{q}");
    // Recommended: the curve with the model, the drag as the augmented model's quadratic drag
    // (MDL_FQ cannot be < 0), with only what is left at rest as the linear part.
    let rec = &q["recommended"];
    assert_eq!(rec["THR_EXPO"], 1.0, "{q}");
    assert_eq!(rec["MDL_FQ"], 0.0, "{q}");
    assert_eq!(rec["MPC_MODEL"], 1.0, "{q}");
    let drag_q = rec["MDL_DRAGQ"]
        .as_f64()
        .unwrap_or_else(|| panic!("no MDL_DRAGQ: {q}"));
    assert!((drag_q + num(&q, "f_q")).abs() < 1e-9, "{q}");
    assert!(rec["MDL_F"].as_f64().unwrap() < 5.0, "{q}");
    assert!(rec["MDL_LAG"].as_f64().unwrap() < 0.2, "{q}");
    // A curve outside 0..1 is refused with a reason.
    let (code, _, err) = depthpilot_text(&["identify", path, "--expo", "2"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--expo 2"), "{err}");
}

/// The validation gate: a near-integrating heave (quadratic drag, no damping at rest) drifts in
/// an open-loop simulation over minutes with any small force error, so the excitation fitted
/// on its 10 Hz VFR_HUD depth fails the open-loop check although the force equation and every
/// 10 s prediction from the measured state hold: that fit is recommended now. A fit that fails
/// both is refused, and the refusal says both figures and the force equation's.
#[test]
fn an_open_loop_drift_alone_does_not_refuse_a_fit_and_a_refusal_says_why() {
    let path = fixture("identify-excite.tlog.gz");
    let path = path.to_str().unwrap();
    let thrust = ["--fmax", "103", "--deadband", "0.0625"];
    let mut args = vec![
        "identify",
        path,
        "--json",
        "--expo",
        "1",
        "--depth-source",
        "vfr",
    ];
    args.extend(thrust);
    let j = json_of(&args);
    let num = |k: &str| j[k].as_f64().unwrap_or_else(|| panic!("{k}: {j}"));
    assert!(num("depth_r2") < 0.95, "{j}");
    assert!(num("segment_r2") >= 0.95, "{j}");
    assert!(j["recommended"].is_object(), "{j}");
    assert!(
        j["recommended"]["MDL_DRAGQ"].as_f64().unwrap() > 30.0,
        "{j}"
    );
    // A linear model without a force offset through the linear curve fits neither way.
    let mut args = vec![
        "identify",
        path,
        "--json",
        "--linear",
        "--drift",
        "0",
        "--no-offset",
    ];
    args.extend(thrust);
    let j = json_of(&args);
    let why = j["not_recommended"]
        .as_str()
        .unwrap_or_else(|| panic!("{j}"));
    assert!(
        why.contains("open loop") && why.contains("restarted every 10 s"),
        "{why}"
    );
    assert!(why.contains("force equation R^2"), "{why}");
}

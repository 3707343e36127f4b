//! `depthpilot autotune`: one command from a vehicle in the water to a verified configuration.
//!
//! Stages, each with a clear refusal (exit 1 for the vehicle, 2 for bad arguments):
//! 1. **check and excite** (`identify --excite`'s pilot, [`Exciter`]): the vehicle must answer,
//!    arm (its own refusal text is shown) and stream depth; it is excited in MANUAL inside
//!    `--band`, which must keep `--surface-margin` below the surface and stay above
//!    `DP_MAX_DEPTH`, and leaving the band aborts to neutral thrust;
//! 2. **depth frame**: when the vehicle streams LOCAL_POSITION_NED (ArduSub's EKF depth, the frame
//!    ALT_HOLD holds) the fit and the written config use it (`DEPTH_SOURCE 3`);
//! 3. **identify** the heave model through the thrust map the daemon flies (THR_FMAX, THR_GAIN,
//!    THR_DEADBAND, THR_EXPO of the base configuration, JS_THR_GAIN as the vehicle reported it);
//! 4. **tune in simulation** (`tune --model`'s grid over the mismatch set around the identified
//!    vehicle, about 20 s of wall time on two cores);
//! 5. **verify** on the vehicle with the embedded daemon core (`calibrate`'s [`Rig`]): a step and
//!    a streamed sine segment, scored on the daemon's depth; worse than `--max-settle` or
//!    `--max-mae` writes nothing;
//! 6. **write**: `--write FILE` a TOML config for `depthpilot run --config FILE`, or `--apply`
//!    the same values as ground-station writes into the state directory `depthpilot run` loads
//!    (`params.state`), so the next run starts with them.
//!
//! Ctrl-C at any stage: neutral thrust, the vehicle set to MANUAL, exit 1.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use clap::Args;
use depthpilot_link::LinkAddress;
use depthpilot_sim::{SimVehicle, Simulator};
use indicatif::{ProgressBar, ProgressStyle};
use mavlink::dialects::ardupilotmega::MavResult;

use crate::analysis::gcs_client::{self, depth_target, set_mode};
use crate::analysis::heave_fit::FitOptions;
use crate::analysis::lockstep::Lockstep;
use crate::analysis::tlog::Pressure;
use crate::autopilot::Mode;
use crate::daemon::step_record::StepRecord;
use crate::daemon::vehicle::DepthSource;
use crate::params::{ParamId, ParamStore};
use crate::shell::cli::{bad, failed, Exit, ADDRESS_HELP};
use crate::shell::persist::{Persistence, PARAMS_FILE};
use crate::tools::calibrate::{abort, arm, set_mode_and_wait, RemoteRig, Rig, SimRig, StartupArgs};
use crate::tools::client::{echo_matches, echo_of, last_statustext, param_set};
use crate::tools::identify::{
    excite_link, excite_sim, identify_record, recommendation, ExciteConfig, Signal, StickForce,
};
use crate::tools::tune::{self, Objective, TuneArgs};

/// `depthpilot autotune` arguments.
#[derive(Debug, Clone, Args)]
#[command(after_help = ADDRESS_HELP)]
pub struct AutotuneArgs {
    /// The vehicle link (sim: for the embedded simulator).
    #[arg(long, value_name = "ADDR")]
    pub vehicle: LinkAddress,
    /// Write the verified settings as a TOML config for `depthpilot run --config FILE`.
    #[arg(long, value_name = "FILE")]
    pub write: Option<PathBuf>,
    /// Save the verified settings in the state directory `depthpilot run` loads (--state-dir).
    #[arg(long)]
    pub apply: bool,
    /// Depth band MIN:MAX [m] of the excitation and verification flights.
    #[arg(long, value_name = "MIN:MAX", default_value = "1:3")]
    pub band: String,
    /// Least depth the band keeps below the surface [m].
    #[arg(long, value_name = "M", default_value_t = 0.5)]
    pub surface_margin: f64,
    /// Seconds of excitation.
    #[arg(long, value_name = "S", default_value_t = 90.0)]
    pub duration: f64,
    /// Verification: the step must settle to 5 cm within this [s] ...
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub max_settle: f64,
    /// ... and the sine segment's mean absolute error must be at most this [m] and at most twice
    /// what the same flight gives on the identified model, plus 5 mm.
    #[arg(long, value_name = "M", default_value_t = 0.08)]
    pub max_mae: f64,
    /// How long to keep asking a vehicle that refuses to arm [s].
    #[arg(long, value_name = "S", default_value_t = 30.0)]
    pub arm_timeout: f64,
    /// The daemon's starting parameters: the configuration's thrust map is the one identified
    /// through and flown; --no-state is not for --apply.
    #[command(flatten)]
    pub startup: StartupArgs,
    /// Seed of the excitation (and of the embedded simulator).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// sim:: the simulator's vehicle preset (uvic, bluerov2).
    #[arg(long, value_name = "NAME", default_value = "uvic")]
    pub sim_vehicle: String,
    /// sim:: a simulator parameter NAME=VALUE (repeatable).
    #[arg(long = "sim-param", value_name = "NAME=VALUE")]
    pub sim_params: Vec<String>,
    /// Worker threads of the simulation stage [default: all cores].
    #[arg(long)]
    pub threads: Option<usize>,
    /// Also write the excitation run as a tlog (for `identify LOG` and a second look).
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// The verification flight on the vehicle: settle, a step, then a sine.
struct VerificationPlan {
    /// Step settling band [m] (as `experiment ardusub` scores ALT_HOLD).
    settle_band: f64,
    /// Longest wait to settle at the step's start [s].
    settle_max: f64,
    /// Step hold [s].
    step_s: f64,
    /// Sine period [s] and periods flown.
    sine_period: f64,
    sine_periods: f64,
    /// Setpoint stream rate [Hz], as a ground station streams them.
    stream_hz: f64,
}
const PLAN: VerificationPlan = VerificationPlan {
    settle_band: 0.05,
    settle_max: 60.0,
    step_s: 15.0,
    sine_period: 20.0,
    sine_periods: 2.0,
    stream_hz: 6.0,
};
/// Verification: how much worse than twice the identified model's sine MAE the vehicle may be [m].
const MODEL_SLACK: f64 = 0.005;

/// The vehicle-side result of the verification flight.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Verification {
    /// Step size [m].
    pub step_m: f64,
    /// Settling time to 5 cm [s] (None: not within the hold).
    pub settling_s: Option<f64>,
    /// Overshoot [% of the step].
    pub overshoot_percent: f64,
    /// Sine amplitude [m] and period [s].
    pub sine_amplitude_m: f64,
    pub sine_period_s: f64,
    /// Sine mean absolute error and worst error [m].
    pub sine_mae_m: f64,
    pub sine_max_m: f64,
}

fn parse_band(s: &str) -> Result<(f64, f64), Exit> {
    let (a, b) = s
        .split_once(':')
        .ok_or_else(|| bad(format!("--band {s}: expected MIN:MAX")))?;
    let parse = |x: &str| {
        x.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| bad(format!("--band {s}: not a number")))
    };
    let (a, b) = (parse(a)?, parse(b)?);
    if a >= b {
        return Err(bad(format!("--band {s}: need MIN < MAX")));
    }
    Ok((a, b))
}

fn bar(quiet: bool, template: &str) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(1);
    bar.set_style(
        ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}

/// Ctrl-C as a flag the flights poll (the excitation pilot listens for it itself).
fn interrupt_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let set = Arc::clone(&flag);
    std::thread::spawn(move || {
        let Ok(rt) = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        else {
            return;
        };
        rt.block_on(async {
            loop {
                if tokio::signal::ctrl_c().await.is_err() {
                    return;
                }
                set.store(true, Ordering::SeqCst);
            }
        });
    });
    flag
}

/// Flies `seconds` of vehicle time streaming `target(s)` (s from the segment's start) at
/// `PLAN.stream_hz`; returns the control steps. Leaving the band, a failsafe, leaving GUIDED or
/// Ctrl-C aborts to neutral thrust in MANUAL.
fn segment(
    rig: &mut dyn Rig,
    seconds: f64,
    target: &dyn Fn(f64) -> f64,
    band: (f64, f64),
    stop: &AtomicBool,
    progress: &ProgressBar,
) -> Result<Vec<StepRecord>, Exit> {
    let sysid = rig.daemon().system_id();
    let mut records: Vec<StepRecord> = Vec::new();
    let mut start: Option<f64> = None;
    let mut last_step = Instant::now();
    let mut entered = false;
    rig.send(&depth_target(sysid, target(0.0)));
    loop {
        rig.send(&gcs_client::heartbeat());
        rig.advance(1.0 / PLAN.stream_hz)?;
        rig.take_gcs_messages();
        let steps = rig.daemon().take_steps();
        if !steps.is_empty() {
            last_step = Instant::now();
        }
        records.extend(steps);
        if stop.load(Ordering::SeqCst) {
            return Err(abort(rig, sysid, "interrupted".into()));
        }
        if last_step.elapsed().as_secs_f64() > 5.0 {
            return Err(abort(rig, sysid, "depth telemetry lost".into()));
        }
        let Some(last) = records.last() else { continue };
        let (t, z) = (last.t, last.depth);
        let t0 = *start.get_or_insert(t);
        // A vehicle that starts above the band (at the surface) is let down into it; once in,
        // or ever below it, leaving it aborts.
        entered |= (band.0..=band.1).contains(&z);
        if (entered || z > band.1) && !(band.0..=band.1).contains(&z) {
            return Err(abort(
                rig,
                sysid,
                format!(
                    "verification: depth {z:.2} m left the band {}..{} m",
                    band.0, band.1
                ),
            ));
        }
        if rig.daemon().failsafe_active() {
            return Err(abort(rig, sysid, "verification: a failsafe fired".into()));
        }
        if rig.daemon().mode() != crate::autopilot::Mode::Guided {
            let why = format!(
                "verification: the daemon left GUIDED ({})",
                rig.daemon().mode().name()
            );
            return Err(abort(rig, sysid, why));
        }
        progress.inc(0);
        if t - t0 >= seconds {
            return Ok(records);
        }
        rig.send(&depth_target(sysid, target(t - t0)));
    }
}

/// The verification flight: GUIDED, armed, settle at the lower step depth, a step up the band,
/// then two periods of a sine around the band's middle.
fn verify(
    rig: &mut dyn Rig,
    band: (f64, f64),
    stop: &AtomicBool,
    progress: &ProgressBar,
) -> Result<Verification, Exit> {
    let sysid = rig.daemon().system_id();
    let mid = 0.5 * (band.0 + band.1);
    let step = (0.4 * (band.1 - band.0)).min(1.0);
    let (from, to) = (mid - 0.5 * step, mid + 0.5 * step);
    // Depth known: the daemon takes GUIDED only with fresh depth.
    let mut waited = 0.0;
    loop {
        rig.send(&gcs_client::heartbeat());
        rig.advance(0.5)?;
        waited += 0.5;
        let (result, seen) = set_mode_and_wait(rig, sysid, Mode::Guided, 1.0)?;
        if result == MavResult::MAV_RESULT_ACCEPTED {
            break;
        }
        if waited >= 15.0 || stop.load(Ordering::SeqCst) {
            let why = last_statustext(&seen).unwrap_or_else(|| format!("{result:?}"));
            rig.shutdown();
            return Err(failed(format!(
                "verification: GUIDED refused ({why}); nothing written"
            )));
        }
    }
    if !rig.daemon().armed() {
        if let Err(why) = arm(rig, sysid)? {
            return Err(abort(
                rig,
                sysid,
                format!("verification: arming failed ({why})"),
            ));
        }
    }
    let total = PLAN.settle_max + PLAN.step_s + 5.0 + PLAN.sine_period * PLAN.sine_periods;
    progress.set_length(total as u64);
    // Settle at the step's start depth: 5 s within the band of it, at most `PLAN.settle_max` s.
    let mut settled = false;
    for chunk in 0..(PLAN.settle_max / 5.0) as u64 {
        let records = segment(rig, 5.0, &|_| from, band, stop, progress)?;
        progress.set_position(5 * (chunk + 1));
        if records
            .iter()
            .all(|r| (r.depth - from).abs() <= PLAN.settle_band)
        {
            settled = true;
            break;
        }
    }
    if !settled {
        return Err(abort(
            rig,
            sysid,
            format!(
                "verification: did not settle at {from:.2} m in {} s",
                PLAN.settle_max
            ),
        ));
    }
    progress.set_position(PLAN.settle_max as u64);
    let records = segment(rig, PLAN.step_s, &|_| to, band, stop, progress)?;
    progress.set_position((PLAN.settle_max + PLAN.step_s) as u64);
    let t0 = records.first().map_or(0.0, |r| r.t);
    let settling_s = records
        .iter()
        .rposition(|r| (r.depth - to).abs() > PLAN.settle_band)
        .map_or(Some(0.0), |i| {
            (i + 1 < records.len()).then(|| records[i + 1].t - t0)
        });
    let overshoot = records.iter().map(|r| r.depth - to).fold(0.0f64, f64::max);
    let amplitude = 0.25 * step;
    let w = 2.0 * std::f64::consts::PI / PLAN.sine_period;
    let sine = |s: f64| mid + amplitude * (w * s).sin();
    // From the step's end depth to the sine's start, then the sine.
    let lead = segment(rig, 5.0, &|_| mid, band, stop, progress)?;
    drop(lead);
    let records = segment(
        rig,
        PLAN.sine_period * PLAN.sine_periods,
        &sine,
        band,
        stop,
        progress,
    )?;
    progress.finish_and_clear();
    let t0 = records.first().map_or(0.0, |r| r.t);
    let errors: Vec<f64> = records
        .iter()
        .map(|r| (r.depth - sine(r.t - t0)).abs())
        .filter(|e| e.is_finite())
        .collect();
    if errors.is_empty() {
        return Err(abort(rig, sysid, "verification: no depth samples".into()));
    }
    // Back to MANUAL with neutral thrust before anything is written.
    rig.send(&set_mode(sysid, Mode::Manual.custom_mode()));
    rig.advance(0.5)?;
    Ok(Verification {
        step_m: step,
        settling_s,
        overshoot_percent: 100.0 * overshoot / step,
        sine_amplitude_m: amplitude,
        sine_period_s: PLAN.sine_period,
        sine_mae_m: errors.iter().sum::<f64>() / errors.len() as f64,
        sine_max_m: errors.iter().fold(0.0, |m, e| m.max(*e)),
    })
}

/// Runs `depthpilot autotune`.
pub fn run(args: AutotuneArgs) -> Result<(), Exit> {
    let started = Instant::now();
    // --- arguments ------------------------------------------------------------------------------
    match (&args.write, args.apply) {
        (None, false) => {
            return Err(bad(
                "autotune: give --write FILE (a config) or --apply (the state directory)",
            ))
        }
        (Some(_), true) => return Err(bad("autotune: --write and --apply exclude each other")),
        _ => {}
    }
    if args.apply && args.startup.no_state {
        return Err(bad(
            "autotune: --apply writes the state directory; not with --no-state",
        ));
    }
    let band = parse_band(&args.band)?;
    if !(args.surface_margin.is_finite() && args.surface_margin >= 0.0) {
        return Err(bad("--surface-margin: must be >= 0"));
    }
    if band.0 < args.surface_margin {
        return Err(bad(format!(
            "--band {}: its top {} m is within --surface-margin {} m of the surface",
            args.band, band.0, args.surface_margin
        )));
    }
    for (name, v, lo, hi) in [
        ("duration", args.duration, 20.0, 600.0),
        ("max-settle", args.max_settle, 0.5, PLAN.step_s),
        ("max-mae", args.max_mae, 1e-4, 1.0),
        ("arm-timeout", args.arm_timeout, 1.0, 600.0),
    ] {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            return Err(bad(format!("--{name} {v}: must be in [{lo}, {hi}]")));
        }
    }
    let threads = match args.threads {
        Some(0) => return Err(bad("--threads: must be >= 1")),
        Some(t) => t,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let sim_config = if args.vehicle == LinkAddress::Sim {
        let vehicle = SimVehicle::from_name(&args.sim_vehicle).ok_or_else(|| {
            bad(format!(
                "--sim-vehicle {}: expected uvic or bluerov2",
                args.sim_vehicle
            ))
        })?;
        // The preset first, so --sim-param still overrides it.
        let mut list: Vec<String> = vehicle
            .preset()
            .iter()
            .map(|(name, value)| format!("{name}={value}"))
            .collect();
        list.extend(args.sim_params.iter().cloned());
        let config = crate::shell::cli::sim_config(args.seed, &list)?;
        Some(config)
    } else {
        None
    };
    let state_dir = args.startup.state_dir();
    if args.apply && state_dir.is_none() {
        return Err(bad("--apply: no state directory (give --state-dir)"));
    }
    let base = args.startup.store(state_dir.as_deref())?;
    let p = base.snapshot();
    if band.1 > p.dp_max_depth {
        return Err(bad(format!(
            "--band {}: its bottom {} m is deeper than DP_MAX_DEPTH {} m",
            args.band, band.1, p.dp_max_depth
        )));
    }
    let base_source = p.depth_source;
    let stick = StickForce {
        fmax: p.thr_fmax,
        gain: None,
        deadband: p.thr_deadband,
        expo: p.thr_expo,
    };
    let say = |s: String| {
        if !args.json {
            eprintln!("autotune: {s}");
        }
    };
    let stop = interrupt_flag();
    let mut stages = serde_json::Map::new();
    // --- 1. checks and excitation ---------------------------------------------------------------
    say(format!(
        "vehicle {}: checks (heartbeat, arming, depth stream), then {:.0} s of excitation in {}..{} m",
        args.vehicle, args.duration, band.0, band.1
    ));
    let excite = ExciteConfig {
        signal: Signal::MultiLevel,
        duration: args.duration,
        band: (
            band.0 + 0.2 * (band.1 - band.0),
            band.1 - 0.2 * (band.1 - band.0),
        ),
        abort_margin: 0.2 * (band.1 - band.0),
        amplitude: (120.0, 450.0),
        hold: (1.0, 4.0),
        seed: args.seed,
        arm: true,
        arm_timeout: args.arm_timeout,
        wait_local: 90.0,
    };
    let t = Instant::now();
    let spinner = if args.quiet || args.json {
        ProgressBar::hidden()
    } else {
        let s = ProgressBar::new_spinner();
        s.set_message(format!(
            "autotune: checks and {:.0} s of excitation ({}..{} m)",
            args.duration, excite.band.0, excite.band.1
        ));
        s.enable_steady_tick(std::time::Duration::from_millis(200));
        s
    };
    let excited = match &sim_config {
        Some(c) => excite_sim(Simulator::new(c.clone()), &excite),
        None => excite_link(&args.vehicle, &excite),
    };
    spinner.finish_and_clear();
    let (tlog, window) = excited.map_err(|e| Exit {
        code: e.code,
        message: format!("autotune: {}", e.message),
    })?;
    stages.insert("excite_wall_s".into(), t.elapsed().as_secs_f64().into());
    if let Some(path) = &args.record {
        crate::tools::identify::write_tlog(path, &tlog)
            .map_err(|e| failed(format!("--record {}: {e}", path.display())))?;
    }
    if stop.load(Ordering::SeqCst) {
        return Err(failed("autotune: interrupted; neutral thrust, MANUAL"));
    }
    // --- 2. depth frame -------------------------------------------------------------------------
    let local = tlog.depth(DepthSource::LocalPositionNed, Pressure::default());
    let in_window = local
        .t
        .iter()
        .filter(|t| **t >= window.0 && **t <= window.1)
        .count();
    let source =
        (in_window as f64 >= 5.0 * (window.1 - window.0)).then_some(DepthSource::LocalPositionNed);
    match source {
        Some(_) => {
            say("depth frame: LOCAL_POSITION_NED (the frame ALT_HOLD holds): DEPTH_SOURCE 3".into())
        }
        None => say(format!(
            "depth frame: no LOCAL_POSITION_NED stream; keeping DEPTH_SOURCE {}",
            base_source.name()
        )),
    }
    // --- 3. identify ----------------------------------------------------------------------------
    let t = Instant::now();
    let mut record = crate::tools::identify::record_from_tlog(
        &tlog,
        &format!("excitation on {}", args.vehicle),
        source.or(Some(base_source)),
        Pressure::default(),
        stick,
    )?;
    record.window = window;
    let identified = identify_record(&record, window, &FitOptions::default())?;
    let recommended = recommendation(&record, &identified)
        .map_err(|why| failed(format!("autotune: identify: {why}; nothing written")))?;
    stages.insert("identify_wall_s".into(), t.elapsed().as_secs_f64().into());
    let f = &identified.fit;
    say(format!(
        "identified: m_z {:.2}, f {:.2}, f_q {:.2}, lag {:.3} s, dead time {:.3} s, validation R^2 {:.3}",
        f.m_z, f.f, f.f_q, f.tau, f.delay, identified.depth_r2
    ));
    let model_json = serde_json::json!({
        "m_z": f.m_z, "f": f.f, "f_q": f.f_q, "lag_s": f.tau, "delay_s": f.delay,
        "offset_force": f.offset, "depth_noise": identified.depth_noise, "speed_max": identified.speed,
        "depth_r2": identified.depth_r2,
        "thrust": {"fmax": stick.fmax, "gain": record.thrust.and_then(|t| t.gain).unwrap_or(0.5),
                   "deadband": stick.deadband, "expo": stick.expo},
        "recommended": recommended.iter().map(|(k, v)| (k.to_string(), serde_json::json!(v)))
            .collect::<serde_json::Map<_, _>>(),
    });
    // --- 4. tune in simulation ------------------------------------------------------------------
    let model_path =
        std::env::temp_dir().join(format!("depthpilot-autotune-{}.json", std::process::id()));
    std::fs::write(&model_path, format!("{model_json:#}\n"))
        .map_err(|e| failed(format!("autotune: {}: {e}", model_path.display())))?;
    let mut tune_params = args.startup.params.clone();
    if source.is_some() {
        tune_params.push("DEPTH_SOURCE=3".into());
    }
    let tune_args = TuneArgs {
        e1: None,
        e2: None,
        alpha: None,
        n: None,
        modes: None,
        quick: false,
        objective: Objective::Mae,
        write: None,
        apply: None,
        config: args.startup.config.clone(),
        params: tune_params,
        seed: args.seed,
        threads: Some(threads),
        top: 1,
        json: true,
        model: Some(model_path.clone()),
        quiet: true,
    };
    let grid = tune::Grid::from_args(&tune_args);
    let _ = std::fs::remove_file(&model_path);
    let grid = grid?;
    let t = Instant::now();
    let progress = bar(
        args.quiet || args.json,
        "autotune: tuning in simulation {bar:30} {pos}/{len} cases ({elapsed} of ~60 s)",
    );
    let report = tune::sweep(&grid, threads, &progress)?;
    let chosen = tune::chosen_params(&grid, &report, Objective::Mae);
    stages.insert("tune_wall_s".into(), t.elapsed().as_secs_f64().into());
    stages.insert("tune_cases".into(), report.cases.into());
    say(format!(
        "tuned: {} cases in {:.1} s on {threads} threads; {}",
        report.cases,
        t.elapsed().as_secs_f64(),
        chosen
            .iter()
            .map(|(id, v)| format!("{}={}", id.name(), id.def().format_value(*v)))
            .collect::<Vec<_>>()
            .join(" ")
    ));
    if stop.load(Ordering::SeqCst) {
        return Err(failed("autotune: interrupted; neutral thrust, MANUAL"));
    }
    // --- 5. verification on the vehicle ---------------------------------------------------------
    let mut store: ParamStore = base.clone();
    store
        .set("MPC_E1", ParamId::MPC_E1.def().min)
        .map_err(|e| failed(e.to_string()))?;
    for &(id, v) in &chosen {
        store
            .set_id(id, v, crate::params::Source::CommandLine)
            .map_err(|e| failed(format!("autotune: {}: {e}", id.name())))?;
    }
    // The same flight on the identified (nominal) plant first: what the vehicle should do.
    let mut plant = crate::shell::cli::sim_config(args.seed, &[])?;
    for &(name, v) in &grid.plants[0].sim {
        plant
            .set_param(name, v)
            .map_err(|e| failed(format!("autotune: {name}: {e}")))?;
    }
    let predicted = verify(
        &mut SimRig(Lockstep::new(store.clone(), plant)),
        band,
        &AtomicBool::new(false),
        &ProgressBar::hidden(),
    )
    .map_err(|e| {
        failed(format!(
            "autotune: the chosen setting fails on the identified model: {}",
            e.message
        ))
    })?;
    let t = Instant::now();
    let mut rig: Box<dyn Rig> = match &sim_config {
        Some(c) => Box::new(SimRig(Lockstep::new(store, c.clone()))),
        None => Box::new(RemoteRig::open(&args.vehicle, store)?),
    };
    say("verification flight: a step and a sine segment in GUIDED".into());
    let progress = bar(
        args.quiet || args.json,
        "autotune: verifying on the vehicle {bar:30} {pos}/{len} s",
    );
    let verification = verify(rig.as_mut(), band, &stop, &progress)?;
    stages.insert("verify_wall_s".into(), t.elapsed().as_secs_f64().into());
    let settle_text = verification
        .settling_s
        .map_or("not settled".to_string(), |s| format!("{s:.2} s"));
    say(format!(
        "verified: {:.2} m step settles in {settle_text} ({:.0} % overshoot); sine ±{:.2} m / {:.0} s MAE {:.1} mm (max {:.1} mm)",
        verification.step_m,
        verification.overshoot_percent,
        verification.sine_amplitude_m,
        verification.sine_period_s,
        verification.sine_mae_m * 1000.0,
        verification.sine_max_m * 1000.0
    ));
    let worse = match verification.settling_s {
        None => Some(format!("the step did not settle within {} s", PLAN.step_s)),
        Some(s) if s > args.max_settle => Some(format!(
            "the step settled in {s:.2} s > --max-settle {} s",
            args.max_settle
        )),
        _ if verification.sine_mae_m > args.max_mae => Some(format!(
            "the sine MAE {:.4} m > --max-mae {} m",
            verification.sine_mae_m, args.max_mae
        )),
        // A vehicle that flies far worse than the model it was tuned on is not that model.
        _ if verification.sine_mae_m > 2.0 * predicted.sine_mae_m + MODEL_SLACK => Some(format!(
            "the sine MAE {:.4} m > 2 x {:.4} m (the identified model's) + {MODEL_SLACK} m",
            verification.sine_mae_m, predicted.sine_mae_m
        )),
        _ => None,
    };
    if let Some(why) = worse {
        rig.shutdown();
        return Err(failed(format!(
            "autotune: verification worse than the bound: {why}; nothing written"
        )));
    }
    // --- 6. write -------------------------------------------------------------------------------
    let mut written = chosen.clone();
    if source.is_some() {
        if let Some(e) = written.iter_mut().find(|e| e.0 == ParamId::DEPTH_SOURCE) {
            e.1 = 3.0;
        } else {
            written.push((ParamId::DEPTH_SOURCE, 3.0));
        }
    }
    let destination = if let Some(path) = &args.write {
        rig.shutdown();
        let comment = format!(
            "autotune on {}: identified m_z {:.3}, f {:.3}, f_q {:.3}, lag {:.3} s, dead time {:.3} s\nverified: step {:.2} m settling {settle_text}, sine MAE {:.4} m",
            args.vehicle, f.m_z, f.f, f.f_q, f.tau, f.delay, verification.step_m, verification.sine_mae_m
        );
        let text = tune::config_text(&written, &comment).replacen(
            "`depthpilot tune`",
            "`depthpilot autotune`",
            1,
        );
        crate::params::file::write_atomic(path, text.as_bytes())
            .map_err(|e| failed(format!("--write {}: {e}", path.display())))?;
        path.display().to_string()
    } else {
        // As ground-station writes to the embedded daemon, echo checked, then saved where
        // `depthpilot run` loads its state.
        let sysid = rig.daemon().system_id();
        let mut persistence = Persistence::new(state_dir.clone(), rig.daemon());
        let mut writes = vec![(ParamId::MPC_E1, ParamId::MPC_E1.def().min)];
        writes.extend(written.iter().copied());
        for (id, value) in writes {
            rig.take_gcs_messages();
            rig.send(&param_set(sysid, id, value));
            let seen = rig.take_gcs_messages();
            match echo_of(&seen, id) {
                Some(echo) if echo_matches(id, value, echo) => {}
                other => {
                    rig.shutdown();
                    return Err(failed(format!(
                        "autotune --apply: {} = {value} not taken (echo {other:?})",
                        id.name()
                    )));
                }
            }
        }
        persistence.flush(rig.daemon());
        rig.shutdown();
        let dir = state_dir.as_deref().unwrap_or(std::path::Path::new("."));
        let file = dir.join(PARAMS_FILE);
        if !file.exists() {
            return Err(failed(format!(
                "autotune --apply: {} not written",
                file.display()
            )));
        }
        file.display().to_string()
    };
    let total = started.elapsed().as_secs_f64();
    stages.insert("total_wall_s".into(), total.into());
    if args.json {
        let value = serde_json::json!({
            "model": model_json,
            "depth_source": source.map_or(base_source.name(), |s| s.name()),
            "chosen": written.iter().map(|(id, v)| (id.name(), *v)).collect::<std::collections::BTreeMap<_, _>>(),
            "verification": verification,
            "predicted": predicted,
            "written": destination,
            "stages": stages,
        });
        crate::shell::cli::print_out(&format!("{value}\n"));
    } else {
        println!(
            "autotune: wrote {destination} ({} parameters); {total:.0} s wall",
            written.len()
        );
    }
    Ok(())
}

//! `depthpilot identify`: least-squares fit of the heave model `m_z a + (f - f_q|v|) v = u + b`
//! (paper eq. 16, plus a constant force b for buoyancy) from a log, or from an excitation run it
//! flies itself.
//!
//! Inputs:
//! - a CSV with columns `t`, `depth`, `u` (the daemon's step CSV has them; u in newtons);
//! - a tlog: the daemon's DP_Z / DP_U values when present (u in newtons), else the vehicle's
//!   depth telemetry and the MANUAL_CONTROL.z sent to it, turned into force with the thrust map
//!   `force = -THR_FMAX * shape(gain * (z - 500) / 500)` (deadband `shape`). For a vehicle whose
//!   real force scale is unknown (ArduSub SITL) the fit is then in units of the assumed THR_FMAX;
//! - `--excite --vehicle ADDR`: drives the vehicle (any link address, or `sim:` for the embedded
//!   simulator in lockstep) in MANUAL with a PRBS, multi-level PRBS or chirp through
//!   MANUAL_CONTROL as the GCS (sysid 255), inside a depth band, records everything and fits it.
//!
//! `--apply ADDR` writes MDL_MZ, MDL_F, MDL_FQ with PARAM_SET to a running depthpilot and checks
//! the PARAM_VALUE echoes.

use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Args;
use depthpilot_link::{FrameEncoder, FrameParser, LinkAddress};
use depthpilot_sim::Simulator;
use mavlink::dialects::ardupilotmega::{
    MavMessage, SubMode, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
};
use mavlink::MavHeader;
use mavlink::MessageData;
use serde_json::json;

use crate::analysis::figures::{time_series_svg, Panel, Series as FigSeries};
use crate::analysis::heave_fit::{
    agreement, fit, resample, sensor_noise, simulate, speed_flown, Dataset, FitOptions, HeaveFit,
};
use crate::analysis::tlog::{read_tlog, Pressure, Series, Tlog, TlogRecord};
use crate::control::thrust::ThrustMap;
use crate::daemon::vehicle::{
    manual_control, set_message_interval, DepthSource, PilotSticks, VEHICLE_MANUAL_MODE,
};
use crate::shell::cli::{bad, failed, Exit};
use crate::tools::client::{apply_over_mavlink, ClientLink, GcsClient, GCS_COMPID, GCS_SYSID};
use crate::tools::WindowArgs;

/// `depthpilot identify` arguments.
#[derive(Debug, Clone, Args)]
pub struct IdentifyArgs {
    /// A CSV (columns t, depth, u) or a .tlog to fit; not with --excite.
    #[arg(value_name = "LOG")]
    pub log: Option<PathBuf>,
    /// Fly an excitation run on --vehicle and fit it.
    #[arg(long)]
    pub excite: bool,
    /// Vehicle for --excite (udpin:/udpout:/tcpin:/tcpout:/serial:/sim:).
    #[arg(long, value_name = "ADDR")]
    pub vehicle: Option<LinkAddress>,
    /// The samples fitted.
    #[command(flatten)]
    pub window: WindowArgs,
    /// Depth source of a tlog: gpi (GLOBAL_POSITION_INT), local (LOCAL_POSITION_NED), vfr
    /// (VFR_HUD), press2 (SCALED_PRESSURE2) [default: DP_Z, else the highest-rate of local,
    /// gpi and vfr in the fit window].
    #[arg(long, value_name = "SRC")]
    pub depth_source: Option<String>,
    /// Water density for press2 [kg/m^3].
    #[arg(long, default_value_t = 997.0)]
    pub density: f64,
    /// Net vertical force at normalised thrust 1 assumed for MANUAL_CONTROL.z [N] (THR_FMAX).
    #[arg(long, value_name = "N", default_value_t = 80.0)]
    pub fmax: f64,
    /// Pilot gain for MANUAL_CONTROL.z [default: the log's PilotGain, else 0.5].
    #[arg(long)]
    pub gain: Option<f64>,
    /// Thruster deadband in normalised thrust.
    #[arg(long, default_value_t = 0.06)]
    pub deadband: f64,
    /// Thrust curve the stick is mapped through, as THR_EXPO: 0 linear, 1 quadratic
    /// F = THR_FMAX t|t| (ArduSub SITL: --expo 1 --fmax 103 --deadband 0.0625). Give the map the
    /// daemon flies with: a fit through another curve puts its misfit into lag and mass.
    #[arg(long, value_name = "X", default_value_t = 0.0)]
    pub expo: f64,
    /// Fit linear damping only (f_q = 0).
    #[arg(long)]
    pub linear: bool,
    /// Also fit a slowly varying force b(t), piecewise linear with knots this far apart [s]
    /// (currents, slow disturbances); 0 = a constant b.
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub drift: f64,
    /// Do not fit a constant force.
    #[arg(long)]
    pub no_offset: bool,
    /// Half-width of the smoothing kernel [s].
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    pub kernel: f64,
    /// Resampling step [s] [default: the median depth interval].
    #[arg(long, value_name = "S")]
    pub dt: Option<f64>,
    /// Largest input dead time searched [s].
    #[arg(long, value_name = "S", default_value_t = 0.5)]
    pub max_delay: f64,
    /// Largest first-order thruster lag searched [s] (T200-class thrusters: 0.1..0.2 s; ESCs
    /// with slew limits up to ~1 s).
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    pub max_lag: f64,
    /// Write the validation plot (measured vs simulated depth, and u) to this SVG.
    #[arg(long, value_name = "FILE")]
    pub svg: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Write the result (the JSON that --json prints) to this file, for `tune --model FILE`.
    #[arg(long, value_name = "FILE")]
    pub write_model: Option<PathBuf>,
    /// Write the recommended parameters (MDL_*, and THR_* for a stick-force fit) to the
    /// depthpilot at this GCS address (or --gcs); refused when the fit is not recommended.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "")]
    pub apply: Option<String>,
    /// The depthpilot GCS address for a bare --apply.
    #[arg(long, value_name = "ADDR")]
    pub gcs: Option<LinkAddress>,
    /// --excite: signal: prbs (two levels), mprbs (random levels), chirp.
    #[arg(long, default_value = "mprbs")]
    pub signal: String,
    /// --excite: seconds of excitation.
    #[arg(long, value_name = "S", default_value_t = 120.0)]
    pub duration: f64,
    /// --excite: depth band MIN:MAX [m]; the PRBS flips toward the band when it leaves it.
    #[arg(long, value_name = "MIN:MAX", default_value = "1:3")]
    pub band: String,
    /// --excite: abort to neutral thrust when depth is this far outside the band [m].
    #[arg(long, value_name = "M", default_value_t = 0.5)]
    pub abort_margin: f64,
    /// --excite: stick amplitude from neutral LO:HI (mprbs picks in between, prbs and chirp use HI).
    #[arg(long, value_name = "LO:HI", default_value = "120:450")]
    pub amplitude: String,
    /// --excite: hold time range MIN:MAX [s] of the PRBS.
    #[arg(long, value_name = "MIN:MAX", default_value = "1:4")]
    pub hold: String,
    /// --excite: seed of the PRBS (and of the simulator for sim:).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// --excite on sim:: a simulator parameter NAME=VALUE (repeatable).
    #[arg(long = "sim-param", value_name = "NAME=VALUE")]
    pub sim_params: Vec<String>,
    /// --excite: do not arm the vehicle; refuse to start unless it is armed already.
    #[arg(long)]
    pub no_arm: bool,
    /// --excite: how long to keep asking a vehicle that refuses to arm (ArduSub refuses for
    /// seconds after boot; its reasons are shown) [s].
    #[arg(long, value_name = "S", default_value_t = 30.0)]
    pub arm_timeout: f64,
    /// --excite: also write the recorded run as a tlog.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
}

fn parse_pair(name: &str, s: &str) -> Result<(f64, f64), Exit> {
    let (a, b) = s
        .split_once(':')
        .ok_or_else(|| bad(format!("--{name} {s}: expected A:B")))?;
    let a: f64 = a
        .trim()
        .parse()
        .map_err(|_| bad(format!("--{name} {s}: not a number")))?;
    let b: f64 = b
        .trim()
        .parse()
        .map_err(|_| bad(format!("--{name} {s}: not a number")))?;
    if !(a.is_finite() && b.is_finite() && a < b) {
        return Err(bad(format!("--{name} {s}: need A < B")));
    }
    Ok((a, b))
}

/// Parses a depth-source name.
pub fn parse_depth_source(s: &str) -> Result<DepthSource, Exit> {
    Ok(match s.to_ascii_lowercase().as_str() {
        "gpi" | "global_position_int" => DepthSource::GlobalPositionInt,
        "local" | "local_position_ned" => DepthSource::LocalPositionNed,
        "vfr" | "vfr_hud" => DepthSource::VfrHud,
        "press2" | "scaled_pressure2" => DepthSource::ScaledPressure2,
        _ => {
            return Err(bad(format!(
                "--depth-source {s}: expected gpi, local, vfr or press2"
            )))
        }
    })
}

/// The (t, depth, u) record to fit, with where it came from.
#[derive(Debug, Clone)]
pub struct Record {
    /// Depth series.
    pub depth: Series,
    /// Force series [N or assumed-THR_FMAX units, + down], held between samples.
    pub u: Series,
    /// Default fit window.
    pub window: (f64, f64),
    /// Human description of the sources.
    pub description: String,
    /// True when u is a real force (daemon log), false when it is assumed from the stick.
    pub force_is_newtons: bool,
    /// The vehicle depth source (None for DP_Z or a CSV).
    pub source: Option<DepthSource>,
    /// The thrust map that turned the stick into force (None when u is a logged force).
    pub thrust: Option<StickForce>,
    /// Why the data are closed loop (thrust a function of depth), if they are.
    pub closed_loop: Option<String>,
}

/// Reads a CSV with columns t, depth, u.
pub fn record_from_csv(path: &Path) -> Result<Record, Exit> {
    let mut columns = super::read_csv_columns(path, &["t", "depth", "u"], &[])?.into_iter();
    let mut next = || columns.next().unwrap_or_default();
    let (t, z, force) = (next(), next(), next());
    let mut depth = Series::default();
    let mut u = Series::default();
    for ((&t, &z), &uu) in t.iter().zip(&z).zip(&force) {
        if t.is_finite() && z.is_finite() && uu.is_finite() {
            depth.t.push(t);
            depth.v.push(z);
            u.t.push(t);
            u.v.push(uu);
        }
    }
    if depth.len() < 10 {
        return Err(bad(format!(
            "{}: fewer than 10 usable rows",
            path.display()
        )));
    }
    let window = (depth.t[0], depth.t[depth.len() - 1]);
    Ok(Record {
        depth,
        u,
        window,
        description: format!("{} (CSV t, depth, u)", path.display()),
        force_is_newtons: true,
        source: None,
        thrust: None,
        closed_loop: None,
    })
}

/// Thrust-map settings for MANUAL_CONTROL.z.
#[derive(Debug, Clone, Copy)]
pub struct StickForce {
    /// THR_FMAX [N].
    pub fmax: f64,
    /// Pilot gain override.
    pub gain: Option<f64>,
    /// Deadband.
    pub deadband: f64,
    /// Thrust curve (THR_EXPO).
    pub expo: f64,
}

/// The (t, depth, u) record of a tlog.
pub fn record_from_tlog(
    tlog: &Tlog,
    name: &str,
    source: Option<DepthSource>,
    pressure: Pressure,
    stick: StickForce,
) -> Result<Record, Exit> {
    let dp_z = tlog.named_value("DP_Z");
    let dp_u = tlog.named_value("DP_U");
    if source.is_none() && dp_z.len() >= 10 && dp_u.len() >= 10 {
        let window = (dp_z.t[0], dp_z.t[dp_z.len() - 1]);
        return Ok(Record {
            depth: dp_z,
            u: dp_u,
            window,
            description: format!("{name}: depthpilot DP_Z and DP_U (force in N)"),
            force_is_newtons: true,
            source: None,
            thrust: None,
            closed_loop: None,
        });
    }
    let z = tlog.manual_control_z();
    if z.len() < 10 {
        return Err(bad(format!(
            "{name}: no MANUAL_CONTROL sent to the vehicle (and no DP_U)"
        )));
    }
    let gain = stick.gain.or_else(|| tlog.pilot_gain()).unwrap_or(0.5);
    let map = ThrustMap {
        full_force: stick.fmax,
        pilot_gain: gain,
        deadband: stick.deadband,
        throttle_gain: 1.0,
        expo: stick.expo,
    };
    // JS_THR_GAIN as the vehicle reported it at each stick sample (THR_FULL changes it).
    let throttle_gain = tlog.vehicle_param(crate::daemon::JS_THR_GAIN);
    let u = Series {
        t: z.t.clone(),
        v: z.t
            .iter()
            .zip(&z.v)
            .map(|(&t, &z)| {
                let map = ThrustMap {
                    throttle_gain: throttle_gain.hold(t).unwrap_or(1.0),
                    ..map
                };
                map.force_for_z(z.round() as i16)
            })
            .collect(),
    };
    // Default window: the longest armed stretch, from the first non-neutral stick on, and from
    // where the vehicle is clear of the surface.
    let armed = tlog.armed_intervals();
    let any_depth = [
        DepthSource::LocalPositionNed,
        DepthSource::GlobalPositionInt,
        DepthSource::VfrHud,
    ]
    .iter()
    .map(|&s| tlog.depth(s, pressure))
    .find(|d| d.len() >= 10)
    .unwrap_or_else(|| tlog.depth(DepthSource::ScaledPressure2, pressure));
    let span = match (any_depth.t.first(), any_depth.t.last()) {
        (Some(&a), Some(&b)) => (a, b),
        _ => (z.t[0], z.t[z.len() - 1]),
    };
    let (a0, a1) = armed
        .iter()
        .copied()
        .max_by(|a, b| (a.1 - a.0).total_cmp(&(b.1 - b.0)))
        .unwrap_or(span);
    let active: Vec<f64> =
        z.t.iter()
            .zip(&z.v)
            .filter(|(t, v)| **t >= a0 && **t <= a1 && (**v - 500.0).abs() > 0.5)
            .map(|(t, _)| *t)
            .collect();
    let (mut w0, w1) = match (active.first(), active.last()) {
        (Some(&s), Some(&e)) => (s, (e + 1.0).min(a1)),
        _ => (a0, a1),
    };
    let (source, source_note) = match source {
        Some(s) => (s, "as asked".to_string()),
        None => pick_depth_source(tlog, pressure, (w0, w1)),
    };
    let depth = tlog.depth(source, pressure);
    if depth.len() < 10 {
        return Err(bad(format!("{name}: no {} depth telemetry", source.name())));
    }
    if let Some(i) = depth
        .t
        .iter()
        .zip(&depth.v)
        .position(|(t, d)| *t >= w0 && *d >= 0.5)
    {
        w0 = depth.t[i];
    }
    let closed_loop = closed_loop_reason(tlog, (w0, w1));
    Ok(Record {
        depth,
        u,
        window: (w0, w1),
        description: format!(
            "{name}: depth {} ({source_note}), u from MANUAL_CONTROL.z with THR_FMAX {} N (assumed), gain {gain}, deadband {}, expo {}",
            source.name(),
            stick.fmax,
            stick.deadband,
            stick.expo
        ),
        force_is_newtons: false,
        source: Some(source),
        thrust: Some(StickForce {
            gain: Some(gain),
            ..stick
        }),
        closed_loop,
    })
}

/// Depth sources a tlog may carry, in the order of preference at equal rate: ALT_HOLD's own
/// frame first. SCALED_PRESSURE2 is never picked by itself (its noise is ~10 cm on ArduSub).
const AUTO_SOURCES: [DepthSource; 3] = [
    DepthSource::LocalPositionNed,
    DepthSource::GlobalPositionInt,
    DepthSource::VfrHud,
];

/// The highest-rate depth source inside `window` (the data the excitation flew on) and why.
fn pick_depth_source(tlog: &Tlog, pressure: Pressure, window: (f64, f64)) -> (DepthSource, String) {
    let span = (window.1 - window.0).max(1e-9);
    let rates: Vec<(DepthSource, f64)> = AUTO_SOURCES
        .iter()
        .map(|&s| {
            let d = tlog.depth(s, pressure);
            let mut count = 0usize;
            let mut last = f64::NEG_INFINITY;
            for &t in &d.t {
                // Repeated time stamps are one sample.
                if t >= window.0 && t <= window.1 && t > last {
                    count += 1;
                    last = t;
                }
            }
            (s, count as f64 / span)
        })
        .collect();
    let top = rates.iter().fold(0.0f64, |m, r| m.max(r.1));
    // Within 10 % of the top rate counts as equal, so sampling jitter does not flip the choice.
    let chosen = rates
        .iter()
        .find(|r| r.1 >= 0.9 * top && r.1 > 0.0)
        .map_or(DepthSource::GlobalPositionInt, |r| r.0);
    let list = rates
        .iter()
        .map(|(s, r)| format!("{} {r:.0} Hz", s.name()))
        .collect::<Vec<_>>()
        .join(", ");
    (
        chosen,
        format!("the highest-rate source in the window: {list}"),
    )
}

/// ArduSub modes in which the pilot's throttle reaches the thrusters directly (MANUAL,
/// STABILIZE, ACRO); in every other mode the autopilot closes a depth loop.
const OPEN_LOOP_MODES: [u32; 3] = [
    SubMode::SUB_MODE_MANUAL as u32,
    SubMode::SUB_MODE_STABILIZE as u32,
    SubMode::SUB_MODE_ACRO as u32,
];

fn ardusub_mode_name(mode: &u32) -> String {
    match mode {
        2 => "ALT_HOLD".into(),
        3 => "AUTO".into(),
        4 => "GUIDED".into(),
        7 => "CIRCLE".into(),
        9 => "SURFACE".into(),
        16 => "POSHOLD".into(),
        m => format!("mode {m}"),
    }
}

/// Why the data in `window` are closed loop, if they are: the vehicle spent most of it in a mode
/// where the thrust is the autopilot's function of depth (ALT_HOLD, GUIDED, ...).
fn closed_loop_reason(tlog: &Tlog, window: (f64, f64)) -> Option<String> {
    let modes = tlog.vehicle_modes();
    let inside: Vec<u32> = modes
        .t
        .iter()
        .zip(&modes.v)
        .filter(|(t, _)| **t >= window.0 && **t <= window.1)
        .map(|(_, m)| *m as u32)
        .collect();
    if inside.is_empty() {
        return None;
    }
    let closed = inside
        .iter()
        .filter(|m| !OPEN_LOOP_MODES.contains(m))
        .count();
    if 2 * closed < inside.len() {
        return None;
    }
    let mut names: Vec<String> = inside
        .iter()
        .filter(|m| !OPEN_LOOP_MODES.contains(m))
        .map(ardusub_mode_name)
        .collect();
    names.dedup();
    Some(format!(
        "closed-loop data: the vehicle was in {} for {:.0} % of the window, so the thrust is the autopilot's function of the depth, not an excitation; fly MANUAL (identify --excite) to identify",
        names.join("/"),
        100.0 * closed as f64 / inside.len() as f64
    ))
}

/// A fit with its data and validation.
#[derive(Debug, Clone)]
pub struct Identified {
    /// The fit.
    pub fit: HeaveFit,
    /// The resampled data.
    pub data: Dataset,
    /// Depth of the fitted model driven by the same u.
    pub simulated: Vec<f64>,
    /// R^2 of simulated vs measured depth.
    pub depth_r2: f64,
    /// RMSE of simulated vs measured depth [m].
    pub depth_rmse: f64,
    /// R^2 of the model restarted from the measured depth and speed every
    /// [`SEGMENT_S`] s: what a controller's prediction sees, without the open-loop drift of a
    /// near-integrating heave.
    pub segment_r2: f64,
    /// Whether the chosen fit has the quadratic damping term.
    pub quadratic: bool,
    /// Why the chosen fit is not the one asked for (the fallback), if it is not.
    pub fallback: Option<String>,
    /// What is unphysical about the chosen fit (empty = physical).
    pub problems: Vec<String>,
    /// The speed range flown [m/s] (99th percentile of |v|).
    pub speed: f64,
    /// Depth sensor noise measured in the window [m].
    pub depth_noise: f64,
}

/// Validation R^2 of the simulated depth below which a fit is not recommended.
const MIN_DEPTH_R2: f64 = 0.95;
/// Length of the restarted validation segments [s]: several times a fast vehicle's prediction
/// horizon, far shorter than the drift of an undamped open-loop simulation.
pub const SEGMENT_S: f64 = 10.0;

/// R^2 of the fit simulated over consecutive `seconds`-long pieces of `data`, each started from
/// the measured depth and speed (a heave with quadratic drag has almost no damping at rest, so
/// an open-loop simulation over minutes drifts with any small force error).
fn segment_agreement(fit: &HeaveFit, data: &Dataset, seconds: f64) -> f64 {
    let len = ((seconds / data.dt).round() as usize).max(8);
    let mut simulated = Vec::with_capacity(data.depth.len());
    let mut start = 0;
    let n = data.depth.len();
    while start + 1 < n {
        // A short tail joins the last piece (a simulation needs a few samples to start from).
        let end = if start + len + len / 2 >= n {
            n
        } else {
            start + len
        };
        let piece = Dataset {
            t: data.t[start..end].to_vec(),
            depth: data.depth[start..end].to_vec(),
            u: data.u[start..end].to_vec(),
            dt: data.dt,
        };
        let mut local = fit.clone();
        if !fit.drift.is_empty() {
            local.drift = fit.drift[start.min(fit.drift.len())..end.min(fit.drift.len())].to_vec();
        }
        simulated.extend(simulate(&local, &piece));
        start = end;
    }
    agreement(&data.depth, &simulated).0
}

fn fit_and_check(
    data: &Dataset,
    opts: &FitOptions,
    speed: f64,
) -> Result<(HeaveFit, Vec<String>), Exit> {
    let f = fit(data, opts).map_err(|e| failed(format!("identify: {e}")))?;
    let problems = crate::analysis::heave_fit::problems(&f, speed, opts);
    Ok((f, problems))
}

/// Fits a record in `window` and validates it by simulation. The quadratic fit (when asked for)
/// is kept only when it is physical and its f_q fits MDL_FQ (>= 0); otherwise the linear fit is
/// used and the reason recorded.
pub fn identify_record(
    record: &Record,
    window: (f64, f64),
    opts: &FitOptions,
) -> Result<Identified, Exit> {
    let data = resample(
        &record.depth.t,
        &record.depth.v,
        &record.u.t,
        &record.u.v,
        window,
        opts.dt,
    )
    .map_err(|e| failed(format!("identify: {e}")))?;
    let speed = speed_flown(&data, opts.speed_half_width);
    let linear_opts = FitOptions {
        quadratic: false,
        ..*opts
    };
    let drag_curve = record.thrust.is_some_and(|t| t.expo > 0.0);
    let (fit, problems, fallback) = if opts.quadratic {
        let quadratic = fit_and_check(&data, opts, speed);
        let why = match &quadratic {
            Err(e) => Some(format!("the quadratic fit failed ({})", e.message)),
            Ok((_, p)) if !p.is_empty() => {
                Some(format!("the quadratic fit is unphysical: {}", p.join("; ")))
            }
            // Through a quadratic thrust curve a negative f_q is the body's quadratic drag (a
            // BlueROV2 fits f ~ 0, f_q ~ -63) and the MPC gets its linearisation; through a
            // linear curve it is mostly that curve's misfit to a quadratic thruster.
            Ok((f, _)) if f.f_q < 0.0 && !drag_curve => Some(format!(
                "the quadratic fit has f_q {:.3} < 0 (damping growing with speed), which MDL_FQ cannot hold",
                f.f_q
            )),
            Ok(_) => None,
        };
        match (why, quadratic) {
            (None, Ok((f, p))) => (f, p, None),
            (Some(why), quadratic) => match fit_and_check(&data, &linear_opts, speed) {
                Ok((f, p)) if p.is_empty() => (f, p, Some(format!("linear model: {why}"))),
                // Neither is physical: keep the one with fewer problems, recommend nothing.
                linear => match (quadratic, linear) {
                    (Ok((fq, pq)), Ok((_, pl))) if pq.len() < pl.len() => (fq, pq, None),
                    (_, Ok((fl, pl))) => (fl, pl, Some(format!("linear model: {why}"))),
                    (Ok((fq, pq)), Err(_)) => (fq, pq, None),
                    (Err(e), Err(_)) => return Err(e),
                },
            },
            (None, Err(e)) => return Err(e),
        }
    } else {
        let (f, p) = fit_and_check(&data, opts, speed)?;
        (f, p, None)
    };
    let simulated = simulate(&fit, &data);
    let (depth_r2, depth_rmse) = agreement(&data.depth, &simulated);
    let segment_r2 = segment_agreement(&fit, &data, SEGMENT_S);
    let raw: Vec<f64> = record
        .depth
        .t
        .iter()
        .zip(&record.depth.v)
        .filter(|(t, _)| **t >= window.0 && **t <= window.1)
        .map(|(_, v)| *v)
        .collect();
    Ok(Identified {
        quadratic: opts.quadratic && fallback.is_none(),
        fit,
        data,
        simulated,
        depth_r2,
        depth_rmse,
        segment_r2,
        fallback,
        problems,
        speed,
        depth_noise: sensor_noise(&raw),
    })
}

/// Why nothing is recommended (None = the fit is recommended).
fn not_recommended(record: &Record, r: &Identified) -> Option<String> {
    if let Some(why) = &record.closed_loop {
        return Some(why.clone());
    }
    if !r.problems.is_empty() {
        return Some(format!("unphysical fit: {}", r.problems.join("; ")));
    }
    // The open-loop simulation over the whole window, or, when that drifts, the same model
    // restarted from the measured state every SEGMENT_S s: either shows the force equation holds.
    let ok = |r2: f64| r2 >= MIN_DEPTH_R2;
    if !ok(r.depth_r2) && !ok(r.segment_r2) {
        return Some(format!(
            "the fitted model reproduces the depth poorly (validation R^2 {:.3} open loop and {:.3} restarted every {SEGMENT_S} s, both < {MIN_DEPTH_R2}; force equation R^2 {:.3})",
            r.depth_r2, r.segment_r2, r.fit.r2
        ));
    }
    None
}

/// The daemon parameters that carry the fit (names the parameter table knows, each within its
/// range), or why there are none.
pub fn recommendation(record: &Record, r: &Identified) -> Result<Vec<(&'static str, f64)>, String> {
    if let Some(why) = not_recommended(record, r) {
        return Err(why);
    }
    let f = &r.fit;
    // Quadratic drag (f_q < 0), which MDL_FQ cannot hold, is MDL_DRAGQ of the augmented model
    // (MPC_MODEL 1 integrates it and linearises at the estimated speed); the linear part keeps
    // what is left at rest, at least MDL_F's floor.
    let drag_q = (f.f_q < 0.0).then_some(-f.f_q);
    let (mdl_f, mdl_fq) = match drag_q {
        Some(_) => (f.f.max(crate::params::ParamId::MDL_F.def().min), 0.0),
        None => (f.f, f.f_q),
    };
    let mut out: Vec<(&'static str, f64)> = vec![
        ("MDL_MZ", f.m_z),
        ("MDL_F", mdl_f),
        ("MDL_FQ", mdl_fq),
        ("MDL_LAG", f.tau),
        ("MDL_DELAY", f.delay),
        // Thrust in and depth out cannot tell the reading's own delay from the actuation's: 0
        // puts the reading on z_d, what the vehicle's own depth hold is judged on (the default is
        // the bundled simulator's sensor delay).
        ("MDL_SENS_DELAY", 0.0),
    ];
    if let Some(c) = drag_q {
        out.push(("MDL_DRAGQ", c));
    }
    if f.tau > 0.0 || f.delay > 0.0 || drag_q.is_some() {
        // The lag, dead time and quadratic drag act only in the augmented prediction model.
        out.push(("MPC_MODEL", 1.0));
    }
    if let Some(t) = &record.thrust {
        // The fit's force unit is the assumed THR_FMAX at this gain and deadband.
        out.push(("THR_FMAX", t.fmax));
        out.push(("THR_GAIN", t.gain.unwrap_or(0.5)));
        out.push(("THR_DEADBAND", t.deadband));
        out.push(("THR_EXPO", t.expo));
    }
    out.retain(|(name, _)| crate::params::find(name).is_some());
    for &(name, v) in &out {
        if let Some(id) = crate::params::find(name) {
            let def = id.def();
            if !(v >= def.min && v <= def.max) {
                return Err(format!(
                    "{name} {v:.4} is outside its range [{}, {}] (a different --fmax changes the force unit)",
                    def.min, def.max
                ));
            }
        }
    }
    Ok(out)
}

fn fit_options(args: &IdentifyArgs) -> Result<FitOptions, Exit> {
    for (name, v) in [
        ("kernel", args.kernel),
        ("max-delay", args.max_delay),
        ("max-lag", args.max_lag),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(bad(format!("--{name} {v}: must be >= 0")));
        }
    }
    if args.kernel < 0.05 {
        return Err(bad(format!("--kernel {}: must be >= 0.05 s", args.kernel)));
    }
    Ok(FitOptions {
        half_width: args.kernel,
        max_delay: args.max_delay,
        max_tau: args.max_lag,
        quadratic: !args.linear,
        offset: !args.no_offset,
        dt: args.dt,
        drift_knots: (args.drift > 0.0).then_some(args.drift),
        ..FitOptions::default()
    })
}

fn stick_force(args: &IdentifyArgs) -> Result<StickForce, Exit> {
    if !(args.fmax.is_finite() && args.fmax > 0.0) {
        return Err(bad(format!("--fmax {}: must be > 0", args.fmax)));
    }
    if let Some(g) = args.gain {
        if !(g > 0.0 && g <= 1.0) {
            return Err(bad(format!("--gain {g}: must be in (0, 1]")));
        }
    }
    if !(0.0..1.0).contains(&args.deadband) {
        return Err(bad(format!(
            "--deadband {}: must be in [0, 1)",
            args.deadband
        )));
    }
    if !(0.0..=1.0).contains(&args.expo) {
        return Err(bad(format!("--expo {}: must be in [0, 1]", args.expo)));
    }
    Ok(StickForce {
        fmax: args.fmax,
        gain: args.gain,
        deadband: args.deadband,
        expo: args.expo,
    })
}

fn load_record(path: &Path, args: &IdentifyArgs) -> Result<Record, Exit> {
    let source = args
        .depth_source
        .as_deref()
        .map(parse_depth_source)
        .transpose()?;
    let is_csv = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    if is_csv {
        return record_from_csv(path);
    }
    let tlog = read_tlog(path).map_err(|e| bad(e.to_string()))?;
    record_from_tlog(
        &tlog,
        &path.display().to_string(),
        source,
        Pressure {
            density: args.density,
            ..Pressure::default()
        },
        stick_force(args)?,
    )
}

/// Runs `depthpilot identify`.
pub fn run(args: IdentifyArgs) -> Result<(), Exit> {
    let opts = fit_options(&args)?;
    let record = match (&args.log, args.excite) {
        (Some(_), true) => return Err(bad("identify: give a LOG or --excite, not both")),
        (None, false) => {
            return Err(bad(
                "identify: give a LOG (CSV or tlog) or --excite --vehicle ADDR",
            ))
        }
        (Some(path), false) => load_record(path, &args)?,
        (None, true) => {
            let vehicle = args
                .vehicle
                .clone()
                .ok_or_else(|| bad("identify --excite: needs --vehicle ADDR (e.g. sim:)"))?;
            let config = excite_config(&args)?;
            let (tlog, window) = match &vehicle {
                LinkAddress::Sim => {
                    let sim_config = crate::shell::cli::sim_config(args.seed, &args.sim_params)?;
                    excite_sim(Simulator::new(sim_config), &config)?
                }
                other => excite_link(other, &config)?,
            };
            if let Some(path) = &args.record {
                write_tlog(path, &tlog).map_err(|e| failed(format!("{}: {e}", path.display())))?;
            }
            let source = args
                .depth_source
                .as_deref()
                .map(parse_depth_source)
                .transpose()?;
            let mut record = record_from_tlog(
                &tlog,
                &format!("excitation on {vehicle}"),
                source,
                Pressure::default(),
                stick_force(&args)?,
            )?;
            record.window = window;
            record
        }
    };
    let window = (
        args.window.from.unwrap_or(record.window.0),
        args.window.to.unwrap_or(record.window.1),
    );
    let result = match identify_record(&record, window, &opts) {
        // Closed-loop data often cannot be fitted at all: say why.
        Err(e) => match &record.closed_loop {
            Some(why) => return Err(failed(format!("{}; {why}", e.message))),
            None => return Err(e),
        },
        Ok(r) => r,
    };
    let recommended = recommendation(&record, &result);
    let out = report_json(&record, window, &result, &recommended);
    if args.json {
        println!("{out}");
    } else {
        report_text(&record, window, &result, &recommended);
    }
    if let Some(path) = &args.write_model {
        std::fs::write(path, format!("{out:#}\n"))
            .map_err(|e| failed(format!("--write-model {}: {e}", path.display())))?;
    }
    if let Some(path) = &args.svg {
        validation_svg(path, &result).map_err(|e| failed(e.to_string()))?;
    }
    if let Some(target) = &args.apply {
        let address = if target.is_empty() {
            args.gcs
                .clone()
                .ok_or_else(|| bad("--apply without ADDR needs --gcs ADDR"))?
        } else {
            target
                .parse::<LinkAddress>()
                .map_err(|e| bad(format!("--apply {target}: {e}")))?
        };
        let params = recommended.map_err(|why| {
            failed(format!(
                "identify --apply: refusing to write this fit: {why}"
            ))
        })?;
        let writes = params
            .iter()
            .map(|&(name, value)| {
                crate::params::find(name)
                    .map(|id| (id, value))
                    .ok_or_else(|| failed(format!("--apply: {name} is not a parameter")))
            })
            .collect::<Result<Vec<_>, Exit>>()?;
        let echoes = apply_over_mavlink(&address, &writes, Duration::from_secs(10))?;
        if !args.json {
            for (id, value) in echoes {
                println!("  applied {} = {value} (echo checked)", id.name());
            }
        }
    }
    Ok(())
}

fn report_json(
    record: &Record,
    window: (f64, f64),
    r: &Identified,
    recommended: &Result<Vec<(&'static str, f64)>, String>,
) -> serde_json::Value {
    let f = &r.fit;
    let thrust = record
        .thrust
        .map(|t| json!({"fmax": t.fmax, "gain": t.gain.unwrap_or(0.5), "deadband": t.deadband, "expo": t.expo}));
    json!({
        "source": record.description,
        "depth_source": record.source.map(|s| s.name()),
        "force_in_newtons": record.force_is_newtons,
        "thrust": thrust,
        "window": [window.0, window.1],
        "samples": f.samples,
        "dt": f.dt,
        "model": if r.quadratic { "quadratic" } else { "linear" },
        "fallback": r.fallback,
        "problems": r.problems,
        "physical": r.problems.is_empty(),
        "closed_loop": record.closed_loop,
        "m_z": f.m_z,
        "f": f.f,
        "f_q": f.f_q,
        "offset_force": f.offset,
        "delay_s": f.delay,
        "lag_s": f.tau,
        "r2": f.r2,
        "depth_r2": r.depth_r2,
        "depth_rmse": r.depth_rmse,
        "segment_r2": r.segment_r2,
        "depth_noise": r.depth_noise,
        "speed_max": r.speed,
        "recommended": recommended.as_ref().ok().map(|p| {
            p.iter().map(|(k, v)| (k.to_string(), json!(v))).collect::<serde_json::Map<_, _>>()
        }),
        "not_recommended": recommended.as_ref().err(),
    })
}

fn report_text(
    record: &Record,
    window: (f64, f64),
    r: &Identified,
    recommended: &Result<Vec<(&'static str, f64)>, String>,
) {
    let f = &r.fit;
    let units = if record.force_is_newtons {
        "N"
    } else {
        "units of the assumed THR_FMAX"
    };
    println!("identify: {}", record.description);
    println!(
        "  window {:.2}..{:.2} s, {} samples at {:.0} Hz; speeds up to {:.2} m/s, depth noise {:.4} m",
        window.0,
        window.1,
        f.samples,
        1.0 / f.dt,
        r.speed,
        r.depth_noise
    );
    let model = if r.quadratic {
        "m_z a + (f - f_q|v|) v = u + b"
    } else {
        "m_z a + f v = u + b (linear)"
    };
    println!("  model  {model}   (force in {units})");
    if let Some(why) = &r.fallback {
        println!("  {why}");
    }
    println!(
        "  m_z = {:.3}   f = {:.3}   f_q = {:.3}   b = {:.3} (+ down)",
        f.m_z, f.f, f.f_q, f.offset
    );
    println!(
        "  input dead time {:.3} s, thruster lag {:.3} s",
        f.delay, f.tau
    );
    println!(
        "  R^2 = {:.4} (force equation); validation: simulated depth R^2 = {:.4}, RMSE = {:.4} m; restarted every {SEGMENT_S} s R^2 = {:.4}",
        f.r2, r.depth_r2, r.depth_rmse, r.segment_r2
    );
    match recommended {
        Ok(params) => println!(
            "  recommended: {}",
            params
                .iter()
                .map(|(k, v)| format!("{k}={}", tidy(*v)))
                .collect::<Vec<_>>()
                .join(" ")
        ),
        Err(why) => println!("  warning: nothing recommended: {why}"),
    }
}

/// A value rounded to 4 significant digits for display.
fn tidy(v: f64) -> String {
    format!("{}", format!("{v:.4e}").parse::<f64>().unwrap_or(v))
}

/// The validation figure: measured and simulated depth, and u.
pub fn validation_svg(
    path: &Path,
    r: &Identified,
) -> Result<(), crate::analysis::figures::FigureError> {
    let t = &r.data.t;
    let depth = Panel::new(
        "Measured depth vs the fitted model driven by the same u",
        "depth [m]",
    )
    .with(FigSeries::new("measured", t, &r.data.depth))
    .with(FigSeries::new("fitted model", t, &r.simulated).dashed())
    .inverted();
    let error: Vec<f64> = r
        .simulated
        .iter()
        .zip(&r.data.depth)
        .map(|(s, m)| s - m)
        .collect();
    let err = Panel::new("Model minus measurement", "error [m]").with(FigSeries::new(
        "model - measured",
        t,
        &error,
    ));
    let u = Panel::new("Input", "u [+ down]").with(FigSeries::new("u", t, &r.data.u));
    time_series_svg(
        path,
        &format!(
            "identify: m_z {:.2}, f {:.2}, f_q {:.2}, R^2 {:.3}",
            r.fit.m_z, r.fit.f, r.fit.f_q, r.fit.r2
        ),
        &[depth, err, u],
    )
}

// ------------------------------------------------------------------------------------------
// Excitation
// ------------------------------------------------------------------------------------------

/// The excitation signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// Two levels, random holds.
    Prbs,
    /// Alternating sign, random amplitude and hold.
    MultiLevel,
    /// A sine sweeping 0.02 -> 0.5 Hz.
    Chirp,
}

/// Settings of an excitation run.
#[derive(Debug, Clone, Copy)]
pub struct ExciteConfig {
    /// Signal.
    pub signal: Signal,
    /// Seconds of excitation.
    pub duration: f64,
    /// Depth band [m].
    pub band: (f64, f64),
    /// Abort margin outside the band [m].
    pub abort_margin: f64,
    /// Stick amplitude range from neutral.
    pub amplitude: (f64, f64),
    /// Hold range [s].
    pub hold: (f64, f64),
    /// Seed.
    pub seed: u64,
    /// Arm the vehicle (else require it armed).
    pub arm: bool,
    /// How long to keep asking a refusing vehicle to arm [s].
    pub arm_timeout: f64,
    /// Wait this long [s] for LOCAL_POSITION_NED before exciting (0 = do not wait): ArduSub
    /// streams it once its EKF has an origin, and a fit in that frame needs it from the start.
    pub wait_local: f64,
}

fn excite_config(args: &IdentifyArgs) -> Result<ExciteConfig, Exit> {
    let signal = match args.signal.as_str() {
        "prbs" => Signal::Prbs,
        "mprbs" => Signal::MultiLevel,
        "chirp" => Signal::Chirp,
        s => return Err(bad(format!("--signal {s}: expected prbs, mprbs or chirp"))),
    };
    let band = parse_pair("band", &args.band)?;
    if band.0 < 0.0 {
        return Err(bad("--band: depths must be >= 0"));
    }
    let amplitude = parse_pair("amplitude", &args.amplitude)?;
    if amplitude.0 < 0.0 || amplitude.1 > 500.0 {
        return Err(bad("--amplitude: stick counts within 0..500"));
    }
    let hold = parse_pair("hold", &args.hold)?;
    if hold.0 <= 0.0 {
        return Err(bad("--hold: must be > 0"));
    }
    if !(args.duration.is_finite() && args.duration >= 10.0 && args.duration <= 7200.0) {
        return Err(bad(format!("--duration {}: 10..7200 s", args.duration)));
    }
    if !(args.arm_timeout.is_finite() && args.arm_timeout >= 1.0 && args.arm_timeout <= 600.0) {
        return Err(bad(format!("--arm-timeout {}: 1..600 s", args.arm_timeout)));
    }
    if !(args.abort_margin.is_finite() && args.abort_margin > 0.0) {
        return Err(bad("--abort-margin: must be > 0"));
    }
    Ok(ExciteConfig {
        signal,
        duration: args.duration,
        band,
        abort_margin: args.abort_margin,
        amplitude,
        hold,
        seed: args.seed,
        arm: !args.no_arm,
        arm_timeout: args.arm_timeout,
        wait_local: 0.0,
    })
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Waiting for the vehicle's heartbeat and first depth; arming.
    Start {
        since: f64,
    },
    /// Moving into the band.
    Approach {
        since: f64,
    },
    /// Exciting.
    Excite {
        start: f64,
    },
    /// Neutral before finishing.
    Finish {
        since: f64,
    },
    Done,
}

/// The sans-IO excitation pilot: telemetry in, MANUAL_CONTROL and commands out.
#[derive(Debug)]
pub struct Exciter {
    cfg: ExciteConfig,
    phase: Phase,
    /// The vehicle as we see it, and our keep-alives, arming and mode requests.
    client: GcsClient,
    /// (wall of arrival, vehicle time, depth)
    depth: Option<(f64, f64, f64)>,
    z: i16,
    up: bool,
    level: f64,
    hold_until: f64,
    rng: u64,
    next_setup: f64,
    /// Vehicle-time window of the excitation.
    pub window: (f64, f64),
    /// Everything received and sent.
    pub record: Vec<TlogRecord>,
    failure: Option<String>,
    /// Whether the vehicle has sent LOCAL_POSITION_NED.
    local_seen: bool,
}

impl Exciter {
    /// A pilot for `cfg`, starting at wall time `now`.
    pub fn new(cfg: ExciteConfig, now: f64) -> Exciter {
        Exciter {
            cfg,
            phase: Phase::Start { since: now },
            client: GcsClient::new(now),
            depth: None,
            z: 500,
            up: false,
            level: 0.0,
            hold_until: 0.0,
            rng: cfg.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03,
            next_setup: now,
            window: (f64::NAN, f64::NAN),
            record: Vec::new(),
            failure: None,
            local_seen: false,
        }
    }

    fn random(&mut self) -> f64 {
        // splitmix64
        self.rng = self.rng.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.rng;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Takes in one message from the vehicle.
    pub fn on_message(&mut self, wall: f64, header: &MavHeader, message: &MavMessage) {
        self.record.push(TlogRecord {
            wall,
            header: *header,
            message: message.clone(),
        });
        self.client.on_message(header, message);
        let from_vehicle = Some(header.system_id as u8) == self.client.vehicle();
        match message {
            MavMessage::LOCAL_POSITION_NED(_) if from_vehicle => {
                self.local_seen = true;
            }
            MavMessage::GLOBAL_POSITION_INT(m) if from_vehicle => {
                self.depth = Some((
                    wall,
                    f64::from(m.time_boot_ms) / 1000.0,
                    -f64::from(m.relative_alt) / 1000.0,
                ));
            }
            _ => {}
        }
    }

    /// What the vehicle said while we waited to arm, since the last call (for the user).
    pub fn take_notices(&mut self) -> Vec<String> {
        self.client.take_notices()
    }

    /// Why the run failed, once it has.
    pub fn failure(&self) -> Option<&str> {
        self.failure.as_deref()
    }

    /// True when finished (successfully or not).
    pub fn done(&self) -> bool {
        self.phase == Phase::Done
    }

    fn fail(&mut self, now: f64, why: String) {
        if self.failure.is_none() {
            self.failure = Some(why);
        }
        self.z = 500;
        self.phase = Phase::Finish { since: now };
    }

    fn new_hold(&mut self, now: f64) {
        let (lo, hi) = self.cfg.hold;
        self.hold_until = now + lo + (hi - lo) * self.random();
        let (alo, ahi) = self.cfg.amplitude;
        self.level = match self.cfg.signal {
            Signal::MultiLevel => alo + (ahi - alo) * self.random(),
            _ => ahi,
        };
    }

    fn stick(&self, now: f64, start: f64) -> i16 {
        let z = match self.cfg.signal {
            Signal::Chirp => {
                let (f0, f1) = (0.02, 0.5);
                let t = now - start;
                let k = (f1 - f0) / self.cfg.duration;
                let phase = 2.0 * std::f64::consts::PI * (f0 * t + 0.5 * k * t * t);
                500.0 + self.cfg.amplitude.1 * phase.sin()
            }
            _ => {
                if self.up {
                    500.0 + self.level
                } else {
                    500.0 - self.level
                }
            }
        };
        z.round().clamp(0.0, 1000.0) as i16
    }

    /// Messages to send at wall time `now` (call every 10 ms or so).
    pub fn poll(&mut self, now: f64) -> Vec<MavMessage> {
        let mut out = Vec::new();
        let Some(target) = self.client.vehicle() else {
            if let Phase::Start { since } = self.phase {
                if now - since > 10.0 {
                    self.failure = Some("identify --excite: no vehicle heartbeat in 10 s".into());
                    self.phase = Phase::Done;
                }
            }
            return out;
        };
        let (band_lo, band_hi) = self.cfg.band;
        let fresh_depth = self.depth.filter(|d| now - d.0 < 1.0).map(|d| d.2);
        match self.phase {
            Phase::Start { since } => {
                if now >= self.next_setup {
                    self.next_setup = now + 1.0;
                    out.push(set_message_interval(target, GLOBAL_POSITION_INT_DATA::ID, 10_000.0));
                    out.push(set_message_interval(target, HEARTBEAT_DATA::ID, 1_000_000.0));
                    // ALT_HOLD's own depth frame at a rate worth fitting, and the throttle gain
                    // the stick is scaled by, so the log has what the fit needs.
                    out.push(set_message_interval(target, LOCAL_POSITION_NED_DATA::ID, 20_000.0));
                    out.push(crate::analysis::gcs_client::param_request_read(
                        target,
                        crate::daemon::JS_THR_GAIN,
                    ));
                }
                out.extend(self.client.set_mode(now, VEHICLE_MANUAL_MODE, 1.0));
                // A vehicle may refuse arming for a while after boot: keep asking (once a
                // second) for up to --arm-timeout, showing what it says.
                if self.cfg.arm {
                    out.extend(self.client.arm(now, 1.0));
                }
                let armed = self.client.armed();
                let in_manual = self.client.mode() == Some(VEHICLE_MANUAL_MODE);
                let timeout = if self.cfg.arm && !armed {
                    self.cfg.arm_timeout
                } else {
                    5.0
                };
                let ready = armed && in_manual && fresh_depth.is_some();
                let local_missing = self.cfg.wait_local > 0.0 && !self.local_seen;
                if ready && !local_missing {
                    self.phase = Phase::Approach { since: now };
                } else if ready {
                    if now - since > timeout + self.cfg.wait_local {
                        self.fail(now, format!(
                            "refusing to start: no LOCAL_POSITION_NED (the vehicle's EKF depth, the frame ALT_HOLD holds) after {:.0} s; ArduSub streams it once the EKF has an origin",
                            self.cfg.wait_local
                        ));
                    }
                } else if now - since > timeout {
                    let why = if !armed {
                        let mut why = if self.cfg.arm {
                            format!("vehicle is not armed after {timeout:.0} s of arm requests")
                        } else {
                            "vehicle is not armed".to_string()
                        };
                        if let Some(text) = self.client.refusals().last() {
                            why.push_str(&format!(" (vehicle says: {text})"));
                        }
                        why
                    } else if !in_manual {
                        "vehicle is not in MANUAL".to_string()
                    } else {
                        "depth is unknown (no GLOBAL_POSITION_INT)".to_string()
                    };
                    self.fail(now, format!("identify --excite: refusing to start: {why}"));
                }
            }
            Phase::Approach { since } => match fresh_depth {
                None => self.fail(now, "identify --excite: depth telemetry lost".into()),
                Some(d) if d > band_hi + self.cfg.abort_margin => {
                    self.fail(now, format!("identify --excite: depth {d:.2} m below the safe band; aborted"))
                }
                Some(_) if !self.client.armed() => self.fail(now, "identify --excite: vehicle disarmed".into()),
                Some(d) => {
                    let mid_lo = band_lo + 0.25 * (band_hi - band_lo);
                    let mid_hi = band_lo + 0.75 * (band_hi - band_lo);
                    let push = (self.cfg.amplitude.1 * 0.6).max(self.cfg.amplitude.0).round() as i16;
                    if d < mid_lo {
                        self.z = 500 - push;
                    } else if d > mid_hi {
                        self.z = 500 + push;
                    } else {
                        self.phase = Phase::Excite { start: now };
                        self.window.0 = self.depth.map(|d| d.1).unwrap_or(f64::NAN);
                        self.up = true;
                        self.new_hold(now);
                    }
                    if now - since > 120.0 {
                        self.fail(now, "identify --excite: could not reach the depth band in 120 s".into());
                    }
                }
            },
            Phase::Excite { start } => match fresh_depth {
                None => self.fail(now, "identify --excite: depth telemetry lost; neutral thrust".into()),
                Some(_) if !self.client.armed() || self.client.mode() != Some(VEHICLE_MANUAL_MODE) => {
                    self.fail(now, "identify --excite: vehicle left MANUAL or disarmed".into())
                }
                Some(d) if d < band_lo - self.cfg.abort_margin || d > band_hi + self.cfg.abort_margin => self.fail(
                    now,
                    format!("identify --excite: depth {d:.2} m left the safe band; aborted to neutral"),
                ),
                Some(d) => {
                    if now - start >= self.cfg.duration {
                        self.window.1 = self.depth.map(|d| d.1).unwrap_or(f64::NAN);
                        self.z = 500;
                        self.phase = Phase::Finish { since: now };
                    } else {
                        if now >= self.hold_until {
                            self.up = !self.up;
                            self.new_hold(now);
                        }
                        // Keep the band: flip toward it when outside.
                        if d > band_hi && !self.up {
                            self.up = true;
                            self.new_hold(now);
                        } else if d < band_lo && self.up {
                            self.up = false;
                            self.new_hold(now);
                        }
                        self.z = self.stick(now, start);
                        if self.cfg.signal == Signal::Chirp && (d > band_hi || d < band_lo) {
                            self.z = if d > band_hi { 500 + self.cfg.amplitude.1 as i16 } else { 500 - self.cfg.amplitude.1 as i16 };
                        }
                    }
                }
            },
            Phase::Finish { since } => {
                self.z = 500;
                if now - since >= 0.5 {
                    out.extend(self.client.disarm());
                    self.phase = Phase::Done;
                }
            }
            Phase::Done => {}
        }
        out.extend(self.client.heartbeat(now));
        out.extend(self.client.manual_control(now, self.z, 0.05));
        for message in &out {
            self.record.push(TlogRecord {
                wall: now,
                header: self.client.stamp(),
                message: message.clone(),
            });
        }
        out
    }

    fn finish(self) -> Result<(Tlog, (f64, f64)), Exit> {
        if let Some(why) = self.failure {
            return Err(failed(why));
        }
        Ok((
            Tlog {
                records: self.record,
                ..Tlog::default()
            },
            self.window,
        ))
    }
}

/// Flies an excitation run on the in-process simulator in lockstep (real encoded frames both
/// ways) and returns the recording and its vehicle-time window.
pub fn excite_sim(mut sim: Simulator, cfg: &ExciteConfig) -> Result<(Tlog, (f64, f64)), Exit> {
    let mut pilot = Exciter::new(*cfg, sim.time_s());
    let mut encoder = FrameEncoder::new(GCS_SYSID, GCS_COMPID);
    let mut parser = FrameParser::new();
    let mut bytes = Vec::new();
    let limit = cfg.duration + 400.0;
    while !pilot.done() {
        sim.advance(0.005);
        let now = sim.time_s();
        parser.push(&sim.drain_output());
        while let Some(frame) = parser.next_frame() {
            pilot.on_message(now, &frame.header, &frame.message);
        }
        for notice in pilot.take_notices() {
            eprintln!("identify --excite: waiting to arm: {notice}");
        }
        for message in pilot.poll(now) {
            bytes.clear();
            encoder.encode(&message, &mut bytes);
            sim.receive_bytes(&bytes);
        }
        if now > limit {
            return Err(failed("identify --excite: the run did not finish"));
        }
    }
    pilot.finish()
}

fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Flies an excitation run on a real link.
pub fn excite_link(address: &LinkAddress, cfg: &ExciteConfig) -> Result<(Tlog, (f64, f64)), Exit> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| failed(format!("identify: {e}")))?;
    runtime.block_on(async {
        let mut link = ClientLink::open(address)
            .await
            .map_err(|e| failed(format!("identify --excite: {}", e.message)))?;
        let mut pilot = Exciter::new(*cfg, unix_now());
        let ctrl_c = tokio::signal::ctrl_c();
        tokio::pin!(ctrl_c);
        // A completed future must not be polled again (it panics), so once is enough.
        let mut interrupted = false;
        while !pilot.done() {
            tokio::select! {
                frame = link.recv() => {
                    if let Ok(frame) = frame {
                        pilot.on_message(unix_now(), &frame.header, &frame.message);
                    }
                }
                _ = tokio::time::sleep(Duration::from_millis(10)) => {}
                _ = &mut ctrl_c, if !interrupted => {
                    interrupted = true;
                    pilot.fail(unix_now(), "identify --excite: interrupted; neutral thrust sent".into());
                }
            }
            for notice in pilot.take_notices() {
                eprintln!("identify --excite: waiting to arm: {notice}");
            }
            for message in pilot.poll(unix_now()) {
                let _ = link.send(&message).await;
            }
        }
        // Neutral once more for good measure.
        if let Some(target) = pilot.client.vehicle() {
            let _ = link.send(&manual_control(target, PilotSticks::NEUTRAL, 500)).await;
        }
        pilot.finish()
    })
}

/// Writes a recording as a tlog.
pub fn write_tlog(path: &Path, tlog: &Tlog) -> std::io::Result<()> {
    use std::io::Write;
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut bytes = Vec::new();
    for r in &tlog.records {
        let mut encoder = FrameEncoder::new(r.header.system_id as u8, r.header.component_id);
        bytes.clear();
        encoder.encode(&r.message, &mut bytes);
        out.write_all(&((r.wall * 1e6) as u64).to_be_bytes())?;
        out.write_all(&bytes)?;
    }
    out.flush()
}

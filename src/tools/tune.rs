//! `depthpilot tune`: a grid sweep of the weight schedule (`MPC_E1`, `MPC_E2`; `MPC_ALPHA` in
//! fixed mode) and the look-ahead `REF_LOOKAHEAD_N` in the lockstep simulator, in parallel on all
//! cores, through the same control path the daemon flies ([`crate::analysis::scenario::run`]).
//!
//! Every weight setting flies the paper's step profile (settling time to 5 %, the average of its
//! three 1 m steps) with the conventional reference (`REF_LOOKAHEAD_N` 0, `REF_PREVIEW` 0: a
//! preview or look-ahead only moves a known step earlier in time, and that anticipation would
//! count as leaving the band before the next step),
//! and every (weight, N) pair flies the paper's sinusoid and triangle (mean absolute error of the
//! true depth against z_d; the score is the mean of the two). The base configuration is the
//! daemon's defaults with `--config` / `--param` on top, and the base values of the swept
//! parameters are always part of the grid, so the "defaults" row is comparable with the rest.
//!
//! `--write FILE` writes a TOML config (loadable by `depthpilot run --config FILE`) with the base
//! overrides and the best setting by `--objective` (MAE by default); `--apply ADDR` writes the
//! same parameters to a running depthpilot with PARAM_SET and checks every echo.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use clap::{Args, ValueEnum};
use depthpilot_link::LinkAddress;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::analysis::metrics::Step;
use crate::analysis::scenario::{self, Profile, Scenario};
use crate::params::file::{load_config, parse_param_arg, write_atomic};
use crate::params::{ParamId, ParamStore};
use crate::shell::cli::{bad, failed, Exit};
use crate::tools::client::apply_over_mavlink;

/// Which setting `--write` / `--apply` use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Objective {
    /// Smallest mean absolute error on the sinusoid and triangle.
    Mae,
    /// Shortest average settling time on the step profile (N from the base configuration).
    Settling,
}

/// Which weight modes are swept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Modes {
    /// Error-scheduled weight (MPC_ALPHA_MODE 1) over e1 x e2.
    Scheduled,
    /// Fixed weight (MPC_ALPHA_MODE 0) over alpha.
    Fixed,
    /// Both.
    Both,
}

/// What the sweep does, for `tune --help`.
const TUNE_HELP: &str = "Sweep MPC_E1 x MPC_E2 (scheduled weight), MPC_ALPHA (fixed weight) and \
REF_LOOKAHEAD_N in the lockstep simulator, in parallel on all cores. Each weight flies the \
paper's step profile (average settling time to 5 %, conventional reference: N = 0, no \
preview); each weight x N flies the paper's \
sinusoid and triangle (mean absolute error, the score is their mean). The base is the daemon's \
defaults plus --config/--param; its own values are always in the grid (the 'defaults' row). \
Prints the best settings by settling time and by MAE; --write FILE writes a config for \
`depthpilot run --config FILE`, --apply ADDR writes the parameters to a running depthpilot.";

/// `depthpilot tune` arguments.
#[derive(Debug, Clone, Args)]
#[command(after_long_help = TUNE_HELP)]
pub struct TuneArgs {
    /// MPC_E1 values [m] for the scheduled weight (pairs with e1 >= e2 are skipped)
    /// [default: 0.02,0.05,0.1; --quick: 0.1].
    #[arg(long, value_name = "M,..", value_delimiter = ',')]
    pub e1: Option<Vec<f64>>,
    /// MPC_E2 values [m] for the scheduled weight [default: 0.2,0.5,1.0; --quick: 0.5].
    #[arg(long, value_name = "M,..", value_delimiter = ',')]
    pub e2: Option<Vec<f64>>,
    /// MPC_ALPHA values for the fixed weight [default: 0.1,0.3,1,3; --quick: 0.1].
    #[arg(long, value_name = "A,..", value_delimiter = ',')]
    pub alpha: Option<Vec<f64>>,
    /// REF_LOOKAHEAD_N values [steps] [default: 0,5,10,20,30,40,50,60; --quick: 25,50].
    #[arg(long, value_name = "N,..", value_delimiter = ',')]
    pub n: Option<Vec<usize>>,
    /// Weight modes to sweep [default: both; --quick: scheduled].
    #[arg(long, value_enum)]
    pub modes: Option<Modes>,
    /// A small grid and short profiles (tests, a first look); --e1, --e2, --alpha, --n and
    /// --modes given with it replace its small grid's values.
    #[arg(long)]
    pub quick: bool,
    /// Setting written by --write / --apply.
    #[arg(long, value_enum, default_value_t = Objective::Mae)]
    pub objective: Objective,
    /// Write the best setting as a TOML config for `depthpilot run --config`.
    #[arg(long, value_name = "FILE")]
    pub write: Option<PathBuf>,
    /// Write the best setting to a running depthpilot's GCS link (PARAM_SET, echo checked).
    #[arg(long, value_name = "ADDR")]
    pub apply: Option<LinkAddress>,
    /// Base configuration file (as for `depthpilot run`).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Base parameter override (repeatable).
    #[arg(long = "param", value_name = "NAME=VALUE")]
    pub params: Vec<String>,
    /// Simulator seed of every case.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Worker threads [default: all cores].
    #[arg(long)]
    pub threads: Option<usize>,
    /// Rows per table.
    #[arg(long, default_value_t = 5)]
    pub top: usize,
    /// Print one JSON object instead of the tables.
    #[arg(long)]
    pub json: bool,
    /// Fly the vehicle `depthpilot identify --write-model FILE` identified instead of the
    /// bundled UVIC-I plant: the simulator takes its mass, damping, lag, dead time, deadband,
    /// thrust scale, buoyancy and depth noise, the controller its recommended MDL_* / THR_*
    /// values; every setting flies a mismatch set around it (mass and damping +-30 %, lag
    /// +-50 %, deadband) and is scored by its worst MAE there together with a 1 m step's
    /// settling and overshoot; the control period MPC_TC (down to 20 ms) and the horizon
    /// MPC_HORIZON in seconds are swept too, with the full thrust and MPC_M 20.
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// A weight setting.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Weight {
    /// Error-scheduled (MPC_ALPHA_MODE 1) or fixed.
    pub scheduled: bool,
    /// MPC_ALPHA.
    pub alpha: f64,
    /// MPC_E1 (scheduled only).
    pub e1: f64,
    /// MPC_E2 (scheduled only).
    pub e2: f64,
}

impl Weight {
    fn params(&self) -> Vec<(ParamId, f64)> {
        let mut v = vec![
            (
                ParamId::MPC_ALPHA_MODE,
                if self.scheduled { 1.0 } else { 0.0 },
            ),
            (ParamId::MPC_ALPHA, self.alpha),
        ];
        if self.scheduled {
            // E2 before E1: with E1 at its floor first, every valid pair is accepted in order.
            v.push((ParamId::MPC_E2, self.e2));
            v.push((ParamId::MPC_E1, self.e1));
        }
        v
    }

    fn label(&self) -> String {
        if self.scheduled {
            format!(
                "sched e1 {:<5} e2 {:<4} alpha {}",
                self.e1, self.e2, self.alpha
            )
        } else {
            format!("fixed alpha {}", self.alpha)
        }
    }
}

/// Settling times of one weight on the step profile.
#[derive(Debug, Clone, Serialize)]
pub struct StepResult {
    /// The weight.
    pub weight: Weight,
    /// Per step (0 -> 1, 1 -> 2, 2 -> 1 m) [s]; None = did not settle.
    pub settling: Vec<Option<f64>>,
    /// Their mean [s]; None if any did not settle.
    pub average: Option<f64>,
    /// Whether this is the base configuration.
    pub is_default: bool,
}

/// Tracking errors of one (weight, N).
#[derive(Debug, Clone, Serialize)]
pub struct TrackResult {
    /// The weight.
    pub weight: Weight,
    /// REF_LOOKAHEAD_N.
    pub n: usize,
    /// MPC_TC [s].
    pub tc: f64,
    /// MPC_HORIZON [s] (model sweeps; None: the base's).
    pub horizon_s: Option<f64>,
    /// Sinusoid MAE [m] (on the nominal plant).
    pub sinusoid_mae: f64,
    /// Triangle MAE [m] (on the nominal plant).
    pub triangle_mae: f64,
    /// Mean of the two [m] (on the nominal plant).
    pub mae: f64,
    /// The largest such mean over the plants flown (the mismatch set; = mae with one plant):
    /// [m].
    pub worst_mae: f64,
    /// Model sweeps: the settling time to 5 cm of a 1 m GUIDED step on the nominal plant [s]
    /// (None: it did not settle, or no step flown).
    pub step_settling_s: Option<f64>,
    /// Model sweeps: the worst such settling time over the plants [s] (None: one did not settle).
    pub step_worst_settling_s: Option<f64>,
    /// Model sweeps: the worst overshoot of that step over the plants [%].
    pub step_overshoot_percent: Option<f64>,
    /// What the table is sorted by (smaller is better): worst_mae, or for a model sweep
    /// worst_mae / the grid's best + nominal step settling / the grid's best + worst overshoot
    /// / 10 %, so a fast, well-damped step counts as much as tracking (infinite when the step
    /// does not settle on every plant).
    pub score: f64,
    /// Whether this is the base configuration.
    pub is_default: bool,
}

/// A tracking setting of the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setting {
    /// Index into [`Grid::weights`].
    pub w: usize,
    /// REF_LOOKAHEAD_N [steps].
    pub n: usize,
    /// MPC_TC [s].
    pub tc: f64,
    /// MPC_HORIZON [s] (None: left to the base).
    pub horizon_s: Option<f64>,
}

/// Overshoot that costs as much in the model sweep's score as doubling the MAE [%].
const OVERSHOOT_UNIT: f64 = 10.0;
/// The model sweep's step: 1 m from 1 m, flown this long [s].
const RESPONSE_S: f64 = 15.0;

/// The whole sweep.
#[derive(Debug, Clone, Serialize)]
pub struct TuneReport {
    /// Step results, best (shortest average settling) first.
    pub steps: Vec<StepResult>,
    /// Tracking results, best (smallest MAE) first.
    pub tracking: Vec<TrackResult>,
    /// Cases flown.
    pub cases: usize,
    /// Simulated seconds.
    pub sim_seconds: f64,
    /// Wall seconds.
    pub wall_seconds: f64,
    /// Worker threads.
    pub threads: usize,
    /// The plants flown (the first is the nominal one).
    pub plants: Vec<String>,
}

impl TuneReport {
    /// The base configuration's step result.
    pub fn default_step(&self) -> Option<&StepResult> {
        self.steps.iter().find(|s| s.is_default)
    }
    /// The base configuration's tracking result.
    pub fn default_tracking(&self) -> Option<&TrackResult> {
        self.tracking.iter().find(|s| s.is_default)
    }
}

/// The grid and the base of a sweep.
#[derive(Debug, Clone)]
pub struct Grid {
    /// Weights to fly.
    pub weights: Vec<Weight>,
    /// Look-ahead values.
    pub n: Vec<usize>,
    /// The tracking settings flown.
    pub settings: Vec<Setting>,
    /// Model sweeps: MPC_DU_MAX as a rate [N/s], set per MPC_TC (None: left to the base).
    pub du_rate: Option<f64>,
    /// Model sweeps: each setting also flies a 1 m step on every plant, scored with the MAE.
    pub score_steps: bool,
    /// The plants every tracking setting flies; the first is the nominal one.
    pub plants: Vec<Plant>,
    /// The base configuration's weight and N.
    pub base: (Weight, usize),
    /// The base MPC_TC [s].
    pub base_tc: f64,
    /// Base overrides (config + --param), applied before the swept values.
    pub base_params: Vec<(ParamId, f64)>,
    /// Sinusoid duration [s] (400 = the paper's two periods).
    pub sinusoid_s: f64,
    /// Seed.
    pub seed: u64,
}

/// A simulated vehicle: simulator parameters on top of the bundled plant.
#[derive(Debug, Clone, PartialEq)]
pub struct Plant {
    /// What it is (e.g. "nominal", "m_z +30 %, f -30 %, lag +50 %").
    pub label: String,
    /// Simulator parameters.
    pub sim: Vec<(&'static str, f64)>,
}

/// The vehicle `identify` wrote (`--write-model`): the nominal plant, the controller parameters
/// it recommends, and the mismatch set around it.
#[derive(Debug, Clone)]
pub struct Model {
    /// Controller parameters (MDL_*, MPC_MODEL, THR_*).
    pub params: Vec<(ParamId, f64)>,
    /// Nominal plant first, then the mismatch set.
    pub plants: Vec<Plant>,
    /// Horizons [s] to sweep, from the model's loop delay.
    pub horizons_s: Vec<f64>,
    /// MPC_DU_MAX as a rate [N/s]: the full thrust swing over a few lags and dead times.
    pub du_rate: f64,
    /// The model's own loop delay (lag + dead time + m/f) [s], which sets the horizons.
    pub loop_delay_s: f64,
}

/// Reads identify's JSON model file.
pub fn load_model(path: &std::path::Path, quick: bool) -> Result<Model, Exit> {
    let name = path.display();
    let text = std::fs::read_to_string(path).map_err(|e| bad(format!("--model {name}: {e}")))?;
    let j: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| bad(format!("--model {name}: not identify's JSON ({e})")))?;
    let num = |k: &str| -> Result<f64, Exit> {
        j[k].as_f64()
            .filter(|v| v.is_finite())
            .ok_or_else(|| bad(format!("--model {name}: no number \"{k}\"")))
    };
    let recommended = j["recommended"].as_object().ok_or_else(|| {
        bad(format!(
            "--model {name}: identify recommended nothing ({})",
            j["not_recommended"]
                .as_str()
                .unwrap_or("no \"recommended\" object")
        ))
    })?;
    let mut params = Vec::new();
    for (k, v) in recommended {
        let id = crate::params::find(k)
            .ok_or_else(|| bad(format!("--model {name}: unknown parameter {k}")))?;
        let v = v
            .as_f64()
            .ok_or_else(|| bad(format!("--model {name}: {k} is not a number")))?;
        params.push((id, v));
    }
    // A negative f_q is quadratic drag, which the simulator takes as it is; f then may sit a
    // hair below zero.
    let (m, fq) = (num("m_z")?, num("f_q")?);
    let f = if fq < 0.0 {
        num("f")?.max(0.0)
    } else {
        num("f")?
    };
    let (lag, delay) = (num("lag_s")?, num("delay_s")?);
    let (buoy, noise) = (num("offset_force")?, num("depth_noise").unwrap_or(0.003));
    if !(m > 0.0 && (f > 0.0 || fq < 0.0) && lag >= 0.0 && delay >= 0.0) {
        return Err(bad(format!("--model {name}: unphysical model")));
    }
    // A force in the assumed THR_FMAX unit: the simulated thrusters have that full force at the
    // same pilot gain and deadband.
    let mut thrust = Vec::new();
    let deadband = j["thrust"]["deadband"].as_f64();
    if let (Some(fmax), Some(gain)) = (j["thrust"]["fmax"].as_f64(), j["thrust"]["gain"].as_f64()) {
        thrust.push(("SIM_THR_MAX", fmax));
        thrust.push(("JS_GAIN", gain));
    }
    // The simulated thrusters have the curve the force was identified through (they know only
    // linear and quadratic).
    if let Some(expo) = j["thrust"]["expo"].as_f64() {
        thrust.push(("SIM_THR_CURVE", if expo >= 0.5 { 1.0 } else { 0.0 }));
    }
    let db = deadband.unwrap_or(ParamId::THR_DEADBAND.def().default);
    let plant = |label: String, km: f64, kf: f64, kl: f64, kd: f64| {
        let mut sim = vec![
            ("SIM_MZ", m * km),
            ("SIM_F", f * kf),
            ("SIM_FQ", fq * kf),
            ("SIM_THR_TAU", (lag * kl).min(2.0)),
            ("SIM_THR_DB", (db * kd).min(0.5)),
            ("SIM_BUOY", buoy.clamp(-200.0, 200.0)),
            ("SIM_DEPTH_NOISE", noise.clamp(0.0, 1.0)),
            // The dead time, sensor or command side, is loop delay either way.
            ("SIM_DEPTH_DELAY", delay.min(1.0)),
        ];
        sim.extend(thrust.iter().copied());
        Plant { label, sim }
    };
    let mut plants = vec![plant("nominal".into(), 1.0, 1.0, 1.0, 1.0)];
    let corners: &[(f64, f64, f64, f64)] = if quick {
        &[(1.3, 0.7, 1.5, 1.5)]
    } else {
        &[
            (1.3, 0.7, 1.5, 1.0),
            (0.7, 1.3, 0.5, 1.0),
            (1.3, 1.3, 1.5, 1.5),
            (0.7, 0.7, 0.5, 0.5),
        ]
    };
    for &(km, kf, kl, kd) in corners {
        let pct = |k: f64| format!("{:+.0} %", (k - 1.0) * 100.0);
        plants.push(plant(
            format!(
                "m_z {}, f {}, lag {}, deadband {}",
                pct(km),
                pct(kf),
                pct(kl),
                pct(kd)
            ),
            km,
            kf,
            kl,
            kd,
        ));
    }
    // The body's time constant from the damping the controller is given; quadratic drag has
    // none at rest, so its slope at a quarter of the top speed flown, where steps and holds
    // spend their time.
    let given =
        |params: &[(ParamId, f64)], id: ParamId| params.iter().find(|(i, _)| *i == id).map(|p| p.1);
    let speed = j["speed_max"]
        .as_f64()
        .filter(|v| v.is_finite() && *v > 0.0)
        .unwrap_or(1.0);
    let f_lin = given(&params, ParamId::MDL_F).unwrap_or(f)
        + 2.0 * given(&params, ParamId::MDL_DRAGQ).unwrap_or(0.0) * 0.25 * speed;
    let loop_delay_s = lag + delay + m / f_lin;
    // A fast vehicle gets the full thrust the map gives and the longest control horizon (a
    // short one holds the thrust flat over most of the step); the thrust may swing its full
    // range over four lags plus dead times, which the thrusters can follow.
    if let (Some(fmax), None) = (
        j["thrust"]["fmax"].as_f64(),
        given(&params, ParamId::MPC_U_MAX),
    ) {
        let def = ParamId::MPC_U_MAX.def();
        params.push((ParamId::MPC_U_MAX, tidy(fmax.clamp(def.min, def.max))));
    }
    if given(&params, ParamId::MPC_M).is_none() {
        params.push((ParamId::MPC_M, ParamId::MPC_M.def().max));
    }
    let u_max = given(&params, ParamId::MPC_U_MAX).unwrap_or(ParamId::MPC_U_MAX.def().default);
    let du_rate = u_max / (4.0 * (lag + delay)).max(0.1);
    let horizons_s = [5.0, 10.0]
        .iter()
        .map(|k| tidy((k * loop_delay_s).clamp(1.0, 15.0)))
        .collect();
    Ok(Model {
        params,
        plants,
        horizons_s,
        du_rate,
        loop_delay_s,
    })
}

/// A REAL32 parameter's value as its shortest decimal (0.05, not 0.05000000074505806).
fn tidy(v: f64) -> f64 {
    format!("{}", v as f32).parse().unwrap_or(v)
}

fn push_unique<T: PartialEq>(v: &mut Vec<T>, x: T) {
    if !v.contains(&x) {
        v.push(x);
    }
}

fn check_values(name: &str, values: &[f64], id: ParamId) -> Result<(), Exit> {
    let def = id.def();
    for &v in values {
        if !(v.is_finite() && v >= def.min && v <= def.max) {
            return Err(bad(format!(
                "--{name} {v}: must be in [{}, {}]",
                def.min, def.max
            )));
        }
    }
    Ok(())
}

impl Grid {
    /// The grid from the arguments; bad values are exit 2.
    pub fn from_args(args: &TuneArgs) -> Result<Grid, Exit> {
        let mut base_params = match &args.config {
            Some(path) => {
                load_config(path, &[])
                    .map_err(|e| bad(e.to_string()))?
                    .params
            }
            None => Vec::new(),
        };
        let model = match &args.model {
            Some(path) => Some(load_model(path, args.quick)?),
            None => None,
        };
        if let Some(m) = &model {
            // The model first, so --config and --param still override it.
            let mut all = m.params.clone();
            all.append(&mut base_params);
            base_params = all;
        }
        for arg in &args.params {
            base_params.push(parse_param_arg(arg).map_err(|e| bad(e.to_string()))?);
        }
        let mut store = ParamStore::new();
        store
            .apply_batch(&base_params, crate::params::Source::CommandLine)
            .map_err(|e| bad(e.to_string()))?;
        let p = store.snapshot();
        let base_weight = Weight {
            scheduled: p.mpc_alpha_scheduled,
            alpha: tidy(p.mpc_alpha),
            e1: tidy(p.mpc_e1),
            e2: tidy(p.mpc_e2),
        };
        let base_n = p.ref_lookahead_n;
        let base_tc = tidy(p.mpc_tc);
        // --quick only changes what is not given.
        let pick = |given: &Option<Vec<f64>>, full: &[f64], quick: &[f64]| {
            given
                .clone()
                .unwrap_or_else(|| if args.quick { quick } else { full }.to_vec())
        };
        let (mut e1, mut e2, mut alpha, mut n, modes) = if model.is_some() {
            // A fast vehicle wants a small, fixed weight; the look-ahead is set per rate below.
            (
                args.e1.clone().unwrap_or_default(),
                args.e2.clone().unwrap_or_default(),
                pick(&args.alpha, &[0.01, 0.03, 0.1], &[0.1]),
                args.n.clone().unwrap_or_default(),
                args.modes.unwrap_or(Modes::Fixed),
            )
        } else {
            (
                pick(&args.e1, &[0.02, 0.05, 0.1], &[0.1]),
                pick(&args.e2, &[0.2, 0.5, 1.0], &[0.5]),
                pick(&args.alpha, &[0.1, 0.3, 1.0, 3.0], &[0.1]),
                args.n.clone().unwrap_or_else(|| {
                    if args.quick {
                        vec![25, 50]
                    } else {
                        vec![0, 5, 10, 20, 30, 40, 50, 60]
                    }
                }),
                args.modes.unwrap_or(if args.quick {
                    Modes::Scheduled
                } else {
                    Modes::Both
                }),
            )
        };
        check_values("e1", &e1, ParamId::MPC_E1)?;
        check_values("e2", &e2, ParamId::MPC_E2)?;
        check_values("alpha", &alpha, ParamId::MPC_ALPHA)?;
        if let Some(&bad_n) = n.iter().find(|&&v| v > 200) {
            return Err(bad(format!("--n {bad_n}: must be in [0, 200]")));
        }
        if n.is_empty() && model.is_none() {
            return Err(bad("--n: give at least one value"));
        }
        let want_sched = matches!(modes, Modes::Scheduled | Modes::Both);
        let want_fixed = matches!(modes, Modes::Fixed | Modes::Both);
        if want_sched && (e1.is_empty() || e2.is_empty()) {
            return Err(bad("--e1/--e2: give at least one value each"));
        }
        if want_fixed && alpha.is_empty() {
            return Err(bad("--alpha: give at least one value"));
        }
        let mut weights = vec![base_weight];
        if want_sched {
            e1.sort_by(f64::total_cmp);
            e2.sort_by(f64::total_cmp);
            for &a in &e1 {
                for &b in &e2 {
                    if a < b {
                        push_unique(
                            &mut weights,
                            Weight {
                                scheduled: true,
                                alpha: base_weight.alpha,
                                e1: a,
                                e2: b,
                            },
                        );
                    }
                }
            }
        }
        if want_fixed {
            alpha.sort_by(f64::total_cmp);
            for &a in &alpha {
                push_unique(
                    &mut weights,
                    Weight {
                        scheduled: false,
                        alpha: a,
                        e1: base_weight.e1,
                        e2: base_weight.e2,
                    },
                );
            }
        }
        push_unique(&mut n, base_n);
        n.sort_unstable();
        let mut settings = Vec::new();
        let plants = match &model {
            None => {
                for w in 0..weights.len() {
                    for &k in &n {
                        settings.push(Setting {
                            w,
                            n: k,
                            tc: base_tc,
                            horizon_s: None,
                        });
                    }
                }
                vec![Plant {
                    label: "bundled UVIC-I".into(),
                    sim: Vec::new(),
                }]
            }
            Some(m) => {
                // Rates from 50 Hz (MPC_TC's floor) to the base, the horizon in seconds. No
                // look-ahead: the missions are previewed, and on ArduSub SITL's model one loop
                // delay ahead lost at every weight and rate.
                let tcs: &[f64] = &[0.02, base_tc];
                let horizons = &m.horizons_s[..if args.quick { 1 } else { m.horizons_s.len() }];
                for w in 0..weights.len() {
                    for &tc in tcs {
                        for &h in horizons {
                            push_unique(
                                &mut settings,
                                Setting {
                                    w,
                                    n: 0,
                                    tc: tidy(tc),
                                    horizon_s: Some(h),
                                },
                            );
                        }
                    }
                }
                // The base row, as it would fly this vehicle.
                push_unique(
                    &mut settings,
                    Setting {
                        w: 0,
                        n: base_n,
                        tc: base_tc,
                        horizon_s: None,
                    },
                );
                m.plants.clone()
            }
        };
        Ok(Grid {
            weights,
            n,
            settings,
            du_rate: model.as_ref().map(|m| m.du_rate),
            score_steps: model.is_some(),
            plants,
            base: (base_weight, base_n),
            base_tc,
            base_params,
            sinusoid_s: if args.quick || model.is_some() {
                200.0
            } else {
                400.0
            },
            seed: args.seed,
        })
    }

    /// Cases the sweep flies.
    pub fn cases(&self) -> usize {
        let per_plant = if self.score_steps { 3 } else { 2 };
        self.weights.len() + per_plant * self.settings.len() * self.plants.len()
    }
}

/// One case to fly.
#[derive(Debug, Clone, Copy)]
enum Job {
    Step {
        w: usize,
    },
    Track {
        setting: usize,
        plant: usize,
        triangle: bool,
    },
    /// A setting's 1 m GUIDED step on one plant (model sweeps).
    Response {
        setting: usize,
        plant: usize,
    },
}

/// What a case gave and its simulated seconds, or why it failed.
type CaseResult = Result<(Outcome, f64), String>;

enum Outcome {
    Step(Vec<Option<f64>>),
    Track(f64),
    /// Settling time and overshoot [%].
    Response(Option<f64>, f64),
}

fn scenario_for(
    grid: &Grid,
    profile: Profile,
    weight: &Weight,
    n: usize,
    (tc, horizon_s, plant): (f64, Option<f64>, &Plant),
) -> Scenario {
    // Scenario applies parameters one by one, so pair rules must hold after each: E1 goes to its
    // floor first, E2 precedes E1 and MPC_M precedes MPC_P.
    let mut case = Scenario::new(profile)
        .seed(grid.seed)
        .param("MPC_E1", ParamId::MPC_E1.def().min);
    let mut base = grid.base_params.clone();
    base.sort_by_key(|(id, _)| usize::from(!matches!(id, ParamId::MPC_M | ParamId::MPC_E2)));
    for (id, v) in base {
        case = case.param(id.name(), v);
    }
    let (e1, e2) = (grid.base.0.e1, grid.base.0.e2);
    case = case.param("MPC_E2", e2).param("MPC_E1", e1);
    if weight.scheduled {
        case = case.param("MPC_E1", ParamId::MPC_E1.def().min);
    }
    for (id, v) in weight.params() {
        case = case.param(id.name(), v);
    }
    for &(name, v) in &plant.sim {
        case = case.sim_param(name, v);
    }
    if let Some(h) = horizon_s {
        case = case.param("MPC_HORIZON", h);
    }
    if let Some(rate) = grid.du_rate {
        case = case.param("MPC_DU_MAX", du_max(rate, tc));
    }
    case.param("MPC_TC", tc).param("REF_LOOKAHEAD_N", n as f64)
}

/// MPC_DU_MAX [N per control period] for a rate [N/s].
fn du_max(rate: f64, tc: f64) -> f64 {
    let def = ParamId::MPC_DU_MAX.def();
    tidy((rate * tc).clamp(def.min, def.max))
}

/// Flies tracking setting `setting` of the grid on plant `plant` over `profile`.
fn fly_setting(
    grid: &Grid,
    setting: usize,
    plant: usize,
    profile: Profile,
) -> Result<scenario::ScenarioRun, String> {
    let Setting {
        w,
        n,
        tc,
        horizon_s,
    } = grid.settings[setting];
    let plant = &grid.plants[plant];
    let case = scenario_for(grid, profile, &grid.weights[w], n, (tc, horizon_s, plant));
    scenario::run(&case).map_err(|e| e.to_string())
}

fn fly(grid: &Grid, job: Job) -> Result<(Outcome, f64), String> {
    match job {
        Job::Step { w } => {
            // The conventional reference: preview or look-ahead would only move a known step
            // earlier in time, and the anticipation would count as not settled.
            let nominal = (grid.base_tc, None, &grid.plants[0]);
            let case = scenario_for(grid, Profile::Step, &grid.weights[w], 0, nominal)
                .param("REF_PREVIEW", 0.0);
            let run = scenario::run(&case).map_err(|e| e.to_string())?;
            let steps = [
                (0.0, 100.0, 0.0, 1.0),
                (100.0, 200.0, 1.0, 2.0),
                (200.0, 300.0, 2.0, 1.0),
            ];
            let settling = steps
                .iter()
                .map(|&(at, until, from, to)| {
                    let step = Step {
                        at,
                        until,
                        from,
                        to,
                        band: 0.05,
                    };
                    run.step_response(&step).settling_time
                })
                .collect();
            Ok((Outcome::Step(settling), run.sim_seconds))
        }
        Job::Track {
            setting,
            plant,
            triangle,
        } => {
            let profile = if triangle {
                Profile::Triangle
            } else {
                Profile::Sinusoid {
                    duration: grid.sinusoid_s,
                }
            };
            let run = fly_setting(grid, setting, plant, profile)?;
            let stats = run
                .error_stats(0.0, run.duration)
                .ok_or("no finite samples")?;
            Ok((Outcome::Track(stats.mae), run.sim_seconds))
        }
        Job::Response { setting, plant } => {
            // The step a ground station gives (a GUIDED setpoint, no preview of it), scored as
            // experiment ardusub scores ALT_HOLD: settling to 5 cm of 1 m, and overshoot.
            let profile = Profile::Setpoint {
                from: Some(1.0),
                depth: 2.0,
                duration: RESPONSE_S,
            };
            let run = fly_setting(grid, setting, plant, profile)?;
            let r = run.step_response(&Step {
                at: 0.0,
                until: RESPONSE_S,
                from: 1.0,
                to: 2.0,
                band: 0.05,
            });
            Ok((
                Outcome::Response(r.settling_time, r.overshoot_percent),
                run.sim_seconds,
            ))
        }
    }
}

/// Flies the grid on `threads` workers; `progress` counts cases.
pub fn sweep(grid: &Grid, threads: usize, progress: &ProgressBar) -> Result<TuneReport, Exit> {
    let started = Instant::now();
    let mut jobs = Vec::new();
    for w in 0..grid.weights.len() {
        jobs.push(Job::Step { w });
    }
    for setting in 0..grid.settings.len() {
        for plant in 0..grid.plants.len() {
            for triangle in [false, true] {
                jobs.push(Job::Track {
                    setting,
                    plant,
                    triangle,
                });
            }
            if grid.score_steps {
                jobs.push(Job::Response { setting, plant });
            }
        }
    }
    progress.set_length(jobs.len() as u64);
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<CaseResult>>> =
        Mutex::new((0..jobs.len()).map(|_| None).collect());
    let threads = threads.clamp(1, jobs.len().max(1));
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(&job) = jobs.get(i) else { break };
                let r = fly(grid, job);
                if let Ok(mut all) = results.lock() {
                    all[i] = Some(r);
                }
                progress.inc(1);
            });
        }
    });
    progress.finish_and_clear();
    let results = results
        .into_inner()
        .map_err(|_| failed("a worker panicked"))?;
    let mut settling: Vec<Option<Vec<Option<f64>>>> = vec![None; grid.weights.len()];
    let plants = grid.plants.len();
    let mut track = vec![[f64::NAN; 2]; grid.settings.len() * plants];
    let mut response: Vec<Option<(Option<f64>, f64)>> = vec![None; grid.settings.len() * plants];
    let mut sim_seconds = 0.0;
    for (job, r) in jobs.iter().zip(results) {
        let (outcome, sim) = r
            .ok_or_else(|| failed("a case was not flown"))?
            .map_err(|e| failed(format!("case {job:?}: {e}")))?;
        sim_seconds += sim;
        match (job, outcome) {
            (Job::Step { w }, Outcome::Step(s)) => settling[*w] = Some(s),
            (
                Job::Track {
                    setting,
                    plant,
                    triangle,
                },
                Outcome::Track(mae),
            ) => {
                track[setting * plants + plant][usize::from(*triangle)] = mae;
            }
            (Job::Response { setting, plant }, Outcome::Response(settle, overshoot)) => {
                response[setting * plants + plant] = Some((settle, overshoot));
            }
            _ => return Err(failed("internal: outcome of the wrong kind")),
        }
    }
    let mut steps: Vec<StepResult> = grid
        .weights
        .iter()
        .zip(settling)
        .map(|(w, s)| {
            let s = s.unwrap_or_default();
            let average = if s.iter().all(Option::is_some) && !s.is_empty() {
                Some(s.iter().flatten().sum::<f64>() / s.len() as f64)
            } else {
                None
            };
            StepResult {
                weight: *w,
                settling: s,
                average,
                is_default: *w == grid.base.0,
            }
        })
        .collect();
    steps.sort_by(|a, b| {
        a.average
            .unwrap_or(f64::INFINITY)
            .total_cmp(&b.average.unwrap_or(f64::INFINITY))
    });
    let mut tracking = Vec::new();
    for (si, setting) in grid.settings.iter().enumerate() {
        let Setting {
            w,
            n,
            tc,
            horizon_s,
        } = *setting;
        let per_plant = &track[si * plants..(si + 1) * plants];
        let steps = &response[si * plants..(si + 1) * plants];
        // Settling on the nominal plant (the worst corner of the set would pick a sluggish
        // weight; on ArduSub SITL the nominal figure is what the vehicle does) and the worst
        // overshoot over the plants; one that does not settle makes the setting unsettled.
        let (step_settling_s, step_worst_settling_s, step_overshoot_percent) = if grid.score_steps {
            let worst = steps
                .iter()
                .map(|r| r.and_then(|r| r.0))
                .try_fold(0.0f64, |a, s| s.map(|s| a.max(s)));
            let over = steps
                .iter()
                .map(|r| r.map_or(f64::INFINITY, |r| r.1))
                .fold(0.0f64, f64::max);
            (steps[0].and_then(|r| r.0), worst, Some(over))
        } else {
            (None, None, None)
        };
        let [s, t] = per_plant[0];
        let worst = per_plant
            .iter()
            .map(|[s, t]| 0.5 * (s + t))
            .fold(f64::NEG_INFINITY, f64::max);
        let weight = grid.weights[w];
        tracking.push(TrackResult {
            weight,
            n,
            tc,
            sinusoid_mae: s,
            triangle_mae: t,
            mae: 0.5 * (s + t),
            worst_mae: worst,
            step_settling_s,
            step_worst_settling_s,
            step_overshoot_percent,
            score: worst,
            horizon_s,
            is_default: weight == grid.base.0
                && n == grid.base.1
                && tc == grid.base_tc
                && horizon_s.is_none(),
        });
    }
    if grid.score_steps {
        score_with_steps(&mut tracking);
    }
    tracking.sort_by(|a, b| a.score.total_cmp(&b.score));
    Ok(TuneReport {
        steps,
        tracking,
        cases: jobs.len(),
        sim_seconds,
        wall_seconds: started.elapsed().as_secs_f64(),
        threads,
        plants: grid.plants.iter().map(|p| p.label.clone()).collect(),
    })
}

/// The model sweep's score: each term is 1 for the grid's best (worst-case MAE, nominal
/// settling), plus the worst overshoot in units of [`OVERSHOOT_UNIT`]; a setting whose step
/// does not settle on some plant scores infinity.
fn score_with_steps(tracking: &mut [TrackResult]) {
    let best = |f: &dyn Fn(&TrackResult) -> Option<f64>| {
        tracking
            .iter()
            .filter_map(f)
            .filter(|v| v.is_finite() && *v > 0.0)
            .fold(f64::INFINITY, f64::min)
    };
    let best_mae = best(&|t| Some(t.worst_mae));
    let best_settle = best(&|t| t.step_settling_s);
    for t in tracking.iter_mut() {
        t.score = match (t.step_settling_s, t.step_overshoot_percent) {
            (Some(settle), Some(over))
                if t.step_worst_settling_s.is_some()
                    && best_mae.is_finite()
                    && best_settle.is_finite() =>
            {
                t.worst_mae / best_mae + settle / best_settle + over / OVERSHOOT_UNIT
            }
            _ => f64::INFINITY,
        };
    }
}

/// The parameters of the chosen setting: base overrides, then the weight and N.
pub fn chosen_params(
    grid: &Grid,
    report: &TuneReport,
    objective: Objective,
) -> Vec<(ParamId, f64)> {
    let base = (grid.base.0, grid.base.1, grid.base_tc, None);
    let (weight, n, tc, horizon_s) = match objective {
        Objective::Mae => report
            .tracking
            .first()
            .map_or(base, |t| (t.weight, t.n, t.tc, t.horizon_s)),
        Objective::Settling => report
            .steps
            .first()
            .map_or(base, |s| (s.weight, grid.base.1, grid.base_tc, None)),
    };
    let mut out: Vec<(ParamId, f64)> = Vec::new();
    let mut set = |id: ParamId, v: f64| {
        if let Some(e) = out.iter_mut().find(|e| e.0 == id) {
            e.1 = v;
        } else {
            out.push((id, v));
        }
    };
    for &(id, v) in &grid.base_params {
        set(id, v);
    }
    for (id, v) in weight.params() {
        set(id, v);
    }
    if let Some(h) = horizon_s {
        set(ParamId::MPC_HORIZON, tidy(h));
    }
    // Always written: a config that leaves the rate to the defaults changes when they do.
    set(ParamId::MPC_TC, tc);
    if let Some(rate) = grid.du_rate {
        set(ParamId::MPC_DU_MAX, du_max(rate, tc));
    }
    set(ParamId::REF_LOOKAHEAD_N, n as f64);
    out
}

/// The TOML config text of `params`.
pub fn config_text(params: &[(ParamId, f64)], comment: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# depthpilot config written by `depthpilot tune`");
    for line in comment.lines() {
        let _ = writeln!(s, "# {line}");
    }
    let _ = writeln!(s, "# Load with: depthpilot run --config FILE\n");
    for &(id, v) in params {
        let _ = writeln!(s, "{} = {}", id.name(), id.def().format_value(v));
    }
    s
}

fn settle_text(v: Option<f64>) -> String {
    v.map_or_else(|| "  -  ".to_string(), |t| format!("{t:5.2}"))
}

fn print_tables(report: &TuneReport, top: usize) {
    println!("Best by settling time (step profile, N = 0, no preview; 5 % band):");
    println!(
        "  {:<34} {:>6} {:>6} {:>6} {:>7}",
        "weight", "0->1", "1->2", "2->1", "avg [s]"
    );
    let default = report.steps.iter().position(|s| s.is_default);
    for (i, s) in report.steps.iter().enumerate() {
        if i >= top && Some(i) != default {
            continue;
        }
        let get = |k: usize| settle_text(s.settling.get(k).copied().flatten());
        println!(
            "  {:<34} {:>6} {:>6} {:>6} {:>7}{}",
            s.weight.label(),
            get(0),
            get(1),
            get(2),
            settle_text(s.average),
            if s.is_default { "  (defaults)" } else { "" }
        );
    }
    if report.plants.len() > 1 {
        println!(
            "Best by worst MAE over {} plants ({}):",
            report.plants.len(),
            report.plants.join("; ")
        );
    } else {
        println!("Best by MAE (mean of sinusoid and triangle):");
    }
    println!(
        "  {:<34} {:>4} {:>6} {:>5} {:>10} {:>10} {:>10} {:>10} {:>7} {:>6} {:>6}",
        "weight",
        "N",
        "Tc [s]",
        "H [s]",
        "sin [m]",
        "tri [m]",
        "mean [m]",
        "worst [m]",
        "step[s]",
        "over%",
        "score"
    );
    let default = report.tracking.iter().position(|t| t.is_default);
    for (i, t) in report.tracking.iter().enumerate() {
        if i >= top && Some(i) != default {
            continue;
        }
        let opt = |v: Option<f64>, digits: usize| {
            v.map_or_else(|| "-".to_string(), |v| format!("{v:.digits$}"))
        };
        println!(
            "  {:<34} {:>4} {:>6.3} {:>5} {:>10.5} {:>10.5} {:>10.5} {:>10.5} {:>7} {:>6} {:>6.3}{}",
            t.weight.label(),
            t.n,
            t.tc,
            opt(t.horizon_s, 2),
            t.sinusoid_mae,
            t.triangle_mae,
            t.mae,
            t.worst_mae,
            opt(t.step_settling_s, 2),
            opt(t.step_overshoot_percent, 1),
            t.score,
            if t.is_default { "  (defaults)" } else { "" }
        );
    }
}

/// Runs `depthpilot tune`.
pub fn run(args: TuneArgs) -> Result<(), Exit> {
    let grid = Grid::from_args(&args)?;
    if args.apply == Some(LinkAddress::Sim) {
        return Err(bad("--apply sim: is not a ground-station link"));
    }
    if args.top == 0 {
        return Err(bad("--top: must be >= 1"));
    }
    let threads = match args.threads {
        Some(0) => return Err(bad("--threads: must be >= 1")),
        Some(t) => t,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let progress = if args.quiet || args.json {
        ProgressBar::hidden()
    } else {
        let bar = ProgressBar::new(grid.cases() as u64);
        bar.set_style(
            ProgressStyle::with_template("tune {bar:40} {pos}/{len} cases ({eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar
    };
    if !args.json {
        eprintln!(
            "tune: {} weights, {} tracking settings x {} plants, {} cases on {threads} threads",
            grid.weights.len(),
            grid.settings.len(),
            grid.plants.len(),
            grid.cases()
        );
    }
    let report = sweep(&grid, threads, &progress)?;
    let chosen = chosen_params(&grid, &report, args.objective);
    let mut written = None;
    if let Some(path) = &args.write {
        let comment = format!(
            "best by {:?} over {} cases, seed {}",
            args.objective, report.cases, grid.seed
        );
        write_atomic(path, config_text(&chosen, &comment).as_bytes())
            .map_err(|e| failed(format!("--write {}: {e}", path.display())))?;
        written = Some(path.display().to_string());
    }
    let mut applied = None;
    if let Some(addr) = &args.apply {
        // E1 to its floor first, so the new E1 < E2 pair is accepted whatever was set before.
        let mut writes = vec![(ParamId::MPC_E1, ParamId::MPC_E1.def().min)];
        writes.extend(chosen.iter().copied());
        apply_over_mavlink(addr, &writes, Duration::from_secs(15))?;
        applied = Some(addr.to_string());
    }
    if args.json {
        let value = serde_json::json!({
            "steps": report.steps,
            "tracking": report.tracking,
            "cases": report.cases,
            "sim_seconds": report.sim_seconds,
            "wall_seconds": report.wall_seconds,
            "threads": report.threads,
            "plants": report.plants,
            "objective": args.objective,
            "chosen": chosen.iter().map(|(id, v)| (id.name(), *v)).collect::<std::collections::BTreeMap<_, _>>(),
            "written": written,
            "applied": applied,
        });
        println!("{value}");
    } else {
        print_tables(&report, args.top);
        println!(
            "chosen (best {}): {}",
            match args.objective {
                Objective::Mae => "MAE",
                Objective::Settling => "settling time",
            },
            chosen
                .iter()
                .map(|(id, v)| format!("{}={}", id.name(), id.def().format_value(*v)))
                .collect::<Vec<_>>()
                .join(" ")
        );
        if let Some(w) = &written {
            println!("wrote {w}");
        }
        if let Some(a) = &applied {
            println!("applied to {a}");
        }
        println!(
            "{} cases, {:.0} simulated s in {:.1} s wall on {} threads ({:.0}x real time)",
            report.cases,
            report.sim_seconds,
            report.wall_seconds,
            report.threads,
            report.sim_seconds / report.wall_seconds.max(1e-9)
        );
    }
    Ok(())
}

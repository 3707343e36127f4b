//! `depthpilot experiment fair [--seeds N] [--quick] [--json] [--out DIR]`: the daemon's defaults
//! against fair PID baselines in the bundled simulator, on both vehicles, over many seeds.
//!
//! Three stages: [`Plan::new`] lists the cases, [`run_plan`] flies them in parallel on all cores
//! (each case is one [`scenario::run`] or [`scenario::run_pid_baseline`]), [`report`] reduces
//! them to a typed [`FairReport`] (`--json` prints it; [`render_text`] prints its tables).
//!
//! Controllers:
//! - `depthpilot`: the daemon's defaults (UVIC-I), or the defaults plus the thrust map and model
//!   of the BlueROV2 preset ([`BLUEROV2_SETTINGS`]).
//! - `ardusub-pid`: the simulator's ArduSub-like depth hold (ALT_HOLD) at its default gains, fed
//!   z_d(t) at 6 Hz, as a ground station streams setpoints.
//! - `pid-lookahead`: the same PID fed z_d(t + L) at the daemon's control rate, with L and its
//!   position and velocity gains chosen by a grid search on the nominal plant: the lowest mean
//!   sinusoid + triangle MAE over the evaluation's own seeds, so it is tuned on the very runs it
//!   is judged on (an advantage the MPC's defaults do not get). It reads the same noisy, delayed
//!   depth sensor the daemon's telemetry comes from, and nothing else: its velocity loop reads the
//!   speed an observer estimates from those depth samples (`SIM_AH_SPD_BW`, its bandwidth in the
//!   grid), not the EKF's IMU-aided speed, which is the sensor's delay with none of its noise.
//!   The `ardusub-pid` column keeps the EKF's speed, as ArduSub has an IMU.
//!
//! Spread is the sample standard deviation over seeds (n - 1); with one seed it is 0.

use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use schemars::JsonSchema;
use serde::Serialize;

use crate::analysis::figures::{time_series_svg, Panel, Series};
use crate::analysis::metrics::Step;
use crate::analysis::scenario::{self, Profile, Scenario, ScenarioRun};
use crate::shell::cli::{failed, Exit};
use depthpilot_sim::SimVehicle;

/// Seeds flown by default.
pub const DEFAULT_SEEDS: u64 = 10;
/// Seeds the PID grid search flies each point on (the evaluation's first ones): the best point
/// is then flown on every seed like the other controllers. Three seeds separate the grid's
/// points (seed spread ~0.02 mm against steps of 0.1 mm between points) at a third of the cost.
const SEARCH_SEEDS: usize = 3;
/// Settling band (5 % of the step).
const BAND: f64 = 0.05;
/// Motion starts when the depth leaves this fraction of the step around the old depth for good
/// (on its way to half the step).
const MOTION_FRACTION: f64 = 0.01;
/// The judged steps of the paper's step profile: (t_step, from, to); the first step, from the
/// surface, is left out (a dive, not a step between holds).
const STEPS: [(f64, f64, f64); 2] = [(100.0, 1.0, 2.0), (200.0, 2.0, 1.0)];
/// Each step is judged this long (the 100 s hold minus what preview sees ahead).
const STEP_WINDOW_S: f64 = 85.0;
/// Motion before a step is looked for this far back.
const LOOKBACK_S: f64 = 30.0;
/// The buoyancy case: hold 1 m, +10 N (down) this many seconds after the hold starts.
const BUOY_N: f64 = 10.0;
const BUOY_AT_S: f64 = 20.0;
const BUOY_DURATION_S: f64 = 60.0;

/// What `experiment fair` is asked for.
#[derive(Debug, Clone)]
pub struct FairOptions {
    /// Number of seeds (1, 2, ... `seeds`, offset by `first_seed - 1`).
    pub seeds: u64,
    /// First seed.
    pub first_seed: u64,
    /// A small PID grid (tests, a first look).
    pub quick: bool,
    /// Directory for the SVG figures.
    pub out: PathBuf,
    /// Print the report as JSON.
    pub json: bool,
}

/// The depth profiles flown.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Case {
    /// The paper's sinusoid (400 s).
    Sinusoid,
    /// The paper's triangle (400 s).
    Triangle,
    /// The paper's step mission (1 -> 2 -> 1 m).
    Step,
    /// Hold 1 m, +10 N buoyancy step.
    Buoyancy,
}

impl Case {
    fn profile(self) -> Profile {
        match self {
            Case::Sinusoid => Profile::sinusoid(),
            Case::Triangle => Profile::Triangle,
            Case::Step => Profile::Step,
            Case::Buoyancy => Profile::Setpoint {
                from: Some(1.0),
                depth: 1.0,
                duration: BUOY_DURATION_S,
            },
        }
    }
}

/// PID gains and look-ahead.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct PidSetting {
    /// Look-ahead L [s]: targets are z_d(t + L).
    pub lookahead_s: f64,
    /// SIM_AH_POS_P [1/s].
    pub pos_p: f64,
    /// SIM_AH_VEL_P [s/m].
    pub vel_p: f64,
    /// SIM_AH_SPD_BW [rad/s]: the bandwidth of the speed it estimates from the depth samples
    /// (it reads no IMU-aided speed, as the daemon reads none).
    pub speed_bw: f64,
}

/// Which controller flies a case.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Controller {
    Mpc,
    ArdusubPid,
    Pid(PidSetting),
}

/// A simulated plant: the vehicle's preset plus mismatch factors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct Mismatch {
    /// Mass factor.
    pub mass: f64,
    /// Damping factor (linear and quadratic).
    pub damping: f64,
    /// Thruster lag factor.
    pub lag: f64,
    /// Deadband factor.
    pub deadband: f64,
}

impl Mismatch {
    const NOMINAL: Mismatch = Mismatch {
        mass: 1.0,
        damping: 1.0,
        lag: 1.0,
        deadband: 1.0,
    };

    /// The mismatch set: +-30 % mass and damping, +-50 % lag, deadband +-50 %.
    const SET: [Mismatch; 4] = [
        Mismatch {
            mass: 1.3,
            damping: 0.7,
            lag: 1.5,
            deadband: 1.0,
        },
        Mismatch {
            mass: 0.7,
            damping: 1.3,
            lag: 0.5,
            deadband: 1.0,
        },
        Mismatch {
            mass: 1.3,
            damping: 1.3,
            lag: 1.5,
            deadband: 1.5,
        },
        Mismatch {
            mass: 0.7,
            damping: 0.7,
            lag: 0.5,
            deadband: 0.5,
        },
    ];

    fn label(&self) -> String {
        let pct = |k: f64| format!("{:+.0}%", (k - 1.0) * 100.0);
        format!(
            "m {} f {} lag {} db {}",
            pct(self.mass),
            pct(self.damping),
            pct(self.lag),
            pct(self.deadband)
        )
    }
}

/// A vehicle of the evaluation.
#[derive(Debug, Clone)]
struct Vehicle {
    preset: SimVehicle,
    /// Daemon parameters on top of the defaults.
    settings: Vec<(&'static str, f64)>,
}

/// depthpilot's settings for the BlueROV2 preset: its thrust chain (the ArduSub settings of
/// docs/ardusub.md: LOCAL_POSITION_NED, quadratic curve, 103 N, deadband), its own mass, lag and
/// sensor delay, a damping picked by a short sweep on the sinusoid (seed 1), and the weight
/// alpha 0.3 from a sweep at the 50 Hz defaults (2 seeds, sinusoid, +10 N step, mismatch set):
/// alpha 0.1-0.15 lose the light corners (6-39 mm), 1 with EST_DIST_NOISE 1 let the +10 N step
/// run to 0.34 m. The earlier 20 Hz ArduSub SITL settings (m_z 10, f 20, alpha 0.05)
/// limit-cycle on this plant; the 50 Hz ones with MDL_DRAGQ were not evaluated here.
const BLUEROV2_SETTINGS: [(&str, f64); 13] = [
    ("DEPTH_SOURCE", 3.0),
    ("THR_EXPO", 1.0),
    ("THR_FMAX", 103.0),
    ("THR_DEADBAND", 0.0625),
    ("MDL_MZ", 5.5),
    ("MDL_F", 5.0),
    ("MDL_FQ", 0.0),
    ("MDL_LAG", 0.05),
    ("MDL_DELAY", 0.1),
    ("MPC_HORIZON", 3.0),
    ("MPC_ALPHA", 0.3),
    ("MPC_U_MAX", 60.0),
    ("MPC_DU_MAX", 15.0),
];

impl Vehicle {
    fn all() -> Vec<Vehicle> {
        vec![
            Vehicle {
                preset: SimVehicle::UvicI,
                settings: Vec::new(),
            },
            Vehicle {
                preset: SimVehicle::BlueRov2,
                settings: BLUEROV2_SETTINGS.to_vec(),
            },
        ]
    }

    /// Simulator parameters of the preset under `mismatch`.
    fn sim_params(&self, mismatch: Mismatch) -> Vec<(&'static str, f64)> {
        let cfg = depthpilot_sim::SimConfig::for_vehicle(0, self.preset);
        let get = |name: &str| cfg.param(name).unwrap_or(0.0);
        let mut params: Vec<(&'static str, f64)> = self.preset.preset().to_vec();
        if mismatch != Mismatch::NOMINAL {
            params.extend([
                ("SIM_MZ", get("SIM_MZ") * mismatch.mass),
                ("SIM_F", get("SIM_F") * mismatch.damping),
                ("SIM_FQ", get("SIM_FQ") * mismatch.damping),
                ("SIM_THR_TAU", get("SIM_THR_TAU") * mismatch.lag),
                (
                    "SIM_THR_DB",
                    (get("SIM_THR_DB") * mismatch.deadband).min(0.5),
                ),
            ]);
        }
        params
    }

    /// Control period of the daemon on this vehicle [s].
    fn control_period(&self) -> f64 {
        let store = crate::params::ParamStore::new();
        self.settings
            .iter()
            .find(|(n, _)| *n == "MPC_TC")
            .map_or_else(|| store.get("MPC_TC").unwrap_or(0.05), |(_, v)| *v)
    }
}

/// One case to fly.
#[derive(Debug, Clone)]
struct Job {
    vehicle: usize,
    controller: Controller,
    case: Case,
    mismatch: Mismatch,
    seed: u64,
}

impl Job {
    fn scenario(&self, vehicles: &[Vehicle]) -> Scenario {
        let vehicle = &vehicles[self.vehicle];
        let mut sc = Scenario::new(self.case.profile()).seed(self.seed);
        for (name, value) in vehicle.sim_params(self.mismatch) {
            sc = sc.sim_param(name, value);
        }
        if self.case == Case::Buoyancy {
            sc = sc.buoyancy_step(BUOY_N, BUOY_AT_S);
        }
        match self.controller {
            Controller::Mpc => {
                for &(name, value) in &vehicle.settings {
                    sc = sc.param(name, value);
                }
            }
            Controller::ArdusubPid => {}
            Controller::Pid(p) => {
                sc = sc
                    .sim_param("SIM_AH_POS_P", p.pos_p)
                    .sim_param("SIM_AH_VEL_P", p.vel_p)
                    .sim_param("SIM_AH_SPD_BW", p.speed_bw);
                sc.pid_lookahead = p.lookahead_s;
                sc.pid_target_hz = 1.0 / vehicle.control_period();
            }
        }
        sc
    }

    fn fly(&self, vehicles: &[Vehicle]) -> Result<ScenarioRun, String> {
        let sc = self.scenario(vehicles);
        match self.controller {
            Controller::Mpc => scenario::run(&sc),
            _ => scenario::run_pid_baseline(&sc),
        }
        .map_err(|e| {
            format!(
                "{} {:?} {:?} seed {}: {e}",
                vehicles[self.vehicle].preset.name(),
                self.controller,
                self.case,
                self.seed
            )
        })
    }
}

/// The cases of an evaluation, before any is flown.
#[derive(Debug, Clone)]
pub struct Plan {
    vehicles: Vec<Vehicle>,
    seeds: Vec<u64>,
    pid_grid: Vec<PidSetting>,
    quick: bool,
}

impl Plan {
    /// The plan of `options`.
    pub fn new(options: &FairOptions) -> Plan {
        let seeds = (0..options.seeds.max(1))
            .map(|k| options.first_seed.wrapping_add(k))
            .collect();
        let (looks, pos, vel, speed_bws): (&[f64], &[f64], &[f64], &[f64]) = if options.quick {
            (&[0.5, 1.0], &[1.0], &[2.0], &[5.0])
        } else {
            // The simulator's ALT_HOLD gains (POS_P 1, VEL_P 5) are UVIC-I's; the BlueROV2
            // limit-cycles with them and needs a lower VEL_P.
            (
                &[0.0, 0.5, 1.0, 1.5, 2.0],
                &[1.0, 2.0, 4.0],
                &[0.5, 1.0, 2.0, 5.0, 10.0],
                &[12.0, 25.0, 50.0, 100.0],
            )
        };
        let mut pid_grid = Vec::new();
        for &lookahead_s in looks {
            for &pos_p in pos {
                for &vel_p in vel {
                    for &speed_bw in speed_bws {
                        pid_grid.push(PidSetting {
                            lookahead_s,
                            pos_p,
                            vel_p,
                            speed_bw,
                        });
                    }
                }
            }
        }
        Plan {
            vehicles: Vehicle::all(),
            seeds,
            pid_grid,
            quick: options.quick,
        }
    }

    /// Cases of the PID search: every grid point on the sinusoid and triangle, nominal plant.
    fn search_jobs(&self) -> Vec<Job> {
        let mut jobs = Vec::new();
        for vehicle in 0..self.vehicles.len() {
            for &p in &self.pid_grid {
                for case in [Case::Sinusoid, Case::Triangle] {
                    for &seed in self.search_seeds() {
                        jobs.push(Job {
                            vehicle,
                            controller: Controller::Pid(p),
                            case,
                            mismatch: Mismatch::NOMINAL,
                            seed,
                        });
                    }
                }
            }
        }
        jobs
    }

    fn search_seeds(&self) -> &[u64] {
        &self.seeds[..self.seeds.len().min(SEARCH_SEEDS)]
    }

    /// Cases of the evaluation, with the PID each vehicle's search chose.
    fn eval_jobs(&self, best_pid: &[PidSetting]) -> Vec<Job> {
        let mut jobs = Vec::new();
        for (vehicle, &best) in best_pid.iter().enumerate() {
            for controller in [
                Controller::Mpc,
                Controller::ArdusubPid,
                Controller::Pid(best),
            ] {
                let mut push = |case, mismatch| {
                    for &seed in &self.seeds {
                        jobs.push(Job {
                            vehicle,
                            controller,
                            case,
                            mismatch,
                            seed,
                        });
                    }
                };
                for case in [Case::Sinusoid, Case::Triangle, Case::Step, Case::Buoyancy] {
                    push(case, Mismatch::NOMINAL);
                }
                for m in Mismatch::SET {
                    push(Case::Sinusoid, m);
                    push(Case::Triangle, m);
                }
            }
        }
        jobs
    }

    /// Cases the PID search and the evaluation fly in total.
    pub fn cases(&self) -> usize {
        let per_controller = self.seeds.len() * (4 + 2 * Mismatch::SET.len());
        let search = self.vehicles.len() * self.pid_grid.len() * 2 * self.search_seeds().len();
        search + self.vehicles.len() * 3 * per_controller
    }
}

/// What the report needs of one flown case. The whole run is kept only where a figure draws it:
/// keeping all of them (thousands of runs of tens of thousands of steps) took gigabytes.
struct Flown {
    mae: f64,
    err_std: f64,
    /// Step case: [`step_timing`] averaged over the profile's steps.
    step_timing: Option<[f64; 5]>,
    buoyancy_peak: f64,
    sim_seconds: f64,
    /// The run itself, for the figures (first seed, nominal plant, step and buoyancy cases).
    run: Option<ScenarioRun>,
}

impl Flown {
    fn of(job: &Job, run: ScenarioRun, first_seed: u64) -> Flown {
        let step_timing = (job.case == Case::Step).then(|| {
            let per: Vec<[f64; 5]> = STEPS.iter().map(|&s| step_timing(&run, s)).collect();
            std::array::from_fn(|k| per.iter().map(|p| p[k]).sum::<f64>() / per.len() as f64)
        });
        let drawn = job.seed == first_seed
            && job.mismatch == Mismatch::NOMINAL
            && matches!(job.case, Case::Step | Case::Buoyancy);
        Flown {
            mae: mae(&run),
            err_std: err_std(&run),
            step_timing,
            buoyancy_peak: buoyancy_peak(&run),
            sim_seconds: run.sim_seconds,
            run: drawn.then_some(run),
        }
    }
}

/// Flies `jobs` on `workers` threads and reduces each run as soon as it lands; results in job
/// order.
fn fly_all(
    jobs: &[Job],
    plan: &Plan,
    workers: usize,
    bar: &ProgressBar,
) -> Result<Vec<Flown>, Exit> {
    let first_seed = plan.seeds[0];
    crate::tools::parallel_map(jobs, workers, bar, |job| {
        job.fly(&plan.vehicles)
            .map(|run| Flown::of(job, run, first_seed))
    })
    .into_iter()
    .map(|r| match r {
        Some(Ok(run)) => Ok(run),
        Some(Err(e)) => Err(failed(format!("experiment fair: {e}"))),
        None => Err(failed("experiment fair: a case did not run")),
    })
    .collect()
}

/// Mean and spread over seeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct Stat {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (n - 1; 0 for one value).
    pub sd: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
    /// Values (finite ones counted).
    pub n: usize,
}

impl Stat {
    /// Of the finite `values` (NaN everywhere when there is none).
    pub fn of(values: &[f64]) -> Stat {
        let v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        let n = v.len();
        if n == 0 {
            return Stat {
                mean: f64::NAN,
                sd: f64::NAN,
                min: f64::NAN,
                max: f64::NAN,
                n,
            };
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        let sd = if n > 1 {
            (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        Stat {
            mean,
            sd,
            min: v.iter().copied().fold(f64::INFINITY, f64::min),
            max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            n,
        }
    }
}

/// Step timing of one controller (the two steps between holds, each seed their mean).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct StepReport {
    /// Settling to 5 % from the step's time [s] (a step that does not settle counts as the
    /// judging window, 85 s).
    pub settle_from_step_s: Stat,
    /// Settling to 5 % from the start of motion (1 % of the step moved) [s].
    pub settle_from_motion_s: Stat,
    /// How long before the step motion starts [s] (preview anticipates; negative = after).
    pub motion_lead_s: Stat,
    /// Depth moved towards the new depth by the step's time [m].
    pub moved_before_step_m: Stat,
    /// Overshoot [% of the step].
    pub overshoot_percent: Stat,
}

/// One plant of the mismatch set.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct MismatchReport {
    /// The factors.
    pub plant: Mismatch,
    /// Label, e.g. "m +30% f -30% lag +50% db +0%".
    pub label: String,
    /// Sinusoid MAE [m].
    pub sinusoid_mae_m: Stat,
    /// Triangle MAE [m].
    pub triangle_mae_m: Stat,
}

/// The worst plant of the mismatch set.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct Worst {
    /// Its label.
    pub label: String,
    /// Profile.
    pub profile: Case,
    /// MAE [m] over seeds.
    pub mae_m: Stat,
}

/// One controller on one vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct ControllerReport {
    /// `depthpilot`, `ardusub-pid` or `pid-lookahead`.
    pub controller: &'static str,
    /// What it is.
    pub description: String,
    /// Sinusoid MAE and std of error [m].
    pub sinusoid_mae_m: Stat,
    /// Sinusoid std of error [m].
    pub sinusoid_std_m: Stat,
    /// Triangle MAE [m].
    pub triangle_mae_m: Stat,
    /// Triangle std of error [m].
    pub triangle_std_m: Stat,
    /// Step timing.
    pub step: StepReport,
    /// Peak |error| after the +10 N buoyancy step [m].
    pub buoyancy_peak_m: Stat,
    /// The mismatch set (nominal not included).
    pub mismatch: Vec<MismatchReport>,
    /// Its worst plant and profile by mean MAE (nominal included).
    pub mismatch_worst: Worst,
}

/// The PID search of one vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct PidSearch {
    /// Grid points flown.
    pub grid_points: usize,
    /// Seeds each grid point was flown on (the evaluation's first ones).
    pub seeds: usize,
    /// The best one.
    pub best: PidSetting,
    /// Its mean of sinusoid and triangle MAE [m].
    pub best_mae_m: f64,
    /// Rate of its depth targets (the daemon's control rate) [Hz].
    pub target_rate_hz: f64,
}

/// One vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct VehicleReport {
    /// `uvic` or `bluerov2`.
    pub vehicle: &'static str,
    /// Daemon parameters on top of the defaults.
    pub settings: Vec<(&'static str, f64)>,
    /// The PID search.
    pub pid_search: PidSearch,
    /// depthpilot, ArduSub PID, best PID with look-ahead.
    pub controllers: Vec<ControllerReport>,
}

/// A target of the issue, measured.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct Target {
    /// What.
    pub name: String,
    /// The bound.
    pub target: String,
    /// Measured (mean over seeds).
    pub measured: f64,
    /// Met.
    pub met: bool,
}

/// The report of `experiment fair`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct FairReport {
    /// "fair".
    pub experiment: &'static str,
    /// Seeds flown.
    pub seeds: Vec<u64>,
    /// What the spread is.
    pub spread: &'static str,
    /// Small PID grid.
    pub quick: bool,
    /// Worker threads.
    pub workers: usize,
    /// Cases flown.
    pub cases: usize,
    /// Simulated seconds.
    pub sim_s: f64,
    /// Wall seconds.
    pub wall_s: f64,
    /// Vehicles.
    pub vehicles: Vec<VehicleReport>,
    /// The targets (UVIC-I, daemon defaults).
    pub targets: Vec<Target>,
    /// SVG figures written.
    pub figures: Vec<String>,
}

fn mae(run: &ScenarioRun) -> f64 {
    run.error_stats(0.0, run.duration)
        .map_or(f64::NAN, |s| s.mae)
}

fn err_std(run: &ScenarioRun) -> f64 {
    run.error_stats(0.0, run.duration)
        .map_or(f64::NAN, |s| s.std)
}

/// Timing of one step of `run`: (settle from step, settle from motion, lead, moved, overshoot).
fn step_timing(run: &ScenarioRun, (t_step, from, to): (f64, f64, f64)) -> [f64; 5] {
    let size = to - from;
    let r = run.step_response(&Step {
        at: t_step,
        until: t_step + STEP_WINDOW_S,
        from,
        to,
        band: BAND,
    });
    let settle = r.settling_time.unwrap_or(STEP_WINDOW_S);
    let t = run.times();
    let moved = |z: f64| (z - from) * size.signum();
    // Motion starts after the last sample near the old depth before the vehicle is half way, so
    // hold noise long before the step is not taken for anticipation.
    let window: Vec<(f64, f64)> = t
        .iter()
        .zip(&run.tracked)
        .filter(|(ti, _)| **ti >= t_step - LOOKBACK_S && **ti <= t_step + STEP_WINDOW_S)
        .map(|(ti, z)| (*ti, moved(*z)))
        .collect();
    let half = window
        .iter()
        .position(|(_, m)| *m > 0.5 * size.abs())
        .unwrap_or(window.len());
    let motion = window[..half]
        .iter()
        .rposition(|(_, m)| *m <= MOTION_FRACTION * size.abs())
        .and_then(|i| window.get(i + 1))
        .map_or(t_step, |(ti, _)| *ti);
    let at_step = t
        .iter()
        .zip(&run.tracked)
        .rfind(|(ti, _)| **ti <= t_step)
        .map_or(0.0, |(_, z)| moved(*z));
    [
        settle,
        t_step + settle - motion,
        t_step - motion,
        at_step,
        r.overshoot_percent,
    ]
}

/// Peak |error| after the buoyancy step.
fn buoyancy_peak(run: &ScenarioRun) -> f64 {
    run.times()
        .iter()
        .zip(run.errors())
        .filter(|(t, _)| **t >= BUOY_AT_S)
        .map(|(_, e)| e.abs())
        .fold(f64::NAN, f64::max)
}

fn controller_name(c: Controller) -> &'static str {
    match c {
        Controller::Mpc => "depthpilot",
        Controller::ArdusubPid => "ardusub-pid",
        Controller::Pid(_) => "pid-lookahead",
    }
}

fn describe(c: Controller, vehicle: &Vehicle) -> String {
    match c {
        Controller::Mpc if vehicle.settings.is_empty() => "daemon defaults".to_string(),
        Controller::Mpc => "daemon defaults + the BlueROV2 settings".to_string(),
        Controller::ArdusubPid => {
            "simulator ALT_HOLD PID, default gains, z_d(t) at 6 Hz".to_string()
        }
        Controller::Pid(p) => format!(
            "ALT_HOLD PID, z_d(t + {} s) at {:.0} Hz, POS_P {}, VEL_P {}, speed from depth at {} \
             rad/s (best of grid)",
            p.lookahead_s,
            1.0 / vehicle.control_period(),
            p.pos_p,
            p.vel_p,
            p.speed_bw
        ),
    }
}

/// Flown cases of one (vehicle, controller, case, plant), in seed order.
fn select<'a>(
    done: &'a [(Job, Flown)],
    vehicle: usize,
    controller: Controller,
    case: Case,
    mismatch: Mismatch,
) -> impl Iterator<Item = &'a Flown> + 'a {
    done.iter()
        .filter(move |(j, _)| {
            j.vehicle == vehicle
                && j.controller == controller
                && j.case == case
                && j.mismatch == mismatch
        })
        .map(|(_, r)| r)
}

fn stat_of(runs: impl Iterator<Item = f64>) -> Stat {
    Stat::of(&runs.collect::<Vec<_>>())
}

fn controller_report(
    done: &[(Job, Flown)],
    vehicles: &[Vehicle],
    vehicle: usize,
    controller: Controller,
) -> ControllerReport {
    let nominal = |case| select(done, vehicle, controller, case, Mismatch::NOMINAL);
    let timing: Vec<[f64; 5]> = nominal(Case::Step).filter_map(|r| r.step_timing).collect();
    let col = |k: usize| Stat::of(&timing.iter().map(|p| p[k]).collect::<Vec<_>>());
    let mismatch: Vec<MismatchReport> = Mismatch::SET
        .iter()
        .map(|&m| MismatchReport {
            plant: m,
            label: m.label(),
            sinusoid_mae_m: stat_of(
                select(done, vehicle, controller, Case::Sinusoid, m).map(|r| r.mae),
            ),
            triangle_mae_m: stat_of(
                select(done, vehicle, controller, Case::Triangle, m).map(|r| r.mae),
            ),
        })
        .collect();
    let sinusoid_mae_m = stat_of(nominal(Case::Sinusoid).map(|r| r.mae));
    let triangle_mae_m = stat_of(nominal(Case::Triangle).map(|r| r.mae));
    let mut worst = Worst {
        label: "nominal".to_string(),
        profile: Case::Sinusoid,
        mae_m: sinusoid_mae_m,
    };
    let mut consider = |label: &str, profile, s: Stat| {
        if s.mean > worst.mae_m.mean || worst.mae_m.mean.is_nan() {
            worst = Worst {
                label: label.to_string(),
                profile,
                mae_m: s,
            };
        }
    };
    consider("nominal", Case::Triangle, triangle_mae_m);
    for m in &mismatch {
        consider(&m.label, Case::Sinusoid, m.sinusoid_mae_m);
        consider(&m.label, Case::Triangle, m.triangle_mae_m);
    }
    ControllerReport {
        controller: controller_name(controller),
        description: describe(controller, &vehicles[vehicle]),
        sinusoid_mae_m,
        sinusoid_std_m: stat_of(nominal(Case::Sinusoid).map(|r| r.err_std)),
        triangle_mae_m,
        triangle_std_m: stat_of(nominal(Case::Triangle).map(|r| r.err_std)),
        step: StepReport {
            settle_from_step_s: col(0),
            settle_from_motion_s: col(1),
            motion_lead_s: col(2),
            moved_before_step_m: col(3),
            overshoot_percent: col(4),
        },
        buoyancy_peak_m: stat_of(nominal(Case::Buoyancy).map(|r| r.buoyancy_peak)),
        mismatch,
        mismatch_worst: worst,
    }
}

/// Best grid point per vehicle: lowest mean of sinusoid and triangle MAE over the seeds.
fn choose_pid(plan: &Plan, done: &[(Job, Flown)]) -> Vec<(PidSetting, f64)> {
    (0..plan.vehicles.len())
        .map(|v| {
            plan.pid_grid
                .iter()
                .map(|&p| {
                    let score = [Case::Sinusoid, Case::Triangle]
                        .iter()
                        .map(|&c| {
                            stat_of(
                                select(done, v, Controller::Pid(p), c, Mismatch::NOMINAL)
                                    .map(|r| r.mae),
                            )
                            .mean
                        })
                        .sum::<f64>()
                        / 2.0;
                    (p, score)
                })
                .filter(|(_, s)| s.is_finite())
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap_or((plan.pid_grid[0], f64::NAN))
        })
        .collect()
}

fn targets(uvic: &VehicleReport) -> Vec<Target> {
    let [mpc, _, pid] = [0, 1, 2].map(|i| &uvic.controllers[i]);
    let mm = 1e3;
    let t = |name: &str, target: &str, measured: f64, met: bool| Target {
        name: name.to_string(),
        target: target.to_string(),
        measured,
        met,
    };
    vec![
        t(
            "UVIC-I sinusoid MAE [mm]",
            "<= 2.5",
            mpc.sinusoid_mae_m.mean * mm,
            mpc.sinusoid_mae_m.mean * mm <= 2.5,
        ),
        t(
            "UVIC-I triangle MAE [mm]",
            "<= 2.5",
            mpc.triangle_mae_m.mean * mm,
            mpc.triangle_mae_m.mean * mm <= 2.5,
        ),
        t(
            "UVIC-I sinusoid MAE minus best PID's [mm]",
            "<= 0",
            (mpc.sinusoid_mae_m.mean - pid.sinusoid_mae_m.mean) * mm,
            mpc.sinusoid_mae_m.mean <= pid.sinusoid_mae_m.mean,
        ),
        t(
            "UVIC-I triangle MAE minus best PID's [mm]",
            "<= 0",
            (mpc.triangle_mae_m.mean - pid.triangle_mae_m.mean) * mm,
            mpc.triangle_mae_m.mean <= pid.triangle_mae_m.mean,
        ),
        t(
            "UVIC-I mismatch worst MAE [mm]",
            "<= 5",
            mpc.mismatch_worst.mae_m.mean * mm,
            mpc.mismatch_worst.mae_m.mean * mm <= 5.0,
        ),
        t(
            "UVIC-I +10 N buoyancy peak [mm]",
            "<= 25",
            mpc.buoyancy_peak_m.mean * mm,
            mpc.buoyancy_peak_m.mean * mm <= 25.0,
        ),
    ]
}

/// Reduces the flown cases to the report.
fn report(
    plan: &Plan,
    done: &[(Job, Flown)],
    chosen: &[(PidSetting, f64)],
    workers: usize,
) -> FairReport {
    let vehicles: Vec<VehicleReport> = plan
        .vehicles
        .iter()
        .enumerate()
        .map(|(v, vehicle)| {
            let (best, best_mae_m) = chosen[v];
            VehicleReport {
                vehicle: vehicle.preset.name(),
                settings: vehicle.settings.clone(),
                pid_search: PidSearch {
                    grid_points: plan.pid_grid.len(),
                    seeds: plan.search_seeds().len(),
                    best,
                    best_mae_m,
                    target_rate_hz: 1.0 / vehicle.control_period(),
                },
                controllers: [
                    Controller::Mpc,
                    Controller::ArdusubPid,
                    Controller::Pid(best),
                ]
                .map(|c| controller_report(done, &plan.vehicles, v, c))
                .to_vec(),
            }
        })
        .collect();
    let targets = targets(&vehicles[0]);
    FairReport {
        experiment: "fair",
        seeds: plan.seeds.clone(),
        spread: "sample standard deviation over seeds (n - 1)",
        quick: plan.quick,
        workers,
        cases: done.len(),
        sim_s: done.iter().map(|(_, r)| r.sim_seconds).sum(),
        wall_s: 0.0,
        vehicles,
        targets,
        figures: Vec::new(),
    }
}

/// The step and buoyancy figures of the first seed: z_d, z_ref and depth with the 5 % band,
/// alpha and N of the MPC, and u.
fn write_figures(
    plan: &Plan,
    done: &[(Job, Flown)],
    chosen: &[(PidSetting, f64)],
    out: &Path,
) -> Result<Vec<String>, Exit> {
    std::fs::create_dir_all(out)
        .map_err(|e| failed(format!("experiment fair: {}: {e}", out.display())))?;
    let mut written = Vec::new();
    for (v, vehicle) in plan.vehicles.iter().enumerate() {
        for case in [Case::Step, Case::Buoyancy] {
            let first = |c| {
                select(done, v, c, case, Mismatch::NOMINAL)
                    .next()
                    .and_then(|r| r.run.as_ref())
            };
            let (Some(mpc), Some(pid)) =
                (first(Controller::Mpc), first(Controller::Pid(chosen[v].0)))
            else {
                continue;
            };
            let t = mpc.times();
            let field = |r: &ScenarioRun,
                         f: fn(&crate::daemon::step_record::StepRecord) -> f64|
             -> Vec<f64> { r.steps.iter().map(f).collect() };
            let band = |sign: f64| -> Vec<f64> {
                t.iter()
                    .zip(mpc.desired())
                    .map(|(_, zd)| zd + sign * BAND)
                    .collect()
            };
            let depth = Panel::new("Depth", "depth [m]")
                .inverted()
                .with(Series::new("z_d", &t, &mpc.desired()).dashed())
                .with(Series::new("z_d +5 %", &t, &band(1.0)).dashed())
                .with(Series::new("z_d -5 %", &t, &band(-1.0)).dashed())
                .with(Series::new("z_ref (MPC)", &t, &field(mpc, |s| s.z_ref)))
                .with(Series::new("depthpilot", &t, &mpc.tracked))
                .with(Series::new("PID + look-ahead", &pid.times(), &pid.tracked));
            let alpha = Panel::new("MPC weight", "alpha").with(Series::new(
                "alpha",
                &t,
                &field(mpc, |s| s.alpha),
            ));
            let n = Panel::new("MPC look-ahead", "N [steps]").with(Series::new(
                "N",
                &t,
                &field(mpc, |s| s.n as f64),
            ));
            let u = Panel::new("Net vertical thrust", "u [N, + down]")
                .with(Series::new("depthpilot", &t, &field(mpc, |s| s.u)))
                .with(Series::new(
                    "PID + look-ahead",
                    &pid.times(),
                    &field(pid, |s| s.u),
                ));
            let name = format!(
                "fair_{}_{}.svg",
                vehicle.preset.name(),
                if case == Case::Step {
                    "step"
                } else {
                    "buoyancy"
                }
            );
            let path = out.join(&name);
            let title = format!(
                "{} {}, seed {}",
                vehicle.preset.name(),
                if case == Case::Step {
                    "paper step"
                } else {
                    "+10 N buoyancy step at 20 s"
                },
                plan.seeds[0]
            );
            time_series_svg(&path, &title, &[depth, alpha, n, u])
                .map_err(|e| failed(format!("experiment fair: {e}")))?;
            written.push(path.display().to_string());
        }
    }
    Ok(written)
}

/// Plans, flies and reduces; the figures go to `options.out`.
pub fn evaluate(options: &FairOptions, bar: &ProgressBar) -> Result<FairReport, Exit> {
    let started = Instant::now();
    let plan = Plan::new(options);
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get());
    bar.set_length(plan.cases() as u64);
    let search = plan.search_jobs();
    let runs = fly_all(&search, &plan, workers, bar)?;
    let searched: Vec<(Job, Flown)> = search.into_iter().zip(runs).collect();
    let chosen = choose_pid(&plan, &searched);
    let eval = plan.eval_jobs(&chosen.iter().map(|c| c.0).collect::<Vec<_>>());
    let runs = fly_all(&eval, &plan, workers, bar)?;
    let done: Vec<(Job, Flown)> = eval.into_iter().zip(runs).collect();
    let mut report = report(&plan, &done, &chosen, workers);
    report.cases += searched.len();
    report.sim_s += searched.iter().map(|(_, r)| r.sim_seconds).sum::<f64>();
    report.figures = write_figures(&plan, &done, &chosen, &options.out)?;
    report.wall_s = started.elapsed().as_secs_f64();
    Ok(report)
}

fn mm(s: &Stat) -> String {
    format!("{:.2} ± {:.2}", s.mean * 1e3, s.sd * 1e3)
}

fn sec(s: &Stat) -> String {
    format!("{:.2} ± {:.2}", s.mean, s.sd)
}

/// The report as tables.
pub fn render_text(r: &FairReport) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "experiment fair: {} seeds ({}..{}), mean ± {}{}",
        r.seeds.len(),
        r.seeds.first().copied().unwrap_or(0),
        r.seeds.last().copied().unwrap_or(0),
        r.spread,
        if r.quick { ", quick PID grid" } else { "" }
    );
    for v in &r.vehicles {
        let b = &v.pid_search.best;
        let _ =
            writeln!(
            out,
            "\n{}: best PID of {} grid points (on {} seeds): look-ahead {} s, POS_P {}, VEL_P {}, speed from \
             depth at {} rad/s, at {:.0} Hz",
            v.vehicle, v.pid_search.grid_points, v.pid_search.seeds, b.lookahead_s, b.pos_p, b.vel_p, b.speed_bw,
            v.pid_search.target_rate_hz
        );
        let _ = writeln!(
            out,
            "{:<14} {:>16} {:>16} {:>16} {:>16} {:>16}",
            "controller",
            "sine MAE mm",
            "tri MAE mm",
            "mismatch worst",
            "buoy peak mm",
            "step settle s"
        );
        for c in &v.controllers {
            let _ = writeln!(
                out,
                "{:<14} {:>16} {:>16} {:>16} {:>16} {:>16}",
                c.controller,
                mm(&c.sinusoid_mae_m),
                mm(&c.triangle_mae_m),
                mm(&c.mismatch_worst.mae_m),
                mm(&c.buoyancy_peak_m),
                sec(&c.step.settle_from_step_s)
            );
        }
        let _ = writeln!(
            out,
            "{:<14} {:>16} {:>16} {:>16} {:>16}",
            "step", "from motion s", "lead s", "moved before mm", "overshoot %"
        );
        for c in &v.controllers {
            let s = &c.step;
            let _ = writeln!(
                out,
                "{:<14} {:>16} {:>16} {:>16} {:>16}",
                c.controller,
                sec(&s.settle_from_motion_s),
                sec(&s.motion_lead_s),
                mm(&s.moved_before_step_m),
                sec(&s.overshoot_percent)
            );
        }
        for c in &v.controllers {
            let _ = writeln!(
                out,
                "{} worst plant: {} on the {:?} ({} mm)",
                c.controller,
                c.mismatch_worst.label,
                c.mismatch_worst.profile,
                mm(&c.mismatch_worst.mae_m)
            );
        }
    }
    let _ = writeln!(out, "\ntargets (UVIC-I, daemon defaults):");
    for t in &r.targets {
        let _ = writeln!(
            out,
            "  {:<44} {:>8} measured {:>8.2}  {}",
            t.name,
            t.target,
            t.measured,
            if t.met { "met" } else { "NOT met" }
        );
    }
    let _ = writeln!(
        out,
        "\n{} cases, {:.0} simulated s, {:.1} s wall on {} workers; figures: {}",
        r.cases,
        r.sim_s,
        r.wall_s,
        r.workers,
        r.figures.join(", ")
    );
    out
}

/// Runs `depthpilot experiment fair`.
pub fn run(options: &FairOptions) -> Result<(), Exit> {
    let bar = if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr())
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("fair [{bar:40}] {pos}/{len} cases {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let report = evaluate(options, &bar)?;
    bar.finish_and_clear();
    if options.json {
        let text =
            serde_json::to_string(&report).map_err(|e| failed(format!("experiment fair: {e}")))?;
        println!("{text}");
    } else {
        print!("{}", render_text(&report));
    }
    Ok(())
}

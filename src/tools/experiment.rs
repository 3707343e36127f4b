//! `depthpilot experiment paper [--out DIR] [--json] [--seed N]`: the paper's Tables 1-4 in the
//! bundled simulator, and beyond them, every case flown through the real control path
//! ([`crate::analysis::scenario`]: daemon core + simulator in lockstep, real MAVLink frames).
//!
//! Phases: (1) every case that needs no calibration, in parallel on the available cores;
//! (2) N from the N = 0 sinusoid run (paper section 4.2, [`estimate_lag`]) and the cases that
//! use it. Then tables (with the paper's numbers and the change in percent), CSVs and SVG
//! figures shaped like the paper's Figures 8-11 in `--out` (default `out/experiment`), or one
//! JSON object with `--json`: [`PaperReport`], whose schema is generated into
//! `docs/experiment-paper.schema.json`.
//!
//! Metrics are [`crate::analysis::metrics`] on the true depth in the depth source's frame
//! ([`ScenarioRun::tracked`]), sampled at every control step from profile start.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use schemars::JsonSchema;
use serde::Serialize;

use crate::analysis::figures::{tracking_svg, FigureError, TrackingRun};
use crate::analysis::metrics::{self, change_percent};
use crate::analysis::scenario::{self, Profile, Scenario, ScenarioRun};
use crate::control::reference::{estimate_lag, LagEstimate, LagOptions, Sinusoid};
use crate::shell::cli::Exit;
use crate::tools::ardusub;

/// `depthpilot experiment` arguments.
#[derive(Debug, Clone, Args)]
pub struct ExperimentArgs {
    /// Experiment to run: `paper` (the paper's Tables 1-4 and beyond), `fair` (the daemon's
    /// defaults against fair PID baselines, both vehicles, many seeds) or `ardusub` (ALT_HOLD
    /// and depthpilot on ArduSub SITL).
    #[arg(value_name = "NAME")]
    pub name: String,
    /// Directory for CSVs and SVG figures.
    #[arg(long, value_name = "DIR", default_value = "out/experiment")]
    pub out: PathBuf,
    /// Print one JSON object instead of tables.
    #[arg(long)]
    pub json: bool,
    /// Seed of the simulator (noise, disturbance) for the main runs (fair: the first seed).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// fair: number of seeds [default: 10].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=1000))]
    pub seeds: Option<u64>,
    /// fair: a small PID grid, for tests and a first look.
    #[arg(long)]
    pub quick: bool,
    /// ardusub: ArduSub SITL's run.sh [default: $DEPTHPILOT_ARDUSUB].
    #[arg(long, value_name = "PATH")]
    pub sitl: Option<PathBuf>,
    /// ardusub: SITL speed-up [default: 5; 4..10 is reliable on 2 cores].
    #[arg(long, value_name = "X")]
    pub speedup: Option<f64>,
    /// ardusub: profiles to fly (step, sinusoid, triangle) [default: all].
    #[arg(long, value_name = "LIST", value_delimiter = ',', num_args = 1..)]
    pub profiles: Vec<String>,
    /// ardusub: controllers to fly (althold, depthpilot) [default: both].
    #[arg(long, value_name = "LIST", value_delimiter = ',', num_args = 1..)]
    pub controllers: Vec<String>,
    /// ardusub: a parameter override for depthpilot (repeatable).
    #[arg(long = "param", value_name = "NAME=VALUE")]
    pub params: Vec<String>,
    /// ardusub: a config file for depthpilot, as for `depthpilot run --config` (e.g. the one
    /// `depthpilot autotune --write` wrote); --param overrides it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// ardusub: length of every profile in s, for quick runs [default: step 60, others 400].
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// ardusub: how depthpilot flies the profile: guided (streamed setpoints) or auto (the
    /// profile uploaded as a mission, previewed by the MPC) [default: guided].
    #[arg(long, value_name = "MODE")]
    pub depthpilot_mode: Option<String>,
}

/// Experiments `depthpilot experiment` knows.
pub const EXPERIMENTS: [&str; 3] = ["paper", "fair", "ardusub"];

/// Extra seeds Table 1 is averaged over (settling times of single runs scatter with the noise).
pub const TABLE1_SEEDS: u64 = 5;
/// Buoyancy step of the disturbed cases: +10 N (down) at 150 s after profile start.
pub const BUOYANCY_STEP_N: f64 = 10.0;
/// When the buoyancy step happens [s after profile start].
pub const BUOYANCY_STEP_AT: f64 = 150.0;
/// The paper's look-ahead.
pub const PAPER_N: usize = 30;
/// Settling band (5 % of the 1 m step).
pub const BAND: f64 = 0.05;
/// Each step is judged over this many seconds after it: the 100 s hold minus the 13.3 s a full
/// preview (p Tc) sees ahead, so a controller that anticipates the next step is not counted as
/// leaving the band of this one.
pub const STEP_WINDOW_S: f64 = 85.0;

/// The paper's numbers (Yao et al. 2018, Tables 1-4).
mod paper {
    /// Table 1 per step (0->1, 1->2, 2->1): fixed, scheduled [s].
    pub const T1_FIXED: [f64; 3] = [27.00, 27.00, 26.50];
    pub const T1_SCHED: [f64; 3] = [24.50, 26.17, 24.00];
    /// (MAE, std) [m].
    pub const T2_SIN_FIXED: (f64, f64) = (0.04174, 0.04736);
    pub const T2_SIN_SCHED: (f64, f64) = (0.04067, 0.04677);
    pub const T2_TRI_FIXED: (f64, f64) = (0.04123, 0.04933);
    pub const T2_TRI_SCHED: (f64, f64) = (0.04154, 0.04934);
    pub const T3_N0: (f64, f64) = (0.05000, 0.05196);
    pub const T3_N30: (f64, f64) = (0.04260, 0.04305);
    pub const T4_N0: (f64, f64) = (0.04733, 0.05346);
    pub const T4_N30: (f64, f64) = (0.03928, 0.04373);
}

/// The three 1 m steps of the step profile: (t_step, from, to, label).
const STEPS: [(f64, f64, f64, &str); 3] = [
    (0.0, 0.0, 1.0, "0->1 m"),
    (100.0, 1.0, 2.0, "1->2 m"),
    (200.0, 2.0, 1.0, "2->1 m"),
];

/// Controller variants. `n` is filled in for the calibrated ones in phase 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Mode {
    /// Paper, fixed alpha = 1, N = 0.
    FixedN0,
    /// Paper, scheduled alpha, N = 0.
    SchedN0,
    /// Paper, scheduled, N = 30.
    SchedN30,
    /// Paper, scheduled, N calibrated.
    SchedNcal,
    /// Full preview (REF_PREVIEW 1), N = 0, differencing.
    Preview,
    /// Online N adaptation from N = 30, differencing.
    OnlineN,
    /// Calibrated look-ahead with the Kalman estimator.
    NcalKalman,
    /// Full preview with the Kalman estimator.
    PreviewKalman,
    /// Online N from 30 with the Kalman estimator.
    OnlineNKalman,
    /// The daemon's defaults (scheduled, preview, Kalman, depth envelope on).
    Defaults,
    /// Step only: fixed alpha with Kalman.
    FixedKalman,
    /// Step only: scheduled alpha with Kalman.
    SchedKalman,
    /// The daemon defaults with the vehicle's full thrust (JS_GAIN 1, MPC_U_MAX 72 N), as the
    /// PID has.
    FullThrust,
    /// The simulator's PID depth hold (ALT_HOLD), no daemon.
    Pid,
}

impl Mode {
    fn key(self) -> &'static str {
        match self {
            Mode::FixedN0 => "fixed-n0",
            Mode::SchedN0 => "sched-n0",
            Mode::SchedN30 => "sched-n30",
            Mode::SchedNcal => "sched-ncal",
            Mode::Preview => "preview",
            Mode::OnlineN => "online-n",
            Mode::NcalKalman => "ncal-kalman",
            Mode::PreviewKalman => "preview-kalman",
            Mode::OnlineNKalman => "online-n-kalman",
            Mode::Defaults => "defaults",
            Mode::FixedKalman => "fixed-kalman",
            Mode::SchedKalman => "sched-kalman",
            Mode::FullThrust => "full-thrust",
            Mode::Pid => "pid",
        }
    }

    fn describe(self) -> &'static str {
        match self {
            Mode::FixedN0 => "paper MPC, fixed alpha=1, N=0",
            Mode::SchedN0 => "paper MPC, scheduled alpha, N=0",
            Mode::SchedN30 => "paper MPC, scheduled, N=30 (paper)",
            Mode::SchedNcal => "paper MPC, scheduled, N calibrated",
            Mode::Preview => "full preview, differencing",
            Mode::OnlineN => "online N (from 30), differencing",
            Mode::NcalKalman => "N calibrated + Kalman",
            Mode::PreviewKalman => "full preview + Kalman",
            Mode::OnlineNKalman => "online N (from 30) + Kalman",
            Mode::Defaults => "daemon defaults (preview, Kalman, envelope)",
            Mode::FixedKalman => "fixed alpha=1 + Kalman",
            Mode::SchedKalman => "scheduled alpha + Kalman",
            Mode::FullThrust => "defaults + full thrust (JS_GAIN 1, U_MAX 72)",
            Mode::Pid => "simulator PID depth hold (ALT_HOLD)",
        }
    }

    fn needs_calibration(self) -> bool {
        matches!(self, Mode::SchedNcal | Mode::NcalKalman)
    }

    fn scenario(self, profile: Profile, ncal: usize) -> Scenario {
        let p = |scheduled, n| Scenario::paper(profile.clone(), scheduled, n);
        match self {
            Mode::FixedN0 => p(false, 0),
            Mode::SchedN0 => p(true, 0),
            Mode::SchedN30 => p(true, PAPER_N),
            Mode::SchedNcal => p(true, ncal),
            Mode::Preview => p(true, 0).param("REF_PREVIEW", 1.0),
            Mode::OnlineN => p(true, PAPER_N).param("REF_N_ADAPT", 1.0),
            Mode::NcalKalman => p(true, ncal).param("EST_MODE", 1.0),
            Mode::PreviewKalman => p(true, 0).param("REF_PREVIEW", 1.0).param("EST_MODE", 1.0),
            Mode::OnlineNKalman => p(true, PAPER_N)
                .param("REF_N_ADAPT", 1.0)
                .param("EST_MODE", 1.0),
            Mode::Defaults | Mode::Pid => Scenario::new(profile),
            Mode::FixedKalman => p(false, 0).param("EST_MODE", 1.0),
            Mode::SchedKalman => p(true, 0).param("EST_MODE", 1.0),
            Mode::FullThrust => Scenario::new(profile)
                .sim_param("JS_GAIN", 1.0)
                .param("MPC_U_MAX", 72.0),
        }
    }
}

/// Tracking modes flown on the sinusoid and the triangle.
const TRACKING_MODES: [Mode; 12] = [
    Mode::FixedN0,
    Mode::SchedN0,
    Mode::SchedN30,
    Mode::SchedNcal,
    Mode::Preview,
    Mode::OnlineN,
    Mode::NcalKalman,
    Mode::PreviewKalman,
    Mode::OnlineNKalman,
    Mode::Defaults,
    Mode::FullThrust,
    Mode::Pid,
];
/// Modes flown on the step profile.
const STEP_MODES: [Mode; 7] = [
    Mode::FixedN0,
    Mode::SchedN0,
    Mode::FixedKalman,
    Mode::SchedKalman,
    Mode::Defaults,
    Mode::FullThrust,
    Mode::Pid,
];
/// Beyond-the-paper modes a "best mode" is chosen from: the tracking modes Preview ..= Defaults.
const BEST_CANDIDATES: std::ops::RangeInclusive<Mode> = Mode::Preview..=Mode::Defaults;

/// One job of the worker pool.
#[derive(Debug, Clone)]
struct Job {
    key: CaseKey,
    scenario: Scenario,
}

/// Identifies a case: profile name, mode, disturbed, seed.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct CaseKey {
    profile: &'static str,
    mode: Mode,
    disturbed: bool,
    seed: u64,
}

impl CaseKey {
    fn name(&self) -> String {
        let mut s = format!("{}-{}", self.profile, self.mode.key());
        if self.disturbed {
            s.push_str("-buoy");
        }
        s
    }
}

fn profile_of(name: &str) -> Profile {
    match name {
        "step" => Profile::Step,
        "sinusoid" => Profile::sinusoid(),
        _ => Profile::Triangle,
    }
}

fn job(profile: &'static str, mode: Mode, disturbed: bool, seed: u64, ncal: usize) -> Job {
    let mut scenario = mode.scenario(profile_of(profile), ncal).seed(seed);
    if disturbed {
        scenario = scenario.buoyancy_step(BUOYANCY_STEP_N, BUOYANCY_STEP_AT);
    }
    Job {
        key: CaseKey {
            profile,
            mode,
            disturbed,
            seed,
        },
        scenario,
    }
}

/// Runs `jobs` on `workers` threads; results in job order.
fn run_jobs(
    jobs: &[Job],
    workers: usize,
    bar: &ProgressBar,
) -> Result<Vec<(CaseKey, ScenarioRun)>, Exit> {
    let results = crate::tools::parallel_map(jobs, workers, bar, |job| {
        if job.key.mode == Mode::Pid {
            scenario::run_pid_baseline(&job.scenario)
        } else {
            scenario::run(&job.scenario)
        }
        .map_err(|e| format!("{}: {e}", job.key.name()))
    });
    jobs.iter()
        .zip(results)
        .map(|(job, r)| match r {
            Some(Ok(run)) => Ok((job.key.clone(), run)),
            Some(Err(message)) => Err(Exit {
                code: 1,
                message: format!("experiment: {message}"),
            }),
            None => Err(Exit {
                code: 1,
                message: format!("experiment: {} did not run", job.key.name()),
            }),
        })
        .collect()
}

/// Summary of one run.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Summary {
    mae: f64,
    std: f64,
    max: f64,
}

fn summary(run: &ScenarioRun) -> Summary {
    run.error_stats(0.0, run.duration)
        .map(|s| Summary {
            mae: s.mae,
            std: s.std,
            max: s.max,
        })
        .unwrap_or(Summary {
            mae: f64::NAN,
            std: f64::NAN,
            max: f64::NAN,
        })
}

/// Settling times of the three steps (None = did not settle inside its 100 s window).
fn settling(run: &ScenarioRun) -> [Option<f64>; 3] {
    STEPS.map(|s| run.step_response(&judged(s)).settling_time)
}

/// One of [`STEPS`] as judged: in its window, to the 5 % band.
fn judged((at, from, to, _): (f64, f64, f64, &str)) -> metrics::Step {
    metrics::Step {
        at,
        until: at + STEP_WINDOW_S,
        from,
        to,
        band: BAND,
    }
}

/// Time to first reach the 5 % band of each step (the paper's wording, [`metrics::reach_time`]).
fn reach(run: &ScenarioRun) -> [Option<f64>; 3] {
    let (t, z) = (run.times(), &run.tracked);
    STEPS.map(|s| metrics::reach_time(&t, z, &judged(s)))
}

/// Mean of the settling times, counting an unsettled step as 100 s.
fn settling_mean(s: &[Option<f64>]) -> f64 {
    s.iter().map(|v| v.unwrap_or(100.0)).sum::<f64>() / s.len() as f64
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or(">100".to_string(), |v| format!("{v:.2}"))
}

/// Runs `depthpilot experiment`.
pub fn run(args: ExperimentArgs) -> Result<(), Exit> {
    if !EXPERIMENTS.contains(&args.name.as_str()) {
        return Err(Exit {
            code: 2,
            message: format!(
                "experiment: unknown experiment '{}' (known: {})",
                args.name,
                EXPERIMENTS.join(", ")
            ),
        });
    }
    let ardusub_only = args.sitl.is_some()
        || args.speedup.is_some()
        || !args.profiles.is_empty()
        || !args.controllers.is_empty()
        || args.config.is_some()
        || !args.params.is_empty()
        || args.duration.is_some()
        || args.depthpilot_mode.is_some();
    let fair_only = args.seeds.is_some() || args.quick;
    if fair_only && args.name != "fair" {
        return Err(Exit {
            code: 2,
            message: format!(
                "experiment {}: --seeds and --quick apply to experiment fair only",
                args.name
            ),
        });
    }
    if args.name == "fair" {
        if ardusub_only {
            return Err(Exit {
                code: 2,
                message: "experiment fair: --sitl, --speedup, --profiles, --controllers, --config, --param, --duration and --depthpilot-mode apply to experiment ardusub only".to_string(),
            });
        }
        return crate::tools::fair::run(&crate::tools::fair::FairOptions {
            seeds: args.seeds.unwrap_or(crate::tools::fair::DEFAULT_SEEDS),
            first_seed: args.seed,
            quick: args.quick,
            out: args.out,
            json: args.json,
        });
    }
    if args.name == "ardusub" {
        return ardusub::run(&ardusub::ArdusubOptions::new(
            args.sitl,
            args.speedup,
            &args.profiles,
            &args.controllers,
            args.config,
            &args.params,
            args.duration,
            args.out,
            args.json,
            args.depthpilot_mode.as_deref(),
        )?);
    }
    if ardusub_only {
        return Err(Exit {
            code: 2,
            message: "experiment paper: --sitl, --speedup, --profiles, --controllers, --config, --param, --duration and --depthpilot-mode apply to experiment ardusub only".to_string(),
        });
    }
    let started = Instant::now();
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get());
    let seed = args.seed;

    // Phase 1: everything that needs no calibration.
    let mut phase1 = Vec::new();
    let mut phase2_modes = Vec::new();
    for disturbed in [false, true] {
        for mode in STEP_MODES {
            phase1.push(job("step", mode, disturbed, seed, 0));
        }
        for profile in ["sinusoid", "triangle"] {
            for mode in TRACKING_MODES {
                if mode.needs_calibration() {
                    phase2_modes.push((profile, mode, disturbed));
                } else {
                    phase1.push(job(profile, mode, disturbed, seed, 0));
                }
            }
        }
    }
    for k in 1..TABLE1_SEEDS {
        let s = seed.wrapping_add(k * 1000);
        phase1.push(job("step", Mode::FixedN0, false, s, 0));
        phase1.push(job("step", Mode::SchedN0, false, s, 0));
    }
    let total = phase1.len() + phase2_modes.len();
    let bar = if std::io::stderr().is_terminal() {
        ProgressBar::with_draw_target(Some(total as u64), ProgressDrawTarget::stderr())
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} cases {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix("experiment paper");
    let mut runs: BTreeMap<CaseKey, ScenarioRun> = BTreeMap::new();
    runs.extend(run_jobs(&phase1, workers, &bar)?);

    // Calibration: N from the N = 0 sinusoid run (paper section 4.2).
    let cal_key = CaseKey {
        profile: "sinusoid",
        mode: Mode::SchedN0,
        disturbed: false,
        seed,
    };
    let cal_run = &runs[&cal_key];
    let tc = Scenario::paper(Profile::sinusoid(), true, 0)
        .param_store()
        .ok()
        .and_then(|s| s.get("MPC_TC"))
        .unwrap_or(0.166667);
    let times = cal_run.times();
    let depths: Vec<f64> = cal_run.steps.iter().map(|s| s.depth).collect();
    let lag = estimate_lag(
        &times,
        &depths,
        &Sinusoid::paper(),
        tc,
        &LagOptions::default(),
    )
    .map_err(|e| Exit {
        code: 1,
        message: format!("experiment: calibration failed: {e}"),
    })?;
    let ncal = lag.n;

    // Phase 2: the cases using the calibrated N.
    let phase2: Vec<Job> = phase2_modes
        .iter()
        .map(|&(p, m, d)| job(p, m, d, seed, ncal))
        .collect();
    runs.extend(run_jobs(&phase2, workers, &bar)?);
    bar.finish_and_clear();
    let sim_seconds: f64 = runs.values().map(|r| r.sim_seconds).sum();
    let flown_seconds: f64 = runs.values().map(|r| r.duration).sum();

    let runs_wall = started.elapsed().as_secs_f64();
    write_outputs(&args.out, &runs, seed).map_err(|message| Exit { code: 1, message })?;
    let totals = Totals {
        wall_s: started.elapsed().as_secs_f64(),
        runs_wall_s: runs_wall,
        sim_s: sim_seconds,
        flown_s: flown_seconds,
        workers,
    };
    let report = paper_report(&runs, seed, &lag, tc, &totals, &args.out);
    if args.json {
        let json = serde_json::to_string(&report).map_err(|e| Exit {
            code: 1,
            message: format!("experiment: report: {e}"),
        })?;
        crate::shell::cli::print_out(&format!("{json}\n"));
    } else {
        crate::shell::cli::print_out(&render_text(&report));
    }
    Ok(())
}

/// What `experiment paper` measured: `--json` prints it as it is, the text tables render it.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct PaperReport {
    /// Always "paper".
    pub experiment: String,
    /// Seed of the main run of every case.
    pub seed: u64,
    /// Wall time of the whole command [s].
    pub wall_s: f64,
    /// Simulated seconds, set-up included.
    pub sim_s: f64,
    /// Profile seconds flown.
    pub flown_s: f64,
    /// `sim_s / wall_s`.
    pub speedup: f64,
    /// Wall time of the flying alone [s].
    pub runs_wall_s: f64,
    /// Threads the cases ran on.
    pub workers: usize,
    /// Where the CSVs and figures went.
    pub out_dir: String,
    /// The paper's section 4.2 look-ahead calibration on the N = 0 sinusoid.
    pub calibration: Calibration,
    /// Table 1: settling times of the three 1 m steps.
    pub table1: Table1,
    /// Table 2, by profile (`sinusoid`, `triangle`): fixed against scheduled alpha.
    pub table2: BTreeMap<String, Table2Row>,
    /// Table 3: the sinusoid with N = 0, 30 and the calibrated N.
    pub table3: LookAheadTable,
    /// Table 4: the triangle, the same.
    pub table4: LookAheadTable,
    /// The best beyond-the-paper mode by MAE, per profile.
    pub best: Best,
    /// Every case of the main seed.
    pub cases: Vec<Case>,
    /// The reproduction targets and whether they were met.
    pub targets: Vec<Target>,
}

/// The look-ahead calibration.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct Calibration {
    /// Mean lag of the depth behind the reference at the peaks [s].
    pub dt_s: f64,
    /// N = round(dt / Tc).
    pub n: usize,
    /// Control period Tc [s].
    pub tc_s: f64,
    /// The peaks measured.
    pub peaks: Vec<CalibrationPeak>,
}

/// One peak of the calibration run.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct CalibrationPeak {
    /// Time the reference crossed the mid-level before the peak [s].
    pub t1: f64,
    /// Time it crossed it after [s].
    pub t2: f64,
    /// Time of the depth's peak [s].
    pub t3: f64,
    /// Lag (t1 + t2) / 2 - t3 [s].
    pub dt: f64,
    /// A deep peak (true) or a shallow one.
    pub deep: bool,
}

/// Table 1.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct Table1 {
    /// One row per step.
    pub steps: Vec<Table1Step>,
    /// Mean settling time, fixed alpha (an unsettled step counts as 100 s) [s].
    pub fixed_avg_s: f64,
    /// The same, scheduled alpha [s].
    pub scheduled_avg_s: f64,
    /// Seeds the seed means are over.
    pub seeds: u64,
    /// Mean over the seeds, fixed [s].
    pub seeds_fixed_avg_s: f64,
    /// Mean over the seeds, scheduled [s].
    pub seeds_scheduled_avg_s: f64,
    /// Seed mean, fixed - scheduled [s].
    pub reduction_s: f64,
    /// Mean time to first reach the band, fixed [s].
    pub fixed_reach_avg_s: f64,
    /// The same, scheduled [s].
    pub scheduled_reach_avg_s: f64,
    /// Seed mean of the reach time, fixed [s].
    pub seeds_fixed_reach_avg_s: f64,
    /// Seed mean of the reach time, scheduled [s].
    pub seeds_scheduled_reach_avg_s: f64,
    /// Seed mean of the reach time, fixed - scheduled [s].
    pub reach_reduction_s: f64,
    /// The paper's mean, fixed [s].
    pub paper_fixed_avg_s: f64,
    /// The paper's mean, scheduled [s].
    pub paper_scheduled_avg_s: f64,
    /// The paper's reduction [s].
    pub paper_reduction_s: f64,
}

/// One step of Table 1.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct Table1Step {
    /// The step, e.g. "0->1 m".
    pub step: String,
    /// Settling time to the 5 % band, fixed alpha; null = not settled [s].
    pub fixed_s: Option<f64>,
    /// The same, scheduled alpha [s].
    pub scheduled_s: Option<f64>,
    /// The paper's fixed [s].
    pub paper_fixed_s: f64,
    /// The paper's scheduled [s].
    pub paper_scheduled_s: f64,
    /// First reach of the band, fixed [s].
    pub fixed_reach_s: Option<f64>,
    /// First reach of the band, scheduled [s].
    pub scheduled_reach_s: Option<f64>,
}

/// MAE and error standard deviation [m].
#[derive(Debug, Clone, Copy, Serialize, JsonSchema)]
pub struct Errors {
    /// Mean absolute error [m].
    pub mae_m: f64,
    /// Standard deviation of the error [m].
    pub std_m: f64,
}

/// The paper's two columns of Table 2.
#[derive(Debug, Clone, Copy, Serialize, JsonSchema)]
pub struct PaperFixedScheduled {
    /// Fixed alpha.
    pub fixed: Errors,
    /// Scheduled alpha.
    pub scheduled: Errors,
}

/// One profile of Table 2.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct Table2Row {
    /// The paper's numbers.
    pub paper: PaperFixedScheduled,
    /// Ours, fixed alpha.
    pub fixed: Errors,
    /// Ours, scheduled alpha.
    pub scheduled: Errors,
    /// MAE change fixed -> scheduled [%].
    pub mae_change_percent: f64,
    /// Error std change fixed -> scheduled [%].
    pub std_change_percent: f64,
}

/// The paper's two columns of Tables 3 and 4.
#[derive(Debug, Clone, Copy, Serialize, JsonSchema)]
pub struct PaperLookAhead {
    /// N = 0.
    pub n0: Errors,
    /// N = 30.
    pub n30: Errors,
}

/// Table 3 or 4.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct LookAheadTable {
    /// The paper's numbers.
    pub paper: PaperLookAhead,
    /// Ours, N = 0.
    pub n0: Errors,
    /// Ours, N = 30.
    pub n30: Errors,
    /// Ours, the calibrated N.
    pub ncal: Errors,
    /// The calibrated N.
    pub ncal_n: usize,
    /// MAE change N = 0 -> 30 [%].
    pub n30_mae_change_percent: f64,
    /// Std change N = 0 -> 30 [%].
    pub n30_std_change_percent: f64,
    /// MAE change N = 0 -> calibrated [%].
    pub ncal_mae_change_percent: f64,
    /// Std change N = 0 -> calibrated [%].
    pub ncal_std_change_percent: f64,
}

/// The best mode per profile.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct Best {
    /// On the sinusoid.
    pub sinusoid: BestMode,
    /// On the triangle.
    pub triangle: BestMode,
}

/// One best mode.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct BestMode {
    /// Mode key, as in `cases[].mode`.
    pub mode: String,
    /// Its MAE [m].
    pub mae_m: f64,
    /// Its error std [m].
    pub std_m: f64,
}

/// One case of the main seed.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct Case {
    /// `<profile>-<mode>[-buoy]`, the name of its CSV.
    pub name: String,
    /// `step`, `sinusoid` or `triangle`.
    pub profile: String,
    /// Mode key.
    pub mode: String,
    /// What the mode is.
    pub description: String,
    /// With the +10 N buoyancy step.
    pub disturbed: bool,
    /// Mean absolute error [m].
    pub mae_m: f64,
    /// Error std [m].
    pub std_m: f64,
    /// Largest error [m].
    pub max_m: f64,
    /// Control steps whose QP did not end optimal.
    pub non_optimal_steps: usize,
    /// Look-ahead N at the end.
    pub n_end: usize,
    /// Steps only: settling time of each step; null = not settled [s].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub settling_s: Option<[Option<f64>; 3]>,
}

/// One reproduction target.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct Target {
    /// What is measured.
    pub name: String,
    /// The bound, in words.
    pub target: String,
    /// The measured value.
    pub measured: f64,
    /// Whether the bound holds.
    pub met: bool,
}

impl PaperReport {
    /// The case of the main seed, by profile, mode and disturbance.
    fn case(&self, profile: &str, mode: Mode, disturbed: bool) -> Option<&Case> {
        self.cases
            .iter()
            .find(|c| c.profile == profile && c.mode == mode.key() && c.disturbed == disturbed)
    }

    fn errors(&self, profile: &str, mode: Mode) -> Errors {
        self.case(profile, mode, false).map_or(
            Errors {
                mae_m: f64::NAN,
                std_m: f64::NAN,
            },
            |c| Errors {
                mae_m: c.mae_m,
                std_m: c.std_m,
            },
        )
    }

    fn step_settling(&self, mode: Mode, disturbed: bool) -> [Option<f64>; 3] {
        self.case("step", mode, disturbed)
            .and_then(|c| c.settling_s)
            .unwrap_or([None; 3])
    }
}

/// Wall-clock and simulated totals of one `experiment paper` run.
struct Totals {
    wall_s: f64,
    runs_wall_s: f64,
    sim_s: f64,
    flown_s: f64,
    workers: usize,
}

/// The typed report of the flown cases: Tables 1-4, the cases, the best modes and the targets.
fn paper_report(
    runs: &BTreeMap<CaseKey, ScenarioRun>,
    seed: u64,
    lag: &LagEstimate,
    tc: f64,
    totals: &Totals,
    out_dir: &Path,
) -> PaperReport {
    let get = |profile: &'static str, mode: Mode, disturbed: bool| -> &ScenarioRun {
        &runs[&CaseKey {
            profile,
            mode,
            disturbed,
            seed,
        }]
    };
    let ncal = lag.n;
    let errors = |sm: Summary| Errors {
        mae_m: sm.mae,
        std_m: sm.std,
    };
    let pair = |(mae_m, std_m): (f64, f64)| Errors { mae_m, std_m };
    let s = |profile, mode| summary(get(profile, mode, false));

    // Table 1, and its means over the seeds.
    let (fixed, sched) = (
        settling(get("step", Mode::FixedN0, false)),
        settling(get("step", Mode::SchedN0, false)),
    );
    let (fixed_r, sched_r) = (
        reach(get("step", Mode::FixedN0, false)),
        reach(get("step", Mode::SchedN0, false)),
    );
    let seed_means = |mode: Mode, of: fn(&ScenarioRun) -> [Option<f64>; 3]| -> f64 {
        let v: Vec<f64> = runs
            .iter()
            .filter(|(k, _)| k.profile == "step" && !k.disturbed && k.mode == mode)
            .map(|(_, r)| settling_mean(&of(r)))
            .collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    let (seeds_fixed, seeds_sched) = (
        seed_means(Mode::FixedN0, settling),
        seed_means(Mode::SchedN0, settling),
    );
    let (seeds_fixed_r, seeds_sched_r) = (
        seed_means(Mode::FixedN0, reach),
        seed_means(Mode::SchedN0, reach),
    );
    let table1 = Table1 {
        steps: STEPS
            .iter()
            .enumerate()
            .map(|(i, st)| Table1Step {
                step: st.3.to_string(),
                fixed_s: fixed[i],
                scheduled_s: sched[i],
                paper_fixed_s: paper::T1_FIXED[i],
                paper_scheduled_s: paper::T1_SCHED[i],
                fixed_reach_s: fixed_r[i],
                scheduled_reach_s: sched_r[i],
            })
            .collect(),
        fixed_avg_s: settling_mean(&fixed),
        scheduled_avg_s: settling_mean(&sched),
        seeds: TABLE1_SEEDS,
        seeds_fixed_avg_s: seeds_fixed,
        seeds_scheduled_avg_s: seeds_sched,
        reduction_s: seeds_fixed - seeds_sched,
        fixed_reach_avg_s: settling_mean(&fixed_r),
        scheduled_reach_avg_s: settling_mean(&sched_r),
        seeds_fixed_reach_avg_s: seeds_fixed_r,
        seeds_scheduled_reach_avg_s: seeds_sched_r,
        reach_reduction_s: seeds_fixed_r - seeds_sched_r,
        paper_fixed_avg_s: paper::T1_FIXED.iter().sum::<f64>() / 3.0,
        paper_scheduled_avg_s: paper::T1_SCHED.iter().sum::<f64>() / 3.0,
        paper_reduction_s: 1.94,
    };

    // Tables 2-4.
    let table2 = [
        ("sinusoid", paper::T2_SIN_FIXED, paper::T2_SIN_SCHED),
        ("triangle", paper::T2_TRI_FIXED, paper::T2_TRI_SCHED),
    ]
    .into_iter()
    .map(|(p, pf, ps)| {
        let (f, sc) = (s(p, Mode::FixedN0), s(p, Mode::SchedN0));
        (
            p.to_string(),
            Table2Row {
                paper: PaperFixedScheduled {
                    fixed: pair(pf),
                    scheduled: pair(ps),
                },
                fixed: errors(f),
                scheduled: errors(sc),
                mae_change_percent: change_percent(f.mae, sc.mae),
                std_change_percent: change_percent(f.std, sc.std),
            },
        )
    })
    .collect();
    let look_ahead = |p: &'static str, p0, p30| {
        let (a, b, c) = (
            s(p, Mode::SchedN0),
            s(p, Mode::SchedN30),
            s(p, Mode::SchedNcal),
        );
        LookAheadTable {
            paper: PaperLookAhead {
                n0: pair(p0),
                n30: pair(p30),
            },
            n0: errors(a),
            n30: errors(b),
            ncal: errors(c),
            ncal_n: ncal,
            n30_mae_change_percent: change_percent(a.mae, b.mae),
            n30_std_change_percent: change_percent(a.std, b.std),
            ncal_mae_change_percent: change_percent(a.mae, c.mae),
            ncal_std_change_percent: change_percent(a.std, c.std),
        }
    };
    let (table3, table4) = (
        look_ahead("sinusoid", paper::T3_N0, paper::T3_N30),
        look_ahead("triangle", paper::T4_N0, paper::T4_N30),
    );

    // Best mode and targets.
    let best = |profile: &'static str| -> (Mode, Summary) {
        TRACKING_MODES
            .iter()
            .filter(|m| BEST_CANDIDATES.contains(m))
            .map(|&m| (m, s(profile, m)))
            .fold((Mode::Defaults, s(profile, Mode::Defaults)), |b, c| {
                if c.1.mae < b.1.mae {
                    c
                } else {
                    b
                }
            })
    };
    let (best_sin, best_tri) = (best("sinusoid"), best("triangle"));
    let best_mode = |(mode, sm): (Mode, Summary)| BestMode {
        mode: mode.key().to_string(),
        mae_m: sm.mae,
        std_m: sm.std,
    };
    let (pid_sin, pid_tri) = (s("sinusoid", Mode::Pid), s("triangle", Mode::Pid));
    let cut = |profile, base: Mode, new: Mode| {
        let (a, b) = (s(profile, base), s(profile, new));
        (change_percent(a.mae, b.mae), change_percent(a.std, b.std))
    };
    let (sin_mae_cut, sin_std_cut) = cut("sinusoid", Mode::SchedN0, Mode::SchedNcal);
    let (tri_mae_cut, tri_std_cut) = cut("triangle", Mode::SchedN0, Mode::SchedNcal);
    let target = |name: &str, target: String, measured: f64, met: bool| Target {
        name: name.to_string(),
        target,
        measured,
        met,
    };
    let reduction = table1.reduction_s;
    let targets = vec![
        target(
            "table1_settling_reduction_s",
            ">= 1.94 s (mean over seeds)".into(),
            reduction,
            reduction >= 1.94,
        ),
        target(
            "sinusoid_mae_cut_ncal_percent",
            "<= -14.8 %".into(),
            sin_mae_cut,
            sin_mae_cut <= -14.8,
        ),
        target(
            "sinusoid_std_cut_ncal_percent",
            "<= -17.2 %".into(),
            sin_std_cut,
            sin_std_cut <= -17.2,
        ),
        target(
            "triangle_mae_cut_ncal_percent",
            "<= -17.0 %".into(),
            tri_mae_cut,
            tri_mae_cut <= -17.0,
        ),
        target(
            "triangle_std_cut_ncal_percent",
            "<= -18.2 %".into(),
            tri_std_cut,
            tri_std_cut <= -18.2,
        ),
        target(
            "sinusoid_best_mae_m",
            format!("<= 0.014 m ({})", best_sin.0.key()),
            best_sin.1.mae,
            best_sin.1.mae <= 0.014,
        ),
        target(
            "triangle_best_mae_m",
            format!("<= 0.013 m ({})", best_tri.0.key()),
            best_tri.1.mae,
            best_tri.1.mae <= 0.013,
        ),
        target(
            "sinusoid_mpc_beats_pid_mae_m",
            format!("< PID {:.4} m", pid_sin.mae),
            best_sin.1.mae,
            best_sin.1.mae < pid_sin.mae,
        ),
        target(
            "triangle_mpc_beats_pid_mae_m",
            format!("< PID {:.4} m", pid_tri.mae),
            best_tri.1.mae,
            best_tri.1.mae < pid_tri.mae,
        ),
    ];

    let cases = runs
        .iter()
        .filter(|(k, _)| k.seed == seed)
        .map(|(k, r)| {
            let sm = summary(r);
            Case {
                name: k.name(),
                profile: k.profile.to_string(),
                mode: k.mode.key().to_string(),
                description: k.mode.describe().to_string(),
                disturbed: k.disturbed,
                mae_m: sm.mae,
                std_m: sm.std,
                max_m: sm.max,
                non_optimal_steps: r.non_optimal_steps,
                n_end: r.steps.last().map_or(0, |s| s.n),
                settling_s: (k.profile == "step").then(|| settling(r)),
            }
        })
        .collect();
    PaperReport {
        experiment: "paper".to_string(),
        seed,
        wall_s: totals.wall_s,
        sim_s: totals.sim_s,
        flown_s: totals.flown_s,
        speedup: totals.sim_s / totals.wall_s.max(1e-9),
        runs_wall_s: totals.runs_wall_s,
        workers: totals.workers,
        out_dir: out_dir.display().to_string(),
        calibration: Calibration {
            dt_s: lag.dt,
            n: ncal,
            tc_s: tc,
            peaks: lag
                .peaks
                .iter()
                .map(|p| CalibrationPeak {
                    t1: p.t1,
                    t2: p.t2,
                    t3: p.t3,
                    dt: p.dt,
                    deep: p.deep,
                })
                .collect(),
        },
        table1,
        table2,
        table3,
        table4,
        best: Best {
            sinusoid: best_mode(best_sin),
            triangle: best_mode(best_tri),
        },
        cases,
        targets,
    }
}

/// The text tables of a [`PaperReport`].
fn render_text(r: &PaperReport) -> String {
    let mut o = String::new();
    let mut line = |s: String| {
        o.push_str(&s);
        o.push('\n');
    };
    let ncal = r.calibration.n;
    line(format!(
        "depthpilot experiment paper: seed {}, lockstep daemon + simulator, real MAVLink frames",
        r.seed
    ));
    line("Metrics on the true depth in the depth source's frame at every control step (metrics.rs); paper numbers from Yao et al. 2018, Tables 1-4.".to_string());
    line(String::new());
    line(format!(
        "Calibration (paper 4.2) on the N=0 sinusoid run: dt = {:.3} s over {} peaks -> N = {ncal} (paper: 5 s, N = 30)",
        r.calibration.dt_s,
        r.calibration.peaks.len()
    ));
    line(String::new());
    let t1 = &r.table1;
    line("Table 1. Settling time to 5 % (stays within), paper MPC (differencing, N=0): fixed alpha=1 vs scheduled".to_string());
    line(format!(
        "  {:<9} {:>11} {:>11} {:>8}   {:>11} {:>11} {:>8}",
        "step", "paper fixed", "paper sched", "change", "ours fixed", "ours sched", "change"
    ));
    for st in &t1.steps {
        let ch = match (st.fixed_s, st.scheduled_s) {
            (Some(a), Some(b)) => format!("{:+.2} s", b - a),
            _ => "-".to_string(),
        };
        line(format!(
            "  {:<9} {:>11.2} {:>11.2} {:>+6.2} s   {:>11} {:>11} {:>8}",
            st.step,
            st.paper_fixed_s,
            st.paper_scheduled_s,
            st.paper_scheduled_s - st.paper_fixed_s,
            fmt_opt(st.fixed_s),
            fmt_opt(st.scheduled_s),
            ch
        ));
    }
    line(format!(
        "  {:<9} {:>11.2} {:>11.2} {:>+6.2} s   {:>11.2} {:>11.2} {:>+6.2} s",
        "average",
        t1.paper_fixed_avg_s,
        t1.paper_scheduled_avg_s,
        t1.paper_scheduled_avg_s - t1.paper_fixed_avg_s,
        t1.fixed_avg_s,
        t1.scheduled_avg_s,
        t1.scheduled_avg_s - t1.fixed_avg_s
    ));
    line(format!(
        "  {:<9} {:>11} {:>11} {:>8}   {:>11.2} {:>11.2} {:>+6.2} s   (mean of {} seeds; unsettled = 100 s)",
        "seeds", "", "", "", t1.seeds_fixed_avg_s, t1.seeds_scheduled_avg_s, -t1.reduction_s, t1.seeds
    ));
    let joined = |v: Vec<Option<f64>>| v.into_iter().map(fmt_opt).collect::<Vec<_>>().join(", ");
    line(format!(
        "  first reach of the 5 % band (the paper's wording): fixed {} / scheduled {} s, average {:.2} -> {:.2} s; mean of {} seeds {:.2} -> {:.2} s",
        joined(t1.steps.iter().map(|s| s.fixed_reach_s).collect()),
        joined(t1.steps.iter().map(|s| s.scheduled_reach_s).collect()),
        t1.fixed_reach_avg_s, t1.scheduled_reach_avg_s, t1.seeds, t1.seeds_fixed_reach_avg_s, t1.seeds_scheduled_reach_avg_s
    ));
    let (kal_f, kal_s) = (
        r.step_settling(Mode::FixedKalman, false),
        r.step_settling(Mode::SchedKalman, false),
    );
    line(format!(
        "  with Kalman: fixed {} / scheduled {} s per step, average {:.2} -> {:.2} s",
        joined(kal_f.to_vec()),
        joined(kal_s.to_vec()),
        settling_mean(&kal_f),
        settling_mean(&kal_s)
    ));
    line(String::new());
    line(
        "Table 2. Fixed vs scheduled alpha (N=0, differencing): MAE / std of error [m]".to_string(),
    );
    line(format!(
        "  {:<9} {:>17} {:>17} {:>15}   {:>17} {:>17} {:>15}",
        "profile", "paper fixed", "paper sched", "change %", "ours fixed", "ours sched", "change %"
    ));
    for (p, row) in &r.table2 {
        let (pf, ps) = (row.paper.fixed, row.paper.scheduled);
        line(format!(
            "  {:<9} {:>8.5}/{:>8.5} {:>8.5}/{:>8.5} {:>+7.1}/{:>+6.1}   {:>8.5}/{:>8.5} {:>8.5}/{:>8.5} {:>+7.1}/{:>+6.1}",
            p, pf.mae_m, pf.std_m, ps.mae_m, ps.std_m,
            change_percent(pf.mae_m, ps.mae_m), change_percent(pf.std_m, ps.std_m),
            row.fixed.mae_m, row.fixed.std_m, row.scheduled.mae_m, row.scheduled.std_m,
            row.mae_change_percent, row.std_change_percent
        ));
    }
    for (p, number, t) in [("sinusoid", 3, &r.table3), ("triangle", 4, &r.table4)] {
        line(String::new());
        line(format!(
            "Table {number}. {p}, scheduled alpha, differencing: N=0 vs N=30 vs N={ncal} (calibrated): MAE / std [m]"
        ));
        line(format!(
            "  {:<10} {:>17} {:>15}   {:>17} {:>15}",
            "N", "paper", "change %", "ours", "change %"
        ));
        let p0 = t.paper.n0;
        for (label, paper_v, v) in [
            ("0".to_string(), Some(t.paper.n0), t.n0),
            ("30".to_string(), Some(t.paper.n30), t.n30),
            (format!("{ncal} (cal)"), None, t.ncal),
        ] {
            let paper_cols = paper_v.map_or(format!("{:>17} {:>15}", "-", "-"), |pv| {
                format!(
                    "{:>8.5}/{:>8.5} {:>+7.1}/{:>+6.1}",
                    pv.mae_m,
                    pv.std_m,
                    change_percent(p0.mae_m, pv.mae_m),
                    change_percent(p0.std_m, pv.std_m)
                )
            });
            line(format!(
                "  {:<10} {}   {:>8.5}/{:>8.5} {:>+7.1}/{:>+6.1}",
                label,
                paper_cols,
                v.mae_m,
                v.std_m,
                change_percent(t.n0.mae_m, v.mae_m),
                change_percent(t.n0.std_m, v.std_m)
            ));
        }
    }
    line(String::new());
    line(format!(
        "Beyond the paper: MAE / std / max of error [m]; '+10 N' = the same with a +10 N buoyancy step at t = {BUOYANCY_STEP_AT} s (default disturbances on in all cases)"
    ));
    let nan_case = Case {
        name: String::new(),
        profile: String::new(),
        mode: String::new(),
        description: String::new(),
        disturbed: false,
        mae_m: f64::NAN,
        std_m: f64::NAN,
        max_m: f64::NAN,
        non_optimal_steps: 0,
        n_end: 0,
        settling_s: None,
    };
    for p in ["sinusoid", "triangle"] {
        let (base, pid) = (r.errors(p, Mode::SchedN0), r.errors(p, Mode::Pid));
        line(format!(
            "  {p:<9} {:<44} {:>26} {:>9} {:>9}   {:>26}",
            "mode", "nominal", "vs N=0", "vs PID", "+10 N"
        ));
        for mode in TRACKING_MODES {
            let a = r.case(p, mode, false).unwrap_or(&nan_case);
            let b = r.case(p, mode, true).unwrap_or(&nan_case);
            line(format!(
                "  {:<9} {:<44} {:>8.4}/{:>8.4}/{:>8.4} {:>+8.1}% {:>+8.1}%   {:>8.4}/{:>8.4}/{:>8.4}",
                "", mode.describe(), a.mae_m, a.std_m, a.max_m,
                change_percent(base.mae_m, a.mae_m), change_percent(pid.mae_m, a.mae_m),
                b.mae_m, b.std_m, b.max_m
            ));
        }
    }
    line(format!(
        "  {:<9} {:<44} {:>28}   {:>28}",
        "step", "mode", "settling s (nominal)", "settling s (+10 N)"
    ));
    for mode in STEP_MODES {
        let (a, b) = (r.step_settling(mode, false), r.step_settling(mode, true));
        line(format!(
            "  {:<9} {:<44} {:>28}   {:>28}",
            "",
            mode.describe(),
            a.map(fmt_opt).join(" "),
            b.map(fmt_opt).join(" ")
        ));
    }
    line(String::new());
    line("Targets".to_string());
    for t in &r.targets {
        line(format!(
            "  [{}] {:<32} {:>10.4}  target {}",
            if t.met { "met" } else { "NOT met" },
            t.name,
            t.measured,
            t.target
        ));
    }
    line(String::new());
    line(format!(
        "{} cases, {:.0} s simulated ({:.0} s flown) in {:.2} s wall ({:.2} s flying, the rest files) on {} threads: {:.0}x real time. Files in {}",
        r.cases.len(), r.sim_s, r.flown_s, r.wall_s, r.runs_wall_s, r.workers, r.speedup, r.out_dir
    ));
    o
}

/// CSV of one run: `t,depth_true,depth_tracked,depth_est,z_d,z_ref,error,u,alpha,n,mode`.
fn write_run_csv(path: &Path, run: &ScenarioRun) -> Result<(), String> {
    let mut w = csv::Writer::from_path(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let err = |e: csv::Error| format!("{}: {e}", path.display());
    w.write_record([
        "t",
        "depth_true",
        "depth_tracked",
        "depth_est",
        "z_d",
        "z_ref",
        "error",
        "u",
        "alpha",
        "n",
        "mode",
    ])
    .map_err(err)?;
    for ((s, truth), tracked) in run.steps.iter().zip(&run.truth).zip(&run.tracked) {
        w.write_record([
            format!("{:.3}", s.t),
            format!("{truth:.5}"),
            format!("{tracked:.5}"),
            format!("{:.5}", s.depth),
            format!("{:.5}", s.z_d),
            format!("{:.5}", s.z_ref),
            format!("{:.5}", tracked - s.z_d),
            format!("{:.3}", s.u),
            format!("{:.4}", s.alpha),
            s.n.to_string(),
            s.mode.to_string(),
        ])
        .map_err(err)?;
    }
    w.flush().map_err(|e| format!("{}: {e}", path.display()))
}

/// Per-case CSVs, a summary CSV and the figures.
fn write_outputs(
    dir: &Path,
    runs: &BTreeMap<CaseKey, ScenarioRun>,
    seed: u64,
) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("experiment: {}: {e}", dir.display()))?;
    let summary_path = dir.join("summary.csv");
    let mut w = csv::Writer::from_path(&summary_path)
        .map_err(|e| format!("experiment: {}: {e}", summary_path.display()))?;
    let err = |e: csv::Error| format!("experiment: {}: {e}", summary_path.display());
    w.write_record([
        "case",
        "profile",
        "mode",
        "disturbed",
        "seed",
        "mae_m",
        "std_m",
        "max_m",
        "settle1_s",
        "settle2_s",
        "settle3_s",
        "non_optimal_steps",
    ])
    .map_err(err)?;
    for (k, run) in runs {
        let sm = summary(run);
        let st = if k.profile == "step" {
            settling(run).map(|v| v.map_or(String::new(), |v| format!("{v:.3}")))
        } else {
            [String::new(), String::new(), String::new()]
        };
        w.write_record([
            k.name(),
            k.profile.to_string(),
            k.mode.key().to_string(),
            k.disturbed.to_string(),
            k.seed.to_string(),
            format!("{:.6}", sm.mae),
            format!("{:.6}", sm.std),
            format!("{:.6}", sm.max),
            st[0].clone(),
            st[1].clone(),
            st[2].clone(),
            run.non_optimal_steps.to_string(),
        ])
        .map_err(err)?;
        if k.seed == seed {
            write_run_csv(&dir.join(format!("{}.csv", k.name())), run)
                .map_err(|e| format!("experiment: {e}"))?;
        }
    }
    w.flush()
        .map_err(|e| format!("experiment: {}: {e}", summary_path.display()))?;

    let figure = |file: &str,
                  title: &str,
                  profile: &'static str,
                  disturbed: bool,
                  modes: &[Mode]|
     -> Result<(), String> {
        struct Cols {
            label: String,
            t: Vec<f64>,
            depth: Vec<f64>,
            desired: Vec<f64>,
            u: Vec<f64>,
        }
        let cols: Vec<Cols> = modes
            .iter()
            .filter_map(|&mode| {
                runs.get(&CaseKey {
                    profile,
                    mode,
                    disturbed,
                    seed,
                })
                .map(|r| Cols {
                    label: mode.describe().to_string(),
                    t: r.times(),
                    depth: r.tracked.clone(),
                    desired: r.desired(),
                    u: r.steps.iter().map(|s| s.u).collect(),
                })
            })
            .collect();
        let tracks: Vec<TrackingRun<'_>> = cols
            .iter()
            .map(|c| TrackingRun {
                label: &c.label,
                t: &c.t,
                depth: &c.depth,
                desired: &c.desired,
                u: &c.u,
            })
            .collect();
        tracking_svg(&dir.join(file), title, &tracks)
            .map_err(|e: FigureError| format!("experiment: {e}"))
    };
    figure(
        "fig8_step.svg",
        "Step: fixed vs scheduled alpha (paper Fig. 8)",
        "step",
        false,
        &[Mode::FixedN0, Mode::SchedN0],
    )?;
    for p in ["sinusoid", "triangle"] {
        figure(
            &format!("fig9_{p}.svg"),
            &format!("{p}: fixed vs scheduled alpha, N=0 (paper Fig. 9)"),
            p,
            false,
            &[Mode::FixedN0, Mode::SchedN0],
        )?;
    }
    figure(
        "fig10_sinusoid.svg",
        "Sinusoid: N=0 vs N=30 vs calibrated N (paper Fig. 10)",
        "sinusoid",
        false,
        &[Mode::SchedN0, Mode::SchedN30, Mode::SchedNcal],
    )?;
    figure(
        "fig11_triangle.svg",
        "Triangle: N=0 vs N=30 vs calibrated N (paper Fig. 11)",
        "triangle",
        false,
        &[Mode::SchedN0, Mode::SchedN30, Mode::SchedNcal],
    )?;
    for p in ["sinusoid", "triangle"] {
        let modes = [
            Mode::NcalKalman,
            Mode::PreviewKalman,
            Mode::OnlineNKalman,
            Mode::Pid,
        ];
        figure(
            &format!("beyond_{p}.svg"),
            &format!("{p}: beyond the paper vs the simulator's PID"),
            p,
            false,
            &modes,
        )?;
        figure(
            &format!("buoyancy_{p}.svg"),
            &format!("{p}: +10 N buoyancy step at {BUOYANCY_STEP_AT} s"),
            p,
            true,
            &[
                Mode::SchedNcal,
                Mode::NcalKalman,
                Mode::PreviewKalman,
                Mode::Pid,
            ],
        )?;
    }
    figure(
        "beyond_step.svg",
        "Step: Kalman and defaults vs the simulator's PID",
        "step",
        false,
        &[
            Mode::FixedKalman,
            Mode::SchedKalman,
            Mode::Defaults,
            Mode::Pid,
        ],
    )?;
    figure(
        "buoyancy_step.svg",
        &format!("Step: +10 N buoyancy step at {BUOYANCY_STEP_AT} s"),
        "step",
        true,
        &[Mode::SchedN0, Mode::SchedKalman, Mode::Defaults, Mode::Pid],
    )?;
    Ok(())
}

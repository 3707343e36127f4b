//! One flight case through the real control path, for `experiment`, `tune` and `calibrate`.
//!
//! [`run`] flies a [`Scenario`] in [`Lockstep`]: the daemon core and the simulator exchanging real
//! encoded MAVLink frames, simulated time as the only clock. The rig does what a ground station
//! does: a 1 Hz GCS HEARTBEAT, COMMAND_LONG ARM, DO_SET_MODE GUIDED and a
//! SET_POSITION_TARGET_GLOBAL_INT to reach the start depth, then MISSION_START (AUTO) for a
//! mission profile, or one more SET_POSITION_TARGET_GLOBAL_INT for a setpoint. The mission is
//! loaded as `depthpilot run --mission FILE` loads it ([`crate::daemon::Daemon::load_mission`]).
//!
//! [`run_pid_baseline`] flies the same profile with the simulator's own ArduSub-style PID depth
//! hold (sim mode ALT_HOLD 2) and no daemon: the rig sends SET_POSITION_TARGET_GLOBAL_INT at 6 Hz
//! (or `pid_target_hz`) following z_d(t) (or z_d(t + `pid_lookahead`)), MANUAL_CONTROL z = 500
//! at 10 Hz (stick centred: hold) and a 1 Hz heartbeat.
//!
//! Both return a [`ScenarioRun`]: per-control-step records with time re-zeroed at profile start
//! (`t = 0` when MISSION_START / the setpoint was sent) and the simulator's true depth beside
//! each. Tracking metrics use [`ScenarioRun::tracked`]: the true depth in the depth source's
//! frame (truth + the simulator's constant offset of the source the daemon reads, noise-free),
//! so every estimator is judged on what the vehicle really did, not on its own estimate, and a
//! constant sensor calibration offset is not counted as control error.
//!
//! Deterministic: the same [`Scenario`] (seed included) gives bit-identical records.
//!
//! ```no_run
//! use depthpilot::analysis::scenario::{self, Profile, Scenario};
//! let case = Scenario::paper(Profile::sinusoid(), true, 30).seed(3);
//! let run = scenario::run(&case).unwrap();
//! let stats = run.error_stats(0.0, run.duration).unwrap();
//! println!("MAE {:.4} m", stats.mae);
//! ```

use depthpilot_link::FrameEncoder;
use depthpilot_sim::{modes, SimConfig, Simulator};
use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage, MANUAL_CONTROL_DATA};

use crate::analysis::lockstep::{Lockstep, TICK};
use crate::analysis::metrics::{self, ErrorStats, Step, StepResponse};
use crate::autopilot::Mode;
use crate::control::mpc::SolveStatus;
use crate::daemon::step_record::StepRecord;
use crate::mission::{paper, Mission, MissionProfile};
use crate::params::ParamStore;

/// Seconds of telemetry before arming (depth becomes fresh, streams are requested).
pub const PRE_ARM_S: f64 = 2.0;
/// Default seconds holding the start depth in GUIDED before the profile starts.
pub const DEFAULT_LEAD_IN_S: f64 = 20.0;
/// Rate of the PID baseline's depth targets [Hz] (the paper's control rate).
pub const BASELINE_TARGET_HZ: f64 = 6.0;

/// The desired-depth profile of a case.
#[derive(Debug, Clone)]
pub enum Profile {
    /// The paper's step mission (1 m for 100 s, 2 m, 1 m; 300 s), started from the surface, so
    /// it holds three 1 m steps: 0 -> 1 m at t = 0, 1 -> 2 m at 100 s, 2 -> 1 m at 200 s.
    Step,
    /// The paper's sinusoid 0.5 sin(pi t / 100) + 1.5 as its waypoint mission, over `duration` s.
    Sinusoid {
        /// Seconds (400 = two periods, the shipped mission).
        duration: f64,
    },
    /// The paper's triangle mission (400 s).
    Triangle,
    /// Any mission, flown in AUTO from `start_depth` (None: from the surface).
    Mission {
        /// The mission (seq 0 = home).
        mission: Mission,
        /// Depth reached in GUIDED before MISSION_START; None = start at the surface.
        start_depth: Option<f64>,
        /// Seconds flown after MISSION_START.
        duration: f64,
    },
    /// A GUIDED depth setpoint given at t = 0 after holding `from` (None: from the surface).
    Setpoint {
        /// Depth held before t = 0 (None = surface).
        from: Option<f64>,
        /// Target depth [m].
        depth: f64,
        /// Seconds flown after the setpoint.
        duration: f64,
    },
}

impl Profile {
    /// The paper sinusoid over two periods (400 s).
    pub fn sinusoid() -> Profile {
        Profile::Sinusoid {
            duration: paper::SINUSOID_DURATION_S,
        }
    }

    /// Seconds flown from profile start.
    pub fn duration(&self) -> f64 {
        match self {
            Profile::Step => 300.0,
            Profile::Sinusoid { duration } => *duration,
            Profile::Triangle => 400.0,
            Profile::Mission { duration, .. } | Profile::Setpoint { duration, .. } => *duration,
        }
    }

    /// Depth held before the profile starts (None = at the surface).
    pub fn start_depth(&self) -> Option<f64> {
        match self {
            Profile::Step => None,
            Profile::Sinusoid { .. } => Some(paper::sinusoid_depth(0.0)),
            Profile::Triangle => Some(paper::triangle_depth(0.0)),
            Profile::Mission { start_depth, .. } => *start_depth,
            Profile::Setpoint { from, .. } => *from,
        }
    }

    /// Short name: `step`, `sinusoid`, `triangle`, `mission`, `setpoint`.
    pub fn name(&self) -> &'static str {
        match self {
            Profile::Step => "step",
            Profile::Sinusoid { .. } => "sinusoid",
            Profile::Triangle => "triangle",
            Profile::Mission { .. } => "mission",
            Profile::Setpoint { .. } => "setpoint",
        }
    }

    /// The mission flown in AUTO (None for a setpoint).
    pub fn mission(&self) -> Result<Option<Mission>, ScenarioError> {
        let refused =
            |e: crate::mission::MissionRefusal| ScenarioError::Setup(format!("mission: {e}"));
        Ok(match self {
            Profile::Step => Some(paper::step_mission().map_err(refused)?),
            Profile::Sinusoid { duration } => Some(
                paper::sinusoid_mission(*duration, paper::SINUSOID_SPACING_S).map_err(refused)?,
            ),
            Profile::Triangle => Some(paper::triangle_mission().map_err(refused)?),
            Profile::Mission { mission, .. } => Some(mission.clone()),
            Profile::Setpoint { .. } => None,
        })
    }

    /// z_d(t) from profile start, as the daemon computes it (for the PID baseline and plots).
    pub fn desired_fn(&self) -> Result<Box<dyn Fn(f64) -> f64 + Send + Sync>, ScenarioError> {
        Ok(match self {
            Profile::Step => Box::new(paper::step_depth),
            Profile::Sinusoid { .. } => Box::new(paper::sinusoid_depth),
            Profile::Triangle => Box::new(paper::triangle_depth),
            Profile::Mission {
                mission,
                start_depth,
                ..
            } => {
                let profile = MissionProfile::build(mission, start_depth.unwrap_or(0.0), 0.0)
                    .map_err(|e| ScenarioError::Setup(format!("mission profile: {e}")))?;
                Box::new(move |t| profile.depth_at(t))
            }
            Profile::Setpoint { from, depth, .. } => {
                let (from, depth) = (from.unwrap_or(0.0), *depth);
                Box::new(move |t| if t < 0.0 { from } else { depth })
            }
        })
    }
}

/// One case: profile, daemon parameters, simulator parameters, seed.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// What to fly.
    pub profile: Profile,
    /// Daemon parameters (the ParamStore names: MPC_ALPHA_MODE, REF_LOOKAHEAD_N, ...), applied in
    /// order on top of the defaults.
    pub params: Vec<(String, f64)>,
    /// Simulator parameters (SIM_*, ...) applied to the SimConfig as given (times on the
    /// simulator's clock, which starts at 0 when the rig is built).
    pub sim_params: Vec<(String, f64)>,
    /// A buoyancy step `(newtons, seconds after profile start)`, + down; converted to
    /// SIM_BUOY_STEP / SIM_BUOY_STEP_T on the simulator's clock.
    pub buoyancy_step: Option<(f64, f64)>,
    /// Seed of the simulator (noise, disturbance).
    pub seed: u64,
    /// Seconds holding the start depth in GUIDED before the profile starts (when the profile
    /// has a start depth).
    pub lead_in: f64,
    /// Place the vehicle at the start depth when the rig is built (it still arms, enters GUIDED
    /// and holds there for `lead_in`); false dives from the surface (add ~30 s of lead-in).
    pub place_at_start: bool,
    /// PID baseline only: its targets are z_d(t + `pid_lookahead`) [s], the look-ahead the MPC
    /// has, so the baseline is not judged without the future it could be given.
    pub pid_lookahead: f64,
    /// PID baseline only: rate of its depth targets [Hz].
    pub pid_target_hz: f64,
}

impl Scenario {
    /// A case on the daemon's defaults, seed 1.
    pub fn new(profile: Profile) -> Scenario {
        Scenario {
            profile,
            params: Vec::new(),
            sim_params: Vec::new(),
            buoyancy_step: None,
            seed: 1,
            lead_in: DEFAULT_LEAD_IN_S,
            place_at_start: true,
            pid_lookahead: 0.0,
            pid_target_hz: BASELINE_TARGET_HZ,
        }
    }

    /// The paper's controller: fixed (`scheduled = false`, MPC_ALPHA) or error-scheduled weight,
    /// look-ahead `n` as one point held over the horizon (REF_PREVIEW 0), no online adaptation,
    /// differencing speed estimate (EST_MODE 0), and thrust/slew limits as the only constraints
    /// (MPC_ENVELOPE 0: the paper has no depth envelope), at the paper's 6 Hz with its model (no
    /// lag, no dead time) and alpha = 1. Every parameter the daemon defaults differently is set
    /// explicitly, so the paper cases do not move when the defaults do.
    pub fn paper(profile: Profile, scheduled: bool, n: usize) -> Scenario {
        Scenario::new(profile)
            .param("MPC_TC", 0.166667)
            .param("MPC_P", 80.0)
            .param("MPC_M", 8.0)
            .param("MPC_HORIZON", 0.0)
            .param("MPC_DU_MAX", 4.0)
            .param("MPC_MODEL", 0.0)
            .param("MDL_LAG", 0.0)
            .param("MDL_DELAY", 0.0)
            .param("MPC_ALPHA", 1.0)
            .param("EST_DIST_NOISE", 1.0)
            .param("MPC_ENVELOPE", 0.0)
            .param("MPC_ALPHA_MODE", if scheduled { 1.0 } else { 0.0 })
            .param("REF_LOOKAHEAD_N", n as f64)
            .param("REF_PREVIEW", 0.0)
            .param("REF_N_ADAPT", 0.0)
            .param("EST_MODE", 0.0)
    }

    /// Adds (or overrides, being later) a daemon parameter.
    pub fn param(mut self, name: &str, value: f64) -> Scenario {
        self.params.push((name.to_string(), value));
        self
    }

    /// Adds a simulator parameter.
    pub fn sim_param(mut self, name: &str, value: f64) -> Scenario {
        self.sim_params.push((name.to_string(), value));
        self
    }

    /// Sets the seed.
    pub fn seed(mut self, seed: u64) -> Scenario {
        self.seed = seed;
        self
    }

    /// A buoyancy step of `newtons` (+ down) `at` seconds after profile start.
    pub fn buoyancy_step(mut self, newtons: f64, at: f64) -> Scenario {
        self.buoyancy_step = Some((newtons, at));
        self
    }

    /// The daemon parameter store of this case (validated).
    pub fn param_store(&self) -> Result<ParamStore, ScenarioError> {
        let mut store = ParamStore::new();
        for (name, value) in &self.params {
            store
                .set(name, *value)
                .map_err(|e| ScenarioError::Param(format!("{name}={value}: {e}")))?;
        }
        Ok(store)
    }

    /// Simulator clock time of profile start, as the rig schedules it.
    pub fn profile_start_sim_time(&self) -> f64 {
        let lead = if self.profile.start_depth().is_some() {
            self.lead_in.max(0.0)
        } else {
            0.0
        };
        PRE_ARM_S + ARM_S + lead
    }

    /// The simulator configuration of this case (validated).
    pub fn sim_config(&self) -> Result<SimConfig, ScenarioError> {
        let mut cfg = SimConfig::new(self.seed);
        if self.place_at_start {
            if let Some(z) = self.profile.start_depth() {
                cfg.initial.z = z;
            }
        }
        let sim_err = |name: &str, value: f64, e: &dyn std::fmt::Display| {
            ScenarioError::Param(format!("{name}={value}: {e}"))
        };
        for (name, value) in &self.sim_params {
            cfg.set_param(name, *value)
                .map_err(|e| sim_err(name, *value, &e))?;
        }
        if let Some((newtons, at)) = self.buoyancy_step {
            let t = self.profile_start_sim_time() + at;
            cfg.set_param("SIM_BUOY_STEP", newtons)
                .map_err(|e| sim_err("SIM_BUOY_STEP", newtons, &e))?;
            cfg.set_param("SIM_BUOY_STEP_T", t)
                .map_err(|e| sim_err("SIM_BUOY_STEP_T", t, &e))?;
        }
        Ok(cfg)
    }
}

/// Seconds between ARM and the next step of the rig.
const ARM_S: f64 = 1.0;

/// Why a case could not be flown.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    /// A daemon or simulator parameter was refused.
    #[error("parameter refused: {0}")]
    Param(String),
    /// Arming, a mode change or the mission was refused.
    #[error("{0}")]
    Setup(String),
}

/// A flown case.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioRun {
    /// Control steps from profile start (`t` re-zeroed: 0 = MISSION_START / setpoint sent) to
    /// `duration`. For the PID baseline: one record per target (`pid_target_hz`), `u` the
    /// simulator's thrust force, `alpha` NaN, `n` 0, `mode` "PID", `z_ref` the target sent.
    pub steps: Vec<StepRecord>,
    /// The simulator's true depth [m] at each record.
    pub truth: Vec<f64>,
    /// The true depth in the controlled depth source's frame (truth + that source's constant
    /// offset, noise-free) at each record: what the metrics judge.
    pub tracked: Vec<f64>,
    /// Simulator clock time of profile start [s].
    pub start_sim_time: f64,
    /// Seconds flown from profile start.
    pub duration: f64,
    /// Total simulated seconds including set-up.
    pub sim_seconds: f64,
    /// Control steps from profile start whose QP did not end Optimal (envelope or bounds
    /// infeasible, iteration bound); 0 for the PID baseline.
    pub non_optimal_steps: usize,
}

impl ScenarioRun {
    /// No records yet, from profile start at `start_sim_time`, room for `expected` of them.
    fn starting(start_sim_time: f64, duration: f64, expected: usize) -> ScenarioRun {
        ScenarioRun {
            steps: Vec::with_capacity(expected),
            truth: Vec::with_capacity(expected),
            tracked: Vec::with_capacity(expected),
            start_sim_time,
            duration,
            sim_seconds: start_sim_time,
            non_optimal_steps: 0,
        }
    }

    /// Records `step` at true depth `z`, tracked in a frame `offset` deeper.
    fn record(&mut self, step: StepRecord, z: f64, offset: f64) {
        self.steps.push(step);
        self.truth.push(z);
        self.tracked.push(z + offset);
    }

    /// Times of the records [s from profile start].
    pub fn times(&self) -> Vec<f64> {
        self.steps.iter().map(|s| s.t).collect()
    }

    /// Desired depth z_d of each record.
    pub fn desired(&self) -> Vec<f64> {
        self.steps.iter().map(|s| s.z_d).collect()
    }

    /// Tracking error `tracked - z_d` of each record [m].
    pub fn errors(&self) -> Vec<f64> {
        self.steps
            .iter()
            .zip(&self.tracked)
            .map(|(s, z)| z - s.z_d)
            .collect()
    }

    /// MAE / std / max of `tracked - z_d` for `from <= t <= to` ([`metrics::error_stats`]).
    pub fn error_stats(&self, from: f64, to: f64) -> Option<ErrorStats> {
        metrics::error_stats(&self.times(), &self.tracked, &self.desired(), from, to)
    }

    /// Settling time and overshoot of `step` ([`metrics::step_response`]).
    pub fn step_response(&self, step: &Step) -> StepResponse {
        metrics::step_response(&self.times(), &self.tracked, step)
    }
}

fn gcs_heartbeat() -> MavMessage {
    crate::analysis::gcs_client::heartbeat()
}

fn command(command: MavCmd, p1: f32, p2: f32) -> MavMessage {
    crate::analysis::gcs_client::command(1, command, p1, p2)
}

fn set_mode(custom_mode: u32) -> MavMessage {
    crate::analysis::gcs_client::set_mode(1, custom_mode)
}

fn depth_target(depth: f64) -> MavMessage {
    crate::analysis::gcs_client::depth_target(1, depth)
}

/// Offset of the depth source `DEPTH_SOURCE` selects, as the simulator applies it now (its
/// random datums included: GLOBAL_POSITION_INT's moves at arming).
fn source_offset(store: &ParamStore, sim: &Simulator) -> f64 {
    match store.get("DEPTH_SOURCE").unwrap_or(0.0) as i64 {
        1 => sim.vfr_offset(),
        2 => 0.0,
        3 => sim.ekf_offset(),
        _ => sim.gpi_offset(),
    }
}

/// Advances the rig `seconds`, with a GCS heartbeat every second of simulated time.
fn fly(rig: &mut Lockstep, seconds: f64) {
    let end = rig.time() + seconds;
    while rig.time() < end - 1e-9 {
        rig.gcs_send(&gcs_heartbeat());
        rig.advance(1.0f64.min(end - rig.time()));
        // Nobody reads the GCS side during a case; keep it small.
        rig.take_gcs_messages();
    }
}

/// Flies `case` through the daemon core and the simulator in lockstep. See the module docs.
pub fn run(case: &Scenario) -> Result<ScenarioRun, ScenarioError> {
    let store = case.param_store()?;
    let cfg = case.sim_config()?;
    let mission = case.profile.mission()?;
    let duration = case.profile.duration();
    if !(duration.is_finite() && duration > 0.0) {
        return Err(ScenarioError::Setup(format!("bad duration {duration}")));
    }
    let mut rig = Lockstep::new(store.clone(), cfg);
    if let Some(m) = mission.clone() {
        rig.daemon.load_mission(m);
    }
    fly(&mut rig, PRE_ARM_S);
    rig.gcs_send(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
    fly(&mut rig, ARM_S);
    if !rig.daemon.armed() {
        return Err(ScenarioError::Setup("the vehicle did not arm".to_string()));
    }
    let offset = source_offset(&store, &rig.sim);
    if let Some(start) = case.profile.start_depth() {
        rig.gcs_send(&set_mode(Mode::Guided.custom_mode()));
        if rig.daemon.mode() != Mode::Guided {
            return Err(ScenarioError::Setup("GUIDED refused".to_string()));
        }
        rig.gcs_send(&depth_target(start));
        fly(&mut rig, case.lead_in.max(0.0));
    }
    let _ = rig.daemon.take_steps();
    match &case.profile {
        Profile::Setpoint { depth, .. } => {
            if rig.daemon.mode() != Mode::Guided {
                rig.gcs_send(&set_mode(Mode::Guided.custom_mode()));
            }
            rig.gcs_send(&depth_target(*depth));
            if rig.daemon.mode() != Mode::Guided {
                return Err(ScenarioError::Setup("GUIDED refused".to_string()));
            }
        }
        _ => {
            rig.gcs_send(&command(MavCmd::MAV_CMD_MISSION_START, 0.0, 0.0));
            if rig.daemon.mode() != Mode::Auto {
                return Err(ScenarioError::Setup(format!(
                    "MISSION_START refused ({})",
                    rig.daemon.status_line()
                )));
            }
        }
    }
    let t0 = rig.time();
    let mut run = ScenarioRun::starting(t0, duration, (duration * 6.5) as usize + 16);
    let end = t0 + duration;
    let mut next_beat = t0.floor() + 1.0;
    while rig.time() < end - 1e-9 {
        if rig.time() >= next_beat - 1e-9 {
            rig.gcs_send(&gcs_heartbeat());
            rig.take_gcs_messages();
            next_beat += 1.0;
        }
        rig.advance(TICK.min(end - rig.time()));
        let new = rig.daemon.take_steps();
        if new.is_empty() {
            continue;
        }
        let z = rig.sim.truth().z;
        if rig
            .daemon
            .last_step()
            .is_some_and(|o| o.status != SolveStatus::Optimal)
        {
            run.non_optimal_steps += 1;
        }
        for mut s in new {
            s.t -= t0;
            if s.t < -1e-9 {
                continue;
            }
            run.record(s, z, offset);
        }
    }
    run.sim_seconds = rig.time();
    Ok(run)
}

/// Encodes GCS frames (255/190) straight into a simulator.
struct DirectGcs {
    encoder: FrameEncoder,
    buf: Vec<u8>,
}

impl DirectGcs {
    fn send(&mut self, sim: &mut Simulator, message: &MavMessage) {
        self.buf.clear();
        self.encoder.encode(message, &mut self.buf);
        sim.receive_bytes(&self.buf);
    }
}

/// Flies `case.profile` with the simulator's own PID depth hold (ALT_HOLD), no daemon: the
/// baseline users have today. Daemon parameters of `case` are ignored; simulator parameters,
/// buoyancy step, seed, lead-in and placement apply as in [`run`]; targets are sent at
/// `pid_target_hz` and lead z_d by `pid_lookahead`.
pub fn run_pid_baseline(case: &Scenario) -> Result<ScenarioRun, ScenarioError> {
    let cfg = case.sim_config()?;
    let desired = case.profile.desired_fn()?;
    let duration = case.profile.duration();
    if !(duration.is_finite() && duration > 0.0) {
        return Err(ScenarioError::Setup(format!("bad duration {duration}")));
    }
    let (lookahead, rate) = (case.pid_lookahead, case.pid_target_hz);
    if !(lookahead.is_finite() && lookahead >= 0.0 && rate.is_finite() && rate > 0.0) {
        return Err(ScenarioError::Setup(format!(
            "bad PID look-ahead {lookahead} s or target rate {rate} Hz"
        )));
    }
    let mut sim = Simulator::new(cfg);
    // ALT_HOLD holds the EKF frame.
    let offset = sim.ekf_offset();
    let mut gcs = DirectGcs {
        encoder: FrameEncoder::new(255, 190),
        buf: Vec::new(),
    };
    let stick = MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
        z: 500,
        target: 1,
        ..Default::default()
    });
    // Helper: advance `seconds` with heartbeat 1 Hz, sticks 10 Hz, and `target(t)` at the rate.
    let target_period = 1.0 / rate;
    let mut out = Vec::new();
    let mut run_for = |sim: &mut Simulator,
                       gcs: &mut DirectGcs,
                       seconds: f64,
                       t0: Option<f64>,
                       record: &mut dyn FnMut(&Simulator, f64, f64, f64)| {
        let end = sim.time_s() + seconds;
        let mut next_beat = sim.time_s();
        let mut next_stick = sim.time_s();
        let mut next_target = sim.time_s();
        while sim.time_s() < end - 1e-9 {
            let now = sim.time_s();
            if now >= next_beat - 1e-9 {
                gcs.send(sim, &gcs_heartbeat());
                next_beat += 1.0;
            }
            if now >= next_stick - 1e-9 {
                gcs.send(sim, &stick);
                next_stick += 0.1;
            }
            if let Some(t0) = t0 {
                if now >= next_target - 1e-9 {
                    let t = now - t0;
                    let z_d = desired(t);
                    gcs.send(sim, &depth_target(desired(t + lookahead)));
                    record(sim, t, z_d, desired(t + lookahead));
                    next_target += target_period;
                }
            }
            let dt = 0.0025f64.min(end - now).max(1e-6);
            sim.advance(dt);
            out.clear();
            sim.drain_output_into(&mut out);
        }
    };
    let mut ignore = |_: &Simulator, _: f64, _: f64, _: f64| {};
    run_for(&mut sim, &mut gcs, PRE_ARM_S, None, &mut ignore);
    gcs.send(
        &mut sim,
        &command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0),
    );
    gcs.send(&mut sim, &set_mode(modes::ALT_HOLD));
    if !sim.armed() || sim.mode() != modes::ALT_HOLD {
        return Err(ScenarioError::Setup(
            "simulator refused ARM or ALT_HOLD".to_string(),
        ));
    }
    run_for(&mut sim, &mut gcs, ARM_S, None, &mut ignore);
    if let Some(start) = case.profile.start_depth() {
        gcs.send(&mut sim, &depth_target(start));
        run_for(&mut sim, &mut gcs, case.lead_in.max(0.0), None, &mut ignore);
    }
    let t0 = sim.time_s();
    let mut run = ScenarioRun::starting(t0, duration, (duration * rate) as usize + 8);
    let mut record = |sim: &Simulator, t: f64, z_d: f64, z_ref: f64| {
        let step = StepRecord {
            t,
            depth: sim.depth_reading().depth + offset,
            speed: sim.depth_reading().speed,
            z_d,
            z_ref,
            u: sim.thrust_force(),
            alpha: f64::NAN,
            n: 0,
            solve_us: 0.0,
            mode: "PID",
        };
        run.record(step, sim.truth().z, offset);
    };
    run_for(&mut sim, &mut gcs, duration, Some(t0), &mut record);
    run.sim_seconds = sim.time_s();
    Ok(run)
}

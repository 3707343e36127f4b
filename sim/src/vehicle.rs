//! The simulated ArduSub vehicle with its lockstep API: the caller advances simulated time and
//! exchanges real encoded MAVLink frames in memory. No sockets, no clocks.
//!
//! Timing: physics runs in fixed ticks of 2.5 ms (RK4 at 400 Hz); the depth sensor, disturbance,
//! ALT_HOLD controller and failsafes run at 100 Hz; telemetry streams are scheduled on the tick
//! grid. [`Simulator::advance`] accumulates requested time and runs every whole tick it covers,
//! so any sequence of `advance` calls with the same total gives the same result. Incoming bytes
//! act at the current simulation time, between ticks. The same seed and the same inputs (bytes
//! and advance calls, in the same order) give byte-identical output.

// SET_MODE and REQUEST_DATA_STREAM are deprecated in MAVLink but ArduSub and its clients use them.
#![allow(deprecated)]

use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavDataStream, MavMessage, MavModeFlag, MavParamType,
    MavProtocolCapability, MavResult, MavSeverity, MavState, MavSysStatusSensor, MavType,
    PositionTargetTypemask, SubMode, ATTITUDE_DATA, AUTOPILOT_VERSION_DATA, COMMAND_ACK_DATA,
    GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, MESSAGE_INTERVAL_DATA,
    MISSION_COUNT_DATA, NAMED_VALUE_FLOAT_DATA, PARAM_VALUE_DATA, SCALED_PRESSURE2_DATA,
    STATUSTEXT_DATA, SYS_STATUS_DATA, VFR_HUD_DATA,
};
use mavlink::MessageData;
use mavlink::{MavHeader, MavlinkVersion};

use crate::althold::{pilot_climb_request, AltHold, AltHoldGains, SpeedObserver};
use crate::environment::{pressure_at_depth, Disturbance};
use crate::faults::{in_window, Fault, FaultError};
use crate::params::{param_table, ParamError, ParamId, ParamKind, Params, PARAM_COUNT};
use crate::plant::{HeaveParams, HeaveState};
use crate::sensors::{DepthReading, DepthSensor, SampleFaults, SensorParams, SENSOR_HZ};
use crate::thrusters::{lag_factor, manual_z_to_output, ThrusterParams, Thrusters};
use depthpilot_link::{FrameEncoder, FrameParser, Parsed};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Physics tick [us] (400 Hz RK4).
pub const TICK_US: u64 = 2_500;
/// Sensor / control period [us] (100 Hz).
const SENSOR_US: u64 = 1_000_000 / SENSOR_HZ as u64;
/// Fastest telemetry stream [us] (100 Hz, the sensor rate).
const MIN_INTERVAL_US: u64 = SENSOR_US;
/// Component id of the autopilot.
pub const COMPID: u8 = 1;

/// ArduSub custom mode numbers the simulator flies.
pub mod modes {
    use mavlink::dialects::ardupilotmega::SubMode;

    /// STABILIZE: vertical thrust passthrough like MANUAL (attitude is not simulated).
    pub const STABILIZE: u32 = SubMode::SUB_MODE_STABILIZE as u32;
    /// ALT_HOLD ("Depth Hold"): the PID depth hold of [`crate::althold`].
    pub const ALT_HOLD: u32 = SubMode::SUB_MODE_ALT_HOLD as u32;
    /// SURFACE: climb at `PILOT_SPEED_UP` to the surface, pilot ignored.
    pub const SURFACE: u32 = SubMode::SUB_MODE_SURFACE as u32;
    /// MANUAL: pilot thrust passthrough.
    pub const MANUAL: u32 = SubMode::SUB_MODE_MANUAL as u32;
}

/// ArduSub modes that exist but are not simulated (they need a position estimate): FAILED.
const KNOWN_UNSIMULATED_MODES: [u32; 7] = [
    SubMode::SUB_MODE_ACRO as u32,
    SubMode::SUB_MODE_AUTO as u32,
    SubMode::SUB_MODE_GUIDED as u32,
    SubMode::SUB_MODE_CIRCLE as u32,
    SubMode::SUB_MODE_POSHOLD as u32,
    SubMode::SUB_MODE_MOTORDETECT as u32,
    SubMode::SUB_MODE_SURFTRAK as u32,
];

/// The vehicles the simulator has presets for (`depthpilot-sim --vehicle NAME`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimVehicle {
    /// The paper's UVIC-I (the parameter table's defaults).
    UvicI,
    /// A BlueROV2-class vehicle: ArduSub SITL's `vectored` frame, fitted to its MANUAL logs.
    BlueRov2,
}

/// BlueROV2 preset. Thrust, deadband and curve are ArduSub's SITL submarine: two vertical
/// thrusters of 51.48 N * o|o|, o = (pwm - 1500)/400, nothing for 1475 < pwm < 1525. Mass, drag,
/// buoyancy and lag are fitted to SITL's MANUAL PRBS log in its LOCAL_POSITION_NED frame: drag
/// and buoyancy give its two steady speeds, mass, lag and sensor delay the depth change over
/// each 1-4 s hold (15 mm RMS, tests/bluerov2_plant.rs).
const BLUEROV2_PRESET: [(&str, f64); 12] = [
    ("SIM_MZ", 5.5),
    ("SIM_F", 0.0),
    ("SIM_FQ", -66.0),
    ("SIM_THR_MAX", 102.96),
    ("SIM_THR_TAU", 0.05),
    ("SIM_THR_DB", 0.0625),
    ("SIM_THR_CURVE", 1.0),
    ("SIM_BUOY", -0.6),
    ("SIM_DIST_SIGMA", 0.1),
    ("SIM_DEPTH_DELAY", 0.1),
    ("SIM_OFS_VFR", 0.12),
    ("SIM_OFS_RND", 0.05),
];

impl SimVehicle {
    /// All presets, for `--help`.
    pub const ALL: [SimVehicle; 2] = [SimVehicle::UvicI, SimVehicle::BlueRov2];

    /// The name `--vehicle` takes.
    pub fn name(self) -> &'static str {
        match self {
            SimVehicle::UvicI => "uvic",
            SimVehicle::BlueRov2 => "bluerov2",
        }
    }

    /// The preset of `name` (`uvic`, `bluerov2`).
    pub fn from_name(name: &str) -> Option<SimVehicle> {
        Self::ALL.into_iter().find(|v| v.name() == name)
    }

    /// Parameter values that differ from the table's defaults.
    pub fn preset(self) -> &'static [(&'static str, f64)] {
        match self {
            SimVehicle::UvicI => &[],
            SimVehicle::BlueRov2 => &BLUEROV2_PRESET,
        }
    }
}

/// Everything needed to build a [`Simulator`].
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Seed of every random process (disturbance, sensor noise, spikes).
    pub seed: u64,
    /// Initial plant state (default: at rest at the surface).
    pub initial: HeaveState,
    params: Params,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self::new(0)
    }
}

impl SimConfig {
    /// Defaults with the given seed.
    pub fn new(seed: u64) -> Self {
        Self {
            seed,
            initial: HeaveState::default(),
            params: Params::default(),
        }
    }

    /// Defaults of `vehicle` with the given seed; `set_param` may change any of them after.
    pub fn for_vehicle(seed: u64, vehicle: SimVehicle) -> Self {
        let mut cfg = Self::new(seed);
        cfg.apply_vehicle(vehicle);
        cfg
    }

    /// Sets the parameters of `vehicle`'s preset (the others keep their values).
    pub fn apply_vehicle(&mut self, vehicle: SimVehicle) {
        for (name, value) in vehicle.preset() {
            let set = self.params.set_by_name(name, *value);
            debug_assert!(set.is_ok(), "preset {name}: {set:?}");
        }
    }

    /// Sets a parameter of [`crate::param_table`] (validated; on error nothing changes).
    pub fn set_param(&mut self, name: &str, value: f64) -> Result<(), ParamError> {
        self.params.set_by_name(name, value).map(|_| ())
    }

    /// Current value of a parameter.
    pub fn param(&self, name: &str) -> Option<f64> {
        self.params.get_by_name(name)
    }

    /// All parameter values.
    pub fn params(&self) -> &Params {
        &self.params
    }
}

/// Telemetry messages the vehicle streams, in emission order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum StreamMsg {
    Heartbeat,
    SysStatus,
    Attitude,
    GlobalPositionInt,
    LocalPositionNed,
    VfrHud,
    ScaledPressure2,
    PilotGain,
}

/// (message, MAVLink id, default interval us, MAV_DATA_STREAM group). Defaults as ArduSub's
/// stream rates: HEARTBEAT 1 Hz, SYS_STATUS 2 Hz (EXTENDED_STATUS), ATTITUDE 10 Hz (EXTRA1),
/// GLOBAL_POSITION_INT / LOCAL_POSITION_NED 3 Hz (POSITION), VFR_HUD 10 Hz (EXTRA2),
/// SCALED_PRESSURE2 2 Hz (RAW_SENSORS), NAMED_VALUE_FLOAT PilotGain 1 Hz (EXTRA3).
const STREAMS: [(StreamMsg, u32, u64, u8); 8] = [
    (StreamMsg::Heartbeat, HEARTBEAT_DATA::ID, 1_000_000, 255),
    (StreamMsg::SysStatus, SYS_STATUS_DATA::ID, 500_000, 2),
    (StreamMsg::Attitude, ATTITUDE_DATA::ID, 100_000, 10),
    (
        StreamMsg::GlobalPositionInt,
        GLOBAL_POSITION_INT_DATA::ID,
        333_333,
        6,
    ),
    (
        StreamMsg::LocalPositionNed,
        LOCAL_POSITION_NED_DATA::ID,
        333_333,
        6,
    ),
    (StreamMsg::VfrHud, VFR_HUD_DATA::ID, 100_000, 11),
    (
        StreamMsg::ScaledPressure2,
        SCALED_PRESSURE2_DATA::ID,
        500_000,
        1,
    ),
    (
        StreamMsg::PilotGain,
        NAMED_VALUE_FLOAT_DATA::ID,
        1_000_000,
        12,
    ),
];

#[derive(Debug, Clone, Copy, PartialEq)]
struct Stream {
    interval_us: Option<u64>,
    next_due_us: u64,
}

/// The simulated vehicle.
#[derive(Debug, Clone)]
pub struct Simulator {
    seed: u64,
    params: Params,
    plant: HeaveParams,
    thr_params: ThrusterParams,
    lag: f64,
    sensor_params: SensorParams,
    gains: AltHoldGains,

    state: HeaveState,
    /// Simulation time since construction [us] (monotonic; a reboot does not reset it).
    t_us: u64,
    /// `t_us` at the last (re)boot; the vehicle's `time_boot_ms` counts from here.
    boot_us: u64,
    /// Requested but not yet simulated time [us].
    pending_us: f64,

    thrusters: Thrusters,
    disturbance: Disturbance,
    sensor: DepthSensor,
    reading: DepthReading,
    /// ALT_HOLD's speed from the depth samples alone (`SIM_AH_SPD_BW`).
    speed_observer: SpeedObserver,

    armed: bool,
    mode: u32,
    althold: AltHold,
    /// Normalised vertical output commanded to the thrusters, positive UP.
    output: f64,
    pilot_z: i16,
    last_pilot_us: u64,
    pilot_failsafe: bool,
    last_gcs_us: Option<u64>,
    gcs_failsafe: bool,
    last_gcs_warn_us: Option<u64>,

    streams: [Stream; STREAMS.len()],
    parser: FrameParser,
    encoder: FrameEncoder,
    out: Vec<u8>,

    extra_buoyancy: f64,
    /// Draws of the random datum offsets (`SIM_OFS_RND`): a new EKF origin at each boot, a new
    /// home at each arming.
    datum_rng: ChaCha8Rng,
    /// EKF-origin offset in units of `SIM_OFS_RND` (-1..1), drawn at boot.
    ekf_datum: f64,
    /// Home offset of GLOBAL_POSITION_INT.relative_alt in units of `SIM_OFS_RND`, drawn at boot
    /// and at each arming.
    home_datum: f64,
    spike_next: Option<f64>,
    nan_next: bool,
    nan_param_done: bool,
}

fn default_streams(now_us: u64) -> [Stream; STREAMS.len()] {
    STREAMS.map(|(_, _, interval, _)| Stream {
        interval_us: Some(interval),
        next_due_us: now_us,
    })
}

impl Simulator {
    /// A vehicle at `cfg.initial`, disarmed, in MANUAL, booted at time 0.
    pub fn new(cfg: SimConfig) -> Self {
        let initial = HeaveState {
            z: if cfg.initial.z.is_finite() {
                cfg.initial.z.max(0.0)
            } else {
                0.0
            },
            v: if cfg.initial.v.is_finite() {
                cfg.initial.v
            } else {
                0.0
            },
        };
        let sigma = cfg.params.get(ParamId::SIM_DIST_SIGMA);
        let mut sim = Self {
            seed: cfg.seed,
            params: cfg.params,
            plant: HeaveParams::default(),
            thr_params: ThrusterParams::default(),
            lag: 1.0,
            sensor_params: SensorParams {
                noise: 0.0,
                quant: 0.0,
                delay: 0.0,
                spike_prob: 0.0,
                spike_m: 0.0,
            },
            gains: AltHoldGains {
                pos_p: 0.0,
                vel_p: 0.0,
                vel_i: 0.0,
                vel_imax: 0.0,
                speed_up: 0.0,
                speed_down: 0.0,
            },
            state: initial,
            t_us: 0,
            boot_us: 0,
            pending_us: 0.0,
            thrusters: Thrusters::new(),
            disturbance: Disturbance::new(cfg.seed, sigma),
            sensor: DepthSensor::new(cfg.seed, initial.z, initial.v),
            reading: DepthReading {
                depth: initial.z,
                speed: initial.v,
            },
            speed_observer: SpeedObserver::default(),
            armed: false,
            mode: modes::MANUAL,
            althold: AltHold::new(initial.z),
            output: 0.0,
            pilot_z: 500,
            last_pilot_us: 0,
            pilot_failsafe: false,
            last_gcs_us: None,
            gcs_failsafe: false,
            last_gcs_warn_us: None,
            streams: default_streams(0),
            parser: FrameParser::new(),
            // Source ids are given per frame (`MAV_SYSID` may change): see `send`.
            encoder: FrameEncoder::new(1, COMPID),
            out: Vec::with_capacity(4096),
            extra_buoyancy: 0.0,
            // Its own stream, so the datum draws leave the noise and disturbance sequences alone.
            datum_rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x6461_7475_6d00_0000),
            ekf_datum: 0.0,
            home_datum: 0.0,
            spike_next: None,
            nan_next: false,
            nan_param_done: false,
        };
        sim.apply_params();
        sim.draw_boot_datums();
        sim
    }

    fn draw_boot_datums(&mut self) {
        self.ekf_datum = self.datum_rng.gen_range(-1.0..=1.0);
        self.home_datum = self.datum_rng.gen_range(-1.0..=1.0);
    }

    /// Offset [m, + deeper] of LOCAL_POSITION_NED.z (the EKF frame, which ALT_HOLD controls)
    /// from the depth sensor reading: `SIM_OFS_GPI` plus this boot's random EKF origin.
    pub fn ekf_offset(&self) -> f64 {
        self.params.get(ParamId::SIM_OFS_GPI)
            + self.ekf_datum * self.params.get(ParamId::SIM_OFS_RND)
    }

    /// Offset [m, + deeper] of GLOBAL_POSITION_INT.relative_alt from the depth sensor reading:
    /// the EKF offset plus the random home offset of the last arming (or boot).
    pub fn gpi_offset(&self) -> f64 {
        self.ekf_offset() + self.home_datum * self.params.get(ParamId::SIM_OFS_RND)
    }

    /// Offset [m, + deeper] of VFR_HUD.alt from the depth sensor reading.
    pub fn vfr_offset(&self) -> f64 {
        self.params.get(ParamId::SIM_OFS_VFR)
    }

    // ------------------------------------------------------------------ lockstep API

    /// Simulation time since the simulator was created [s] (whole ticks only; monotonic, not
    /// reset by [`Simulator::reboot`]). Fault times (`SIM_*_T`) use this clock.
    pub fn time_s(&self) -> f64 {
        self.t_us as f64 * 1e-6
    }

    /// The vehicle's boot clock as sent in `time_boot_ms` (reset by [`Simulator::reboot`]).
    pub fn time_boot_ms(&self) -> u32 {
        ((self.t_us - self.boot_us) / 1000) as u32
    }

    /// Feeds raw bytes from the pilot/GCS side: MAVLink 1 and 2 frames in any chunking; partial
    /// frames are kept for the next call, garbage and bad checksums are skipped. Replies (acks,
    /// param values) are queued for [`Simulator::drain_output`]. Ignored while the link is closed.
    pub fn receive_bytes(&mut self, bytes: &[u8]) {
        if !self.link_up() {
            // Closed: whatever was half-received is gone too.
            self.parser.clear();
            return;
        }
        self.parser.push(bytes);
        while let Some(parsed) = self.parser.next_parsed() {
            self.handle_incoming(parsed);
        }
    }

    /// Runs physics, sensors, control, failsafes and telemetry for `dt` more simulated seconds.
    /// Non-finite or non-positive `dt` is ignored.
    pub fn advance(&mut self, dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        self.pending_us += dt * 1e6;
        // Half a microsecond of slack so that e.g. 0.0025 s still runs one tick.
        while self.pending_us + 0.5 >= TICK_US as f64 {
            self.pending_us -= TICK_US as f64;
            self.tick();
        }
    }

    /// Encoded MAVLink 2 frames produced since the last drain, in order.
    pub fn drain_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.out)
    }

    /// Appends the pending output to `buf` (no allocation when `buf` has room).
    pub fn drain_output_into(&mut self, buf: &mut Vec<u8>) {
        buf.extend_from_slice(&self.out);
        self.out.clear();
    }

    /// Ground truth of the plant.
    pub fn truth(&self) -> HeaveState {
        self.state
    }

    /// Injects a fault at the current time (see [`Fault`]); refused values change nothing.
    pub fn inject(&mut self, fault: Fault) -> Result<(), FaultError> {
        let now = self.time_s();
        let window = |p: &mut Params, t: ParamId, len: ParamId, d: f64| {
            if !(d.is_finite() && d >= 0.0) {
                return Err(FaultError::BadValue);
            }
            p.set(t, now).map_err(|_| FaultError::BadValue)?;
            p.set(len, d).map_err(|_| FaultError::BadValue)
        };
        match fault {
            Fault::TelemetryDropout { duration_s } => window(
                &mut self.params,
                ParamId::SIM_DROP_T,
                ParamId::SIM_DROP_LEN,
                duration_s,
            )?,
            Fault::FreezeDepth { duration_s } => window(
                &mut self.params,
                ParamId::SIM_FRZ_T,
                ParamId::SIM_FRZ_LEN,
                duration_s,
            )?,
            Fault::LinkClosed { duration_s } => {
                window(
                    &mut self.params,
                    ParamId::SIM_LINK_T,
                    ParamId::SIM_LINK_LEN,
                    duration_s,
                )?;
                self.restart();
            }
            Fault::DepthSpike { metres } => {
                if !metres.is_finite() {
                    return Err(FaultError::BadValue);
                }
                self.spike_next = Some(metres);
            }
            Fault::NanDepth => self.nan_next = true,
            Fault::FailThruster(n) => {
                if n > 4 {
                    return Err(FaultError::BadThruster(n));
                }
                self.params
                    .set(ParamId::SIM_THR_FAIL, f64::from(n))
                    .map_err(|_| FaultError::BadThruster(n))?;
                self.params
                    .set(ParamId::SIM_THR_FAIL_T, now)
                    .map_err(|_| FaultError::BadValue)?;
                self.update_thruster_failure();
            }
            Fault::BuoyancyStep { newtons } => {
                if !newtons.is_finite() {
                    return Err(FaultError::BadValue);
                }
                self.extra_buoyancy += newtons;
            }
        }
        Ok(())
    }

    /// The link closed and reopened at once: partial input and unsent output are lost; the
    /// vehicle keeps flying, armed state, mode and clocks are unchanged (as when a TCP client of
    /// ArduSub SITL reconnects).
    pub fn restart(&mut self) {
        self.parser.clear();
        self.out.clear();
    }

    /// Autopilot reboot: `time_boot_ms` starts again at 0, disarmed, MANUAL, default stream rates,
    /// failsafes cleared, sequence numbers from 0; parameters are kept (they live in EEPROM) and
    /// the water keeps moving the vehicle (plant, thrusters spin down). Link buffers are cleared.
    pub fn reboot(&mut self) {
        self.reboot_keeping_output();
        self.out.clear();
    }

    /// Reboot that keeps already queued output (the COMMAND_ACK of a reboot command goes out).
    fn reboot_keeping_output(&mut self) {
        self.boot_us = self.t_us;
        self.draw_boot_datums();
        self.armed = false;
        self.mode = modes::MANUAL;
        self.pilot_z = 500;
        self.pilot_failsafe = false;
        self.last_pilot_us = self.t_us;
        self.last_gcs_us = None;
        self.gcs_failsafe = false;
        self.last_gcs_warn_us = None;
        self.streams = default_streams(self.t_us);
        self.encoder = FrameEncoder::new(1, COMPID);
        self.parser.clear();
        self.update_output();
    }

    /// False while a link-closed window (`SIM_LINK_*` or [`Fault::LinkClosed`]) is active: the
    /// binary should close its socket and stop accepting; input and output are dropped meanwhile.
    pub fn link_up(&self) -> bool {
        !in_window(
            self.time_s(),
            self.params.get(ParamId::SIM_LINK_T),
            self.params.get(ParamId::SIM_LINK_LEN),
        )
    }

    // ------------------------------------------------------------------ inspection

    /// Sets a parameter locally (as PARAM_SET would, without the echo).
    pub fn set_param(&mut self, name: &str, value: f64) -> Result<(), ParamError> {
        let index = self.params.set_by_name(name, value)?;
        self.after_param_change(index);
        Ok(())
    }

    /// Current value of a parameter.
    pub fn param(&self, name: &str) -> Option<f64> {
        self.params.get_by_name(name)
    }

    /// All parameter values.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The seed the simulator was built with.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Whether the motors are armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Current ArduSub custom mode (see [`modes`]).
    pub fn mode(&self) -> u32 {
        self.mode
    }

    /// MAVLink system id of the vehicle (`MAV_SYSID`).
    pub fn sysid(&self) -> u8 {
        self.params.get(ParamId::MAV_SYSID) as u8
    }

    /// Normalised vertical output commanded to the thrusters (-1..1, positive UP).
    pub fn output_command(&self) -> f64 {
        self.output
    }

    /// Actual (lagged) thruster force [N, + down].
    pub fn thrust_force(&self) -> f64 {
        self.thrusters.force_down()
    }

    /// Buoyancy offset in effect [N, + down].
    pub fn buoyancy_force(&self) -> f64 {
        let step = if self.time_s() >= self.params.get(ParamId::SIM_BUOY_STEP_T) {
            self.params.get(ParamId::SIM_BUOY_STEP)
        } else {
            0.0
        };
        self.params.get(ParamId::SIM_BUOY) + step + self.extra_buoyancy
    }

    /// Random disturbance force [N, + down].
    pub fn disturbance_force(&self) -> f64 {
        self.disturbance.force()
    }

    /// Latest depth sensor reading (before per-source offsets).
    pub fn depth_reading(&self) -> DepthReading {
        self.reading
    }

    /// Whether the pilot-input failsafe is latched.
    pub fn pilot_failsafe(&self) -> bool {
        self.pilot_failsafe
    }

    /// Whether the GCS failsafe is latched.
    pub fn gcs_failsafe(&self) -> bool {
        self.gcs_failsafe
    }

    /// ALT_HOLD depth target [m, + down] (meaningful in ALT_HOLD / SURFACE).
    pub fn althold_target(&self) -> f64 {
        self.althold.target
    }

    /// Thruster parameters in effect (for a pilot-side thrust map).
    pub fn thruster_params(&self) -> ThrusterParams {
        self.thr_params
    }

    // ------------------------------------------------------------------ physics

    fn tick(&mut self) {
        let dt = TICK_US as f64 * 1e-6;
        let force = self.thrusters.force_down() + self.buoyancy_force() + self.disturbance.force();
        let mut s = self.plant.rk4_step(self.state, force, dt);
        // The surface: a floating vehicle cannot rise above it.
        if s.z < 0.0 {
            s.z = 0.0;
            s.v = s.v.max(0.0);
        }
        let bottom = self.params.get(ParamId::SIM_BOTTOM);
        if s.z > bottom {
            s.z = bottom;
            s.v = s.v.min(0.0);
        }
        self.state = s;
        self.thrusters.step(self.output, &self.thr_params, self.lag);
        self.t_us += TICK_US;
        if self.t_us.is_multiple_of(SENSOR_US) {
            self.sensor_tick();
        }
        self.emit_due_streams();
    }

    fn sensor_tick(&mut self) {
        let now = self.time_s();
        let dt = SENSOR_US as f64 * 1e-6;
        self.disturbance.step(
            dt,
            self.params.get(ParamId::SIM_DIST_SIGMA),
            self.params.get(ParamId::SIM_DIST_TAU),
        );
        let nan_t = self.params.get(ParamId::SIM_NAN_T);
        let nan_from_param = nan_t >= 0.0 && now >= nan_t && !self.nan_param_done;
        if nan_from_param {
            self.nan_param_done = true;
        }
        let faults = SampleFaults {
            frozen: in_window(
                now,
                self.params.get(ParamId::SIM_FRZ_T),
                self.params.get(ParamId::SIM_FRZ_LEN),
            ),
            nan: self.nan_next || nan_from_param,
            offset: self.spike_next.take().unwrap_or(0.0),
        };
        self.nan_next = false;
        self.reading = self
            .sensor
            .sample(self.state.z, self.state.v, &self.sensor_params, faults);
        self.speed_observer.update(
            self.reading.depth,
            SENSOR_US as f64 * 1e-6,
            self.params.get(ParamId::SIM_AH_SPD_BW),
        );
        self.update_thruster_failure();
        self.failsafe_checks();
        self.compute_output(true);
    }

    fn update_thruster_failure(&mut self) {
        let n = self.params.get(ParamId::SIM_THR_FAIL) as usize;
        let active = n > 0 && self.time_s() >= self.params.get(ParamId::SIM_THR_FAIL_T);
        let want = if active { Some(n - 1) } else { None };
        if self.thrusters.failed() != want {
            self.thrusters.set_failed(want);
        }
    }

    /// Recomputes the thruster command from mode, arming and pilot input. The depth controllers
    /// (ALT_HOLD, SURFACE) only step on the 100 Hz control tick (`control_tick`); between ticks
    /// they keep their last output.
    fn update_output(&mut self) {
        self.compute_output(false);
    }

    fn compute_output(&mut self, control_tick: bool) {
        if !self.armed {
            self.output = 0.0;
            return;
        }
        if !control_tick && matches!(self.mode, modes::ALT_HOLD | modes::SURFACE) {
            return;
        }
        // ArduSub scales the throttle channel by both gains in every mode.
        let gain = self.params.get(ParamId::JS_GAIN) * self.params.get(ParamId::JS_THR_GAIN);
        let depth = self.reading.depth + self.ekf_offset();
        let dt = SENSOR_US as f64 * 1e-6;
        let bottom = self.params.get(ParamId::SIM_BOTTOM);
        let speed = if self.params.get(ParamId::SIM_AH_SPD_BW) > 0.0 {
            self.speed_observer.speed()
        } else {
            self.reading.speed
        };
        self.output = match self.mode {
            modes::ALT_HOLD => {
                let request = pilot_climb_request(
                    self.pilot_z,
                    gain,
                    self.params.get(ParamId::THR_DZ),
                    self.gains.speed_up,
                    self.gains.speed_down,
                );
                -self
                    .althold
                    .step(depth, speed, request, dt, &self.gains, bottom)
            }
            modes::SURFACE => {
                let request = Some(-self.gains.speed_up);
                -self
                    .althold
                    .step(depth, speed, request, dt, &self.gains, bottom)
            }
            _ => manual_z_to_output(self.pilot_z, gain),
        };
    }

    fn failsafe_checks(&mut self) {
        let now = self.t_us;
        // Pilot input (ArduSub failsafe_pilot_input_check), while armed.
        let action = self.params.get(ParamId::FS_PILOT_INPUT) as u8;
        let timeout_us = (self.params.get(ParamId::FS_PILOT_TIMEOUT) * 1e6) as u64;
        if self.armed
            && action != 0
            && now.saturating_sub(self.last_pilot_us) >= timeout_us
            && !self.pilot_failsafe
        {
            self.pilot_failsafe = true;
            self.pilot_z = 500;
            self.status_text(MavSeverity::MAV_SEVERITY_CRITICAL, "Lost manual control");
            if action == 2 {
                self.set_armed(false);
            }
        }
        // GCS heartbeat (ArduSub failsafe_gcs_check): only after a GCS has been seen.
        let action = self.params.get(ParamId::FS_GCS_ENABLE) as u8;
        let Some(last) = self.last_gcs_us else {
            return;
        };
        if action == 0 {
            self.gcs_failsafe = false;
            return;
        }
        let timeout_us = (self.params.get(ParamId::FS_GCS_TIMEOUT) * 1e6) as u64;
        if now.saturating_sub(last) < timeout_us {
            self.gcs_failsafe = false;
            return;
        }
        let warn_due = self
            .last_gcs_warn_us
            .is_none_or(|w| now.saturating_sub(w) > 30_000_000);
        if warn_due {
            self.last_gcs_warn_us = Some(now);
            let text = format!(
                "MYGCS: {}, heartbeat lost",
                self.params.get(ParamId::MAV_GCS_SYSID) as u8
            );
            self.status_text(MavSeverity::MAV_SEVERITY_WARNING, &text);
        }
        if self.gcs_failsafe {
            return;
        }
        self.gcs_failsafe = true;
        match action {
            2 => self.set_armed(false),
            3 if self.armed => {
                self.set_mode(modes::ALT_HOLD);
            }
            4 if self.armed => {
                self.set_mode(modes::SURFACE);
            }
            _ => {}
        }
    }

    fn apply_params(&mut self) {
        let p = &self.params;
        self.plant = HeaveParams {
            m_z: p.get(ParamId::SIM_MZ),
            f: p.get(ParamId::SIM_F),
            f_q: p.get(ParamId::SIM_FQ),
        };
        self.thr_params = ThrusterParams {
            max_force: p.get(ParamId::SIM_THR_MAX),
            tau: p.get(ParamId::SIM_THR_TAU),
            deadband: p.get(ParamId::SIM_THR_DB),
            quadratic: p.get(ParamId::SIM_THR_CURVE) != 0.0,
        };
        self.lag = lag_factor(TICK_US as f64 * 1e-6, self.thr_params.tau);
        self.sensor_params = SensorParams {
            noise: p.get(ParamId::SIM_DEPTH_NOISE),
            quant: p.get(ParamId::SIM_DEPTH_QUANT),
            delay: p.get(ParamId::SIM_DEPTH_DELAY),
            spike_prob: (p.get(ParamId::SIM_SPIKE_RATE) / f64::from(SENSOR_HZ)).min(1.0),
            spike_m: p.get(ParamId::SIM_SPIKE_M),
        };
        let up = p.get(ParamId::PILOT_SPEED_UP) * 0.01;
        let dn = p.get(ParamId::PILOT_SPEED_DN) * 0.01;
        self.gains = AltHoldGains {
            pos_p: p.get(ParamId::SIM_AH_POS_P),
            vel_p: p.get(ParamId::SIM_AH_VEL_P),
            vel_i: p.get(ParamId::SIM_AH_VEL_I),
            vel_imax: p.get(ParamId::SIM_AH_VEL_IMAX),
            speed_up: up,
            speed_down: if dn > 0.0 { dn } else { up },
        };
    }

    fn after_param_change(&mut self, index: usize) {
        if index == ParamId::SIM_NAN_T as usize {
            self.nan_param_done = false;
        }
        self.apply_params();
        self.update_thruster_failure();
        if index == ParamId::JS_GAIN as usize || index == ParamId::JS_THR_GAIN as usize {
            self.update_output();
        }
    }

    // ------------------------------------------------------------------ state changes

    fn set_armed(&mut self, arm: bool) {
        if self.armed == arm {
            return;
        }
        self.armed = arm;
        if arm {
            // The pilot-input timer starts at arming, so arming without a joystick gets a grace.
            self.last_pilot_us = self.t_us;
            self.pilot_failsafe = false;
            // ArduSub sets home at arming: relative_alt gets a new datum.
            self.home_datum = self.datum_rng.gen_range(-1.0..=1.0);
            self.althold = AltHold::new(self.reading.depth + self.ekf_offset());
            self.status_text(MavSeverity::MAV_SEVERITY_INFO, "Arming motors");
        } else {
            self.status_text(MavSeverity::MAV_SEVERITY_INFO, "Disarming motors");
        }
        self.update_output();
        self.send_heartbeat();
    }

    /// Result of a mode request (heartbeat sent at once on success).
    fn set_mode(&mut self, mode: u32) -> MavResult {
        match mode {
            modes::STABILIZE | modes::ALT_HOLD | modes::SURFACE | modes::MANUAL => {
                if mode != self.mode && (mode == modes::ALT_HOLD || mode == modes::SURFACE) {
                    let depth = self.reading.depth + self.ekf_offset();
                    self.althold = AltHold::new(depth);
                }
                self.mode = mode;
                self.update_output();
                self.send_heartbeat();
                MavResult::MAV_RESULT_ACCEPTED
            }
            m if KNOWN_UNSIMULATED_MODES.contains(&m) => {
                self.status_text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "Mode change failed: mode requires position",
                );
                MavResult::MAV_RESULT_FAILED
            }
            _ => MavResult::MAV_RESULT_FAILED,
        }
    }

    // ------------------------------------------------------------------ input

    fn handle_incoming(&mut self, parsed: Parsed) {
        match parsed {
            Parsed::Frame(frame) => self.handle_message(frame.header, frame.message),
            // A CRC-valid COMMAND_LONG/INT whose command id the dialect does not know: answer it
            // UNSUPPORTED (other undecodable frames, e.g. a bad enum value, are ignored).
            Parsed::Undecodable(raw) => {
                let Some((command, target_system, target_component)) = raw.command() else {
                    return;
                };
                if !self.addressed(target_system, target_component) {
                    return;
                }
                if self.outgoing_blocked() {
                    self.encoder.skip();
                    return;
                }
                let sysid = self.sysid();
                self.encoder.set_system_id(sysid);
                self.encoder.encode_raw_command_ack(
                    command,
                    MavResult::MAV_RESULT_UNSUPPORTED as u8,
                    (raw.header.system_id as u8, raw.header.component_id),
                    &mut self.out,
                );
            }
        }
    }

    /// Whether a message targeted at (system, component) is for us (0 = broadcast).
    fn addressed(&self, system: u8, component: u8) -> bool {
        (system == 0 || system == self.sysid()) && (component == 0 || component == COMPID)
    }

    fn handle_message(&mut self, header: MavHeader, msg: MavMessage) {
        let gcs = self.params.get(ParamId::MAV_GCS_SYSID) as u32;
        match msg {
            MavMessage::HEARTBEAT(_) if header.system_id == gcs => {
                self.last_gcs_us = Some(self.t_us);
            }
            MavMessage::MANUAL_CONTROL(m) => {
                if header.system_id != gcs || m.target != self.sysid() {
                    return;
                }
                // INT16_MAX marks an invalid axis; anything outside the documented range is bad.
                if !(-1000..=1000).contains(&m.z) {
                    return;
                }
                self.pilot_z = m.z;
                self.last_pilot_us = self.t_us;
                self.last_gcs_us = Some(self.t_us);
                self.pilot_failsafe = false;
                if matches!(self.mode, modes::MANUAL | modes::STABILIZE) {
                    self.update_output();
                }
            }
            MavMessage::COMMAND_LONG(c) => {
                if !self.addressed(c.target_system, c.target_component) {
                    return;
                }
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                self.handle_command(header, c.command, p);
            }
            MavMessage::COMMAND_INT(c) => {
                if !self.addressed(c.target_system, c.target_component) {
                    return;
                }
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                self.handle_command(header, c.command, p);
            }
            MavMessage::SET_MODE(m) => {
                if m.target_system != self.sysid() {
                    return;
                }
                if m.base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
                {
                    // No acknowledgement for SET_MODE, as on ArduSub.
                    let _ = self.set_mode(m.custom_mode);
                }
            }
            MavMessage::PARAM_REQUEST_LIST(m) => {
                if !self.addressed(m.target_system, m.target_component) {
                    return;
                }
                for i in 0..PARAM_COUNT {
                    self.send_param(i);
                }
            }
            MavMessage::PARAM_REQUEST_READ(m) => {
                if !self.addressed(m.target_system, m.target_component) {
                    return;
                }
                let index = if m.param_index >= 0 {
                    Some(m.param_index as usize).filter(|&i| i < PARAM_COUNT)
                } else {
                    m.param_id.to_str().ok().and_then(Params::index_of)
                };
                if let Some(i) = index {
                    self.send_param(i);
                }
            }
            MavMessage::PARAM_SET(m) => {
                if !self.addressed(m.target_system, m.target_component) {
                    return;
                }
                let Some(index) = m.param_id.to_str().ok().and_then(Params::index_of) else {
                    return;
                };
                // NaN / out of range: refused, the echo carries the unchanged value.
                if self
                    .params
                    .set_index(index, f64::from(m.param_value))
                    .is_ok()
                {
                    self.after_param_change(index);
                }
                self.send_param(index);
            }
            MavMessage::REQUEST_DATA_STREAM(m) => {
                if !self.addressed(m.target_system, m.target_component) {
                    return;
                }
                let interval = if m.start_stop == 0 || m.req_message_rate == 0 {
                    None
                } else {
                    Some((1_000_000 / u64::from(m.req_message_rate)).max(MIN_INTERVAL_US))
                };
                let group = m.req_stream_id as u8;
                let all = m.req_stream_id == MavDataStream::MAV_DATA_STREAM_ALL;
                for (i, (_, _, _, g)) in STREAMS.iter().enumerate() {
                    if *g != 255 && (all || *g == group) {
                        self.streams[i].interval_us = interval;
                        self.streams[i].next_due_us = self.t_us;
                    }
                }
            }
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(m) => {
                // ArduSub in ALT_HOLD uses only z (alt < 0 = depth); frame ignored.
                if m.target_system != self.sysid() || self.mode != modes::ALT_HOLD {
                    return;
                }
                if m.type_mask
                    .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE)
                {
                    return;
                }
                let depth = -f64::from(m.alt);
                if depth.is_finite()
                    && (0.0..=self.params.get(ParamId::SIM_BOTTOM)).contains(&depth)
                {
                    self.althold.target = depth;
                }
            }
            MavMessage::MISSION_REQUEST_LIST(m) => {
                // No mission support; an empty plan keeps ground stations from waiting.
                if !self.addressed(m.target_system, m.target_component) {
                    return;
                }
                let reply = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: 0,
                    target_system: header.system_id as u8,
                    target_component: header.component_id,
                    mission_type: m.mission_type,
                    opaque_id: 0,
                });
                self.send(&reply);
            }
            _ => {}
        }
    }

    fn handle_command(&mut self, header: MavHeader, command: MavCmd, p: [f32; 7]) {
        let mut after: Option<StreamOrVersion> = None;
        let result = match command as u32 {
            // MAV_CMD_COMPONENT_ARM_DISARM
            400 => {
                let settling = self.t_us < (self.params.get(ParamId::SIM_ARM_WAIT) * 1e6) as u64;
                if p[0] == 1.0 && !self.armed && settling {
                    self.status_text(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Arm: Waiting for sensors to settle",
                    );
                    MavResult::MAV_RESULT_FAILED
                } else if p[0] == 1.0 {
                    self.set_armed(true);
                    MavResult::MAV_RESULT_ACCEPTED
                } else if p[0] == 0.0 {
                    self.set_armed(false);
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_DENIED
                }
            }
            // MAV_CMD_DO_SET_MODE
            176 => {
                let custom = p[0].is_finite() && (p[0] as u32) & 1 == 1;
                if custom && p[1].is_finite() && p[1] >= 0.0 {
                    self.set_mode(p[1] as u32)
                } else {
                    MavResult::MAV_RESULT_FAILED
                }
            }
            // MAV_CMD_REQUEST_MESSAGE
            512 => match request_target(p[0]) {
                Some(t) => {
                    after = Some(t);
                    MavResult::MAV_RESULT_ACCEPTED
                }
                None => MavResult::MAV_RESULT_FAILED,
            },
            // MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
            520 => {
                if p[0] == 1.0 {
                    after = Some(StreamOrVersion::Version);
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            // MAV_CMD_SET_MESSAGE_INTERVAL
            511 => self.set_message_interval(p[0], p[1]),
            // MAV_CMD_GET_MESSAGE_INTERVAL
            510 => {
                if p[0].is_finite() && p[0] >= 0.0 && p[0] < 65536.0 {
                    let id = p[0] as u32;
                    let interval_us = match STREAMS.iter().position(|s| s.1 == id) {
                        Some(i) => self.streams[i].interval_us.map_or(-1, |v| v as i32),
                        None => 0,
                    };
                    let reply = MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
                        interval_us,
                        message_id: id as u16,
                    });
                    self.send(&reply);
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_DENIED
                }
            }
            // MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: p1 = 1 reboots the autopilot.
            246 => {
                if p[0] == 1.0 && !self.armed {
                    after = Some(StreamOrVersion::Reboot);
                    MavResult::MAV_RESULT_ACCEPTED
                } else if p[0] == 1.0 {
                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                } else {
                    MavResult::MAV_RESULT_UNSUPPORTED
                }
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
            progress: 0,
            result_param2: 0,
            target_system: header.system_id as u8,
            target_component: header.component_id,
        });
        self.send(&ack);
        match after {
            Some(StreamOrVersion::Stream(i)) => self.emit_stream(i),
            Some(StreamOrVersion::Version) => self.send_autopilot_version(),
            Some(StreamOrVersion::Reboot) => self.reboot_keeping_output(),
            None => {}
        }
    }

    fn set_message_interval(&mut self, id: f32, interval: f32) -> MavResult {
        if !(id.is_finite() && interval.is_finite()) || id < 0.0 {
            return MavResult::MAV_RESULT_DENIED;
        }
        let Some(i) = STREAMS.iter().position(|s| s.1 == id as u32) else {
            // ArduSub refuses messages it does not stream (e.g. ALTITUDE 141).
            return MavResult::MAV_RESULT_FAILED;
        };
        self.streams[i].interval_us = if interval < 0.0 {
            None
        } else if interval == 0.0 {
            Some(STREAMS[i].2)
        } else {
            Some((interval as u64).max(MIN_INTERVAL_US))
        };
        self.streams[i].next_due_us = self.t_us;
        MavResult::MAV_RESULT_ACCEPTED
    }

    // ------------------------------------------------------------------ output

    fn outgoing_blocked(&self) -> bool {
        !self.link_up()
            || in_window(
                self.time_s(),
                self.params.get(ParamId::SIM_DROP_T),
                self.params.get(ParamId::SIM_DROP_LEN),
            )
    }

    fn send(&mut self, msg: &MavMessage) {
        if self.outgoing_blocked() {
            self.encoder.skip();
            return;
        }
        let sysid = self.sysid();
        self.encoder.encode_as(sysid, COMPID, msg, &mut self.out);
    }

    fn status_text(&mut self, severity: MavSeverity, text: &str) {
        let msg = MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text.into(),
            id: 0,
            chunk_seq: 0,
        });
        self.send(&msg);
    }

    fn send_param(&mut self, index: usize) {
        let spec = &param_table()[index];
        let value = self.params.get_index(index).unwrap_or(spec.default);
        let msg = MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: value as f32,
            param_count: PARAM_COUNT as u16,
            param_index: index as u16,
            param_id: spec.name.into(),
            param_type: match spec.kind {
                ParamKind::Real32 => MavParamType::MAV_PARAM_TYPE_REAL32,
                ParamKind::Int32 => MavParamType::MAV_PARAM_TYPE_INT32,
            },
        });
        self.send(&msg);
    }

    fn emit_due_streams(&mut self) {
        for i in 0..STREAMS.len() {
            let Some(interval) = self.streams[i].interval_us else {
                continue;
            };
            if self.t_us < self.streams[i].next_due_us {
                continue;
            }
            self.emit_stream(i);
            let next = self.streams[i].next_due_us + interval;
            // After a pause (e.g. a rate change) do not burst to catch up.
            self.streams[i].next_due_us = if next <= self.t_us {
                self.t_us + interval
            } else {
                next
            };
        }
    }

    fn send_heartbeat(&mut self) {
        self.emit_stream(0);
    }

    fn emit_stream(&mut self, i: usize) {
        let time_boot_ms = self.time_boot_ms();
        let r = self.reading;
        let depth_ekf = r.depth + self.ekf_offset();
        let depth_gpi = r.depth + self.gpi_offset();
        let msg = match STREAMS[i].0 {
            StreamMsg::Heartbeat => {
                let mut base = MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
                if self.armed {
                    base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
                }
                let status = if self.pilot_failsafe || self.gcs_failsafe {
                    MavState::MAV_STATE_CRITICAL
                } else if self.armed {
                    MavState::MAV_STATE_ACTIVE
                } else {
                    MavState::MAV_STATE_STANDBY
                };
                MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: self.mode,
                    mavtype: MavType::MAV_TYPE_SUBMARINE,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                    base_mode: base,
                    system_status: status,
                    mavlink_version: 3,
                })
            }
            StreamMsg::SysStatus => {
                let sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
                let health = if r.depth.is_finite() {
                    sensors
                } else {
                    sensors - MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                };
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: health,
                    load: 100,
                    voltage_battery: 16_000,
                    current_battery: 100,
                    drop_rate_comm: 0,
                    errors_comm: self.parser.stats().comm_errors().min(u64::from(u16::MAX)) as u16,
                    battery_remaining: -1,
                    ..Default::default()
                })
            }
            StreamMsg::Attitude => MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms,
                ..Default::default()
            }),
            StreamMsg::GlobalPositionInt => {
                if !depth_gpi.is_finite() {
                    // An integer field cannot carry NaN: the sample is simply not sent.
                    return;
                }
                let alt_mm = (-depth_gpi * 1000.0).round() as i32;
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms,
                    lat: 0,
                    lon: 0,
                    alt: alt_mm,
                    relative_alt: alt_mm,
                    vx: 0,
                    vy: 0,
                    vz: (r.speed * 100.0).round().clamp(-32768.0, 32767.0) as i16,
                    hdg: u16::MAX,
                })
            }
            StreamMsg::LocalPositionNed => {
                MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms,
                    z: depth_ekf as f32,
                    vz: r.speed as f32,
                    ..Default::default()
                })
            }
            StreamMsg::VfrHud => {
                let depth = r.depth + self.vfr_offset();
                let throttle = ((self.thrusters.output_fraction(&self.thr_params) + 1.0) * 50.0)
                    .round() as u16;
                MavMessage::VFR_HUD(VFR_HUD_DATA {
                    airspeed: 0.0,
                    groundspeed: 0.0,
                    alt: (-depth) as f32,
                    climb: (-r.speed) as f32,
                    heading: 0,
                    throttle,
                })
            }
            StreamMsg::ScaledPressure2 => {
                let pa = pressure_at_depth(
                    r.depth,
                    self.params.get(ParamId::SIM_RHO),
                    self.params.get(ParamId::SIM_P_SURF),
                );
                MavMessage::SCALED_PRESSURE2(SCALED_PRESSURE2_DATA {
                    time_boot_ms,
                    press_abs: (pa * 0.01) as f32,
                    press_diff: 0.0,
                    temperature: 1500,
                    temperature_press_diff: 0,
                })
            }
            StreamMsg::PilotGain => MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                time_boot_ms,
                value: self.params.get(ParamId::JS_GAIN) as f32,
                name: "PilotGain".into(),
            }),
        };
        self.send(&msg);
    }

    fn send_autopilot_version(&mut self) {
        let caps = MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST;
        let msg = MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities: caps,
            uid: self.seed,
            // 4.5.0 official, encoded (major)(minor)(patch)(FIRMWARE_VERSION_TYPE).
            flight_sw_version: (4 << 24) | (5 << 16) | 255,
            flight_custom_version: *b"dpsim\0\0\0",
            ..Default::default()
        });
        self.send(&msg);
    }
}

/// What to send after the COMMAND_ACK.
#[derive(Debug, Clone, Copy)]
enum StreamOrVersion {
    Stream(usize),
    Version,
    Reboot,
}

/// REQUEST_MESSAGE targets we can answer.
fn request_target(id: f32) -> Option<StreamOrVersion> {
    if !id.is_finite() || id < 0.0 {
        return None;
    }
    let id = id as u32;
    if id == 148 {
        return Some(StreamOrVersion::Version);
    }
    STREAMS
        .iter()
        .position(|s| s.1 == id)
        .map(StreamOrVersion::Stream)
}

/// MAVLink version of our frames.
pub const OUTPUT_VERSION: MavlinkVersion = MavlinkVersion::V2;

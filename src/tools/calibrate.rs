//! `depthpilot calibrate`: the look-ahead `N` measured on a vehicle, the paper's section 4.2.
//!
//! The procedure: hold the equilibrium depth (1.5 m), then track sinusoids of 0.5 m amplitude
//! around it with periods 100 s and 200 s, with the conventional reference (`N = 0`, no preview,
//! no online adaptation). For every desired peak at `t3` the vehicle's crossings of the equilibrium
//! depth before and after it, `t1` and `t2`, give `dt = (t1 + t2) / 2 - t3`
//! ([`crate::control::reference::estimate_lag`]); the per-period means are averaged and
//! `N = round(dt / Tc)`.
//!
//! # Design
//!
//! `calibrate` **embeds the daemon core** ([`Daemon`]) and acts as its ground station in-process,
//! exactly as `depthpilot run` does internally: against `sim:` the core flies the bundled simulator
//! through [`Lockstep`] (real encoded frames, simulated time, as fast as the CPU allows,
//! deterministic for a given `--seed`); against any other address the same core talks to the
//! vehicle over the real link in real time (the vehicle's clock drives control, the wall clock
//! its liveness checks). The procedure is written once against [`Rig`], so both paths fly the same
//! commands: GUIDED hold, then the profile as an AUTO mission. So no `depthpilot run` may hold the
//! vehicle link at the same time.
//!
//! `--apply` writes `REF_LOOKAHEAD_N` and `REF_PREVIEW` 0 (N compensates the lag of the
//! conventional reference; on top of full preview it makes the MPC lead the profile) with
//! PARAM_SET and checks the PARAM_VALUE echoes: to a running
//! depthpilot at `--gcs ADDR` (its GCS link, seen from a client: `udpout:` to a daemon's `udpin:`,
//! `tcpout:` to its `tcpin:`, `udpin:` for its `udpout:`), or without `--gcs` to the embedded
//! daemon, whose state directory (the one `depthpilot run` uses) then persists it.
//!
//! Safety (real vehicles): calibration refuses to start when the depth is unknown or the vehicle is
//! not armed (`--arm` lets it arm the vehicle; `sim:` is always armed by calibrate), and aborts to
//! neutral thrust (MANUAL, no pilot input) when the depth leaves `--min-depth..--max-depth`.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;
use depthpilot_link::{FramedLink, LinkAddress, Parsed};
use indicatif::{ProgressBar, ProgressStyle};
use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage, MavResult};
use mavlink::MavHeader;
use serde::Serialize;

use crate::analysis::gcs_client::{self, command, depth_target, set_mode, CUSTOM_MODE_ENABLED};
use crate::analysis::lockstep::Lockstep;
use crate::autopilot::Mode;
use crate::control::reference::{estimate_lag, LagOptions, PeakLag, Sinusoid};
use crate::daemon::step_record::StepRecord;
use crate::daemon::{Daemon, Inbound, Link, Outgoing, PILOT_COMPID};
use crate::mission::item::{SPEED_TYPE_CLIMB, SPEED_TYPE_DESCENT};
use crate::mission::{Mission, MissionItem, MissionLimits};
use crate::params::file::{load_config, parse_param_arg, startup_store};
use crate::params::{ParamId, ParamStore};
use crate::shell::cli::{bad, failed, sim_config, Exit, ADDRESS_HELP};
use crate::shell::persist::{Persistence, PARAMS_FILE};
use crate::tools::client::{
    ack_for, apply_over_mavlink, echo_matches, echo_of, last_statustext, param_set, GCS_COMPID,
    GCS_SYSID,
};

/// Spacing of the sinusoid's waypoints [s] (interpolation error <= 1 mm for a 100 s period).
const SPACING_S: f64 = 2.0;
/// The depth counts as settled at the hold depth within this [m] ...
const SETTLE_BAND: f64 = 0.05;
/// ... for this long [s].
const SETTLE_FOR: f64 = 10.0;
/// Longest wait for the hold depth [s].
const SETTLE_TIMEOUT: f64 = 240.0;

/// The design and procedure, for `calibrate --help`.
const CALIBRATE_HELP: &str =
    "Measure the look-ahead N on a vehicle (paper section 4.2): hold --depth, track \
sinusoids of --amplitude with the given --periods at N = 0, measure dt = (t1 + t2)/2 - t3 per \
period and N = round(dt / Tc).\n\nDesign: calibrate embeds the daemon core and is its ground \
station in-process. With --vehicle sim: the core flies the bundled simulator in lockstep (fast, \
deterministic with --seed); with any other address it flies the real vehicle over that link in \
real time (do not run `depthpilot run` on the same vehicle link meanwhile). A real vehicle must \
be armed (or pass --arm) and report depth; depth outside --min-depth..--max-depth aborts to \
neutral thrust.\n\n--apply writes REF_LOOKAHEAD_N and REF_PREVIEW 0 (N compensates the lag \
of the conventional reference; on top of full preview the MPC would lead the profile by N Tc) \
with PARAM_SET and checks the PARAM_VALUE echoes: to a running depthpilot at --gcs ADDR (its GCS link as a client sees it, e.g. udpout: to \
its udpin:), or without --gcs to the embedded daemon, whose state directory (the one \
`depthpilot run` uses) persists it.";

/// `depthpilot calibrate` arguments.
#[derive(Debug, Clone, Args)]
#[command(
    after_help = ADDRESS_HELP,
    after_long_help = format!("{CALIBRATE_HELP}\n\n{ADDRESS_HELP}")
)]
pub struct CalibrateArgs {
    /// The vehicle link.
    #[arg(long, value_name = "ADDR", default_value = "sim:")]
    pub vehicle: LinkAddress,
    /// Write the measured REF_LOOKAHEAD_N, with REF_PREVIEW 0, over MAVLink.
    #[arg(long)]
    pub apply: bool,
    /// A running depthpilot's GCS link to write REF_LOOKAHEAD_N to (with --apply).
    #[arg(long, value_name = "ADDR")]
    pub gcs: Option<LinkAddress>,
    /// Sinusoid periods [s], comma-separated.
    #[arg(
        long,
        value_name = "S,S",
        value_delimiter = ',',
        default_value = "100,200"
    )]
    pub periods: Vec<f64>,
    /// Cycles flown per period (>= 2; each gives 2 * cycles - 2 measured peaks).
    #[arg(long, default_value_t = 2)]
    pub cycles: u32,
    /// Equilibrium (hold) depth [m].
    #[arg(long, default_value_t = 1.5)]
    pub depth: f64,
    /// Sinusoid amplitude [m].
    #[arg(long, default_value_t = 0.5)]
    pub amplitude: f64,
    /// Hold at the equilibrium depth before the sinusoids [s].
    #[arg(long, default_value_t = 20.0)]
    pub hold: f64,
    /// Shallowest depth allowed during calibration [m]; shallower aborts to neutral thrust.
    #[arg(long, default_value_t = 0.3)]
    pub min_depth: f64,
    /// Deepest depth allowed during calibration [m]; deeper aborts to neutral thrust.
    #[arg(long, default_value_t = 3.0)]
    pub max_depth: f64,
    /// Arm a real vehicle that is not armed (sim: is always armed).
    #[arg(long)]
    pub arm: bool,
    /// Seconds to wait for vehicle telemetry.
    #[arg(long, default_value_t = 15.0)]
    pub connect_timeout: f64,
    /// The daemon's starting parameters.
    #[command(flatten)]
    pub startup: StartupArgs,
    /// Seed of the embedded simulator.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// A parameter of the embedded simulator (repeatable).
    #[arg(long = "sim-param", value_name = "NAME=VALUE")]
    pub sim_params: Vec<String>,
    /// Print one JSON object instead of the text report.
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

// ---------------------------------------------------------------------------------------------
// The profile and its analysis (pure)
// ---------------------------------------------------------------------------------------------

/// What is flown: a hold, then `cycles` of each period, then a tail hold.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationPlan {
    /// Equilibrium depth `z0` [m].
    pub depth: f64,
    /// Amplitude [m].
    pub amplitude: f64,
    /// Periods [s], flown in order.
    pub periods: Vec<f64>,
    /// Cycles per period (>= 2; each gives `2 cycles - 2` measured peaks).
    pub cycles: u32,
    /// Hold before the sinusoids [s].
    pub hold: f64,
}

impl CalibrationPlan {
    /// Checks the plan; one-line reason otherwise.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.depth.is_finite() && self.amplitude.is_finite() && self.hold.is_finite()) {
            return Err("depth, amplitude and hold must be numbers".into());
        }
        if self.amplitude <= 0.0 || self.amplitude >= self.depth {
            return Err(format!(
                "--amplitude {}: must be > 0 and < --depth {}",
                self.amplitude, self.depth
            ));
        }
        if self.periods.is_empty() {
            return Err("--periods: give at least one period".into());
        }
        if let Some(p) = self
            .periods
            .iter()
            .find(|p| !(p.is_finite() && **p >= 20.0 && **p <= 2000.0))
        {
            return Err(format!("--periods {p}: must be in [20, 2000] s"));
        }
        if !(2..=20).contains(&self.cycles) {
            return Err(format!("--cycles {}: must be in 2..=20", self.cycles));
        }
        if !(0.0..=600.0).contains(&self.hold) {
            return Err(format!("--hold {}: must be in [0, 600] s", self.hold));
        }
        Ok(())
    }

    /// Hold after the sinusoids [s].
    pub fn tail(&self) -> f64 {
        10.0
    }

    /// Mission duration [s].
    pub fn duration(&self) -> f64 {
        self.hold + self.sinusoid_duration() + self.tail()
    }

    fn sinusoid_duration(&self) -> f64 {
        self.periods.iter().sum::<f64>() * f64::from(self.cycles)
    }

    /// Desired depth at time `s` after the sinusoids began (the formula the mission samples).
    pub fn sinusoid_depth(&self, s: f64) -> f64 {
        let mut start = 0.0;
        for &p in &self.periods {
            let len = p * f64::from(self.cycles);
            if s < start + len {
                let phase = std::f64::consts::TAU * (s - start) / p;
                return self.depth + self.amplitude * phase.sin();
            }
            start += len;
        }
        self.depth
    }

    /// The mission: home, steps to `depth` and holds `hold` s, then waypoints every
    /// [`SPACING_S`] with DO_CHANGE_SPEED making each leg last exactly that long, then a hold.
    pub fn mission(&self, limits: &MissionLimits) -> Result<Mission, String> {
        let mut items = vec![MissionItem::home()];
        let push = |items: &mut Vec<MissionItem>, make: &dyn Fn(u16) -> MissionItem| {
            let seq = items.len() as u16;
            items.push(make(seq));
        };
        push(&mut items, &|s| {
            MissionItem::change_speed(s, SPEED_TYPE_CLIMB, 0.0)
        });
        push(&mut items, &|s| {
            MissionItem::change_speed(s, SPEED_TYPE_DESCENT, 0.0)
        });
        let z0 = round_um(self.depth);
        push(&mut items, &|s| MissionItem::waypoint(s, z0, self.hold));
        let legs = (self.sinusoid_duration() / SPACING_S).round() as usize;
        let mut prev = z0;
        for k in 1..=legs {
            let z = round_um(self.sinusoid_depth(k as f64 * SPACING_S));
            let dz = z - prev;
            if dz == 0.0 {
                push(&mut items, &|s| MissionItem::waypoint(s, z, SPACING_S));
            } else {
                let kind = if dz > 0.0 {
                    SPEED_TYPE_DESCENT
                } else {
                    SPEED_TYPE_CLIMB
                };
                let v = dz.abs() / SPACING_S;
                push(&mut items, &|s| MissionItem::change_speed(s, kind, v));
                push(&mut items, &|s| MissionItem::waypoint(s, z, 0.0));
            }
            prev = z;
        }
        let tail = self.tail();
        push(&mut items, &|s| {
            MissionItem::change_speed(s, SPEED_TYPE_CLIMB, 0.0)
        });
        push(&mut items, &|s| {
            MissionItem::change_speed(s, SPEED_TYPE_DESCENT, 0.0)
        });
        push(&mut items, &|s| MissionItem::waypoint(s, z0, tail));
        if items.len() > u16::MAX as usize {
            return Err("the calibration mission has too many items".into());
        }
        Mission::new(items, limits).map_err(|e| format!("calibration mission refused: {e:?}"))
    }
}

fn round_um(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

/// The lag measured for one period.
#[derive(Debug, Clone, Serialize)]
pub struct PeriodLag {
    /// Period [s].
    pub period: f64,
    /// Mean of the per-peak lags [s].
    pub dt: f64,
    /// Every measured peak.
    pub peaks: Vec<PeakReport>,
}

/// One measured peak (vehicle time [s]).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PeakReport {
    /// Crossing of the equilibrium depth before the peak.
    pub t1: f64,
    /// Crossing after the peak.
    pub t2: f64,
    /// Desired peak time.
    pub t3: f64,
    /// `(t1 + t2) / 2 - t3`.
    pub dt: f64,
    /// Deep (maximum depth) or shallow peak.
    pub deep: bool,
}

impl From<PeakLag> for PeakReport {
    fn from(p: PeakLag) -> Self {
        Self {
            t1: p.t1,
            t2: p.t2,
            t3: p.t3,
            dt: p.dt,
            deep: p.deep,
        }
    }
}

/// The result of a calibration.
#[derive(Debug, Clone, Serialize)]
pub struct CalibrationReport {
    /// Per period, in flight order.
    pub periods: Vec<PeriodLag>,
    /// Mean of the per-period lags [s].
    pub dt: f64,
    /// Control period used [s].
    pub tc: f64,
    /// `round(dt / Tc)` (0 for a lead).
    pub n: usize,
    /// Vehicle time at which the sinusoids began [s].
    pub sinusoid_start: f64,
}

/// The vehicle time at which the sinusoids began, from the logged desired depth: the first AUTO
/// step whose `z_d` left the hold depth, moved back along the first leg's slope.
fn sinusoid_start(records: &[StepRecord], plan: &CalibrationPlan) -> Option<f64> {
    let z0 = round_um(plan.depth);
    let z1 = round_um(plan.sinusoid_depth(SPACING_S));
    let slope = (z1 - z0) / SPACING_S;
    let first = records
        .iter()
        .find(|r| r.mode == "AUTO" && (r.z_d - z0).abs() > 1e-5)?;
    let back = (first.z_d - z0) / slope;
    (back.is_finite() && (0.0..=SPACING_S).contains(&back)).then_some(first.t - back)
}

/// Measures the lag per period from the control steps of a calibration flight.
pub fn analyze(
    records: &[StepRecord],
    plan: &CalibrationPlan,
    tc: f64,
) -> Result<CalibrationReport, String> {
    let start = sinusoid_start(records, plan)
        .ok_or("the log holds no start of the sinusoids (was AUTO flown?)")?;
    let times: Vec<f64> = records.iter().map(|r| r.t).collect();
    let mut periods = Vec::new();
    let mut seg_start = start;
    for &p in &plan.periods {
        let len = p * f64::from(plan.cycles);
        // From the first desired peak (the vehicle is on the deep side by then) to the end of this
        // period's sinusoid: the crossing after its last peak is already steered by what follows
        // (the next period or the final hold), so that half-wave is not used.
        let (from, to) = (seg_start + 0.25 * p, seg_start + len);
        let lo = times.partition_point(|&t| t < from);
        let hi = times.partition_point(|&t| t <= to);
        let (t, z): (Vec<f64>, Vec<f64>) = records[lo..hi]
            .iter()
            .map(|r| (r.t, r.depth))
            .filter(|(t, z)| t.is_finite() && z.is_finite())
            .unzip();
        let desired = Sinusoid {
            amplitude: plan.amplitude,
            period: p,
            offset: plan.depth,
            phase: -std::f64::consts::TAU * seg_start / p,
        };
        let lag = estimate_lag(&t, &z, &desired, tc, &LagOptions::default())
            .map_err(|e| format!("period {p} s: {e}"))?;
        periods.push(PeriodLag {
            period: p,
            dt: lag.dt,
            peaks: lag.peaks.into_iter().map(PeakReport::from).collect(),
        });
        seg_start += len;
    }
    let dt = periods.iter().map(|p| p.dt).sum::<f64>() / periods.len() as f64;
    let n = (dt / tc).round();
    let n = if n.is_finite() && n > 0.0 {
        n as usize
    } else {
        0
    };
    Ok(CalibrationReport {
        periods,
        dt,
        tc,
        n,
        sinusoid_start: start,
    })
}

// ---------------------------------------------------------------------------------------------
// The rig: the embedded daemon core with its vehicle, simulated or real
// ---------------------------------------------------------------------------------------------

/// The daemon core with a vehicle, driven by an in-process ground station.
pub trait Rig {
    /// Sends `message` to the daemon as the ground station (sysid 255, compid 190).
    fn send(&mut self, message: &MavMessage);
    /// Lets `seconds` of vehicle time (simulated) or wall time (real) pass.
    fn advance(&mut self, seconds: f64) -> Result<(), Exit>;
    /// The daemon core.
    fn daemon(&mut self) -> &mut Daemon;
    /// What the daemon sent the ground station since the last call.
    fn take_gcs_messages(&mut self) -> Vec<MavMessage>;
    /// Neutral thrust and a clean stop.
    fn shutdown(&mut self);
    /// Whether the vehicle is the bundled simulator.
    fn is_sim(&self) -> bool;
}

/// `sim:` through [`Lockstep`].
pub struct SimRig(pub Lockstep);

impl Rig for SimRig {
    fn send(&mut self, message: &MavMessage) {
        self.0.gcs_send(message);
    }
    fn advance(&mut self, seconds: f64) -> Result<(), Exit> {
        self.0.advance(seconds);
        Ok(())
    }
    fn daemon(&mut self) -> &mut Daemon {
        &mut self.0.daemon
    }
    fn take_gcs_messages(&mut self) -> Vec<MavMessage> {
        self.0.take_gcs_messages()
    }
    fn shutdown(&mut self) {
        let t = self.0.time();
        self.0.shutdown(t);
    }
    fn is_sim(&self) -> bool {
        true
    }
}

/// A real vehicle link in real time.
pub struct RemoteRig {
    runtime: tokio::runtime::Runtime,
    link: FramedLink,
    daemon: Daemon,
    started: Instant,
    next_tick: Instant,
    out: Vec<Outgoing>,
    gcs_messages: Vec<MavMessage>,
    sequence: u8,
}

impl RemoteRig {
    /// Opens the vehicle link for a daemon with `params`.
    pub fn open(address: &LinkAddress, params: ParamStore) -> Result<Self, Exit> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| failed(format!("tokio runtime: {e}")))?;
        let sysid = params.snapshot().sysid_mygcs;
        let link = runtime
            .block_on(FramedLink::open(address, sysid, PILOT_COMPID))
            .map_err(|e| failed(format!("cannot open vehicle link {address}: {e}")))?;
        let now = Instant::now();
        Ok(Self {
            runtime,
            link,
            daemon: Daemon::new(params, 1.0),
            started: now,
            next_tick: now,
            out: Vec::new(),
            gcs_messages: Vec::new(),
            sequence: 0,
        })
    }

    fn wall(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }
}

impl Rig for RemoteRig {
    fn send(&mut self, message: &MavMessage) {
        let header = MavHeader {
            system_id: u32::from(GCS_SYSID),
            component_id: GCS_COMPID,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let wall = self.wall();
        let frame = Inbound {
            header: &header,
            message,
        };
        self.daemon.on_gcs(wall, frame, &mut self.out);
        for o in std::mem::take(&mut self.out) {
            match o.link {
                Link::Gcs => self.gcs_messages.push(o.message),
                Link::Vehicle => {
                    let _ = self.runtime.block_on(self.link.send(&o.message));
                }
            }
        }
    }

    fn advance(&mut self, seconds: f64) -> Result<(), Exit> {
        let end = Instant::now() + Duration::from_secs_f64(seconds.max(0.0));
        let Self {
            runtime,
            link,
            daemon,
            started,
            next_tick,
            out,
            gcs_messages,
            ..
        } = self;
        let started = *started;
        runtime.block_on(async {
            loop {
                let now = Instant::now();
                if now >= end {
                    break;
                }
                let wake = (*next_tick).min(end);
                tokio::select! {
                    parsed = link.recv_parsed() => match parsed {
                        Ok(Parsed::Frame(frame)) => {
                            let wall = started.elapsed().as_secs_f64();
                            daemon.on_vehicle(wall, (&frame).into(), out);
                        }
                        Ok(Parsed::Undecodable(_)) => {}
                        Err(e) => {
                            tracing::warn!("vehicle link: {e}");
                            tokio::time::sleep(Duration::from_millis(100)).await;
                        }
                    },
                    _ = tokio::time::sleep_until(wake.into()) => {
                        if Instant::now() >= *next_tick {
                            daemon.tick(started.elapsed().as_secs_f64(), out);
                            *next_tick += Duration::from_millis(5);
                            if *next_tick < Instant::now() {
                                *next_tick = Instant::now() + Duration::from_millis(5);
                            }
                        }
                    },
                }
                for o in out.drain(..) {
                    match o.link {
                        Link::Gcs => gcs_messages.push(o.message),
                        Link::Vehicle => {
                            if let Err(e) = link.send(&o.message).await {
                                tracing::debug!("vehicle link send: {e}");
                            }
                        }
                    }
                }
            }
        });
        if self.gcs_messages.len() > 100_000 {
            self.gcs_messages.drain(..50_000);
        }
        Ok(())
    }

    fn daemon(&mut self) -> &mut Daemon {
        &mut self.daemon
    }

    fn take_gcs_messages(&mut self) -> Vec<MavMessage> {
        std::mem::take(&mut self.gcs_messages)
    }

    fn shutdown(&mut self) {
        let wall = self.wall();
        self.daemon.shutdown(wall, &mut self.out);
        let out = std::mem::take(&mut self.out);
        let link = &mut self.link;
        self.runtime.block_on(async {
            for o in out {
                if o.link == Link::Vehicle {
                    let _ = link.send(&o.message).await;
                }
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        });
    }

    fn is_sim(&self) -> bool {
        false
    }
}

// ---------------------------------------------------------------------------------------------
// The flight
// ---------------------------------------------------------------------------------------------

/// Safety band and timing of a flight.
#[derive(Debug, Clone, Copy)]
pub struct FlightLimits {
    /// Shallowest allowed depth [m].
    pub min_depth: f64,
    /// Deepest allowed depth [m].
    pub max_depth: f64,
    /// Wait for telemetry [s].
    pub connect_timeout: f64,
    /// Arm the vehicle if it is not armed.
    pub arm: bool,
}

/// Sends a command and waits (flying `wait` s at most) for its ACK.
pub(crate) fn command_and_wait(
    rig: &mut dyn Rig,
    sysid: u8,
    cmd: MavCmd,
    p1: f32,
    p2: f32,
    wait: f64,
) -> Result<(MavResult, Vec<MavMessage>), Exit> {
    rig.take_gcs_messages();
    rig.send(&command(sysid, cmd, p1, p2));
    let mut seen = rig.take_gcs_messages();
    let mut waited = 0.0;
    loop {
        if let Some(r) = ack_for(&seen, cmd) {
            return Ok((r, seen));
        }
        if waited >= wait {
            return Err(failed(format!("no COMMAND_ACK for {cmd:?}")));
        }
        rig.advance(0.1)?;
        waited += 0.1;
        seen.extend(rig.take_gcs_messages());
    }
}

/// DO_SET_MODE to the daemon's `mode`, waiting up to `wait` seconds for its COMMAND_ACK.
pub(crate) fn set_mode_and_wait(
    rig: &mut dyn Rig,
    sysid: u8,
    mode: Mode,
    wait: f64,
) -> Result<(MavResult, Vec<MavMessage>), Exit> {
    let custom = mode.custom_mode() as f32;
    command_and_wait(
        rig,
        sysid,
        MavCmd::MAV_CMD_DO_SET_MODE,
        CUSTOM_MODE_ENABLED,
        custom,
        wait,
    )
}

/// Arms the vehicle through the daemon core; `Err` holds why not, in the vehicle's (or the
/// daemon's) last words, else the ACK's result.
pub(crate) fn arm(rig: &mut dyn Rig, sysid: u8) -> Result<Result<(), String>, Exit> {
    let (result, seen) = command_and_wait(
        rig,
        sysid,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        1.0,
        0.0,
        5.0,
    )?;
    rig.advance(1.0)?;
    if result != MavResult::MAV_RESULT_ACCEPTED || !rig.daemon().armed() {
        return Ok(Err(
            last_statustext(&seen).unwrap_or_else(|| format!("{result:?}"))
        ));
    }
    Ok(Ok(()))
}

/// A GCS heartbeat and half a second (simulated or wall) of flight; the new control steps go to
/// `records`. Fails when no step arrived for `connect_timeout` seconds of wall time.
fn pump(
    rig: &mut dyn Rig,
    records: &mut Vec<StepRecord>,
    limits: &FlightLimits,
) -> Result<usize, Exit> {
    let wall = Instant::now();
    let mut new = 0;
    while new == 0 {
        rig.send(&gcs_client::heartbeat());
        rig.advance(0.5)?;
        rig.take_gcs_messages();
        let steps = rig.daemon().take_steps();
        new = steps.len();
        records.extend(steps);
        if new == 0 && wall.elapsed().as_secs_f64() > limits.connect_timeout {
            let sysid = rig.daemon().system_id();
            return Err(abort(rig, sysid, "depth telemetry lost".to_string()));
        }
    }
    Ok(new)
}

pub(crate) fn abort(rig: &mut dyn Rig, sysid: u8, why: String) -> Exit {
    rig.send(&set_mode(sysid, Mode::Manual.custom_mode()));
    let _ = rig.advance(0.5);
    rig.shutdown();
    failed(format!("{why}: aborted to neutral thrust"))
}

/// Flies the calibration on `rig` and returns the control steps of the AUTO part.
pub fn fly(
    rig: &mut dyn Rig,
    plan: &CalibrationPlan,
    limits: &FlightLimits,
    progress: &ProgressBar,
) -> Result<Vec<StepRecord>, Exit> {
    let sysid = rig.daemon().system_id();
    // 1. Telemetry: the daemon accepts GUIDED only with a fresh depth.
    let mut waited = 0.0;
    loop {
        rig.send(&gcs_client::heartbeat());
        rig.advance(1.0)?;
        waited += 1.0;
        if waited < 2.0 {
            continue;
        }
        let (result, seen) = set_mode_and_wait(rig, sysid, Mode::Guided, 1.0)?;
        if result == MavResult::MAV_RESULT_ACCEPTED {
            break;
        }
        if waited >= limits.connect_timeout {
            let why = last_statustext(&seen).unwrap_or_else(|| format!("{result:?}"));
            rig.shutdown();
            return Err(failed(format!(
                "refusing to calibrate: the vehicle's depth is unknown ({why})"
            )));
        }
    }
    // 2. Armed.
    if !rig.daemon().armed() {
        if !(rig.is_sim() || limits.arm) {
            rig.shutdown();
            return Err(failed(
                "refusing to calibrate: the vehicle is not armed (arm it, or pass --arm)",
            ));
        }
        if let Err(why) = arm(rig, sysid)? {
            rig.shutdown();
            return Err(failed(format!("arming failed: {why}")));
        }
    }
    // 3. Hold the equilibrium depth. Times are the vehicle's (the step records'), so a
    // simulator served faster than real time is judged as the real thing would be.
    let mut records = Vec::new();
    rig.send(&depth_target(sysid, plan.depth));
    let mut settled_since: Option<f64> = None;
    let mut first_t: Option<f64> = None;
    loop {
        pump(rig, &mut records, limits)?;
        let Some(last) = records.last() else { continue };
        let (t, z) = (last.t, last.depth);
        let t0 = *first_t.get_or_insert(t);
        if (z - plan.depth).abs() <= SETTLE_BAND {
            let since = *settled_since.get_or_insert(t);
            if t - since >= SETTLE_FOR {
                break;
            }
        } else {
            settled_since = None;
        }
        if t - t0 > 60.0 && !(limits.min_depth..=limits.max_depth).contains(&z) {
            return Err(abort(
                rig,
                sysid,
                format!("depth {z:.2} m outside the safe band"),
            ));
        }
        if t - t0 > SETTLE_TIMEOUT {
            return Err(abort(
                rig,
                sysid,
                format!("the vehicle did not settle at {} m", plan.depth),
            ));
        }
    }
    // 4. The sinusoids as an AUTO mission.
    let mission_limits = MissionLimits {
        max_depth: rig.daemon().params().snapshot().dp_max_depth,
        ..MissionLimits::default()
    };
    let mission = plan.mission(&mission_limits).map_err(bad)?;
    rig.daemon().load_mission(mission);
    let (result, seen) = set_mode_and_wait(rig, sysid, Mode::Auto, 1.0)?;
    if result != MavResult::MAV_RESULT_ACCEPTED {
        let why = last_statustext(&seen).unwrap_or_else(|| format!("{result:?}"));
        return Err(abort(rig, sysid, format!("AUTO refused ({why})")));
    }
    records.clear();
    let total = plan.duration();
    progress.set_length(total.ceil() as u64);
    let mut start: Option<f64> = None;
    loop {
        pump(rig, &mut records, limits)?;
        let Some(last) = records.last() else { continue };
        let (t, z) = (last.t, last.depth);
        let t_start = *start
            .get_or_insert_with(|| records.iter().find(|r| r.mode == "AUTO").map_or(t, |r| r.t));
        let flown = (t - t_start).max(0.0);
        progress.set_position((flown as u64).min(total.ceil() as u64));
        if !(limits.min_depth..=limits.max_depth).contains(&z) {
            return Err(abort(
                rig,
                sysid,
                format!(
                    "depth {z:.2} m left the safe band {}..{} m",
                    limits.min_depth, limits.max_depth
                ),
            ));
        }
        // Only a failsafe that acts spoils the measurement. The force watch only warns, and it
        // can fire here: the flight has no look-ahead (N 0) on purpose, so it trails the sine
        // and the thrust it needs reads as force (a marginal 6 N, seen on the defaults).
        if rig.daemon().acting_failsafe_active() {
            return Err(abort(rig, sysid, "a daemon failsafe fired".to_string()));
        }
        let mode = rig.daemon().mode();
        if mode != Mode::Auto {
            let why = format!("the daemon left AUTO ({})", mode.name());
            return Err(abort(rig, sysid, why));
        }
        if flown >= total {
            break;
        }
    }
    progress.finish_and_clear();
    // 5. Hold where we are.
    rig.send(&set_mode(sysid, Mode::AltHold.custom_mode()));
    rig.advance(0.5)?;
    Ok(records)
}

// ---------------------------------------------------------------------------------------------
// The command
// ---------------------------------------------------------------------------------------------

pub(crate) fn default_state_dir() -> Option<PathBuf> {
    if let Some(dir) = std::env::var_os("XDG_STATE_HOME").filter(|d| !d.is_empty()) {
        return Some(PathBuf::from(dir).join("depthpilot"));
    }
    std::env::var_os("HOME").map(|home| PathBuf::from(home).join(".local/state/depthpilot"))
}

/// The daemon's starting parameters, taken as `depthpilot run` takes them (the tools that fly
/// the daemon core share them).
#[derive(Debug, Clone, Args)]
pub struct StartupArgs {
    /// TOML configuration file (as for `depthpilot run`).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override a parameter (repeatable).
    #[arg(long = "param", value_name = "NAME=VALUE")]
    pub params: Vec<String>,
    /// State directory (as for `depthpilot run`) [default: $XDG_STATE_HOME/depthpilot or
    /// ~/.local/state/depthpilot].
    #[arg(long, value_name = "DIR")]
    pub state_dir: Option<PathBuf>,
    /// Neither read nor write a state directory.
    #[arg(long)]
    pub no_state: bool,
}

impl StartupArgs {
    /// The state directory in use: none with --no-state, else --state-dir or the default.
    pub fn state_dir(&self) -> Option<PathBuf> {
        if self.no_state {
            None
        } else {
            self.state_dir.clone().or_else(default_state_dir)
        }
    }

    /// The parameter store `depthpilot run` would start with from `state_dir`.
    pub fn store(&self, state_dir: Option<&std::path::Path>) -> Result<ParamStore, Exit> {
        startup_params(self.config.as_deref(), state_dir, &self.params)
    }
}

/// The parameter store `depthpilot run` would start with (config < state < --param).
pub fn startup_params(
    config: Option<&std::path::Path>,
    state_dir: Option<&std::path::Path>,
    params: &[String],
) -> Result<ParamStore, Exit> {
    let config = match config {
        Some(path) => {
            load_config(path, &[])
                .map_err(|e| bad(e.to_string()))?
                .params
        }
        None => Vec::new(),
    };
    let cli: Vec<_> = params
        .iter()
        .map(|arg| parse_param_arg(arg).map_err(|e| bad(e.to_string())))
        .collect::<Result<_, _>>()?;
    let state_file = state_dir.map(|d| d.join(PARAMS_FILE));
    let (store, warnings) =
        startup_store(&config, state_file.as_deref(), &cli).map_err(|e| bad(e.to_string()))?;
    for w in warnings {
        eprintln!("warning: {w}");
    }
    Ok(store)
}

/// Runs `depthpilot calibrate`.
pub fn run(args: CalibrateArgs) -> Result<(), Exit> {
    let plan = CalibrationPlan {
        depth: args.depth,
        amplitude: args.amplitude,
        periods: args.periods.clone(),
        cycles: args.cycles,
        hold: args.hold,
    };
    plan.validate().map_err(bad)?;
    let limits = FlightLimits {
        min_depth: args.min_depth,
        max_depth: args.max_depth,
        connect_timeout: args.connect_timeout,
        arm: args.arm,
    };
    if !(limits.min_depth.is_finite()
        && limits.max_depth.is_finite()
        && limits.min_depth < plan.depth - plan.amplitude
        && limits.max_depth > plan.depth + plan.amplitude)
    {
        return Err(bad(format!(
            "--min-depth {} / --max-depth {}: the band must contain {}..{} m",
            limits.min_depth,
            limits.max_depth,
            plan.depth - plan.amplitude,
            plan.depth + plan.amplitude
        )));
    }
    if !(limits.connect_timeout.is_finite() && (1.0..=600.0).contains(&limits.connect_timeout)) {
        return Err(bad("--connect-timeout: must be in [1, 600] s"));
    }
    if args.gcs.is_some() && !args.apply {
        return Err(bad("--gcs is where --apply writes; give --apply too"));
    }
    if args.gcs == Some(LinkAddress::Sim) {
        return Err(bad("--gcs sim: is not a ground-station link"));
    }
    let state_dir = args.startup.state_dir();
    let mut store = args.startup.store(state_dir.as_deref())?;
    // The paper's conventional reference for the measurement; code-set, so never persisted.
    for (name, v) in [
        ("REF_LOOKAHEAD_N", 0.0),
        ("REF_PREVIEW", 0.0),
        ("REF_N_ADAPT", 0.0),
    ] {
        store.set(name, v).map_err(|e| bad(e.to_string()))?;
    }
    let tc = store.snapshot().mpc_tc;
    let mut rig: Box<dyn Rig> = if args.vehicle == LinkAddress::Sim {
        let sim = sim_config(args.seed, &args.sim_params)?;
        Box::new(SimRig(Lockstep::new(store, sim)))
    } else {
        Box::new(RemoteRig::open(&args.vehicle, store)?)
    };
    let progress = if args.quiet || args.json {
        ProgressBar::hidden()
    } else {
        let bar = ProgressBar::new(1);
        bar.set_style(
            ProgressStyle::with_template("calibrate {bar:40} {pos}/{len} s of profile ({eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar
    };
    if !args.json {
        eprintln!(
            "calibrate: vehicle {} ({}), profile {:.0} s",
            args.vehicle,
            if rig.is_sim() {
                "lockstep simulator"
            } else {
                "real time"
            },
            plan.duration()
        );
    }
    let wall = Instant::now();
    let records = fly(rig.as_mut(), &plan, &limits, &progress)?;
    let report = match analyze(&records, &plan, tc) {
        Ok(r) => r,
        Err(e) => {
            rig.shutdown();
            return Err(failed(format!("lag measurement failed: {e}")));
        }
    };
    let mut applied = None;
    if args.apply {
        // N is the lag of the conventional reference; full preview already anticipates it, and
        // both together lead the profile by N Tc (11x the tracking error on the simulator). So N
        // goes in with REF_PREVIEW 0, the combination it was measured for.
        let writes = [
            (ParamId::REF_LOOKAHEAD_N, report.n as f64),
            (ParamId::REF_PREVIEW, 0.0),
        ];
        let what = |echo: &[(ParamId, f64)]| {
            let values: Vec<String> = echo
                .iter()
                .map(|(id, v)| format!("{} = {v}", id.name()))
                .collect();
            format!(
                "{} (the look-ahead replaces full preview; they do not add up)",
                values.join(", ")
            )
        };
        match &args.gcs {
            Some(addr) => {
                rig.shutdown();
                let echo = apply_over_mavlink(addr, &writes, Duration::from_secs(10))?;
                applied = Some(format!("{addr}: {}", what(&echo)));
            }
            None => {
                let sysid = rig.daemon().system_id();
                let mut persistence = Persistence::new(state_dir.clone(), rig.daemon());
                let mut echoes = Vec::new();
                for (id, value) in writes {
                    rig.take_gcs_messages();
                    rig.send(&param_set(sysid, id, value));
                    let seen = rig.take_gcs_messages();
                    let echo = echo_of(&seen, id)
                        .ok_or_else(|| failed(format!("no PARAM_VALUE echo for {}", id.name())))?;
                    if !echo_matches(id, value, echo) {
                        return Err(failed(format!(
                            "{} refused: the echo says {echo}",
                            id.name()
                        )));
                    }
                    echoes.push((id, echo));
                }
                persistence.save_if_changed(rig.daemon());
                rig.shutdown();
                applied = Some(match &state_dir {
                    Some(d) => format!(
                        "{} saved in {}",
                        what(&echoes),
                        d.join(PARAMS_FILE).display()
                    ),
                    None => format!("{} (--no-state: not persisted)", what(&echoes)),
                });
            }
        }
    } else {
        rig.shutdown();
    }
    let elapsed = wall.elapsed().as_secs_f64();
    if args.json {
        let value = serde_json::json!({
            "periods": report.periods,
            "dt": report.dt,
            "tc": report.tc,
            "n": report.n,
            "sinusoid_start": report.sinusoid_start,
            "applied": applied,
            "wall_s": elapsed,
        });
        println!("{value}");
    } else {
        println!("period [s]  peak   t1 [s]    t2 [s]    t3 [s]    dt [s]");
        for p in &report.periods {
            for k in &p.peaks {
                println!(
                    "{:>10.0}  {:<5}  {:>8.2}  {:>8.2}  {:>8.2}  {:>7.3}",
                    p.period,
                    if k.deep { "deep" } else { "shal" },
                    k.t1,
                    k.t2,
                    k.t3,
                    k.dt
                );
            }
            println!("{:>10.0}  mean dt = {:.3} s", p.period, p.dt);
        }
        println!(
            "dt = {:.3} s, Tc = {:.6} s, N = round(dt / Tc) = {}",
            report.dt, report.tc, report.n
        );
        if let Some(a) = &applied {
            println!("applied: {a}");
        }
        eprintln!("calibrate: {elapsed:.1} s wall");
    }
    Ok(())
}

//! `depthpilot experiment ardusub`: ArduSub's own ALT_HOLD and depthpilot flown on the real
//! ArduSub firmware (SITL), each run on a fresh boot, scored on ArduSub's own depth.
//!
//! Every run starts `run.sh -I N --speedup X --dir TMP` with its own instance N (its own TCP
//! ports) and a new directory (a fresh vehicle). Then:
//! - ALT_HOLD: this tool is the vehicle's ground station on SERIAL0 (sysid 255): arms in MANUAL,
//!   switches to ALT_HOLD and streams SET_POSITION_TARGET_GLOBAL_INT (frame 5, type_mask 3579,
//!   alt = -depth) at 6 Hz of vehicle time, with neutral MANUAL_CONTROL at 10 Hz.
//! - depthpilot: the real daemon (`depthpilot run --vehicle tcp:...SERIAL0 --gcs udpin:...`) with
//!   the `--param` overrides; this tool is its ground station: arms through it, selects GUIDED and
//!   streams the same setpoints; or (`--depthpilot-mode auto`) uploads the profile as a mission
//!   while settling in GUIDED and flies it in AUTO from MISSION_START.
//!
//! Both wait for the EKF origin (LOCAL_POSITION_NED, ~41 s of vehicle time), settle at the
//! profile's start depth, then fly the profile. An observer link on SERIAL1 asks for
//! LOCAL_POSITION_NED at 20 Hz and records it: scoring is on LOCAL_POSITION_NED.z against the
//! analytic profile, on ArduSub's clock (`time_boot_ms`), never on wall time, so the speed-up and
//! a loaded machine do not change the numbers.

use std::collections::BTreeSet;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU16, Ordering};
use std::time::{Duration, Instant};

use depthpilot_link::LinkAddress;
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavMessage, MavMissionResult, MavMissionType, MavModeFlag, MavResult, MavType, SubMode,
    LOCAL_POSITION_NED_DATA, MISSION_COUNT_DATA,
};
use mavlink::{MavHeader, MessageData};
use serde_json::{json, Value};

use crate::analysis::figures::{time_series_svg, Panel, Series};
use crate::analysis::gcs_client;
use crate::analysis::metrics;
use crate::analysis::tlog::time_boot_ms;
use crate::daemon::vehicle::{self, VEHICLE_MANUAL_MODE};
use crate::mission::item::{SPEED_TYPE_CLIMB, SPEED_TYPE_DESCENT};
use crate::mission::{paper, Mission, MissionItem, MissionLimits};
use crate::params::file::{load_config, parse_param_arg, startup_store};
use crate::shell::cli::{bad, failed, Exit};
use crate::tools::client::{ClientLink, GcsClient};

/// Where the SITL's `run.sh` is found when `--sitl` is not given.
pub const SITL_ENV: &str = "DEPTHPILOT_ARDUSUB";
/// SITL speed-up when `--speedup` is not given (4..10 is reliable on 2 cores).
pub const DEFAULT_SPEEDUP: f64 = 5.0;
/// Setpoints are streamed at this rate of vehicle time, as a ground station would.
const SETPOINT_HZ: f64 = 6.0;
/// ArduSub custom modes.
const ALT_HOLD: u32 = SubMode::SUB_MODE_ALT_HOLD as u32;
const GUIDED: u32 = SubMode::SUB_MODE_GUIDED as u32;
const AUTO: u32 = SubMode::SUB_MODE_AUTO as u32;
/// LOCAL_POSITION_NED's message id and the rate the observer asks for.
const LOCAL_POSITION_NED_ID: u32 = LOCAL_POSITION_NED_DATA::ID;
const OBSERVER_INTERVAL_US: f32 = 50_000.0;
/// When a vehicle counts as settled at the start depth ([`Pilot::settled`]).
struct SettleRule {
    /// The samples of this many seconds are judged.
    window: f64,
    /// Largest difference of the means of the window's two halves [m].
    drift: f64,
    /// Largest distance of any sample from the start depth [m]. Loose because depthpilot's default
    /// depth frame differs from LOCAL_POSITION_NED by several cm, so "near" is not "on".
    near: f64,
}
const SETTLE: SettleRule = SettleRule {
    window: 10.0,
    drift: 0.01,
    near: 0.15,
};
/// Vehicle seconds allowed per phase.
struct PhaseTimeouts {
    arm: f64,
    /// Until LOCAL_POSITION_NED (the EKF origin) arrives.
    origin: f64,
    mode: f64,
    /// Mission upload, and settling at the start depth.
    settle: f64,
}
const TIMEOUT: PhaseTimeouts = PhaseTimeouts {
    arm: 60.0,
    origin: 120.0,
    mode: 20.0,
    settle: 60.0,
};
/// Wall seconds without vehicle time advancing before a run is given up.
const STALL_WALL: f64 = 30.0;
/// 5 % of the 1 m step.
const STEP_BAND: f64 = 0.05;

/// A profile flown on the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProfileKind {
    /// 1 m held for half the duration (hold std), then 2 m (settling time to 5 cm).
    Step,
    /// 0.5 sin(pi t / 100) + 1.5.
    Sinusoid,
    /// 1.5 -> 2 -> 1 -> 2 -> 1 -> 1.5 m at 0.01 m/s.
    Triangle,
}

impl ProfileKind {
    const ALL: [ProfileKind; 3] = [
        ProfileKind::Step,
        ProfileKind::Sinusoid,
        ProfileKind::Triangle,
    ];

    fn key(self) -> &'static str {
        match self {
            ProfileKind::Step => "step",
            ProfileKind::Sinusoid => "sinusoid",
            ProfileKind::Triangle => "triangle",
        }
    }

    fn parse(name: &str) -> Option<ProfileKind> {
        Self::ALL.into_iter().find(|p| p.key() == name.trim())
    }

    /// Full length [s]: the mission files' 400 s for sinusoid and triangle; 60 s for the step.
    fn default_duration(self) -> f64 {
        match self {
            ProfileKind::Step => 60.0,
            ProfileKind::Sinusoid => paper::SINUSOID_DURATION_S,
            ProfileKind::Triangle => 400.0,
        }
    }

    /// Desired depth at `t` s from profile start (the start depth before it), for a profile
    /// `duration` s long.
    fn depth(self, t: f64, duration: f64) -> f64 {
        let t = t.max(0.0);
        match self {
            ProfileKind::Step => {
                if t < step_time(duration) {
                    1.0
                } else {
                    2.0
                }
            }
            ProfileKind::Sinusoid => paper::sinusoid_depth(t),
            ProfileKind::Triangle => paper::triangle_depth(t),
        }
    }
}

/// The profile as a mission for AUTO, t = 0 at its start, matching [`ProfileKind::depth`] over
/// `duration` s (the triangle's mission is its full 400 s; the analytic profile holds after it).
fn profile_mission(profile: ProfileKind, duration: f64) -> Result<Mission, String> {
    let mission = match profile {
        ProfileKind::Step => {
            // Speeds 0: each waypoint is a step; 1 m held for the first half, then 2 m.
            let half = step_time(duration);
            Mission::new(
                vec![
                    MissionItem::home(),
                    MissionItem::change_speed(1, SPEED_TYPE_CLIMB, 0.0),
                    MissionItem::change_speed(2, SPEED_TYPE_DESCENT, 0.0),
                    MissionItem::waypoint(3, 1.0, half),
                    MissionItem::waypoint(4, 2.0, duration - half),
                ],
                &MissionLimits::default(),
            )
        }
        ProfileKind::Sinusoid => paper::sinusoid_mission(duration, paper::SINUSOID_SPACING_S),
        ProfileKind::Triangle => paper::triangle_mission(),
    };
    mission.map_err(|e| format!("the {} mission: {e}", profile.key()))
}

/// When the step profile steps from 1 to 2 m.
fn step_time(duration: f64) -> f64 {
    duration / 2.0
}

/// Who holds the depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Controller {
    /// ArduSub's ALT_HOLD, setpoints streamed straight to the vehicle.
    AltHold,
    /// The depthpilot daemon in GUIDED, setpoints streamed to its GCS face.
    Depthpilot,
}

impl Controller {
    const ALL: [Controller; 2] = [Controller::AltHold, Controller::Depthpilot];

    fn key(self) -> &'static str {
        match self {
            Controller::AltHold => "althold",
            Controller::Depthpilot => "depthpilot",
        }
    }

    fn label(self) -> &'static str {
        match self {
            Controller::AltHold => "ArduSub ALT_HOLD",
            Controller::Depthpilot => "depthpilot",
        }
    }

    fn parse(name: &str) -> Option<Controller> {
        Self::ALL.into_iter().find(|c| c.key() == name.trim())
    }

    /// The mode flown on the control link.
    fn mode(self) -> u32 {
        match self {
            Controller::AltHold => ALT_HOLD,
            Controller::Depthpilot => GUIDED,
        }
    }
}

/// How depthpilot is given the profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthpilotMode {
    /// GUIDED: setpoints streamed at 6 Hz, so the MPC sees only the current target.
    Guided,
    /// AUTO: the profile uploaded as a mission, so the MPC previews it.
    Auto,
}

impl DepthpilotMode {
    fn key(self) -> &'static str {
        match self {
            DepthpilotMode::Guided => "guided",
            DepthpilotMode::Auto => "auto",
        }
    }
}

/// What `experiment ardusub` runs, validated.
#[derive(Debug, Clone)]
pub struct ArdusubOptions {
    /// ArduSub SITL's `run.sh`.
    pub sitl: PathBuf,
    /// SITL speed-up.
    pub speedup: f64,
    /// Profiles, in order.
    pub profiles: Vec<ProfileKind>,
    /// Controllers, in order, per profile.
    pub controllers: Vec<Controller>,
    /// The daemon's config file (`run --config`), checked when the options are.
    pub config: Option<PathBuf>,
    /// `NAME=VALUE` overrides for the daemon, checked against the parameter table.
    pub params: Vec<String>,
    /// Profile length override [s].
    pub duration: Option<f64>,
    /// Directory for CSVs and SVGs.
    pub out: PathBuf,
    /// JSON instead of a table.
    pub json: bool,
    /// How depthpilot flies the profile.
    pub depthpilot_mode: DepthpilotMode,
}

impl ArdusubOptions {
    /// Checks the command line; every problem is a one-line bad-argument error.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        sitl: Option<PathBuf>,
        speedup: Option<f64>,
        profiles: &[String],
        controllers: &[String],
        config: Option<PathBuf>,
        params: &[String],
        duration: Option<f64>,
        out: PathBuf,
        json: bool,
        depthpilot_mode: Option<&str>,
    ) -> Result<ArdusubOptions, Exit> {
        let sitl = match sitl {
            Some(path) => path,
            None => match std::env::var_os(SITL_ENV).filter(|v| !v.is_empty()) {
                Some(path) => PathBuf::from(path),
                None => {
                    return Err(bad(format!(
                        "experiment ardusub: no ArduSub SITL: pass --sitl PATH (its run.sh) or set {SITL_ENV}"
                    )))
                }
            },
        };
        if !sitl.is_file() {
            return Err(bad(format!(
                "experiment ardusub: ArduSub SITL {} is not a file (expected its run.sh)",
                sitl.display()
            )));
        }
        let depthpilot_mode = match depthpilot_mode.map(str::trim) {
            None | Some("guided") => DepthpilotMode::Guided,
            Some("auto") => DepthpilotMode::Auto,
            Some(other) => {
                return Err(bad(format!(
                    "experiment ardusub: --depthpilot-mode {other}: must be guided or auto"
                )))
            }
        };
        let speedup = speedup.unwrap_or(DEFAULT_SPEEDUP);
        if !(speedup.is_finite() && (1.0..=20.0).contains(&speedup)) {
            return Err(bad(format!(
                "experiment ardusub: --speedup {speedup}: must be in 1..20 (4..10 is reliable on 2 cores)"
            )));
        }
        let profiles = parse_list(
            profiles,
            &ProfileKind::ALL,
            ProfileKind::parse,
            "--profiles",
        )?;
        let controllers = parse_list(
            controllers,
            &Controller::ALL,
            Controller::parse,
            "--controllers",
        )?;
        if let Some(d) = duration {
            if !(d.is_finite() && (10.0..=3600.0).contains(&d)) {
                return Err(bad(format!(
                    "experiment ardusub: --duration {d}: must be in 10..3600 s"
                )));
            }
        }
        // The daemon would refuse them too, but only after a SITL boot: refuse them here.
        let cli = params
            .iter()
            .map(|arg| parse_param_arg(arg))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| bad(format!("experiment ardusub: {e}")))?;
        let configured = match &config {
            Some(path) => {
                load_config(path, &[])
                    .map_err(|e| bad(format!("experiment ardusub: {e}")))?
                    .params
            }
            None => Vec::new(),
        };
        startup_store(&configured, None, &cli)
            .map_err(|e| bad(format!("experiment ardusub: {e}")))?;
        Ok(ArdusubOptions {
            sitl,
            speedup,
            profiles,
            controllers,
            config,
            params: params.to_vec(),
            duration,
            out,
            json,
            depthpilot_mode,
        })
    }
}

/// A comma list of names (all when empty), each known, none twice.
fn parse_list<T: Copy + PartialEq>(
    names: &[String],
    all: &[T],
    parse: fn(&str) -> Option<T>,
    flag: &str,
) -> Result<Vec<T>, Exit> {
    if names.is_empty() {
        return Ok(all.to_vec());
    }
    let mut out = Vec::new();
    for name in names {
        let item = parse(name).ok_or_else(|| {
            bad(format!(
                "experiment ardusub: {flag}: unknown '{}'",
                name.trim()
            ))
        })?;
        if !out.contains(&item) {
            out.push(item);
        }
    }
    Ok(out)
}

/// One flight's record.
#[derive(Debug, Clone)]
pub struct Flight {
    /// Profile flown.
    pub profile: ProfileKind,
    /// Who flew it.
    pub controller: Controller,
    /// How it was flown: "althold", "guided" or "auto".
    pub mode: &'static str,
    /// Profile length [s].
    pub duration: f64,
    /// LOCAL_POSITION_NED samples from 10 s before profile start to its end: (t from profile
    /// start on the vehicle's clock [s], z [m, down]).
    pub samples: Vec<(f64, f64)>,
    /// ARM commands sent until the vehicle reported armed.
    pub arm_attempts: u32,
    /// The vehicle's distinct refusal texts while arming.
    pub arm_refusals: Vec<String>,
    /// Vehicle time of the first LOCAL_POSITION_NED [s].
    pub origin_at: f64,
    /// Vehicle seconds from reaching the start depth's neighbourhood to settled; None when the
    /// settle phase timed out and the profile started anyway.
    pub settled_after: Option<f64>,
    /// ArduSub's own custom modes while armed (depthpilot must keep it in MANUAL, 19).
    pub vehicle_modes: BTreeSet<u32>,
    /// Vehicle seconds of the whole run, boot to end.
    pub vehicle_seconds: f64,
    /// Wall seconds of the whole run.
    pub wall_seconds: f64,
}

/// The scores of one flight, on LOCAL_POSITION_NED.z against the analytic profile.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    /// Error statistics over the whole profile.
    pub stats: metrics::ErrorStats,
    /// Step: settling time to 5 cm of 2 m after the step [s] (None: never settled).
    pub settling: Option<f64>,
    /// Step: overshoot past 2 m [% of the step].
    pub overshoot: Option<f64>,
    /// Step: error statistics of the hold at 1 m before the step.
    pub hold: Option<metrics::ErrorStats>,
    /// Mean signed error (depth - desired) over the profile [m]: a depth-frame offset shows here.
    pub mean: f64,
    /// LOCAL_POSITION_NED samples per vehicle second in the profile.
    pub rate_hz: f64,
}

/// Scores a flight; None when it has no samples in the profile.
pub fn score(flight: &Flight) -> Option<Score> {
    let d = flight.duration;
    let t: Vec<f64> = flight.samples.iter().map(|s| s.0).collect();
    let z: Vec<f64> = flight.samples.iter().map(|s| s.1).collect();
    let zd: Vec<f64> = t.iter().map(|&ti| flight.profile.depth(ti, d)).collect();
    let stats = metrics::error_stats(&t, &z, &zd, 0.0, d)?;
    let errors: Vec<f64> = t
        .iter()
        .zip(z.iter().zip(&zd))
        .filter(|(&ti, _)| (0.0..=d).contains(&ti))
        .map(|(_, (z, zd))| z - zd)
        .collect();
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    let (settling, overshoot, hold) = if flight.profile == ProfileKind::Step {
        let ts = step_time(d);
        let step = metrics::Step {
            at: ts,
            until: d,
            from: 1.0,
            to: 2.0,
            band: STEP_BAND,
        };
        let response = metrics::step_response(&t, &z, &step);
        // The hold window ends just before the step so its setpoint change is not counted.
        let hold = metrics::error_stats(&t, &z, &zd, 0.0, ts - 1e-3);
        (
            response.settling_time,
            Some(response.overshoot_percent),
            hold,
        )
    } else {
        (None, None, None)
    };
    Some(Score {
        stats,
        settling,
        overshoot,
        hold,
        mean,
        rate_hz: stats.samples as f64 / d,
    })
}

// ---------------------------------------------------------------------------------------------
// Processes: the SITL and the daemon, killed when dropped.
// ---------------------------------------------------------------------------------------------

/// A child process killed (and reaped) when dropped.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Instances handed out by this process, so its runs never reuse one another's ports.
static NEXT_INSTANCE: AtomicU16 = AtomicU16::new(0);

/// A SITL instance whose ports (SERIAL0..2 = 5760 + 10 N + 0, 2, 3) are free now.
fn free_instance() -> Result<u16, Exit> {
    // SITL keeps the instance in a byte (-I 272 listens as 16), so stay in 20..250; start from
    // the process id so parallel runs on one machine start apart.
    let base = std::process::id() as u16 % 230;
    for _ in 0..230 {
        let n = 20 + (base + NEXT_INSTANCE.fetch_add(1, Ordering::Relaxed) % 230) % 230;
        let port = 5760 + 10 * n;
        let free = [port, port + 2, port + 3]
            .iter()
            .all(|&p| std::net::TcpListener::bind(("127.0.0.1", p)).is_ok());
        if free {
            return Ok(n);
        }
    }
    Err(failed("experiment ardusub: no free SITL instance (ports)"))
}

/// A free UDP port on loopback for the daemon's GCS link.
fn free_udp_port() -> Result<u16, Exit> {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .map_err(|e| failed(format!("experiment ardusub: no free UDP port: {e}")))
}

fn log_file(path: &Path) -> Result<(Stdio, Stdio), Exit> {
    let file = File::create(path)
        .map_err(|e| failed(format!("experiment ardusub: {}: {e}", path.display())))?;
    let copy = file
        .try_clone()
        .map_err(|e| failed(format!("experiment ardusub: {}: {e}", path.display())))?;
    Ok((Stdio::from(file), Stdio::from(copy)))
}

/// The last lines of a log, for an error message.
fn tail(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    lines[lines.len().saturating_sub(3)..].join(" | ")
}

// ---------------------------------------------------------------------------------------------
// The pilot: phases of one flight, driven by messages and vehicle time.
// ---------------------------------------------------------------------------------------------

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Arming,
    Origin,
    Mode {
        since: f64,
    },
    Settle {
        since: f64,
    },
    /// AUTO: MISSION_START sent at `sent` (repeated until the daemon reports AUTO).
    Start {
        since: f64,
        sent: f64,
    },
    Profile {
        t0: f64,
    },
    Done,
}

/// Messages to send, per link.
#[derive(Default)]
struct Sends {
    control: Vec<MavMessage>,
    observer: Vec<MavMessage>,
}

struct Pilot {
    controller: Controller,
    profile: ProfileKind,
    duration: f64,
    phase: Phase,
    /// Newest vehicle time seen on either link [s].
    now: f64,
    /// The vehicle on the control link (ArduSub or depthpilot) as we see it, and our
    /// keep-alives, arming and mode requests on the vehicle's clock.
    client: GcsClient,
    interval_acked: bool,
    samples: Vec<(f64, f64)>,
    texts: Vec<String>,
    origin_at: Option<f64>,
    phase_started: f64,
    settle_started: f64,
    settled_after: Option<f64>,
    profile_t0: Option<f64>,
    vehicle_modes: BTreeSet<u32>,
    next_heartbeat_wall: f64,
    next_interval: f64,
    next_setpoint: f64,
    failure: Option<String>,
    notes: Vec<String>,
    /// AUTO: the mission to upload; None flies GUIDED setpoints.
    mission: Option<Mission>,
    /// AUTO: the daemon acknowledged the upload.
    uploaded: bool,
    next_count: f64,
    /// Answers to the daemon's mission requests, sent at the next poll.
    replies: Vec<MavMessage>,
}

impl Pilot {
    fn new(controller: Controller, profile: ProfileKind, duration: f64) -> Pilot {
        Pilot {
            controller,
            profile,
            duration,
            phase: Phase::Arming,
            now: 0.0,
            client: GcsClient::new(0.0),
            interval_acked: false,
            samples: Vec::new(),
            texts: Vec::new(),
            origin_at: None,
            phase_started: 0.0,
            settle_started: 0.0,
            settled_after: None,
            profile_t0: None,
            vehicle_modes: BTreeSet::new(),
            next_heartbeat_wall: 0.0,
            next_interval: 0.0,
            next_setpoint: 0.0,
            failure: None,
            notes: Vec::new(),
            mission: None,
            uploaded: false,
            next_count: 0.0,
            replies: Vec::new(),
        }
    }

    /// Flies `mission` in AUTO instead of streaming setpoints.
    fn with_mission(mut self, mission: Mission) -> Pilot {
        self.mission = Some(mission);
        self
    }

    /// The daemon's side of the upload: item requests and the final MISSION_ACK.
    fn on_mission(&mut self, sysid: u8, message: &MavMessage) {
        let Some(mission) = &self.mission else {
            return;
        };
        match message {
            MavMessage::MISSION_REQUEST_INT(r) => {
                if let Some(item) = mission.items().get(usize::from(r.seq)) {
                    self.replies.push(MavMessage::MISSION_ITEM_INT(
                        item.to_mavlink_int((sysid, 1), MavMissionType::MAV_MISSION_TYPE_MISSION),
                    ));
                }
                // Requests mean the count arrived: stop repeating it.
                self.next_count = f64::INFINITY;
            }
            MavMessage::MISSION_ACK(a) if !self.uploaded => {
                if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED {
                    self.uploaded = true;
                    self.notes.push(format!(
                        "mission of {} items uploaded at {:.1} s",
                        mission.len(),
                        self.now
                    ));
                } else {
                    self.fail(format!("the daemon refused the mission ({:?})", a.mavtype));
                }
            }
            _ => {}
        }
    }

    fn clock(&mut self, message: &MavMessage) {
        if let Some(ms) = time_boot_ms(message) {
            self.now = self.now.max(f64::from(ms) / 1000.0);
        }
    }

    fn status_text(&mut self, message: &MavMessage) {
        if let MavMessage::STATUSTEXT(s) = message {
            let text = s.text.to_str().unwrap_or("").trim().to_string();
            if self.phase != Phase::Arming && !self.texts.contains(&text) {
                // What the vehicle or the daemon says in flight (failsafes, refusals), once each.
                self.notes.push(format!("at {:.1} s: \"{text}\"", self.now));
                self.texts.push(text);
            }
        }
    }

    /// A message from the control link: the vehicle itself (ALT_HOLD) or depthpilot's GCS face.
    fn on_control(&mut self, header: &MavHeader, message: &MavMessage) {
        self.clock(message);
        self.status_text(message);
        let known = self.client.refusals().len();
        self.client.on_message(header, message);
        // The vehicle's reasons not to arm, once each; the client words them for identify.
        self.client.take_notices();
        for text in &self.client.refusals()[known..] {
            self.notes
                .push(format!("arming refused: {text} (retrying)"));
        }
        self.on_mission(header.system_id as u8, message);
    }

    /// A message from the observer link (ArduSub's SERIAL1).
    fn on_observer(&mut self, message: &MavMessage) {
        self.clock(message);
        match message {
            MavMessage::HEARTBEAT(h)
                if h.mavtype == MavType::MAV_TYPE_SUBMARINE
                    && h.base_mode
                        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
                    && self.phase != Phase::Done =>
            {
                self.vehicle_modes.insert(h.custom_mode);
            }
            MavMessage::COMMAND_ACK(a)
                if a.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                    && a.result == MavResult::MAV_RESULT_ACCEPTED =>
            {
                self.interval_acked = true;
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                let t = f64::from(p.time_boot_ms) / 1000.0;
                if self.origin_at.is_none() {
                    self.origin_at = Some(t);
                }
                if self.samples.last().is_none_or(|&(last, _)| t > last) {
                    self.samples.push((t, f64::from(p.z)));
                }
            }
            _ => {}
        }
    }

    fn fail(&mut self, why: String) {
        self.failure = Some(why);
        self.phase = Phase::Done;
    }

    fn target_depth(&self) -> f64 {
        match self.phase {
            Phase::Profile { t0 } | Phase::Start { sent: t0, .. } => {
                self.profile.depth(self.now - t0, self.duration)
            }
            _ => self.profile.depth(0.0, self.duration),
        }
    }

    /// Settled when the last `SETTLE.window` s of samples all lie within `SETTLE.near` of the start
    /// depth and the means of the window's two halves differ by at most `SETTLE.drift` (a slow
    /// approach is not settled; a controller's own noise does not keep it from settling).
    fn settled(&self) -> bool {
        let z0 = self.profile.depth(0.0, self.duration);
        let from = self.now - SETTLE.window;
        let recent: Vec<(f64, f64)> = self
            .samples
            .iter()
            .rev()
            .take_while(|s| s.0 >= from)
            .copied()
            .collect();
        let covers = recent.last().is_some_and(|s| s.0 <= from + 0.2);
        if !covers || recent.len() < 20 || recent.iter().any(|s| (s.1 - z0).abs() > SETTLE.near) {
            return false;
        }
        let mean = |half: &[(f64, f64)]| half.iter().map(|s| s.1).sum::<f64>() / half.len() as f64;
        let (late, early) = recent.split_at(recent.len() / 2);
        (mean(late) - mean(early)).abs() <= SETTLE.drift
    }

    /// What to send now, and phase changes. `wall` is for the daemon link's heartbeat only.
    fn poll(&mut self, wall: f64) -> Sends {
        let mut s = Sends::default();
        let now = self.now;
        if self.phase == Phase::Done {
            return s;
        }
        // Keep-alives: GCS heartbeat at 1 Hz of vehicle time (and of wall time for the daemon,
        // whose ground-station timeout runs on wall time); neutral sticks for ArduSub at 10 Hz.
        if wall >= self.next_heartbeat_wall {
            self.client.hurry_heartbeat();
        }
        if let Some(heartbeat) = self.client.heartbeat(now) {
            s.control.push(heartbeat);
            self.next_heartbeat_wall = wall + 1.0;
        }
        let Some(target) = self.client.vehicle() else {
            return s;
        };
        s.control.append(&mut self.replies);
        if self.controller == Controller::AltHold {
            s.control.extend(self.client.manual_control(now, 500, 0.1));
        }
        if !self.interval_acked && now >= self.next_interval {
            s.observer.push(vehicle::set_message_interval(
                target,
                LOCAL_POSITION_NED_ID,
                OBSERVER_INTERVAL_US,
            ));
            self.next_interval = now + 2.0;
        }
        match self.phase {
            Phase::Arming => {
                if self.client.armed() {
                    self.notes.push(format!(
                        "armed at {now:.1} s after {} attempt(s)",
                        self.client.arm_attempts()
                    ));
                    self.phase = Phase::Origin;
                    self.phase_started = now;
                } else if now > TIMEOUT.arm {
                    let why = self.client.refusals().last().cloned().unwrap_or_default();
                    self.fail(format!(
                        "the vehicle did not arm in {} s ({} attempts; last refusal: {why})",
                        TIMEOUT.arm,
                        self.client.arm_attempts()
                    ));
                } else if now > 0.0 {
                    s.control.extend(self.client.arm(now, 2.0));
                }
            }
            Phase::Origin => {
                if let Some(at) = self.origin_at {
                    self.notes.push(format!("EKF origin at {at:.1} s"));
                    self.phase = Phase::Mode { since: now };
                } else if now - self.phase_started > TIMEOUT.origin {
                    self.fail(format!(
                        "no LOCAL_POSITION_NED (EKF origin) within {} s",
                        TIMEOUT.origin
                    ));
                }
            }
            Phase::Mode { since } => {
                let mode = self.controller.mode();
                if self.client.mode() == Some(mode) {
                    self.phase = Phase::Settle { since: now };
                    self.settle_started = now;
                    self.next_setpoint = now;
                } else if now - since > TIMEOUT.mode {
                    self.fail(format!(
                        "mode {mode} not entered within {} s (mode is {:?})",
                        TIMEOUT.mode,
                        self.client.mode()
                    ));
                } else {
                    s.control.extend(self.client.set_mode(now, mode, 1.0));
                }
            }
            Phase::Settle { since } => {
                // AUTO: the mission is uploaded while the vehicle settles, and must be in first.
                if let Some(mission) = self.mission.as_ref().filter(|_| !self.uploaded) {
                    if now >= self.next_count {
                        s.control
                            .push(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                                count: mission.len() as u16,
                                target_system: target,
                                target_component: 1,
                                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                                opaque_id: 0,
                            }));
                        self.next_count = now + 2.0;
                    }
                    if now - since > TIMEOUT.settle {
                        self.fail(format!(
                            "the mission was not uploaded within {} s",
                            TIMEOUT.settle
                        ));
                    }
                } else if self.settled() {
                    self.settled_after = Some(now - since);
                    self.start_profile();
                } else if now - since > TIMEOUT.settle {
                    self.notes.push(format!(
                        "not settled at the start depth within {} s; profile started anyway",
                        TIMEOUT.settle
                    ));
                    self.start_profile();
                }
            }
            Phase::Start { since, sent } => {
                if self.client.mode() == Some(AUTO) {
                    // t = 0 when the MISSION_START that took was sent, on the vehicle's clock.
                    self.phase = Phase::Profile { t0: sent };
                    self.profile_t0 = Some(sent);
                } else if now - since > TIMEOUT.mode {
                    self.fail(format!(
                        "AUTO not entered within {} s of MISSION_START (mode is {:?})",
                        TIMEOUT.mode,
                        self.client.mode()
                    ));
                } else if now - sent >= 1.0 {
                    s.control.push(mission_start(target));
                    self.phase = Phase::Start { since, sent: now };
                }
            }
            Phase::Profile { t0 } => {
                if now - t0 > self.duration + 0.5 {
                    self.phase = Phase::Done;
                    return s;
                }
            }
            Phase::Done => {}
        }
        // AUTO flies the mission: setpoints only until MISSION_START.
        let streams = match self.phase {
            Phase::Settle { .. } => true,
            Phase::Profile { .. } => self.mission.is_none(),
            _ => false,
        };
        if streams && now >= self.next_setpoint {
            s.control.push(gcs_client::ardusub_depth_target(
                target,
                self.target_depth(),
            ));
            // The next slot of a fixed 6 Hz grid (skipping slots a stalled clock jumped over).
            let period = 1.0 / SETPOINT_HZ;
            let base = match self.phase {
                Phase::Profile { t0 } => t0,
                _ => self.settle_started,
            };
            let k = ((now - base) / period).floor() + 1.0;
            self.next_setpoint = base + k * period;
        }
        s
    }

    fn start_profile(&mut self) {
        let t0 = self.now;
        if self.mission.is_some() {
            self.phase = Phase::Start {
                since: t0,
                sent: f64::NEG_INFINITY,
            };
            return;
        }
        self.phase = Phase::Profile { t0 };
        self.profile_t0 = Some(t0);
        self.next_setpoint = t0;
    }

    fn t0(&self) -> Option<f64> {
        self.profile_t0
    }
}

/// MISSION_START from the first item, as ArduSub's ground stations send it.
fn mission_start(target: u8) -> MavMessage {
    gcs_client::command(target, MavCmd::MAV_CMD_MISSION_START, 0.0, 0.0)
}

/// Flies one profile with one controller on a fresh SITL boot.
pub fn fly(
    options: &ArdusubOptions,
    profile: ProfileKind,
    controller: Controller,
    progress: &mut dyn FnMut(&str),
) -> Result<Flight, Exit> {
    let started = Instant::now();
    let duration = options.duration.unwrap_or(profile.default_duration());
    let instance = free_instance()?;
    let port = 5760 + 10 * instance;
    let dir = std::env::temp_dir().join(format!(
        "depthpilot-ardusub-{}-{instance}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)
        .map_err(|e| failed(format!("experiment ardusub: {}: {e}", dir.display())))?;
    let sitl_log = dir.join("sitl.log");
    let (out, err) = log_file(&sitl_log)?;
    let sitl = Command::new(&options.sitl)
        .arg("-I")
        .arg(instance.to_string())
        .arg("--speedup")
        .arg(options.speedup.to_string())
        .arg("--dir")
        .arg(dir.join("sitl"))
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .map_err(|e| {
            failed(format!(
                "experiment ardusub: cannot start {}: {e}",
                options.sitl.display()
            ))
        })?;
    let mut sitl = Killed(sitl);
    progress(&format!(
        "{}/{}: SITL -I {instance} (tcp {port}) at {}x in {}",
        profile.key(),
        controller.key(),
        options.speedup,
        dir.display()
    ));
    // The daemon's output, tlog and step CSV go to --out: they explain its numbers.
    let daemon_logs = options
        .out
        .join(format!("ardusub_{}_depthpilot", profile.key()));
    let daemon_log = daemon_logs.join("depthpilot.log");
    if controller == Controller::Depthpilot {
        let _ = std::fs::remove_dir_all(&daemon_logs);
        std::fs::create_dir_all(&daemon_logs).map_err(|e| {
            failed(format!(
                "experiment ardusub: {}: {e}",
                daemon_logs.display()
            ))
        })?;
    }
    let (mut daemon, control_address) = match controller {
        Controller::AltHold => (None, format!("tcpout:127.0.0.1:{port}")),
        Controller::Depthpilot => {
            let gcs_port = free_udp_port()?;
            let exe = std::env::current_exe()
                .map_err(|e| failed(format!("experiment ardusub: own executable: {e}")))?;
            let (out, err) = log_file(&daemon_log)?;
            let mut cmd = Command::new(exe);
            cmd.arg("run")
                .arg("--vehicle")
                .arg(format!("tcp:127.0.0.1:{port}"))
                .arg("--gcs")
                .arg(format!("udpin:127.0.0.1:{gcs_port}"))
                .arg("--no-state")
                .arg("--quiet")
                .arg("--log-dir")
                .arg(&daemon_logs);
            if let Some(config) = &options.config {
                cmd.arg("--config").arg(config);
            }
            for p in &options.params {
                cmd.arg("--param").arg(p);
            }
            let child = cmd
                .stdin(Stdio::null())
                .stdout(out)
                .stderr(err)
                .spawn()
                .map_err(|e| failed(format!("experiment ardusub: cannot start the daemon: {e}")))?;
            (Some(Killed(child)), format!("udpout:127.0.0.1:{gcs_port}"))
        }
    };
    let control_address: LinkAddress = control_address
        .parse()
        .map_err(|e| failed(format!("experiment ardusub: {e}")))?;
    let observer_address: LinkAddress = format!("tcpout:127.0.0.1:{}", port + 2)
        .parse()
        .map_err(|e| failed(format!("experiment ardusub: {e}")))?;

    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| failed(format!("experiment ardusub: tokio runtime: {e}")))?;
    let auto =
        controller == Controller::Depthpilot && options.depthpilot_mode == DepthpilotMode::Auto;
    let mut pilot = Pilot::new(controller, profile, duration);
    if auto {
        let mission = profile_mission(profile, duration)
            .map_err(|e| failed(format!("experiment ardusub: {e}")))?;
        pilot = pilot.with_mission(mission);
    }
    let mode = match controller {
        Controller::AltHold => "althold",
        Controller::Depthpilot => options.depthpilot_mode.key(),
    };
    let result: Result<(), String> = runtime.block_on(async {
        let mut control = ClientLink::open(&control_address)
            .await
            .map_err(|e| e.message)?;
        // SITL opens SERIAL1 only once a client is on SERIAL0; tcpout keeps retrying until then.
        let mut observer = ClientLink::open_as(&observer_address, 254, 191)
            .await
            .map_err(|e| e.message)?;
        let mut last_now = pilot.now;
        let mut last_advance = Instant::now();
        while pilot.phase != Phase::Done {
            tokio::select! {
                frame = control.recv() => match frame {
                    Ok(frame) => pilot.on_control(&frame.header, &frame.message),
                    Err(_) => tokio::time::sleep(Duration::from_millis(20)).await,
                },
                frame = observer.recv() => match frame {
                    Ok(frame) => pilot.on_observer(&frame.message),
                    Err(_) => tokio::time::sleep(Duration::from_millis(20)).await,
                },
                _ = tokio::time::sleep(Duration::from_millis(5)) => {}
            }
            let wall = started.elapsed().as_secs_f64();
            for note in std::mem::take(&mut pilot.notes) {
                progress(&format!("{}/{}: {note}", profile.key(), controller.key()));
            }
            let sends = pilot.poll(wall);
            for m in &sends.control {
                let _ = control.send(m).await;
            }
            for m in &sends.observer {
                let _ = observer.send(m).await;
            }
            if pilot.now > last_now {
                last_now = pilot.now;
                last_advance = Instant::now();
            } else if last_advance.elapsed().as_secs_f64() > STALL_WALL {
                pilot.fail(format!(
                    "no vehicle time for {STALL_WALL} s of wall time (at {last_now:.1} s)"
                ));
            }
            if let Ok(Some(status)) = sitl.0.try_wait() {
                pilot.fail(format!("the SITL exited ({status})"));
            }
            if let Some(d) = daemon.as_mut() {
                if let Ok(Some(status)) = d.0.try_wait() {
                    pilot.fail(format!(
                        "the daemon exited ({status}): {}",
                        tail(&daemon_log)
                    ));
                }
            }
        }
        if controller == Controller::Depthpilot {
            // A clean end: disarm through the daemon (neutral thrust) before it is stopped.
            if let Some(disarm) = pilot.client.disarm() {
                let _ = control.send(&disarm).await;
            }
        }
        Ok(())
    });
    for note in std::mem::take(&mut pilot.notes) {
        progress(&format!("{}/{}: {note}", profile.key(), controller.key()));
    }
    drop(daemon.take());
    drop(sitl);
    let failure = result.err().or(pilot.failure.take());
    if let Some(why) = failure {
        return Err(failed(format!(
            "experiment ardusub: {}/{}: {why} (logs kept in {}; SITL: {})",
            profile.key(),
            controller.key(),
            dir.display(),
            tail(&sitl_log)
        )));
    }
    let _ = std::fs::remove_dir_all(&dir);
    let t0 = pilot.t0().unwrap_or(pilot.now);
    let vehicle_seconds = pilot.now;
    let samples = pilot
        .samples
        .iter()
        .map(|&(t, z)| (t - t0, z))
        .filter(|&(t, _)| t >= -10.0 && t <= duration)
        .collect();
    Ok(Flight {
        profile,
        controller,
        mode,
        duration,
        samples,
        arm_attempts: pilot.client.arm_attempts(),
        arm_refusals: pilot.client.refusals().to_vec(),
        origin_at: pilot.origin_at.unwrap_or(f64::NAN),
        settled_after: pilot.settled_after,
        vehicle_modes: pilot.vehicle_modes,
        vehicle_seconds,
        wall_seconds: started.elapsed().as_secs_f64(),
    })
}

// ---------------------------------------------------------------------------------------------
// The command: runs, table or JSON, CSVs and SVGs.
// ---------------------------------------------------------------------------------------------

fn mm(v: f64) -> String {
    format!("{:.1}", v * 1000.0)
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".to_string(), |v| format!("{v:.digits$}"))
}

fn flight_json(flight: &Flight, score: Option<&Score>) -> Value {
    let manual_kept = match flight.controller {
        Controller::Depthpilot => json!(flight
            .vehicle_modes
            .iter()
            .all(|&m| m == VEHICLE_MANUAL_MODE)),
        Controller::AltHold => Value::Null,
    };
    let num = |v: Option<f64>| {
        v.filter(|v| v.is_finite())
            .map_or(Value::Null, |v| json!(v))
    };
    json!({
        "profile": flight.profile.key(),
        "controller": flight.controller.key(),
        "mode": flight.mode,
        "duration_s": flight.duration,
        "mae_m": num(score.map(|s| s.stats.mae)),
        "mean_m": num(score.map(|s| s.mean)),
        "std_m": num(score.map(|s| s.stats.std)),
        "max_m": num(score.map(|s| s.stats.max)),
        "samples": score.map_or(0, |s| s.stats.samples),
        "rate_hz": num(score.map(|s| s.rate_hz)),
        "settling_s": num(score.and_then(|s| s.settling)),
        "overshoot_percent": num(score.and_then(|s| s.overshoot)),
        "hold_std_m": num(score.and_then(|s| s.hold.map(|h| h.std))),
        "hold_mae_m": num(score.and_then(|s| s.hold.map(|h| h.mae))),
        "arm_attempts": flight.arm_attempts,
        "arm_refusals": flight.arm_refusals,
        "origin_at_s": num(Some(flight.origin_at)),
        "settled_after_s": num(flight.settled_after),
        "vehicle_modes": flight.vehicle_modes.iter().collect::<Vec<_>>(),
        "manual_kept": manual_kept,
        "vehicle_seconds": flight.vehicle_seconds,
        "wall_seconds": flight.wall_seconds,
    })
}

fn write_csv(path: &Path, flight: &Flight) -> Result<(), String> {
    let err = |e: csv::Error| format!("{}: {e}", path.display());
    let mut w = csv::Writer::from_path(path).map_err(err)?;
    w.write_record(["t", "depth", "z_d", "error"])
        .map_err(err)?;
    for &(t, z) in &flight.samples {
        let zd = flight.profile.depth(t, flight.duration);
        w.write_record([
            format!("{t:.3}"),
            format!("{z:.5}"),
            format!("{zd:.5}"),
            format!("{:.5}", z - zd),
        ])
        .map_err(err)?;
    }
    w.flush().map_err(|e| format!("{}: {e}", path.display()))
}

/// Depth vs reference and the error, for every controller that flew `profile`.
fn write_svg(path: &Path, profile: ProfileKind, flights: &[&Flight]) -> Result<(), String> {
    let Some(first) = flights.first() else {
        return Ok(());
    };
    let d = first.duration;
    let grid: Vec<f64> = (0..=(d * 10.0) as usize).map(|i| i as f64 / 10.0).collect();
    let reference: Vec<f64> = grid.iter().map(|&t| profile.depth(t, d)).collect();
    let mut depth = Panel::new("Depth (LOCAL_POSITION_NED.z)", "depth [m]")
        .with(Series::new("reference", &grid, &reference).dashed());
    depth.inverted = true;
    let mut error = Panel::new("Tracking error", "error [mm]");
    for f in flights {
        let (t, z): (Vec<f64>, Vec<f64>) = f.samples.iter().filter(|s| s.0 >= 0.0).copied().unzip();
        let e: Vec<f64> = t
            .iter()
            .zip(&z)
            .map(|(&t, &z)| 1000.0 * (z - profile.depth(t, d)))
            .collect();
        depth = depth.with(Series::new(f.controller.label(), &t, &z));
        error = error.with(Series::new(f.controller.label(), &t, &e));
    }
    time_series_svg(
        path,
        &format!("ArduSub SITL, {}: ALT_HOLD vs depthpilot", profile.key()),
        &[depth, error],
    )
    .map_err(|e| e.to_string())
}

/// Runs `depthpilot experiment ardusub`.
pub fn run(options: &ArdusubOptions) -> Result<(), Exit> {
    let mut flights = Vec::new();
    let mut progress = |line: &str| eprintln!("ardusub: {line}");
    for &profile in &options.profiles {
        for &controller in &options.controllers {
            let flight = fly(options, profile, controller, &mut progress)?;
            let s = score(&flight);
            progress(&format!(
                "{}/{}: MAE {} mm, std {} mm, settling {} s ({:.0} s wall)",
                profile.key(),
                controller.key(),
                s.map_or("-".into(), |s| mm(s.stats.mae)),
                s.map_or("-".into(), |s| mm(s.stats.std)),
                opt(s.and_then(|s| s.settling), 2),
                flight.wall_seconds
            ));
            flights.push(flight);
        }
    }
    std::fs::create_dir_all(&options.out).map_err(|e| {
        failed(format!(
            "experiment ardusub: {}: {e}",
            options.out.display()
        ))
    })?;
    for f in &flights {
        let path = options.out.join(format!(
            "ardusub_{}_{}.csv",
            f.profile.key(),
            f.controller.key()
        ));
        write_csv(&path, f).map_err(|e| failed(format!("experiment ardusub: {e}")))?;
    }
    for &profile in &options.profiles {
        let of: Vec<&Flight> = flights.iter().filter(|f| f.profile == profile).collect();
        let path = options.out.join(format!("ardusub_{}.svg", profile.key()));
        write_svg(&path, profile, &of).map_err(|e| failed(format!("experiment ardusub: {e}")))?;
    }
    if options.json {
        let runs: Vec<Value> = flights
            .iter()
            .map(|f| flight_json(f, score(f).as_ref()))
            .collect();
        let report = json!({
            "experiment": "ardusub",
            "speedup": options.speedup,
            "config": options.config.as_ref().map(|p| p.display().to_string()),
            "params": options.params,
            "out": options.out.display().to_string(),
            "runs": runs,
        });
        println!("{report}");
        return Ok(());
    }
    println!(
        "ArduSub SITL at {}x, scored on LOCAL_POSITION_NED.z on the vehicle's clock{}",
        options.speedup,
        if options.params.is_empty() {
            String::new()
        } else {
            format!("; depthpilot with {}", options.params.join(" "))
        }
    );
    println!(
        "{:<9} {:<11} {:<7} {:>8} {:>8} {:>8} {:>8} {:>9} {:>7} {:>9} {:>6} {:>7}",
        "profile",
        "controller",
        "mode",
        "MAE mm",
        "std mm",
        "max mm",
        "mean mm",
        "settle s",
        "over %",
        "hold std",
        "arms",
        "MANUAL"
    );
    for f in &flights {
        let s = score(f);
        let kept = match f.controller {
            Controller::Depthpilot => {
                if f.vehicle_modes.iter().all(|&m| m == VEHICLE_MANUAL_MODE) {
                    "kept"
                } else {
                    "LOST"
                }
            }
            Controller::AltHold => "-",
        };
        println!(
            "{:<9} {:<11} {:<7} {:>8} {:>8} {:>8} {:>8} {:>9} {:>7} {:>9} {:>6} {:>7}",
            f.profile.key(),
            f.controller.key(),
            f.mode,
            s.map_or("-".into(), |s| mm(s.stats.mae)),
            s.map_or("-".into(), |s| mm(s.stats.std)),
            s.map_or("-".into(), |s| mm(s.stats.max)),
            s.map_or("-".into(), |s| mm(s.mean)),
            opt(s.and_then(|s| s.settling), 2),
            opt(s.and_then(|s| s.overshoot), 1),
            s.and_then(|s| s.hold).map_or("-".into(), |h| mm(h.std)),
            f.arm_attempts,
            kept
        );
    }
    println!("CSVs and SVGs in {}", options.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flight(profile: ProfileKind, duration: f64, depth: impl Fn(f64) -> f64) -> Flight {
        let samples = (-200..=(duration * 20.0) as i64)
            .map(|i| {
                let t = i as f64 / 20.0;
                (t, depth(t))
            })
            .collect();
        Flight {
            profile,
            controller: Controller::AltHold,
            mode: "althold",
            duration,
            samples,
            arm_attempts: 1,
            arm_refusals: Vec::new(),
            origin_at: 41.0,
            settled_after: Some(10.0),
            vehicle_modes: BTreeSet::new(),
            vehicle_seconds: 100.0,
            wall_seconds: 20.0,
        }
    }

    #[test]
    fn auto_missions_fly_the_scored_profiles() {
        use crate::mission::MissionProfile;
        for (profile, d) in [
            (ProfileKind::Step, 60.0),
            (ProfileKind::Sinusoid, 200.0),
            (ProfileKind::Triangle, 400.0),
        ] {
            let mission = profile_mission(profile, d).unwrap();
            // Started from the profile's own start depth, as after settling in GUIDED.
            let flown = MissionProfile::build(&mission, profile.depth(0.0, d), 0.5).unwrap();
            for i in 0..=(d as usize * 10) {
                let t = i as f64 / 10.0;
                // Off by at most the sinusoid's chord error, away from the step's instant.
                if profile == ProfileKind::Step && (t - step_time(d)).abs() < 1e-6 {
                    continue;
                }
                let e = (flown.depth_at(t) - profile.depth(t, d)).abs();
                assert!(e < 1e-3, "{profile:?} at {t}: {e}");
            }
        }
    }

    #[test]
    fn sitl_instances_fit_in_a_byte() {
        for _ in 0..300 {
            let n = free_instance().unwrap();
            assert!((20..250).contains(&n), "{n}");
        }
    }

    #[test]
    fn a_step_is_scored_on_settling_hold_and_offset() {
        // 4 mm above 1 m with a 2 mm square wobble, then a first-order approach to 2 m (tau 0.5 s).
        let f = flight(ProfileKind::Step, 60.0, |t| {
            let wobble = if (t * 2.0).floor() as i64 % 2 == 0 {
                0.002
            } else {
                -0.002
            };
            if t < 30.0 {
                1.0 - 0.004 + wobble
            } else {
                2.0 - (-(t - 30.0) / 0.5).exp()
            }
        });
        let s = score(&f).unwrap();
        let settling = s.settling.unwrap();
        // 1 m -> within 5 cm: 0.5 ln 20 = 1.50 s, to the next 50 ms sample.
        assert!((1.45..1.6).contains(&settling), "{settling}");
        let hold = s.hold.unwrap();
        assert!((hold.std - 0.002).abs() < 2e-4, "{}", hold.std);
        assert!((hold.mae - 0.004).abs() < 5e-4, "{}", hold.mae);
        assert!(s.mean < 0.0 && s.overshoot == Some(0.0));
        assert!((s.rate_hz - 20.0).abs() < 0.1, "{}", s.rate_hz);
        // Samples before the profile start do not count.
        assert_eq!(s.stats.samples, 1201);
    }

    #[test]
    fn settling_needs_no_drift_not_silence() {
        let mut pilot = Pilot::new(Controller::Depthpilot, ProfileKind::Sinusoid, 100.0);
        // Noisy (+-1 cm) but steady 6 cm off the start depth: settled.
        for i in 0..300 {
            let t = i as f64 / 20.0;
            let noise = if i % 2 == 0 { 0.01 } else { -0.01 };
            pilot.samples.push((t, 1.44 + noise));
            pilot.now = t;
        }
        assert!(pilot.settled());
        // A slow approach (3 cm in 10 s) is not settled, nor is a depth 20 cm away.
        let mut slow = Pilot::new(Controller::Depthpilot, ProfileKind::Sinusoid, 100.0);
        let mut far = Pilot::new(Controller::Depthpilot, ProfileKind::Sinusoid, 100.0);
        for i in 0..300 {
            let t = i as f64 / 20.0;
            slow.samples.push((t, 1.4 + 0.003 * t));
            far.samples.push((t, 1.3));
            slow.now = t;
            far.now = t;
        }
        assert!(!slow.settled());
        assert!(!far.settled());
        // Too little history is not settled either.
        pilot.samples.truncate(100);
        pilot.now = 4.95;
        assert!(!pilot.settled());
    }
}

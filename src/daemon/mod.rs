//! The daemon's core, without sockets: it takes decoded frames from the ground-station and vehicle
//! links plus the time, and returns the frames to send. The async shell (`depthpilot run`) only moves
//! bytes, and the experiments drive the very same core in lockstep with the simulator.
//!
//! Two clocks come in. `wall` (seconds, monotonic) times link liveness, GCS timeouts and the
//! heartbeat. Vehicle time (`time_boot_ms` of the depth message) clocks the control loop, so a run
//! at 20x speed-up flies the same steps as one in real time.

// SET_MODE is deprecated but ground stations still send it.
#![allow(deprecated)]

mod commands;
pub mod gcs;
pub mod port;
pub mod step_record;
use step_record::StepRecord;
mod telemetry;
mod throttle_gain;
pub mod vehicle;

pub(crate) use throttle_gain::NAME as JS_THR_GAIN;

use mavlink::dialects::ardupilotmega::{MavMessage, MavSeverity, MavType};
use mavlink::MavHeader;

use crate::autopilot::force::Step as ForceStep;
use crate::autopilot::{force_anomaly, ForceMonitor, Latch, LatchEvent, Mode, TargetRamp};
use crate::control::controller::{ControllerError, DepthController, StepOutcome};
use crate::control::reference::DepthProfile;
use crate::control::thrust::{ThrustMap, NEUTRAL_Z};
use crate::mission::transfer::{MissionEvent, MissionService, Reply, TransferConfig};
use crate::mission::{MissionLimits, MissionProfile};
use crate::params::service::ParamService;
use crate::params::{GcsFailsafeAction, ParamStore, Params};
use vehicle::{DepthSample, DepthSource, PilotSticks, PressureModel, VehicleView};

/// Which side a frame goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Link {
    /// Every ground-station link.
    Gcs,
    /// The vehicle link.
    Vehicle,
}

/// A message to send.
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    /// Where.
    pub link: Link,
    /// What.
    pub message: MavMessage,
}

/// Our component id towards the GCS (the autopilot).
pub const AUTOPILOT_COMPID: u8 = 1;
/// Our component id towards the vehicle (as QGC: MAV_COMP_ID_MISSIONPLANNER).
pub const PILOT_COMPID: u8 = 190;

/// How often the MANUAL_CONTROL keep-alive goes to the vehicle, in vehicle or wall time [s].
const MANUAL_CONTROL_PERIOD: f64 = 0.1;
/// Samples of an unchanged depth before "frozen" may trip (with FS_DEPTH_TIMEOUT elapsed).
const FROZEN_MIN_SAMPLES: u32 = 5;
/// Metres below DP_MAX_DEPTH at which the max-depth failsafe clears.
const MAX_DEPTH_CLEAR_MARGIN: f64 = 0.2;
/// Depth at which SURFACE counts as surfaced and thrust goes neutral [m]. ArduSub's at-surface
/// depth is 0.10 m; the MPC's depth envelope (0 <= predicted depth) keeps the vehicle about 0.1 m
/// below the surface (measured 0.08-0.12 m in the simulator), so a smaller value never trips and
/// SURFACE would hover just below the surface with thrust. The (positively buoyant) vehicle floats
/// the last centimetres on neutral thrust.
const SURFACED_DEPTH: f64 = 0.15;
/// Above this depth the vehicle is in the surface layer (waves, partly out of the water), where
/// the vertical force changes by nature: no force watch there [m].
const FORCE_WATCH_MIN_DEPTH: f64 = 0.3;
/// The refused-samples warning clears this long (vehicle time) after the last refusal [s].
const SAMPLE_REJECT_HOLD: f64 = 2.0;
/// Failsafe reminder interval [s].
const FAILSAFE_REMINDER: f64 = 10.0;
/// A depth sample this far behind the last accepted one means the vehicle rebooted [s] (more
/// than any reordering of a link; less than any real boot).
const REBOOT_TIME_STEP_BACK: f64 = 1.0;

/// A mission being flown: its profile and the vehicle time it started.
struct MissionRun {
    profile: MissionProfile,
    start: f64,
    /// Index into the profile's nav timings of the first item not yet reached.
    next_reach: usize,
    /// Items reached but not yet told by STATUSTEXT (first, last, depth of the last).
    untold: Option<(u16, u16, f64)>,
    /// Mission time before which no further "Reached" text goes out.
    next_reach_text: f64,
    current_seq: u16,
    complete: bool,
}

struct MissionClock<'a> {
    profile: &'a MissionProfile,
    start: f64,
}

impl DepthProfile for MissionClock<'_> {
    fn depth_at(&self, t: f64) -> f64 {
        self.profile.depth_at(t - self.start)
    }
}

/// Latched failsafes.
struct Failsafes {
    gcs: Latch,
    depth: Latch,
    vehicle: Latch,
    max_depth: Latch,
    /// The vertical force left its trim (warning; the MPC keeps holding).
    force: Latch,
    /// Depth samples are being refused (warning; the controller keeps its estimate).
    samples: Latch,
}

/// A command forwarded to the vehicle whose ACK we relay back.
struct PendingVehicleCommand {
    command: mavlink::dialects::ardupilotmega::MavCmd,
    requester: (u8, u8),
    deadline: f64,
}

/// Depth-sample freshness, for refusing depth modes and for the depth failsafe.
struct DepthWatch {
    last_wall: Option<f64>,
    last_t: Option<f64>,
    frozen_value: f64,
    frozen_since: f64,
    frozen_count: u32,
    rejected: u64,
    /// Vehicle time of the newest refused sample (NaN, spike, time not advancing).
    last_reject_t: Option<f64>,
}

/// The daemon core. See the module docs.
pub struct Daemon {
    /// SYSID_THISMAV at start: every service answers to it until a restart.
    system_id: u8,
    params: ParamStore,
    snapshot: Params,
    param_service: ParamService,
    missions: MissionService,
    view: VehicleView,
    mode: Mode,
    armed_seen: bool,
    target: TargetRamp,
    mission_run: Option<MissionRun>,
    controller: Option<DepthController>,
    controller_error: Option<String>,
    /// `rebuild_generation` the controller was built at, and `revision` it was last tuned at.
    built_generation: u64,
    tuned_revision: u64,
    pilot: PilotSticks,
    pilot_wall: Option<f64>,
    last_pilot_vehicle_t: f64,
    failsafes: Failsafes,
    gcs_heartbeat_wall: Option<f64>,
    next_heartbeat: f64,
    next_param_stream: f64,
    last_manual_control_wall: f64,
    last_manual_control_t: f64,
    vehicle_streams_requested_at: Option<f64>,
    vehicle_mode_requested_at: f64,
    pending_vehicle_command: Option<PendingVehicleCommand>,
    mission_start_seq: u16,
    /// The item a mission interrupted by the depth failsafe resumes at (AUTO), if any.
    mission_paused: Option<u16>,
    /// The depth mode to re-enter when the depth failsafe that left it clears, still armed.
    resume_after_depth: Option<Mode>,
    /// Wall time of the first tick: without any vehicle heartbeat since, the link counts as
    /// lost after FS_VEH_TIMEOUT too.
    first_wall: Option<f64>,
    depth_watch: DepthWatch,
    last_z: i16,
    last_step: Option<StepOutcome>,
    /// Trim of the estimated disturbance force while holding depth.
    force_monitor: ForceMonitor,
    last_solve_us: f64,
    pressure_zero: Option<f64>,
    wall_per_vehicle_second: f64,
    steps: Vec<StepRecord>,
    statustexts_sent: u64,
    text_id: u16,
    uid: u64,
    /// The vehicle's JS_THR_GAIN: read at connect, set by THR_FULL, restored at exit.
    throttle_gain: throttle_gain::ThrottleGain,
}

impl Daemon {
    /// A daemon with these parameters. `speedup` is how much faster than the wall clock vehicle
    /// time runs (1 for real vehicles); wall-clock staleness checks are divided by it.
    pub fn new(params: ParamStore, speedup: f64) -> Daemon {
        let snapshot = params.snapshot();
        let speedup = if speedup.is_finite() && speedup > 0.0 {
            speedup
        } else {
            1.0
        };
        let mut daemon = Daemon {
            system_id: snapshot.sysid_thismav,
            param_service: ParamService::new(snapshot.sysid_thismav, AUTOPILOT_COMPID),
            missions: MissionService::new(TransferConfig {
                own: (snapshot.sysid_thismav, AUTOPILOT_COMPID),
                limits: mission_limits(&snapshot),
                ..TransferConfig::default()
            }),
            mission_start_seq: 1,
            mission_paused: None,
            resume_after_depth: None,
            first_wall: None,
            params,
            view: VehicleView::new(),
            mode: Mode::Manual,
            armed_seen: false,
            target: TargetRamp::hold(0.0, 0.0),
            mission_run: None,
            controller: None,
            controller_error: None,
            built_generation: u64::MAX,
            tuned_revision: u64::MAX,
            pilot: PilotSticks::NEUTRAL,
            pilot_wall: None,
            last_pilot_vehicle_t: f64::NEG_INFINITY,
            failsafes: Failsafes {
                gcs: Latch::new(FAILSAFE_REMINDER),
                depth: Latch::new(FAILSAFE_REMINDER),
                vehicle: Latch::new(FAILSAFE_REMINDER),
                max_depth: Latch::new(FAILSAFE_REMINDER),
                force: Latch::new(FAILSAFE_REMINDER),
                samples: Latch::new(FAILSAFE_REMINDER),
            },
            gcs_heartbeat_wall: None,
            next_heartbeat: f64::NEG_INFINITY,
            next_param_stream: f64::NEG_INFINITY,
            last_manual_control_wall: f64::NEG_INFINITY,
            last_manual_control_t: f64::NEG_INFINITY,
            vehicle_streams_requested_at: None,
            vehicle_mode_requested_at: f64::NEG_INFINITY,
            pending_vehicle_command: None,
            depth_watch: DepthWatch {
                last_wall: None,
                last_t: None,
                frozen_value: f64::NAN,
                frozen_since: 0.0,
                frozen_count: 0,
                rejected: 0,
                last_reject_t: None,
            },
            last_z: NEUTRAL_Z,
            last_step: None,
            force_monitor: ForceMonitor::default(),
            last_solve_us: 0.0,
            pressure_zero: None,
            wall_per_vehicle_second: 1.0 / speedup,
            steps: Vec::new(),
            statustexts_sent: 0,
            text_id: 0,
            uid: 0x6470_696c_6f74_0001,
            throttle_gain: throttle_gain::ThrottleGain::default(),
            snapshot,
        };
        daemon.rebuild_controller_if_needed();
        daemon
    }

    /// Our system id: SYSID_THISMAV as it was at start (a change applies at restart, as the
    /// links' encoders and the parameter and mission services keep it).
    pub fn system_id(&self) -> u8 {
        self.system_id
    }

    /// The parameter store (the shell persists it when its revision changes).
    pub fn params(&self) -> &ParamStore {
        &self.params
    }

    /// The mission service (the shell persists the accepted mission when it changes).
    pub fn missions(&self) -> &MissionService {
        &self.missions
    }

    /// Replaces the mission, e.g. from `--mission FILE`.
    pub fn load_mission(&mut self, mission: crate::mission::Mission) {
        // Only refused while an upload runs, which cannot be the case before the links open.
        let _ = self.missions.replace_mission(mission);
        self.mission_start_seq = 1;
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Whether the vehicle reports itself armed.
    pub fn armed(&self) -> bool {
        self.view.armed
    }

    /// The last control step, if any.
    pub fn last_step(&self) -> Option<&StepOutcome> {
        self.last_step.as_ref()
    }

    /// The thrust last commanded [N] and the MANUAL_CONTROL.z it became.
    pub fn last_command(&self) -> (f64, i16) {
        (
            self.controller.as_ref().map_or(0.0, |c| c.last_u()),
            self.last_z,
        )
    }

    /// Whether any failsafe is latched.
    pub fn failsafe_active(&self) -> bool {
        let f = &self.failsafes;
        f.gcs.is_active()
            || f.depth.is_active()
            || f.vehicle.is_active()
            || f.max_depth.is_active()
            || f.force.is_active()
            || f.samples.is_active()
    }

    /// The control steps since the last call, for the CSV log.
    pub fn take_steps(&mut self) -> Vec<StepRecord> {
        std::mem::take(&mut self.steps)
    }

    /// Number of STATUSTEXTs sent so far.
    pub fn statustexts_sent(&self) -> u64 {
        self.statustexts_sent
    }

    /// Depth samples refused by the estimator (NaN, spikes in time).
    pub fn rejected_samples(&self) -> u64 {
        self.depth_watch.rejected
    }

    /// A one-line live state: mode, arming, depth, target, thrust, failsafes.
    pub fn status_line(&self) -> String {
        let depth = self
            .controller
            .as_ref()
            .and_then(|c| c.estimate())
            .map_or("   -  ".to_string(), |e| format!("{:6.3}", e.depth));
        let target = self
            .last_step
            .map_or("   -  ".to_string(), |s| format!("{:6.3}", s.z_d));
        let (u, z) = self.last_command();
        let mut line = format!(
            "{:<8} {:<8} depth {depth} m  target {target} m  u {u:6.1} N  z {z:4}",
            self.mode.name(),
            if self.view.armed { "ARMED" } else { "disarmed" },
        );
        for (name, latch) in [
            ("GCS", &self.failsafes.gcs),
            ("DEPTH", &self.failsafes.depth),
            ("VEHICLE", &self.failsafes.vehicle),
            ("MAXDEPTH", &self.failsafes.max_depth),
        ] {
            if latch.is_active() {
                line.push_str("  FS:");
                line.push_str(name);
            }
        }
        line
    }

    /// A STATUSTEXT to every GCS link, also logged.
    fn say(&mut self, out: &mut Vec<Outgoing>, severity: MavSeverity, text: &str) {
        tracing::info!(target: "depthpilot", "{text}");
        self.tell(out, severity, text);
    }

    /// A STATUSTEXT to every GCS link (in MAVLink 2 chunks when longer than one frame), for
    /// the shell's own texts: every text from our id goes through here so chunk ids never clash.
    pub fn tell(&mut self, out: &mut Vec<Outgoing>, severity: MavSeverity, text: &str) {
        self.statustexts_sent += 1;
        // Ids of chunked texts only need to differ from the previous ones; 0 means unchunked.
        self.text_id = self.text_id.wrapping_add(1).max(1);
        for message in gcs::status_texts(severity, text, self.text_id) {
            out.push(Outgoing {
                link: Link::Gcs,
                message,
            });
        }
    }

    fn heartbeat_now(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        out.push(Outgoing {
            link: Link::Gcs,
            message: self.own_heartbeat(),
        });
        self.next_heartbeat = wall + 1.0;
    }

    /// Our HEARTBEAT to the ground station.
    pub(crate) fn own_heartbeat(&self) -> MavMessage {
        let vehicle_heard = self.view.last_heartbeat.is_some();
        let state = gcs::system_state(self.failsafe_active(), self.view.armed, vehicle_heard);
        gcs::heartbeat(self.mode, self.view.armed, state)
    }

    /// Our SYS_STATUS: what is really there, from the vehicle link and the depth samples.
    pub(crate) fn own_sys_status(&self) -> MavMessage {
        let vehicle_link =
            self.view.last_heartbeat.is_some() && !self.failsafes.vehicle.is_active();
        let depth_sensor =
            self.depth_watch.last_wall.is_some() && !self.failsafes.depth.is_active();
        let depth_control = depth_sensor && vehicle_link && self.controller.is_some();
        let health = gcs::Health {
            depth_sensor,
            depth_control,
            vehicle_link,
        };
        gcs::sys_status(health, 0)
    }

    fn thrust_map(&self) -> ThrustMap {
        ThrustMap {
            full_force: self.snapshot.thr_fmax,
            pilot_gain: self.view.pilot_gain.unwrap_or(self.snapshot.thr_gain),
            deadband: self.snapshot.thr_deadband,
            throttle_gain: self.throttle_gain.in_effect(),
            expo: self.snapshot.thr_expo,
        }
    }

    fn depth_source(&self) -> DepthSource {
        self.snapshot.depth_source
    }

    /// Rebuilds the controller after a parameter that shapes it changed, and retunes it in place
    /// (keeping the estimator's state) after any other change. A refused rebuild or retune keeps
    /// the old controller.
    fn rebuild_controller_if_needed(&mut self) {
        self.snapshot = self.params.snapshot();
        let u_limit = self.thrust_map().max_force();
        let (generation, revision) = (self.params.rebuild_generation(), self.params.revision());
        if generation == self.built_generation {
            if revision != self.tuned_revision {
                self.tuned_revision = revision;
                if let Some(c) = &mut self.controller {
                    if let Err(e) = c.retune(&self.snapshot, u_limit) {
                        tracing::warn!("controller not retuned: {e}");
                    }
                }
            }
            return;
        }
        self.built_generation = generation;
        self.tuned_revision = revision;
        match DepthController::new(&self.snapshot, u_limit) {
            Ok(mut fresh) => {
                if let Some(old) = &self.controller {
                    if let Some(e) = old.estimate() {
                        // Carry the estimate over so a rebuild mid-flight is bumpless.
                        let _ = fresh.observe(e.t, e.depth);
                        fresh.track_external(e.t, old.last_u());
                    }
                    fresh.reset(old.last_u());
                }
                self.controller = Some(fresh);
                self.controller_error = None;
            }
            Err(e) => {
                tracing::warn!("controller not rebuilt: {e}");
                self.controller_error = Some(e.to_string());
            }
        }
    }

    fn fresh_depth(&self, wall: f64) -> bool {
        let timeout = self.snapshot.fs_depth_timeout * self.wall_per_vehicle_second;
        !self.failsafes.depth.is_active()
            && self
                .controller
                .as_ref()
                .and_then(|c| c.estimate())
                .is_some()
            && self
                .depth_watch
                .last_wall
                .is_some_and(|w| wall - w <= timeout.max(0.05))
    }

    fn current_depth(&self) -> Option<f64> {
        self.controller
            .as_ref()
            .and_then(|c| c.estimate())
            .map(|e| e.depth)
    }

    fn vehicle_time(&self) -> f64 {
        self.view.vehicle_time.unwrap_or(0.0)
    }

    /// Enters `mode`. Depth modes need fresh depth telemetry; the entry is bumpless.
    pub(crate) fn enter_mode(
        &mut self,
        wall: f64,
        mode: Mode,
        out: &mut Vec<Outgoing>,
    ) -> Result<(), String> {
        if mode.is_depth_mode() && !self.fresh_depth(wall) {
            return Err(format!("{} refused: no fresh depth", mode.name()));
        }
        if mode.is_depth_mode() && self.controller.is_none() {
            return Err(format!(
                "{} refused: controller not built ({})",
                mode.name(),
                self.controller_error.as_deref().unwrap_or("bad params")
            ));
        }
        if mode == Mode::Auto && self.missions.mission().total_without_home() == 0 {
            return Err("AUTO refused: no mission".to_string());
        }
        let t = self.vehicle_time();
        let depth = self.current_depth().unwrap_or(0.0);
        match mode {
            Mode::AltHold | Mode::Guided => self.target = TargetRamp::hold(depth, t),
            Mode::Surface => {
                self.target = TargetRamp::hold(depth, t);
                self.target.retarget(
                    0.0,
                    t,
                    self.snapshot.pilot_speed.max(self.snapshot.ref_vspeed),
                );
            }
            Mode::Auto => {
                // A mission paused by the depth failsafe resumes at its item, as ArduSub's.
                let start_seq = self.mission_start_seq;
                self.mission_start_seq = self.mission_paused.unwrap_or(start_seq);
                let started = self.start_mission(t, depth);
                self.mission_start_seq = start_seq;
                started?;
                self.mission_paused = None;
            }
            Mode::Manual => {}
        }
        // A mode chosen since (by the pilot or another failsafe) wins over the automatic resume.
        self.resume_after_depth = None;
        if mode != Mode::Auto {
            self.mission_run = None;
        }
        if mode.is_depth_mode() && !self.mode.is_depth_mode() {
            let u_now = self.thrust_map().force_for_z(self.last_z);
            if let Some(c) = &mut self.controller {
                c.reset(u_now);
            }
        }
        let changed = mode != self.mode;
        self.mode = mode;
        if changed {
            self.say(
                out,
                MavSeverity::MAV_SEVERITY_INFO,
                &format!("Mode {}", mode.name()),
            );
        }
        self.heartbeat_now(wall, out);
        Ok(())
    }

    fn start_mission(&mut self, t: f64, depth: f64) -> Result<(), String> {
        let profile = MissionProfile::build_from(
            self.missions.mission(),
            self.mission_start_seq,
            depth,
            self.snapshot.ref_vspeed,
        )
        .map_err(|e| format!("AUTO refused: {e}"))?;
        let first = profile.current_seq(0.0).unwrap_or(1);
        self.mission_run = Some(MissionRun {
            profile,
            start: t,
            next_reach: 0,
            untold: None,
            next_reach_text: f64::NEG_INFINITY,
            current_seq: first,
            complete: false,
        });
        Ok(())
    }

    /// Input from a ground-station link.
    pub fn on_gcs(
        &mut self,
        wall: f64,
        header: &MavHeader,
        message: &MavMessage,
        out: &mut Vec<Outgoing>,
    ) {
        let sender = (header.system_id.min(255) as u8, header.component_id);
        let our_gcs = sender.0 == self.snapshot.sysid_mygcs;
        match message {
            MavMessage::HEARTBEAT(hb) => {
                if our_gcs && hb.mavtype == MavType::MAV_TYPE_GCS {
                    self.gcs_heartbeat_wall = Some(wall);
                }
            }
            MavMessage::MANUAL_CONTROL(mc) => {
                // As ArduSub: only the configured GCS, only when addressed to us.
                if our_gcs && mc.target == self.system_id {
                    self.pilot_input(wall, mc, out);
                }
            }
            MavMessage::PARAM_REQUEST_LIST(_)
            | MavMessage::PARAM_REQUEST_READ(_)
            | MavMessage::PARAM_SET(_) => {
                self.param_message(wall, message, out);
            }
            MavMessage::COMMAND_LONG(_) | MavMessage::COMMAND_INT(_) | MavMessage::SET_MODE(_) => {
                self.command_message(wall, sender, message, out);
            }
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(_)
            | MavMessage::SET_POSITION_TARGET_LOCAL_NED(_) => {
                self.setpoint_message(wall, message, out);
            }
            MavMessage::FILE_TRANSFER_PROTOCOL(ftp) => {
                if (ftp.target_system == 0 || ftp.target_system == self.system_id)
                    && (ftp.target_component == 0 || ftp.target_component == AUTOPILOT_COMPID)
                {
                    out.push(Outgoing {
                        link: Link::Gcs,
                        message: gcs::ftp_nak(ftp, sender.0, sender.1),
                    });
                }
            }
            _ => self.mission_message(wall, sender, message, out),
        }
    }

    fn param_message(&mut self, wall: f64, message: &MavMessage, out: &mut Vec<Outgoing>) {
        let reply = self.param_service.handle(&mut self.params, message);
        if let Some(value) = reply.value {
            out.push(Outgoing {
                link: Link::Gcs,
                message: MavMessage::PARAM_VALUE(value),
            });
        }
        if let Some(status) = reply.status {
            self.statustexts_sent += 1;
            out.push(Outgoing {
                link: Link::Gcs,
                message: MavMessage::STATUSTEXT(status.to_mavlink()),
            });
        }
        if reply.stream_started {
            self.next_param_stream = wall;
        }
        if reply.changed.is_some() {
            self.rebuild_controller_if_needed();
            self.missions.set_limits(mission_limits(&self.snapshot));
            self.throttle_gain_update(wall, out);
        }
    }

    fn mission_message(
        &mut self,
        wall: f64,
        sender: (u8, u8),
        message: &MavMessage,
        out: &mut Vec<Outgoing>,
    ) {
        let reply = self.missions.handle(wall, sender, message);
        self.mission_reply(wall, reply, out);
    }

    /// A GCS frame with a valid CRC that the dialect cannot decode. A MISSION_ITEM_INT with an
    /// unknown command gets its specific MISSION_ACK (in `out`). A COMMAND_LONG/INT with an
    /// unknown id addressed to our autopilot is returned as `(command, sender)`: the shell must
    /// answer COMMAND_ACK(UNSUPPORTED), framed raw (the dialect cannot name the command).
    pub fn on_gcs_undecodable(
        &mut self,
        wall: f64,
        raw: &depthpilot_link::RawFrame,
        out: &mut Vec<Outgoing>,
    ) -> Option<(u16, (u8, u8))> {
        let sender = (raw.header.system_id.min(255) as u8, raw.header.component_id);
        if let Some((command, target_system, target_component)) = raw.command() {
            let ours = (target_system == self.system_id || target_system == 0)
                && (target_component == AUTOPILOT_COMPID || target_component == 0);
            return ours.then_some((command, sender));
        }
        use crate::mission::transfer::RawMissionItem;
        if raw.message_id == RawMissionItem::MSG_ID {
            if let Some(item) = RawMissionItem::decode(&raw.payload) {
                let reply = self.missions.handle_raw_item(wall, sender, &item);
                self.mission_reply(wall, reply, out);
            }
        }
        None
    }

    fn mission_reply(&mut self, wall: f64, reply: Reply, out: &mut Vec<Outgoing>) {
        for o in reply.out {
            out.push(Outgoing {
                link: Link::Gcs,
                message: o.msg,
            });
        }
        for event in reply.events {
            self.mission_event(wall, event, out);
        }
    }

    pub(crate) fn mission_event(
        &mut self,
        wall: f64,
        event: MissionEvent,
        out: &mut Vec<Outgoing>,
    ) {
        match event {
            MissionEvent::Changed { .. } => {
                self.mission_start_seq = 1;
                self.mission_paused = None;
                self.say(
                    out,
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!(
                        "Mission accepted: {} items",
                        self.missions.mission().total_without_home()
                    ),
                );
                if self.mode == Mode::Auto {
                    // A new mission replaces the one being flown: hold depth, not stale legs.
                    let _ = self.enter_mode(wall, Mode::AltHold, out);
                }
                out.push(Outgoing {
                    link: Link::Gcs,
                    message: self.mission_current(),
                });
            }
            MissionEvent::UploadRefused { refusal, .. } => {
                let text = format!("Mission refused: item {} {}", refusal.seq, refusal.reason);
                self.say(out, MavSeverity::MAV_SEVERITY_WARNING, &text);
            }
            MissionEvent::UploadCancelled { reason, .. } => {
                self.say(
                    out,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("Mission upload cancelled: {reason}"),
                );
            }
            MissionEvent::UploadDenied { from, busy_with } => {
                let text = format!(
                    "Mission upload from {} denied: {} is uploading",
                    from.0, busy_with.0
                );
                self.say(out, MavSeverity::MAV_SEVERITY_WARNING, &text);
            }
            MissionEvent::SetCurrent { seq } => {
                self.mission_start_seq = seq;
                self.mission_paused = None;
                if self.mode == Mode::Auto {
                    let t = self.vehicle_time();
                    let depth = self.current_depth().unwrap_or(0.0);
                    if let Err(why) = self.start_mission(t, depth) {
                        self.say(out, MavSeverity::MAV_SEVERITY_WARNING, &why);
                    }
                }
                out.push(Outgoing {
                    link: Link::Gcs,
                    message: self.mission_current(),
                });
            }
            MissionEvent::SetCurrentRefused { reason, .. } => {
                self.say(
                    out,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("Set current refused: {reason}"),
                );
            }
        }
    }

    /// The first item the next mission start flies from.
    pub(crate) fn mission_start_seq(&self) -> u16 {
        self.mission_start_seq
    }

    fn pilot_input(
        &mut self,
        wall: f64,
        mc: &mavlink::dialects::ardupilotmega::MANUAL_CONTROL_DATA,
        out: &mut Vec<Outgoing>,
    ) {
        let axis = |v: i16, neutral: i16| if v == i16::MAX { neutral } else { v };
        self.pilot = PilotSticks {
            x: axis(mc.x, 0).clamp(-1000, 1000),
            y: axis(mc.y, 0).clamp(-1000, 1000),
            z: axis(mc.z, 500).clamp(0, 1000),
            r: axis(mc.r, 0).clamp(-1000, 1000),
            buttons: mc.buttons,
        };
        self.pilot_wall = Some(wall);
        if self.mode == Mode::Manual && !self.streaming_suppressed() {
            // Full control at once: pass the pilot's frame straight through.
            self.send_manual_control(wall, self.pilot.z, out);
        }
    }

    fn streaming_suppressed(&self) -> bool {
        self.failsafes.gcs.is_active()
            && self.snapshot.fs_gcs_enable == GcsFailsafeAction::StopStreaming
    }

    fn pilot_sticks(&self, wall: f64) -> PilotSticks {
        match self.pilot_wall {
            Some(w) if wall - w <= self.snapshot.fs_pilot_timeout => self.pilot,
            _ => PilotSticks::NEUTRAL,
        }
    }

    fn send_manual_control(&mut self, wall: f64, z: i16, out: &mut Vec<Outgoing>) {
        let Some(target) = self.view.sysid else {
            return;
        };
        let sticks = self.pilot_sticks(wall);
        self.last_z = z;
        self.last_manual_control_wall = wall;
        self.last_manual_control_t = self.vehicle_time();
        out.push(Outgoing {
            link: Link::Vehicle,
            message: vehicle::manual_control(target, sticks, z),
        });
    }

    /// Input from the vehicle link.
    pub fn on_vehicle(
        &mut self,
        wall: f64,
        header: &MavHeader,
        message: &MavMessage,
        out: &mut Vec<Outgoing>,
    ) {
        let sender = (header.system_id.min(255) as u8, header.component_id);
        if let Some(known) = self.view.sysid {
            if sender.0 != known && !matches!(message, MavMessage::HEARTBEAT(_)) {
                return;
            }
        }
        let was_armed = self.view.armed;
        let had_heartbeat = self.view.last_heartbeat;
        let gain_before = self.view.pilot_gain;
        let limit_before = self.thrust_map().max_force();
        let pressure = PressureModel {
            surface_hpa: self.surface_pressure(message),
            density: self.snapshot.depth_rho,
        };
        let sample = self.view.observe(
            wall,
            sender.0,
            sender.1,
            message,
            self.depth_source(),
            pressure,
        );
        match message {
            MavMessage::HEARTBEAT(_) if self.view.last_heartbeat != had_heartbeat => {
                self.vehicle_heartbeat(wall, had_heartbeat, was_armed, out);
            }
            MavMessage::COMMAND_ACK(ack) => self.relay_vehicle_ack(ack, out),
            MavMessage::PARAM_VALUE(value) => self.throttle_gain_value(wall, value, out),
            MavMessage::STATUSTEXT(_)
            | MavMessage::ATTITUDE(_)
            | MavMessage::SCALED_PRESSURE2(_)
            | MavMessage::BATTERY_STATUS(_) => {
                out.push(Outgoing {
                    link: Link::Gcs,
                    message: message.clone(),
                });
            }
            _ => {}
        }
        if self.view.pilot_gain != gain_before {
            // THR_FULL follows the pilot gain.
            self.throttle_gain_update(wall, out);
        }
        if self.thrust_map().max_force() != limit_before {
            let (params, u_limit) = (self.snapshot, self.thrust_map().max_force());
            if let Some(c) = &mut self.controller {
                let _ = c.retune(&params, u_limit);
            }
        }
        if let Some(sample) = sample {
            self.depth_sample(wall, sample, out);
        }
        self.keep_alive_in_vehicle_time(wall, out);
    }

    /// Vehicle time went back: the autopilot rebooted (it comes up disarmed, in MANUAL, with its
    /// default stream rates). Everything timed in the old vehicle time is void: a fresh
    /// controller (the estimator refuses time going backwards, so the old one would never take a
    /// sample again and the depth failsafe would stay latched), a fresh frozen-depth watch and
    /// keep-alive clock, the depth stream asked for again, and MANUAL (a target or mission timed
    /// in the old clock must not fly on re-arm).
    fn vehicle_rebooted(&mut self, wall: f64, before: f64, now: f64, out: &mut Vec<Outgoing>) {
        tracing::warn!("vehicle time went back from {before:.3} s to {now:.3} s: vehicle rebooted");
        self.say(
            out,
            MavSeverity::MAV_SEVERITY_WARNING,
            "Vehicle rebooted: controller reset",
        );
        self.controller = None;
        self.built_generation = u64::MAX;
        self.rebuild_controller_if_needed();
        self.last_step = None;
        self.depth_watch.last_t = None;
        self.depth_watch.frozen_value = f64::NAN;
        self.depth_watch.frozen_count = 0;
        self.last_pilot_vehicle_t = f64::NEG_INFINITY;
        self.last_manual_control_t = f64::NEG_INFINITY;
        self.mission_run = None;
        self.mission_paused = None;
        if self.mode.is_depth_mode() {
            let _ = self.enter_mode(wall, Mode::Manual, out);
        }
        self.resume_after_depth = None;
        self.request_depth_stream(wall, out);
    }

    /// Asks the vehicle for the depth message at DEPTH_RATE (after a (re)connect or a reboot,
    /// which falls back to the vehicle's default rates).
    fn request_depth_stream(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        let target = self.view.sysid.unwrap_or(1);
        let interval_us = (1e6 / self.snapshot.depth_rate) as f32;
        out.push(Outgoing {
            link: Link::Vehicle,
            message: vehicle::set_message_interval(
                target,
                self.depth_source().message_id(),
                interval_us,
            ),
        });
        self.vehicle_streams_requested_at = Some(wall);
    }

    fn surface_pressure(&mut self, message: &MavMessage) -> f64 {
        if self.snapshot.depth_p0 > 0.0 {
            return self.snapshot.depth_p0;
        }
        if let (None, MavMessage::SCALED_PRESSURE2(m)) = (self.pressure_zero, message) {
            if m.press_abs.is_finite() && m.press_abs > 0.0 {
                // DEPTH_P0 = 0: the first reading is the surface, as ArduSub calibrates at boot.
                self.pressure_zero = Some(f64::from(m.press_abs));
            }
        }
        self.pressure_zero.unwrap_or(1013.25)
    }

    fn vehicle_heartbeat(
        &mut self,
        wall: f64,
        previous: Option<f64>,
        was_armed: bool,
        out: &mut Vec<Outgoing>,
    ) {
        let target = self.view.sysid.unwrap_or(1);
        let reconnected = previous.is_none_or(|p| wall - p > self.snapshot.fs_veh_timeout);
        if reconnected || self.vehicle_streams_requested_at.is_none() {
            // (Re)connected: ask for the depth stream at the control rate.
            self.request_depth_stream(wall, out);
            self.throttle_gain_connect(wall, out);
            out.push(Outgoing {
                link: Link::Vehicle,
                message: vehicle::gcs_heartbeat(),
            });
            self.vehicle_streams_requested_at = Some(wall);
        }
        if self.view.custom_mode != Some(vehicle::VEHICLE_MANUAL_MODE)
            && wall - self.vehicle_mode_requested_at >= 1.0
        {
            // depthpilot flies the vehicle through MANUAL_CONTROL: keep it in MANUAL.
            out.push(Outgoing {
                link: Link::Vehicle,
                message: vehicle::set_manual_mode(target),
            });
            self.vehicle_mode_requested_at = wall;
        }
        if self.view.armed != was_armed {
            if self.view.armed {
                // Arming resets the MPC: it starts from the current state and neutral thrust.
                if let Some(c) = &mut self.controller {
                    c.reset(0.0);
                }
                // The frozen-depth watch starts at arming (see `depth_frozen`).
                self.depth_watch.frozen_value = f64::NAN;
                self.depth_watch.frozen_count = 0;
                if self.mode == Mode::Auto {
                    // AUTO chosen while disarmed: the mission's clock starts when it can fly.
                    let (t, depth) = (self.vehicle_time(), self.current_depth().unwrap_or(0.0));
                    if let Err(why) = self.start_mission(t, depth) {
                        self.say(out, MavSeverity::MAV_SEVERITY_WARNING, &why);
                    }
                }
            }
            self.armed_seen |= self.view.armed;
            let text = if self.view.armed { "Armed" } else { "Disarmed" };
            self.say(out, MavSeverity::MAV_SEVERITY_INFO, text);
            self.heartbeat_now(wall, out);
        }
    }

    fn relay_vehicle_ack(
        &mut self,
        ack: &mavlink::dialects::ardupilotmega::COMMAND_ACK_DATA,
        out: &mut Vec<Outgoing>,
    ) {
        let Some(pending) = &self.pending_vehicle_command else {
            return;
        };
        if pending.command != ack.command {
            return;
        }
        let (sysid, compid) = pending.requester;
        out.push(Outgoing {
            link: Link::Gcs,
            message: gcs::command_ack(ack.command, ack.result, sysid, compid),
        });
        self.pending_vehicle_command = None;
    }

    fn refuse_sample(&mut self, t: f64) {
        self.depth_watch.rejected += 1;
        self.depth_watch.last_reject_t = Some(t);
    }

    fn depth_sample(&mut self, wall: f64, sample: DepthSample, out: &mut Vec<Outgoing>) {
        if !sample.depth.is_finite() {
            self.refuse_sample(sample.t);
            return;
        }
        if let Some(last) = self.depth_watch.last_t {
            // Only depth samples (from the autopilot's depth message) decide: other components
            // of the vehicle's system may stamp their own boot time.
            if sample.t + REBOOT_TIME_STEP_BACK < last {
                self.vehicle_rebooted(wall, last, sample.t, out);
            }
        }
        self.update_frozen_watch(sample);
        let Some(controller) = &mut self.controller else {
            return;
        };
        if controller.observe(sample.t, sample.depth).is_err() {
            self.refuse_sample(sample.t);
            return;
        }
        self.depth_watch.last_wall = Some(wall);
        self.depth_watch.last_t = Some(sample.t);
        if controller.is_due(sample.t) {
            self.control_step(wall, sample.t, out);
        }
    }

    fn update_frozen_watch(&mut self, sample: DepthSample) {
        let w = &mut self.depth_watch;
        if sample.depth == w.frozen_value {
            w.frozen_count += 1;
        } else {
            w.frozen_value = sample.depth;
            w.frozen_since = sample.t;
            w.frozen_count = 1;
        }
    }

    /// An unchanged reading counts only while armed: a disarmed vehicle on deck or floating at
    /// the surface may well read the same millimetre for seconds (a noise-free simulator always
    /// does), and latching then would refuse the depth modes before arming.
    fn depth_frozen(&self) -> bool {
        let w = &self.depth_watch;
        let last_t = w.last_t.unwrap_or(w.frozen_since);
        self.view.armed
            && w.frozen_count >= FROZEN_MIN_SAMPLES
            && last_t - w.frozen_since >= self.snapshot.fs_depth_timeout
    }

    fn control_step(&mut self, wall: f64, t: f64, out: &mut Vec<Outgoing>) {
        let started = std::time::Instant::now();
        let flying =
            self.mode.is_depth_mode() && self.view.armed && !self.failsafes.vehicle.is_active();
        let surfaced = self.mode == Mode::Surface
            && self.current_depth().is_some_and(|d| d <= SURFACED_DEPTH)
            && self.target.depth_at(t) <= SURFACED_DEPTH;
        if flying && matches!(self.mode, Mode::AltHold | Mode::Guided) {
            self.move_target_with_stick(wall, t);
        }
        let outcome = if flying && !surfaced {
            self.mpc_step(t)
        } else {
            None
        };
        let map = self.thrust_map();
        let z = match (&outcome, self.mode) {
            (Some(step), _) => map.z_for_force(step.u),
            (None, Mode::Manual) => self.pilot_sticks(wall).z,
            (None, _) => NEUTRAL_Z,
        };
        if outcome.is_none() {
            let u = map.force_for_z(z);
            if let Some(c) = &mut self.controller {
                c.track_external(t, u);
                if !flying {
                    // Disarmed or manual: the next entry starts from here.
                    c.reset(u);
                }
            }
        }
        self.last_solve_us = started.elapsed().as_secs_f64() * 1e6;
        if !self.streaming_suppressed() {
            self.send_manual_control(wall, z, out);
        }
        let holding = outcome.map(|s| (s.estimate.depth, s.z_d));
        self.publish_step(t, outcome, out);
        self.check_max_depth(wall, out);
        self.check_force(wall, t, holding, out);
    }

    /// Vertical-force watch (FS_FORCE_DEV): while the MPC holds depth below the surface layer, a
    /// disturbance estimate that leaves its trim is reported; the MPC keeps holding, and the
    /// warning clears once the force is steady again. Paused during manoeuvres (see
    /// [`ForceMonitor`]). Only the Kalman estimator has the estimate. `holding`: the estimated
    /// depth and the desired depth of this step, if the MPC flew it.
    fn check_force(
        &mut self,
        wall: f64,
        t: f64,
        holding: Option<(f64, f64)>,
        out: &mut Vec<Outgoing>,
    ) {
        let tc = self.snapshot.mpc_tc;
        let step = self.controller.as_ref().and_then(|c| {
            let (depth, z_d) = holding?;
            Some(ForceStep {
                t,
                disturbance: c.estimate()?.disturbance?,
                depth,
                z_d,
                reference: c.reference(),
                tc,
            })
        });
        let deviation = match step {
            Some(step) if step.depth > FORCE_WATCH_MIN_DEPTH => self.force_monitor.update(step),
            Some(step) => {
                self.force_monitor.unwatched(step);
                None
            }
            None => {
                self.force_monitor.reset();
                None
            }
        };
        if self.force_monitor.paused() {
            return;
        }
        let threshold = self.snapshot.fs_force_dev;
        let anomaly = force_anomaly(deviation, threshold, self.failsafes.force.is_active());
        let text = match self.failsafes.force.update(anomaly, wall) {
            Some(LatchEvent::Tripped) | Some(LatchEvent::Reminder) => format!(
                "Failsafe: vertical force {:+.1} N off trim (buoyancy, tether or thruster)",
                deviation.unwrap_or(0.0)
            ),
            Some(LatchEvent::Cleared) => match (deviation, self.force_monitor.trim()) {
                (Some(_), Some(trim)) => {
                    format!("Failsafe cleared: vertical force steady, trim {trim:+.1} N")
                }
                _ => "Failsafe cleared: vertical force watch off (not holding depth)".to_string(),
            },
            None => return,
        };
        let severity = if anomaly {
            MavSeverity::MAV_SEVERITY_WARNING
        } else {
            MavSeverity::MAV_SEVERITY_INFO
        };
        self.say(out, severity, &text);
    }

    /// ArduSub Depth Hold style: a z stick outside PILOT_Z_DZ moves the target at up to
    /// PILOT_SPEED (stick up = shallower).
    fn move_target_with_stick(&mut self, wall: f64, t: f64) {
        let stick = i32::from(self.pilot_sticks(wall).z) - 500;
        let deadband = i32::from(self.snapshot.pilot_z_dz).min(499);
        if stick.abs() <= deadband {
            return;
        }
        let fraction = f64::from(stick.abs() - deadband) / f64::from(500 - deadband);
        let rate = -fraction.min(1.0) * self.snapshot.pilot_speed * f64::from(stick.signum());
        let from = self.target.depth_at(t);
        let to = (from + rate * self.snapshot.mpc_tc).clamp(0.0, self.snapshot.dp_max_depth);
        self.target = TargetRamp::hold(to, t);
    }

    fn mpc_step(&mut self, t: f64) -> Option<StepOutcome> {
        let controller = self.controller.as_mut()?;
        let result = match (&self.mission_run, self.mode) {
            (Some(run), Mode::Auto) => controller.step(
                t,
                &MissionClock {
                    profile: &run.profile,
                    start: run.start,
                },
            ),
            _ => controller.step(t, &self.target),
        };
        match result {
            Ok(step) => {
                self.last_step = Some(step);
                Some(step)
            }
            Err(ControllerError::NoEstimate) => None,
            Err(e) => {
                tracing::warn!("control step refused: {e}; previous thrust kept");
                let u = controller.last_u();
                self.last_step.map(|s| StepOutcome { u, ..s })
            }
        }
    }

    fn keep_alive_in_vehicle_time(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        let t = self.vehicle_time();
        if self.mode == Mode::Manual
            && t - self.last_manual_control_t >= MANUAL_CONTROL_PERIOD
            && t > self.last_pilot_vehicle_t
            && !self.streaming_suppressed()
        {
            self.last_pilot_vehicle_t = t;
            let z = self.pilot_sticks(wall).z;
            self.send_manual_control(wall, z, out);
        }
    }

    /// Time passes: heartbeats, parameter streaming, mission timeouts, failsafes, keep-alives.
    /// Call it often (every few milliseconds of wall time).
    pub fn tick(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        if wall >= self.next_heartbeat {
            self.heartbeat_now(wall, out);
            self.once_a_second(out);
        }
        self.stream_params(wall, out);
        let reply = self.missions.poll(wall);
        self.mission_reply(wall, reply, out);
        self.check_failsafes(wall, out);
        self.throttle_gain_tick(wall, out);
        if let Some(pending) = &self.pending_vehicle_command {
            if wall > pending.deadline {
                let (command, (sysid, compid)) = (pending.command, pending.requester);
                out.push(Outgoing {
                    link: Link::Gcs,
                    message: gcs::command_ack(
                        command,
                        mavlink::dialects::ardupilotmega::MavResult::MAV_RESULT_FAILED,
                        sysid,
                        compid,
                    ),
                });
                self.pending_vehicle_command = None;
                self.say(
                    out,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "Vehicle did not answer the command",
                );
            }
        }
        if self.view.sysid.is_some()
            && wall - self.last_manual_control_wall >= MANUAL_CONTROL_PERIOD
            && !self.streaming_suppressed()
        {
            // Wall-clock keep-alive for when vehicle telemetry pauses (dropouts).
            let z = if self.mode == Mode::Manual {
                self.pilot_sticks(wall).z
            } else if self.failsafes.depth.is_active() || self.failsafes.vehicle.is_active() {
                NEUTRAL_Z
            } else {
                self.last_z
            };
            self.send_manual_control(wall, z, out);
        }
    }

    fn once_a_second(&mut self, out: &mut Vec<Outgoing>) {
        out.push(Outgoing {
            link: Link::Gcs,
            message: self.own_sys_status(),
        });
        out.push(Outgoing {
            link: Link::Gcs,
            message: self.mission_current(),
        });
        if self.view.sysid.is_some() {
            out.push(Outgoing {
                link: Link::Vehicle,
                message: vehicle::gcs_heartbeat(),
            });
        }
    }

    fn stream_params(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        let interval = crate::params::service::STREAM_INTERVAL_MS as f64 / 1000.0;
        // Pace the list, but let a slow tick catch up with a few per call.
        for _ in 0..8 {
            if !self.param_service.streaming() || wall < self.next_param_stream {
                return;
            }
            if let Some(value) = self.param_service.next_streamed(&self.params) {
                out.push(Outgoing {
                    link: Link::Gcs,
                    message: MavMessage::PARAM_VALUE(value),
                });
            }
            self.next_param_stream += interval;
            if self.next_param_stream < wall - 1.0 {
                self.next_param_stream = wall;
            }
        }
    }

    fn check_failsafes(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        // GCS heartbeat: only once a GCS has been heard, as ArduSub.
        let gcs_lost = self.snapshot.fs_gcs_enable != GcsFailsafeAction::Disabled
            && self
                .gcs_heartbeat_wall
                .is_some_and(|w| wall - w > self.snapshot.fs_gcs_timeout);
        match self.failsafes.gcs.update(gcs_lost, wall) {
            Some(LatchEvent::Tripped) => self.gcs_failsafe_action(wall, out),
            Some(LatchEvent::Reminder) => self.say(
                out,
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Failsafe: GCS heartbeat lost",
            ),
            Some(LatchEvent::Cleared) => self.say(
                out,
                MavSeverity::MAV_SEVERITY_INFO,
                "Failsafe cleared: GCS heartbeat back",
            ),
            None => {}
        }
        // Depth: stale (no sample within FS_DEPTH_TIMEOUT of vehicle time) or frozen.
        let stale_after = self.snapshot.fs_depth_timeout * self.wall_per_vehicle_second;
        let stale = self.view.sysid.is_some()
            && self
                .depth_watch
                .last_wall
                .is_some_and(|w| wall - w > stale_after.max(0.05));
        let depth_bad = stale || self.depth_frozen();
        match self.failsafes.depth.update(depth_bad, wall) {
            Some(LatchEvent::Tripped) => {
                let why = if stale { "stale" } else { "frozen" };
                self.say(
                    out,
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    &format!("Failsafe: depth {why}, neutral thrust"),
                );
                let interrupted = self.mode;
                if interrupted.is_depth_mode() {
                    self.pause_mission();
                    let _ = self.enter_mode(wall, Mode::Manual, out);
                    // Not left drifting: the depth modes resume when the depth comes back.
                    self.resume_after_depth = self.view.armed.then_some(match interrupted {
                        Mode::Surface => Mode::Surface,
                        _ => Mode::AltHold,
                    });
                }
                self.send_manual_control(wall, NEUTRAL_Z, out);
            }
            Some(LatchEvent::Reminder) => self.say(
                out,
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Failsafe: depth telemetry bad",
            ),
            Some(LatchEvent::Cleared) => self.say(
                out,
                MavSeverity::MAV_SEVERITY_INFO,
                "Failsafe cleared: depth telemetry back",
            ),
            None => {}
        }
        // Refused depth samples (NaN, spikes): the controller already holds on its estimate; the
        // operator is told, until SAMPLE_REJECT_HOLD of vehicle time passes without one.
        let since_reject = self
            .depth_watch
            .last_reject_t
            .map(|r| self.vehicle_time() - r);
        let refusing = since_reject.is_some_and(|s| (0.0..SAMPLE_REJECT_HOLD).contains(&s));
        let refused = self.depth_watch.rejected;
        match self.failsafes.samples.update(refusing, wall) {
            Some(LatchEvent::Tripped) => self.say(
                out,
                MavSeverity::MAV_SEVERITY_WARNING,
                "Failsafe: depth samples refused (NaN or spike), holding on the estimate",
            ),
            Some(LatchEvent::Reminder) => self.say(
                out,
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("Failsafe: depth samples refused, {refused} so far"),
            ),
            Some(LatchEvent::Cleared) => self.say(
                out,
                MavSeverity::MAV_SEVERITY_INFO,
                &format!("Failsafe cleared: depth samples good ({refused} refused)"),
            ),
            None => {}
        }
        // Vehicle link: no heartbeat within FS_VEH_TIMEOUT (wall; the link layer reconnects),
        // counted from start while none was ever heard, so a missing vehicle is not "healthy".
        let heard = self.view.last_heartbeat;
        let since = heard.unwrap_or(*self.first_wall.get_or_insert(wall));
        let vehicle_lost = wall - since > self.snapshot.fs_veh_timeout;
        match self.failsafes.vehicle.update(vehicle_lost, wall) {
            Some(LatchEvent::Tripped) if heard.is_some() => {
                self.say(
                    out,
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Failsafe: vehicle link lost, neutral",
                );
                self.send_manual_control(wall, NEUTRAL_Z, out);
            }
            Some(LatchEvent::Tripped | LatchEvent::Reminder) if heard.is_none() => self.say(
                out,
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Failsafe: no vehicle heartbeat, cannot fly",
            ),
            Some(LatchEvent::Tripped | LatchEvent::Reminder) => self.say(
                out,
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Failsafe: vehicle link lost",
            ),
            Some(LatchEvent::Cleared) => {
                if let Some(c) = &mut self.controller {
                    c.reset(0.0);
                }
                self.say(
                    out,
                    MavSeverity::MAV_SEVERITY_INFO,
                    "Failsafe cleared: vehicle link back",
                )
            }
            None => {}
        }
        self.resume_after_depth_gap(wall, out);
    }

    /// The depth failsafe interrupted an AUTO mission: it pauses at the item being flown.
    fn pause_mission(&mut self) {
        if let (Mode::Auto, Some(run)) = (self.mode, &self.mission_run) {
            if !run.complete {
                self.mission_paused = Some(run.current_seq);
            }
        }
    }

    /// Once depth telemetry and the vehicle link are back and the vehicle is still armed, the
    /// depth failsafe's MANUAL gives way to a hold at the depth the vehicle is at now (SURFACE
    /// goes on surfacing); a paused mission waits for AUTO. Disarmed: nothing to hold.
    fn resume_after_depth_gap(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        let Some(mode) = self.resume_after_depth else {
            return;
        };
        if self.failsafes.depth.is_active()
            || self.failsafes.vehicle.is_active()
            || !self.fresh_depth(wall)
        {
            return;
        }
        self.resume_after_depth = None;
        if !self.view.armed {
            return;
        }
        if let Err(why) = self.enter_mode(wall, mode, out) {
            self.say(out, MavSeverity::MAV_SEVERITY_WARNING, &why);
            return;
        }
        let depth = self.current_depth().unwrap_or(0.0);
        let text = match (mode, self.mission_paused) {
            (Mode::Surface, _) => "Depth back: surfacing again".to_string(),
            (_, Some(seq)) => format!("Depth back: holding {depth:.2} m, AUTO resumes #{seq}"),
            _ => format!("Depth back: holding {depth:.2} m"),
        };
        self.say(out, MavSeverity::MAV_SEVERITY_WARNING, &text);
    }

    fn gcs_failsafe_action(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        let action = self.snapshot.fs_gcs_enable;
        let text = match action {
            GcsFailsafeAction::Disabled | GcsFailsafeAction::WarnOnly => {
                "Failsafe: GCS heartbeat lost"
            }
            GcsFailsafeAction::StopStreaming => "Failsafe: GCS lost, pilot stream stopped",
            GcsFailsafeAction::HoldDepth => "Failsafe: GCS lost, holding depth",
            GcsFailsafeAction::Surface => "Failsafe: GCS lost, surfacing",
        };
        self.say(out, MavSeverity::MAV_SEVERITY_CRITICAL, text);
        // The pilot is gone: drop its stick input.
        self.pilot_wall = None;
        let next = match action {
            GcsFailsafeAction::HoldDepth if self.mode != Mode::Surface => Some(Mode::AltHold),
            GcsFailsafeAction::Surface => Some(Mode::Surface),
            _ => None,
        };
        if let Some(mode) = next {
            if let Err(why) = self.enter_mode(wall, mode, out) {
                self.say(out, MavSeverity::MAV_SEVERITY_CRITICAL, &why);
            }
        }
    }

    fn check_max_depth(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        let Some(depth) = self.current_depth() else {
            return;
        };
        let max = self.snapshot.dp_max_depth;
        let condition = if self.failsafes.max_depth.is_active() {
            depth > max - MAX_DEPTH_CLEAR_MARGIN
        } else {
            depth > max
        };
        match self.failsafes.max_depth.update(condition, wall) {
            Some(LatchEvent::Tripped) => {
                self.say(
                    out,
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Failsafe: DP_MAX_DEPTH exceeded, surfacing",
                );
                if let Err(why) = self.enter_mode(wall, Mode::Surface, out) {
                    self.say(out, MavSeverity::MAV_SEVERITY_CRITICAL, &why);
                }
            }
            Some(LatchEvent::Reminder) => self.say(
                out,
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Failsafe: below DP_MAX_DEPTH",
            ),
            Some(LatchEvent::Cleared) => self.say(
                out,
                MavSeverity::MAV_SEVERITY_INFO,
                "Failsafe cleared: above DP_MAX_DEPTH",
            ),
            None => {}
        }
    }

    /// Shutdown: neutral thrust to the vehicle, then the shell stops.
    pub fn shutdown(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        self.mode = Mode::Manual;
        self.pilot_wall = None;
        self.send_manual_control(wall, NEUTRAL_Z, out);
        self.say(
            out,
            MavSeverity::MAV_SEVERITY_WARNING,
            "depthpilot stopping: neutral thrust",
        );
        self.throttle_gain_restore(wall, out);
    }

    /// Whether `depth` is a target depthpilot accepts (finite, 0..DP_MAX_DEPTH).
    pub(crate) fn valid_target(&self, depth: f64) -> bool {
        depth.is_finite() && (0.0..=self.snapshot.dp_max_depth).contains(&depth)
    }

    /// Retargets the depth modes at vehicle time now; the ramp speed is REF_VSPEED.
    pub(crate) fn retarget(&mut self, depth: f64) {
        let t = self.vehicle_time();
        if self.snapshot.ref_stream {
            self.target
                .retarget_streamed(depth, t, self.snapshot.ref_vspeed);
        } else {
            self.target.retarget(depth, t, self.snapshot.ref_vspeed);
        }
    }
}

fn mission_limits(params: &Params) -> MissionLimits {
    MissionLimits {
        max_depth: params.dp_max_depth,
        ..MissionLimits::default()
    }
}

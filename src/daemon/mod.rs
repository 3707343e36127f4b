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
mod model_hint;
pub mod port;
mod services;
pub mod step_record;
use step_record::StepRecord;
mod telemetry;
mod throttle_gain;
pub mod vehicle;

pub(crate) use throttle_gain::NAME as JS_THR_GAIN;

use mavlink::dialects::ardupilotmega::{MavMessage, MavSeverity, MavType};
use mavlink::MavHeader;

use crate::autopilot::depth_loop::{self, Command, Sampled};
use crate::autopilot::failsafe::{Alarm, Response, VehicleState};
use crate::autopilot::modes::{ActiveMode, Entry, Exit, Manual, MissionCursor};
use crate::autopilot::{DepthLoop, Failsafes, Mode};
use crate::control::controller::StepOutcome;
use crate::control::thrust::{ThrustMap, NEUTRAL_Z};
use crate::mission::transfer::{MissionEvent, MissionService, Reply, TransferConfig};
use crate::mission::MissionLimits;
use crate::params::{GcsFailsafeAction, ParamStore, Params};
use services::GcsServices;
use vehicle::{DepthSample, DepthSource, PilotSticks, PressureModel, VehicleLink, VehicleView};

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

/// A decoded frame from a link: who sent it, and what.
#[derive(Debug, Clone, Copy)]
pub struct Inbound<'a> {
    /// The sender and sequence.
    pub header: &'a MavHeader,
    /// The message.
    pub message: &'a MavMessage,
}

impl<'a> From<&'a depthpilot_link::Frame> for Inbound<'a> {
    fn from(frame: &'a depthpilot_link::Frame) -> Self {
        Inbound {
            header: &frame.header,
            message: &frame.message,
        }
    }
}

/// Our component id towards the GCS (the autopilot).
pub const AUTOPILOT_COMPID: u8 = 1;
/// Our component id towards the vehicle (as QGC: MAV_COMP_ID_MISSIONPLANNER).
pub const PILOT_COMPID: u8 = 190;

/// How often the MANUAL_CONTROL keep-alive goes to the vehicle, in vehicle or wall time [s].
const MANUAL_CONTROL_PERIOD: f64 = 0.1;
/// A depth sample this far behind the last accepted one means the vehicle rebooted [s] (more
/// than any reordering of a link; less than any real boot).
const REBOOT_TIME_STEP_BACK: f64 = 1.0;

/// The pilot's joystick, from the GCS's MANUAL_CONTROL.
struct Pilot {
    sticks: PilotSticks,
    /// Wall time of the last input; None once the pilot is gone (GCS failsafe, shutdown).
    heard: Option<f64>,
    /// Vehicle time of the last MANUAL keep-alive sent in vehicle time.
    keepalive_t: f64,
}

/// The daemon core. See the module docs.
pub struct Daemon {
    /// SYSID_THISMAV at start: every service answers to it until a restart.
    system_id: u8,
    params: ParamStore,
    snapshot: Params,
    /// Heartbeat, parameters and STATUSTEXTs towards the GCS links.
    services: GcsServices,
    missions: MissionService,
    /// Where the next AUTO starts the mission.
    cursor: MissionCursor,
    view: VehicleView,
    /// The mode being flown, with its target.
    active: ActiveMode,
    /// Depth sample in, thrust out.
    depth_loop: DepthLoop,
    pilot: Pilot,
    failsafes: Failsafes,
    /// What depthpilot asked of the vehicle and sent it.
    vehicle: VehicleLink,
    last_solve_us: f64,
    wall_per_vehicle_second: f64,
    steps: Vec<StepRecord>,
    /// The vehicle's JS_THR_GAIN: read at connect, set by THR_FULL, restored at exit.
    throttle_gain: throttle_gain::ThrottleGain,
    /// The hint to autotune on ArduSub with the bundled model.
    model_hint: model_hint::ModelHint,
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
            services: GcsServices::new(snapshot.sysid_thismav),
            missions: MissionService::new(TransferConfig {
                own: (snapshot.sysid_thismav, AUTOPILOT_COMPID),
                limits: mission_limits(&snapshot),
                ..TransferConfig::default()
            }),
            cursor: MissionCursor::default(),
            params,
            view: VehicleView::new(),
            active: ActiveMode::Manual(Manual),
            depth_loop: DepthLoop::default(),
            pilot: Pilot {
                sticks: PilotSticks::NEUTRAL,
                heard: None,
                keepalive_t: f64::NEG_INFINITY,
            },
            failsafes: Failsafes::default(),
            vehicle: VehicleLink::default(),
            last_solve_us: 0.0,
            wall_per_vehicle_second: 1.0 / speedup,
            steps: Vec::new(),
            throttle_gain: throttle_gain::ThrottleGain::default(),
            model_hint: model_hint::ModelHint::default(),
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
        self.cursor.start_seq = 1;
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.active.mode()
    }

    /// Whether the vehicle reports itself armed.
    pub fn armed(&self) -> bool {
        self.view.armed
    }

    /// The last control step, if any.
    pub fn last_step(&self) -> Option<&StepOutcome> {
        self.depth_loop.last_step()
    }

    /// The thrust last commanded [N] and the MANUAL_CONTROL.z it became.
    pub fn last_command(&self) -> (f64, i16) {
        (self.depth_loop.last_u(), self.vehicle.last_z)
    }

    /// Whether any failsafe is latched.
    pub fn failsafe_active(&self) -> bool {
        self.failsafes.any()
    }

    /// Whether a failsafe that acts (mode or thrust) is latched, not just a warning.
    pub fn acting_failsafe_active(&self) -> bool {
        self.failsafes.acting()
    }

    /// The control steps since the last call, for the CSV log.
    pub fn take_steps(&mut self) -> Vec<StepRecord> {
        std::mem::take(&mut self.steps)
    }

    /// Number of STATUSTEXTs sent so far.
    pub fn statustexts_sent(&self) -> u64 {
        self.services.statustexts_sent()
    }

    /// Depth samples refused by the estimator (NaN, spikes in time).
    pub fn rejected_samples(&self) -> u64 {
        self.failsafes.rejected_samples()
    }

    /// A one-line live state: mode, arming, depth, target, thrust, failsafes.
    pub fn status_line(&self) -> String {
        let depth = self
            .depth_loop
            .depth()
            .map_or("   -  ".to_string(), |d| format!("{d:6.3}"));
        let target = self
            .last_step()
            .map_or("   -  ".to_string(), |s| format!("{:6.3}", s.z_d));
        let (u, z) = self.last_command();
        let mut line = format!(
            "{:<8} {:<8} depth {depth} m  target {target} m  u {u:6.1} N  z {z:4}",
            self.mode().name(),
            if self.view.armed { "ARMED" } else { "disarmed" },
        );
        for (name, active) in self.failsafes.named() {
            if active {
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
        self.services.say(out, severity, text);
    }

    fn heartbeat_now(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        out.push(Outgoing {
            link: Link::Gcs,
            message: self.own_heartbeat(),
        });
        self.services.heartbeat_sent(wall);
    }

    /// Our HEARTBEAT to the ground station.
    pub(crate) fn own_heartbeat(&self) -> MavMessage {
        let vehicle_heard = self.view.last_heartbeat.is_some();
        let state = gcs::system_state(self.failsafe_active(), self.view.armed, vehicle_heard);
        gcs::heartbeat(self.mode(), self.view.armed, state)
    }

    /// Our SYS_STATUS: what is really there, from the vehicle link and the depth samples.
    pub(crate) fn own_sys_status(&self) -> MavMessage {
        let vehicle_link = self.view.last_heartbeat.is_some() && !self.failsafes.vehicle_lost();
        let depth_sensor = self.failsafes.depth_heard() && !self.failsafes.depth_bad();
        let depth_control = depth_sensor && vehicle_link && self.depth_loop.ready().is_ok();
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
    /// after any other change (see [`DepthLoop::configure`]).
    fn rebuild_controller_if_needed(&mut self) {
        self.snapshot = self.params.snapshot();
        let u_limit = self.thrust_map().max_force();
        let (generation, revision) = (self.params.rebuild_generation(), self.params.revision());
        if let Err(e) = self
            .depth_loop
            .configure(&self.snapshot, generation, revision, u_limit)
        {
            tracing::warn!("{e}");
        }
    }

    fn fresh_depth(&self, wall: f64) -> bool {
        self.failsafes
            .depth_fresh(wall, &self.snapshot, self.wall_per_vehicle_second)
            && self.depth_loop.estimate().is_some()
    }

    fn current_depth(&self) -> Option<f64> {
        self.depth_loop.depth()
    }

    fn vehicle_time(&self) -> f64 {
        self.view.vehicle_time.unwrap_or(0.0)
    }

    /// Enters `mode` if its entry check allows (see `autopilot::modes`); the entry is bumpless.
    pub(crate) fn enter_mode(
        &mut self,
        wall: f64,
        mode: Mode,
        out: &mut Vec<Outgoing>,
    ) -> Result<(), String> {
        let entry = Entry {
            t: self.vehicle_time(),
            depth: self.current_depth().unwrap_or(0.0),
            fresh_depth: self.fresh_depth(wall),
            controller: self.depth_loop.ready(),
            params: &self.snapshot,
            mission: self.missions.mission(),
            cursor: self.cursor,
        };
        let next = ActiveMode::init(mode, &entry)?;
        if mode == Mode::Auto {
            self.cursor.paused = None;
        }
        // A mode chosen since (by the pilot or another failsafe) wins over the automatic resume.
        self.failsafes.cancel_resume();
        let previous = std::mem::replace(&mut self.active, next);
        let changed = previous.mode() != mode;
        if previous.exit(mode) == Exit::HandOver {
            let u_now = self.thrust_map().force_for_z(self.vehicle.last_z);
            self.depth_loop.reset(u_now);
        }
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

    /// AUTO starts its mission afresh from the cursor (MISSION_SET_CURRENT, arming in AUTO).
    fn restart_mission(&mut self, out: &mut Vec<Outgoing>) {
        let (t, depth) = (self.vehicle_time(), self.current_depth().unwrap_or(0.0));
        let Some(auto) = self.active.auto_mut() else {
            return;
        };
        if let Err(why) = auto.restart(
            self.missions.mission(),
            self.cursor.start_seq,
            t,
            depth,
            self.snapshot.ref_vspeed,
        ) {
            self.say(out, MavSeverity::MAV_SEVERITY_WARNING, &why);
        }
    }

    /// Input from a ground-station link.
    pub fn on_gcs(&mut self, wall: f64, frame: Inbound, out: &mut Vec<Outgoing>) {
        let Inbound { header, message } = frame;
        let sender = sender_of(header);
        let our_gcs = sender.0 == self.snapshot.sysid_mygcs;
        match message {
            MavMessage::HEARTBEAT(hb) => {
                if our_gcs && hb.mavtype == MavType::MAV_TYPE_GCS {
                    self.failsafes.gcs_heard(wall);
                    self.model_hint.gcs_heard();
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
            _ => {
                let reply = self.missions.handle(wall, sender, message);
                self.mission_reply(wall, reply, out);
            }
        }
    }

    fn param_message(&mut self, wall: f64, message: &MavMessage, out: &mut Vec<Outgoing>) {
        let changed = self
            .services
            .param_request(wall, &mut self.params, message, out);
        if changed.is_some() {
            self.rebuild_controller_if_needed();
            self.missions.set_limits(mission_limits(&self.snapshot));
            self.throttle_gain_update(wall, out);
        }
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
    ) -> Option<port::Refusal> {
        let sender = sender_of(&raw.header);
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
                self.cursor = MissionCursor::default();
                self.say(
                    out,
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!(
                        "Mission accepted: {} items",
                        self.missions.mission().total_without_home()
                    ),
                );
                if self.mode() == Mode::Auto {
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
                self.cursor = MissionCursor {
                    start_seq: seq,
                    paused: None,
                };
                self.restart_mission(out);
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

    fn pilot_input(
        &mut self,
        wall: f64,
        mc: &mavlink::dialects::ardupilotmega::MANUAL_CONTROL_DATA,
        out: &mut Vec<Outgoing>,
    ) {
        let axis = |v: i16, neutral: i16| if v == i16::MAX { neutral } else { v };
        self.pilot.sticks = PilotSticks {
            x: axis(mc.x, 0).clamp(-1000, 1000),
            y: axis(mc.y, 0).clamp(-1000, 1000),
            z: axis(mc.z, 500).clamp(0, 1000),
            r: axis(mc.r, 0).clamp(-1000, 1000),
            buttons: mc.buttons,
        };
        self.pilot.heard = Some(wall);
        if self.mode() == Mode::Manual && !self.streaming_suppressed() {
            // Full control at once: pass the pilot's frame straight through.
            self.send_manual_control(wall, self.pilot.sticks.z, out);
        }
    }

    fn streaming_suppressed(&self) -> bool {
        self.failsafes.gcs_lost() && self.snapshot.fs_gcs_enable == GcsFailsafeAction::StopStreaming
    }

    fn pilot_sticks(&self, wall: f64) -> PilotSticks {
        match self.pilot.heard {
            Some(w) if wall - w <= self.snapshot.fs_pilot_timeout => self.pilot.sticks,
            _ => PilotSticks::NEUTRAL,
        }
    }

    fn send_manual_control(&mut self, wall: f64, z: i16, out: &mut Vec<Outgoing>) {
        let Some(target) = self.view.sysid else {
            return;
        };
        let sticks = self.pilot_sticks(wall);
        self.vehicle.last_z = z;
        self.vehicle.manual_control_wall = wall;
        self.vehicle.manual_control_t = self.vehicle_time();
        out.push(Outgoing {
            link: Link::Vehicle,
            message: vehicle::manual_control(target, sticks, z),
        });
    }

    /// Input from the vehicle link.
    pub fn on_vehicle(&mut self, wall: f64, frame: Inbound, out: &mut Vec<Outgoing>) {
        let Inbound { header, message } = frame;
        let sender = sender_of(header);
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
            MavMessage::HEARTBEAT(hb) if self.view.last_heartbeat != had_heartbeat => {
                self.model_hint.vehicle_heartbeat(hb);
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
            let u_limit = self.thrust_map().max_force();
            self.depth_loop.retune(&self.snapshot, u_limit);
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
        self.depth_loop.forget();
        self.rebuild_controller_if_needed();
        self.failsafes.vehicle_rebooted();
        self.pilot.keepalive_t = f64::NEG_INFINITY;
        self.vehicle.manual_control_t = f64::NEG_INFINITY;
        self.cursor.paused = None;
        if self.mode().is_depth_mode() {
            let _ = self.enter_mode(wall, Mode::Manual, out);
        }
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
        self.vehicle.streams_requested_at = Some(wall);
    }

    fn surface_pressure(&mut self, message: &MavMessage) -> f64 {
        if self.snapshot.depth_p0 > 0.0 {
            return self.snapshot.depth_p0;
        }
        if let (None, MavMessage::SCALED_PRESSURE2(m)) = (self.vehicle.pressure_zero, message) {
            if m.press_abs.is_finite() && m.press_abs > 0.0 {
                // DEPTH_P0 = 0: the first reading is the surface, as ArduSub calibrates at boot.
                self.vehicle.pressure_zero = Some(f64::from(m.press_abs));
            }
        }
        self.vehicle.pressure_zero.unwrap_or(1013.25)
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
        if reconnected || self.vehicle.streams_requested_at.is_none() {
            // (Re)connected: ask for the depth stream at the control rate.
            self.request_depth_stream(wall, out);
            self.throttle_gain_connect(wall, out);
            out.push(Outgoing {
                link: Link::Vehicle,
                message: vehicle::gcs_heartbeat(),
            });
            self.vehicle.streams_requested_at = Some(wall);
        }
        if self.view.custom_mode != Some(vehicle::VEHICLE_MANUAL_MODE)
            && wall - self.vehicle.mode_requested_at >= 1.0
        {
            // depthpilot flies the vehicle through MANUAL_CONTROL: keep it in MANUAL.
            out.push(Outgoing {
                link: Link::Vehicle,
                message: vehicle::set_manual_mode(target),
            });
            self.vehicle.mode_requested_at = wall;
        }
        if self.view.armed != was_armed {
            if self.view.armed {
                // Arming resets the MPC: it starts from the current state and neutral thrust.
                self.depth_loop.reset(0.0);
                // The frozen-depth watch starts at arming.
                self.failsafes.restart_frozen_watch();
                // AUTO chosen while disarmed: the mission's clock starts when it can fly.
                self.restart_mission(out);
            }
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
        let Some(pending) = &self.vehicle.pending_command else {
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
        self.vehicle.pending_command = None;
    }

    fn depth_sample(&mut self, wall: f64, sample: DepthSample, out: &mut Vec<Outgoing>) {
        if !sample.depth.is_finite() {
            self.failsafes.refuse_sample(sample.t);
            return;
        }
        if let Some(last) = self.failsafes.last_depth_time() {
            // Only depth samples (from the autopilot's depth message) decide: other components
            // of the vehicle's system may stamp their own boot time.
            if sample.t + REBOOT_TIME_STEP_BACK < last {
                self.vehicle_rebooted(wall, last, sample.t, out);
            }
        }
        self.failsafes.depth_read(sample.t, sample.depth);
        let inputs = depth_loop::Inputs {
            can_fly: self.view.armed && !self.failsafes.vehicle_lost(),
            stick_z: self.pilot_sticks(wall).z,
            params: &self.snapshot,
            thrust: self.thrust_map(),
        };
        let started = std::time::Instant::now();
        let sampled = self
            .depth_loop
            .on_sample(sample.t, sample.depth, &mut self.active, &inputs);
        match sampled {
            Sampled::NoController => {}
            Sampled::Refused => self.failsafes.refuse_sample(sample.t),
            Sampled::Observed => self.failsafes.depth_taken(wall, sample.t),
            Sampled::Stepped(command) => {
                self.last_solve_us = started.elapsed().as_secs_f64() * 1e6;
                self.failsafes.depth_taken(wall, sample.t);
                self.control_step(wall, sample.t, command, out);
            }
        }
    }

    /// A control step's command goes out, with its telemetry and the failsafes it feeds.
    fn control_step(&mut self, wall: f64, t: f64, command: Command, out: &mut Vec<Outgoing>) {
        if let Some(e) = &command.refused {
            tracing::warn!("control step refused: {e}; previous thrust kept");
        }
        if !self.streaming_suppressed() {
            self.send_manual_control(wall, command.z, out);
        }
        self.publish_step(t, command.outcome, out);
        if let Some(depth) = self.current_depth() {
            let alarm = self.failsafes.check_max_depth(wall, depth, &self.snapshot);
            self.alarm(wall, alarm, out);
        }
        let alarm = self
            .failsafes
            .check_force(wall, &command.force, &self.snapshot);
        self.alarm(wall, alarm, out);
    }

    fn keep_alive_in_vehicle_time(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        let t = self.vehicle_time();
        if self.mode() == Mode::Manual
            && t - self.vehicle.manual_control_t >= MANUAL_CONTROL_PERIOD
            && t > self.pilot.keepalive_t
            && !self.streaming_suppressed()
        {
            self.pilot.keepalive_t = t;
            let z = self.pilot_sticks(wall).z;
            self.send_manual_control(wall, z, out);
        }
    }

    /// Time passes: heartbeats, parameter streaming, mission timeouts, failsafes, keep-alives.
    /// Call it often (every few milliseconds of wall time).
    pub fn tick(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        if self.services.heartbeat_due(wall) {
            self.heartbeat_now(wall, out);
            self.once_a_second(out);
        }
        self.services.stream_params(wall, &self.params, out);
        let reply = self.missions.poll(wall);
        self.mission_reply(wall, reply, out);
        self.check_failsafes(wall, out);
        self.throttle_gain_tick(wall, out);
        if let Some(pending) = &self.vehicle.pending_command {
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
                self.vehicle.pending_command = None;
                self.say(
                    out,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "Vehicle did not answer the command",
                );
            }
        }
        if self.view.sysid.is_some()
            && wall - self.vehicle.manual_control_wall >= MANUAL_CONTROL_PERIOD
            && !self.streaming_suppressed()
        {
            // Wall-clock keep-alive for when vehicle telemetry pauses (dropouts).
            let z = if self.mode() == Mode::Manual {
                self.pilot_sticks(wall).z
            } else if self.failsafes.depth_bad() || self.failsafes.vehicle_lost() {
                NEUTRAL_Z
            } else {
                self.vehicle.last_z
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
        self.model_hint_check(out);
    }

    fn check_failsafes(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        let vehicle = VehicleState {
            known: self.view.sysid.is_some(),
            last_heartbeat: self.view.last_heartbeat,
            armed: self.view.armed,
            time: self.vehicle_time(),
            wall_per_vehicle_second: self.wall_per_vehicle_second,
        };
        let alarm = self.failsafes.check_gcs(wall, &self.snapshot);
        self.alarm(wall, alarm, out);
        let alarm = self.failsafes.check_depth(wall, &vehicle, &self.snapshot);
        self.alarm(wall, alarm, out);
        let alarm = self.failsafes.check_samples(wall, vehicle.time);
        self.alarm(wall, alarm, out);
        let alarm = self.failsafes.check_vehicle(wall, &vehicle, &self.snapshot);
        self.alarm(wall, alarm, out);
        self.resume_after_depth_gap(wall, out);
    }

    /// Tells a failsafe's text, then does what it asks.
    fn alarm(&mut self, wall: f64, alarm: Option<Alarm>, out: &mut Vec<Outgoing>) {
        let Some(alarm) = alarm else {
            return;
        };
        self.say(out, alarm.severity, &alarm.text);
        match alarm.response {
            None => {}
            Some(Response::GcsLost(action)) => self.gcs_failsafe_action(wall, action, out),
            Some(Response::DepthLost) => {
                let interrupted = self.mode();
                if interrupted.is_depth_mode() {
                    self.pause_mission();
                    let _ = self.enter_mode(wall, Mode::Manual, out);
                    // Not left drifting: the depth modes resume when the depth comes back.
                    self.failsafes.resume_later(interrupted, self.view.armed);
                }
                self.send_manual_control(wall, NEUTRAL_Z, out);
            }
            Some(Response::VehicleLost) => self.send_manual_control(wall, NEUTRAL_Z, out),
            Some(Response::VehicleBack) => self.depth_loop.reset(0.0),
            Some(Response::TooDeep) => {
                if let Err(why) = self.enter_mode(wall, Mode::Surface, out) {
                    self.say(out, MavSeverity::MAV_SEVERITY_CRITICAL, &why);
                }
            }
        }
    }

    /// The depth failsafe interrupted an AUTO mission: it pauses at the item being flown.
    fn pause_mission(&mut self) {
        if let Some(run) = self.active.mission_run() {
            if !run.complete() {
                self.cursor.paused = Some(run.current_seq());
            }
        }
    }

    /// Once depth telemetry and the vehicle link are back and the vehicle is still armed, the
    /// depth failsafe's MANUAL gives way to a hold at the depth the vehicle is at now (SURFACE
    /// goes on surfacing); a paused mission waits for AUTO. Disarmed: nothing to hold.
    fn resume_after_depth_gap(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        let fresh = self.fresh_depth(wall);
        let Some(mode) = self.failsafes.resume_due(fresh) else {
            return;
        };
        if !self.view.armed {
            return;
        }
        if let Err(why) = self.enter_mode(wall, mode, out) {
            self.say(out, MavSeverity::MAV_SEVERITY_WARNING, &why);
            return;
        }
        let depth = self.current_depth().unwrap_or(0.0);
        let text = match (mode, self.cursor.paused) {
            (Mode::Surface, _) => "Depth back: surfacing again".to_string(),
            (_, Some(seq)) => format!("Depth back: holding {depth:.2} m, AUTO resumes #{seq}"),
            _ => format!("Depth back: holding {depth:.2} m"),
        };
        self.say(out, MavSeverity::MAV_SEVERITY_WARNING, &text);
    }

    /// The GCS failsafe's action (its text is told): the pilot is gone, and FS_GCS_ENABLE may
    /// ask for a depth hold or the surface.
    fn gcs_failsafe_action(
        &mut self,
        wall: f64,
        action: GcsFailsafeAction,
        out: &mut Vec<Outgoing>,
    ) {
        self.pilot.heard = None;
        let next = match action {
            GcsFailsafeAction::HoldDepth if self.mode() != Mode::Surface => Some(Mode::AltHold),
            GcsFailsafeAction::Surface => Some(Mode::Surface),
            _ => None,
        };
        if let Some(mode) = next {
            if let Err(why) = self.enter_mode(wall, mode, out) {
                self.say(out, MavSeverity::MAV_SEVERITY_CRITICAL, &why);
            }
        }
    }

    /// Shutdown: neutral thrust to the vehicle, then the shell stops.
    pub fn shutdown(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        self.active = ActiveMode::Manual(Manual);
        self.pilot.heard = None;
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
}

/// (system id, component id) of a frame's sender.
fn sender_of(header: &MavHeader) -> (u8, u8) {
    (header.system_id.min(255) as u8, header.component_id)
}

fn mission_limits(params: &Params) -> MissionLimits {
    MissionLimits {
        max_depth: params.dp_max_depth,
        ..MissionLimits::default()
    }
}

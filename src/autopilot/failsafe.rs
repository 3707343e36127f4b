//! Latched failsafes: each acts once when it trips, warns at a limited rate while it lasts, and
//! reports once when it clears (ArduSub `failsafe.cpp` behaviour). [`Failsafes`] owns every
//! failsafe's state; each check returns what to tell the operator and what to do, and the
//! daemon does it. Pure: wall and vehicle time come in as arguments.

use mavlink::dialects::ardupilotmega::MavSeverity;

use super::depth_loop::ForceReading;
use super::{force_anomaly, Mode};
use crate::params::{GcsFailsafeAction, Params};

/// What a [`Latch`] asks its owner to do after an update.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LatchEvent {
    /// The condition just became true: take the action once and tell the operator.
    Tripped,
    /// Still active and the warning interval has passed: repeat the warning.
    Reminder,
    /// The condition just ended.
    Cleared,
}

/// One latched failsafe condition. Time is passed in (seconds, any monotonic clock).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Latch {
    active: bool,
    last_warning: f64,
    warn_interval: f64,
}

impl Latch {
    /// A latch that repeats its warning every `warn_interval` seconds while active.
    pub fn new(warn_interval: f64) -> Self {
        Self {
            active: false,
            last_warning: f64::NEG_INFINITY,
            warn_interval,
        }
    }

    /// Whether the failsafe is latched now.
    pub fn is_active(&self) -> bool {
        self.active
    }

    /// Feeds the current condition; returns what happened, if anything.
    pub fn update(&mut self, condition: bool, now: f64) -> Option<LatchEvent> {
        match (self.active, condition) {
            (false, true) => {
                self.active = true;
                self.last_warning = now;
                Some(LatchEvent::Tripped)
            }
            (true, false) => {
                self.active = false;
                Some(LatchEvent::Cleared)
            }
            (true, true) if now - self.last_warning >= self.warn_interval => {
                self.last_warning = now;
                Some(LatchEvent::Reminder)
            }
            _ => None,
        }
    }
}

/// What a failsafe asks of the daemon besides its text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Response {
    /// The GCS heartbeat was lost: drop the pilot's input and act on FS_GCS_ENABLE.
    GcsLost(GcsFailsafeAction),
    /// Depth telemetry went bad: leave the depth modes for MANUAL, neutral thrust.
    DepthLost,
    /// The vehicle link was lost: neutral thrust.
    VehicleLost,
    /// The vehicle link is back: the MPC starts afresh from neutral.
    VehicleBack,
    /// Below DP_MAX_DEPTH: SURFACE.
    TooDeep,
}

/// A failsafe's report: a STATUSTEXT and, when it trips, what to do.
#[derive(Debug, Clone, PartialEq)]
pub struct Alarm {
    pub severity: MavSeverity,
    pub text: String,
    pub response: Option<Response>,
}

impl Alarm {
    fn say(severity: MavSeverity, text: impl Into<String>) -> Option<Alarm> {
        Some(Alarm {
            severity,
            text: text.into(),
            response: None,
        })
    }

    fn act(severity: MavSeverity, text: impl Into<String>, response: Response) -> Option<Alarm> {
        Some(Alarm {
            severity,
            text: text.into(),
            response: Some(response),
        })
    }
}

const CRITICAL: MavSeverity = MavSeverity::MAV_SEVERITY_CRITICAL;
const WARNING: MavSeverity = MavSeverity::MAV_SEVERITY_WARNING;
const INFO: MavSeverity = MavSeverity::MAV_SEVERITY_INFO;

/// Depth-sample freshness, for refusing depth modes and for the depth failsafe.
#[derive(Debug, Clone, PartialEq)]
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

/// What the depth and vehicle-link checks see of the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    /// The vehicle's system id is known (a heartbeat was heard once).
    pub known: bool,
    /// Wall time of the last vehicle heartbeat [s].
    pub last_heartbeat: Option<f64>,
    pub armed: bool,
    /// Newest vehicle time [s].
    pub time: f64,
    /// Wall seconds per vehicle second (1 / speed-up).
    pub wall_per_vehicle_second: f64,
}

/// Every failsafe's latch and the watches behind them.
#[derive(Debug, Clone, PartialEq)]
pub struct Failsafes {
    gcs: Latch,
    depth: Latch,
    vehicle: Latch,
    max_depth: Latch,
    /// The vertical force left its trim (warning; the MPC keeps holding).
    force: Latch,
    /// Depth samples are being refused (warning; the controller keeps its estimate).
    samples: Latch,
    /// Wall time of the last heartbeat of our GCS.
    gcs_heartbeat: Option<f64>,
    /// Wall time of the first check: without any vehicle heartbeat since, the link counts as
    /// lost after FS_VEH_TIMEOUT too.
    first_wall: Option<f64>,
    depth_watch: DepthWatch,
    /// The depth mode to re-enter when the depth failsafe that left it clears, still armed.
    resume: Option<Mode>,
}

impl Default for Failsafes {
    fn default() -> Self {
        Self {
            gcs: Latch::new(Self::REMINDER),
            depth: Latch::new(Self::REMINDER),
            vehicle: Latch::new(Self::REMINDER),
            max_depth: Latch::new(Self::REMINDER),
            force: Latch::new(Self::REMINDER),
            samples: Latch::new(Self::REMINDER),
            gcs_heartbeat: None,
            first_wall: None,
            depth_watch: DepthWatch {
                last_wall: None,
                last_t: None,
                frozen_value: f64::NAN,
                frozen_since: 0.0,
                frozen_count: 0,
                rejected: 0,
                last_reject_t: None,
            },
            resume: None,
        }
    }
}

impl Failsafes {
    /// Reminder interval of every failsafe's warning [s].
    const REMINDER: f64 = 10.0;
    /// Samples of an unchanged depth before "frozen" may trip (with FS_DEPTH_TIMEOUT elapsed).
    const FROZEN_MIN_SAMPLES: u32 = 5;
    /// Metres below DP_MAX_DEPTH at which the max-depth failsafe clears.
    const MAX_DEPTH_CLEAR_MARGIN: f64 = 0.2;
    /// The refused-samples warning clears this long (vehicle time) after the last refusal [s].
    const SAMPLE_REJECT_HOLD: f64 = 2.0;
    /// Depth telemetry counts as stale after at least this long of wall time [s].
    const MIN_STALE_WALL: f64 = 0.05;

    /// Whether any failsafe is latched.
    pub fn any(&self) -> bool {
        [
            &self.gcs,
            &self.depth,
            &self.vehicle,
            &self.max_depth,
            &self.force,
            &self.samples,
        ]
        .iter()
        .any(|l| l.is_active())
    }

    /// Whether a failsafe that acts (changes the mode or the thrust) is latched: the GCS, depth,
    /// vehicle-link and max-depth ones. The force watch and the refused-samples warning only warn.
    pub fn acting(&self) -> bool {
        [&self.gcs, &self.depth, &self.vehicle, &self.max_depth]
            .iter()
            .any(|l| l.is_active())
    }

    /// The failsafes the status line names, with whether each is latched.
    pub fn named(&self) -> [(&'static str, bool); 4] {
        [
            ("GCS", self.gcs.is_active()),
            ("DEPTH", self.depth.is_active()),
            ("VEHICLE", self.vehicle.is_active()),
            ("MAXDEPTH", self.max_depth.is_active()),
        ]
    }

    pub fn gcs_lost(&self) -> bool {
        self.gcs.is_active()
    }

    pub fn depth_bad(&self) -> bool {
        self.depth.is_active()
    }

    pub fn vehicle_lost(&self) -> bool {
        self.vehicle.is_active()
    }

    /// A heartbeat from our GCS at `wall`.
    pub fn gcs_heard(&mut self, wall: f64) {
        self.gcs_heartbeat = Some(wall);
    }

    /// A depth sample at vehicle time `t` was refused.
    pub fn refuse_sample(&mut self, t: f64) {
        self.depth_watch.rejected += 1;
        self.depth_watch.last_reject_t = Some(t);
    }

    /// Depth samples refused so far.
    pub fn rejected_samples(&self) -> u64 {
        self.depth_watch.rejected
    }

    /// A depth sample (`t`, `depth`) arrived; the frozen-depth watch counts repeats.
    pub fn depth_read(&mut self, t: f64, depth: f64) {
        let w = &mut self.depth_watch;
        if depth == w.frozen_value {
            w.frozen_count += 1;
        } else {
            w.frozen_value = depth;
            w.frozen_since = t;
            w.frozen_count = 1;
        }
    }

    /// The controller took the sample at vehicle time `t`, at `wall`.
    pub fn depth_taken(&mut self, wall: f64, t: f64) {
        self.depth_watch.last_wall = Some(wall);
        self.depth_watch.last_t = Some(t);
    }

    /// Vehicle time of the last sample taken.
    pub fn last_depth_time(&self) -> Option<f64> {
        self.depth_watch.last_t
    }

    /// Whether any depth sample was ever taken.
    pub fn depth_heard(&self) -> bool {
        self.depth_watch.last_wall.is_some()
    }

    /// Whether depth telemetry is fresh at `wall`: a sample within FS_DEPTH_TIMEOUT (vehicle
    /// time, as wall time at the speed-up) and the depth failsafe clear.
    pub fn depth_fresh(&self, wall: f64, params: &Params, wall_per_vehicle_second: f64) -> bool {
        let timeout = params.fs_depth_timeout * wall_per_vehicle_second;
        !self.depth.is_active()
            && self
                .depth_watch
                .last_wall
                .is_some_and(|w| wall - w <= timeout.max(Self::MIN_STALE_WALL))
    }

    /// The frozen-depth watch starts afresh (at arming, see [`Self::depth_frozen`]).
    pub fn restart_frozen_watch(&mut self) {
        self.depth_watch.frozen_value = f64::NAN;
        self.depth_watch.frozen_count = 0;
    }

    /// The vehicle rebooted: the depth watch's old vehicle times are void, and nothing resumes.
    pub fn vehicle_rebooted(&mut self) {
        self.depth_watch.last_t = None;
        self.restart_frozen_watch();
        self.resume = None;
    }

    /// The depth failsafe left `interrupted`: resume it (SURFACE) or hold depth when the depth
    /// comes back, if still armed.
    pub fn resume_later(&mut self, interrupted: Mode, armed: bool) {
        self.resume = armed.then_some(match interrupted {
            Mode::Surface => Mode::Surface,
            _ => Mode::AltHold,
        });
    }

    /// A mode was chosen since: it wins over the automatic resume.
    pub fn cancel_resume(&mut self) {
        self.resume = None;
    }

    /// The mode to resume now that the depth and the vehicle link are back (`fresh_depth`), once.
    pub fn resume_due(&mut self, fresh_depth: bool) -> Option<Mode> {
        if self.resume.is_none()
            || self.depth.is_active()
            || self.vehicle.is_active()
            || !fresh_depth
        {
            return None;
        }
        self.resume.take()
    }

    /// GCS heartbeat: only once a GCS has been heard, as ArduSub.
    pub fn check_gcs(&mut self, wall: f64, params: &Params) -> Option<Alarm> {
        let action = params.fs_gcs_enable;
        let lost = action != GcsFailsafeAction::Disabled
            && self
                .gcs_heartbeat
                .is_some_and(|w| wall - w > params.fs_gcs_timeout);
        match self.gcs.update(lost, wall)? {
            LatchEvent::Tripped => {
                let text = match action {
                    GcsFailsafeAction::Disabled | GcsFailsafeAction::WarnOnly => {
                        "Failsafe: GCS heartbeat lost"
                    }
                    GcsFailsafeAction::StopStreaming => "Failsafe: GCS lost, pilot stream stopped",
                    GcsFailsafeAction::HoldDepth => "Failsafe: GCS lost, holding depth",
                    GcsFailsafeAction::Surface => "Failsafe: GCS lost, surfacing",
                };
                Alarm::act(CRITICAL, text, Response::GcsLost(action))
            }
            LatchEvent::Reminder => Alarm::say(CRITICAL, "Failsafe: GCS heartbeat lost"),
            LatchEvent::Cleared => Alarm::say(INFO, "Failsafe cleared: GCS heartbeat back"),
        }
    }

    /// An unchanged reading counts only while armed: a disarmed vehicle on deck or floating at
    /// the surface may well read the same millimetre for seconds (a noise-free simulator always
    /// does), and latching then would refuse the depth modes before arming.
    fn depth_frozen(&self, armed: bool, params: &Params) -> bool {
        let w = &self.depth_watch;
        let last_t = w.last_t.unwrap_or(w.frozen_since);
        armed
            && w.frozen_count >= Self::FROZEN_MIN_SAMPLES
            && last_t - w.frozen_since >= params.fs_depth_timeout
    }

    /// Depth: stale (no sample within FS_DEPTH_TIMEOUT of vehicle time) or frozen.
    pub fn check_depth(
        &mut self,
        wall: f64,
        vehicle: &VehicleState,
        params: &Params,
    ) -> Option<Alarm> {
        let stale_after = params.fs_depth_timeout * vehicle.wall_per_vehicle_second;
        let stale = vehicle.known
            && self
                .depth_watch
                .last_wall
                .is_some_and(|w| wall - w > stale_after.max(Self::MIN_STALE_WALL));
        let bad = stale || self.depth_frozen(vehicle.armed, params);
        match self.depth.update(bad, wall)? {
            LatchEvent::Tripped => {
                let why = if stale { "stale" } else { "frozen" };
                let text = format!("Failsafe: depth {why}, neutral thrust");
                Alarm::act(CRITICAL, text, Response::DepthLost)
            }
            LatchEvent::Reminder => Alarm::say(CRITICAL, "Failsafe: depth telemetry bad"),
            LatchEvent::Cleared => Alarm::say(INFO, "Failsafe cleared: depth telemetry back"),
        }
    }

    /// Refused depth samples (NaN, spikes): the controller already holds on its estimate; the
    /// operator is told, until `SAMPLE_REJECT_HOLD` of vehicle time passes without one.
    pub fn check_samples(&mut self, wall: f64, vehicle_time: f64) -> Option<Alarm> {
        let since_reject = self.depth_watch.last_reject_t.map(|r| vehicle_time - r);
        let refusing = since_reject.is_some_and(|s| (0.0..Self::SAMPLE_REJECT_HOLD).contains(&s));
        let refused = self.depth_watch.rejected;
        match self.samples.update(refusing, wall)? {
            LatchEvent::Tripped => Alarm::say(
                WARNING,
                "Failsafe: depth samples refused (NaN or spike), holding on the estimate",
            ),
            LatchEvent::Reminder => Alarm::say(
                WARNING,
                format!("Failsafe: depth samples refused, {refused} so far"),
            ),
            LatchEvent::Cleared => Alarm::say(
                INFO,
                format!("Failsafe cleared: depth samples good ({refused} refused)"),
            ),
        }
    }

    /// Vehicle link: no heartbeat within FS_VEH_TIMEOUT (wall; the link layer reconnects),
    /// counted from the first check while none was ever heard, so a missing vehicle is not
    /// "healthy".
    pub fn check_vehicle(
        &mut self,
        wall: f64,
        vehicle: &VehicleState,
        params: &Params,
    ) -> Option<Alarm> {
        let heard = vehicle.last_heartbeat;
        let since = heard.unwrap_or(*self.first_wall.get_or_insert(wall));
        let lost = wall - since > params.fs_veh_timeout;
        match self.vehicle.update(lost, wall)? {
            LatchEvent::Tripped if heard.is_some() => Alarm::act(
                CRITICAL,
                "Failsafe: vehicle link lost, neutral",
                Response::VehicleLost,
            ),
            LatchEvent::Tripped | LatchEvent::Reminder if heard.is_none() => {
                Alarm::say(CRITICAL, "Failsafe: no vehicle heartbeat, cannot fly")
            }
            LatchEvent::Tripped | LatchEvent::Reminder => {
                Alarm::say(CRITICAL, "Failsafe: vehicle link lost")
            }
            LatchEvent::Cleared => Alarm::act(
                INFO,
                "Failsafe cleared: vehicle link back",
                Response::VehicleBack,
            ),
        }
    }

    /// DP_MAX_DEPTH: trips below it, clears `MAX_DEPTH_CLEAR_MARGIN` above it.
    pub fn check_max_depth(&mut self, wall: f64, depth: f64, params: &Params) -> Option<Alarm> {
        let max = params.dp_max_depth;
        let condition = if self.max_depth.is_active() {
            depth > max - Self::MAX_DEPTH_CLEAR_MARGIN
        } else {
            depth > max
        };
        match self.max_depth.update(condition, wall)? {
            LatchEvent::Tripped => Alarm::act(
                CRITICAL,
                "Failsafe: DP_MAX_DEPTH exceeded, surfacing",
                Response::TooDeep,
            ),
            LatchEvent::Reminder => Alarm::say(CRITICAL, "Failsafe: below DP_MAX_DEPTH"),
            LatchEvent::Cleared => Alarm::say(INFO, "Failsafe cleared: above DP_MAX_DEPTH"),
        }
    }

    /// Vertical-force watch (FS_FORCE_DEV): a disturbance estimate that leaves its trim is
    /// reported; the MPC keeps holding, and the warning clears once the force is steady again.
    /// Nothing is reported while the watch is paused for a manoeuvre.
    pub fn check_force(
        &mut self,
        wall: f64,
        reading: &ForceReading,
        params: &Params,
    ) -> Option<Alarm> {
        if reading.paused {
            return None;
        }
        let deviation = reading.deviation;
        let anomaly = force_anomaly(deviation, params.fs_force_dev, self.force.is_active());
        let text = match self.force.update(anomaly, wall)? {
            LatchEvent::Tripped | LatchEvent::Reminder => format!(
                "Failsafe: vertical force {:+.1} N off trim (buoyancy, tether or thruster)",
                deviation.unwrap_or(0.0)
            ),
            LatchEvent::Cleared => match (deviation, reading.trim) {
                (Some(_), Some(trim)) => {
                    format!("Failsafe cleared: vertical force steady, trim {trim:+.1} N")
                }
                _ => "Failsafe cleared: vertical force watch off (not holding depth)".to_string(),
            },
        };
        Alarm::say(if anomaly { WARNING } else { INFO }, text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trips_once_reminds_at_rate_and_clears_once() {
        let mut latch = Latch::new(5.0);
        assert_eq!(latch.update(false, 0.0), None);
        assert_eq!(latch.update(true, 1.0), Some(LatchEvent::Tripped));
        assert!(latch.is_active());
        assert_eq!(latch.update(true, 2.0), None);
        assert_eq!(latch.update(true, 5.9), None);
        assert_eq!(latch.update(true, 6.0), Some(LatchEvent::Reminder));
        assert_eq!(latch.update(true, 7.0), None);
        assert_eq!(latch.update(false, 8.0), Some(LatchEvent::Cleared));
        assert_eq!(latch.update(false, 9.0), None);
        assert!(!latch.is_active());
    }

    fn params() -> Params {
        crate::params::ParamStore::new().snapshot()
    }

    fn vehicle(armed: bool, last_heartbeat: Option<f64>) -> VehicleState {
        VehicleState {
            known: true,
            last_heartbeat,
            armed,
            time: 0.0,
            wall_per_vehicle_second: 1.0,
        }
    }

    fn response(alarm: Option<Alarm>) -> Option<Response> {
        alarm.and_then(|a| a.response)
    }

    #[test]
    fn the_gcs_failsafe_trips_only_after_a_gcs_was_heard_and_acts_once() {
        let p = params();
        let mut f = Failsafes::default();
        assert_eq!(f.check_gcs(100.0, &p), None, "never heard: no failsafe");
        f.gcs_heard(100.0);
        assert_eq!(f.check_gcs(99.9 + p.fs_gcs_timeout, &p), None);
        let tripped = f.check_gcs(100.1 + p.fs_gcs_timeout, &p).unwrap();
        assert_eq!(tripped.response, Some(Response::GcsLost(p.fs_gcs_enable)));
        assert_eq!(tripped.text, "Failsafe: GCS lost, holding depth");
        assert!(f.gcs_lost() && f.any());
        assert_eq!(f.check_gcs(101.0 + p.fs_gcs_timeout, &p), None, "acts once");
        f.gcs_heard(200.0);
        let cleared = f.check_gcs(200.0, &p).unwrap();
        assert_eq!(cleared.text, "Failsafe cleared: GCS heartbeat back");
        let off = Params {
            fs_gcs_enable: GcsFailsafeAction::Disabled,
            ..p
        };
        assert_eq!(f.check_gcs(1000.0, &off), None);
        assert!(!f.any());
    }

    #[test]
    fn depth_goes_stale_by_wall_time_and_freezes_only_while_armed() {
        let p = params();
        let mut f = Failsafes::default();
        f.depth_taken(10.0, 1.0);
        assert!(f.depth_fresh(10.0 + 0.5 * p.fs_depth_timeout, &p, 1.0));
        assert_eq!(
            f.check_depth(10.0 + 0.5 * p.fs_depth_timeout, &vehicle(true, None), &p),
            None
        );
        let stale = f.check_depth(10.1 + p.fs_depth_timeout, &vehicle(false, None), &p);
        assert_eq!(
            stale.as_ref().unwrap().text,
            "Failsafe: depth stale, neutral thrust"
        );
        assert_eq!(response(stale), Some(Response::DepthLost));
        assert!(!f.depth_fresh(10.0, &p, 1.0), "latched: not fresh");
        // The same reading, sample after sample.
        let mut f = Failsafes::default();
        let mut t = 0.0;
        while t < 2.0 * p.fs_depth_timeout {
            f.depth_read(t, 1.234);
            f.depth_taken(t, t);
            t += 0.1;
        }
        assert_eq!(
            f.check_depth(t, &vehicle(false, None), &p),
            None,
            "disarmed"
        );
        let frozen = f.check_depth(t, &vehicle(true, None), &p).unwrap();
        assert_eq!(frozen.text, "Failsafe: depth frozen, neutral thrust");
        f.depth_read(t, 1.3);
        let cleared = f.check_depth(t, &vehicle(true, None), &p).unwrap();
        assert_eq!(cleared.text, "Failsafe cleared: depth telemetry back");
    }

    #[test]
    fn the_vehicle_link_counts_from_the_first_check_and_its_return_resets_the_mpc() {
        let p = params();
        let mut f = Failsafes::default();
        assert_eq!(f.check_vehicle(5.0, &vehicle(false, None), &p), None);
        let never = f.check_vehicle(5.1 + p.fs_veh_timeout, &vehicle(false, None), &p);
        assert_eq!(
            never.unwrap().text,
            "Failsafe: no vehicle heartbeat, cannot fly"
        );
        let back = f.check_vehicle(20.0, &vehicle(false, Some(20.0)), &p);
        assert_eq!(response(back), Some(Response::VehicleBack));
        let lost = f.check_vehicle(20.1 + p.fs_veh_timeout, &vehicle(true, Some(20.0)), &p);
        assert_eq!(
            lost.as_ref().unwrap().text,
            "Failsafe: vehicle link lost, neutral"
        );
        assert_eq!(response(lost), Some(Response::VehicleLost));
        assert!(f.vehicle_lost());
    }

    #[test]
    fn max_depth_trips_below_the_limit_and_clears_above_its_margin() {
        let p = params();
        let mut f = Failsafes::default();
        let max = p.dp_max_depth;
        assert_eq!(f.check_max_depth(0.0, max, &p), None);
        assert_eq!(
            response(f.check_max_depth(1.0, max + 0.01, &p)),
            Some(Response::TooDeep)
        );
        assert_eq!(
            f.check_max_depth(2.0, max - 0.1, &p),
            None,
            "inside the margin"
        );
        let cleared = f.check_max_depth(3.0, max - 0.3, &p).unwrap();
        assert_eq!(cleared.text, "Failsafe cleared: above DP_MAX_DEPTH");
    }

    #[test]
    fn refused_samples_warn_until_a_quiet_spell_and_the_force_watch_waits_out_a_pause() {
        let p = params();
        let mut f = Failsafes::default();
        f.refuse_sample(10.0);
        let warned = f.check_samples(0.0, 10.5).unwrap();
        assert_eq!(warned.severity, MavSeverity::MAV_SEVERITY_WARNING);
        assert_eq!(f.check_samples(0.1, 11.0), None);
        let cleared = f.check_samples(0.2, 12.0).unwrap();
        assert_eq!(
            cleared.text,
            "Failsafe cleared: depth samples good (1 refused)"
        );
        let off_trim = ForceReading {
            deviation: Some(2.0 * p.fs_force_dev),
            paused: true,
            trim: Some(1.0),
        };
        assert_eq!(f.check_force(0.0, &off_trim, &p), None, "paused");
        let live = ForceReading {
            paused: false,
            ..off_trim
        };
        let warned = f.check_force(0.1, &live, &p).unwrap();
        assert!(
            warned.text.starts_with("Failsafe: vertical force +12.0 N"),
            "{}",
            warned.text
        );
        // A warning, not an acting failsafe (calibrate flies on through it).
        assert!(f.any() && !f.acting());
        let steady = ForceReading {
            deviation: Some(0.0),
            ..live
        };
        let cleared = f.check_force(0.2, &steady, &p).unwrap();
        assert_eq!(
            cleared.text,
            "Failsafe cleared: vertical force steady, trim +1.0 N"
        );
    }

    #[test]
    fn the_depth_failsafe_resumes_the_mode_it_left_once_when_depth_is_back() {
        let mut f = Failsafes::default();
        f.resume_later(Mode::Guided, true);
        assert_eq!(f.resume_due(false), None, "depth not fresh yet");
        assert_eq!(f.resume_due(true), Some(Mode::AltHold));
        assert_eq!(f.resume_due(true), None, "once");
        f.resume_later(Mode::Surface, true);
        f.cancel_resume();
        assert_eq!(f.resume_due(true), None, "a mode chosen since wins");
        f.resume_later(Mode::Surface, false);
        assert_eq!(f.resume_due(true), None, "disarmed: nothing to resume");
        f.resume_later(Mode::Surface, true);
        assert_eq!(f.resume_due(true), Some(Mode::Surface));
    }
}

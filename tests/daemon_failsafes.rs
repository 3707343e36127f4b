//! The daemon's failsafes and its behaviour under faults, flown in lockstep with the real simulator
//! through encoded MAVLink frames (deterministic: seeded simulator, simulated time only).
//!
//! Each test states the documented action, the STATUSTEXT the operator gets, that the latched
//! failsafe clears (with its "cleared" STATUSTEXT) when the cause ends, and a bound on the depth
//! excursion measured on the simulator's ground truth. The bounds were set from measured figures
//! (printed by each test with `--nocapture`) with a margin; they are meant to catch a failsafe that
//! does nothing or the wrong thing, not noise.

mod common;

use common::gcs::{command, depth_target, gcs_heartbeat};
use depthpilot::analysis::lockstep::Lockstep;
use depthpilot::autopilot::Mode;
use depthpilot::params::ParamStore;
use depthpilot_link::FrameParser;
use depthpilot_sim::{Fault, SimConfig};
use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage, MavResult};

const SEED: u64 = 7;
/// Simulated time per recorded sample [s].
const SAMPLE: f64 = 0.05;

/// One recorded moment of a flight.
#[derive(Debug, Clone, Copy)]
struct Sample {
    t: f64,
    /// Ground-truth depth [m].
    z: f64,
    mode: Mode,
    failsafe: bool,
    /// MANUAL_CONTROL.z last sent.
    stick_z: i16,
}

/// The lockstep rig plus what the ground station saw.
struct Flight {
    rig: Lockstep,
    heartbeat: bool,
    next_heartbeat: f64,
    texts: Vec<(f64, String)>,
    /// custom_mode of every daemon HEARTBEAT, with time.
    heartbeat_modes: Vec<(f64, u32)>,
    acks: Vec<(MavCmd, MavResult)>,
    samples: Vec<Sample>,
}

impl Flight {
    fn new(params: &[(&str, f64)], sim_params: &[(&str, f64)]) -> Flight {
        let mut store = ParamStore::new();
        for (name, value) in params {
            store.set(name, *value).expect("daemon parameter");
        }
        let mut sim = SimConfig::new(SEED);
        for (name, value) in sim_params {
            sim.set_param(name, *value).expect("sim parameter");
        }
        Flight {
            rig: Lockstep::new(store, sim),
            heartbeat: true,
            next_heartbeat: 0.0,
            texts: Vec::new(),
            heartbeat_modes: Vec::new(),
            acks: Vec::new(),
            samples: Vec::new(),
        }
    }

    fn t(&self) -> f64 {
        self.rig.time()
    }

    fn send(&mut self, message: &MavMessage) {
        self.rig.gcs_send(message);
        self.collect();
    }

    fn collect(&mut self) {
        let t = self.rig.time();
        for m in self.rig.take_gcs_messages() {
            match m {
                MavMessage::STATUSTEXT(s) => {
                    let text = s.text.to_str().unwrap_or("").trim_end_matches('\0');
                    eprintln!("  {t:7.2} STATUSTEXT {text}");
                    self.texts.push((t, text.to_string()));
                }
                MavMessage::HEARTBEAT(hb) => self.heartbeat_modes.push((t, hb.custom_mode)),
                MavMessage::COMMAND_ACK(a) => self.acks.push((a.command, a.result)),
                _ => {}
            }
        }
    }

    /// Flies `seconds`, with a 1 Hz GCS heartbeat while `self.heartbeat`.
    fn fly(&mut self, seconds: f64) {
        let end = self.t() + seconds;
        while self.t() < end - 1e-9 {
            if self.heartbeat && self.t() >= self.next_heartbeat - 1e-9 {
                self.rig.gcs_send(&gcs_heartbeat());
                self.next_heartbeat = self.t() + 1.0;
            }
            let dt = SAMPLE.min(end - self.t());
            self.rig.advance(dt);
            self.collect();
            let d = &self.rig.daemon;
            self.samples.push(Sample {
                t: self.t(),
                z: self.rig.sim.truth().z,
                mode: d.mode(),
                failsafe: d.failsafe_active(),
                stick_z: d.last_command().1,
            });
        }
    }

    fn ack(&mut self, cmd: MavCmd) -> Option<MavResult> {
        self.acks.iter().rev().find(|(c, _)| *c == cmd).map(|a| a.1)
    }

    /// DO_SET_MODE p1=1 p2=mode; the daemon's answer.
    fn try_set_mode(&mut self, mode: Mode) -> Option<MavResult> {
        self.acks.clear();
        self.send(&command(
            MavCmd::MAV_CMD_DO_SET_MODE,
            1.0,
            mode.custom_mode() as f32,
        ));
        self.ack(MavCmd::MAV_CMD_DO_SET_MODE)
    }

    fn set_mode(&mut self, mode: Mode) {
        assert_eq!(
            self.try_set_mode(mode),
            Some(MavResult::MAV_RESULT_ACCEPTED),
            "{mode} accepted"
        );
        assert_eq!(self.rig.daemon.mode(), mode);
    }

    /// ARM (COMMAND_LONG 400), forwarded to the vehicle; true when the vehicle accepted.
    fn arm(&mut self) -> bool {
        self.acks.clear();
        self.send(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
        self.fly(1.0);
        self.ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM) == Some(MavResult::MAV_RESULT_ACCEPTED)
            && self.rig.daemon.armed()
    }

    /// Connects, arms, enters GUIDED and settles at `depth` (60 s).
    fn settle_at(&mut self, depth: f64) {
        self.fly(3.0);
        assert!(self.arm(), "armed through the vehicle");
        self.set_mode(Mode::Guided);
        self.send(&depth_target(depth as f32));
        self.fly(40.0);
        let z = self.rig.sim.truth().z;
        assert!((z - depth).abs() < 0.05, "settled at {depth} m: {z}");
    }

    /// Index of the first STATUSTEXT at or after `since` containing `fragment` (case-insensitive).
    fn text_after(&self, since: f64, fragment: &str) -> Option<(f64, String)> {
        let f = fragment.to_lowercase();
        self.texts
            .iter()
            .find(|(t, s)| *t >= since - 1e-9 && s.to_lowercase().contains(&f))
            .cloned()
    }

    fn expect_text(&self, since: f64, fragment: &str) -> f64 {
        match self.text_after(since, fragment) {
            Some((t, _)) => t,
            None => panic!(
                "no STATUSTEXT containing {fragment:?} after {since:.2} s; got {:?}",
                self.texts
            ),
        }
    }

    fn samples_between(&self, from: f64, to: f64) -> impl Iterator<Item = &Sample> {
        self.samples
            .iter()
            .filter(move |s| s.t >= from - 1e-9 && s.t <= to + 1e-9)
    }

    /// Largest |truth depth - depth| over [from, to].
    fn excursion(&self, depth: f64, from: f64, to: f64) -> f64 {
        self.samples_between(from, to)
            .map(|s| (s.z - depth).abs())
            .fold(0.0, f64::max)
    }

    fn max_depth(&self, from: f64, to: f64) -> f64 {
        self.samples_between(from, to)
            .map(|s| s.z)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// MANUAL_CONTROL frames the daemon sent the vehicle (from the rig's capture), with the
    /// simulated time they left and their z.
    fn manual_controls(&self) -> Vec<(f64, i16)> {
        let mut out = Vec::new();
        let mut parser = FrameParser::new();
        for (t, bytes) in self.rig.capture.as_deref().unwrap_or(&[]) {
            parser.push(bytes);
            while let Some(frame) = parser.next_frame() {
                if let (255, MavMessage::MANUAL_CONTROL(mc)) =
                    (frame.header.system_id, &frame.message)
                {
                    out.push((*t, mc.z));
                }
            }
        }
        out
    }

    /// Number of STATUSTEXTs in [from, to] containing `fragment`.
    fn count_texts(&self, from: f64, to: f64, fragment: &str) -> usize {
        let f = fragment.to_lowercase();
        self.texts
            .iter()
            .filter(|(t, s)| *t >= from - 1e-9 && *t <= to + 1e-9 && s.to_lowercase().contains(&f))
            .count()
    }

    fn last_heartbeat_mode(&self) -> Option<u32> {
        self.heartbeat_modes.last().map(|h| h.1)
    }
}

// ----------------------------------------------------------------------------- GCS heartbeat

/// Depth the GCS-loss tests hold before the loss [m].
const HOLD: f64 = 2.0;

/// Settles at [`HOLD`] in GUIDED with FS_GCS_ENABLE = `action`, FS_GCS_TIMEOUT = `timeout`, then
/// stops the GCS heartbeat and flies until the failsafe trips. Returns the flight, the time of
/// the last heartbeat and the trip time (the action's STATUSTEXT).
fn lose_gcs(action: u8, timeout: f64, trip_text: &str) -> (Flight, f64, f64) {
    let mut f = Flight::new(
        &[
            ("FS_GCS_ENABLE", f64::from(action)),
            ("FS_GCS_TIMEOUT", timeout),
        ],
        &[],
    );
    f.rig.capture = Some(Vec::new());
    f.settle_at(HOLD);
    // Heartbeats go out at the start of each second of `fly`: the last one was a second ago.
    f.fly(f.next_heartbeat - f.t());
    let last = f.next_heartbeat - 1.0;
    f.heartbeat = false;
    f.fly(timeout + 0.5);
    let trip = f.expect_text(last, trip_text);
    eprintln!("FS_GCS_ENABLE {action}: heartbeat lost at {last:.2}, tripped at {trip:.2}");
    assert!(
        trip >= last + timeout - 1e-6 && trip <= last + timeout + 0.1,
        "trips FS_GCS_TIMEOUT = {timeout} s after the last heartbeat: {last:.2} -> {trip:.2}"
    );
    assert!(f.rig.daemon.failsafe_active(), "latched");
    (f, last, trip)
}

/// Restarts the GCS heartbeat; asserts the failsafe clears with its STATUSTEXT.
fn gcs_returns(f: &mut Flight) -> f64 {
    let back = f.t();
    f.heartbeat = true;
    f.next_heartbeat = 0.0;
    f.fly(1.0);
    f.expect_text(back, "Failsafe cleared: GCS heartbeat back");
    assert!(!f.rig.daemon.failsafe_active(), "cleared");
    back
}

#[test]
fn gcs_loss_warn_only_warns_at_a_limited_rate_keeps_flying_and_clears() {
    let (mut f, last, trip) = lose_gcs(1, 3.0, "Failsafe: GCS heartbeat lost");
    f.fly(12.0);
    // One warning at the trip, reminders every 10 s (not every tick).
    let warnings = f.count_texts(last, f.t(), "GCS heartbeat lost");
    assert_eq!(warnings, 2, "trip + one reminder in 12 s: {:?}", f.texts);
    assert_eq!(
        f.rig.daemon.mode(),
        Mode::Guided,
        "warn only: mode unchanged"
    );
    assert!(f.rig.daemon.armed());
    let excursion = f.excursion(HOLD, trip, f.t());
    eprintln!("warn only: excursion {excursion:.3} m while the GCS is lost");
    assert!(excursion < 0.06, "keeps holding {HOLD} m: {excursion:.3}");
    gcs_returns(&mut f);
    assert_eq!(f.rig.daemon.mode(), Mode::Guided);
}

#[test]
fn gcs_loss_stop_streaming_lets_the_vehicle_pilot_failsafe_disarm_it() {
    let (mut f, _, trip) = lose_gcs(2, 5.0, "Failsafe: GCS lost, pilot stream stopped");
    f.fly(5.0);
    // ArduSub's (the simulator's) FS_PILOT_TIMEOUT is 3 s, FS_PILOT_INPUT 2 = disarm.
    let lost = f.expect_text(trip, "Lost manual control");
    let disarmed = f.expect_text(trip, "Disarmed");
    eprintln!(
        "stop streaming: tripped {trip:.2}, vehicle pilot failsafe {lost:.2}, disarmed {disarmed:.2}"
    );
    assert!(
        (lost - trip - 3.0).abs() < 0.2,
        "the vehicle's pilot failsafe fires 3 s after the stream stopped"
    );
    assert!(f.rig.sim.pilot_failsafe() && !f.rig.sim.armed() && !f.rig.daemon.armed());
    let sent = f.manual_controls();
    let during = sent.iter().filter(|(t, _)| *t > trip + 1e-6).count();
    assert_eq!(during, 0, "no MANUAL_CONTROL while the failsafe holds");
    // Until the vehicle's failsafe, it keeps the last (hover) command; then it is neutral and
    // disarmed, and this slightly buoyant vehicle can only rise.
    let before_disarm = f.excursion(HOLD, trip, lost);
    let deepest = f.max_depth(trip, f.t());
    eprintln!(
        "stop streaming: excursion {before_disarm:.3} m until disarm, deepest {deepest:.3} m"
    );
    assert!(before_disarm < 0.06);
    assert!(deepest < HOLD + 0.06, "never sinks: {deepest:.3}");
    let back = gcs_returns(&mut f);
    let resumed = f
        .manual_controls()
        .iter()
        .filter(|(t, _)| *t >= back)
        .count();
    assert!(
        resumed >= 5,
        "MANUAL_CONTROL resumes with the GCS: {resumed} in 1 s"
    );
    assert!(!f.rig.daemon.armed(), "the vehicle's failsafe disarmed it");
    assert!(f.arm(), "the pilot can re-arm");
}

#[test]
fn gcs_loss_hold_depth_enters_alt_hold_and_holds() {
    let (mut f, _, trip) = lose_gcs(3, 5.0, "Failsafe: GCS lost, holding depth");
    assert_eq!(f.rig.daemon.mode(), Mode::AltHold);
    assert_eq!(
        f.last_heartbeat_mode(),
        Some(Mode::AltHold.custom_mode()),
        "HEARTBEAT shows ALT_HOLD at once"
    );
    f.expect_text(trip, "Mode ALT_HOLD");
    let depth_at_trip = f.samples_between(trip, trip + SAMPLE).next().unwrap().z;
    f.fly(20.0);
    let excursion = f.excursion(depth_at_trip, trip, f.t());
    eprintln!("hold depth: excursion {excursion:.3} m over 20 s from {depth_at_trip:.3} m");
    assert!(excursion < 0.06, "holds the depth: {excursion:.3}");
    gcs_returns(&mut f);
    assert_eq!(
        f.rig.daemon.mode(),
        Mode::AltHold,
        "the operator picks the next mode"
    );
}

#[test]
fn gcs_loss_surface_climbs_to_the_surface_then_neutral() {
    let (mut f, _, trip) = lose_gcs(4, 5.0, "Failsafe: GCS lost, surfacing");
    assert_eq!(f.rig.daemon.mode(), Mode::Surface);
    assert_eq!(f.last_heartbeat_mode(), Some(Mode::Surface.custom_mode()));
    f.fly(40.0);
    let surfaced = f
        .samples
        .iter()
        .find(|s| s.t > trip && s.stick_z == 500 && s.z < 0.2)
        .map(|s| s.t)
        .expect("surfaced with neutral thrust");
    let shallowest_before = f.samples_between(trip, surfaced).all(|s| s.z < HOLD + 0.05);
    let after_deepest = f.max_depth(surfaced, f.t());
    eprintln!(
        "surface: neutral at the surface {:.1} s after the trip; deepest afterwards {after_deepest:.3} m, now {:.3} m",
        surfaced - trip,
        f.rig.sim.truth().z
    );
    assert!(shallowest_before, "climbs, never dives");
    assert!(surfaced - trip < 30.0, "2 m climbed within 30 s");
    assert!(
        after_deepest < 0.25,
        "stays at the surface on neutral thrust"
    );
    assert_eq!(f.rig.daemon.last_command().1, 500, "neutral once surfaced");
    gcs_returns(&mut f);
    assert_eq!(f.rig.daemon.mode(), Mode::Surface);
}

// ----------------------------------------------------------------------------- depth telemetry

#[test]
fn frozen_depth_leaves_the_depth_mode_with_neutral_thrust_and_clears() {
    let mut f = Flight::new(&[], &[]);
    f.settle_at(HOLD);
    let t0 = f.t();
    f.rig
        .sim
        .inject(Fault::FreezeDepth { duration_s: 3.0 })
        .unwrap();
    f.fly(2.0);
    let trip = f.expect_text(t0, "Failsafe: depth frozen, neutral thrust");
    eprintln!("frozen: tripped {:.2} s after the freeze", trip - t0);
    assert!(trip - t0 >= 1.0 && trip - t0 < 1.3, "FS_DEPTH_TIMEOUT 1 s");
    f.expect_text(trip, "Mode MANUAL");
    assert_eq!(f.rig.daemon.mode(), Mode::Manual);
    assert_eq!(f.rig.daemon.last_command().1, 500, "neutral thrust");
    assert_eq!(
        f.rig.sim.output_command(),
        0.0,
        "the vehicle's thrusters neutral"
    );
    assert_eq!(
        f.try_set_mode(Mode::AltHold),
        Some(MavResult::MAV_RESULT_DENIED),
        "no depth mode on a frozen depth"
    );
    f.fly(2.0);
    let cleared = f.expect_text(t0, "Failsafe cleared: depth telemetry back");
    assert!(
        (cleared - (t0 + 3.0)).abs() < 0.2,
        "clears when it moves again"
    );
    assert!(!f.rig.daemon.failsafe_active());
    f.expect_text(cleared, "Depth back: holding");
    assert_eq!(
        f.rig.daemon.mode(),
        Mode::AltHold,
        "holds, not left drifting"
    );
    f.fly(3.0);
    let excursion = f.excursion(HOLD, t0, f.t());
    eprintln!("frozen: excursion {excursion:.3} m over 7 s (neutral thrust)");
    assert!(excursion < 0.05);
    f.set_mode(Mode::AltHold);
    f.fly(5.0);
    assert!(f.excursion(HOLD, t0, f.t()) < 0.06);
}

#[test]
fn depth_spikes_are_ridden_out_within_a_bound() {
    // 2 spikes/s of +-0.5 m (random sign), one sample each, with either estimator. The controller
    // refuses jumps the vehicle cannot make (measured 0.041 / 0.033 m; 0.13 m without the gate).
    for est in [0.0, 1.0] {
        // Differencing has no disturbance estimate: it flies the paper's controller (6 Hz, its
        // model and horizons, scheduled weight).
        let mut paper = PAPER_CONTROLLER.to_vec();
        paper.push(("EST_MODE", 0.0));
        let mut f = Flight::new(
            if est == 0.0 { &paper } else { &[] },
            &[("SIM_SPIKE_M", 0.5)],
        );
        f.settle_at(HOLD);
        let t0 = f.t();
        f.rig.sim.set_param("SIM_SPIKE_RATE", 2.0).unwrap();
        f.fly(30.0);
        let excursion = f.excursion(HOLD, t0, f.t());
        eprintln!("spikes, EST_MODE {est}: excursion {excursion:.3} m over 30 s");
        assert!(excursion < 0.08, "spike excursion {excursion:.3}");
        assert!(f.rig.daemon.rejected_samples() > 20, "spikes are refused");
        let warned = f.expect_text(t0, "Failsafe: depth samples refused (NaN or spike)");
        assert!(warned - t0 < 3.0, "told within the first spikes");
        // The spikes stop: the warning clears 2 s after the last refusal.
        f.rig.sim.set_param("SIM_SPIKE_RATE", 0.0).unwrap();
        let t1 = f.t();
        f.fly(5.0);
        let cleared = f.expect_text(t1, "Failsafe cleared: depth samples good");
        assert!(
            cleared - t1 < 3.5,
            "cleared {:.2} s after the spikes",
            cleared - t1
        );
        assert!(f.samples_between(t0, f.t()).all(|s| s.mode == Mode::Guided));
        assert!(f.samples_between(cleared + 0.1, f.t()).all(|s| !s.failsafe));
    }
}

#[test]
fn nan_depth_samples_are_rejected_without_a_mode_change() {
    // LOCAL_POSITION_NED carries float NaN (GLOBAL_POSITION_INT cannot: the sample is dropped).
    let mut f = Flight::new(&[("DEPTH_SOURCE", 3.0)], &[("SIM_NAN_T", 50.0)]);
    f.settle_at(HOLD);
    let t0 = f.t();
    assert_eq!(f.rig.daemon.rejected_samples(), 0);
    f.fly(10.0);
    assert_eq!(f.rig.daemon.rejected_samples(), 1, "SIM_NAN_T's sample");
    for _ in 0..5 {
        // Two consecutive 100 Hz sensor samples, so one of them lands in the 50 Hz stream.
        f.rig.sim.inject(Fault::NanDepth).unwrap();
        f.fly(0.01);
        f.rig.sim.inject(Fault::NanDepth).unwrap();
        f.fly(2.0);
    }
    let rejected = f.rig.daemon.rejected_samples();
    let excursion = f.excursion(HOLD, t0, f.t());
    eprintln!("NaN: {rejected} samples rejected, excursion {excursion:.3} m");
    assert!(rejected >= 6, "every NaN refused: {rejected}");
    assert!(excursion < 0.05);
    assert!(f.samples_between(t0, f.t()).all(|s| s.mode == Mode::Guided));
    // Told, and cleared 2 s after the last refusal (bursts closer than that are one warning);
    // nothing else fires.
    f.fly(3.0);
    let trips = f.count_texts(t0, f.t(), "Failsafe: depth samples refused (NaN");
    let clears = f.count_texts(t0, f.t(), "Failsafe cleared: depth samples good");
    assert!(
        trips >= 3 && clears == trips,
        "{trips} warnings, {clears} cleared"
    );
    assert!(!f.rig.daemon.failsafe_active());
    assert!(f
        .texts
        .iter()
        .filter(|(t, text)| *t >= t0 && text.contains("Failsafe"))
        .all(|(_, text)| text.contains("depth samples")));
}

#[test]
fn telemetry_dropout_trips_stale_depth_then_clears() {
    let mut f = Flight::new(&[], &[]);
    f.settle_at(HOLD);
    let t0 = f.t();
    f.rig
        .sim
        .inject(Fault::TelemetryDropout { duration_s: 2.0 })
        .unwrap();
    f.fly(8.0);
    // Stale after FS_DEPTH_TIMEOUT (1 s): MANUAL, neutral; the 2 s gap is below FS_VEH_TIMEOUT.
    let trip = f.expect_text(t0, "Failsafe: depth stale, neutral thrust");
    let cleared = f.expect_text(t0, "Failsafe cleared: depth telemetry back");
    eprintln!(
        "dropout: stale after {:.2} s, cleared {:.2} s after the dropout began",
        trip - t0,
        cleared - t0
    );
    assert!(trip - t0 >= 0.95 && trip - t0 < 1.2);
    assert!((cleared - t0 - 2.0).abs() < 0.2);
    assert!(f.text_after(t0, "vehicle link").is_none(), "{:?}", f.texts);
    f.expect_text(cleared, "Depth back: holding");
    assert_eq!(
        f.rig.daemon.mode(),
        Mode::AltHold,
        "holds where it is on return"
    );
    assert!(
        f.rig.sim.armed() && !f.rig.sim.pilot_failsafe(),
        "keep-alive kept going"
    );
    let excursion = f.excursion(HOLD, t0, f.t());
    eprintln!("dropout: excursion {excursion:.3} m");
    assert!(excursion < 0.05);
}

// ----------------------------------------------------------------------------- vehicle link

#[test]
fn vehicle_link_closed_briefly_goes_neutral_and_recovers() {
    let mut f = Flight::new(&[("FS_VEH_TIMEOUT", 1.5)], &[]);
    f.settle_at(HOLD);
    let t0 = f.t();
    f.rig
        .sim
        .inject(Fault::LinkClosed { duration_s: 2.5 })
        .unwrap();
    f.fly(6.0);
    let stale = f.expect_text(t0, "Failsafe: depth stale");
    let lost = f.expect_text(t0, "Failsafe: vehicle link lost, neutral");
    let back = f.expect_text(t0, "Failsafe cleared: vehicle link back");
    let depth_back = f.expect_text(t0 + 2.5, "Failsafe cleared: depth telemetry back");
    assert!(depth_back - t0 < 2.7, "depth back with the first sample");
    eprintln!(
        "link closed 2.5 s: depth stale +{:.2} s, link lost +{:.2} s, back +{:.2} s",
        stale - t0,
        lost - t0,
        back - t0
    );
    assert!(lost - t0 >= 0.5 && lost - t0 <= 2.5);
    assert!(
        back - t0 >= 2.5 && back - t0 < 3.6,
        "back with the first heartbeat"
    );
    f.expect_text(back, "Depth back: holding");
    assert_eq!(
        f.rig.daemon.mode(),
        Mode::AltHold,
        "holds where it is on return"
    );
    assert!(
        f.rig.sim.armed(),
        "shorter than the vehicle's own pilot failsafe"
    );
    assert!(!f.rig.daemon.failsafe_active());
    f.set_mode(Mode::AltHold);
    f.fly(5.0);
    let excursion = f.excursion(HOLD, t0, f.t());
    eprintln!("link closed 2.5 s: excursion {excursion:.3} m");
    assert!(excursion < 0.05);
}

#[test]
fn vehicle_link_closed_long_the_vehicle_disarms_itself_and_the_daemon_recovers() {
    let mut f = Flight::new(&[], &[]);
    f.settle_at(HOLD);
    let t0 = f.t();
    f.rig
        .sim
        .inject(Fault::LinkClosed { duration_s: 6.0 })
        .unwrap();
    f.fly(9.0);
    let lost = f.expect_text(t0, "Failsafe: vehicle link lost, neutral");
    let back = f.expect_text(t0, "Failsafe cleared: vehicle link back");
    f.expect_text(t0, "Disarmed");
    eprintln!(
        "link closed 6 s: lost +{:.2} s, back +{:.2} s",
        lost - t0,
        back - t0
    );
    assert!(lost - t0 >= 3.0 && lost - t0 <= 4.1, "FS_VEH_TIMEOUT 3 s");
    assert!(!f.rig.sim.armed() && !f.rig.daemon.armed());
    assert!(!f.rig.daemon.failsafe_active());
    assert_eq!(f.rig.daemon.last_command().1, 500);
    let deepest = f.max_depth(t0, f.t());
    eprintln!("link closed 6 s: deepest {deepest:.3} m");
    assert!(deepest < HOLD + 0.05);
    assert!(f.arm(), "re-armed after the link came back");
    f.set_mode(Mode::AltHold);
    f.fly(5.0);
}

#[test]
fn vehicle_reboot_resets_the_controller_instead_of_stalling() {
    let mut f = Flight::new(&[], &[]);
    f.settle_at(HOLD);
    let t0 = f.t();
    f.rig.sim.reboot();
    f.fly(3.0);
    let rebooted = f.expect_text(t0, "Vehicle rebooted");
    eprintln!("reboot: detected after {:.2} s", rebooted - t0);
    assert!(rebooted - t0 < 0.5);
    assert_eq!(
        f.rig.daemon.mode(),
        Mode::Manual,
        "a target timed in the old clock is void"
    );
    assert!(!f.rig.daemon.armed());
    assert!(
        !f.rig.daemon.failsafe_active(),
        "depth accepted in the new clock: {}",
        f.rig.daemon.status_line()
    );
    assert_eq!(f.rig.daemon.rejected_samples(), 0);
    assert!(f.arm());
    f.set_mode(Mode::AltHold);
    f.rig.daemon.take_steps();
    f.fly(10.0);
    let steps = f.rig.daemon.take_steps();
    assert!(
        steps.len() >= 55,
        "the loop runs at 6 Hz again: {} steps",
        steps.len()
    );
    let worst_gap = steps
        .windows(2)
        .map(|w| w[1].t - w[0].t)
        .fold(0.0, f64::max);
    assert!(
        worst_gap < 0.2,
        "steps every MPC_TC in the new clock: gap {worst_gap:.3}"
    );
    assert!(steps.iter().all(|s| s.t < 20.0), "vehicle time restarted");
    let excursion = f.excursion(HOLD, t0, f.t());
    eprintln!(
        "reboot: {} steps in 10 s, excursion {excursion:.3} m",
        steps.len()
    );
    assert!(excursion < 0.1);
}

// ----------------------------------------------------------------------------- plant faults

#[test]
fn failed_thruster_and_buoyancy_step_still_hold_depth() {
    let mut f = Flight::new(
        &[],
        &[
            ("SIM_THR_FAIL", 1.0),
            ("SIM_THR_FAIL_T", 50.0),
            ("SIM_BUOY_STEP", 10.0),
            ("SIM_BUOY_STEP_T", 80.0),
        ],
    );
    f.settle_at(HOLD);
    f.fly(80.0 - f.t());
    let thruster = f.excursion(HOLD, 50.0, 80.0);
    f.fly(40.0);
    let peak = f.excursion(HOLD, 80.0, 120.0);
    let after = f.excursion(HOLD, 100.0, 120.0);
    eprintln!(
        "failed thruster: {thruster:.3} m; +10 N buoyancy step: peak {peak:.3} m, after 20 s {after:.3} m"
    );
    assert!(thruster < 0.05);
    assert!(peak < 0.2);
    assert!(after < 0.05);
    // The failed thruster carries no load at hold: nothing to see. The buoyancy step moves the
    // estimated disturbance force: a warning that clears once the trim has followed it.
    assert!(f
        .text_after(50.0, "Failsafe")
        .is_none_or(|(t, _)| t >= 80.0));
    let warned = f.expect_text(80.0, "Failsafe: vertical force +");
    let cleared = f.expect_text(warned, "Failsafe cleared: vertical force steady, trim +");
    eprintln!(
        "buoyancy step: force warning +{:.1} s, cleared +{:.1} s",
        warned - 80.0,
        cleared - 80.0
    );
    assert!(warned - 80.0 < 5.0);
    assert!(cleared - warned < 60.0);
    assert!(f
        .samples_between(80.0, cleared)
        .any(|s| s.failsafe && s.mode == Mode::Guided));
    // A 1 m step with the failed thruster and the extra weight.
    let t1 = f.t();
    f.send(&depth_target(3.0));
    f.fly(45.0);
    let overshoot = f.max_depth(t1, f.t()) - 3.0;
    let settled = f.excursion(3.0, f.t() - 10.0, f.t());
    eprintln!(
        "step to 3 m with both faults: overshoot {overshoot:.3} m (the extra 8 N is unmodelled), \
         within {settled:.3} m 35-45 s after the step"
    );
    assert!(overshoot < 0.15);
    assert!(settled < 0.05);
    assert!(f
        .samples_between(50.0, f.t())
        .all(|s| s.mode == Mode::Guided));
    assert!(
        f.text_after(cleared + 0.01, "Failsafe").is_none(),
        "{:?}",
        f.texts
    );
}

#[test]
fn steps_and_a_sinusoid_raise_no_force_warning() {
    // Fast manoeuvres move the disturbance estimate too (unmodelled quadratic damping): they
    // must stay under FS_FORCE_DEV, or every dive would warn. At the daemon's defaults (with
    // MPC_DU_MAX 1.6 N per 20 ms step, the 3 m steps moved the estimate 6-10 N off trim).
    let mut f = Flight::new(&[("REF_VSPEED", 0.0)], &[]);
    f.settle_at(1.0);
    let t0 = f.t();
    for depth in [4.0, 1.0, 3.0, 0.5, 2.0] {
        f.send(&depth_target(depth));
        f.fly(40.0);
    }
    // A 1 m, 40 s sinusoid as a stream of targets (a GCS following a profile).
    let start = f.t();
    while f.t() - start < 120.0 {
        let phase = 2.0 * std::f64::consts::PI * (f.t() - start) / 40.0;
        f.send(&depth_target((2.0 + phase.sin()) as f32));
        f.fly(0.5);
    }
    assert!(f.text_after(t0, "Failsafe").is_none(), "{:?}", f.texts);
    assert!(f.samples_between(t0, f.t()).all(|s| !s.failsafe));
}

#[test]
fn steps_on_a_plant_unlike_the_model_raise_no_force_warning_but_buoyancy_changes_do() {
    // Thrusters at half the force THR_FMAX promises (ArduSub at pilot gain 0.5 looks like this
    // to a model fitted at full gain): every 1 m step moves the disturbance estimate by 10-15 N.
    // The watch pauses while the target moves and until the depth settles.
    let mut f = Flight::new(&[], &[("SIM_THR_MAX", 40.0)]);
    f.settle_at(1.0);
    for depth in [2.0, 1.0, 2.0, 1.0, 2.0] {
        f.send(&depth_target(depth));
        f.fly(40.0);
    }
    assert!(
        f.text_after(0.0, "vertical force").is_none(),
        "{:?}",
        f.texts
    );
    // A buoyancy change while holding is still seen ...
    let t1 = f.t();
    f.rig
        .sim
        .inject(Fault::BuoyancyStep { newtons: 8.0 })
        .unwrap();
    f.fly(90.0);
    let warned = f.expect_text(t1, "Failsafe: vertical force +");
    eprintln!("+8 N while holding: warned after {:.1} s", warned - t1);
    assert!(warned - t1 < 5.0);
    let cleared = f.expect_text(warned, "Failsafe cleared: vertical force steady");
    f.fly(30.0);
    // ... and so is one during a step, once the depth has settled.
    let t2 = f.t();
    f.send(&depth_target(1.0));
    f.fly(1.0);
    f.rig
        .sim
        .inject(Fault::BuoyancyStep { newtons: -8.0 })
        .unwrap();
    f.fly(60.0);
    let warned = f.expect_text(t2, "Failsafe: vertical force -");
    eprintln!(
        "+8 N cleared after {:.1} s; -8 N during a step: warned {:.1} s after the step",
        cleared - t1,
        warned - t2
    );
    assert!(warned - t2 < 45.0);
}

#[test]
fn max_depth_envelope_holds_and_a_breach_surfaces() {
    let mut paper = PAPER_CONTROLLER.to_vec();
    paper.push(("EST_DIST_NOISE", 1.0));
    envelope_holds_and_a_breach_surfaces(&paper);
}

/// The paper's controller: 6 Hz, its model and horizons, scheduled weight.
const PAPER_CONTROLLER: [(&str, f64); 7] = [
    ("MPC_MODEL", 0.0),
    ("MPC_TC", 0.166667),
    ("MPC_M", 8.0),
    ("MPC_HORIZON", 0.0),
    ("MPC_DU_MAX", 4.0),
    ("MPC_ALPHA_MODE", 1.0),
    ("MPC_ALPHA", 1.0),
];

#[test]
fn max_depth_envelope_holds_on_the_defaults() {
    // MPC_MODEL 1 at 50 Hz, with its dead time, thruster lag and disturbance estimate.
    envelope_holds_and_a_breach_surfaces(&[]);
}

/// Holding at a 3 m DP_MAX_DEPTH, a +15 N push the thrusters can counter stays inside the
/// envelope; a +40 N one they cannot breaches it, and the failsafe surfaces.
fn envelope_holds_and_a_breach_surfaces(params: &[(&str, f64)]) {
    let max = 3.0;
    let mut all = vec![("DP_MAX_DEPTH", max)];
    all.extend_from_slice(params);
    let mut f = Flight::new(&all, &[]);
    f.settle_at(1.0);
    let t0 = f.t();
    // A target at the limit, a step (REF_VSPEED 0), then a push down the MPC can still counter.
    f.send(&depth_target(max as f32));
    f.fly(30.0);
    let pushed = f.t();
    f.rig
        .sim
        .inject(Fault::BuoyancyStep { newtons: 15.0 })
        .unwrap();
    f.fly(30.0);
    let steps = f.rig.daemon.take_steps();
    let deepest = |after: bool| {
        steps
            .iter()
            .filter(|s| (s.t >= pushed) == after)
            .map(|s| s.depth)
            .fold(0.0, f64::max)
    };
    let estimated = deepest(false).max(deepest(true));
    let truth = f.max_depth(t0, f.t());
    eprintln!(
        "envelope: deepest estimate {:.3} m on the step, {:.3} m after the push, truth {truth:.3} m \
         (limit {max} m)",
        deepest(false),
        deepest(true)
    );
    // The estimate is what the envelope constrains; the truth differs by the sensor's offset
    // (SIM_OFS_GPI -0.02 m) and noise.
    assert!(estimated <= max, "estimate {estimated:.3}");
    assert!(truth <= max + 0.03, "truth {truth:.3}");
    assert!(f.text_after(t0, "DP_MAX_DEPTH").is_none(), "{:?}", f.texts);
    // A push the thrusters cannot counter (40 N more; u is limited to 32 N): breach -> SURFACE.
    let t1 = f.t();
    f.rig
        .sim
        .inject(Fault::BuoyancyStep { newtons: 40.0 })
        .unwrap();
    f.fly(20.0);
    let trip = f.expect_text(t1, "Failsafe: DP_MAX_DEPTH exceeded, surfacing");
    assert_eq!(f.rig.daemon.mode(), Mode::Surface);
    assert_eq!(f.last_heartbeat_mode(), Some(Mode::Surface.custom_mode()));
    assert!(
        f.count_texts(trip, f.t(), "DP_MAX_DEPTH") <= 3,
        "rate-limited"
    );
    eprintln!("breach: tripped {:.1} s after the push", trip - t1);
    f.rig
        .sim
        .inject(Fault::BuoyancyStep { newtons: -55.0 })
        .unwrap();
    f.fly(40.0);
    let cleared = f.expect_text(trip, "Failsafe cleared: above DP_MAX_DEPTH");
    let at_clear = f
        .samples_between(cleared, cleared + SAMPLE)
        .next()
        .unwrap()
        .z;
    eprintln!(
        "breach: cleared at {at_clear:.3} m, surfaced to {:.3} m",
        f.rig.sim.truth().z
    );
    assert!(at_clear < max - 0.15, "clears 0.2 m above the limit");
    assert!(!f.rig.daemon.failsafe_active());
    assert!(f.rig.sim.truth().z < 0.2, "surfaced");
}

#[test]
fn a_still_disarmed_vehicle_is_not_a_frozen_sensor() {
    // A noise-free depth sensor on a vehicle floating disarmed at the surface repeats the same
    // millimetre for ever: that must not latch the frozen-depth failsafe (it would refuse
    // QGC's GUIDED-before-arming). Armed and diving, a frozen reading does trip it.
    // (Known limit: armed and held perfectly still, a noise-free sensor reads as frozen too;
    // real sensors and the default SIM_DEPTH_NOISE of 3 mm do not.)
    let mut f = Flight::new(&[], &[("SIM_DEPTH_NOISE", 0.0)]);
    f.fly(20.0);
    assert!(
        !f.rig.daemon.failsafe_active(),
        "{}",
        f.rig.daemon.status_line()
    );
    assert!(f.text_after(0.0, "Failsafe").is_none(), "{:?}", f.texts);
    f.set_mode(Mode::Guided);
    // Target first, as QGC's Start Mission does: the vehicle moves as soon as it is armed.
    f.send(&depth_target(HOLD as f32));
    assert!(f.arm());
    f.fly(4.0);
    assert!(f.text_after(0.0, "Failsafe").is_none(), "{:?}", f.texts);
    let t0 = f.t();
    let z0 = f.rig.sim.truth().z;
    f.rig
        .sim
        .inject(Fault::FreezeDepth { duration_s: 3.0 })
        .unwrap();
    f.fly(2.0);
    let trip = f.expect_text(t0, "Failsafe: depth frozen");
    assert!(trip - t0 < 1.3);
    assert_eq!(f.rig.daemon.mode(), Mode::Manual);
    let deepest = f.max_depth(t0, f.t());
    eprintln!(
        "frozen while diving at {z0:.2} m: tripped after {:.2} s, went on to {deepest:.2} m",
        trip - t0
    );
    assert!(deepest < z0 + 0.3, "stopped diving blind: {deepest:.3}");
}

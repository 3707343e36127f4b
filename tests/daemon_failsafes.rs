//! The daemon's failsafes and its behaviour under faults, flown in lockstep with the real simulator
//! through encoded MAVLink frames (deterministic: seeded simulator, simulated time only).
//!
//! Each test states the documented action, the STATUSTEXT the operator gets, that the latched
//! failsafe clears (with its "cleared" STATUSTEXT) when the cause ends, and a bound on the depth
//! excursion measured on the simulator's ground truth. The bounds were set from measured figures
//! (printed by each test with `--nocapture`) with a margin; they are meant to catch a failsafe that
//! does nothing or the wrong thing, not noise.

use depthpilot::autopilot::Mode;
use depthpilot::lockstep::Lockstep;
use depthpilot::params::ParamStore;
use depthpilot_sim::{Fault, SimConfig};
use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, MavState, MavType,
    PositionTargetTypemask, COMMAND_LONG_DATA, HEARTBEAT_DATA,
    SET_POSITION_TARGET_GLOBAL_INT_DATA,
};

const SEED: u64 = 7;
/// Simulated time per recorded sample [s].
const SAMPLE: f64 = 0.05;

fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn command(command: MavCmd, p1: f32, p2: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p1,
        param2: p2,
        command,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    })
}

fn depth_target(depth: f32) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
        alt: -depth,
        target_system: 1,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        type_mask: PositionTargetTypemask::from_bits_truncate(0b1101_1111_1000),
        ..Default::default()
    })
}

/// One recorded moment of a flight.
#[derive(Debug, Clone, Copy)]
struct Sample {
    t: f64,
    /// Ground-truth depth [m].
    z: f64,
    mode: Mode,
    armed: bool,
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
                armed: d.armed(),
                failsafe: d.failsafe_active(),
                stick_z: d.last_command().1,
            });
        }
    }

    fn ack(&mut self, cmd: MavCmd) -> Option<MavResult> {
        self.acks.iter().rev().find(|(c, _)| *c == cmd).map(|a| a.1)
    }

    fn set_mode(&mut self, mode: Mode) {
        self.send(&command(
            MavCmd::MAV_CMD_DO_SET_MODE,
            1.0,
            mode.custom_mode() as f32,
        ));
        assert_eq!(
            self.ack(MavCmd::MAV_CMD_DO_SET_MODE),
            Some(MavResult::MAV_RESULT_ACCEPTED),
            "{mode} accepted"
        );
        assert_eq!(self.rig.daemon.mode(), mode);
    }

    /// Connects, arms, enters GUIDED and settles at `depth` (60 s).
    fn settle_at(&mut self, depth: f64) {
        self.fly(3.0);
        self.send(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
        self.fly(1.0);
        assert_eq!(
            self.ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
            Some(MavResult::MAV_RESULT_ACCEPTED)
        );
        assert!(self.rig.daemon.armed());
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

    fn last_heartbeat_mode(&self) -> Option<u32> {
        self.heartbeat_modes.last().map(|h| h.1)
    }
}

// ----------------------------------------------------------------------------- exploration

fn report(f: &Flight, what: &str, depth: f64, from: f64) {
    eprintln!(
        "== {what}: excursion {:.3} m, max depth {:.3}, rejected {}, status {}",
        f.excursion(depth, from, f.t()),
        f.max_depth(from, f.t()),
        f.rig.daemon.rejected_samples(),
        f.rig.daemon.status_line()
    );
}

#[test]
fn explore() {
    for action in 1..=4 {
        eprintln!("---- FS_GCS_ENABLE {action}");
        let mut f = Flight::new(&[("FS_GCS_ENABLE", action as f64)], &[]);
        f.settle_at(2.0);
        let t0 = f.t();
        f.heartbeat = false;
        f.fly(20.0);
        report(&f, "gcs lost", 2.0, t0);
        f.heartbeat = true;
        f.next_heartbeat = 0.0;
        f.fly(5.0);
        report(&f, "gcs back", 2.0, t0);
    }
    eprintln!("---- freeze");
    let mut f = Flight::new(&[], &[]);
    f.settle_at(2.0);
    let t0 = f.t();
    f.rig.sim.inject(Fault::FreezeDepth { duration_s: 3.0 }).unwrap();
    f.fly(10.0);
    report(&f, "freeze", 2.0, t0);
    eprintln!("---- spikes");
    let mut f = Flight::new(&[], &[]);
    f.settle_at(2.0);
    let t0 = f.t();
    f.rig.sim.set_param("SIM_SPIKE_RATE", 2.0).unwrap();
    f.fly(30.0);
    report(&f, "spikes", 2.0, t0);
    eprintln!("---- nan");
    let mut f = Flight::new(&[("DEPTH_SOURCE", 3.0)], &[]);
    f.settle_at(2.0);
    let t0 = f.t();
    for _ in 0..5 {
        f.rig.sim.inject(Fault::NanDepth).unwrap();
        f.fly(2.0);
    }
    report(&f, "nan", 2.0, t0);
    eprintln!("---- dropout");
    let mut f = Flight::new(&[], &[]);
    f.settle_at(2.0);
    let t0 = f.t();
    f.rig.sim.inject(Fault::TelemetryDropout { duration_s: 2.0 }).unwrap();
    f.fly(10.0);
    report(&f, "dropout", 2.0, t0);
    eprintln!("---- link 5 s");
    let mut f = Flight::new(&[], &[]);
    f.settle_at(2.0);
    let t0 = f.t();
    f.rig.sim.inject(Fault::LinkClosed { duration_s: 5.0 }).unwrap();
    f.fly(12.0);
    report(&f, "link", 2.0, t0);
    eprintln!("---- reboot");
    let mut f = Flight::new(&[], &[]);
    f.settle_at(2.0);
    let t0 = f.t();
    f.rig.sim.reboot();
    f.fly(10.0);
    report(&f, "reboot", 2.0, t0);
    f.send(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
    f.fly(1.0);
    f.send(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 2.0));
    f.fly(10.0);
    eprintln!("acks {:?}", f.acks);
    report(&f, "reboot+rearm", 2.0, t0);
    eprintln!("---- thruster");
    let mut f = Flight::new(&[], &[]);
    f.settle_at(2.0);
    let t0 = f.t();
    f.rig.sim.inject(Fault::FailThruster(1)).unwrap();
    f.fly(30.0);
    report(&f, "thruster", 2.0, t0);
    eprintln!("---- buoyancy");
    let mut f = Flight::new(&[], &[]);
    f.settle_at(2.0);
    let t0 = f.t();
    f.rig.sim.inject(Fault::BuoyancyStep { newtons: 10.0 }).unwrap();
    f.fly(30.0);
    report(&f, "buoy", 2.0, t0);
    eprintln!("---- maxdepth");
    let mut f = Flight::new(&[("DP_MAX_DEPTH", 3.0)], &[]);
    f.settle_at(2.9);
    let t0 = f.t();
    f.rig.sim.inject(Fault::BuoyancyStep { newtons: 15.0 }).unwrap();
    f.fly(30.0);
    report(&f, "maxdepth +15", 2.9, t0);
    f.rig.sim.inject(Fault::BuoyancyStep { newtons: 60.0 }).unwrap();
    f.fly(30.0);
    report(&f, "maxdepth +75", 2.9, t0);
    f.rig.sim.inject(Fault::BuoyancyStep { newtons: -75.0 }).unwrap();
    f.fly(30.0);
    report(&f, "maxdepth back", 2.9, t0);
}

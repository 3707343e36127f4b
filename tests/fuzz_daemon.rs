//! In-process fuzzing of the daemon's frame handling and GCS services (issue 6, item 1).
//!
//! - proptest: arbitrary bytes, fed in arbitrary chunks, never panic the `FrameParser`, and every
//!   frame it returns has a valid CRC (re-encoding it gives the same message); the corpus of
//!   tests/fuzz/mod.rs (every GCS message the daemon handles, with NaN/inf fields, addressed to
//!   another system or refused by value), mutated, never changes a parameter, the mission or the
//!   target of a daemon; the corpus re-addressed to us (so the services act on or refuse it)
//!   never panics a flying daemon nor leaves a non-finite parameter, mission value or target.
//!   DEPTHPILOT_FUZZ_SCALE multiplies the case counts, DEPTHPILOT_FUZZ_SEED picks another
//!   deterministic seed (for long hunts).
//! - A seeded flight: the daemon flies a mission on the simulator (`Lockstep`) twice, once clean
//!   and once with 50 fuzz items per 10 ms (300,000 in all) going through the parser into
//!   `gcs_receive` through the shell's GCS port (undecodable frames included). The
//!   fuzzed run must keep its heartbeats, track within 1.5x + 5 mm of the clean MAE, keep every
//!   desired depth of the clean run sample for sample, and leave the parameter table and the
//!   mission untouched.

mod common;

use common::fuzz::{changes_state_for_us, fuzz_bytes, Rng};
use common::gcs::{command, gcs_heartbeat};
use depthpilot::analysis::lockstep::Lockstep;
use depthpilot::analysis::metrics::error_stats;
use depthpilot::autopilot::Mode;
use depthpilot::daemon::port::{GcsPort, GcsSide, Refusal};
use depthpilot::daemon::{Daemon, Inbound, Outgoing, AUTOPILOT_COMPID};
use depthpilot::params::ParamStore;
use depthpilot_link::{FrameEncoder, FrameParser, Parsed};
use depthpilot_sim::SimConfig;
use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};

/// A deterministic runner of `cases` cases, times DEPTHPILOT_FUZZ_SCALE (default 1) for a long
/// hunt; DEPTHPILOT_FUZZ_SEED (default 0, the fixed ChaCha seed) gives other deterministic runs.
fn runner(cases: u32) -> TestRunner {
    let env = |name: &str| std::env::var(name).ok().and_then(|v| v.parse::<u32>().ok());
    let scale = env("DEPTHPILOT_FUZZ_SCALE").unwrap_or(1).max(1);
    let rng = match env("DEPTHPILOT_FUZZ_SEED").unwrap_or(0) {
        0 => TestRng::deterministic_rng(RngAlgorithm::ChaCha),
        seed => {
            let mut bytes = [0u8; 32];
            bytes[..4].copy_from_slice(&seed.to_le_bytes());
            TestRng::from_seed(RngAlgorithm::ChaCha, &bytes)
        }
    };
    TestRunner::new_with_rng(
        Config {
            cases: cases * scale,
            failure_persistence: None,
            ..Config::default()
        },
        rng,
    )
}

/// The daemon side behind a GCS port, withholding the rare CRC-valid survivor that would change
/// state for us ([`changes_state_for_us`]) and counting what the port handed over.
struct Strays<'a, S> {
    side: &'a mut S,
    frames: u64,
    withheld: u64,
    undecodable: u64,
}

impl<'a, S: GcsSide> Strays<'a, S> {
    fn new(side: &'a mut S) -> Self {
        Strays {
            side,
            frames: 0,
            withheld: 0,
            undecodable: 0,
        }
    }
}

impl<S: GcsSide> GcsSide for Strays<'_, S> {
    fn daemon(&mut self) -> &mut Daemon {
        self.side.daemon()
    }

    fn on_frame(&mut self, wall: f64, frame: &Parsed, out: &mut Vec<Outgoing>) -> Option<Refusal> {
        match frame {
            Parsed::Frame(f) => {
                self.frames += 1;
                if changes_state_for_us(&f.message) {
                    self.withheld += 1;
                    return None;
                }
            }
            Parsed::Undecodable(_) => self.undecodable += 1,
        }
        self.side.on_frame(wall, frame, out)
    }
}

/// A fingerprint of everything a stray frame must not change.
fn state(daemon: &Daemon) -> (String, u64, String) {
    (
        format!("{:?}", daemon.params().snapshot()),
        daemon.params().revision(),
        format!("{:?}", daemon.missions().mission()),
    )
}

#[test]
fn parser_survives_arbitrary_bytes_in_arbitrary_chunks() {
    let strategy = (
        proptest::collection::vec(any::<u8>(), 0..4096),
        proptest::collection::vec(1usize..300, 1..40),
    );
    runner(400)
        .run(&strategy, |(bytes, chunks)| {
            let mut parser = FrameParser::new();
            let mut at = 0;
            let mut k = 0;
            while at < bytes.len() {
                let n = chunks[k % chunks.len()].min(bytes.len() - at);
                parser.push(&bytes[at..at + n]);
                at += n;
                k += 1;
                while let Some(parsed) = parser.next_parsed() {
                    if let Parsed::Frame(frame) = parsed {
                        // A returned frame is whole and CRC-valid: it re-encodes and re-parses.
                        let mut out = Vec::new();
                        FrameEncoder::new(1, 1).encode(&frame.message, &mut out);
                        let mut again = FrameParser::new();
                        again.push(&out);
                        prop_assert!(again.next_frame().is_some());
                    }
                }
                prop_assert!(parser.pending() <= bytes.len());
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn corpus_frames_mutated_never_change_daemon_state() {
    let strategy = (any::<u64>(), 1usize..400);
    runner(200)
        .run(&strategy, |(seed, items)| {
            let mut rng = Rng::new(seed);
            let mut daemon = Daemon::new(ParamStore::new(), 1.0);
            let before = state(&daemon);
            let target_before = daemon.last_step().map(|s| format!("{s:?}"));
            let mut encoder = FrameEncoder::new(255, 190);
            let (mut scratch, mut bytes, mut out) = (Vec::new(), Vec::new(), Vec::new());
            let mut port = GcsPort::new(1, common::fuzz::OURS, AUTOPILOT_COMPID);
            let mut wire = Vec::new();
            for i in 0..items {
                bytes.clear();
                fuzz_bytes(&mut rng, &mut encoder, &mut scratch, &mut bytes);
                let mut side = Strays::new(&mut daemon);
                port.receive(
                    i as f64 * 0.01,
                    &bytes,
                    &mut side,
                    &mut out,
                    &mut wire,
                    None,
                );
                wire.clear();
                // Typed messages straight in too (no encoding round trip).
                let m = common::fuzz::message(&mut rng);
                let header = mavlink::MavHeader {
                    system_id: 255,
                    component_id: 190,
                    sequence: i as u8,
                };
                let frame = Inbound {
                    header: &header,
                    message: &m,
                };
                daemon.on_gcs(i as f64 * 0.01, frame, &mut out);
                daemon.tick(i as f64 * 0.01, &mut out);
                out.clear();
            }
            prop_assert_eq!(state(&daemon), before);
            prop_assert_eq!(daemon.mode(), Mode::Manual);
            prop_assert!(!daemon.armed());
            prop_assert_eq!(daemon.last_step().map(|s| format!("{s:?}")), target_before);
            Ok(())
        })
        .unwrap();
}

#[test]
fn addressed_frames_drive_every_service_without_panic_or_bad_state() {
    // Frames the services must act on or refuse: the corpus re-addressed to us, from our GCS,
    // interleaved with flight. Whatever they do, nothing panics, the parameter table, mission
    // and target stay finite and valid, and the daemon keeps its heartbeat.
    let strategy = (any::<u64>(), 20usize..400);
    runner(150)
        .run(&strategy, |(seed, items)| {
            let mut rng = Rng::new(seed);
            let mut rig = Lockstep::new(ParamStore::new(), SimConfig::new(seed));
            rig.gcs_send(&gcs_heartbeat());
            rig.advance(1.0);
            rig.daemon.load_mission(common::fuzz::mission());
            rig.gcs_send(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
            rig.advance(0.5);
            rig.gcs_send(&command(MavCmd::MAV_CMD_MISSION_START, 0.0, 0.0));
            let mut heartbeats = 0;
            for i in 0..items {
                let target = if rng.chance(0.8) {
                    common::fuzz::OURS
                } else {
                    0
                };
                let m = common::fuzz::addressed_to(common::fuzz::message(&mut rng), target);
                if i % 20 == 0 {
                    rig.gcs_send(&gcs_heartbeat());
                }
                rig.gcs_send(&m);
                rig.advance(0.05);
                heartbeats += rig
                    .take_gcs_messages()
                    .iter()
                    .filter(|m| matches!(m, MavMessage::HEARTBEAT(_)))
                    .count();
                let snapshot = format!("{:?}", rig.daemon.params().snapshot());
                prop_assert!(
                    !snapshot.contains("NaN") && !snapshot.contains("inf"),
                    "{}",
                    snapshot
                );
                // An accepted mission's values that are used (depth, hold, speed) are finite;
                // unused ones may be NaN (QGC sends NaN for "unchanged", as yaw).
                for item in rig.daemon.missions().mission().items().iter().skip(1) {
                    let depth = item.target_depth().unwrap_or(0.0);
                    let used = [depth, item.hold_s(), item.speed_change().unwrap_or(0.0)];
                    prop_assert!(used.iter().all(|v| v.is_finite()), "{:?}", item);
                }
                for s in rig.daemon.take_steps() {
                    prop_assert!(s.z_d.is_finite() && s.z_ref.is_finite() && s.u.is_finite());
                    let max = rig.daemon.params().snapshot().dp_max_depth;
                    prop_assert!((-0.5..=max + 1e-9).contains(&s.z_d), "z_d {}", s.z_d);
                }
                prop_assert!(rig.sim.truth().z.is_finite());
            }
            let seconds = items as f64 * 0.05;
            prop_assert!(
                heartbeats as f64 >= seconds - 1.5,
                "{} heartbeats",
                heartbeats
            );
            Ok(())
        })
        .unwrap();
}

/// What one flight of the mission gave.
struct Flight {
    t: Vec<f64>,
    depth: Vec<f64>,
    z_d: Vec<f64>,
    /// Longest simulated time between two daemon heartbeats [s].
    heartbeat_gap: f64,
    fuzz_items: u64,
    fuzz_frames: u64,
    undecodable: u64,
    fuzz_bytes: u64,
    withheld: u64,
    state_changed: bool,
    mode: Mode,
}

const FLIGHT_S: f64 = 60.0;
const SLICE_S: f64 = 0.01;
const ITEMS_PER_SLICE: usize = 50;

fn fly(fuzz_seed: Option<u64>) -> Flight {
    let mut rig = Lockstep::new(ParamStore::new(), SimConfig::new(7));
    for _ in 0..3 {
        rig.gcs_send(&gcs_heartbeat());
        rig.advance(1.0);
    }
    rig.daemon.load_mission(common::fuzz::mission());
    rig.gcs_send(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
    rig.gcs_send(&gcs_heartbeat());
    rig.advance(1.0);
    assert!(rig.daemon.armed(), "armed through the vehicle");
    rig.gcs_send(&command(MavCmd::MAV_CMD_MISSION_START, 0.0, 0.0));
    assert_eq!(rig.daemon.mode(), Mode::Auto, "mission started");
    rig.take_gcs_messages();
    rig.daemon.take_steps();
    let before = state(&rig.daemon);

    let mut rng = fuzz_seed.map(Rng::new);
    let mut encoder = FrameEncoder::new(255, 190);
    let mut port = GcsPort::new(1, common::fuzz::OURS, AUTOPILOT_COMPID);
    let (mut scratch, mut bytes, mut out, mut wire) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut f = Flight {
        t: Vec::new(),
        depth: Vec::new(),
        z_d: Vec::new(),
        heartbeat_gap: 0.0,
        fuzz_items: 0,
        fuzz_frames: 0,
        undecodable: 0,
        fuzz_bytes: 0,
        withheld: 0,
        state_changed: false,
        mode: Mode::Auto,
    };
    let start = rig.time();
    let mut last_heartbeat = start;
    let mut next_gcs_heartbeat = start;
    let slices = (FLIGHT_S / SLICE_S).round() as usize;
    for _ in 0..slices {
        if rig.time() >= next_gcs_heartbeat - 1e-9 {
            rig.gcs_send(&gcs_heartbeat());
            next_gcs_heartbeat += 1.0;
        }
        if let Some(rng) = rng.as_mut() {
            bytes.clear();
            for _ in 0..ITEMS_PER_SLICE {
                fuzz_bytes(rng, &mut encoder, &mut scratch, &mut bytes);
            }
            f.fuzz_items += ITEMS_PER_SLICE as u64;
            f.fuzz_bytes += bytes.len() as u64;
            // Unknown commands get UNSUPPORTED (not read here), mission items with unknown
            // commands their refusal.
            let wall = rig.time();
            let mut side = Strays::new(&mut rig);
            port.receive(wall, &bytes, &mut side, &mut out, &mut wire, None);
            f.fuzz_frames += side.frames + side.undecodable;
            f.withheld += side.withheld;
            f.undecodable += side.undecodable;
            out.clear();
            wire.clear();
        }
        rig.advance(SLICE_S);
        let now = rig.time();
        for m in rig.take_gcs_messages() {
            if matches!(m, MavMessage::HEARTBEAT(_)) {
                f.heartbeat_gap = f.heartbeat_gap.max(now - last_heartbeat);
                last_heartbeat = now;
            }
        }
        for s in rig.daemon.take_steps() {
            f.t.push(s.t);
            f.depth.push(s.depth);
            f.z_d.push(s.z_d);
        }
    }
    f.heartbeat_gap = f.heartbeat_gap.max(rig.time() - last_heartbeat);
    f.state_changed = state(&rig.daemon) != before;
    f.mode = rig.daemon.mode();
    f
}

#[test]
fn fuzz_while_flying_a_mission_changes_nothing() {
    let clean = fly(None);
    let fuzzed = fly(Some(0x6470_6675_7a7a));
    let mae = |f: &Flight| {
        error_stats(&f.t, &f.depth, &f.z_d, f64::NEG_INFINITY, f64::INFINITY)
            .expect("finite samples")
            .mae
    };
    let (base, got) = (mae(&clean), mae(&fuzzed));
    eprintln!(
        "fuzz flight: {} fuzz items, {} frames ({} undecodable) out of {} bytes ({} CRC-valid survivors withheld), \
         MAE clean {:.2} mm, fuzzed {:.2} mm, heartbeat gap {:.2} s",
        fuzzed.fuzz_items,
        fuzzed.fuzz_frames,
        fuzzed.undecodable,
        fuzzed.fuzz_bytes,
        fuzzed.withheld,
        base * 1e3,
        got * 1e3,
        fuzzed.heartbeat_gap
    );
    assert_eq!(fuzzed.fuzz_items, 300_000);
    assert!(
        fuzzed.fuzz_frames > 50_000,
        "decoded {}",
        fuzzed.fuzz_frames
    );
    assert!(!clean.state_changed);
    assert!(
        !fuzzed.state_changed,
        "a stray frame changed a parameter or the mission"
    );
    assert_eq!(fuzzed.mode, clean.mode, "a stray frame changed the mode");
    assert!(
        fuzzed.heartbeat_gap <= 1.5,
        "heartbeat gap {}",
        fuzzed.heartbeat_gap
    );
    assert!(got <= 1.5 * base + 0.005, "MAE {got} vs clean {base}");
    // The target is the mission's alone: the same desired depth at every control step.
    assert_eq!(fuzzed.t.len(), clean.t.len());
    assert!(clean.t.len() > 300, "control steps {}", clean.t.len());
    for i in 0..clean.t.len() {
        assert_eq!(fuzzed.t[i], clean.t[i]);
        assert_eq!(fuzzed.z_d[i], clean.z_d[i], "z_d at t = {}", clean.t[i]);
    }
    // Stronger than the MAE bound: the lockstep rig is deterministic and no stray frame may
    // reach the control loop, so the fuzzed flight is the clean one, sample for sample.
    let worst = (0..clean.t.len())
        .map(|i| (fuzzed.depth[i] - clean.depth[i]).abs())
        .fold(0.0, f64::max);
    assert!(worst <= 1e-9, "fuzz moved the vehicle by {worst} m");
    // The mission was actually flown: the desired depth visited all three waypoints.
    let max = clean.z_d.iter().cloned().fold(f64::MIN, f64::max);
    assert!((max - 1.6).abs() < 1e-6, "max desired depth {max}");
}

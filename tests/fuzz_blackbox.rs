//! Black-box fuzzing of the real binary (issue 6, item 1): `depthpilot run --vehicle sim:
//! --speedup 10` flies a mission while a Rust client floods its TCP GCS port with
//! DEPTHPILOT_FUZZ_FRAMES (default 1,000,000) random and mutated frames of the corpus of
//! tests/fuzz/mod.rs, interleaved with the operator's heartbeats on the same connection.
//!
//! Required and checked: the process survives and answers; its heartbeats keep coming; the
//! mission stays in AUTO and is tracked (DP_Z vs DP_ZD from the GCS link) within 1.5x + 5 mm of
//! the MAE of the same mission flown clean in the lockstep rig over the same window; parameters
//! read back with PARAM_REQUEST_READ and the mission count are unchanged. The first fifth of the
//! frames goes unpaced and is timed until a PARAM_REQUEST_READ behind it is answered (TCP keeps
//! order, so all were handled): that rate is printed. The rest is paced over
//! DEPTHPILOT_FUZZ_SECONDS (default 25 s) so the flood spans ~250 s of the mission.

mod common;

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::fuzz::{changes_state_for_us, fuzz_bytes, Rng, OURS};
use common::gcs::{command, gcs_heartbeat};
use common::DaemonProcess;
use depthpilot::analysis::lockstep::Lockstep;
use depthpilot::analysis::metrics::error_stats;
use depthpilot::autopilot::Mode;
use depthpilot::mission::file::{mission_to_string, MissionFormat};
use depthpilot::params::ParamStore;
use depthpilot_link::{FrameEncoder, FrameParser};
use depthpilot_sim::SimConfig;
use mavlink::dialects::ardupilotmega::*;

/// Waypoints of the mission: ~17 s each, so it outlasts the flood at 10x.
const WAYPOINTS: usize = 60;
/// Parameters read back before and after the flood.
const READ_BACK: [&str; 5] = [
    "MPC_ALPHA_MODE",
    "REF_LOOKAHEAD_N",
    "EST_MODE",
    "FS_GCS_ENABLE",
    "SYSID_MYGCS",
];

/// What the reader thread saw from the daemon.
#[derive(Default)]
struct Seen {
    heartbeats: Vec<(Instant, u32)>,
    acks: Vec<(MavCmd, MavResult)>,
    params: BTreeMap<String, (f32, Instant)>,
    mission_counts: Vec<(u16, Instant)>,
    /// time_boot_ms -> (DP_Z, DP_ZD).
    depth: BTreeMap<u32, (Option<f32>, Option<f32>)>,
    bytes: u64,
}

fn reader(mut stream: TcpStream, seen: Arc<Mutex<Seen>>) {
    let mut parser = FrameParser::new();
    let mut buf = vec![0u8; 65536];
    loop {
        let n = match stream.read(&mut buf) {
            Ok(0) | Err(_) => return,
            Ok(n) => n,
        };
        parser.push(&buf[..n]);
        let now = Instant::now();
        let mut s = seen.lock().unwrap();
        s.bytes += n as u64;
        while let Some(frame) = parser.next_frame() {
            if frame.header.system_id != u32::from(OURS) {
                continue;
            }
            match frame.message {
                MavMessage::HEARTBEAT(hb) if hb.mavtype == MavType::MAV_TYPE_SUBMARINE => {
                    s.heartbeats.push((now, hb.custom_mode))
                }
                MavMessage::COMMAND_ACK(a) => s.acks.push((a.command, a.result)),
                MavMessage::PARAM_VALUE(p) => {
                    let name = p.param_id.to_str().unwrap_or("").to_string();
                    s.params.insert(name, (p.param_value, now));
                }
                MavMessage::MISSION_COUNT(c) => s.mission_counts.push((c.count, now)),
                MavMessage::NAMED_VALUE_FLOAT(v) => {
                    let entry = s.depth.entry(v.time_boot_ms).or_default();
                    match v.name.to_str().unwrap_or("") {
                        "DP_Z" => entry.0 = Some(v.value),
                        "DP_ZD" => entry.1 = Some(v.value),
                        _ => {}
                    }
                }
                _ => {}
            }
        }
    }
}

/// The operator's side of the connection.
struct Client {
    stream: TcpStream,
    encoder: FrameEncoder,
    seen: Arc<Mutex<Seen>>,
    buf: Vec<u8>,
}

impl Client {
    fn send(&mut self, message: &MavMessage) {
        self.buf.clear();
        self.encoder.encode(message, &mut self.buf);
        self.stream
            .write_all(&self.buf)
            .expect("write to the daemon");
    }

    /// Waits up to `seconds` for `done` on what was seen, sending a heartbeat every 100 ms.
    fn wait_for(&mut self, seconds: f64, what: &str, done: impl Fn(&Seen) -> bool) {
        let deadline = Instant::now() + Duration::from_secs_f64(seconds);
        loop {
            if done(&self.seen.lock().unwrap()) {
                return;
            }
            assert!(Instant::now() < deadline, "timed out waiting for {what}");
            self.send(&gcs_heartbeat());
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn read_params(&mut self, after: Instant) -> BTreeMap<String, f32> {
        for name in READ_BACK {
            self.send(&depthpilot::analysis::gcs_client::param_request_read(
                OURS, name,
            ));
        }
        self.wait_for(30.0, "PARAM_VALUE replies", |s| {
            READ_BACK
                .iter()
                .all(|n| s.params.get(*n).is_some_and(|(_, at)| *at >= after))
        });
        let s = self.seen.lock().unwrap();
        READ_BACK
            .iter()
            .map(|n| (n.to_string(), s.params[*n].0))
            .collect()
    }

    fn mission_count(&mut self, after: Instant) -> u16 {
        self.send(&MavMessage::MISSION_REQUEST_LIST(
            MISSION_REQUEST_LIST_DATA {
                target_system: OURS,
                target_component: 1,
                ..Default::default()
            },
        ));
        self.wait_for(30.0, "MISSION_COUNT", |s| {
            s.mission_counts.iter().any(|(_, at)| *at >= after)
        });
        let s = self.seen.lock().unwrap();
        s.mission_counts.last().unwrap().0
    }
}

/// MAE of DP_Z vs DP_ZD samples with time in [from_ms, to_ms]; (mae, samples, first, last).
fn tracking(seen: &Seen, from_ms: u32, to_ms: u32) -> (f64, usize, f64, f64) {
    let (mut t, mut z, mut zd) = (Vec::new(), Vec::new(), Vec::new());
    for (&ms, &(a, d)) in seen.depth.range(from_ms..=to_ms) {
        if let (Some(a), Some(d)) = (a, d) {
            t.push(f64::from(ms) / 1000.0);
            z.push(f64::from(a));
            zd.push(f64::from(d));
        }
    }
    let stats = error_stats(&t, &z, &zd, f64::NEG_INFINITY, f64::INFINITY).expect("depth samples");
    (stats.mae, stats.samples, t[0], *t.last().unwrap())
}

/// MAE of the same mission flown clean in the lockstep rig, over [from, to] s after its start.
fn clean_mae(from: f64, to: f64) -> f64 {
    let mut rig = Lockstep::new(ParamStore::new(), SimConfig::new(1));
    for _ in 0..3 {
        rig.gcs_send(&gcs_heartbeat());
        rig.advance(1.0);
    }
    rig.daemon.load_mission(common::fuzz::mission_of(WAYPOINTS));
    rig.gcs_send(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
    rig.advance(1.0);
    rig.gcs_send(&command(MavCmd::MAV_CMD_MISSION_START, 0.0, 0.0));
    assert_eq!(rig.daemon.mode(), Mode::Auto);
    let start = rig.time();
    rig.daemon.take_steps();
    while rig.time() < start + to + 1.0 {
        rig.gcs_send(&gcs_heartbeat());
        rig.advance(1.0);
    }
    let steps = rig.daemon.take_steps();
    let t: Vec<f64> = steps.iter().map(|s| s.t - start).collect();
    let z: Vec<f64> = steps.iter().map(|s| s.depth).collect();
    let zd: Vec<f64> = steps.iter().map(|s| s.z_d).collect();
    error_stats(&t, &z, &zd, from, to)
        .expect("clean samples")
        .mae
}

#[test]
fn a_million_fuzzed_frames_at_the_gcs_port_change_nothing() {
    let frames: u64 = std::env::var("DEPTHPILOT_FUZZ_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let flood_seconds: f64 = std::env::var("DEPTHPILOT_FUZZ_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(25.0);
    let dir = std::env::temp_dir().join(format!("depthpilot-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let plan = dir.join("fuzz.plan");
    let mission = common::fuzz::mission_of(WAYPOINTS);
    std::fs::write(&plan, mission_to_string(&mission, MissionFormat::Plan)).unwrap();
    let mut daemon = DaemonProcess::start(
        "tcpin:127.0.0.1:0",
        &[
            "--vehicle",
            "sim:",
            "--speedup",
            "10",
            "--no-state",
            "--mission",
            plan.to_str().unwrap(),
        ],
    );
    let address = daemon.gcs.strip_prefix("tcpin:").unwrap().to_string();
    let stream = TcpStream::connect(&address).expect("connect to the GCS port");
    stream.set_nodelay(true).unwrap();
    let seen = Arc::new(Mutex::new(Seen::default()));
    {
        let stream = stream.try_clone().unwrap();
        let seen = seen.clone();
        std::thread::spawn(move || reader(stream, seen));
    }
    let mut client = Client {
        stream,
        encoder: FrameEncoder::new(255, 190),
        seen: seen.clone(),
        buf: Vec::new(),
    };

    // Fly: depth telemetry, arm, start the mission.
    client.wait_for(30.0, "depth telemetry", |s| s.depth.len() > 10);
    client.send(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
    client.wait_for(30.0, "the arm ACK", |s| {
        s.acks.contains(&(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_ACCEPTED,
        ))
    });
    client.send(&command(MavCmd::MAV_CMD_MISSION_START, 0.0, 0.0));
    client.wait_for(30.0, "the mission-start ACK", |s| {
        s.acks.contains(&(
            MavCmd::MAV_CMD_MISSION_START,
            MavResult::MAV_RESULT_ACCEPTED,
        ))
    });
    let start_ms = *seen.lock().unwrap().depth.keys().last().unwrap();
    client.wait_for(30.0, "AUTO in the heartbeat", |s| {
        s.heartbeats.last().is_some_and(|&(_, m)| m == 3)
    });
    let auto_mode = seen.lock().unwrap().heartbeats.last().unwrap().1;
    let params_before = client.read_params(Instant::now());
    let count_before = client.mission_count(Instant::now());
    assert_eq!(usize::from(count_before), mission.items().len());

    // The flood, with the operator's heartbeat every 100 ms on the same connection. First a
    // burst as fast as the connection takes it, closed by a read-back that is answered only
    // once everything before it was handled: that gives the rate. Then the rest, paced over
    // DEPTHPILOT_FUZZ_SECONDS (default 25 s, 250 s of the mission at 10x).
    let mut rng = Rng::new(0x0062_6c61_636b_626f);
    let mut encoder = FrameEncoder::new(255, 190);
    let (mut scratch, mut batch) = (Vec::new(), Vec::with_capacity(1 << 17));
    let heartbeats_before = seen.lock().unwrap().heartbeats.len();
    let flood_start = Instant::now();
    let mut next_heartbeat = flood_start;
    let mut sent_bytes = 0u64;
    let mut sent = 0u64;
    let burst = (frames / 5).max(1);
    let mut rate = None;
    let mut paced_start = flood_start;
    // The client's own parser over what it sends: how many frames are CRC-valid, and that
    // none is a valid state-changing command for us (the oracle of tests/fuzz/mod.rs).
    let mut oracle = FrameParser::new();
    let (mut valid_frames, mut withheld_batches) = (0u64, 0u64);
    while sent < frames {
        if sent >= burst && rate.is_none() {
            let bytes = sent_bytes;
            client.read_params(Instant::now());
            let handled = flood_start.elapsed().as_secs_f64();
            rate = Some((sent as f64 / handled, bytes as f64 / handled));
            paced_start = Instant::now();
        }
        // A batch that would carry a valid state-changing command for us (a mutation passing
        // the CRC by chance, about 1 in 65536) is withheld and drawn again.
        loop {
            batch.clear();
            let mut items = 0u64;
            while batch.len() < 16 * 1024 && sent + items < frames {
                fuzz_bytes(&mut rng, &mut encoder, &mut scratch, &mut batch);
                items += 1;
            }
            if Instant::now() >= next_heartbeat {
                encoder.encode(&gcs_heartbeat(), &mut batch);
                next_heartbeat = Instant::now() + Duration::from_millis(100);
            }
            let mut trial = oracle.clone();
            trial.push(&batch);
            let (mut valid, mut command) = (0u64, false);
            while let Some(frame) = trial.next_frame() {
                valid += 1;
                command |= changes_state_for_us(&frame.message);
            }
            if command {
                withheld_batches += 1;
                continue;
            }
            oracle = trial;
            sent += items;
            valid_frames += valid;
            break;
        }
        client
            .stream
            .write_all(&batch)
            .expect("the daemon kept its GCS port open");
        sent_bytes += batch.len() as u64;
        if rate.is_some() {
            // Pace the rest: be where the schedule says, keeping the heartbeats going.
            let due = paced_start
                + Duration::from_secs_f64(
                    flood_seconds * (sent - burst) as f64 / (frames - burst).max(1) as f64,
                );
            while Instant::now() < due {
                std::thread::sleep((due - Instant::now()).min(Duration::from_millis(50)));
                if Instant::now() >= next_heartbeat {
                    client.send(&gcs_heartbeat());
                    next_heartbeat = Instant::now() + Duration::from_millis(100);
                }
            }
        }
    }
    let flood_sent = flood_start.elapsed().as_secs_f64();
    let params_after = client.read_params(Instant::now());
    let (frames_per_s, bytes_per_s) = rate.unwrap_or((f64::NAN, f64::NAN));
    let count_after = client.mission_count(Instant::now());
    let s = seen.lock().unwrap();
    let end_ms = *s.depth.keys().last().unwrap();
    let flood_heartbeats = s.heartbeats[heartbeats_before..].to_vec();
    let gap = flood_heartbeats
        .windows(2)
        .map(|w| (w[1].0 - w[0].0).as_secs_f64())
        .fold(0.0, f64::max);
    let (mae, samples, first, last) = tracking(&s, start_ms, end_ms);
    let from = first - f64::from(start_ms) / 1000.0;
    let to = last - f64::from(start_ms) / 1000.0;
    drop(s);
    let base = clean_mae(from.max(0.0), to);
    eprintln!(
        "black-box fuzz: {sent} frames ({:.1} MB, {valid_frames} of them CRC-valid, \
         {withheld_batches} batches withheld by the oracle) in {flood_sent:.1} s; unpaced burst of {burst} \
         handled at {frames_per_s:.0} frames/s ({:.2} MB/s); {} daemon heartbeats during the \
         flood, max gap {gap:.2} s; tracking MAE {:.2} mm over {samples} samples \
         ({from:.0}..{to:.0} s of the mission) vs clean {:.2} mm",
        sent_bytes as f64 / 1e6,
        bytes_per_s / 1e6,
        flood_heartbeats.len(),
        mae * 1e3,
        base * 1e3,
    );
    assert_eq!(daemon.child.try_wait().unwrap(), None, "the daemon died");
    assert!(
        valid_frames > frames / 10,
        "CRC-valid frames {valid_frames}"
    );
    assert_eq!(params_after, params_before, "parameters changed");
    let defaults = ParamStore::new();
    for (name, value) in &params_after {
        assert_eq!(
            f64::from(*value),
            defaults.get(name).unwrap() as f32 as f64,
            "{name}"
        );
    }
    assert_eq!(count_after, count_before, "the mission changed");
    let s = seen.lock().unwrap();
    assert!(
        s.heartbeats.last().unwrap().1 == auto_mode,
        "the mode changed: {}",
        s.heartbeats.last().unwrap().1
    );
    assert!(
        flood_heartbeats.len() as f64 >= flood_sent * 0.5,
        "{} heartbeats in {flood_sent} s",
        flood_heartbeats.len()
    );
    assert!(gap < 5.0, "heartbeat gap {gap} s");
    assert!(to > 30.0, "the mission ran {to} s during the test");
    assert!(mae <= 1.5 * base + 0.005, "MAE {mae} vs clean {base}");
    drop(s);
    daemon.terminate();
    let _ = std::fs::remove_dir_all(&dir);
}

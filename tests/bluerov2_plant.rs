//! The bundled simulator's BlueROV2 preset against ArduSub SITL: the MANUAL PRBS fixture's
//! MANUAL_CONTROL.z replayed into the simulator (real MAVLink frames), its LOCAL_POSITION_NED
//! depth compared with the log's.
//!
//! Sent frames carry no vehicle time and the log's wall clock wanders by up to 0.3 s against the
//! vehicle's, so each z switch is placed on the vehicle clock where the vertical motors show it
//! (SERVO_OUTPUT_RAW servo5, `pwm = 1500 - 0.4 (z - 500)`); the levels are checked against the
//! MANUAL_CONTROL frames.

mod common;

use depthpilot::analysis::tlog::{read_tlog, Pressure, Series};
use depthpilot::daemon::vehicle::DepthSource;
use depthpilot_link::{FrameEncoder, FrameParser, Parsed};
use depthpilot_sim::{HeaveState, SimConfig, SimVehicle, Simulator};
use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage, MANUAL_CONTROL_DATA};

/// The PRBS window of manual-prbs.tlog (vehicle time, s; its README).
const PRBS: (f64, f64) = (56.277, 176.277);

struct Replay {
    /// Vehicle time of the fixture.
    t: Vec<f64>,
    /// The simulator's LOCAL_POSITION_NED.z at those times.
    sim: Vec<f64>,
    /// The fixture's LOCAL_POSITION_NED.z.
    sitl: Vec<f64>,
    /// Times at which z switched, and the new z.
    switches: Vec<(f64, i16)>,
}

fn send(sim: &mut Simulator, enc: &mut FrameEncoder, message: &MavMessage) {
    let mut buf = Vec::new();
    enc.encode(message, &mut buf);
    sim.receive_bytes(&buf);
}

fn replay(seed: u64) -> Replay {
    let tlog = read_tlog(&common::fixture("manual-prbs.tlog")).expect("fixture");
    let lpn: Series = tlog.depth(DepthSource::LocalPositionNed, Pressure::default());
    let sent = tlog.manual_control_z();
    let servo: Vec<(f64, f64)> = tlog
        .records
        .iter()
        .filter_map(|r| match &r.message {
            MavMessage::SERVO_OUTPUT_RAW(m) => {
                Some((m.time_usec as f64 * 1e-6, f64::from(m.servo5_raw)))
            }
            _ => None,
        })
        .collect();
    assert!(lpn.len() > 2000 && sent.len() > 1000 && servo.len() > 2000);
    let z = Series {
        t: servo.iter().map(|s| s.0).collect(),
        v: servo.iter().map(|s| 500.0 - (s.1 - 1500.0) / 0.4).collect(),
    };
    for (t, v) in z.t.iter().zip(&z.v) {
        if (PRBS.0..PRBS.1).contains(t) {
            assert!(
                *v == 300.0 || *v == 650.0,
                "servo5 at {t} gives z {v}, not a level of the sent MANUAL_CONTROL"
            );
        }
    }
    assert!(sent.v.contains(&300.0) && sent.v.contains(&650.0));
    let slope = (lpn.interpolate(PRBS.0).unwrap() - lpn.interpolate(PRBS.0 - 0.5).unwrap()) / 0.5;
    let mut cfg = SimConfig::for_vehicle(seed, SimVehicle::BlueRov2);
    let mut sim0 = Simulator::new(cfg.clone());
    // Start where the log's PRBS starts, in the simulator's own (random) EKF frame.
    let ekf = sim0.ekf_offset();
    cfg.initial = HeaveState {
        z: lpn.interpolate(PRBS.0).unwrap() - ekf,
        v: slope,
    };
    sim0 = Simulator::new(cfg);
    let mut sim = sim0;
    let mut enc = FrameEncoder::new(255, 190);
    let heartbeat = depthpilot::analysis::gcs_client::heartbeat();
    send(&mut sim, &mut enc, &heartbeat);
    let arm = depthpilot::analysis::gcs_client::command(
        1,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        1.0,
        0.0,
    );
    send(&mut sim, &mut enc, &arm);
    assert!(sim.armed());
    // LOCAL_POSITION_NED at 20 Hz, as in the log.
    let rate = depthpilot::analysis::gcs_client::command(
        1,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        32.0,
        50_000.0,
    );
    send(&mut sim, &mut enc, &rate);
    let mut parser = FrameParser::new();
    let mut out = Replay {
        t: Vec::new(),
        sim: Vec::new(),
        sitl: Vec::new(),
        switches: Vec::new(),
    };
    // The log's z as it reached the vehicle: zero-order hold of the sent frames at 10 Hz.
    let mut t = PRBS.0;
    let mut last_z = None;
    let mut next_beat = t;
    let mut sim_lpn = f64::NAN;
    while t < PRBS.1 {
        let stick = z.hold(t).unwrap_or(500.0).round() as i16;
        if last_z.is_some_and(|l| l != stick) {
            out.switches.push((t, stick));
        }
        last_z = Some(stick);
        if t >= next_beat {
            send(&mut sim, &mut enc, &heartbeat);
            next_beat += 1.0;
        }
        let mc = MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            z: stick,
            target: 1,
            ..Default::default()
        });
        send(&mut sim, &mut enc, &mc);
        sim.advance(0.05);
        parser.push(&sim.drain_output());
        while let Some(parsed) = parser.next_parsed() {
            if let Parsed::Frame(f) = parsed {
                if let MavMessage::LOCAL_POSITION_NED(m) = f.message {
                    sim_lpn = f64::from(m.z);
                }
            }
        }
        t += 0.05;
        out.t.push(t);
        out.sim.push(sim_lpn);
        out.sitl.push(lpn.interpolate(t).unwrap());
    }
    out
}

/// Mean speed over the last second of each hold of at least 2 s, split by direction (sim, SITL).
fn speed_levels(r: &Replay) -> [(f64, f64); 2] {
    let mut acc = [(0.0, 0.0, 0usize); 2];
    let at = |t: f64, v: &[f64]| {
        let i = ((t - r.t[0]) / 0.05).round() as usize;
        v[i.min(v.len() - 1)]
    };
    for w in r.switches.windows(2) {
        let (a, b) = (w[0].0, w[1].0);
        if b - a < 2.0 {
            continue;
        }
        let sitl = at(b - 0.1, &r.sitl) - at(b - 1.1, &r.sitl);
        let sim = at(b - 0.1, &r.sim) - at(b - 1.1, &r.sim);
        let k = usize::from(sitl < 0.0);
        acc[k].0 += sim;
        acc[k].1 += sitl;
        acc[k].2 += 1;
    }
    acc.map(|(s, l, n)| (s / n as f64, l / n as f64))
}

#[test]
fn bluerov2_preset_reproduces_the_sitl_prbs_log() {
    let r = replay(3);
    // Speed levels (m/s, LOCAL_POSITION_NED frame): down at z = 300, up at z = 650.
    let [down, up] = speed_levels(&r);
    eprintln!(
        "speed down sim {:.3} SITL {:.3}, up sim {:.3} SITL {:.3}",
        down.0, down.1, up.0, up.1
    );
    for (sim, sitl) in [down, up] {
        assert!(
            (sim - sitl).abs() <= 0.1 * sitl.abs(),
            "speed {sim:.3} vs SITL {sitl:.3}"
        );
    }
    // Depth change over each hold, from the continuous replay: the lag and the speed together.
    let mut sq = 0.0;
    let mut n = 0;
    let mut worst: f64 = 0.0;
    let idx = |t: f64| (((t - r.t[0]) / 0.05).round() as usize).min(r.t.len() - 1);
    for w in r.switches.windows(2) {
        let (a, b) = (idx(w[0].0), idx(w[1].0));
        let e = (r.sim[b] - r.sim[a]) - (r.sitl[b] - r.sitl[a]);
        sq += e * e;
        n += 1;
        worst = worst.max(e.abs());
    }
    let rms = (sq / n as f64).sqrt();
    eprintln!("{n} holds: depth change error RMS {rms:.4} m, worst {worst:.4} m");
    // The reversal: the depth still moves the old way for a while after each switch (the
    // thruster lag). Over the first 0.5 s, on average:
    let (mut sim_back, mut sitl_back) = (0.0, 0.0);
    for &(s, z) in &r.switches {
        let (a, b) = (idx(s), idx(s + 0.5));
        // Up thrust (z > 500) after a descent: the old way is down (+).
        let sign = if z > 500 { 1.0 } else { -1.0 };
        sim_back += sign * (r.sim[b] - r.sim[a]);
        sitl_back += sign * (r.sitl[b] - r.sitl[a]);
    }
    let m = r.switches.len() as f64;
    eprintln!(
        "first 0.5 s after a switch: sim {:.4} m, SITL {:.4} m",
        sim_back / m,
        sitl_back / m
    );
    assert!(n >= 50);
    // Measured: 15 mm RMS, worst 30 mm.
    assert!(rms <= 0.025, "RMS {rms}");
    // Measured: sim 60 mm, SITL 34 mm. The preset stops later than SITL; lighter presets
    // that match this worsen the depth change over the holds.
    assert!(
        (sim_back - sitl_back).abs() / m <= 0.035,
        "reversal {:.4} vs {:.4}",
        sim_back / m,
        sitl_back / m
    );
}

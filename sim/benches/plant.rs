//! Lockstep simulator speed, in simulated seconds per wall second.
//!
//! Prints `sim_speed_plant_x=<median>` (the heave plant alone, RK4 at 200 Hz; target >= 20,000x)
//! and `sim_speed_full_x=<median>` (the whole Simulator with its telemetry encoded), then runs
//! the criterion benches. Under `cargo test` (no `--bench` flag) everything runs once, briefly.

use std::hint::black_box;
use std::time::Instant;

use criterion::Criterion;
use depthpilot_sim::plant::{HeaveParams, HeaveState};

const PLANT_DT_S: f64 = 0.005;

/// Runs the plant for `sim_seconds` under a slowly varying force; returns sim s per wall s.
fn plant_run(sim_seconds: f64) -> f64 {
    let params = HeaveParams::default();
    let mut state = HeaveState::default();
    let steps = (sim_seconds / PLANT_DT_S).round() as u64;
    let start = Instant::now();
    for i in 0..steps {
        // A force that changes sign every 10 s keeps speeds realistic and defeats folding.
        let force = if (i / 2000) % 2 == 0 { 30.0 } else { -30.0 };
        state = params.rk4_step(state, black_box(force), PLANT_DT_S);
    }
    black_box(state);
    sim_seconds / start.elapsed().as_secs_f64()
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

fn main() {
    let benching = std::env::args().any(|a| a == "--bench");
    let (runs, plant_s, full_s) = if benching {
        (11, 2_000.0, 120.0)
    } else {
        (1, 10.0, 2.0)
    };
    let plant = median((0..runs).map(|_| plant_run(plant_s)).collect());
    println!("sim_speed_plant_x={plant:.0}");
    let full = median((0..runs).map(|_| full::run(full_s)).collect());
    println!("sim_speed_full_x={full:.0}");

    let mut c = Criterion::default().configure_from_args();
    c.bench_function("plant_rk4_1s_sim", |b| b.iter(|| plant_run(1.0)));
    c.bench_function("simulator_full_1s_sim", |b| b.iter(|| full::run(1.0)));
    c.final_summary();
}

/// The whole Simulator the way the daemon drives it in lockstep: armed, MANUAL_CONTROL at 10 Hz,
/// GLOBAL_POSITION_INT at 50 Hz, advanced in 5 ms steps, output drained (and decoded by
/// nobody) every step.
mod full {
    use std::hint::black_box;
    use std::time::Instant;

    use depthpilot_link::FrameEncoder;
    use depthpilot_sim::{SimConfig, Simulator};
    use mavlink::dialects::ardupilotmega::{self as apm, MavMessage};

    const STEP_S: f64 = 0.005;

    fn command(command: apm::MavCmd, param1: f32, param2: f32) -> MavMessage {
        MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
            target_system: 1,
            target_component: 1,
            command,
            param1,
            param2,
            ..Default::default()
        })
    }

    pub fn run(sim_seconds: f64) -> f64 {
        let mut gcs = FrameEncoder::new(255, 190);
        let mut setup = Vec::new();
        gcs.encode(
            &command(apm::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 33.0, 20_000.0),
            &mut setup,
        );
        gcs.encode(
            &command(apm::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0),
            &mut setup,
        );
        let mut stick = Vec::new();
        gcs.encode(
            &MavMessage::MANUAL_CONTROL(apm::MANUAL_CONTROL_DATA {
                target: 1,
                z: 400,
                ..Default::default()
            }),
            &mut stick,
        );
        let mut sim = Simulator::new(SimConfig::new(1));
        let mut out = Vec::with_capacity(4096);
        let steps = (sim_seconds / STEP_S).round() as u64;
        let start = Instant::now();
        sim.receive_bytes(&setup);
        for i in 0..steps {
            if i % 20 == 0 {
                sim.receive_bytes(&stick);
            }
            sim.advance(STEP_S);
            out.clear();
            sim.drain_output_into(&mut out);
            black_box(&out);
        }
        black_box(sim.truth());
        sim_seconds / start.elapsed().as_secs_f64()
    }
}

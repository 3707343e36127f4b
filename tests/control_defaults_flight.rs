//! The default controller (MPC_MODEL 1, P = 200, M = 20, depth envelope on) flown in a closed loop
//! against a deterministic lagged, delayed, noisy heave plant: every commanded thrust must equal
//! the recorded flight of the unoptimised control step (`tests/fixtures/control/`) within 1e-9 N.
//! The flight crosses what the step's shortcuts must not change: slew-limited 3 m steps (many
//! active rows, warm starts), a buoyancy step, a hold just below the surface (the envelope's
//! 0 m rows active) and one near DP_MAX_DEPTH (its deep rows active).
//!
//! `DEPTHPILOT_WRITE_FIXTURE=1` rewrites the fixture from the code as it is.

#[path = "../benches/support/flight.rs"]
mod flight;

use depthpilot::control::controller::DepthController;
use depthpilot::params::ParamStore;
use flight::{target, Plant, FLIGHT_S};

const FIXTURE: &str = "tests/fixtures/control/default_flight_u.txt";

/// The thrusts the default controller commands over the flight, one per control period.
fn fly() -> Vec<f64> {
    let params = ParamStore::new().snapshot();
    let tc = params.mpc_tc;
    let mut controller = DepthController::new(&params, params.mpc_u_max).unwrap();
    let mut plant = Plant::new(&params);
    let steps = (FLIGHT_S / tc).round() as usize;
    let mut out = Vec::with_capacity(steps);
    for k in 0..steps {
        let t = k as f64 * tc;
        controller.observe(t, plant.reading()).unwrap();
        let u = controller.step(t, &target).unwrap().u;
        out.push(u);
        plant.act(t, u);
    }
    out
}

#[test]
fn the_default_control_step_commands_what_the_unoptimised_step_did() {
    let flown = fly();
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(FIXTURE);
    if std::env::var_os("DEPTHPILOT_WRITE_FIXTURE").is_some() {
        let text: String = flown.iter().map(|u| format!("{u:e}\n")).collect();
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, text).unwrap();
    }
    let recorded: Vec<f64> = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .map(|l| l.parse().unwrap())
        .collect();
    assert_eq!(recorded.len(), flown.len());
    let mut worst = (0.0f64, 0usize);
    for (k, (r, u)) in recorded.iter().zip(&flown).enumerate() {
        if (r - u).abs() > worst.0 {
            worst = ((r - u).abs(), k);
        }
    }
    assert!(
        worst.0 <= 1e-9,
        "step {} ({:.2} s): {} N vs recorded {} N",
        worst.1,
        worst.1 as f64 * 0.02,
        flown[worst.1],
        recorded[worst.1]
    );
    // The flight exercised the limits: full thrust both ways.
    let (lo, hi) = flown
        .iter()
        .fold((0.0f64, 0.0f64), |(lo, hi), u| (lo.min(*u), hi.max(*u)));
    assert!(hi > 0.9 * 32.0 && lo < -0.9 * 32.0, "thrust {lo}..{hi}");
}

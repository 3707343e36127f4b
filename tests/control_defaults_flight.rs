//! The default controller (MPC_MODEL 1, P = 200, M = 20, depth envelope on) flown in a closed loop
//! against a deterministic lagged, delayed, noisy heave plant: every commanded thrust must equal
//! the recorded flight of the unoptimised control step (`tests/fixtures/control/`) within 1e-9 N.
//! The flight crosses what the step's shortcuts must not change: slew-limited 3 m steps (many
//! active rows, warm starts), a buoyancy step, a hold just below the surface (the envelope's
//! 0 m rows active) and one near DP_MAX_DEPTH (its deep rows active).
//!
//! `DEPTHPILOT_WRITE_FIXTURE=1` rewrites the fixture from the code as it is.

use depthpilot::control::augmented::AugmentedModel;
use depthpilot::control::controller::DepthController;
use depthpilot::control::model::HeaveModel;
use depthpilot::params::ParamStore;

const FIXTURE: &str = "tests/fixtures/control/default_flight_u.txt";
/// Simulated flight [s].
const FLIGHT_S: f64 = 240.0;

fn target(t: f64) -> f64 {
    match t {
        t if t < 40.0 => 1.0,
        t if t < 90.0 => 4.0,
        t if t < 130.0 => 1.0,
        t if t < 170.0 => 0.03,
        t if t < 210.0 => 9.97,
        _ => 7.0,
    }
}

/// The thrusts the default controller commands over the flight, one per control period.
fn fly() -> Vec<f64> {
    let params = ParamStore::new().snapshot();
    let tc = params.mpc_tc;
    let mut controller = DepthController::new(&params, params.mpc_u_max).unwrap();
    // The plant: the controller's own model class, 20 % heavier and slower, with its lag and
    // dead time (in control periods).
    let heave = HeaveModel {
        m_z: params.mdl_mz * 1.2,
        f: params.mdl_f * 0.8,
        f_q: 0.0,
    };
    let plant = AugmentedModel::new(&heave, params.mdl_lag * 1.3, 0.0, tc).unwrap();
    let delay = (params.mdl_delay / tc).round() as usize;
    let (a, b, bw) = plant.matrices();
    let mut x = nalgebra::DVector::from_vec(vec![1.0, 0.0, 0.0]);
    let mut queue = std::collections::VecDeque::from(vec![0.0; delay]);
    let mut noise: u64 = 0x9E37_79B9_7F4A_7C15;
    let steps = (FLIGHT_S / tc).round() as usize;
    let mut out = Vec::with_capacity(steps);
    for k in 0..steps {
        let t = k as f64 * tc;
        noise ^= noise << 13;
        noise ^= noise >> 7;
        noise ^= noise << 17;
        let reading = x[0] + 0.002 * ((noise >> 11) as f64 / (1u64 << 53) as f64 - 0.5);
        controller.observe(t, reading).unwrap();
        let u = controller.step(t, &target).unwrap().u;
        out.push(u);
        queue.push_back(u);
        let acting = queue.pop_front().unwrap();
        let buoyancy = if t < 60.0 { 2.0 } else { -8.0 };
        x = a * &x + b * acting + bw * buoyancy;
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

//! The default controller's test flight, shared by `benches/control_step.rs` (where the step's time
//! goes) and `tests/control_defaults_flight.rs` (that its output never changes): a target profile
//! crossing slew-limited 3 m steps, holds just below the surface and near DP_MAX_DEPTH, and a
//! deterministic plant of the controller's own model class, 20 % heavier and slower, with 30 % more
//! lag, its dead time, 2 mm of uniform noise and a buoyancy change at 60 s.

use depthpilot::control::augmented::AugmentedModel;
use depthpilot::control::model::HeaveModel;
use depthpilot::params::Params;
use nalgebra::{DMatrix, DVector};
use std::collections::VecDeque;

/// Simulated flight [s].
pub const FLIGHT_S: f64 = 240.0;

/// The depth target over the flight [m].
pub fn target(t: f64) -> f64 {
    match t {
        t if t < 40.0 => 1.0,
        t if t < 90.0 => 4.0,
        t if t < 130.0 => 1.0,
        t if t < 170.0 => 0.03,
        t if t < 210.0 => 9.97,
        _ => 7.0,
    }
}

/// The plant, stepped once per control period.
pub struct Plant {
    a: DMatrix<f64>,
    b: DVector<f64>,
    bw: DVector<f64>,
    x: DVector<f64>,
    queue: VecDeque<f64>,
    noise: u64,
}

impl Plant {
    /// At 1 m, at rest, with `params`' dead time in control periods.
    pub fn new(params: &Params) -> Plant {
        let tc = params.mpc_tc;
        let heave = HeaveModel {
            m_z: params.mdl_mz * 1.2,
            f: params.mdl_f * 0.8,
            f_q: 0.0,
        };
        let plant = AugmentedModel::new(&heave, params.mdl_lag * 1.3, 0.0, tc).unwrap();
        let (a, b, bw) = plant.matrices();
        let delay = (params.mdl_delay / tc).round() as usize;
        Plant {
            a: a.clone(),
            b: b.clone(),
            bw: bw.clone(),
            x: DVector::from_vec(vec![1.0, 0.0, 0.0]),
            queue: VecDeque::from(vec![0.0; delay]),
            noise: 0x9E37_79B9_7F4A_7C15,
        }
    }

    /// The depth reading now: the true depth plus xorshift noise, +-1 mm.
    pub fn reading(&mut self) -> f64 {
        self.noise ^= self.noise << 13;
        self.noise ^= self.noise >> 7;
        self.noise ^= self.noise << 17;
        self.x[0] + 0.002 * ((self.noise >> 11) as f64 / (1u64 << 53) as f64 - 0.5)
    }

    /// Commands `u` at time `t` and steps one period (the dead time's oldest command acts).
    pub fn act(&mut self, t: f64, u: f64) {
        self.queue.push_back(u);
        let acting = self.queue.pop_front().unwrap();
        let buoyancy = if t < 60.0 { 2.0 } else { -8.0 };
        self.x = &self.a * &self.x + &self.b * acting + &self.bw * buoyancy;
    }
}

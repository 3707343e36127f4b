//! The water around the vehicle: trim (buoyancy offset), a buoyancy step, and a slow random
//! disturbance force.
//!
//! The disturbance is an Ornstein-Uhlenbeck process (stationary sigma `SIM_DIST_SIGMA`,
//! correlation time `SIM_DIST_TAU`), updated with its exact discretisation
//! `d' = a d + sigma sqrt(1 - a^2) n`, `a = exp(-dt / tau)`, `n ~ N(0, 1)` from a seeded ChaCha
//! stream of its own, so the same seed always gives the same disturbance whatever else happens.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Seeded slow random force [N, + down].
#[derive(Debug, Clone)]
pub struct Disturbance {
    rng: ChaCha8Rng,
    force: f64,
}

impl Disturbance {
    /// Starts at a draw from the stationary distribution, so there is no start-up transient.
    pub fn new(seed: u64, sigma: f64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(1);
        let n: f64 = StandardNormal.sample(&mut rng);
        Self {
            rng,
            force: sigma * n,
        }
    }

    /// Current force [N, + down].
    #[inline]
    pub fn force(&self) -> f64 {
        self.force
    }

    /// Advances the process by `dt` seconds.
    pub fn step(&mut self, dt: f64, sigma: f64, tau: f64) {
        let n: f64 = StandardNormal.sample(&mut self.rng);
        if sigma <= 0.0 {
            self.force = 0.0;
            return;
        }
        let a = (-dt / tau.max(1e-6)).exp();
        self.force = a * self.force + sigma * (1.0 - a * a).sqrt() * n;
    }
}

/// Standard gravity [m/s^2], as ArduPilot's `GRAVITY_MSS`.
pub const GRAVITY: f64 = 9.80665;

/// Absolute pressure [Pa] at `depth` [m] below a surface at `surface_pa` in water of density `rho`.
#[inline]
pub fn pressure_at_depth(depth: f64, rho: f64, surface_pa: f64) -> f64 {
    surface_pa + rho * GRAVITY * depth
}

/// Depth [m] from absolute pressure, the inverse of [`pressure_at_depth`] (what ArduSub computes).
#[inline]
pub fn depth_from_pressure(pa: f64, rho: f64, surface_pa: f64) -> f64 {
    (pa - surface_pa) / (rho * GRAVITY)
}

//! The pure control core: everything here takes time and measurements as arguments.

pub mod augmented;
pub mod controller;
pub mod estimator;
pub mod model;
pub mod mpc;
pub mod qp;
pub mod reference;
pub mod stability;
pub mod thrust;
pub mod weight;

/// What the control core's unit tests share.
#[cfg(test)]
pub(crate) mod test_support {
    use rand::Rng;
    use rand_chacha::ChaCha8Rng;

    /// Standard normal sample (Box-Muller), so the tests need no extra crate.
    pub fn gauss(rng: &mut ChaCha8Rng) -> f64 {
        let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
        let u2: f64 = rng.gen();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

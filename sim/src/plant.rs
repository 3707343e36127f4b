//! The paper's nonlinear heave plant, `m_z z'' + (f - f_q |z'|) z' = F`, integrated with RK4.
//!
//! Depth `z` is positive down, force `F` is positive down. The plant is pure: the caller passes the
//! force and the step; there is no clock here.

/// Heave-plant coefficients (paper eq. 16; defaults are the identified UVIC-I numbers).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeaveParams {
    /// Mass including added mass in heave [kg].
    pub m_z: f64,
    /// Linear damping [N s/m].
    pub f: f64,
    /// Quadratic damping correction [N s^2/m^2]; damping is `f - f_q |v|`.
    pub f_q: f64,
}

impl Default for HeaveParams {
    fn default() -> Self {
        Self {
            m_z: 135.0727,
            f: 214.9528,
            f_q: 41.8985,
        }
    }
}

/// Depth and heave speed of the plant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HeaveState {
    /// Depth [m], positive down.
    pub z: f64,
    /// Heave speed [m/s], positive down.
    pub v: f64,
}

impl HeaveParams {
    /// Heave acceleration for speed `v` under net force `force`.
    pub fn accel(&self, v: f64, force: f64) -> f64 {
        (force - (self.f - self.f_q * v.abs()) * v) / self.m_z
    }

    /// One classical RK4 step of length `dt` with the force held constant over the step.
    pub fn rk4_step(&self, s: HeaveState, force: f64, dt: f64) -> HeaveState {
        let k1v = self.accel(s.v, force);
        let k1z = s.v;
        let v2 = s.v + 0.5 * dt * k1v;
        let k2v = self.accel(v2, force);
        let k2z = v2;
        let v3 = s.v + 0.5 * dt * k2v;
        let k3v = self.accel(v3, force);
        let k3z = v3;
        let v4 = s.v + dt * k3v;
        let k4v = self.accel(v4, force);
        let k4z = v4;
        HeaveState {
            z: s.z + dt / 6.0 * (k1z + 2.0 * k2z + 2.0 * k3z + k4z),
            v: s.v + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v),
        }
    }

    /// Advances `duration` seconds in RK4 sub-steps no longer than `max_dt`.
    pub fn advance(&self, mut s: HeaveState, force: f64, duration: f64, max_dt: f64) -> HeaveState {
        if duration <= 0.0 {
            return s;
        }
        let n = (duration / max_dt).ceil().max(1.0) as usize;
        let dt = duration / n as f64;
        for _ in 0..n {
            s = self.rk4_step(s, force, dt);
        }
        s
    }
}

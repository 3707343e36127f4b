//! One control step as the daemon reports it to the run log and the experiments.

use std::io::{self, Write};

/// Header of the per-step CSV; [`StepRecord`] writes its fields in this order.
pub const STEP_CSV_HEADER: &str = "t,depth,speed,z_d,z_ref,u,alpha,n,solve_us,mode";

/// One control step, as logged.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRecord {
    /// Vehicle time [s].
    pub t: f64,
    /// Estimated depth [m].
    pub depth: f64,
    /// Estimated heave speed [m/s, + down].
    pub speed: f64,
    /// Desired depth before look-ahead [m].
    pub z_d: f64,
    /// Reference handed to the MPC (first element) [m].
    pub z_ref: f64,
    /// Commanded net vertical force [N, + down].
    pub u: f64,
    /// Weight alpha used this step.
    pub alpha: f64,
    /// Look-ahead steps in use.
    pub n: usize,
    /// Solve time [us].
    pub solve_us: f64,
    /// Mode name.
    pub mode: &'static str,
}

impl StepRecord {
    /// One CSV row in [`STEP_CSV_HEADER`]'s order.
    pub fn write_csv(&self, out: &mut impl Write) -> io::Result<()> {
        writeln!(
            out,
            "{:.4},{:.5},{:.5},{:.5},{:.5},{:.4},{:.5},{},{:.2},{}",
            self.t,
            self.depth,
            self.speed,
            self.z_d,
            self.z_ref,
            self.u,
            self.alpha,
            self.n,
            self.solve_us,
            self.mode
        )
    }
}

//! depthpilot-sim: an ArduSub-compatible vehicle around the paper's heave plant.
//!
//! Module map:
//! - [`plant`]: the nonlinear heave plant and its RK4 integrator (pure).

pub mod plant;
pub mod link;
pub mod serve;

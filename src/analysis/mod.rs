//! Measuring and flying without a vehicle: the heave-model fit, the paper's metrics, tlog reading,
//! figures, the lockstep rig (daemon core + simulator in simulated time), flight scenarios, and the
//! messages a ground station sends.

pub mod figures;
pub mod gcs_client;
pub mod heave_fit;
pub mod lockstep;
pub mod metrics;
pub mod plot;
pub mod scenario;
pub mod tlog;

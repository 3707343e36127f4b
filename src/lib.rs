//! depthpilot: a MAVLink depth autopilot running the improved MPC of Yao et al. (Sensors 2018).
//!
//! The folder tree is the architecture, from the pure core outwards:
//! - [`control`]: the pure control core: heave model, augmented model, MPC, QP, weight schedule,
//!   reference (look-ahead, preview), estimator, stability, the thrust map, and the one control
//!   step assembled from them ([`control::controller`]). No clocks, no I/O.
//! - [`params`]: the one parameter table, its MAVLink encoding, config file and persistence.
//! - [`mission`]: mission items, validation, the depth profile z_d(t), the mission protocol,
//!   QGC `.plan` / WPL 110 files.
//! - [`autopilot`]: modes, latched failsafes, the force watch, the target depth (pure state).
//! - [`daemon`]: the sans-IO daemon core: GCS services ([`daemon::gcs`]: what a ground station
//!   sees), the vehicle side ([`daemon::vehicle`]: the vehicle as seen from its telemetry, and the
//!   pilot messages sent to it).
//! - [`shell`]: the process: command line, the async shell (links, clocks), persistence, logs.
//! - [`analysis`]: identification fit, metrics, tlog reading, figures, the lockstep rig and the
//!   flight scenarios the tools fly.
//! - [`durable`]: atomic file replacement, for the state and config files.
//! - [`tools`]: the subcommands: experiment, calibrate, identify, tune, analyze, stability.

pub mod analysis;
pub mod autopilot;
pub mod control;
pub mod daemon;
pub mod durable;
pub mod mission;
pub mod params;
pub mod shell;
pub mod tools;

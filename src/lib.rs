//! depthpilot: a MAVLink depth autopilot running the improved MPC of Yao et al. (Sensors 2018).
//!
//! Module map:
//! - [`control`]: the pure control core (model, MPC, QP, weight schedule, reference, estimator,
//!   stability). No clocks, no I/O.
//! - [`controller`]: one control step assembled from the core (estimator, reference, weight, MPC).
//! - [`daemon`]: the sans-IO daemon core: GCS services, modes, failsafes, the vehicle side.
//! - [`lockstep`]: the daemon core and the simulator in one thread, in simulated time.
//! - [`run`]: the async shell of `depthpilot run` (links, clocks, logs).
//! - [`persist`]: atomic persistence of parameters and mission.
//! - [`plot`]: SVG figures (the stability map of `depthpilot stability`).
//! - [`figures`]: SVG time-series figures (depth vs reference, error, thrust), like the paper's
//!   Figures 8-11.
//! - [`scenario`]: one flight case through the real control path (lockstep daemon + simulator),
//!   and the simulator's PID depth hold as baseline; used by `experiment`, `tune`, `calibrate`.
//! - [`metrics`]: the paper's metrics: settling time, MAE, error std, max error, overshoot.
//! - [`mission`]: mission items, validation, the depth profile z_d(t), QGC `.plan` / WPL 110 files.
//! - [`params`]: the one parameter table, its MAVLink encoding, config file and persistence.
//! - [`cli`]: the `depthpilot run` command line: arguments, config, start-up, signals.
//! - [`autopilot`]: modes and latched failsafes (pure state).
//! - [`ground_station`]: the messages a ground station sends (shared by tools and tests).
//! - [`gcs`]: what a ground station sees of depthpilot: identity, modes, ACKs, status text.
//! - [`log`]: tlog and per-step CSV, written by a thread off the control path.
//! - [`thrust`]: net vertical force <-> MANUAL_CONTROL.z (pilot gain, deadband).
//! - [`tools`]: experiment, calibrate, identify, tune and analyze subcommands.
//! - [`tlog`]: reading `.tlog` files and extracting depth, command and DP_* series.
//! - [`identify`]: least-squares fit of the heave model (paper eq. 16).
//! - [`vehicle`]: the vehicle as seen from its telemetry, and the pilot messages sent to it.

pub mod autopilot;
pub mod cli;
pub mod control;
pub mod controller;
pub mod daemon;
pub mod figures;
pub mod gcs;
pub mod ground_station;
pub mod identify;
pub mod lockstep;
pub mod log;
pub mod metrics;
pub mod mission;
pub mod params;
pub mod persist;
pub mod plot;
pub mod run;
pub mod scenario;
pub mod thrust;
pub mod tlog;
pub mod tools;
pub mod vehicle;

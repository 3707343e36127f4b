//! depthpilot-sim: an ArduSub-compatible vehicle around the paper's heave plant.
//!
//! Module map:
//! - [`plant`]: the nonlinear heave plant and its RK4 integrator (pure).
//! - [`thrusters`]: four vertical thrusters: ArduSub MANUAL mapping, deadband, lag, failure
//!   (and the default sizing rationale).
//! - [`environment`]: buoyancy, seeded Ornstein-Uhlenbeck disturbance, pressure <-> depth.
//! - [`sensors`]: the depth sensor (100 Hz, delay, noise, quantisation, sensor faults).
//! - [`althold`]: the ArduSub-shaped PID depth hold (ALT_HOLD), the baseline for the MPC.
//! - [`params`]: the one parameter table ([`param_table`]).
//! - [`faults`]: faults injectable at run time ([`Fault`]).
//! - [`vehicle`]: [`Simulator`], the lockstep vehicle: bytes in, time advanced, bytes out.
//! - `serve`: the binary's side (sockets, real-time / speed-up clocking).

pub mod althold;
pub mod environment;
pub mod faults;
pub mod params;
pub mod plant;
pub mod sensors;
pub mod thrusters;
pub mod vehicle;

pub mod serve;

pub use faults::{Fault, FaultError};
pub use params::{param_table, ParamError, ParamId, ParamKind, ParamSpec, Params};
pub use plant::{HeaveParams, HeaveState};
pub use vehicle::{modes, SimConfig, SimVehicle, Simulator};

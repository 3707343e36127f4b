//! The autopilot's pure state: modes, latched failsafes and the watches behind them. No sockets, no clocks.

pub mod failsafe;
pub mod force;
pub mod mode;
pub mod target;

pub use failsafe::{Latch, LatchEvent};
pub use force::{force_anomaly, ForceMonitor};
pub use mode::Mode;
pub use target::TargetRamp;

//! The autopilot's pure state: modes, latched failsafes, the depth loop and the watches behind
//! them. No sockets, no clocks.

pub mod depth_loop;
pub mod failsafe;
pub mod force;
pub mod mode;
pub mod modes;
pub mod target;

pub use depth_loop::DepthLoop;
pub use failsafe::{Failsafes, Latch, LatchEvent};
pub use force::{force_anomaly, ForceMonitor};
pub use mode::Mode;
pub use target::TargetRamp;

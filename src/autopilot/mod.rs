//! The autopilot's pure state: modes and latched failsafes. No sockets, no clocks.

pub mod failsafe;
pub mod mode;
pub mod target;

pub use failsafe::{Latch, LatchEvent};
pub use mode::Mode;
pub use target::TargetRamp;

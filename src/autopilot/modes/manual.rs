//! MANUAL: the pilot's joystick drives the vehicle directly; the MPC stays out of it.
//!
//! - Entry: always allowed (it is where every failsafe that cannot hold depth goes).
//! - Target: none; the throttle stick is passed through.
//! - Exit: into a depth mode the MPC takes over bumplessly from the thrust last sent.

use super::{Demand, Exit};
use crate::autopilot::Mode;

/// MANUAL has no state of its own.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Manual;

impl Manual {
    pub fn init() -> Self {
        Manual
    }

    pub fn run(&self) -> Demand<'static> {
        Demand::Pilot
    }

    pub fn exit(self, next: Mode) -> Exit {
        if next.is_depth_mode() {
            Exit::HandOver
        } else {
            Exit::Nothing
        }
    }
}

//! Faults the simulator can be told to produce, by parameter (`SIM_DROP_*`, `SIM_FRZ_*`,
//! `SIM_SPIKE_*`, `SIM_NAN_T`, `SIM_LINK_*`, `SIM_THR_FAIL*`, `SIM_BUOY_STEP*`, see
//! [`crate::params`]) or at run time with [`crate::Simulator::inject`].

use thiserror::Error;

/// A fault injected at the current simulation time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// No frame leaves the vehicle for `duration_s` from now (telemetry, acks, param echoes).
    TelemetryDropout {
        /// Length of the window [s].
        duration_s: f64,
    },
    /// The depth sensor repeats its last reading for `duration_s` from now.
    FreezeDepth {
        /// Length of the window [s].
        duration_s: f64,
    },
    /// The next depth sample is off by `metres` (+ deeper).
    DepthSpike {
        /// Spike size [m].
        metres: f64,
    },
    /// The next depth sample is NaN.
    NanDepth,
    /// The link is closed for `duration_s` from now: nothing in or out, partial frames are lost,
    /// [`crate::Simulator::link_up`] is false (the binary closes its socket), then it reopens.
    /// The vehicle keeps flying (and its failsafes run) meanwhile.
    LinkClosed {
        /// Length of the window [s].
        duration_s: f64,
    },
    /// Thruster `1..=4` stops from now; 0 repairs all.
    FailThruster(u8),
    /// Adds `newtons` (+ down) to the buoyancy offset from now (cumulative).
    BuoyancyStep {
        /// Step size [N, + down].
        newtons: f64,
    },
}

/// Why a fault was refused (nothing changed).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FaultError {
    /// NaN, infinite or negative duration/size.
    #[error("fault value is not finite or is negative")]
    BadValue,
    /// Thruster index outside 0..=4.
    #[error("thruster index {0} outside 0..=4")]
    BadThruster(u8),
}

/// Half-open window `[start, start + len)` test; a window of length <= 0 is off.
#[inline]
pub fn in_window(t: f64, start: f64, len: f64) -> bool {
    len > 0.0 && t >= start && t < start + len
}

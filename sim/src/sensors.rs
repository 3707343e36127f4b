//! The external depth sensor (a Bar30 on a BlueROV2): sampled at 100 Hz, with a measurement
//! delay, white noise, quantisation and the sensor faults (frozen, spikes, one NaN).
//!
//! All telemetry sources (GLOBAL_POSITION_INT, VFR_HUD, LOCAL_POSITION_NED, SCALED_PRESSURE2) report
//! the latest sample, so asking for 100 Hz by SET_MESSAGE_INTERVAL gives fresh data every message.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Sensor sample rate [Hz].
pub const SENSOR_HZ: u32 = 100;
/// Longest supported delay in samples (1 s at 100 Hz) plus the current one.
const HISTORY: usize = 101;

/// Sensor configuration for one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorParams {
    /// White noise sigma [m].
    pub noise: f64,
    /// Quantisation step [m], 0 = none.
    pub quant: f64,
    /// Delay [s], 0..=1.
    pub delay: f64,
    /// Probability that this sample is a spike.
    pub spike_prob: f64,
    /// Spike magnitude [m].
    pub spike_m: f64,
}

/// What the fault schedule asks of this sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SampleFaults {
    /// Repeat the previous reading.
    pub frozen: bool,
    /// Report NaN.
    pub nan: bool,
    /// Forced spike added to this sample [m] (0 = none).
    pub offset: f64,
}

/// One reading of the depth sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthReading {
    /// Measured depth [m, + down]; may be NaN under the NaN fault.
    pub depth: f64,
    /// Heave speed estimate [m/s, + down] (the EKF's, delayed like the depth).
    pub speed: f64,
}

/// Delay line plus noise generator.
#[derive(Debug, Clone)]
pub struct DepthSensor {
    rng: ChaCha8Rng,
    depth_hist: [f64; HISTORY],
    speed_hist: [f64; HISTORY],
    head: usize,
    latest: DepthReading,
}

impl DepthSensor {
    /// A sensor whose history is filled with the initial state.
    pub fn new(seed: u64, depth: f64, speed: f64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(2);
        Self {
            rng,
            depth_hist: [depth; HISTORY],
            speed_hist: [speed; HISTORY],
            head: 0,
            latest: DepthReading { depth, speed },
        }
    }

    /// Latest reading.
    #[inline]
    pub fn latest(&self) -> DepthReading {
        self.latest
    }

    /// Takes one sample of the true state (called at [`SENSOR_HZ`]).
    pub fn sample(
        &mut self,
        true_depth: f64,
        true_speed: f64,
        p: &SensorParams,
        faults: SampleFaults,
    ) -> DepthReading {
        self.head = (self.head + 1) % HISTORY;
        self.depth_hist[self.head] = true_depth;
        self.speed_hist[self.head] = true_speed;
        // Draw every random number every sample, so turning a fault on does not shift the noise.
        let n: f64 = StandardNormal.sample(&mut self.rng);
        let u: f64 = self.rng.gen();
        let sign_draw: bool = self.rng.gen();
        let lag = ((p.delay * f64::from(SENSOR_HZ)).round().max(0.0) as usize).min(HISTORY - 1);
        let idx = (self.head + HISTORY - lag) % HISTORY;
        if faults.frozen && self.latest.depth.is_finite() {
            return self.latest;
        }
        let mut depth = self.depth_hist[idx] + p.noise * n;
        if u < p.spike_prob {
            depth += if sign_draw { p.spike_m } else { -p.spike_m };
        }
        depth += faults.offset;
        if p.quant > 0.0 {
            depth = (depth / p.quant).round() * p.quant;
        }
        if faults.nan {
            depth = f64::NAN;
        }
        self.latest = DepthReading {
            depth,
            speed: self.speed_hist[idx],
        };
        self.latest
    }
}

//! Timing helpers shared by the benches that time single calls.

use std::hint::black_box;
use std::time::Instant;

/// The median of `v` (sorted in place).
pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// The median cost of timing an empty call [s], subtracted from each timed call.
pub fn timer_overhead() -> f64 {
    let mut samples: Vec<f64> = (0..10_000)
        .map(|_| {
            let t = Instant::now();
            black_box(());
            t.elapsed().as_secs_f64()
        })
        .collect();
    median(&mut samples)
}

//! The paper's tracking metrics, pure: settling time to 5 %, mean absolute error, standard
//! deviation of the error, maximum error and overshoot. Used by `experiment`, `analyze`, `tune`
//! and `calibrate`, so every figure in the project is computed one way.

/// Error statistics of `depth - desired` over a window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorStats {
    /// Mean absolute error [m].
    pub mae: f64,
    /// Standard deviation of the signed error [m] (the paper's "std of error").
    pub std: f64,
    /// Largest absolute error [m].
    pub max: f64,
    /// Samples used.
    pub samples: usize,
}

/// Statistics of `actual - desired` for the samples with `from <= t <= to`; None if there are
/// none or a value is not finite.
pub fn error_stats(
    t: &[f64],
    actual: &[f64],
    desired: &[f64],
    from: f64,
    to: f64,
) -> Option<ErrorStats> {
    let errors: Vec<f64> = t
        .iter()
        .zip(actual.iter().zip(desired))
        .filter(|(&ti, _)| ti >= from && ti <= to)
        .map(|(_, (&a, &d))| a - d)
        .collect();
    if errors.is_empty() || errors.iter().any(|e| !e.is_finite()) {
        return None;
    }
    let n = errors.len() as f64;
    let mean = errors.iter().sum::<f64>() / n;
    let mae = errors.iter().map(|e| e.abs()).sum::<f64>() / n;
    let var = errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n;
    let max = errors.iter().fold(0.0f64, |m, e| m.max(e.abs()));
    Some(ErrorStats {
        mae,
        std: var.sqrt(),
        max,
        samples: errors.len(),
    })
}

/// One setpoint step from `from` to `to` depth at `at`, judged on samples up to `until`, with a
/// band of `band` times the step size (0.05 = the paper's 5 %).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    pub at: f64,
    pub until: f64,
    pub from: f64,
    pub to: f64,
    pub band: f64,
}

/// Response to one setpoint step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepResponse {
    /// Time from the step until the error stays within `band * |step|` [s]; None if it never
    /// settles inside the window.
    pub settling_time: Option<f64>,
    /// Overshoot past the new setpoint, in percent of the step size.
    pub overshoot_percent: f64,
}

/// Settling time (the paper's: the error falls to and stays within the band of the step size)
/// and overshoot of `step`.
pub fn step_response(t: &[f64], actual: &[f64], step: &Step) -> StepResponse {
    let Step {
        at: t_step,
        until: t_end,
        to: to_depth,
        ..
    } = *step;
    let size = to_depth - step.from;
    let tolerance = step.band * size.abs();
    let window: Vec<(f64, f64)> = t
        .iter()
        .zip(actual)
        .filter(|(&ti, _)| ti >= t_step && ti <= t_end)
        .map(|(&ti, &a)| (ti, a))
        .collect();
    // The last sample outside the band; settled at the sample after it.
    let last_outside = window
        .iter()
        .rposition(|&(_, a)| (a - to_depth).abs() > tolerance || a.is_nan());
    let settling_time = match last_outside {
        None => window.first().map(|&(ti, _)| ti - t_step),
        Some(i) if i + 1 < window.len() => Some(window[i + 1].0 - t_step),
        Some(_) => None,
    };
    let beyond = window
        .iter()
        .map(|&(_, a)| (a - to_depth) * size.signum())
        .fold(0.0f64, f64::max);
    let overshoot_percent = if size == 0.0 {
        0.0
    } else {
        100.0 * beyond / size.abs()
    };
    StepResponse {
        settling_time,
        overshoot_percent,
    }
}

/// Time from the step until the depth first comes within its band (the paper's Table 1
/// wording: "the time consumed for the error to be reduced from 1 m to 0.05 m"); None if it
/// never does. Unlike [`step_response`]'s settling time, leaving the band again later does not
/// count.
pub fn reach_time(t: &[f64], actual: &[f64], step: &Step) -> Option<f64> {
    let tolerance = step.band * (step.to - step.from).abs();
    t.iter()
        .zip(actual)
        .find(|(&ti, &a)| ti >= step.at && ti <= step.until && (a - step.to).abs() <= tolerance)
        .map(|(&ti, _)| ti - step.at)
}

/// Relative change from `before` to `after` in percent (negative = reduction).
pub fn change_percent(before: f64, after: f64) -> f64 {
    if before == 0.0 {
        0.0
    } else {
        100.0 * (after - before) / before
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_stats_of_a_known_signal() {
        let t = [0.0, 1.0, 2.0, 3.0];
        let actual = [1.0, 1.1, 0.9, 1.0];
        let desired = [1.0; 4];
        let s = error_stats(&t, &actual, &desired, 0.0, 3.0).unwrap();
        assert!((s.mae - 0.05).abs() < 1e-12);
        assert!((s.max - 0.1).abs() < 1e-12);
        assert!((s.std - (0.02f64 / 4.0).sqrt()).abs() < 1e-12);
        assert_eq!(s.samples, 4);
        assert!(error_stats(&t, &actual, &desired, 10.0, 20.0).is_none());
        assert!(error_stats(&t, &[f64::NAN; 4], &desired, 0.0, 3.0).is_none());
    }

    /// A step `from -> to` at 0 s, judged to 199.9 s in the 5 % band.
    fn step(from: f64, to: f64) -> Step {
        Step {
            at: 0.0,
            until: 199.9,
            from,
            to,
            band: 0.05,
        }
    }

    #[test]
    fn settling_time_is_when_the_error_stays_inside_five_percent() {
        // First-order rise 1 -> 2 m with a 10 s time constant: 5 % after 10 ln 20 = 29.96 s.
        let t: Vec<f64> = (0..2000).map(|i| i as f64 * 0.1).collect();
        let y: Vec<f64> = t.iter().map(|&ti| 2.0 - (-ti / 10.0).exp()).collect();
        let r = step_response(&t, &y, &step(1.0, 2.0));
        let ts = r.settling_time.unwrap();
        assert!((ts - 30.0).abs() < 0.11, "{ts}");
        assert_eq!(r.overshoot_percent, 0.0);
        // A response that leaves the band again settles only after its last excursion.
        let mut y2 = y.clone();
        y2[1500] = 2.2;
        let r2 = step_response(&t, &y2, &step(1.0, 2.0));
        assert!((r2.settling_time.unwrap() - 150.1).abs() < 1e-9);
        assert!((r2.overshoot_percent - 20.0).abs() < 1e-9);
        // Never inside the band.
        let r3 = step_response(&t, &vec![1.0; 2000], &step(1.0, 2.0));
        assert_eq!(r3.settling_time, None);
        // Downward steps too.
        let down: Vec<f64> = t.iter().map(|&ti| 1.0 + (-ti / 10.0).exp()).collect();
        let r4 = step_response(&t, &down, &step(2.0, 1.0));
        assert!((r4.settling_time.unwrap() - 30.0).abs() < 0.11);
    }

    #[test]
    fn reach_time_is_the_first_entry_into_the_band() {
        let t: Vec<f64> = (0..2000).map(|i| i as f64 * 0.1).collect();
        let mut y: Vec<f64> = t.iter().map(|&ti| 2.0 - (-ti / 10.0).exp()).collect();
        y[1500] = 2.2;
        let r = reach_time(&t, &y, &step(1.0, 2.0)).unwrap();
        assert!((r - 30.0).abs() < 0.11, "{r}");
        assert_eq!(reach_time(&t, &vec![1.0; 2000], &step(1.0, 2.0)), None);
    }

    #[test]
    fn change_in_percent() {
        assert!((change_percent(0.05, 0.0426) + 14.8).abs() < 1e-9);
        assert_eq!(change_percent(0.0, 1.0), 0.0);
    }
}

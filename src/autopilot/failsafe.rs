//! Latched failsafes: each acts once when it trips, warns at a limited rate while it lasts, and
//! reports once when it clears (ArduSub `failsafe.cpp` behaviour).

/// What a [`Latch`] asks its owner to do after an update.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LatchEvent {
    /// The condition just became true: take the action once and tell the operator.
    Tripped,
    /// Still active and the warning interval has passed: repeat the warning.
    Reminder,
    /// The condition just ended.
    Cleared,
}

/// One latched failsafe condition. Time is passed in (seconds, any monotonic clock).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Latch {
    active: bool,
    last_warning: f64,
    warn_interval: f64,
}

impl Latch {
    /// A latch that repeats its warning every `warn_interval` seconds while active.
    pub fn new(warn_interval: f64) -> Self {
        Self {
            active: false,
            last_warning: f64::NEG_INFINITY,
            warn_interval,
        }
    }

    /// Whether the failsafe is latched now.
    pub fn is_active(&self) -> bool {
        self.active
    }

    /// Feeds the current condition; returns what happened, if anything.
    pub fn update(&mut self, condition: bool, now: f64) -> Option<LatchEvent> {
        match (self.active, condition) {
            (false, true) => {
                self.active = true;
                self.last_warning = now;
                Some(LatchEvent::Tripped)
            }
            (true, false) => {
                self.active = false;
                Some(LatchEvent::Cleared)
            }
            (true, true) if now - self.last_warning >= self.warn_interval => {
                self.last_warning = now;
                Some(LatchEvent::Reminder)
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trips_once_reminds_at_rate_and_clears_once() {
        let mut latch = Latch::new(5.0);
        assert_eq!(latch.update(false, 0.0), None);
        assert_eq!(latch.update(true, 1.0), Some(LatchEvent::Tripped));
        assert!(latch.is_active());
        assert_eq!(latch.update(true, 2.0), None);
        assert_eq!(latch.update(true, 5.9), None);
        assert_eq!(latch.update(true, 6.0), Some(LatchEvent::Reminder));
        assert_eq!(latch.update(true, 7.0), None);
        assert_eq!(latch.update(false, 8.0), Some(LatchEvent::Cleared));
        assert_eq!(latch.update(false, 9.0), None);
        assert!(!latch.is_active());
    }
}

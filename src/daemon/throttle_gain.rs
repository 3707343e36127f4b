//! The vehicle's `JS_THR_GAIN` (ArduSub: throttle-only gain on top of the pilot gain). With
//! THR_FULL on, depthpilot sets it at connect to 1 / pilot gain, so MANUAL_CONTROL.z spans the
//! full vertical thrust, re-sets it when the pilot gain changes, and restores the vehicle's own
//! value on a clean exit. Its value always enters the thrust map. A vehicle that never answers
//! for JS_THR_GAIN keeps a gain of 1 (ArduSub's default), as before.

use mavlink::dialects::ardupilotmega::{MavParamType, MavSeverity};

use super::vehicle::{param_request_read, param_set};
use super::{Daemon, Link, Outgoing};

/// The vehicle parameter.
pub(crate) const NAME: &str = "JS_THR_GAIN";
/// ArduSub's range of JS_THR_GAIN.
const MIN: f64 = 0.5;
const MAX: f64 = 4.0;
/// Wall seconds between retries of a read or a set that got no PARAM_VALUE.
const RETRY: f64 = 1.0;
/// Tries before a vehicle counts as having no JS_THR_GAIN.
const TRIES: u32 = 3;
/// Values closer than this are the same (the wire carries f32).
const SAME: f64 = 1e-3;

/// What depthpilot knows and wants of the vehicle's JS_THR_GAIN.
#[derive(Debug, Default)]
pub(crate) struct ThrottleGain {
    /// The vehicle's value before depthpilot changed it (first PARAM_VALUE of this connection).
    original: Option<f64>,
    /// The value in effect (last PARAM_VALUE).
    current: Option<f64>,
    /// The value asked for and not yet confirmed.
    pending: Option<f64>,
    /// Wall time of the last request or set, and how many went unanswered.
    asked_at: f64,
    unanswered: u32,
    /// The vehicle never answered: nothing more is asked.
    absent: bool,
    /// Reading or setting is under way (from connect to the answer or giving up).
    active: bool,
}

impl ThrottleGain {
    /// The gain the thrust map uses (1 until the vehicle told us).
    pub(crate) fn in_effect(&self) -> f64 {
        self.current.unwrap_or(1.0)
    }
}

/// The JS_THR_GAIN that makes z = 0..1000 span the full thrust at `pilot_gain`.
pub(crate) fn full_thrust_gain(pilot_gain: f64) -> f64 {
    (1.0 / pilot_gain).clamp(MIN, MAX)
}

impl Daemon {
    /// The vehicle (re)connected: read its JS_THR_GAIN afresh.
    pub(super) fn throttle_gain_connect(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        let restore = self.throttle_gain.original;
        self.throttle_gain = ThrottleGain {
            // A reconnect within a run keeps the value to restore at exit.
            original: restore,
            active: true,
            ..ThrottleGain::default()
        };
        self.throttle_gain_ask(wall, out);
    }

    fn throttle_gain_ask(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        let target = self.view.sysid.unwrap_or(1);
        let message = match self.throttle_gain.pending {
            Some(v) => param_set(target, NAME, v as f32, MavParamType::MAV_PARAM_TYPE_REAL32),
            None => param_request_read(target, NAME),
        };
        out.push(Outgoing {
            link: Link::Vehicle,
            message,
        });
        self.throttle_gain.asked_at = wall;
    }

    /// The gain THR_FULL asks for now, if any.
    fn throttle_gain_wanted(&self) -> Option<f64> {
        let original = self.throttle_gain.original?;
        if !self.snapshot.thr_full {
            return Some(original);
        }
        let pilot = self.view.pilot_gain.unwrap_or(self.snapshot.thr_gain);
        Some(full_thrust_gain(pilot))
    }

    /// Sets the vehicle's JS_THR_GAIN to what THR_FULL and the pilot gain ask for (no-op when
    /// it already is, or the vehicle has none).
    pub(super) fn throttle_gain_update(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        let (Some(current), Some(wanted)) =
            (self.throttle_gain.current, self.throttle_gain_wanted())
        else {
            return;
        };
        let differs = (current - wanted).abs() > SAME;
        let already_asked = self
            .throttle_gain
            .pending
            .is_some_and(|p| (p - wanted).abs() <= SAME);
        if differs && !already_asked {
            self.throttle_gain.pending = Some(wanted);
            self.throttle_gain.unanswered = 0;
            self.throttle_gain.active = true;
            self.throttle_gain_ask(wall, out);
        }
    }

    /// PARAM_VALUE from the vehicle.
    pub(super) fn throttle_gain_value(
        &mut self,
        wall: f64,
        value: &mavlink::dialects::ardupilotmega::PARAM_VALUE_DATA,
        out: &mut Vec<Outgoing>,
    ) {
        if value.param_id.to_str().map(|s| s.trim_end_matches('\0')) != Ok(NAME) {
            return;
        }
        let v = f64::from(value.param_value);
        if !(v.is_finite() && (MIN - SAME..=MAX + SAME).contains(&v)) {
            tracing::warn!("vehicle {NAME} {v} ignored: outside {MIN}..{MAX}");
            return;
        }
        let tg = &mut self.throttle_gain;
        tg.current = Some(v);
        tg.absent = false;
        tg.unanswered = 0;
        if tg.original.is_none() {
            tg.original = Some(v);
        }
        let confirmed = tg.pending.take_if(|p| (*p - v).abs() <= SAME).is_some();
        let refused = tg.pending.is_some();
        tg.active = refused;
        let original = tg.original.unwrap_or(v);
        if confirmed {
            let text = if (v - original).abs() <= SAME {
                format!("{NAME} restored to {v:.2}")
            } else {
                format!(
                    "THR_FULL: {NAME} {v:.2} (was {original:.2}): z spans the full vertical thrust"
                )
            };
            self.say(out, MavSeverity::MAV_SEVERITY_INFO, &text);
        } else if refused {
            // The vehicle answered with another value: it refused the set.
            self.throttle_gain.pending = None;
            self.say(
                out,
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("THR_FULL: vehicle kept {NAME} {v:.2}"),
            );
            return;
        }
        self.throttle_gain_update(wall, out);
    }

    /// Retries an unanswered read or set; gives up after a few.
    pub(super) fn throttle_gain_tick(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        let tg = &self.throttle_gain;
        if !tg.active || tg.absent || self.view.sysid.is_none() || wall - tg.asked_at < RETRY {
            return;
        }
        if tg.unanswered + 1 >= TRIES {
            let pending = tg.pending.is_some();
            self.throttle_gain.active = false;
            self.throttle_gain.pending = None;
            if pending {
                self.say(
                    out,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("THR_FULL: vehicle did not confirm {NAME}"),
                );
            } else {
                self.throttle_gain.absent = true;
                if self.snapshot.thr_full {
                    self.say(
                        out,
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!("THR_FULL: vehicle has no {NAME}; thrust map assumes 1"),
                    );
                }
            }
            return;
        }
        self.throttle_gain.unanswered += 1;
        self.throttle_gain_ask(wall, out);
    }

    /// Clean exit: the vehicle's own JS_THR_GAIN back.
    pub(super) fn throttle_gain_restore(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        let tg = &self.throttle_gain;
        let (Some(original), Some(current)) = (tg.original, tg.current) else {
            return;
        };
        if (original - current).abs() > SAME || tg.pending.is_some() {
            self.throttle_gain.pending = Some(original);
            self.throttle_gain_ask(wall, out);
            self.say(
                out,
                MavSeverity::MAV_SEVERITY_INFO,
                &format!("{NAME} back to {original:.2}"),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_thrust_gain_inverts_the_pilot_gain_within_ardusub_range() {
        assert_eq!(full_thrust_gain(0.5), 2.0);
        assert_eq!(full_thrust_gain(1.0), 1.0);
        assert_eq!(full_thrust_gain(0.1), 4.0);
    }
}

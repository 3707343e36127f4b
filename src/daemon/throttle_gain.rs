//! The vehicle's `JS_THR_GAIN` (ArduSub: throttle-only gain on top of the pilot gain). With
//! THR_FULL on, depthpilot sets it at connect to 1 / pilot gain, so MANUAL_CONTROL.z spans the
//! full vertical thrust, re-sets it when the pilot gain changes, and restores the vehicle's own
//! value on a clean exit. Its value always enters the thrust map. A vehicle that never answers
//! for JS_THR_GAIN keeps a gain of 1 (ArduSub's default), as before.

use mavlink::dialects::ardupilotmega::{MavParamType, MavSeverity, PARAM_VALUE_DATA};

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

/// What THR_FULL needs of the vehicle and the parameters.
pub(super) struct Vehicle {
    /// The vehicle's system id, once heard.
    sysid: Option<u8>,
    thr_full: bool,
    /// The pilot gain in effect.
    pilot_gain: f64,
}

/// A text for the ground station.
type Text = (MavSeverity, String);

impl ThrottleGain {
    /// The gain the thrust map uses (1 until the vehicle told us).
    pub(crate) fn in_effect(&self) -> f64 {
        self.current.unwrap_or(1.0)
    }

    /// The vehicle (re)connected: read its JS_THR_GAIN afresh.
    fn connect(&mut self, wall: f64, vehicle: &Vehicle, out: &mut Vec<Outgoing>) {
        *self = ThrottleGain {
            // A reconnect within a run keeps the value to restore at exit.
            original: self.original,
            active: true,
            ..ThrottleGain::default()
        };
        self.ask(wall, vehicle, out);
    }

    fn ask(&mut self, wall: f64, vehicle: &Vehicle, out: &mut Vec<Outgoing>) {
        let target = vehicle.sysid.unwrap_or(1);
        let message = match self.pending {
            Some(v) => param_set(target, NAME, v as f32, MavParamType::MAV_PARAM_TYPE_REAL32),
            None => param_request_read(target, NAME),
        };
        out.push(Outgoing {
            link: Link::Vehicle,
            message,
        });
        self.asked_at = wall;
    }

    /// The gain THR_FULL asks for now, if any.
    fn wanted(&self, vehicle: &Vehicle) -> Option<f64> {
        let original = self.original?;
        if !vehicle.thr_full {
            return Some(original);
        }
        Some(full_thrust_gain(vehicle.pilot_gain))
    }

    /// Sets the vehicle's JS_THR_GAIN to what THR_FULL and the pilot gain ask for (no-op when
    /// it already is, or the vehicle has none).
    fn update(&mut self, wall: f64, vehicle: &Vehicle, out: &mut Vec<Outgoing>) {
        let (Some(current), Some(wanted)) = (self.current, self.wanted(vehicle)) else {
            return;
        };
        let differs = (current - wanted).abs() > SAME;
        let already_asked = self.pending.is_some_and(|p| (p - wanted).abs() <= SAME);
        if differs && !already_asked {
            self.pending = Some(wanted);
            self.unanswered = 0;
            self.active = true;
            self.ask(wall, vehicle, out);
        }
    }

    /// PARAM_VALUE from the vehicle.
    fn value(
        &mut self,
        wall: f64,
        vehicle: &Vehicle,
        value: &PARAM_VALUE_DATA,
        out: &mut Vec<Outgoing>,
    ) -> Option<Text> {
        if value.param_id.to_str().map(|s| s.trim_end_matches('\0')) != Ok(NAME) {
            return None;
        }
        let v = f64::from(value.param_value);
        if !(v.is_finite() && (MIN - SAME..=MAX + SAME).contains(&v)) {
            tracing::warn!("vehicle {NAME} {v} ignored: outside {MIN}..{MAX}");
            return None;
        }
        self.current = Some(v);
        self.absent = false;
        self.unanswered = 0;
        let original = *self.original.get_or_insert(v);
        let confirmed = self.pending.take_if(|p| (*p - v).abs() <= SAME).is_some();
        if self.pending.take().is_some() {
            // The vehicle answered with another value: it refused the set.
            self.active = true;
            let text = format!("THR_FULL: vehicle kept {NAME} {v:.2}");
            return Some((MavSeverity::MAV_SEVERITY_WARNING, text));
        }
        self.active = false;
        self.update(wall, vehicle, out);
        confirmed.then(|| {
            let text = if (v - original).abs() <= SAME {
                format!("{NAME} restored to {v:.2}")
            } else {
                format!(
                    "THR_FULL: {NAME} {v:.2} (was {original:.2}): z spans the full vertical thrust"
                )
            };
            (MavSeverity::MAV_SEVERITY_INFO, text)
        })
    }

    /// Retries an unanswered read or set; gives up after a few.
    fn tick(&mut self, wall: f64, vehicle: &Vehicle, out: &mut Vec<Outgoing>) -> Option<Text> {
        if !self.active || self.absent || vehicle.sysid.is_none() || wall - self.asked_at < RETRY {
            return None;
        }
        if self.unanswered + 1 < TRIES {
            self.unanswered += 1;
            self.ask(wall, vehicle, out);
            return None;
        }
        self.active = false;
        if self.pending.take().is_some() {
            let text = format!("THR_FULL: vehicle did not confirm {NAME}");
            return Some((MavSeverity::MAV_SEVERITY_WARNING, text));
        }
        self.absent = true;
        let text = format!("THR_FULL: vehicle has no {NAME}; thrust map assumes 1");
        vehicle
            .thr_full
            .then_some((MavSeverity::MAV_SEVERITY_WARNING, text))
    }

    /// Clean exit: the vehicle's own JS_THR_GAIN back.
    fn restore(&mut self, wall: f64, vehicle: &Vehicle, out: &mut Vec<Outgoing>) -> Option<Text> {
        let (original, current) = (self.original?, self.current?);
        if (original - current).abs() <= SAME && self.pending.is_none() {
            return None;
        }
        self.pending = Some(original);
        self.ask(wall, vehicle, out);
        let text = format!("{NAME} back to {original:.2}");
        Some((MavSeverity::MAV_SEVERITY_INFO, text))
    }
}

/// The JS_THR_GAIN that makes z = 0..1000 span the full thrust at `pilot_gain`.
pub(crate) fn full_thrust_gain(pilot_gain: f64) -> f64 {
    (1.0 / pilot_gain).clamp(MIN, MAX)
}

/// The daemon's side: what the gain needs, and its texts told.
impl Daemon {
    fn with_throttle_gain(
        &mut self,
        out: &mut Vec<Outgoing>,
        step: impl FnOnce(&mut ThrottleGain, &Vehicle, &mut Vec<Outgoing>) -> Option<Text>,
    ) {
        let vehicle = Vehicle {
            sysid: self.view.sysid,
            thr_full: self.snapshot.thr_full,
            pilot_gain: self.view.pilot_gain.unwrap_or(self.snapshot.thr_gain),
        };
        if let Some((severity, text)) = step(&mut self.throttle_gain, &vehicle, out) {
            self.say(out, severity, &text);
        }
    }

    /// The vehicle (re)connected: read its JS_THR_GAIN afresh.
    pub(super) fn throttle_gain_connect(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        self.with_throttle_gain(out, |g, v, out| {
            g.connect(wall, v, out);
            None
        });
    }

    /// THR_FULL or the pilot gain may have changed.
    pub(super) fn throttle_gain_update(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        self.with_throttle_gain(out, |g, v, out| {
            g.update(wall, v, out);
            None
        });
    }

    /// PARAM_VALUE from the vehicle.
    pub(super) fn throttle_gain_value(
        &mut self,
        wall: f64,
        value: &PARAM_VALUE_DATA,
        out: &mut Vec<Outgoing>,
    ) {
        self.with_throttle_gain(out, |g, v, out| g.value(wall, v, value, out));
    }

    pub(super) fn throttle_gain_tick(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        self.with_throttle_gain(out, |g, v, out| g.tick(wall, v, out));
    }

    pub(super) fn throttle_gain_restore(&mut self, wall: f64, out: &mut Vec<Outgoing>) {
        self.with_throttle_gain(out, |g, v, out| g.restore(wall, v, out));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const VEHICLE: Vehicle = Vehicle {
        sysid: Some(1),
        thr_full: true,
        pilot_gain: 0.5,
    };

    fn answer(gain: &mut ThrottleGain, v: f32, out: &mut Vec<Outgoing>) -> Option<Text> {
        let value = PARAM_VALUE_DATA {
            param_value: v,
            param_id: NAME.into(),
            ..Default::default()
        };
        gain.value(0.0, &VEHICLE, &value, out)
    }

    #[test]
    fn a_set_is_confirmed_refused_or_restored_with_its_text() {
        let (mut gain, mut out) = (ThrottleGain::default(), Vec::new());
        gain.connect(0.0, &VEHICLE, &mut out);
        assert_eq!(
            answer(&mut gain, 1.0, &mut out),
            None,
            "first read: the set goes out"
        );
        assert_eq!((gain.pending, out.len()), (Some(2.0), 2));
        let (_, text) = answer(&mut gain, 2.0, &mut out).expect("confirmed");
        assert!(
            text.starts_with("THR_FULL: JS_THR_GAIN 2.00 (was 1.00)"),
            "{text}"
        );
        assert_eq!(gain.in_effect(), 2.0);
        let (_, text) = gain.restore(0.0, &VEHICLE, &mut out).expect("restored");
        assert_eq!(text, "JS_THR_GAIN back to 1.00");
        let (severity, text) = answer(&mut gain, 2.0, &mut out).expect("refused");
        assert_eq!(severity, MavSeverity::MAV_SEVERITY_WARNING);
        assert_eq!(text, "THR_FULL: vehicle kept JS_THR_GAIN 2.00");
        assert_eq!((gain.pending, gain.active), (None, true));
    }

    #[test]
    fn a_vehicle_that_never_answers_has_no_gain_after_three_tries() {
        let (mut gain, mut out) = (ThrottleGain::default(), Vec::new());
        gain.connect(0.0, &VEHICLE, &mut out);
        assert_eq!(
            gain.tick(0.5, &VEHICLE, &mut out),
            None,
            "too early to retry"
        );
        assert_eq!(gain.tick(1.0, &VEHICLE, &mut out), None);
        assert_eq!(gain.tick(2.0, &VEHICLE, &mut out), None);
        assert_eq!(out.len(), 3, "read, then two retries");
        let (_, text) = gain.tick(3.0, &VEHICLE, &mut out).expect("given up");
        assert_eq!(
            text,
            "THR_FULL: vehicle has no JS_THR_GAIN; thrust map assumes 1"
        );
        assert!(gain.absent && !gain.active);
        assert_eq!(
            gain.tick(9.0, &VEHICLE, &mut out),
            None,
            "nothing more asked"
        );
        assert_eq!((out.len(), gain.in_effect()), (3, 1.0));
    }

    #[test]
    fn full_thrust_gain_inverts_the_pilot_gain_within_ardusub_range() {
        assert_eq!(full_thrust_gain(0.5), 2.0);
        assert_eq!(full_thrust_gain(1.0), 1.0);
        assert_eq!(full_thrust_gain(0.1), 4.0);
    }
}

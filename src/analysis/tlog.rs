//! Telemetry logs (`.tlog`): reading them and pulling out the series the tools need.
//!
//! A tlog is a sequence of records, each an 8-byte big-endian timestamp (microseconds since the
//! Unix epoch, the recorder's wall clock) followed by one raw MAVLink 1 or 2 frame. Every
//! record's frame is decoded with [`depthpilot_link::FrameParser`] (ardupilotmega).
//!
//! Time: the record timestamps are wall time. Vehicle messages carry `time_boot_ms` (vehicle
//! time), which is what identification and metrics want; messages sent *to* the vehicle have
//! none, so [`Tlog::wall_to_vehicle`] maps their wall time onto vehicle time through a running
//! median of `time_boot_ms - wall` over the received messages (the jitter of a tlog's wall clock
//! is tens of milliseconds; the median rejects it, and the window follows clock drift).
//!
//! Series are returned in vehicle seconds, sorted by time.

use std::path::Path;

use depthpilot_link::FrameParser;
use mavlink::dialects::ardupilotmega::{MavMessage, MavModeFlag, MavType};
use mavlink::MavHeader;

use crate::daemon::vehicle::DepthSource;

/// One decoded record.
#[derive(Debug, Clone)]
pub struct TlogRecord {
    /// Record timestamp [s since the Unix epoch] (the recorder's wall clock).
    pub wall: f64,
    /// MAVLink header of the frame.
    pub header: MavHeader,
    /// The message.
    pub message: MavMessage,
}

/// A whole decoded tlog.
#[derive(Debug, Clone, Default)]
pub struct Tlog {
    /// Decoded records in file order.
    pub records: Vec<TlogRecord>,
    /// Records whose frame did not decode (unknown message, bad CRC, truncated).
    pub bad_records: usize,
    /// Bytes skipped while resynchronising on a corrupt file.
    pub skipped_bytes: usize,
}

/// Why a tlog could not be used.
#[derive(Debug, thiserror::Error)]
pub enum TlogError {
    /// The file could not be read.
    #[error("cannot read {path}: {message}")]
    Read {
        /// File.
        path: String,
        /// OS message.
        message: String,
    },
    /// Nothing in the file decoded as a tlog record.
    #[error("{path}: no MAVLink tlog records")]
    Empty {
        /// File.
        path: String,
    },
}

/// A time series in vehicle seconds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Series {
    /// Vehicle time [s], non-decreasing.
    pub t: Vec<f64>,
    /// Values.
    pub v: Vec<f64>,
}

impl Series {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    fn sorted(mut pairs: Vec<(f64, f64)>) -> Series {
        pairs.retain(|(t, v)| t.is_finite() && v.is_finite());
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        Series {
            t: pairs.iter().map(|p| p.0).collect(),
            v: pairs.iter().map(|p| p.1).collect(),
        }
    }

    /// Linear interpolation at `t` (clamped to the ends); None if empty.
    pub fn interpolate(&self, t: f64) -> Option<f64> {
        interpolate(&self.t, &self.v, t)
    }

    /// The last value at or before `t` (zero-order hold); None before the first sample.
    pub fn hold(&self, t: f64) -> Option<f64> {
        let i = self.t.partition_point(|&x| x <= t);
        (i > 0).then(|| self.v[i - 1])
    }
}

/// Linear interpolation of `(ts, vs)` at `t`, clamped to the ends; None if empty.
pub fn interpolate(ts: &[f64], vs: &[f64], t: f64) -> Option<f64> {
    if ts.is_empty() {
        return None;
    }
    let i = ts.partition_point(|&x| x <= t);
    if i == 0 {
        return Some(vs[0]);
    }
    if i >= ts.len() {
        return Some(vs[ts.len() - 1]);
    }
    let (t0, t1) = (ts[i - 1], ts[i]);
    if t1 <= t0 {
        return Some(vs[i]);
    }
    let w = (t - t0) / (t1 - t0);
    Some(vs[i - 1] + w * (vs[i] - vs[i - 1]))
}

/// Standard gravity [m/s^2].
const GRAVITY: f64 = 9.80665;

/// Pressure-to-depth constants for SCALED_PRESSURE2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pressure {
    /// Surface pressure [hPa].
    pub surface_hpa: f64,
    /// Water density [kg/m^3].
    pub density: f64,
}

impl Default for Pressure {
    fn default() -> Self {
        Pressure {
            surface_hpa: 1013.25,
            density: 997.0,
        }
    }
}

/// Reads and decodes a tlog file.
pub fn read_tlog(path: &Path) -> Result<Tlog, TlogError> {
    let read_error = |e: std::io::Error| TlogError::Read {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let mut bytes = std::fs::read(path).map_err(read_error)?;
    // A gzipped tlog (by its magic bytes, whatever the name) is read as the tlog inside.
    if bytes.starts_with(&[0x1f, 0x8b]) {
        let mut plain = Vec::new();
        std::io::Read::read_to_end(&mut flate2::read::GzDecoder::new(&bytes[..]), &mut plain)
            .map_err(read_error)?;
        bytes = plain;
    }
    let tlog = parse_tlog(&bytes);
    if tlog.records.is_empty() {
        return Err(TlogError::Empty {
            path: path.display().to_string(),
        });
    }
    Ok(tlog)
}

/// Decodes tlog bytes. Corrupt stretches are skipped byte by byte until a record whose frame
/// decodes follows again; never panics.
pub fn parse_tlog(bytes: &[u8]) -> Tlog {
    let mut tlog = Tlog::default();
    let mut parser = FrameParser::new();
    let mut pos = 0usize;
    let mut synced = true;
    while pos + 8 < bytes.len() {
        let rest = &bytes[pos + 8..];
        let Some(len) = depthpilot_link::frame_len(rest).filter(|&l| l <= rest.len()) else {
            if synced {
                tlog.bad_records += 1;
            }
            synced = false;
            pos += 1;
            tlog.skipped_bytes += 1;
            continue;
        };
        let mut stamp = [0u8; 8];
        stamp.copy_from_slice(&bytes[pos..pos + 8]);
        let wall_us = u64::from_be_bytes(stamp);
        parser.clear();
        parser.push(&rest[..len]);
        match parser.next_frame() {
            Some(frame) => {
                tlog.records.push(TlogRecord {
                    wall: wall_us as f64 * 1e-6,
                    header: frame.header,
                    message: frame.message,
                });
                pos += 8 + len;
                synced = true;
            }
            None if synced => {
                // A valid-looking frame of an unknown message: skip the record whole.
                tlog.bad_records += 1;
                pos += 8 + len;
            }
            None => {
                pos += 1;
                tlog.skipped_bytes += 1;
            }
        }
    }
    tlog
}

/// `time_boot_ms` of a vehicle message that carries one.
pub fn time_boot_ms(message: &MavMessage) -> Option<u32> {
    Some(match message {
        MavMessage::GLOBAL_POSITION_INT(m) => m.time_boot_ms,
        MavMessage::LOCAL_POSITION_NED(m) => m.time_boot_ms,
        MavMessage::SCALED_PRESSURE2(m) => m.time_boot_ms,
        MavMessage::SCALED_PRESSURE(m) => m.time_boot_ms,
        MavMessage::ATTITUDE(m) => m.time_boot_ms,
        MavMessage::NAMED_VALUE_FLOAT(m) => m.time_boot_ms,
        MavMessage::SYSTEM_TIME(m) => m.time_boot_ms,
        MavMessage::SERVO_OUTPUT_RAW(m) => m.time_usec / 1000,
        _ => return None,
    })
}

/// Wall time to vehicle time, from (wall, vehicle) pairs of received messages.
#[derive(Debug, Clone)]
pub struct TimeMap {
    wall: Vec<f64>,
    offset: Vec<f64>,
    half_window: f64,
}

impl TimeMap {
    /// Vehicle time for wall time `wall`: wall plus the median offset of the received messages
    /// within +-2 s (the nearest ones if none). None without any received message.
    pub fn vehicle_time(&self, wall: f64) -> Option<f64> {
        if self.wall.is_empty() {
            return None;
        }
        let lo = self.wall.partition_point(|&w| w < wall - self.half_window);
        let hi = self.wall.partition_point(|&w| w <= wall + self.half_window);
        let mut window: Vec<f64> = if hi > lo {
            self.offset[lo..hi].to_vec()
        } else {
            let i = lo.min(self.wall.len() - 1);
            vec![self.offset[i]]
        };
        window.sort_by(f64::total_cmp);
        Some(wall + window[window.len() / 2])
    }
}

impl Tlog {
    /// System id of the vehicle: the sender of the first autopilot HEARTBEAT (not a GCS).
    pub fn vehicle_sysid(&self) -> Option<u8> {
        self.records.iter().find_map(|r| match &r.message {
            MavMessage::HEARTBEAT(hb) if hb.mavtype != MavType::MAV_TYPE_GCS => {
                Some(r.header.system_id as u8)
            }
            _ => None,
        })
    }

    fn is_from_vehicle(&self, r: &TlogRecord, sysid: Option<u8>) -> bool {
        sysid.is_none_or(|s| r.header.system_id as u8 == s)
    }

    /// Depth [m, + down] from `source` in vehicle time (VFR_HUD, which has no vehicle time, is
    /// stamped through [`Tlog::wall_to_vehicle`]).
    pub fn depth(&self, source: DepthSource, pressure: Pressure) -> Series {
        let sysid = self.vehicle_sysid();
        let map = self.wall_to_vehicle();
        let pairs = self
            .records
            .iter()
            .filter(|r| self.is_from_vehicle(r, sysid))
            .filter_map(|r| {
                let ms = |t: u32| f64::from(t) / 1000.0;
                match (source, &r.message) {
                    (DepthSource::GlobalPositionInt, MavMessage::GLOBAL_POSITION_INT(m)) => {
                        Some((ms(m.time_boot_ms), -f64::from(m.relative_alt) / 1000.0))
                    }
                    (DepthSource::LocalPositionNed, MavMessage::LOCAL_POSITION_NED(m)) => {
                        Some((ms(m.time_boot_ms), f64::from(m.z)))
                    }
                    (DepthSource::ScaledPressure2, MavMessage::SCALED_PRESSURE2(m)) => {
                        let pascal = (f64::from(m.press_abs) - pressure.surface_hpa) * 100.0;
                        Some((ms(m.time_boot_ms), pascal / (pressure.density * GRAVITY)))
                    }
                    (DepthSource::VfrHud, MavMessage::VFR_HUD(m)) => {
                        map.vehicle_time(r.wall).map(|t| (t, -f64::from(m.alt)))
                    }
                    _ => None,
                }
            })
            .collect();
        Series::sorted(pairs)
    }

    /// The wall-to-vehicle time map over the vehicle's messages with `time_boot_ms`.
    pub fn wall_to_vehicle(&self) -> TimeMap {
        let sysid = self.vehicle_sysid();
        let mut pairs: Vec<(f64, f64)> = self
            .records
            .iter()
            .filter(|r| self.is_from_vehicle(r, sysid))
            .filter_map(|r| {
                time_boot_ms(&r.message).map(|ms| (r.wall, f64::from(ms) / 1000.0 - r.wall))
            })
            .collect();
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        TimeMap {
            wall: pairs.iter().map(|p| p.0).collect(),
            offset: pairs.iter().map(|p| p.1).collect(),
            half_window: 2.0,
        }
    }

    /// The values `pick` takes from the records (given the vehicle's sysid, if known), placed on
    /// vehicle time through the wall clock of each record.
    fn wall_timed(&self, pick: impl Fn(&TlogRecord, Option<u8>) -> Option<f64>) -> Series {
        let sysid = self.vehicle_sysid();
        let map = self.wall_to_vehicle();
        let pairs = self
            .records
            .iter()
            .filter_map(|r| {
                let v = pick(r, sysid)?;
                map.vehicle_time(r.wall).map(|t| (t, v))
            })
            .collect();
        Series::sorted(pairs)
    }

    /// MANUAL_CONTROL.z sent to the vehicle, in vehicle time.
    pub fn manual_control_z(&self) -> Series {
        self.wall_timed(|r, sysid| match &r.message {
            MavMessage::MANUAL_CONTROL(m)
                if sysid.is_none_or(|s| m.target == s)
                    && r.header.system_id as u8 != sysid.unwrap_or(0) =>
            {
                Some(f64::from(m.z))
            }
            _ => None,
        })
    }

    /// Desired depth [m] from the SET_POSITION_TARGET_GLOBAL_INT messages sent to the vehicle
    /// (`-alt`), in vehicle time.
    pub fn position_targets(&self) -> Series {
        self.wall_timed(|r, sysid| match &r.message {
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(m)
                if sysid.is_none_or(|s| r.header.system_id as u8 != s) =>
            {
                Some(-f64::from(m.alt))
            }
            _ => None,
        })
    }

    /// NAMED_VALUE_FLOAT `name` (e.g. `DP_Z`, `DP_ZD`, `DP_U`, `PilotGain`) in vehicle time.
    pub fn named_value(&self, name: &str) -> Series {
        let pairs = self
            .records
            .iter()
            .filter_map(|r| match &r.message {
                MavMessage::NAMED_VALUE_FLOAT(m)
                    if m.name.to_str().map(|s| s.trim_end_matches('\0')) == Ok(name) =>
                {
                    Some((f64::from(m.time_boot_ms) / 1000.0, f64::from(m.value)))
                }
                _ => None,
            })
            .collect();
        Series::sorted(pairs)
    }

    /// The vehicle's parameter `name` from its PARAM_VALUE messages, in vehicle time (e.g.
    /// JS_THR_GAIN, which depthpilot's THR_FULL changes at connect and restores at exit).
    pub fn vehicle_param(&self, name: &str) -> Series {
        self.wall_timed(|r, sysid| match &r.message {
            MavMessage::PARAM_VALUE(m)
                if self.is_from_vehicle(r, sysid)
                    && m.param_id.to_str().map(|s| s.trim_end_matches('\0')) == Ok(name) =>
            {
                Some(f64::from(m.param_value))
            }
            _ => None,
        })
    }

    /// The vehicle's pilot gain (last NAMED_VALUE_FLOAT `PilotGain` in 0..1).
    pub fn pilot_gain(&self) -> Option<f64> {
        self.named_value("PilotGain")
            .v
            .into_iter()
            .rev()
            .find(|g| *g > 0.0 && *g <= 1.0)
    }

    /// The vehicle's HEARTBEAT custom_mode (flight mode) in vehicle time.
    pub fn vehicle_modes(&self) -> Series {
        self.wall_timed(|r, sysid| match &r.message {
            MavMessage::HEARTBEAT(hb)
                if hb.mavtype != MavType::MAV_TYPE_GCS && self.is_from_vehicle(r, sysid) =>
            {
                Some(f64::from(hb.custom_mode))
            }
            _ => None,
        })
    }

    /// Intervals of vehicle time [start, end] during which the vehicle's HEARTBEAT said armed.
    pub fn armed_intervals(&self) -> Vec<(f64, f64)> {
        let sysid = self.vehicle_sysid();
        let map = self.wall_to_vehicle();
        let mut out = Vec::new();
        let mut start: Option<f64> = None;
        let mut last = None;
        for r in self
            .records
            .iter()
            .filter(|r| self.is_from_vehicle(r, sysid))
        {
            let MavMessage::HEARTBEAT(hb) = &r.message else {
                continue;
            };
            if hb.mavtype == MavType::MAV_TYPE_GCS {
                continue;
            }
            let Some(t) = map.vehicle_time(r.wall) else {
                continue;
            };
            let armed = hb
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            match (armed, start) {
                (true, None) => start = Some(t),
                (false, Some(s)) => {
                    out.push((s, t));
                    start = None;
                }
                _ => {}
            }
            last = Some(t);
        }
        if let (Some(s), Some(e)) = (start, last) {
            out.push((s, e));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use depthpilot_link::FrameEncoder;
    use mavlink::dialects::ardupilotmega::GLOBAL_POSITION_INT_DATA;

    #[test]
    fn reads_records_and_resyncs_after_garbage() {
        let mut enc = FrameEncoder::new(1, 1);
        let mut bytes = Vec::new();
        for i in 0..3u32 {
            let mut frame = Vec::new();
            enc.encode(
                &MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: 1000 * i,
                    relative_alt: -1500,
                    ..Default::default()
                }),
                &mut frame,
            );
            bytes.extend_from_slice(&(1_000_000u64 * u64::from(i)).to_be_bytes());
            bytes.extend_from_slice(&frame);
            if i == 0 {
                bytes.extend_from_slice(&[0x55; 5]);
            }
        }
        let tlog = parse_tlog(&bytes);
        assert_eq!(tlog.records.len(), 3);
        assert_eq!(tlog.skipped_bytes, 5);
        let d = tlog.depth(DepthSource::GlobalPositionInt, Pressure::default());
        assert_eq!(d.t, vec![0.0, 1.0, 2.0]);
        assert!(d.v.iter().all(|&v| (v - 1.5).abs() < 1e-9));
        assert!(parse_tlog(b"not a tlog at all, really").records.is_empty());
    }
}

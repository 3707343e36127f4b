//! The tools' one ground-station client: the identity they speak with, the messages they send,
//! and parameter writes to a running depthpilot checked by their PARAM_VALUE echoes. `calibrate`,
//! `identify`, `tune` and `autotune` all go through here.

use std::time::{Duration, Instant};

use depthpilot_link::{FramedLink, LinkAddress, Parsed};
use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage, MavType};

use crate::params::service::{decode_param_id, encode_value, mav_param_type};
use crate::params::{validate, ParamId};
use crate::shell::cli::{bad, failed, Exit};

/// System id the tools use as a ground station (QGC's).
pub const GCS_SYSID: u8 = 255;
/// Component id the tools use as a ground station (QGC's).
pub const GCS_COMPID: u8 = 190;

/// A ground station's HEARTBEAT.
pub fn gcs_heartbeat() -> MavMessage {
    crate::analysis::gcs_client::heartbeat()
}

pub(crate) fn command(sysid: u8, command: MavCmd, p1: f32, p2: f32) -> MavMessage {
    crate::analysis::gcs_client::command(sysid, command, p1, p2)
}

pub(crate) fn depth_target(sysid: u8, depth: f64) -> MavMessage {
    crate::analysis::gcs_client::depth_target(sysid, depth)
}

/// A PARAM_SET of `id = value` to `sysid`'s autopilot.
pub fn param_set(sysid: u8, id: ParamId, value: f64) -> MavMessage {
    crate::analysis::gcs_client::param_set(
        sysid,
        id.name(),
        encode_value(value),
        mav_param_type(id.def().kind),
    )
}

/// The value a PARAM_VALUE for `id` among `messages` carries, if any.
pub(crate) fn echo_of(messages: &[MavMessage], id: ParamId) -> Option<f64> {
    messages.iter().rev().find_map(|m| match m {
        MavMessage::PARAM_VALUE(v) if decode_param_id(&v.param_id) == Some(id.name()) => {
            Some(f64::from(v.param_value))
        }
        _ => None,
    })
}

/// Whether an echoed value is the one asked for (as the table stores it).
pub(crate) fn echo_matches(id: ParamId, asked: f64, echoed: f64) -> bool {
    let stored = validate(id, asked).unwrap_or(asked);
    (f64::from(encode_value(stored)) - echoed).abs() <= 1e-6 * stored.abs().max(1.0)
}

/// Writes `params` with PARAM_SET to a running depthpilot (or any MAVLink autopilot) at
/// `address` and checks every PARAM_VALUE echo; returns the echoed values. Used by
/// `calibrate --apply --gcs`, `identify --apply` and `tune --apply`.
pub fn apply_over_mavlink(
    address: &LinkAddress,
    params: &[(ParamId, f64)],
    timeout: Duration,
) -> Result<Vec<(ParamId, f64)>, Exit> {
    if *address == LinkAddress::Sim {
        return Err(bad(
            "sim: is not a ground-station link of a running depthpilot",
        ));
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| failed(format!("tokio runtime: {e}")))?;
    runtime.block_on(async {
        let mut link = FramedLink::open(address, GCS_SYSID, GCS_COMPID)
            .await
            .map_err(|e| failed(format!("cannot open {address}: {e}")))?;
        let deadline = Instant::now() + timeout;
        // Announce ourselves (a udpin: daemon learns where to answer) and learn its system id.
        let mut sysid = None;
        let mut next_beat = Instant::now();
        while sysid.is_none() {
            if Instant::now() >= deadline {
                return Err(failed(format!("no autopilot HEARTBEAT on {address}")));
            }
            if Instant::now() >= next_beat {
                let _ = link.send(&gcs_heartbeat()).await;
                next_beat = Instant::now() + Duration::from_millis(500);
            }
            if let Ok(Ok(Parsed::Frame(f))) =
                tokio::time::timeout(Duration::from_millis(100), link.recv_parsed()).await
            {
                if let MavMessage::HEARTBEAT(h) = &f.message {
                    if h.mavtype != MavType::MAV_TYPE_GCS && f.header.component_id == 1 {
                        sysid = Some(f.header.system_id.min(255) as u8);
                    }
                }
            }
        }
        let sysid = sysid.unwrap_or(1);
        let mut echoed = Vec::new();
        for &(id, value) in params {
            let mut got = None;
            let mut next_send = Instant::now();
            while got.is_none() {
                if Instant::now() >= deadline {
                    return Err(failed(format!("no PARAM_VALUE echo for {}", id.name())));
                }
                if Instant::now() >= next_send {
                    link.send(&param_set(sysid, id, value))
                        .await
                        .map_err(|e| failed(format!("{address}: {e}")))?;
                    next_send = Instant::now() + Duration::from_secs(1);
                }
                if let Ok(Ok(Parsed::Frame(f))) =
                    tokio::time::timeout(Duration::from_millis(100), link.recv_parsed()).await
                {
                    got = echo_of(std::slice::from_ref(&f.message), id);
                }
            }
            let v = got.unwrap_or(f64::NAN);
            if !echo_matches(id, value, v) {
                return Err(failed(format!(
                    "{} = {value} refused: the echo says {v}",
                    id.name()
                )));
            }
            echoed.push((id, v));
        }
        Ok(echoed)
    })
}

//! The tools' one ground-station client: the identity they speak with, what they know of the
//! vehicle from what it sends (system id, armed, mode, why it refuses to arm), the keep-alives
//! and commands they send on their own clocks, and the link they send them on. `calibrate`,
//! `identify`, `tune`, `autotune` and `experiment ardusub` all go through here; the messages
//! themselves come from [`crate::analysis::gcs_client`].

use std::time::{Duration, Instant};

use depthpilot_link::{Frame, FramedLink, LinkAddress};
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavMessage, MavModeFlag, MavResult, MavSeverity, MavType,
};
use mavlink::MavHeader;

use crate::analysis::gcs_client;
use crate::daemon::vehicle::{manual_control, PilotSticks};
use crate::params::service::{decode_param_id, encode_value, mav_param_type};
use crate::params::{validate, ParamId};
use crate::shell::cli::{bad, failed, Exit};

/// System id the tools use as a ground station (QGC's).
pub const GCS_SYSID: u8 = 255;
/// Component id the tools use as a ground station (QGC's).
pub const GCS_COMPID: u8 = 190;

/// A ground station's view of one vehicle and what it sends it, without I/O: frames in
/// ([`GcsClient::on_message`]), messages out when due on the caller's clock (seconds, vehicle or
/// wall). The simulator runs feed it in lockstep, [`ClientLink`] over a real link.
#[derive(Debug, Clone)]
pub struct GcsClient {
    sequence: u8,
    vehicle: Option<u8>,
    armed: bool,
    mode: Option<u32>,
    next_heartbeat: f64,
    next_arm: f64,
    next_mode: f64,
    next_manual: f64,
    arm_attempts: u32,
    /// An arm request is outstanding (sent, the vehicle not armed since).
    arming: bool,
    we_armed: bool,
    /// Distinct refusal texts the vehicle sent while we asked it to arm, oldest first.
    refusals: Vec<String>,
    notices: Vec<String>,
}

impl GcsClient {
    /// A client whose keep-alives and commands are all due at `now`.
    pub fn new(now: f64) -> GcsClient {
        GcsClient {
            sequence: 0,
            vehicle: None,
            armed: false,
            mode: None,
            next_heartbeat: now,
            next_arm: now,
            next_mode: now,
            next_manual: now,
            arm_attempts: 0,
            arming: false,
            we_armed: false,
            refusals: Vec::new(),
            notices: Vec::new(),
        }
    }

    /// Takes in one frame. The vehicle is the first autopilot (component 1, not a ground
    /// station) whose HEARTBEAT arrives; only its frames count.
    pub fn on_message(&mut self, header: &MavHeader, message: &MavMessage) {
        let from = header.system_id.min(255) as u8;
        let autopilot = header.component_id == 1;
        if let MavMessage::HEARTBEAT(hb) = message {
            if hb.mavtype != MavType::MAV_TYPE_GCS && autopilot {
                self.vehicle.get_or_insert(from);
            }
        }
        if self.vehicle != Some(from) {
            return;
        }
        match message {
            MavMessage::HEARTBEAT(hb) if hb.mavtype != MavType::MAV_TYPE_GCS && autopilot => {
                self.armed = hb
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                self.mode = Some(hb.custom_mode);
                if self.armed {
                    self.arming = false;
                }
            }
            // While we ask it to arm, the vehicle's own words say why it refuses (ArduSub:
            // "Arm: ..." / "PreArm: ..." for seconds after boot). Refusals are warnings or
            // worse; "Arming motors" (info) is not one.
            MavMessage::STATUSTEXT(m)
                if self.arming
                    && !self.armed
                    && m.severity as u8 <= MavSeverity::MAV_SEVERITY_WARNING as u8 =>
            {
                let text = String::from_utf8_lossy(m.text.as_ref())
                    .trim_end_matches('\0')
                    .trim()
                    .to_string();
                if !text.is_empty() {
                    self.notices.push(format!("vehicle says: {text}"));
                    self.refusals.retain(|t| *t != text);
                    self.refusals.push(text);
                }
            }
            MavMessage::COMMAND_ACK(m)
                if self.arming
                    && !self.armed
                    && m.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
                    && m.result != MavResult::MAV_RESULT_ACCEPTED =>
            {
                self.notices
                    .push(format!("arm command refused ({:?})", m.result));
            }
            _ => {}
        }
    }

    /// The vehicle's system id, once its HEARTBEAT has arrived.
    pub fn vehicle(&self) -> Option<u8> {
        self.vehicle
    }

    /// Whether the vehicle's last HEARTBEAT said armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The vehicle's custom mode, from its last HEARTBEAT.
    pub fn mode(&self) -> Option<u32> {
        self.mode
    }

    /// Arm commands sent so far.
    pub fn arm_attempts(&self) -> u32 {
        self.arm_attempts
    }

    /// The vehicle's distinct refusals to arm, oldest first (the last is the latest).
    pub fn refusals(&self) -> &[String] {
        &self.refusals
    }

    /// What the vehicle said while we asked it to arm, since the last call (for the user).
    pub fn take_notices(&mut self) -> Vec<String> {
        std::mem::take(&mut self.notices)
    }

    /// The header of the next frame we send (our identity, the next sequence number), for
    /// recording what was sent.
    pub fn stamp(&mut self) -> MavHeader {
        let header = MavHeader {
            system_id: u32::from(GCS_SYSID),
            component_id: GCS_COMPID,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        header
    }

    /// Our HEARTBEAT, once a second.
    pub fn heartbeat(&mut self, now: f64) -> Option<MavMessage> {
        (now >= self.next_heartbeat).then(|| {
            self.next_heartbeat = now + 1.0;
            gcs_client::heartbeat()
        })
    }

    /// Makes the next [`GcsClient::heartbeat`] due now (a second clock's second has passed).
    pub fn hurry_heartbeat(&mut self) {
        self.next_heartbeat = f64::NEG_INFINITY;
    }

    /// An arm command every `period` seconds while the vehicle is known and not armed.
    pub fn arm(&mut self, now: f64, period: f64) -> Option<MavMessage> {
        let target = self
            .vehicle
            .filter(|_| !self.armed && now >= self.next_arm)?;
        self.next_arm = now + period;
        self.arm_attempts += 1;
        self.arming = true;
        self.we_armed = true;
        Some(gcs_client::command(
            target,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            1.0,
            0.0,
        ))
    }

    /// A disarm command when we armed the vehicle and it still is.
    pub fn disarm(&mut self) -> Option<MavMessage> {
        let target = self.vehicle.filter(|_| self.we_armed && self.armed)?;
        Some(gcs_client::command(
            target,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            0.0,
            0.0,
        ))
    }

    /// A DO_SET_MODE to custom `mode` every `period` seconds until the vehicle reports it.
    pub fn set_mode(&mut self, now: f64, mode: u32, period: f64) -> Option<MavMessage> {
        let target = self
            .vehicle
            .filter(|_| self.mode != Some(mode) && now >= self.next_mode)?;
        self.next_mode = now + period;
        Some(gcs_client::set_mode(target, mode))
    }

    /// MANUAL_CONTROL with neutral sticks but throttle `z`, on a grid of `period` seconds
    /// (slots a stalled clock jumped over are skipped).
    pub fn manual_control(&mut self, now: f64, z: i16, period: f64) -> Option<MavMessage> {
        let target = self.vehicle.filter(|_| now >= self.next_manual)?;
        self.next_manual += period;
        if self.next_manual < now {
            self.next_manual = now + period;
        }
        Some(manual_control(target, PilotSticks::NEUTRAL, z))
    }
}

/// The result of the latest COMMAND_ACK for `cmd` among `messages`.
pub(crate) fn ack_for(messages: &[MavMessage], cmd: MavCmd) -> Option<MavResult> {
    messages.iter().rev().find_map(|m| match m {
        MavMessage::COMMAND_ACK(a) if a.command == cmd => Some(a.result),
        _ => None,
    })
}

/// The text of the latest STATUSTEXT among `messages`.
pub(crate) fn last_statustext(messages: &[MavMessage]) -> Option<String> {
    messages.iter().rev().find_map(|m| match m {
        MavMessage::STATUSTEXT(s) => {
            let text = s.text.to_str().unwrap_or("");
            Some(text.trim_end_matches('\0').to_string())
        }
        _ => None,
    })
}

/// A real link opened as a ground station (or another identity), for async callers.
pub struct ClientLink {
    link: FramedLink,
    address: LinkAddress,
}

impl ClientLink {
    /// Opens `address` as the tools' ground station.
    pub async fn open(address: &LinkAddress) -> Result<ClientLink, Exit> {
        ClientLink::open_as(address, GCS_SYSID, GCS_COMPID).await
    }

    /// Opens `address` with another identity (a second watcher beside the ground station).
    pub async fn open_as(address: &LinkAddress, sysid: u8, compid: u8) -> Result<ClientLink, Exit> {
        let link = FramedLink::open(address, sysid, compid)
            .await
            .map_err(|e| failed(format!("cannot open {address}: {e}")))?;
        Ok(ClientLink {
            link,
            address: address.clone(),
        })
    }

    /// The next frame (cancel-safe).
    pub async fn recv(&mut self) -> std::io::Result<Frame> {
        self.link.recv().await
    }

    /// The next frame within `timeout`, fed to `client` too.
    pub async fn recv_within(
        &mut self,
        client: &mut GcsClient,
        timeout: Duration,
    ) -> Option<Frame> {
        let frame = tokio::time::timeout(timeout, self.link.recv())
            .await
            .ok()?
            .ok()?;
        client.on_message(&frame.header, &frame.message);
        Some(frame)
    }

    /// Sends one message.
    pub async fn send(&mut self, message: &MavMessage) -> Result<(), Exit> {
        self.link
            .send(message)
            .await
            .map_err(|e| failed(format!("{}: {e}", self.address)))
    }

    /// Heartbeats until the vehicle's arrives (a udpin: autopilot learns where to answer);
    /// returns its system id.
    pub async fn connect(&mut self, client: &mut GcsClient, deadline: Instant) -> Result<u8, Exit> {
        let started = Instant::now();
        loop {
            if let Some(sysid) = client.vehicle() {
                return Ok(sysid);
            }
            if Instant::now() >= deadline {
                return Err(failed(format!(
                    "no autopilot HEARTBEAT on {}",
                    self.address
                )));
            }
            if let Some(hb) = client.heartbeat(started.elapsed().as_secs_f64()) {
                let _ = self.link.send(&hb).await;
            }
            self.recv_within(client, Duration::from_millis(100)).await;
        }
    }
}

/// A PARAM_SET of `id = value` to `sysid`'s autopilot.
pub fn param_set(sysid: u8, id: ParamId, value: f64) -> MavMessage {
    gcs_client::param_set(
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
        let mut link = ClientLink::open(address).await?;
        let mut client = GcsClient::new(0.0);
        let deadline = Instant::now() + timeout;
        let sysid = link.connect(&mut client, deadline).await?;
        let mut echoed = Vec::new();
        for &(id, value) in params {
            let mut got = None;
            let mut next_send = Instant::now();
            while got.is_none() {
                if Instant::now() >= deadline {
                    return Err(failed(format!("no PARAM_VALUE echo for {}", id.name())));
                }
                if Instant::now() >= next_send {
                    link.send(&param_set(sysid, id, value)).await?;
                    next_send = Instant::now() + Duration::from_secs(1);
                }
                if let Some(f) = link
                    .recv_within(&mut client, Duration::from_millis(100))
                    .await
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

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{
        MavAutopilot, MavState, COMMAND_ACK_DATA, HEARTBEAT_DATA, STATUSTEXT_DATA,
    };

    fn from(system_id: u32, component_id: u8) -> MavHeader {
        MavHeader {
            system_id,
            component_id,
            sequence: 0,
        }
    }

    fn vehicle_heartbeat(armed: bool, mode: u32) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: mode,
            mavtype: MavType::MAV_TYPE_SUBMARINE,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: if armed {
                MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
            } else {
                MavModeFlag::empty()
            },
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    fn text(severity: MavSeverity, text: &str) -> MavMessage {
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text.into(),
            ..Default::default()
        })
    }

    #[test]
    fn the_vehicle_is_the_first_autopilot_heard_and_only_its_frames_count() {
        let mut c = GcsClient::new(0.0);
        c.on_message(&from(7, 190), &gcs_client::heartbeat());
        c.on_message(&from(3, 191), &vehicle_heartbeat(true, 19));
        assert_eq!(
            c.vehicle(),
            None,
            "ground stations and other components are not it"
        );
        c.on_message(&from(2, 1), &vehicle_heartbeat(false, 0));
        c.on_message(&from(4, 1), &vehicle_heartbeat(true, 19));
        assert_eq!(
            (c.vehicle(), c.armed(), c.mode()),
            (Some(2), false, Some(0))
        );
        c.on_message(&from(2, 1), &vehicle_heartbeat(true, 19));
        assert_eq!((c.armed(), c.mode()), (true, Some(19)));
    }

    #[test]
    fn arming_repeats_until_armed_and_keeps_the_vehicles_refusals() {
        let mut c = GcsClient::new(0.0);
        assert!(c.arm(0.0, 1.0).is_none(), "no vehicle yet");
        c.on_message(&from(1, 1), &vehicle_heartbeat(false, 19));
        // Said before we asked: not a refusal of ours.
        c.on_message(
            &from(1, 1),
            &text(MavSeverity::MAV_SEVERITY_CRITICAL, "PreArm: early"),
        );
        assert!(c.arm(0.0, 1.0).is_some());
        assert!(c.arm(0.5, 1.0).is_none(), "once a period");
        let refusal = "Arm: Waiting for sensors";
        c.on_message(
            &from(1, 1),
            &text(MavSeverity::MAV_SEVERITY_CRITICAL, refusal),
        );
        c.on_message(
            &from(1, 1),
            &text(MavSeverity::MAV_SEVERITY_INFO, "Arming motors"),
        );
        c.on_message(
            &from(9, 1),
            &text(MavSeverity::MAV_SEVERITY_CRITICAL, "not ours"),
        );
        c.on_message(
            &from(1, 1),
            &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                result: MavResult::MAV_RESULT_FAILED,
                ..Default::default()
            }),
        );
        assert!(c.arm(1.0, 1.0).is_some());
        c.on_message(
            &from(1, 1),
            &text(MavSeverity::MAV_SEVERITY_CRITICAL, refusal),
        );
        assert_eq!(c.refusals(), [refusal]);
        assert_eq!(
            c.take_notices(),
            [
                format!("vehicle says: {refusal}"),
                "arm command refused (MAV_RESULT_FAILED)".to_string(),
                format!("vehicle says: {refusal}"),
            ]
        );
        assert_eq!(c.arm_attempts(), 2);
        assert!(c.disarm().is_none(), "not armed");
        c.on_message(&from(1, 1), &vehicle_heartbeat(true, 19));
        assert!(c.arm(5.0, 1.0).is_none(), "armed");
        assert!(matches!(
            c.disarm(),
            Some(MavMessage::COMMAND_LONG(m)) if m.param1 == 0.0 && m.target_system == 1
        ));
    }

    #[test]
    fn modes_heartbeats_and_sticks_go_out_on_their_clocks() {
        let mut c = GcsClient::new(10.0);
        assert!(c.heartbeat(10.0).is_some());
        assert!(c.heartbeat(10.9).is_none());
        c.hurry_heartbeat();
        assert!(c.heartbeat(10.9).is_some());
        assert!(c.set_mode(10.0, 19, 1.0).is_none(), "no vehicle yet");
        c.on_message(&from(1, 1), &vehicle_heartbeat(true, 0));
        assert!(c.set_mode(10.0, 19, 1.0).is_some());
        assert!(c.set_mode(10.5, 19, 1.0).is_none());
        c.on_message(&from(1, 1), &vehicle_heartbeat(true, 19));
        assert!(c.set_mode(12.0, 19, 1.0).is_none(), "in the mode already");
        // A 50 ms grid; a stall skips the slots it jumped over.
        let sent: Vec<f64> = [10.0, 10.03, 10.051, 10.101, 10.5, 10.52, 10.551]
            .into_iter()
            .filter(|&t| c.manual_control(t, 420, 0.05).is_some())
            .collect();
        assert_eq!(sent, [10.0, 10.051, 10.101, 10.5, 10.551]);
        let (a, b) = (c.stamp(), c.stamp());
        assert_eq!((a.system_id, a.component_id), (255, 190));
        assert_eq!(b.sequence, a.sequence.wrapping_add(1));
    }
}

//! One ground-station link without its socket: bytes in -> frames to the daemon -> bytes out.
//!
//! The async shell, the fuzz targets and the in-process tests all drive this port, so what
//! happens between the wire and [`Daemon::on_gcs`] exists once:
//! - the signing filter: the link's verifier drops refused frames (counted), and an unsigned
//!   HEARTBEAT on a keyed link never reaches the daemon
//!   ([`depthpilot_link::signing::reaches_daemon`]);
//! - undecodable frames: the daemon decides, and an unknown command addressed to us gets its
//!   COMMAND_ACK(UNSUPPORTED), framed raw on this link;
//! - telemetry shedding: a link that has fallen behind loses periodic telemetry, never replies;
//! - sequence numbers: one counter per link, and a shed frame does not use one up.

use depthpilot_link::signing::{self, Clock, Reject, RejectCounter, Signer, SigningKey, Verifier};
use depthpilot_link::{FrameEncoder, FrameParser, Parsed, ParserStats};
use mavlink::dialects::ardupilotmega::{MavMessage, MavResult};

use super::{Daemon, Outgoing};

/// Telemetry frames a GCS link may have queued before more telemetry is shed (replies are
/// always queued): at 1x a few seconds of streams, so a command's ACK is never far behind.
pub const STREAM_BACKLOG: usize = 256;

/// An unknown command addressed to us, to be answered COMMAND_ACK(UNSUPPORTED) framed raw:
/// (command id, its sender). See [`Daemon::on_gcs_undecodable`].
pub type Refusal = (u16, (u8, u8));

/// What the port hands each frame past the signing filter to: the daemon, or a rig around it
/// (which overrides [`GcsSide::on_frame`] to act around the daemon and passes frames on with
/// [`deliver`]).
pub trait GcsSide {
    /// The daemon behind this side.
    fn daemon(&mut self) -> &mut Daemon;

    /// A decoded or undecodable frame; returns the command the port must refuse, if any.
    fn on_frame(&mut self, wall: f64, frame: &Parsed, out: &mut Vec<Outgoing>) -> Option<Refusal> {
        deliver(self.daemon(), wall, frame, out)
    }
}

impl GcsSide for Daemon {
    fn daemon(&mut self) -> &mut Daemon {
        self
    }
}

/// `frame` to `daemon`: [`Daemon::on_gcs`] or [`Daemon::on_gcs_undecodable`].
pub fn deliver(
    daemon: &mut Daemon,
    wall: f64,
    frame: &Parsed,
    out: &mut Vec<Outgoing>,
) -> Option<Refusal> {
    match frame {
        Parsed::Frame(frame) => {
            daemon.on_gcs(wall, frame.into(), out);
            None
        }
        Parsed::Undecodable(raw) => daemon.on_gcs_undecodable(wall, raw, out),
    }
}

/// Periodic telemetry, which may be shed when a link falls behind (replies never are).
pub fn is_stream(message: &MavMessage) -> bool {
    matches!(
        message,
        MavMessage::GLOBAL_POSITION_INT(_)
            | MavMessage::VFR_HUD(_)
            | MavMessage::ALTITUDE(_)
            | MavMessage::NAMED_VALUE_FLOAT(_)
            | MavMessage::ATTITUDE(_)
            | MavMessage::SCALED_PRESSURE2(_)
            | MavMessage::BATTERY_STATUS(_)
    )
}

/// Told each decoded frame as MAVLink 2 bytes (for the tlog).
pub type Heard<'a> = dyn FnMut(&[u8]) + 'a;

/// The signing refusals of a link since they were last reported.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SigningReport {
    /// The link's total of refused frames.
    pub total: u64,
    /// "GCS1 sig refused 4: unsig 2 bad 1 replay 1" (fits STATUSTEXT's 50 characters).
    pub text: String,
}

/// One ground-station link's framing, signing and pacing.
#[derive(Debug)]
pub struct GcsPort {
    /// GCS1, GCS2, ...: also the link id of our signatures.
    number: u8,
    parser: FrameParser,
    encoder: FrameEncoder,
    /// Refusals of the verifier (keyed links) and the total last reported.
    rejects: Option<(RejectCounter, u64)>,
}

impl GcsPort {
    /// GCS link `number` (1..), whose frames come from `system_id`/`component_id`; unsigned.
    pub fn new(number: u8, system_id: u8, component_id: u8) -> GcsPort {
        GcsPort {
            number,
            parser: FrameParser::new(),
            encoder: FrameEncoder::new(system_id, component_id),
            rejects: None,
        }
    }

    /// The link checks signatures against `key` and signs what it sends (link id = its number),
    /// with timestamps from `clock`.
    pub fn with_signing(mut self, key: &SigningKey, clock: Clock) -> GcsPort {
        let verifier = Verifier::new(key.clone(), clock.clone());
        self.rejects = Some((verifier.rejects(), 0));
        self.parser.set_verifier(verifier);
        self.encoder
            .set_signer(Signer::new(key.clone(), self.number, clock));
        self
    }

    /// Bytes from the link: each whole frame goes to `side` (replies in `out`), and the raw
    /// answers to undecodable commands are appended to `wire`, to be sent on this link before
    /// `out`. `heard` gets every decoded frame as MAVLink 2 (for the tlog), delivered or not.
    pub fn receive(
        &mut self,
        wall: f64,
        bytes: &[u8],
        side: &mut impl GcsSide,
        out: &mut Vec<Outgoing>,
        wire: &mut Vec<u8>,
        mut heard: Option<&mut Heard>,
    ) {
        let keyed = self.rejects.is_some();
        self.parser.push(bytes);
        while let Some(parsed) = self.parser.next_parsed() {
            match &parsed {
                Parsed::Frame(frame) => {
                    if let Some(heard) = heard.as_mut() {
                        let mut raw = mavlink::MAVLinkV2MessageRaw::new();
                        raw.serialize_message(frame.header, &frame.message);
                        heard(raw.raw_bytes());
                    }
                    if !signing::reaches_daemon(keyed, frame.signed, &frame.message) {
                        continue;
                    }
                }
                Parsed::Undecodable(_) => {}
            }
            if let Some((command, sender)) = side.on_frame(wall, &parsed, out) {
                let unsupported = MavResult::MAV_RESULT_UNSUPPORTED as u8;
                self.encoder
                    .encode_raw_command_ack(command, unsupported, sender, wire);
            }
        }
    }

    /// Frames `message` into `bytes` (cleared first) with `backlog` frames already queued on the
    /// link. Returns whether to send it: `false` sheds it (telemetry on a link more than
    /// [`STREAM_BACKLOG`] behind), and then `bytes` holds it framed by a copy of the encoder, for
    /// the log only: a shed frame must not use up a sequence number, or the ground station
    /// counts the gap as lost frames.
    pub fn frame(&mut self, message: &MavMessage, backlog: usize, bytes: &mut Vec<u8>) -> bool {
        bytes.clear();
        let shed = backlog > STREAM_BACKLOG && is_stream(message);
        if shed {
            self.encoder.clone().encode(message, bytes);
        } else {
            self.encoder.encode(message, bytes);
        }
        !shed
    }

    /// The refusals of a keyed link, when they grew since the last report.
    pub fn signing_report(&mut self) -> Option<SigningReport> {
        let (counter, reported) = self.rejects.as_mut()?;
        let total = counter.total();
        if total == *reported {
            return None;
        }
        *reported = total;
        let text = format!(
            "GCS{} sig refused {total}: unsig {} bad {} replay {}",
            self.number,
            counter.get(Reject::Unsigned),
            counter.get(Reject::BadSignature),
            counter.get(Reject::Replay)
        );
        Some(SigningReport { total, text })
    }

    /// The sequence number the next frame sent will carry.
    pub fn next_sequence(&self) -> u8 {
        self.encoder.next_sequence()
    }

    /// What the link's parser has seen.
    pub fn parser_stats(&self) -> ParserStats {
        self.parser.stats()
    }

    /// Refusals by the signing verifier (keyed links).
    pub fn rejects(&self) -> Option<&RejectCounter> {
        self.rejects.as_ref().map(|(counter, _)| counter)
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use mavlink::dialects::ardupilotmega::{self as apm, MavCmd, MavType};

    use super::*;
    use crate::params::ParamStore;

    /// Records the decoded frames that reach the daemon, a real one (which decides on the
    /// undecodable).
    struct Recorder {
        seen: Vec<MavMessage>,
        daemon: Daemon,
    }

    impl GcsSide for Recorder {
        fn daemon(&mut self) -> &mut Daemon {
            &mut self.daemon
        }

        fn on_frame(
            &mut self,
            wall: f64,
            frame: &Parsed,
            out: &mut Vec<Outgoing>,
        ) -> Option<Refusal> {
            if let Parsed::Frame(f) = frame {
                self.seen.push(f.message.clone());
            }
            deliver(&mut self.daemon, wall, frame, out)
        }
    }

    fn recorder() -> Recorder {
        Recorder {
            seen: Vec::new(),
            daemon: Daemon::new(ParamStore::new(), 1.0),
        }
    }

    const KEY: SigningKey = SigningKey([9; 32]);

    fn clock() -> Clock {
        Arc::new(|| 1 << 40)
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            ..Default::default()
        })
    }

    fn arm() -> MavMessage {
        MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
            target_system: 1,
            target_component: 1,
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            param1: 1.0,
            ..Default::default()
        })
    }

    fn vfr_hud() -> MavMessage {
        MavMessage::VFR_HUD(apm::VFR_HUD_DATA::default())
    }

    /// The GCS's frame of `message`, signed with `signer` if given.
    fn from_gcs(message: &MavMessage, signer: Option<&mut Signer>) -> Vec<u8> {
        let mut bytes = Vec::new();
        FrameEncoder::new(255, 190).encode(message, &mut bytes);
        if let Some(signer) = signer {
            signer.sign(&mut bytes, 0);
        }
        bytes
    }

    /// A CRC-valid COMMAND_LONG of command id 65000 (not in the dialect) to `target`.
    fn unknown_command(target: u8, signer: Option<&mut Signer>) -> Vec<u8> {
        let mut bytes = from_gcs(
            &MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
                target_system: target,
                target_component: 1,
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                ..Default::default()
            }),
            None,
        );
        let len = usize::from(bytes[1]);
        bytes[10 + 28..10 + 30].copy_from_slice(&65000u16.to_le_bytes());
        let crc = mavlink::calculate_crc(
            &bytes[1..10 + len],
            <MavMessage as mavlink::Message>::extra_crc(76),
        );
        bytes[10 + len..12 + len].copy_from_slice(&crc.to_le_bytes());
        if let Some(signer) = signer {
            signer.sign(&mut bytes, 0);
        }
        bytes
    }

    fn parse(bytes: &[u8]) -> Vec<Parsed> {
        let mut parser = FrameParser::new();
        parser.push(bytes);
        std::iter::from_fn(|| parser.next_parsed()).collect()
    }

    fn receive(port: &mut GcsPort, side: &mut Recorder, bytes: &[u8]) -> (Vec<u8>, usize) {
        let (mut out, mut wire, mut heard) = (Vec::new(), Vec::new(), 0);
        let mut count = |_: &[u8]| heard += 1;
        port.receive(0.0, bytes, side, &mut out, &mut wire, Some(&mut count));
        (wire, heard)
    }

    #[test]
    fn sequence_numbers_count_the_frames_sent_and_not_the_shed() {
        let mut port = GcsPort::new(1, 1, 1);
        let mut bytes = Vec::new();
        let mut sequences = Vec::new();
        for (message, backlog, sent) in [
            (heartbeat(), 0, true),
            (vfr_hud(), STREAM_BACKLOG + 1, false),
            (vfr_hud(), STREAM_BACKLOG + 1, false),
            (heartbeat(), STREAM_BACKLOG + 1, true),
            (vfr_hud(), 0, true),
        ] {
            assert_eq!(
                port.frame(&message, backlog, &mut bytes),
                sent,
                "{message:?}"
            );
            match parse(&bytes).as_slice() {
                [Parsed::Frame(f)] => sequences.push(f.header.sequence),
                other => panic!("{other:?}"),
            }
        }
        // A shed frame is framed with the next number (for the log) but does not use it up.
        assert_eq!(sequences, [0, 1, 1, 1, 2]);
        assert_eq!(port.next_sequence(), 3);
    }

    #[test]
    fn only_telemetry_is_shed_and_only_behind_the_backlog() {
        let streams = [
            MavMessage::GLOBAL_POSITION_INT(Default::default()),
            vfr_hud(),
            MavMessage::ALTITUDE(Default::default()),
            MavMessage::NAMED_VALUE_FLOAT(Default::default()),
            MavMessage::ATTITUDE(Default::default()),
            MavMessage::SCALED_PRESSURE2(Default::default()),
            MavMessage::BATTERY_STATUS(Default::default()),
        ];
        let replies = [
            heartbeat(),
            MavMessage::COMMAND_ACK(Default::default()),
            MavMessage::PARAM_VALUE(Default::default()),
            MavMessage::STATUSTEXT(Default::default()),
            MavMessage::MISSION_ACK(Default::default()),
            MavMessage::MISSION_ITEM_INT(Default::default()),
        ];
        let mut port = GcsPort::new(1, 1, 1);
        let mut bytes = Vec::new();
        for m in &streams {
            assert!(
                port.frame(m, STREAM_BACKLOG, &mut bytes),
                "{m:?} at the backlog"
            );
            assert!(
                !port.frame(m, STREAM_BACKLOG + 1, &mut bytes),
                "{m:?} behind it"
            );
        }
        for m in &replies {
            assert!(port.frame(m, usize::MAX, &mut bytes), "{m:?} shed");
        }
    }

    #[test]
    fn a_keyed_link_delivers_signed_frames_and_counts_the_refused() {
        let mut port = GcsPort::new(1, 1, 1).with_signing(&KEY, clock());
        let mut side = recorder();
        let mut ours = Signer::new(KEY, 0, clock());
        let mut stranger = Signer::new(SigningKey([1; 32]), 0, clock());
        let read_only = MavMessage::PARAM_REQUEST_LIST(Default::default());
        let mut bytes = Vec::new();
        for (message, signer) in [
            (arm(), None),                  // refused: unsigned
            (arm(), Some(&mut stranger)),   // refused: bad signature
            (heartbeat(), None),            // passes, but does not reach the daemon
            (read_only.clone(), None),      // a display may watch
            (heartbeat(), Some(&mut ours)), // the operator
        ] {
            bytes.extend(from_gcs(&message, signer));
        }
        bytes.extend(from_gcs(&arm(), Some(&mut ours)));
        let (wire, heard) = receive(&mut port, &mut side, &bytes);
        assert!(wire.is_empty());
        assert_eq!(heard, 4, "every frame past the verifier is logged");
        assert_eq!(side.seen, [read_only, heartbeat(), arm()]);
        let report = port.signing_report().expect("refusals reported");
        assert_eq!(report.total, 2);
        assert_eq!(report.text, "GCS1 sig refused 2: unsig 1 bad 1 replay 0");
        assert_eq!(port.signing_report(), None, "reported once until it grows");
        // What the port sends is signed with its number as link id.
        port.frame(&heartbeat(), 0, &mut bytes);
        assert_ne!(bytes[2] & mavlink::consts::v2::IFLAG_SIGNED, 0);
        assert_eq!(bytes[bytes.len() - 13], 1, "link id");
    }

    #[test]
    fn an_unkeyed_link_delivers_everything_and_reports_nothing() {
        let mut port = GcsPort::new(1, 1, 1);
        let mut side = recorder();
        let mut bytes = from_gcs(&heartbeat(), None);
        bytes.extend(from_gcs(&arm(), None));
        receive(&mut port, &mut side, &bytes);
        assert_eq!(side.seen, [heartbeat(), arm()]);
        assert_eq!(port.signing_report(), None);
        assert!(port.rejects().is_none());
    }

    #[test]
    fn an_unknown_command_to_us_gets_a_raw_unsupported_ack_to_its_sender() {
        for keyed in [false, true] {
            let mut port = GcsPort::new(2, 1, 1);
            let mut signer = None;
            if keyed {
                port = port.with_signing(&KEY, clock());
                signer = Some(Signer::new(KEY, 0, clock()));
            }
            let mut side = recorder();
            let mut bytes = unknown_command(7, signer.as_mut());
            bytes.extend(unknown_command(1, signer.as_mut()));
            let (wire, heard) = receive(&mut port, &mut side, &bytes);
            assert_eq!(heard, 0, "undecodable frames are not logged as messages");
            assert!(side.seen.is_empty());
            let parsed = parse(&wire);
            let [Parsed::Undecodable(ack)] = parsed.as_slice() else {
                panic!("not one raw COMMAND_ACK: {parsed:?}");
            };
            assert_eq!(ack.message_id, 77, "COMMAND_ACK");
            let at = |i: usize| ack.payload.get(i).copied().unwrap_or(0);
            assert_eq!(u16::from_le_bytes([at(0), at(1)]), 65000);
            assert_eq!(at(2), MavResult::MAV_RESULT_UNSUPPORTED as u8);
            assert_eq!((at(8), at(9)), (255, 190), "to the sender");
            assert_eq!((ack.header.system_id, ack.header.component_id), (1, 1));
            assert_eq!(ack.header.sequence, 0);
            assert_eq!(port.next_sequence(), 1, "the ack uses a sequence number");
            assert_eq!(wire[2] & mavlink::consts::v2::IFLAG_SIGNED != 0, keyed);
        }
    }
}

//! MAVLink bytes in and out, without sockets: an incremental frame parser that takes arbitrary
//! chunks (v1 and v2 frames, partial frames buffered, garbage and bad checksums skipped), and a
//! MAVLink 2 encoder.

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};

/// Most bytes kept while waiting for the rest of a frame; beyond it the oldest bytes are dropped.
const MAX_BUFFER: usize = 64 * 1024;
const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const IFLAG_SIGNED: u8 = 0x01;

/// A frame taken off the wire. (Short-lived and moved once, so the size difference between the
/// variants is not worth a heap allocation per frame.)
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)]
pub enum Incoming {
    /// A frame of a known message with a valid checksum.
    Message(MavHeader, MavMessage, MavlinkVersion),
    /// COMMAND_LONG (76) or COMMAND_INT (75) whose command id the dialect does not know: we can
    /// still answer it UNSUPPORTED.
    UnknownCommand {
        /// Sender.
        header: MavHeader,
        /// Command id.
        command: u16,
        /// Addressed system.
        target_system: u8,
        /// Addressed component.
        target_component: u8,
    },
}

/// Incremental parser.
#[derive(Debug, Default, Clone)]
pub struct FrameParser {
    buf: Vec<u8>,
    /// Frames dropped for bad checksum or undecodable payload (for SYS_STATUS errors_comm).
    pub errors: u32,
}

impl FrameParser {
    /// Empty parser.
    pub fn new() -> Self {
        Self::default()
    }

    /// Drops buffered bytes (link closed).
    pub fn clear(&mut self) {
        self.buf.clear();
    }

    /// Adds received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
        if self.buf.len() > MAX_BUFFER {
            let excess = self.buf.len() - MAX_BUFFER;
            self.buf.drain(..excess);
        }
    }

    /// Next complete frame, or `None` when more bytes are needed.
    pub fn next_frame(&mut self) -> Option<Incoming> {
        loop {
            let start = self.buf.iter().position(|&b| b == STX_V1 || b == STX_V2);
            match start {
                None => {
                    self.buf.clear();
                    return None;
                }
                Some(s) if s > 0 => {
                    self.buf.drain(..s);
                }
                Some(_) => {}
            }
            match self.try_frame() {
                Step::NeedMore => return None,
                Step::Skip => {
                    self.errors = self.errors.wrapping_add(1);
                    self.buf.drain(..1);
                }
                Step::Ignore(len) => {
                    self.buf.drain(..len);
                }
                Step::Frame(len, incoming) => {
                    self.buf.drain(..len);
                    return Some(incoming);
                }
            }
        }
    }

    fn try_frame(&self) -> Step {
        let b = &self.buf;
        let v2 = b[0] == STX_V2;
        let header_len = if v2 { 10 } else { 6 };
        if b.len() < header_len {
            return Step::NeedMore;
        }
        let payload_len = b[1] as usize;
        let (sig_len, msgid, sysid, compid, seq) = if v2 {
            let incompat = b[2];
            if incompat & !IFLAG_SIGNED != 0 {
                return Step::Skip;
            }
            let sig = if incompat & IFLAG_SIGNED != 0 { 13 } else { 0 };
            let id = u32::from_le_bytes([b[7], b[8], b[9], 0]);
            (sig, id, b[5], b[6], b[4])
        } else {
            (0, u32::from(b[5]), b[3], b[4], b[2])
        };
        let total = header_len + payload_len + 2 + sig_len;
        if b.len() < total {
            return Step::NeedMore;
        }
        let extra = MavMessage::extra_crc(msgid);
        if extra == 0 && MavMessage::default_message_from_id(msgid).is_none() {
            // Unknown message: we cannot check the CRC, so treat the STX as noise and resync.
            return Step::Skip;
        }
        let crc_at = header_len + payload_len;
        let crc = mavlink::calculate_crc(&b[1..crc_at], extra);
        if crc != u16::from_le_bytes([b[crc_at], b[crc_at + 1]]) {
            return Step::Skip;
        }
        let header = MavHeader {
            system_id: u32::from(sysid),
            component_id: compid,
            sequence: seq,
        };
        let version = if v2 {
            MavlinkVersion::V2
        } else {
            MavlinkVersion::V1
        };
        let payload = &b[header_len..crc_at];
        match MavMessage::parse(version, msgid, payload) {
            Ok(msg) => Step::Frame(total, Incoming::Message(header, msg, version)),
            Err(_) => match raw_command(msgid, payload) {
                Some((command, target_system, target_component)) => Step::Frame(
                    total,
                    Incoming::UnknownCommand {
                        header,
                        command,
                        target_system,
                        target_component,
                    },
                ),
                // A valid frame whose fields the dialect refuses (bad enum value): ignore it.
                None => Step::Ignore(total),
            },
        }
    }
}

#[allow(clippy::large_enum_variant)]
enum Step {
    NeedMore,
    Skip,
    Ignore(usize),
    Frame(usize, Incoming),
}

/// Command id and target of a COMMAND_LONG / COMMAND_INT payload (zero-extended as MAVLink 2).
fn raw_command(msgid: u32, payload: &[u8]) -> Option<(u16, u8, u8)> {
    if msgid != 75 && msgid != 76 {
        return None;
    }
    let mut p = [0u8; 35];
    let n = payload.len().min(p.len());
    p[..n].copy_from_slice(&payload[..n]);
    // Both messages put command (u16), target_system, target_component at offset 28.
    Some((u16::from_le_bytes([p[28], p[29]]), p[30], p[31]))
}

/// MAVLink 2 encoder with its own sequence counter.
#[derive(Debug, Default, Clone)]
pub struct FrameWriter {
    seq: u8,
}

impl FrameWriter {
    /// New writer starting at sequence 0.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends one MAVLink 2 frame of `msg` from `sysid`/`compid` to `out`.
    pub fn write(&mut self, out: &mut Vec<u8>, sysid: u8, compid: u8, msg: &MavMessage) {
        let header = MavHeader {
            system_id: u32::from(sysid),
            component_id: compid,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(header, msg);
        out.extend_from_slice(raw.raw_bytes());
    }

    /// Counts a frame lost on the way (telemetry dropout): the sequence number still advances,
    /// as on a real link, so the receiver can see the loss.
    pub fn skip(&mut self) {
        self.seq = self.seq.wrapping_add(1);
    }

    /// Appends a COMMAND_ACK for a command id the dialect does not know (hand-encoded, since the
    /// typed COMMAND_ACK cannot carry an unknown MAV_CMD).
    #[allow(clippy::too_many_arguments)]
    pub fn write_raw_command_ack(
        &mut self,
        out: &mut Vec<u8>,
        sysid: u8,
        compid: u8,
        command: u16,
        result: u8,
        target_system: u8,
        target_component: u8,
    ) {
        let c = command.to_le_bytes();
        let mut payload = [
            c[0],
            c[1],
            result,
            0,
            0,
            0,
            0,
            0,
            target_system,
            target_component,
        ];
        // MAVLink 2 truncates trailing zero bytes but keeps at least one.
        let mut len = payload.len();
        while len > 1 && payload[len - 1] == 0 {
            len -= 1;
        }
        let payload = &mut payload[..len];
        let mut frame = Vec::with_capacity(12 + len);
        frame.extend_from_slice(&[STX_V2, len as u8, 0, 0, self.seq, sysid, compid, 77, 0, 0]);
        frame.extend_from_slice(payload);
        let crc = mavlink::calculate_crc(&frame[1..], MavMessage::extra_crc(77));
        frame.extend_from_slice(&crc.to_le_bytes());
        self.seq = self.seq.wrapping_add(1);
        out.extend_from_slice(&frame);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::HEARTBEAT_DATA;

    #[test]
    fn signed_frames_are_accepted_and_unknown_flags_skipped() {
        let mut out = Vec::new();
        FrameWriter::new().write(
            &mut out,
            255,
            190,
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        );
        let mut signed = out.clone();
        signed[2] = IFLAG_SIGNED;
        let n = signed.len();
        let crc = mavlink::calculate_crc(&signed[1..n - 2], MavMessage::extra_crc(0));
        signed[n - 2..].copy_from_slice(&crc.to_le_bytes());
        signed.extend_from_slice(&[0u8; 13]);
        let mut p = FrameParser::new();
        p.push(&signed);
        assert!(matches!(p.next_frame(), Some(Incoming::Message(..))));
        let mut odd = out.clone();
        odd[2] = 0x80;
        p.push(&odd);
        assert!(p.next_frame().is_none());
        assert!(p.errors > 0);
    }
}

//! MAVLink 2 message signing for ground-station links (<https://mavlink.io/en/guide/message_signing.html>).
//!
//! The signature itself is the mavlink crate's (`mav2-message-signing`:
//! [`MAVLinkV2MessageRaw::calculate_signature`], SHA-256 over key + frame + link id + timestamp,
//! first 6 bytes). The crate's own `SigningData` reads `SystemTime` inside and cannot be tested
//! deterministically, so the timestamp and replay bookkeeping live here, with an injected clock.
//!
//! # Policy (with a key configured)
//! - **Protected messages must be signed with our key**: COMMAND_LONG/INT, PARAM_SET,
//!   PARAM_EXT_SET, every MISSION_* message, SET_POSITION_TARGET_LOCAL_NED/GLOBAL_INT,
//!   SET_ATTITUDE_TARGET, MANUAL_CONTROL, RC_CHANNELS_OVERRIDE, SET_MODE and SETUP_SIGNING
//!   ([`requires_signature`]). Unsigned (including MAVLink 1) or wrongly signed ones are dropped
//!   before the daemon sees them and counted.
//! - **Any signed frame whose signature or timestamp does not verify is dropped**, whatever its
//!   type (mavlink.io: a bad signature is never accepted).
//! - **Unsigned HEARTBEAT and read-only requests** (PARAM_REQUEST_*, REQUEST_DATA_STREAM, ...)
//!   are accepted, so an unkeyed display can still watch. ArduPilot is stricter (with signing
//!   on it drops every unsigned frame but RADIO_STATUS, except on USB); we follow mavlink.io's
//!   allowance for chosen types. An unsigned heartbeat is not proof of the operator's presence,
//!   though: it does not keep the GCS-loss failsafe quiet ([`reaches_daemon`]).
//! - **Replays**: per stream `(link id, sysid, compid)` the timestamp must strictly increase. A
//!   new stream is accepted only if its timestamp is at most one minute behind our reference
//!   (the newest of the wall clock and every timestamp accepted or sent), as mavlink.io says.
//! - **Outgoing frames are signed** with our link id; the timestamp is the wall clock in 10 us
//!   units since 2015-01-01 00:00 UTC, and never goes backwards: each frame carries at least the
//!   previous one + 1, so a clock stepped back (NTP, a laptop resuming) does not make every
//!   later frame a "replay" at the ground station, the pitfall other GCSs hit.
//!
//! Key: 32 bytes, given as 64 hex digits or a file holding them (or 32 raw bytes), the same
//! secret pymavlink's `setup_signing(key)` takes.

use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use mavlink::consts::v2::{IFLAG_SIGNED, SIGNATURE_VALUE_SIZE};
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, Message};

/// Signing timestamps per second (10 us units).
pub const TICKS_PER_S: u64 = 100_000;
/// A new stream may start at most this far (one minute) behind our reference.
pub const NEW_STREAM_WINDOW: u64 = 60 * TICKS_PER_S;
/// 2015-01-01 00:00:00 UTC in Unix microseconds.
const EPOCH_2015_US: u64 = 1_420_070_400 * 1_000_000;
/// Link id + 6 timestamp bytes + 6 signature bytes.
pub use crate::SIGNATURE_LEN;
use crate::{CRC_LEN, V2_HEADER};

/// Message ids that must be signed when a key is configured.
pub fn requires_signature(msgid: u32) -> bool {
    matches!(
        msgid,
        11 // SET_MODE
        | 23 // PARAM_SET
        | 37..=41 // MISSION_REQUEST_PARTIAL_LIST, WRITE_PARTIAL_LIST, ITEM, REQUEST, SET_CURRENT
        | 42..=47 // MISSION_CURRENT, REQUEST_LIST, COUNT, CLEAR_ALL, ITEM_REACHED, ACK
        | 51 // MISSION_REQUEST_INT
        | 69 // MANUAL_CONTROL
        | 70 // RC_CHANNELS_OVERRIDE
        | 73 // MISSION_ITEM_INT
        | 75 | 76 // COMMAND_INT, COMMAND_LONG
        | 82 // SET_ATTITUDE_TARGET
        | 84 | 86 // SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT
        | 256 // SETUP_SIGNING
        | 323 // PARAM_EXT_SET
    )
}

/// Whether a frame that passed the parser (and its verifier) is handed to the daemon. With a key
/// configured, only a signed HEARTBEAT counts as the operator's ground station being there:
/// anyone on the link can send an unsigned one, and it must not hold off the GCS-loss failsafe.
/// The frame still passes the parser (an unkeyed display may watch); the daemon just does not
/// see it.
pub fn reaches_daemon(key_configured: bool, signed: bool, message: &MavMessage) -> bool {
    signed || !key_configured || !matches!(message, MavMessage::HEARTBEAT(_))
}

/// Unix microseconds -> signing timestamp (10 us since 2015-01-01 UTC; 0 before that).
pub fn timestamp_from_unix_us(unix_us: u64) -> u64 {
    unix_us.saturating_sub(EPOCH_2015_US) / 10
}

/// The wall clock as a signing timestamp (the shell's clock; the logic takes a [`Clock`]).
pub fn wall_timestamp() -> u64 {
    let us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64);
    timestamp_from_unix_us(us)
}

/// A source of signing timestamps (the wall clock in the daemon, a fake in tests).
pub type Clock = Arc<dyn Fn() -> u64 + Send + Sync>;

/// The wall clock as a [`Clock`].
pub fn wall_clock() -> Clock {
    Arc::new(wall_timestamp)
}

/// A 32-byte secret key.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey(pub [u8; 32]);

impl fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SigningKey(..)")
    }
}

impl SigningKey {
    /// Parses 64 hex digits.
    pub fn from_hex(text: &str) -> Result<Self, String> {
        let text = text.trim();
        if text.len() != 64 || !text.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err("a signing key is 64 hex digits (32 bytes)".to_string());
        }
        let mut key = [0u8; 32];
        for (i, k) in key.iter_mut().enumerate() {
            *k = u8::from_str_radix(&text[2 * i..2 * i + 2], 16)
                .map_err(|_| "a signing key is 64 hex digits (32 bytes)".to_string())?;
        }
        Ok(Self(key))
    }

    /// `HEX64`, or a file holding 64 hex digits or exactly 32 raw bytes.
    pub fn from_arg(arg: &str) -> Result<Self, String> {
        if let Ok(key) = Self::from_hex(arg) {
            return Ok(key);
        }
        let bytes = std::fs::read(arg).map_err(|e| {
            format!("signing key {arg:?}: neither 64 hex digits nor a readable file ({e})")
        })?;
        if let Ok(text) = std::str::from_utf8(&bytes) {
            if let Ok(key) = Self::from_hex(text) {
                return Ok(key);
            }
        }
        <[u8; 32]>::try_from(bytes.as_slice())
            .map(Self)
            .map_err(|_| format!("signing key file {arg}: want 64 hex digits or 32 raw bytes"))
    }
}

/// Why a frame was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reject {
    /// A protected message without a signature (or MAVLink 1).
    Unsigned,
    /// The signature does not match our key.
    BadSignature,
    /// Timestamp not newer than the stream's last, or a new stream too far in the past.
    Replay,
}

/// Counts refused frames; clones share the counts (the parser's copy and the shell's).
#[derive(Debug, Clone, Default)]
pub struct RejectCounter(Arc<[AtomicU64; 3]>);

impl RejectCounter {
    fn add(&self, why: Reject) {
        self.0[why as usize].fetch_add(1, Ordering::Relaxed);
    }
    /// Refusals of one kind.
    pub fn get(&self, why: Reject) -> u64 {
        self.0[why as usize].load(Ordering::Relaxed)
    }
    /// All refusals.
    pub fn total(&self) -> u64 {
        self.0.iter().map(|c| c.load(Ordering::Relaxed)).sum()
    }
}

/// Verifies incoming frames of one link (see the module doc for the policy).
#[derive(Clone)]
pub struct Verifier {
    key: SigningKey,
    clock: Clock,
    /// Newest timestamp accepted (or seen from our own signer, via [`Verifier::observe`]).
    reference: u64,
    /// Last timestamp per stream (ordered, not hashed: no random seed, so a fuzzing run's
    /// coverage does not change with the process).
    streams: std::collections::BTreeMap<(u8, u8, u8), u64>,
    rejects: RejectCounter,
}

impl fmt::Debug for Verifier {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Verifier")
            .field("reference", &self.reference)
            .field("streams", &self.streams.len())
            .field("rejects", &self.rejects.total())
            .finish()
    }
}

impl Verifier {
    pub fn new(key: SigningKey, clock: Clock) -> Self {
        Self {
            key,
            clock,
            reference: 0,
            streams: Default::default(),
            rejects: RejectCounter::default(),
        }
    }

    /// The shared refusal counter.
    pub fn rejects(&self) -> RejectCounter {
        self.rejects.clone()
    }

    /// Raises the reference timestamp (e.g. to what we last sent).
    pub fn observe(&mut self, timestamp: u64) {
        self.reference = self.reference.max(timestamp);
    }

    /// Judges one whole CRC-valid frame (`frame` = header .. signature) of message `msgid`;
    /// counts a refusal.
    pub fn check(&mut self, frame: &[u8], msgid: u32) -> Result<(), Reject> {
        let result = self.judge(frame, msgid);
        if let Err(why) = result {
            self.rejects.add(why);
        }
        result
    }

    fn judge(&mut self, frame: &[u8], msgid: u32) -> Result<(), Reject> {
        let signed = frame.first() == Some(&mavlink::MAV_STX_V2)
            && frame.get(2).is_some_and(|f| f & IFLAG_SIGNED != 0);
        if !signed {
            return if requires_signature(msgid) {
                Err(Reject::Unsigned)
            } else {
                Ok(())
            };
        }
        if frame.len() < V2_HEADER + CRC_LEN + SIGNATURE_LEN
            || frame.len() > mavlink::consts::MAX_FRAME_SIZE
        {
            return Err(Reject::BadSignature);
        }
        let sig_at = frame.len() - SIGNATURE_LEN;
        let link_id = frame[sig_at];
        let mut ts = [0u8; 8];
        ts[..6].copy_from_slice(&frame[sig_at + 1..sig_at + 7]);
        let timestamp = u64::from_le_bytes(ts);
        let want = signature_of(&self.key, frame);
        // Constant-time compare.
        let diff = want
            .iter()
            .zip(&frame[sig_at + 7..])
            .fold(0u8, |d, (a, b)| d | (a ^ b));
        if diff != 0 {
            return Err(Reject::BadSignature);
        }
        self.reference = self.reference.max((self.clock)());
        let stream = (link_id, frame[5], frame[6]);
        match self.streams.get(&stream) {
            Some(&last) if timestamp <= last => return Err(Reject::Replay),
            None if timestamp + NEW_STREAM_WINDOW < self.reference => return Err(Reject::Replay),
            _ => {}
        }
        self.streams.insert(stream, timestamp);
        self.reference = self.reference.max(timestamp);
        Ok(())
    }
}

/// The 6-byte signature of a signed frame (its link id and timestamp already in place).
fn signature_of(key: &SigningKey, frame: &[u8]) -> [u8; SIGNATURE_VALUE_SIZE] {
    let mut buf = [0u8; mavlink::consts::MAX_FRAME_SIZE];
    let n = frame.len().min(buf.len());
    buf[..n].copy_from_slice(&frame[..n]);
    let raw = MAVLinkV2MessageRaw::from_bytes_unparsed(buf);
    let mut sig = [0u8; SIGNATURE_VALUE_SIZE];
    raw.calculate_signature(&key.0, &mut sig);
    sig
}

/// Signs outgoing frames of one link.
#[derive(Clone)]
pub struct Signer {
    key: SigningKey,
    link_id: u8,
    clock: Clock,
    last: u64,
}

impl fmt::Debug for Signer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Signer")
            .field("link_id", &self.link_id)
            .field("last", &self.last)
            .finish()
    }
}

impl Signer {
    pub fn new(key: SigningKey, link_id: u8, clock: Clock) -> Self {
        Self {
            key,
            link_id,
            clock,
            last: 0,
        }
    }

    /// The next timestamp: the clock, but always above the previous one.
    pub fn next_timestamp(&mut self) -> u64 {
        let now = (self.clock)();
        self.last = now.max(self.last + 1);
        self.last
    }

    /// The timestamp of the last signed frame.
    pub fn last_timestamp(&self) -> u64 {
        self.last
    }

    /// Signs the unsigned MAVLink 2 frame at `out[start..]` in place: sets the signed flag,
    /// recomputes the CRC and appends link id, timestamp and signature. Frames that are not
    /// an unsigned MAVLink 2 frame are left alone.
    pub fn sign(&mut self, out: &mut Vec<u8>, start: usize) {
        let frame = &out[start..];
        if frame.first() != Some(&mavlink::MAV_STX_V2)
            || crate::frame_len(frame) != Some(frame.len())
            || frame[2] & IFLAG_SIGNED != 0
        {
            return;
        }
        let msgid = u32::from_le_bytes([frame[7], frame[8], frame[9], 0]);
        out[start + 2] |= IFLAG_SIGNED;
        let crc_at = out.len() - CRC_LEN;
        let crc = mavlink::calculate_crc(&out[start + 1..crc_at], MavMessage::extra_crc(msgid));
        out[crc_at..].copy_from_slice(&crc.to_le_bytes());
        out.push(self.link_id);
        let ts = self.next_timestamp().to_le_bytes();
        out.extend_from_slice(&ts[..6]);
        out.extend_from_slice(&[0u8; SIGNATURE_VALUE_SIZE]);
        let sig = signature_of(&self.key, &out[start..]);
        let n = out.len();
        out[n - SIGNATURE_VALUE_SIZE..].copy_from_slice(&sig);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::FrameEncoder;
    use mavlink::dialects::ardupilotmega as apm;
    use std::sync::atomic::AtomicU64;

    fn key(b: u8) -> SigningKey {
        SigningKey([b; 32])
    }

    fn fake_clock(start: u64) -> (Arc<AtomicU64>, Clock) {
        let t = Arc::new(AtomicU64::new(start));
        let c = t.clone();
        (t, Arc::new(move || c.load(Ordering::Relaxed)))
    }

    fn param_set() -> MavMessage {
        MavMessage::PARAM_SET(apm::PARAM_SET_DATA {
            param_value: 1.0,
            target_system: 1,
            target_component: 1,
            param_id: mavlink::types::CharArray::from("MPC_N"),
            param_type: apm::MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    }

    fn frame(msg: &MavMessage, signer: Option<&mut Signer>) -> Vec<u8> {
        let mut enc = FrameEncoder::new(255, 190);
        let mut out = Vec::new();
        enc.encode(msg, &mut out);
        if let Some(s) = signer {
            s.sign(&mut out, 0);
        }
        out
    }

    #[test]
    fn timestamps_count_10us_since_2015() {
        assert_eq!(timestamp_from_unix_us(EPOCH_2015_US), 0);
        assert_eq!(
            timestamp_from_unix_us(EPOCH_2015_US + 1_000_000),
            TICKS_PER_S
        );
        assert_eq!(timestamp_from_unix_us(0), 0);
    }

    #[test]
    fn keys_parse_from_hex_and_refuse_junk() {
        let hex = "00".repeat(31) + "ff";
        assert_eq!(SigningKey::from_hex(&hex).unwrap().0[31], 0xff);
        assert!(SigningKey::from_hex("abc").is_err());
        assert!(SigningKey::from_arg("/nonexistent/key").is_err());
    }

    #[test]
    fn signed_frames_verify_and_decode_in_our_parser() {
        let (_, clock) = fake_clock(1_000 * TICKS_PER_S);
        let mut signer = Signer::new(key(7), 3, clock.clone());
        let bytes = frame(&param_set(), Some(&mut signer));
        let mut v = Verifier::new(key(7), clock);
        assert_eq!(v.check(&bytes, 23), Ok(()));
        let mut parser = crate::FrameParser::new();
        parser.push(&bytes);
        let f = parser.next_frame().expect("decodes");
        assert!(f.signed);
        assert_eq!(f.message, param_set());
    }

    #[test]
    fn unsigned_protected_wrong_key_and_replays_are_refused() {
        let (t, clock) = fake_clock(1_000 * TICKS_PER_S);
        let mut v = Verifier::new(key(7), clock.clone());
        let counter = v.rejects();
        // Unsigned: protected refused, heartbeat accepted.
        assert_eq!(
            v.check(&frame(&param_set(), None), 23),
            Err(Reject::Unsigned)
        );
        let hb = MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA::default());
        assert_eq!(v.check(&frame(&hb, None), 0), Ok(()));
        // Wrong key: refused even for a heartbeat.
        let mut wrong = Signer::new(key(8), 0, clock.clone());
        assert_eq!(
            v.check(&frame(&param_set(), Some(&mut wrong)), 23),
            Err(Reject::BadSignature)
        );
        assert_eq!(
            v.check(&frame(&hb, Some(&mut wrong)), 0),
            Err(Reject::BadSignature)
        );
        // A flipped payload bit behind a valid-looking signature.
        let mut good = Signer::new(key(7), 0, clock.clone());
        let mut tampered = frame(&param_set(), Some(&mut good));
        tampered[12] ^= 1;
        assert_eq!(v.check(&tampered, 23), Err(Reject::BadSignature));
        // Replay: the same frame twice; then an older one.
        let a = frame(&param_set(), Some(&mut good));
        let b = frame(&param_set(), Some(&mut good));
        assert_eq!(v.check(&b, 23), Ok(()));
        assert_eq!(v.check(&b, 23), Err(Reject::Replay));
        assert_eq!(v.check(&a, 23), Err(Reject::Replay));
        // A new stream (other link id) more than a minute old is refused; within it accepted.
        t.store(2_000 * TICKS_PER_S, Ordering::Relaxed);
        let (_, old_clock) = fake_clock(2_000 * TICKS_PER_S - NEW_STREAM_WINDOW - 10);
        let mut old = Signer::new(key(7), 5, old_clock);
        assert_eq!(
            v.check(&frame(&param_set(), Some(&mut old)), 23),
            Err(Reject::Replay)
        );
        let (_, recent_clock) = fake_clock(2_000 * TICKS_PER_S - NEW_STREAM_WINDOW / 2);
        let mut recent = Signer::new(key(7), 6, recent_clock);
        assert_eq!(v.check(&frame(&param_set(), Some(&mut recent)), 23), Ok(()));
        assert_eq!(counter.get(Reject::Unsigned), 1);
        assert_eq!(counter.get(Reject::BadSignature), 3);
        assert_eq!(counter.get(Reject::Replay), 3);
        assert_eq!(counter.total(), 7);
    }

    #[test]
    fn outgoing_timestamps_follow_the_clock_and_survive_a_step_back() {
        let (t, clock) = fake_clock(5_000 * TICKS_PER_S);
        let mut s = Signer::new(key(1), 0, clock.clone());
        let a = s.next_timestamp();
        assert_eq!(a, 5_000 * TICKS_PER_S);
        t.store(5_001 * TICKS_PER_S, Ordering::Relaxed);
        assert_eq!(s.next_timestamp(), 5_001 * TICKS_PER_S);
        // The same instant twice still increases.
        assert_eq!(s.next_timestamp(), 5_001 * TICKS_PER_S + 1);
        // The clock steps back an hour: frames keep increasing and a receiver keeps accepting.
        t.store(1_401 * TICKS_PER_S, Ordering::Relaxed);
        let mut v = Verifier::new(key(1), clock.clone());
        let mut prev = 0;
        for _ in 0..5 {
            let f = frame(&param_set(), Some(&mut s));
            assert_eq!(v.check(&f, 23), Ok(()));
            assert!(s.last_timestamp() > prev);
            prev = s.last_timestamp();
        }
        assert!(prev > 5_001 * TICKS_PER_S);
        // The clock catches up: the wall clock again.
        t.store(9_000 * TICKS_PER_S, Ordering::Relaxed);
        assert_eq!(s.next_timestamp(), 9_000 * TICKS_PER_S);
    }

    #[test]
    fn requires_signature_covers_commands_and_spares_heartbeat() {
        for id in [11, 23, 39, 44, 45, 51, 69, 73, 75, 76, 84, 86] {
            assert!(requires_signature(id), "{id}");
        }
        for id in [0, 20, 21, 66, 109, 166] {
            assert!(!requires_signature(id), "{id}");
        }
    }
}

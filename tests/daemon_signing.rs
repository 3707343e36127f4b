//! MAVLink 2 signing on the GCS links (issue 6, item 3): the parser/encoder hooks with
//! `depthpilot_link::signing`, the CLI key option, and the real binary against pymavlink's signing.

mod common;

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use common::{run_python, DaemonProcess};
use depthpilot_link::signing::{Clock, Reject, Signer, SigningKey, Verifier, TICKS_PER_S};
use depthpilot_link::{FrameEncoder, FrameParser};
use mavlink::dialects::ardupilotmega::{self as apm, MavMessage};

const KEY_HEX: &str = "0f1e2d3c4b5a69788796a5b4c3d2e1f00112233445566778899aabbccddeeff0";

fn clock_at(t: &Arc<AtomicU64>) -> Clock {
    let t = t.clone();
    Arc::new(move || t.load(Ordering::Relaxed))
}

fn arm() -> MavMessage {
    MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
        target_system: 1,
        target_component: 1,
        command: apm::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 1.0,
        ..Default::default()
    })
}

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA::default())
}

/// What a signing parser lets through of `bytes`.
fn passed(parser: &mut FrameParser, bytes: &[u8]) -> Vec<MavMessage> {
    parser.push(bytes);
    parser.by_ref().map(|f| f.message).collect()
}

#[test]
fn parser_drops_unsigned_commands_bad_keys_and_replays_and_counts_them() {
    let key = SigningKey::from_hex(KEY_HEX).unwrap();
    let t = Arc::new(AtomicU64::new(300_000_000 * TICKS_PER_S / 1000));
    let verifier = Verifier::new(key.clone(), clock_at(&t));
    let rejects = verifier.rejects();
    let mut parser = FrameParser::new();
    parser.set_verifier(verifier);

    let mut plain = FrameEncoder::new(255, 190);
    let mut gcs = FrameEncoder::new(255, 190);
    gcs.set_signer(Signer::new(key.clone(), 2, clock_at(&t)));
    let mut intruder = FrameEncoder::new(255, 190);
    intruder.set_signer(Signer::new(SigningKey([9; 32]), 2, clock_at(&t)));

    let mut bytes = Vec::new();
    // Unsigned heartbeat passes; unsigned command does not.
    plain.encode(&heartbeat(), &mut bytes);
    plain.encode(&arm(), &mut bytes);
    assert_eq!(passed(&mut parser, &bytes), vec![heartbeat()]);
    // Signed with our key passes; the same bytes again (a replay) do not.
    bytes.clear();
    gcs.encode(&arm(), &mut bytes);
    let signed = bytes.clone();
    assert_eq!(passed(&mut parser, &signed), vec![arm()]);
    assert!(passed(&mut parser, &signed).is_empty(), "replay refused");
    // The wrong key is refused; the frame after it still decodes.
    bytes.clear();
    intruder.encode(&arm(), &mut bytes);
    gcs.encode(&heartbeat(), &mut bytes);
    assert_eq!(passed(&mut parser, &bytes), vec![heartbeat()]);
    // Raw COMMAND_ACKs (unknown command ids) are signed too and verify.
    bytes.clear();
    gcs.encode_raw_command_ack(65_000, 3, (255, 190), &mut bytes);
    parser.push(&bytes);
    assert!(matches!(
        parser.next_parsed(),
        Some(depthpilot_link::Parsed::Undecodable(_))
    ));

    assert_eq!(rejects.get(Reject::Unsigned), 1);
    assert_eq!(rejects.get(Reject::Replay), 1);
    assert_eq!(rejects.get(Reject::BadSignature), 1);
    assert_eq!(parser.stats().signing_rejects, 3);
    assert_eq!(parser.stats().crc_errors, 0);
}

#[test]
fn a_clock_stepped_back_keeps_the_daemons_frames_acceptable() {
    let key = SigningKey([3; 32]);
    let ours = Arc::new(AtomicU64::new(400_000 * TICKS_PER_S));
    let theirs = Arc::new(AtomicU64::new(400_000 * TICKS_PER_S));
    let mut enc = FrameEncoder::new(1, 1);
    enc.set_signer(Signer::new(key.clone(), 1, clock_at(&ours)));
    let mut gcs_parser = FrameParser::new();
    gcs_parser.set_verifier(Verifier::new(key, clock_at(&theirs)));
    let mut n = 0;
    for step in 0..20u64 {
        // Our clock jumps back 10 minutes half-way (NTP correction).
        let back = if step >= 10 { 600 * TICKS_PER_S } else { 0 };
        ours.store(
            400_000 * TICKS_PER_S + step * TICKS_PER_S - back,
            Ordering::Relaxed,
        );
        theirs.store(
            400_000 * TICKS_PER_S + step * TICKS_PER_S,
            Ordering::Relaxed,
        );
        let mut bytes = Vec::new();
        enc.encode(&heartbeat(), &mut bytes);
        n += passed(&mut gcs_parser, &bytes).len();
    }
    assert_eq!(n, 20, "every frame accepted across the step back");
    assert_eq!(gcs_parser.stats().signing_rejects, 0);
}

#[test]
fn a_bad_key_is_refused_with_exit_2() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_depthpilot"))
        .args(["run", "--no-state", "--quiet", "--signing-key", "abc123"])
        .output()
        .expect("run depthpilot");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("signing key"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "one-line error: {err}");
}

#[test]
fn pymavlink_signing_client_against_the_daemon() {
    let mut daemon = DaemonProcess::start(
        "tcpin:127.0.0.1:0",
        &[
            "--vehicle",
            "sim:",
            "--speedup",
            "5",
            "--no-state",
            "--signing-key",
            KEY_HEX,
        ],
    );
    let (ok, output) = run_python(
        "daemon_signing.py",
        &["--url", &daemon.url(), "--key", KEY_HEX],
    );
    println!("{output}");
    assert!(ok, "daemon_signing.py failed:\n{output}");
    assert_eq!(daemon.terminate(), Some(0));
}

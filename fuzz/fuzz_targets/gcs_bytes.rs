//! Arbitrary bytes on a GCS link: through the link's `FrameParser` (with a signing `Verifier` on
//! some inputs) into the daemon flying the simulator, every frame routed as src/run.rs routes it,
//! with simulated time passing between chunks; the invariants of `depthpilot_fuzz::Harness`
//! are checked after every frame and every tick, and at the end our GCS keeps talking and the
//! daemon must still heartbeat and have acknowledged every command.
//!
//! Input: byte 0 picks the start (bits 0-1: cold, idle, flying), signing (bit 2) and the chunk
//! size (bits 3-7: 1 + 16 n bytes, larger for inputs over 256 chunks); the rest is the link's byte stream.
#![no_main]

use depthpilot_fuzz::{Harness, Start};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&flags, bytes)) = data.split_first() else {
        return;
    };
    let start = match flags & 3 {
        0 => Start::Cold,
        1 | 3 => Start::Idle,
        _ => Start::Flying,
    };
    let signing = flags & 4 != 0;
    // At most 256 chunks (about 5 s of simulated time), so long inputs stay fast.
    let chunk = (1 + usize::from(flags >> 3) * 16).max(bytes.len().div_ceil(256));
    let mut h = Harness::new(start, signing, 1);
    for piece in bytes.chunks(chunk) {
        h.push(piece);
        h.advance(0.02);
    }
    h.finish();
    if std::env::var_os("DEPTHPILOT_FUZZ_VERBOSE").is_some() {
        eprintln!(
            "{} frames delivered, mode {:?}",
            h.delivered,
            h.rig.daemon.mode()
        );
    }
});

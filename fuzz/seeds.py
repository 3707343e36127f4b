#!/usr/bin/env python3
"""Writes the committed seed inputs of the fuzz targets (fuzz/seeds/<target>/).

gcs_frames: a few deterministic pseudo-random inputs of 0.5-4 KB, which `arbitrary` decodes into
long step sequences at once (libFuzzer would otherwise start from tiny inputs of one step).

gcs_bytes:
Each seed is one flags byte (see fuzz_targets/gcs_bytes.rs: bits 0-1 start, bit 2 signing,
bits 3-7 chunk size) and a byte stream of valid MAVLink 2 frames from our GCS (255/190): the
conversations a ground station has with the daemon (parameters, commands, modes, depth targets,
pilot input, mission upload and download), plain and signed with the fuzz key, so libFuzzer starts
from frames that pass the CRC (and the signature) and mutates from there.

Usage: fuzz/seeds.py [SEEDS_DIR]  (needs pymavlink; tests/python/setup_venv.sh provides it)
"""

import os
import random
import sys

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

KEY = bytes([0x5A] * 32)
# Harness signing clock at simulated time 0 (CLOCK_BASE in fuzz/src/lib.rs): 10 us ticks.
CLOCK_BASE = 347_068_800 * 100_000
US = 1


class Sink:
    def __init__(self):
        self.buf = bytearray()

    def write(self, b):
        self.buf += b


def link(signing):
    sink = Sink()
    m = mav.MAVLink(sink, srcSystem=255, srcComponent=190)
    m.robust_parsing = True
    if signing:
        m.signing.secret_key = KEY
        m.signing.link_id = 0
        m.signing.timestamp = CLOCK_BASE + 1
        m.signing.sign_outgoing = True
    return m, sink


def name(s):
    return s.encode()


def conversations(m):
    hb = lambda: m.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
    cmd = lambda c, *p: m.command_long_send(US, 1, c, 0, *(list(p) + [0.0] * (7 - len(p))))
    yield "params", lambda: (
        hb(),
        m.param_request_list_send(US, 1),
        m.param_request_read_send(US, 1, name("REF_LOOKAHEAD_N"), -1),
        m.param_request_read_send(US, 1, b"", 3),
        m.param_set_send(US, 1, name("DP_MAX_DEPTH"), 8.0, mav.MAV_PARAM_TYPE_REAL32),
        m.param_set_send(US, 1, name("FS_GCS_ENABLE"), 4.0, mav.MAV_PARAM_TYPE_INT32),
        m.param_set_send(US, 1, name("SYSID_MYGCS"), 254.0, mav.MAV_PARAM_TYPE_INT32),
        m.param_set_send(US, 1, name("NOT_A_PARAM"), 1.0, mav.MAV_PARAM_TYPE_REAL32),
        m.param_set_send(US, 0, name("MPC_ALPHA_MODE"), float("nan"), mav.MAV_PARAM_TYPE_REAL32),
    )
    yield "commands", lambda: (
        hb(),
        cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0),
        cmd(mav.MAV_CMD_DO_SET_MODE, 1.0, 2.0),
        cmd(mav.MAV_CMD_REQUEST_MESSAGE, 148.0),
        cmd(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 100000.0),
        cmd(mav.MAV_CMD_DO_CHANGE_ALTITUDE, -1.5, float(mav.MAV_FRAME_GLOBAL_RELATIVE_ALT)),
        cmd(mav.MAV_CMD_DO_SET_MISSION_CURRENT, 2.0),
        cmd(mav.MAV_CMD_MISSION_START),
        cmd(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH),
        cmd(62001),
        m.command_int_send(US, 1, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_DO_CHANGE_ALTITUDE, 0, 0,
                           -1.0, 0, 0, 0, 0, 0, 0),
        cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0),
    )
    yield "modes", lambda: (
        hb(),
        m.set_mode_send(US, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 2),
        m.set_position_target_global_int_send(0, US, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, 0b110111111000,
                                              0, 0, -1.2, 0, 0, 0, 0, 0, 0, 0, 0),
        m.set_position_target_local_ned_send(0, US, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111111011,
                                             0, 0, 0.8, 0, 0, 0, 0, 0, 0, 0, 0),
        m.set_mode_send(US, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 19),
        m.manual_control_send(US, 100, -200, 700, 0, 0),
        m.set_mode_send(US, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 9),
        m.file_transfer_protocol_send(0, US, 1, [0] * 251),
    )

    def upload():
        hb()
        m.mission_count_send(US, 1, 4, mav.MAV_MISSION_TYPE_MISSION)
        m.mission_item_int_send(US, 1, 0, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 0, 0, 0)
        m.mission_item_int_send(US, 1, 1, mav.MAV_FRAME_MISSION, mav.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 1, 0.1, -1, 0, 0, 0, 0)
        m.mission_item_int_send(US, 1, 2, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                5.0, 0, 0, 0, 0, 0, -1.0)
        m.mission_item_send(US, 1, 3, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_CMD_NAV_LOITER_TIME, 0, 1,
                            3.0, 0, 0, 0, 0, 0, -1.5)
        m.mission_ack_send(US, 1, mav.MAV_MISSION_ACCEPTED)
        m.mission_set_current_send(US, 1, 2)
        m.mission_request_list_send(US, 1)
        m.mission_request_int_send(US, 1, 0)
        m.mission_request_send(US, 1, 1)
        m.mission_ack_send(US, 1, mav.MAV_MISSION_ACCEPTED)
        m.mission_clear_all_send(US, 1)

    yield "mission", upload

    # Regression (fuzz finding): SYSID_THISMAV applies at restart, so a command to the booted
    # sysid must still be acknowledged after a GCS sets it.
    yield "regression-sysid-thismav", lambda: (
        m.param_set_send(US, 1, name("SYSID_THISMAV"), 5.0, mav.MAV_PARAM_TYPE_INT32),
        m.command_long_send(US, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0),
    )


def main():
    seeds = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "seeds")
    frames = os.path.join(seeds, "gcs_frames")
    os.makedirs(frames, exist_ok=True)
    rng = random.Random(0x6470)
    for i, size in enumerate((512, 1024, 1536, 2048, 3072, 4096)):
        with open(os.path.join(frames, f"random-{i}"), "wb") as f:
            f.write(bytes(rng.randrange(256) for _ in range(size)))
    out = os.path.join(seeds, "gcs_bytes")
    os.makedirs(out, exist_ok=True)
    for signing in (False, True):
        for start in (1, 2):
            m, sink = link(signing)
            for label, talk in conversations(m):
                if label.startswith("regression") and (signing or start != 1):
                    continue
                sink.buf.clear()
                talk()
                flags = start | (4 if signing else 0) | (2 << 3)
                if label.startswith("regression"):
                    path = os.path.join(out, label)
                else:
                    suffix = ("-flying" if start == 2 else "-idle") + ("-signed" if signing else "")
                    path = os.path.join(out, label + suffix)
                with open(path, "wb") as f:
                    f.write(bytes([flags]) + bytes(sink.buf))


if __name__ == "__main__":
    main()

"""The run logs of `depthpilot run --log-dir DIR`, read by the tools users read them with.

    read_tlog.py fly   --url URL --target D --seconds S --speedup X
        a short pymavlink flight: GUIDED, arm, a depth target D, S simulated seconds of it.
    read_tlog.py check --dir DIR --target D [--killed]
        both tlogs through pymavlink (and a record-by-record walk of the format) and the step CSV.

`check` without --killed is for a daemon stopped with SIGTERM: the logs are complete; the .tlog
holds what the ground station saw and replays as one vehicle (the mode changes once, no duplicate
GLOBAL_POSITION_INT); the .vehicle.tlog holds the vehicle link and ends with the neutral
MANUAL_CONTROL of the shutdown; the CSV has
one row per control step and its GUIDED rows track the target. With --killed (SIGKILL) only what
was flushed is required: every tlog record but a truncated last one is whole and parses, every CSV
line but possibly the last is complete.
"""

import argparse
import csv
import glob
import io
import os
import statistics
import struct
import sys
import time

from dp_client import Client, Failure, check, main_guard, mavlink

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

HEADER = "t,depth,speed,z_d,z_ref,u,alpha,n,solve_us,mode"
MODES = {"MANUAL", "ALT_HOLD", "GUIDED", "AUTO", "SURFACE"}
TC = 0.02  # the daemon's default MPC_TC
SAMPLE_PERIOD = 1.0 / 50.0  # DEPTH_RATE default
NEUTRAL_Z = 500


# ---- fly ------------------------------------------------------------------------------------
def fly(args):
    client = Client(args.url)
    try:
        check(client.set_mode("GUIDED") == mavlink.MAV_RESULT_ACCEPTED, "GUIDED accepted")
        check(client.arm() == mavlink.MAV_RESULT_ACCEPTED, "armed")
        client.depth_target_global(args.target)
        client.wait(lambda: client.value("DP_ZD") is not None and abs(client.value("DP_ZD") - args.target) < 1e-3, 5, "target taken")
        time.sleep(args.seconds / args.speedup)
        depth = client.value("DP_Z")
        check(depth is not None and abs(depth - args.target) < 0.1, f"at depth {depth:.3f} m (target {args.target} m)")
    finally:
        client.close()


# ---- tlog -----------------------------------------------------------------------------------
def walk_records(data):
    """(complete records as (unix_us, frame bytes), bytes of a truncated tail)."""
    records = []
    i = 0
    while i < len(data):
        if len(data) - i < 8 + 3:
            break
        (stamp,) = struct.unpack(">Q", data[i : i + 8])
        magic, length, flags = data[i + 8], data[i + 9], data[i + 10]
        if magic == 0xFD:
            size = 12 + length + (13 if flags & 1 else 0)
        elif magic == 0xFE:
            size = 8 + length
        else:
            raise Failure(f"tlog record at byte {i}: 0x{magic:02x} is no MAVLink frame start")
        if i + 8 + size > len(data):
            break
        records.append((stamp, data[i + 8 : i + 8 + size]))
        i += 8 + size
    return records, len(data) - i


def read_tlog(path):
    mlog = mavutil.mavlink_connection(path, dialect="ardupilotmega")
    messages = []
    while True:
        m = mlog.recv_match()
        if m is None:
            break
        messages.append(m)
    mlog.close()
    return messages


def check_records(path, killed):
    """The file's framing and timestamps; pymavlink's messages."""
    data = open(path, "rb").read()
    records, tail = walk_records(data)
    check(len(records) > 100, f"tlog {os.path.basename(path)}: {len(records)} records, {len(data)} bytes")
    if killed:
        check(tail < 8 + 280, f"only the last record may be cut short ({tail} bytes left over)")
    else:
        check(tail == 0, "every record is an 8-byte timestamp and one whole frame")
    now_us = time.time() * 1e6
    stamps = [s for s, _ in records]
    check(all(now_us - 3600e6 < s < now_us + 60e6 for s in stamps), "timestamps are Unix microseconds of this run")
    check(all(b >= a for a, b in zip(stamps, stamps[1:])), "record timestamps never decrease")

    messages = read_tlog(path)
    types = [m.get_type() for m in messages]
    bad = [t for t in types if t == "BAD_DATA" or t.startswith("UNKNOWN")]
    check(not bad, f"pymavlink reads {len(messages)} messages, no BAD_DATA or unknown ({len(bad)})")
    check(len(messages) == len(records), f"pymavlink sees every record ({len(messages)} of {len(records)})")
    times = [m._timestamp for m in messages]
    check(all(b >= a for a, b in zip(times, times[1:])), "pymavlink timestamps never decrease")

    def of(mtype, src=None, cond=lambda m: True):
        return [
            m
            for m in messages
            if m.get_type() == mtype and (src is None or (m.get_srcSystem(), m.get_srcComponent()) == src) and cond(m)
        ]

    return of


def replayed_modes(path):
    """The flight modes a replay shows, in order, as pymavlink tracks them from the HEARTBEATs."""
    mlog = mavutil.mavlink_connection(path, dialect="ardupilotmega")
    modes = []
    while mlog.recv_match(type="HEARTBEAT") is not None:
        if not modes or modes[-1] != mlog.flightmode:
            modes.append(mlog.flightmode)
    mlog.close()
    return modes


AUTOPILOT = (1, 1)
PILOT = (255, 190)


def check_gcs_tlog(path, killed):
    """What the ground station saw: one vehicle (depthpilot, 1/1) and the GCS itself (255/190)."""
    of = check_records(path, killed)
    check(of("HEARTBEAT", AUTOPILOT, lambda m: m.type == mavlink.MAV_TYPE_SUBMARINE), "HEARTBEAT type 12 (SUBMARINE) from 1/1")
    check(of("HEARTBEAT", PILOT, lambda m: m.type == mavlink.MAV_TYPE_GCS), "the ground station's HEARTBEAT (255/190)")
    check(of("COMMAND_LONG", PILOT, lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE), "the GCS's DO_SET_MODE (GCS -> daemon)")
    check(of("COMMAND_ACK", AUTOPILOT), "COMMAND_ACK (daemon -> GCS)")
    check(of("NAMED_VALUE_FLOAT", AUTOPILOT, lambda m: m.name == "DP_Z"), "NAMED_VALUE_FLOAT DP_Z (daemon -> GCS)")
    check(not of("MANUAL_CONTROL", PILOT), "no MANUAL_CONTROL to the vehicle: that is the vehicle link's")
    # Replayed, the tlog shows what the GCS saw: the mode changes once (MANUAL -> GUIDED) and
    # each GLOBAL_POSITION_INT of system 1 comes once, in time order.
    modes = replayed_modes(path)
    check(modes == ["MANUAL", "GUIDED"], f"replayed modes {modes}: no flipping")
    gpi = of("GLOBAL_POSITION_INT", AUTOPILOT)
    check(len(gpi) > 100, f"GLOBAL_POSITION_INT: {len(gpi)}")
    boot = [m.time_boot_ms for m in of("GLOBAL_POSITION_INT", None, lambda m: m.get_srcSystem() == 1)]
    check(all(b > a for a, b in zip(boot, boot[1:])), "GLOBAL_POSITION_INT of system 1: time_boot_ms strictly increases (no duplicates)")
    if not killed:
        check(of("SET_POSITION_TARGET_GLOBAL_INT", PILOT), "the GCS's depth setpoint (GCS -> daemon)")
    return {"gpi": len(gpi)}


def check_vehicle_tlog(path, killed):
    """The vehicle link: the vehicle (1/1, kept in MANUAL) and depthpilot as its pilot (255/190)."""
    of = check_records(path, killed)
    check(of("HEARTBEAT", PILOT, lambda m: m.type == mavlink.MAV_TYPE_GCS), "depthpilot's GCS HEARTBEAT to the vehicle (255/190)")
    modes = replayed_modes(path)
    check(len(modes) <= 2 and modes[-1] == "MANUAL", f"the vehicle is put in MANUAL and stays there: {modes}")
    manual = of("MANUAL_CONTROL", PILOT, lambda m: m.target == 1)
    check(len(manual) > 50, f"MANUAL_CONTROL to the vehicle: {len(manual)}")
    check(any(m.z != NEUTRAL_Z for m in manual), "MANUAL_CONTROL carries thrust (z != 500)")
    check(not of("NAMED_VALUE_FLOAT", AUTOPILOT, lambda m: m.name.startswith("DP_")), "no DP_* values: those went to the GCS")
    gpi = of("GLOBAL_POSITION_INT", AUTOPILOT)
    if not killed:
        check(manual[-1].z == NEUTRAL_Z, f"the last MANUAL_CONTROL (shutdown) is neutral: z = {manual[-1].z}")
    return {"gpi": len(gpi), "manual": len(manual)}


# ---- csv ------------------------------------------------------------------------------------
def check_csv(path, target, killed):
    text = open(path, newline="").read()
    lines = text.split("\n")
    check(lines[0] == HEADER, f"CSV header {lines[0]!r}")
    body = lines[1:]
    if body and body[-1] == "":
        body.pop()  # the newline that ends the last row
    elif killed and body:
        print(f"  cut-off last line dropped: {body[-1]!r}", flush=True)
        body.pop()
    else:
        raise Failure("CSV does not end with a newline after SIGTERM")
    rows = list(csv.reader(io.StringIO("\n".join(body))))
    check(all(len(r) == 10 for r in rows), f"{len(rows)} complete rows of 10 fields")
    t = [float(r[0]) for r in rows]
    modes = [r[9] for r in rows]
    check(set(modes) <= MODES, f"modes {sorted(set(modes))}")
    check(all(b > a for a, b in zip(t, t[1:])), "t strictly increases")
    # A step runs at the first depth sample at or after its due time (50 Hz samples here), so single
    # gaps are MPC_TC give or take one sample period, and their mean is MPC_TC.
    dts = [b - a for a, b in zip(t, t[1:])]
    check(
        all(abs(d - TC) <= SAMPLE_PERIOD + 2e-3 for d in dts),
        f"steps {min(dts):.3f}..{max(dts):.3f} s apart (MPC_TC {TC:.4f} s +- one 20 ms sample), median {statistics.median(dts):.3f}",
    )
    span = t[-1] - t[0]
    per_s = (len(rows) - 1) / span
    check(abs(per_s * TC - 1.0) < 0.035, f"{len(rows)} rows over {span:.1f} simulated s: {per_s:.3f} per s (one per control step)")
    if killed:
        check(len(rows) >= 30, "what was flushed before SIGKILL is there")
        return {"rows": len(rows)}

    guided = [(float(r[0]), float(r[1]), float(r[3])) for r in rows if r[9] == "GUIDED"]
    check(len(guided) > 60, f"{len(guided)} GUIDED rows")
    on_target = [g for g in guided if abs(g[2] - target) < 1e-6]
    check(on_target, "GUIDED rows carry the target as z_d")
    t_set = on_target[0][0]
    check(all(abs(g[2] - target) < 1e-6 for g in guided if g[0] >= t_set), f"z_d = {target} m from t = {t_set:.2f} s on")
    settled = [abs(d - zd) for (tt, d, zd) in guided if tt >= t_set + 20.0]
    check(len(settled) > 30, f"{len(settled)} GUIDED rows 20 s after the setpoint")
    mae = sum(settled) / len(settled)
    check(mae < 0.05, f"GUIDED rows track the target: mean |depth - z_d| = {mae:.4f} m")
    return {"rows": len(rows), "guided": len(guided), "mae": mae}


def check_logs(args):
    vehicle = glob.glob(os.path.join(args.dir, "*.vehicle.tlog"))
    tlogs = [p for p in glob.glob(os.path.join(args.dir, "*.tlog")) if p not in vehicle]
    csvs = glob.glob(os.path.join(args.dir, "*.csv"))
    check(len(tlogs) == 1 and len(vehicle) == 1 and len(csvs) == 1, f"one tlog, one vehicle tlog and one CSV in {args.dir}")
    gc = check_gcs_tlog(tlogs[0], args.killed)
    vl = check_vehicle_tlog(vehicle[0], args.killed)
    cs = check_csv(csvs[0], args.target, args.killed)
    check(vl["manual"] >= 0.9 * cs["rows"], f"a MANUAL_CONTROL per control step at least ({vl['manual']} for {cs['rows']} steps)")
    # One depth sample per SAMPLE_PERIOD, a step per TC: every sample is logged, not one per step.
    check(vl["gpi"] >= 0.9 * cs["rows"] * TC / SAMPLE_PERIOD, f"vehicle-rate GLOBAL_POSITION_INT on the vehicle link ({vl['gpi']} for {cs['rows']} steps)")
    # After SIGKILL the files end at different points (each flushes its own buffer when full).
    slack = 0.5 if args.killed else 0.1
    check(abs(gc["gpi"] - cs["rows"]) <= slack * cs["rows"] + 5, f"one GLOBAL_POSITION_INT per control step to the GCS ({gc['gpi']} for {cs['rows']} steps)")
    print(f"summary: gcs {gc} vehicle {vl} csv {cs}", flush=True)


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fly")
    f.add_argument("--url", required=True)
    f.add_argument("--target", type=float, default=1.0)
    f.add_argument("--seconds", type=float, default=60.0)
    f.add_argument("--speedup", type=float, default=20.0)
    c = sub.add_parser("check")
    c.add_argument("--dir", required=True)
    c.add_argument("--target", type=float, default=1.0)
    c.add_argument("--killed", action="store_true")
    args = ap.parse_args()
    if args.cmd == "fly":
        fly(args)
    else:
        check_logs(args)


if __name__ == "__main__":
    sys.exit(main_guard(main))

#!/usr/bin/env python3
"""Black-box protocol test of depthpilot-sim with pymavlink, the way a ground station talks to it.

Checks (issue 3): it arms; MANUAL_CONTROL z=300 from the GCS sysid (255, target 1) makes it
descend; the same from sysid 1 (or to another target) is ignored; silence makes thrust go neutral
after 3 s of sim time (the slightly buoyant vehicle then stops descending and rises); unknown
commands are answered MAV_RESULT_UNSUPPORTED; a PARAM_SET is echoed by PARAM_VALUE (and NaN is
refused). All timing is in simulation time (time_boot_ms), so the script works at any --speedup.

Exit code 0 = all checks passed, 1 = a check failed (the reason is printed), 2 = bad arguments.
"""

import argparse
import math
import sys
import time

from pymavlink import mavutil

mavlink = mavutil.mavlink

MODE_MANUAL = 19
GCS_SYSID = 255


class CheckFailed(Exception):
    pass


def check(condition, message):
    if not condition:
        raise CheckFailed(message)
    print("ok:", message, flush=True)


class Vehicle:
    """Tracks the latest telemetry in sim time and sends pilot input at a wall-clock rate."""

    def __init__(self, url, speedup):
        self.conn = mavutil.mavlink_connection(
            url, source_system=GCS_SYSID, source_component=190, dialect="ardupilotmega"
        )
        self.speedup = speedup
        self.sysid = None
        self.compid = None
        self.time_s = None
        self.depth = None
        self.vz = None
        self.heartbeat = None
        self.named = {}
        self.inbox = []
        self.last_gcs_heartbeat = 0.0

    # -- receiving -------------------------------------------------------------------------

    def pump(self, wait=0.002):
        """Reads everything available; keeps what tests may wait for in the inbox."""
        msg = self.conn.recv_match(blocking=True, timeout=wait)
        while msg is not None:
            self.absorb(msg)
            msg = self.conn.recv_match(blocking=False)
        now = time.monotonic()
        if now - self.last_gcs_heartbeat > 1.0 / max(self.speedup, 1.0):
            self.last_gcs_heartbeat = now
            self.conn.mav.heartbeat_send(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )

    def absorb(self, msg):
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        if self.sysid is not None and msg.get_srcSystem() != self.sysid:
            return
        t = getattr(msg, "time_boot_ms", None)
        if t is not None:
            self.time_s = t / 1000.0
        if kind == "HEARTBEAT":
            self.heartbeat = msg
        elif kind == "GLOBAL_POSITION_INT":
            self.depth = -msg.relative_alt / 1000.0
            self.vz = msg.vz / 100.0
        elif kind == "NAMED_VALUE_FLOAT":
            self.named[msg.name] = msg.value
        if kind in ("COMMAND_ACK", "PARAM_VALUE", "NAMED_VALUE_FLOAT"):
            self.inbox.append(msg)
            del self.inbox[:-200]

    def wall_limit(self, sim_seconds):
        return time.monotonic() + sim_seconds / self.speedup * 5.0 + 10.0

    def wait_for(self, what, predicate, sim_seconds=3.0):
        """First inbox message (new or already held) that satisfies predicate."""
        deadline = self.wall_limit(sim_seconds)
        while time.monotonic() < deadline:
            for i, msg in enumerate(self.inbox):
                if predicate(msg):
                    del self.inbox[: i + 1]
                    return msg
            self.inbox.clear()
            self.pump()
        raise CheckFailed("timed out waiting for " + what)

    def connect(self):
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None and msg.get_srcSystem() != GCS_SYSID:
                self.sysid, self.compid, self.heartbeat = (
                    msg.get_srcSystem(),
                    msg.get_srcComponent(),
                    msg,
                )
                return msg
        raise CheckFailed("no HEARTBEAT from the vehicle within 20 s")

    def wait_telemetry(self):
        deadline = self.wall_limit(5.0)
        while (self.time_s is None or self.depth is None) and time.monotonic() < deadline:
            self.pump()
        check(self.depth is not None, "GLOBAL_POSITION_INT telemetry arrives")

    # -- sending ---------------------------------------------------------------------------

    def command_long(self, command, *params):
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.sysid, self.compid, command, 0, *p)
        return self.wait_for(
            "COMMAND_ACK for %d" % command,
            lambda m: m.get_type() == "COMMAND_ACK" and m.command == command,
        )

    def manual_control(self, z, sysid=GCS_SYSID, target=None):
        saved = self.conn.mav.srcSystem
        self.conn.mav.srcSystem = sysid
        self.conn.mav.manual_control_send(
            self.sysid if target is None else target, 0, 0, z, 0, 0
        )
        self.conn.mav.srcSystem = saved

    def fly_for(self, sim_seconds, senders=()):
        """Runs for sim_seconds of sim time, calling each sender ~25 times per sim second.
        Returns the depth series [(t from start [s], depth [m])] seen on the way."""
        start = self.time_s
        deadline = self.wall_limit(sim_seconds)
        period = 0.04 / self.speedup
        next_send = 0.0
        series = []
        last = None
        while self.time_s - start < sim_seconds:
            if time.monotonic() > deadline:
                raise CheckFailed("sim time stopped advancing (wall timeout)")
            now = time.monotonic()
            if senders and now >= next_send:
                for send in senders:
                    send()
                next_send = now + period
            self.pump(wait=min(period, 0.005))
            sample = (self.time_s - start, self.depth)
            if sample != last:
                series.append(sample)
                last = sample
        return Series(series)


class Series:
    """Depth samples; averages over windows so 3 mm sensor noise does not decide a check."""

    def __init__(self, samples):
        self.samples = samples

    def mean(self, t_from, t_to):
        window = [d for t, d in self.samples if t_from <= t <= t_to]
        if not window:
            raise CheckFailed("no depth samples in [%.1f, %.1f] s" % (t_from, t_to))
        return sum(window) / len(window)

    def max(self):
        return max(d for _, d in self.samples)


def is_armed(heartbeat):
    return bool(heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def param_value(v, name, timeout_s=3.0):
    return v.wait_for(
        "PARAM_VALUE " + name,
        lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name,
        timeout_s,
    )


def run(v):
    hb = v.connect()
    check(hb.type == mavlink.MAV_TYPE_SUBMARINE, "HEARTBEAT type is SUBMARINE (12)")
    check(
        hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        "HEARTBEAT autopilot is ARDUPILOTMEGA (3)",
    )
    ack = v.command_long(
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        50_000,
    )
    check(ack.result == mavlink.MAV_RESULT_ACCEPTED, "SET_MESSAGE_INTERVAL accepted")
    v.wait_telemetry()

    ack = v.command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, MODE_MANUAL)
    check(ack.result == mavlink.MAV_RESULT_ACCEPTED, "DO_SET_MODE MANUAL accepted")
    ack = v.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    check(ack.result == mavlink.MAV_RESULT_ACCEPTED, "arm command accepted")
    v.fly_for(1.5, senders=[lambda: v.manual_control(500)])
    check(is_armed(v.heartbeat), "HEARTBEAT reports SAFETY_ARMED")
    check(v.heartbeat.custom_mode == MODE_MANUAL, "HEARTBEAT custom_mode is MANUAL (19)")

    # Ignored input: the real pilot holds neutral while an impostor sysid and a wrong target
    # push down. Were either obeyed, the vehicle would descend (~2 cm/s at defaults).
    trace = v.fly_for(
        6.0,
        senders=[
            lambda: v.manual_control(500),
            lambda: v.manual_control(300, sysid=1),
            lambda: v.manual_control(300, target=v.sysid + 1),
        ],
    )
    start, end = trace.mean(0.0, 0.5), trace.mean(5.0, 6.0)
    print("ignored: depth %.3f -> %.3f m (max %.3f)" % (start, end, trace.max()))
    check(is_armed(v.heartbeat), "still armed while the pilot streams neutral input")
    check(
        trace.max() < start + 0.03 and end < start + 0.01,
        "MANUAL_CONTROL from sysid 1 / to another target is ignored",
    )

    # Obeyed input: z=300 from the GCS sysid to our target. At the defaults (40 N thrusters,
    # gain 0.5, deadband 0.06, 2 N buoyant) that is ~4 N net down, ~1.8 cm/s.
    trace = v.fly_for(8.0, senders=[lambda: v.manual_control(300)])
    start, end = trace.mean(0.0, 0.5), trace.mean(7.0, 8.0)
    print("descend: depth %.3f -> %.3f m" % (start, end))
    check(end > start + 0.05, "MANUAL_CONTROL z=300 from sysid 255 descends")

    # Silence: the last input holds until the 3 s pilot timeout, then thrust goes neutral and
    # the buoyant vehicle stops descending and rises.
    trace = v.fly_for(8.0)
    held = trace.mean(2.0, 2.5) - trace.mean(0.0, 0.5)
    after = trace.mean(7.5, 8.0) - trace.mean(4.5, 5.0)
    print("silence: first 2 s %+.3f m, from 4.5 s to 8 s %+.3f m" % (held, after))
    check(held > 0.01, "before the 3 s pilot timeout the last input still holds")
    check(after < -0.005, "after 3 s of silence thrust is neutral (the vehicle rises)")

    # Unknown commands: one the dialect knows but the vehicle does not implement (USER_1), one
    # the dialect does not know at all (its frame does not even decode as an enum).
    for command in (31010, 65000):
        ack = v.command_long(command, 1, 2, 3)
        check(
            ack.result == mavlink.MAV_RESULT_UNSUPPORTED,
            "unknown COMMAND_LONG %d answered UNSUPPORTED" % command,
        )
    v.conn.mav.command_int_send(v.sysid, v.compid, 0, 65001, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = v.wait_for(
        "COMMAND_ACK for COMMAND_INT 65001",
        lambda m: m.get_type() == "COMMAND_ACK" and m.command == 65001,
    )
    check(ack.result == mavlink.MAV_RESULT_UNSUPPORTED, "unknown COMMAND_INT answered UNSUPPORTED")

    # Parameters: a set is echoed; NaN is refused and the value kept.
    v.conn.mav.param_request_read_send(v.sysid, v.compid, b"JS_GAIN", -1)
    old = param_value(v, "JS_GAIN").param_value
    new = 0.7 if abs(old - 0.7) > 1e-3 else 0.6
    v.conn.mav.param_set_send(
        v.sysid, v.compid, b"JS_GAIN", new, mavlink.MAV_PARAM_TYPE_REAL32
    )
    echo = param_value(v, "JS_GAIN")
    check(abs(echo.param_value - new) < 1e-6, "PARAM_SET JS_GAIN=%.1f echoed by PARAM_VALUE" % new)
    v.conn.mav.param_set_send(
        v.sysid, v.compid, b"JS_GAIN", math.nan, mavlink.MAV_PARAM_TYPE_REAL32
    )
    v.fly_for(0.5)
    v.inbox.clear()
    v.conn.mav.param_request_read_send(v.sysid, v.compid, b"JS_GAIN", -1)
    after = param_value(v, "JS_GAIN")
    check(abs(after.param_value - new) < 1e-6, "PARAM_SET NaN refused, value kept")
    gain = v.wait_for(
        "NAMED_VALUE_FLOAT PilotGain",
        lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "PilotGain",
        5.0,
    )
    check(abs(gain.value - new) < 1e-6, "PilotGain follows JS_GAIN")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", required=True, help="pymavlink URL, e.g. tcp:127.0.0.1:5760")
    parser.add_argument("--speedup", type=float, default=1.0, help="the simulator's --speedup")
    args = parser.parse_args()
    if not (args.speedup > 0 and math.isfinite(args.speedup)):
        parser.error("--speedup must be a positive number")
    try:
        run(Vehicle(args.url, args.speedup))
    except CheckFailed as failure:
        print("FAILED:", failure, flush=True)
        return 1
    print("all protocol checks passed", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

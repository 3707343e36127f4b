"""Shared helpers for the black-box tests that drive depthpilot with pymavlink, as a user's script does."""

import math
import os
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")

from pymavlink import mavutil, mavwp  # noqa: E402

mavlink = mavutil.mavlink


class Failure(Exception):
    pass


def check(condition, what):
    if not condition:
        raise Failure(what)
    print(f"ok: {what}", flush=True)


class Client:
    """A pymavlink ground station (sysid 255, compid 190) with a 1 Hz heartbeat thread and a
    reader thread that keeps the newest named values, status texts and messages."""

    def __init__(self, url, sysid=255, compid=190, heartbeat=True):
        self.master = mavutil.mavlink_connection(
            url, source_system=sysid, source_component=compid, dialect="ardupilotmega", autoreconnect=True
        )
        self.lock = threading.Lock()
        self.named = {}
        self.named_series = {}
        self.statustexts = []
        self.chunks = {}
        self.inbox = []
        self.inbox_base = 0  # messages trimmed from the front; marks are absolute positions
        self.last = {}
        self.heartbeats = 0
        self.send_heartbeats = heartbeat
        self.last_heartbeat_sent = time.time()
        self.running = True
        self.master.wait_heartbeat(timeout=30)
        if self.master.target_system == 0:
            raise Failure("no vehicle heartbeat")
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()
        self.beater = threading.Thread(target=self._beat, daemon=True)
        self.beater.start()

    def _beat(self):
        while self.running:
            if self.send_heartbeats:
                with self.lock:
                    self.master.mav.heartbeat_send(
                        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 192, 0, mavlink.MAV_STATE_ACTIVE
                    )
                    self.last_heartbeat_sent = time.time()
            time.sleep(1.0)

    def _read(self):
        while self.running:
            try:
                m = self.master.recv_match(blocking=True, timeout=0.5)
            except Exception:  # a reconnecting link
                time.sleep(0.05)
                continue
            if m is None:
                continue
            t = m.get_type()
            if t == "BAD_DATA":
                continue
            with self.lock:
                self.last[t] = m
                if t == "HEARTBEAT" and m.get_srcComponent() == 1:
                    self.heartbeats += 1
                if t == "NAMED_VALUE_FLOAT":
                    self.named[m.name] = m.value
                    self.named_series.setdefault(m.name, []).append((m.time_boot_ms / 1000.0, m.value))
                elif t == "STATUSTEXT":
                    text = self._assemble(m)
                    if text is not None:
                        self.statustexts.append(text)
                        print(f"  statustext: {text}", flush=True)
                else:
                    self.inbox.append(m)
                    if len(self.inbox) > 40000:
                        del self.inbox[:20000]
                        self.inbox_base += 20000

    def _assemble(self, m):
        """The whole text of a STATUSTEXT, or None while chunks are missing. MAVLink 2 sends a text
        longer than 50 characters as chunks sharing a non-zero id, chunk_seq 0, 1, ...; a chunk
        shorter than 50 ends it (MAVProxy and QGC reassemble them the same way)."""
        if not getattr(m, "id", 0):
            return m.text
        parts = self.chunks.setdefault((m.get_srcSystem(), m.get_srcComponent(), m.id), {})
        parts[m.chunk_seq] = m.text
        if len(m.text) == 50:
            return None
        del self.chunks[(m.get_srcSystem(), m.get_srcComponent(), m.id)]
        # A lost chunk shows as " ... ", as MAVProxy shows it, so a check for the whole text fails.
        return " ... ".join(parts[i] for i in sorted(parts)) if sorted(parts) != list(range(len(parts))) else "".join(
            parts[i] for i in sorted(parts)
        )

    def close(self):
        self.running = False
        time.sleep(0.6)
        self.master.close()

    # ---- waiting -------------------------------------------------------------------------
    def wait(self, predicate, timeout, what):
        deadline = time.time() + timeout
        while time.time() < deadline:
            if predicate():
                return True
            time.sleep(0.02)
        raise Failure(f"timed out: {what}")

    def wait_message(self, mtype, timeout=5.0, cond=lambda m: True, since=None):
        """The first message of `mtype` satisfying `cond` that arrives after this call (or after
        inbox index `since`)."""
        start = self.mark() if since is None else since
        deadline = time.time() + timeout
        while time.time() < deadline:
            for m in self.since(start):
                if m.get_type() == mtype and cond(m):
                    return m
            time.sleep(0.01)
        raise Failure(f"no {mtype} within {timeout} s")

    def mark(self):
        with self.lock:
            return self.inbox_base + len(self.inbox)

    def since(self, mark):
        """Messages (not named values or status texts) received after `mark`."""
        with self.lock:
            return list(self.inbox[max(0, mark - self.inbox_base):])

    def statustext_since(self, index):
        with self.lock:
            return list(self.statustexts[index:])

    def n_statustexts(self):
        with self.lock:
            return len(self.statustexts)

    def wait_statustext(self, fragment, timeout, since):
        def found():
            return any(fragment.lower() in s.lower() for s in self.statustext_since(since))

        self.wait(found, timeout, f"STATUSTEXT containing {fragment!r}")

    def value(self, name):
        with self.lock:
            return self.named.get(name)

    def series(self, name):
        with self.lock:
            return list(self.named_series.get(name, []))

    def heartbeat_mode(self):
        with self.lock:
            hb = self.last.get("HEARTBEAT")
        return None if hb is None else hb.custom_mode

    def armed(self):
        with self.lock:
            hb = self.last.get("HEARTBEAT")
        return hb is not None and bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    # ---- sending -------------------------------------------------------------------------
    def send(self, fn, *args):
        with self.lock:
            getattr(self.master.mav, fn)(*args)

    def command(self, cmd, params=(0, 0, 0, 0, 0, 0, 0), timeout=3.0, component=1):
        since = self.mark()
        p = list(params) + [0] * (7 - len(params))
        self.send("command_long_send", self.master.target_system, component, cmd, 0, *p)
        ack = self.wait_message("COMMAND_ACK", timeout, lambda m: m.command == cmd, since)
        return ack.result

    def set_mode(self, name):
        number = mavutil.mode_mapping_bynumber(12)
        mode = {v: k for k, v in number.items()}[name]
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode))

    def arm(self):
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,))

    def depth_target_global(self, depth):
        self.send(
            "set_position_target_global_int_send",
            0,
            self.master.target_system,
            1,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            0b110111111000,
            0,
            0,
            -depth,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def depth_target_local(self, z, frame=None):
        self.send(
            "set_position_target_local_ned_send",
            0,
            self.master.target_system,
            1,
            mavlink.MAV_FRAME_LOCAL_NED if frame is None else frame,
            0b110111111000,
            0,
            0,
            z,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )

    # ---- parameters ----------------------------------------------------------------------
    def fetch_all_params(self, timeout=20.0):
        since = self.mark()
        self.send("param_request_list_send", self.master.target_system, 0)
        values = {}
        count = None
        deadline = time.time() + timeout
        while time.time() < deadline:
            fresh = [m for m in self.since(since) if m.get_type() == "PARAM_VALUE"]
            for m in fresh:
                values[m.param_id] = (m.param_value, m.param_type, m.param_index)
                count = m.param_count
            if count is not None and len({v[2] for v in values.values()}) >= count:
                return values, count
            time.sleep(0.05)
        raise Failure(f"parameter list incomplete: {len(values)} of {count}")

    def param_set(self, name, value, timeout=3.0):
        since = self.mark()
        self.send(
            "param_set_send", self.master.target_system, 1, name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32
        )
        reply = self.wait_message("PARAM_VALUE", timeout, lambda m: m.param_id == name, since)
        return reply.param_value

    def param_get(self, name, timeout=3.0):
        since = self.mark()
        self.send("param_request_read_send", self.master.target_system, 1, name.encode(), -1)
        return self.wait_message("PARAM_VALUE", timeout, lambda m: m.param_id == name, since).param_value

    # ---- missions ------------------------------------------------------------------------
    def upload(self, items, timeout=10.0, abandon_after=None):
        """Uploads MISSION_ITEM_INT messages (seq 0 = home) answering the vehicle's requests.
        Returns the MISSION_ACK type, or None if abandoned after `abandon_after` items."""
        since = self.mark()
        self.send("mission_count_send", self.master.target_system, 1, len(items), mavlink.MAV_MISSION_TYPE_MISSION)
        sent = set()
        deadline = time.time() + timeout
        cursor = since
        while time.time() < deadline:
            fresh = self.since(cursor)
            cursor += len(fresh)
            for m in fresh:
                t = m.get_type()
                if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                    if abandon_after is not None and len(sent) >= abandon_after:
                        return None
                    it = items[m.seq]
                    it.target_system = self.master.target_system
                    it.target_component = 1
                    with self.lock:
                        self.master.mav.send(it)
                    sent.add(m.seq)
                elif t == "MISSION_ACK":
                    return m.type
            time.sleep(0.005)
        raise Failure("mission upload: no MISSION_ACK")

    def download(self, timeout=10.0):
        since = self.mark()
        self.send("mission_request_list_send", self.master.target_system, 1, mavlink.MAV_MISSION_TYPE_MISSION)
        count = self.wait_message("MISSION_COUNT", timeout, since=since).count
        items = []
        for seq in range(count):
            since = self.mark()
            self.send("mission_request_int_send", self.master.target_system, 1, seq, mavlink.MAV_MISSION_TYPE_MISSION)
            items.append(self.wait_message("MISSION_ITEM_INT", timeout, lambda m, s=seq: m.seq == s, since))
        self.send("mission_ack_send", self.master.target_system, 1, mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_TYPE_MISSION)
        return items


def load_waypoints(path, target_system=1):
    """MISSION_ITEM_INT messages from a QGC WPL 110 file, as MAVProxy's loader reads it."""
    loader = mavwp.MAVWPLoader(target_system=target_system, target_component=1)
    loader.load(path)
    items = []
    for i in range(loader.count()):
        w = loader.wp(i)
        items.append(
            mavlink.MAVLink_mission_item_int_message(
                target_system,
                1,
                i,
                w.frame,
                w.command,
                1 if i == 0 else 0,
                w.autocontinue,
                w.param1,
                w.param2,
                w.param3,
                w.param4,
                int(w.x * 1e7),
                int(w.y * 1e7),
                w.z,
                mavlink.MAV_MISSION_TYPE_MISSION,
            )
        )
    return items


def waypoint(seq, depth, hold=0.0, command=None, frame=None):
    return mavlink.MAVLink_mission_item_int_message(
        1,
        1,
        seq,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT if frame is None else frame,
        mavlink.MAV_CMD_NAV_WAYPOINT if command is None else command,
        0,
        1,
        hold,
        0,
        0,
        0,
        0,
        0,
        -depth,
        mavlink.MAV_MISSION_TYPE_MISSION,
    )


def mean_abs_error(series_a, series_b, t_from=None, t_to=None):
    b = dict(series_b)
    errs = [abs(v - b[t]) for t, v in series_a if t in b and (t_from is None or t >= t_from) and (t_to is None or t <= t_to)]
    if not errs:
        raise Failure("no overlapping samples")
    return sum(errs) / len(errs), len(errs)


def main_guard(fn):
    try:
        fn()
    except Failure as e:
        print(f"FAIL: {e}", flush=True)
        sys.exit(1)
    print("PASS", flush=True)
    sys.exit(0)


__all__ = ["Client", "Failure", "check", "load_waypoints", "waypoint", "mean_abs_error", "main_guard", "mavlink", "math"]

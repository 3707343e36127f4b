"""MAVLink 2 signing against a real `depthpilot run --signing-key`, with pymavlink's own signing as
the client: signed PARAM_SET accepted; unsigned, wrong-key and replayed PARAM_SET / COMMAND_LONG
dropped and counted (NAMED_VALUE_FLOAT DP_SIGREJ, STATUSTEXT); only signed heartbeats count as the
GCS being present; the daemon's frames verify here."""

import argparse
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")

from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink


def check(condition, what):
    if not condition:
        print(f"FAIL: {what}", flush=True)
        sys.exit(1)
    print(f"ok: {what}", flush=True)


class Session:
    def __init__(self, url, key):
        self.m = mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="ardupilotmega")
        self.key = key
        # Only signed frames are accepted from the daemon: no allow_unsigned_callback.
        self.m.setup_signing(key, sign_outgoing=True)
        self.named = {}
        self.texts = []
        self.signed_seen = 0
        self.unsigned_seen = 0
        self.last_beat = 0.0
        self.unverified = 0  # frames pymavlink refused: unsigned or bad signature

    def pump(self, seconds, want=None):
        """Reads for up to `seconds`; returns the first message for which want(m) is true."""
        deadline = time.time() + seconds
        while time.time() < deadline:
            if time.time() - self.last_beat > 0.5:
                self.heartbeat()
            m = self.m.recv_match(blocking=True, timeout=0.1)
            if m is None:
                continue
            t = m.get_type()
            if t == "BAD_DATA":
                if "signature" in str(getattr(m, "reason", "")).lower():
                    self.unverified += 1
                continue
            if getattr(m, "_signed", False):
                self.signed_seen += 1
            else:
                self.unsigned_seen += 1
            if t == "NAMED_VALUE_FLOAT":
                self.named[m.name] = m.value
            elif t == "STATUSTEXT":
                self.texts.append(m.text)
                print(f"  statustext: {m.text}", flush=True)
            if want is not None and want(m):
                return m
        return None

    def heartbeat(self):
        self.last_beat = time.time()
        self.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 192, 0, mavlink.MAV_STATE_ACTIVE)

    def read_param(self, name):
        self.m.mav.param_request_read_send(1, 1, name.encode(), -1)
        m = self.pump(3.0, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name)
        check(m is not None, f"PARAM_VALUE {name} answers a read")
        return m.param_value

    def param_set_msg(self, name, value):
        return self.m.mav.param_set_encode(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)

    def send_param_set(self, name, value):
        """Sends a PARAM_SET (signed as the signing state says); returns the bytes as sent."""
        msg = self.param_set_msg(name, value)
        self.m.mav.send(msg)
        return bytes(msg.get_msgbuf())

    def echo(self, name, timeout):
        return self.pump(timeout, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--key", required=True, help="64 hex digits")
    args = ap.parse_args()
    key = bytes.fromhex(args.key)
    s = Session(args.url, key)
    sig = s.m.mav.signing

    hb = None
    deadline = time.time() + 30
    while hb is None and time.time() < deadline:
        s.heartbeat()
        hb = s.pump(1.0, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
    check(hb is not None, "a signed vehicle heartbeat verifies in pymavlink")
    check(getattr(hb, "_signed", False), "the heartbeat carries a signature")
    s.pump(1.0)
    check(sig.goodsig_count > 0 and sig.badsig_count == 0, f"daemon frames verify: good {sig.goodsig_count}, bad {sig.badsig_count}")
    check(s.unsigned_seen == 0 and s.unverified == 0, "no unsigned or unverifiable frame came from the daemon")

    name = "MPC_E1"
    before = s.read_param(name)
    # 1. Signed PARAM_SET: accepted.
    s.send_param_set(name, 0.07)
    m = s.echo(name, 3.0)
    check(m is not None and abs(m.param_value - 0.07) < 1e-6, "signed PARAM_SET accepted and echoed")
    check(abs(s.read_param(name) - 0.07) < 1e-6, "the value reads back")
    rej0 = s.named.get("DP_SIGREJ", 0.0)

    # 2. Unsigned PARAM_SET and COMMAND_LONG (arm): dropped, no echo, no ACK.
    sig.sign_outgoing = False
    s.send_param_set(name, 0.09)
    s.m.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    sig.sign_outgoing = True
    got = s.pump(1.5, lambda m: (m.get_type() == "PARAM_VALUE" and m.param_id == name) or m.get_type() == "COMMAND_ACK")
    check(got is None, "unsigned PARAM_SET and COMMAND_LONG get no answer")

    # 3. Wrong key: dropped.
    sig.secret_key = bytes(32)
    s.send_param_set(name, 0.11)
    sig.secret_key = key
    check(s.echo(name, 1.5) is None, "wrong-key PARAM_SET gets no answer")
    check(abs(s.read_param(name) - 0.07) < 1e-6, "the value is unchanged after unsigned and wrong-key writes")

    # 4. Replay: a signed frame sent again later is refused.
    replay = s.send_param_set(name, 0.05)
    m = s.echo(name, 3.0)
    check(m is not None and abs(m.param_value - 0.05) < 1e-6, "signed PARAM_SET 0.05 accepted")
    s.send_param_set(name, 0.06)
    m = s.echo(name, 3.0)
    check(m is not None and abs(m.param_value - 0.06) < 1e-6, "signed PARAM_SET 0.06 accepted")
    s.m.write(replay)
    check(s.echo(name, 1.5) is None, "the replayed PARAM_SET 0.05 gets no answer")
    check(abs(s.read_param(name) - 0.06) < 1e-6, "the value stays 0.06 after the replay")

    # 5. Counted and reported: 2 unsigned + 1 wrong key + 1 replay.
    s.pump(2.5, lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "DP_SIGREJ" and m.value >= rej0 + 4)
    rej = s.named.get("DP_SIGREJ")
    check(rej is not None and rej - rej0 == 4, f"DP_SIGREJ counts the 4 refused frames (got {rej}, was {rej0})")
    check(any("sig refused" in t and "replay 1" in t for t in s.texts), "a STATUSTEXT names the refusals")

    # Still commandable when signed.
    s.m.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 1, 0, 0, 0, 0, 0, 0)
    ack = s.pump(3.0, lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_REQUEST_MESSAGE)
    check(ack is not None, "a signed COMMAND_LONG is answered")
    s.send_param_set(name, before)
    s.echo(name, 3.0)

    # 6. Only signed heartbeats prove the operator is there: with unsigned ones alone the GCS-loss
    # failsafe fires (warn-only here), and it clears when signed ones return.
    for pname, value in (("FS_GCS_ENABLE", 1), ("FS_GCS_TIMEOUT", 2)):
        s.send_param_set(pname, value)
        m = s.echo(pname, 3.0)
        check(m is not None and abs(m.param_value - value) < 1e-6, f"signed PARAM_SET {pname} = {value}")
    s.texts.clear()
    sig.sign_outgoing = False
    s.pump(5.0, lambda m: m.get_type() == "STATUSTEXT" and "GCS heartbeat lost" in m.text)
    sig.sign_outgoing = True
    check(any("GCS heartbeat lost" in t for t in s.texts), "unsigned heartbeats alone do not hold off the GCS-loss failsafe")
    s.pump(4.0, lambda m: m.get_type() == "STATUSTEXT" and "GCS heartbeat back" in m.text)
    check(any("GCS heartbeat back" in t for t in s.texts), "signed heartbeats clear it")
    check(sig.badsig_count == 0, f"every daemon frame verified (good {sig.goodsig_count})")
    print(f"signed frames received: {s.signed_seen}, unsigned: {s.unsigned_seen}, refused: {s.unverified}")
    check(s.unsigned_seen == 0 and s.unverified == 0, "no unsigned or unverifiable frame from the daemon at all")


if __name__ == "__main__":
    main()

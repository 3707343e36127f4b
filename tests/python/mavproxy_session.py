"""MAVProxy, the real command-line ground station, drives depthpilot headless as a user would type
into it: `param set MPC_E1 0.08` and `wp load <triangle.waypoints>`. MAVProxy is run without a TTY,
its commands fed on stdin (its interactive shell reads a pipe line by line; `--non-interactive`
would ignore stdin, and `--cmd` runs before the parameter list is known, when `param set` still
refuses the name). After MAVProxy has exited, pymavlink checks on the same link that the daemon
kept both: MPC_E1 reads 0.08 and the mission has the file's items. On the way, both show a
STATUSTEXT longer than one frame whole (MAVLink 2 chunks).

Usage: mavproxy_session.py --url tcp:127.0.0.1:PORT --mission mission/triangle.waypoints
"""

import argparse
import os
import re
import subprocess
import sys
import tempfile
import threading
import time

from dp_client import Client, Failure, check, load_waypoints, main_guard, mavlink

MPC_E1 = 0.08
LONG_REFUSAL = "DO_CHANGE_ALTITUDE refused: depth 1000000.00 not in 0..10.0"
PYMAVLINK_REFUSAL = "Position target refused: depth 1000000.00 not in 0..10.0"


def mavproxy_command():
    """The venv's mavproxy.py next to this python, else the module."""
    script = os.path.join(os.path.dirname(sys.executable), "mavproxy.py")
    if os.path.exists(script):
        return [sys.executable, script]
    return [sys.executable, "-m", "MAVProxy.mavproxy"]


class MavProxy:
    """A MAVProxy process with its output collected line by line."""

    def __init__(self, url, workdir):
        env = dict(os.environ, HOME=workdir, MAVLINK20="1")
        env.pop("DISPLAY", None)
        argv = mavproxy_command() + [
            f"--master={url}",
            "--no-state",  # no telemetry logs, no aircraft directory
            "--source-system=255",
            "--source-component=190",
        ]
        print("running:", " ".join(argv), flush=True)
        self.proc = subprocess.Popen(
            argv,
            cwd=workdir,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
        )
        self.lock = threading.Lock()
        self.lines = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self):
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            with self.lock:
                self.lines.append(line)
            print(f"  mavproxy: {line}", flush=True)

    def mark(self):
        with self.lock:
            return len(self.lines)

    def expect(self, pattern, timeout, since=0):
        """The first match of regex `pattern` in output after line `since` (the prompt may prefix
        a line, so this searches, not matches)."""
        regex = re.compile(pattern)
        deadline = time.time() + timeout
        while time.time() < deadline:
            with self.lock:
                lines = self.lines[since:]
            for line in lines:
                found = regex.search(line)
                if found:
                    return found
            if self.proc.poll() is not None:
                raise Failure(f"MAVProxy exited ({self.proc.returncode}) before printing {pattern!r}")
            time.sleep(0.05)
        raise Failure(f"MAVProxy did not print {pattern!r} within {timeout} s")

    def send(self, command):
        print(f"  mavproxy< {command}", flush=True)
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def exit(self, timeout=20.0):
        """`exit`, then waits; escalates to SIGTERM and SIGKILL (and fails) if it hangs."""
        try:
            self.send("exit")
            self.proc.stdin.close()
        except (BrokenPipeError, OSError):
            pass
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
            raise Failure("MAVProxy did not exit on `exit`")

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def drive_mavproxy(url, mission_path, workdir):
    expected = load_waypoints(mission_path)
    mp = MavProxy(url, workdir)
    try:
        mp.expect(r"Detected vehicle 1:1", 30)
        # MAVProxy fetches the parameter list itself (FTP is NAKed, so it falls back at once).
        count = int(mp.expect(r"Received (\d+) parameters", 60).group(1))
        check(count > 10, f"MAVProxy received the parameter list ({count} parameters)")
        with mp.lock:
            breach = [line for line in mp.lines if "fence breach" in line]
        check(not breach, f"MAVProxy announces no fence breach ({breach})")

        set_at = mp.mark()
        mp.send(f"param set MPC_E1 {MPC_E1}")
        # `param fetch NAME` prints the value the vehicle reports: poll until it is the new one.
        deadline = time.time() + 20
        while True:
            since = mp.mark()
            mp.send("param fetch MPC_E1")
            try:
                value = float(mp.expect(r"MPC_E1 = ([-0-9.e]+)", 2.0, since).group(1))
            except Failure:
                value = None
            if value is not None and abs(value - MPC_E1) < 1e-6:
                break
            if time.time() > deadline:
                raise Failure(f"MPC_E1 reads {value} in MAVProxy, not {MPC_E1}")
        with mp.lock:
            refused = [line for line in mp.lines[set_at:] if "Unable to find parameter" in line]
        check(not refused, "MAVProxy knew MPC_E1 from the parameter list")
        check(True, f"MAVProxy: param set MPC_E1 {MPC_E1} acknowledged")

        # A refusal longer than one STATUSTEXT frame (50 characters) arrives whole: MAVProxy
        # reassembles the MAVLink 2 chunks (id, chunk_seq) and prints the text once.
        since = mp.mark()
        mp.send("mode GUIDED")
        mp.expect(r"AP: Mode GUIDED", 10, since)
        since = mp.mark()
        mp.send("long DO_CHANGE_ALTITUDE -1000000")
        mp.expect(re.escape(f"AP: {LONG_REFUSAL}") + "$", 10, since)
        check(True, f"MAVProxy shows the whole {len(LONG_REFUSAL)}-character refusal")

        since = mp.mark()
        mp.send(f"wp load {mission_path}")
        loaded = int(mp.expect(r"Loaded (\d+) waypoints from", 10, since).group(1))
        check(loaded == len(expected), f"MAVProxy loaded {loaded} items (home + {loaded - 1})")
        sent = int(mp.expect(r"Sent all (\d+) waypoints", 30, since).group(1))
        check(sent == len(expected), f"MAVProxy sent all {sent} items")
        ack = mp.expect(r"Got MISSION_ACK: TYPE_MISSION: (\w+)", 10, since).group(1)
        check(ack == "ACCEPTED", f"MISSION_ACK {ack}")
        code = mp.exit()
        # MAVProxy 1.8.75 ends with sys.exit(1) even after a clean `exit`: the status says nothing.
        print(f"MAVProxy exited with {code}", flush=True)
    finally:
        mp.kill()
    return expected


def verify_with_pymavlink(url, expected):
    client = Client(url)
    try:
        value = client.param_get("MPC_E1")
        check(abs(value - MPC_E1) < 1e-6, f"pymavlink reads MPC_E1 = {value:.6f}")
        items = client.download()
        check(len(items) == len(expected), f"mission has {len(items)} items (file: {len(expected)})")
        for got, want in zip(items[1:], expected[1:]):
            same = (
                got.command == want.command
                and got.frame == want.frame
                and all(abs(getattr(got, p) - getattr(want, p)) < 1e-4 for p in ("param1", "param2", "param3", "param4"))
                and abs(got.z - want.z) < 1e-4
            )
            if not same:
                raise Failure(f"item {got.seq}: {got} differs from the file's {want}")
        check(True, "every item matches the WPL file (command, frame, params, depth)")
        depths = [-it.z for it in items[1:] if it.command == mavlink.MAV_CMD_NAV_WAYPOINT]
        check(depths == [1.5, 2.0, 1.0, 2.0, 1.0, 1.5], f"triangle depths {depths}")

        # pymavlink hands out each chunk; dp_client joins them by (id, chunk_seq).
        check(client.set_mode("GUIDED") == mavlink.MAV_RESULT_ACCEPTED, "GUIDED")
        since = client.n_statustexts()
        client.depth_target_global(1e6)
        client.wait(lambda: PYMAVLINK_REFUSAL in client.statustext_since(since), 5, "the whole refusal")
        check(True, f"pymavlink: the whole {len(PYMAVLINK_REFUSAL)}-character refusal, in chunks")
    finally:
        client.close()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--mission", required=True)
    args = ap.parse_args()
    mission = os.path.abspath(args.mission)
    with tempfile.TemporaryDirectory(prefix="depthpilot-mavproxy-") as workdir:
        expected = drive_mavproxy(args.url, mission, workdir)
        leftovers = [n for n in os.listdir(workdir) if not n.startswith(".")]
        print(f"MAVProxy left in its working directory: {leftovers}", flush=True)
    verify_with_pymavlink(args.url, expected)


if __name__ == "__main__":
    main_guard(main)

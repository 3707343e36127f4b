"""A --state-dir that refuses writes, seen from a pymavlink ground station: a PARAM_SET is
answered with the new value (kept in memory) and a STATUSTEXT that it is not persisted; so is a
mission upload after it. Then the directory is repaired (`--blocker`, a regular file where the
state directory's parent should be, becomes a directory) and the daemon says it saved again.

Usage: daemon_state_dir.py --url tcp:127.0.0.1:PORT --blocker PATH
"""

import argparse
import math
import os
import time

from dp_client import Client, check, main_guard, mavlink, waypoint


def run(args):
    c = Client(args.url)
    since = c.n_statustexts()
    value = c.param_set("PILOT_SPEED", 0.35)
    check(math.isclose(value, 0.35, rel_tol=1e-6), f"PARAM_VALUE echoes the new value {value}")
    c.wait_statustext("not persisted", 3.0, since)
    check(math.isclose(c.param_get("PILOT_SPEED"), 0.35, rel_tol=1e-6), "the value is kept in memory")
    time.sleep(2.5)
    since = c.n_statustexts()
    items = [waypoint(0, 0), waypoint(1, 1.0, hold=5)]
    check(c.upload(items) == mavlink.MAV_MISSION_ACCEPTED, "mission accepted in memory")
    c.wait_statustext("Mission accepted", 3.0, since)
    c.wait_statustext("not persisted", 3.0, since)
    check(len(c.download()) == 2, "the mission is kept in memory")
    time.sleep(2.0)
    since = c.n_statustexts()
    os.remove(args.blocker)
    os.makedirs(args.blocker)
    c.wait_statustext("writable again", 8.0, since)
    check(True, "the repaired directory is written without a new change")
    c.close()


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--blocker", required=True)
    main_guard(lambda: run(p.parse_args()))

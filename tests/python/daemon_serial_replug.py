"""A serial vehicle link whose device goes away and comes back under the same path (USB
re-enumeration), seen from a pymavlink ground station. The test unplugs the device after this
script prints READY and plugs a new one in after a few seconds. Expected: one STATUSTEXT that the
link is down and being reopened, one that it was reopened (not one per retry), and the vehicle's
depth telemetry and heartbeat back.

Usage: daemon_serial_replug.py --url tcp:127.0.0.1:PORT
"""

import argparse

from dp_client import Client, check, main_guard


def count(c, fragment):
    return sum(fragment in s for s in c.statustext_since(0))


def run(args):
    c = Client(args.url)
    c.wait(lambda: len(c.series("DP_Z")) > 5, 15, "depth telemetry over the serial link")
    print("READY", flush=True)
    c.wait_statustext("reopening", 10.0, 0)
    c.wait_statustext("vehicle link lost", 10.0, 0)
    n = len(c.series("DP_Z"))
    c.wait_statustext("reopened", 20.0, 0)
    c.wait_statustext("vehicle link back", 10.0, 0)
    c.wait(lambda: len(c.series("DP_Z")) > n + 5, 10.0, "depth telemetry again")
    check(True, "serial device reopened by path: vehicle link back, depth telemetry again")
    check(count(c, "reopening") == 1, f"link down said once ({count(c, 'reopening')})")
    check(count(c, "reopened") == 1, f"reopened said once ({count(c, 'reopened')})")
    c.close()


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    main_guard(lambda: run(p.parse_args()))

"""Reads one parameter of a vehicle (the bundled simulator) as a ground station would:
PARAM_REQUEST_READ by name, prints `NAME VALUE`. Usage: vehicle_param.py URL NAME"""

import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402


def main():
    url, name = sys.argv[1], sys.argv[2]
    master = mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="ardupilotmega")
    if master.wait_heartbeat(timeout=10) is None:
        print("no heartbeat")
        return 1
    deadline = time.time() + 10
    while time.time() < deadline:
        master.mav.param_request_read_send(master.target_system, 1, name.encode(), -1)
        msg = master.recv_match(type="PARAM_VALUE", blocking=True, timeout=1)
        if msg is not None and msg.param_id == name:
            print(f"{name} {msg.param_value:.4f}")
            return 0
    print(f"no PARAM_VALUE for {name}")
    return 1


if __name__ == "__main__":
    sys.exit(main())

"""A depth-telemetry gap during AUTO, seen from a pymavlink ground station: the separate
`depthpilot-sim` process the daemon flies is frozen with SIGSTOP for longer than FS_DEPTH_TIMEOUT
and FS_VEH_TIMEOUT, then resumed with SIGCONT. Expected, as ArduSub users expect of a failsafe
that clears: MANUAL and neutral thrust during the gap; on return ALT_HOLD at the depth the
vehicle is at (HEARTBEAT), a STATUSTEXT saying so, the mission PAUSED at the item it was flying
(MISSION_CURRENT), and AUTO resumes it from there to "Mission complete".

Usage: daemon_depth_gap.py --url tcp:127.0.0.1:PORT --sim-pid PID --gap 6 --speedup 5
"""

import argparse
import os
import signal
import time

from dp_client import Client, check, main_guard, mavlink, waypoint

MANUAL, ALT_HOLD, AUTO = 19, 2, 3


def mission_current(c, since):
    return c.wait_message("MISSION_CURRENT", 3.0, since=since)


def run(args):
    c = Client(args.url)
    c.wait(lambda: c.value("DP_Z") is not None, 10, "depth telemetry")
    items = [waypoint(0, 0), waypoint(1, 1.0, hold=20), waypoint(2, 2.0, hold=30), waypoint(3, 1.0, hold=5)]
    check(c.upload(items) == mavlink.MAV_MISSION_ACCEPTED, "mission of 3 items accepted")
    check(c.arm() == mavlink.MAV_RESULT_ACCEPTED, "armed")
    c.wait(c.armed, 5, "armed heartbeat")
    check(c.command(mavlink.MAV_CMD_MISSION_START) == mavlink.MAV_RESULT_ACCEPTED, "MISSION_START")
    wall = lambda sim_s: sim_s / args.speedup * 3.0 + 5.0  # noqa: E731
    c.wait(lambda: mission_current(c, c.mark()).seq == 2, wall(60), "flying item 2")
    c.wait(lambda: (c.value("DP_Z") or 0.0) > 1.8, wall(30), "near 2 m on item 2")

    # --- the gap: the vehicle process frozen ---------------------------------------------------
    since = c.n_statustexts()
    os.kill(args.sim_pid, signal.SIGSTOP)
    try:
        c.wait_statustext("Failsafe: depth stale", 3.0, since)
        c.wait(lambda: c.heartbeat_mode() == MANUAL, 2.0, "MANUAL during the gap")
        c.wait_statustext("vehicle link lost", 5.0, since)
        time.sleep(max(0.0, args.gap - 4.0))
    finally:
        os.kill(args.sim_pid, signal.SIGCONT)
    check(True, f"{args.gap} s gap: depth stale, MANUAL, vehicle link lost")

    # --- return: hold where it is, tell the GCS, mission resumable ----------------------------
    c.wait_statustext("Failsafe cleared: vehicle link back", 5.0, since)
    c.wait_statustext("Depth back: holding", 5.0, since)
    text = [s for s in c.statustext_since(since) if "Depth back" in s][-1]
    check("AUTO resumes #2" in text, f"STATUSTEXT {text!r}")
    c.wait(lambda: c.heartbeat_mode() == ALT_HOLD, 2.0, "ALT_HOLD in HEARTBEAT")
    check(c.armed(), "still armed")
    held = float(text.split("holding ")[1].split(" m")[0])
    check(abs(held - 2.0) < 0.2, f"holding the depth it is at: {held:.2f} m")
    current = mission_current(c, c.mark())
    check(current.seq == 2 and current.mission_state == mavlink.MISSION_STATE_PAUSED,
          f"MISSION_CURRENT seq {current.seq} state {current.mission_state}: item 2 paused")
    time.sleep(wall(10) - 5.0)
    z = c.value("DP_Z")
    check(abs(z - held) < 0.1, f"ALT_HOLD holds: {z:.3f} m after 10 s of vehicle time")
    check(c.set_mode("AUTO") == mavlink.MAV_RESULT_ACCEPTED, "AUTO again")
    current = mission_current(c, c.mark())
    check(current.seq == 2 and current.mission_state == mavlink.MISSION_STATE_ACTIVE,
          f"resumed at item {current.seq} (state {current.mission_state})")
    c.wait_statustext("Mission complete", wall(70), since)
    check(True, "the resumed mission completes")
    c.close()


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--sim-pid", type=int, required=True)
    p.add_argument("--gap", type=float, default=6.0)
    p.add_argument("--speedup", type=float, default=5.0)
    main_guard(lambda: run(p.parse_args()))

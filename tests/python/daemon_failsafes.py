"""The failsafes seen from a pymavlink ground station, against
`depthpilot run --vehicle sim: --speedup 10` with the simulator's fault schedule set by --sim-param:

1. the ground station stops its HEARTBEAT -> STATUSTEXT "Failsafe: GCS ..." and ALT_HOLD (2) in
   the daemon's HEARTBEAT (FS_GCS_ENABLE 3, the default); heartbeat back -> "cleared";
2. the depth sensor freezes (SIM_FRZ_T/SIM_FRZ_LEN) -> STATUSTEXT "Failsafe: depth frozen" and
   MANUAL (19), neutral thrust; it moves again -> "cleared";
3. the vehicle link closes (SIM_LINK_T/SIM_LINK_LEN) -> STATUSTEXT "vehicle link lost"; it reopens
   -> "vehicle link back".

Fault times are simulator seconds (= vehicle time_boot_ms, seen in the daemon's NAMED_VALUE_FLOAT);
the GCS timeout and the vehicle-link timeout are wall-clock seconds.

Usage: daemon_failsafes.py --url tcp:127.0.0.1:PORT --speedup 10 --freeze-at 120 --freeze-len 5
       --link-at 150 --link-len 40 --gcs-timeout 1.5
"""

import argparse
import time

from dp_client import Client, Failure, check, main_guard, mavlink

MANUAL, ALT_HOLD, GUIDED = 19, 2, 4
HOLD = 2.0


def vehicle_time(c):
    series = c.series("DP_Z")
    return series[-1][0] if series else 0.0


def wall_for(args, sim_s):
    """Wall seconds that cover `sim_s` of vehicle time, with margin for a loaded machine."""
    return sim_s / args.speedup * 3.0 + 3.0


def wait_vehicle_time(c, args, t, what):
    now = vehicle_time(c)
    if now > t:
        raise Failure(f"vehicle time {now:.1f} s already past {t:.1f} s before {what}: schedule too early")
    c.wait(lambda: vehicle_time(c) >= t, wall_for(args, t - now), f"vehicle time {t:.1f} s ({what})")


def depth_near(c, depth, within):
    z = c.value("DP_Z")
    return z is not None and abs(z - depth) < within


def run(args):
    c = Client(args.url)
    c.wait(lambda: c.value("DP_Z") is not None, 10, "depth telemetry")
    check(c.arm() == mavlink.MAV_RESULT_ACCEPTED, "arm accepted by the vehicle")
    c.wait(c.armed, 5, "armed heartbeat")
    check(c.set_mode("GUIDED") == mavlink.MAV_RESULT_ACCEPTED, "GUIDED")
    c.depth_target_global(HOLD)
    c.wait(lambda: depth_near(c, HOLD, 0.05), wall_for(args, 40), f"GUIDED reaches {HOLD} m")
    check(True, f"GUIDED holds {HOLD} m at vehicle time {vehicle_time(c):.1f} s")

    # --- 1. GCS heartbeat lost ------------------------------------------------------------------
    since = c.n_statustexts()
    c.send_heartbeats = False
    time.sleep(0.05)  # a beat already being sent when the flag dropped is the last one
    with c.lock:
        t_stop = c.last_heartbeat_sent
    c.wait_statustext("Failsafe: GCS", args.gcs_timeout + 3.0, since)
    # Timed from the last heartbeat sent: they go out once a second, so stopping the sender
    # is up to 1 s after the daemon last heard one.
    waited = time.time() - t_stop
    check(waited >= args.gcs_timeout - 0.1, f"GCS failsafe after {waited:.1f} s (FS_GCS_TIMEOUT {args.gcs_timeout} s)")
    c.wait(lambda: c.heartbeat_mode() == ALT_HOLD, 2.0, "ALT_HOLD in HEARTBEAT")
    check(True, "GCS heartbeat lost: STATUSTEXT and ALT_HOLD in HEARTBEAT")
    time.sleep(1.0)
    check(depth_near(c, HOLD, 0.1), f"ALT_HOLD holds the depth: {c.value('DP_Z'):.3f} m")
    since = c.n_statustexts()
    c.send_heartbeats = True
    c.wait_statustext("Failsafe cleared: GCS", 3.0, since)
    check(c.heartbeat_mode() == ALT_HOLD, "GCS back: failsafe cleared, still ALT_HOLD")

    # --- 2. depth frozen ------------------------------------------------------------------------
    wait_vehicle_time(c, args, args.freeze_at - 2.0, "the freeze")
    since = c.n_statustexts()
    c.wait_statustext("Failsafe: depth frozen", wall_for(args, 5.0), since)
    c.wait(lambda: c.heartbeat_mode() == MANUAL, 2.0, "MANUAL in HEARTBEAT")
    t_trip = vehicle_time(c)
    check(args.freeze_at + 0.9 <= t_trip <= args.freeze_at + 2.5,
          f"depth frozen at {args.freeze_at} s: STATUSTEXT and MANUAL at {t_trip:.1f} s")
    check(c.set_mode("ALT_HOLD") == mavlink.MAV_RESULT_DENIED, "ALT_HOLD refused on a frozen depth")
    c.wait_statustext("Failsafe cleared: depth", wall_for(args, args.freeze_len + 2.0), since)
    check(vehicle_time(c) >= args.freeze_at + args.freeze_len - 0.5, "cleared when the depth moves again")
    check(depth_near(c, HOLD, 0.1), f"neutral thrust kept the depth: {c.value('DP_Z'):.3f} m")
    check(c.set_mode("ALT_HOLD") == mavlink.MAV_RESULT_ACCEPTED, "ALT_HOLD accepted again")

    # --- 3. vehicle link closed -----------------------------------------------------------------
    wait_vehicle_time(c, args, args.link_at - 2.0, "the link closure")
    since = c.n_statustexts()
    c.wait_statustext("vehicle link lost", wall_for(args, args.link_len), since)
    check(True, "vehicle link closed: STATUSTEXT 'vehicle link lost'")
    c.wait_statustext("vehicle link back", wall_for(args, args.link_len) + 5.0, since)
    check(True, "vehicle link reopened: STATUSTEXT 'vehicle link back'")
    c.wait(lambda: vehicle_time(c) > args.link_at + args.link_len, 5.0, "depth telemetry after the link")
    check(c.heartbeat_mode() == MANUAL, "left the depth mode while the depth was stale")
    # The vehicle's own pilot-input failsafe (3 s without MANUAL_CONTROL) disarmed it meanwhile.
    c.wait(lambda: not c.armed(), 3.0, "vehicle disarmed by its own failsafe")
    check(c.arm() == mavlink.MAV_RESULT_ACCEPTED, "re-armed after the link came back")
    check(c.set_mode("ALT_HOLD") == mavlink.MAV_RESULT_ACCEPTED, "ALT_HOLD after the link came back")
    c.close()


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--speedup", type=float, default=10.0)
    p.add_argument("--gcs-timeout", type=float, default=1.5)
    p.add_argument("--freeze-at", type=float, required=True)
    p.add_argument("--freeze-len", type=float, required=True)
    p.add_argument("--link-at", type=float, required=True)
    p.add_argument("--link-len", type=float, required=True)
    main_guard(lambda: run(p.parse_args()))

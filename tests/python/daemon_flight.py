"""A pymavlink user's session against `depthpilot run --vehicle sim: --speedup 20`:
parameters, the paper's triangle as a mission, arming, MISSION_START, mode changes, depth setpoints,
and bad input that must be refused without changing anything.

Usage: daemon_flight.py --url tcp:127.0.0.1:PORT --mission mission/triangle.waypoints --speedup 20
"""

import argparse
import math
import time

from dp_client import Client, check, load_waypoints, main_guard, mavlink, mean_abs_error, waypoint

CONTRACT_PARAMS = [
    "MPC_P", "MPC_M", "MPC_TC", "MPC_ALPHA_MODE", "MPC_ALPHA", "MPC_E1", "MPC_E2", "MPC_U_MAX",
    "MPC_DU_MAX", "REF_LOOKAHEAD_N", "REF_PREVIEW", "REF_VSPEED", "DP_MAX_DEPTH", "FS_GCS_ENABLE",
    "FS_GCS_TIMEOUT", "FS_DEPTH_TIMEOUT",
]

# The triangle tracked by the MPC in the simulator: the bound the mission's mean absolute error
# must stay within (measured 0.0067-0.0069 m with the defaults: full preview + Kalman; the paper's
# vehicle: 0.04 m).
TRIANGLE_MAE_BOUND = 0.02


def sim_seconds(args, seconds):
    """Wall seconds that cover `seconds` of vehicle time, with margin."""
    return seconds / args.speedup * 1.5 + 2.0


def wait_depth(c, args, depth, within, sim_s, what):
    def near():
        z = c.value("DP_Z")
        return z is not None and abs(z - depth) < within

    c.wait(near, sim_seconds(args, sim_s), what)


def run(args):
    c = Client(args.url)
    hb = c.master.messages["HEARTBEAT"]
    check(hb.type == mavlink.MAV_TYPE_SUBMARINE and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
          "heartbeat: SUBMARINE / ARDUPILOTMEGA")

    # --- parameters: read all, set one and read it back -------------------------------------
    values, count = c.fetch_all_params()
    check(len(values) == count, f"all {count} parameters arrive with unique indices")
    for name in CONTRACT_PARAMS:
        check(name in values, f"contract parameter {name} present")
    check(values["MPC_P"][0] == 80 and values["MPC_P"][1] == mavlink.MAV_PARAM_TYPE_INT32, "MPC_P = 80, INT32 (C-cast)")
    echoed = c.param_set("MPC_E1", 0.07)
    check(abs(echoed - 0.07) < 1e-6, "PARAM_SET MPC_E1 = 0.07 echoed")
    check(abs(c.param_get("MPC_E1") - 0.07) < 1e-6, "MPC_E1 reads back 0.07")
    check(abs(c.param_set("MPC_E1", float("nan")) - 0.07) < 1e-6, "NaN refused, old value echoed")
    check(c.param_set("MPC_P", 100000) == 80, "out-of-range MPC_P refused, 80 echoed")
    since = c.n_statustexts()
    c.send("param_set_send", c.master.target_system, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    c.wait_statustext("NO_SUCH_PARAM", 3.0, since)
    check(True, "unknown parameter name answered by STATUSTEXT")
    c.param_set("MPC_E1", 0.05)

    # --- mission: upload the paper's triangle, read it back item by item ---------------------
    items = load_waypoints(args.mission)
    result = c.upload(items)
    check(result == mavlink.MAV_MISSION_ACCEPTED, f"triangle ({len(items)} items) accepted")
    back = c.download()
    check(len(back) == len(items), "download has as many items")
    for up, down in zip(items[1:], back[1:]):
        if up.command != down.command or abs(up.z - down.z) > 1e-3 or abs(up.param1 - down.param1) > 1e-3:
            check(False, f"item {up.seq} differs on readback")
    check(True, "every item reads back unchanged")

    # --- bad missions keep the old one ------------------------------------------------------
    bad = [waypoint(0, 0), waypoint(1, 1.0), waypoint(2, 1.0, command=31000)]
    check(c.upload(bad) == mavlink.MAV_MISSION_UNSUPPORTED, "unknown mission command: MAV_MISSION_UNSUPPORTED")
    deep = [waypoint(0, 0), waypoint(1, 500.0)]
    check(c.upload(deep) == mavlink.MAV_MISSION_INVALID_PARAM7, "deeper than DP_MAX_DEPTH: INVALID_PARAM7")
    check(c.upload([waypoint(0, 0), waypoint(1, 1), waypoint(2, 2)], abandon_after=1) is None, "upload abandoned half way")
    time.sleep(6.0)  # past the vehicle's item timeout and retries
    check(len(c.download()) == len(items), "old mission kept after refused and abandoned uploads")

    # --- fly the mission ---------------------------------------------------------------------
    c.wait(lambda: c.value("DP_Z") is not None, 10, "depth telemetry")
    check(c.set_mode("GUIDED") == mavlink.MAV_RESULT_ACCEPTED, "GUIDED while disarmed (QGC Start Mission order)")
    check(c.arm() == mavlink.MAV_RESULT_ACCEPTED, "arm accepted by the vehicle")
    c.wait(c.armed, 5, "armed heartbeat")
    wait_depth(c, args, c.value("DP_ZD"), 0.2, 30, "GUIDED holds depth")
    since = c.mark()
    check(c.command(mavlink.MAV_CMD_MISSION_START) == mavlink.MAV_RESULT_ACCEPTED, "MISSION_START accepted")
    c.wait(lambda: c.heartbeat_mode() == 3, 3, "AUTO in heartbeat")
    t_start = c.series("DP_Z")[-1][0]
    reached = set()
    deadline = time.time() + sim_seconds(args, 420)
    last_seq = len(items) - 1
    while time.time() < deadline and last_seq not in reached:
        for m in c.since(since):
            if m.get_type() == "MISSION_ITEM_REACHED":
                reached.add(m.seq)
        time.sleep(0.05)
    check(last_seq in reached, f"MISSION_ITEM_REACHED up to item {last_seq} ({len(reached)} reached)")
    # The paper measures after the first leg; skip the first 20 s of transient.
    mae, n = mean_abs_error(c.series("DP_Z"), c.series("DP_ZD"), t_from=t_start + 20.0)
    print(f"triangle mission MAE {mae:.4f} m over {n} steps", flush=True)
    check(mae < TRIANGLE_MAE_BOUND, f"triangle MAE {mae:.4f} m < {TRIANGLE_MAE_BOUND} m")

    # --- ALT_HOLD with a depth step by SET_POSITION_TARGET_GLOBAL_INT ------------------------
    c.master.set_mode("ALT_HOLD")  # pymavlink's ArduSub path: SET_MODE / DO_SET_MODE
    c.wait(lambda: c.heartbeat_mode() == 2, 5, "ALT_HOLD by set_mode('ALT_HOLD')")
    check(True, "set_mode('ALT_HOLD') as written for ArduSub")
    c.depth_target_global(1.5)
    wait_depth(c, args, 1.5, 0.05, 80, "ALT_HOLD reaches 1.5 m")
    check(True, "ALT_HOLD depth step to 1.5 m by SET_POSITION_TARGET_GLOBAL_INT")

    # --- bad setpoints change nothing ----------------------------------------------------------
    for bad_depth, what in [(float("nan"), "NaN"), (-1.0, "negative"), (500.0, "too deep")]:
        since = c.n_statustexts()
        c.depth_target_global(bad_depth)
        c.wait_statustext("refused", 3.0, since)
        time.sleep(0.5)
        check(abs(c.value("DP_ZD") - 1.5) < 1e-6, f"{what} setpoint refused, target stays 1.5 m")

    # --- GUIDED setpoints ----------------------------------------------------------------------
    check(c.set_mode("GUIDED") == mavlink.MAV_RESULT_ACCEPTED, "GUIDED")
    c.depth_target_local(2.5)
    wait_depth(c, args, 2.5, 0.05, 80, "GUIDED reaches 2.5 m (LOCAL_NED)")
    check(True, "GUIDED SET_POSITION_TARGET_LOCAL_NED to 2.5 m")
    c.depth_target_local(-0.5, mavlink.MAV_FRAME_LOCAL_OFFSET_NED)
    wait_depth(c, args, 2.0, 0.05, 60, "GUIDED offset -0.5 m")
    check(True, "GUIDED LOCAL_OFFSET_NED 0.5 m up")
    check(c.command(mavlink.MAV_CMD_DO_CHANGE_ALTITUDE, (-1.0,)) == mavlink.MAV_RESULT_ACCEPTED, "DO_CHANGE_ALTITUDE -1 m")
    wait_depth(c, args, 1.0, 0.05, 60, "DO_CHANGE_ALTITUDE reaches 1 m")
    check(c.command(mavlink.MAV_CMD_DO_CHANGE_ALTITUDE, (5.0,)) == mavlink.MAV_RESULT_DENIED, "altitude above the surface DENIED")

    # --- commands ------------------------------------------------------------------------------
    check(c.command(31999) == mavlink.MAV_RESULT_UNSUPPORTED, "unknown command UNSUPPORTED")
    check(c.set_mode("POSHOLD") == mavlink.MAV_RESULT_UNSUPPORTED, "POSHOLD (16) UNSUPPORTED")
    since = c.mark()
    check(c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, (148,)) == mavlink.MAV_RESULT_ACCEPTED, "REQUEST_MESSAGE(AUTOPILOT_VERSION)")
    av = c.wait_message("AUTOPILOT_VERSION", 3, since=since)
    check(av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
          "AUTOPILOT_VERSION capabilities MAVLINK2 | MISSION_INT")

    # --- garbage on the GCS port ---------------------------------------------------------------
    beats = c.heartbeats
    with c.lock:
        c.master.write(bytes(range(256)) * 20 + b"\xfd\x09\x00\x00" + bytes(40))
    c.wait(lambda: c.heartbeats >= beats + 2, 5, "heartbeats continue after garbage")
    check(True, "garbage bytes ignored, heartbeats continue")

    # --- SURFACE -------------------------------------------------------------------------------
    check(c.set_mode("SURFACE") == mavlink.MAV_RESULT_ACCEPTED, "SURFACE")
    wait_depth(c, args, 0.0, 0.1, 60, "surfaced")
    check(True, "SURFACE brings the vehicle to the surface")
    check(c.set_mode("MANUAL") == mavlink.MAV_RESULT_ACCEPTED, "MANUAL")
    c.close()


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--mission", required=True)
    p.add_argument("--speedup", type=float, default=20.0)
    main_guard(lambda: run(p.parse_args()))

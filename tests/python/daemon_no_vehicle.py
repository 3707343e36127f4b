"""What a pymavlink ground station sees of the vehicle link and the depth sensor.

--expect absent (daemon run with a vehicle address nobody answers): HEARTBEAT system_status
UNINIT, then CRITICAL once FS_VEH_TIMEOUT has passed; SYS_STATUS with the depth sensor, depth
control and motor outputs present but not healthy, and no GEOFENCE present bit (healthy); a STATUSTEXT "no vehicle"
when the timeout passes and again 10 s later while it lasts.
--expect present (daemon on its simulator): STANDBY and every present sensor healthy.

Usage: daemon_no_vehicle.py --url tcp:127.0.0.1:PORT --expect absent|present
"""

import argparse
import time

from dp_client import Client, check, main_guard, mavlink

SENSORS = {
    "depth sensor": mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
    "depth control": mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL,
    "motor outputs": mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
}


def sys_status(c):
    return c.wait_message("SYS_STATUS", 3.0)


def check_sensors(status, healthy):
    check(status.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_GEOFENCE == 0, "no GEOFENCE bit")
    # Nothing to breach: healthy, as ArduPilot reports it (a clear bit reads as a breach).
    check(status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_GEOFENCE, "GEOFENCE healthy")
    for name, bit in SENSORS.items():
        check(status.onboard_control_sensors_present & bit and status.onboard_control_sensors_enabled & bit,
              f"{name} present and enabled")
        ok = bool(status.onboard_control_sensors_health & bit)
        check(ok == healthy, f"{name} {'healthy' if ok else 'not healthy'}")


def run(args):
    c = Client(args.url)
    hb = c.master.messages["HEARTBEAT"]
    if args.expect == "present":
        c.wait(lambda: c.value("DP_Z") is not None, 10, "depth telemetry")
        time.sleep(1.5)
        check_sensors(sys_status(c), True)
        hb = c.wait_message("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1)
        check(hb.system_status == mavlink.MAV_STATE_STANDBY, f"HEARTBEAT system_status {hb.system_status}: STANDBY")
        c.close()
        return
    check(hb.system_status in (mavlink.MAV_STATE_UNINIT, mavlink.MAV_STATE_CRITICAL),
          f"first HEARTBEAT system_status {hb.system_status}: UNINIT or CRITICAL, not STANDBY")
    check_sensors(sys_status(c), False)

    def seen():
        return sum("no vehicle" in s for s in c.statustext_since(0))

    c.wait(lambda: seen() >= 1, 13.0, "STATUSTEXT 'no vehicle'")
    first = time.time()
    hb = c.wait_message("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1)
    check(hb.system_status == mavlink.MAV_STATE_CRITICAL, f"HEARTBEAT system_status {hb.system_status}: CRITICAL")
    c.wait(lambda: seen() >= 2, 13.0, "the STATUSTEXT repeated")
    check(8.0 < time.time() - first < 12.0, f"repeated after {time.time() - first:.1f} s while the link is down")
    check_sensors(sys_status(c), False)
    c.close()


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--expect", choices=["absent", "present"], required=True)
    main_guard(lambda: run(p.parse_args()))

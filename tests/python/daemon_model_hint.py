"""What a pymavlink ground station is told about the controller's model on an ArduSub vehicle.

--expect hint (daemon run on an ArduSub-faced vehicle with the bundled model): one STATUSTEXT
naming `depthpilot autotune` and the shipped BlueROV2 config, and no repeat.
--expect none (a config with a model of its own, or the embedded simulator): the vehicle's depth
telemetry arrives and no such STATUSTEXT.

Usage: daemon_model_hint.py --url tcp:127.0.0.1:PORT --expect hint|none [--seconds S]
"""

import argparse
import time

from dp_client import Client, check, main_guard


def run(args):
    c = Client(args.url)
    c.wait(lambda: c.value("DP_Z") is not None, args.seconds, "depth telemetry from the vehicle")

    def hints():
        return [s for s in c.statustext_since(0) if "autotune" in s]

    if args.expect == "hint":
        c.wait(lambda: hints(), args.seconds, "STATUSTEXT naming autotune")
        check("config/bluerov2-ardusub.toml" in hints()[0], f"names the shipped config: {hints()[0]!r}")
        print(f"told: {hints()[0]}", flush=True)
    # Long enough for a repeat to show (the daemon's checks run once a second).
    time.sleep(3.0)
    want = 1 if args.expect == "hint" else 0
    check(len(hints()) == want, f"{len(hints())} hints, want {want}: {hints()}")
    c.close()


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--expect", choices=["hint", "none"], required=True)
    p.add_argument("--seconds", type=float, default=10.0)
    main_guard(lambda: run(p.parse_args()))

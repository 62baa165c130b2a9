"""`python -m drivers.ur5e.emulator --host 127.0.0.2 --version 5.15 [--rig FILE] [faults…]` (see __init__)."""
from __future__ import annotations

import argparse
import sys

from drivers.ur5e.emulator import Faults, parse_version, run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m drivers.ur5e.emulator",
                                 description="UR5e controller emulator for the genuine ur_rtde client")
    ap.add_argument("--host", default="127.0.0.1", help="address to listen on (one emulator per address)")
    ap.add_argument("--version", default="5.15", help="controller software version to report, e.g. 5.4, 5.15, 5.23")
    ap.add_argument("--rig", help="rig TOML (default: the built-in simulated rig)")
    ap.add_argument("--gripper-output", default="tool:0",
                    help="digital output driving the gripper: standard:N, configurable:N or tool:N")
    ap.add_argument("--gripper-open-low", action="store_true", help="the gripper opens when the output is low")
    ap.add_argument("--drop-at", type=float, metavar="T", help="close every socket at controller time T (s)")
    ap.add_argument("--protective-stop-at", type=float, metavar="T", help="protective stop at controller time T (s)")
    ap.add_argument("--latency-ms", type=float, default=0.0, help="delay of each outgoing RTDE data package")
    ap.add_argument("--jitter-ms", type=float, default=0.0, help="± uniform jitter added to that delay")
    ap.add_argument("--realtime", type=int, metavar="PRIORITY",
                    help="run every emulator thread under SCHED_FIFO PRIORITY (1-98) when permitted")
    ap.add_argument("--cpu", type=int, metavar="N", help="run the emulator on CPU N only")
    a = ap.parse_args(argv)
    try:
        parse_version(a.version)
        faults = Faults(drop_at_s=a.drop_at, protective_stop_at_s=a.protective_stop_at,
                        latency_s=a.latency_ms / 1e3, jitter_s=a.jitter_ms / 1e3)
    except ValueError as e:
        print(f"emulator: {e}", file=sys.stderr)
        return 2
    from throwctl.rig import RigError, load_rig      # the only place the emulator touches throwctl

    try:
        rig = load_rig(a.rig).with_backend("sim")     # the cell it emulates, simulated
    except RigError as e:
        print(f"emulator: {e}", file=sys.stderr)
        return 2
    try:
        run(a.host, a.version, rig.cell(), rig.arm, faults, gripper_output=a.gripper_output,
            gripper_open_high=not a.gripper_open_low, realtime_priority=a.realtime, cpu=a.cpu)
    except OSError as e:
        print(f"emulator: cannot listen on {a.host}: {e}", file=sys.stderr)
        return 1
    except ValueError as e:
        print(f"emulator: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""`throwctl doctor`: is this UR controller ready for throwctl, and if not, what to fix."""
from __future__ import annotations

import re
import socket
from dataclasses import asdict, dataclass

from drivers.ur5e.dashboard_client import Dashboard, DashboardError
from drivers.base import ConnectionLost
from drivers.ur5e.probe import inputs_in_use, rtde_answers

PORTS = {29999: "dashboard", 30003: "script (real-time)", 30004: "RTDE"}
MIN_VERSION = (5, 4)
# what a control interface holds while connected: ur_rtde's in the lower register range, or the upper one
CONTROL_REGISTERS = ("input_int_register_0", "input_int_register_24")


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str
    fix: str = ""

    def to_dict(self) -> dict:
        return asdict(self)


def _reachable(host: str, port: int, timeout: float) -> str | None:
    try:
        socket.create_connection((host, port), timeout=timeout).close()
        return None
    except OSError as e:
        return str(e)


def _output_level(host: str, output: str, timeout: float) -> bool:
    import rtde_receive
    rtde_answers(host, timeout)     # ur_rtde's constructor would wait forever on a server that never answers
    bank, pin = output.split(":")
    rcv = rtde_receive.RTDEReceiveInterface(host)
    try:
        bits = rcv.getActualDigitalOutputBits()
    finally:
        rcv.disconnect()
    return bool(bits >> (16 + int(pin) if bank == "tool" else int(pin)) & 1)


def diagnose(host: str, output: str = "tool:0", open_level: bool = True, timeout: float = 2.0) -> list[Check]:
    closed = {port: err for port in PORTS if (err := _reachable(host, port, timeout))}
    checks = [Check("reach " + ", ".join(f"{what} ({port})" for port, what in PORTS.items()), not closed,
                    "all open" if not closed else "; ".join(f"{port}: {e}" for port, e in closed.items()),
                    "" if not closed else f"check the robot is on, the cable, and that {host} is the "
                    "controller's address (Settings → System → Network on the pendant)")]
    if closed:
        return checks
    try:
        with Dashboard(host, timeout) as dash:
            version = dash.ask("PolyscopeVersion")
            m = re.search(r"(\d+)\.(\d+)\.(\d+)", version)
            ok = bool(m) and tuple(map(int, m.groups()[:2])) >= MIN_VERSION
            checks.append(Check("controller version", ok, version,
                                "" if ok else f"throwctl needs PolyScope ≥ {'.'.join(map(str, MIN_VERSION))}"))
            remote = dash.ask("is in remote control")
            ok = "true" in remote.lower()
            local = host in ("127.0.0.1", "localhost")
            checks.append(Check("remote control", ok or local, remote, "" if ok or local else
                                "enable Remote Control (Settings → System → Remote Control) and switch the "
                                "pendant to Remote mode"))
            mode = dash.ask("robotmode")
            ok = "RUNNING" in mode
            checks.append(Check("robot mode", ok, mode, "" if ok else "power the arm on and release the brakes"))
            safety = dash.ask("safetystatus")
            ok = "NORMAL" in safety
            checks.append(Check("safety", ok, safety, "" if ok else
                                "clear the protective or emergency stop on the pendant"))
            running = dash.ask("running")
            checks.append(Check("program", True, running + (" (throwctl uploads its own)" if "true" not in
                                                            running.lower() else " (throwctl will take over)")))
    except DashboardError as e:
        checks.append(Check("dashboard", False, str(e), "restart the controller's dashboard server"))
        return checks
    try:
        held = inputs_in_use(host, CONTROL_REGISTERS, timeout)
        checks.append(Check("control registers", not held, f"{', '.join(held)} in use" if held else "free",
                            "" if not held else "another client drives the arm (a throwctl session, ur_rtde, a "
                            "ROS driver): stop it first"))
    except ConnectionLost as e:
        checks.append(Check("control registers", False, str(e), "check RTDE is enabled on the controller"))
    try:
        level = _output_level(host, output, timeout)
        holding = level != open_level
        checks.append(Check(f"gripper output {output}", True,
                            f"level {'high' if level else 'low'}: gripper {'closed' if holding else 'open'}",
                            "" if holding else "the gripper is open: close it before a throw"))
    except (RuntimeError, ImportError) as e:       # ConnectionLost is a RuntimeError
        checks.append(Check(f"gripper output {output}", False, str(e), "check RTDE is enabled on the controller"))
    return checks

"""Dashboard server commands (port 29999): one text line in, one line out, compared exactly by the client.

`answer(cmd, snapshot)` returns the reply and, for commands that change the controller, an action to `post()`.
Unknown commands answer `could not understand: '<cmd>'`, so the private commands below are harmless to a
real client:

* `throwctl status` → one JSON line: controller `time`, `holding`, `release_at`, `released_t`, `landing`,
  `projectile` (position, orientation_wxyz), `q`, runtime/safety state, the program's register offset,
  watchdog, digital outputs, TCP offset, and `servo_cycles` / `servo_cycles_without_new_target` (servoJ cycles
  run, and those in which no new servoJ package had arrived: setpoints the controller missed), `clock_stalls` /
  `clock_stalled_s` / `clock_stall_log` (pauses of the controller clock after the emulator's own process
  stalled, their total, and the latest ones as [host perf_counter, seconds late]);
* `throwctl protective-stop` → raise a protective stop now;
* `throwctl target {"position": [x, y, z], "normal": [nx, ny, nz], "radius": r, "sticky": bool}` → move the
  target (`Target set`, or `Target refused: <why>`);
* `throwctl throw N` → the next release is throw N (the simulation draws its jitter from (seed, N)).

Every command that changes the controller is applied by the control cycle before its reply is sent.
"""
from __future__ import annotations

import json

from drivers.ur5e.emulator import controller as C

WELCOME = "Connected: Universal Robots Dashboard Server"
SERIAL_NUMBER = "20235500001"
UNLOCK_REFUSED = ("Cannot unlock protective stop until 5s after occurrence. "
                  "Always inspect cause of protective stop before unlocking")

_SAFETY = {C.SAFETY_NORMAL: "NORMAL", C.SAFETY_PROTECTIVE_STOP: "PROTECTIVE_STOP",
           C.SAFETY_ROBOT_EMERGENCY_STOP: "ROBOT_EMERGENCY_STOP"}
_RUNTIME = {C.RUNTIME_STOPPED: "STOPPED", C.RUNTIME_PLAYING: "PLAYING", C.RUNTIME_PAUSED: "PAUSED"}


def polyscope_version(version: tuple[int, int, int, int]) -> str:
    return "URSoftware {}.{}.{}.{} (Jan 01 2024)".format(*version)


def answer(cmd: str, snapshot, version: tuple[int, int, int, int]):
    """(reply, action or None); an action is fn(controller, t), run on the next control cycle."""
    truth = snapshot.truth
    safety = truth["safety_mode"]
    runtime = truth["runtime_state"]
    fixed = {
        "PolyscopeVersion": polyscope_version(version),
        "get serial number": SERIAL_NUMBER,
        "get robot model": "UR5",
        "is in remote control": "true",
        "robotmode": "Robotmode: RUNNING",
        "safetystatus": f"Safetystatus: {_SAFETY.get(safety, 'NORMAL')}",
        "safetymode": f"Safetymode: {_SAFETY.get(safety, 'NORMAL')}",
        "running": f"Program running: {'true' if runtime == C.RUNTIME_PLAYING else 'false'}",
        "programState": f"{_RUNTIME.get(runtime, 'STOPPED')} rtde_control",
        "get loaded program": "No program loaded",
        "close popup": "closing popup",
        "close safety popup": "closing safety popup",
        "power on": "Powering on",
        "power off": "Powering off",
        "brake release": "Brake releasing",
        "quit": "Disconnected",
    }
    if cmd in fixed:
        return fixed[cmd], None
    if cmd == "stop":
        return "Stopped", lambda c, t: c.stop_program(t)
    if cmd == "play":
        if safety != C.SAFETY_NORMAL or (runtime == C.RUNTIME_STOPPED and truth.get("program_register_offset") is None
                                         and not truth.get("has_last_program")):
            return "Failed to execute: play", None
        return "Starting program", lambda c, t: c.play(t)
    if cmd == "pause":
        if runtime != C.RUNTIME_PLAYING:
            return "Failed to execute: pause", None
        return "Pausing program", lambda c, t: c.pause(t)
    if cmd == "unlock protective stop":
        since = truth["time"] - (truth["protective_stop_t"] or 0.0)
        if safety == C.SAFETY_PROTECTIVE_STOP and since < C.UNLOCK_AFTER_S:
            return UNLOCK_REFUSED, None
        return "Protective stop releasing", lambda c, t: c.unlock_protective_stop(t)
    if cmd == "throwctl status":
        return json.dumps(truth, separators=(",", ":")), None
    if cmd == "throwctl protective-stop":
        return "Protective stop triggered", lambda c, t: c.protective_stop(t, "dashboard request")
    if cmd.startswith("throwctl target "):
        try:
            d = json.loads(cmd[len("throwctl target "):])
            position = [float(x) for x in d["position"]]
            normal = [float(x) for x in d["normal"]]
            radius, sticky = float(d["radius"]), bool(d["sticky"])
            if len(position) != 3 or len(normal) != 3 or sum(x * x for x in normal) < 1e-18 or radius <= 0:
                raise ValueError("position and normal need 3 values, the normal must not be zero, radius > 0")
        except (ValueError, KeyError, TypeError) as e:
            return f"Target refused: {e}", None
        return "Target set", lambda c, t: c.world.set_target(position, normal, radius, sticky)
    if cmd.startswith("throwctl throw "):
        try:
            index = int(cmd[len("throwctl throw "):])
        except ValueError:
            return "Throw refused: the throw index must be an integer", None
        return f"Throw {index}", lambda c, t: c.world.begin_throw(index)
    return f"could not understand: '{cmd}'", None

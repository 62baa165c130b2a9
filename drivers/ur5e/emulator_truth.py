"""Ground truth from throwctl's UR emulator, read over its dashboard port (private `throwctl …` commands).

A real controller answers those commands with "could not understand", so `probe()` returns None on real
hardware and the session then has no ground truth (the camera reports landings there).
"""
from __future__ import annotations

import json
import threading

import numpy as np

from drivers.base import Landing
from drivers.ur5e.dashboard_client import Dashboard, DashboardError

POLL_S = 0.01


class EmulatorTruth:
    source = "emulator_truth"

    def __init__(self, dashboard: Dashboard, first: dict):
        self._dash = dashboard
        self._lock = threading.Lock()
        self._status = first
        self._stop = threading.Event()
        # The loop must not wait on a dashboard round trip: poll in the background, answer from the cache.
        self._thread = threading.Thread(target=self._poll, name="emulator-truth", daemon=True)
        self._thread.start()

    @classmethod
    def probe(cls, host: str) -> "EmulatorTruth | None":
        try:
            dash = Dashboard(host)
            status = json.loads(dash.ask("throwctl status"))
        except (DashboardError, ValueError):
            return None
        return cls(dash, status)

    def _ask(self, command: str) -> str:
        with self._lock:
            return self._dash.ask(command)

    def _poll(self) -> None:
        while not self._stop.wait(POLL_S):
            try:
                self._status = json.loads(self._ask("throwctl status"))
            except (DashboardError, ValueError):
                return       # the emulator went away; the arm driver reports the lost connection

    def refresh(self) -> None:
        self._status = json.loads(self._ask("throwctl status"))

    @property
    def holding(self) -> bool:
        return bool(self._status["holding"])

    @property
    def released_t(self) -> float | None:
        return self._status["released_t"]

    @property
    def landing(self) -> Landing | None:
        d = self._status["landing"]
        return None if d is None else Landing.from_dict(d)

    COUNTERS = ("servo_cycles", "servo_cycles_without_new_target", "clock_stalls", "clock_stalled_s")

    def counters(self) -> dict:
        """The controller's running counts, asked now: servoJ cycles run, those without a new servoJ package,
        the pauses of its clock after the emulator's own process stalled (count, seconds), and
        `clock_stall_log`, the latest pauses as (host perf_counter, seconds late)."""
        self.refresh()
        out = {k: self._status.get(k, 0) for k in self.COUNTERS}
        out["clock_stall_log"] = self._status.get("clock_stall_log", [])
        return out

    def projectile_pose(self) -> tuple[np.ndarray, np.ndarray]:
        p = self._status.get("projectile") or {"position": [np.nan] * 3, "orientation_wxyz": [1.0, 0, 0, 0]}
        return np.array(p["position"]), np.array(p["orientation_wxyz"])

    def set_target(self, position, normal, radius: float, sticky: bool) -> None:
        reply = self._ask("throwctl target " + json.dumps({"position": list(map(float, position)),
                                                           "normal": list(map(float, normal)),
                                                           "radius": float(radius), "sticky": bool(sticky)}))
        if not reply.startswith("Target set"):
            raise DashboardError(f"the emulator did not place the target: {reply}")
        self.refresh()

    def begin_throw(self, index: int) -> None:
        reply = self._ask(f"throwctl throw {int(index)}")
        if not reply.startswith("Throw"):
            raise DashboardError(f"the emulator did not take the throw index: {reply}")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._dash.close()

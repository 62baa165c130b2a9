"""The emulator's view of the robot (`Plant`) and a built-in stand-in for it (`LowPassPlant`).

The controller (`controller.Controller`) owns one plant and is the only caller: every 4 ms cycle, on the
cycle thread, it calls `set_reference` (while an EGM session runs) and `set_output` (when a digital input
mapped from `RAPIDtoRobot.digVal` changes) before `step(dt)`, then reads `joints()` and `cartesian()` for
that cycle's `EgmRobot`. No other thread touches the plant, so a plant needs no locking.

Units are SI: joints in rad, positions in m, quaternions [w, x, y, z]. The EGM layer converts to the
protocol's degrees and millimetres.

`LowPassPlant` is the controller's own servo as EGM documents it: joint references pass a first-order
low-pass (`EGMActJoint \\LpFilter`, 20 Hz by default), clamped to the joint limits, and the measured axes are
the filter's output, `delay_s` later where a drive delay is wanted (default none). No dynamics, no speed or
acceleration limits. The lag a client sees: a reply to cycle k's state comes in after cycle k's step has begun
(the controller sends, then moves: `egm.py`), so it drives cycle k+1's step and shows in cycle k+2's state;
that one period of waiting plus the discrete 20 Hz filter's trail behind a ramp (α = 1 − exp(−dt·2π·fc) =
0.395 at 4 ms, dt/α = 10.1 ms) is ~14 ms, inside the manual's 10–20 ms (RobotStudio users measured 16 ms).
It knows no kinematics: pass `fk` (joints rad → (xyz m, quat wxyz)) for `cartesian()`;
without it the pose is reported as the base frame's origin.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Callable, Protocol, Sequence, runtime_checkable

__all__ = ["Plant", "LowPassPlant", "DELTA_LIMITS_RAD", "DELTA_HOME_RAD"]

# The IRB 360-1/1130-class set of the house (facts: delta-egm.md), axes 1–3; the optional axis 4 rotates the
# platform (2880 °/s on the datasheet); its range here is a choice of the emulator.
DELTA_LIMITS_RAD = ((-0.805, 1.745),) * 3
AXIS4_LIMITS_RAD = (-math.pi, math.pi)
DELTA_HOME_RAD = (0.5, 0.5, 0.5)         # an arbitrary pose inside the limits (upper arms ~29° below level)


@runtime_checkable
class Plant(Protocol):
    """What the emulated controller needs of the robot it moves. All calls come from the cycle thread."""

    def joints(self) -> Sequence[float]:
        """Measured axis positions, rad (their count is the robot's axis count: 3 or 4 for a delta)."""

    def step(self, dt: float) -> None:
        """Advance the robot by dt seconds of controller time (the EGM period, 4 ms)."""

    def set_reference(self, q: Sequence[float]) -> None:
        """The joint reference to follow from now on, rad, already limited to the axis count."""

    def set_output(self, value: bool) -> None:
        """The gripper's digital signal changed (from `RAPIDtoRobot.digVal` or an RWS write)."""

    def cartesian(self) -> tuple[Sequence[float], Sequence[float]]:
        """The TCP pose in the base frame: ([x, y, z] m, [w, x, y, z])."""


class LowPassPlant:
    """Axes that follow a first-order low-pass of the joint reference (the controller's `\\LpFilter`)."""

    def __init__(self, q0: Sequence[float] = DELTA_HOME_RAD,
                 limits: Sequence[tuple[float, float]] | None = None, cutoff_hz: float = 20.0,
                 fk: Callable[[Sequence[float]], tuple[Sequence[float], Sequence[float]]] | None = None,
                 delay_s: float = 0.0):
        n = len(q0)
        if limits is None:
            limits = (DELTA_LIMITS_RAD + (AXIS4_LIMITS_RAD,))[:n] if n <= 4 else None
        if limits is None or len(limits) != n:
            raise ValueError(f"{n} axes need {n} (lower, upper) joint limits")
        if not all(math.isfinite(lo) and math.isfinite(hi) and lo < hi for lo, hi in limits):
            raise ValueError(f"joint limits must be finite with lower < upper, got {limits}")
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise ValueError(f"low-pass cutoff must be a positive frequency, got {cutoff_hz}")
        if not (math.isfinite(delay_s) and 0 <= delay_s <= 1.0):
            raise ValueError(f"servo delay must be 0 to 1 s, got {delay_s}")
        self.limits = tuple((float(lo), float(hi)) for lo, hi in limits)
        self.cutoff_hz = float(cutoff_hz)
        self.tau_s = 1.0 / (2 * math.pi * self.cutoff_hz)
        self.delay_s = float(delay_s)
        self._q = self._clamp(q0)                   # the filter's output
        self._ref = list(self._q)
        self._t = 0.0
        self._history: deque = deque([(0.0, list(self._q))])   # (t, filter output), for the servo delay
        self._measured = list(self._q)
        self._fk = fk
        self.output = False

    def _clamp(self, q: Sequence[float]) -> list[float]:
        return [min(max(float(x), lo), hi) for x, (lo, hi) in zip(q, self.limits)]

    def joints(self) -> list[float]:
        return list(self._measured)

    def set_reference(self, q: Sequence[float]) -> None:
        if len(q) != len(self._q):
            raise ValueError(f"reference has {len(q)} axes, the robot {len(self._q)}")
        self._ref = self._clamp(q)

    def step(self, dt: float) -> None:
        a = 1.0 - math.exp(-dt / self.tau_s)          # exact discretisation of the first-order lag
        self._q = [q + a * (r - q) for q, r in zip(self._q, self._ref)]
        self._t += dt
        h = self._history
        h.append((self._t, list(self._q)))
        when = self._t - self.delay_s
        eps = 1e-9                                      # (sums of dt are not exact: a sample within 1 ns counts)
        while len(h) > 1 and h[1][0] <= when + eps:
            h.popleft()
        if len(h) == 1 or h[0][0] >= when - eps:
            self._measured = list(h[0][1])
        else:                                           # between two steps: interpolate
            (t0, q0), (t1, q1) = h[0], h[1]
            w = (when - t0) / (t1 - t0)
            self._measured = [a0 + w * (b0 - a0) for a0, b0 in zip(q0, q1)]

    def set_output(self, value: bool) -> None:
        self.output = bool(value)

    def cartesian(self) -> tuple[list[float], list[float]]:
        if self._fk is None:
            return [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]
        p, quat = self._fk(self._measured)
        return [float(x) for x in p], [float(x) for x in quat]

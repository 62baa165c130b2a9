"""When to command the gripper open: at the cycle where the arm, as measured, has reached the point of its
trajectory at which the plan commands the release.

The plan's instant is `t_open` after the loop's start on the robot clock: the arm follows its setpoints
`lag` behind, so at that instant it should be at trajectory time `t_open − lag`. That holds only while the
latency from setpoint to motion is the calibrated one, and over RTDE it is not fixed: a setpoint that reaches
the controller after its cycle began waits for the next one, and a client that answers late for a while puts
the whole motion a cycle (2 ms) or more behind the robot clock. At the release that is 2–5 mm of landing
error per millisecond (the UR emulator, lock-step). So the timer asks the measured joint state where the arm
really is: its *phase*, the trajectory time whose setpoint it matches — a Gauss–Newton projection of the
measured q onto the trajectory around the expected time, along the trajectory's velocity — and fires at the
cycle whose phase is nearest the release phase.

An arm more than `max_shift_s` off its plan is not trusted to say where it is: the open is never commanded
further than that from the clock's instant. Pure: the loop feeds it the measured state once a cycle.
"""
from __future__ import annotations

from typing import Callable

Sampler = Callable[[float], tuple]          # trajectory time -> (q, qd, qdd); a function of time only

MAX_SHIFT_S = 0.012      # 6 cycles at 500 Hz: several missed RTDE cycles, never a stalled arm


class ReleaseTimer:
    def __init__(self, sample: Sampler, t_open: float, lag_s: float, period_s: float,
                 max_shift_s: float = MAX_SHIFT_S):
        self.sample, self.t_open, self.lag, self.half = sample, t_open, lag_s, 0.5 * period_s
        self.max_shift = max_shift_s
        self.shift_s: float | None = None   # at the firing cycle: the arm's phase − the clock's (+: arm behind)

    def phase(self, t: float, q) -> float:
        """The trajectory time whose setpoint the measured q matches, near the clock's t − lag (within
        ±max_shift; the clock's when the trajectory is at rest there)."""
        q = q.tolist() if hasattr(q, "tolist") else q
        guess = t - self.lag
        tau = guess
        for _ in range(2):
            qp, vp, _ = self.sample(tau)
            vv = sum(v * v for v in vp)
            if vv < 1e-12:
                return guess
            tau += sum((a - b) * v for a, b, v in zip(q, qp, vp)) / vv
            tau = min(max(tau, guess - self.max_shift), guess + self.max_shift)
        return tau

    def due(self, t: float, q) -> bool:
        """Command the open in this cycle? `t`: the measured sample's time since the loop's start."""
        if t < self.t_open - self.max_shift - self.half:
            return False
        if t >= self.t_open + self.max_shift - self.half:
            fire = True                       # bounded: never later than max_shift after the clock's instant
            shift = t - self.t_open
        else:
            shift = t - self.lag - self.phase(t, q)          # how far the arm is behind its clock instant
            fire = t - shift >= self.t_open - self.half     # the arm's own time has reached the instant
        if fire:
            self.shift_s = shift
        return fire

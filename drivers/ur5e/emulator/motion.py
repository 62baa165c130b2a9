"""Joint-space motions the emulated controller generates, one setpoint per 2 ms control cycle.

Each motion is asked `setpoint(t)` once per cycle and answers (t', q, qd, qdd): the commanded state and the
controller time t' it is for (t itself, except for servoj below), or None when nothing needs sending this
cycle. `finished(t)` is True once the commanded motion is at rest at its end; the controller adds the arm's
servo lag before it reports done.

* `Trapezoid` — URScript movej: the leading joint (largest travel) runs a trapezoidal (or triangular) speed
  profile with the given speed and acceleration; the other joints are scaled so that all start and stop
  together (a straight line in joint space).
* `Servo` — servoj with a lookahead buffer: targets are played at the client stream's cadence (the client's
  `t` for each servoJ package), within the buffer's depth of their arrival, each sent one target later with
  central-difference velocity and acceleration; late answers within that depth move nothing. If the client
  stops streaming, the arm comes to rest on the last target (see the class).
* `Speed` — speedj: the commanded joint velocity ramps towards the target velocity at the given
  acceleration (leading joint; the others scaled to arrive together) and is integrated until stopped.
* `Stop` — stopj: every joint decelerates to rest together, the fastest one at the given deceleration.
"""
from __future__ import annotations

import math

import numpy as np

Setpoint = tuple[float, np.ndarray, np.ndarray, np.ndarray]   # (controller time it is for, q, qd, qdd)
_ZERO = np.zeros(6)


def trapezoid_duration(distance: float, speed: float, acceleration: float) -> float:
    """Duration of a rest-to-rest trapezoidal profile over `distance` (triangular when too short to cruise)."""
    if distance <= 0.0:
        return 0.0
    if distance <= speed * speed / acceleration:
        return 2.0 * math.sqrt(distance / acceleration)
    return distance / speed + speed / acceleration


class Trapezoid:
    kind = "movej"

    def __init__(self, t0: float, q0, q1, speed: float, acceleration: float):
        self.t0 = t0
        self.q0 = np.asarray(q0, float).copy()
        self.q1 = np.asarray(q1, float).copy()
        self.delta = self.q1 - self.q0
        self.distance = float(np.max(np.abs(self.delta))) if self.delta.size else 0.0
        speed = max(float(speed), 1e-6)
        acc = max(float(acceleration), 1e-6)
        self.duration = trapezoid_duration(self.distance, speed, acc)
        if self.distance <= 0.0:
            self.t_acc, self.v_peak, self.a = 0.0, 0.0, acc
        elif self.distance <= speed * speed / acc:
            self.t_acc = self.duration / 2.0
            self.v_peak, self.a = acc * self.t_acc, acc
        else:
            self.t_acc, self.v_peak, self.a = speed / acc, speed, acc

    def _path(self, s: float) -> tuple[float, float, float]:
        """Leading-joint distance, speed and acceleration at profile time s."""
        T, ta, a, vp, d = self.duration, self.t_acc, self.a, self.v_peak, self.distance
        if s <= 0.0:
            return 0.0, 0.0, 0.0
        if s >= T:
            return d, 0.0, 0.0
        if s < ta:
            return 0.5 * a * s * s, a * s, a
        if s <= T - ta:
            return 0.5 * a * ta * ta + vp * (s - ta), vp, 0.0
        r = T - s
        return d - 0.5 * a * r * r, a * r, -a

    def setpoint(self, t: float) -> Setpoint:
        if self.distance <= 0.0 or t - self.t0 >= self.duration:
            return t, self.q1.copy(), _ZERO.copy(), _ZERO.copy()
        p, v, a = self._path(t - self.t0)
        u = self.delta / self.distance
        return t, self.q0 + u * p, u * v, u * a

    def finished(self, t: float) -> bool:
        return t - self.t0 >= self.duration

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration


class Servo:
    """servoj with a lookahead buffer: the arm follows the targets `lag` behind (world.servo_lag_s), so the
    controller holds that much of the client's stream before the arm needs it.

    * Each target is stamped with its place in the stream's cadence: the previous target's stamp plus the
      client's `t` for every servoJ package that brought the step, kept within patience of its arrival (a
      stream whose first target came late catches up in a bunch that must not be squeezed into less time
      than it spans).
      A client that answers a cycle late now and then, or for a while, moves nothing: stamped by arrival, one
      such slip was a 2 ms step in the arm's reference, and a slip in the last 50 ms before a release put the
      landing 20–40 mm off (recorded RTDE streams replayed in lock-step). A client faster than its `t` is
      played as it arrives; one slower falls behind its cadence until `patience` and is then played as it
      arrives, that far behind.
    * It becomes a setpoint one target later, with velocity and acceleration from central differences over
      both its neighbours' stamps (a backward difference feeds the velocity half a period and the acceleration
      a period late: 10–17 mm of landing error at throw speeds, against 3–5 mm centred, as exact setpoints).
    * No new target for `patience`: the stream stopped; the arm comes to rest on the last target before the
      buffer runs dry.
    """

    kind = "servoj"
    STALE_CYCLES = 5   # the shortest patience (a world with no servo lag has no buffer to play from)

    def __init__(self, t0: float, q_start, period: float, patience_s: float = 0.0):
        self.period = period
        self.target_t = period
        self.patience = max(self.STALE_CYCLES * period, patience_s)
        # the newest targets as (stamp, q): the last one waits for its successor
        self._window: list[tuple[float, np.ndarray]] = [(t0, np.asarray(q_start, float).copy())]
        self._streaming = False                # False: the next target starts a stream (stamped as it arrives)
        self._arrived = t0                     # when the newest target arrived
        self._pending: np.ndarray | None = None
        self._steps = 0

    def update(self, q_target, t_servo: float, packets: int = 1) -> None:
        """The registers' target this cycle; `packets` servoJ packages arrived since the last cycle: the step
        from the previous target spans packets × t_servo of the client's stream."""
        q_target = np.asarray(q_target, float)
        self.target_t = t_servo if t_servo > 0 else self.period
        if np.array_equal(q_target, self._window[-1][1]):
            return
        self._pending = q_target.copy()
        self._steps = max(int(packets), 1)

    def setpoint(self, t: float) -> Setpoint | None:
        w = self._window
        if self._pending is not None:
            step = self._steps * self.target_t
            if self._streaming:
                stamp = min(max(w[-1][0] + step, t - self.patience), t + self.patience)
            else:                       # a new stream starts as it arrives, one step after the point it starts from
                stamp = t
                w[-1] = (min(w[-1][0], t - step), w[-1][1])
            w.append((stamp, self._pending))
            self._streaming, self._arrived, self._pending = True, t, None
            if len(w) == 3:
                (s0, q0), (s1, q1), (s2, q2) = w
                h1, h2 = s1 - s0, s2 - s1
                qd = (h1 * h1 * (q2 - q1) + h2 * h2 * (q1 - q0)) / (h1 * h2 * (h1 + h2))
                qdd = 2.0 * (h1 * (q2 - q1) - h2 * (q1 - q0)) / (h1 * h2 * (h1 + h2))
                del w[0]
                return s1, q1.copy(), qd, qdd
            return None
        if len(w) == 2 and t - self._arrived >= self.patience - 1e-9:
            return self.finish(at_rest=True)
        return None

    def finish(self, at_rest: bool = False) -> Setpoint | None:
        """The newest target as a setpoint now (the stream stopped, or a stop takes over): at rest, or moving
        at its backward-difference velocity. None when every target has been sent."""
        w = self._window
        if len(w) < 2:
            return None
        (s0, q0), (s1, q1) = w
        del w[0]
        self._streaming = False
        qd = _ZERO.copy() if at_rest else (q1 - q0) / max(s1 - s0, self.period)
        return s1, q1.copy(), qd, _ZERO.copy()

    def finished(self, t: float) -> bool:
        return False


def _synchronised_rate(dv: np.ndarray, rate: float) -> tuple[np.ndarray, float]:
    """Per-joint rates that take every joint through `dv` in the same time, the leading one at `rate`."""
    lead = float(np.max(np.abs(dv)))
    if lead <= 0.0:
        return np.zeros_like(dv), 0.0
    duration = lead / rate
    return dv / duration, duration


class Speed:
    kind = "speedj"

    def __init__(self, t0: float, q0, qd0, period: float):
        self.period = period
        self.q = np.asarray(q0, float).copy()
        self.qd = np.asarray(qd0, float).copy()
        self.qdd = np.zeros(6)
        self.target = self.qd.copy()
        self.acc = 1.0
        self.t_last = t0

    def update(self, qd_target, acceleration: float) -> None:
        self.target = np.asarray(qd_target, float).copy()
        self.acc = max(float(acceleration), 1e-6)

    def setpoint(self, t: float) -> Setpoint:
        dt = max(t - self.t_last, 0.0)
        self.t_last = t
        dv = self.target - self.qd
        rate, _ = _synchronised_rate(dv, self.acc)
        step = rate * dt
        # do not overshoot the target velocity
        step = np.where(np.abs(step) >= np.abs(dv), dv, step)
        qd_new = self.qd + step
        self.qdd = step / dt if dt > 0 else np.zeros(6)
        self.q = self.q + 0.5 * (self.qd + qd_new) * dt
        self.qd = qd_new
        return t, self.q.copy(), self.qd.copy(), self.qdd.copy()

    def finished(self, t: float) -> bool:
        return False


class Stop:
    kind = "stopj"

    def __init__(self, t0: float, q0, qd0, deceleration: float):
        self.t0 = t0
        self.q0 = np.asarray(q0, float).copy()
        self.v0 = np.asarray(qd0, float).copy()
        dec = max(float(deceleration), 1e-6)
        self.rate, self.duration = _synchronised_rate(-self.v0, dec)   # rate = per-joint deceleration (signed)
        self.q_end = self.q0 + 0.5 * self.v0 * self.duration

    def setpoint(self, t: float) -> Setpoint:
        s = min(max(t - self.t0, 0.0), self.duration)
        if s >= self.duration:
            return t, self.q_end.copy(), _ZERO.copy(), _ZERO.copy()
        return t, self.q0 + self.v0 * s + 0.5 * self.rate * s * s, self.v0 + self.rate * s, self.rate.copy()

    def finished(self, t: float) -> bool:
        return t - self.t0 >= self.duration

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration

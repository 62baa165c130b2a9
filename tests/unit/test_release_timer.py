"""The release timer: the gripper is told to open at the cycle where the measured arm has reached the release
command's point of its trajectory, wherever the robot clock says the arm should be."""
from __future__ import annotations

import numpy as np
import pytest

from throwctl.control.release import MAX_SHIFT_S, ReleaseTimer

PERIOD = 0.002
LAG = 0.034
T_OPEN = 0.8          # on the cycle grid, as plans put it


def sample(tau: float):
    """A smooth 6-joint swing, fastest around the release."""
    tau = min(max(tau, 0.0), 1.2)
    w = np.array([1.0, 1.3, 0.7, 2.0, 0.5, 0.0])
    return (np.sin(w * tau) * 1.5).tolist(), (1.5 * w * np.cos(w * tau)).tolist(), [0.0] * 6


def fire(behind_s: float, noise: float = 0.0, sampler=sample) -> tuple[float, float]:
    """Run cycles with the arm `behind_s` behind its clock (measured q = the setpoint of t − lag − behind):
    (the time since start of the cycle that fired, the timer's shift)."""
    timer = ReleaseTimer(sampler, T_OPEN, LAG, PERIOD)
    rng = np.random.default_rng(1)
    for k in range(1000):
        t = k * PERIOD
        q = np.array(sampler(t - LAG - behind_s)[0]) + rng.normal(0.0, noise, 6)
        if timer.due(t, q):
            return t, timer.shift_s
    raise AssertionError("never fired")


def test_on_schedule_it_fires_at_the_clock_instant():
    t, shift = fire(0.0)
    assert t == pytest.approx(T_OPEN) and abs(shift) < 1e-6


@pytest.mark.parametrize("behind_ms", [2.0, 4.0, 6.0, -2.0, 3.1])
def test_an_arm_behind_or_ahead_is_waited_for_or_caught(behind_ms):
    t, shift = fire(behind_ms * 1e-3)
    assert shift == pytest.approx(behind_ms * 1e-3, abs=2e-5)
    # the cycle whose phase is nearest the release phase: within half a period of clock instant + the lag
    assert abs(t - (T_OPEN + behind_ms * 1e-3)) <= PERIOD / 2 + 1e-9


def test_encoder_noise_moves_the_phase_by_microseconds():
    _, shift = fire(0.004, noise=1e-5)          # 10 µrad, well above a UR's encoder noise
    assert shift == pytest.approx(0.004, abs=5e-5)


def test_an_arm_far_off_its_plan_is_not_trusted_beyond_the_bound():
    t, _ = fire(0.05)                           # 50 ms behind: stalled, not merely late
    assert t <= T_OPEN + MAX_SHIFT_S
    t, _ = fire(-0.05)
    assert t >= T_OPEN - MAX_SHIFT_S - PERIOD


def test_a_trajectory_at_rest_keeps_the_clock_instant():
    rest = lambda tau: ([0.3] * 6, [0.0] * 6, [0.0] * 6)      # noqa: E731
    t, shift = fire(0.004, sampler=rest)
    assert t == pytest.approx(T_OPEN) and shift == pytest.approx(0.0)

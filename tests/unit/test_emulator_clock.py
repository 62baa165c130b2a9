"""The emulator's real-time thread after a stall of its own process: the controller clock pauses, never races.

The real controller over its MuJoCo cell, one of its cycles stalled by 20 ms (its tick wrapped to sleep once).
Racing to catch up would publish ~10 samples back to back, a robot clock running many times too fast for its
client; pausing publishes the next sample one period of robot time later."""
from __future__ import annotations

import time

import numpy as np

from drivers.sim.factories import new_world
from drivers.ur5e.emulator.controller import STALL_LOG, Controller
from drivers.ur5e.emulator.physics import RealtimeLoop
from throwctl.rig import load_rig

PERIOD = 0.002


def stalling_controller(stall_at: int, stall_s: float) -> Controller:
    """The emulator's controller on the built-in cell, its `stall_at`-th tick `stall_s` late."""
    rig = load_rig()
    c = Controller(new_world(rig.cell()), period_s=PERIOD, tcp_offset=(0, 0, rig.arm.tool_length_m, 0, 0, 0))
    tick, n = c.tick, [0]

    def stalling(t):
        n[0] += 1
        if n[0] == stall_at:
            time.sleep(stall_s)
        return tick(t)
    c.tick = stalling
    return c


def test_a_stall_pauses_the_controller_clock_instead_of_racing():
    c = stalling_controller(stall_at=100, stall_s=0.02)
    published: list[tuple[float, float]] = []                   # (robot t, host time)
    loop = RealtimeLoop(c, PERIOD, on_cycle=lambda snap: published.append((snap.t, time.perf_counter())))
    loop.start()
    while len(published) < 250:
        time.sleep(0.01)
    loop.stop()
    t, wall = np.array(published[:250]).T
    assert np.allclose(np.diff(t), PERIOD)                       # robot time: one period per sample, always
    gaps = np.diff(wall)
    stall = 90 + int(np.argmax(gaps[90:110]))                  # ours (a loaded machine may add its own elsewhere)
    assert gaps[stall] >= 0.018 and 95 <= stall <= 100
    # the late cycle's sample, then a schedule re-anchored at it: sample j after it comes no earlier than a
    # publish offset plus j − 1 periods later, however loaded the machine (racing would put ~10 in 1 ms)
    since = wall[stall + 2:stall + 22] - wall[stall + 1]
    earliest = 0.5e-3 + PERIOD * np.arange(since.size) - 1e-4
    assert np.all(since >= earliest), since - earliest
    assert c.clock_stalls >= 1 and c.clock_stalled_s >= 0.016
    # logged with the instant it re-anchored at (a loaded machine may add pauses of its own, before or after)
    w, late = min(c.clock_stall_log, key=lambda entry: abs(entry[0] - wall[stall + 1]))
    assert late >= 0.016 and abs(w - wall[stall + 1]) < 0.005, c.clock_stall_log


def test_the_stall_log_keeps_the_latest():
    c = stalling_controller(0, 0.0)
    for k in range(STALL_LOG + 5):
        c.clock_stalled(float(k), 0.003)
    assert c.clock_stalls == STALL_LOG + 5 and len(c.clock_stall_log) == STALL_LOG
    assert c.clock_stall_log[0] == (5.0, 0.003) and c.clock_stall_log[-1] == (STALL_LOG + 4.0, 0.003)

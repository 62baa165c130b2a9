"""RobotClock.wait_until's polling, on a virtual host clock: how soon a cycle starts after its sample arrives.

The receive interface here is a scripted stand-in (samples appear at set host instants), and `time` in
drivers.ur5e.rtde is replaced by a virtual clock in which a poll costs 1 µs and a sleep lasts longer than asked,
as on the 2-core VM. This tests the wait's own logic, deterministically; the real ur_rtde client against the
emulator is in tests/integration."""
from types import SimpleNamespace
from typing import Callable

import pytest

from drivers.ur5e import rtde

PERIOD = 0.002
PHASE = 0.0005          # each sample arrives this long after its period starts (host time)
SLEEP_S = 2.5e-4        # what a time.sleep(1e-4) lasts: longer than the spin window's half-width


class VirtualTime:
    def __init__(self, start: float):
        self.t = start

    def perf_counter(self) -> float:
        self.t += 1e-6
        return self.t

    def sleep(self, _s: float) -> None:
        self.t += SLEEP_S


class ScriptedReceive:
    """Sample k (timestamp k × period) is there from host time PHASE + k × period + delay_k."""

    def __init__(self, clock: VirtualTime, delay: Callable[[int], float]):
        self.clock, self.delay = clock, delay

    def arrival(self, k: int) -> float:
        return PHASE + k * PERIOD + self.delay(k)

    def getTimestamp(self) -> float:
        k = int(self.clock.t // PERIOD) + 1
        while k >= 0 and self.arrival(k) > self.clock.t:
            k -= 1
        return k * PERIOD

    def isConnected(self) -> bool:
        return True


class ScriptedLink:
    """A RobotClock's link (rtde.Link) over the scripted receive interface."""

    host, stale_after_s = "scripted", 0.1

    def __init__(self, rcv: ScriptedReceive):
        self.rcv, self.lost = rcv, False

    def timestamp(self) -> float:
        return self.rcv.getTimestamp()

    def connected(self) -> bool:
        return self.rcv.isConnected()

    def link_lost(self, why: str) -> rtde.ConnectionLost:
        self.lost = True
        return rtde.ConnectionLost(why)


def _detection_delays(monkeypatch, delay: Callable[[int], float], cycles: int = 40, work_s: float = 1e-4):
    vt = VirtualTime(start=PHASE + 1e-5)                    # sample 0 has just arrived
    monkeypatch.setattr(rtde, "time", SimpleNamespace(perf_counter=vt.perf_counter, sleep=vt.sleep))
    rcv = ScriptedReceive(vt, delay)
    arm = ScriptedLink(rcv)
    clock = rtde.RobotClock(arm)
    out = []
    for k in range(1, cycles):
        clock.wait_until(k * PERIOD)
        out.append(vt.t - rcv.arrival(k))                   # how late the cycle started after its sample
        vt.t += work_s                                      # the cycle's work
    return out, clock, rcv


def test_cycles_start_microseconds_after_their_samples(monkeypatch):
    late, _, _ = _detection_delays(monkeypatch, lambda k: 0.0)
    assert late[0] < SLEEP_S + 1e-5              # the first wait knows no arrival phase yet: within one sleep
    assert max(late[1:]) < 1e-5, [round(x * 1e6) for x in late]


@pytest.mark.parametrize("delay", [3e-4, 5e-4, 7e-4, 9e-4])
def test_one_late_sample_does_not_leave_the_next_ones_seen_late(monkeypatch, delay):
    # sample 5 is late (delivery jitter): it is found by sleeping, a sleep after it arrived. The window for
    # sample 6 must still open in time for it: anchored at the detection, the window would open up to a sleep
    # late, sample 6 would arrive before it and be found a sleep late too, and so on down the stream
    late, _, _ = _detection_delays(monkeypatch, lambda k: delay if k == 5 else 0.0)
    assert late[4] < delay + SLEEP_S + 1e-5                 # sample 5 itself: within one sleep
    assert max(late[5:]) < 1e-5, [round(x * 1e6) for x in late]


def test_a_lasting_shift_is_followed(monkeypatch):
    # from sample 5 on every sample comes 0.7 ms later (the emulator paused its clock): each is still caught by
    # the spin, and the estimate catches up with the new phase instead of spinning early for good
    late, clock, rcv = _detection_delays(monkeypatch, lambda k: 7e-4 if k >= 5 else 0.0, cycles=60)
    assert max(late[1:]) < 1e-5, [round(x * 1e6) for x in late]
    ts, wall = clock._arrival                       # the estimate of the latest sample's arrival
    assert abs(wall - rcv.arrival(round(ts / PERIOD))) < 1e-5


def test_no_sample_is_a_lost_connection_after_stale_after_s(monkeypatch):
    vt = VirtualTime(start=PHASE + 1e-5)
    monkeypatch.setattr(rtde, "time", SimpleNamespace(perf_counter=vt.perf_counter, sleep=vt.sleep))
    rcv = ScriptedReceive(vt, lambda k: 0.0 if k < 3 else 1e9)            # the robot goes quiet after sample 2
    arm = ScriptedLink(rcv)
    clock = rtde.RobotClock(arm)
    with pytest.raises(rtde.ConnectionLost, match="no fresh sample from the robot for 10[0-9] ms"):
        for k in range(1, 10):
            clock.wait_until(k * PERIOD)
    assert arm.lost and 0.1 < vt.t - rcv.arrival(2) < 0.1 + 2 * SLEEP_S

"""throwctl.control.realtime on real threads of this process: what a run applies, and that all of it is undone."""
import os
import sys
import threading

import pytest

from throwctl.control.realtime import Realtime, RealtimeSection
from throwctl.rig import Rig

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux scheduling calls")


@pytest.fixture
def helper():
    """A live thread standing in for a driver's I/O thread; yields its native id."""
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()
    yield t.native_id
    stop.set()
    t.join()


def _state(tid: int):
    return os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority, os.sched_getaffinity(tid)


def test_helpers_get_their_own_cpu_and_everything_is_restored(helper):
    cpus = sorted(os.sched_getaffinity(0))
    loop_cpu, helper_cpu = cpus[-1], cpus[0]            # one CPU: both the same, still checked
    before = _state(0), _state(helper), sys.getswitchinterval()
    with RealtimeSection(Realtime(priority=10, cpu=loop_cpu, helper_cpu=helper_cpu), [helper]) as rt:
        assert os.sched_getaffinity(0) == {loop_cpu}
        assert os.sched_getaffinity(helper) == {helper_cpu}
        assert sys.getswitchinterval() == pytest.approx(5e-4)
        if "not applied" in rt.note:                     # no root / rtprio here: said, and nothing raised
            assert os.sched_getscheduler(0) == before[0][0]
        else:
            assert os.sched_getscheduler(0) == os.SCHED_FIFO and os.sched_getparam(0).sched_priority == 10
            assert os.sched_getscheduler(helper) == os.SCHED_FIFO
            assert os.sched_getparam(helper).sched_priority == 11       # just above the loop
            assert "1 helper threads at 11" in rt.note
        assert f"cpu {loop_cpu}" in rt.note and f"helpers on cpu {helper_cpu}" in rt.note
    assert (_state(0), _state(helper), sys.getswitchinterval()) == before


def test_helpers_go_to_a_cpu_other_than_the_loops_by_default(helper):
    cpus = sorted(os.sched_getaffinity(0))
    cpu = cpus[-1]
    other = cpus[0] if len(cpus) > 1 else cpu          # one CPU: the loop's is the only one there is
    with RealtimeSection(Realtime(priority=10, cpu=cpu), [helper]) as rt:
        assert os.sched_getaffinity(0) == {cpu}
        assert os.sched_getaffinity(helper) == {other}
        assert f"helpers on cpu {other}" in rt.note


def test_nothing_is_pinned_when_the_loop_is_not(helper):
    before = os.sched_getaffinity(helper)
    with RealtimeSection(Realtime(priority=10), [helper]) as rt:
        assert os.sched_getaffinity(helper) == before and "cpu" not in rt.note


def test_a_helper_that_has_ended_is_skipped_not_fatal(helper):
    gone = threading.Thread(target=lambda: None)
    gone.start()
    gone.join()
    cpu = sorted(os.sched_getaffinity(0))[0]
    with RealtimeSection(Realtime(priority=10, cpu=cpu, helper_cpu=cpu), [helper, gone.native_id]) as rt:
        assert os.sched_getaffinity(helper) == {cpu}
        assert f"1 helpers on cpu {cpu}" in rt.note


def test_the_rig_maps_onto_the_section():
    arm = Rig().arm.model_copy(update={"realtime": True, "realtime_priority": 40, "realtime_cpu": 1,
                                       "realtime_helper_cpu": 0})
    assert Realtime.for_arm(arm) == Realtime(priority=40, cpu=1, helper_cpu=0)
    assert Realtime.for_arm(arm.model_copy(update={"realtime_helper_cpu": -1})).helper_cpu is None
    assert Realtime.for_arm(arm.model_copy(update={"realtime": False})) is None

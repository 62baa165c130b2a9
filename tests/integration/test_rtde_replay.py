"""A throw logged on the simulated cell, replayed through the RTDE path (the genuine ur_rtde client against the
emulator): the same setpoints land within the normal accuracy bar."""
from __future__ import annotations

import numpy as np
import pytest

from emulators import emulator  # tests/integration/emulators.py
from throwctl.record.reader import open_session
from throwctl.replay import complete_throws, logged_throw, recorded_rig
from throwctl.rig import load_rig
from throwctl.execute import target_from
from throwctl.session import Session

# the normal bar is over at least 5 targets (mean ≤ 2 cm, max ≤ 4 cm): the same five as test_rtde_throw
TARGETS = [((1.3, -0.4, 0.0), (0, 0, 1)), ((1.7, 0.0, 0.0), (0, 0, 1)), ((2.0, 0.5, 0.0), (0, 0, 1)),
           ((2.2, -0.3, 0.0), (0, 0, 1)), ((1.7, 0.1, 0.7), (-1, 0, 0))]


@pytest.mark.timeout(300)
def test_sim_throws_replayed_over_rtde_meet_the_landing_bar(tmp_path):
    rig = load_rig()
    with Session(rig, out_dir=tmp_path, verb="record", seed=4) as s:
        for pos, normal in TARGETS:
            s.throw(target_from(rig, pos, normal))
    log = open_session(s.path)
    with emulator() as emu:
        rtde = recorded_rig(log).with_backend("rtde", emu.host)
        # accuracy, not timing, is measured here (see test_rtde_throw): stop only after 50 missed periods
        rtde = rtde.model_copy(update={"arm": rtde.arm.model_copy(update={"missed_deadline_streak": 50})})
        with Session(rtde, out_dir=tmp_path, verb="replay") as r:
            for n in complete_throws(log):
                r.replay(logged_throw(log, n))
    errors = [t.error_m for t in r.throws]
    assert len(errors) == 5 and all(t.landing_source == "emulator_truth" for t in r.throws)
    assert np.mean(errors) <= 0.02 and max(errors) <= 0.04, errors          # the normal bar
    # the same setpoints and release command on another arm (the emulator's servoJ, over loopback): the landing
    # moves by the two paths' tracking differences only
    moved = [np.linalg.norm(t.landing - logged_throw(log, i).landing) for i, t in enumerate(r.throws)]
    assert max(moved) <= 0.02, moved
    assert [m["replay"]["throw"] for m in open_session(r.path).messages("/throw/plan")] == [0, 1, 2, 3, 4]

"""`throw --release-offset`: the simulated gripper opens early or late by what the operator says, the plan (and so
the commanded motion) unchanged: the seed deck's demo of a throw that forgives the gripper."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from throwctl.record.reader import open_session

EXE = [shutil.which("throwctl")] if shutil.which("throwctl") else [sys.executable, "-m", "throwctl"]
TARGET = ["--target", "1.7", "0.3", "0"]


def throw(tmp_path, *extra):
    p = subprocess.run(EXE + ["throw", *TARGET, "--seed", "4", "--json", "--out", str(tmp_path), *extra],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def test_the_same_motion_opens_early_or_late_by_the_offset_and_lands_elsewhere(tmp_path):
    runs = {ms: throw(tmp_path / str(ms), *([] if ms == 0 else ["--release-offset", str(ms)]))
            for ms in (0, -20, 70)}
    commanded = {ms: np.array([m["q"] for m in open_session(r["session"]).messages("/arm/joint_state/commanded")
                               if m["throw"] == 0]) for ms, r in runs.items()}
    for ms in (-20, 70):     # (-30 would meet the command itself: the 30 ms delay's jitter can take it below 0)
        np.testing.assert_array_equal(commanded[ms][:len(commanded[0])], commanded[0][:len(commanded[ms])])
        late = (runs[ms]["release"]["actual_t"] - runs[ms]["release"]["commanded_t"]) \
            - (runs[0]["release"]["actual_t"] - runs[0]["release"]["commanded_t"])
        assert late == pytest.approx(ms / 1e3, abs=1e-9)
        moved = np.linalg.norm(np.subtract(runs[ms]["landing"], runs[0]["landing"]))
        assert moved > 0.005, f"{ms} ms moved the landing only {moved * 1e3:.1f} mm"
    log = open_session(runs[70]["session"]).messages("/log")
    assert any("release offset +70 ms" in m["text"] for m in log)


@pytest.mark.parametrize("extra, message", [
    (["--release-offset", "900"], "--release-offset 900.0: a number of ms within ±500"),
    (["--release-offset", "nan"], "--release-offset nan: a number of ms within ±500"),
    (["--release-offset", "-30", "--backend", "rtde", "--host", "127.0.0.9"], "on the simulated cell only"),
])
def test_an_offset_that_cannot_be_is_one_line(tmp_path, extra, message):
    p = subprocess.run(EXE + ["throw", *TARGET, "--out", str(tmp_path), "--yes", *extra], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode != 0 and message in p.stderr and "Traceback" not in p.stderr, p.stderr

"""`throwctl calibrate residual` on the simulated cell: a ping-pong ball whose drag the rig does not know (it says
none; the simulated air gives it Cd 0.5) lands centimetres short on physics alone; a dozen observed throws
later the planner's aim makes up for it. Landings here are the simulation's touch-down (the cell has no camera:
the camera's landing on a floor that does not hold the ball is another part of the issue)."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

EXE = [shutil.which("throwctl")] if shutil.which("throwctl") else [sys.executable, "-m", "throwctl"]
HELD_OUT = [("1.45", "0.35", "0"), ("1.85", "-0.25", "0")]


def run(*args, timeout=300):
    return subprocess.run(EXE + list(args), capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    d = tmp_path_factory.mktemp("pingpong")
    text = run("rig", "show").stdout
    for old, new in (('name = "sim-ur5e"', 'name = "sim-pingpong"'), ("mass_kg = 0.057", "mass_kg = 0.0027"),
                     ("radius_m = 0.033", "radius_m = 0.02"), ("drag_coefficient = 0.5", "drag_coefficient = 0.0"),
                     ("# drag_coefficient = (not set)", "drag_coefficient = 0.5"),
                     ('type = "kinect.sim"', 'type = "none"'),
                     ('records_dir = "calibration/records"', f'records_dir = "{d / "records"}"')):
        assert old in text, old
        text = text.replace(old, new, 1)
    (d / "pingpong.toml").write_text(text)
    return d


def errors(cell, label):
    out = []
    for x, y, z in HELD_OUT:
        p = run("throw", "--rig", str(cell / "pingpong.toml"), "--target", x, y, z, "--json", "--out",
                str(cell / label))
        assert p.returncode == 0, p.stderr
        out.append(json.loads(p.stdout))
    return out


def test_a_dozen_observed_throws_undo_a_drag_the_rig_does_not_know(cell):
    before = errors(cell, "before")
    assert all(r["aim"]["source"] == "physics alone" for r in before)
    assert min(r["error_m"] for r in before) > 0.03          # short by centimetres on physics alone
    p = run("calibrate", "residual", "--rig", str(cell / "pingpong.toml"), "--throws", "12", "--out",
            str(cell / "calibration"), "--json")
    assert p.returncode == 0, p.stderr
    made = json.loads(p.stdout)
    assert made["throws"] == 12 and made["landing_sources"] == {"sim_truth": 12}
    assert made["mean_miss_m"] > 0.02
    after = errors(cell, "after")
    for b, a in zip(before, after):
        assert a["aim"]["source"] == f"residual {made['record']}"
        assert a["error_m"] < 0.01 and a["error_m"] < 0.2 * b["error_m"], (b["error_m"], a["error_m"])
    # the same record from the session file (what a live calibration reads back)
    p = run("calibrate", "residual", "--rig", str(cell / "pingpong.toml"), "--from", made["session"], "--json")
    assert p.returncode == 0, p.stderr
    again = json.loads(p.stdout)
    first, second = (json.loads(open(r).read())["values"] for r in (made["record"], again["record"]))
    assert first == second and again["record"] != made["record"]       # a new file: records are never replaced
    np.testing.assert_allclose(again["mean_miss_m"], made["mean_miss_m"])


def test_too_few_throws_are_refused_before_anything_moves(cell):
    p = run("calibrate", "residual", "--rig", str(cell / "pingpong.toml"), "--throws", "2", "--out",
            str(cell / "few"), timeout=60)
    assert p.returncode == 2 and "--throws 2: a residual needs at least 3" in p.stderr, p.stderr
    assert not (cell / "few").exists()

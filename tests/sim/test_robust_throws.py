"""The seed deck's demo on the simulated cell: one trajectory, the gripper opening 30 ms early and 70 ms late, both
landing in the target, once `throwctl robust-map` has solved the windows the rig names in `[throw] robust_map`."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest
import rerun as rr

from throwctl.record.reader import open_session

EXE = [shutil.which("throwctl")] if shutil.which("throwctl") else [sys.executable, "-m", "throwctl"]
BOARD = ["--target", "1.72", "0.05", "0.66", "--normal", "-1", "0", "0"]
FLOOR = ["--target", "1.55", "-0.45", "0"]


def run(*args, timeout=300):
    return subprocess.run(EXE + list(args), capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def rigs(tmp_path_factory):
    """A rig file with a robust map (floor and board around 1.6–1.8 m) and the same rig without it."""
    d = tmp_path_factory.mktemp("robust")
    p = run("robust-map", "--distances", "1.6,1.8", "--heights", "0.6,0.7", "--out", str(d / "map.json"), "--rrd",
            str(d / "map.rrd"), "--json")
    assert p.returncode == 0, p.stderr
    made = json.loads(p.stdout)
    plain = run("rig", "show").stdout
    (d / "plain.toml").write_text(plain)
    (d / "mapped.toml").write_text(plain.replace("# robust_map = (not set)", f'robust_map = "{d / "map.json"}"'))
    return d, made


def throw(rig, out, target, ms):
    p = run("throw", "--rig", str(rig), *target, "--release-offset", str(ms), "--seed", "3", "--json", "--out",
            str(out))
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def commanded(result):
    return np.array([m["q"] for m in open_session(result["session"]).messages("/arm/joint_state/commanded")
                     if m["throw"] == 0])


def test_robust_map_writes_the_map_its_heat_map_and_a_summary(rigs):
    d, made = rigs
    assert made["map"] == str(d / "map.json") and len(made["sha256"]) == 64
    img = cv2.imread(made["png"])
    assert img is not None and img.shape[0] > 100
    floor, board = made["surfaces"]["floor"], made["surfaces"]["board"]
    assert (floor["points"], board["points"]) == (3, 6)
    assert floor["windows"] == 3 and board["windows"] >= 4
    assert floor["median_sensitivity_mm_per_ms"] < 0.1 and floor["worst_m"] < 0.002
    # the same grid in Rerun: a point per target, labelled with what its window gives
    reader = rr.chunk.RrdReader(made["rrd"])
    (recording,) = reader.recordings()
    points = {}
    for chunk in reader.stream(store=recording):
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.endswith("positions"):
                points[chunk.entity_path] = len(batch.column(name).to_pylist()[0])
            if name.endswith("labels") and chunk.entity_path == "/robust_map/floor":
                assert all(label.endswith("mm/ms") for label in batch.column(name).to_pylist()[0])
    assert points == {"/robust_map/floor": 3, "/robust_map/board": 6}


@pytest.mark.parametrize("target", [BOARD, FLOOR], ids=["board", "floor"])
def test_the_same_trajectory_lands_in_the_target_opening_30_ms_early_and_70_ms_late(rigs, tmp_path, target):
    d, _ = rigs
    early, late = (throw(d / "mapped.toml", tmp_path / str(ms), target, ms) for ms in (-30, 70))
    a, b = commanded(early), commanded(late)
    n = min(len(a), len(b))
    np.testing.assert_array_equal(a[:n], b[:n])
    assert early["robustness"]["source"].startswith("robust map") and early["robustness"]["window_ms"] == [-30, 70]
    for r in (early, late):
        assert r["hit"] and r["error_m"] < 0.02, (r["error_m"], r["landing_truth"])
    # without the map the same offsets throw the object off the target
    plain = [throw(d / "plain.toml", tmp_path / f"plain{ms}", target, ms) for ms in (-30, 70)]
    assert plain[0]["robustness"]["source"] == "release candidate"
    assert max(r["error_m"] if r["error_m"] is not None else 1.0 for r in plain) > 0.1


@pytest.mark.parametrize("args, message", [
    (["--grid", "0"], "--grid 0: a step from 0.05 to 0.5 m"),
    (["--window", "early,late"], "--window 'early,late': two numbers"),
    (["--window", "30,70"], "release_window_ms: must be [early, late] ms with -200 ≤ early ≤ 0"),
    (["--object", "dart1"], "--object dart1: choose ball or box"),
    (["--cell", "delta"], "release windows are the UR5e's"),
])
def test_a_map_that_cannot_be_asked_for_is_one_line(args, message, tmp_path):
    p = run("robust-map", "--out", str(tmp_path / "m.json"), *args, timeout=60)
    assert p.returncode == 2 and message in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert not (tmp_path / "m.json").exists()

"""Batches of simulated throws (throwctl.scale) in one process and on real Ray workers (one local Ray for the
module, 2 CPUs): the same numbers on 1 and 2 workers and in any order, a refused target as a row, a worker
killed mid-batch, and `throwctl sweep` as a user runs it."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys

import pytest

from calibration.in_force import in_force
from throwctl.rig import Rig
from throwctl.scale.batch import expand, run_local

ray = pytest.importorskip("ray")

from throwctl.scale.on_ray import run_on_ray  # noqa: E402

EXE = [shutil.which("throwctl")] if shutil.which("throwctl") else [sys.executable, "-m", "throwctl"]
RIG = Rig.model_validate({"camera": {"type": "none"}})
CAL = in_force(RIG).values
FLOOR = (0.0, 0.0, 1.0)
# two floor bins, the board on the wall, and one 9 m away (beyond the arm: refused)
TARGETS = [((1.3, -0.4, 0.0), FLOOR), ((2.0, 0.5, 0.0), FLOOR), ((1.7, 0.1, 0.7), (-1.0, 0.0, 0.0)),
           ((9.0, 0.0, 0.0), FLOOR)]


@pytest.fixture(scope="module")
def ray_session():
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def local():
    """The batch in this process: the reference every other way of running it must match."""
    specs = expand(TARGETS, ["ball", "box"], [0, 1])
    return specs, run_local(specs, RIG.model_dump(), CAL)


def _same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.same_result(y), (x, y)


def test_a_batch_in_this_process_is_accurate_refuses_the_unreachable_and_ignores_order(local):
    specs, out = local
    assert [o.spec for o in out] == specs
    refused = [o for o in out if o.status == "refused"]
    assert [o.spec.target for o in refused] == [(9.0, 0.0, 0.0)] * 4
    assert all("no release candidate reachable" in o.reason for o in refused)
    thrown = [o for o in out if o.status != "refused"]
    assert all(o.status == "ok" and o.hit for o in thrown)
    assert max(o.error_m for o in thrown) < 0.02
    # the seed draws the gripper's release jitter: two seeds, two release instants for the same target
    assert out[0].released_t != out[1].released_t
    backwards = run_local(specs[::-1], RIG.model_dump(), CAL)[::-1]
    _same(out, backwards)


@pytest.mark.timeout(600)
def test_one_and_two_ray_workers_give_the_local_results(ray_session, local):
    specs, out = local
    one = run_on_ray(specs, RIG.model_dump(), CAL, workers=1)
    two = run_on_ray(specs, RIG.model_dump(), CAL, workers=2)
    _same(out, one)
    _same(out, two)
    assert len({o.worker for o in two}) == 2 and os.getpid() not in {o.worker for o in two}


@pytest.mark.timeout(600)
def test_a_worker_killed_mid_batch_loses_only_its_throws_in_flight_which_are_retried(ray_session, local):
    specs, out = local
    killed = []

    def kill_the_first_worker(o):
        if not killed:
            killed.append(o.worker)
            os.kill(o.worker, signal.SIGKILL)

    got = run_on_ray(specs, RIG.model_dump(), CAL, workers=2, progress=kill_the_first_worker)
    _same(out, got)                                   # every throw is there, none failed, the same numbers
    after = [o for o in got if o.worker not in killed]
    assert killed and len(after) > len(got) // 2      # the rest ran on the survivor and the replacement


@pytest.mark.timeout(600)
def test_the_sweep_verb_writes_every_throw_and_prints_one_json_object(tmp_path):
    targets = tmp_path / "targets.txt"
    targets.write_text("# x y z [nx ny nz]\n1.3 -0.4 0\n1.7 0.1 0.7 -1 0 0\n\n9 0 0\n")
    p = subprocess.run(EXE + ["sweep", "--targets", str(targets), "--seeds", "2", "--workers", "2",
                              "--out", str(tmp_path), "--json"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    result = json.loads(p.stdout)
    throws, summary = result["throws"], result["summary"]
    assert len(throws) == 6 and summary["ok"] == 4 and summary["refused"] == 2 and summary["workers"] == 2
    for t in throws:
        assert set(t) >= {"target", "seed", "landing", "error_m", "status"}
    lines = [json.loads(x) for x in open(summary["results"])]
    assert sorted(x["index"] for x in lines) == list(range(6))       # as they arrived, every one of them
    local = subprocess.run(EXE + ["sweep", "--targets", str(targets), "--seeds", "2", "--workers", "0",
                                  "--out", str(tmp_path), "--json"], capture_output=True, text=True, timeout=300)
    assert local.returncode == 0, local.stderr
    again = json.loads(local.stdout)["throws"]
    assert [t["landing"] for t in again] == [t["landing"] for t in throws]   # the same numbers, in this process
    many = subprocess.run(EXE + ["sweep", "--targets", str(targets), "--workers", "99", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert many.returncode == 2 and "--workers 99: the Ray cluster has" in many.stderr, many.stderr
    assert len(list(tmp_path.glob("*.jsonl"))) == 2                 # refused before anything ran


@pytest.mark.timeout(300)
def test_a_sweep_can_record_each_throw_as_a_session_of_its_own(tmp_path):
    from throwctl.record.reader import open_session
    p = subprocess.run(EXE + ["sweep", "--targets", "1.3:1.7:0.4,0:0:1", "--workers", "0", "--mcap",
                              "--out", str(tmp_path), "--json"], capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stderr
    result = json.loads(p.stdout)
    throws, results = result["throws"], result["summary"]["results"]
    assert len(throws) == 2 and all(t["status"] == "ok" for t in throws)
    for t in throws:
        log = open_session(t["session"])
        assert log.path.parent.name == os.path.basename(results).removesuffix(".jsonl")
        (recorded,) = log.messages("/throw/result")
        assert recorded["result"]["error_m"] == pytest.approx(t["error_m"], abs=1e-12)
        assert json.loads(log.metadata["sweep"]["index"]) == t["index"]
        assert log.metadata["session"]["verb"] == "sweep" and len(log.messages("/arm/joint_state/measured")) > 100


def test_an_out_folder_that_cannot_be_made_is_one_line(tmp_path):
    (tmp_path / "a-file").write_text("")
    p = subprocess.run(EXE + ["sweep", "--targets", "1.3:1.7:0.4,0:0:1", "--workers", "0",
                              "--out", str(tmp_path / "a-file")], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "cannot make the folder: it is a file" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr


@pytest.mark.parametrize("targets, message", [
    ("nowhere.txt", "no such file, and not a grid"),
    ("1:2,3", "START:STOP:STEP"),
    ("2:1:0.1,0:1:0.5", "need START ≤ STOP"),
])
def test_bad_targets_are_one_line_errors(tmp_path, targets, message):
    p = subprocess.run(EXE + ["sweep", "--targets", targets, "--workers", "0", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and message in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert not list(tmp_path.glob("*.jsonl"))


def test_a_varied_release_delay_moves_the_landing_and_a_varied_calibration_brings_it_back(tmp_path):
    """--vary sets rig keys per throw: the cell's true delay 80 ms while the plan assumes the calibrated 30 ms
    lands far off the throw where truth and plan agree; telling the plan 80 ms too lands it again, on the same
    spot (the same throw, 50 ms earlier)."""
    p = subprocess.run(EXE + ["sweep", "--targets", "1.7:1.7:1,0:0:1", "--workers", "0", "--json", "--out",
                              str(tmp_path), "--vary", "sim.release_delay_s=0.03,0.08",
                              "--vary", "calibration.release_delay_s=0.03,0.08"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    throws = json.loads(p.stdout)["throws"]
    assert [tuple(t["variation"].values()) for t in throws] == [(0.03, 0.03), (0.03, 0.08), (0.08, 0.03),
                                                                (0.08, 0.08)]
    err = {tuple(t["variation"].values()): t["error_m"] for t in throws}
    landing = {tuple(t["variation"].values()): t["landing"] for t in throws}
    assert err[0.03, 0.03] < 0.01 and landing[0.08, 0.08] == pytest.approx(landing[0.03, 0.03], abs=1e-9)
    assert err[0.08, 0.03] > 0.1 and err[0.03, 0.08] > 0.1


@pytest.mark.parametrize("vary, message", [
    ("sim.release_delay=0.04", "sim.release_delay"),
    ("sim.release_delay_s=-1", "sim.release_delay_s"),
    ("release_delay_s=0.04", "KEY=V1,V2"),
])
def test_a_bad_variation_is_one_line_before_any_throw(tmp_path, vary, message):
    p = subprocess.run(EXE + ["sweep", "--targets", "1.7:1.7:1,0:0:1", "--workers", "0", "--out", str(tmp_path),
                              "--vary", vary], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and message in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert not list(tmp_path.glob("*.jsonl"))

"""`gelsight.sim` and the tactile probe on the simulated cell (real MuJoCo, real OpenCV on rendered frames): the
markers tracked against where the gel model put them, over probes of all five darts; the features against the
grasp; the probe as a verb."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from drivers.registry import open_devices
from drivers.sim.models.dart import TABLE_III
from throwctl.probe import FRAMES, ProbeError, run_probe, tactile_sensor, tilted
from throwctl.execute import Executor
from throwctl.perception.tactile import detect, features, track
from throwctl.plan.planner import planner_for
from throwctl.rig import Rig

EXE = [shutil.which("throwctl")] if shutil.which("throwctl") else [sys.executable, "-m", "throwctl"]
GEL = {"gel": {"type": "gelsight.sim"}}


def cell(dart=3, **sim):
    rig = Rig.model_validate({"camera": {"type": "none"}, "projectile": {"shape": "dart", "dart": dart},
                              "sensors": GEL, "sim": sim})
    devices = open_devices(rig.device_set())
    return rig, devices, Executor(devices, rig), planner_for(rig)


def tracking_errors(gel, reference_seen, frames=3):
    """|tracked flow − the model's true flow| per marker, over a few frames of the gel as it is now."""
    true = gel.marker_positions() - gel.marker_positions(loaded=False)
    return np.concatenate([np.linalg.norm(track(reference_seen, detect(gel.capture().color), 15.0)
                                          - reference_seen - true, axis=1) for _ in range(frames)])


@pytest.mark.parametrize("dart", sorted(TABLE_III))
def test_every_marker_is_tracked_to_a_tenth_of_a_pixel_over_probes_of_each_dart(dart):
    """After a probe (63 of 63 markers at both attitudes), the gel at both attitudes against the gel model's
    true markers."""
    rig, devices, executor, planner = cell(dart, seed=dart)
    gel = devices.sensors["gel"]
    try:
        probe = run_probe(devices, executor, planner, 0, rig.arm.home_q_rad)
        assert [a.found for a in probe.attitudes] == [63, 63]
        np.testing.assert_allclose(probe.reference, gel.marker_positions(loaded=False), atol=0.5)
        home = tracking_errors(gel, probe.reference)
        tilted_q = tilted(planner, np.asarray(rig.arm.home_q_rad))
        executor.move(planner.move(devices.arm.state().q, tilted_q), 0)
        executor.hold(tilted_q, 0.3, 0)
        e = np.concatenate([home, tracking_errors(gel, probe.reference)])
        assert np.isfinite(e).all()
        assert e.mean() <= 0.1 and e.max() <= 0.5, (e.mean(), e.max())
    finally:
        devices.close()


def test_the_probes_features_follow_the_grasp_along_the_shaft():
    """Noise aside (the model's own marker positions), the flow's ten largest displacements fall as the grasp
    moves up the shaft towards the centre of mass (a shorter lever: less twist), at both attitudes."""
    rig, devices, executor, planner = cell(3, grasp_tilt_sd_deg=0.0, grasp_shift_sd_m=0.003)
    gel, world = devices.sensors["gel"], devices.truth
    try:
        rows = []
        for index in range(8):
            probe = run_probe(devices, executor, planner, index, rig.arm.home_q_rad)
            assert probe.vector().shape == (20,)
            shift = world.dart_grasp[0]
            # the home attitude now: its true flow, noise-free
            true = features(gel.marker_positions(loaded=False),
                            gel.marker_positions() - gel.marker_positions(loaded=False))
            rows.append((shift, true.top.sum()))
        rows.sort()
        sums = [s for _, s in rows]
        assert all(a > b for a, b in zip(sums, sums[1:])), rows
    finally:
        devices.close()


def test_a_rig_without_a_tactile_sensor_is_told_what_to_add():
    rig = Rig.model_validate({"camera": {"type": "none"}})
    devices = open_devices(rig.device_set())
    try:
        with pytest.raises(ProbeError, match=r'add one, e.g. \[sensors.gel\] type = "gelsight.sim"'):
            tactile_sensor(devices)
    finally:
        devices.close()


def test_the_probe_verb_prints_the_twenty_values(tmp_path):
    rig = tmp_path / "dart.toml"
    rig.write_text('[projectile]\nshape = "dart"\ndart = 2\n\n[camera]\ntype = "none"\n\n'
                   '[sensors.gel]\ntype = "gelsight.sim"\n')
    p = subprocess.run(EXE + ["probe", "--rig", str(rig), "--json", "--out", str(tmp_path)], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert len(out["features"]) == 20 and all(0.0 < v < 2.0 for v in out["features"])
    assert [a["name"] for a in out["attitudes"]] == ["0°", "90°"] and out["frames_per_attitude"] == FRAMES
    from throwctl.record.reader import open_session
    (recorded,) = open_session(out["session"]).messages("/tactile/probe")
    assert recorded["features"] == pytest.approx(out["features"], abs=1e-12)
    assert len(recorded["flow"][0]) == 63
    from throwctl.perception.messages import decode_image
    frames = open_session(out["session"]).messages("/tactile/image")
    assert [(f["role"], f["frame_id"]) for f in frames] == [("reference", "gel"), ("0°", "gel"), ("90°", "gel")]
    assert all(decode_image(f).shape == (240, 320, 3) for f in frames)
    no_gel = subprocess.run(EXE + ["probe", "--json", "--out", str(tmp_path)], capture_output=True, text=True,
                            timeout=60)
    assert no_gel.returncode == 2 and "no tactile sensor" in no_gel.stderr and "Traceback" not in no_gel.stderr


def test_view_shows_the_gel_frames_and_the_flow_arrows_of_a_probe(tmp_path):
    import rerun as rr

    from throwctl.session import Session
    from throwctl.view import view
    rig = Rig.model_validate({"camera": {"type": "none"}, "projectile": {"shape": "dart", "dart": 1},
                              "sensors": GEL})
    with Session(rig, out_dir=tmp_path, verb="probe") as s:
        probe = s.probe()
    report = view(s.path, save=tmp_path / "probe.rrd")
    assert report.rows["/tactile/image"] == 3 and report.rows["/tactile/image/flow"] == 2
    assert not {"/tactile/image", "/tactile/image_meta", "/tactile/probe"} & set(report.skipped)
    arrows = []
    reader = rr.chunk.RrdReader(tmp_path / "probe.rrd")
    (recording,) = reader.recordings()
    for chunk in reader.stream(store=recording):
        if chunk.entity_path == "/tactile/image/flow" and not chunk.is_static:
            batch = chunk.to_record_batch()
            name = next(n for n in batch.schema.names if n.endswith("vectors"))
            arrows += batch.column(name).to_pylist()
    assert len(arrows) == 2 and all(len(a) == 63 for a in arrows)
    drawn = np.array(arrows[0]) / 100.0                          # ARROW_GAIN
    np.testing.assert_allclose(drawn, probe.attitudes[0].flow, atol=1e-5)


def test_a_throw_can_probe_first_and_throws_the_grasp_it_probed(tmp_path):
    rig = tmp_path / "dart.toml"
    rig.write_text('[projectile]\nshape = "dart"\ndart = 5\n\n[camera]\ntype = "none"\n\n'
                   '[sensors.gel]\ntype = "gelsight.sim"\n')
    p = subprocess.run(EXE + ["throw", "--rig", str(rig), "--target", "1.7", "0", "0.9", "--normal", "-1", "0", "0",
                              "--probe", "--json", "--out", str(tmp_path)], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert len(out["probe"]["features"]) == 20 and out["impact"]["surface"] in ("target", "floor")
    from throwctl.record.reader import open_session
    log = open_session(out["session"])
    (probed,) = log.messages("/tactile/probe")
    grasps = [m for m in log.messages("/gripper/command") if m["command"] == "close"]
    assert probed["throw"] == out["throw"] == 0
    assert len(grasps) == 1 and grasps[0]["t"] < probed["t"]        # the probe's: the throw kept that grasp


def test_one_probe_tells_the_two_training_darts_apart():
    """Darts 1 and 2 (3.81 and 4.39 g, the policy's training darts) with the grasp varied as in throwing: the
    leave-one-out nearest neighbour on one probe's twenty values names each of 24 probes' dart, all but at most
    one (the darts' loads differ by ~15 %, a probe's values spread ~6 %)."""
    x, y = [], []
    for dart in (1, 2):
        rig, devices, executor, planner = cell(dart, seed=40 + dart)
        try:
            for index in range(12):
                x.append(run_probe(devices, executor, planner, index, rig.arm.home_q_rad).vector())
                y.append(dart)
        finally:
            devices.close()
    x, y = np.array(x), np.array(y)
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    np.fill_diagonal(d, np.inf)
    wrong = int((y[d.argmin(axis=1)] != y).sum())
    assert wrong <= 1, wrong

"""A calibration record carries the identity of the devices it was measured on, and is in force only on them.

The report this reproduces: `throwctl calibrate release-delay` on a copy of the built-in rig whose `[sim]
release_delay_s` was 0.047 wrote a record for rig `sim-ur5e`; plain `throwctl throw` on the built-in rig (true
delay 30 ms) then planned with 47 ms and missed by centimetres, naming only the record. Now that record is not used
there and the start-up warning names the key that differs with both values; `use_calibration` (`--use-calibration
FILE`) puts it in force anyway and says so. Records written before records named their devices (format 1) still
load and are used when their gripper matches, with a warning that they carry no device identity."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from calibration import records
from calibration.identity import device_identity
from calibration.in_force import in_force
from throwctl.app.calibrate_release import ReleaseDelayError, calibrate_from_sessions
from throwctl.cli import _check_calibration
from throwctl.plan.throw import PlanRefused
from throwctl.record.reader import open_session
from throwctl.rig import load_rig
from throwctl.session import Session

RIG = load_rig()
ROOT = Path(__file__).resolve().parents[2]
NOT_USED_47 = "was made with sim.release_delay_s = 0.047, this rig has 0.03: not used"


def cell(records_dir, **sim):
    """The built-in rig with its records in `records_dir` and `sim` overriding its [sim] truth."""
    return RIG.model_copy(update={"sim": RIG.sim.model_copy(update=sim),
                                  "calibration": RIG.calibration.model_copy(update={"records_dir": str(records_dir)})})


def record(d, made_on, delay, **kw):
    """A release-delay record written through the records API as `calibrate release-delay` writes one."""
    return records.write(records.make("release_delay", rig=made_on.name, gripper=made_on.gripper,
                                      devices=device_identity(made_on), values={"release_delay_s": delay},
                                      method={"procedure": "test"}, **kw), d)


def format_1_record(d: Path, delay: float, gripper: str = "gripper.sim tool:0") -> Path:
    """A record as throwctl wrote them before records carried their devices: format 1, no `devices` key."""
    body = {"kind": "release_delay", "format": 1, "rig": "sim-ur5e", "gripper": gripper,
            "created": "2025-06-01T10:00:00.000", "values": {"release_delay_s": delay},
            "uncertainty": {"n": 10}, "method": {"procedure": "throwctl calibrate release-delay"}}
    digest = records.content_hash(body)
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"release_delay-sim-ur5e-20250601-100000-{digest[:12]}.json"
    path.write_text(json.dumps({**body, "sha256": digest}, indent=1, sort_keys=True) + "\n")
    return path


def test_identity_names_the_devices_and_the_simulations_truth():
    here = device_identity(RIG)
    assert here == {"arm.type": "ur5e.sim", "gripper.type": "gripper.sim", "gripper.output": "tool:0",
                    "sim.release_delay_s": 0.03, "sim.release_jitter_s": 0.002, "sim.servo_lag_s": 0.034,
                    "sim.timestep_s": 0.001, "sim.drag_coefficient": None, "sim.paced": False}
    # the seed picks a run's random draws (--seed on every verb), not the cell
    assert device_identity(cell(".", seed=7)) == here
    ur = device_identity(RIG.with_backend("rtde", "10.0.0.5"))
    assert ur == {"arm.type": "ur5e.rtde", "arm.host": "10.0.0.5", "gripper.type": "gripper.ur_io",
                  "gripper.output": "tool:0"}
    assert device_identity(RIG, "camera") == {"camera.type": "kinect.sim", "camera.device": "0",
                                              "camera.width": 1280, "camera.height": 720}


def test_a_record_made_with_another_sim_delay_is_not_in_force_and_the_key_is_named(tmp_path):
    copy = cell(tmp_path, release_delay_s=0.047)          # the rig copy the report calibrated on
    made = record(tmp_path, copy, 0.047)
    assert made.devices["sim.release_delay_s"] == 0.047 and records.load(made.path).devices == made.devices
    f = in_force(cell(tmp_path))                            # the built-in rig, true delay 30 ms
    assert f.values["release_delay_s"] == 0.030 and f.records == () and f.chosen is None
    assert f.sources["release_delay_s"] == "rig file"
    assert f.warnings == (f"record {made.path} {NOT_USED_47}",
                          f"no release-delay record for rig sim-ur5e (gripper gripper.sim tool:0) in {tmp_path}: "
                          f"using the rig file's 30.0 ms")
    # on the devices it was made on it is in force, silently
    there = in_force(copy)
    assert there.values["release_delay_s"] == 0.047 and there.records[0].path == made.path and there.warnings == ()


def test_use_calibration_puts_that_record_in_force_and_says_so(tmp_path):
    made = record(tmp_path / "r", cell(tmp_path, release_delay_s=0.047), 0.047)
    rig = cell(tmp_path / "r")
    f = in_force(rig, use_calibration=made.path)
    assert f.values["release_delay_s"] == 0.047 and f.records[0].path == made.path and f.chosen == str(made.path)
    assert f.sources["release_delay_s"] == str(made.path)
    assert f.warnings == (f"record {made.path} in force as asked (--use-calibration), although it was made with "
                          f"sim.release_delay_s = 0.047, this rig has 0.03",)
    assert f.metadata()["use_calibration"] == str(made.path) and f.hash != in_force(rig).hash
    assert in_force(rig).metadata()["use_calibration"] is None
    # whatever the records folder holds, and with use_records off
    off = cell(tmp_path / "elsewhere", use_records=False)
    assert in_force(off, use_calibration=made.path).values["release_delay_s"] == 0.047
    # a session plans with it, says it at start and in its metadata
    with Session(rig, out_dir=tmp_path / "logs", verb="test", use_calibration=made.path) as s:
        assert s.calibration.values["release_delay_s"] == 0.047 and s.planner.settings.release_delay_s == 0.047
        assert s.warnings == list(f.warnings)
    log = open_session(s.path)
    assert log.metadata["calibration"]["use_calibration"] == str(made.path)
    assert {"t": 0.0, "level": "warning", "text": f.warnings[0]} in log.messages("/log")


def test_use_calibration_refuses_what_is_not_an_intact_release_delay_record(tmp_path):
    with pytest.raises(records.RecordError, match=f"^{tmp_path / 'nope.json'}: no such record$"):
        in_force(RIG, use_calibration=tmp_path / "nope.json")
    cam = records.write(records.make("camera", rig="sim-ur5e", gripper=None, values={"camera": "x"}), tmp_path)
    with pytest.raises(records.RecordError, match="a camera record, not release_delay"):
        in_force(RIG, use_calibration=cam.path)
    made = record(tmp_path, RIG, 0.031)
    made.path.write_text(made.path.read_text().replace("0.031", "0.041"))
    with pytest.raises(records.RecordError, match="edited or damaged"):
        in_force(RIG, use_calibration=made.path)


def test_a_record_made_on_the_same_devices_is_in_force(tmp_path):
    older = record(tmp_path, RIG, 0.031)
    f = in_force(cell(tmp_path))
    assert f.values["release_delay_s"] == 0.031 and f.records[0].path == older.path and f.warnings == ()
    # a session with another seed is on the same devices
    assert in_force(cell(tmp_path, seed=5)).records[0].path == older.path
    # a newer record of other devices is said, and does not hide the older one made here
    newer = record(tmp_path, cell(tmp_path, release_delay_s=0.047), 0.047)
    f = in_force(cell(tmp_path))
    assert f.values["release_delay_s"] == 0.031 and f.records[0].path == older.path
    assert f.warnings == (f"record {newer.path} {NOT_USED_47}",)


def test_another_gripper_output_or_controller_is_named(tmp_path):
    other = RIG.model_copy(update={"gripper": RIG.gripper.model_copy(update={"output": "tool:1"})})
    made = record(tmp_path, other, 0.050)
    assert in_force(cell(tmp_path)).warnings[0] == (f'record {made.path} was made with gripper.output = "tool:1", '
                                                    f'this rig has "tool:0": not used')
    ur = RIG.with_backend("rtde", "10.0.0.5")
    d = tmp_path / "ur"
    made = record(d, ur, 0.050)
    moved = ur.model_copy(update={"arm": ur.arm.model_copy(update={"host": "10.0.0.6"}),
                                  "calibration": ur.calibration.model_copy(update={"records_dir": str(d)})})
    assert in_force(moved).warnings[0] == (f'record {made.path} was made with arm.host = "10.0.0.5", this rig has '
                                           f'"10.0.0.6": not used')
    # the simulated cell against the controller's: every key that differs, none left out
    text = in_force(cell(d)).warnings[0]
    assert 'arm.type = "ur5e.rtde", this rig has "ur5e.sim"' in text and 'arm.host = "10.0.0.5", this rig has none' \
        in text and "sim.release_delay_s = none, this rig has 0.03" in text and text.endswith(": not used")


def test_records_without_device_identity_still_load_and_match_on_their_gripper(tmp_path):
    path = format_1_record(tmp_path, 0.047)
    old = records.load(path)
    assert old.format == 1 and old.devices is None and "devices" not in old.body()
    assert records.content_hash(old.body()) == old.sha256
    f = in_force(cell(tmp_path))                           # its gripper matches: used, as before, and said
    assert f.values["release_delay_s"] == 0.047 and f.records[0].path == path
    assert f.warnings == (f"record {path} carries no device identity (written before records named their devices): "
                          f"used because its gripper matches; calibrate again to bind the delay to these devices",)
    # a record made since, on these devices, takes over
    new = record(tmp_path, RIG, 0.030)
    f = in_force(cell(tmp_path))
    assert f.records[0].path == new.path and f.warnings == ()
    # another gripper's: not used, as before
    d = tmp_path / "other"
    other = format_1_record(d, 0.090, gripper="gripper.ur_io tool:1")
    f = in_force(cell(d))
    assert f.records == () and f.warnings[0] == (f"record {other} was made for gripper gripper.ur_io tool:1, this rig "
                                                 f"has gripper.sim tool:0: not used")
    f = in_force(cell(d), use_calibration=other)
    assert f.values["release_delay_s"] == 0.090 and "carries no device identity" in f.warnings[0]


def test_record_formats_that_cannot_be_read_back_as_hashed_are_refused(tmp_path):
    r = record(tmp_path, RIG, 0.031)
    data = json.loads(r.path.read_text())
    assert data["format"] == 2 and data["devices"] == device_identity(RIG)
    cases = (({k: v for k, v in data.items() if k != "devices"}, "not a format 2 record"),
             ({**data, "format": 1}, "not a format 1 record"),
             ({**data, "format": 3}, "record format 3, this throwctl reads 1, 2"))
    for n, (body, why) in enumerate(cases):
        body = {k: v for k, v in body.items() if k != "sha256"}
        p = tmp_path / f"release_delay-sim-ur5e-case{n}.json"
        p.write_text(json.dumps({**body, "sha256": records.content_hash(body)}))
        with pytest.raises(records.RecordError, match=why):
            records.load(p)


def throwctl(*args, cwd):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "throwctl", *args], capture_output=True, text=True, timeout=150,
                          cwd=cwd, env=env)


@pytest.mark.timeout(300)
def test_calibrate_on_a_rig_copy_then_throw_on_the_built_in_rig(tmp_path):
    """The report, through the verbs: calibrate on a copy of the built-in rig with [sim] release_delay_s = 0.047
    (its records in ./calibration/records), then throw on the built-in rig, then throw with --use-calibration."""
    text = RIG.to_toml()
    sim = text.index("[sim]")
    copy = tmp_path / "copy.toml"
    copy.write_text(text[:sim] + text[sim:].replace("release_delay_s = 0.03\n", "release_delay_s = 0.047\n"))
    assert load_rig(copy).sim.release_delay_s == 0.047 and load_rig(copy).name == "sim-ur5e"
    p = throwctl("calibrate", "release-delay", "--rig", str(copy), "--throws", "3", "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    cal = json.loads(p.stdout)
    made = tmp_path / cal["record"]
    assert made.parent == tmp_path / "calibration" / "records" and abs(cal["delay_s"] - 0.047) < 0.003
    assert cal["devices"] == device_identity(load_rig(copy)) == records.load(made).devices

    p = throwctl("throw", "--target", "1.7", "0", "0", "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    plain = json.loads(p.stdout)
    assert plain["warnings"][0] == f"record {cal['record']} {NOT_USED_47}"
    meta = open_session(tmp_path / plain["session"]).metadata["calibration"]
    assert float(meta["release_delay_s"]) == 0.030 and json.loads(meta["records"]) == []

    p = throwctl("throw", "--target", "1.7", "0", "0", "--json", "--use-calibration", cal["record"], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    chosen = json.loads(p.stdout)
    assert chosen["warnings"] == [f"record {cal['record']} in force as asked (--use-calibration), although it was "
                                  f"made with sim.release_delay_s = 0.047, this rig has 0.03"]
    meta = open_session(tmp_path / chosen["session"]).metadata["calibration"]
    assert float(meta["release_delay_s"]) == cal["delay_s"] and meta["use_calibration"] == cal["record"]
    # a replay of that throw is checked against the calibration it was made with: the same choice, or --force
    log = open_session(tmp_path / chosen["session"])
    with pytest.raises(PlanRefused, match="pass --force"):
        _check_calibration(log, cell(tmp_path / "calibration" / "records"), False)
    _check_calibration(log, cell(tmp_path / "calibration" / "records"), False, str(made))

    # --from the calibration session with the built-in rig: the record carries the devices the session was
    # recorded on, so it is not in force on the built-in rig either
    again = calibrate_from_sessions([tmp_path / cal["session"]], cell(tmp_path / "r2"), tmp_path / "r2")
    assert again["devices"]["sim.release_delay_s"] == 0.047
    assert in_force(cell(tmp_path / "r2")).warnings[0] == f"record {again['record']} {NOT_USED_47}"
    # sessions of different devices cannot make one record
    with pytest.raises(ReleaseDelayError, match="sim.release_delay_s = 0.03, .*has 0.047"):
        calibrate_from_sessions([tmp_path / cal["session"], tmp_path / plain["session"]], cell(tmp_path / "r3"),
                                tmp_path / "r3")
    assert not (tmp_path / "r3").exists()

    # the flag is refused where nothing is planned
    p = throwctl("calibrate", "camera", "--use-calibration", cal["record"], cwd=tmp_path)
    assert p.returncode == 2 and p.stderr == ("throwctl: --use-calibration: only for live calibrate release-delay "
                                              "(the one that plans throws)\n"), p.stderr

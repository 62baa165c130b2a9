"""`calibrate release-delay` on the simulated cell with its camera: the true delay (set in [sim], 2 ms jitter) is
recovered from the measured arm states and the camera's landings alone, the record it writes makes throws land as
well as a perfectly known delay, `--from` on the session gives the same estimate, bad landings are dropped.

Ground truth (`/gripper/release`) is read here, by the test, only to judge the estimate."""
import dataclasses
import json
import math

import numpy as np
import pytest

import throwctl.execute as execute_module
from calibration import records
from calibration.identity import device_identity
from throwctl.app.calibrate_release import calibrate_from_sessions, estimate_from_sessions, run_live
from throwctl.record.reader import open_session
from throwctl.rig import load_rig
from throwctl.execute import target_from
from throwctl.session import Session

RIG = load_rig()
TRUE_DELAYS = (0.012, 0.045, 0.078)
THROWS = 10
MISSED, WRONG = 3, 6          # in the 78 ms run: a detection that fails, one that saw something else


def cell(true_delay: float, records_dir, **calibration):
    return RIG.model_copy(update={
        "sim": RIG.sim.model_copy(update={"release_delay_s": true_delay, "release_jitter_s": 0.002}),
        "calibration": RIG.calibration.model_copy(update={"records_dir": str(records_dir), **calibration})})


def bad_detections(throws: dict):
    """observe_landing as the session calls it, with the detections of the given throws replaced."""
    real = execute_module.observe_landing
    calls = {"n": 0}

    def observe(*a, **kw):
        det, cal, frames = real(*a, **kw)
        k = calls["n"]
        calls["n"] += 1
        if k in throws:
            det = throws[k](det)
        return det, cal, frames
    return observe


def missed(det):
    return dataclasses.replace(det, found=False, point_world=None, reason="no new object on the target (test)")


def elsewhere(det):
    return dataclasses.replace(det, point_world=det.point_world + np.array([0.0, -0.3, 0.0]))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = {}
    for true in TRUE_DELAYS:
        d = tmp_path_factory.mktemp(f"cal{round(true * 1e3)}")
        seen = []
        with pytest.MonkeyPatch.context() as mp:
            if true == 0.078:
                mp.setattr(execute_module, "observe_landing", bad_detections({MISSED: missed, WRONG: elsewhere}))
            res = run_live(cell(true, d / "records"), THROWS, d / "logs", d / "records",
                           progress=lambda i, n: seen.append((i, n)))
        out[true] = (res, seen, d)
    return out


def truth(session_path) -> dict[int, float]:
    """Per throw: the true delay (release − open command), from the simulation's ground truth."""
    log = open_session(session_path)
    rel = {m["throw"]: m["t"] for m in log.messages("/gripper/release")}
    cmd = {m["throw"]: m["t"] for m in log.messages("/gripper/command") if m["command"] == "open"}
    return {k: rel[k] - cmd[k] for k in cmd}


@pytest.mark.timeout(400)
@pytest.mark.parametrize("true", TRUE_DELAYS)
def test_recovers_the_true_delay_with_an_honest_uncertainty(runs, true):
    res, seen, d = runs[true]
    json.dumps(res)
    print(f"true {true * 1e3:.0f} ms: estimate {res['delay_s'] * 1e3:.2f} ms, std {res['std_s'] * 1e3:.2f}, "
          f"95 % CI {res['ci95_s'][0] * 1e3:.2f}–{res['ci95_s'][1] * 1e3:.2f}, n {res['n']}, rejected "
          f"{[r['throw'] for r in res['rejected']]}, sensitivity "
          f"{min(t['sensitivity_mm_per_ms'] or 0 for t in res['throws']):.1f}–"
          f"{max(t['sensitivity_mm_per_ms'] or 0 for t in res['throws']):.1f} mm/ms")
    assert seen == [(i, THROWS) for i in range(1, THROWS + 1)]
    assert abs(res["delay_s"] - true) <= 0.002, res["delay_s"]
    real = truth(res["session"])
    used = [t for t in res["throws"] if t["used"]]
    assert res["n"] == len(used) >= (8 if true == 0.078 else THROWS)
    for t in used:                                     # each throw's fit: the delay that throw really had
        assert abs(t["delay_s"] - real[t["throw"]]) < 0.0015, (t, real[t["throw"]])
    # the uncertainty is the spread the delays really had, and the interval holds their mean
    spread = np.std([real[t["throw"]] for t in used], ddof=1)
    assert res["std_s"] == pytest.approx(spread, abs=0.0003 + 0.2 * spread)
    assert res["stderr_s"] == pytest.approx(res["std_s"] / math.sqrt(res["n"]))
    lo, hi = res["ci95_s"]
    assert lo < np.mean([real[t["throw"]] for t in used]) < hi and hi - lo < 0.004
    # the record: kept next to nothing older, hashed, naming how it was made
    rec = records.load(res["record"])
    assert rec.kind == "release_delay" and rec.rig == RIG.name and rec.gripper == "gripper.sim tool:0"
    assert rec.devices == device_identity(cell(true, d)) and rec.devices["sim.release_delay_s"] == true
    assert rec.values["release_delay_s"] == res["delay_s"] and rec.sha256 == res["sha256"]
    assert rec.uncertainty["n"] == res["n"] and rec.method["sessions"] == [res["session"]]
    assert res["previous"]["record"] is None and res["previous"]["release_delay_s"] == RIG.calibration.release_delay_s


def test_start_warning_names_the_missing_record_and_metadata_the_hash(runs):
    res, _, d = runs[0.045]
    text = f"no release-delay record for rig sim-ur5e (gripper gripper.sim tool:0) in {d / 'records'}: using the " \
           f"rig file's 30.0 ms"
    assert res["warnings"] == [text]
    log = open_session(res["session"])
    assert {"t": 0.0, "level": "warning", "text": text} in log.messages("/log")
    meta = log.metadata["calibration"]
    assert json.loads(meta["records"]) == [] and float(meta["release_delay_s"]) == 0.030 and len(meta["hash"]) == 64


def test_missed_and_wrong_detections_are_dropped(runs):
    res, _, _ = runs[0.078]
    why = {r["throw"]: r["reason"] for r in res["rejected"]}
    assert set(why) == {MISSED, WRONG}, why
    assert "no landing seen: no new object on the target (test)" in why[MISSED]


def test_from_the_recorded_session_gives_the_live_estimate(runs, tmp_path):
    res, _, d = runs[0.045]
    est = estimate_from_sessions([res["session"]], cell(0.045, d / "records"))
    assert est.delay_s == res["delay_s"] and est.std_s == res["std_s"] and est.n == res["n"]
    again = calibrate_from_sessions([res["session"]], cell(0.045, tmp_path), tmp_path)
    for k in ("delay_s", "std_s", "stderr_s", "ci95_s", "n", "rejected", "throws"):
        assert again[k] == res[k], k
    # into the live run's records: a new file, the old one kept, and it says what was in force before
    d = d / "records"
    third = calibrate_from_sessions([res["session"]], cell(0.045, d), d)
    assert third["previous"]["record"] == res["record"] and third["record"] != res["record"]
    assert sorted(p.name for p in d.glob("*.json")) == sorted([res["record"].split("/")[-1],
                                                               third["record"].split("/")[-1]])


def floor_and_board():
    out = [((dist * math.cos(math.radians(az)), dist * math.sin(math.radians(az)), 0.0), (0.0, 0.0, 1.0))
           for dist, az in ((1.2, -30), (1.45, 0), (1.7, 30), (1.95, -30), (2.2, 0), (1.2, 30), (1.7, -30),
                            (2.2, 30))]
    return out + [((1.7, 0.0, 0.75), (-1.0, 0.0, 0.0)), ((1.7, 0.2, 0.8), (-1.0, 0.0, 0.0))]


def mean_error(rig, out_dir) -> tuple[float, Session]:
    with Session(rig, out_dir=out_dir, verb="accuracy") as s:
        errors = [s.throw(target_from(rig, p, n)).error_m for p, n in floor_and_board()]
    assert None not in errors
    return float(np.mean(errors)), s


def record_in(d, delay, made_on):
    return records.write(records.make("release_delay", rig=made_on.name, gripper=made_on.gripper,
                                      devices=device_identity(made_on), values={"release_delay_s": delay},
                                      method={"procedure": "test"}), d)


@pytest.mark.timeout(400)
def test_throws_with_the_new_record_land_as_with_the_true_delay_and_better_than_20ms_off(runs, tmp_path):
    res, _, d = runs[0.045]
    with_record, s = mean_error(cell(0.045, d / "records"), tmp_path)
    assert s.calibration.values["release_delay_s"] == res["delay_s"] and s.warnings == []
    used = records.latest("release_delay", RIG.name, d / "records")    # the live run's (or --from's, same value)
    assert s.calibration.records[0].sha256 == used.sha256
    meta = open_session(s.path).metadata["calibration"]
    assert meta["hash"] == s.calibration.hash and used.sha256 in meta["records"]
    perfect, _ = mean_error(cell(0.045, tmp_path / "none", release_delay_s=0.045, use_records=False), tmp_path)
    off = {}
    for sign in (+1, -1):
        r = tmp_path / f"off{sign}"
        record_in(r, res["delay_s"] + sign * 0.020, cell(0.045, r))
        off[sign], _ = mean_error(cell(0.045, r), tmp_path)
    print(f"mean landing error: new record {with_record * 1e3:.1f} mm, true delay {perfect * 1e3:.1f} mm, "
          f"record 20 ms long {off[1] * 1e3:.1f} mm, 20 ms short {off[-1] * 1e3:.1f} mm")
    assert with_record <= 0.02 and with_record <= perfect + 0.002
    for e in off.values():
        assert e >= 2 * with_record and e >= with_record + 0.015

"""`throwctl view`: a recorded session → .rrd (read back with rr.chunk.RrdReader), the stored layout, errors that
leave no file behind, sessions killed mid-throw, and the viewer bound to 127.0.0.1 that stops on Ctrl-C."""
import math
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
import urllib.request
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from throwctl.plan.kinematics import SerialArm
from throwctl.record.reader import SessionLogError, open_session
from throwctl.record.writer import Recorder
from throwctl.rig import load_rig
from throwctl.execute import target_from
from throwctl.session import Session
from throwctl.view import JOINTS, ViewError, read_session, view, viewer_binary

MEASURED, COMMANDED = "/arm/joint_state/measured", "/arm/joint_state/commanded"
IMAGE, DETECTION = "/camera/landing/image", "/camera/landing/detection"
REPO = Path(__file__).resolve().parents[2]


# ------------------------------------------------------------------ reading an .rrd back
class Rrd:
    """The recording in an .rrd: per entity, per component, the non-null rows and their timelines."""

    def __init__(self, path: Path):
        self.reader = rr.chunk.RrdReader(path)
        (self.recording,) = self.reader.recordings()
        self.rows = defaultdict(int)              # (entity, component) → rows with a value
        self.timelines = defaultdict(set)         # entity → timelines of its temporal rows
        self.static = defaultdict(set)            # entity → static components
        self.values = defaultdict(list)           # (entity, component) → values (Python), time order per chunk
        self.times = defaultdict(list)            # (entity, timeline) → values (ns or sequence)
        for chunk in self.reader.stream(store=self.recording):
            batch = chunk.to_record_batch()
            ent = chunk.entity_path
            for name in batch.schema.names:
                if name.startswith("rerun.controls"):
                    continue
                col = batch.column(name)
                if name in chunk.timeline_names:
                    self.times[(ent, name)] += col.cast("int64").to_pylist()
                elif chunk.is_static:
                    self.static[ent].add(name)
                else:
                    self.rows[(ent, name)] += len(col) - col.null_count
                    self.values[(ent, name)] += col.to_pylist()
            if not chunk.is_static:
                self.timelines[ent] |= set(chunk.timeline_names)

    def entities(self) -> set[str]:
        return {e for e, _ in self.rows} | set(self.static)

    def blueprint_views(self) -> tuple[list[str], list[str]]:
        """(view class identifiers, view and container names) of the stored blueprint."""
        (bp,) = self.reader.blueprints()
        kinds, names = [], []
        for chunk in self.reader.stream(store=bp):
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if name.endswith("class_identifier"):
                    kinds += [v for row in batch.column(name).to_pylist() for v in (row or [])]
                if name.endswith("display_name"):
                    names += [v for row in batch.column(name).to_pylist() for v in (row or [])]
        return kinds, names


# ------------------------------------------------------------------ a real recorded session
@pytest.fixture(scope="module")
def session(tmp_path_factory):
    rig = load_rig(None)
    out = tmp_path_factory.mktemp("view-logs")
    with Session(rig, out_dir=out, verb="view") as s:
        s.throw(target_from(rig, (1.7, 0.0, 0.0), (0.0, 0.0, 1.0)))
        s.throw(target_from(rig, (1.45, 0.3, 0.0), (0.0, 0.0, 1.0)))
        s.log("a line for the viewer", "warning")
    return s.path


@pytest.fixture(scope="module")
def saved(session, tmp_path_factory):
    out = tmp_path_factory.mktemp("view-out") / "session.rrd"
    report = view(session, save=out)
    return report, Rrd(out), open_session(session)


@pytest.mark.timeout(120)
def test_read_session_decodes_like_the_session_reader(session):
    """view reads the file its own fast way (Rerun's reader, Arrow): every value as SessionLog.messages() has it."""
    log = open_session(session)
    messages, columns = read_session(log)
    assert set(messages) | set(columns) == set(log.topics()) - {"/camera/landing/image_meta"}
    for topic, ms in messages.items():
        assert ms == log.messages(topic), topic
    for topic in (MEASURED, COMMANDED):
        ms, c = log.messages(topic), columns[topic]
        assert c["t"].tolist() == [m["t"] for m in ms]
        for key in ("q", "qd", "qdd"):
            if key in ms[0]:
                assert c[key].tolist() == [m[key] for m in ms], (topic, key)
        assert c["throw"].tolist() == [-1 if m.get("throw") is None else m["throw"] for m in ms]
    ms, c = log.messages(IMAGE), columns[IMAGE]
    assert [bytes(b) for chunk in c["blob"] for b in chunk.to_pylist()] == [m["data"] for m in ms]
    for key in ("throw", "role", "index", "format", "frame_id"):
        assert c[key] == [m[key] for m in ms], key
    assert c["t"].tolist() == [m["t"] for m in ms]
    ms, c = log.messages("/tf"), columns["/tf"]
    flat = [(i, tf) for i, m in enumerate(ms) for tf in m["transforms"]]
    assert c["t"].tolist() == [m["t"] for m in ms] and c["row"].tolist() == [i for i, _ in flat]
    assert c["parent"].tolist() == [tf["parent"] for _, tf in flat]
    assert c["child"].tolist() == [tf["child"] for _, tf in flat]
    assert c["translation"].tolist() == [tf["translation"] for _, tf in flat]
    assert c["rotation"].tolist() == [tf["rotation_xyzw"] for _, tf in flat]


def test_read_session_puts_messages_written_out_of_time_order_in_time_order(tmp_path):
    # the recorder stores what it is given in turn; both readers give each topic in log-time order
    path = tmp_path / "shuffled.mcap"
    times = [0.010, 0.002, 0.008, 0.004, 0.006, 0.004]
    with Recorder(path, {"session": {"verb": "shuffled"}}) as rec:
        for i, t in enumerate(times):
            rec.write(MEASURED, t, {"t": t, "q": [i + 0.5 * k for k in range(6)], "qd": [float(i)] * 6})
            rec.write("/gripper/command", t, {"t": t, "throw": i, "command": "open" if i % 2 else "close"})
    log = open_session(path)
    messages, columns = read_session(log)
    assert messages["/gripper/command"] == log.messages("/gripper/command")
    assert [m["throw"] for m in messages["/gripper/command"]] == [1, 3, 5, 4, 2, 0]
    ms = log.messages(MEASURED)
    assert columns[MEASURED]["t"].tolist() == [m["t"] for m in ms] == sorted(times)
    assert columns[MEASURED]["q"].tolist() == [m["q"] for m in ms]
    assert columns[MEASURED]["qd"][:, 0].tolist() == [1, 3, 5, 4, 2, 0]


def test_raw_payloads_are_joined_in_the_order_given_across_batches():
    # Rerun's reader sorts each chunk by time, so the reordering is exercised here on batches made by hand
    # (the second one sliced, as a chunk's record batch can be)
    import pyarrow as pa
    from throwctl.view.read import _payloads

    def batch(payloads):
        col = pa.array([[list(p)] for p in payloads], pa.list_(pa.list_(pa.uint8())))
        return pa.RecordBatch.from_arrays([col], ["McapMessage:data"])
    batches = [batch([b'{"a":0}', b'{"a":11}']), batch([b"skip", b'{"a":222}', b'{"a":3}'])[1:]]
    assert _payloads(batches, np.arange(4), b",") == (b'{"a":0},{"a":11},{"a":222},{"a":3}', 4)
    assert _payloads(batches, np.array([3, 1, 2, 0]), b"\n") == (b'{"a":3}\n{"a":11}\n{"a":222}\n{"a":0}', 4)


@pytest.mark.timeout(120)
def test_save_writes_every_stream_with_one_row_per_message(saved):
    report, rrd, log = saved
    assert report.output.exists() and report.url is None and report.robot == "tf"
    n_meas, n_cmd = len(log.messages(MEASURED)), len(log.messages(COMMANDED))
    assert n_meas > 1000 and n_cmd > 1000
    for j in JOINTS:                                           # measured vs commanded, q and qd, per joint
        for key in ("q", "qd"):
            assert rrd.rows[(f"/arm/{key}/{j}/measured", "Scalars:scalars")] == n_meas
            assert rrd.rows[(f"/arm/{key}/{j}/commanded", "Scalars:scalars")] == n_cmd
            assert "SeriesLines:names" in rrd.static[f"/arm/{key}/{j}/measured"]
    # exact values and device-clock times: the shoulder's measured q
    meas = log.messages(MEASURED)
    got = [row[0] for row in rrd.values[("/arm/q/shoulder/measured", "Scalars:scalars")]]
    assert np.allclose(got, [m["q"][1] for m in meas])
    assert rrd.times[("/arm/q/shoulder/measured", "time")] == [round(m["t"] * 1e9) for m in meas]

    images = log.messages(IMAGE)
    assert len(images) >= 8
    assert rrd.rows[("/world/camera/image", "EncodedImage:blob")] == len(images)
    blobs = rrd.values[("/world/camera/image", "EncodedImage:blob")]
    assert sorted(bytes(row[0]) for row in blobs) == sorted(m["data"] for m in images)
    assert rrd.rows[("/world/camera", "Pinhole:image_from_camera")] == len(log.messages("/camera/landing/calibration"))

    n_tf = log.summary["/tf"]
    assert n_tf > 50
    assert rrd.rows[("/world/robot/links", "LineStrips3D:strips")] == n_tf
    tcp = "/world/robot/base/shoulder/upper_arm/forearm/wrist_1/wrist_2/wrist_3/tcp"
    assert rrd.rows[(tcp, "Transform3D:translation")] == n_tf and "TransformAxes3D:axis_length" in rrd.static[tcp]

    logs = log.messages("/log")
    assert "a line for the viewer" in [m["text"] for m in logs]
    assert rrd.rows[("/log", "TextLog:text")] == len(logs)
    assert rrd.values[("/log", "TextLog:text")] == [[m["text"]] for m in logs]
    assert rrd.rows[("/gripper", "StateChange:state")] == len(log.messages("/gripper/command"))
    n_events = sum(len(log.messages(t)) for t in ("/throw/plan", "/gripper/command", "/gripper/release",
                                                   "/throw/result"))
    assert rrd.rows[("/events", "TextLog:text")] == n_events
    assert "Boxes3D:half_sizes" in rrd.static["/world/floor"]
    # static data shadows temporal data of the same component in Rerun: styles only, never the data itself
    for ent, comps in rrd.static.items():
        assert not {c for e, c in rrd.rows if e == ent} & comps, ent


@pytest.mark.timeout(120)
def test_every_throw_has_its_target_release_flight_and_landings(saved):
    report, rrd, log = saved
    results = log.messages("/throw/result")
    assert report.throws == len(results) == 2
    poses = log.messages("/projectile/pose")
    for r in results:
        k, res = r["throw"], r["result"]
        base = f"/world/throws/{k}"
        for ent, comp in (("target", "Ellipsoids3D:centers"), ("release/point", "Points3D:positions"),
                          ("release/velocity", "Arrows3D:vectors"), ("predicted_landing", "Points3D:positions"),
                          ("trajectory", "LineStrips3D:strips"), ("landing/truth", "Points3D:positions"),
                          ("landing/camera", "Points3D:positions")):
            assert rrd.rows[(f"{base}/{ent}", comp)] == 1, (k, ent)
        assert rrd.rows[(f"{base}/ball", "Points3D:positions")] == sum(p["throw"] == k for p in poses)
        assert np.allclose(rrd.values[(f"{base}/landing/truth", "Points3D:positions")][0], res["landing_truth"])
        assert np.allclose(rrd.values[(f"{base}/landing/camera", "Points3D:positions")][0], res["landing_camera"])
        assert np.allclose(rrd.values[(f"{base}/target", "Ellipsoids3D:centers")][0], res["target"])
        # per-throw timelines: throw_time is 0 at the release command, so the ball flies at throw_time > 0
        assert rrd.timelines[f"{base}/ball"] == {"time", "throw", "throw_time"}
        tt = np.array(rrd.times[(f"{base}/ball", "throw_time")]) / 1e9
        commanded_t = res["release"]["commanded_t"]
        assert tt[0] == pytest.approx(poses[[p["throw"] for p in poses].index(k)]["t"] - commanded_t, abs=1e-6)
        assert 0 < tt[0] < 0.1 and set(rrd.times[(f"{base}/ball", "throw")]) == {k}
        assert rrd.rows[(f"/throws/{k}/q/shoulder", "Scalars:scalars")] > 0
    # the landing drawn on the camera image at the detection's pixel; cleared when the next throw's frames start
    dets = [d for d in log.messages(DETECTION) if d["detection"]["found"]]
    assert rrd.rows[("/world/camera/image/landing", "Points2D:positions")] == len(dets) == 2
    got = rrd.values[("/world/camera/image/landing", "Points2D:positions")]
    assert np.allclose([g[0] for g in got], [d["detection"]["pixel"] for d in dets])
    assert rrd.rows[("/world/camera/image/landing", "Clear:is_recursive")] == 1
    # the lined-up plots hold every measured sample of the throws, once
    per_throw = sum(rrd.rows[(f"/throws/{r['throw']}/q/base", "Scalars:scalars")] for r in results)
    first = min(p["t"] for p in log.messages("/throw/plan"))
    assert per_throw == sum(m["t"] >= first for m in log.messages(MEASURED))


@pytest.mark.timeout(120)
def test_the_layout_is_stored_and_the_file_verifies(saved):
    report, rrd, _ = saved
    kinds, names = rrd.blueprint_views()
    for kind in ("3D", "2D", "TimeSeries", "TextLog", "StateTimeline"):
        assert kind in kinds, kinds
    assert kinds.count("TimeSeries") == 3 * len(JOINTS)        # q, qd and the lined-up plots
    for name in ("Cell", "Landing camera", "Events and log", "throws lined up"):
        assert name in names
    assert rrd.reader.blueprints()[0].application_id == rrd.recording.application_id == "throwctl"
    p = subprocess.run([viewer_binary(), "rrd", "verify", str(report.output)], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0, p.stderr[-2000:]


@pytest.mark.timeout(120)
def test_without_tf_the_robot_comes_from_the_measured_joints(tmp_path, session):
    """An older file (no /tf): the same link frames from the forward kinematics of the rig attachment."""
    log = open_session(session)
    rig = load_rig(None)
    path = tmp_path / "old.mcap"
    meas = log.messages(MEASURED)[:600]                      # 1.2 s at 500 Hz
    with Recorder(path, {"session": {"verb": "old"}}, attachments={"rig.toml": rig.to_toml().encode()}) as rec:
        for m in meas:
            rec.write(MEASURED, m["t"], m)
    assert "/tf" not in open_session(path).summary
    report = view(path, save=tmp_path / "old.rrd")
    rrd = Rrd(tmp_path / "old.rrd")
    assert report.robot == "fk"
    slots = {math.floor(m["t"] / 0.02 + 1e-6) for m in meas}                # 50 Hz: one per 20 ms slot touched
    assert len(slots) in (60, 61) and rrd.rows[("/world/robot/links", "LineStrips3D:strips")] == len(slots)
    # the links' end points are the arm's frames: the last segment ends at the TCP of the FK
    arm = SerialArm.ur5e(base_position=rig.arm.base_position_m, tool_length=rig.arm.tool_length_m)
    strips = rrd.values[("/world/robot/links", "LineStrips3D:strips")]
    t_links = np.array(rrd.times[("/world/robot/links", "time")]) / 1e9
    q_at = {round(m["t"] * 1e9): m["q"] for m in meas}
    for row, t in zip(strips[::17], t_links[::17]):
        assert np.allclose(row[-1][1], arm.frames(q_at[round(t * 1e9)])[-1], atol=1e-5)


@pytest.mark.timeout(120)
def test_format_1_files_with_json_frames_still_show(tmp_path, session):
    """Files written before /tf and the protobuf channels: every channel JSON, frames base64 in JSON."""
    import base64
    import json

    from mcap.writer import Writer

    log = open_session(session)
    rig = load_rig(None)
    path = tmp_path / "format1.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_attachment(create_time=0, log_time=0, name="rig.toml", media_type="application/toml",
                         data=rig.to_toml().encode())
        w.add_metadata("throwctl.recording", {"format_version": "1"})
        channels = {}
        rows = [(MEASURED, m) for m in log.messages(MEASURED)[:1000]]
        rows += [(IMAGE, {**{k: v for k, v in m.items() if k != "data"},
                          "data": base64.b64encode(m["data"]).decode()}) for m in log.messages(IMAGE)[:3]]
        rows += [("/log", {"t": 0.5, "level": "info", "text": "old"})]
        for topic, m in sorted(rows, key=lambda r: r[1]["t"]):
            if topic not in channels:
                sid = w.register_schema(name=f"old.{topic}", encoding="jsonschema", data=b"{}")
                channels[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            ns = round(m["t"] * 1e9)
            w.add_message(channels[topic], log_time=ns, publish_time=ns, data=json.dumps(m).encode())
        w.finish()
    report = view(path, save=tmp_path / "format1.rrd")
    rrd = Rrd(tmp_path / "format1.rrd")
    assert report.robot == "fk"
    assert rrd.rows[("/arm/q/base/measured", "Scalars:scalars")] == 1000
    assert rrd.rows[("/world/camera/image", "EncodedImage:blob")] == 3
    assert [bytes(r[0]) for r in rrd.values[("/world/camera/image", "EncodedImage:blob")]] == \
        [m["data"] for m in log.messages(IMAGE)[:3]]
    assert rrd.values[("/log", "TextLog:text")] == [["old"]]


@pytest.mark.timeout(120)
def test_tf_links_match_the_kinematics_of_the_measured_joints(saved):
    report, rrd, log = saved
    rig = load_rig(None)
    arm = SerialArm.ur5e(base_position=rig.arm.base_position_m, tool_length=rig.arm.tool_length_m)
    q_at = {round(m["t"] * 1e9): m["q"] for m in log.messages(MEASURED)}
    strips = rrd.values[("/world/robot/links", "LineStrips3D:strips")]
    times = rrd.times[("/world/robot/links", "time")]
    for row, t in list(zip(strips, times))[::25]:
        ends = np.array([seg[1] for seg in row])
        assert np.allclose(ends, arm.frames(q_at[t]), atol=1e-5)


@pytest.mark.timeout(180)
def test_a_delta_is_drawn_by_its_own_links(tmp_path):
    """The delta declares its bars (RobotModel.links): shoulders to elbows (the upper arms, L long), elbows down
    to the platform (the forearms, about l), the tool; not its /tf tree, whose frames hang from the base."""
    from drivers.delta.model import LINKS, delta
    from drivers.delta.kinematics import IRB360_1130 as g

    rig = load_rig(cell="delta")
    with Session(rig, out_dir=tmp_path, verb="view") as s:
        s.throw(target_from(rig, (1.1, 0.0, 0.0), (0.0, 0.0, 1.0)))
    view(s.path, save=tmp_path / "delta.rrd")
    rrd = Rrd(tmp_path / "delta.rrd")
    strips = rrd.values[("/world/robot/links", "LineStrips3D:strips")]
    assert strips and all(len(row) == len(LINKS) for row in strips)
    names = [link for link in delta().links]
    for row in strips[::10]:
        seg = {pair: np.linalg.norm(np.subtract(*np.asarray(ends))) for pair, ends in zip(names, row)}
        assert all(seg[(f"shoulder_{i}", f"elbow_{i}")] == pytest.approx(g.upper_arm, abs=1e-5) for i in (1, 2, 3))
        assert all(abs(seg[(f"elbow_{i}", "platform")] - g.forearm) < g.platform_radius + 1e-5 for i in (1, 2, 3))
        assert seg[("platform", "tcp")] == pytest.approx(g.tcp_offset, abs=1e-5)


# ------------------------------------------------------------------ nothing to show: an error, and no file
def _no_output_left(directory: Path) -> bool:
    return not [p for p in directory.iterdir() if p.suffix in (".rrd", ".tmp") or ".rrd." in p.name]


@pytest.mark.timeout(60)
def test_empty_session_is_an_error_and_leaves_no_file(tmp_path):
    path = tmp_path / "empty.mcap"
    Recorder(path, {"session": {"verb": "empty"}}).close()
    out = tmp_path / "out" / "empty.rrd"
    out.parent.mkdir()
    with pytest.raises(ViewError, match="no messages") as e:
        view(path, save=out)
    assert str(path) in str(e.value) and "\n" not in str(e.value)
    assert _no_output_left(out.parent)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("plan,error,why", [
    (None, SessionLogError, "/throw/plan message 0 is not a throwctl message (every one has 't' and 'throw' and "
                            "'plan')"),
    ({"target": "over there"}, None, "is not as throwctl writes it ("),
])
def test_messages_throwctl_did_not_write_are_named_not_tracebacks(tmp_path, plan, error, why):
    # a file with throwctl's topic names and other contents (KeyError: 'plan' / 'result' / 't' tracebacks)
    from throwctl.replay import ReplayError, logged_throw
    path = tmp_path / "other.mcap"
    with Recorder(path, {"session": {"verb": "other"}}) as rec:
        rec.write("/throw/plan", 0.0, {"t": 0.0, "throw": 0} | ({} if plan is None else {"plan": plan}))
        for k in range(3):
            rec.write(COMMANDED, k * 0.002, {"t": k * 0.002, "throw": 0, "q": [0.0] * 6, "qd": [0.0] * 6,
                                             "qdd": [0.0] * 6})
        rec.write("/throw/result", 1.0, {"t": 1.0, "throw": 0, "result": {"landing": [1.0, 0.0, 0.0]}})
    with pytest.raises(error or ViewError, match=re.escape(why)) as e:
        view(path, save=tmp_path / "other.rrd")
    assert str(path) in str(e.value) and "\n" not in str(e.value)
    assert _no_output_left(tmp_path)
    with pytest.raises(error or ReplayError, match=re.escape("as throwctl records it (" if error is None else why)):
        logged_throw(open_session(path), 0)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("content,why", [(b"", "not an MCAP file"), (b"hello, not a session", "not an MCAP file"),
                                         (b"\x89MCAP0\r\n" + b"\x01" * 40, "no summary")])
def test_unreadable_files_are_an_error_and_leave_no_file(tmp_path, content, why):
    path = tmp_path / "broken.mcap"
    path.write_bytes(content)
    with pytest.raises(SessionLogError, match=why) as e:
        view(path, save=tmp_path / "broken.rrd")
    assert str(path) in str(e.value) and "\n" not in str(e.value)
    assert _no_output_left(tmp_path)
    with pytest.raises(SessionLogError, match="no such file"):
        view(tmp_path / "missing.mcap", save=tmp_path / "missing.rrd")
    assert _no_output_left(tmp_path)


@pytest.mark.timeout(60)
def test_an_output_that_cannot_be_written_is_a_one_line_error(tmp_path, session):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(ViewError, match=f"cannot write {blocker}/x.rrd: {blocker} is not a folder"):
        view(session, save=blocker / "x.rrd")
    with pytest.raises(ViewError, match="cannot write /proc/x.rrd: "):       # not a place files can be made in
        view(session, save="/proc/x.rrd")
    assert blocker.read_text() == "not a folder"


@pytest.mark.timeout(60)
def test_an_output_that_would_destroy_something_is_refused(tmp_path, session):
    """The session itself (it was replaced by the .rrd, the recording lost), a folder, a device (as root,
    /dev/full became a regular file): refused before anything is read, and left as they were."""
    copy = tmp_path / "s.mcap"
    copy.write_bytes(session.read_bytes())
    link = tmp_path / "link.rrd"
    link.symlink_to(copy)
    for out, why in ((copy, "it is the session being viewed"), (link, "it is the session being viewed"),
                     (tmp_path, "it is a folder"), (Path("/dev/null"), "it is a device or a pipe, not a regular file")):
        with pytest.raises(ViewError, match=f"cannot write {re.escape(str(out))}: {why}"):
            view(copy, save=out)
    assert copy.read_bytes() == session.read_bytes() and Path("/dev/null").is_char_device()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.rrd", "s.mcap"]


@pytest.mark.timeout(60)
def test_an_existing_output_is_replaced_only_when_the_new_one_is_complete(tmp_path, session):
    out = tmp_path / "x.rrd"
    out.write_bytes(b"previous")
    empty = tmp_path / "empty.mcap"
    Recorder(empty, {"session": {"verb": "empty"}}).close()
    with pytest.raises(ViewError):
        view(empty, save=out)
    assert out.read_bytes() == b"previous"
    view(session, save=out)
    assert out.stat().st_size > 10_000 and Rrd(out).rows


# ------------------------------------------------------------------ killed mid-throw
CHILD = textwrap.dedent("""
    import json, sys, time
    from throwctl.rig import load_rig
    from throwctl.execute import target_from
    from throwctl.session import Session
    rig = load_rig(None)
    s = Session(rig, out_dir=sys.argv[1], verb="killed")
    print(s.path, flush=True)
    s.throw(target_from(rig, (1.7, 0.0, 0.0), (0.0, 0.0, 1.0)))
    def stuck_open():                     # the second throw never gets past its release command
        # what was written so far: the counts are of what reached the writer, and the feeder ships the last image
        # a moment after it was handed over: counts unchanged for 0.3 s
        seen, still = None, 0
        while still < 3:
            now = s.recorded().messages
            seen, still = now, still + 1 if now == seen else 0
            time.sleep(0.1)
        print("RELEASE", json.dumps(seen), flush=True)
        time.sleep(600)
    s.devices.gripper.release = stuck_open
    s.throw(target_from(rig, (1.45, 0.3, 0.0), (0.0, 0.0, 1.0)))
""")


def _children(pid: int) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                stat = (p / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(p.name))
    return out


def _kill_mid_throw(tmp_path: Path, also_writer: bool) -> tuple[Path, dict[str, int]]:
    """The session's path, and how many messages of each topic it had written when it got stuck."""
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path)], stdout=subprocess.PIPE, text=True,
                            cwd=REPO)
    try:
        path = Path(proc.stdout.readline().strip())
        word, written = proc.stdout.readline().split(" ", 1)
        assert word == "RELEASE"
        time.sleep(1.5)                          # the feeder ships what was written; the writer flushes (≤ 0.5 s)
        writers = [c for c in _children(proc.pid) if b"writer_process" in Path(f"/proc/{c}/cmdline").read_bytes()]
        assert len(writers) == 1
        if also_writer:
            os.kill(writers[0], signal.SIGKILL)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if not also_writer:
        deadline = time.monotonic() + 20
        while True:                              # the writer sees its pipe close and finishes the file
            try:
                open_session(path)
                break
            except SessionLogError:
                assert time.monotonic() < deadline, "the writer did not finish the file"
                time.sleep(0.1)
    return path, json.loads(written)


def _check_incomplete_second_throw(path: Path, out: Path, written: dict[str, int]) -> None:
    log = open_session(path)
    # nothing was written in the last 1.5 s (> the 0.5 s flush interval): every message is in the file (and
    # what the writer derives itself, /tf and the images' metadata)
    assert {topic: log.summary.get(topic) for topic in written} == written
    assert written[MEASURED] > 500 and log.summary["/tf"] > 0
    assert [p["throw"] for p in log.messages("/throw/plan")] == [0, 1]
    assert [r["throw"] for r in log.messages("/throw/result")] == [0]
    report = view(path, save=out)
    rrd = Rrd(out)
    assert report.throws == 2
    # the complete throw as usual; the killed one with what it has: target, release plan, no flight, no landing
    for ent, comp in (("target", "Ellipsoids3D:centers"), ("release/velocity", "Arrows3D:vectors"),
                      ("landing/truth", "Points3D:positions"), ("landing/camera", "Points3D:positions")):
        assert rrd.rows[(f"/world/throws/0/{ent}", comp)] == 1, ent
    assert rrd.rows[("/world/throws/1/target", "Ellipsoids3D:centers")] == 1
    assert rrd.rows[("/world/throws/1/release/velocity", "Arrows3D:vectors")] == 1
    assert not [e for e in rrd.entities() if e.startswith(("/world/throws/1/landing", "/world/throws/1/ball"))]
    assert rrd.rows[("/arm/q/base/measured", "Scalars:scalars")] == len(log.messages(MEASURED))
    assert rrd.rows[("/throws/1/q/base", "Scalars:scalars")] > 100          # the wind-up before the kill
    # no release command was recorded: throw 1's throw_time is 0 at the plan's release command time
    plan = log.messages("/throw/plan")[1]
    t0 = plan["t"] + plan["plan"]["t_release_command"]
    tt = np.array(rrd.times[("/throws/1/q/base", "throw_time")]) / 1e9
    t = np.array(rrd.times[("/throws/1/q/base", "time")]) / 1e9
    assert np.allclose(t - tt, t0)
    assert rrd.rows[("/gripper", "StateChange:state")] == len(log.messages("/gripper/command"))


@pytest.mark.timeout(180)
def test_a_session_killed_mid_throw_shows_what_it_has(tmp_path):
    path, written = _kill_mid_throw(tmp_path, also_writer=False)
    _check_incomplete_second_throw(path, tmp_path / "killed.rrd", written)


@pytest.mark.timeout(180)
def test_writer_killed_too_needs_a_repair_first(tmp_path):
    path, written = _kill_mid_throw(tmp_path, also_writer=True)
    with pytest.raises(SessionLogError, match="no summary") as e:
        view(path, save=tmp_path / "killed.rrd")
    assert str(path) in str(e.value)
    assert _no_output_left(tmp_path)
    repair = pytest.importorskip("throwctl.record.repair")
    fixed = tmp_path / "repaired.mcap"
    repair.repair(path, fixed)
    _check_incomplete_second_throw(fixed, tmp_path / "repaired.rrd", written)


# ------------------------------------------------------------------ the viewer process
SERVE = textwrap.dedent("""
    import sys
    from throwctl.view import view
    r = view(sys.argv[1], serve=True, port=int(sys.argv[2]), web_port=int(sys.argv[3]),
             on_ready=lambda url: print(url, flush=True))
    print("stopped", r.url, flush=True)
""")


def _listeners(port: int) -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp*) listening on `port`."""
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            addr, p = fields[1].split(":")
            if int(p, 16) == port and fields[3] == "0A":        # 0A = LISTEN
                out.append(addr)
    return out


def _processes_with(text: str) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit() and int(p.name) != os.getpid():
            try:
                if text.encode() in (p / "cmdline").read_bytes():
                    out.append(int(p.name))
            except OSError:
                pass
    return out


@pytest.mark.timeout(120)
def test_serve_listens_on_loopback_only_and_ctrl_c_stops_it(tmp_path, session):
    from throwctl.view import free_port
    port, web_port = free_port(), free_port()
    script = tmp_path / "serve.py"
    script.write_text(SERVE)
    proc = subprocess.Popen([sys.executable, str(script), str(session), str(port), str(web_port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith(f"http://127.0.0.1:{web_port}/"), (url, proc.stderr.read() if proc.poll() else "")
        assert f"127.0.0.1%3A{port}" in url
        with urllib.request.urlopen(url, timeout=10) as r:       # the web viewer answers on 127.0.0.1
            assert r.status == 200
        for p in (port, web_port):                               # and listens nowhere else
            assert _listeners(p) == ["0100007F"], (p, _listeners(p))
        viewers = _processes_with(f"--web-viewer-port\0{web_port}")
        assert len(viewers) == 1 and os.getpgid(viewers[0]) == viewers[0] != os.getpgid(proc.pid)
        proc.send_signal(signal.SIGINT)                          # Ctrl-C
        out, err = proc.communicate(timeout=20)
        assert proc.returncode == 0, err[-2000:]
        assert out.strip() == f"stopped {url}"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    deadline = time.monotonic() + 5
    while _processes_with(f"--web-viewer-port\0{web_port}") and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _processes_with(f"--web-viewer-port\0{web_port}"), "the viewer outlived Ctrl-C"
    assert not _listeners(port) and not _listeners(web_port)


@pytest.mark.timeout(60)
def test_native_viewer_without_a_display_fails_clearly(session, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    t0 = time.monotonic()
    with pytest.raises(ViewError, match="no display"):
        view(session)
    assert time.monotonic() - t0 < 10
    # a display that is set but cannot be opened: the viewer's own error, promptly, and no viewer left
    monkeypatch.setenv("DISPLAY", ":8791")
    t0 = time.monotonic()
    with pytest.raises(ViewError, match="viewer"):
        view(session)
    assert time.monotonic() - t0 < 30
    assert not _processes_with("throwctl-view-")


@pytest.mark.timeout(60)
@pytest.mark.parametrize("flag", ["port", "web_port"])
def test_a_taken_port_is_refused_before_the_viewer_starts(session, flag):
    import socket
    with socket.create_server(("127.0.0.1", 0)) as taken:           # someone else listens there
        port = taken.getsockname()[1]
        ready = []
        with pytest.raises(ViewError, match=rf"--{flag.replace('_', '-')} {port}: 127.0.0.1:{port} is taken"):
            view(session, serve=True, on_ready=ready.append, **{flag: port})
    assert ready == []                                               # no URL to someone else's server
    assert not _processes_with("throwctl-view-")


def test_one_port_for_both_servers_is_refused(session):
    from throwctl.view import free_port
    port = free_port()
    with pytest.raises(ViewError, match=f"--port and --web-port are both {port}"):
        view(session, serve=True, port=port, web_port=port)
    assert not _processes_with("throwctl-view-")

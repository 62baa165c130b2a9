"""An independent MCAP implementation reads every channel of a session: the TypeScript @mcap/core, run by node
through tools/mcap-verify/verify.mjs, opens a session recorded by throwctl, decodes every message by its
channel's encoding (JSON, or protobuf from the schema's FileDescriptorSet), and sees the same topics, counts,
metadata and attachments as throwctl's own reader."""
from __future__ import annotations

import base64
import fcntl
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.writer import CompressionType, Writer

from throwctl.record import codecs
from throwctl.record.reader import open_session

ROOT = Path(__file__).resolve().parents[2]
TOOL = ROOT / "tools" / "mcap-verify"
VERIFY = TOOL / "verify.mjs"
NODE = shutil.which("node")

pytestmark = pytest.mark.skipif(NODE is None, reason="node is not installed: the @mcap/core verifier needs it")


def _installed() -> bool:
    """node_modules as `npm ci` leaves it, from the committed lock (not older than it)."""
    marker = TOOL / "node_modules" / ".package-lock.json"
    return marker.exists() and marker.stat().st_mtime >= (TOOL / "package-lock.json").stat().st_mtime


@pytest.fixture(scope="module")
def verifier():
    """verify(path, *dump_topics) → (exit code, the one JSON line). Installs the pinned node packages with
    `npm ci` first when they are missing (a developer machine that never ran .ci/run)."""
    if not _installed():
        npm = shutil.which("npm")
        if npm is None:
            pytest.fail("node is installed but npm is not: cannot install tools/mcap-verify's packages")
        with open(TOOL / "package-lock.json") as lock:   # one installer at a time
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not _installed():
                p = subprocess.run([npm, "ci", "--no-audit", "--no-fund", "--ignore-scripts"], cwd=TOOL,
                                   capture_output=True, text=True, timeout=300)
                assert p.returncode == 0, f"npm ci failed:\n{p.stdout}\n{p.stderr}"

    def verify(path, *dump):
        args = [NODE, str(VERIFY), str(path)]
        for topic in dump:
            args += ["--dump", topic]
        p = subprocess.run(args, capture_output=True, text=True, timeout=120)
        lines = p.stdout.splitlines()
        assert len(lines) == 1, f"verify.mjs printed {len(lines)} lines (exit {p.returncode}):\n{p.stdout}\n{p.stderr}"
        return p.returncode, json.loads(lines[0])

    return verify


def _record(out: Path, *args: str, refused: bool = False) -> Path:
    p = subprocess.run([sys.executable, "-m", "throwctl", *args, "--json", "--out", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert (p.returncode != 0) == refused, p.stderr
    (session,) = out.glob("*.mcap")
    return session


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    """Two real sessions through the CLI: a throw that lands (joints, gripper, flight, camera, result) and a
    refused target (the /log channel)."""
    thrown = _record(tmp_path_factory.mktemp("throw"), "throw", "--target", "1.7", "0", "0", "--seed", "3")
    refused = _record(tmp_path_factory.mktemp("refused"), "throw", "--target", "10", "0", "0", refused=True)
    return {"throw": thrown, "refused": refused}


@pytest.mark.timeout(180)
@pytest.mark.parametrize("which", ["throw", "refused"])
def test_mcap_core_reads_every_channel_as_our_reader_does(verifier, sessions, which):
    path = sessions[which]
    code, out = verifier(path)
    assert code == 0 and out["ok"], out
    assert out["library"].startswith("@mcap/core 2."), out["library"]

    ours = open_session(path)
    theirs = out["channels"]
    assert set(theirs) == set(ours.summary), (sorted(theirs), sorted(ours.summary))
    assert {t: c["messages"] for t, c in theirs.items()} == ours.summary
    assert {t: c["schema"] for t, c in theirs.items()} == ours.schema_names
    assert all(c["encoding"] in ("json", "protobuf") for c in theirs.values()), theirs
    assert sorted(out["metadata"]) == sorted(ours.metadata)
    assert sorted(out["attachments"]) == sorted(ours.attachments)
    if which == "throw":
        for topic in ("/arm/joint_state/measured", "/arm/joint_state/commanded", "/gripper/release",
                      "/projectile/pose", "/camera/landing/image", "/throw/plan", "/throw/result"):
            assert theirs[topic]["messages"] > 0, topic
        assert theirs["/throw/result"]["messages"] == 1
    else:
        assert theirs["/log"]["messages"] >= 1


@pytest.mark.timeout(120)
def test_mcap_core_json_matches_what_we_wrote(verifier, sessions):
    """Decoded values, not only counts: the result message node parsed is the one throwctl reads back."""
    code, out = verifier(sessions["throw"], "/throw/result", "/gripper/release")
    assert code == 0, out
    ours = open_session(sessions["throw"])
    for topic in ("/throw/result", "/gripper/release"):
        assert out["channels"][topic]["encoding"] == "json", topic
        assert out["dump"][topic] == ours.messages(topic), topic


@pytest.mark.timeout(120)
def test_mcap_core_protobuf_values_match_our_reader(verifier, sessions):
    """Where a session's channel is protobuf (Foxglove's Log, CompressedImage, FrameTransforms), the fields node
    decodes from the file's own FileDescriptorSet carry what throwctl's reader gives back."""
    checked = []
    for which, topic in (("refused", "/log"), ("throw", "/camera/landing/image"), ("throw", "/tf")):
        code, out = verifier(sessions[which], topic)
        assert code == 0, out
        if out["channels"][topic]["encoding"] == "protobuf":
            checked.append(topic)
        theirs, ours = out["dump"][topic], open_session(sessions[which]).messages(topic)
        assert len(theirs) == len(ours) > 0
        for a, b in zip(theirs, ours):
            if topic == "/log":
                assert a["message"] == b["text"] and a["level"].lower() == b["level"]
            elif topic == "/camera/landing/image":
                assert base64.b64decode(a["data"]) == b["data"]
                assert (a["format"], a["frame_id"]) == (b["format"], b["frame_id"])
            else:
                assert [(x["parent_frame_id"], x["child_frame_id"]) for x in a["transforms"]] == \
                    [(x["parent"], x["child"]) for x in b["transforms"]]
                for x, y in zip(a["transforms"], b["transforms"]):
                    assert [x["translation"][k] for k in "xyz"] == pytest.approx(y["translation"], abs=1e-12)
    assert checked == ["/log", "/camera/landing/image", "/tf"]      # the recorder writes all three as protobuf


# --- the protobuf path, on a small file written here with Foxglove's protobuf messages ---

def _write_protobuf_session(path: Path, *, corrupt_log: bool = False) -> None:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.Log_pb2 import Log

    log = Log(level=Log.Level.WARNING, message="refused: out of reach", name="throwctl", file="session.py", line=42)
    log.timestamp.seconds, log.timestamp.nanos = 1_700_000_000, 123_456_789
    image = CompressedImage(frame_id="kinect", format="jpeg", data=b"\xff\xd8\xff\xe0 not a real jpeg \xff\xd9")
    image.timestamp.seconds = 12
    tf = FrameTransforms()
    t = tf.transforms.add(parent_frame_id="world", child_frame_id="tool0")
    t.translation.x, t.translation.y, t.translation.z = 0.5, -0.25, 1.125
    t.rotation.w = 1.0

    with open(path, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start(profile="", library="throwctl-test")
        for topic, message in (("/log", log), ("/camera/landing/image", image), ("/tf", tf)):
            name, encoding, descriptors = codecs.schema(topic)     # what the recorder registers
            schema = writer.register_schema(name=name, encoding=encoding, data=descriptors)
            channel = writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=schema)
            data = message.SerializeToString()
            if corrupt_log and topic == "/log":
                data = data[:-8]     # ends inside `file`: its length prefix runs past the message (line is 5 bytes)
            writer.add_message(channel, log_time=1_000_000_000, publish_time=1_000_000_000, data=data)
        json_schema = writer.register_schema(name="throwctl.Note", encoding="jsonschema", data=b'{"type":"object"}')
        note = writer.register_channel(topic="/note", message_encoding="json", schema_id=json_schema)
        writer.add_message(note, log_time=2_000_000_000, publish_time=2_000_000_000, data=b'{"t": 2.0}')
        writer.add_metadata("session", {"verb": "test"})
        writer.add_attachment(create_time=0, log_time=0, name="rig.toml", media_type="application/toml",
                              data=b"[arm]\n")
        writer.finish()


@pytest.mark.timeout(60)
def test_mcap_core_decodes_foxglove_protobuf_channels(verifier, tmp_path):
    path = tmp_path / "protobuf.mcap"
    _write_protobuf_session(path)
    code, out = verifier(path, "/log", "/camera/landing/image", "/tf")
    assert code == 0 and out["ok"], out
    assert out["channels"] == {
        "/log": {"schema": "foxglove.Log", "encoding": "protobuf", "messages": 1},
        "/camera/landing/image": {"schema": "foxglove.CompressedImage", "encoding": "protobuf", "messages": 1},
        "/tf": {"schema": "foxglove.FrameTransforms", "encoding": "protobuf", "messages": 1},
        "/note": {"schema": "throwctl.Note", "encoding": "json", "messages": 1},
    }
    assert out["metadata"] == ["session"] and out["attachments"] == ["rig.toml"]
    (log,) = out["dump"]["/log"]
    assert log == {"timestamp": {"seconds": "1700000000", "nanos": 123456789}, "level": "WARNING",
                   "message": "refused: out of reach", "name": "throwctl", "file": "session.py", "line": 42}
    (image,) = out["dump"]["/camera/landing/image"]
    assert image["frame_id"] == "kinect" and image["format"] == "jpeg"
    assert base64.b64decode(image["data"]) == b"\xff\xd8\xff\xe0 not a real jpeg \xff\xd9"
    (tf,) = out["dump"]["/tf"]
    (transform,) = tf["transforms"]
    assert transform["parent_frame_id"] == "world" and transform["child_frame_id"] == "tool0"
    assert transform["translation"] == {"x": 0.5, "y": -0.25, "z": 1.125}
    assert transform["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


@pytest.mark.timeout(60)
def test_a_message_that_does_not_decode_fails_the_check(verifier, tmp_path):
    path = tmp_path / "corrupt.mcap"
    _write_protobuf_session(path, corrupt_log=True)
    code, out = verifier(path)
    assert code == 1 and out["ok"] is False
    assert "/log" in out["error"] and "protobuf" in out["error"], out["error"]


@pytest.mark.timeout(60)
def test_a_truncated_session_fails_the_check(verifier, sessions, tmp_path):
    data = sessions["throw"].read_bytes()
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[: len(data) // 2])
    code, out = verifier(path)
    assert code == 1 and out["ok"] is False and out["error"], out

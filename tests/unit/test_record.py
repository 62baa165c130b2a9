"""Recorder / session reader: real MCAP files in tmp_path, read back with the mcap package and with ours."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from tf_chain import chained, matrix
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from throwctl.record import (
    TOPICS,
    Recorder,
    RecordingError,
    SessionLogError,
    lookup,
    open_session,
)

RIG_TOML = b'[arm]\ntype = "ur5e.sim"\nperiod_s = 0.002\n'
METADATA = {"versions": {"throwctl": "0.1.0", "mcap": "1.6"}, "calibration": {"tool_length_m": "0.15"}}

N_STATES = 2500  # 5 s at 500 Hz
PERIOD = 0.002


def joint(i: int) -> dict:
    return {"q": [0.001 * i + j for j in range(6)], "qd": [0.5] * 6}


def setpoint(i: int) -> dict:
    return {"q": [0.001 * i] * 6, "qd": [0.2] * 6, "qdd": [1.0] * 6}


def write_session(rec: Recorder) -> Counter:
    """A 5 s session with two throws; returns messages written per topic."""
    n = Counter()

    def w(topic, t, msg):
        rec.write(topic, t, msg)
        n[topic] += 1

    w("/log", 0.0, {"level": "info", "text": "session start"})
    for i in range(N_STATES):
        t = i * PERIOD
        w("/arm/joint_state/measured", t, joint(i))
        w("/arm/joint_state/commanded", t, setpoint(i))
        if i % 1250 == 0:
            throw = i // 1250
            w("/throw/plan", t, {"throw": throw, "plan": {"target": [2.0, 0.0, 0.0], "release_t": t + 1.0}})
            w("/gripper/command", t + 0.5, {"throw": throw, "command": "close"})
        if i % 1250 == 500:
            throw = i // 1250
            w("/gripper/command", t, {"throw": throw, "command": "open"})
            w("/gripper/release", t + 0.004, {"throw": throw, "source": "sim_truth"})
            for k in range(50):
                w("/projectile/pose", t + k * 0.01, {
                    "throw": throw, "position": [k * 0.04, 0.0, 1.0], "orientation_wxyz": [1.0, 0.0, 0.0, 0.0]})
        if i % 1250 == 1249:
            throw = i // 1250
            w("/throw/result", t, {"throw": throw, "result": {"landed": [1.98, 0.01, 0.0], "error_m": 0.022}})
            w("/loop/stats", t, {"throw": throw, "cycles": 1250, "missed_deadlines": 0, "max_late_s": 1e-4,
                                 "jitter_p99_s": 5e-5})
            rec.flush()  # throw boundary
    return n


@pytest.fixture
def session(tmp_path):
    path = tmp_path / "session.mcap"
    rec = Recorder(path, METADATA, {"rig.toml": RIG_TOML})
    written = write_session(rec)
    stats = rec.close()
    return path, written, stats


# ---------------------------------------------------------------- catalogue


FOXGLOVE = {"/log": "foxglove.Log", "/camera/landing/image": "foxglove.CompressedImage",
            "/tactile/image": "foxglove.CompressedImage",
            "/tf": "foxglove.FrameTransforms"}


def test_catalogue_is_namespaced_json_schema():
    assert len(TOPICS) == 17
    for topic, (name, schema) in TOPICS.items():
        assert topic.startswith("/")
        # our own schemas are namespaced; standard data uses Foxglove's well-known names so Foxglove shows it
        assert name.startswith("throwctl.") or FOXGLOVE[topic] == name
        assert schema["type"] == "object" and "t" in schema["required"]
        assert "$ref" not in json.dumps(schema)
    assert lookup("/loop/stats")[1]["additionalProperties"] is True
    assert lookup("/arm/joint_state/measured")[0] == "throwctl.JointState"
    with pytest.raises(KeyError, match="/arm/joint_state/measured"):
        lookup("/arm/joint_states")


# ---------------------------------------------------------------- round trip


def test_counts_summary_and_schemas_with_mcap_reader(session):
    path, written, stats = session
    assert stats.messages == dict(written)
    assert stats.total == sum(written.values()) and stats.dropped_total == 0 and stats.dropped == {}
    assert stats.messages["/arm/joint_state/measured"] == N_STATES
    assert stats.bytes == path.stat().st_size

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        by_id = {cid: ch.topic for cid, ch in summary.channels.items()}
        assert {by_id[c]: n for c, n in summary.statistics.channel_message_counts.items()} == dict(written)
        assert summary.statistics.message_count == sum(written.values())
        assert summary.statistics.chunk_count >= 2  # flushed at throw boundaries
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)

        counts = Counter()
        last_time = -1
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            counts[channel.topic] += 1
            assert schema.name == TOPICS[channel.topic][0]
            if channel.topic in FOXGLOVE:
                assert (channel.message_encoding, schema.encoding) == ("protobuf", "protobuf")
                continue
            assert channel.message_encoding == "json"
            assert schema.encoding == "jsonschema"
            assert json.loads(schema.data) == TOPICS[channel.topic][1]
            body = json.loads(message.data)
            assert message.log_time == message.publish_time == round(body["t"] * 1e9)
            assert message.log_time >= last_time
            last_time = message.log_time
        assert counts == written

        assert {m.name: m.metadata for m in reader.iter_metadata()} == {
            "throwctl.recording": {
                "format_version": "2",
                "time_base": "device clock; log_time = publish_time = round(t * 1e9) ns",
                "message_encoding": "json; protobuf (foxglove.*) for /log, /tf and camera images",
            },
            **METADATA,
        }
        (att,) = list(reader.iter_attachments())
        assert (att.name, att.media_type, att.data) == ("rig.toml", "application/toml", RIG_TOML)


def test_session_reader(session):
    path, written, _ = session
    log = open_session(path)
    assert log.summary == dict(written)
    assert log.topics() == sorted(written)
    assert log.schema_names["/gripper/release"] == "throwctl.Release"
    assert log.metadata["versions"] == METADATA["versions"]
    assert log.attachments == {"rig.toml": RIG_TOML}

    states = log.messages("/arm/joint_state/measured")
    assert len(states) == N_STATES
    assert states[7] == {"t": 7 * PERIOD, **joint(7)}
    assert [s["t"] for s in states] == [i * PERIOD for i in range(N_STATES)]
    commands = log.messages("/gripper/command")
    assert [c["command"] for c in commands] == ["close", "open", "close", "open"]  # log-time order
    assert log.messages("/loop/stats")[0]["jitter_p99_s"] == 5e-5
    with pytest.raises(KeyError):
        log.messages("/no/such/topic")


def test_catalogued_topic_never_written_reads_empty(tmp_path):
    path = tmp_path / "s.mcap"
    with Recorder(path, {}) as rec:
        rec.write("/log", 1.0, {"level": "info", "text": "hi"})
    log = open_session(path)
    assert log.messages("/projectile/pose") == []
    assert log.messages("/log") == [{"t": 1.0, "level": "info", "text": "hi"}]


def test_a_message_that_is_not_a_throwctl_message_is_named(tmp_path):
    """A /throw/result without its throw (a file written by something else, or edited): view and replay died
    on KeyError 'throw' / 't'. The reader names the topic and the message instead."""
    path = tmp_path / "odd.mcap"
    with Recorder(path, {}) as rec:
        rec.write("/throw/result", 1.0, {"throw": 0, "result": {}})
        rec.write("/throw/result", 2.0, {})
    with pytest.raises(SessionLogError, match=r"odd\.mcap: /throw/result message 1 is not a throwctl message "
                                              r"\(every one has 't' and 'throw' and 'result'\): \{'t': 2\.0\}"):
        open_session(path).messages("/throw/result")
    p = subprocess.run([sys.executable, "-m", "throwctl", "view", str(path), "--save", str(tmp_path / "o.rrd")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "is not a throwctl message" in p.stderr, p.stderr


def test_t_argument_is_authoritative_and_numpy_tolerated(tmp_path):
    path = tmp_path / "s.mcap"
    with Recorder(path, {}) as rec:
        rec.write("/arm/joint_state/measured", 0.5, {"t": 99.0, "q": np.zeros(6), "qd": [np.float32(0.25)] * 6})
        rec.write("/loop/stats", np.float64(0.75), {
            "throw": np.int64(3), "cycles": 10, "missed_deadlines": 0, "max_late_s": 0.0, "ok": np.bool_(True)})
    stats = rec.close()
    assert stats.total == 2 and stats.rejected == {}
    log = open_session(path)
    assert log.messages("/arm/joint_state/measured") == [{"t": 0.5, "q": [0.0] * 6, "qd": [0.25] * 6}]
    assert log.messages("/loop/stats")[0]["throw"] == 3 and log.messages("/loop/stats")[0]["ok"] is True


def test_json_channels_hold_strict_json_non_finite_floats_as_null(tmp_path):
    """JSON has no NaN: the old encoder wrote NaN tokens, which strict readers (JavaScript's JSON.parse)
    refuse. Non-finite floats are stored as null; the payloads parse with NaN tokens forbidden."""
    path = tmp_path / "s.mcap"
    with Recorder(path, {}) as rec:
        rec.write("/throw/result", 1.0, {"throw": 0, "result": {"error_m": float("nan"), "v": [1.5, float("inf")],
                                                                  "counts": {3: 1}}})
    assert open_session(path).messages("/throw/result") == [
        {"t": 1.0, "throw": 0, "result": {"error_m": None, "v": [1.5, None], "counts": {"3": 1}}}]

    def refuse(token):
        raise ValueError(token)
    with open(path, "rb") as f:
        payloads = [m.data for _, ch, m in make_reader(f).iter_messages() if ch.message_encoding == "json"]
    assert len(payloads) == 1 and json.loads(payloads[0], parse_constant=refuse)["result"]["error_m"] is None


def test_unencodable_message_is_rejected_not_fatal(tmp_path):
    with Recorder(tmp_path / "s.mcap", {}) as rec:
        rec.write("/throw/result", 1.0, {"throw": 0, "result": {"bad": object()}})
        rec.write("/throw/result", 2.0, {"throw": 1, "result": {}})
    stats = rec.close()
    assert stats.rejected == {"/throw/result": 1}
    assert stats.messages == {"/throw/result": 1}
    assert open_session(tmp_path / "s.mcap").summary == {"/throw/result": 1}


# ---------------------------------------------------------------- caller-thread errors


def test_unknown_topic_bad_time_and_write_after_close(tmp_path):
    rec = Recorder(tmp_path / "s.mcap", {})
    with pytest.raises(KeyError, match="known topics"):
        rec.write("/arm/joint_state", 0.0, {})
    for bad in (-0.001, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            rec.write("/log", bad, {"level": "info", "text": ""})
    stats = rec.close()
    assert stats.total == 0 and stats.dropped_total == 0
    with pytest.raises(RecordingError, match="after close"):
        rec.write("/log", 0.0, {"level": "info", "text": ""})


def test_bad_metadata_and_existing_file(tmp_path):
    with pytest.raises(TypeError, match="metadata 'versions'"):
        Recorder(tmp_path / "a.mcap", {"versions": {"throwctl": 1}})  # type: ignore[dict-item]
    assert not (tmp_path / "a.mcap").exists()
    (tmp_path / "b.mcap").write_bytes(b"precious")
    with pytest.raises(FileExistsError):
        Recorder(tmp_path / "b.mcap", {})
    assert (tmp_path / "b.mcap").read_bytes() == b"precious"
    Recorder(tmp_path / "b.mcap", {}, overwrite=True).close()
    assert open_session(tmp_path / "b.mcap").summary == {}


# ---------------------------------------------------------------- never block


def test_full_queue_drops_and_counts_without_blocking(tmp_path):
    # test hook: the writer process stalls for 1.5 s at its first message, so the pipe and then the queue fill
    rec = Recorder(tmp_path / "s.mcap", {}, queue_size=8, _faults={"stall_at": 0, "stall_s": 1.5})
    attempted = 2000
    worst = 0.0
    start = time.perf_counter()
    for i in range(attempted):
        t0 = time.perf_counter()
        rec.write("/arm/joint_state/measured", i * PERIOD, joint(i))
        worst = max(worst, time.perf_counter() - t0)
    rec.flush()  # non-blocking even when full
    elapsed = time.perf_counter() - start
    assert elapsed < 1.0 and worst < 0.05, (elapsed, worst)
    live = rec.stats()
    assert live.dropped_total > attempted // 2
    rec.flush(wait=True)
    rec.write("/arm/joint_state/measured", attempted * PERIOD, joint(attempted))  # room again
    attempted += 1
    stats = rec.close()
    assert stats.dropped_total > 0
    assert stats.total + stats.dropped_total == attempted
    assert stats.dropped == {"/arm/joint_state/measured": stats.dropped_total}

    # The MCAP sequence counts attempts, so the gap shows where the drops happened.
    with open(tmp_path / "s.mcap", "rb") as f:
        seqs = [m.sequence for _, _, m in make_reader(f).iter_messages()]
    assert len(seqs) == stats.total and seqs[0] == 0 and seqs == sorted(seqs)
    assert seqs[-1] == attempted - 1 > len(seqs)


def test_accounting_holds_when_writing_faster_than_the_thread_drains(tmp_path):
    rec = Recorder(tmp_path / "s.mcap", {}, queue_size=64)
    attempted = 20_000
    for i in range(attempted):
        rec.write("/arm/joint_state/commanded", i * PERIOD, setpoint(i))
    stats = rec.close()
    assert stats.total + stats.dropped_total == attempted and stats.total > 0
    assert open_session(tmp_path / "s.mcap").summary.get("/arm/joint_state/commanded", 0) == stats.total


def test_the_control_rate_ring_never_duplicates_or_reorders_under_pressure(tmp_path):
    """Joint states go through the shared-memory ring: a small ring, a writer slower than the producer, and
    many laps — every message read back is one that was sent, once, in order, and the counts add up."""
    rec = Recorder(tmp_path / "s.mcap", {}, queue_size=256)
    rec.flush(wait=True)                              # the writer process is up
    attempted = 0
    for burst in range(150):                          # many laps of the ring, some bursts overflowing it
        for _ in range(150 if burst % 10 else 400):
            rec.write("/arm/joint_state/measured", attempted * PERIOD, joint(attempted))
            attempted += 1
        time.sleep(0.004)
    stats = rec.close()
    assert stats.total + stats.dropped_total == attempted and stats.total > 20 * 256   # many laps
    assert stats.dropped_total > 0                    # the 400-message bursts did not fit
    with open(tmp_path / "s.mcap", "rb") as f:
        got = [(m.sequence, json.loads(m.data)) for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    seqs = [s for s, _ in got]
    assert len(seqs) == stats.total == len(set(seqs)) and seqs == sorted(seqs)
    assert all(m == {"t": s * PERIOD, **joint(s)} for s, m in got)   # each slot carries its own message


def test_control_rate_messages_that_do_not_fit_their_slot_read_back_as_written(tmp_path):
    """The ring packs a message only when its keys and lengths are exactly its layout's; anything else (an extra
    key, more joints than a slot holds, a numpy throw) goes the generic way — and every message reads back as
    written. An arm of any size up to the slot's room fits (3 joints, 7 joints)."""
    path = tmp_path / "s.mcap"
    odd = [
        ("/arm/joint_state/measured", 0.002, {"q": [0.5] * 10, "qd": [0.0] * 10}),
        ("/arm/joint_state/measured", 0.003, {"q": [0.5] * 3, "qd": [0.0] * 4}),
        ("/arm/joint_state/measured", 0.004, {"t": 0.004, "q": [0.5] * 6, "qd": [0.0] * 6, "note": "extra"}),
        ("/arm/joint_state/commanded", 0.006, {"throw": np.int64(2), "q": [1.0] * 6, "qd": [0.0] * 6,
                                                "qdd": [0.0] * 6}),
        ("/arm/joint_state/commanded", 0.008, {"throw": 2, "q": [1.0] * 6, "qd": [0.0] * 6, "qdd": [0.0] * 5}),
        ("/projectile/pose", 0.010, {"throw": 1, "position": [1.0, 2.0], "orientation_wxyz": [1.0, 0, 0, 0]}),
        ("/projectile/pose", 0.012, {"throw": True, "position": [1.0, 2.0, 3.0],
                                     "orientation_wxyz": [1.0, 0, 0, 0]}),
    ]
    fits = [
        ("/arm/joint_state/measured", 0.014, {"t": 0.014, "q": [0.25] * 6, "qd": [0.5] * 6}),
        ("/arm/joint_state/commanded", 0.016, {"t": 0.016, "throw": 4, "q": [1.5] * 6, "qd": [0.5] * 6,
                                                "qdd": [-2.0] * 6}),
        ("/projectile/pose", 0.018, {"throw": 4, "position": [1.0, 2.0, 3.0], "orientation_wxyz": [0.5] * 4}),
        ("/arm/joint_state/measured", 0.020, {"t": 0.020, "q": [0.25] * 3, "qd": [0.5] * 3}),
        ("/arm/joint_state/commanded", 0.022, {"t": 0.022, "throw": 5, "q": [1.5] * 7, "qd": [0.5] * 7,
                                                "qdd": [-2.0] * 7}),
    ]
    with Recorder(path, {}) as rec:
        for topic, t, msg in odd + fits:
            rec.write(topic, t, msg)
        assert rec._ring.written == len(fits)              # only those went through the ring
    log = open_session(path)
    for topic, t, msg in odd + fits:
        expected = {**msg, "t": t}
        if isinstance(msg.get("throw"), np.integer):
            expected["throw"] = int(msg["throw"])
        assert expected in log.messages(topic), (topic, t)
    assert sum(log.summary.values()) == len(odd) + len(fits)


# ---------------------------------------------------------------- the cycle journal (a control loop's runs)


def setpoints(start: int, n: int) -> list:
    return [(setpoint(i)["q"], setpoint(i)["qd"], setpoint(i)["qdd"]) for i in range(start, start + n)]


def measured_t(i: int) -> float:
    return i * PERIOD + 0.0005


def run_cycles(cycles, start: int, n: int, *, stop: int | None = None, between=None) -> tuple[int, int]:
    """What Loop.run does with a journal run: cycles start … start+n−1 of throw start // 100, the measured state
    read into each row and the row stamped, up to `stop` cycles (a run that ended early); `between(i)` after
    each cycle. Returns the run's (recorded, dropped)."""
    from throwctl.record.journal import T_MEASURED
    run = cycles(setpoints(start, n), start // 100)
    run.start(start * PERIOD, PERIOD)
    for k, (row, q, qd) in enumerate(run.cells[:stop]):
        i = start + k
        q[:], qd[:] = joint(i)["q"], joint(i)["qd"]
        row[T_MEASURED] = measured_t(i)
        if between is not None:
            between(i)
    return run.close()


def as_two_writes(rec: Recorder, start: int, n: int, *, stop: int | None = None, between=None) -> None:
    """What run_cycles stands for: each cycle's two write() calls (the commanded time as the loop computes it)."""
    for k in range(n if stop is None else stop):
        i, t = start + k, start * PERIOD + k * PERIOD
        rec.write("/arm/joint_state/measured", measured_t(i), {"t": measured_t(i), **joint(i)})
        rec.write("/arm/joint_state/commanded", t, {"t": t, "throw": start // 100, **setpoint(i)})
        if between is not None:
            between(i)


def mcap_messages(path) -> dict[str, list[tuple[int, int, bytes]]]:
    """Per topic, in file order: (sequence, log time, data)."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for _, channel, m in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((m.sequence, m.log_time, m.data))
    return out


def test_cycle_journal_records_exactly_the_two_writes_a_cycle_stands_for(tmp_path):
    """A run through the cycle journal gives the same file content as two write() calls per cycle: the same
    messages, bytes, log times, per-topic sequences and counts — also mixed with write() on the same topics
    between runs, a run that ended early (its unstamped tail not recorded, the next run's sequences right after
    it), the object's pose written during a run and the derived /tf."""
    from drivers.ur5e.model import ur5e
    arm = ur5e(base_position=[0.0, 0.0, 0.5], tool_length=0.15)
    paths = {"journal": tmp_path / "journal.mcap", "writes": tmp_path / "writes.mcap"}
    stats = {}
    for how, path in paths.items():
        with Recorder(path, METADATA, robot=arm) as rec:
            def pose(i):
                if i % 2:
                    rec.write("/projectile/pose", i * PERIOD, {"t": i * PERIOD, "throw": 5,
                                                               "position": [0.1 * i, 0.0, 1.0],
                                                               "orientation_wxyz": [1.0, 0.0, 0.0, 0.0]})
            rec.write("/log", 0.0, {"level": "info", "text": "start"})
            for start, stop, between in ((0, None, None), (100, 40, None), (200, None, None), (300, None, pose)):
                if how == "journal" and start != 200:            # one run as plain writes in the same file
                    assert run_cycles(rec.cycles, start, 100, stop=stop, between=between) == (stop or 100, 0)
                else:
                    as_two_writes(rec, start, 100, stop=stop, between=between)
            live = rec.stats()
        stats[how] = rec.close()
        for topic in ("/arm/joint_state/measured", "/arm/joint_state/commanded"):
            assert live.messages[topic] == 340            # the live counts already include the journal's
    assert stats["journal"].messages == stats["writes"].messages == {
        "/log": 1, "/arm/joint_state/measured": 340, "/arm/joint_state/commanded": 340, "/projectile/pose": 50,
        "/tf": 34}
    assert stats["journal"].dropped_total == 0
    got, want = mcap_messages(paths["journal"]), mcap_messages(paths["writes"])
    assert got == want
    assert [s for s, _, _ in got["/arm/joint_state/commanded"]] == list(range(340))
    log = open_session(paths["journal"])
    measured, commanded = log.messages("/arm/joint_state/measured"), log.messages("/arm/joint_state/commanded")
    assert measured[150] == {"t": measured_t(210), **joint(210)}        # after the first 100 and the 40 of 100
    assert commanded[339] == {"t": pytest.approx(399 * PERIOD), "throw": 3, **setpoint(399)}


def test_cycle_journal_drops_what_it_has_no_room_for_and_counts_it(tmp_path):
    """Rows beyond the journal's room are dropped: both messages counted per topic, both sequences skipped, so
    the file's gaps show where; what was recorded reads back whole, each message its own cycle's."""
    path = tmp_path / "s.mcap"
    rec = Recorder(path, {}, queue_size=16)                     # a 16-row journal
    assert run_cycles(rec.cycles, 0, 200) == (16, 184)
    live = rec.stats()
    assert live.dropped == {"/arm/joint_state/measured": 184, "/arm/joint_state/commanded": 184}
    rec.flush(wait=True)                                        # the writer has drained it: room again
    assert run_cycles(rec.cycles, 200, 5) == (5, 0)
    stats = rec.close()
    assert stats.messages == {"/arm/joint_state/measured": 21, "/arm/joint_state/commanded": 21}
    assert stats.dropped == {"/arm/joint_state/measured": 184, "/arm/joint_state/commanded": 184}
    msgs = mcap_messages(path)
    expected = list(range(16)) + list(range(200, 205))
    for topic in ("/arm/joint_state/measured", "/arm/joint_state/commanded"):
        assert [s for s, _, _ in msgs[topic]] == expected
    log = open_session(path)
    assert log.messages("/arm/joint_state/measured") == [{"t": measured_t(i), **joint(i)} for i in expected]
    assert [m["throw"] for m in log.messages("/arm/joint_state/commanded")] == [0] * 16 + [2] * 5


def test_live_stats_count_the_cycles_of_a_run_still_going(tmp_path):
    """stats() in the middle of a run (e.g. at its release) already counts the rows stamped so far, recorded
    and dropped, as the file will have them."""
    rec = Recorder(tmp_path / "s.mcap", {}, queue_size=16)
    seen = []
    run_cycles(rec.cycles, 0, 40, stop=30, between=lambda i: seen.append(rec.stats()) if i in (9, 24) else None)
    assert [(s.messages.get("/arm/joint_state/measured"), s.dropped.get("/arm/joint_state/commanded"))
            for s in seen] == [(10, None), (16, 9)]
    stats = rec.close()
    assert stats.messages == {"/arm/joint_state/measured": 16, "/arm/joint_state/commanded": 16}
    assert stats.dropped == {"/arm/joint_state/measured": 14, "/arm/joint_state/commanded": 14}


def test_one_run_at_a_time_and_a_close_ends_the_run_still_going(tmp_path):
    """A second run while one is open would share its rows and sequences: refused. close() while a run is
    still going (from another thread) records it up to there; the run's own close later changes nothing."""
    from throwctl.record.journal import T_MEASURED
    path = tmp_path / "s.mcap"
    rec = Recorder(path, {})
    run = rec.cycles(setpoints(0, 50), 0)
    with pytest.raises(RecordingError, match=r"cycles\(\) while a run is still open"):
        rec.cycles(setpoints(50, 5), 0)
    run.start(0.0, PERIOD)
    for k, (row, q, qd) in enumerate(run.cells[:30]):
        q[:], qd[:] = joint(k)["q"], joint(k)["qd"]
        row[T_MEASURED] = measured_t(k)
    stats = rec.close()
    row, _, _ = run.cells[30]
    row[T_MEASURED] = measured_t(30)                           # the loop went on a cycle: not recorded
    assert run.close() == (30, 0)
    assert stats.messages == {"/arm/joint_state/measured": 30, "/arm/joint_state/commanded": 30}
    assert open_session(path).summary == stats.messages


def test_commanded_times_that_mcap_cannot_hold_are_refused_before_the_run(tmp_path):
    with Recorder(tmp_path / "s.mcap", {}) as rec:
        for t0 in (float("nan"), -1.0, 1e11):
            run = rec.cycles(setpoints(0, 10), 0)
            with pytest.raises(ValueError, match="cannot record commanded times from"):
                run.start(t0, PERIOD)
            assert run.close() == (0, 0)


def test_a_poll_that_holds_ring_and_journal_messages_keeps_each_topic_in_write_order():
    """The writer's merge of one poll: joint states written through the ring around a run come out in
    sequence order with the run's rows; other topics keep their place."""
    from throwctl.record.writer_process import in_sequence
    m, c, p = "/arm/joint_state/measured", "/arm/joint_state/commanded", "/projectile/pose"
    ring_items = [(p, 0.1, {}, 7), (m, 0.5, {}, 12), (c, 0.5, {}, 12), (p, 0.2, {}, 8)]
    run = [(m, 0.3, {}, 10), (c, 0.3, {}, 10), (m, 0.4, {}, 11), (c, 0.4, {}, 11)]
    out = in_sequence(ring_items, run)
    assert sorted(out) == sorted(ring_items + run)
    for topic in (m, c, p):
        assert [seq for name, _, _, seq in out if name == topic] == sorted(
            seq for name, _, _, seq in ring_items + run if name == topic)
    assert in_sequence(ring_items, []) is ring_items
    assert in_sequence([(p, 0.1, {}, 7)], run) == [(p, 0.1, {}, 7), *run]


def test_cycle_journal_wraps_round_its_rows_run_after_run(tmp_path):
    """Runs longer in total than the journal reuse its rows as the writer drains them: nothing lost, in order."""
    path = tmp_path / "s.mcap"
    rec = Recorder(path, {}, queue_size=64)
    for start in range(0, 1000, 50):
        assert run_cycles(rec.cycles, start, 50, stop=45) == (45, 0)   # each run's tail unstamped, reused
        rec.flush(wait=True)
    stats = rec.close()
    assert stats.messages == {"/arm/joint_state/measured": 900, "/arm/joint_state/commanded": 900}
    expected = [i for i in range(1000) if i % 50 < 45]
    assert open_session(path).messages("/arm/joint_state/measured") == [
        {"t": measured_t(i), **joint(i)} for i in expected]


def test_cycle_journal_after_the_writer_failed_drops_every_row_and_raises_after_close(tmp_path):
    rec = Recorder(tmp_path / "s.mcap", {}, _faults={"fail_at": 0})    # test hook: a full disk at message one
    rec.write("/log", 0.0, {"level": "info", "text": "a"})
    with pytest.raises(RecordingError, match="No space left on device"):
        rec.flush(wait=True)
    assert run_cycles(rec.cycles, 0, 30) == (0, 30)
    with pytest.raises(RecordingError, match="No space left on device") as failed:
        rec.close()
    assert failed.value.stats.dropped == {"/log": 1, "/arm/joint_state/measured": 30,
                                          "/arm/joint_state/commanded": 30}
    with pytest.raises(RecordingError, match="after close"):
        rec.cycles(setpoints(30, 1), 0)


def test_cycle_journal_refuses_setpoints_it_has_no_room_for_or_of_changing_size(tmp_path):
    with Recorder(tmp_path / "s.mcap", {}) as rec:
        with pytest.raises(ValueError, match=r"of 1 to 9 joints, the same for every cycle; got an array of shape "
                                             r"\(3, 10\) per cycle"):
            rec.cycles([([0.0] * 10, [0.0] * 10, [0.0] * 10)] * 3, 0)
        with pytest.raises(ValueError, match=r"got ragged ones per cycle"):
            rec.cycles([([0.0] * 6, [0.0] * 6, [0.0] * 6), ([0.0] * 3, [0.0] * 3, [0.0] * 3)], 0)
        assert run_cycles(rec.cycles, 0, 3) == (3, 0)              # the refused runs were not left open
    with open(tmp_path / "s.mcap", "rb") as f:
        seqs = [m.sequence for _, c, m in make_reader(f).iter_messages() if c.topic == "/arm/joint_state/measured"]
    assert seqs == [0, 1, 2]


def test_cycle_journal_of_any_other_record_callable_hands_it_the_run_at_close(tmp_path):
    """Without a Recorder (a test's list, a user's callable) a run's stamped cycles reach `record` as the two
    messages a cycle stands for, plain floats, when the run closes; an unstamped tail reaches it not at all."""
    from throwctl.record.writer import cycle_journal
    with Recorder(tmp_path / "s.mcap", {}) as rec:
        assert cycle_journal(rec.write) == rec.cycles
    calls = []
    assert run_cycles(cycle_journal(lambda topic, t, msg: calls.append((topic, t, msg))), 300, 10, stop=4) == (4, 0)
    want = []
    for i in range(300, 304):
        t = 300 * PERIOD + (i - 300) * PERIOD
        want += [("/arm/joint_state/measured", measured_t(i), {"t": measured_t(i), **joint(i)}),
                 ("/arm/joint_state/commanded", t, {"t": t, "throw": 3, **setpoint(i)})]
    assert calls == want
    assert all(type(x) is float for _, _, m in calls for x in m["q"])


def test_controller_killed_mid_run_keeps_every_stamped_cycle(tmp_path):
    """kill -9 of the controller in the middle of a run: the writer process drains the journal's stamped rows
    (not the unstamped rest of the run) and still writes summary and footer."""
    import textwrap
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(f"""
        import os, signal, sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_record import run_cycles
        from throwctl.record import Recorder
        rec = Recorder({str(path)!r}, {{}})
        def maybe_die(i):
            if i == 699:
                os.kill(os.getpid(), signal.SIGKILL)
        run_cycles(rec.cycles, 0, 300)
        run_cycles(rec.cycles, 300, 1000, between=maybe_die)
    """)
    proc = subprocess.run([sys.executable, "-c", script], timeout=60)
    assert proc.returncode == -9
    deadline = time.monotonic() + 10
    while True:
        try:
            log = open_session(path)
            break
        except SessionLogError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
    assert log.summary == {"/arm/joint_state/measured": 700, "/arm/joint_state/commanded": 700}
    assert log.messages("/arm/joint_state/measured")[-1] == {"t": measured_t(699), **joint(699)}

# ---------------------------------------------------------------- flush


def count_readable_messages(path) -> int:
    """Messages a second reader gets from a file still being written: records up to the first incomplete one."""
    n = 0
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f).records:
                n += isinstance(record, Message)
        except EndOfFile:
            pass
    return n


def test_flush_makes_data_readable_before_close(tmp_path):
    path = tmp_path / "s.mcap"
    rec = Recorder(path, {}, flush_interval_s=60.0)  # no periodic flush during the test
    for i in range(1000):
        rec.write("/arm/joint_state/measured", i * PERIOD, joint(i))
    rec.flush(wait=True)
    assert count_readable_messages(path) >= 1000
    with pytest.raises(SessionLogError, match=r"file has no summary \(writer killed\?\)"):
        open_session(path)
    for i in range(1000, 1500):
        rec.write("/arm/joint_state/measured", i * PERIOD, joint(i))
    rec.flush(wait=True)
    assert count_readable_messages(path) == 1500
    rec.close()
    assert open_session(path).summary == {"/arm/joint_state/measured": 1500}


def test_writer_thread_flushes_by_itself(tmp_path):
    path = tmp_path / "s.mcap"
    rec = Recorder(path, {}, flush_interval_s=0.1)
    for i in range(100):
        rec.write("/log", i * 0.01, {"level": "info", "text": f"line {i}"})
    deadline = time.monotonic() + 3.0
    while count_readable_messages(path) < 100 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert count_readable_messages(path) == 100
    rec.close()


def test_feeder_sleeps_through_a_loop_run_and_wakes_for_a_queued_message(tmp_path):
    """While a loop run writes only the control-rate streams (the cycle journal, the ring), nothing in this process wakes up to take
    the GIL from it: the feeder waits for write() to queue something (or, as a backstop, the flush interval).
    A message queued after a long quiet spell is still shipped and flushed within the flush interval."""
    import threading

    class CountingEvent(threading.Event):
        waits = 0

        def wait(self, timeout=None):
            CountingEvent.waits += 1
            return super().wait(timeout)

    path = tmp_path / "s.mcap"
    rec = Recorder(path, {}, flush_interval_s=0.2)
    rec.flush(wait=True)
    rec._wake = CountingEvent()
    time.sleep(0.3)                                   # the feeder is now waiting on the counting event
    CountingEvent.waits = 0

    def pose_and_wait(i):                             # the object's pose (the ring) each cycle, at ~500 Hz
        rec.write("/projectile/pose", i * PERIOD, {"t": i * PERIOD, "throw": 0, "position": [0.0, 0.0, 1.0],
                                                   "orientation_wxyz": [1.0, 0.0, 0.0, 0.0]})
        time.sleep(PERIOD)
    i = 250                                           # ~0.5 s of a loop run: the journal and the ring only
    assert run_cycles(rec.cycles, 0, i, between=pose_and_wait) == (i, 0)
    assert CountingEvent.waits <= 5, CountingEvent.waits   # ~ every 0.2 s, not every 10 ms (50)
    rec.write("/log", i * PERIOD, {"level": "info", "text": "after a quiet spell"})
    deadline = time.monotonic() + 2.0
    while count_readable_messages(path) < 3 * i + 1 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert count_readable_messages(path) == 3 * i + 1
    assert time.monotonic() - deadline < -1.0          # well within the flush interval (+ a batch), not 2 s
    rec.close()
    (line,) = open_session(path).messages("/log")    # foxglove.Log: t read back from its nanoseconds
    assert line == {"t": pytest.approx(i * PERIOD, abs=1e-9), "level": "info", "text": "after a quiet spell"}


# ---------------------------------------------------------------- failures and close


def test_writer_exception_surfaces_from_close(tmp_path):
    # test hook: the writer process fails like a full disk at its first message
    rec = Recorder(tmp_path / "s.mcap", {}, _faults={"fail_at": 0})
    rec.write("/log", 0.0, {"level": "info", "text": "a"})
    with pytest.raises(RecordingError, match="No space left on device"):
        rec.flush(wait=True)
    rec.write("/log", 0.1, {"level": "info", "text": "b"})  # does not raise on the control thread
    with pytest.raises(RecordingError, match="No space left on device") as first:
        rec.close()
    assert first.value.stats is not None and first.value.stats.dropped == {"/log": 2}
    with pytest.raises(RecordingError) as second:
        rec.close()
    assert second.value is first.value


def test_close_is_idempotent_and_context_manager_closes(tmp_path):
    with Recorder(tmp_path / "s.mcap", {}) as rec:
        rec.write("/log", 0.0, {"level": "info", "text": "x"})
    first = rec.close()
    assert rec.close() is first and first.total == 1
    rec.flush()
    rec.flush(wait=True)  # no-ops after close
    assert not rec._thread.is_alive()


def test_exception_in_with_block_is_not_masked(tmp_path):
    with pytest.raises(ZeroDivisionError):
        with Recorder(tmp_path / "s.mcap", {}) as rec:
            rec.write("/log", 0.0, {"level": "error", "text": "about to fail"})
            1 / 0
    assert open_session(tmp_path / "s.mcap").summary == {"/log": 1}


def test_close_does_not_hang_on_a_stuck_writer(tmp_path):
    # test hook: the writer process hangs for 30 s at its first message
    rec = Recorder(tmp_path / "s.mcap", {}, close_timeout_s=0.5, _faults={"stall_at": 0, "stall_s": 30})
    rec.write("/log", 0.0, {"level": "info", "text": "x"})
    t0 = time.monotonic()
    with pytest.raises(RecordingError, match="did not finish"):
        rec.close()
    assert time.monotonic() - t0 < 3.0
    assert rec._proc.poll() is not None, "the stuck writer was killed"


# ---------------------------------------------------------------- reader errors


def test_reader_refuses_missing_foreign_and_truncated_files(tmp_path, session):
    with pytest.raises(SessionLogError, match="no such file"):
        open_session(tmp_path / "missing.mcap")
    (tmp_path / "notes.mcap").write_text("not an mcap file at all\n")
    with pytest.raises(SessionLogError, match="not an MCAP file"):
        open_session(tmp_path / "notes.mcap")
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(SessionLogError, match="not an MCAP file"):
        open_session(tmp_path / "empty.mcap")
    path, _, _ = session
    data = path.read_bytes()
    (tmp_path / "killed.mcap").write_bytes(data[: len(data) // 2])
    with pytest.raises(SessionLogError, match=r"file has no summary \(writer killed\?\)") as err:
        open_session(tmp_path / "killed.mcap")
    assert "\n" not in str(err.value)


def test_session_survives_the_recording_process_being_killed(tmp_path):
    """kill -9 of the controller: the writer process sees its input end and still writes summary and footer."""
    import textwrap
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(f"""
        import os, signal
        from throwctl.record import Recorder
        rec = Recorder({str(path)!r}, {{}})
        for i in range(1000):
            rec.write("/arm/joint_state/measured", i * 0.002, {{"q": [0.0] * 6, "qd": [0.0] * 6}})
        rec.flush(wait=True)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", script], timeout=60)
    assert proc.returncode == -9
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            log = open_session(path)
            break
        except SessionLogError:
            time.sleep(0.1)
    assert log.summary == {"/arm/joint_state/measured": 1000}


# ---------------------------------------------------------------- Foxglove protobuf channels


def test_standard_data_is_foxglove_protobuf_and_reads_back_as_written(tmp_path):
    """/log, camera frames and the derived /tf are Foxglove's protobuf messages (what Foxglove and Rerun decode
    natively); the reader gives back the dicts that were written, frames joined with their throwctl fields."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.Log_pb2 import Log

    from drivers.ur5e.model import ur5e
    from throwctl.plan.kinematics import SerialArm
    path = tmp_path / "fox.mcap"
    base, tool = [0.1, -0.2, 0.5], 0.15
    jpeg = b"\xff\xd8 jpeg bytes \xff\xd9"
    with Recorder(path, METADATA, robot=ur5e(base_position=base, tool_length=tool)) as rec:
        rec.write("/log", 0.25, {"level": "warning", "text": "no release-delay record"})
        for i in range(500):                       # 1 s at 500 Hz → /tf at 50 Hz
            rec.write("/arm/joint_state/measured", i * PERIOD, joint(i))
        rec.write("/camera/landing/image", 0.5, {"frame_id": "landing_cam", "data": jpeg, "format": "jpeg",
                                                 "throw": 2, "role": "after", "index": 41})
    log = open_session(path)
    assert log.messages("/log") == [{"t": 0.25, "level": "warning", "text": "no release-delay record"}]
    (image,) = log.messages("/camera/landing/image")
    assert image == {"t": 0.5, "frame_id": "landing_cam", "data": jpeg, "format": "jpeg", "throw": 2,
                     "role": "after", "index": 41}
    tf = log.messages("/tf")
    assert len(tf) == 50 and tf[1]["t"] == pytest.approx(0.02)
    # chaining the relative transforms gives the arm's forward kinematics at that sample
    arm = SerialArm.ur5e(base_position=base, tool_length=tool)
    q = joint(10)["q"]
    assert [f["child"] for f in tf[1]["transforms"]][-1] == "tcp"
    np.testing.assert_allclose(chained(tf[1]["transforms"])[-1], arm.fk(q), atol=1e-9)
    # and the bytes are the real Foxglove messages
    with open(path, "rb") as f:
        decoded = {c.topic: (s.name, m.data) for s, c, m in make_reader(f).iter_messages()
                   if c.topic in ("/log", "/camera/landing/image", "/tf")}
    assert Log.FromString(decoded["/log"][1]).level == Log.Level.WARNING
    assert CompressedImage.FromString(decoded["/camera/landing/image"][1]).data == jpeg
    assert len(FrameTransforms.FromString(decoded["/tf"][1]).transforms) == 8


def test_tf_links_compose_back_to_the_forward_kinematics():
    """Each /tf transform is a link relative to the one before: chained from world they give every pose."""
    from drivers.ur5e.model import FRAMES, ur5e
    from throwctl.plan.kinematics import SerialArm
    from throwctl.record.codecs import tf_message

    model = ur5e(base_position=(0.1, -0.2, 0.8), tool_length=0.15)
    arm = SerialArm.ur5e(base_position=(0.1, -0.2, 0.8), tool_length=0.15)
    for q in np.random.default_rng(7).uniform(-3.0, 3.0, size=(20, 6)):
        poses = model.poses(q)
        np.testing.assert_allclose(poses, arm.poses(q), atol=1e-12)    # the driver's model is the planner's arm
        transforms = tf_message(poses, model.frames, model.parents)["transforms"]
        assert [(t["parent"], t["child"]) for t in transforms] == list(zip(("world",) + FRAMES, FRAMES))
        np.testing.assert_allclose(chained(transforms), poses, atol=1e-9)


def test_quaternions_of_every_kind_of_rotation_turn_back_into_it():
    """Shepperd's four branches (trace, or the largest diagonal term), half turns included, from a matrix or a
    3 × 4 pose: each quaternion is unit and rebuilds its rotation."""
    from throwctl.record.codecs import quaternion_xyzw

    rng = np.random.default_rng(3)
    rotations = [np.diag(d) for d in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1))]
    for _ in range(300):
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        rotations.append(q * np.sign(np.diag(r)) * np.linalg.det(q * np.sign(np.diag(r))))
    for rot in rotations:
        pose = np.hstack([rot, rng.normal(size=(3, 1))])
        for given in (rot, pose.tolist()):
            quat = quaternion_xyzw(given)
            assert abs(np.linalg.norm(quat) - 1.0) < 1e-12
            np.testing.assert_allclose(matrix({"rotation_xyzw": quat, "translation": [0, 0, 0]})[:3, :3], rot,
                                       atol=1e-12)


def test_sessions_started_in_the_same_second_get_their_own_files(tmp_path, monkeypatch):
    """Two `throwctl throw` runs in the same second, same --out: the second died with FileExistsError (both
    found the same free name; the first to create it won). The loser now takes the next free name."""
    from throwctl import session as S
    from throwctl.record.writer import RecordingError
    from throwctl.rig import Rig
    real, names = S.session_path, []

    def racing(out_dir, verb):
        p = real(out_dir, verb)
        if not names:
            p.write_bytes(b"another session")     # taken between the look and the open
        names.append(p)
        return p
    monkeypatch.setattr(S, "session_path", racing)
    with S.Session(Rig(), out_dir=tmp_path, verb="throw") as s:
        pass
    assert s.path == names[1] != names[0] and names[0].read_bytes() == b"another session"
    assert open_session(s.path).metadata["session"]["verb"] == "throw"
    a_file = tmp_path / "afile"
    a_file.write_text("x")
    with pytest.raises(RecordingError, match="cannot create the session folder .*afile: it is a file"):
        real(a_file, "throw")

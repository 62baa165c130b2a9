"""repair(): sessions whose writer was killed (no footer) made readable again; repair and open_session fuzzed.

Expected counts come from an independent walk of the record framing plus the mcap package's own chunk
parser, never from repair.py itself.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import re
import signal
import struct
import zlib
from collections import Counter, defaultdict
from io import BytesIO

import pytest
import zstandard
from hypothesis import Phase, event, given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Header, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import Writer

from throwctl.record import Recorder, RecordingError, SessionLogError, open_session
from throwctl.record.repair import REPAIRED_FROM, RepairReport, needs_repair, repair

MAGIC = b"\x89MCAP0\r\n"
RIG_TOML = b'[arm]\ntype = "ur5e.sim"\n'
METADATA = {"versions": {"throwctl": "0.1.0"}, "calibration": {"tool_length_m": "0.15"}}
PERIOD = 0.002
JSON_TOPICS = ("/arm/joint_state/measured", "/arm/joint_state/commanded", "/gripper/command")
CHUNK, DATA_END, CHUNK_INDEX, FOOTER = 0x06, 0x0F, 0x08, 0x02


# ---------------------------------------------------------------- helpers


def write_batch(rec: Recorder, expected: dict[str, list[dict]], batch: int, n: int) -> None:
    """n joint states (and setpoints every other cycle), a gripper command and a log line, at t = batch + …"""

    def put(topic: str, t: float, message: dict) -> None:
        rec.write(topic, t, message)
        expected[topic].append({**message, "t": t})

    for i in range(n):
        t = batch + i * PERIOD
        put("/arm/joint_state/measured", t, {"q": [t + j for j in range(6)], "qd": [0.5 * batch] * 6})
        if i % 2 == 0:
            put("/arm/joint_state/commanded", t, {"q": [t] * 6, "qd": [0.2] * 6, "qdd": [float(i)] * 6})
    put("/gripper/command", batch + 0.5, {"throw": batch, "command": "open" if batch % 2 else "close"})
    put("/log", batch + 0.6, {"level": "info", "text": f"batch {batch} done"})


def record(path, batches: int, n: int, *, kill: bool) -> dict[str, list[dict]]:
    """A session of ``batches`` flushed chunks; with ``kill``, one more batch is written but never flushed and
    the writer process is killed with SIGKILL (so the file has no summary and no footer). Returns the
    messages that reached the disk, per topic."""
    expected: dict[str, list[dict]] = defaultdict(list)
    rec = Recorder(path, METADATA, {"rig.toml": RIG_TOML}, flush_interval_s=60.0, close_timeout_s=2.0)
    for b in range(batches):
        write_batch(rec, expected, b, n)
        rec.flush(wait=True)
    if not kill:
        rec.close()
        return dict(expected)
    rec.flush(wait=True)                               # header, metadata and attachments are on disk
    write_batch(rec, defaultdict(list), batches, n)   # queued, maybe in the writer, never flushed
    os.kill(rec._proc.pid, signal.SIGKILL)
    rec._proc.wait()
    with contextlib.suppress(RecordingError):
        rec.close()
    return dict(expected)


def layout(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of every top-level record, walking the framing (opcode u8, length u64)."""
    out, pos = [], len(MAGIC)
    while pos + 9 <= len(data):
        opcode, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        out.append((opcode, pos, pos + 9 + length))
        pos += 9 + length
        if opcode == FOOTER:
            break
    return out


def chunk_messages(data: bytes, start: int, end: int) -> int:
    """Messages in one chunk record, by the mcap package's own parser."""
    chunk = Chunk.read(ReadDataStream(BytesIO(data[start + 9:end])))
    return sum(isinstance(r, Message) for r in breakup_chunk(chunk, validate_crc=True))


def chunk_data_offset(data: bytes, start: int) -> int:
    """Offset of the compressed data of the chunk record at ``start``."""
    body = start + 9
    compression_length = struct.unpack_from("<I", data, body + 28)[0]
    return body + 32 + compression_length + 8


def raw_messages_streamed(path) -> list[tuple]:
    """(topic, log_time, publish_time, sequence, data) in file order, from a file with or without a footer."""
    topics, out = {}, []
    with open(path, "rb") as f:
        with contextlib.suppress(EndOfFile):
            for r in StreamReader(f, validate_crcs=True).records:
                if isinstance(r, Channel):
                    topics[r.id] = r.topic
                elif isinstance(r, Message):
                    out.append((topics[r.channel_id], r.log_time, r.publish_time, r.sequence, r.data))
    return out


def raw_messages_indexed(path) -> list[tuple]:
    """The same through the summary and chunk indexes of a complete file, CRCs checked."""
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
                for _, c, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False)]


def counts(expected: dict[str, list]) -> dict[str, int]:
    return {topic: len(messages) for topic, messages in expected.items() if messages}


def sha(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def assert_one_line(error: SessionLogError, path) -> None:
    text = str(error)
    assert "\n" not in text and text.startswith(str(path)), text


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    path = tmp_path_factory.mktemp("killed") / "killed.mcap"
    expected = record(path, batches=3, n=400, kill=True)
    return path, expected


@pytest.fixture(scope="module")
def complete(tmp_path_factory):
    """A small complete session of 4 chunks (~10 KB): the base for truncation, corruption and fuzzing."""
    path = tmp_path_factory.mktemp("complete") / "complete.mcap"
    expected = record(path, batches=4, n=30, kill=False)
    data = path.read_bytes()
    recs = layout(data)
    chunks = [(s, e, chunk_messages(data, s, e)) for op, s, e in recs if op == CHUNK]
    assert len(chunks) == 4 and sum(n for *_, n in chunks) == sum(counts(expected).values())
    return Session((path, data, expected, recs, chunks))


class Session(tuple):
    """(path, bytes, expected messages per topic, record layout, chunks as (start, end, messages))."""

    def __repr__(self) -> str:
        return f"Session({self[0].name}, {len(self[1])} bytes)"


# ---------------------------------------------------------------- a killed writer


def test_killed_writer_is_repaired_with_every_flushed_message(killed):
    path, expected = killed
    before = sha(path)
    assert needs_repair(path) is True
    with pytest.raises(SessionLogError, match="no summary"):
        open_session(path)

    report = repair(path)

    assert isinstance(report, RepairReport)
    assert report.output == path.with_name("killed.repaired.mcap") and report.source == path
    assert report.per_topic == counts(expected)
    assert report.messages == sum(counts(expected).values()) == 3 * (400 + 200 + 2)
    assert report.chunks_kept == 3 and report.chunks_discarded == 0 and report.bytes_discarded == 0
    assert report.unrecoverable == 0 and not report.source_complete and not report.data_end
    assert report.reason.startswith(f"file ends at byte {path.stat().st_size} after the last complete record")
    assert report.summary() == (f"recovered {report.messages} messages (1200 /arm/joint_state/measured, "
                                "600 /arm/joint_state/commanded, 3 /gripper/command, 3 /log) from a file with "
                                "no footer; nothing dropped")
    assert sha(path) == before, "the source must not be modified"
    assert needs_repair(report.output) is False

    log = open_session(report.output)
    assert log.summary == counts(expected)
    for topic in JSON_TOPICS:
        assert log.messages(topic) == expected[topic], topic
    assert [{k: m[k] for k in ("t", "level", "text")} for m in log.messages("/log")] == expected["/log"]
    assert log.metadata["versions"] == METADATA["versions"]
    assert log.metadata["calibration"] == METADATA["calibration"]
    assert "throwctl.recording" in log.metadata
    assert log.attachments == {"rig.toml": RIG_TOML}
    # every message byte for byte, with its log time, publish time and sequence, in the original order
    assert raw_messages_indexed(report.output) == raw_messages_streamed(path)


def test_complete_file_is_copied(complete, tmp_path):
    path, data, expected, _, _ = complete
    assert needs_repair(path) is False
    report = repair(path, tmp_path / "copy.mcap")
    assert report.source_complete and report.data_end and report.bytes_discarded == 0
    assert report.chunks_kept == 4 and report.messages == sum(counts(expected).values())
    assert report.reason.startswith("data section complete: data end record at byte")
    assert report.summary().startswith(f"copied {report.messages} messages (") and "nothing dropped" in report.summary()
    assert open_session(report.output).summary == open_session(path).summary
    assert raw_messages_indexed(report.output) == raw_messages_indexed(path)
    assert open_session(report.output).metadata == open_session(path).metadata | {  # and what it is a copy of
        REPAIRED_FROM: {"source": path.name, "source_bytes": str(len(data))}}


def test_complete_empty_session_is_copied_but_a_killed_empty_one_is_refused(tmp_path):
    empty = tmp_path / "empty.mcap"
    Recorder(empty, METADATA).close()
    report = repair(empty)
    assert report.messages == 0 and report.data_end and open_session(report.output).summary == {}
    assert open_session(report.output).metadata["versions"] == METADATA["versions"]
    killed = tmp_path / "killed_empty.mcap"
    record(killed, batches=0, n=10, kill=True)
    with pytest.raises(SessionLogError, match="no recoverable message") as err:
        repair(killed)
    assert_one_line(err.value, killed)


def test_damaged_summary_needs_repair_and_loses_nothing(complete, tmp_path):
    path, data, expected, recs, _ = complete
    summary_start = next(e for op, s, e in recs if op == DATA_END)
    flipped = bytearray(data)
    flipped[summary_start + 20] ^= 0x55          # inside the repeated schemas: the summary CRC no longer matches
    bad = tmp_path / "bad_summary.mcap"
    bad.write_bytes(flipped)
    assert needs_repair(bad) is True
    report = repair(bad)
    assert report.data_end and report.bytes_discarded == 0
    assert report.messages == sum(counts(expected).values())
    assert "summary/footer is missing or damaged" in report.summary()
    assert raw_messages_indexed(report.output) == raw_messages_indexed(path)


# ---------------------------------------------------------------- truncation


def test_truncation_at_every_interesting_offset(complete, tmp_path):
    path, data, expected, recs, chunks = complete
    data_end = next(e for op, s, e in recs if op == DATA_END)
    cuts = set(range(0, 80))                                 # magic, header, first metadata
    for _, start, end in recs:
        cuts |= {start, start + 1, start + 8, start + 9, start + 10, (start + end) // 2, end - 1, end}
    cuts = sorted(c for c in cuts if c <= len(data))
    cut_file = tmp_path / "cut.mcap"
    recovered = []
    for cut in cuts:
        cut_file.write_bytes(data[:cut])
        want = sum(n for _, end, n in chunks if end <= cut)
        if cut > len(MAGIC):
            assert needs_repair(cut_file) is True, cut
        if want == 0:
            with pytest.raises(SessionLogError) as err:
                repair(cut_file)
            assert_one_line(err.value, cut_file)
            assert cut < len(MAGIC) or "only the MCAP magic" in str(err.value) or \
                "no recoverable message" in str(err.value), (cut, str(err.value))
            recovered.append(0)
            continue
        report = repair(cut_file)
        assert report.messages == want, (cut, report.reason)
        assert report.chunks_kept == sum(end <= cut for _, end, _ in chunks), cut
        assert sum(open_session(report.output).summary.values()) == want, cut
        inside = [s for op, s, e in recs if s < cut < e]
        if cut >= data_end:
            assert report.data_end and report.bytes_discarded == 0, cut
        elif inside:
            (start,) = inside
            opcode = data[start]
            name = {CHUNK: "chunk", 0x07: "message index", DATA_END: "data end"}[opcode]
            assert report.reason.startswith(f"truncated {name} at byte {start} of {cut}"), (cut, report.reason)
            assert report.bytes_discarded == cut - start and report.chunks_discarded == (opcode == CHUNK)
            assert "dropped the last" in report.summary()
        else:
            assert report.reason.startswith(f"file ends at byte {cut} after the last complete record"), cut
            assert report.bytes_discarded == 0 and report.chunks_discarded == 0
        recovered.append(report.messages)
    assert recovered == sorted(recovered), "recovered count must be monotone in the truncation length"
    assert recovered[-1] == sum(counts(expected).values())
    assert sorted(set(recovered)) == [0] + sorted({sum(n for _, e, n in chunks[:k]) for k in range(1, 5)})


# ---------------------------------------------------------------- corruption


@pytest.mark.parametrize("where, why", [
    ("middle of the data", "CRC mismatch|decompress"),
    ("zstd magic", "zstd decompression failed"),
    ("crc field", "CRC mismatch"),
])
def test_flipped_byte_in_a_chunk_drops_it_and_keeps_the_earlier_ones(complete, tmp_path, where, why):
    path, data, expected, recs, chunks = complete
    start, end, _ = chunks[1]
    at = {"middle of the data": (chunk_data_offset(data, start) + end) // 2,
          "zstd magic": chunk_data_offset(data, start),
          "crc field": start + 9 + 24}[where]
    flipped = bytearray(data)
    flipped[at] ^= 0x20
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(flipped)
    report = repair(bad)
    assert report.chunks_kept == 1 and report.chunks_discarded == 1
    assert report.messages == chunks[0][2]
    assert report.reason.startswith(f"corrupt chunk at byte {start} of {len(data)}: "), report.reason
    assert re.search(why, report.reason), report.reason
    assert report.bytes_discarded == len(data) - start and "(corrupt chunk)" in report.summary()
    assert raw_messages_indexed(report.output) == raw_messages_streamed(path)[:chunks[0][2]]


def test_messages_whose_channel_was_lost_are_counted_not_dropped(tmp_path):
    """An unchunked file (messages at top level) whose channel record for one topic is gone."""
    buffer = BytesIO()
    w = Writer(buffer, use_chunking=False)
    w.start(profile="", library="test")
    schema = w.register_schema(name="throwctl.Log", encoding="jsonschema", data=b"{}")
    kept = w.register_channel(topic="/kept", message_encoding="json", schema_id=schema)
    lost = w.register_channel(topic="/lost", message_encoding="json", schema_id=schema)
    for i in range(10):
        w.add_message(kept, log_time=i, publish_time=i, data=b'{"t": %d}' % i, sequence=i)
        if i % 2:
            w.add_message(lost, log_time=i, publish_time=i, data=b'{"t": %d}' % i, sequence=i)
    data = buffer.getvalue()                              # no finish(): no summary, no footer
    channels = [(s, e) for op, s, e in layout(data) if op == 0x04]
    start, end = channels[1]
    assert b"/lost" in data[start:end]
    damaged = tmp_path / "lost_channel.mcap"
    damaged.write_bytes(data[:start] + data[end:])
    report = repair(damaged)
    assert report.messages == 10 and report.per_topic == {"/kept": 10}
    assert report.unrecoverable == 5
    assert "5 messages unrecoverable (their channel record was lost)" in report.summary()
    assert open_session(report.output).summary == {"/kept": 10}


def test_message_before_its_channel_inside_a_chunk_is_unrecoverable(tmp_path):
    """A hand-built chunk: [message on channel 1, schema, channel 1, message on channel 1], no footer."""
    inner = RecordBuilder()
    Message(channel_id=1, log_time=1, data=b'{"t": 0.1}', publish_time=1, sequence=0).write(inner)
    Schema(id=1, name="throwctl.Log", encoding="jsonschema", data=b"{}").write(inner)
    Channel(id=1, topic="/late", message_encoding="json", schema_id=1, metadata={}).write(inner)
    Message(channel_id=1, log_time=2, data=b'{"t": 0.2}', publish_time=2, sequence=1).write(inner)
    raw = inner.end()
    out = RecordBuilder()
    Header(profile="", library="test").write(out)
    Chunk(compression="zstd", data=zstandard.compress(raw), message_start_time=1, message_end_time=2,
          uncompressed_crc=zlib.crc32(raw), uncompressed_size=len(raw)).write(out)
    damaged = tmp_path / "late_channel.mcap"
    damaged.write_bytes(MAGIC + out.end())
    report = repair(damaged)
    assert (report.messages, report.unrecoverable, report.chunks_kept) == (1, 1, 1)
    assert raw_messages_indexed(report.output) == [("/late", 2, 2, 1, b'{"t": 0.2}')]


# ---------------------------------------------------------------- not repairable


@pytest.mark.parametrize("content, message", [
    (b"", "empty file"),
    (b"this is not an mcap file at all\n", r"not an MCAP file \(bad magic\)"),
    (MAGIC[:5], "shorter than the MCAP magic"),
    (MAGIC, "only the MCAP magic"),
    (MAGIC + b"\x01\x05\x00\x00\x00\x00\x00\x00\x00abc", r"no recoverable message \(truncated header at byte 8"),
    (MAGIC + bytes(64), r"no recoverable message \(corrupt record \(opcode 0x00\) at byte 8 of 72: zero bytes"),
])
def test_unrepairable_files_raise_one_line_session_log_error(tmp_path, content, message):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    with pytest.raises(SessionLogError, match=message) as err:
        repair(bad)
    assert_one_line(err.value, bad)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap"], "no output or temporary file left"
    assert bad.read_bytes() == content
    if not content.startswith(MAGIC) or content == MAGIC:
        with pytest.raises(SessionLogError, match=message):
            needs_repair(bad)
    else:
        assert needs_repair(bad) is True


def test_missing_file_directory_and_output_over_the_source(complete, tmp_path):
    with pytest.raises(SessionLogError, match="No such file") as err:
        repair(tmp_path / "missing.mcap")
    assert_one_line(err.value, tmp_path / "missing.mcap")
    with pytest.raises(SessionLogError, match="cannot read"):
        repair(tmp_path)
    path, data, *_ = complete
    with pytest.raises(ValueError, match="must not replace the source"):
        repair(path, path)
    assert path.read_bytes() == data
    folder = tmp_path / "in-the-way.mcap"
    folder.mkdir()                                   # was an IsADirectoryError traceback from the rename
    with pytest.raises(SessionLogError, match="cannot write the repaired file: something that is not a file"):
        repair(path, folder)
    fifo = tmp_path / "pipe.mcap"
    os.mkfifo(fifo)                                  # reading it waited for a writer forever
    with pytest.raises(SessionLogError, match="not a regular file"):
        open_session(fifo)


def test_explicit_output_replaces_an_old_one_atomically(killed, tmp_path):
    path, expected = killed
    out = tmp_path / "elsewhere.mcap"
    out.write_bytes(b"stale")
    report = repair(path, out)
    assert report.output == out and open_session(out).summary == counts(expected)
    assert out.stat().st_mode == path.stat().st_mode
    assert sorted(p.name for p in tmp_path.iterdir()) == ["elsewhere.mcap"], "no temporary file left"


# ---------------------------------------------------------------- damaged files the fuzz found
# Inputs on which the mcap package raises something other than its own errors (zstd, overflowing lengths,
# dangling ids): open_session() and SessionLog.messages() must still give SessionLogError only. repair()
# handles every one of these inputs too (test_repair_handles_the_inputs_that_break_the_reader).

def _summary_start_into_last_chunk(data: bytes, recs) -> bytearray:
    d = bytearray(data)
    footer = next(s for op, s, e in recs if op == FOOTER)
    last_chunk = [s for op, s, e in recs if op == CHUNK][-1]
    struct.pack_into("<Q", d, footer + 9, last_chunk)     # footer.summary_start → the last chunk
    return d


def _reader_bug_inputs(data: bytes, recs) -> dict[str, bytearray]:
    """Damaged copies of the complete session, each a few bytes changed."""
    last_chunk = [s for op, s, e in recs if op == CHUNK][-1]
    chunk_data = chunk_data_offset(data, last_chunk)
    out = {}
    d = _summary_start_into_last_chunk(data, recs)
    d[chunk_data] ^= 0xFF                                  # the zstd frame magic
    out["summary into corrupt chunk"] = d
    d = _summary_start_into_last_chunk(data, recs)
    struct.pack_into("<Q", d, chunk_data - 8, 2**64 - 1)  # the chunk's records length
    out["summary into chunk with huge length"] = d
    d = bytearray(data)
    attachment = next(s for op, s, e in recs if op == 0x09)
    name_length = struct.unpack_from("<I", d, attachment + 9 + 16)[0]
    media_at = attachment + 9 + 16 + 4 + name_length
    media_length = struct.unpack_from("<I", d, media_at)[0]
    struct.pack_into("<Q", d, media_at + 4 + media_length, 2**64 - 1)   # the attachment's data length
    out["attachment with huge data length"] = d
    d = bytearray(data)
    d[chunk_data] ^= 0xFF
    out["corrupt chunk data"] = d
    d = bytearray(data)
    struct.pack_into("<Q", d, chunk_data - 8, 2**64 - 1)
    out["huge chunk data length"] = d
    d = bytearray(data)
    chunk_index = next(s for op, s, e in recs if op == CHUNK_INDEX)
    struct.pack_into("<H", d, chunk_index + 9 + 32 + 4, 999)   # first channel id of its message index offsets
    out["chunk index names an unknown channel"] = d
    d = bytearray(data)
    summary_channel = next(s for op, s, e in recs if op == 0x04)   # the first Channel record is the summary's
    struct.pack_into("<H", d, summary_channel + 9 + 2, 999)        # its schema id
    out["summary channel names an unknown schema"] = d
    return out


def _open_and_read_all(path) -> None:
    log = open_session(path)
    for topic in log.topics():
        log.messages(topic)


@pytest.mark.parametrize("case, escapes", [
    ("summary into corrupt chunk", zstandard.ZstdError),                 # from open_session()
    ("summary into chunk with huge length", OverflowError),              # from open_session()
    ("attachment with huge data length", OverflowError),                 # from open_session()
    ("corrupt chunk data", zstandard.ZstdError),                         # from messages()
    ("huge chunk data length", OverflowError),                           # from messages()
    ("chunk index names an unknown channel", KeyError),                  # from messages()
    ("summary channel names an unknown schema", KeyError),               # from messages()
])
def test_reader_raises_only_session_log_error(complete, tmp_path, case, escapes):
    path, data, _, recs, _ = complete
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_reader_bug_inputs(data, recs)[case])
    with pytest.raises(SessionLogError, match=escapes.__name__):   # what the mcap package raised, named
        _open_and_read_all(bad)


def test_repair_handles_the_inputs_that_break_the_reader(complete, tmp_path):
    """The last chunk damaged: the first three are kept. The summary damaged: everything is kept. The attachment
    damaged: it precedes every chunk and reading stops at the first corrupt record, so nothing is recoverable."""
    path, data, expected, recs, chunks = complete
    all_messages = sum(n for *_, n in chunks)
    first_three = sum(n for *_, n in chunks[:3])
    want = {"summary into corrupt chunk": first_three, "summary into chunk with huge length": first_three,
            "attachment with huge data length": 0, "corrupt chunk data": first_three,
            "huge chunk data length": first_three, "chunk index names an unknown channel": all_messages,
            "summary channel names an unknown schema": all_messages}
    inputs = _reader_bug_inputs(data, recs)
    assert set(inputs) == set(want)
    for case, content in inputs.items():
        bad = tmp_path / "bad.mcap"
        bad.write_bytes(content)
        if want[case] == 0:
            with pytest.raises(SessionLogError, match=r"no recoverable message \(corrupt attachment at byte") as err:
                repair(bad)
            assert_one_line(err.value, bad)
            continue
        report = repair(bad)
        assert report.messages == want[case], (case, report.reason)
        # needs_repair looks at footer and summary only (their CRC): damage to the data section alone is not seen
        assert needs_repair(bad) is case.startswith(("summary", "chunk index")), case
        _open_and_read_all(report.output)
        assert sum(open_session(report.output).summary.values()) == want[case], case


# ---------------------------------------------------------------- fuzz

_position = st.integers(0, 2**32)   # taken modulo the length
_mangles = st.lists(st.one_of(
    st.tuples(st.just("truncate"), _position),
    st.tuples(st.just("overwrite"), _position, st.binary(min_size=1, max_size=8)),
    st.tuples(st.just("insert"), _position, st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("delete"), _position, st.integers(1, 300)),
    st.tuples(st.just("duplicate"), _position, st.integers(1, 3000), _position),
), min_size=1, max_size=4)


def mangle(data: bytes, operations) -> bytes:
    d = bytearray(data)
    for op, at, *args in operations:
        at %= len(d) + 1
        if op == "truncate":
            del d[at:]
        elif op == "overwrite":
            d[at:at + len(args[0])] = args[0]
        elif op == "insert":
            d[at:at] = args[0]
        elif op == "delete":
            del d[at:at + args[0]]
        else:
            piece = d[at:at + args[0]]
            to = args[1] % (len(d) + 1)
            d[to:to] = piece
    return bytes(d)


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


@pytest.fixture(scope="module")
def outcomes():
    """What the fuzz tests saw, by test: each must have met both kinds of file (a fuzz that only ever raised
    SessionLogError, or never did, would pass without testing half of what it says)."""
    seen: dict[str, Counter] = defaultdict(Counter)
    yield seen
    for test, count in seen.items():
        assert len(count) == 2 and min(count.values()) >= 10, (test, dict(count))


@settings(max_examples=1000, deadline=None, derandomize=True, database=None)
@given(operations=_mangles)
def test_fuzz_repair_gives_a_valid_file_or_session_log_error(complete, fuzz_dir, outcomes, operations):
    content = mangle(complete[1], operations)
    src = fuzz_dir / "mangled.mcap"
    src.write_bytes(content)
    try:
        assert needs_repair(src) in (True, False)
        report = repair(src)
    except SessionLogError as error:
        assert_one_line(error, src)
        event("SessionLogError")
        outcomes["repair"]["refused"] += 1
        return
    event("repaired, all messages" if report.messages == sum(counts(complete[2]).values()) else "repaired, some lost")
    outcomes["repair"]["repaired"] += 1
    assert src.read_bytes() == content
    assert needs_repair(report.output) is False
    log = open_session(report.output)
    assert {t: n for t, n in log.summary.items() if n} == report.per_topic
    assert sum(report.per_topic.values()) == report.messages > 0
    assert len(raw_messages_indexed(report.output)) == report.messages   # the mcap reader, CRCs checked


@settings(max_examples=1000, deadline=None, derandomize=True, database=None, report_multiple_bugs=False,
          phases=[Phase.generate])   # no shrinking: the reproducers above are the minimal cases
@given(operations=_mangles)
def test_fuzz_open_session_raises_only_session_log_error(complete, fuzz_dir, outcomes, operations):
    src = fuzz_dir / "mangled_open.mcap"
    src.write_bytes(mangle(complete[1], operations))
    try:
        log = open_session(src)
    except SessionLogError as error:
        assert_one_line(error, src)
        event("open_session: SessionLogError")
        outcomes["open"]["refused"] += 1
        return
    event("opened")
    outcomes["open"]["opened"] += 1
    for topic in log.topics():
        try:
            assert isinstance(log.messages(topic), list)
        except SessionLogError as error:
            assert_one_line(error, src)


def test_the_default_repaired_name_never_replaces_a_file_that_is_not_a_repair_of_the_source(killed, tmp_path):
    path, expected = killed
    src = tmp_path / "killed.mcap"
    src.write_bytes(path.read_bytes())
    theirs = tmp_path / "killed.repaired.mcap"
    theirs.write_bytes(b"PRECIOUS")                      # was replaced without a word
    first = repair(src)
    assert first.output == tmp_path / "killed.repaired-1.mcap" and theirs.read_bytes() == b"PRECIOUS"
    assert repair(src).output == first.output          # a repair of the same source is redone in its place
    other = tmp_path / "other.mcap"
    other.write_bytes(path.read_bytes())
    (tmp_path / "other.repaired.mcap").write_bytes(first.output.read_bytes())   # a repair, of another file
    assert repair(other).output == tmp_path / "other.repaired-1.mcap"
    assert open_session(first.output).summary == counts(expected)


def test_open_session_repairs_on_request_and_says_what_it_recovered(killed, tmp_path):
    path, expected = killed
    src = tmp_path / "killed.mcap"
    src.write_bytes(path.read_bytes())
    with pytest.raises(SessionLogError, match="no summary"):
        open_session(src)
    log = open_session(src, repair=True)
    assert log.repaired is not None and log.repaired.messages == sum(counts(expected).values())
    assert log.path == tmp_path / "killed.repaired.mcap" and log.summary == counts(expected)
    assert open_session(src, repair=True).repaired.messages == log.repaired.messages   # again: same answer
    assert open_session(log.path, repair=True).repaired is None                        # complete: as is

"""Repair a session MCAP whose writer died before writing the summary and footer.

Why: the writer process writes the summary (statistics, chunk index, …) and the footer only when it closes
the file. A writer killed with SIGKILL (or a power cut) leaves a file that ends right after the last chunk
it flushed: ``make_reader``, ``open_session`` and ``rerun mcap info`` refuse it, and ``rerun mcap convert``
exits 0 with an *empty* .rrd unless ``--recover`` is given. Everything up to the last flush is still on
disk, in complete zstd chunks.

How: ``repair()`` walks the file record by record with its own strict parser of the MCAP framing (opcode
u8, length u64, body); every length is checked against the bytes actually left before anything is read,
so no byte sequence makes it allocate wildly or raise anything but ``SessionLogError``. It keeps the
Header, Schema/Channel records, Metadata and Attachment records (attachment CRC checked when non-zero),
Message records outside chunks and every complete Chunk: its record fits in the file, its data
decompresses to exactly ``uncompressed_size`` bytes, its CRC matches when non-zero, and every record in it
parses — a chunk is kept whole or not at all. Reading stops at the first truncated or corrupt record (MCAP
has no sync markers, so nothing after it can be trusted) or at the Data End record (a complete data section;
the summary is rebuilt, not copied). What was kept is rewritten with the ``mcap`` Writer — zstd chunks,
summary, footer — into a temporary file next to the output, renamed into place only when complete. The
original input chunk boundaries are kept; messages keep their log time, publish time and sequence.

A message whose Channel record (or that channel's Schema) never appeared is counted in
``RepairReport.unrecoverable``, not written. The source file is only ever opened for reading.

    report = repair("session.mcap")          # → session.repaired.mcap
    print(report.summary())
"""
from __future__ import annotations

import itertools
import os
import stat
import struct
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Callable

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from .errors import SessionLogError

__all__ = ["RepairReport", "needs_repair", "repair"]

_MAGIC = b"\x89MCAP0\r\n"
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_MESSAGE_INDEX, _CHUNK_INDEX, _ATTACHMENT, _ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
_STATISTICS, _METADATA, _METADATA_INDEX, _SUMMARY_OFFSET, _DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
_NAMES = {_HEADER: "header", _FOOTER: "footer", _SCHEMA: "schema", _CHANNEL: "channel", _MESSAGE: "message",
          _CHUNK: "chunk", _MESSAGE_INDEX: "message index", _CHUNK_INDEX: "chunk index",
          _ATTACHMENT: "attachment", _ATTACHMENT_INDEX: "attachment index", _STATISTICS: "statistics",
          _METADATA: "metadata", _METADATA_INDEX: "metadata index", _SUMMARY_OFFSET: "summary offset",
          _DATA_END: "data end"}
_SUMMARY_ONLY = {_CHUNK_INDEX, _ATTACHMENT_INDEX, _STATISTICS, _METADATA_INDEX, _SUMMARY_OFFSET}
_FOOTER_RECORD = 1 + 8 + 20
_MAX_UNCOMPRESSED = 4 * 2**30          # the mcap package's own record size limit
_DECOMPRESS_STEP = 1 << 20
_OUTPUT_CHUNK_SIZE = 1024 * 1024       # what the Recorder uses


@dataclass(frozen=True)
class RepairReport:
    """What ``repair()`` kept and dropped. ``per_topic`` lists topics with at least one recovered message."""

    source: Path
    output: Path
    messages: int                       # messages written to ``output``
    per_topic: dict[str, int]
    chunks_kept: int
    chunks_discarded: int               # chunk records found but not kept (the truncated/corrupt one)
    bytes_discarded: int                # data-section bytes not kept: from ``stopped_at`` to the end of the file
    unrecoverable: int                  # messages read whose channel (or its schema) record was lost
    stopped_at: int                     # byte offset where reading stopped
    source_bytes: int
    data_end: bool                      # the data section was complete (Data End record reached)
    source_complete: bool               # the source had a readable summary and footer already
    reason: str                         # where and why reading stopped
    problem: str = field(default="")    # short: "truncated chunk", "corrupt chunk", "" when nothing was lost

    def summary(self) -> str:
        """One line, e.g. "recovered 12345 messages (…) from a file with no footer; dropped the last 48 KB
        (truncated chunk)"."""
        topics = ", ".join(f"{n} {topic}" for topic, n in sorted(self.per_topic.items(), key=lambda kv: -kv[1]))
        verb = "copied" if self.source_complete and not self.bytes_discarded else "recovered"
        if self.source_complete:
            where = "a complete file"
        elif self.data_end:
            where = "a file whose summary/footer is missing or damaged"
        else:
            where = "a file with no footer"
        text = f"{verb} {self.messages} messages ({topics or 'none'}) from {where}; "
        text += (f"dropped the last {_size(self.bytes_discarded)} ({self.problem})" if self.bytes_discarded
                 else "nothing dropped")
        if self.unrecoverable:
            text += f"; {self.unrecoverable} messages unrecoverable (their channel record was lost)"
        return text


def needs_repair(path: str | os.PathLike[str]) -> bool:
    """True when the file's footer or summary is missing or unreadable (``open_session`` refuses such a file as
    having no summary); False for a complete file. Only the footer and summary are checked (their CRC, or their
    framing when the CRC is 0), not the data section. SessionLogError if the file cannot be read or is not MCAP."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            head = f.read(len(_MAGIC))
            _check_magic(p, head, size)
            if size < 2 * len(_MAGIC) + _FOOTER_RECORD:
                return True
            f.seek(size - len(_MAGIC) - _FOOTER_RECORD)
            tail = f.read(_FOOTER_RECORD + len(_MAGIC))
            if tail[-len(_MAGIC):] != _MAGIC:
                return True
            opcode, length, summary_start, summary_offset_start, crc = struct.unpack_from("<BQQQI", tail)
            if opcode != _FOOTER or length != 20 or summary_start == 0:
                return True
            footer_at = size - len(_MAGIC) - _FOOTER_RECORD
            if not len(_MAGIC) < summary_start <= footer_at or summary_offset_start > footer_at:
                return True
            f.seek(summary_start)
            summary = f.read(footer_at - summary_start)
            if crc and zlib.crc32(tail[:1 + 8 + 16], zlib.crc32(summary)) != crc:
                return True
            return not _summary_has_statistics(summary)
    except SessionLogError:
        raise
    except OSError as error:
        raise SessionLogError(f"{p}: cannot read: {error.strerror or error}") from None


REPAIRED_FROM = "throwctl.repaired_from"     # metadata record of a repaired file: its source's name and size


def _default_output(src: Path) -> Path:
    """`<stem>.repaired.mcap` next to the source, unless a file there is not a repair of this source (someone's
    own file of that name is never replaced): then `<stem>.repaired-1.mcap`, -2, …"""
    for k in itertools.count():
        dst = src.with_name(f"{src.stem}.repaired{f'-{k}' if k else ''}.mcap")
        if not dst.exists() or _repaired_from(dst) == src.name:
            return dst
    raise AssertionError("unreachable")


def _repaired_from(path: Path) -> str | None:
    """The source name a repaired file records, or None (not one, or unreadable)."""
    try:
        with open(path, "rb") as f:
            for m in make_reader(f).iter_metadata():
                if m.name == REPAIRED_FROM:
                    return m.metadata.get("source")
    except Exception:                     # noqa: BLE001 - anything unreadable is not a repair of ours
        return None
    return None


def repair(path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None) -> RepairReport:
    """Rewrite what can be read of ``path`` as a complete MCAP file at ``out`` (default: ``<stem>.repaired.mcap``
    next to it, replacing an earlier repair of the same source but no other file). The source is never modified.
    SessionLogError (one line naming the file) if the source cannot be read, is not MCAP, or is damaged and holds
    no recoverable message (a complete data section with no messages is copied); ValueError if ``out`` is the
    source itself."""
    src = Path(path)
    dst = Path(out) if out is not None else _default_output(src)
    if _same_file(src, dst):
        raise ValueError(f"{dst}: the repaired file must not replace the source")
    if dst.exists() and not dst.is_file():
        raise SessionLogError(f"{dst}: cannot write the repaired file: something that is not a file is there")
    source_complete = needs_repair(src) is False
    try:
        fd, tmp_name = tempfile.mkstemp(dir=dst.parent, prefix=f".{dst.name}.", suffix=".tmp")
    except OSError as error:
        raise SessionLogError(f"{dst}: cannot write the repaired file: {error.strerror or error}") from None
    tmp = Path(tmp_name)
    try:
        with open(fd, "wb") as sink:
            try:
                with open(src, "rb") as source:
                    scan = _Scan(src, source, _Output(sink))
                    scan.run()
            except OSError as error:   # reading the source or writing the output
                raise SessionLogError(f"{src}: repair failed: {error.strerror or error}") from None
            if scan.messages == 0 and not scan.data_end:    # a complete but empty session is still copied
                raise SessionLogError(f"{src}: no recoverable message ({scan.reason})")
            try:
                if scan.output.started:             # says what it was repaired from (_default_output reads it)
                    scan.output.writer.add_metadata(REPAIRED_FROM, {"source": src.name,
                                                                    "source_bytes": str(scan.size)})
                scan.output.finish()
                os.fsync(sink.fileno())
                os.chmod(tmp, stat.S_IMODE(os.stat(src).st_mode))   # mkstemp made it 0600
            except OSError as error:
                raise SessionLogError(f"{dst}: cannot write the repaired file: {error.strerror or error}") from None
        os.replace(tmp, dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return RepairReport(
        source=src, output=dst, messages=scan.messages, per_topic=dict(scan.per_topic),
        chunks_kept=scan.chunks_kept, chunks_discarded=scan.chunks_discarded,
        bytes_discarded=0 if scan.data_end else scan.size - scan.stopped_at,
        unrecoverable=scan.unrecoverable, stopped_at=scan.stopped_at, source_bytes=scan.size,
        data_end=scan.data_end, source_complete=source_complete, reason=scan.reason,
        problem="" if scan.data_end else scan.problem,
    )


# ---------------------------------------------------------------------------------------------- internals
class _Corrupt(Exception):
    """A record body that does not parse; the message says why (internal, never escapes repair())."""


class _Body:
    """Bounds-checked little-endian reads over one record body."""

    __slots__ = ("buf", "pos", "end")

    def __init__(self, buf: bytes | memoryview, pos: int = 0, end: int | None = None) -> None:
        self.buf, self.pos, self.end = buf, pos, len(buf) if end is None else end

    def left(self) -> int:
        return self.end - self.pos

    def take(self, n: int) -> memoryview:
        if n > self.end - self.pos:
            raise _Corrupt(f"a field of {n} bytes runs past the end of the record ({self.end - self.pos} left)")
        view = memoryview(self.buf)[self.pos:self.pos + n]
        self.pos += n
        return view

    def u16(self) -> int:
        return int.from_bytes(self.take(2), "little")

    def u32(self) -> int:
        return int.from_bytes(self.take(4), "little")

    def u64(self) -> int:
        return int.from_bytes(self.take(8), "little")

    def string(self) -> str:
        raw = self.take(self.u32())
        try:
            return str(raw, "utf-8")
        except UnicodeDecodeError:
            raise _Corrupt("a string is not valid UTF-8") from None

    def bytes32(self) -> bytes:
        return bytes(self.take(self.u32()))

    def bytes64(self) -> bytes:
        return bytes(self.take(self.u64()))

    def str_map(self) -> dict[str, str]:
        n = self.u32()
        if n > self.left():
            raise _Corrupt(f"a map of {n} bytes runs past the end of the record")
        inner = _Body(self.buf, self.pos, self.pos + n)
        out: dict[str, str] = {}
        while inner.left():
            key = inner.string()
            out[key] = inner.string()
        self.pos += n
        return out


@dataclass(frozen=True)
class _Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class _Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class _Message:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


def _parse_schema(b: _Body) -> _Schema:
    ident = b.u16()
    if ident == 0:
        raise _Corrupt("schema id 0 is reserved")
    return _Schema(ident, b.string(), b.string(), b.bytes32())


def _parse_channel(b: _Body) -> _Channel:
    ident, schema_id = b.u16(), b.u16()
    return _Channel(ident, schema_id, b.string(), b.string(), b.str_map())


def _parse_message(b: _Body) -> _Message:
    channel_id, sequence, log_time, publish_time = b.u16(), b.u32(), b.u64(), b.u64()
    return _Message(channel_id, sequence, log_time, publish_time, bytes(b.take(b.left())))


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    """Exactly ``size`` bytes or _Corrupt; output is produced in steps so a lying size never allocates."""
    if size > _MAX_UNCOMPRESSED:
        raise _Corrupt(f"uncompressed size {size} is beyond any chunk the writer makes")
    if compression == "":
        out = data
    elif compression == "zstd":
        import io

        import zstandard
        parts, total = [], 0
        try:
            for part in zstandard.ZstdDecompressor().read_to_iter(io.BytesIO(data), write_size=_DECOMPRESS_STEP):
                total += len(part)
                if total > size:
                    break
                parts.append(part)
        except Exception as error:  # noqa: BLE001 - any failure of the codec means a corrupt chunk
            raise _Corrupt(f"zstd decompression failed ({error})") from None
        out = b"".join(parts)
        if total > size:
            raise _Corrupt(f"data decompresses to more than the {size} bytes the chunk declares")
    elif compression == "lz4":
        try:
            import lz4.frame
        except ImportError:
            raise _Corrupt("lz4 chunk, but the lz4 package is not installed") from None
        try:
            decompressor = lz4.frame.LZ4FrameDecompressor()
            out = decompressor.decompress(data, max_length=size + 1)
        except Exception as error:  # noqa: BLE001
            raise _Corrupt(f"lz4 decompression failed ({error})") from None
    else:
        raise _Corrupt(f"unknown compression {compression[:20]!r}")
    if len(out) != size:
        raise _Corrupt(f"data decompresses to {len(out)} bytes, the chunk declares {size}")
    return out


class _Output:
    """The repaired file: the mcap Writer, with input schema/channel ids mapped to the writer's own."""

    def __init__(self, sink: BinaryIO) -> None:
        self.writer = Writer(sink, chunk_size=_OUTPUT_CHUNK_SIZE, compression=CompressionType.ZSTD)
        self.sink = sink
        self.started = False
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}

    def start(self, profile: str, library: str) -> None:
        self.writer.start(profile=profile, library=library)
        self.started = True

    def schema(self, s: _Schema) -> None:
        self.schema_ids[s.id] = self.writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)

    def channel(self, c: _Channel) -> None:
        schema_id = self.schema_ids[c.schema_id] if c.schema_id else 0
        self.channel_ids[c.id] = self.writer.register_channel(
            topic=c.topic, message_encoding=c.message_encoding, schema_id=schema_id, metadata=c.metadata)

    def message(self, m: _Message) -> None:
        self.writer.add_message(self.channel_ids[m.channel_id], log_time=m.log_time, data=m.data,
                                publish_time=m.publish_time, sequence=m.sequence)

    def finish(self) -> None:
        if self.started:
            self.writer.finish()
        self.sink.flush()


class _Scan:
    """One pass over the source: validate each record, hand what is good to the output, stop at the first bad."""

    def __init__(self, path: Path, source: BinaryIO, output: _Output) -> None:
        self.path, self.source, self.output = path, source, output
        self.size = os.fstat(source.fileno()).st_size    # a file still growing is read up to this size
        self.schemas: dict[int, _Schema] = {}
        self.channels: dict[int, _Channel] = {}
        self.messages = 0
        self.per_topic: dict[str, int] = {}
        self.unrecoverable = 0
        self.chunks_kept = 0
        self.chunks_discarded = 0
        self.stopped_at = 0
        self.data_end = False
        self.reason = ""
        self.problem = ""

    def _stop(self, at: int, problem: str, detail: str) -> None:
        self.stopped_at, self.problem = at, problem
        self.reason = f"{problem} at byte {at} of {self.size}" + (f": {detail}" if detail else "")

    def run(self) -> None:
        f = self.source
        _check_magic(self.path, f.read(len(_MAGIC)), self.size)
        pos = len(_MAGIC)
        first = True
        while True:
            head = f.read(9)
            if not head:
                self.stopped_at = pos
                self.reason = (f"file ends at byte {pos} after the last complete record, with no data end or "
                               f"footer (writer killed?)")
                self.problem = "no footer"
                return
            if len(head) < 9:
                self._stop(pos, f"truncated {_NAMES.get(head[0], 'record')}",
                           f"only {len(head)} of the 9 bytes of its opcode and length")
                self.chunks_discarded += head[0] == _CHUNK
                return
            opcode, length = head[0], int.from_bytes(head[1:], "little")
            name = _NAMES.get(opcode, f"opcode 0x{opcode:02x}")
            if opcode == 0x00 or (0x10 <= opcode < 0x80):
                what = "zero bytes (unwritten tail?)" if head == bytes(9) else "unknown record type"
                self._stop(pos, f"corrupt record (opcode 0x{opcode:02x})", what)
                return
            if length > self.size - pos - 9:
                self._stop(pos, f"truncated {name}", f"the record claims {length} bytes, the file has "
                                                     f"{self.size - pos - 9} after its header")
                self.chunks_discarded += opcode == _CHUNK
                return
            if first and opcode != _HEADER:
                self._stop(pos, "corrupt file", f"the first record is a {name}, not a header")
                return
            if opcode >= 0x80 or opcode == _MESSAGE_INDEX or opcode in _SUMMARY_ONLY:
                f.seek(length, os.SEEK_CUR)  # user records and indexes: rebuilt by the writer, not needed
                pos += 9 + length
                continue
            body = f.read(length)
            if len(body) != length:   # the file shrank under us
                self._stop(pos, f"truncated {name}", "the file ended while it was read")
                self.chunks_discarded += opcode == _CHUNK
                return
            try:
                done = self._record(opcode, _Body(body), first)
            except _Corrupt as error:
                self._stop(pos, f"corrupt {name}", str(error))
                self.chunks_discarded += opcode == _CHUNK
                return
            first = False
            if done:
                self.stopped_at = pos
                self.data_end = opcode == _DATA_END
                self.reason = (f"data section complete: {name} record at byte {pos} of {self.size}"
                               if self.data_end else
                               f"footer at byte {pos} of {self.size} with no data end before it")
                self.problem = "" if self.data_end else "footer without data end"
                return
            pos += 9 + length

    def _record(self, opcode: int, b: _Body, first: bool) -> bool:
        """Validate one top-level record and pass it on; True when it ends the data section."""
        out = self.output
        if opcode == _HEADER:
            if not first:
                raise _Corrupt("a second header")
            profile, library = b.string(), b.string()
            out.start(profile, library)
        elif opcode == _SCHEMA:
            schema = _parse_schema(b)
            if self._add_schema(schema, self.schemas):
                out.schema(schema)
        elif opcode == _CHANNEL:
            channel = _parse_channel(b)
            if self._add_channel(channel, self.channels, self.schemas):
                out.channel(channel)
        elif opcode == _MESSAGE:
            self._message(_parse_message(b))
        elif opcode == _CHUNK:
            self._chunk(b)
        elif opcode == _METADATA:
            name, record = b.string(), b.str_map()
            out.writer.add_metadata(name, record)
        elif opcode == _ATTACHMENT:
            start = b.pos
            log_time, create_time, name, media_type, data = b.u64(), b.u64(), b.string(), b.string(), b.bytes64()
            covered = b.buf[start:b.pos]
            crc = b.u32()
            if crc and zlib.crc32(covered) != crc:
                raise _Corrupt("attachment CRC mismatch")
            out.writer.add_attachment(create_time=create_time, log_time=log_time, name=name,
                                      media_type=media_type, data=data)
        elif opcode in (_DATA_END, _FOOTER):
            return True
        return False

    def _add_schema(self, s: _Schema, known: dict[int, _Schema]) -> bool:
        old = known.get(s.id)
        if old is None:
            known[s.id] = s
            return True
        if old != s:
            raise _Corrupt(f"schema {s.id} redefined differently")
        return False

    def _add_channel(self, c: _Channel, known: dict[int, _Channel], schemas: dict[int, _Schema]) -> bool:
        """True for a new, usable channel. A channel whose schema is unknown is not usable: its messages will
        count as unrecoverable."""
        old = known.get(c.id)
        if old is not None:
            if old != c:
                raise _Corrupt(f"channel {c.id} redefined differently")
            return False
        if c.schema_id != 0 and c.schema_id not in schemas:
            return False
        known[c.id] = c
        return True

    def _message(self, m: _Message) -> None:
        channel = self.channels.get(m.channel_id)
        if channel is None:
            self.unrecoverable += 1
            return
        self.output.message(m)
        self.messages += 1
        self.per_topic[channel.topic] = self.per_topic.get(channel.topic, 0) + 1

    def _chunk(self, b: _Body) -> None:
        """Decompress, check and parse the whole chunk before anything of it reaches the output."""
        b.u64(), b.u64()   # message start/end time: recomputed by the writer
        size, crc = b.u64(), b.u32()
        compression = b.string()
        data = b.bytes64()
        raw = _decompress(compression, data, size)
        if crc and zlib.crc32(raw) != crc:
            raise _Corrupt(f"CRC mismatch (stored 0x{crc:08x}, data gives 0x{zlib.crc32(raw):08x})")
        schemas, channels = dict(self.schemas), dict(self.channels)
        items: list[tuple[Callable | None, object]] = []
        lost = 0
        inner = _Body(raw)
        while inner.left():
            opcode, length = inner.take(1)[0], inner.u64()
            if length > inner.left():
                raise _Corrupt(f"a record inside the chunk claims {length} bytes, {inner.left()} are left")
            body = _Body(raw, inner.pos, inner.pos + length)
            inner.pos += length
            if opcode == _SCHEMA:
                schema = _parse_schema(body)
                if self._add_schema(schema, schemas):
                    items.append((self.output.schema, schema))
            elif opcode == _CHANNEL:
                channel = _parse_channel(body)
                if self._add_channel(channel, channels, schemas):
                    items.append((self.output.channel, channel))
            elif opcode == _MESSAGE:
                message = _parse_message(body)
                if message.channel_id in channels:
                    items.append((None, message))
                else:
                    lost += 1   # its channel record is not (yet) known: unrecoverable, as outside chunks
            else:
                raise _Corrupt(f"a record with opcode 0x{opcode:02x} inside the chunk")
        self.schemas, self.channels = schemas, channels
        self.unrecoverable += lost
        for emit, item in items:
            if emit is None:
                self._message(item)  # type: ignore[arg-type]
            else:
                emit(item)
        self.output.writer.flush()   # keep the source's chunk boundaries
        self.chunks_kept += 1


def _check_magic(p: Path, head: bytes, size: int) -> None:
    if size == 0:
        raise SessionLogError(f"{p}: empty file, not an MCAP file")
    if head != _MAGIC:
        if _MAGIC.startswith(head):
            raise SessionLogError(f"{p}: not an MCAP file (only {size} bytes, shorter than the MCAP magic)")
        raise SessionLogError(f"{p}: not an MCAP file (bad magic)")
    if size == len(_MAGIC):
        raise SessionLogError(f"{p}: only the MCAP magic, no records (writer killed before writing anything?)")


def _summary_has_statistics(summary: bytes) -> bool:
    """The summary section parses (schemas, channels and statistics field by field, the rest by framing) and
    holds a Statistics record: what open_session needs."""
    b = _Body(summary)
    found = False
    try:
        while b.left():
            opcode, length = b.take(1)[0], b.u64()
            if length > b.left():
                return False
            body = _Body(summary, b.pos, b.pos + length)
            b.pos += length
            if opcode == _SCHEMA:
                _parse_schema(body)
            elif opcode == _CHANNEL:
                _parse_channel(body)
            elif opcode == _STATISTICS:
                body.take(8 + 2 + 4 * 4 + 8 + 8)
                counts = body.take(body.u32())
                if len(counts) % 10:
                    return False
                found = True
            elif opcode in (_CHUNK, _MESSAGE, _HEADER, _FOOTER, _DATA_END) or opcode == 0:
                return False
    except _Corrupt:
        return False
    return found


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def _size(n: int) -> str:
    if n < 1024:
        return f"{n} B"
    if n < 1024 * 1024:
        return f"{n / 1024:.0f} KB"
    return f"{n / 1024 / 1024:.1f} MB"

"""Calibration records: one versioned JSON format for every kind of calibration (release_delay, camera, …).

A record says what was measured and for which cell: `kind`, `format` (this file's version), `rig` (the rig's
name), `gripper` (its type and output, e.g. "gripper.ur_io tool:0"), `devices` (the identity of the devices it
was measured on, "section.key" → value: calibration/identity.py), `created` (ISO 8601, local time), `values`
(what the planner or perception uses), `uncertainty` (how well they are known), and `method` (how they were
obtained: the procedure, the sessions and throws used). `sha256` is the hash of the canonical JSON of all of that
(sorted keys, no whitespace), so a session can name exactly what it used and a record edited by hand or damaged
is refused.

Format 2 added `devices` (null when the writer did not know them). Format 1 records, written before, have no
`devices` key and still load (with `devices` None): their hash is over their body as written, without the key.

`write` never overwrites: every record is a new file `<kind>-<rig>-<stamp>-<hash12>.json`, the old ones stay.
`latest(kind, rig, dir)` is the newest intact record of that kind for that rig; `scan` also says which files
could not be used and why.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from throwctl.paths import make_folder

FORMAT_VERSION = 2
READABLE_FORMATS = (1, 2)          # 1: before `devices`
RECORDS_DIR = Path("calibration/records")
KINDS = ("release_delay", "camera", "residual")


class RecordError(ValueError):
    """A record that cannot be used; the message names the file and why."""


def canonical(obj: Any) -> bytes:
    """The bytes a record's hash is taken over: sorted keys, no whitespace, no NaN."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def content_hash(body: dict) -> str:
    return hashlib.sha256(canonical(body)).hexdigest()


def gripper_id(gripper) -> str:
    """How a record names the gripper: "<type> <output>" from a rig's [gripper] section (or a dict of it); the
    type alone for a gripper that is not wired to an output."""
    if isinstance(gripper, str):
        return gripper
    d = gripper if isinstance(gripper, dict) else gripper.model_dump()
    return f"{d['type']} {d['output']}" if "output" in d else d["type"]


@dataclass(frozen=True)
class Record:
    kind: str
    rig: str | None
    gripper: str | None
    created: str
    values: dict
    uncertainty: dict = field(default_factory=dict)
    method: dict = field(default_factory=dict)
    devices: dict | None = None   # "section.key" → value of the devices measured on; None: not known
    format: int = FORMAT_VERSION
    sha256: str = ""
    path: Path | None = None

    def body(self) -> dict:
        """The hashed content (everything but the hash and the file it sits in)."""
        body = {"kind": self.kind, "format": self.format, "rig": self.rig, "gripper": self.gripper,
                "created": self.created, "values": self.values, "uncertainty": self.uncertainty,
                "method": self.method}
        if self.format >= 2:                       # a format 1 record's hash was taken without the key
            body["devices"] = self.devices
        return body

    def summary(self) -> dict:
        """What a session's metadata names: kind, file, hash, when."""
        return {"kind": self.kind, "path": None if self.path is None else str(self.path), "sha256": self.sha256,
                "created": self.created}


def make(kind: str, *, rig: str | None, gripper, values: dict, uncertainty: dict | None = None,
         method: dict | None = None, created: str | None = None, devices: dict | None = None) -> Record:
    """A new record (not yet written), its hash computed. `devices`: the identity of the devices it was measured
    on (calibration.identity.device_identity); without it the record binds to its rig name and gripper only."""
    if kind not in KINDS:
        raise RecordError(f"unknown record kind {kind!r} (known: {', '.join(KINDS)})")
    r = Record(kind=kind, rig=rig, gripper=None if gripper is None else gripper_id(gripper),
               created=created or datetime.now().isoformat(timespec="milliseconds"),
               values=dict(values), uncertainty=dict(uncertainty or {}), method=dict(method or {}),
               devices=None if devices is None else dict(devices))
    body = json.loads(canonical(r.body()))          # exactly what will be read back (tuples → lists, …)
    return Record(**{**body, "sha256": content_hash(body), "path": None})


def _slug(s: str | None) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s or "any").strip("_") or "any"


def write(record: Record, records_dir: Path | str = RECORDS_DIR) -> Record:
    """Write `record` as a new file in `records_dir` (created if needed); never replaces an existing file.
    Returns the record with its path."""
    d = Path(records_dir)
    why = make_folder(d)
    if why:
        raise RecordError(f"cannot write the record to {d}: {why}")
    body = record.body()
    digest = content_hash(body)
    if record.sha256 and record.sha256 != digest:
        raise RecordError(f"record for {record.kind} changed after its hash was taken")
    stamp = record.created.replace("-", "").replace(":", "").replace("T", "-").split(".")[0]
    text = json.dumps({**body, "sha256": digest}, indent=1, sort_keys=True) + "\n"
    base = f"{record.kind}-{_slug(record.rig)}-{stamp}-{digest[:12]}"
    for n in range(1000):
        path = d / (base + (f"-{n}" if n else "") + ".json")
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)   # never overwrite
        except FileExistsError:
            continue
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        return Record(**{**body, "sha256": digest, "path": path})
    raise RecordError(f"{d}: cannot find a free file name for {base}")


def load(path: Path | str, kind: str | None = None) -> Record:
    """The record in `path`; RecordError when it is not a record (of `kind`), or its content no longer matches
    its sha256 (edited or damaged)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise RecordError(f"{p}: no such record") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RecordError(f"{p}: not a readable record (edited or damaged): {e}") from None
    if not isinstance(data, dict) or "kind" not in data or "values" not in data:
        raise RecordError(f"{p}: not a calibration record")
    if kind is not None and data["kind"] != kind:
        raise RecordError(f"{p}: a {data['kind']} record, not {kind}")
    digest = data.pop("sha256", None)
    if digest != content_hash(data):
        raise RecordError(f"{p}: content does not match its sha256 (edited or damaged)")
    if data.get("format") not in READABLE_FORMATS:
        raise RecordError(f"{p}: record format {data.get('format')!r}, this throwctl reads "
                          f"{', '.join(map(str, READABLE_FORMATS))}")
    if ("devices" in data) != (data["format"] >= 2):     # body() must give back exactly what was hashed
        raise RecordError(f"{p}: not a format {data['format']} record: format 2 has a devices key, format 1 has "
                          f"none")
    if not isinstance(data.get("devices"), (dict, type(None))):
        raise RecordError(f"{p}: devices must be an object or null, not {data['devices']!r}")
    try:
        return Record(**data, sha256=digest, path=p)
    except TypeError as e:
        raise RecordError(f"{p}: not a calibration record: {e}") from None


def scan(records_dir: Path | str, kind: str, rig: str | None = None) -> tuple[list[Record], list[str]]:
    """Intact records of `kind` (for `rig`, when given) in `records_dir`, oldest first; and one line for each
    file that looks like one but cannot be used."""
    d = Path(records_dir)
    if not d.is_dir():
        return [], []
    found: list[tuple[str, int, Record]] = []
    problems: list[str] = []
    for p in sorted(d.glob(f"{kind}-*.json")):
        try:
            r = load(p, kind)
        except RecordError as e:
            if rig is None or _claims_rig(p, rig):
                problems.append(str(e))
            continue
        if rig is not None and r.rig != rig:
            continue
        found.append((r.created, p.stat().st_mtime_ns, r))
    found.sort(key=lambda x: (x[0], x[1]))
    return [r for *_, r in found], problems


def _claims_rig(path: Path, rig: str) -> bool:
    """Whether an unusable record file says (or its name says) it belongs to `rig`."""
    try:
        data = json.loads(path.read_text())
        return isinstance(data, dict) and data.get("rig") == rig
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return path.name.startswith(f"{path.name.split('-')[0]}-{_slug(rig)}-")


def latest(kind: str, rig: str | None, records_dir: Path | str = RECORDS_DIR) -> Record | None:
    """The newest intact record of `kind` for `rig`, or None."""
    rs, _ = scan(records_dir, kind, rig)
    return rs[-1] if rs else None

"""Writing the .rrd: the mapping's items, the layout and the session's metadata through one recording stream into a
temporary file renamed into place only when complete, so a failure never leaves a partial or empty file."""
from __future__ import annotations

import os
import re
import tempfile
import uuid
from collections import defaultdict
from pathlib import Path
from typing import Iterator

import numpy as np

from throwctl.view.errors import ViewError
from throwctl.view.layout import blueprint
from throwctl.view.send import Send
from throwctl.view.session_data import SessionData

APPLICATION_ID = "throwctl"


def write_rrd(d: SessionData, sends: Iterator[Send], out: Path) -> dict[str, int]:
    """Send everything to `out` through a temporary file next to it, renamed into place only when complete
    (a failure removes it). Returns entity path → rows sent; ViewError if nothing but static data was."""
    import rerun as rr

    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    except OSError as e:
        why = f"{out.parent} is not a folder" if out.parent.exists() and not out.parent.is_dir() else e.strerror or e
        raise ViewError(f"cannot write {out}: {why}") from e
    os.close(fd)
    tmp = Path(tmp_name)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    rows: dict[str, int] = defaultdict(int)
    rec = None
    try:
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=str(uuid.uuid4()))
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
        rec.save(tmp, default_blueprint=blueprint(d))
        rec.send_recording_name(d.path.name)
        for name, record in d.metadata.items():
            if record:
                rec.send_property(re.sub(r"[^A-Za-z0-9_.-]", "_", name), rr.AnyValues(**record))
        for s in sends:
            if s.static is not None:
                rec.log(s.entity, *(s.static if isinstance(s.static, list) else [s.static]), static=True)
                continue
            idx = [rr.TimeColumn(name, sequence=v) if name == "throw" else rr.TimeColumn(name, duration=_ns(v))
                   for name, v in s.times.items()]
            rec.send_columns(s.entity, indexes=idx, columns=s.columns)
            rows[s.entity] += s.rows
        if not rows:
            raise ViewError(f"{d.path}: none of the session's topics can be shown "
                            f"({', '.join(sorted({*d.messages, *d.columns}))})")
        rec.flush()
        rec.disconnect()
        rec = None
        if tmp.stat().st_size == 0:
            raise ViewError(f"{d.path}: Rerun wrote an empty file")
        os.replace(tmp, out)
    except BaseException:
        if rec is not None:
            try:
                rec.disconnect()
            except Exception:
                pass
        tmp.unlink(missing_ok=True)
        raise
    return dict(rows)


def _ns(seconds: np.ndarray) -> np.ndarray:
    """Seconds → timedelta64[ns], rounded like the MCAP log times (Rerun truncates float seconds)."""
    return np.round(np.asarray(seconds, float) * 1e9).astype(np.int64).astype("timedelta64[ns]")

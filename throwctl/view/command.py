"""`throwctl view`: `convert` (read the session, map it, write the .rrd) and `view` (convert, then the viewer on
the .rrd, unless only saving), and the report both return."""
from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from throwctl.paths import other_than_a_file
from throwctl.record.reader import open_session
from throwctl.record.topics import IMAGE_META
from throwctl.view.errors import ViewError
from throwctl.view.mapping import build
from throwctl.view.read import USED, read_session
from throwctl.view.rrd import write_rrd
from throwctl.view.session_data import session_data
from throwctl.view.viewer import STARTUP_TIMEOUT_S, run_viewer


@dataclass(frozen=True)
class ViewReport:
    session: Path
    output: Path | None        # the .rrd written with save=…; None when it only fed a viewer
    url: str | None            # serve=True: the web viewer's address
    messages: int              # messages read from the session
    throws: int
    robot: str                 # "tf" (the file's /tf), "fk" (derived from the measured joints) or "none"
    rows: dict[str, int]       # entity path → rows sent (static rows not counted)
    skipped: dict[str, int]    # topics in the file the mapping does not use → messages
    seconds: float             # reading, mapping and writing the .rrd


def _check_output(session: Path, out: Path) -> None:
    """Refuse an output that would destroy something (before reading anything): the session itself, a folder,
    a device or pipe. A new path or an existing regular file (replaced only once the new one is complete) is
    fine."""
    if not out.name:
        raise ViewError("--save needs a file name, e.g. session.rrd")
    what = other_than_a_file(out)
    if what:
        raise ViewError(f"cannot write {out}: it is {what}, not a regular file"
                        + (f"; name a file in it, e.g. {out / 'session.rrd'}" if what == "a folder" else ""))
    try:
        same = out.exists() and session.exists() and out.samefile(session)
    except OSError as e:                          # (a name too long for the file system)
        raise ViewError(f"cannot write {out}: {e.strerror or e}") from None
    if same:
        raise ViewError(f"cannot write {out}: it is the session being viewed, and the recording would be lost; "
                        f"name another file, e.g. {out.with_suffix('.rrd')}")


def convert(path: str | os.PathLike[str], out: str | os.PathLike[str]) -> ViewReport:
    """Read the session, map it, write `out` (.rrd with the stored layout). No viewer."""
    start = time.perf_counter()
    p = Path(path)
    _check_output(p, Path(out))
    log = open_session(p)
    messages, columns = read_session(log)
    n = sum(log.summary.values())
    if n == 0:
        raise ViewError(f"{p}: the session has no messages; nothing to view")
    try:
        d = session_data(log, messages, columns)
        rows = write_rrd(d, build(d), Path(out))
    except (KeyError, TypeError, IndexError, ValueError, AttributeError) as e:   # past the reader's checks
        raise ViewError(f"{p}: a message is not as throwctl writes it ({type(e).__name__}: {e}); "
                        "was the file written by something else, or edited?") from e
    skipped = {t: c for t, c in log.summary.items()
               if c and (t not in USED or (t not in messages and t not in columns
                                           and t not in IMAGE_META.values()))}
    return ViewReport(session=p, output=Path(out), url=None, messages=n, throws=len(d.throws), robot=d.robot,
                      rows=rows, skipped=skipped, seconds=time.perf_counter() - start)


def view(path: str | os.PathLike[str], save: str | os.PathLike[str] | None = None, serve: bool = False, *,
         port: int | None = None, web_port: int | None = None, on_ready: Callable[[str], None] | None = None,
         startup_timeout_s: float = STARTUP_TIMEOUT_S) -> ViewReport:
    """`throwctl view`. With `save` only: write the .rrd and return. Otherwise start the viewer on the .rrd
    (the saved one, or a temporary one removed afterwards), bound to 127.0.0.1: the native viewer window, or
    with `serve` the web viewer (`on_ready(url)` is called once it listens; default: the URL on stderr) — and
    block until the viewer exits or Ctrl-C/SIGTERM, then stop the viewer's process group.

    Raises SessionLogError (unreadable file) or ViewError (empty session, no display, viewer failed); either
    way no output file is left behind."""
    if save is not None and not serve:
        return convert(path, save)
    if not serve and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ViewError("no display (DISPLAY/WAYLAND_DISPLAY unset) for the native viewer: use --serve for the "
                        "web viewer on 127.0.0.1, or --save OUT.rrd")
    with tempfile.TemporaryDirectory(prefix="throwctl-view-") as tmp:
        out = Path(save) if save is not None else Path(tmp) / (Path(path).stem + ".rrd")
        report = convert(path, out)
        url = run_viewer(out, serve, port, web_port, on_ready, startup_timeout_s, Path(tmp))
        return dataclasses.replace(report, output=Path(save) if save is not None else None, url=url)

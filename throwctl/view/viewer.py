"""The viewer process: the real Rerun viewer binary on an .rrd, bound to 127.0.0.1 (native window, or the web
viewer with serve), in its own process group so stopping it stops everything it started."""
from __future__ import annotations

import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

from throwctl import signals
from throwctl.signals import Terminated
from throwctl.view.errors import ViewError

BIND = "127.0.0.1"
STARTUP_TIMEOUT_S = 20.0     # the web viewer must listen within this


def viewer_binary() -> str:
    """The real viewer executable shipped in rerun-sdk (the `rerun` on PATH is a Python wrapper: killing it
    would leave the viewer running)."""
    try:
        import rerun_cli
    except ImportError as e:
        raise ViewError(f"the Rerun viewer is not installed (rerun-sdk): {e}") from None
    exe = Path(rerun_cli.__file__).resolve().parent / "rerun"
    if not os.access(exe, os.X_OK):
        raise ViewError(f"{exe}: the Rerun viewer binary is missing or not executable")
    return str(exe)


def free_port(host: str = BIND) -> int:
    """A port free on `host` now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _must_be_free(port: int, flag: str) -> None:
    """A port given on the command line must be free now: what already listens there is not our viewer (a
    taken web port would even look ready), and the viewer's own message for it is a WARN line."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)    # as the viewer binds: TIME_WAIT is free
        try:
            s.bind((BIND, port))
        except OSError as e:
            raise ViewError(f"{flag} {port}: {BIND}:{port} is taken ({e.strerror or e}); give another port, "
                            f"or leave {flag} out to take a free one") from None


def _listening(port: int) -> bool:
    """Whether something accepts connections on 127.0.0.1:`port`: how we know the viewer is up."""
    try:
        with socket.create_connection((BIND, port), timeout=0.2):
            return True
    except OSError:
        return False


def _last_line(path: Path) -> str:
    """The viewer log's last error line (else its last line), without colour codes: the why of a failure."""
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return ""
    lines = [re.sub(r"\x1b\[[0-9;]*m", "", ln).strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    errors = [ln for ln in lines if "error" in ln.lower()]
    return (errors or lines or [""])[-1][:300]


def _exited(rc: int, log_path: Path) -> str:
    """Why the viewer stopped, in one line."""
    if rc < 0:
        return f"the Rerun viewer was killed by signal {-rc}"
    return f"the Rerun viewer exited ({rc}): {_last_line(log_path)}"


def _stop(proc: subprocess.Popen, timeout: float = 3.0) -> None:
    """SIGTERM the viewer's process group (it ignores SIGINT), SIGKILL if it lingers."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout)
            break
        except subprocess.TimeoutExpired:
            continue
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        pass


def run_viewer(rrd: Path, serve: bool, port: int | None, web_port: int | None,
               on_ready: Callable[[str], None] | None, timeout: float, tmp: Path) -> str | None:
    """Run the viewer on `rrd` until it exits or Ctrl-C/SIGTERM/SIGHUP, then stop its process group; its
    output goes to `tmp`/viewer.log. Returns the web viewer's URL with `serve`, else None."""
    if serve and port and port == web_port:
        raise ViewError(f"--port and --web-port are both {port}: the viewer needs two ports")
    for given, flag in ((port, "--port"), (web_port if serve else None, "--web-port")):
        if given:
            _must_be_free(given, flag)
    port = port or free_port()
    args = [viewer_binary(), str(rrd), "--bind", BIND, "--port", str(port)]
    url = None
    if serve:
        web_port = web_port or free_port()
        limit_gib = max(1, math.ceil(2 * rrd.stat().st_size / 2**30))
        args += ["--serve-web", "--web-viewer-port", str(web_port), "--server-memory-limit", f"{limit_gib}GiB"]
        url = (f"http://{BIND}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{BIND}%3A{port}%2Fproxy")
    log_path = tmp / "viewer.log"
    restore = signals.install(unless_handled=True)
    try:
        with open(log_path, "wb") as log_file:
            proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=log_file, stderr=log_file,
                                    start_new_session=True)
        try:
            deadline = time.monotonic() + timeout
            ready_port = web_port if serve else port
            while not _listening(ready_port):
                if proc.poll() is not None:
                    raise ViewError(_exited(proc.returncode, log_path))
                if time.monotonic() > deadline:
                    raise ViewError(f"the Rerun viewer did not listen on {BIND}:{ready_port} within {timeout:.0f} s")
                time.sleep(0.05)
            if serve:
                (on_ready or (lambda u: print(f"Rerun web viewer: {u}  (Ctrl-C to stop)", file=sys.stderr,
                                              flush=True)))(url)
            # Poll rather than wait(): a signal taken by one of the Rerun SDK's threads does not interrupt a
            # blocking wait in the main thread, so its handler (Ctrl-C) would only run once the viewer exits.
            while proc.poll() is None:
                time.sleep(0.1)
            if proc.returncode != 0:
                raise ViewError(_exited(proc.returncode, log_path))
        except Terminated:
            raise                                  # the process is to end (after the viewer is stopped)
        except KeyboardInterrupt:
            pass                                   # Ctrl-C: how a served viewer is stopped
        finally:
            _stop(proc)
    finally:
        for sig, handler in restore.items():
            signal.signal(sig, handler)
    return url

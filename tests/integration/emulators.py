"""A UR emulator in a child process on a free loopback address, for tests that drive it with ur_rtde."""
from __future__ import annotations

import json
import queue
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

ADDRESSES = [f"127.0.0.{i}" for i in range(20, 61)]   # ur_rtde's ports are fixed: one emulator per address


def _address_free(host: str) -> bool:
    for port in (29999, 30003, 30004):
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((host, port))
            except OSError:
                return False
    return True


# The emulator stands in for a controller, which is separate hardware: its cycle never waits for the client's
# machine. Here it shares two cores with the client, its writer process and pytest, and under normal
# scheduling its physics thread was seen preempted for 84–102 ms (its clock_stall_log), long enough for the
# client to see no fresh sample for 80 ms (ConnectionLost) or for the controller's 10 Hz watchdog to stop the
# program: 3 of 18 CLI throws here, 0 of 18 with SCHED_FIFO. So it runs under SCHED_FIFO where permitted, on
# the first CPU (as in bench/rtde_loop.py), which leaves the client a core it never takes: unpinned, one
# clean-clone run still had the watchdog stop the program mid-throw (cause not pinned down); pinned, the two
# most exposed tests passed 10 runs of 10 and the four RTDE files 56 of 56. Faults the tests want come from the
# emulator's own flags (--latency-ms, --drop-at, …).
REALTIME = ("--realtime", "60", "--cpu", "0")


class EmulatorProcess:
    """`python -m drivers.ur5e.emulator --host HOST --realtime 60 --cpu 0 …` as a child process on the first free
    address of 127.0.0.20–60 (so parallel runs of this file do not collide); stderr is collected."""

    def __init__(self, *args: str, version: str = "5.15", host: str | None = None):
        """`host`: this address (a controller restarted where it was), waiting up to 10 s for it to be free."""
        self.version = version
        if host is not None:
            deadline = time.monotonic() + 10.0
            while not (_address_free(host) and self._start(host, args)):
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{host} did not become free for an emulator")
                time.sleep(0.2)
            return
        for host in ADDRESSES:
            if _address_free(host) and self._start(host, args):
                return
        raise RuntimeError(f"no free address in {ADDRESSES[0]}–{ADDRESSES[-1]} for an emulator")

    def _start(self, host: str, args) -> bool:
        self.host = host
        self.lines: list[str] = []
        self._ready: queue.Queue = queue.Queue()
        self.proc = subprocess.Popen([sys.executable, "-m", "drivers.ur5e.emulator", "--host", host,
                                      "--version", self.version, *REALTIME, *args],
                                     cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self._drainer = threading.Thread(target=self._drain, daemon=True)
        self._drainer.start()
        try:
            line = self._ready.get(timeout=30)
        except queue.Empty:
            self.stop()
            raise RuntimeError(f"emulator on {host} never became ready: {self.lines}") from None
        if line is None:
            self.stop()
            if any("Address already in use" in x for x in self.lines):
                return False                         # taken between the check and the bind: next address
            raise RuntimeError(f"emulator on {host} exited: {self.lines}")
        assert line == f"emulating UR5e {self.version} on {host} (ports 29999, 30003, 30004)"
        return True

    def _drain(self) -> None:
        for line in self.proc.stderr:
            line = line.rstrip("\n")
            self.lines.append(line)
            if line.startswith("emulating UR5e"):
                self._ready.put(line)
        self._ready.put(None)

    def dashboard(self, *commands: str) -> list[str]:
        with socket.create_connection((self.host, 29999), timeout=5) as s, s.makefile("rwb") as f:
            assert f.readline().decode().strip() == "Connected: Universal Robots Dashboard Server"
            out = []
            for cmd in commands:
                f.write((cmd + "\n").encode())
                f.flush()
                out.append(f.readline().decode().rstrip("\n"))
            return out

    def status(self) -> dict:
        return json.loads(self.dashboard("throwctl status")[0])

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._drainer.join(timeout=2)
        self.proc.stderr.close()


@contextmanager
def emulator(*args: str, version: str = "5.15", host: str | None = None):
    emu = EmulatorProcess(*args, version=version, host=host)
    try:
        yield emu
    finally:
        emu.stop()



"""Ground truth from throwctl's delta emulator, read over its RWS (the private `/throwctl/…` routes), so a
session driving the emulated IRC5 over EGM scores its throws as the in-process simulation does.

A real IRC5 has no such routes (it answers 404), and `probe()` then returns None: the session has no ground
truth there and the camera reports landings. The routes answer only when the emulator's plant is the MuJoCo
delta (drivers/delta/emulator/rws.py lists them).

Why it is built this way:
* The control loop never waits on the network: the emulator pushes its status every 20 ms as a UDP datagram
  (`POST /throwctl/subscribe`, drivers/delta/emulator/truth_stream.py) to a socket of this process on the
  EGM listen address, a background thread reads them, and the properties answer from that cache. Polling
  `GET /throwctl/status` at 50 Hz instead cost each side's GIL an HTTP exchange every 20 ms and took the EGM
  loop's period error p99 from 0.32 ms to 0.8–1.2 ms; a datagram costs a `recv` and a `json.loads`. Only
  `set_target`, `begin_throw` and `refresh` (called before a throw, not in the loop) make a round trip on the
  caller's thread. A datagram older than the cache (by its controller time) is dropped.
* requests' Session is not thread-safe, so one lock serialises every request, and the cache changes under it.
* After `begin_throw` the cache may still show the previous throw (its object on the floor, its landing) until
  the pick that follows reaches the emulator, and a loop reading that would record the old release as this
  throw's. So from `begin_throw` until a status made after it shows the object held, the truth says "held,
  not released, not landed". A status made after it: `begin_throw` fetches one under the lock, and no older
  datagram replaces it.
"""
from __future__ import annotations

import json
import os
import socket
import threading

import numpy as np

from drivers.base import Landing
from drivers.delta.egm import RWS_TIMEOUT_S, EgmConfig, _timeout_adapter, sdk

__all__ = ["DeltaEmulatorTruth"]

READ_TIMEOUT_S = 0.2            # how often the reader looks at its stop flag
READER_NICE = 10                # the reader thread's niceness: the control loop's thread goes first for the CPU
STATUS = "throwctl/status"


class DeltaEmulatorTruth:
    source = "emulator_truth"

    def __init__(self, rws, first: dict, sock: socket.socket):
        self._rws = rws
        self._sock = sock
        self._lock = threading.Lock()
        self._status = first
        self._awaiting_pick = False
        self._stop = threading.Event()
        self.updates = 0                        # statuses taken from the stream
        self.error: str | None = None           # why the reader stopped, if it did
        self._thread = threading.Thread(target=self._read, name="delta-emulator-truth", daemon=True)
        self._thread.start()

    @classmethod
    def probe(cls, config: EgmConfig) -> "DeltaEmulatorTruth | None":
        """The emulator's truth over RWS at config.host:rws_port, streamed to config.egm_listen, or None where
        nothing answers the status route (a real controller, wrong credentials, nothing listening: the arm's
        connect names those)."""
        s = sdk()
        rws = s.RWS(f"http://{config.host}:{config.rws_port}", config.rws_user, config.rws_password)
        rws._session.mount("http://", _timeout_adapter(s.HTTPAdapter, RWS_TIMEOUT_S))
        try:
            first = _status_of(rws._do_get(STATUS))
        # the client raises ABBException for a JSON error, bare Exception for any other HTTP error (a real
        # controller's XHTML 404), requests' errors when nothing answers: each means "no emulator truth here"
        except Exception:
            rws._session.close()
            return None
        if first is None:
            rws.close()
            return None
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((config.egm_listen, 0))
            sock.settimeout(READ_TIMEOUT_S)
            rws._do_post("throwctl/subscribe", _address_form(sock))
        except BaseException:
            sock.close()
            rws.close()
            raise
        return cls(rws, first, sock)

    # ------------------------------------------------------------------ the cache
    def _take_locked(self, status: dict) -> None:
        if status["t"] < self._status["t"]:
            return                          # made before the one in the cache
        if self._awaiting_pick and status["holding"]:
            self._awaiting_pick = False
        self._status = status
        self.updates += 1

    def _fetch_locked(self) -> None:
        status = _status_of(self._rws._do_get(STATUS))
        if status is None:
            raise ValueError("the emulator's status is not a throwctl-status")
        self._take_locked(status)

    def _read(self) -> None:
        try:        # Linux: a thread's own nice value; the loop's 250 Hz cycles must not queue behind a read
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), READER_NICE)
        except (AttributeError, OSError):
            pass    # elsewhere, or not permitted: the reader competes as an equal, and is short
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65536)
            except socket.timeout:
                continue
            except OSError as e:            # closed under us (close) or failed
                if not self._stop.is_set():
                    self.error = f"{type(e).__name__}: {e}"
                return
            try:
                status = json.loads(data)
            except ValueError:
                continue                    # not the emulator's: ignored, as UDP goes
            if isinstance(status, dict) and status.get("_type") == "throwctl-status":
                with self._lock:
                    self._take_locked(status)

    def refresh(self) -> None:
        """The status now (a round trip on the caller's thread: never from the control loop)."""
        with self._lock:
            self._fetch_locked()

    @property
    def status(self) -> dict:
        """The newest status as the emulator sent it (t is its controller time)."""
        return self._status

    # ------------------------------------------------------------------ GroundTruth
    @property
    def holding(self) -> bool:
        return self._awaiting_pick or bool(self._status["holding"])

    @property
    def released_t(self) -> float | None:
        return None if self._awaiting_pick else self._status["released_t"]

    @property
    def landing(self) -> Landing | None:
        d = None if self._awaiting_pick else self._status["landing"]
        return None if d is None else Landing.from_dict(d)

    def projectile_pose(self) -> tuple[np.ndarray, np.ndarray]:
        p = self._status["projectile"]
        return np.array(p["position"]), np.array(p["orientation_wxyz"])

    def set_target(self, position, normal, radius: float, sticky: bool) -> None:
        form = {"position": ",".join(repr(float(x)) for x in position),
                "normal": ",".join(repr(float(x)) for x in normal),
                "radius": repr(float(radius)), "sticky": "true" if sticky else "false"}
        with self._lock:
            self._rws._do_post("throwctl/target", form)       # 204 once the emulator's cycle has placed it
            self._fetch_locked()

    def begin_throw(self, index: int) -> None:
        with self._lock:
            self._rws._do_post("throwctl/throw", {"index": str(int(index))})
            self._awaiting_pick = True
            self._fetch_locked()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        with self._lock:
            try:
                self._rws._do_post("throwctl/unsubscribe", _address_form(self._sock))
            except Exception:
                pass                          # the emulator is gone: nothing to unsubscribe from
            self._sock.close()
            self._rws.close()                 # GET /logout (the client swallows its errors)


def _address_form(sock: socket.socket) -> dict:
    host, port = sock.getsockname()[:2]
    return {"host": host, "port": str(port)}


def _status_of(reply) -> dict | None:
    """The status state out of an RWS reply, or None when it is not the emulator's."""
    try:
        state = reply["_embedded"]["_state"][0]
    except (KeyError, IndexError, TypeError):
        return None
    return state if state.get("_type") == "throwctl-status" else None

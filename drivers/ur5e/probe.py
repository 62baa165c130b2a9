"""Does the controller at this address answer, before ur_rtde is let near it?

ur_rtde 1.6.5's constructors hold the GIL while they wait on their sockets, and some of those reads have no
timeout: against an address that accepts connections but never answers (a different device on the port, a
controller still booting, a firewall that holds connections open) they spin forever, deaf to Ctrl-C and
SIGTERM. So the driver first asks, with a timeout, the two questions those constructors ask first: the RTDE
server's protocol version (port 30004), and the dashboard server's greeting (port 29999).
"""
from __future__ import annotations

import socket
import struct

from drivers.base import ConnectionLost
from drivers.ur5e.dashboard_client import Dashboard

RTDE_PORT = 30004
_VERSION_REQUEST = struct.pack(">HBH", 5, ord("V"), 2)   # size (header included), 'V', protocol version 2
_VERSION_ANSWER = struct.pack(">HBB", 4, ord("V"), 1)


def _read(sock: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        part = sock.recv(n - len(data))
        if not part:
            raise ConnectionError("it closed the connection")
        data += part
    return data


def _rtde(host: str, timeout: float) -> socket.socket:
    """A connection to the RTDE server at `host` that has accepted protocol version 2 (ConnectionLost, saying
    what happened, otherwise: it cannot be reached, it says nothing, or it answers what no RTDE server would)."""
    try:
        s = socket.create_connection((host, RTDE_PORT), timeout=timeout)
    except OSError as e:                 # refused, no route, or no answer to the connection (a host that is off)
        raise ConnectionLost(f"cannot reach the RTDE server at {host}:{RTDE_PORT} ({e})") from e
    try:
        _agree_version(s, f"the RTDE server at {host}:{RTDE_PORT}", timeout)
    except BaseException:
        s.close()
        raise
    return s


def _agree_version(s: socket.socket, where: str, timeout: float) -> None:
    try:
        s.sendall(_VERSION_REQUEST)
        head = _read(s, 3)
        # the answer is 4 bytes: size 4, 'V', accepted (1); anything else is not an RTDE server's answer
        answer = head + _read(s, 1) if head == _VERSION_ANSWER[:3] else head
    except TimeoutError:
        raise ConnectionLost(f"{where} accepted the connection but did not answer a protocol-version "
                             f"request within {timeout:g} s: is that address a UR controller?") from None
    except OSError as e:
        raise ConnectionLost(f"{where} accepted the connection, then failed ({e}): is that address a UR "
                             "controller?") from e
    if answer != _VERSION_ANSWER:
        raise ConnectionLost(f"{where} did not accept RTDE protocol version 2 (it answered {answer.hex()}): "
                             "is that address a UR controller with PolyScope 5?")


def rtde_answers(host: str, timeout: float) -> None:
    """Raise ConnectionLost, saying what happened, unless the RTDE server at `host` accepts protocol version 2
    within `timeout`."""
    _rtde(host, timeout).close()


def inputs_in_use(host: str, names: tuple[str, ...], timeout: float) -> list[str]:
    """Which of the RTDE input variables `names` another client holds now (a control interface holds
    input_int_register_0, or 24 in the upper range, while it is connected). Asks for them as an input recipe
    and closes the connection, which frees whatever it got."""
    with _rtde(host, timeout) as s:
        body = ",".join(names).encode()
        try:
            s.sendall(struct.pack(">HB", 3 + len(body), ord("I")) + body)
            size, kind = struct.unpack(">HB", _read(s, 3))
            reply = _read(s, size - 3)
        except OSError as e:
            raise ConnectionLost(f"the RTDE server at {host}:{RTDE_PORT} did not answer an input setup ({e})") from e
    types = reply[1:].decode("ascii", "replace").split(",")
    if kind != ord("I") or len(types) != len(names):
        raise ConnectionLost(f"the RTDE server at {host}:{RTDE_PORT} answered an input setup with "
                             f"{reply[:40]!r}")
    return [n for n, t in zip(names, types) if t == "IN_USE"]


def controller_answers(host: str, timeout: float = 2.0) -> None:
    """Raise ConnectionLost, naming the port, unless the RTDE and dashboard servers at `host` answer within
    `timeout` each (the dashboard client checks its greeting: DashboardError is a ConnectionLost)."""
    rtde_answers(host, timeout)
    Dashboard(host, timeout).close()

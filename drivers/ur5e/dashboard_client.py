"""A small client for the UR dashboard server (port 29999): one text command, one line back."""
from __future__ import annotations

import socket

from drivers.base import ConnectionLost

PORT = 29999
GREETING = "Connected: Universal Robots Dashboard Server"


class DashboardError(ConnectionLost):
    pass


class Dashboard:
    def __init__(self, host: str, timeout: float = 2.0):
        self.where = f"the dashboard server at {host}:{PORT}"
        try:
            self.sock = socket.create_connection((host, PORT), timeout=timeout)
        except OSError as e:
            raise DashboardError(f"cannot reach {self.where} ({e})") from e
        self.file = self.sock.makefile("rb")
        self.welcome = self._line()
        if not self.welcome.startswith(GREETING):
            self.close()
            raise DashboardError(f"{self.where} greeted with {self.welcome[:60]!r}, not as a UR dashboard does: "
                                 "is that address a UR controller?")

    def _line(self) -> str:
        try:
            line = self.file.readline()
        except OSError as e:
            raise DashboardError(f"{self.where} did not answer ({e})") from e
        if not line:
            raise DashboardError(f"{self.where} closed the connection")
        return line.decode(errors="replace").strip()

    def ask(self, command: str) -> str:
        try:
            self.sock.sendall(command.encode() + b"\n")
        except OSError as e:
            raise DashboardError(f"could not send {command!r} to the dashboard ({e})") from e
        return self._line()

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass

    def __enter__(self) -> "Dashboard":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

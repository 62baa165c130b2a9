"""The controller side of EGM over UDP, and the 4 ms cycle thread that paces the whole emulator.

The controller sends first. From the first RAPID start on, every cycle (4 ms of controller time, 250 Hz)
sends one `EgmRobot` datagram to the configured PC address and port (its UCdevice's remote address), from a
UDP socket bound to the emulator's own address and an ephemeral port; the client (abb-robot-client's `EGM`)
replies to whatever address the datagram came from. `EgmSensor` datagrams are taken from that socket only
from the PC's IP address (any port); others are counted as rejected.

A cycle, at its instant k × 4 ms on an absolute schedule (sleep, then spin the last 0.1 ms; never sleep(0.004)
in a loop, which drifts by the wake-up latency every period), measures, sends, then moves, as a controller does:
  1. the `EgmRobot` of the robot as it stands at the instant (the last cycle's plant step ended there) is
     encoded and sent `PUBLISH_S` after the instant. It is ready before the instant, so it leaves on the grid
     however long the plant's step takes (the MuJoCo delta's: 0.6–1.7 ms a cycle on the 2-core VM). With
     `--latency-ms` it goes into the delay line instead and leaves latency later, the thread waking for it
     between cycles;
  2. every `EgmSensor` that arrived by then goes to `Controller.on_sensor` in arrival order, so only the newest
     reference counts, and a digVal and the reference of the same packet land in the same cycle: the client
     has one period, from the datagram it answers to the next, to reply;
  3. `Controller.tick()`: timers (comm timeout), plant inputs, this cycle's 4 ms of plant;
  4. `on_cycle(snapshot)` (the fault timers).
If the machine stalls the thread past the next instant, the schedule is re-anchored: controller time pauses
with the plant and the stream resumes without a burst of catch-up datagrams (`stalls` counts these).

`EgmRobot` fields: header {seqno (+1 per datagram, from 1), tm (controller time, ms), mtype DATA};
feedBack {joints (deg, six: axes a delta lacks are 0), cartesian (mm, quaternion u0..u3 = w, x, y, z),
time (controller time: sec, usec)}; planned {joints (the reference in effect, deg), cartesian (the measured
pose: the emulator plans nothing in Cartesian space), time}; motorState; mciState (RUNNING during a session,
else STOPPED); mciConvergenceMet; rapidExecState; RAPIDfromRobot {digVal = the gripper signal}.
Messages come from abb-robot-client's own `egm_pb2` (package abb.egm, file egm.proto).
"""
from __future__ import annotations

import math
import socket
import threading
import time
from collections import deque

from drivers.delta.emulator.controller import ROBAX
from drivers.delta.emulator.faults import Faults
from drivers.emulation import DelayLine

try:
    from abb_robot_client._egm_protobuf import egm_pb2
    from google.protobuf.message import DecodeError
except ImportError as e:                       # pragma: no cover - the pin is a dependency
    raise ImportError(f"the delta emulator needs abb-robot-client==0.4.0 (its egm_pb2): {e}") from e

__all__ = ["EgmServer", "encode_robot", "PERIOD_S", "PUBLISH_S", "sleep_until"]

PERIOD_S = 0.004
PUBLISH_S = 5e-4                 # a cycle's datagram leaves this long after the cycle's instant
SPIN_S = 1e-4
STATS_SAMPLES = 1 << 16          # send offsets kept for the statistics (~4.4 min at 250 Hz)

_MOTORS = {True: egm_pb2.EgmMotorState.MOTORS_ON, False: egm_pb2.EgmMotorState.MOTORS_OFF}
_MCI = {True: egm_pb2.EgmMCIState.MCI_RUNNING, False: egm_pb2.EgmMCIState.MCI_STOPPED}
_RAPID = {True: egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING, False: egm_pb2.EgmRapidCtrlExecState.RAPID_STOPPED}


def sleep_until(deadline: float) -> None:
    remaining = deadline - time.perf_counter()
    if remaining > SPIN_S:
        time.sleep(remaining - SPIN_S)
    while time.perf_counter() < deadline:
        pass


def _degrees6(q) -> list[float]:
    deg = [math.degrees(x) for x in q]
    return deg + [0.0] * (ROBAX - len(deg))


def encode_robot(snap, seqno: int) -> bytes:
    """The `EgmRobot` datagram of one cycle's snapshot."""
    m = egm_pb2.EgmRobot()
    m.header.seqno = seqno & 0xFFFFFFFF
    m.header.tm = int(round(snap.t * 1e3)) & 0xFFFFFFFF
    m.header.mtype = egm_pb2.EgmHeader.MSGTYPE_DATA
    usec_total = int(round(snap.t * 1e6))
    sec, usec = divmod(usec_total, 1_000_000)
    x, y, z = (v * 1e3 for v in snap.pos_m)
    w, qx, qy, qz = snap.quat
    for part, joints in ((m.feedBack, snap.q), (m.planned, snap.q_ref)):
        part.joints.joints.extend(_degrees6(joints))
        c = part.cartesian
        c.pos.x, c.pos.y, c.pos.z = x, y, z
        c.orient.u0, c.orient.u1, c.orient.u2, c.orient.u3 = w, qx, qy, qz
        part.time.sec, part.time.usec = sec, usec
    m.motorState.state = _MOTORS[snap.motors_on]
    m.mciState.state = _MCI[snap.mci_running]
    m.mciConvergenceMet = snap.converged
    m.rapidExecState.state = _RAPID[snap.rapid_running]
    m.RAPIDfromRobot.digVal = snap.gripper
    return m.SerializeToString()


def percentile(values, p: float) -> float:
    s = sorted(values)
    if not s:
        return math.nan
    i = min(len(s) - 1, max(0, int(round(p / 100 * (len(s) - 1)))))
    return s[i]


class EgmServer:
    def __init__(self, controller, host: str, pc_addr: tuple[str, int], faults: Faults | None = None,
                 on_cycle=None, period_s: float = PERIOD_S, publish_s: float = PUBLISH_S, log=None):
        self.controller = controller
        self.host = host
        self.pc_addr = (pc_addr[0], int(pc_addr[1]))
        self.faults = faults or Faults()
        self.on_cycle = on_cycle
        self.period = float(period_s)
        self.publish_s = min(float(publish_s), 0.5 * self.period)
        self.log = log or controller.log
        self.sock: socket.socket | None = None
        self.local_addr: tuple[str, int] | None = None
        self.delay = DelayLine(self.faults.latency_s, 0.0, self.period) if self.faults.latency_s > 0 else None
        self.sent = 0
        self.send_errors = 0
        self.stalls = 0
        self.stalled_s = 0.0
        self.offsets: deque = deque(maxlen=STATS_SAMPLES)     # sendto() returned − scheduled instant, s
        self.error: BaseException | None = None
        self.dropped = False
        self._seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="egm-cycle", daemon=True)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((self.host, 0))
        except OSError:
            s.close()
            raise
        s.setblocking(False)
        self.sock = s
        self.local_addr = s.getsockname()
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        self._close()

    def drop(self) -> None:
        """Fault: stop sending and close the socket (call from the cycle thread, i.e. from `on_cycle`)."""
        if not self.dropped:
            self.dropped = True
            self._close()
            self.log(f"EGM dropped at t={self.controller.latest.t:.3f} s: nothing sent or read any more")

    def _close(self) -> None:
        s, self.sock = self.sock, None
        if s is not None:
            try:
                s.close()
            except OSError:
                pass

    def stats(self) -> dict:
        off = list(self.offsets)
        per = [abs(b - a) for a, b in zip(off, off[1:])]      # period error (a re-anchor adds one outlier)
        return {"sent": self.sent, "send_errors": self.send_errors, "stalls": self.stalls,
                "stalled_s": self.stalled_s, "received": self.controller.received,
                "rejected": self.controller.rejected, "ignored": self.controller.ignored,
                "offset_p50_ms": percentile(off, 50) * 1e3, "offset_p99_ms": percentile(off, 99) * 1e3,
                "offset_max_ms": (max(off) * 1e3) if off else math.nan,
                "period_err_p50_ms": percentile(per, 50) * 1e3, "period_err_p99_ms": percentile(per, 99) * 1e3,
                "delayed_dropped": self.delay.dropped if self.delay else 0}

    # ------------------------------------------------------------------ the cycle
    def _drain(self) -> None:
        s = self.sock
        if s is None:
            return
        c = self.controller
        pc_ip = self.pc_addr[0]
        while True:
            try:
                buf, addr = s.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:                   # e.g. ECONNREFUSED queued by an ICMP error: read on
                continue
            if addr[0] != pc_ip:
                c.reject(f"from {addr[0]}:{addr[1]}, not the PC address {pc_ip}")
                continue
            try:
                msg = egm_pb2.EgmSensor.FromString(buf)
            except DecodeError as e:
                c.reject(f"not an EgmSensor ({e})")
                continue
            c.on_sensor(msg)

    def _send(self, datagram: bytes, scheduled: float) -> None:
        s = self.sock
        if s is None:
            return
        try:
            s.sendto(datagram, self.pc_addr)
        except OSError:                       # buffer full, no route, ICMP refusal: a lost datagram, as UDP goes
            self.send_errors += 1
            return
        self.offsets.append(time.perf_counter() - scheduled)
        self.sent += 1

    def _run(self) -> None:
        c = self.controller
        anchor = time.perf_counter()
        k = 0
        try:
            while not self._stop.is_set():
                instant = anchor + k * self.period
                snap = c.latest                 # the robot at this instant
                datagram = None
                if snap.streaming and not self.dropped:
                    self._seq += 1
                    datagram = encode_robot(snap, self._seq)
                publish = instant + self.publish_s
                sleep_until(publish)
                if datagram is not None:
                    if self.delay is None:
                        self._send(datagram, publish)
                    else:
                        self.delay.push(publish, datagram)
                self._drain()
                snap = c.tick()
                if self.on_cycle is not None:
                    self.on_cycle(snap)
                k += 1
                nxt = anchor + k * self.period
                if self.delay is not None:
                    self._send_delayed(nxt)
                late = time.perf_counter() - nxt
                if late > self.period:          # the next cycle's instant has passed too: pause, never race
                    self.stalls += 1
                    self.stalled_s += late
                    anchor, k = time.perf_counter(), 0
                    continue
                sleep_until(nxt)
        except BaseException as e:              # keep the process up so the failure can be reported
            self.error = e
            import traceback
            traceback.print_exc()

    def _send_delayed(self, until: float) -> None:
        """Send what the delay line has due before `until` (the next cycle's instant), each at its time."""
        while True:
            due = self.delay.next_due()
            if due is None or due >= until:
                return
            sleep_until(due)
            for d in self.delay.pop_due(due):
                self._send(d, due)

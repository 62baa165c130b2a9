"""The real UR5e over RTDE (`ur-rtde` 1.6.5): `ur5e.rtde` arm and `gripper.ur_io` gripper.

The loop's clock is the robot's own `timestamp`: a cycle starts when the controller has published the sample for
that instant, so release timing is done against the measured state the controller stamped. A sample that does
not change for `stale_after_s` is a lost connection. The driver never reconnects by itself: ur_rtde 1.6.5's
`reconnect()` races its own receive thread, and a throw must not resume on a link that dropped mid-motion —
a new session constructs fresh interfaces instead.
"""
from __future__ import annotations

import ctypes
import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from drivers.base import (Arm, BackendUnavailable, Clock, ConnectionLost, DeviceError, EmergencyStop, Gripper,
                          GripperState, JointLimits, JointState, ProgramStopped, ProtectiveStop, RobotModel,
                          SetpointRejected)
from drivers.ur5e.probe import controller_answers


ROBOT_MODE_RUNNING = 7                      # RTDE robot_mode: powered, brakes released
SAFETY_MODES_OK = (1, 2)                    # RTDE safety_mode: normal, reduced


def _import(name: str):
    try:
        return __import__(name)
    except ImportError as e:
        raise BackendUnavailable(f"the ur5e.rtde backend needs ur-rtde: pip install ur-rtde==1.6.5 ({e})") from e


def _never_destroy(iface) -> None:
    """Keep a ur_rtde interface forever: one reference the driver never releases, so its C++ destructor never
    runs. ur_rtde 1.6.5's RTDEIOInterface destructor writes to the controller and, once the controller is gone,
    throws out of the destructor: std::terminate aborts the whole process (even after disconnect() failed).
    An IO interface can outlive its controller anywhere (a traceback, an aborted session, interpreter exit), so
    it is always kept; the control and receive interfaces are kept when their link was lost (their destructors
    block on it). disconnect() still closes a socket while the link is up; what is kept is a few hundred bytes
    per connection."""
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(iface))


@dataclass(frozen=True)
class RtdeConfig:
    host: str
    period_s: float = 0.002
    lookahead_s: float = 0.1        # servoJ lookahead (0.03–0.2): smoothing against lag
    gain: float = 300.0             # servoJ proportional gain (100–2000)
    stop_deceleration: float = 4.0  # rad/s² for servoStop / stopJ
    watchdog_hz: float = 10.0       # during a stream, the program stops the arm if it goes silent for 1/f s
    # no fresh robot sample for this long = connection lost: noticed within 100 ms of the last fresh sample
    # with room for the poll that sees it, yet 40 samples: longer than the emulator's worst stalls (70 ms seen)
    stale_after_s: float = 0.08
    upper_range_registers: bool = False


class Link(Protocol):
    """Where a RobotClock reads the robot's time (RtdeArm: ur_rtde's receive interface), and how it says the
    link is gone."""

    host: str
    stale_after_s: float

    def timestamp(self) -> float: ...

    def connected(self) -> bool: ...

    def link_lost(self, why: str) -> ConnectionLost:
        """Mark the link lost (no more calls that would wait on it); the error to raise."""


class RobotClock(Clock):
    """The controller's `timestamp`. Waiting polls until the robot has published the sample for `t`.

    How it polls. ur_rtde offers no way to block until a sample arrives, so `wait_until` polls
    `getTimestamp()`. Samples arrive every period, so the next one is due one period after the last one
    arrived. Far from that instant the wait sleeps `POLL_S` between polls; from `SPIN_S` before it until
    `SPIN_LATE_S` after it, it polls without sleeping, so the cycle starts within microseconds of the sample's
    arrival instead of up to one sleep later (a `time.sleep(1e-4)` takes 130–190 µs on the 2-core VM). A
    sample later than that is a missed cycle anyway and is waited for by sleeping again, so a stalled
    controller costs no CPU. The spin costs about `SPIN_S` of CPU per cycle (~0.1 core at 500 Hz).

    The arrival instant is estimated from the poll before the one that saw the sample (the earliest it can
    have come), moving later than predicted by at most `DRIFT_S` per sample. Taken from the poll that saw
    it instead, one sample found after a sleep opened the next window a sleep late: the samples after it
    then arrived before their windows and were found a sleep late too (on the emulator, a tenth of
    all cycles started 0.4–0.6 ms after their sample; p90 0.62 → 0.20–0.29 ms with this estimate).

    Under real-time scheduling (`throwctl.control.realtime`) ur_rtde's receive threads run above this one,
    so the spin never holds off the thread that delivers the sample; a controller emulator on the same
    machine belongs on another CPU or above the loop's priority for the same reason.
    """

    POLL_S = 1e-4
    SPIN_S = 2e-4           # spin from this long before a sample is due …
    SPIN_LATE_S = 2e-3      # … until this long after (a sample later than that is a missed cycle anyway)
    DRIFT_S = 5e-5          # how much later than predicted the arrival estimate may move per sample

    def __init__(self, link: "Link"):
        self.link = link
        self.fresh_wall: float | None = None     # host time the robot's timestamp was last seen to move
        self._fresh_ts: float | None = None       # … to this value
        self._arrival: tuple[float, float] | None = None   # (timestamp, earliest host time it can have arrived)

    def now(self) -> float:
        return self.link.timestamp()

    def since_fresh_ms(self) -> float:
        return float("nan") if self.fresh_wall is None else 1e3 * (time.perf_counter() - self.fresh_wall)

    def lateness(self, t: float) -> float:
        # the robot keeps its own time: behind by as much as its clock has passed t
        return max(0.0, self.link.timestamp() - t)

    def wait_until(self, t: float) -> None:
        link = self.link
        stale = link.stale_after_s
        last = link.timestamp()
        seen = time.perf_counter()          # the latest poll: nothing newer than `last` had arrived by then
        if last != self._fresh_ts:                      # it moved on while the loop worked (or a first wait)
            self._fresh_ts, self.fresh_wall = last, seen
            if self._arrival is None:
                self._arrival = (last, seen)
        while last < t - 1e-6:
            t_seen, wall_seen = self._arrival           # the sample for t is due this much later
            due = wall_seen + (t - t_seen)
            if not due - self.SPIN_S <= seen <= due + self.SPIN_LATE_S:
                time.sleep(self.POLL_S)
            ts = link.timestamp()
            now = time.perf_counter()
            if ts != last:
                # It arrived after the previous poll (`seen`), and that is the estimate, not `now`: a sample
                # found only after a sleep would otherwise open the next window a sleep late, the next sample
                # would arrive before it, be found a sleep late too, and so on. Later than predicted, the
                # estimate moves by at most DRIFT_S a sample: one late sample (delivery jitter) does not
                # shift the window off the samples after it; a shift that lasts is followed in a few cycles.
                self._arrival = (ts, min(seen, wall_seen + (ts - t_seen) + self.DRIFT_S))
                last, self._fresh_ts, self.fresh_wall = ts, ts, now
            elif now - self.fresh_wall > stale:
                raise link.link_lost(f"no fresh sample from the robot for {self.since_fresh_ms():.0f} ms "
                                     f"(last timestamp {last:.3f} s)")
            elif not link.connected():
                raise link.link_lost(f"lost the RTDE connection to {link.host}, "
                                     f"{self.since_fresh_ms():.0f} ms after the last fresh sample")
            seen = now


def _native_threads() -> set[int]:
    """Native ids of this process's threads that are not Python threads (Linux; empty elsewhere)."""
    try:
        tids = {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()
    return tids - {t.native_id for t in threading.enumerate()}


class RtdeArm(Arm):
    name = "ur5e.rtde"
    # servoStop/stopJ answer once the arm has braked: from the fastest joint speed (π rad/s) at the rig's 4 rad/s²,
    # 0.8 s plus the servo lag; no answer by then and the link is dead
    STOP_ANSWER_S = 1.5
    BRAKING_WATCHDOG_HZ = 1.0  # the watchdog while servoStop brakes (nothing feeds the stream's 10 Hz meanwhile)
    PROGRAM_START_S = 2.0      # an uploaded program runs within this (tens of ms on the emulator)
    PROBE_TIMEOUT_S = 2.0      # a controller answers its first RTDE and dashboard requests within milliseconds

    def __init__(self, config: RtdeConfig, model: RobotModel):
        self.config = config
        self.period_s = config.period_s
        self.model = model
        self.limits: JointLimits = model.limits
        self.clock = RobotClock(self)
        self.receive = self.control = None
        self._servoing = False
        self.lost = False        # the link dropped: make no more calls that would wait for the controller
        # ur_rtde's own receive threads (created by the interfaces' constructors): the control loop waits on
        # them, so under real-time scheduling they must run above it (throwctl.control.realtime)
        self.helper_threads: tuple[int, ...] = ()

    # ------------------------------------------------------------------ lifetime
    def connect(self) -> None:
        rtde_receive, rtde_control = _import("rtde_receive"), _import("rtde_control")
        c = self.config
        # ur_rtde's constructors would wait forever, deaf to signals, on an address that never answers
        controller_answers(c.host, self.PROBE_TIMEOUT_S)
        before = _native_threads()
        try:
            self.receive = rtde_receive.RTDEReceiveInterface(c.host, 1.0 / c.period_s, [], False,
                                                             c.upper_range_registers)
        except RuntimeError as e:
            raise ConnectionLost(f"cannot connect to the UR controller at {c.host}: {e}") from e
        # a stopped robot is named before the control interface tries (and fails) to start its script on it
        self._check_safety()
        try:
            flags = rtde_control.RTDEControlInterface.FLAG_UPLOAD_SCRIPT
            if c.upper_range_registers:
                flags |= rtde_control.RTDEControlInterface.FLAG_UPPER_RANGE_REGISTERS
            self.control = rtde_control.RTDEControlInterface(c.host, 1.0 / c.period_s, flags)
        except RuntimeError as e:
            raise ConnectionLost(f"cannot connect to the UR controller at {c.host}: {e}") from e
        self.helper_threads = tuple(sorted(_native_threads() - before))
        self._check_safety()

    def disconnect(self) -> None:
        # The session's end ends the program it uploaded: left running, nothing feeds it and the pendant shows
        # a program playing (disconnect() alone leaves it, for a take-over).
        # On a dropped link ur_rtde's disconnect() and its destructors wait on the dead controller: 0.5 s when it
        # is gone, 5 s when it went silent (measured), so the interfaces are left alone, never destroyed.
        if self.control is not None and not self.lost:
            try:
                self.finish_servo()
                self._bounded(self.control.stopScript, "stopScript")
            except RuntimeError:
                pass          # a stopped program or a dead link: nothing left to stop
        for iface in (self.control, self.receive):
            if iface is None:
                continue
            if self.lost:
                _never_destroy(iface)
                continue
            try:
                iface.disconnect()
            except RuntimeError:
                pass
        self.control = self.receive = None
        self.helper_threads = ()      # their ids may be reused by other threads from now on

    # ------------------------------------------------------------------ state
    def _lost(self, why: str) -> ConnectionLost:
        self.lost = True
        return ConnectionLost(why)

    # ------------------------------------------------------------------ the clock's link
    link_lost = _lost

    @property
    def host(self) -> str:
        return self.config.host

    @property
    def stale_after_s(self) -> float:
        return self.config.stale_after_s

    def timestamp(self) -> float:
        if self.receive is None:
            raise ConnectionLost(f"not connected to the UR controller at {self.config.host}")
        return self.receive.getTimestamp()

    def connected(self) -> bool:
        return self.receive is not None and self.receive.isConnected()

    def _check_safety(self) -> None:
        rcv = self.receive
        if not rcv.isConnected():
            self.lost = True
            since = self.clock.since_fresh_ms()
            raise ConnectionLost(f"lost the RTDE connection to {self.config.host}"
                                 + ("" if math.isnan(since) else f", {since:.0f} ms after the last fresh sample"))
        if rcv.isEmergencyStopped():
            raise EmergencyStop("the robot's emergency stop is engaged")
        if rcv.isProtectiveStopped():
            raise ProtectiveStop("the robot is in a protective stop (limit exceeded or collision); "
                                 "unlock it on the pendant or via the dashboard")

    def state(self) -> JointState:
        rcv = self.receive
        self._check_safety()
        return JointState(rcv.getTimestamp(), np.array(rcv.getActualQ()), np.array(rcv.getActualQd()))

    # ------------------------------------------------------------------ motion
    def prepare_servo(self) -> None:
        """Arm the controller's watchdog before a servo stream (the loop calls this before its first cycle).

        `setWatchdog` waits for the controller's answer (4–9 ms against the emulator): here it delays the
        loop's start instead of making its first cycles late. The watchdog watches input_int_register_0,
        which every servoJ package writes, so the stream itself keeps it fed (no kickWatchdog per cycle:
        that was a second RTDE package, and a second loopback send, every 2 ms). `finish_servo` disarms it."""
        if not self._servoing:
            # setWatchdog on a dead link waits for an answer that never comes: see a fresh sample first
            # (a stale or broken link raises ConnectionLost within stale_after_s)
            self.clock.wait_until(self.clock.now() + self.period_s)
            if not self.control.setWatchdog(self.config.watchdog_hz):
                raise self._refused("setWatchdog")
            self._servoing = True

    def servo(self, q, qd, qdd) -> None:
        why = self.limits.check(q, qd)
        if why:
            raise SetpointRejected(f"setpoint refused before sending: {why}")
        if not self._servoing:
            self.prepare_servo()
        c = self.config
        try:
            accepted = self.control.servoJ(list(map(float, q)), 0.0, 0.0, c.period_s, c.lookahead_s, c.gain)
        except RuntimeError as e:     # ur_rtde's own reconnect after a failed send failed too
            raise self._lost(f"lost the RTDE connection to {c.host} (servoJ: {e})") from None
        if not accepted:
            raise self._refused("servoJ")

    def move_to(self, q, speed: float = 0.5) -> None:
        why = self.limits.check(q)
        if why:
            raise SetpointRejected(f"move refused before sending: {why}")
        self.finish_servo()
        # ur_rtde refuses speeds above 3.14 rad/s (a hair under π)
        if not self.control.moveJ(list(map(float, q)), min(3.14, float(speed * math.pi)), 1.4, False):
            raise self._refused("moveJ")

    def finish_servo(self) -> None:
        """End a servo stream (the loop calls this after its last cycle): servoStop, and the watchdog disarmed.
        Armed between streams it would stop the controller's program 1/watchdog_hz after the last setpoint,
        and every command after that (the next throw, a move home) would be refused."""
        if self._servoing:
            self._bounded(self._end_stream, "servoStop")

    def _end_stream(self) -> None:
        # servoStop answers once the arm has braked (tenths of a second from throw speed), and nothing feeds the
        # stream's 10 Hz watchdog meanwhile: BRAKING_WATCHDOG_HZ until then, so a link that dies while the arm
        # brakes still stops the program. A minimum rate of 0 Hz then disarms it (URScript's rtde_set_watchdog;
        # the emulator does the same).
        c = self.control
        if not (c.setWatchdog(self.BRAKING_WATCHDOG_HZ) and c.servoStop(self.config.stop_deceleration)):
            raise self._refused("servoStop")
        self._servoing = False
        if not c.setWatchdog(0.0):
            raise self._refused("setWatchdog")

    def _refused(self, what: str) -> DeviceError:
        """Why the controller refused `what`: an engaged protective or emergency stop (raised), its program not
        running with the link up (ProgramStopped), else the link is taken for lost."""
        self._check_safety()
        if not self.control.isProgramRunning():
            return ProgramStopped(f"the controller refused {what}: its program is not running (stopped on the "
                                  "pendant, or by a protective stop): `resume` in the console, or a new session, "
                                  "uploads it again")
        return self._lost(f"the controller at {self.config.host} did not accept {what}")

    def resume(self) -> str:
        """Upload the controller's program again after it stopped with the link up: only when the operator asks
        (the console's `resume`), never by itself. Refused unless the arm is powered and running and its safety
        is normal or reduced (a safeguard stop, a fault or brakes on are named, as an engaged protective or
        emergency stop is). Says what it did."""
        self._check_safety()            # first: an engaged stop is named even while the program still reads running
        if self.control.isProgramRunning():
            return "the controller's program is running"
        robot, safety = self.receive.getRobotMode(), self.receive.getSafetyMode()
        if robot != ROBOT_MODE_RUNNING or safety not in SAFETY_MODES_OK:
            raise ProgramStopped(f"not restarting the controller's program: robot mode {robot}, safety mode "
                                 f"{safety} (needs {ROBOT_MODE_RUNNING}, running, and {SAFETY_MODES_OK[0]} or "
                                 f"{SAFETY_MODES_OK[1]}, normal or reduced): see the pendant")
        if not self.control.reuploadScript():
            raise ProgramStopped("the controller did not take the program: see the pendant (Remote mode?)")
        deadline = time.monotonic() + self.PROGRAM_START_S
        while not self.control.isProgramRunning():
            if time.monotonic() > deadline:
                raise ProgramStopped(f"the uploaded program was not running after {self.PROGRAM_START_S:g} s: "
                                     "see the pendant")
            time.sleep(0.01)
        return "uploaded the controller's program again: it is running"

    def _bounded(self, command: Callable[[], object], what: str) -> object:
        """`command()`, a ur_rtde call that waits for the controller's answer: milliseconds on a live link (a
        stop: until the arm has braked) and, on a link that died unnoticed, minutes, deaf to Ctrl-C. It runs on
        a thread of its own (the call releases the GIL) and is given STOP_ANSWER_S; without an answer the link
        counts as lost (ConnectionLost) and the controller's watchdog stops the program."""
        result: list = []
        answered = threading.Event()

        def run() -> None:
            try:
                result.append(command())
            except BaseException as e:       # handed to the caller's thread
                result.append(e)
            answered.set()

        threading.Thread(target=run, name="throwctl-rtde-" + what, daemon=True).start()
        if not answered.wait(self.STOP_ANSWER_S):
            raise self._lost(f"the controller at {self.config.host} did not answer {what} within "
                             f"{self.STOP_ANSWER_S:g} s")
        if isinstance(result[0], BaseException):
            raise result[0]
        return result[0]

    def stop(self) -> None:
        """Stop the arm; never raises, and waits at most STOP_ANSWER_S (`_bounded`): a stream ends as
        `finish_servo` ends it, a move with stopJ."""
        if self.control is None or self.lost or not self.control.isConnected():
            return           # nothing to tell: the controller's watchdog stops the program on a dead link
        try:
            if self._servoing:
                self.finish_servo()
            else:
                self._bounded(lambda: self.control.stopJ(self.config.stop_deceleration, False), "stopJ")
        except RuntimeError:
            pass             # said by whatever comes next; a link that did not answer counts as lost now


class UrIoGripper(Gripper):
    """A gripper wired to one of the controller's digital outputs (tool or standard), opened by a level."""

    name = "gripper.ur_io"

    def __init__(self, host: str, output: str, open_level: bool, arm: RtdeArm,
                 upper_range_registers: bool = False):
        bank, pin = output.split(":")
        self.bank, self.pin, self.open_level = bank, int(pin), open_level
        self.arm = arm
        self.host, self.upper = host, upper_range_registers
        self.io = None
        self._t_command: float | None = None
        self._holding = True

    def connect(self) -> None:
        """Open the IO interface now: its constructor blocks (holding the GIL) far longer than a control
        period, so it must never happen in the middle of a throw. The state is read from the output."""
        rtde_io = _import("rtde_io")
        try:
            self.io = rtde_io.RTDEIOInterface(self.host, False, self.upper)
        except RuntimeError as e:
            raise ConnectionLost(f"cannot open the RTDE IO interface at {self.host}: {e}") from e
        _never_destroy(self.io)
        bits = self.arm.receive.getActualDigitalOutputBits()
        level = bool(bits >> (16 + self.pin if self.bank == "tool" else self.pin) & 1)
        self._holding = level != self.open_level

    def _set(self, level: bool) -> float:
        io = self.io
        try:
            ok = (io.setToolDigitalOut if self.bank == "tool" else io.setStandardDigitalOut)(self.pin, level)
        except RuntimeError as e:       # ur_rtde raises on a dead socket ("write: Broken pipe")
            raise self.arm._lost(f"could not set {self.bank} digital output {self.pin}: the RTDE link to "
                                 f"{self.host} is gone ({e})") from e
        if not ok:
            raise ConnectionLost(f"could not set {self.bank} digital output {self.pin}")
        self._t_command = self.arm.clock.now()
        return self._t_command

    def release(self) -> float:
        self._holding = False
        return self._set(self.open_level)

    def grasp(self) -> float:
        self._holding = True
        return self._set(not self.open_level)

    def state(self) -> GripperState:
        return GripperState(holding=self._holding, t_command=self._t_command)

    def disconnect(self) -> None:
        # RTDEIOInterface.disconnect() sends PAUSE and blocks for the reply: never on a dead link
        if self.io is not None and not self.arm.lost:
            try:
                self.io.disconnect()
            except RuntimeError:
                pass
        self.io = None                  # safe to drop: see _never_destroy

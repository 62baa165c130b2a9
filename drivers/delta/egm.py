"""`delta.egm`: the real delta over ABB EGM (joint mode, 250 Hz) and RWS 1.0 through the genuine
abb-robot-client 0.4.0, and `gripper.egm`: the vacuum cup fired by `RAPIDtoRobot.digVal` in the EGM packet
that carries the motion reference (an RWS write is HTTP, with no timing guarantee).

Why it is built this way:
* The loop's clock is the controller's own (`feedBack.time`, controller uptime): a cycle starts when the
  controller's sample for that instant has arrived, and the release is timed against the controller's
  clock, never the host's. `EgmClock.wait_until` blocks in select() on the EGM socket (no spinning) and
  always reads every queued datagram, keeping the newest (the client returns the oldest first).
* EGM ends its session after `\\CommTimeout` (~1 s) without an `EgmSensor`, and a session spends far longer
  than that planning between runs. So between runs a keeper thread answers every `EgmRobot` with a hold
  reference (the last reference streamed); from `prepare_servo` to `finish_servo` (and during `move_to`) the
  caller's thread owns the socket and the keeper sleeps on an Event. One reader at a time: `_io` is held by
  whoever reads. The keeper never runs during a run, so `helper_threads` stays empty.
* Faults are read from every sample: motors off (`ProtectiveStop`, saying "motors off"), RAPID stopped
  (`ProgramStopped`), no fresh sample for `stale_after_s` (`ConnectionLost`, "no fresh EGM sample … for N ms"),
  noticed within 100 ms of the last fresh sample. After a stop the controller may fall silent; that silence
  is the stop, not a lost link. Nothing reconnects by itself: a new session is a new connection, and a
  stopped RAPID task starts again only through `resume()` (the operator's request).
* qd is differenced from consecutive samples' joints and controller times: `EgmFeedBack` carries no speed.
* Every packet is built here from the client's own `egm_pb2` (its `send_to_robot` cannot set digVal): planned
  joints in degrees (axes the rig does not drive are held at their measured value), the setpoint's speed as
  `speedRef` (deg/s), header seqno +1 per packet and tm = the controller time (ms) of the sample it answers.
* The gripper's digVal rides in the *next* packet: the loop fires the gripper after the cycle's `servo()`, so
  that packet answers the next sample (now + one period; `output_t` is that sample's time once the packet has
  gone). The controller applies it, and the reference beside it, one cycle after that sample: `release()`
  returns that controller time, when the signal changes (now + two periods). Outside a run the keeper's next
  packet carries it and the call waits for it (≤ 4 ms).
* RWS through the client, each request given a timeout (the client passes none: a silent controller would
  block forever). Connect stops a program already running, resets the program pointer and starts the task
  once (`cycle=once`): a session's end then leaves RAPID stopped, to be named, not restarted by itself.
* `stop()` holds the measured position and stops RAPID (the controller then holds the axes); `move_to` is a
  quintic rest-to-rest stream (EGM has no moveJ) from the reference in effect.

Measured against drivers.delta.emulator (MuJoCo plant, both sides SCHED_FIFO, 2-core VM shared with other
runs; tests/integration/test_egm_driver.py): a 5 s 250 Hz Loop run, cycle-start period error p50 0.03–0.1 ms,
p99 0.4–1.9 ms (the emulator's own send jitter: its MuJoCo step overruns its 0.5 ms publish offset at times),
0–2 missed deadlines of 1251, no datagram lost; the measured axes trail the references by 14.2 ms (20 Hz
low-pass + the drive's 4 ms); after `kill -9` of the controller, ConnectionLost 80–82 ms after the last fresh
sample.
"""
from __future__ import annotations

import math
import socket
import threading
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from drivers.base import (Arm, BackendUnavailable, BadMeasurement, Clock, ConnectionLost, DeviceError, Gripper,
                          GripperState, JointLimits, JointState, ProgramStopped, ProtectiveStop, RobotModel,
                          SetpointRejected)

INSTALL = "pip install abb-robot-client==0.4.0"
TASK = "T_ROB1"
FIRST_SAMPLE_S = 3.0         # RAPID start → first EgmRobot (EGMSetupUC, EGMActJoint, EGMRunJoint take time)
RWS_TIMEOUT_S = (2.0, 5.0)   # connect, read: the client sends without a timeout and would wait forever
KEEPER_WAIT_S = 0.02         # the keeper's longest wait for a datagram before it looks at the time
OUTPUT_WAIT_S = 0.2          # a gripper command outside a run: the keeper's next packet carries it
MOVE_ACCEL_RAD_S2 = 10.0     # move_to's peak joint acceleration (a gentle point-to-point move, not a throw)
SETTLE_TOL_RAD = 1e-3
SETTLE_SPEED_RAD_S = 0.02
SETTLE_S = 1.0


class Sdk(NamedTuple):
    EGM: type
    RWS: type
    ABBException: type
    egm_pb2: object
    DecodeError: type
    RequestException: type
    HTTPAdapter: type


def sdk() -> Sdk:
    """The client's modules, imported on first use: a missing SDK matters only to a rig that asks for EGM."""
    try:
        from abb_robot_client._egm_protobuf import egm_pb2
        from abb_robot_client.egm import EGM
        from abb_robot_client.rws import RWS, ABBException
        from google.protobuf.message import DecodeError
        from requests.adapters import HTTPAdapter
        from requests.exceptions import RequestException
    except ImportError as e:
        raise BackendUnavailable(f"the delta.egm backend needs abb-robot-client: {INSTALL} ({e})") from e
    return Sdk(EGM, RWS, ABBException, egm_pb2, DecodeError, RequestException, HTTPAdapter)


@dataclass(frozen=True)
class EgmConfig:
    host: str                                # the controller (RWS)
    rws_port: int = 80
    egm_port: int = 6510                     # this PC's UDP port the controller's UCdevice sends to
    egm_listen: str = "127.0.0.1"            # the interface facing the controller; never 0.0.0.0 by default
    rws_user: str = "Default User"
    rws_password: str = "robotics"
    period_s: float = 0.004
    # no fresh sample for this long = the link is lost: noticed within 100 ms of the last fresh sample with room
    # for the wake-up that sees it, yet 20 EGM periods (the emulator's worst stall seen unloaded: 25 ms)
    stale_after_s: float = 0.08
    task: str = TASK


@dataclass(frozen=True, slots=True)
class Sample:
    """One `EgmRobot`, as the driver keeps it."""
    t: float                  # controller time, s (feedBack.time)
    seqno: int
    q: tuple                  # the driven axes, rad
    qd: tuple                 # rad/s, differenced from the previous sample
    axes_deg: tuple           # every axis the controller reports, deg (the undriven ones are held at these)
    planned_deg: tuple        # the reference in effect (planned.joints), deg
    motors_on: bool
    rapid_running: bool
    digval: bool              # RAPIDfromRobot.digVal: the gripper signal as the controller has it
    wall: float               # host perf_counter when it was read


def _quintic(q0, q1, vmax, amax: float, period: float):
    """A rest-to-rest move q0 → q1 (s = 10τ³ − 15τ⁴ + 6τ⁵): its duration and (t → (q, qd)). Peak speed is
    1.875·Δ/T and peak acceleration 5.774·Δ/T², so T is the least that keeps both within the limits."""
    d = np.asarray(q1, float) - np.asarray(q0, float)
    a = np.abs(d)
    T = max(period, float(np.max(1.875 * a / np.asarray(vmax, float))), float(np.max(np.sqrt(5.774 * a / amax))))

    def at(t: float):
        u = min(max(t / T, 0.0), 1.0)
        s = u * u * u * (10 + u * (-15 + 6 * u))
        sd = 30 * u * u * (1 - u) * (1 - u) / T
        return np.asarray(q0, float) + d * s, d * sd

    return T, at


class EgmClock(Clock):
    """The controller's clock: `now()` is the newest sample's time; waiting blocks on the EGM socket."""

    def __init__(self, arm: "EgmArm"):
        self.arm = arm

    def now(self) -> float:
        return self.arm.sample.t

    def wait_until(self, t: float) -> None:
        self.arm.wait_sample(t)

    def lateness(self, t: float) -> float:
        return max(0.0, self.arm.newest().t - t)

    @property
    def fresh_wall(self) -> float:
        """Host perf_counter of the newest fresh sample."""
        return self.arm.sample.wall


class EgmArm(Arm):
    name = "delta.egm"

    def __init__(self, config: EgmConfig, model: RobotModel):
        self.config = config
        self.period_s = config.period_s
        self.model = model
        self.limits: JointLimits = model.limits
        self.clock = EgmClock(self)
        self.helper_threads = ()
        self.lost = False
        self.connect_note = ""                  # what connect found and did (a program it stopped)
        self._sdk: Sdk | None = None
        self._rws = None
        self._egm = None
        self._addr = None                       # the controller's EGM address (where its datagrams come from)
        self._sample: Sample | None = None
        self._last_seq: int | None = None
        self._seq = 0
        self._hold: tuple = ()                  # what the keeper holds between runs (a reference, rad)
        self._ref: tuple = ()                   # the last reference sent
        self._lost_why = ""
        self._stopped_by_driver = False
        self._servoing = False
        self._io = threading.Lock()             # held by the one thread that reads and writes the socket
        self._owner: int | None = None          # … when that is a caller streaming, not the keeper
        self._keep_go = threading.Event()       # cleared while a caller owns the link
        self._fresh = threading.Condition()     # the keeper's news for waiters that do not own the link
        self._keeper: threading.Thread | None = None
        self._closing = False
        self._out_lock = threading.Lock()
        self._digval: bool | None = None        # for the next packet
        self._output_sent = threading.Event()
        self.output_t: float | None = None      # controller time of the sample the last digVal packet answered
        self.stats = {"received": 0, "stale": 0, "lost": 0, "undecodable": 0, "sent": 0}

    # ------------------------------------------------------------------ lifetime
    def connect(self) -> None:
        """RWS: motors on, the task there, a running program stopped; EGM bound to egm_listen:egm_port; the
        task started from main; the first EgmRobot answered. Nothing moves: the arm holds where it is. After a
        lost link, a fresh connection (nothing of the old one kept)."""
        if self._egm is not None and not self.lost:
            return
        self.disconnect()
        self._sdk = s = sdk()
        c = self.config
        self.lost, self._lost_why, self._closing = False, "", False
        self._sample = self._last_seq = self._digval = None    # a new connection: nothing of the old one
        self._keep_go.clear()
        self._rws = s.RWS(f"http://{c.host}:{c.rws_port}", c.rws_user, c.rws_password)
        self._rws._session.mount("http://", _timeout_adapter(s.HTTPAdapter, RWS_TIMEOUT_S))
        try:
            self._check_motors()
            tasks = self._ask(self._rws.get_tasks, "list the RAPID tasks")
            if c.task not in tasks:
                raise DeviceError(f"the controller at {c.host} has no RAPID task {c.task} (it has "
                                  f"{', '.join(tasks) or 'none'}): load the EGM module into it")
            if self._ask(self._rws.get_execution_state, "read the RAPID state").ctrlexecstate == "running":
                self._ask(self._rws.stop, "stop the RAPID program that was running")
                self.connect_note = "stopped the RAPID program that was running (another client's?)"
            self._open_egm()
            self._take_link()
            try:
                self._start_rapid()
            finally:
                self._give_link()
        except BaseException as e:
            self.lost = self.lost or isinstance(e, ConnectionLost)     # then nothing more is asked of it
            self.disconnect()
            raise
        self._keeper = threading.Thread(target=self._keep, name="throwctl-egm-keeper", daemon=True)
        self._keeper.start()

    def _open_egm(self) -> None:
        """The genuine EGM client on the configured interface only: EGM() binds every interface, so its socket
        is swapped for one bound to egm_listen (its methods use only `socket` and `egm_addr`)."""
        c = self.config
        egm = self._sdk.EGM(port=0)
        egm.socket.close()
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((c.egm_listen, c.egm_port))
        except OSError as e:
            s.close()
            raise DeviceError(f"cannot receive EGM on {c.egm_listen}:{c.egm_port}: {e.strerror or e}") from None
        egm.socket = s
        self._egm = egm

    def disconnect(self) -> None:
        """RAPID stopped (the session ends, the arm holds), the EGM socket closed, RWS logged out. Idempotent;
        on a lost link nothing is asked of the controller."""
        if self._egm is None and self._rws is None:
            return
        self._closing = True
        if self._servoing:                     # (before the join: the keeper may be waiting for the link)
            self._servoing = False
            self._give_link()
        self._keep_go.set()
        if self._keeper is not None and self._keeper is not threading.current_thread():
            self._keeper.join(1.0)
        self._keeper = None
        if self._rws is not None and not self.lost:
            try:
                self._ask(self._rws.stop, "stop RAPID")
            except DeviceError:
                pass                           # already stopped, or gone: nothing left to stop
            self._rws.close()                  # GET /logout (the client swallows its errors)
        if self._egm is not None:
            self._egm.socket.close()
        self._egm = self._rws = None
        with self._fresh:
            self._fresh.notify_all()

    # ------------------------------------------------------------------ RWS
    def _ask(self, call, what: str):
        """An RWS call, its failures named: refused (DeviceError), unreachable (ConnectionLost)."""
        s, c = self._sdk, self.config
        try:
            return call()
        except s.ABBException as e:
            hint = " (check rws_user and rws_password)" if e.code == 401 else ""
            raise DeviceError(f"the controller at {c.host} refused to {what}: {e}{hint}") from None
        except s.RequestException as e:
            raise ConnectionLost(f"cannot reach RWS at {c.host}:{c.rws_port} to {what}: "
                                 f"{type(e).__name__}") from None
        except Exception as e:                 # the client raises bare Exception for a non-JSON HTTP error
            raise DeviceError(f"the controller at {c.host} could not {what}: {e}") from None

    def _check_motors(self) -> None:
        state = self._ask(self._rws.get_controller_state, "read the controller state")
        if state != "motoron":
            raise ProtectiveStop(f"the controller at {self.config.host} has its motors off (state {state}): "
                                 "switch them on (Auto mode: the motors-on button) and try again")

    def _start_rapid(self) -> None:
        """Reset the program pointer, start the task once and wait for EGM to say it runs (the link taken)."""
        rws, c = self._rws, self.config
        self._ask(rws.resetpp, "reset the RAPID program pointer")
        self._ask(lambda: rws.start(cycle="once", tasks=[c.task]), f"start RAPID task {c.task}")
        self._stopped_by_driver = False
        deadline = time.perf_counter() + FIRST_SAMPLE_S
        first = None
        while first is None:
            left = deadline - time.perf_counter()
            if left <= 0:
                if self._sample is None:
                    raise ConnectionLost(
                        f"RAPID started on {c.host}, but no EGM datagram reached {c.egm_listen}:{c.egm_port} within "
                        f"{FIRST_SAMPLE_S:g} s: its UCdevice must send to this address and port, and UDP {c.egm_port} "
                        "must be let in")
                raise ProgramStopped(f"RAPID started on {c.host}, but EGM still reported it stopped after "
                                     f"{FIRST_SAMPLE_S:g} s: see the controller's event log")
            self._poll(left)
            s = self._sample
            if s is not None and s.rapid_running and s.motors_on:
                first = s
        self._hold = self._ref = first.q            # the controller holds where the arm is: so do we
        self._send(first.q, (0.0,) * self.dof)
        while self._sample.t <= first.t:            # the controller's period must be the loop's
            if not self._poll(self.config.stale_after_s):
                break
        s = self._sample
        if s.seqno == first.seqno + 1 and abs((s.t - first.t) - self.period_s) > 5e-4:
            raise DeviceError(f"the controller sends EGM every {(s.t - first.t) * 1e3:.1f} ms, the rig's "
                              f"period_s is {self.period_s * 1e3:g} ms")

    # ------------------------------------------------------------------ the socket
    @property
    def connected(self) -> bool:
        return self._egm is not None and self._sample is not None

    @property
    def sample(self) -> Sample:
        """The newest sample read (the caller's or the keeper's)."""
        s = self._sample
        if s is None:
            raise ConnectionLost(f"not connected to the controller at {self.config.host}")
        return s

    def _lost(self, why: str) -> ConnectionLost:
        if not self.lost:
            self.lost, self._lost_why = True, why
        return ConnectionLost(self._lost_why)

    def _poll(self, timeout: float) -> bool:
        """Read every queued datagram, waiting up to `timeout` for the first; the newest becomes `sample`.
        Whether a fresh one (a later controller time) came."""
        egm, fresh = self._egm, False
        timeout = max(0.0, timeout)            # (select refuses a negative one; a late caller just reads)
        if egm is None:
            raise self._lost(self._lost_why or f"not connected to the controller at {self.config.host}")
        while True:
            try:
                ok, st = egm.receive_from_robot(timeout)
            except self._sdk.DecodeError:
                self.stats["undecodable"] += 1
                timeout = 0.0
                continue
            except (OSError, ValueError) as e:      # the socket closed under us (disconnect) or failed
                raise self._lost(f"the EGM socket on {self.config.egm_listen}:{self.config.egm_port} failed: "
                                 f"{e}") from None
            if not ok:
                return fresh
            timeout = 0.0
            if egm.egm_addr is not None:
                self._addr = egm.egm_addr
            fresh = self._take(st.robot_message) or fresh

    def _take(self, m) -> bool:
        st = self.stats
        st["received"] += 1
        seq = m.header.seqno
        if self._last_seq is not None and seq > self._last_seq + 1:
            st["lost"] += seq - self._last_seq - 1        # datagrams the network or the socket dropped
        self._last_seq = seq
        fb = m.feedBack
        t = fb.time.sec + fb.time.usec * 1e-6 if fb.HasField("time") else m.header.tm * 1e-3
        last = self._sample
        if last is not None and t <= last.t:
            st["stale"] += 1
            return False
        deg = tuple(fb.joints.joints)
        n = self.dof
        if len(deg) < n or not all(map(math.isfinite, deg[:n])):
            raise BadMeasurement(f"the controller reports joints {deg} (deg): the delta needs {n} finite values")
        q = tuple(math.radians(x) for x in deg[:n])
        if last is None:
            qd = (0.0,) * n
        else:
            dt = t - last.t
            qd = tuple((a - b) / dt for a, b in zip(q, last.q))
        pb = self._sdk.egm_pb2
        self._sample = Sample(
            t=t, seqno=seq, q=q, qd=qd, axes_deg=deg, planned_deg=tuple(m.planned.joints.joints),
            motors_on=m.motorState.state == pb.EgmMotorState.MOTORS_ON,
            rapid_running=m.rapidExecState.state == pb.EgmRapidCtrlExecState.RAPID_RUNNING,
            digval=bool(m.RAPIDfromRobot.digVal), wall=time.perf_counter())
        return True

    def _send(self, q, qd) -> None:
        """One EgmSensor: the joint reference (rad → deg), its speed, and a pending digVal (the link taken)."""
        s, pb = self._sample, self._sdk.egm_pb2
        m = pb.EgmSensor()
        self._seq += 1
        m.header.mtype = pb.EgmHeader.MSGTYPE_CORRECTION
        m.header.seqno = self._seq & 0xFFFFFFFF
        m.header.tm = int(round(s.t * 1e3)) & 0xFFFFFFFF
        deg = [math.degrees(x) for x in q]
        m.planned.joints.joints.extend(deg + list(s.axes_deg[len(deg):]))
        m.speedRef.joints.joints.extend([math.degrees(v) for v in qd] + [0.0] * (len(s.axes_deg) - len(deg)))
        with self._out_lock:
            digval, self._digval = self._digval, None
        if digval is not None:
            m.RAPIDtoRobot.digVal = digval
        try:
            self._egm.socket.sendto(m.SerializeToString(), self._addr)
        except OSError as e:
            raise self._lost(f"cannot send EGM to the controller at {self._addr}: {e.strerror or e}") from None
        self.stats["sent"] += 1
        self._ref = tuple(map(float, q))
        if digval is not None:
            self.output_t = s.t
            self._output_sent.set()

    def _take_link(self) -> None:
        self._keep_go.clear()                  # the keeper finishes its cycle and sleeps
        self._io.acquire()
        self._owner = threading.get_ident()

    def _give_link(self) -> None:
        self._owner = None
        self._io.release()
        self._keep_go.set()

    def _keep(self) -> None:
        """Between runs: answer every EgmRobot with the hold reference, so the session outlives planning."""
        was_running = True
        while True:
            self._keep_go.wait()
            if self._closing:
                return
            with self._io:
                if self._closing:
                    return
                if not self._keep_go.is_set():
                    continue
                try:
                    fresh = self._poll(KEEPER_WAIT_S)
                    s = self._sample
                    if fresh and s.rapid_running and s.motors_on:
                        if not was_running:            # a new session: the controller holds where the arm is
                            self._hold = s.q
                        self._send(self._hold, (0.0,) * self.dof)
                    was_running = s.rapid_running
                    if not fresh and s.rapid_running and not self._stopped_by_driver:
                        self._stale(s)
                except DeviceError as e:
                    self._lost(str(e))
                    with self._fresh:
                        self._fresh.notify_all()
                    return
                if fresh:
                    with self._fresh:
                        self._fresh.notify_all()

    def _stale(self, s: Sample) -> None:
        """Raise ConnectionLost when the newest sample is older than stale_after_s (a silent controller)."""
        silent = time.perf_counter() - s.wall
        if silent > self.config.stale_after_s:
            raise self._lost(f"no fresh EGM sample from the controller at {self.config.host} for {silent * 1e3:.0f} "
                             f"ms (last controller time {s.t:.3f} s)")

    def _check(self, s: Sample) -> None:
        """The controller's state as the sample says it: a stop named."""
        if self.lost:
            raise ConnectionLost(self._lost_why)
        if not s.motors_on:
            raise ProtectiveStop(f"the controller at {self.config.host} switched its motors off (controller time "
                                 f"{s.t:.3f} s): a safety stop, the enabling device or the pendant; motors on, "
                                 "then `resume`")
        if not s.rapid_running:
            why = ("by the driver's stop()" if self._stopped_by_driver else
                   "on the controller: the FlexPendant, a RAPID error, or the EGM session's end (\\CommTimeout, "
                   "references out of bounds); see its event log")
            raise ProgramStopped(f"RAPID task {self.config.task} stopped at controller time {s.t:.3f} s {why}: "
                                 "`resume` starts it again")

    def newest(self) -> Sample:
        """The newest sample: read to the end of the socket when this thread owns it."""
        if self._owner == threading.get_ident():
            self._poll(0.0)
        return self.sample

    def wait_sample(self, t: float) -> None:
        """Block until the controller's sample for time t has been read (ConnectionLost, ProgramStopped, or a
        motors-off ProtectiveStop instead). The owner reads the socket; anyone else waits for the keeper."""
        if self._owner == threading.get_ident():
            self._poll(0.0)
            while True:
                s = self._sample
                self._check(s)
                if s.t >= t - 1e-6:
                    return
                self._stale(s)
                self._poll(s.wall + self.config.stale_after_s - time.perf_counter())
        with self._fresh:
            while True:
                s = self.sample
                self._check(s)
                if s.t >= t - 1e-6:
                    return
                self._stale(s)
                self._fresh.wait(max(1e-4, s.wall + self.config.stale_after_s - time.perf_counter()))

    # ------------------------------------------------------------------ state
    def state(self) -> JointState:
        s = self.sample
        self._check(s)
        return JointState(s.t, np.array(s.q), np.array(s.qd))

    def state_into(self, q: np.ndarray, qd: np.ndarray) -> JointState:
        s = self.sample
        self._check(s)
        q[:] = s.q
        qd[:] = s.qd
        return JointState(s.t, q, qd)

    # ------------------------------------------------------------------ motion
    def prepare_servo(self) -> None:
        """Take the link from the keeper and see a fresh, running sample before the first setpoint."""
        if self._servoing:
            return
        if self.lost:
            raise ConnectionLost(self._lost_why)
        self._take_link()
        try:
            self.wait_sample(self.sample.t + self.period_s)
        except BaseException:
            self._give_link()
            raise
        self._servoing = True

    def servo(self, q, qd, qdd) -> None:
        why = self.limits.check(q, qd)
        if why:
            raise SetpointRejected(f"setpoint refused before sending: {why}")
        if not self._servoing:
            self.prepare_servo()
        if self.lost:
            raise ConnectionLost(self._lost_why)
        self._send(q, qd)

    def finish_servo(self) -> None:
        """End the stream: a digVal asked for in the last cycle goes in the next packet; the keeper then holds
        the last reference."""
        if not self._servoing:
            return
        try:
            if self._digval is not None and not self.lost:
                self.wait_sample(self.sample.t + self.period_s)
                self._send(self._ref, (0.0,) * self.dof)
        finally:
            self._servoing = False
            self._hold = self._ref
            self._give_link()

    def move_to(self, q, speed: float = 0.5) -> None:
        """Rest to rest from the reference in effect to q, streamed on the controller's clock (EGM has no moveJ):
        a quintic at `speed` × the joint speed limits and MOVE_ACCEL_RAD_S2, then held until the arm has
        settled there (SETTLE_S at most). The arm is stopped if anything fails on the way."""
        target = tuple(map(float, q))
        why = self.limits.check(target)
        if why:
            raise SetpointRejected(f"move refused before sending: {why}")
        if not 0.0 < speed <= 1.0:
            raise ValueError(f"speed is a fraction of the joint speed limits (0, 1], got {speed}")
        self.finish_servo()
        if self.lost:
            raise ConnectionLost(self._lost_why)
        zero = (0.0,) * self.dof
        self._take_link()
        self._servoing = True                      # (so stop() gives the link back)
        try:
            self.wait_sample(self.sample.t + self.period_s)
            duration, at = _quintic(self._hold, target, self.limits.velocity * speed, MOVE_ACCEL_RAD_S2,
                                    self.period_s)
            t0 = self.sample.t
            while True:                             # each sample answered with the move at its instant
                self.wait_sample(self.sample.t + self.period_s)
                tm = self.sample.t - t0
                if tm >= duration:
                    break
                self._send(*at(tm))
            deadline = self.sample.t + SETTLE_S
            while True:
                s = self.sample
                err = max(abs(a - b) for a, b in zip(s.q, target))
                if err < SETTLE_TOL_RAD and max(map(abs, s.qd)) < SETTLE_SPEED_RAD_S:
                    break
                if s.t > deadline:
                    raise DeviceError(f"the arm did not settle at the move's target within {SETTLE_S:g} s "
                                      f"({err * 1e3:.1f} mrad off)")
                self.wait_sample(s.t + self.period_s)
                self._send(target, zero)
            self._hold = target
        except BaseException:
            self.stop()
            raise
        finally:
            if self._servoing:
                self._servoing = False
                self._give_link()

    def stop(self) -> None:
        """Hold the measured position and stop the RAPID task (the session ends, the controller holds the axes).
        Never raises; on a lost link nothing is sent."""
        try:
            s = self._sample
            if s is None or self._egm is None:
                return
            self._hold = s.q
            if self.lost:
                return
            if s.rapid_running:
                if self._owner == threading.get_ident():
                    self._send(s.q, (0.0,) * self.dof)
                self._stopped_by_driver = True     # (a stop the controller made keeps its own name)
            self._ask(self._rws.stop, "stop RAPID")
        except Exception:
            pass                    # said by whatever comes next (the fault that made the caller stop)
        finally:
            if self._servoing and self._owner == threading.get_ident():
                self._servoing = False
                self._give_link()

    def resume(self) -> str:
        """Start the RAPID task again after a stop with the link up (the operator's request, never by itself)."""
        if self.lost:
            raise ConnectionLost(self._lost_why)
        s = self.sample
        if s.rapid_running and s.motors_on:
            return "RAPID is running"
        self._check_motors()
        self._take_link()
        try:
            self._start_rapid()
        finally:
            self._give_link()
        return f"started RAPID task {self.config.task} again from main: EGM streams, the arm holds where it is"

    # ------------------------------------------------------------------ the gripper's signal
    def set_output(self, level: bool) -> float:
        """digVal = level in the next EgmSensor, with that packet's motion reference; returns the controller time
        the controller applies it, one period after the sample that packet answers (streaming: the next sample,
        so now + two periods; otherwise the keeper's next packet, waited for)."""
        s = self.sample
        self._check(s)
        with self._out_lock:
            self._digval = bool(level)
            self._output_sent.clear()
        if self._owner == threading.get_ident():
            return s.t + 2 * self.period_s
        if not self._output_sent.wait(OUTPUT_WAIT_S):
            self._check(self.sample)
            raise DeviceError(f"no EGM packet carried the gripper signal within {OUTPUT_WAIT_S * 1e3:.0f} ms")
        return self.output_t + self.period_s


def probe(config: EgmConfig) -> dict:
    """What RWS says of the controller, without starting anything (for `throwctl doctor`): `rws` None when it
    answered, else why not; then `robotware`, `ctrlstate`, `tasks` (name → excstate), `execution`, and
    `egm_port` None when egm_listen:egm_port can be bound here, else why not. Whether the controller's EGM
    reaches that port shows only with RAPID running: `EgmArm.connect()` then `disconnect()`."""
    s, c = sdk(), config
    out: dict = {"rws": None}
    rws = s.RWS(f"http://{c.host}:{c.rws_port}", c.rws_user, c.rws_password)
    rws._session.mount("http://", _timeout_adapter(s.HTTPAdapter, RWS_TIMEOUT_S))
    try:
        system = rws._do_get("rw/system")["_embedded"]["_state"][0]     # (the client has no call for it)
        out["robotware"] = system.get("rwversionname") or system.get("rwversion")
        out["ctrlstate"] = rws.get_controller_state()
        out["tasks"] = {name: t.excstate for name, t in rws.get_tasks().items()}
        out["execution"] = rws.get_execution_state().ctrlexecstate
    except (s.ABBException, s.RequestException, KeyError, IndexError, TypeError) as e:
        out["rws"] = f"{type(e).__name__}: {e}"
    finally:
        rws.close()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind((c.egm_listen, c.egm_port))
            out["egm_port"] = None
        except OSError as e:
            out["egm_port"] = f"cannot bind {c.egm_listen}:{c.egm_port}: {e.strerror or e}"
    return out


def _timeout_adapter(base: type, timeout):
    """A requests transport adapter that gives every request a timeout (the client passes none)."""

    class TimeoutAdapter(base):
        def send(self, request, **kwargs):
            if kwargs.get("timeout") is None:
                kwargs["timeout"] = timeout
            return super().send(request, **kwargs)

    return TimeoutAdapter()


class EgmGripper(Gripper):
    """The vacuum cup on the controller's `\\DIFromSensor` input, set from the EGM packet's digVal."""

    name = "gripper.egm"

    def __init__(self, arm: EgmArm, open_level: bool = True):
        self.arm = arm
        self.open_level = bool(open_level)
        self._holding = True
        self._t_command: float | None = None

    def connect(self) -> None:
        """The cup's state as the controller reports its signal (the arm connects the link)."""
        if self.arm.connected:
            self._holding = self.arm.sample.digval != self.open_level

    def release(self) -> float:
        self._t_command = self.arm.set_output(self.open_level)
        self._holding = False
        return self._t_command

    def grasp(self) -> float:
        self._t_command = self.arm.set_output(not self.open_level)
        self._holding = True
        return self._t_command

    def state(self) -> GripperState:
        return GripperState(holding=self._holding, t_command=self._t_command)

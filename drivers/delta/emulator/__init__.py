"""A protocol-level ABB IRC5 controller emulator (EGM + RWS 1.0) that the genuine abb-robot-client 0.4.0 drives.

    python -m drivers.delta.emulator --host 127.0.0.x [--pc-host ADDR] [--egm-port 6510] [--rws-port 8080]
           [--plant sim|lowpass] [--rig FILE] [--comm-timeout S] [--axes 3|4] [--cutoff-hz 20]
           [--gripper-signal diGripper] [--drop-at T] [--stop-at T] [--latency-ms X] [--realtime PRIORITY] [--cpu N]

serves RWS 1.0 over HTTP on host:rws-port and, from the first RAPID start on, sends an `EgmRobot` every 4 ms
to pc-host:egm-port (the PC's EGM port, default 6510; pc-host defaults to the emulator's own address), from a
UDP socket on host and an ephemeral port. It prints "emulating ABB IRC5 on <host> (RWS port <p>, EGM to
<pc-host>:<egm-port>)" to stderr once it listens, runs until SIGINT/SIGTERM, then prints one line of EGM
statistics. Everything listens on the given address only. RWS port: a real controller (and RobotStudio)
serves RWS on 80, but a port below 1024 needs root or CAP_NET_BIND_SERVICE, which a developer's account does
not have, so the default is 8080 (the usual unprivileged HTTP port); `--rws-port 80` works where permitted.

The robot is a `Plant` (`plant.py`: `joints()` rad, `step(dt)`, `set_reference(q)`, `set_output(value)`,
`cartesian()`); the built-in one is `LowPassPlant`, the controller's 20 Hz `\\LpFilter` with clamped joint
limits and no dynamics. The emulator imports neither MuJoCo nor throwctl: a MuJoCo delta is plugged in by
passing `plant=` to `run`/`Emulator`. The command line does that by default when MuJoCo is installed
(`--plant sim`: `sim_plant.SimPlant`, the delta of the `--rig` file's cell or of the built-in delta cell,
behind the same 20 Hz low-pass; it prints each release and landing on stderr as JSON, the emulator's truth);
`--plant lowpass` is the built-in stand-in (`--axes` applies to it only; the sim plant's axes are the rig's).

Modules: `controller` (RAPID task, motors, EGM session, signals), `egm` (the UDP side and the 4 ms cycle
thread that paces everything), `rws` (the HTTP server), `plant`, `faults`.

What a driver author must know (measured against abb-robot-client 0.4.0 and this emulator):
* Bind your `EGM` to loopback: `EGM(port)` binds 0.0.0.0; construct `EGM(port=0)`, close its socket and put
  a UDP socket bound to (pc-host, port) in `egm.socket` before the first receive (its methods use only
  `self.socket` and `self.egm_addr`).
* Nothing arrives before RWS `start()`. Then one `EgmRobot` every 4 ms of controller time: header.seqno +1 per
  datagram (from 1), header.tm = controller time in ms, feedBack.time = the same as sec/usec (controller
  uptime, 0 at emulator start); time releases against these, never the host clock. Six joints in degrees
  (axes a 3- or 4-axis delta lacks are 0); cartesian in mm, quaternion [w, x, y, z] (the origin unless the
  plant knows its kinematics). `planned.joints` is the reference in effect.
* `receive_from_robot` returns one datagram per call, oldest first: read with timeout 0 until it returns False
  to get the newest state, or you fall behind by one period per missed call.
* Each cycle sends, then moves: its datagram, the robot as it stands at the cycle's instant, leaves 0.5 ms after
  it (`egm.PUBLISH_S`), whatever the plant's step takes. Joint references (`send_to_robot(deg)`, at least the
  robot's axis count, extra values ignored; Cartesian references keep the session alive but move nothing:
  joint mode) that arrive before the next datagram has left — 4 ms to reply — drive the next cycle's step, the
  newest winning; the datagram after it shows them in `planned` and the motion they caused. The measured axes
  trail a streamed reference by 14.1 ms (the one period a reply waits for its step, plus the 20 Hz filter's
  10.1 ms); the manual says 10–20 ms, RobotStudio users measured 16 ms.
* The gripper: `send_to_robot` cannot set `RAPIDtoRobot.digVal`; build the `EgmSensor` from
  `abb_robot_client._egm_protobuf.egm_pb2` (the client does not export it at the package's top level) and
  `sendto(…, egm.egm_addr)` on its socket. digVal sets diGripper (visible in RWS `get_digital_io`) and
  reaches the plant in the same cycle as that packet's reference; the next datagram's `RAPIDfromRobot.digVal`
  echoes it. Packets without digVal leave the signal alone. Outside a session digVal is ignored.
* The session ends — RAPID stopped, `rapid_running` False, mciState STOPPED, the axes hold — on RWS `stop()`,
  motors off, `--stop-at`, or no valid EgmSensor for `--comm-timeout` s (default 1 s, from the session start
  on). The stream goes on reporting the stopped state, so a driver can name the stop instead of timing out.
  `start()` again begins a new session. Refused with ABBException 400 while running or with motors off
  (the emulator's choice, not measured on a controller; `stop()` while stopped is accepted).
* `--stop-at T`: the first datagram after T says RAPID stopped. `--drop-at T`: no datagram from T on; the EGM
  socket and the RWS listener and connections close; `receive_from_robot(timeout)` returns (False, None) and
  RWS calls raise requests' ConnectionError. `--latency-ms X`: every EgmRobot leaves X ms late (a reference's
  echo in `planned` took 24 ms with X = 20).
* RWS answers 401 (digest challenge) first; requests then sends the digest header unasked. Errors raise
  `ABBException(msg, code)` with code = the HTTP status here (a real IRC5 sends its own codes: match the
  status class or the message, not the number).
  `set_digital_io` is HTTP and untimed: never time a release with it. Here a call through the client takes
  1.4–5 ms (median; up to 14 ms under load); a real controller's are reported at hundreds of ms.
* Cadence (2-core VM shared with other test runs, 10 s at 250 Hz, a client streaming references, kernel
  receive timestamps at the client's socket): with `--realtime 60` the period error is p50 0.003 ms,
  p99 0.014–0.03 ms (max 0.04 ms; 3.4 ms once when pinned to CPU 0); under normal scheduling on the loaded machine p50 0.005–0.05 ms,
  p99 3.3–3.6 ms, once a 25 ms stall (the schedule re-anchors; no catch-up burst). Do not pin it (`--cpu`)
  to a CPU where another SCHED_FIFO process of the same priority works (the UR emulators' tests pin theirs to
  CPU 0): FIFO peers never preempt each other and this one lost 90 ms at a time there. Cost: ~11 % of a core.
"""
from __future__ import annotations

import signal
import sys
import threading

from drivers.delta.emulator.controller import Controller, ControllerError
from drivers.delta.emulator.egm import PERIOD_S, EgmServer
from drivers.delta.emulator.faults import Faults
from drivers.delta.emulator.plant import LowPassPlant, Plant
from drivers.delta.emulator.rws import RwsServer
from drivers.delta.emulator.truth_stream import TruthStream
from drivers.emulation import realtime_scheduling

__all__ = ["Controller", "ControllerError", "Emulator", "Faults", "LowPassPlant", "Plant", "run",
           "DEFAULT_EGM_PORT", "DEFAULT_RWS_PORT"]

DEFAULT_EGM_PORT = 6510
DEFAULT_RWS_PORT = 8080         # a controller serves RWS on 80; ports below 1024 need root/CAP_NET_BIND_SERVICE


class Emulator:
    """Controller + EGM cycle + RWS server; `start()` binds and runs, `stop()` tears down."""

    def __init__(self, host: str, *, plant: Plant | None = None, pc_host: str | None = None,
                 egm_port: int = DEFAULT_EGM_PORT, rws_port: int = DEFAULT_RWS_PORT, comm_timeout_s: float = 1.0,
                 faults: Faults | None = None, gripper_signal: str = "diGripper", users: dict | None = None,
                 period_s: float = PERIOD_S, log=None):
        self.host = host
        self.pc_host = pc_host or host
        self.egm_port = int(egm_port)
        self.faults = faults or Faults()
        self.controller = Controller(plant if plant is not None else LowPassPlant(), period_s=period_s,
                                     comm_timeout_s=comm_timeout_s, gripper_signal=gripper_signal, log=log)
        self.egm = EgmServer(self.controller, host, (self.pc_host, self.egm_port), self.faults,
                             on_cycle=self._on_cycle, period_s=period_s)
        truth = self.controller.truth
        self.truth_stream = None if truth is None else TruthStream(truth, host)
        self.rws = RwsServer(self.controller, host, rws_port, users, truth_stream=self.truth_stream)
        self._stopped_at = False
        self._dropped = False

    def _on_cycle(self, snap) -> None:
        if self.truth_stream is not None and not self._dropped:
            self.truth_stream.on_cycle()
        f = self.faults
        if f.stop_at_s is not None and not self._stopped_at and snap.t >= f.stop_at_s:
            self._stopped_at = True
            self.controller.rapid_stop(f"--stop-at {f.stop_at_s:g} s fault")
        if f.drop_at_s is not None and not self._dropped and snap.t >= f.drop_at_s:
            self._dropped = True
            self.egm.drop()
            threading.Thread(target=self.rws.drop, name="drop", daemon=True).start()

    @property
    def ready_line(self) -> str:
        return (f"emulating ABB IRC5 on {self.host} (RWS port {self.rws.port}, "
                f"EGM to {self.pc_host}:{self.egm_port})")

    def stats_line(self) -> str:
        s = self.egm.stats()
        return (f"EGM: sent {s['sent']} EgmRobot ({s['send_errors']} send errors), send offset from the 4 ms grid "
                f"p50 {s['offset_p50_ms']:.3f} ms p99 {s['offset_p99_ms']:.3f} ms max {s['offset_max_ms']:.3f} ms, "
                f"period error p50 {s['period_err_p50_ms']:.3f} ms p99 {s['period_err_p99_ms']:.3f} ms, "
                f"{s['stalls']} stalls ({s['stalled_s'] * 1e3:.1f} ms); EgmSensor received {s['received']}, "
                f"ignored {s['ignored']}, rejected {s['rejected']}; RWS requests {self.rws.requests}")

    def start(self) -> None:
        self.rws.start()
        try:
            self.egm.start()
            if self.truth_stream is not None:
                self.truth_stream.start()
        except OSError:
            self.egm.stop()
            self.rws.stop()
            raise

    def stop(self) -> None:
        self.egm.stop()
        if self.truth_stream is not None:
            self.truth_stream.stop()
        self.rws.stop()


def run(host: str, *, plant: Plant | None = None, pc_host: str | None = None, egm_port: int = DEFAULT_EGM_PORT,
        rws_port: int = DEFAULT_RWS_PORT, comm_timeout_s: float = 1.0, faults: Faults | None = None,
        gripper_signal: str = "diGripper", users: dict | None = None, ready=None,
        realtime_priority: int | None = None, cpu: int | None = None) -> Emulator:
    """Run the emulator in the foreground until SIGINT/SIGTERM (call from the main thread); returns it, stopped.

    `plant`: the robot (default `LowPassPlant()`: three delta axes at 0.5 rad); `ready(emulator)` is called once
    RWS listens and the EGM socket is bound (after the ready line is printed to stderr). Raises OSError when
    the address or port cannot be bound, ValueError on a bad setting."""
    sys.setswitchinterval(5e-4)      # short GIL hand-overs: the cycle thread must not wait 5 ms behind RWS
    if realtime_priority is not None or cpu is not None:
        print(f"emulator: scheduling: {realtime_scheduling(realtime_priority, cpu)}", file=sys.stderr, flush=True)
    emu = Emulator(host, plant=plant, pc_host=pc_host, egm_port=egm_port, rws_port=rws_port,
                   comm_timeout_s=comm_timeout_s, faults=faults, gripper_signal=gripper_signal, users=users)
    done = threading.Event()

    def _stop(signum, frame):
        done.set()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    started = False
    try:
        emu.start()
        started = True
        print(emu.ready_line, file=sys.stderr, flush=True)
        if ready is not None:
            ready(emu)
        while not done.wait(0.5):
            if emu.egm.error is not None:
                break
    finally:
        emu.stop()
        if started:
            print(f"emulator: {emu.stats_line()}", file=sys.stderr, flush=True)
        for s, h in old.items():
            signal.signal(s, h)
    return emu

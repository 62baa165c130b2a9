"""The emulated UR controller: registers, digital outputs, program state, safety, and the ur_rtde command loop.

Everything here runs on the physics thread, one `tick(t)` per 2 ms control cycle. Server threads never touch
the state directly: they `post()` mutations (register writes, a new program, dashboard commands) which the
next tick applies in arrival order, and they read the `Snapshot` the tick publishes.

The program. ur_rtde uploads a URScript program (`def rtde_control(): … end`); we do not interpret URScript.
We read the register offset it carries (0, or 24 with FLAG_UPPER_RANGE_REGISTERS) and run a native copy of
its command loop, one pass per cycle, with the same protocol:
  * `out_int[0]` = 1 ready, 2 done with the command; `out_int[2]` = the async progress word;
  * real-time commands (servoJ 11, speedJ 9, …) are processed every cycle and leave `out_int[0] = 1`;
  * any other command runs once (latched until the client clears `in_int[0]` to 0); a synchronous one
    (moveJ, stopJ, servoStop, speedStop) keeps the loop busy until the motion is over, and only then writes 2 —
    the client's call returns exactly then. "Over" means the commanded profile has ended *and* the servo lag
    of the simulated arm has elapsed, so the measured arm is at the target when moveJ returns;
  * 255 ends the program (runtime_state STOPPED).

Safety. A protective stop (fault injection, `triggerProtectiveStop`, or raised by the controller itself when a
commanded or measured joint leaves its position range or exceeds the joint speed limit π rad/s — measured
speed gets `MEASURED_SPEED_TOLERANCE`) halts the arm at once, sets safety_mode 3 and safety bit 2, and
pauses the program (runtime_state PAUSED). The dashboard's `unlock protective stop` works 5 s after the stop,
like PolyScope; then a fresh upload (a new control interface, or `reuploadScript`) or `play` continues.

Digital outputs: standard bits 0–7, configurable 8–15, tool 16–17, masked writes. One of them drives the
simulated gripper (`gripper_output`, default "tool:0", open when high): an opening edge calls
`world.schedule_release(t)`, a closing edge `world.attach_projectile()`.
"""
from __future__ import annotations

import re
import sys
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from drivers.ur5e import spec
from drivers.ur5e.emulator import kinematics
from drivers.ur5e.emulator.faults import Faults
from drivers.ur5e.emulator.motion import Servo, Speed, Stop, Trapezoid

# --------------------------------------------------------------------------------------------- UR codes
RUNTIME_STOPPED, RUNTIME_PLAYING, RUNTIME_PAUSED = 1, 2, 4
ROBOT_MODE_RUNNING = 7
JOINT_MODE_RUNNING = 253
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP, SAFETY_ROBOT_EMERGENCY_STOP = 1, 3, 7
BIT_NORMAL, BIT_PROTECTIVE, BIT_ROBOT_ESTOP, BIT_ESTOP, BIT_STOPPED_BY_SAFETY = 1, 1 << 2, 1 << 6, 1 << 7, 1 << 10
STATUS_POWER_ON, STATUS_PROGRAM_RUNNING = 1, 2

N_REGISTERS = 48
STALL_LOG = 100
REALTIME_COMMANDS = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})
CMD_STOP_SCRIPT = 255

PROTECTIVE_STOP_DECELERATION = 10.0   # rad/s², the arm's own halt
PROGRAM_STOP_DECELERATION = 4.0       # rad/s², when the program ends while moving (stop script, watchdog)
MEASURED_SPEED_TOLERANCE = 0.03       # measured joint speed may exceed π rad/s by this share (servo overshoot)
UNLOCK_AFTER_S = 5.0                  # PolyScope refuses to unlock a protective stop earlier

_OUTPUT_GROUPS = {"standard": (0, 8), "configurable": (8, 8), "tool": (16, 2)}


def output_bit(name: str) -> int:
    """'tool:0' → 16, 'standard:3' → 3, 'configurable:1' → 9."""
    try:
        group, index = name.split(":")
        first, count = _OUTPUT_GROUPS[group]
        i = int(index)
    except (ValueError, KeyError):
        raise ValueError(f"digital output {name!r}: use standard:0-7, configurable:0-7 or tool:0-1") from None
    if not 0 <= i < count:
        raise ValueError(f"digital output {name!r}: {group} outputs are 0-{count - 1}")
    return first + i


def register_offsets(program: str) -> tuple[int, int]:
    """(int offset, float offset) the client injected into its control script (0 or 24)."""
    def find(kind: str) -> int:
        m = re.search(rf"#\s*{kind} register offset\s*\n?\s*(\d+)", program)
        return int(m.group(1)) if m else 0
    return find("int"), find("float")


class AsyncProgress:
    """The async progress word of the control script (out_int[2]): | op id 24-30 | write count 16-23 |
    running bit 15 | progress 0-14 |; written 0 when an async operation starts, -1 when it ends."""

    def __init__(self):
        self.writes = 0
        self.op_id = 0
        self.value = 0

    def write(self, progress: int) -> int:
        self.writes = self.writes + 1 if self.writes < 127 else 0
        if progress == 0:
            self.op_id = self.op_id + 1 if self.op_id < 127 else 0
        v = self.writes * 65536 + self.op_id * 16777216
        if progress >= 0:
            v += min(progress, 32767) + 32768
        self.value = v
        return v


@dataclass
class Program:
    text: str
    offset_int: int
    offset_float: int
    executing: bool = False            # the script's `executing_cmd` latch
    blocking: object | None = None     # motion a synchronous command waits for
    async_op: object | None = None     # motion of the running async operation (move or stop thread)
    progress: AsyncProgress = field(default_factory=AsyncProgress)
    watchdog_hz: float = 0.0


_TRUTH_KEYS = ("time", "holding", "release_at", "released_t", "landing", "q", "runtime_state", "safety_mode",
               "protective_stop_t", "protective_stop_reason", "program_register_offset", "has_last_program",
               "watchdog_hz", "motion", "digital_output_bits", "tcp_offset", "projectile", "servo_cycles",
               "servo_cycles_without_new_target", "clock_stalls", "clock_stalled_s", "clock_stall_log")


@dataclass(frozen=True)
class Snapshot:
    """What one control cycle published: the RTDE output values, and the cell's ground truth."""

    t: float
    values: dict
    raw_truth: tuple

    @property
    def truth(self) -> dict:
        d = dict(zip(_TRUTH_KEYS, self.raw_truth))
        landing = d["landing"]
        if landing is not None:
            d["landing"] = landing.to_dict()
        if d["projectile"] is not None:
            position, quat = d["projectile"]
            d["projectile"] = {"position": [float(x) for x in position], "orientation_wxyz": [float(x) for x in quat]}
        return d


def _f6(v) -> tuple:
    return tuple(float(x) for x in v)


class Controller:
    _IN_INT_NAMES = [f"input_int_register_{i}" for i in range(N_REGISTERS)]

    def __init__(self, world, *, period_s: float = 0.002, tcp_offset=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                 gripper_output: str = "tool:0", gripper_open_high: bool = True, faults: Faults | None = None,
                 log=None):
        self.world = world
        self.period = period_s
        self.lag = float(getattr(getattr(world, "truth", None), "servo_lag_s", 0.0))
        self.tcp_offset = _f6(tcp_offset)
        self.gripper_bit = output_bit(gripper_output)
        self.gripper_open_high = gripper_open_high
        self.faults = faults or Faults()
        self.log = log or (lambda msg: print(f"emulator: {msg}", file=sys.stderr, flush=True))
        self.q_limit = spec.POSITION_LIMIT_RAD.copy()
        self.qd_limit = spec.VELOCITY_LIMIT_RAD_S.copy()
        self._q_limit, self._qd_limit = self.q_limit.tolist(), self.qd_limit.tolist()

        self._posted: deque = deque()
        self._servo_packets = 0
        # servoJ cycles run, and those in which no new servoJ package had arrived: setpoints the controller missed
        self.servo_cycles = self.servo_cycles_without_new_target = 0
        # times the real-time thread paused the controller clock after a stall of its process, and the time lost
        self.clock_stalls, self.clock_stalled_s = 0, 0.0
        self.clock_stall_log: tuple = ()        # the latest STALL_LOG pauses: (host perf_counter, seconds late)
        self.in_int = [0] * N_REGISTERS
        self.in_double = [0.0] * N_REGISTERS
        self.in_bits = 0                       # input bit registers 0..127
        self.out_int = [0] * N_REGISTERS
        self.out_double = [0.0] * N_REGISTERS
        self.out_bits = 0
        self.digital_out = 0                   # actual_digital_output_bits
        self.analog_out = [0.0, 0.0]
        self.speed_slider = 1.0
        self.payload = 0.0
        self.payload_cog = (0.0, 0.0, 0.0)
        self.last_write: dict[str, float] = {}
        # RTDE values that change only when written (constants, registers); copied into every snapshot
        self._values: dict = dict(_CONSTANT_VALUES)
        for names, regs in ((_OUT_INT, self.out_int), (_OUT_DOUBLE, self.out_double), (_IN_INT, self.in_int),
                            (_IN_DOUBLE, self.in_double)):
            self._values.update(zip(names, regs))

        self.program: Program | None = None
        self.last_program: str | None = None
        self.runtime_state = RUNTIME_STOPPED
        self.safety_mode = SAFETY_NORMAL
        self.protective_stop_t: float | None = None
        self.protective_stop_reason = ""
        self._fault_pstop_done = False
        self._unsupported_seen: set[int] = set()

        t, q, _ = world.arm_state()
        self.cmd_q, self.cmd_qd, self.cmd_qdd = q.copy(), np.zeros(6), np.zeros(6)
        self.motion = None
        self._gripper_open = self._output_says_open()
        if self._gripper_open:
            world.schedule_release(t)
        self._prev_tcp = None
        self._target_pose_cache = None
        self._tcp_cache = None
        self.work_s = 0.0
        self.snapshot = self._snapshot(t)

    # ------------------------------------------------------------------ called from server threads
    def post(self, fn) -> None:
        """Run fn(controller, t) at the start of the next control cycle (deque.append is thread-safe)."""
        self._posted.append(fn)

    def write_inputs(self, values: dict) -> None:
        self.post(lambda c, t: c._apply_inputs(values, t))

    def load_program(self, text: str) -> None:
        self.post(lambda c, t: c._start_program(text, t))

    # ------------------------------------------------------------------ the control cycle
    def clock_stalled(self, wall: float, late_s: float) -> None:
        """The real-time thread paused this controller's clock at host time `wall`, `late_s` behind."""
        self.clock_stalls += 1
        self.clock_stalled_s += late_s
        self.clock_stall_log = (*self.clock_stall_log[-(STALL_LOG - 1):], (wall, late_s))

    def tick(self, t: float) -> Snapshot:
        """One 2 ms cycle at controller time t: apply posts, run the program, command the arm, step physics."""
        w0 = time.perf_counter()
        while self._posted:
            self._posted.popleft()(self, t)
        f = self.faults
        if f.protective_stop_at_s is not None and not self._fault_pstop_done and t >= f.protective_stop_at_s:
            self._fault_pstop_done = True
            self.protective_stop(t, "fault injection")
        self._check_watchdog(t)
        self._update_gripper(t)
        if self.program is not None and self.runtime_state == RUNTIME_PLAYING:
            self._program_pass(t)
        self._finish_async(t)
        self._command_arm(t)
        self.world.step_until(t + self.period)
        t_now = t + self.period
        self._check_measured(t_now)
        self.work_s = time.perf_counter() - w0
        self.snapshot = self._snapshot(t_now)
        return self.snapshot

    # ------------------------------------------------------------------ inputs
    def _apply_inputs(self, values: dict, t: float) -> None:
        cmd_register = self._IN_INT_NAMES[self.program.offset_int if self.program else 0]
        if values.get(cmd_register) == 11:
            self._servo_packets += 1
        for name, v in values.items():
            self.last_write[name] = t
            if name.startswith("input_int_register_"):
                self.in_int[int(name[19:])] = self._values[name] = int(v)
            elif name.startswith("input_double_register_"):
                self.in_double[int(name[22:])] = self._values[name] = float(v)
            elif name.startswith("input_bit_register_"):
                bit = 1 << int(name[19:])
                self.in_bits = (self.in_bits | bit) if v else (self.in_bits & ~bit)
            elif name == "input_bit_registers0_to_31":
                self.in_bits = (self.in_bits & ~0xFFFFFFFF) | int(v)
            elif name == "input_bit_registers32_to_63":
                self.in_bits = (self.in_bits & ~(0xFFFFFFFF << 32)) | (int(v) << 32)
        self._masked(values, "standard_digital_output", 0, 0xFF)
        self._masked(values, "configurable_digital_output", 8, 0xFF)
        self._masked(values, "tool_digital_output", 16, 0x03)
        if int(values.get("speed_slider_mask", 0)) & 1:
            self.speed_slider = min(max(float(values.get("speed_slider_fraction", 1.0)), 0.0), 1.0)
        mask = int(values.get("standard_analog_output_mask", 0))
        for i in range(2):
            if mask & (1 << i) and f"standard_analog_output_{i}" in values:
                self.analog_out[i] = float(values[f"standard_analog_output_{i}"])

    def _masked(self, values: dict, name: str, shift: int, width: int) -> None:
        if f"{name}_mask" not in values or name not in values:
            return
        mask = (int(values[f"{name}_mask"]) & width) << shift
        value = (int(values[name]) & width) << shift
        self.digital_out = (self.digital_out & ~mask) | (value & mask)

    def _output_says_open(self) -> bool:
        high = bool((self.digital_out >> self.gripper_bit) & 1)
        return high if self.gripper_open_high else not high

    def _update_gripper(self, t: float) -> None:
        is_open = self._output_says_open()
        if is_open == self._gripper_open:
            return
        self._gripper_open = is_open
        if is_open:
            self.world.schedule_release(t)
        else:
            self.world.attach_projectile()

    # ------------------------------------------------------------------ program
    def _start_program(self, text: str, t: float) -> None:
        if self.safety_mode != SAFETY_NORMAL:
            self.log("program upload ignored: the robot is in a safety stop")
            return
        oi, of = register_offsets(text)
        self._end_program(t, quiet=True)
        p = Program(text=text, offset_int=oi, offset_float=of)
        self.program, self.last_program = p, text
        self.runtime_state = RUNTIME_PLAYING
        self._out_int(0, 1)
        self._out_int(2, p.progress.write(-1))          # reset_async_progress()
        self.log(f"program started (register offset {oi})")

    def _end_program(self, t: float, quiet: bool = False) -> None:
        if self.program is None:
            return
        self.program = None
        self.runtime_state = RUNTIME_STOPPED
        self._controlled_stop(t, PROGRAM_STOP_DECELERATION)
        if not quiet:
            self.log("program stopped")

    def stop_program(self, t: float) -> None:
        self._end_program(t)

    def play(self, t: float) -> bool:
        if self.safety_mode != SAFETY_NORMAL:
            return False
        if self.program is not None and self.runtime_state == RUNTIME_PAUSED:
            p = self.program
            p.blocking = None
            p.executing = True                  # the interrupted command is not run again
            self.runtime_state = RUNTIME_PLAYING
            self._out_int(0, 1)
            return True
        if self.program is None and self.last_program is not None:
            self._start_program(self.last_program, t)
            return True
        return self.program is not None

    def pause(self, t: float) -> bool:
        if self.program is None or self.runtime_state != RUNTIME_PLAYING:
            return False
        self.runtime_state = RUNTIME_PAUSED
        self._controlled_stop(t, PROGRAM_STOP_DECELERATION)
        return True

    def unlock_protective_stop(self, t: float) -> bool:
        if self.safety_mode != SAFETY_PROTECTIVE_STOP:
            return True
        if t - (self.protective_stop_t or 0.0) < UNLOCK_AFTER_S:
            return False
        self.safety_mode = SAFETY_NORMAL
        self.protective_stop_reason = ""
        return True

    def _out_int(self, i: int, v: int) -> None:
        k = i + (self.program.offset_int if self.program else 0)
        self.out_int[k] = self._values[_OUT_INT[k]] = int(v)

    def _out_double(self, i: int, v: float) -> None:
        k = i + (self.program.offset_float if self.program else 0)
        self.out_double[k] = self._values[_OUT_DOUBLE[k]] = float(v)

    def _program_pass(self, t: float) -> None:
        p = self.program
        if p.blocking is not None:
            if not self._motion_over(p.blocking, t):
                return
            p.blocking = None
            self._out_int(0, 2)                   # signal_done_with_cmd()
            return
        cmd = self.in_int[p.offset_int]
        if cmd in REALTIME_COMMANDS:
            self._process(cmd, t)
            if self.program is p:
                self._out_int(0, 1)               # signal_ready()
        elif cmd == 0:
            p.executing = False
            self._out_int(0, 1)
        elif not p.executing:
            p.executing = True
            self._process(cmd, t)

    def _motion_over(self, motion, t: float) -> bool:
        if motion is not self.motion:
            return True                            # replaced, aborted, or at rest and released
        return motion.finished(t) and t >= motion.t_end + self._settle(motion) - 1e-9

    def _settle(self, motion) -> float:
        """The arm follows the commanded motion one servo lag later (nothing to wait for if it never moved)."""
        return self.lag if motion.duration > 0 else 0.0

    def _finish_async(self, t: float) -> None:
        p = self.program
        if p is None or p.async_op is None:
            return
        if self._motion_over(p.async_op, t):
            p.async_op = None
            self._out_int(2, p.progress.write(-1))

    def _stop_async(self) -> None:
        p = self.program
        if p.async_op is not None:
            p.async_op = None
            self._out_int(2, p.progress.write(-1))

    def _process(self, cmd: int, t: float) -> None:
        p = self.program
        oi, of = p.offset_int, p.offset_float
        n = lambda i: self.in_int[oi + i]                                   # noqa: E731
        d = lambda i: self.in_double[of + i]                                # noqa: E731
        q6 = lambda i: np.array(self.in_double[of + i:of + i + 6], float)   # noqa: E731
        done = True
        if cmd == 1:                                   # moveJ(q, speed, acc, async)
            self._stop_async()
            q = q6(0)
            why = self._position_violation(q)
            if why:
                self.protective_stop(t, f"moveJ target: {why}")
                return
            m = Trapezoid(t, self.cmd_q, q, d(6), d(7))
            self.motion = m
            if n(1) == 1:
                p.async_op = m
                self._out_int(2, p.progress.write(0))
            else:
                p.blocking, done = m, False
        elif cmd == 11:                                # servoJ(q, speed, acc, t, lookahead, gain)
            if not isinstance(self.motion, Servo):
                # the buffer: what the arm has not yet followed (its servo lag), less the one-target lookahead
                self.motion = Servo(t, self.cmd_q, self.period, patience_s=self.lag - 2 * self.period)
            self.motion.update(q6(0), d(8), self._servo_packets)
            self.servo_cycles += 1
            self.servo_cycles_without_new_target += self._servo_packets == 0
            self._servo_packets = 0
        elif cmd == 9:                                 # speedJ(qd, acc, t)
            qd = q6(0)
            if not isinstance(self.motion, Speed):
                self.motion = Speed(t, self.cmd_q, self.cmd_qd, self.period)
            self.motion.update(qd, d(6))
        elif cmd in (15, 16):                          # speedStop(a) / servoStop(a)
            self._stop_async()
            p.blocking, done = self._controlled_stop(t, d(0)), False
        elif cmd in (33, 34):                          # stopL / stopJ(a, async)
            self._stop_async()
            m = self._controlled_stop(t, d(0))
            if n(1) == 1:
                p.async_op = m
                self._out_int(2, p.progress.write(0))
            else:
                p.blocking, done = m, False
        elif cmd == 35:                                # setWatchdog(min frequency)
            p.watchdog_hz = max(d(0), 0.0)
            self.last_write[self._watchdog_name()] = t
        elif cmd == 26:                                # getStepTime
            self._out_double(0, self.period)
        elif cmd == 29:                                # setTcp(pose)
            self.tcp_offset = _f6(q6(0))
        elif cmd == 31:                                # triggerProtectiveStop
            self.protective_stop(t, "triggered by the client")
            return
        elif cmd == 40:                                # getTCPOffset
            for i, v in enumerate(self.tcp_offset):
                self._out_double(i, v)
        elif cmd in (43, 44):                          # getForwardKinematics() / (q, tcp)
            q = self.world.arm_state()[1] if cmd == 43 else q6(0)
            tcp = self.tcp_offset if cmd == 43 else _f6(q6(6))
            for i, v in enumerate(kinematics.tcp_pose(q, tcp)):
                self._out_double(i, v)
        elif cmd == 47:                                # isSteady
            steady = float(np.max(np.abs(self.world.arm_state()[2]))) < 1e-3 and self.motion is None
            self._out_int(1, 1 if steady else 0)
        elif cmd == 17:                                # setPayload(mass, cog)
            self.payload = d(0)
            self.payload_cog = (d(1), d(2), d(3))
        elif cmd == CMD_STOP_SCRIPT:
            self.log("stop script received")
            self._end_program(t)
            return
        elif cmd not in self._unsupported_seen:
            self._unsupported_seen.add(cmd)
            self.log(f"command {cmd} is not emulated: acknowledged without effect")
        if done:
            self._out_int(0, 2)

    def _watchdog_name(self) -> str:
        return f"input_int_register_{self.program.offset_int if self.program else 0}"

    def _check_watchdog(self, t: float) -> None:
        p = self.program
        if p is None or p.watchdog_hz <= 0 or self.runtime_state != RUNTIME_PLAYING:
            return
        last = self.last_write.get(self._watchdog_name(), t)
        if t - last > 1.0 / p.watchdog_hz:
            self.log(f"watchdog: {self._watchdog_name()} not updated for {t - last:.3f} s, program stopped")
            self._end_program(t)

    # ------------------------------------------------------------------ arm
    def _controlled_stop(self, t: float, deceleration: float) -> Stop:
        if isinstance(self.motion, Servo) and self.safety_mode == SAFETY_NORMAL:
            last = self.motion.finish()          # the newest servo target, still moving, is where the stop starts
            if last is not None:
                self._command(t, last)
        m = Stop(t, self.cmd_q, self.cmd_qd, deceleration if deceleration > 0 else PROGRAM_STOP_DECELERATION)
        self.motion = m
        return m

    def _position_violation(self, q) -> str | None:
        for i, (v, lim) in enumerate(zip(q.tolist() if hasattr(q, "tolist") else q, self._q_limit)):
            if not abs(v) <= lim + 1e-9:            # (written so that NaN fails too)
                return f"joint {i + 1} position {v:.3f} rad outside ±{lim:.3f}"
        return None

    def _speed_violation(self, qd, tolerance: float = 0.0) -> str | None:
        for i, (v, lim) in enumerate(zip(qd.tolist() if hasattr(qd, "tolist") else qd, self._qd_limit)):
            if not abs(v) <= lim * (1.0 + tolerance) + 1e-9:
                return f"joint {i + 1} speed {abs(v):.3f} rad/s above {lim:.3f}"
        return None

    def _command_arm(self, t: float) -> None:
        if self.motion is None or self.safety_mode != SAFETY_NORMAL:
            return
        sp = self.motion.setpoint(t)
        if sp is None:
            return
        if self._command(t, sp):
            return
        m = self.motion
        if m.finished(t) and t >= m.t_end + self._settle(m):
            self.motion = None          # at rest on the final setpoint: nothing more to stream

    def _command(self, t: float, sp) -> bool:
        """Send one setpoint (t_sp, q, qd, qdd) to the arm; True when it was refused (protective stop)."""
        t_sp, q, qd, qdd = sp
        why = self._position_violation(q) or self._speed_violation(qd)
        if why:
            self.protective_stop(t, f"commanded {why}")
            return True
        self.cmd_q, self.cmd_qd, self.cmd_qdd = q, qd, qdd
        self.world.push_setpoint(q, qd, qdd, t_sp)
        return False

    def _check_measured(self, t: float) -> None:
        if self.safety_mode != SAFETY_NORMAL:
            return
        _, q, qd = self.world.arm_state()
        why = self._position_violation(q) or self._speed_violation(qd, MEASURED_SPEED_TOLERANCE)
        if why:
            self.protective_stop(t, f"measured {why}")

    def protective_stop(self, t: float, reason: str) -> None:
        """Halt now (the controller's own stop acts without the servo lag), safety bits, pause the program."""
        if self.safety_mode == SAFETY_PROTECTIVE_STOP:
            return
        _, q, qd = self.world.arm_state()
        rest = np.clip(q + qd * np.abs(qd) / (2 * PROTECTIVE_STOP_DECELERATION), -self.q_limit, self.q_limit)
        self.world.hold(rest)
        self.motion = None
        self.cmd_q, self.cmd_qd, self.cmd_qdd = rest, np.zeros(6), np.zeros(6)
        self.safety_mode = SAFETY_PROTECTIVE_STOP
        self.protective_stop_t = t
        self.protective_stop_reason = reason
        if self.program is not None:
            self.program.async_op = None
            self.program.blocking = None
            self.runtime_state = RUNTIME_PAUSED
        self.log(f"protective stop at t={t:.3f} s: {reason}")

    # ------------------------------------------------------------------ outputs
    def _safety_bits(self) -> int:
        if self.safety_mode == SAFETY_NORMAL:
            return BIT_NORMAL
        if self.safety_mode == SAFETY_PROTECTIVE_STOP:
            return BIT_PROTECTIVE | BIT_STOPPED_BY_SAFETY
        return BIT_ROBOT_ESTOP | BIT_ESTOP | BIT_STOPPED_BY_SAFETY

    def _tcp_matrix(self) -> np.ndarray:
        if self._tcp_cache is None or self._tcp_cache[0] != self.tcp_offset:
            self._tcp_cache = (self.tcp_offset, kinematics.pose_to_matrix(self.tcp_offset))
        return self._tcp_cache[1]

    def _tcp_speed(self, t: float, pose: tuple, m: np.ndarray) -> tuple:
        """Finite difference of the TCP pose over the last cycle (linear, and angular from R Rprevᵀ)."""
        prev, self._prev_tcp = self._prev_tcp, (t, pose, m)
        if prev is None or t <= prev[0]:
            return (0.0,) * 6
        dt = t - prev[0]
        p0 = prev[1]
        w = kinematics.matrix_to_rotvec((m[:3, :3] @ prev[2][:3, :3].T).tolist())
        return ((pose[0] - p0[0]) / dt, (pose[1] - p0[1]) / dt, (pose[2] - p0[2]) / dt,
                w[0] / dt, w[1] / dt, w[2] / dt)

    def _snapshot(self, t: float) -> Snapshot:
        w = self.world
        _, q, qd = w.arm_state()
        q_l = q.tolist()
        actual = kinematics.flange(q_l) @ self._tcp_matrix()
        cmd_q = tuple(self.cmd_q.tolist())
        key = (cmd_q, self.tcp_offset)
        if self._target_pose_cache is None or self._target_pose_cache[0] != key:
            target = kinematics.flange(cmd_q) @ self._tcp_matrix()
            self._target_pose_cache = (key, kinematics.matrix_to_pose(target))
        rows = actual.tolist()
        pose = (rows[0][3], rows[1][3], rows[2][3], *kinematics.matrix_to_rotvec(rows))
        playing = self.runtime_state == RUNTIME_PLAYING
        torque = getattr(getattr(w, "data", None), "qfrc_actuator", None)
        r2 = rows[2]
        v = self._values.copy()
        v.update({
            "timestamp": t,
            "target_q": cmd_q, "target_qd": tuple(self.cmd_qd.tolist()), "target_qdd": tuple(self.cmd_qdd.tolist()),
            "actual_q": tuple(q_l), "actual_qd": tuple(qd.tolist()),
            "actual_TCP_pose": pose,
            "actual_TCP_speed": self._tcp_speed(t, pose, actual),
            "target_TCP_pose": self._target_pose_cache[1],
            "actual_current_as_torque": (0.0,) * 6 if torque is None else tuple(torque[:6].tolist()),
            "actual_execution_time": self.work_s * 1e3,
            "safety_mode": self.safety_mode, "safety_status": self.safety_mode,
            "safety_status_bits": self._safety_bits(),
            "robot_status_bits": STATUS_POWER_ON | (STATUS_PROGRAM_RUNNING if playing else 0),
            "runtime_state": self.runtime_state,
            # specific force at rest, in the tool frame (what the tool accelerometer reads)
            "actual_tool_accelerometer": (9.81 * r2[0], 9.81 * r2[1], 9.81 * r2[2]),
            "target_speed_fraction": self.speed_slider,
            "actual_digital_output_bits": self.digital_out,
            "standard_analog_output0": self.analog_out[0], "standard_analog_output1": self.analog_out[1],
            "payload": self.payload, "payload_cog": self.payload_cog,
            "output_bit_registers0_to_31": self.out_bits & 0xFFFFFFFF,
            "output_bit_registers32_to_63": (self.out_bits >> 32) & 0xFFFFFFFF,
            "input_bit_registers0_to_31": self.in_bits & 0xFFFFFFFF,
            "input_bit_registers32_to_63": (self.in_bits >> 32) & 0xFFFFFFFF,
        })
        landing = getattr(w, "landing", None)
        projectile = w.projectile_pose() if hasattr(w, "projectile_pose") else None
        truth = (t, bool(getattr(w, "holding", False)), getattr(w, "release_at", None),
                 getattr(w, "released_t", None), landing, q_l, self.runtime_state, self.safety_mode,
                 self.protective_stop_t, self.protective_stop_reason,
                 None if self.program is None else self.program.offset_int, self.last_program is not None,
                 None if self.program is None else self.program.watchdog_hz,
                 None if self.motion is None else self.motion.kind, self.digital_out, list(self.tcp_offset),
                 projectile, self.servo_cycles, self.servo_cycles_without_new_target, self.clock_stalls,
                 self.clock_stalled_s, self.clock_stall_log)
        return Snapshot(t=t, values=v, raw_truth=truth)


_CONSTANT_VALUES = {
    "joint_temperatures": (30.0,) * 6,
    "robot_mode": ROBOT_MODE_RUNNING,
    "joint_mode": (JOINT_MODE_RUNNING,) * 6,
    "speed_scaling": 1.0,
    "actual_main_voltage": 48.0, "actual_robot_voltage": 48.0, "actual_robot_current": 0.5,
    "actual_joint_voltage": (48.0,) * 6,
    "tool_output_voltage": 24,
}
_OUT_INT = [f"output_int_register_{i}" for i in range(N_REGISTERS)]
_OUT_DOUBLE = [f"output_double_register_{i}" for i in range(N_REGISTERS)]
_IN_INT = [f"input_int_register_{i}" for i in range(N_REGISTERS)]
_IN_DOUBLE = [f"input_double_register_{i}" for i in range(N_REGISTERS)]

"""One operator session: rig → devices → recorder → planner → executor. Runs throws and always cleans up.

Every session that moves or simulates is recorded to one MCAP file. The session's `close()` stops the arm and
closes the recording whatever happened before it. The throws themselves are the executor's
(throwctl.execute); the session numbers them, records their plans and keeps the calibration in force.
"""
from __future__ import annotations

import dataclasses
import itertools
import json
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

from calibration.in_force import InForce, in_force
from drivers.base import DeviceError
from drivers.registry import Devices, open_devices
from throwctl.control.loop import RunRefused
from throwctl.control.realtime import Realtime
from throwctl.execute import Executor, ThrowResult, target_from
from throwctl.paths import make_folder
from throwctl.plan.planner import Timing, planner_for
from throwctl.plan.residual import Residual
from throwctl.perception.messages import image_message
from throwctl.plan.throw import PlanRefused, Target, ThrowPlan
from throwctl.record.metadata import robot_metadata, versions
from throwctl.record.topics import TACTILE_IMAGE_TOPIC
from throwctl.record.writer import Recorder, RecordingError, RecordStats
from throwctl.rig import Rig, parse_rig

if TYPE_CHECKING:
    from throwctl.plan.dart_throw import DartAction
    from throwctl.probe import Probe
    from throwctl.replay import LoggedThrow


def session_path(out_dir: Path, verb: str) -> Path:
    """The first free name for a new session file in `out_dir` (made if needed). Only creating the file takes
    the name: the Recorder does, exclusively, and Session tries the next free name if another session (this
    process or another, started in the same second) took it first."""
    why = make_folder(out_dir)
    if why:
        raise RecordingError(f"cannot create the session folder {out_dir}: {why}")
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    for n in itertools.count():
        path = out_dir / f"{stamp}-{verb}{f'-{n}' if n else ''}.mcap"
        if not path.exists():
            return path
    raise AssertionError("unreachable")


def dart_throw_problem(rig: Rig) -> str | None:
    """Why DartBot's throw cannot run on `rig`, or None: it lets the dart pivot in eased fingers."""
    if not rig.gripper.loosen_at_start:
        return ("DartBot's throw lets the dart pivot in eased fingers: set [gripper] loosen_at_start = true (a "
                "gripper that can ease its grip; gripper.sim can)")
    return None


def residual_of(calibration: InForce) -> Residual | None:
    """The residual model of the record in force, if any, named by its file."""
    r = calibration.residual
    return None if r is None else Residual.from_dict(r.values["model"], str(r.path))


class Session:
    def __init__(self, rig: Rig, *, out_dir: Path | str = "logs", verb: str = "session",
                 seed: int | None = None, profile: bool = False, use_calibration: Path | str | None = None):
        if seed is not None and rig.sim is not None:   # validated like a rig file's (a negative seed is refused)
            data = rig.model_dump()
            data["sim"]["seed"] = seed
            rig = parse_rig(data, "command line")
        self.rig = rig
        self.calibration = in_force(rig, use_calibration=use_calibration)   # latest matching record, else rig file
        self.warnings: list[str] = list(self.calibration.warnings)   # for the CLI to print at start
        self.planner = planner_for(rig, self.calibration.values, residual_of(self.calibration))
        self.devices: Devices = open_devices(rig.device_set())
        meta = {
            "session": {"verb": verb, "rig": rig.name, "started": datetime.now().isoformat(timespec="seconds"),
                        "clock": "sim" if rig.simulated else "robot",
                        "seed": str(rig.sim.seed) if rig.sim else ""},
            "versions": versions(),
            "backends": dict(self.devices.backends),
            "robot": robot_metadata(self.devices.arm.model),
            "calibration": {k: v if isinstance(v, str) else json.dumps(v)
                            for k, v in self.calibration.metadata().items()},
        }
        try:
            self.recorder = self._recorder(Path(out_dir), verb, meta)
        except BaseException:
            self.devices.close()
            raise
        self.profile = profile
        self.executor = self._executor()
        self._t_logged = 0.0
        for text in self.warnings:                     # a missing or mismatched record is said at start
            self.log(text, "warning")
        self.throws: list[ThrowResult] = []
        self._started = 0      # throws begun (their plan recorded): one stopped early keeps its index
        self._closed = False

    def _recorder(self, out_dir: Path, verb: str, meta: dict) -> Recorder:
        """The session's Recorder on a new file of its own (self.path)."""
        rig = self.rig
        while True:
            self.path = session_path(out_dir, verb)
            try:
                return Recorder(self.path, meta, attachments={"rig.toml": rig.to_toml().encode()},
                                robot=self.devices.arm.model)
            except FileExistsError:            # another session took the name since: the next free one
                continue
            except OSError as e:
                raise RecordingError(f"cannot create the session file {self.path}: {e.strerror or e}") from e

    def _executor(self) -> Executor:
        # [arm] realtime: SCHED_FIFO for the loop on a real arm; never for a lock-step sim (CPU-bound, it would
        # starve the machine)
        rig = self.rig
        return Executor(self.devices, rig, camera=self.devices.camera, record=self.recorder.write,
                        realtime=None if rig.simulated else Realtime.for_arm(rig.arm), profile=self.profile)

    def _linked(self) -> None:
        """Before anything that moves: a link that was lost (the controller gone, a cable pulled) is opened
        again, as a new connection (nothing of the old one is reused). Still unreachable: ConnectionLost, and
        the next command tries again."""
        if not self.devices.arm.lost:
            return
        self.log("the link to the arm was lost: connecting again", "warning")
        try:
            self.devices.close()
        except DeviceError:
            pass
        self.devices = open_devices(self.rig.device_set())
        self.executor = self._executor()
        self.log(f"connected again ({self.devices.backends['arm']})")

    # ------------------------------------------------------------------ the record
    def log(self, text: str, level: str = "info") -> None:
        """A line in the session's /log, stamped with the device clock (with a link that is gone: the last time
        it told)."""
        try:
            self._t_logged = self.devices.clock.now()
        except DeviceError:
            pass
        t = self._t_logged
        self.recorder.write("/log", t, {"t": t, "level": level, "text": text})

    def flush(self) -> None:
        """Everything recorded so far in complete chunks of the file (waits for the writer)."""
        self.recorder.flush(wait=True)

    def recorded(self) -> RecordStats:
        return self.recorder.stats()

    def switch_calibration(self, calibration: InForce) -> None:
        """Plan from now on with `calibration` (the record a calibration in this session just wrote)."""
        self.calibration = calibration
        self.planner = planner_for(self.rig, calibration.values, residual_of(calibration))

    # ------------------------------------------------------------------ verbs
    @property
    def next_index(self) -> int:
        """The index the next throw gets (moves before it carry it too)."""
        return self._started

    def _begin(self, t_now: float, message: dict) -> int:
        """Record a throw's plan; the throw has its index from then on, whether it completes or not."""
        index = self._started
        self.recorder.write("/throw/plan", t_now, {"t": t_now, "throw": index, **message})
        self._started += 1
        return index

    def plan(self, target: Target, timing: Timing | None = None, prefer: str | None = None) -> ThrowPlan:
        self._linked()
        return self.planner.plan(target, self.devices.arm.state().q, timing, prefer=prefer)

    def throw(self, target: Target, *, timing: Timing | None = None, prefer: str | None = None,
              keep_states: bool = False) -> ThrowResult:
        """Plan from the arm's state (with `timing` instead of the calibration in force, when given), execute,
        record. `keep_states`: the result's loop holds the throw run's measured states."""
        self._linked()
        t_now = self.devices.clock.now()
        try:
            plan = self.plan(target, timing, prefer)   # refuses before anything moves
        except PlanRefused as e:
            self.log(f"throw {self.next_index} refused: {e}", "error")
            raise
        index = self._begin(t_now, {"plan": plan.to_dict()})
        with self._abort_logged(index):
            return self._done(self.executor.throw(index, target, plan, keep_states=keep_states))

    def dart_throw(self, action: "DartAction", target: Target | None = None) -> ThrowResult:
        """DartBot's throw (throwctl.plan.dart_throw) at the rig's board (or `target`): the dart regrasped by the
        action's height and angle, the base throw turned by its ψ and released at its t, the grip loosened at
        the start. Planned and checked whole before the regrasp; recorded like any throw."""
        self._linked()
        if why := dart_throw_problem(self.rig):
            raise PlanRefused(why)
        target = target if target is not None else target_from(self.rig)
        t_now = self.devices.clock.now()
        try:
            plan = self.planner.dart_throw(target, action)
            start = self._move(plan.sample(0.0)[0], "the move to the base throw's start")
        except PlanRefused as e:
            self.log(f"throw {self.next_index} refused: {e}", "error")
            raise
        index = self._begin(t_now, {"plan": plan.to_dict()})
        with self._abort_logged(index):
            self.executor.regrasp(action.height_m, action.angle_rad, index)
            if start is not None:
                self.executor.move(start, index)
            return self._done(self.executor.throw(index, target, plan))

    def replay(self, logged: "LoggedThrow", rate: float = 1.0) -> ThrowResult:
        """Re-execute a logged throw's commanded setpoints (no re-planning) at `rate`, after easing in from the
        arm's state to the logged start state. Everything is checked against the envelope before it moves."""
        from throwctl.replay import replayed
        self._linked()
        t_now = self.devices.clock.now()
        try:
            motion = replayed(logged, rate, self.planner)
            approach = self._move(logged.q[0], "the ease-in to the logged start state")
        except PlanRefused as e:
            self.log(f"replay refused: {e}", "error")
            raise
        info = {"session": str(logged.source), "throw": logged.index, "rate": rate}
        index = self._begin(t_now, {"plan": logged.plan, "replay": info})
        with self._abort_logged(index):
            if approach is not None:
                self.executor.move(approach, index)
            # the board is this cell's: it holds what lands on it as this rig says
            target = dataclasses.replace(logged.target, sticky=self.rig.target.sticky)
            return self._done(self.executor.throw(index, target, motion, replay=info))

    def probe(self) -> "Probe":
        """The tactile probe (throwctl.probe) for the next throw (the grasp it reveals is that throw's), its moves
        recorded like any, what it measured on `/tactile/probe`."""
        from throwctl.probe import run_probe, tactile_sensor
        self._linked()
        index = self.next_index
        name, _ = tactile_sensor(self.devices)
        with self._abort_logged(index, "the probe"):
            probe = run_probe(self.devices, self.executor, self.planner, index, self.rig.arm.home_q_rad)
        for role, frame in probe.frames():
            self.recorder.write(TACTILE_IMAGE_TOPIC, frame.t, image_message(frame, index, role, frame_id=name))
        t = self.devices.clock.now()
        self.recorder.write("/tactile/probe", t, probe.message(t, index, name))
        self.recorder.flush()
        return probe

    def move_to(self, q, what: str = "the move") -> None:
        """A checked rest-to-rest move (e.g. home) through the loop: recorded, and stopped by Ctrl-C."""
        move = self._move(q, what)
        if move is not None:
            with self._abort_logged(self.next_index, what):
                self.executor.move(move, self.next_index)

    def _move(self, q, what: str):
        self._linked()
        return self.planner.move(self.devices.arm.state().q, q, what)

    def _done(self, result: ThrowResult) -> ThrowResult:
        self.recorder.flush()
        self.throws.append(result)
        return result

    @contextmanager
    def _abort_logged(self, index: int, what: str | None = None):
        """Whatever ends a throw early (Ctrl-C, a fault) stops the arm and is said in the session's record. The
        loop stops the arm itself when it is running; this covers the rest of the throw (capture, holding). A run
        the loop refused before its first setpoint (RunRefused) is logged as refused, with no stop."""
        try:
            yield
        except BaseException as e:
            refused = isinstance(e, RunRefused)         # refused before its first setpoint: nothing to stop
            if not refused:
                try:
                    self.devices.arm.stop()            # idempotent; a driver with a dead link does nothing
                except DeviceError:
                    pass
            try:
                t = self.devices.clock.now()           # ur_rtde keeps its last values on a dead link
            except DeviceError:
                t = 0.0
            why = "interrupted" if isinstance(e, KeyboardInterrupt) else f"{type(e).__name__}: {e}"
            text = f"refused: {e}" if refused else f"aborted, arm stopped: {why}"
            self.recorder.write("/log", t, {"level": "error", "text": f"{what or f'throw {index}'} {text}"})
            raise

    # ------------------------------------------------------------------ lifetime
    def close(self):
        if self._closed:
            return self.stats
        self._closed = True
        try:
            self.devices.arm.stop()
            self.devices.close()
        finally:
            self.stats = self.recorder.close()
        return self.stats

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

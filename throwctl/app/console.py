"""`throwctl session`: the operator's console on a plain terminal (works over SSH).

One Session (one MCAP file) for the whole console. Every command line and its outcome is logged to the
session's `/log`; throws, plans and results are recorded as in any session. Ctrl-C during motion stops the arm
(the loop does that on KeyboardInterrupt) and comes back to the prompt; Ctrl-C at the prompt only clears the
line. SIGTERM or SIGHUP stops the arm the same way and ends the console (`throwctl.signals`). History is kept
across consoles (readline) and commands and their words complete with Tab.
"""
from __future__ import annotations

import cmd
import os
import shlex
import traceback
from contextlib import nullcontext
from pathlib import Path

import numpy as np

from calibration.release_delay import ReleaseDelayError
from drivers.base import DeviceError
from throwctl.control.loop import DeadlineMissed
from throwctl.plan.throw import PlanRefused, target_problem
from throwctl.probe import ProbeError
from throwctl.record.reader import SessionLogError
from throwctl.rig import Rig
from throwctl.signals import Terminated
from throwctl.execute import target_from
from throwctl.session import Session

HISTORY = Path(os.environ.get("XDG_STATE_HOME", Path.home() / ".local" / "state")) / "throwctl" / "history"
INTRO = "throwctl session on {rig} ({backend}); recording to {path}\nType help for the commands, quit to leave."


class Console(cmd.Cmd):
    prompt = "throwctl> "

    def __init__(self, session: Session, *, stdin=None, stdout=None, progress=None):
        super().__init__(stdin=stdin, stdout=stdout)
        self.s = session
        rig = session.rig
        self.target = target_from(rig)
        self.progress = progress           # (description, total) -> context manager yielding update(done, n)
        self.intro = INTRO.format(rig=rig.name, backend=session.devices.backends.get("arm", "?"),
                                  path=session.path)

    # ------------------------------------------------------------------ plumbing
    def say(self, text: str) -> None:
        self.stdout.write(text + "\n")
        self.stdout.flush()

    def onecmd(self, line: str) -> bool:
        # bytes that are not UTF-8 arrive as lone surrogates, which no log message can hold: shown as "?"
        line = line.strip().encode("utf-8", "replace").decode("utf-8")
        if not line:
            return False
        self.s.log(f"console> {line}")
        try:
            return super().onecmd(line)
        except Terminated as e:                         # the process is to end: no further commands
            self.s.log(f"console: {e}: the arm was stopped, leaving", "warning")
            raise
        except KeyboardInterrupt:
            self.say("interrupted: the arm was stopped")
            self.s.log("console: interrupted, arm stopped", "warning")
        except (PlanRefused, ProbeError, ValueError) as e:
            self.say(f"refused: {e}")
            self.s.log(f"console: refused: {e}", "error")
        except (DeviceError, DeadlineMissed, ReleaseDelayError, SessionLogError) as e:
            self.say(f"{type(e).__name__}: {e}")
            self.s.log(f"console: {type(e).__name__}: {e}", "error")
        except Exception as e:                          # noqa: BLE001 - a bug must not end the operator's session
            self.say(f"internal error ({type(e).__name__}: {e}); the traceback is in the session log")
            self.s.log(f"console: internal error: {traceback.format_exc()}", "error")
        return False

    def emptyline(self) -> bool:            # Enter on an empty line does nothing (cmd repeats the last one)
        return False

    def default(self, line: str) -> None:
        self.say(f"unknown command {line.split()[0]!r}; type help")
        self.s.log(f"console: unknown command {line.split()[0]!r}", "error")

    def cmdloop(self, intro=None) -> None:
        """The loop, with Ctrl-C at the prompt clearing the line instead of leaving."""
        self.say(self.intro)
        while True:
            try:
                super().cmdloop(intro="")
                return
            except Terminated:
                raise
            except KeyboardInterrupt:
                self.stdout.write("^C\n")

    # ------------------------------------------------------------------ commands
    def do_status(self, _arg: str) -> None:
        """status — arm, gripper, target, calibration, recording"""
        dev, s = self.s.devices, self.s
        cal = s.calibration
        try:
            st = dev.arm.state()
            self.say(f"arm {dev.backends.get('arm')} q = [{', '.join(map(_num, st.q))}] rad, t = {st.t:.3f} s")
        except DeviceError as e:            # a stopped or lost arm is part of the status, not the end of it
            self.say(f"arm {dev.backends.get('arm')}: {type(e).__name__}: {e}")
        self.say(f"gripper {'holding' if dev.gripper.state().holding else 'open'}; "
                 f"target {_vec(self.target.position)} normal {_vec(self.target.normal)} r {self.target.radius:.2f} m")
        self.say(f"release delay {cal.values['release_delay_s'] * 1e3:.2f} ms "
                 f"({'record ' + ', '.join(r.path.name for r in cal.records) if cal.records else 'rig file'}, "
                 f"calibration {cal.hash[:12]}); throws {len(s.throws)}; "
                 f"recording {s.path} ({s.recorded().total} messages)")

    def do_home(self, _arg: str) -> None:
        """home — move the arm to the rig's home pose (checked, at half speed)"""
        self.s.move_to(self.s.rig.arm.home_q_rad, "the move home")
        self.say("at home")

    def do_resume(self, _arg: str) -> None:
        """resume — after the controller's program stopped (pendant stop, protective stop once unlocked): upload
        it again; nothing moves"""
        self.say(self.s.devices.arm.resume())

    def do_target(self, arg: str) -> None:
        """target X Y Z [NX NY NZ] [r R] — set the target for `throw` (and show it)"""
        words = shlex.split(arg)
        if words:
            radius = self.target.radius
            if "r" in words:
                i = words.index("r")
                if i + 1 == len(words):
                    raise ValueError("r needs the target's radius in m, e.g. r 0.15")
                radius = _numbers(words[i + 1:i + 2], "the radius")[0]
                words = words[:i] + words[i + 2:]
            nums = _numbers(words, "X Y Z and NX NY NZ")
            if len(nums) not in (3, 6):
                raise ValueError("target needs X Y Z, optionally a normal NX NY NZ and r R")
            t = target_from(self.s.rig, nums[:3], nums[3:] if len(nums) == 6 else None)
            t = type(t)(position=t.position, normal=t.normal, radius=radius)
            why = target_problem(t)
            if why:                                    # said now, not at the next throw; the old target stays
                raise PlanRefused(why)
            self.target = t
        self.say(f"target {_vec(self.target.position)} normal {_vec(self.target.normal)} "
                 f"r {self.target.radius:.2f} m")

    def _target_arg(self, arg: str):
        nums = _numbers(shlex.split(arg), "X Y Z")
        if not nums:
            return self.target
        if len(nums) != 3:
            raise ValueError("give X Y Z (m), or nothing for the current target")
        return type(self.target)(position=np.array(nums), normal=self.target.normal, radius=self.target.radius)

    def do_plan(self, arg: str) -> None:
        """plan [X Y Z] — plan and check a throw without moving"""
        plan = self.s.plan(self._target_arg(arg)).to_dict()
        r = plan["release"]
        self.say(f"plan ok: release {r['speed']:.2f} m/s at {r['elevation_deg']:.0f}° from "
                 f"{_vec(r['position'])}, predicted landing {_vec(plan['predicted_landing'])}, "
                 f"trajectory {plan['duration_s']:.2f} s")
        self.s.log(f"console: plan ok, predicted landing {_vec(plan['predicted_landing'])}")

    def do_throw(self, arg: str) -> None:
        """throw [X Y Z] — plan, check and throw (Ctrl-C stops the arm)"""
        target = self._target_arg(arg)
        self.say(f"throw {self.s.next_index} at {_vec(target.position)} …")
        r = self.s.throw(target)
        self.say(_result_line(r))
        self.s.log(f"console: {_result_line(r)}")

    def do_probe(self, _arg: str) -> None:
        """probe — the tactile probe for the next throw: grasp, lift at 0°, tilt 90°; its 20 values (recorded)"""
        p = self.s.probe()
        for a in p.attitudes:
            self.say(f"{a.name:>3}: {' '.join(f'{v:.3f}' for v in a.features.top)} px ({a.found} markers)")
        self.s.log(f"console: probe {' '.join(f'{v:.3f}' for v in p.vector())}")

    def do_last(self, _arg: str) -> None:
        """last — the last throw's result"""
        if not self.s.throws:
            self.say("no throw yet")
            return
        r = self.s.throws[-1]
        d = r.to_dict()
        self.say(_result_line(r))
        rel = d["release"]
        self.say(f"  release commanded {_t(rel['commanded_t'])}, actual {_t(rel['actual_t'])}; "
                 f"{rel['speed']:.2f} m/s at {rel['elevation_deg']:.0f}°; loop {d['loop']['cycles']} cycles, "
                 f"{d['loop']['missed_deadlines']} missed")
        if r.landing_truth is not None and r.landing_camera is not None:
            self.say(f"  camera vs truth {np.linalg.norm(r.landing_camera - r.landing_truth) * 1e3:.1f} mm")

    def do_calibrate(self, arg: str) -> None:
        """calibrate release-delay N — N throws, estimate the release delay, write a record, use it"""
        words = shlex.split(arg)
        if len(words) != 2 or words[0] != "release-delay":
            raise ValueError("usage: calibrate release-delay N")
        from throwctl.app.calibrate_release import calibrate_in_session, require_calibration
        if not words[1].isdigit():
            raise ValueError(f"N must be a whole number of throws, got {words[1]!r}")
        n = int(words[1])
        require_calibration(n, self.s.devices.camera is not None)      # before the progress bar
        with (self.progress("calibration throws", n) if self.progress else nullcontext()) as update:
            out = calibrate_in_session(self.s, n, progress=update)
        lo, hi = out["ci95_ms"]
        self.say(f"release delay {out['delay_ms']:.2f} ± {out['std_ms']:.2f} ms (n = {out['n']}, 95 % interval "
                 f"{lo:.2f}–{hi:.2f} ms, {out['n_rejected']} rejected); record {out['record']}")

    def do_view(self, _arg: str) -> None:
        """view — save what is recorded so far as a Rerun file next to the session (open it with `rerun FILE`)"""
        import tempfile

        from throwctl.record.repair import repair
        from throwctl.view import ViewError, convert
        self.s.flush()                                # everything so far is in complete chunks
        out = self.s.path.with_suffix(".rrd")
        with tempfile.TemporaryDirectory(prefix="throwctl-view-") as tmp:
            # the live file has no summary yet: read its complete chunks through a repaired copy
            copy = repair(self.s.path, Path(tmp) / self.s.path.name)
            try:
                report = convert(copy.output, out)
            except ViewError as e:                    # e.g. a folder of that name: said, the console goes on
                raise ValueError(f"view: {e}") from None
        self.say(f"saved {out} ({report.messages} messages, {report.throws} throws); open it with: "
                 f"rerun {shlex.quote(str(out))}")

    def do_quit(self, _arg: str) -> bool:
        """quit — stop, close the recording and leave (also Ctrl-D)"""
        return True

    do_EOF = do_quit

    def get_names(self) -> list[str]:          # help and Tab list the commands; EOF is Ctrl-D, not one of them
        return [n for n in super().get_names() if n not in ("do_EOF", "help_EOF")]

    def complete_calibrate(self, text, *_):
        return [w for w in ("release-delay",) if w.startswith(text)]

    def preloop(self) -> None:
        try:
            import readline
        except ImportError:                   # not on every platform; the console works without it
            return
        try:
            readline.read_history_file(HISTORY)
        except OSError:
            pass
        readline.set_history_length(1000)

    def postloop(self) -> None:
        try:
            import readline
            HISTORY.parent.mkdir(parents=True, exist_ok=True)
            readline.write_history_file(HISTORY)
        except (ImportError, OSError):
            pass


def _numbers(words: list[str], what: str) -> list[float]:
    """The words as numbers, or a ValueError that says which word is not one (Python's own says
    "could not convert string to float")."""
    out = []
    for w in words:
        try:
            out.append(float(w))
        except ValueError:
            raise ValueError(f"{what}: {w!r} is not a number") from None
    return out


def _num(x: float) -> str:
    text = f"{x:.3f}"
    return "0.000" if text == "-0.000" else text


def _vec(v) -> str:
    return "(" + ", ".join(map(_num, v)) + ")"


def _t(v) -> str:
    return "—" if v is None else f"{v:.3f} s"


def _result_line(r) -> str:
    if r.landing is None:
        return f"throw {r.index}: no landing seen: {r.unseen_reason()}"
    return (f"throw {r.index}: landed {_vec(r.landing)}, {r.error_m * 100:.1f} cm from the target "
            f"({'hit' if r.hit else 'miss'}, seen by {r.landing_source})")


def run_console(rig: Rig, out_dir: str = "logs", progress=None, use_calibration: Path | str | None = None) -> Path:
    """The console over one session; `use_calibration`: the release-delay record to plan with whatever devices
    it was made on (Session's)."""
    with Session(rig, out_dir=out_dir, verb="session", use_calibration=use_calibration) as s:
        console = Console(s, progress=progress)
        for text in s.warnings:
            console.say(f"warning: {text}")
        console.cmdloop()
    return s.path


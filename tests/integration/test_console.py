"""`throwctl session` driven through a pseudo-terminal, as an operator at a terminal (or over SSH) would:
a scripted status → plan → throw → last → quit, and Ctrl-C during a throw stopping the arm."""
from __future__ import annotations

import json
import os
import pty
import re
import select
import shutil
import signal
import sys
import time
from pathlib import Path

import pytest

from throwctl.record.reader import open_session

EXE = [shutil.which("throwctl")] if shutil.which("throwctl") else [sys.executable, "-m", "throwctl"]
PROMPT = "throwctl> "


class Terminal:
    """A child process on its own pseudo-terminal (its controlling tty: ^C there is SIGINT to it)."""

    def __init__(self, args: list[str], env: dict):
        self.pid, self.fd = pty.fork()
        if self.pid == 0:                                   # the child
            os.execvpe(args[0], args, env)
        self.buffer = ""
        self.status: int | None = None

    def _ended(self) -> bool:
        """Whether the child has ended (its writer process may hold the terminal open after it)."""
        if self.status is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.status = status
        if self.status is not None and os.WIFSIGNALED(self.status):
            raise AssertionError(f"the console was killed by signal {os.WTERMSIG(self.status)}; got:\n"
                                 f"{self.buffer[-2000:]}")
        return self.status is not None

    def send(self, text: str) -> None:
        os.write(self.fd, text.encode())

    def expect(self, pattern: str, timeout: float = 60.0) -> str:
        """Read until `pattern` (a regex) appears; return everything up to and including it."""
        deadline = time.monotonic() + timeout
        rx = re.compile(pattern)
        while True:
            m = rx.search(self.buffer)
            if m:
                out, self.buffer = self.buffer[:m.end()], self.buffer[m.end():]
                return out
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timed out waiting for {pattern!r}; got:\n{self.buffer[-2000:]}")
            ready, _, _ = select.select([self.fd], [], [], min(left, 0.5))
            if not ready and self._ended():
                raise AssertionError(f"the console exited waiting for {pattern!r}; got:\n{self.buffer}")
            if ready:
                try:
                    chunk = os.read(self.fd, 65536).decode(errors="replace")
                except OSError:                             # the child closed the terminal
                    chunk = ""
                if not chunk:
                    raise AssertionError(f"the console exited waiting for {pattern!r}; got:\n{self.buffer}")
                self.buffer += chunk.replace("\r\n", "\n")

    def wait(self, timeout: float = 30.0) -> int:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._ended():
                return os.waitstatus_to_exitcode(self.status)
            try:                                            # keep draining so the child never blocks on output
                if select.select([self.fd], [], [], 0.1)[0]:
                    self.buffer += os.read(self.fd, 65536).decode(errors="replace").replace("\r\n", "\n")
            except OSError:
                pass
        os.kill(self.pid, signal.SIGKILL)
        raise AssertionError("the console did not exit")


@pytest.fixture
def env(tmp_path):
    e = dict(os.environ, HOME=str(tmp_path), XDG_STATE_HOME=str(tmp_path / "state"), TERM="dumb",
             COLUMNS="120")
    return e


@pytest.mark.timeout(180)
def test_scripted_status_plan_throw_last_quit(tmp_path, env):
    term = Terminal(EXE + ["session", "--out", str(tmp_path)], env)
    term.expect("Type help")
    term.expect(PROMPT)
    term.send("status\n")
    assert re.search(r"gripper (holding|open); target \(1\.700, 0\.000, 0\.000\)", term.expect(PROMPT))
    term.send("plan 1.7 0 0\n")
    assert "plan ok: release" in term.expect(PROMPT)
    term.send("throw 1.7 0.2 0\n")
    out = term.expect(PROMPT, timeout=90)
    m = re.search(r"throw 0: landed \(([-\d.]+), ([-\d.]+), ([-\d.]+)\), ([\d.]+) cm from the target \(hit", out)
    assert m and float(m.group(4)) < 4.0, out
    term.send("last\n")
    out = term.expect(PROMPT)
    assert "throw 0: landed" in out and "camera vs truth" in out
    term.send("home\n")
    assert "at home" in term.expect(PROMPT, timeout=60)
    term.send("status\n")
    assert "q = [0.000, -1.900, 1.900, -1.571, -1.571, 0.000]" in term.expect(PROMPT)
    term.send("target 1.7 0.1 0.75 -1 0 0\n")
    assert "target (1.700, 0.100, 0.750) normal (-1.000, 0.000, 0.000)" in term.expect(PROMPT)
    term.send("calibrate release-delay 3\n")
    out = term.expect(PROMPT, timeout=120)
    m = re.search(r"release delay ([\d.]+) ± ([\d.]+) ms \(n = 3", out)
    assert m and abs(float(m.group(1)) - 30.0) < 3.0, out              # the built-in cell's true 30 ms
    assert "calibration throws" in out                                  # the progress bar
    record = Path(re.search(r"record (\S+\.json)", out).group(1))
    term.send("status\n")
    status = term.expect(PROMPT)
    assert f"release delay {m.group(1)}" in status                      # in force from now on
    assert f"(record {record.name}, calibration " in status             # the file, by its name
    # the record names the console's own session, not the temporary copy it was estimated through
    (session,) = json.loads(record.read_text())["method"]["sessions"]
    assert Path(session).parent == tmp_path and Path(session).exists(), session
    term.send("view\n")
    m = re.search(r"saved (\S+\.rrd) \((\d+) messages, 4 throws\)", term.expect(PROMPT, timeout=60))
    assert m and int(m.group(2)) > 1000
    import rerun as rr
    assert "/world/throws/0/target" in {str(p) for p in rr.chunk.RrdReader(m.group(1)).store().schema().entity_paths()}
    Path(m.group(1)).unlink()
    Path(m.group(1)).mkdir()                                        # a folder where the .rrd goes
    term.send("view\n")
    out = term.expect(PROMPT, timeout=60)
    assert "refused: view: cannot write" in out and "it is a folder" in out and "internal error" not in out, out
    term.send("frobnicate\n")
    assert "unknown command 'frobnicate'" in term.expect(PROMPT)
    term.send("target nan 0 0\n")                                     # refused when given, not at the next throw
    assert "refused: target position (nan, 0, 0) m is not a point" in term.expect(PROMPT)
    term.send("target 1.5 0 0 r -1\n")
    assert "refused: target radius -1 m must be a positive number" in term.expect(PROMPT)
    # words that are not numbers are named (an IndexError "internal error", or Python's own "could not
    # convert string to float", before)
    for command, why in (("target 1.7 0 0 0 0 1 r", "r needs the target's radius in m"),
                         ("plan 1.7 0 junk", "X Y Z: 'junk' is not a number"),
                         ("calibrate release-delay abc", "N must be a whole number of throws, got 'abc'")):
        term.send(command + "\n")
        out = term.expect(PROMPT)
        assert f"refused: {why}" in out and "internal error" not in out, out
    for n, why in ((2, "need at least 3"), (10**20, "at most 1000 in one run")):
        term.send(f"calibrate release-delay {n}\n")
        out = term.expect(PROMPT)
        assert f"refused: {n} throws: {why}" in out and "calibration throws" not in out, out
    term.send("status\n")
    assert "target (1.700, 0.100, 0.750)" in term.expect(PROMPT)        # the last good one stays
    term.send("quit\n")
    assert term.wait() == 0
    (path,) = tmp_path.glob("*-session.mcap")
    log = open_session(path)
    assert log.summary["/throw/result"] == 4 and log.summary["/throw/plan"] == 4
    lines = [m["text"] for m in log.messages("/log")]
    for command in ("status", "plan 1.7 0 0", "throw 1.7 0.2 0", "last", "home", "target 1.7 0.1 0.75 -1 0 0",
                    "calibrate release-delay 3", "view",
                    "frobnicate", "quit"):
        assert f"console> {command}" in lines, lines
    assert any(line.startswith("console: throw 0: landed") for line in lines)
    # history survives the console
    assert "throw 1.7 0.2 0" in (tmp_path / "state" / "throwctl" / "history").read_text()


PACED_RIG = """
[arm]
missed_deadline_streak = 100
[sim]
paced = true
"""        # interruptions are tested here, not timing: a host stall must not end a throw first (DeadlineMissed)


def throwing(tmp_path, env, commands: str, rig_text: str = PACED_RIG) -> tuple[Terminal, Path]:
    """A console on a cell that runs in real time (the paced sim by default: a throw takes real seconds, time
    to stop it), `commands` typed, returned once the first throw's setpoints reach the file (flushed every
    0.5 s): the arm is moving."""
    rig = tmp_path / "cell.toml"
    rig.write_text(rig_text)
    term = Terminal(EXE + ["session", "--rig", str(rig), "--out", str(tmp_path), "--yes"], env)
    term.expect(PROMPT)
    term.send(commands)
    term.expect(r"throw 0 at \(2\.000, 0\.000, 0\.000\) …")
    (path,) = tmp_path.glob("*-session.mcap")
    size = path.stat().st_size
    deadline = time.monotonic() + 30
    while path.stat().st_size < size + 20_000:
        assert time.monotonic() < deadline, "the throw never started"
        time.sleep(0.02)
    return term, path


@pytest.mark.timeout(180)
def test_ctrl_c_during_a_throw_stops_the_arm_and_the_prompt_comes_back(tmp_path, env):
    term, path = throwing(tmp_path, env, "throw 2.0 0 0\n")
    term.send("\x03")
    out = term.expect(PROMPT, timeout=30)
    assert "interrupted: the arm was stopped" in out, out
    term.send("status\n")
    assert "throws 0" in term.expect(PROMPT)
    term.send("quit\n")
    assert term.wait() == 0
    log = open_session(path)
    assert log.summary.get("/throw/result", 0) == 0
    texts = [m["text"] for m in log.messages("/log")]
    assert any("throw 0 aborted, arm stopped: interrupted" in t for t in texts), texts
    assert "console: interrupted, arm stopped" in texts
    # the loop stopped streaming the throw: far fewer setpoints than the plan had cycles
    (plan,) = log.messages("/throw/plan")
    sent = log.summary["/arm/joint_state/commanded"]
    assert sent < plan["plan"]["duration_s"] / 0.002


@pytest.mark.timeout(240)
def test_over_rtde_ctrl_c_mid_swing_then_the_next_throw_and_home_work(tmp_path, env):
    """The same on the RTDE path, against the emulator. Stopping the arm mid-motion takes tenths of a second
    (servoStop returns once it has braked): with the controller's watchdog still armed meanwhile, the program
    stopped and every later command was refused until the console was restarted."""
    from emulators import emulator  # tests/integration/emulators.py
    with emulator() as emu:
        rig = (f'[arm]\ntype = "ur5e.rtde"\nhost = "{emu.host}"\nmissed_deadline_streak = 50\n'
               '[gripper]\ntype = "gripper.ur_io"\n[camera]\ntype = "none"\n')
        term, path = throwing(tmp_path, env, "throw 2.0 0 0\n", rig)
        time.sleep(1.0)                                  # well into the motion
        term.send("\x03")
        assert "interrupted: the arm was stopped" in term.expect(PROMPT, timeout=30)
        term.send("throw 1.7 0 0\n")
        out = term.expect(PROMPT, timeout=90)
        assert re.search(r"throw 1 .*\bhit\b", out, re.S), out
        term.send("home\n")
        assert "at home" in term.expect(PROMPT, timeout=60)
        term.send("quit\n")
        assert term.wait() == 0
        lines = list(emu.lines)
    assert not [x for x in lines if "watchdog" in x], lines
    assert [r["throw"] for r in open_session(path).messages("/throw/result")] == [1]


@pytest.mark.timeout(600)
@pytest.mark.parametrize("when", ["idle", "mid-throw"])
def test_the_console_outlives_a_controller_killed_and_throws_again_once_it_is_back(tmp_path, env, when):
    """kill -9 of the controller (its sockets reset, as when its machine dies): the console stays, says the link
    is lost, refuses motion while the controller is gone, and once it is back at its address the next throw
    connects again (fresh interfaces) and throws, in the same console and the same recording. ur_rtde 1.6.5 can
    abort the process that holds it when its controller dies; that process is the client's own
    (drivers.ur5e.hosted), so the console has to outlive it every time."""
    _console_outlives_the_controller(tmp_path, env, when)


def _console_outlives_the_controller(tmp_path, env, when: str) -> None:
    from emulators import emulator  # tests/integration/emulators.py
    rig_file = tmp_path / "cell.toml"
    with emulator() as emu:
        host = emu.host
        # real-time as on a real cell: a loop under normal scheduling on a loaded runner can stall past the 80 ms
        # freshness bound and lose the link before the kill this test is about
        rig_file.write_text(f'[arm]\ntype = "ur5e.rtde"\nhost = "{host}"\nmissed_deadline_streak = 50\n'
                            'realtime = true\n[gripper]\ntype = "gripper.ur_io"\n[camera]\ntype = "none"\n')
        term = Terminal(EXE + ["session", "--rig", str(rig_file), "--out", str(tmp_path), "--yes"], env)
        try:
            term.expect(PROMPT)
            term.send("throw 1.7 0 0\n")
            assert re.search(r"throw 0 .*\bhit\b", term.expect(PROMPT, timeout=90), re.S)
            if when == "mid-throw":
                term.send("throw 2.0 0 0\n")
                term.expect(r"throw 1 at \(2\.000, 0\.000, 0\.000\) …")
                time.sleep(1.0)                          # into the motion
            emu.proc.kill()                              # SIGKILL: no goodbye on any socket
            emu.proc.wait()
            if when == "idle":
                time.sleep(0.5)
                term.send("status\n")
            out = term.expect(PROMPT, timeout=60)
            assert "ConnectionLost" in out, out
            term.send("throw 1.45 0.3 0\n")              # the controller is still gone: said, the console stays
            assert "ConnectionLost" in term.expect(PROMPT, timeout=60)
        except AssertionError:
            os.close(term.fd)
            raise
    with emulator(host=host):                            # the controller back where it was
        term.send("throw 1.45 0.3 0\n")
        out = term.expect(PROMPT, timeout=120)
        assert re.search(r"throw \d+ .*\bhit\b", out, re.S), out
        term.send("quit\n")
        assert term.wait() == 0
    (path,) = tmp_path.glob("*-session.mcap")
    log = open_session(path)
    texts = [m["text"] for m in log.messages("/log")]
    assert any("connecting again" in t for t in texts) and any("connected again" in t for t in texts), texts
    assert sum(r["result"]["hit"] for r in log.messages("/throw/result")) == 2


@pytest.mark.timeout(180)
def test_sigterm_during_a_throw_stops_the_arm_and_runs_no_further_command(tmp_path, env):
    """Ctrl-C stops the motion and the console goes on; SIGTERM (a service manager, a closed SSH terminal:
    SIGHUP) stops it the same way and ends the console: the throws typed after it never run."""
    term, path = throwing(tmp_path, env, "throw 2.0 0 0\nthrow 1.5 0 0\nthrow 1.8 0 0\n")
    os.kill(term.pid, signal.SIGTERM)
    assert term.wait() == 130
    assert "throw 1 at" not in term.buffer, term.buffer
    log = open_session(path)                     # closed properly: it opens without a repair
    assert log.summary.get("/throw/plan", 0) == 1 and log.summary.get("/throw/result", 0) == 0
    texts = [m["text"] for m in log.messages("/log")]
    assert any("throw 0 aborted, arm stopped: interrupted" in t for t in texts), texts
    assert "console: SIGTERM: the arm was stopped, leaving" in texts, texts


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_or_sighup_at_the_prompt_ends_the_console(tmp_path, env, sig):
    term = Terminal(EXE + ["session", "--out", str(tmp_path)], env)
    term.expect(PROMPT)
    os.kill(term.pid, sig)
    assert term.wait() == 130                    # it printed ^C and waited for the next line, before
    (path,) = tmp_path.glob("*-session.mcap")
    assert open_session(path).summary.get("/log", 0) >= 1


@pytest.mark.timeout(120)
def test_every_command_line_is_logged_even_bytes_that_are_not_utf8(tmp_path, env):
    # lines with such bytes were lost from /log ("message not written"); unknown commands logged no outcome
    import subprocess
    p = subprocess.run(EXE + ["session", "--out", str(tmp_path)], input=b"plan \xc3\x28 0 0\nbogus 1\nquit\n",
                       capture_output=True, env=env, timeout=100)
    assert p.returncode == 0, p.stderr
    (path,) = tmp_path.glob("*-session.mcap")
    texts = [m["text"] for m in open_session(path).messages("/log")]
    assert [t for t in texts if t.startswith("console")] == [
        "console> plan ?( 0 0", "console: refused: X Y Z: '?(' is not a number", "console> bogus 1",
        "console: unknown command 'bogus'", "console> quit"], texts


@pytest.mark.timeout(120)
def test_help_lists_the_commands_and_end_of_input_leaves(tmp_path, env):
    import subprocess
    p = subprocess.run(EXE + ["session", "--out", str(tmp_path)], input=b"help\nresume\n", capture_output=True,
                       env=env, timeout=100)                          # no quit: Ctrl-D (end of input) leaves
    assert p.returncode == 0, p.stderr
    listed = p.stdout.decode().split("=\n", 1)[1].split("\n\n", 1)[0].split()       # (cmd wraps the list)
    assert {"throw", "plan", "status", "resume", "probe", "quit", "help"} <= set(listed)
    assert "nothing to resume: this arm has no controller program" in p.stdout.decode()   # the sim arm
    assert "EOF" not in listed, listed                                # it was listed as a command


@pytest.mark.timeout(120)
def test_probe_in_the_console_prints_both_attitudes_and_without_a_gel_is_refused(tmp_path, env):
    import subprocess
    rig = tmp_path / "dart.toml"
    rig.write_text('[projectile]\nshape = "dart"\ndart = 4\n\n[camera]\ntype = "none"\n\n'
                   '[sensors.gel]\ntype = "gelsight.sim"\n')
    p = subprocess.run(EXE + ["session", "--rig", str(rig), "--out", str(tmp_path)], input=b"probe\nquit\n",
                       capture_output=True, env=env, timeout=100)
    assert p.returncode == 0, p.stderr
    lines = [x for x in p.stdout.decode().splitlines() if "markers)" in x]
    assert len(lines) == 2 and "0°:" in lines[0] and "90°:" in lines[1] and "(63 markers)" in lines[1], lines
    bare = subprocess.run(EXE + ["session", "--out", str(tmp_path)], input=b"probe\nquit\n", capture_output=True,
                          env=env, timeout=100)
    assert bare.returncode == 0 and "refused: the rig has no tactile sensor" in bare.stdout.decode()

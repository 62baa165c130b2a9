"""Throws through the RTDE path: the genuine ur_rtde 1.6.5 client (throwctl's ur5e.rtde driver) against the
emulator in a child process — accuracy, the CLI, and faults (robot gone, protective stop, latency, bad setpoints)."""
from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from drivers.base import SetpointRejected
from drivers.registry import open_devices
from emulators import REPO, emulator  # tests/integration/emulators.py
from throwctl.record.reader import SessionLogError, open_session
from throwctl.rig import load_rig

EXE = [shutil.which("throwctl")] if shutil.which("throwctl") else [sys.executable, "-m", "throwctl"]
TARGETS = [((1.3, -0.4, 0.0), (0, 0, 1)), ((1.7, 0.0, 0.0), (0, 0, 1)), ((2.0, 0.5, 0.0), (0, 0, 1)),
           ((2.2, -0.3, 0.0), (0, 0, 1)), ((1.7, 0.1, 0.7), (-1, 0, 0))]


def rtde_rig(host: str):
    return load_rig().with_backend("rtde", host)


def patient(rig):
    """The rig with the loop stopping only after 50 missed periods in a row (not the rig's 10)."""
    return rig.model_copy(update={"arm": rig.arm.model_copy(update={"missed_deadline_streak": 50})})


def throw_cli(host: str, out, *extra):
    return subprocess.Popen(EXE + ["throw", "--backend", "rtde", "--host", host, "--target", "1.8", "0.2", "0",
                                   "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_until_moving(out, timeout: float = 60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        files = list(out.glob("*.mcap"))
        if files and files[0].stat().st_size > 6000:      # past the header: joint states are on disk
            return files[0]
        time.sleep(0.02)
    raise AssertionError("the throw never started")


@pytest.mark.timeout(400)
def test_cli_throws_through_rtde_meet_the_landing_bar(tmp_path):
    """`throwctl throw --backend rtde` at 5 targets, each its own run and session, as an operator would."""
    # accuracy, not timing, is measured here: on a loaded 2-core runner (emulator, client and writer share it)
    # a stall can outlast the rig's 10-cycle streak; test_latency_… covers missed deadlines
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text("[arm]\nmissed_deadline_streak = 50\n")
    results = []
    with emulator() as emu:
        for pos, normal in TARGETS:
            p = subprocess.run(EXE + ["throw", "--rig", str(rig_file), "--backend", "rtde", "--host", emu.host,
                                      "--target", *map(str, pos), "--normal", *map(str, normal),
                                      "--out", str(tmp_path), "--yes", "--json"],
                               capture_output=True, text=True, timeout=120)
            # a failure says whether the robot's side paused too (the whole machine stalled) or the client alone
            assert p.returncode == 0, f"{p.stderr}emulator clock stalls: {emu.status()['clock_stall_log']}"
            results.append(json.loads(p.stdout))
    errors = [r["error_m"] for r in results]
    assert all(r["landing_source"] == "emulator_truth" for r in results)
    assert np.mean(errors) <= 0.02 and max(errors) <= 0.04, errors
    for r in results:                                     # recorded like any session
        log = open_session(r["session"])
        assert log.metadata["backends"] == {"arm": "ur5e.rtde", "gripper": "gripper.ur_io"}
        assert log.summary["/throw/result"] == 1
        assert log.messages("/throw/result")[0]["result"]["error_m"] == pytest.approx(r["error_m"])
        states = log.messages("/arm/joint_state/measured")
        assert len(states) > 500 and all(b["t"] >= a["t"] for a, b in zip(states, states[1:]))


@pytest.mark.timeout(180)
def test_cli_throw_over_rtde_needs_yes_without_a_terminal(tmp_path):
    with emulator() as emu:
        p = throw_cli(emu.host, tmp_path, "--json")
        out, err = p.communicate(timeout=60)
        assert p.returncode == 2 and "pass --yes" in err and "pass --yes" in json.loads(out)["error"]
        assert not list(tmp_path.glob("*.mcap")), "nothing was recorded: nothing moved"
        p = throw_cli(emu.host, tmp_path, "--json", "--yes")
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
        result = json.loads(out)
        assert result["hit"] and result["landing_source"] == "emulator_truth"
        assert open_session(result["session"]).summary["/throw/result"] == 1


def _read_closed(session):
    deadline = time.monotonic() + 15                          # the writer process may still be finishing
    while True:
        try:
            return open_session(session)                      # closed properly despite the fault
        except SessionLogError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


@pytest.mark.timeout(400)
@pytest.mark.parametrize("fault", ["killed", "frozen"])
def test_robot_gone_mid_throw_is_noticed_and_the_samples_kept(tmp_path, fault):
    """The controller vanishes mid-motion: killed (its sockets close) or frozen (SIGSTOP: the link stays up and
    goes silent, as with a pulled cable). throwctl notices within 100 ms of the last fresh sample, stops, exits 3
    naming the fault, and the session keeps every sample up to it. ur_rtde 1.6.5's own receive thread can
    throw on the dead socket and abort the process that holds it: that is the client's own process
    (drivers.ur5e.hosted), never throwctl's, so every run has to report."""
    with emulator() as emu:
        p = throw_cli(emu.host, tmp_path, "--yes")
        session = wait_until_moving(tmp_path)
        t_before = emu.status()["time"]                       # the robot's clock, just before the fault
        emu.proc.send_signal(signal.SIGKILL if fault == "killed" else signal.SIGSTOP)
        t_fault = time.monotonic()
        out, err = p.communicate(timeout=60)
        exit_s = time.monotonic() - t_fault
        emu.proc.kill()
    log = _read_closed(session)
    states = log.messages("/arm/joint_state/measured")
    commanded = log.messages("/arm/joint_state/commanded")
    # every cycle up to the fault is there (the writer is a process of its own)
    assert len(states) == len(commanded) > 50
    assert all(b["t"] - a["t"] == pytest.approx(0.002, abs=1e-6) for a, b in zip(commanded, commanded[1:]))
    assert states[-1]["t"] >= t_before, (states[-1]["t"], t_before)
    assert p.returncode == 3 and "ConnectionLost" in err and "Traceback" not in err, err
    # not held up by the dead link on the way out (ur_rtde's destructors wait 5 s on a frozen controller)
    assert exit_s < 4.5, exit_s
    ms = re.search(r"(\d+) ms after the last fresh sample|for (\d+) ms", err)
    assert ms is not None and int(ms.group(1) or ms.group(2)) <= 100, err
    if fault == "frozen":                                     # nothing closed: only the silence tells
        assert "no fresh sample from the robot" in err, err
    assert any("aborted, arm stopped: ConnectionLost" in m["text"] for m in log.messages("/log"))


DRIVER_OUTLIVES_ROBOT = """
import gc, sys, time
from drivers.base import ConnectionLost
from drivers.ur5e.model import ur5e
from drivers.ur5e.rtde import RtdeArm, RtdeConfig, UrIoGripper
arm = RtdeArm(RtdeConfig(sys.argv[1]), ur5e())
arm.connect()
gripper = UrIoGripper(sys.argv[1], "tool:0", True, arm)
gripper.connect()
print("connected", flush=True)
sys.stdin.readline()                                     # the emulator is killed meanwhile
if sys.argv[2] == "servo":                               # a stream starting now: setWatchdog would wait forever
    try:
        arm.prepare_servo()
    except ConnectionLost as e:
        print("servo:", e, flush=True)
if sys.argv[2] == "closed":                              # the way a session ends on a lost link
    try:
        for _ in range(1000):                            # once the socket has seen the reset, ur_rtde
            gripper.release()                            # raises "write: Broken pipe" here
            time.sleep(0.002)
    except ConnectionLost as e:
        print("gripper:", e, flush=True)
    try:
        while True:
            arm.state()
    except ConnectionLost:
        pass
    gripper.disconnect()
    arm.disconnect()
del arm, gripper                                         # "dropped": as a traceback or a test would
gc.collect()
print("survived", flush=True)
"""


@pytest.mark.timeout(120)
@pytest.mark.parametrize("ending", ["closed", "dropped", "servo"])
def test_the_driver_outliving_its_controller_does_not_abort_the_process(ending):
    """ur_rtde 1.6.5's RTDEIOInterface aborts the process (std::terminate) when it is destroyed after its
    controller went away; the driver must never let that destructor run. Seen in CI: a failed RTDE test's
    traceback kept the gripper alive, and a garbage collection in a later test killed pytest. And a gripper
    command on the dead link is a ConnectionLost (ur_rtde itself raises a bare RuntimeError), and so is a servo
    stream starting on it (setWatchdog, asked first, would wait for the dead controller's answer forever)."""
    with emulator() as emu:
        p = subprocess.Popen([sys.executable, "-c", DRIVER_OUTLIVES_ROBOT, emu.host, ending], cwd=REPO,
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert p.stdout.readline().strip() == "connected", p.stderr.read()
        emu.proc.send_signal(signal.SIGKILL)
        emu.proc.wait()
        try:
            out, err = p.communicate("go\n", timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            raise AssertionError(f"the driver hung on the dead link ({ending})") from None
    assert p.returncode == 0 and out.split()[-1] == "survived", (p.returncode, err)   # ur_rtde prints too
    if ending == "closed":                               # a named error, not ur_rtde's RuntimeError
        assert "gripper: could not set tool digital output 0: the RTDE link to" in out, (out, err)
    if ending == "servo":                                # refused, not a hang in setWatchdog
        assert "servo: lost the RTDE connection to" in out or "servo: no fresh sample" in out, (out, err)


STOP_ON_A_SILENT_LINK = """
import sys, time
from drivers.ur5e.model import ur5e
from drivers.ur5e.rtde import RtdeArm, RtdeConfig
arm = RtdeArm(RtdeConfig(sys.argv[1]), ur5e())
arm.connect()
q = arm.state().q
for _ in range(50):
    arm.clock.wait_until(arm.clock.now() + arm.period_s)
    arm.servo(q, [0.0] * 6, [0.0] * 6)
print("streaming", flush=True)
sys.stdin.readline()                                     # the controller is frozen meanwhile
t = time.perf_counter()
arm.stop()
print("stopped", time.perf_counter() - t, arm.lost, flush=True)
arm.disconnect()
"""


@pytest.mark.timeout(120)
def test_stop_on_a_controller_that_went_silent_returns():
    """The arm is stopped after an error the driver did not see as a lost link (so it still looks up): ur_rtde's
    servoStop then waits for an answer the frozen controller never gives, for minutes and deaf to Ctrl-C. The
    stop is bounded instead: the stream has ended, the controller's watchdog stops the arm, the link counts as
    lost."""
    with emulator() as emu:
        p = subprocess.Popen([sys.executable, "-c", STOP_ON_A_SILENT_LINK, emu.host], cwd=REPO, stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert p.stdout.readline().strip() == "streaming", p.stderr.read()
        emu.proc.send_signal(signal.SIGSTOP)
        try:
            out, err = p.communicate("go\n", timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            raise AssertionError("stop() hung on the silent link") from None
        finally:
            emu.proc.kill()
    word, took, lost = out.split()[-3:]
    assert p.returncode == 0 and word == "stopped" and lost == "True", (out, err)
    assert float(took) < 2.0, took


@pytest.mark.timeout(180)
def test_protective_stop_mid_throw_aborts_cleanly_and_is_recorded(tmp_path):
    with emulator() as emu:
        p = throw_cli(emu.host, tmp_path, "--yes")
        session = wait_until_moving(tmp_path)
        assert emu.dashboard("throwctl protective-stop") == ["Protective stop triggered"]
        out, err = p.communicate(timeout=60)
        assert emu.status()["safety_mode"] == 3
    assert p.returncode == 3 and "ProtectiveStop" in err, err
    log = open_session(session)
    assert any("aborted, arm stopped: ProtectiveStop" in m["text"] for m in log.messages("/log"))
    assert log.summary.get("/throw/result", 0) == 0


@pytest.mark.timeout(180)
def test_a_robot_already_in_protective_stop_is_named_before_anything_starts(tmp_path):
    # it was "ConnectionLost: … Failed to start control script" after 5.9 s
    with emulator() as emu:
        assert emu.dashboard("throwctl protective-stop") == ["Protective stop triggered"]
        start = time.monotonic()
        p = throw_cli(emu.host, tmp_path, "--yes", "--json")
        out, err = p.communicate(timeout=60)
    assert p.returncode == 3 and json.loads(out)["error"].startswith("ProtectiveStop: the robot is in a protective")
    assert time.monotonic() - start < 4.5, err           # the control interface's 5 s script timeout not waited
    assert not list(tmp_path.glob("*.mcap"))


@pytest.mark.timeout(180)
def test_json_stdout_stays_one_object_when_the_link_drops(tmp_path):
    # ur_rtde prints "Reconnecting..." on stdout itself when the link drops: it went before the error object
    with emulator("--drop-at", "3") as emu:
        p = throw_cli(emu.host, tmp_path, "--yes", "--json")
        out, err = p.communicate(timeout=90)
    assert p.returncode == 3 and json.loads(out)["error"].startswith("ConnectionLost"), (out, err)


@pytest.mark.timeout(180)
def test_latency_shows_up_as_missed_deadlines(tmp_path):
    """20 ± 1.9 ms of added latency (order kept, so samples bunch): the loop counts the cycles it was late for,
    and either reports them with the result or, past its streak limit, stops the arm naming the count.
    Run as its own process: a client whose link fails must not share pytest's process (ur_rtde can abort)."""
    with emulator("--latency-ms", "20", "--jitter-ms", "1.9") as emu:
        p = throw_cli(emu.host, tmp_path, "--yes", "--json")
        out, err = p.communicate(timeout=120)
        err += "\n".join(["", "emulator:", *emu.lines])    # why, when it fails (a protective stop was seen once)
    (session,) = tmp_path.glob("*.mcap")
    log = open_session(session)
    if p.returncode == 0:
        result = json.loads(out)
        assert result["loop"]["missed_deadlines"] > 0 and result["loop"]["max_late_s"] >= 0.002, result["loop"]
        assert log.messages("/loop/stats")[0]["missed_deadlines"] == result["loop"]["missed_deadlines"]
    else:
        assert p.returncode == 3 and re.search(r"DeadlineMissed: missed \d+ control periods in a row", err), err
        assert any("aborted, arm stopped: DeadlineMissed" in m["text"] for m in log.messages("/log"))


@pytest.mark.timeout(120)
def test_setpoint_outside_the_limits_is_refused_before_it_is_sent():
    with emulator() as emu:
        dev = open_devices(rtde_rig(emu.host).device_set())
        try:
            s = dev.arm.state()
            q = s.q.copy()
            q[2] = 3.5                                        # elbow beyond ±π
            with pytest.raises(SetpointRejected, match="joint 3 position"):
                dev.arm.servo(q, np.zeros(6), np.zeros(6))
            with pytest.raises(SetpointRejected, match="joint 1 speed"):
                dev.arm.servo(s.q, np.array([4.0, 0, 0, 0, 0, 0]), np.zeros(6))
            time.sleep(0.1)
            status = emu.status()
            assert status["safety_mode"] == 1 and status["motion"] is None, "nothing reached the controller"
            assert np.allclose(status["q"], s.q, atol=1e-3)
        finally:
            dev.close()


@pytest.mark.timeout(120)
def test_doctor_passes_on_the_emulator_and_reads_the_gripper_output():
    def doctor(host):
        p = subprocess.run(EXE + ["doctor", "--host", host, "--json"], capture_output=True, text=True, timeout=60)
        return p.returncode, {c["name"]: c for c in json.loads(p.stdout)["checks"]}

    with emulator() as emu:
        code, checks = doctor(emu.host)
        devices = open_devices(rtde_rig(emu.host).device_set())    # a session drives the arm meanwhile
        try:
            busy_code, busy = doctor(emu.host)
            devices.arm.state()                       # the probe took nothing from it (a lost link raises)
        finally:
            devices.close()
    assert code == 0, checks
    assert "5.15" in checks["controller version"]["detail"]
    assert checks["gripper output tool:0"]["ok"] and checks["control registers"]["detail"] == "free"
    assert busy_code == 1 and not busy["control registers"]["ok"], busy
    assert busy["control registers"]["detail"] == "input_int_register_0 in use"
    assert "another client drives the arm" in busy["control registers"]["fix"]


@pytest.mark.timeout(60)
def test_emulate_verb_listens_on_the_given_address_and_stops_on_ctrl_c():
    host = "127.0.0.61"                                    # outside the range the emulator fixture scans
    proc = subprocess.Popen(EXE + ["emulate", "ur5e", "--host", host, "--version", "5.4"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        assert line.strip() == f"emulating UR5e 5.4 on {host} (ports 29999, 30003, 30004)"
        import socket
        with socket.create_connection((host, 29999), timeout=5) as s:
            assert s.recv(100).startswith(b"Connected: Universal Robots Dashboard Server")
        with pytest.raises(OSError):                       # bound to that address only, not to all
            socket.create_connection(("127.0.0.62", 29999), timeout=1).close()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


class _Mute:
    """Listens on the controller's three ports at `host` and accepts, then says nothing (`reply` None) or
    answers every connection with `reply` once: a different device on those ports, or a controller that
    is not answering yet. It runs in this process: the client under test is a child process."""

    def __init__(self, host: str, reply: bytes | None = None):
        import socket
        import threading
        self.socks = [socket.create_server((host, port)) for port in (29999, 30003, 30004)]
        self.held: list = []
        self.reply = reply
        for s in self.socks:
            threading.Thread(target=self._serve, args=(s,), daemon=True).start()

    def _serve(self, server):
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            self.held.append(conn)                   # kept open: ur_rtde would wait on it forever
            if self.reply is not None:
                conn.sendall(self.reply)

    def close(self):
        for s in self.socks + self.held:
            s.close()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("host, reply, says", [
    ("127.0.0.63", None, "127.0.0.63:30004 accepted the connection but did not answer"),
    ("127.0.0.64", b"HTTP/1.1 400 Bad Request\r\n\r\n", "did not accept RTDE protocol version 2"),
])
def test_an_address_that_does_not_answer_like_a_controller_is_refused_not_waited_on(tmp_path, host, reply, says):
    mute = _Mute(host, reply)
    try:
        t0 = time.monotonic()
        p = subprocess.run(EXE + ["throw", "--backend", "rtde", "--host", host, "--target", "1.8", "0.2", "0",
                                  "--out", str(tmp_path), "--yes", "--json"],
                           capture_output=True, text=True, timeout=30)
        took = time.monotonic() - t0
        d = subprocess.run(EXE + ["doctor", "--host", host, "--json"], capture_output=True, text=True, timeout=30)
    finally:
        mute.close()
    assert p.returncode != 0 and says in json.loads(p.stdout)["error"], (p.stdout, p.stderr)
    assert took < 15, took                     # the probe's 2 s, not ur_rtde's wait (forever)
    assert "Traceback" not in p.stderr + d.stderr
    checks = json.loads(d.stdout)["checks"]
    assert d.returncode == 1 and not checks[-1]["ok"], checks


@pytest.mark.timeout(240)
def test_a_session_waits_between_throws_without_the_watchdog_stopping_the_program(tmp_path):
    """An operator's console idles between throws. The controller's watchdog is armed only while a stream
    runs: left armed, it stopped the program 0.1 s after the first throw and the second was refused."""
    from throwctl.execute import target_from
    from throwctl.session import Session
    with emulator() as emu:
        rig = patient(rtde_rig(emu.host))              # accuracy, not timing, is measured here
        with Session(rig, out_dir=tmp_path, verb="console") as s:
            s.throw(target_from(rig, *TARGETS[1]))
            armed = emu.status()["watchdog_hz"]
            time.sleep(0.5)                            # five watchdog periods of an idle console
            s.throw(target_from(rig, *TARGETS[2]))
            s.devices.arm.move_to(rig.arm.home_q_rad)   # and a move home after it
        state = emu.dashboard("programState")          # the session's end stops the program it uploaded
        lines = list(emu.lines)
    assert armed == 0.0                                # disarmed once the stream ended
    assert state == ["STOPPED rtde_control"], state
    assert not [x for x in lines if "watchdog" in x], lines
    assert [t.hit for t in s.throws] == [True, True]


@pytest.mark.timeout(240)
def test_after_a_protective_stop_the_console_names_the_stopped_program_and_resume_starts_it(tmp_path):
    """A protective stop pauses the controller's program, with the link up. `status` shows the stop beside the
    rest; a throw is refused by name while it is engaged, and `resume` too; once unlocked, a throw is refused
    because the program is not running, until `resume` uploads it again; then the same session throws. Before,
    the link was taken for dead (`ConnectionLost: the controller did not accept servoJ`) for the rest of the
    session and `status` printed only the error."""
    import io

    from drivers.base import ProgramStopped, ProtectiveStop
    from throwctl.app.console import Console
    from throwctl.execute import target_from
    from throwctl.session import Session

    def wait_for(condition, what: str, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, what
            time.sleep(0.05)

    def stopped(arm) -> bool:
        try:
            arm.state()
        except ProtectiveStop:
            return True
        return False

    with emulator() as emu:
        rig = patient(rtde_rig(emu.host))              # accuracy, not timing, is measured here
        with Session(rig, out_dir=tmp_path, verb="console") as s:
            s.throw(target_from(rig, *TARGETS[1]))
            arm = s.devices.arm
            emu.dashboard("throwctl protective-stop")   # as the controller's own (a collision, a limit)
            wait_for(lambda: stopped(arm), "the stop never reached the stream")
            status = io.StringIO()
            console = Console(s, stdout=status)
            console.onecmd("status")
            with pytest.raises(ProtectiveStop):
                s.throw(target_from(rig, *TARGETS[2]))
            with pytest.raises(ProtectiveStop):                 # never restarted over an engaged stop
                arm.resume()
            # PolyScope refuses the unlock for 5 s after the stop (on the emulator's clock)
            wait_for(lambda: emu.dashboard("unlock protective stop") == ["Protective stop releasing"],
                     "the unlock was never accepted")
            wait_for(lambda: not stopped(arm), "the unlock never reached the stream")
            with pytest.raises(ProgramStopped, match="its program is not running.*`resume` in the console"):
                s.throw(target_from(rig, *TARGETS[2]))
            assert not arm.lost                        # the link is up
            console.onecmd("resume")
            s.throw(target_from(rig, *TARGETS[2]))
    text = status.getvalue()
    assert "ProtectiveStop: the robot is in a protective stop" in text and "release delay" in text, text
    assert "uploaded the controller's program again: it is running" in text, text
    assert [t.hit for t in s.throws] == [True, True]


@pytest.mark.timeout(30)
def test_a_dashboard_that_does_not_greet_as_a_ur_dashboard_is_refused():
    from drivers.ur5e.dashboard_client import Dashboard, DashboardError
    mute = _Mute("127.0.0.65", b"SSH-2.0-OpenSSH_9.2\r\n")
    try:
        with pytest.raises(DashboardError, match="greeted with 'SSH-2.0-OpenSSH_9.2', not as a UR dashboard does"):
            Dashboard("127.0.0.65", timeout=2)
    finally:
        mute.close()

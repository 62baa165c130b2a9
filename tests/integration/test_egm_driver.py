"""`delta.egm` (drivers/delta/egm.py) driving the IRC5 emulator through the genuine abb-robot-client 0.4.0.

Each test starts `python -m drivers.delta.emulator` in its own process on its own free address, from
127.0.0.240 down to .220 (the emulator's own tests count up from .210), RWS on 8080 and EGM to that address's
UDP 6510; the driver runs here. The emulator runs under SCHED_FIFO where permitted, unpinned (as in
test_egm_emulator.py), and so does the 250 Hz control loop. The plant is the MuJoCo delta (the emulator's
default) where its physics matters, the low-pass stand-in where only the link does.
"""
from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
import types

import numpy as np
import pytest

from delta_emulator import DeltaEmulator  # tests/integration/delta_emulator.py

pytest.importorskip("abb_robot_client")
pytest.importorskip("mujoco")

from abb_robot_client.rws import RWS  # noqa: E402

from drivers.base import (BackendUnavailable, ConnectionLost, ProgramStopped, ProtectiveStop,  # noqa: E402
                          SetpointRejected)
from drivers.delta import egm, factories  # noqa: E402
from drivers.delta.config import DeltaArmConfig, EgmGripperConfig  # noqa: E402
from drivers.delta.egm import EgmArm, EgmConfig, EgmGripper  # noqa: E402
from throwctl.control.loop import Loop  # noqa: E402
from throwctl.control.realtime import Realtime  # noqa: E402

ADDRESSES = [f"127.0.0.{i}" for i in range(240, 219, -1)]
EGM_PORT, RWS_PORT = 6510, 8080
PERIOD = 0.004
HOME = 0.8141                                  # the built-in delta cell's upper-arm angle (DeltaArmConfig)
LOWPASS_HOME = 0.5                             # LowPassPlant's


def Emulator(*args: str) -> DeltaEmulator:
    """The emulator under SCHED_FIFO on the first free address of this file's range."""
    return DeltaEmulator("--realtime", "60", *args, addresses=[(h, EGM_PORT) for h in ADDRESSES])


def egm_arm(emu: Emulator) -> EgmArm:
    cfg = EgmConfig(host=emu.host, rws_port=RWS_PORT, egm_port=EGM_PORT, egm_listen=emu.host, period_s=PERIOD)
    return EgmArm(cfg, DeltaArmConfig().model())


def hold(q):
    zero = np.zeros(len(q))
    return lambda t: (np.asarray(q, float), zero, zero)


# ============================================================================================ no controller
def test_a_missing_abb_robot_client_is_named_with_its_pip_line(monkeypatch):
    """The SDK is the hardware boundary: its absence is staged by hiding the package from the import system."""
    for name in [n for n in sys.modules if n == "abb_robot_client" or n.startswith("abb_robot_client.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "abb_robot_client", None)
    with pytest.raises(BackendUnavailable, match=r"pip install abb-robot-client==0\.4\.0"):
        factories.open_arm(DeltaArmConfig(type="delta.egm"), types.SimpleNamespace(arm=None))


def test_the_egm_gripper_needs_the_egm_arm():
    with pytest.raises(ValueError, match="delta.egm"):
        factories.open_gripper(EgmGripperConfig(), types.SimpleNamespace(arm=object()))
    arm = factories.open_arm(DeltaArmConfig(type="delta.egm", host="127.0.0.240"), types.SimpleNamespace())
    assert isinstance(factories.open_gripper(EgmGripperConfig(open_level=False), types.SimpleNamespace(arm=arm)),
                      EgmGripper)
    assert arm.dof == 3 and arm.helper_threads == () and arm.period_s == PERIOD


# ============================================================================================ the emulator
def test_connect_starts_rapid_holds_between_runs_refuses_bad_setpoints_and_disconnect_stops_it():
    with Emulator() as emu:
        arm, probe = egm_arm(emu), RWS(emu.url)
        try:
            assert probe.get_execution_state().ctrlexecstate == "stopped"
            info = egm.probe(arm.config)                        # (doctor's view: nothing started)
            assert info["rws"] is None and info["robotware"].startswith("6.") and info["ctrlstate"] == "motoron"
            assert info["tasks"] == {"T_ROB1": "ready"} and info["execution"] == "stopped"
            assert info["egm_port"] is None
            arm.connect()
            arm.connect()                                       # idempotent
            assert "cannot bind" in egm.probe(arm.config)["egm_port"]
            assert probe.get_execution_state().ctrlexecstate == "running"
            s = arm.state()
            assert s.q == pytest.approx([HOME] * 3, abs=1e-3) and s.t > 0
            t_before = s.t
            time.sleep(1.5)                                     # > \CommTimeout: the keeper holds the session
            assert probe.get_execution_state().ctrlexecstate == "running"
            assert arm.state().t > t_before + 1.4

            arm.prepare_servo()                                 # (the keeper sleeps: "sent" is the caller's)
            sent = arm.stats["sent"]
            with pytest.raises(SetpointRejected, match="joint 2 position 2.000 rad outside"):
                arm.servo(np.array([HOME, 2.0, HOME]), np.zeros(3), np.zeros(3))
            with pytest.raises(SetpointRejected, match="speed"):
                arm.servo(np.array([HOME] * 3), np.array([0.0, 0.0, 99.0]), np.zeros(3))
            assert arm.stats["sent"] == sent, "a refused setpoint was sent"
            arm.finish_servo()
            time.sleep(0.05)
            assert max(abs(x - math.degrees(HOME)) for x in arm.sample.planned_deg[:3]) < 0.1
            with pytest.raises(SetpointRejected, match="move refused"):
                arm.move_to(np.array([HOME, HOME, -1.0]))

            target = np.array([HOME + 0.15, HOME - 0.1, HOME + 0.05])
            t0 = arm.clock.now()
            arm.move_to(target, speed=0.3)
            s = arm.state()
            print(f"move_to 0.15 rad at speed 0.3: {s.t - t0:.3f} s of controller time, "
                  f"{np.abs(s.q - target).max() * 1e3:.2f} mrad off")
            assert np.abs(s.q - target).max() < 1e-3

            arm.disconnect()
            arm.disconnect()
            assert probe.get_execution_state().ctrlexecstate == "stopped"
            probe.set_controller_state("motoroff")
            with pytest.raises(ProtectiveStop, match="motors off"):
                arm.connect()
            assert not arm.connected and egm.probe(arm.config)["egm_port"] is None   # nothing left bound
        finally:
            arm.disconnect()
            probe.close()
    assert any("RAPID started (EGM session 1)" in x for x in emu.lines)
    assert any("RAPID stopped" in x and "stopped through RWS" in x for x in emu.lines)


def test_a_250_hz_stream_follows_its_references_and_the_cup_opens_from_the_motion_packet():
    with Emulator() as emu:
        arm, probe = egm_arm(emu), RWS(emu.url)
        gripper = EgmGripper(arm, open_level=True)
        try:
            arm.connect()
            gripper.connect()
            assert gripper.state().holding and probe.get_digital_io("diGripper") == 0
            q0 = np.array(arm.state().q)
            amp, w, ph = 0.12, 2 * math.pi * 1.0, np.array([0.0, 1.0, 2.0])

            def sample(t):
                return (q0 + amp * (np.sin(w * t + ph) - np.sin(ph)), amp * w * np.cos(w * t + ph),
                        -amp * w * w * np.sin(w * t + ph))

            walls, seen = [], []

            def on_cycle(_tk):
                walls.append(time.perf_counter())
                seen.append(arm.sample)

            loop = Loop(arm, gripper, arm.clock, max_missed_streak=25, realtime=Realtime(priority=50))
            res = loop.run(sample, 5.0, t_open=2.0, on_cycle=on_cycle, keep_states=True)
            arm.move_to(q0, speed=0.3)                          # (the keeper holds between the two)

            # cadence, on the host's clock at each cycle's start, and the samples the loop saw
            err = np.abs(np.diff(walls) - PERIOD) * 1e3
            dt = np.diff([s.t for s in seen])
            skipped = int(np.sum(np.round(dt / PERIOD) - 1))
            # lag: the measured motion is the references' a delay behind
            ts, q = res.measured.t - res.t_start, res.measured.q
            keep = ts > 0.3
            lags = np.arange(0.0, 0.04, 0.0002)
            cost = [np.sqrt(np.mean((q[keep] - np.array([sample(t - lag)[0] for t in ts[keep]])) ** 2))
                    for lag in lags]
            lag, rms = lags[int(np.argmin(cost))], min(cost)
            print(f"\nEGM stream: {res.cycles} cycles, period error p50 {np.percentile(err, 50):.3f} ms p99 "
                  f"{np.percentile(err, 99):.3f} ms max {err.max():.2f} ms; {res.missed_deadlines} missed deadlines, "
                  f"{skipped} samples skipped, {arm.stats['lost']} datagrams lost (seqno), "
                  f"{arm.stats['undecodable']} undecodable; lag {lag * 1e3:.1f} ms, residual {rms * 1e3:.2f} mrad "
                  f"rms; scheduling {res.realtime}; driver counts {arm.stats}")
            assert res.cycles == 1251 and not res.stopped_early
            assert res.missed_deadlines <= 0.01 * res.cycles and arm.stats["lost"] == 0
            assert 0.010 <= lag <= 0.020, f"lag {lag * 1e3:.1f} ms"
            assert rms < 2e-3
            assert np.ptp(q[keep], axis=0).min() > 0.2            # it really moved

            # the cup: digVal went in the packet after the cycle that released, with that packet's reference,
            # and the controller applied it one period after the sample that packet answered (t_cmd)
            t_cmd = res.t_open_command
            k = int(round((t_cmd - res.t_start) / PERIOD)) - 1   # the cycle whose packet carried it
            assert t_cmd == pytest.approx(res.t_start + 2.0 + PERIOD, abs=PERIOD + 1e-6)
            echo = next(s for s in seen if s.digval)
            assert echo.t == pytest.approx(t_cmd + PERIOD, abs=1e-6), "digVal took effect a cycle late"
            assert echo.planned_deg[:3] == pytest.approx(np.degrees(sample(k * PERIOD)[0]), abs=1e-9)
            assert not [s for s in seen if s.t <= t_cmd and s.digval]
            assert arm.output_t == pytest.approx(t_cmd - PERIOD, abs=1e-9)
            assert probe.get_digital_io("diGripper") == 1 and not gripper.state().holding
            release = emu.truth("release")
            assert len(release) == 1 and release[0]["t_command"] == pytest.approx(t_cmd, abs=1e-6)
            delay = release[0]["released_t"] - t_cmd
            landing = emu.truth("landing")
            print(f"cup opened {delay * 1e3:.1f} ms after the command; landed {landing}")
            assert 0.025 < delay < 0.045 and len(landing) == 1 and landing[0]["surface"] == "floor"

            t = gripper.grasp()                                  # outside a run: the keeper's next packet
            arm.wait_sample(t + PERIOD)                          # t: when the controller applied it
            assert probe.get_digital_io("diGripper") == 0 and gripper.state().holding
        finally:
            arm.disconnect()
            probe.close()
    stats = next(x for x in emu.lines if x.startswith("emulator: EGM: sent"))
    print(stats)


def test_kill_9_of_the_controller_mid_stream_is_connection_lost_within_100_ms():
    with Emulator("--plant", "lowpass") as emu:
        arm = egm_arm(emu)
        try:
            arm.connect()
            killed = {}

            def kill():
                time.sleep(1.0)
                killed["wall"] = time.perf_counter()
                os.kill(emu.proc.pid, signal.SIGKILL)

            threading.Thread(target=kill, daemon=True).start()
            loop = Loop(arm, EgmGripper(arm), arm.clock, realtime=Realtime(priority=50))
            with pytest.raises(ConnectionLost) as e:
                loop.run(hold([LOWPASS_HOME] * 3), 5.0)
            noticed = time.perf_counter()
            after_fresh = noticed - arm.clock.fresh_wall
            print(f"\nkill -9: ConnectionLost {after_fresh * 1e3:.1f} ms after the last fresh sample, "
                  f"{(noticed - killed['wall']) * 1e3:.1f} ms after the kill: {e.value}")
            assert after_fresh < 0.100
            assert "no fresh EGM sample" in str(e.value) and " ms " in str(e.value)
            assert arm.lost
            with pytest.raises(ConnectionLost):
                arm.state()
            t = time.perf_counter()
            arm.stop()                                           # never raises, asks nothing of a lost link
            arm.disconnect()
            assert time.perf_counter() - t < 0.5
        finally:
            arm.disconnect()


def test_a_rapid_stop_mid_stream_is_program_stopped_named_resume_starts_it_and_motors_off_is_named():
    with Emulator("--plant", "lowpass", "--stop-at", "2.0") as emu:
        arm = egm_arm(emu)
        try:
            arm.connect()
            assert arm.clock.now() < 1.5, "the emulator took too long to start for --stop-at 2.0"
            loop = Loop(arm, EgmGripper(arm), arm.clock, realtime=Realtime(priority=50))
            with pytest.raises(ProgramStopped) as e:
                loop.run(hold([LOWPASS_HOME] * 3), 5.0)
            print(f"\n{e.value}")
            assert "RAPID task T_ROB1 stopped at controller time 2.00" in str(e.value)
            assert "on the controller" in str(e.value) and "resume" in str(e.value)
            with pytest.raises(ProgramStopped):
                arm.state()
            assert "again" in arm.resume()
            assert RWS(emu.url).get_execution_state().ctrlexecstate == "running"
            res = loop.run(hold([LOWPASS_HOME] * 3), 0.3)
            assert res.cycles == 76

            def motors_off():                       # the pendant's motors-off (or a safety stop) mid-run
                time.sleep(0.3)
                RWS(emu.url).set_controller_state("motoroff")

            threading.Thread(target=motors_off, daemon=True).start()
            with pytest.raises(ProtectiveStop, match="switched its motors off"):
                loop.run(hold([LOWPASS_HOME] * 3), 3.0)
        finally:
            arm.disconnect()
    assert any("--stop-at 2 s fault" in x for x in emu.lines)

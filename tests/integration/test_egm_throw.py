"""`throwctl throw --backend egm` on a delta rig as an operator runs it: the genuine abb-robot-client 0.4.0 against
the delta's IRC5 emulator (a child process on its own address in 127.0.0.170–189) — the landing bar, and the
controller killed or its RAPID task stopped mid-throw."""
from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import threading
import time

import pytest

from delta_emulator import RWS_PORT, DeltaEmulator  # tests/integration/delta_emulator.py

pytest.importorskip("abb_robot_client")
pytest.importorskip("mujoco")

from abb_robot_client.rws import RWS  # noqa: E402

from throwctl.record.reader import SessionLogError, open_session  # noqa: E402

EXE = [shutil.which("throwctl")] if shutil.which("throwctl") else [sys.executable, "-m", "throwctl"]
ADDRESSES = [f"127.0.0.{i}" for i in range(170, 190)]
EGM_PORT = 6510
PERIOD = 0.004


def Emulator() -> DeltaEmulator:
    return DeltaEmulator("--realtime", "60", addresses=[(h, EGM_PORT) for h in ADDRESSES])


def throw_cli(emu: DeltaEmulator, tmp_path, target=("1.5", "0", "0"), *extra) -> subprocess.Popen:
    """`throw --backend egm --host H` on a delta rig (the built-in cell's, as `delta.sim`, with the emulator's
    ports: RWS 8080 needs no root) with a patient missed-deadline streak (on a loaded 2-core runner a stall can
    outlast the rig's 10 cycles)."""
    rig = tmp_path / "delta.toml"
    rig.write_text(f'[arm]\ntype = "delta.sim"\nrws_port = {RWS_PORT}\negm_port = {emu.egm_port}\n'
                   f'egm_listen = "{emu.host}"\nmissed_deadline_streak = 50\n')
    return subprocess.Popen(EXE + ["throw", "--rig", str(rig), "--backend", "egm", "--host", emu.host, "--target",
                                   *target, "--out", str(tmp_path), "--yes", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_until_moving(out, timeout: float = 60.0):
    """The session's file once joint states are on disk (past the header and the plan)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        files = list(out.glob("*.mcap"))
        if files and files[0].stat().st_size > 6000:
            return files[0]
        time.sleep(0.01)
    raise AssertionError("the throw never started")


def read_closed(session):
    deadline = time.monotonic() + 15                          # the writer process may still be finishing
    while True:
        try:
            return open_session(session)
        except SessionLogError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def every_cycle_kept(log) -> int:
    """Each setpoint has its measured state, one every 4 ms of controller time, the approach and the throw each
    whole (between the two runs the driver's keeper holds the arm, unrecorded); the number kept."""
    measured, commanded = log.messages("/arm/joint_state/measured"), log.messages("/arm/joint_state/commanded")
    assert len(measured) == len(commanded) > 25
    steps = [b["t"] - a["t"] for a, b in zip(commanded, commanded[1:])]
    pauses = [d for d in steps if d != pytest.approx(PERIOD, abs=1e-6)]
    assert len(pauses) <= 1 and all(0 < d < 1.0 for d in pauses), pauses
    return len(commanded)


@pytest.mark.timeout(300)
def test_cli_throws_over_egm_meet_the_landing_bar(tmp_path):
    """Two targets of tests/sim/test_delta_throws.py (a floor bin straight out, one at -30°), each its own run
    and session, the first of them the emulator's first release."""
    results = []
    with Emulator() as emu:
        for target in (("1.5", "0", "0"), ("1.0392", "-0.6", "0")):
            p = throw_cli(emu, tmp_path, target, "--json")
            out, err = p.communicate(timeout=120)
            assert p.returncode == 0, err
            results.append(json.loads(out))
    errors = [r["error_m"] for r in results]
    print(f"\nthrow --backend egm: errors {[f'{e * 1e2:.2f} cm' for e in errors]}")
    assert all(r["landing_source"] == "emulator_truth" and r["hit"] for r in results)
    assert max(errors) <= 0.01, errors                        # in-process the same targets land within 0.4 cm
    for r in results:
        log = open_session(r["session"])
        assert log.metadata["backends"] == {"arm": "delta.egm", "gripper": "gripper.egm"}
        assert log.messages("/throw/result")[0]["result"]["error_m"] == pytest.approx(r["error_m"])
        assert every_cycle_kept(log) > 100


@pytest.mark.timeout(300)
def test_the_controller_killed_mid_throw_is_connection_lost_within_100_ms_and_the_cycles_kept(tmp_path):
    with Emulator() as emu:
        p = throw_cli(emu, tmp_path)
        session = wait_until_moving(tmp_path)
        emu.proc.send_signal(signal.SIGKILL)
        t_fault = time.monotonic()
        out, err = p.communicate(timeout=60)
        exit_s = time.monotonic() - t_fault
    assert p.returncode == 3 and "ConnectionLost" in err and "Traceback" not in err, err
    ms = re.search(r"for (\d+) ms", err)
    assert ms is not None and int(ms.group(1)) <= 100, err
    assert exit_s < 4.5, exit_s
    log = read_closed(session)
    every_cycle_kept(log)
    assert any("aborted, arm stopped: ConnectionLost" in m["text"] for m in log.messages("/log"))


@pytest.mark.timeout(300)
def test_a_rapid_stop_mid_throw_is_named_and_the_cycles_kept(tmp_path):
    with Emulator() as emu:
        p = throw_cli(emu, tmp_path)
        session = wait_until_moving(tmp_path)
        threading.Thread(target=lambda: RWS(f"http://{emu.host}:{RWS_PORT}").stop(), daemon=True).start()
        out, err = p.communicate(timeout=60)
    assert p.returncode == 3 and "ProgramStopped" in err and "RAPID task" in err, err
    assert "Traceback" not in err, err
    log = read_closed(session)
    every_cycle_kept(log)
    assert any("aborted, arm stopped: ProgramStopped" in m["text"] for m in log.messages("/log"))

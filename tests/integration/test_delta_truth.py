"""The delta emulator's ground truth over RWS (drivers/delta/emulator_truth.py against the emulator's private
/throwctl/… routes), through the genuine abb-robot-client 0.4.0, and a Session throw scored by it.

Each test starts `python -m drivers.delta.emulator` in its own process on its own free address in
127.0.0.200–209 (test_egm_driver.py takes .220–.240, test_egm_emulator.py .210–.239), RWS on 8080 and EGM to
that address's UDP 6510, with test_egm_driver.py's harness.
"""
from __future__ import annotations

import json
import socket
import time
import types

import numpy as np
import pytest

pytest.importorskip("abb_robot_client")
pytest.importorskip("mujoco")

import requests  # noqa: E402
from abb_robot_client.rws import RWS, ABBException  # noqa: E402

import test_egm_driver as harness  # noqa: E402  (tests/integration: its ports)
from delta_emulator import DeltaEmulator  # noqa: E402  (tests/integration/delta_emulator.py)
from drivers.delta import factories  # noqa: E402
from drivers.delta.config import DeltaArmConfig  # noqa: E402
from drivers.delta.egm import EgmArm, EgmConfig, EgmGripper  # noqa: E402
from drivers.delta.emulator_truth import DeltaEmulatorTruth, _status_of  # noqa: E402

ADDRESSES = [f"127.0.0.{i}" for i in range(200, 210)]
RWS_PORT, EGM_PORT = harness.RWS_PORT, harness.EGM_PORT


def Emulator(*args: str) -> DeltaEmulator:
    """The emulator under SCHED_FIFO on the first free address of 127.0.0.200–209."""
    return DeltaEmulator("--realtime", "60", *args, addresses=[(h, EGM_PORT) for h in ADDRESSES])


def config_of(emu) -> EgmConfig:
    return EgmConfig(host=emu.host, rws_port=RWS_PORT, egm_port=EGM_PORT, egm_listen=emu.host)


def wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.01)
    raise AssertionError(f"{what} within {timeout:g} s")


def test_the_probe_finds_the_emulator_and_a_target_placed_through_it_is_the_sims():
    with Emulator() as emu:
        t0 = time.perf_counter()
        truth = DeltaEmulatorTruth.probe(config_of(emu))
        probe_s = time.perf_counter() - t0
        assert truth is not None
        try:
            updates, t1 = truth.updates, time.perf_counter()
            time.sleep(1.0)
            rate = (truth.updates - updates) / (time.perf_counter() - t1)
            print(f"\nprobe {probe_s * 1e3:.0f} ms; status streamed at {rate:.0f} Hz")
            assert 40 < rate < 60 and truth.error is None                # every 5th 4 ms cycle
            assert truth.source == "emulator_truth" and truth.holding and truth.released_t is None
            assert truth.landing is None
            pos, quat = truth.projectile_pose()
            assert pos.shape == (3,) and np.linalg.norm(quat) == pytest.approx(1.0)
            assert pos[2] == pytest.approx(1.0, abs=0.01)           # in the cup, 1 m below the base (2 m up)

            truth.set_target([1.4, -0.3, 0.0], [0.0, 0.6, 0.8], 0.11, False)
            target = truth.status["target"]                         # as the emulator's world has it
            assert target["position"] == pytest.approx([1.4, -0.3, 0.0], abs=1e-9)
            assert target["normal"] == pytest.approx([0.0, 0.6, 0.8], abs=1e-9)
            assert target["radius"] == pytest.approx(0.11) and target["sticky"] is False
            truth.begin_throw(12)
            assert truth.status["next_throw"] == 12

            # the routes are RWS's: digest-authenticated, errors in RWS's shape
            url = f"http://{emu.host}:{RWS_PORT}/throwctl/status?json=1"
            assert requests.get(url, timeout=5).status_code == 401
            rws = RWS(f"http://{emu.host}:{RWS_PORT}")
            try:
                with pytest.raises(ABBException, match="radius") as e:
                    rws._do_post("throwctl/target", {"position": "1,0,0", "normal": "0,0,1", "radius": "-1",
                                                     "sticky": "true"})
                assert e.value.code == 400
                with pytest.raises(ABBException, match="three comma-separated") as e:
                    rws._do_post("throwctl/target", {"position": "1,0", "normal": "0,0,1", "radius": "0.1",
                                                     "sticky": "true"})
                with pytest.raises(ABBException) as e:
                    rws._do_get("throwctl/nothing")
                assert e.value.code == 404
            finally:
                rws.close()
        finally:
            truth.close()
    assert DeltaEmulatorTruth.probe(config_of(emu)) is None                  # nothing listening: None


def test_a_released_object_is_reported_with_its_release_and_landing():
    """The cup opened outside a run (the keeper's packet carries digVal): the object falls from the cup to the
    floor; the truth says when it left and where it landed, as the emulator's own stderr lines do."""
    with Emulator() as emu:
        cfg = config_of(emu)
        context = types.SimpleNamespace()
        arm = factories.open_arm(DeltaArmConfig(type="delta.egm", host=emu.host, rws_port=RWS_PORT,
                                                egm_listen=emu.host), context)
        truth = context.truth
        assert isinstance(truth, DeltaEmulatorTruth) and isinstance(arm, EgmArm)
        assert arm.config == EgmConfig(**{**cfg.__dict__, "period_s": 0.004})
        gripper = EgmGripper(arm)
        try:
            arm.connect()
            gripper.connect()
            truth.begin_throw(3)
            assert truth.holding
            t_cmd = gripper.release()
            wait_for(lambda: truth.landing is not None, 5.0, "no landing reported")
            assert not truth.holding
            release, landing = emu.truth("release"), emu.truth("landing")
            assert len(release) == 1 and release[0]["throw"] == 3            # the throw index given
            assert release[0]["t_command"] == pytest.approx(t_cmd, abs=1e-6)
            assert truth.released_t == pytest.approx(release[0]["released_t"], abs=1e-9)
            assert 0.025 < truth.released_t - t_cmd < 0.045                  # the cup's 35 ms ± 2 ms
            ld = truth.landing
            assert ld.surface == landing[0]["surface"] == "floor"
            assert ld.point == pytest.approx(landing[0]["point"], abs=1e-9) and ld.t == landing[0]["t"]
            assert abs(ld.point[0]) < 0.01 and abs(ld.point[1]) < 0.01       # straight down from the cup
            pos, _ = truth.projectile_pose()
            assert pos[2] < 0.1
            # the next throw: until the pick reaches the emulator, the old landing is not this throw's
            truth.begin_throw(4)
            assert truth.holding and truth.landing is None and truth.released_t is None
            gripper.grasp()
            wait_for(lambda: truth.status["holding"], 2.0, "the pick never showed")
            assert truth.holding and truth.landing is None
        finally:
            arm.disconnect()
            truth.close()


def test_the_status_stream_goes_to_a_subscribed_port_until_it_unsubscribes():
    with Emulator() as emu:
        rws = RWS(f"http://{emu.host}:{RWS_PORT}")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((emu.host, 0))
            sock.settimeout(0.5)
            me = {"host": emu.host, "port": str(sock.getsockname()[1])}
            for bad in ({"port": "0"}, {"port": "70000"}, {"port": "x"}, {"host": "localhost"}, {"host": ""}):
                with pytest.raises(ABBException) as e:
                    rws._do_post("throwctl/subscribe", me | bad)
                assert e.value.code == 400
            rws._do_post("throwctl/subscribe", me)
            got, t0 = [], time.monotonic()
            while time.monotonic() - t0 < 0.5:
                got.append(json.loads(sock.recv(65536)))
            assert 20 <= len(got) <= 30                                  # 50 Hz
            assert all(x["_type"] == "throwctl-status" and x["holding"] for x in got)
            ts = [x["t"] for x in got]
            assert all(b - a == pytest.approx(0.02, abs=1e-9) for a, b in zip(ts, ts[1:]))
            assert got[-1].keys() == _status_of(rws._do_get("throwctl/status")).keys()
            rws._do_post("throwctl/unsubscribe", me)
            time.sleep(0.05)
            sock.settimeout(0.0)
            while True:                                                  # what was under way
                try:
                    sock.recv(65536)
                except BlockingIOError:
                    break
            sock.settimeout(0.2)
            with pytest.raises(socket.timeout):
                sock.recv(65536)
        finally:
            sock.close()
            rws.close()


def test_a_lowpass_plant_emulator_has_no_truth_to_give():
    with Emulator("--plant", "lowpass") as emu:
        assert DeltaEmulatorTruth.probe(config_of(emu)) is None
        rws = RWS(f"http://{emu.host}:{RWS_PORT}")
        try:
            with pytest.raises(ABBException) as e:
                rws._do_get("throwctl/status")
            assert e.value.code == 404                        # what a real IRC5 answers there too
        finally:
            rws.close()
        context = types.SimpleNamespace()
        factories.open_arm(DeltaArmConfig(type="delta.egm", host=emu.host, rws_port=RWS_PORT,
                                          egm_listen=emu.host), context)
        assert context.truth is None


@pytest.mark.timeout(300)
def test_a_session_throw_over_egm_is_scored_by_the_emulators_truth(tmp_path):
    from throwctl.plan.planner import PLANNERS
    if "delta" not in PLANNERS:
        pytest.skip("the delta planner (throwctl.plan.planner.PLANNERS['delta']) does not exist yet")
    from throwctl.execute import target_from
    from throwctl.record.reader import open_session
    from throwctl.rig import load_rig, parse_rig
    from throwctl.session import Session

    with Emulator() as emu:
        data = load_rig(cell="delta").with_backend("egm", emu.host).model_dump()
        data["arm"] |= {"rws_port": RWS_PORT, "egm_listen": emu.host, "egm_port": EGM_PORT,
                        "missed_deadline_streak": 50}
        rig = parse_rig(data, "test")
        assert rig.arm.type == "delta.egm"
        # two of tests/sim/test_delta_throws.py's floor bins (1.5 m straight out, 1.2 m at -30°)
        targets = [((1.5, 0.0, 0.0), (0.0, 0.0, 1.0)), ((1.0392, -0.6, 0.0), (0.0, 0.0, 1.0))]
        with Session(rig, out_dir=tmp_path, verb="test") as s:
            assert isinstance(s.devices.truth, DeltaEmulatorTruth)
            for pos, normal in targets:
                s.throw(target_from(rig, pos, normal))
        results = s.throws
    errors = [r.error_m for r in results]
    print(f"\nEGM throws scored by the emulator's truth: errors {[f'{e * 1e2:.2f} cm' for e in errors]}; "
          f"missed deadlines {[r.loop.missed_deadlines for r in results]}")
    for r in results:
        print(f"  throw {r.index}: landed {np.round(r.landing, 3).tolist()} for "
              f"{np.round(r.target.position, 3).tolist()}, released {(r.actual_t - r.planned_t) * 1e3:+.1f} ms "
              "from the plan")
    print(*[x for x in emu.lines if x.startswith("emulator: EGM:")])       # its cycle's stalls, if any
    # scored by the truth, and the truth is the emulator's own
    assert all(r.landing_source == "emulator_truth" for r in results) and None not in errors
    releases, landings = emu.truth("release"), emu.truth("landing")
    assert [x["throw"] for x in releases] == [r.index for r in results]
    for r, x, ld in zip(results, releases, landings):
        assert r.actual_t == pytest.approx(x["released_t"], abs=1e-9)
        assert r.landing_truth == pytest.approx(ld["point"], abs=1e-9)
    log = open_session(s.path)
    assert log.metadata["backends"]["arm"] == "delta.egm"
    assert len(log.messages("/projectile/pose")) > 50
    # as accurate as in-process (there within 0.4 cm): the first throw of a session too, which landed 4.8 cm long
    # while the first release stalled the emulator's cycle for 10 ms (numpy.random imported on first use)
    assert max(errors) < 0.01

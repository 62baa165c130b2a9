"""The ABB IRC5 emulator (EGM + RWS 1.0), driven by the genuine abb-robot-client 0.4.0 over loopback.

Each test starts `python -m drivers.delta.emulator` in its own process on its own free address in
127.0.0.210–239 (RWS on 8080, EGM to that address's UDP 6510, the defaults); the client runs here. The
emulator runs under SCHED_FIFO where permitted, as the UR emulator's tests do (a controller's cycle never
waits for the client's machine), and so does the test's own 250 Hz reply loop. Timing is asserted in the controller's own clock (header.tm,
feedBack.time) where possible, with slack for a loaded 2-core machine.
"""
from __future__ import annotations

import fcntl
import math
import os
import socket
import struct
import time
from contextlib import contextmanager

import numpy as np
import pytest

from delta_emulator import READY, DeltaEmulator  # tests/integration/delta_emulator.py

pytest.importorskip("abb_robot_client")
requests = pytest.importorskip("requests")

from abb_robot_client._egm_protobuf import egm_pb2  # noqa: E402
from abb_robot_client.egm import EGM  # noqa: E402
from abb_robot_client.rws import RWS, ABBException  # noqa: E402

from drivers.delta.emulator.plant import LowPassPlant  # noqa: E402

ADDRESSES = [f"127.0.0.{i}" for i in range(210, 240)]   # (other tests use .20–.65, .200, .241, .250)
EGM_PORT, RWS_PORT = 6510, 8080
# SCHED_FIFO where permitted, but not pinned: the UR emulators of the other test files run FIFO 60 pinned to
# CPU 0, and a FIFO thread of the same priority is never preempted by another — one building its MuJoCo
# world held CPU 0 for ~90 ms at a time and this emulator, pinned there too, lost 4–6 cycles in a row (449 of
# 500 datagrams in 2 s). Unpinned, the kernel's real-time balancing runs it on whichever CPU is free of them.
REALTIME = ("--realtime", "60", "--plant", "lowpass")
HOME_DEG = math.degrees(0.5)                              # LowPassPlant's default pose, every axis
SIOCGSTAMP = 0x8906                                       # Linux: the last datagram's receive time (timeval)


# ============================================================================================ helpers
def Emulator(*args: str) -> DeltaEmulator:
    """The emulator (the low-pass plant, SCHED_FIFO) on the first free address of this file's range."""
    emu = DeltaEmulator(*REALTIME, *args, addresses=[(h, EGM_PORT) for h in ADDRESSES], ready_s=20.0)
    assert emu.ready == f"{READY}{emu.host} (RWS port {RWS_PORT}, EGM to {emu.host}:{EGM_PORT})"
    return emu


def egm_client(host: str) -> EGM:
    """The genuine EGM client, on loopback: EGM() binds 0.0.0.0, so its socket is replaced by one on `host`."""
    egm = EGM(port=0)                  # (an ephemeral port on every interface, closed at once)
    egm.socket.close()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((host, EGM_PORT))
    try:                               # the first SIOCGSTAMP turns on the kernel's receive timestamps
        fcntl.ioctl(s.fileno(), SIOCGSTAMP, bytes(16))
    except OSError:
        pass                           # (ENOENT: nothing received yet; timestamps are on from now)
    egm.socket = s
    return egm


def arrival(egm: EGM) -> float:
    """When the datagram just read reached the socket (kernel timestamp, s): the client's read time would add
    its own scheduling delay."""
    sec, usec = struct.unpack("qq", fcntl.ioctl(egm.socket.fileno(), SIOCGSTAMP, bytes(16)))
    return sec + usec * 1e-6


def robot_time(state) -> float:
    t = state.robot_message.feedBack.time
    return t.sec + t.usec * 1e-6


def newest(egm: EGM, timeout: float):
    """The newest state: wait for one datagram, then read what else is queued (receive returns the oldest)."""
    ok, st = egm.receive_from_robot(timeout)
    if not ok:
        return None
    while True:
        ok, nxt = egm.receive_from_robot(0)
        if not ok:
            return st
        st = nxt


def sensor_with_digval(joints_deg, digval: bool, seqno: int = 1) -> bytes:
    """An EgmSensor carrying RAPIDtoRobot.digVal, which send_to_robot cannot set."""
    m = egm_pb2.EgmSensor()
    m.header.mtype = egm_pb2.EgmHeader.MSGTYPE_CORRECTION
    m.header.seqno = seqno
    m.planned.joints.joints.extend(float(x) for x in joints_deg)
    m.RAPIDtoRobot.digVal = digval
    return m.SerializeToString()


@contextmanager
def realtime_client(priority: int = 50):
    """This thread under SCHED_FIFO while a 250 Hz reply loop runs, where permitted (as an EGM driver runs its
    loop): on the shared 2-core machine a normal-priority client was seen missing 30 of 250 reply deadlines in
    a row of stalls, which tests the machine's load, not the emulator. Normal scheduling is restored after."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        raised = True
    except (AttributeError, OSError):
        raised = False
    try:
        yield raised
    finally:
        if raised:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def wait_for(predicate, timeout: float, period: float = 0.01):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = predicate()
        if v:
            return v
        time.sleep(period)
    return predicate()


# ============================================================================================ pure parts
def test_lowpass_plant_time_constant_delay_and_limits():
    p = LowPassPlant((0.0, 0.0, 0.0), cutoff_hz=20.0, delay_s=0.004)
    p.set_reference((1.0, 1.0, 1.0))
    out = []
    for _ in range(100):
        p.step(0.004)
        out.append(p.joints()[0])
    a = 1 - math.exp(-0.004 * 2 * math.pi * 20)
    assert out[0] == 0.0                                   # the servo delay: one period before anything shows
    assert out[1] == pytest.approx(a, rel=1e-9)            # then the first-order step of the 20 Hz filter
    assert out[-1] == pytest.approx(1.0, abs=1e-9)
    p.set_reference((5.0, -5.0, 0.2))                      # beyond both limits: clamped
    for _ in range(200):
        p.step(0.004)
    assert p.joints() == pytest.approx([1.745, -0.805, 0.2], abs=1e-9)
    with pytest.raises(ValueError):
        p.set_reference((0.0, 0.0))


# ============================================================================================ RWS
def test_rws_tasks_start_stop_io_jointtarget_through_the_client():
    with Emulator() as emu:
        r = RWS(emu.url)
        tasks = r.get_tasks()
        assert list(tasks) == ["T_ROB1"]
        t = tasks["T_ROB1"]
        assert t.active and t.motiontask and t.type_ == "normal" and t.excstate == "ready"
        assert r.get_execution_state().ctrlexecstate == "stopped"
        assert r.get_controller_state() == "motoron"
        jt = r.get_jointtarget()
        assert jt.robax[:3] == pytest.approx([HOME_DEG] * 3, abs=1e-4)
        assert list(jt.robax[3:]) == [0, 0, 0] and list(jt.extax) == [9e9] * 6

        rtt = []
        for _ in range(20):
            t0 = time.perf_counter()
            r.get_execution_state()
            rtt.append(time.perf_counter() - t0)
        print(f"RWS round trip through the client: median {np.median(rtt) * 1e3:.1f} ms, "
              f"max {max(rtt) * 1e3:.1f} ms")
        assert np.median(rtt) < 0.05                       # (no 40 ms Nagle/delayed-ACK stall per request)

        r.start(cycle="once")
        st = r.get_execution_state()
        assert (st.ctrlexecstate, st.cycle) == ("running", "once")
        assert r.get_tasks()["T_ROB1"].excstate == "started"
        with pytest.raises(ABBException) as e:             # already running
            r.start()
        assert e.value.code == 400 and "running" in str(e.value)
        with pytest.raises(ABBException):                  # resetpp only while stopped
            r.resetpp()

        assert r.get_digital_io("diGripper") == 0
        r.set_digital_io("diGripper", True)
        assert r.get_digital_io("diGripper") == 1
        r.set_digital_io("diGripper", 0)
        assert r.get_digital_io("diGripper") == 0
        with pytest.raises(ABBException) as e:
            r.get_digital_io("doNoSuchSignal")
        assert e.value.code == 400 and "doNoSuchSignal" in str(e.value)

        r.stop()
        assert r.get_execution_state().ctrlexecstate == "stopped"
        assert r.get_tasks()["T_ROB1"].excstate == "stopped"
        r.resetpp()
        assert r.get_tasks()["T_ROB1"].excstate == "ready"

        r.set_controller_state("motoroff")
        assert r.get_controller_state() == "motoroff"
        with pytest.raises(ABBException) as e:
            r.start()
        assert "motors off" in str(e.value).lower()
        r.set_controller_state("motoron")
        r.start()
        r.set_controller_state("motoroff")                 # motors off stops RAPID
        assert r.get_execution_state().ctrlexecstate == "stopped"

        r.close()                                          # GET /logout
        assert r.get_controller_state() == "motoroff"      # (a fresh digest login on the same session object)
        bad = RWS(emu.url, password="not-robotics")
        with pytest.raises(ABBException) as e:
            bad.get_execution_state()
        assert e.value.code == 401
    assert any("RWS requests" in line for line in emu.lines)


def test_rws_digest_challenge_content_type_and_error_bodies():
    with Emulator() as emu:
        raw = requests.get(f"{emu.url}/rw/rapid/execution?json=1", timeout=5)
        assert raw.status_code == 401
        assert raw.headers["WWW-Authenticate"].startswith('Digest realm="validusers@robapi.abb"')
        assert 'qop="auth"' in raw.headers["WWW-Authenticate"]

        auth = requests.auth.HTTPDigestAuth("Default User", "robotics")
        with requests.Session() as s:
            ok = s.get(f"{emu.url}/rw/rapid/execution?json=1", auth=auth, timeout=5)
            assert ok.status_code == 200 and ok.headers["Content-Type"] == "application/json"
            assert ok.json()["_embedded"]["_state"][0]["_type"] == "rap-execution"
            assert "ABBCX" in s.cookies and "-http-session-" in s.cookies
            for url, method, status in ((f"{emu.url}/rw/no/such/thing?json=1", "GET", 404),
                                        (f"{emu.url}/rw/rapid/execution", "GET", 400),               # no json=1
                                        (f"{emu.url}/rw/rapid/execution?action=jump&json=1", "POST", 400),
                                        (f"{emu.url}/rw/panel/opmode?json=1", "POST", 405)):
                resp = s.request(method, url, auth=auth, timeout=5)
                assert resp.status_code == status, url
                assert resp.headers["Content-Type"] == "application/json"
                assert "WWW-Authenticate" not in resp.headers       # (the client would retry digest on any 4xx)
                body = resp.json()["_embedded"]["status"]
                assert body["code"] == status and body["msg"]

        r = RWS(emu.url)                                    # and the genuine client turns them into ABBException
        with pytest.raises(ABBException) as e:
            r._do_get("rw/no/such/thing")
        assert e.value.code == 404 and "not found" in str(e.value)
        with pytest.raises(ABBException) as e:
            r.get_jointtarget("ROB_9")
        assert e.value.code == 400
        r.close()


# ============================================================================================ EGM
def test_egm_streams_state_at_250_hz_after_rapid_start():
    with Emulator() as emu:
        egm = egm_client(emu.host)
        r = RWS(emu.url)
        try:
            assert egm.receive_from_robot(0.3) == (False, None)      # nothing before RAPID runs
            assert egm.send_to_robot([0, 0, 0]) is False             # (the client knows no controller yet)
            r.start()
            ok, first = egm.receive_from_robot(1.0)
            assert ok, "nothing within 1 s of RAPID start"
            assert first.rapid_running and first.motors_on
            egm.send_to_robot([HOME_DEG] * 3)
            arrivals, msgs = [], []
            t0 = None
            while True:                                # count by kernel arrival time over 2.0 s
                ok, st = egm.receive_from_robot(0.1)
                assert ok, f"no datagram for 100 ms after {len(arrivals)} in the window"
                egm.send_to_robot([HOME_DEG] * 3)      # (keeps the session alive)
                t = arrival(egm)
                t0 = t if t0 is None else t0
                if t - t0 >= 2.0:
                    break
                arrivals.append(t)
                msgs.append(st)
            n = len(arrivals)
            err = np.abs(np.diff(arrivals) - 0.004) * 1e3
            print(f"EGM: {n} datagrams in 2.0 s; arrival period error p50 {np.percentile(err, 50):.3f} ms, "
                  f"p99 {np.percentile(err, 99):.3f} ms, max {err.max():.3f} ms")
            assert 490 <= n <= 510
            seq = [m.robot_message.header.seqno for m in msgs]
            tm = [m.robot_message.header.tm for m in msgs]
            assert np.all(np.diff(seq) == 1) and np.all(np.diff(tm) == 4)          # no gaps, 4 ms of robot time
            st = msgs[-1]
            rm = st.robot_message
            assert robot_time(st) == pytest.approx(rm.header.tm / 1e3, abs=1e-6)
            assert rm.header.mtype == egm_pb2.EgmHeader.MSGTYPE_DATA
            assert rm.mciState.state == egm_pb2.EgmMCIState.MCI_RUNNING
            assert st.rapid_running and st.motors_on and rm.mciConvergenceMet
            assert len(st.joint_angles) == 6
            assert st.joint_angles[:3] == pytest.approx([HOME_DEG] * 3, abs=1e-6)
            assert list(st.joint_angles[3:]) == [0, 0, 0]
            pos, quat = st.cartesian
            assert list(quat) == [1, 0, 0, 0] and len(pos) == 3
            assert st.joint_angles_planned[:3] == pytest.approx([HOME_DEG] * 3, abs=1e-6)
            assert egm.egm_addr[0] == emu.host                        # the client replies to the controller
        finally:
            egm.close()
            r.close()
    print(next(line for line in emu.lines if line.startswith("emulator: EGM: sent")))


def test_streamed_joint_references_are_followed_with_the_low_pass_lag():
    with Emulator() as emu:
        egm = egm_client(emu.host)
        r = RWS(emu.url)
        try:
            r.start()
            st = newest(egm, 1.0)
            t0 = robot_time(st)
            amp, f = 8.0, 2.0                          # deg, Hz: ~50 °/s peak on each axis

            def ref(t):
                return [HOME_DEG + amp * math.sin(2 * math.pi * f * (t - t0) + ph) - amp * math.sin(ph)
                        for ph in (0.0, 1.0, 2.0)]

            rows = []
            sent = []
            late = 0
            with realtime_client():
                while True:
                    ok, st = egm.receive_from_robot(0.1)
                    assert ok
                    t = robot_time(st)
                    rows.append((t, *st.joint_angles[:3]))
                    # the reply to the state before last drove the step that ended at this one (the controller
                    # sends, then moves)
                    if len(sent) >= 2 and st.joint_angles_planned[:3] != pytest.approx(sent[-2], abs=1e-9):
                        late += 1                      # our reply missed its cycle (this process was slow)
                    if t - t0 >= 1.0:
                        break
                    sent.append(ref(t))                # the reference for the instant of the state just read
                    assert egm.send_to_robot(sent[-1])
            last_sent = sent[-1]
            a = np.array(rows)
            ts, y = a[:, 0], a[:, 1:4]
            keep = ts - t0 >= 0.2                      # past the start-up transient
            lags = np.arange(0.0, 0.040, 0.0001)
            cost = [np.mean((y[keep] - np.array([ref(t - lag) for t in ts[keep]])) ** 2) for lag in lags]
            lag = lags[int(np.argmin(cost))]
            rms = math.sqrt(min(cost))
            said = f"lag {lag * 1e3:.1f} ms, residual {rms:.3f} deg rms, {late} of {len(rows)} replies late"
            print(f"low-pass {said}")
            assert late <= 0.2 * len(rows), f"the test client could not keep up at 250 Hz: {said}"
            assert 0.010 <= lag <= 0.025, said
            assert rms < 0.2, said                     # it follows the reference, shifted by the lag
            moved = np.ptp(y[keep], axis=0)
            assert np.all(moved > 10.0)                # it really moved (±8° sines)
            time.sleep(0.05)
            st = newest(egm, 0.5)
            assert st.joint_angles_planned[:3] == pytest.approx(last_sent, abs=1e-9)
        finally:
            egm.close()
            r.close()


def test_digval_sets_the_gripper_signal_in_the_same_cycle_as_its_reference():
    with Emulator() as emu:
        egm = egm_client(emu.host)
        r = RWS(emu.url)
        try:
            r.start()
            st = newest(egm, 1.0)
            target = [HOME_DEG + 3.0, HOME_DEG - 2.0, HOME_DEG + 1.0]
            egm.socket.sendto(sensor_with_digval(target, True), egm.egm_addr)
            seen = None
            for _ in range(20):                        # ≤ 80 ms of states
                ok, st = egm.receive_from_robot(0.1)
                assert ok
                if st.robot_message.RAPIDfromRobot.digVal:
                    seen = st
                    break
                egm.send_to_robot(st.joint_angles_planned[:3])    # keep the session alive meanwhile
            assert seen is not None, "digVal never echoed in RAPIDfromRobot"
            assert seen.joint_angles_planned[:3] == pytest.approx(target, abs=1e-9)   # same cycle as its reference
            assert r.get_digital_io("diGripper") == 1
            for _ in range(50):                        # 0.2 s of packets without digVal leave the signal alone
                ok, st = egm.receive_from_robot(0.1)
                assert ok
                egm.send_to_robot(target)
            assert r.get_digital_io("diGripper") == 1 and st.robot_message.RAPIDfromRobot.digVal
            egm.socket.sendto(sensor_with_digval(target, False, 3), egm.egm_addr)
            assert wait_for(lambda: r.get_digital_io("diGripper") == 0, 1.0)
        finally:
            egm.close()
            r.close()


def test_comm_timeout_ends_the_session_after_one_second_of_silence():
    with Emulator() as emu:
        egm = egm_client(emu.host)
        r = RWS(emu.url)
        try:
            r.start()
            t_end = time.perf_counter() + 0.3
            while time.perf_counter() < t_end:         # a live session first
                ok, st = egm.receive_from_robot(0.1)
                assert ok and st.rapid_running
                egm.send_to_robot([HOME_DEG + 1.0] * 3)
                last_reply_t = robot_time(st)
            stopped = None
            while stopped is None:                     # now silence; the stream goes on
                ok, st = egm.receive_from_robot(0.1)
                assert ok, "the controller went silent instead of reporting the stop"
                if not st.rapid_running:
                    stopped = st
                assert robot_time(st) - last_reply_t < 2.0
            silence = robot_time(stopped) - last_reply_t
            print(f"session ended after {silence:.3f} s of silence (robot time)")
            assert 1.0 <= silence <= 1.02             # \CommTimeout 1 s, within a cycle or two
            assert stopped.robot_message.mciState.state == egm_pb2.EgmMCIState.MCI_STOPPED
            assert stopped.motors_on
            assert r.get_execution_state().ctrlexecstate == "stopped"
            held = newest(egm, 0.5).joint_angles
            time.sleep(0.1)
            assert newest(egm, 0.5).joint_angles == pytest.approx(held, abs=1e-9)    # the axes hold
            r.start()                                  # a new session
            assert wait_for(lambda: (s := newest(egm, 0.5)) is not None and s.rapid_running, 1.0)
            assert any("EGM communication timeout" in line for line in emu.lines)
        finally:
            egm.close()
            r.close()


def test_stop_at_stops_rapid_at_that_controller_time():
    with Emulator("--stop-at", "1.0") as emu:
        egm = egm_client(emu.host)
        r = RWS(emu.url)
        try:
            r.start()
            first_stopped = None
            while first_stopped is None:
                ok, st = egm.receive_from_robot(0.5)
                assert ok
                if not st.rapid_running:
                    first_stopped = st
                else:
                    egm.send_to_robot(st.joint_angles[:3])
            assert 1000 <= first_stopped.robot_message.header.tm <= 1004
            assert r.get_execution_state().ctrlexecstate == "stopped"
        finally:
            egm.close()
            r.close()


def test_drop_at_silences_egm_and_closes_rws():
    with Emulator("--drop-at", "1.0") as emu:
        egm = egm_client(emu.host)
        r = RWS(emu.url)
        try:
            r.start()
            last = None
            while True:
                ok, st = egm.receive_from_robot(0.5)
                if not ok:
                    break
                last = st
                egm.send_to_robot(st.joint_angles[:3])
            assert last is not None and last.rapid_running
            assert 990 <= last.robot_message.header.tm <= 1000        # nothing sent from t = 1.0 s on
            assert egm.receive_from_robot(0.3) == (False, None)
            with pytest.raises(requests.exceptions.ConnectionError):
                r.get_execution_state()
            assert emu.proc.poll() is None                             # the process lives on until SIGTERM
        finally:
            egm.close()
            r.close()


def test_latency_fault_delays_every_egm_robot_datagram():
    with Emulator("--latency-ms", "20") as emu:
        egm = egm_client(emu.host)
        r = RWS(emu.url)
        try:
            r.start()
            newest(egm, 1.0)
            rtts = []
            for i in range(5):                          # reference out → first state whose planned shows it
                target = [HOME_DEG + 0.5 * (i + 1)] * 3
                st = newest(egm, 0.5)
                t_send = time.perf_counter()
                egm.send_to_robot(target)
                while True:
                    ok, st = egm.receive_from_robot(0.5)
                    assert ok
                    if st.joint_angles_planned[:3] == pytest.approx(target, abs=1e-9):
                        rtts.append(time.perf_counter() - t_send)
                        break
                    egm.send_to_robot(target)
            print(f"reference → echo with --latency-ms 20: {[round(x * 1e3, 1) for x in rtts]} ms")
            assert 0.020 <= min(rtts) and np.median(rtts) <= 0.032     # 20 ms + ≤ one cycle + publish offset
        finally:
            egm.close()
            r.close()

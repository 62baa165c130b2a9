"""The UR emulator's servoJ model, in lock-step with its real MuJoCo world (no sockets, no wall clock): a
planned throw streamed one target per cycle as servoJ positions lands as accurately as the in-process sim,
however the packages are bunched. These are the arm dynamics behind the RTDE path's landing bar, measured
without the host's scheduling in the way."""
from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.factories import new_world
from drivers.ur5e.emulator.controller import Controller
from drivers.ur5e.emulator.motion import Servo
from throwctl.rig import load_rig
from throwctl.execute import plane_error, target_from
from throwctl.plan.planner import planner_for

PERIOD = 0.002
TARGETS = [((1.3, -0.4, 0.0), (0, 0, 1)), ((1.7, 0.0, 0.0), (0, 0, 1)), ((2.0, 0.5, 0.0), (0, 0, 1)),
           ((2.2, -0.3, 0.0), (0, 0, 1)), ((1.7, 0.1, 0.7), (-1, 0, 0))]


def release_cycle(target) -> int:
    rig = load_rig()
    q = new_world(rig.cell()).arm_state()[1]
    return int(math.ceil(planner_for(rig).plan(target_from(rig, *target), q).t_release_command / PERIOD - 1e-9))


def stream_throw(target, arrival=lambda j: j + 1) -> np.ndarray:
    """Plan a throw on the emulator's world and stream it as servoJ targets: the target of cycle j reaches the
    controller in cycle `arrival(j)` (normally j + 1: one RTDE round trip; never before an earlier target's;
    targets arriving in the same cycle are one bunch of packages); the gripper output is set through the
    controller's RTDE inputs at the release command. Where the object landed."""
    rig = load_rig()
    world = new_world(rig.cell())
    ctl = Controller(world, period_s=PERIOD, tcp_offset=(0, 0, rig.arm.tool_length_m, 0, 0, 0))
    tg = target_from(rig, *target)
    world.set_target(tg.position, tg.normal, tg.radius, True)
    t, q, _ = world.arm_state()
    plan = planner_for(rig).plan(tg, q)
    traj = plan.trajectory
    n = int(math.ceil(traj.duration / PERIOD - 1e-9)) + 1
    open_at = int(math.ceil(plan.t_release_command / PERIOD - 1e-9)) + 1
    bunches: dict[int, list[int]] = {}
    last = 0
    for j in range(n):
        last = max(last, arrival(j))
        bunches.setdefault(last, []).append(j)
    ctl.motion = Servo(t, q, PERIOD, patience_s=ctl.lag - 2 * PERIOD)
    for k in range(n + 2000):
        if k in bunches:
            ctl.motion.update(traj.sample(bunches[k][-1] * PERIOD)[0], PERIOD, len(bunches[k]))
        if k == open_at:
            ctl.write_inputs({"tool_digital_output_mask": 1, "tool_digital_output": 1})
        t = ctl.tick(t).t
        if world.landing is not None:
            return np.array(world.landing.point, float)
    raise AssertionError("the object never landed")


@pytest.mark.timeout(120)
def test_servoj_stream_lands_like_the_in_process_sim():
    rig = load_rig()
    errors = [plane_error(stream_throw(tg), target_from(rig, *tg)) for tg in TARGETS]
    # measured 3.0–4.8 mm (the in-process sim: 2–10 mm with its release jitter); velocity fed a half period late
    # (backward differences) gave 10–17 mm
    assert max(errors) <= 0.008, errors


@pytest.mark.timeout(120)
@pytest.mark.parametrize("pattern", ["scattered", "sustained_before_release", "stall"])
def test_late_servoj_packages_move_the_landing_by_under_a_millimetre(pattern):
    """Packages a cycle late here and there, every package late from 40 ms before the release command on (a
    client answering slowly: a one-cycle slip the arm would follow 6 ms before the release), and a 20 ms stall:
    the buffer plays the stream at its own cadence."""
    target = TARGETS[4]                            # the board: the most sensitive to the release timing
    on_time, k = stream_throw(target), release_cycle(target)
    late = set(np.random.default_rng(7).choice(np.arange(50, k), size=40, replace=False).tolist())
    arrival = {"scattered": lambda j: j + 1 + (j in late),
               "sustained_before_release": lambda j: j + 1 + (j >= k - 20),
               "stall": lambda j: k - 19 if k - 30 <= j < k - 20 else j + 1}[pattern]
    assert np.linalg.norm(stream_throw(target, arrival) - on_time) <= 0.001   # the spot, not just its distance


def test_servo_plays_targets_at_the_stream_cadence_with_central_differences():
    """Targets on a parabola, one arriving as two bunched packages and the last two a cycle late: each setpoint
    comes one target later, stamped with its place in the stream (not its arrival), with the parabola's exact
    velocity and acceleration there."""
    a, b = np.linspace(0.1, 0.6, 6), np.linspace(-1.0, 1.0, 6)
    path = lambda s: 0.5 + b * s + a * s * s                  # noqa: E731
    servo = Servo(0.0, path(0.0), PERIOD, patience_s=0.03)
    steps = [1, 1, 2, 1, 1]                                   # the third target's package came with the fourth's
    arrive = [1, 2, 4, 6, 7]                                  # cycles; the last two a cycle late
    s, out = 0.0, []
    for n, k in zip(steps, arrive):
        s += n * PERIOD
        servo.update(path(s), PERIOD, n)
        out.append((s, servo.setpoint(k * PERIOD)))
    assert out[0][1] is None                                  # the first target waits for its successor
    for k in range(1, len(out)):
        s_prev = out[k - 1][0]
        t_sp, q, qd, qdd = out[k][1]
        assert t_sp == pytest.approx(PERIOD + s_prev - out[0][0])   # its place in the stream
        np.testing.assert_allclose(q, path(s_prev), atol=1e-12)
        np.testing.assert_allclose(qd, b + 2 * a * s_prev, atol=1e-9)
        np.testing.assert_allclose(qdd, 2 * a, atol=1e-6)
    assert servo.setpoint(7 * PERIOD + 0.029) is None         # a stalled client, within the buffer: wait
    held = servo.setpoint(7 * PERIOD + 0.030)                 # the buffer would run dry: rest on the last target
    assert held[0] == pytest.approx(s) and not held[2].any()
    np.testing.assert_allclose(held[1], path(s))
    assert servo.setpoint(0.2) is None                        # once
    servo.update(path(s + PERIOD), PERIOD, 1)                 # the stream restarts: its cadence starts anew
    assert servo.setpoint(0.3) is None
    servo.update(path(s + 2 * PERIOD), PERIOD, 1)
    assert servo.setpoint(0.302)[0] == pytest.approx(0.3)

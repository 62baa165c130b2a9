"""The UR emulator's servoJ model, in lock-step with its real MuJoCo world (no sockets, no wall clock): a
planned throw streamed one target per cycle as servoJ positions lands as accurately as the in-process sim,
however the packages are bunched. These are the arm dynamics behind the RTDE path's landing bar, measured
without the host's scheduling in the way."""
from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.factories import world_for
from drivers.ur5e.emulator.controller import Controller
from drivers.ur5e.emulator.motion import Servo
from throwctl.rig import load_rig
from throwctl.session import Planner, plane_error, target_from

PERIOD = 0.002
TARGETS = [((1.3, -0.4, 0.0), (0, 0, 1)), ((1.7, 0.0, 0.0), (0, 0, 1)), ((2.0, 0.5, 0.0), (0, 0, 1)),
           ((2.2, -0.3, 0.0), (0, 0, 1)), ((1.7, 0.1, 0.7), (-1, 0, 0))]


def stream_throw(target, late=frozenset()) -> float:
    """Plan a throw on the emulator's world and stream it as servoJ targets: the target of cycle j reaches the
    controller at cycle j + 1 (one RTDE round trip), except those in `late`, which wait for the next package;
    the gripper output is set through the controller's RTDE inputs at the release command. Landing error."""
    rig = load_rig()
    world = world_for(rig.model_dump(), {})
    ctl = Controller(world, period_s=PERIOD, tcp_offset=(0, 0, rig.arm.tool_length_m, 0, 0, 0))
    tg = target_from(rig, *target)
    world.set_target(tg.position, tg.normal, tg.radius, True)
    t, q, _ = world.arm_state()
    plan = Planner(rig).plan(tg, q)
    traj = plan.trajectory
    n = int(math.ceil(traj.duration / PERIOD - 1e-9)) + 1
    open_at = int(math.ceil(plan.t_release_command / PERIOD - 1e-9)) + 1
    ctl.motion = Servo(t, q, PERIOD)
    waiting = 0
    for k in range(n + 2000):
        j = k - 1                                  # the target computed from the previous cycle's sample
        if 0 <= j < n:
            if j in late:
                waiting += 1
            else:
                ctl.motion.update(traj.sample(j * PERIOD)[0], PERIOD, waiting + 1)
                waiting = 0
        if k == open_at:
            ctl.write_inputs({"tool_digital_output_mask": 1, "tool_digital_output": 1})
        t = ctl.tick(t).t
        if world.landing is not None:
            return plane_error(world.landing.point, tg)
    raise AssertionError("the object never landed")


@pytest.mark.timeout(120)
def test_servoj_stream_lands_like_the_in_process_sim():
    errors = [stream_throw(tg) for tg in TARGETS]
    # measured 3.0–4.8 mm (the in-process sim: 2–10 mm with its release jitter); velocity fed a half period late
    # (backward differences) gave 10–17 mm
    assert max(errors) <= 0.008, errors


@pytest.mark.timeout(120)
def test_bunched_servoj_packages_move_the_landing_by_under_a_millimetre():
    target = TARGETS[3]                            # the farthest: the most sensitive to the release velocity
    on_time = stream_throw(target)
    rng = np.random.default_rng(7)
    late = frozenset(int(j) for j in rng.choice(np.arange(50, 1200), size=40, replace=False))
    assert abs(stream_throw(target, late) - on_time) <= 0.001


def test_servo_velocity_and_acceleration_are_central_differences_in_stream_time():
    """Targets on a parabola, one arriving as two bunched packages: each setpoint comes one target later,
    stamped with its arrival, with the parabola's exact velocity and acceleration at its stream time."""
    a, b = np.linspace(0.1, 0.6, 6), np.linspace(-1.0, 1.0, 6)
    path = lambda s: 0.5 + b * s + a * s * s                  # noqa: E731
    servo = Servo(0.0, path(0.0), PERIOD)
    steps = [1, 1, 2, 1, 1]                                   # the third target's package came with the fourth's
    s, out = 0.0, []
    for k, n in enumerate(steps):
        s += n * PERIOD
        servo.update(path(s), PERIOD, n)
        out.append((s, servo.setpoint(0.01 * (k + 1))))
    assert out[0][1] is None                                  # the first target waits for its successor
    for k in range(1, len(out)):
        s_prev = out[k - 1][0]
        t_sp, q, qd, qdd = out[k][1]
        assert t_sp == pytest.approx(0.01 * k)                # the previous target's arrival time
        np.testing.assert_allclose(q, path(s_prev), atol=1e-12)
        np.testing.assert_allclose(qd, b + 2 * a * s_prev, atol=1e-9)
        np.testing.assert_allclose(qdd, 2 * a, atol=1e-6)
    held = servo.setpoint(0.1)                                # the stream stopped: the last target, at rest
    assert held[0] == pytest.approx(0.05) and not held[2].any()
    np.testing.assert_allclose(held[1], path(s))
    assert servo.setpoint(0.2) is None                        # once

"""UR5e MJCF written from UR's DH table, link masses and centres of mass (drivers/ur5e/spec.py).

Body i is frame i-1 rotated about its z by q_i; its child sits at pos="a_i 0 d_i" turned by alpha_i about x, so
the site `frame{i}` is exactly DH frame i. Link inertias are negligible per UR; a small sphere-like inertia keeps
MuJoCo's mass matrix well conditioned. Joint servos are `general` actuators acting as torque-limited PD
controllers whose control input also carries velocity and inverse-dynamics feed-forward (models/servo.py); the
input is the actuator's integrated state, so it can ramp across physics steps.

`UR5eTwin` is the arm as the simulated cell's robot (models/twin.py): on a pedestal from the floor to its base,
a parallel gripper's fingers round the tool point.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from drivers.sim.models.servo import TreeServo
from drivers.ur5e import spec

JOINTS = ("j1", "j2", "j3", "j4", "j5", "j6")
KP = np.array([4000.0, 4000.0, 3000.0, 600.0, 600.0, 400.0])
KV = np.array([300.0, 300.0, 200.0, 25.0, 25.0, 15.0])
ARMATURE = np.array([0.1, 0.1, 0.1, 0.02, 0.02, 0.02])
_LINK_RADIUS = (0.06, 0.055, 0.045, 0.04, 0.04, 0.035)


def _f(v) -> str:
    return " ".join(f"{x:.9g}" for x in np.atleast_1d(v))


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def arm_body(base_pos, tool_length: float, gripper_xml: str = "") -> str:
    """The arm as a <body> tree rooted at `base_pos` (world), ending in a `tool` body with site `tcp`."""
    tail = (f'<body name="tool">'
            f'<geom type="cylinder" size="0.035 {tool_length / 2:.6g}" pos="0 0 {tool_length / 2:.6g}" '
            f'mass="0.01" contype="0" conaffinity="0" rgba="0.2 0.2 0.2 1"/>'
            f'<site name="tcp" pos="0 0 {tool_length:.6g}" size="0.008" rgba="1 0.5 0 1"/>'
            f'{gripper_xml}</body>')
    a, d, alpha = spec.DH_A, spec.DH_D, spec.DH_ALPHA
    # DH frame 6 (the flange) sits in link 6 at its DH offset; everything after it rides on it.
    inner = (f'<body name="flange" pos="{_f([a[5], 0, d[5]])}" axisangle="1 0 0 {alpha[5]:.12g}">'
             f'<site name="frame6" size="0.01"/>{tail}</body>')
    for i in reversed(range(spec.DOF)):
        offset = np.array([a[i], 0.0, d[i]])
        com = offset + _rot_x(alpha[i]) @ spec.LINK_COM_M[i]
        m = spec.LINK_MASS_KG[i]
        inertia = 0.4 * m * 0.05 ** 2
        r = _LINK_RADIUS[i]
        link_geom = ""
        if np.linalg.norm(offset) > 1e-9:
            link_geom = (f'<geom type="capsule" fromto="0 0 0 {_f(offset)}" size="{r}" '
                         f'contype="0" conaffinity="0" rgba="0.55 0.6 0.65 1"/>')
        placement = "" if i == 0 else f' pos="{_f([a[i - 1], 0, d[i - 1]])}" axisangle="1 0 0 {alpha[i - 1]:.12g}"'
        inner = (f'<site name="frame{i}"{placement} size="0.01"/><body name="link{i + 1}"{placement}>'
                 f'<joint name="{JOINTS[i]}" type="hinge" axis="0 0 1" range="{-spec.POSITION_LIMIT_RAD[i]:.9g} '
                 f'{spec.POSITION_LIMIT_RAD[i]:.9g}" armature="{ARMATURE[i]}" damping="0.5"/>'
                 f'<inertial pos="{_f(com)}" mass="{m}" diaginertia="{inertia:.6g} {inertia:.6g} {inertia:.6g}"/>'
                 f'<geom type="cylinder" size="{r * 1.1:.4g} {r:.4g}" contype="0" conaffinity="0" '
                 f'rgba="0.3 0.5 0.8 1"/>{link_geom}{inner}</body>')
    return (f'<body name="base" pos="{_f(base_pos)}">'
            f'<geom type="cylinder" size="0.075 0.04" pos="0 0 -0.04" contype="0" conaffinity="0" '
            f'rgba="0.3 0.3 0.3 1"/>{inner}</body>')


def actuators() -> str:
    """Torque-limited PD servos: force = kp*(u - q) - kv*qd, clipped to the rated torque, where the control input
    u is the actuator's state and ctrl its rate (an integrator), so that u can ramp through several physics steps
    taken in one call (models/servo.py)."""
    out = []
    for j, kp, kv, tau in zip(JOINTS, KP, KV, spec.TORQUE_LIMIT_NM):
        out.append(f'<general name="{j}_servo" joint="{j}" dyntype="integrator" gainprm="{kp}" biastype="affine" '
                   f'biasprm="0 {-kp} {-kv}" forcelimited="true" forcerange="{-tau} {tau}"/>')
    return "<actuator>" + "".join(out) + "</actuator>"


def standalone_xml(base_pos=(0.0, 0.0, 0.0), tool_length: float = 0.15) -> str:
    """The arm alone (no cell), for kinematics tests and benchmarks."""
    return (f'<mujoco model="ur5e"><compiler angle="radian"/><option timestep="0.0005" integrator="implicitfast"/>'
            f'<worldbody>{arm_body(base_pos, tool_length)}</worldbody>{actuators()}</mujoco>')


@dataclass(frozen=True)
class UR5eTwin:
    """The UR5e in the cell, its base at `base_position` (world), the grasp point `tool_length` along the flange."""

    base_position: tuple[float, float, float]
    tool_length: float
    kind: ClassVar[str] = "ur5e"
    joints: ClassVar[tuple[str, ...]] = JOINTS

    @property
    def dof(self) -> int:
        return len(JOINTS)

    @property
    def tcp_in_tool(self) -> float:
        return self.tool_length

    def robot_model(self):
        from drivers.ur5e.model import ur5e
        return ur5e(base_position=self.base_position, tool_length=self.tool_length)

    def worldbody_xml(self, floor_z: float) -> str:
        bx, by, bz = self.base_position
        pedestal_h = max(bz - floor_z, 0.01) / 2
        fingers = ('<geom type="box" size="0.008 0.03 0.02" pos="0.045 0 {z}" contype="0" conaffinity="0" '
                   'rgba="0.15 0.15 0.15 1"/><geom type="box" size="0.008 0.03 0.02" pos="-0.045 0 {z}" '
                   'contype="0" conaffinity="0" rgba="0.15 0.15 0.15 1"/>').format(z=self.tool_length)
        return (f'<geom name="pedestal" type="box" size="0.12 0.12 {pedestal_h}" '
                f'pos="{bx} {by} {floor_z + pedestal_h}" contype="0" conaffinity="0" rgba="0.4 0.4 0.45 1"/>\n'
                f'    {arm_body(self.base_position, self.tool_length, fingers)}')

    def equality_xml(self, timestep: float) -> str:
        return ""

    def actuators_xml(self) -> str:
        return actuators()

    def assemble(self, model: mujoco.MjModel, data: mujoco.MjData, q) -> None:
        data.qpos[[model.joint(j).qposadr[0] for j in JOINTS]] = q

    def servo(self, model: mujoco.MjModel) -> TreeServo:
        return TreeServo(model, [model.joint(j).dofadr[0] for j in JOINTS],
                         [model.actuator(f"{j}_servo").id for j in JOINTS], KP, KV)

"""UR's DH forward kinematics for the controller's TCP pose: (x, y, z, rx, ry, rz) in UR's base frame.

The rotation is a rotation vector (axis × angle, angle in [0, π]), as UR reports `actual_TCP_pose`.
The TCP offset is a pose in the flange frame, like URScript's `set_tcp`.
"""
from __future__ import annotations

import math

import numpy as np

from drivers.ur5e import spec


def _dh(q: float, d: float, a: float, alpha: float) -> np.ndarray:
    cq, sq, ca, sa = math.cos(q), math.sin(q), math.cos(alpha), math.sin(alpha)
    return np.array([[cq, -sq * ca, sq * sa, a * cq],
                     [sq, cq * ca, -cq * sa, a * sq],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def rotvec_to_matrix(r) -> np.ndarray:
    r = np.asarray(r, float)
    theta = float(np.linalg.norm(r))
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * kx + (1 - math.cos(theta)) * (kx @ kx)


def matrix_to_rotvec(m: np.ndarray) -> np.ndarray:
    c = max(-1.0, min(1.0, (np.trace(m) - 1.0) / 2.0))
    theta = math.acos(c)
    v = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    if theta < 1e-9:
        return 0.5 * v
    if math.pi - theta > 1e-6:
        return v * (theta / (2.0 * math.sin(theta)))
    # near π: the axis from the symmetric part (sign fixed by the small skew part when it exists)
    b = (m + np.eye(3)) / 2.0
    i = int(np.argmax(np.diag(b)))
    axis = b[:, i] / math.sqrt(max(b[i, i], 1e-300))
    if axis @ v < 0:
        axis = -axis
    return axis * theta


def pose_to_matrix(pose) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rotvec_to_matrix(pose[3:6])
    t[:3, 3] = pose[:3]
    return t


def matrix_to_pose(t: np.ndarray) -> tuple[float, ...]:
    return (*map(float, t[:3, 3]), *map(float, matrix_to_rotvec(t[:3, :3])))


def flange(q) -> np.ndarray:
    """Base ← flange (DH frame 6) for joint angles q (plain floats: numpy's per-call cost dominates at 4x4)."""
    r00, r01, r02, px = 1.0, 0.0, 0.0, 0.0
    r10, r11, r12, py = 0.0, 1.0, 0.0, 0.0
    r20, r21, r22, pz = 0.0, 0.0, 1.0, 0.0
    for qi, d, a, ca, sa in zip(q, _D, _A, _CA, _SA):
        c, s = math.cos(qi), math.sin(qi)
        # T_i = Rz(q) Tz(d) Tx(a) Rx(alpha): columns x = (c, s, 0), y = (-s ca, c ca, sa), z = (s sa, -c sa, ca)
        x0, x1, x2 = r00 * c + r01 * s, r10 * c + r11 * s, r20 * c + r21 * s
        y0, y1, y2 = -r00 * s + r01 * c, -r10 * s + r11 * c, -r20 * s + r21 * c
        px, py, pz = px + r02 * d + x0 * a, py + r12 * d + x1 * a, pz + r22 * d + x2 * a
        r00, r01, r02 = x0, y0 * ca + r02 * sa, -y0 * sa + r02 * ca
        r10, r11, r12 = x1, y1 * ca + r12 * sa, -y1 * sa + r12 * ca
        r20, r21, r22 = x2, y2 * ca + r22 * sa, -y2 * sa + r22 * ca
    return np.array([[r00, r01, r02, px], [r10, r11, r12, py], [r20, r21, r22, pz], [0.0, 0.0, 0.0, 1.0]])


def _snap(v: float) -> float:
    return 0.0 if abs(v) < 1e-12 else (math.copysign(1.0, v) if abs(abs(v) - 1.0) < 1e-12 else v)


_D = spec.DH_D.tolist()
_A = spec.DH_A.tolist()
_CA = [_snap(math.cos(al)) for al in spec.DH_ALPHA]
_SA = [_snap(math.sin(al)) for al in spec.DH_ALPHA]


def flange_reference(q) -> np.ndarray:
    """The same product written as 4x4 matrices (slow; for checking `flange`)."""
    t = np.eye(4)
    for i in range(spec.DOF):
        t = t @ _dh(float(q[i]), spec.DH_D[i], spec.DH_A[i], spec.DH_ALPHA[i])
    return t


def tcp_pose(q, tcp_offset=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)) -> tuple[float, ...]:
    """`actual_TCP_pose` for joint angles q and the TCP offset (a pose in the flange frame)."""
    return matrix_to_pose(flange(q) @ pose_to_matrix(tcp_offset))

"""UR's DH forward kinematics for the controller's TCP pose: (x, y, z, rx, ry, rz) in UR's base frame.

The rotation is a rotation vector (axis × angle, angle in [0, π]), as UR reports `actual_TCP_pose`.
The TCP offset is a pose in the flange frame, like URScript's `set_tcp`.
"""
from __future__ import annotations

import math

import numpy as np

from drivers.serial_model import dh_transform
from drivers.ur5e import spec


def rotvec_to_matrix(r) -> np.ndarray:
    r = np.asarray(r, float)
    theta = float(np.linalg.norm(r))
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * kx + (1 - math.cos(theta)) * (kx @ kx)


def matrix_to_rotvec(m) -> tuple[float, float, float]:
    """Rotation vector (axis × angle, angle in [0, π]) of a 3x3 rotation (plain floats, accurate up to π)."""
    m00, m01, m02 = float(m[0][0]), float(m[0][1]), float(m[0][2])
    m10, m11, m12 = float(m[1][0]), float(m[1][1]), float(m[1][2])
    m20, m21, m22 = float(m[2][0]), float(m[2][1]), float(m[2][2])
    vx, vy, vz = m21 - m12, m02 - m20, m10 - m01          # 2 sin(θ) k
    s2 = math.sqrt(vx * vx + vy * vy + vz * vz)
    c = (m00 + m11 + m22 - 1.0) / 2.0
    theta = math.atan2(0.5 * s2, c)
    if theta < 1e-9:
        return 0.5 * vx, 0.5 * vy, 0.5 * vz
    if theta < math.pi / 2:
        k = theta / s2
        return vx * k, vy * k, vz * k
    # large angles: the axis from the symmetric part, k kᵀ = (sym(R) - cos θ I) / (1 - cos θ),
    # its sign from the skew part
    inv = 1.0 / (1.0 - c)
    d = ((m00 - c) * inv, (m11 - c) * inv, (m22 - c) * inv)
    s01, s02, s12 = (m01 + m10) * 0.5 * inv, (m02 + m20) * 0.5 * inv, (m12 + m21) * 0.5 * inv
    i = max(range(3), key=lambda j: d[j])
    col = [(d[0], s01, s02), (s01, d[1], s12), (s02, s12, d[2])][i]
    n = math.sqrt(max(d[i], 1e-300))
    ax, ay, az = col[0] / n, col[1] / n, col[2] / n
    if ax * vx + ay * vy + az * vz < 0:
        ax, ay, az = -ax, -ay, -az
    return ax * theta, ay * theta, az * theta


def pose_to_matrix(pose) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rotvec_to_matrix(pose[3:6])
    t[:3, 3] = pose[:3]
    return t


def matrix_to_pose(t: np.ndarray) -> tuple[float, ...]:
    rows = t.tolist()
    return (rows[0][3], rows[1][3], rows[2][3], *matrix_to_rotvec(rows))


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
        t = t @ dh_transform(float(q[i]), spec.DH_D[i], spec.DH_A[i], spec.DH_ALPHA[i])
    return t


def tcp_pose(q, tcp_offset=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)) -> tuple[float, ...]:
    """`actual_TCP_pose` for joint angles q and the TCP offset (a pose in the flange frame)."""
    return matrix_to_pose(flange(q) @ pose_to_matrix(tcp_offset))

"""Serial-arm kinematics in standard DH form, with a closed-form inverse for the UR family.

Convention (drivers/ur5e/spec.py): frame i = frame i-1 · Rz(q_i) · Tz(d_i) · Tx(a_i) · Rx(alpha_i). The arm is
mounted in the world by ``base`` (world <- frame 0) and carries a tool (``tool``: frame 6 <- TCP). Every pose
and vector this module returns is in the world frame.

The single-configuration functions work on plain Python floats (a 3x4 transform is 12 locals) because for 6x6
problems numpy's per-call overhead dominates; only the batched ``frame_coordinates`` / ``frames_batch`` are
vectorised (for the UR geometry in closed form: the frame origins are linear in a few products of the joints'
cosines and sines, one matrix product for every configuration at once). Nothing here imports MuJoCo.

Inverse kinematics (UR geometry: alpha = (pi/2, 0, 0, pi/2, -pi/2, 0), a1 = a4 = a5 = a6 = 0):

* wrist centre  p5 = p6 - d6 z6 (a6 = 0 and z5 = z6);
* shoulder:     z1 = (s1, -c1, 0) and p5 . z1 = d2 + d3 + d4, so  q1 = atan2(p5y, p5x) + {asin(d/r), pi - asin(d/r)};
* wrist:        c5 = z6 . z1,  |s5| = |z6 x z1|,  q5 = atan2(+-|s5|, c5);
                x6 . z1 = c6 s5 and y6 . z1 = -s6 s5 give q6 (free when s5 = 0: the seed's q6 is kept);
* planar chain: z4 = -y5 = -(s6 x6 + c6 y6) gives q2+q3+q4 = atan2(z4 . x1, -z4 . y1); p4 = p5 - d5 z4 in
                frame 1 is a two-link planar problem (a2, a3) with two elbow branches; q4 = q234 - q2 - q3.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_TWO_PI = 2.0 * math.pi
_SNAP = 1e-12          # cos/sin of the DH twist closer than this to 0 or +-1 are snapped (alpha = 0, +-pi/2)
_REACH_SLACK = 1e-9    # relative slack before a marginal asin/acos argument counts as out of reach
_WRIST_SINGULAR = 1e-12  # |sin q5| below this q6 is free (axes 2-4 and 6 parallel): keep the seed's q6
_NEWTON_TOL = 1e-12    # Newton refinement only runs while the pose error exceeds this (m / rad)

# Joint kinds for the float chain: how Rx(alpha) mixes the rotated y and z columns.
_K_ZERO, _K_PLUS, _K_MINUS, _K_GENERAL = 0, 1, 2, 3


def _rot_vec_err(rc, rd):
    """Rotation-vector error (world frame) taking rotation `rc` to `rd` (both row-major 9-tuples), and its angle.

    R_err = Rd Rc^T; its skew part's vee is 0.5 * sum_k c_k x d_k (columns) = sin(theta) * axis.
    """
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = rc
    d00, d01, d02, d10, d11, d12, d20, d21, d22 = rd
    vx = 0.5 * ((c10 * d20 - c20 * d10) + (c11 * d21 - c21 * d11) + (c12 * d22 - c22 * d12))
    vy = 0.5 * ((c20 * d00 - c00 * d20) + (c21 * d01 - c01 * d21) + (c22 * d02 - c02 * d22))
    vz = 0.5 * ((c00 * d10 - c10 * d00) + (c01 * d11 - c11 * d01) + (c02 * d12 - c12 * d02))
    tr = (c00 * d00 + c01 * d01 + c02 * d02 + c10 * d10 + c11 * d11 + c12 * d12
          + c20 * d20 + c21 * d21 + c22 * d22)
    sn = math.sqrt(vx * vx + vy * vy + vz * vz)
    theta = math.atan2(sn, 0.5 * (tr - 1.0))
    k = theta / sn if sn > 1e-300 else 1.0
    return vx * k, vy * k, vz * k, theta


def _dh_step(frame: tuple, q: float, joint: tuple) -> tuple:
    """world <- frame i from world <- frame i-1 (12 floats) through one DH joint: Rz(q) Tz(d) Tx(a) Rx(alpha).

    Twists of 0 and ±π/2 (every UR joint) take exact shortcuts instead of multiplying by cos/sin of alpha."""
    r00, r01, r02, px, r10, r11, r12, py, r20, r21, r22, pz = frame
    kind, d, a, ca, sa = joint
    c = math.cos(q)
    s = math.sin(q)
    if d != 0.0:
        px += d * r02
        py += d * r12
        pz += d * r22
    x0 = c * r00 + s * r01
    x1 = c * r10 + s * r11
    x2 = c * r20 + s * r21
    u0 = c * r01 - s * r00
    u1 = c * r11 - s * r10
    u2 = c * r21 - s * r20
    if a != 0.0:
        px += a * x0
        py += a * x1
        pz += a * x2
    if kind == _K_ZERO:
        r01, r11, r21 = u0, u1, u2
    elif kind == _K_PLUS:
        r01, r11, r21 = r02, r12, r22
        r02, r12, r22 = -u0, -u1, -u2
    elif kind == _K_MINUS:
        r01, r11, r21 = -r02, -r12, -r22
        r02, r12, r22 = u0, u1, u2
    else:
        r01, r02 = ca * u0 + sa * r02, ca * r02 - sa * u0
        r11, r12 = ca * u1 + sa * r12, ca * r12 - sa * u1
        r21, r22 = ca * u2 + sa * r22, ca * r22 - sa * u2
    return (x0, r01, r02, px, x1, r11, r12, py, x2, r21, r22, pz)


def _mul12(a, b):
    """Product of two rigid transforms given as their top 3x4 rows flattened (12 floats each)."""
    a00, a01, a02, a03, a10, a11, a12, a13, a20, a21, a22, a23 = a
    b00, b01, b02, b03, b10, b11, b12, b13, b20, b21, b22, b23 = b
    return (a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21,
            a00 * b02 + a01 * b12 + a02 * b22, a00 * b03 + a01 * b13 + a02 * b23 + a03,
            a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21,
            a10 * b02 + a11 * b12 + a12 * b22, a10 * b03 + a11 * b13 + a12 * b23 + a13,
            a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21,
            a20 * b02 + a21 * b12 + a22 * b22, a20 * b03 + a21 * b13 + a22 * b23 + a23)


def _inv12(t):
    r00, r01, r02, px, r10, r11, r12, py, r20, r21, r22, pz = t
    return (r00, r10, r20, -(r00 * px + r10 * py + r20 * pz),
            r01, r11, r21, -(r01 * px + r11 * py + r21 * pz),
            r02, r12, r22, -(r02 * px + r12 * py + r22 * pz))


def _ur_planar(d: list, a: list, tool_z: float) -> np.ndarray:
    """(3, 8, 10): the radial (along x1), lateral (along z1) and vertical (along z0) coordinates in frame 0 of the
    origins of frames 0..6 and the TCP (tool `tool_z` along z6) of a UR arm, as coefficients of (f, 1) with
    f = (c2, c23, c234, c5, s2, s23, s234, s5·c234, s5·s234), c23 = cos(q2 + q3) … (none depends on q1).

    In frame 0 with x1 = (c1, s1, 0) and z1 = (s1, -c1, 0) the planar chain has x2 = c2 x1 + s2 z0,
    x3 = c23 x1 + s23 z0, z3 = z1, z4 = s234 x1 - c234 z0 and z5 = z6 = c5 z1 - s5 (c234 x1 + s234 z0), so each
    origin's coordinates along x1, z1 and z0 are linear in (f, 1)."""
    d1, d2, d3, d4, d5, d6 = d
    a2, a3 = a[1], a[2]
    c2, c23, c234, c5, s2, s23, s234, s5c234, s5s234, one = range(10)
    step = np.zeros((3, 8, 10))                 # (radial/lateral/vertical, origin, (f, 1)): from the previous origin
    step[2, 1, one] = d1                                                        # p1 = p0 + d1 z0
    step[0, 2, c2], step[2, 2, s2], step[1, 2, one] = a2, a2, d2                 # p2 = p1 + d2 z1 + a2 x2
    step[0, 3, c23], step[2, 3, s23], step[1, 3, one] = a3, a3, d3               # p3 = p2 + d3 z2 + a3 x3
    step[1, 4, one] = d4                                                        # p4 = p3 + d4 z3
    step[0, 5, s234], step[2, 5, c234] = d5, -d5                                 # p5 = p4 + d5 z4
    for i, length in ((6, d6), (7, tool_z)):                                    # p6 = p5 + d6 z5, TCP = p6 + tool z6
        step[0, i, s5c234], step[1, i, c5], step[2, i, s5s234] = -length, length, -length
    return np.cumsum(step, axis=1)


def _ur_origins(planar: np.ndarray, base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, m), (24, 29) and (24, 1): the world coordinates of the origins of frames 0..6 and the TCP of a UR arm
    mounted at `base` as M · g + m (x of the 8 origins, then y, then z), with g = (f·c1, c1, f·s1, s1, f) and f,
    `planar`, as in _ur_planar."""
    radial, lateral, up = planar
    # world = base + R (radial·x1 + lateral·z1 + up·z0): the x1, z1 parts split into terms in c1 and in s1
    R, p = base[:3, :3], base[:3, 3]
    # per world coordinate, (8, 30): the coefficients of (f, 1)·c1, (f, 1)·s1 and (f, 1)
    blocks = [np.hstack([R[i, 0] * radial - R[i, 1] * lateral, R[i, 0] * lateral + R[i, 1] * radial, R[i, 2] * up])
              for i in range(3)]
    M = np.vstack(blocks)                       # its last column multiplies 1: a constant, as the base's position
    return np.ascontiguousarray(M[:, :29]), M[:, 29:] + np.repeat(p, 8)[:, None]


def _ur_products(QT: np.ndarray) -> np.ndarray:
    """f of _ur_planar, (9, n), from joints 2..5 of each configuration (rows of QT, (4, n))."""
    angles = QT.copy()                          # q2, q2+q3, q2+q3+q4, q5
    angles[1] += angles[0]
    angles[2] += angles[1]
    C, S = np.cos(angles), np.sin(angles)
    return np.concatenate((C, S[:3], S[3] * C[2:3], S[3] * S[2:3]))


def _floats(v, n: int = 6) -> list:
    if isinstance(v, np.ndarray):
        out = v.tolist()
    else:
        out = [float(x) for x in v]
    if len(out) != n:
        raise ValueError(f"expected {n} values, got {len(out)}")
    return out


def _transform(m, name: str) -> np.ndarray:
    m = np.array(m, dtype=float)
    if m.shape != (4, 4):
        raise ValueError(f"{name} must be 4x4, got {m.shape}")
    r = m[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-9) or not np.allclose(m[3], [0, 0, 0, 1]):
        raise ValueError(f"{name} is not a rigid transform")
    return m


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class SerialArm:
    """A 6-joint revolute arm in standard DH form, mounted at `base` and carrying `tool`."""

    d: np.ndarray
    a: np.ndarray
    alpha: np.ndarray
    base: np.ndarray    # 4x4 world <- frame 0
    tool: np.ndarray    # 4x4 frame 6 <- TCP
    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self):
        set_ = object.__setattr__
        for name in ("d", "a", "alpha", "lower", "upper"):
            v = np.array(getattr(self, name), dtype=float).reshape(-1)
            if v.shape != (6,):
                raise ValueError(f"{name} must have 6 entries, got {v.shape}")
            set_(self, name, _readonly(v))
        set_(self, "base", _readonly(_transform(self.base, "base")))
        set_(self, "tool", _readonly(_transform(self.tool, "tool")))
        if np.any(self.lower > self.upper):
            raise ValueError("lower limit above upper limit")

        joints, kinds = [], []
        for d, a, al in zip(self.d.tolist(), self.a.tolist(), self.alpha.tolist()):
            ca, sa = math.cos(al), math.sin(al)
            ca = 0.0 if abs(ca) < _SNAP else (math.copysign(1.0, ca) if abs(abs(ca) - 1) < _SNAP else ca)
            sa = 0.0 if abs(sa) < _SNAP else (math.copysign(1.0, sa) if abs(abs(sa) - 1) < _SNAP else sa)
            if sa == 0.0 and ca == 1.0:
                kind = _K_ZERO
            elif ca == 0.0 and sa == 1.0:
                kind = _K_PLUS
            elif ca == 0.0 and sa == -1.0:
                kind = _K_MINUS
            else:
                kind = _K_GENERAL
            joints.append((kind, d, a, ca, sa))
            kinds.append(kind)
        set_(self, "_joints", tuple(joints))
        base12 = tuple(self.base[:3].reshape(-1).tolist())
        tool12 = tuple(self.tool[:3].reshape(-1).tolist())
        set_(self, "_base12", base12)
        set_(self, "_tool12", tool12)
        set_(self, "_base_inv12", _inv12(base12))
        set_(self, "_tool_inv12", _inv12(tool12))
        set_(self, "_tool_rot_identity", bool(np.array_equal(self.tool[:3, :3], np.eye(3))))
        set_(self, "_tool_p", tuple(tool12[3::4]))
        set_(self, "_lo", tuple(self.lower.tolist()))
        set_(self, "_hi", tuple(self.upper.tolist()))
        a_ = self.a.tolist()
        ur = (kinds == [_K_PLUS, _K_ZERO, _K_ZERO, _K_PLUS, _K_MINUS, _K_ZERO]
              and a_[0] == 0.0 and a_[3] == 0.0 and a_[4] == 0.0 and a_[5] == 0.0
              and a_[1] != 0.0 and a_[2] != 0.0)
        set_(self, "_ur", ur)
        # The UR's frame origins are linear in a few products of its joints' cosines and sines (_ur_origins): a
        # fraction of the chain's operations when frame_coordinates runs over a trajectory's samples.
        tx, ty, tz = self._tool_p
        planar = _ur_planar(self.d.tolist(), self.a.tolist(), tz) if ur and tx == ty == 0.0 else None
        set_(self, "_ur_origins", None if planar is None else _ur_origins(planar, self.base))
        # On a base that is not turned, frame 0's heights are the world's (less the base's) and its radial and
        # lateral coordinates span the horizontal: heights and distances from the base axis follow from the
        # planar chain alone, without q1 or the world's x and y (heights_and_radii).
        unturned = planar is not None and np.array_equal(self.base[:3, :3], np.eye(3))
        set_(self, "_ur_heights", None if not unturned else
             (np.ascontiguousarray(planar[:, :, :9].reshape(24, 9)),
              planar[:, :, 9:].reshape(24, 1) + np.repeat([0.0, 0.0, self.base[2, 3]], 8)[:, None]))

    # ------------------------------------------------------------------ construction
    @classmethod
    def ur5e(cls, base_position=(0.0, 0.0, 0.0), tool_length: float = 0.15) -> "SerialArm":
        """The UR5e from drivers/ur5e/spec.py, mounted upright at `base_position`, TCP `tool_length` along z6."""
        from drivers.ur5e import spec

        base = np.eye(4)
        base[:3, 3] = np.asarray(base_position, dtype=float).reshape(3)
        tool = np.eye(4)
        tool[2, 3] = float(tool_length)
        return cls(d=spec.DH_D.copy(), a=spec.DH_A.copy(), alpha=spec.DH_ALPHA.copy(), base=base, tool=tool,
                   lower=-spec.POSITION_LIMIT_RAD, upper=spec.POSITION_LIMIT_RAD.copy())

    # ------------------------------------------------------------------ float cores
    def _fk12(self, qs) -> tuple:
        """world <- TCP as 12 floats (top 3x4, row-major)."""
        frame = self._base12
        for q, joint in zip(qs, self._joints):
            frame = _dh_step(frame, q, joint)
        if self._tool_rot_identity:
            r00, r01, r02, px, r10, r11, r12, py, r20, r21, r22, pz = frame
            tx, ty, tz = self._tool_p
            return (r00, r01, r02, px + r00 * tx + r01 * ty + r02 * tz,
                    r10, r11, r12, py + r10 * tx + r11 * ty + r12 * tz,
                    r20, r21, r22, pz + r20 * tx + r21 * ty + r22 * tz)
        return _mul12(frame, self._tool12)

    def _chain(self, qs):
        """Joint axes z_0..z_5 and origins p_0..p_6 (world), and the TCP position: all as float tuples."""
        frame = self._base12
        zs = []
        ps = []
        for q, joint in zip(qs, self._joints):
            zs.append((frame[2], frame[6], frame[10]))
            ps.append((frame[3], frame[7], frame[11]))
            frame = _dh_step(frame, q, joint)
        r00, r01, r02, px, r10, r11, r12, py, r20, r21, r22, pz = frame
        ps.append((px, py, pz))
        tx, ty, tz = self._tool_p
        tcp = (px + r00 * tx + r01 * ty + r02 * tz,
               py + r10 * tx + r11 * ty + r12 * tz,
               pz + r20 * tx + r21 * ty + r22 * tz)
        return zs, ps, tcp

    def _jacobian_rows(self, qs):
        zs, ps, (ex, ey, ez) = self._chain(qs)
        vx, vy, vz, wx, wy, wz = [], [], [], [], [], []
        for (zx, zy, zz), (ox, oy, oz) in zip(zs, ps):
            rx = ex - ox
            ry = ey - oy
            rz = ez - oz
            vx.append(zy * rz - zz * ry)
            vy.append(zz * rx - zx * rz)
            vz.append(zx * ry - zy * rx)
            wx.append(zx)
            wy.append(zy)
            wz.append(zz)
        return [vx, vy, vz, wx, wy, wz]

    def _accel(self, qs, qds, qdds):
        """TCP linear acceleration and body-6 angular acceleration by forward recursion (exact, analytic).

        Body i turns about z_{i-1} through p_{i-1} and contains p_{i-1} and p_i, so with w_i = w_{i-1} + qd_i z,
        dw_i = dw_{i-1} + qdd_i z + qd_i w_{i-1} x z, and r = p_i - p_{i-1}:  a_i = a_{i-1} + dw_i x r + w_i x (w_i x r).
        """
        zs, ps, tcp = self._chain(qs)
        wx = wy = wz = 0.0
        bx = by = bz = 0.0     # angular acceleration
        ax = ay = az = 0.0     # linear acceleration of the current point
        pts = ps[1:] + [tcp]
        joint = list(zip(zs, qds, qdds)) + [None]
        prev = ps[0]
        for pt, jt in zip(pts, joint):
            if jt is not None:
                (zx, zy, zz), qd, qdd = jt
                # qd * (w x z) uses w before this joint's contribution
                bx += qdd * zx + qd * (wy * zz - wz * zy)
                by += qdd * zy + qd * (wz * zx - wx * zz)
                bz += qdd * zz + qd * (wx * zy - wy * zx)
                wx += qd * zx
                wy += qd * zy
                wz += qd * zz
            rx = pt[0] - prev[0]
            ry = pt[1] - prev[1]
            rz = pt[2] - prev[2]
            # w x r
            cx = wy * rz - wz * ry
            cy = wz * rx - wx * rz
            cz = wx * ry - wy * rx
            ax += (by * rz - bz * ry) + (wy * cz - wz * cy)
            ay += (bz * rx - bx * rz) + (wz * cx - wx * cz)
            az += (bx * ry - by * rx) + (wx * cy - wy * cx)
            prev = pt
        return ax, ay, az, bx, by, bz

    # ------------------------------------------------------------------ public API
    def fk(self, q) -> np.ndarray:
        """4x4 world <- TCP."""
        t = self._fk12(_floats(q))
        return np.array(t + (0.0, 0.0, 0.0, 1.0)).reshape(4, 4)

    def poses(self, q) -> np.ndarray:
        """(8, 4, 4): world <- DH frames 0..6 and world <- TCP (the links as a viewer draws them)."""
        frame = self._base12
        out = [frame]
        for qi, joint in zip(_floats(q), self._joints):
            frame = _dh_step(frame, qi, joint)
            out.append(frame)
        out.append(_mul12(frame, self._tool12))
        bottom = np.tile([0.0, 0.0, 0.0, 1.0], (len(out), 1, 1))
        return np.concatenate([np.array(out).reshape(-1, 3, 4), bottom], axis=1)

    def frames(self, q) -> np.ndarray:
        """(8, 3): origins of DH frames 0..6 and the TCP, in world."""
        _, ps, tcp = self._chain(_floats(q))
        ps.append(tcp)
        return np.array(ps)

    def frames_batch(self, Q) -> np.ndarray:
        """(n, 8, 3): `frames` for each row of Q (n, 6), vectorised over n (same arithmetic as `frames`)."""
        return np.ascontiguousarray(self.frame_coordinates(Q).transpose(2, 0, 1))

    def frame_coordinates(self, Q) -> np.ndarray:
        """(8, 3, n): `frames_batch` laid out frame by coordinate by row of Q, so that one coordinate of every frame
        at every configuration is one slice (the envelope check's heights and radii)."""
        Q = np.asarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != 6:
            raise ValueError(f"Q must be (n, 6), got {Q.shape}")
        n = Q.shape[0]
        if self._ur_origins is not None:
            return self._ur_frame_coordinates(Q.T)
        QT = np.ascontiguousarray(Q.T)          # (6, n): rows broadcast cheaply against (3, n) columns
        C = np.cos(QT)
        S = np.sin(QT)
        out = np.empty((8, 3, n))
        b = self.base
        c0, c1, c2 = b[:3, 0, None], b[:3, 1, None], b[:3, 2, None]   # (3, 1) until the first joint
        p = b[:3, 3, None]
        out[0] = p
        for i, (kind, d, a, ca, sa) in enumerate(self._joints):
            c = C[i]
            s = S[i]
            if d != 0.0:
                p = p + d * c2
            x = c * c0 + s * c1
            u = c * c1 - s * c0
            if a != 0.0:
                p = p + a * x
            c0 = x
            if kind == _K_ZERO:
                c1 = u
            elif kind == _K_PLUS:
                c1, c2 = c2, -u
            elif kind == _K_MINUS:
                c1, c2 = -c2, u
            else:
                c1, c2 = ca * u + sa * c2, ca * c2 - sa * u
            out[i + 1] = p
        tx, ty, tz = self._tool_p
        tcp = p
        if tx != 0.0:
            tcp = tcp + tx * c0
        if ty != 0.0:
            tcp = tcp + ty * c1
        if tz != 0.0:
            tcp = tcp + tz * c2
        out[7] = tcp
        return out

    def _ur_frame_coordinates(self, QT: np.ndarray) -> np.ndarray:
        """frame_coordinates of a UR arm whose tool is along z6 (see _ur_origins), from Q transposed (6, n)."""
        M, m = self._ur_origins
        f = _ur_products(QT[1:5])
        C0, S0 = np.cos(QT[:1]), np.sin(QT[:1])
        g = np.concatenate((f * C0, C0, f * S0, S0, f))
        return (M @ g + m).reshape(3, 8, -1).transpose(1, 0, 2)

    def heights_and_radii(self, Q, axis_xy) -> tuple[np.ndarray, np.ndarray]:
        """(z, r²), each (8, n): the world heights of the origins of frames 0..6 and the TCP and their squared
        distances from the vertical axis through `axis_xy` (world x, y), per row of Q (n, 6): what a workspace
        check asks of the frames."""
        Q = np.asarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != 6:
            raise ValueError(f"Q must be (n, 6), got {Q.shape}")
        ax, ay = (float(v) for v in axis_xy)
        if self._ur_heights is not None and (ax, ay) == (self._base12[3], self._base12[7]):
            P, p = self._ur_heights
            coords = P @ _ur_products(Q.T[1:5]) + p
            radial, lateral, z = coords[:8], coords[8:16], coords[16:]
            return z, radial * radial + lateral * lateral
        pts = self.frame_coordinates(Q)
        dx, dy = pts[:, 0] - ax, pts[:, 1] - ay
        return pts[:, 2], dx * dx + dy * dy

    def jacobian(self, q) -> np.ndarray:
        """6x6 geometric Jacobian in world: rows 0-2 TCP linear velocity, rows 3-5 angular velocity."""
        return np.array(self._jacobian_rows(_floats(q)))

    def jacobian_rows(self, q) -> list:
        """`jacobian` as six lists of floats, for callers that work in plain floats (the throw planner)."""
        return self._jacobian_rows(_floats(q))

    def tcp_velocity(self, q, qd) -> np.ndarray:
        """(3,) TCP linear velocity in world, J_v(q) qd."""
        zs, ps, (ex, ey, ez) = self._chain(_floats(q))
        vx = vy = vz = 0.0
        for (zx, zy, zz), (ox, oy, oz), w in zip(zs, ps, _floats(qd)):
            rx = ex - ox
            ry = ey - oy
            rz = ez - oz
            vx += w * (zy * rz - zz * ry)
            vy += w * (zz * rx - zx * rz)
            vz += w * (zx * ry - zy * rx)
        return np.array((vx, vy, vz))

    def tcp_acceleration(self, q, qd, qdd) -> np.ndarray:
        """(3,) TCP linear acceleration in world, J(q) qdd + Jdot(q, qd) qd (analytic recursion)."""
        return np.array(self._accel(_floats(q), _floats(qd), _floats(qdd))[:3])

    def jdot_qd(self, q, qd) -> np.ndarray:
        """(6,) Jdot(q, qd) qd: the TCP's linear and the flange's angular acceleration at qdd = 0.

        Analytic (velocity-product terms of the forward acceleration recursion), exact to rounding.
        """
        return np.array(self._accel(_floats(q), _floats(qd), (0.0,) * 6))

    # ------------------------------------------------------------------ inverse kinematics
    def ik_branches(self, pose, seed=None) -> list:
        """Every closed-form solution (up to 8) for world <- TCP `pose`, raw (each joint in (-pi, pi]).

        `seed` supplies q6 when the wrist is singular (s5 = 0, q6 free). Unreachable branches are left out.
        """
        if not self._ur:
            raise NotImplementedError("closed-form IK needs the UR geometry (alpha = pi/2, 0, 0, pi/2, -pi/2, 0; "
                                      "a1 = a4 = a5 = a6 = 0)")
        P = np.asarray(pose, dtype=float)
        if P.shape != (4, 4):
            raise ValueError(f"pose must be 4x4, got {P.shape}")
        target = P[:3].reshape(-1).tolist()
        seed6 = 0.0 if seed is None else float(seed[5])
        return self._branches(target, seed6)

    def _branches(self, target, seed6: float) -> list:
        nx, ox, ax, px, ny, oy, ay, py, nz, oz, az, pz = _mul12(_mul12(self._base_inv12, target),
                                                                  self._tool_inv12)
        d = self.d.tolist()
        a = self.a.tolist()
        d1, d5, d6 = d[0], d[4], d[5]
        doff = d[1] + d[2] + d[3]
        a2, a3 = a[1], a[2]
        atan2, sqrt, cos, sin = math.atan2, math.sqrt, math.cos, math.sin

        wx = px - d6 * ax
        wy = py - d6 * ay
        wz = pz - d6 * az
        r = math.hypot(wx, wy)
        if not math.isfinite(r) or r <= 0.0:
            return []
        ratio = doff / r
        if abs(ratio) > 1.0:
            if abs(ratio) > 1.0 + _REACH_SLACK:
                return []      # wrist centre inside the shoulder-offset cylinder
            ratio = math.copysign(1.0, ratio)
        psi = math.asin(ratio)
        phi = atan2(wy, wx)
        k3 = 2.0 * a2 * a3
        l2 = a2 * a2 + a3 * a3
        out = []
        for q1 in (phi + psi, phi + math.pi - psi):
            q1 = atan2(sin(q1), cos(q1))
            c1 = cos(q1)
            s1 = sin(q1)
            c5 = ax * s1 - ay * c1
            s5m = math.hypot(ax * c1 + ay * s1, az)
            nz1 = nx * s1 - ny * c1
            oz1 = ox * s1 - oy * c1
            for sg5 in (1.0, -1.0):
                q5 = atan2(sg5 * s5m, c5)
                if s5m < _WRIST_SINGULAR:
                    q6 = seed6
                else:
                    q6 = atan2(-sg5 * oz1, sg5 * nz1)
                c6 = cos(q6)
                s6 = sin(q6)
                z4x = -(s6 * nx + c6 * ox)
                z4y = -(s6 * ny + c6 * oy)
                z4z = -(s6 * nz + c6 * oz)
                q234 = atan2(z4x * c1 + z4y * s1, -z4z)
                X = (wx - d5 * z4x) * c1 + (wy - d5 * z4y) * s1
                Y = (wz - d5 * z4z) - d1
                c3 = (X * X + Y * Y - l2) / k3
                if abs(c3) > 1.0:
                    if abs(c3) > 1.0 + _REACH_SLACK:
                        continue
                    c3 = math.copysign(1.0, c3)
                s3m = sqrt(1.0 - c3 * c3)
                base2 = atan2(Y, X)
                for sg3 in (1.0, -1.0):
                    s3 = sg3 * s3m
                    q3 = atan2(s3, c3)
                    q2 = base2 - atan2(a3 * s3, a2 + a3 * c3)
                    q4 = q234 - q2 - q3
                    out.append((q1, atan2(sin(q2), cos(q2)), q3, atan2(sin(q4), cos(q4)), q5, q6))
        return out

    def _pose_error(self, qs, target):
        t = self._fk12(qs)
        ex = target[3] - t[3]
        ey = target[7] - t[7]
        ez = target[11] - t[11]
        rx, ry, rz, ang = _rot_vec_err(t[0:3] + t[4:7] + t[8:11], target[0:3] + target[4:7] + target[8:11])
        return (ex, ey, ez, rx, ry, rz), math.sqrt(ex * ex + ey * ey + ez * ez), ang

    def ik(self, pose, seed, tol_pos: float = 1e-6, tol_rot: float = 1e-6) -> np.ndarray | None:
        """Joint positions reaching world <- TCP `pose`, on the closed-form branch nearest `seed`, or None.

        Each branch's joints are shifted by multiples of 2 pi to the representative nearest the seed that lies in
        [lower, upper]; branches with no such representative are dropped. Candidates are tried nearest first
        (Euclidean joint distance); the closed form is refined by at most two Newton steps on the 6-D world
        pose error (only while that error exceeds 1e-12) and accepted when within tol_pos (m) / tol_rot (rad).
        Returns None when no branch reaches the pose within the limits; never raises for unreachable poses.
        """
        P = np.asarray(pose, dtype=float)
        if P.shape != (4, 4):
            raise ValueError(f"pose must be 4x4, got {P.shape}")
        qs = self.ik_rows(P[:3].reshape(-1).tolist(), seed, tol_pos, tol_rot)
        return None if qs is None else np.array(qs)

    def ik_rows(self, pose_rows, seed, tol_pos: float = 1e-6, tol_rot: float = 1e-6) -> list | None:
        """`ik` with the pose as the 12 floats of its top 3x4 rows (row-major) and the answer as a list: for callers
        that work in plain floats (the throw planner, which solves a release pose per candidate point per plan)."""
        if not self._ur:
            raise NotImplementedError("closed-form IK needs the UR geometry")
        target = list(pose_rows)
        if len(target) != 12:
            raise ValueError(f"pose rows must be 12 values, got {len(target)}")
        sd = _floats(seed)
        if not all(map(math.isfinite, target)) or not all(map(math.isfinite, sd)):
            return None
        joints = list(zip(sd, self._lo, self._hi))
        cands = []
        for br in self._branches(target, sd[5]):
            qs = []
            dist = 0.0
            for v, (s, l, h) in zip(br, joints):
                v += _TWO_PI * round((s - v) / _TWO_PI)
                if v > h:
                    v -= _TWO_PI
                elif v < l:
                    v += _TWO_PI
                if v < l or v > h:
                    break
                qs.append(v)
                dist += (v - s) * (v - s)
            else:
                cands.append((dist, qs))
        cands.sort(key=lambda c: c[0])
        for _, qs in cands:
            err, ep, er = self._pose_error(qs, target)
            for _ in range(2):
                if ep <= _NEWTON_TOL and er <= _NEWTON_TOL:
                    break
                try:
                    dq = np.linalg.solve(np.array(self._jacobian_rows(qs)), np.array(err))
                except np.linalg.LinAlgError:
                    dq = np.linalg.lstsq(np.array(self._jacobian_rows(qs)), np.array(err), rcond=1e-10)[0]
                trial = [q + x for q, x in zip(qs, dq.tolist())]
                if not all(l <= v <= h for v, l, h in zip(trial, self._lo, self._hi)):
                    break
                t_err, t_ep, t_er = self._pose_error(trial, target)
                if not (t_ep + t_er < ep + er):
                    break
                qs, err, ep, er = trial, t_err, t_ep, t_er
            if ep <= tol_pos and er <= tol_rot:
                return qs
        return None

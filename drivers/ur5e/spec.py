"""UR5e published data (UR's "DH parameters for calculations of kinematics and dynamics", e-Series datasheet).

Standard DH: frame i = frame i-1 · Rz(q_i) · Tz(d_i) · Tx(a_i) · Rx(alpha_i). Centres of mass are in frame i.
"""
import math

import numpy as np

DOF = 6
DH_D = np.array([0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996])
DH_A = np.array([0.0, -0.425, -0.3922, 0.0, 0.0, 0.0])
DH_ALPHA = np.array([math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0])

LINK_MASS_KG = np.array([3.761, 8.058, 2.846, 1.37, 1.3, 0.365])
LINK_COM_M = np.array([
    [0.0, -0.02561, 0.00193],
    [0.2125, 0.0, 0.11336],
    [0.15, 0.0, 0.0265],
    [0.0, -0.0018, 0.01634],
    [0.0, 0.0018, 0.01634],
    [0.0, 0.0, -0.001159],
])

# Every joint ±360°, the elbow ±180° in practice; 180°/s on all joints; rated torques.
POSITION_LIMIT_RAD = np.array([2 * math.pi, 2 * math.pi, math.pi, 2 * math.pi, 2 * math.pi, 2 * math.pi])
VELOCITY_LIMIT_RAD_S = np.full(DOF, math.pi)
TORQUE_LIMIT_NM = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])


def limits():
    from drivers.base import JointLimits

    return JointLimits(lower=-POSITION_LIMIT_RAD, upper=POSITION_LIMIT_RAD.copy(),
                       velocity=VELOCITY_LIMIT_RAD_S.copy(), torque=TORQUE_LIMIT_NM.copy())

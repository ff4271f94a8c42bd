"""Quaternions, rotations and frame conversions (pure; no I/O).

Convention for the whole project (docs/control.md, "Conventions"):
Hamilton quaternions, scalar first ``q = [w, x, y, z]``, unit norm, rotating body (FRD)
vectors into the world (NED): ``v_ned = R(q) v_frd``. ``R(q)`` is the paper's eq. (Rmatrix).
ENU/FLU and ``[x, y, z, w]`` exist only through the named conversions at the bottom.
"""

from __future__ import annotations

import math

import numpy as np

E3 = np.array([0.0, 0.0, 1.0])
Q_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x such that skew(a) @ b == cross(a, b) (paper, Section 2.1)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def normalize(v: np.ndarray) -> np.ndarray:
    """v / |v|; raises ValueError for a zero or non-finite vector."""
    n = float(np.sqrt(np.dot(v, v)))
    if not math.isfinite(n) or n == 0.0:
        raise ValueError("cannot normalise a zero or non-finite vector")
    return np.asarray(v, dtype=float) / n


def q_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a (x) b = [a0 b0 - a.b, a0 b + b0 a + a x b]."""
    a0, a1, a2, a3 = a
    b0, b1, b2, b3 = b
    return np.array(
        [
            a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
        ]
    )


def q_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def q_canonical(q: np.ndarray) -> np.ndarray:
    """The representative with w >= 0 (q and -q are the same attitude)."""
    return -q if q[0] < 0.0 else q


def q_to_rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrix body->world of a unit quaternion (paper eq. Rmatrix)."""
    w, x, y, z = q
    return np.array(
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (y * x + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (z * x - w * y), 2.0 * (z * y + w * x), 1.0 - 2.0 * (x * x + y * y)],
        ]
    )


def rot_to_q(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w >= 0) of a rotation matrix (Shepperd's method, branch on the
    largest diagonal term so that no square root of a small number is taken)."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    cands = (tr, r[0, 0], r[1, 1], r[2, 2])
    k = int(np.argmax(cands))
    if k == 0:
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        q = np.array([0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s])
    elif k == 1:
        s = 2.0 * math.sqrt(max(1.0 + r[0, 0] - r[1, 1] - r[2, 2], 0.0))
        q = np.array([(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s])
    elif k == 2:
        s = 2.0 * math.sqrt(max(1.0 + r[1, 1] - r[0, 0] - r[2, 2], 0.0))
        q = np.array([(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s])
    else:
        s = 2.0 * math.sqrt(max(1.0 + r[2, 2] - r[0, 0] - r[1, 1], 0.0))
        q = np.array([(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s])
    return q_canonical(q / np.linalg.norm(q))


def q_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q) v without forming R."""
    qv = np.array([0.0, v[0], v[1], v[2]])
    return q_mul(q_mul(q, qv), q_conj(q))[1:]


def q_from_axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    a = normalize(np.asarray(axis, dtype=float))
    h = 0.5 * angle_rad
    return np.concatenate(([math.cos(h)], math.sin(h) * a))


def q_exp_rate(rate_frd_rad_s: np.ndarray, dt_s: float) -> np.ndarray:
    """Quaternion of a constant body rate held for dt (exact integration of eq. eqQ)."""
    ang = float(np.linalg.norm(rate_frd_rad_s)) * dt_s
    if abs(ang) < 1e-12:
        return np.array([1.0, *(0.5 * dt_s * np.asarray(rate_frd_rad_s))])
    return q_from_axis_angle(rate_frd_rad_s, ang)


def q_dot(q: np.ndarray, rate_frd_rad_s: np.ndarray) -> np.ndarray:
    """Kinematics q_dot = 1/2 q (x) [0, w] (paper eq. eqQ)."""
    return 0.5 * q_mul(q, np.array([0.0, rate_frd_rad_s[0], rate_frd_rad_s[1], rate_frd_rad_s[2]]))


def q_angle_rad(q: np.ndarray) -> float:
    """Rotation angle in [0, pi] of a unit quaternion."""
    return 2.0 * math.atan2(float(np.linalg.norm(q[1:])), abs(float(q[0])))


def q_from_euler_rpy(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Aerospace ZYX Euler angles (yaw, then pitch, then roll) to q."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def q_to_euler_rpy(q: np.ndarray) -> tuple[float, float, float]:
    """q to aerospace ZYX Euler angles (roll, pitch, yaw), pitch clamped at +-90 deg.

    At pitch +-90 deg (gimbal lock) only yaw -+ roll is defined: roll is set to 0 and the
    whole heading goes into yaw, so that the angles still give back the same rotation."""
    w, x, y, z = q
    sin_pitch = 2.0 * (w * y - z * x)
    if abs(sin_pitch) >= 1.0 - 1e-14:  # cos(pitch) < ~1.4e-7: roll and yaw alone are noise
        yaw = math.atan2(2.0 * (w * z - x * y), 1.0 - 2.0 * (x * x + z * z))
        return 0.0, math.copysign(0.5 * math.pi, sin_pitch), yaw
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(sin_pitch)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def yaw_of_q(q: np.ndarray) -> float:
    return q_to_euler_rpy(q)[2]


# --- edges only: quaternion order and ENU/FLU ---------------------------------------------

def wxyz_to_xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    return np.array([q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]])


def xyzw_to_wxyz(q_xyzw: np.ndarray) -> np.ndarray:
    return np.array([q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2]])


# NED <-> ENU swaps x and y and negates z; the same matrix takes FRD <-> FLU up to a
# 180 degree roll. Both matrices are their own inverses.
_NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])


def ned_to_enu(v_ned: np.ndarray) -> np.ndarray:
    return _NED_TO_ENU @ np.asarray(v_ned, dtype=float)


def enu_to_ned(v_enu: np.ndarray) -> np.ndarray:
    return _NED_TO_ENU @ np.asarray(v_enu, dtype=float)


def frd_to_flu(v_frd: np.ndarray) -> np.ndarray:
    return _FRD_TO_FLU @ np.asarray(v_frd, dtype=float)


def flu_to_frd(v_flu: np.ndarray) -> np.ndarray:
    return _FRD_TO_FLU @ np.asarray(v_flu, dtype=float)


def q_ned_frd_to_enu_flu(q_wxyz: np.ndarray) -> np.ndarray:
    """Attitude of FRD in NED -> attitude of FLU in ENU (the ROS REP-103 convention)."""
    return rot_to_q(_NED_TO_ENU @ q_to_rot(q_wxyz) @ _FRD_TO_FLU)


def q_enu_flu_to_ned_frd(q_wxyz: np.ndarray) -> np.ndarray:
    return rot_to_q(_NED_TO_ENU @ q_to_rot(q_wxyz) @ _FRD_TO_FLU)

"""Adaptive backstepping position controller (ABC): paper Implementation Steps 3 to 6,
made consistent in design/CONTROL.md (outer loop). Pure: explicit state, no I/O.

Per axis, NED:
    e_p = p - p_d                      (eq. 9)
    v_des = -m e_p + v_d               (eq. 13)
    e_v = v - v_des                    (eq. 15)
    U = -m^2 e_p - n_hat e_v + a_d     (Step 4; D5)     or, with law=backstepping,
    U = -(1 - m^2) e_p - (m + n_hat) e_v + a_d
    n_hat_dot = eta e_v^2              (eq. ad1p; D8 clamp and dead zone)
then f = m (g e3 - U), F = |f|, b3 = f / F (D1) and q_d from b3 and the yaw (D1, D9).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from offboard.params import PositionGains

def tilt_quaternion(b3: np.ndarray) -> np.ndarray:
    """The tilt-only q (no rotation about the world z) with R(q) e3 = b3 (D1, eq. 24 in NED).

    q0 = sqrt((1 + b3_z) / 2), q1 = -b3_y / (2 q0), q2 = b3_x / (2 q0), q3 = 0.
    Requires b3_z > -1 (the caller limits the tilt well before that).
    """
    q0 = math.sqrt(max(0.5 * (1.0 + b3[2]), 0.0))
    return np.array([q0, -b3[1] / (2.0 * q0), b3[0] / (2.0 * q0), 0.0])


def attitude_from_b3_yaw(b3: np.ndarray, yaw_rad: float) -> np.ndarray:
    """q_d with R(q_d) e3 = b3 and heading yaw_rad (D9): the tilt is taken in the yawed
    frame and composed after the yaw, q_d = q_z(psi) (x) q_tilt(R_z(psi)^T b3), so that
    psi = 0 gives exactly the paper's tilt-only formula."""
    if yaw_rad == 0.0:
        return tilt_quaternion(b3)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    t0, t1, t2, _ = tilt_quaternion((c * b3[0] + s * b3[1], -s * b3[0] + c * b3[1], b3[2]))
    ch, sh = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    # [ch, 0, 0, sh] (x) [t0, t1, t2, 0]
    return np.array([ch * t0, ch * t1 - sh * t2, ch * t2 + sh * t1, sh * t0])


class PositionOutput(NamedTuple):  # a NamedTuple: built every cycle, cheap
    thrust_n: float
    b3_ned: tuple  # desired body z axis in NED (unit), floats
    q_d_wxyz: np.ndarray
    U_ned_m_s2: tuple  # desired acceleration, floats
    force_ned_n: tuple  # f = m (g e3 - U) before limits, floats
    e_pos_ned_m: np.ndarray
    e_vel_ned_m_s: np.ndarray
    n_hat: np.ndarray
    d_hat: np.ndarray
    tilt_clamped: bool
    thrust_clamped: bool
    n_hat_clamped: bool
    bias_clamped: bool


class AdaptiveBackstepping:
    """The outer loop: position/velocity -> thrust [N] and desired attitude."""

    def __init__(self, gains: PositionGains, mass_kg: float, gravity_m_s2: float, thrust_max_n: float):
        self.g = gains
        self.mass_kg = mass_kg
        self.gravity = gravity_m_s2
        self.thrust_max_n = gains.thrust_max_n if gains.thrust_max_n is not None else thrust_max_n
        self.m = tuple(gains.m)
        self.eta = tuple(gains.eta)
        self.bias_gamma = tuple(gains.bias_gamma)
        self.yaw_override = None if gains.yaw_deg is None else math.radians(gains.yaw_deg)
        self.cos_tilt_max = math.cos(gains.tilt_max_rad)
        self.sin_tilt_max = math.sin(gains.tilt_max_rad)
        self.reset()

    def reset(self) -> None:
        self.n_hat = [float(n) for n in self.g.n_hat0]
        self.d_hat = [0.0, 0.0, 0.0]

    def update(self, pos_ned_m, vel_ned_m_s, q_wxyz, ref, dt_s: float) -> PositionOutput:
        """One step from arrays (NED position, velocity, q, a Reference)."""
        return self.update_floats(list(map(float, pos_ned_m)), list(map(float, vel_ned_m_s)),
                                  list(map(float, q_wxyz)), ref.pos_ned_m.tolist(), ref.vel_ned_m_s.tolist(),
                                  ref.acc_ned_m_s2.tolist(), ref.yaw_rad, dt_s)

    def update_floats(self, p, v, q_wxyz, pd, vd, ad, yaw_ref_rad: float, dt_s: float) -> PositionOutput:
        """One step on Python floats per axis (faster than numpy for 3-vectors in CPython)."""
        g = self.g
        paper = g.law == "paper"
        bias = g.bias_enabled
        dz = g.dead_zone_m_s
        n_hat, d_hat = self.n_hat, self.d_hat
        e_p, e_v, U = [0.0] * 3, [0.0] * 3, [0.0] * 3
        n_hat_clamped = False
        n_max = g.n_max
        gains_m, eta = self.m, self.eta
        for i in (0, 1, 2):
            m = gains_m[i]
            ep = p[i] - pd[i]  # eq. 9
            ev = v[i] - (-m * ep + vd[i])  # eq. 13, 15
            if paper:
                u = -m * m * ep - n_hat[i] * ev + ad[i]  # Step 4 (D5)
            else:
                u = -(1.0 - m * m) * ep - (m + n_hat[i]) * ev + ad[i]  # exact backstepping
            if bias:
                u -= d_hat[i]  # D11
            e_p[i], e_v[i], U[i] = ep, ev, u
            if dz <= 0.0 or abs(ev) > dz:  # eq. ad1p, explicit Euler; D8 dead zone
                n = n_hat[i] + dt_s * eta[i] * ev * ev
                if n > n_max:  # D8 clamp
                    n, n_hat_clamped = n_max, True
                n_hat[i] = n
        bias_clamped = False
        if bias:
            bg = self.bias_gamma
            d = [d_hat[0] + dt_s * bg[0] * e_v[0], d_hat[1] + dt_s * bg[1] * e_v[1], d_hat[2] + dt_s * bg[2] * e_v[2]]
            nd = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            if nd > g.bias_max_m_s2:  # projection onto the ball |d_hat| <= d_max
                d = [x * (g.bias_max_m_s2 / nd) for x in d]
                bias_clamped = True
            self.d_hat = d

        mass = self.mass_kg
        f = (-mass * U[0], -mass * U[1], mass * (self.gravity - U[2]))  # D1: f = m (g e3 - U), NED
        F = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        tilt_clamped = thrust_clamped = False
        if F < 1e-6:
            b3 = (0.0, 0.0, 1.0)
            tilt_clamped = True
        else:
            b3 = (f[0] / F, f[1] / F, f[2] / F)
        if b3[2] < self.cos_tilt_max:
            # Keep the horizontal direction, limit the angle to tilt_max; keep the vertical
            # force when it points up (altitude first), else fall back to the minimum thrust.
            h = math.hypot(b3[0], b3[1])
            if h > 1e-9:
                k = self.sin_tilt_max / h
                b3 = (k * b3[0], k * b3[1], self.cos_tilt_max)
            else:
                b3 = (0.0, 0.0, 1.0)
            F = f[2] / self.cos_tilt_max if f[2] > 0.0 else g.thrust_min_n
            tilt_clamped = True
        if g.thrust_projection:  # D13: only the part of f along the current body z
            w, x, y, z = q_wxyz
            bz = (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))
            F = max(f[0] * bz[0] + f[1] * bz[1] + f[2] * bz[2], g.thrust_projection_min_frac * F)
        if F < g.thrust_min_n:
            F, thrust_clamped = g.thrust_min_n, True
        elif F > self.thrust_max_n:
            F, thrust_clamped = self.thrust_max_n, True
        yaw = yaw_ref_rad if self.yaw_override is None else self.yaw_override
        q_d = attitude_from_b3_yaw(b3, yaw)
        return PositionOutput(F, b3, q_d, tuple(U), f, np.array(e_p), np.array(e_v),
                              np.array(n_hat), np.array(self.d_hat), tilt_clamped, thrust_clamped,
                              n_hat_clamped, bias_clamped)

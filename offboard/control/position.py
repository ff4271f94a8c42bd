"""Adaptive backstepping position controller (ABC): paper Implementation Steps 3 to 6,
made consistent in docs/control.md (outer loop). Pure: explicit state, no I/O.

Per axis, NED:
    e_p = p - p_d                      (eq. 9)
    v_des = -m e_p + v_d               (eq. 13)
    e_v = v - v_des                    (eq. 15)
    U = -m^2 e_p - n_hat e_v + a_d     (Step 4; D5)     or, with law=backstepping,
    U = -(k - m^2) e_p - (m + n_hat) e_v + a_d      (k: D20; 1 in the derivation as printed)
    n_hat_dot = eta e_v^2              (eq. ad1p; D8 clamp and dead zone; D14 held while saturated)
                - leak (n_hat - n_hat0)   (D15 leakage, sigma-modification)
then f = m (g e3 - U), F = |f|, b3 = f / F (D1) and q_d from b3 and the yaw (D1, D9).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from offboard.core.params import PositionGains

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
        # constants of the step, flattened once (the gains are frozen; a new config is a new object)
        self._m = self.m
        self._neg_m = tuple(-m for m in self.m)
        self._paper = gains.law == "paper"
        self._k_ep = tuple(-m * m if self._paper else -(k - m * m) for m, k in zip(self.m, gains.stiffness))  # D20
        self._bias = gains.bias_enabled
        self._bias_max = gains.bias_max_m_s2
        self._n_max = gains.n_max
        self._dead_zone = gains.dead_zone_m_s
        self._thrust_min = gains.thrust_min_n
        self._projection = gains.thrust_projection
        self._projection_min_frac = gains.thrust_projection_min_frac
        self._leak_rate, self._leak_dt, self._leak = gains.leak_1_s, None, 1.0
        self._project_clamped = gains.thrust_projection_clamped
        self._n_hat0 = tuple(float(n) for n in gains.n_hat0)
        self._approach = gains.approach_speed_m_s
        self.reset()

    def reset(self) -> None:
        self.n_hat = [float(n) for n in self.g.n_hat0]
        self.d_hat = [0.0, 0.0, 0.0]
        self._ep_scale = 1.0

    def force_rates(self, v, q_wxyz, rate_frd_rad_s, vd, ad, jd, sd, e_v, thrust_n: float,
                    thrust_rate_n_s: float = 0.0, dist_ned_m_s2=None) -> tuple:
        """D21: the first and second time derivatives of the force f = m (g e3 - U) of the last
        step along the model, with the gains frozen (f_dot, f_ddot as tuples):

            U_dot  = k' de - c (a - a_d + m' de) + j_d - gamma e_v            de = v - v_d
            U_ddot = k' (a - a_d) - c (a_dot - j_d + m' (a - a_d)) + s_d - gamma (a - a_d + m' de)

        (c = m + n_hat, or n_hat for the paper's law), where the acceleration a = g e3 -
        F R e3 / m + d is the model's for the thrust commanded and the measured attitude
        (d: ``dist_ned_m_s2``, the disturbance observer's estimate, else d_hat),
        and a_dot = -(F_dot R e3 + F R (w x e3)) / m + gamma e_v turns with the measured body
        rate w. Where D18 scales e_p to e_s = s e_p, de and a - a_d in the terms of e_s are
        their parts that change e_s, s (x - e_p (M e_p . M x) / |M e_p|^2). No measurement is
        differentiated, so the sensor noise enters once, not through a filter's wn^2."""
        w, x, y, z = q_wxyz
        k_f = thrust_n / self.mass_kg
        bz = (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))  # R e3
        bx = (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y))  # R e1
        by = (2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x))  # R e2
        p_, q_ = rate_frd_rad_s[0], rate_frd_rad_s[1]
        gam = self.bias_gamma if self._bias else (0.0, 0.0, 0.0)
        d_hat = self.d_hat if dist_ned_m_s2 is None else dist_ned_m_s2
        k_fd = thrust_rate_n_s / self.mass_kg
        de = [v[i] - vd[i] for i in range(3)]
        da = [(self.gravity if i == 2 else 0.0) - k_f * bz[i] + d_hat[i] - ad[i] for i in range(3)]
        sc = self._ep_scale
        mm = [m * m for m in self._m]
        ep = self._e_p_last

        def scaled(r):  # the rate of e_s (D18) for a rate r of e_p
            if sc == 1.0:
                return r
            k = sum(mm[j] * ep[j] * r[j] for j in range(3)) / self._me2
            return [sc * (r[i] - ep[i] * k) for i in range(3)]

        des, das = scaled(de), scaled(da)
        f_dot, f_ddot = [], []
        for i in range(3):
            m = self._m[i]
            c = self.n_hat[i] + (0.0 if self._paper else m)
            # R (w x e3) = q R e1 - p R e2
            a_dot = -k_fd * bz[i] - k_f * (q_ * bx[i] - p_ * by[i]) + gam[i] * e_v[i]
            kp = self._k_ep[i]
            u_dot = kp * des[i] - c * (da[i] + m * des[i]) + jd[i] - gam[i] * e_v[i]
            u_ddot = kp * das[i] - c * (a_dot - jd[i] + m * das[i]) + sd[i] - gam[i] * (da[i] + m * des[i])
            f_dot.append(-self.mass_kg * u_dot)
            f_ddot.append(-self.mass_kg * u_ddot)
        return tuple(f_dot), tuple(f_ddot)

    def update(self, pos_ned_m, vel_ned_m_s, q_wxyz, ref, dt_s: float) -> PositionOutput:
        """One step from arrays (NED position, velocity, q, a Reference)."""
        return self.update_floats(list(map(float, pos_ned_m)), list(map(float, vel_ned_m_s)),
                                  list(map(float, q_wxyz)), ref.pos_ned_m.tolist(), ref.vel_ned_m_s.tolist(),
                                  ref.acc_ned_m_s2.tolist(), ref.yaw_rad, dt_s)

    def update_floats(self, p, v, q_wxyz, pd, vd, ad, yaw_ref_rad: float, dt_s: float) -> PositionOutput:
        """One step on Python floats per axis (faster than numpy for 3-vectors in CPython)."""
        (F, b3, q_d, U, f, e_p, e_v, tilt_clamped, thrust_clamped, n_hat_clamped,
         bias_clamped) = self.step_raw(p, v, q_wxyz, pd, vd, ad, yaw_ref_rad, dt_s)
        return PositionOutput(F, b3, np.array(q_d), U, f, np.array(e_p), np.array(e_v),
                              np.array(self.n_hat), np.array(self.d_hat), tilt_clamped, thrust_clamped,
                              n_hat_clamped, bias_clamped)

    def step_raw(self, p, v, q_wxyz, pd, vd, ad, yaw_ref_rad: float, dt_s: float,
                 hold_adaptation: bool = False, dist_ned_m_s2=None) -> tuple:
        """``update_floats`` without building arrays: (F, b3, q_d, U, f, e_p, e_v, tilt_clamped,
        thrust_clamped, n_hat_clamped, bias_clamped), vectors as tuples of floats; the estimates
        are left in ``self.n_hat`` / ``self.d_hat``. The hot path of the cascade: the three axes
        are unrolled and the gain products precomputed (same operations, same rounding)."""
        n_hat = self.n_hat
        n0, n1, n2 = n_hat
        m0, m1, m2 = self._m
        nm0, nm1, nm2 = self._neg_m
        ep0 = p[0] - pd[0]  # eq. 9
        ep1 = p[1] - pd[1]
        ep2 = p[2] - pd[2]
        e_p = self._e_p_last = (ep0, ep1, ep2)  # reported unscaled
        self._ep_scale = 1.0
        if self._approach is not None:  # D18: |m e_p| <= approach speed in the law
            s = math.sqrt((m0 * ep0) ** 2 + (m1 * ep1) ** 2 + (m2 * ep2) ** 2)
            if s > self._approach:
                k = self._ep_scale = self._approach / s
                self._me2 = s * s
                ep0, ep1, ep2 = k * ep0, k * ep1, k * ep2
        ev0 = v[0] - (nm0 * ep0 + vd[0])  # eq. 13, 15
        ev1 = v[1] - (nm1 * ep1 + vd[1])
        ev2 = v[2] - (nm2 * ep2 + vd[2])
        k0, k1, k2 = self._k_ep
        if self._paper:  # Step 4 (D5): -m^2 e_p - n_hat e_v + a_d
            u0 = k0 * ep0 - n0 * ev0 + ad[0]
            u1 = k1 * ep1 - n1 * ev1 + ad[1]
            u2 = k2 * ep2 - n2 * ev2 + ad[2]
        else:  # exact backstepping: -(k - m^2) e_p - (m + n_hat) e_v + a_d (D20)
            u0 = k0 * ep0 - (m0 + n0) * ev0 + ad[0]
            u1 = k1 * ep1 - (m1 + n1) * ev1 + ad[1]
            u2 = k2 * ep2 - (m2 + n2) * ev2 + ad[2]
        bias = self._bias
        if bias:  # D11
            d_hat = self.d_hat
            u0 -= d_hat[0]
            u1 -= d_hat[1]
            u2 -= d_hat[2]
        if dist_ned_m_s2 is not None:  # D22: the observer's disturbance, cancelled
            u0 -= dist_ned_m_s2[0]
            u1 -= dist_ned_m_s2[1]
            u2 -= dist_ned_m_s2[2]
        # eq. ad1p, explicit Euler; D8 dead zone and clamp; D14: held while saturated
        n_hat_clamped = False
        n_max, dz = self._n_max, self._dead_zone
        e0_, e1_, e2_ = self.eta
        if hold_adaptation:
            dz = math.inf
        if self._leak_rate > 0.0 and dt_s > 0.0:  # D15: n_hat - n_hat0 decays, exactly over the step
            if dt_s != self._leak_dt:
                self._leak_dt, self._leak = dt_s, math.exp(-self._leak_rate * dt_s)
            lk, h0 = self._leak, self._n_hat0
            n_hat[0] = h0[0] + (n0 - h0[0]) * lk
            n_hat[1] = h0[1] + (n1 - h0[1]) * lk
            n_hat[2] = h0[2] + (n2 - h0[2]) * lk
            n0, n1, n2 = n_hat
        if dz <= 0.0 or abs(ev0) > dz:
            n = n0 + dt_s * e0_ * ev0 * ev0
            if n > n_max:
                n, n_hat_clamped = n_max, True
            n_hat[0] = n
        if dz <= 0.0 or abs(ev1) > dz:
            n = n1 + dt_s * e1_ * ev1 * ev1
            if n > n_max:
                n, n_hat_clamped = n_max, True
            n_hat[1] = n
        if dz <= 0.0 or abs(ev2) > dz:
            n = n2 + dt_s * e2_ * ev2 * ev2
            if n > n_max:
                n, n_hat_clamped = n_max, True
            n_hat[2] = n
        bias_clamped = False
        if bias:  # D11 keeps integrating while saturated (holding it too measured no better)
            bg = self.bias_gamma
            d = [d_hat[0] + dt_s * bg[0] * ev0, d_hat[1] + dt_s * bg[1] * ev1, d_hat[2] + dt_s * bg[2] * ev2]
            nd = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            bmax = self._bias_max
            if nd > bmax:  # projection onto the ball |d_hat| <= d_max
                d = [x * (bmax / nd) for x in d]
                bias_clamped = True
            self.d_hat = d

        mass = self.mass_kg
        f0, f1, f2 = -mass * u0, -mass * u1, mass * (self.gravity - u2)  # D1: f = m (g e3 - U), NED
        F = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        tilt_clamped = thrust_clamped = False
        if F < 1e-6:
            b0, b1, b2 = 0.0, 0.0, 1.0
            tilt_clamped = True
        else:
            b0, b1, b2 = f0 / F, f1 / F, f2 / F
        cos_tilt = self.cos_tilt_max
        if b2 < cos_tilt:
            # Keep the horizontal direction, limit the angle to tilt_max; keep the vertical
            # force when it points up (altitude first), else fall back to the minimum thrust.
            h = math.hypot(b0, b1)
            if h > 1e-9:
                k = self.sin_tilt_max / h
                b0, b1, b2 = k * b0, k * b1, cos_tilt
            else:
                b0, b1, b2 = 0.0, 0.0, 1.0
            F = f2 / cos_tilt if f2 > 0.0 else self._thrust_min
            tilt_clamped = True
        if self._projection:  # D13: only the part of f along the current body z
            w, x, y, z = q_wxyz
            bz = (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))
            if tilt_clamped and self._project_clamped:  # D16: the force the clamp left (F b3), not f: no thrust sideways
                # along a body axis the clamp would not allow (a vehicle on its side, recovering)
                F = max(F * (b0 * bz[0] + b1 * bz[1] + b2 * bz[2]), self._projection_min_frac * F)
            else:
                F = max(f0 * bz[0] + f1 * bz[1] + f2 * bz[2], self._projection_min_frac * F)
        if F < self._thrust_min:
            F, thrust_clamped = self._thrust_min, True
        elif F > self.thrust_max_n:
            F, thrust_clamped = self.thrust_max_n, True
        yaw = yaw_ref_rad if self.yaw_override is None else self.yaw_override
        # q_d from b3 and the yaw (attitude_from_b3_yaw, inlined)
        if yaw == 0.0:
            t0 = math.sqrt(max(0.5 * (1.0 + b2), 0.0))
            q_d = (t0, -b1 / (2.0 * t0), b0 / (2.0 * t0), 0.0)
        else:
            c, s = math.cos(yaw), math.sin(yaw)
            t0 = math.sqrt(max(0.5 * (1.0 + b2), 0.0))
            t1 = -(-s * b0 + c * b1) / (2.0 * t0)
            t2 = (c * b0 + s * b1) / (2.0 * t0)
            ch, sh = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
            q_d = (ch * t0, ch * t1 - sh * t2, ch * t2 + sh * t1, sh * t0)
        return (F, (b0, b1, b2), q_d, (u0, u1, u2), (f0, f1, f2), e_p, (ev0, ev1, ev2),
                tilt_clamped, thrust_clamped, n_hat_clamped, bias_clamped)


class AccelerationObserver:
    """D21: the disturbance acceleration d in v_dot = g e3 - F R e3 / m + d, estimated from the
    measured velocity by a second-order observer (an extended state observer):

        v_hat_dot = g e3 - F R e3 / m + d_hat + 2 w_o (v - v_hat),   d_hat_dot = w_o^2 (v - v_hat)

    with both poles at -w_o. Its estimate follows the real disturbance within about 1 / w_o,
    where the law's bias (D11) integrates the velocity error and may wind away from it (the
    D18 approach holds a velocity error on purpose). It only feeds the rate feed-forward."""

    def __init__(self, bandwidth_rad_s: float, mass_kg: float, gravity_m_s2: float):
        self.w_o = bandwidth_rad_s
        self.mass_kg = mass_kg
        self.gravity = gravity_m_s2
        self.reset()

    def reset(self) -> None:
        self.v_hat = None
        self.d_hat = [0.0, 0.0, 0.0]
        self._acc = (0.0, 0.0, 0.0)  # the thrust's acceleration plus gravity of the last step

    def step(self, v, q_wxyz, thrust_n: float, dt_s: float) -> list:
        """Advance over the last step (the thrust and attitude of the step before) and take
        this step's; returns d_hat."""
        self.advance(v, dt_s)
        self.command(q_wxyz, thrust_n)
        return self.d_hat

    def advance(self, v, dt_s: float, hold: bool = False) -> list:
        """Advance over the last step with the thrust and attitude ``command`` took; d_hat.
        ``hold``: d_hat keeps its value (D14: the rotors or the tilt were at a limit, so the
        thrust vector commanded was not the one made)."""
        if self.v_hat is None:
            self.v_hat = list(v)
        elif dt_s > 0.0:
            l1, l2 = 2.0 * self.w_o, self.w_o * self.w_o
            for i in range(3):
                err = v[i] - self.v_hat[i]
                self.v_hat[i] += dt_s * (self._acc[i] + self.d_hat[i] + l1 * err)
                if not hold:
                    self.d_hat[i] += dt_s * l2 * err
        return self.d_hat

    def command(self, q_wxyz, thrust_n: float) -> None:
        """The thrust and attitude of this step (their acceleration drives the next advance)."""
        w, x, y, z = q_wxyz
        k = thrust_n / self.mass_kg
        self._acc = (-k * 2.0 * (x * z + w * y), -k * 2.0 * (y * z - w * x),
                     self.gravity - k * (1.0 - 2.0 * (x * x + y * y)))

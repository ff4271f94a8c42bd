"""Adaptive fast terminal sliding mode attitude controller (AFTSMC): paper Implementation
Steps 7 to 9 and 11, with the corrections of design/CONTROL.md (inner loop). Pure.

    q_e = q_d^* (x) q, e0 >= 0                         (eq. 25, 28)
    R_e = R_d^T R,  w_e = w - R_e^T w_d                [D2]
    e0_dot = -1/2 e . w_e                              [D3]
    e_dot = 1/2 (e0 I + [e]x) w_e
    s = M w_e + gamma1 e + gamma2 Delta(e),  M = 1/2 (e0 I + [e]x) + gamma3 I   (eq. 32, 33; D6)
    w_e_dot* = M^-1 (-1/2 (e0_dot I + [e_dot]x) w_e - gamma1 e_dot - gamma2 Delta'(e) e_dot
                     - mu1 s - K_hat sw(s))
    tau = w x J w - J [w_e]x R_e^T w_d + J R_e^T w_d_dot + J w_e_dot*          [D4]
    K_hat_dot = lambda ||s||                          (eq. ad1; D8 clamp and dead zone)
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from offboard.geometry import q_conj, q_mul
from offboard.params import AttitudeGains


def delta_fn(e: np.ndarray, r: float, eps: float, form: str) -> tuple[np.ndarray, np.ndarray]:
    """Delta(e) and its derivative Delta'(e), element-wise.

    smooth (D6): sig(e)^r outside eps, l1 e + l2 sig(e)^2 inside, C1 at eps;
    paper: sig(e)^r outside eps, e inside (jumps at eps).
    """
    a = np.abs(e)
    sg = np.sign(e)
    outside = a > eps
    a_safe = np.where(outside, a, 1.0)  # no 0 ** (r - 1) for the inside branch
    d_out = sg * a_safe**r
    dd_out = r * a_safe ** (r - 1.0)
    if form == "smooth":
        l1 = (2.0 - r) * eps ** (r - 1.0)
        l2 = (r - 1.0) * eps ** (r - 2.0)
        d_in = l1 * e + l2 * sg * a * a
        dd_in = l1 + 2.0 * l2 * a
    else:
        d_in = e
        dd_in = np.ones_like(e)
    return np.where(outside, d_out, d_in), np.where(outside, dd_out, dd_in)


def switch_fn(s: np.ndarray, kind: str, phi: float) -> np.ndarray:
    """sw(s) (D7): sign (the paper, chatters), tanh(s/phi) (Step 11), or saturation."""
    if kind == "sign":
        return np.sign(s)
    if kind == "tanh":
        return np.tanh(s / phi)
    return np.clip(s / phi, -1.0, 1.0)


def attitude_error(q_wxyz: np.ndarray, q_d_wxyz: np.ndarray) -> np.ndarray:
    """q_e = q_d^* (x) q with e0 >= 0 (shortest rotation)."""
    q_e = q_mul(q_conj(q_d_wxyz), q_wxyz)
    return -q_e if q_e[0] < 0.0 else q_e


class AttitudeOutput(NamedTuple):  # a NamedTuple: built every cycle, cheap
    torque_frd_nm: np.ndarray
    rate_cmd_frd_rad_s: np.ndarray  # w on the sliding manifold: R_e^T w_d + w_e*
    e0: float
    e: np.ndarray
    w_e: tuple  # floats
    s: np.ndarray
    K_hat: np.ndarray
    K_hat_clamped: bool
    torque_clamped: bool
    finite: bool = True  # torque and rate command are finite


def _delta1(x: float, r: float, eps: float, smooth: bool, l1: float, l2: float) -> tuple[float, float]:
    """Scalar Delta(x), Delta'(x) (see delta_fn)."""
    a = abs(x)
    if a > eps:
        p = a**r
        return (p if x > 0.0 else -p), r * p / a
    if smooth:
        return l1 * x + l2 * x * a, l1 + 2.0 * l2 * a
    return x, 1.0


def _sw1(x: float, kind: str, phi: float) -> float:
    if kind == "tanh":
        return math.tanh(x / phi)
    if kind == "sign":
        return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)
    return min(max(x / phi, -1.0), 1.0)


def solve_M(a: float, c, b):
    """x with (a I + [c]x) x = b, closed form: (a^2 b + (c.b) c - a c x b) / (a (a^2 + |c|^2)).
    M = 1/2 (e0 I + [e]x) + gamma3 I is of this form with a = gamma3 + e0/2, c = e/2."""
    cx, cy, cz = c
    bx, by, bz = b
    cb = cx * bx + cy * by + cz * bz
    k = 1.0 / (a * (a * a + cx * cx + cy * cy + cz * cz))
    return (
        k * (a * a * bx + cb * cx - a * (cy * bz - cz * by)),
        k * (a * a * by + cb * cy - a * (cz * bx - cx * bz)),
        k * (a * a * bz + cb * cz - a * (cx * by - cy * bx)),
    )


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _rot_inv(qw, qx, qy, qz, v):
    """R(q)^T v for a unit quaternion q (rotation by q^*)."""
    # v' = v + 2 w (u x v) + 2 u x (u x v) with u = -vec(q), w = qw
    ux, uy, uz = -qx, -qy, -qz
    tx = 2.0 * (uy * v[2] - uz * v[1])
    ty = 2.0 * (uz * v[0] - ux * v[2])
    tz = 2.0 * (ux * v[1] - uy * v[0])
    return (v[0] + qw * tx + (uy * tz - uz * ty),
            v[1] + qw * ty + (uz * tx - ux * tz),
            v[2] + qw * tz + (ux * ty - uy * tx))


class AFTSMC:
    """Inner loop: attitude, rate, desired attitude and its rates -> body torque [N m].

    Written on Python floats (3-vectors as tuples): in CPython that is several times faster
    than numpy for this size, and the step must stay well under 50 us. ``delta_fn`` /
    ``switch_fn`` above are the vectorised forms, used by tests and plots.
    """

    def __init__(self, gains: AttitudeGains, inertia_kg_m2):
        self.g = gains
        self.J = tuple(float(j) for j in inertia_kg_m2)
        self.r = gains.r
        self.smooth = gains.delta == "smooth"
        self.l1 = (2.0 - self.r) * gains.eps ** (self.r - 1.0)
        self.l2 = (self.r - 1.0) * gains.eps ** (self.r - 2.0)
        self.tau_max = None if gains.torque_max_nm is None else tuple(gains.torque_max_nm)
        self.reset()

    def reset(self) -> None:
        self.K_hat = [float(k) for k in self.g.K_hat0]

    def update(self, q_wxyz, rate_frd_rad_s, q_d_wxyz, w_d, w_d_dot, dt_s: float) -> AttitudeOutput:
        g = self.g
        Jx, Jy, Jz = self.J
        qw, qx, qy, qz = q_wxyz.tolist() if isinstance(q_wxyz, np.ndarray) else q_wxyz
        dw, dx, dy, dz = q_d_wxyz.tolist() if isinstance(q_d_wxyz, np.ndarray) else q_d_wxyz
        # q_e = q_d^* (x) q (eq. 25, 28); shortest rotation
        e0 = dw * qw + dx * qx + dy * qy + dz * qz
        ex = dw * qx - dx * qw - dy * qz + dz * qy
        ey = dw * qy + dx * qz - dy * qw - dz * qx
        ez = dw * qz - dx * qy + dy * qx - dz * qw
        if e0 < 0.0:
            e0, ex, ey, ez = -e0, -ex, -ey, -ez
        e = (ex, ey, ez)
        w = rate_frd_rad_s.tolist() if isinstance(rate_frd_rad_s, np.ndarray) else rate_frd_rad_s
        if isinstance(w_d, np.ndarray):
            w_d, w_d_dot = w_d.tolist(), w_d_dot.tolist()
        wdb = _rot_inv(e0, ex, ey, ez, w_d)  # R_e^T w_d, R_e = R_d^T R (D2)
        wddb = _rot_inv(e0, ex, ey, ez, w_d_dot)  # R_e^T w_d_dot
        we = (w[0] - wdb[0], w[1] - wdb[1], w[2] - wdb[2])  # D2
        e0_dot = -0.5 * (ex * we[0] + ey * we[1] + ez * we[2])  # D3
        exw = _cross(e, we)
        e_dot = (0.5 * (e0 * we[0] + exw[0]), 0.5 * (e0 * we[1] + exw[1]), 0.5 * (e0 * we[2] + exw[2]))
        a = g.gamma3 + 0.5 * e0  # M = a I + [e/2]x
        c = (0.5 * ex, 0.5 * ey, 0.5 * ez)
        r, eps, sm, l1, l2 = self.r, g.eps, self.smooth, self.l1, self.l2
        D0, dD0 = _delta1(ex, r, eps, sm, l1, l2)  # D6
        D1, dD1 = _delta1(ey, r, eps, sm, l1, l2)
        D2, dD2 = _delta1(ez, r, eps, sm, l1, l2)
        g1, g2 = g.gamma1, g.gamma2
        ys = g.yaw_gain_scale  # diagonal gains: the derivation holds per axis
        g1z, g2z = ys * g1, ys * g2
        cw = _cross(c, we)
        s = (a * we[0] + cw[0] + g1 * ex + g2 * D0,  # eq. 32, 33
             a * we[1] + cw[1] + g1 * ey + g2 * D1,
             a * we[2] + cw[2] + g1z * ez + g2z * D2)
        K = self.K_hat
        if g.switch == "tanh":  # D7 (the common case inline; sw1 handles the others)
            k_phi = 1.0 / g.phi
            sw = (math.tanh(s[0] * k_phi), math.tanh(s[1] * k_phi), math.tanh(s[2] * k_phi))
        else:
            sw = (_sw1(s[0], g.switch, g.phi), _sw1(s[1], g.switch, g.phi), _sw1(s[2], g.switch, g.phi))
        edw = _cross(e_dot, we)
        mu1 = g.mu1
        rhs = (
            -0.5 * (e0_dot * we[0] + edw[0]) - (g1 + g2 * dD0) * e_dot[0] - mu1 * s[0] - K[0] * sw[0],
            -0.5 * (e0_dot * we[1] + edw[1]) - (g1 + g2 * dD1) * e_dot[1] - mu1 * s[1] - K[1] * sw[1],
            -0.5 * (e0_dot * we[2] + edw[2]) - (g1z + g2z * dD2) * e_dot[2] - mu1 * s[2] - K[2] * sw[2],
        )
        # M^-1 b in closed form (see solve_M), shared by the two solves below
        cx, cy, cz = c
        aa = a * a
        kM = 1.0 / (a * (aa + cx * cx + cy * cy + cz * cz))
        bx, by, bz = rhs
        cb = cx * bx + cy * by + cz * bz
        wed = (kM * (aa * bx + cb * cx - a * (cy * bz - cz * by)),
               kM * (aa * by + cb * cy - a * (cz * bx - cx * bz)),
               kM * (aa * bz + cb * cz - a * (cx * by - cy * bx)))
        wJw = _cross(w, (Jx * w[0], Jy * w[1], Jz * w[2]))
        wxd = _cross(we, wdb)
        tau = [wJw[0] + Jx * (-wxd[0] + wddb[0] + wed[0]),  # D4
               wJw[1] + Jy * (-wxd[1] + wddb[1] + wed[1]),
               wJw[2] + Jz * (-wxd[2] + wddb[2] + wed[2])]
        torque_clamped = False
        if self.tau_max is not None:
            for i in range(3):
                if abs(tau[i]) > self.tau_max[i]:
                    tau[i] = math.copysign(self.tau_max[i], tau[i])
                    torque_clamped = True
        # rates output: the rate that puts the state on the manifold s = 0
        bx, by, bz = g1 * ex + g2 * D0, g1 * ey + g2 * D1, g1z * ez + g2z * D2
        cb = cx * bx + cy * by + cz * bz
        ws = (kM * (aa * bx + cb * cx - a * (cy * bz - cz * by)),
              kM * (aa * by + cb * cy - a * (cz * bx - cx * bz)),
              kM * (aa * bz + cb * cz - a * (cx * by - cy * bx)))
        rate_cmd = (wdb[0] - ws[0], wdb[1] - ws[1], wdb[2] - ws[2])
        # adaptation (eq. ad1): every K_hat_i grows with ||s||; D8 dead zone and clamp
        ns = math.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
        K_clamped = False
        if ns > g.dead_zone:
            inc = dt_s * g.lambda_ * ns
            for i in range(3):
                k = K[i] + inc
                if k > g.K_max:
                    k, K_clamped = g.K_max, True
                K[i] = k
        finite = math.isfinite(tau[0] + tau[1] + tau[2] + rate_cmd[0] + rate_cmd[1] + rate_cmd[2])
        return AttitudeOutput(np.array(tau), np.array(rate_cmd), e0, np.array(e), we, np.array(s),
                              np.array(K), K_clamped, torque_clamped, finite)

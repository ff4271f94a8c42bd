"""Adaptive fast terminal sliding mode attitude controller (AFTSMC): paper Implementation
Steps 7 to 9 and 11, with the corrections of docs/control.md (inner loop). Pure.

    q_e = q_d^* (x) q, e0 >= 0                         (eq. 25, 28)
    R_e = R_d^T R,  w_e = w - R_e^T w_d                [D2]
    e0_dot = -1/2 e . w_e                              [D3]
    e_dot = 1/2 (e0 I + [e]x) w_e
    s = M w_e + gamma1 e + gamma2 Delta(e),  M = 1/2 (e0 I + [e]x) + gamma3 I   (eq. 32, 33; D6)
    w_e_dot* = M^-1 (-1/2 (e0_dot I + [e_dot]x) w_e - gamma1 e_dot - gamma2 Delta'(e) e_dot
                     - mu1 s - K_hat sw(s))
    tau = w x J w - J [w_e]x R_e^T w_d + J R_e^T w_d_dot + J w_e_dot*          [D4]
    K_hat_dot = lambda ||s||                          (eq. ad1; D8 clamp and dead zone;
                                                       D14 held while the rotors saturate)
                - rho (K_hat - K_hat0)                [D15 leakage, sigma-modification]
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from offboard.core.geometry import q_conj, q_mul
from offboard.core.params import AttitudeGains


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


def manifold_bandwidth_rad_s(g: AttitudeGains) -> float:
    """The `rates` output's loop gain at zero error, roll/pitch: d(rate command)/d(angle) =
    (gamma1 + gamma2 Delta'(0)) / (2 (1/2 + gamma3)), since e = sin(angle / 2) and M = (1/2 +
    gamma3) I there. An autopilot's rate loop must be faster than this (docs/control.md, "Presets and tuning")."""
    slope = (2.0 - g.r) * g.eps ** (g.r - 1.0) if g.delta == "smooth" else 1.0
    return (g.gamma1 + g.gamma2 * slope) * 0.5 / (0.5 + g.gamma3)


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
        # constants of the step (the gains are frozen; a new config is a new object)
        self._eps = gains.eps
        ys = gains.yaw_gain_scale  # diagonal gains: the derivation holds per axis
        self._g12 = (gains.gamma1, gains.gamma2, ys * gains.gamma1, ys * gains.gamma2)
        self._switch = gains.switch
        self._k_phi = 1.0 / gains.phi
        # D19: the z axis' reaching law is the x/y one slowed by the same factor as its manifold:
        # mu1 ys, K ys^2 (an angular acceleration), boundary layer phi ys (a rate)
        self._ys = ys
        self._leak_dt, self._leak = None, 1.0
        self.reset()

    def reset(self) -> None:
        self.K_hat = [float(k) for k in self.g.K_hat0]

    def _leak_decay(self, dt_s: float):
        """exp(-rho dt) of the leakage (D15), None when it is off; cached for the last dt."""
        rho = self.g.leak_1_s
        if rho <= 0.0 or dt_s <= 0.0:
            return None
        if dt_s != self._leak_dt:
            self._leak_dt, self._leak = dt_s, math.exp(-rho * dt_s)
        return self._leak

    def update(self, q_wxyz, rate_frd_rad_s, q_d_wxyz, w_d, w_d_dot, dt_s: float) -> AttitudeOutput:
        qw, qx, qy, qz = q_wxyz.tolist() if isinstance(q_wxyz, np.ndarray) else q_wxyz
        dw, dx, dy, dz = q_d_wxyz.tolist() if isinstance(q_d_wxyz, np.ndarray) else q_d_wxyz
        w = rate_frd_rad_s.tolist() if isinstance(rate_frd_rad_s, np.ndarray) else rate_frd_rad_s
        if isinstance(w_d, np.ndarray):
            w_d = w_d.tolist()
        if isinstance(w_d_dot, np.ndarray):
            w_d_dot = w_d_dot.tolist()
        tau, rate_cmd, e0, e, we, s, K_clamped, torque_clamped, finite = self.step_raw(
            qw, qx, qy, qz, dw, dx, dy, dz, w, w_d, w_d_dot, dt_s)
        return AttitudeOutput(np.array(tau), np.array(rate_cmd), e0, np.array(e), we, np.array(s),
                              np.array(self.K_hat), K_clamped, torque_clamped, finite)

    def step_raw(self, qw, qx, qy, qz, dw, dx, dy, dz, w, w_d, w_d_dot, dt_s: float,
                 hold_adaptation: bool = False) -> tuple:
        """``update`` on floats without building arrays: (tau, rate_cmd, e0, e, w_e, s,
        K_hat_clamped, torque_clamped, finite), vectors as tuples; K_hat is left in
        ``self.K_hat``. The hot path of the cascade: cross products, R_e^T and Delta inlined
        (the same operations in the same order as the helpers above, so the same rounding)."""
        g = self.g
        Jx, Jy, Jz = self.J
        # q_e = q_d^* (x) q (eq. 25, 28); shortest rotation
        e0 = dw * qw + dx * qx + dy * qy + dz * qz
        ex = dw * qx - dx * qw - dy * qz + dz * qy
        ey = dw * qy + dx * qz - dy * qw - dz * qx
        ez = dw * qz - dx * qy + dy * qx - dz * qw
        if e0 < 0.0:
            e0, ex, ey, ez = -e0, -ex, -ey, -ez
        w0, w1, w2 = w
        # R_e^T w_d and R_e^T w_d_dot, R_e = R_d^T R (D2): _rot_inv(e0, ex, ey, ez, .)
        ux, uy, uz = -ex, -ey, -ez
        v0, v1, v2 = w_d
        tx = 2.0 * (uy * v2 - uz * v1)
        ty = 2.0 * (uz * v0 - ux * v2)
        tz = 2.0 * (ux * v1 - uy * v0)
        wdb0 = v0 + e0 * tx + (uy * tz - uz * ty)
        wdb1 = v1 + e0 * ty + (uz * tx - ux * tz)
        wdb2 = v2 + e0 * tz + (ux * ty - uy * tx)
        v0, v1, v2 = w_d_dot
        tx = 2.0 * (uy * v2 - uz * v1)
        ty = 2.0 * (uz * v0 - ux * v2)
        tz = 2.0 * (ux * v1 - uy * v0)
        wddb0 = v0 + e0 * tx + (uy * tz - uz * ty)
        wddb1 = v1 + e0 * ty + (uz * tx - ux * tz)
        wddb2 = v2 + e0 * tz + (ux * ty - uy * tx)
        we0, we1, we2 = w0 - wdb0, w1 - wdb1, w2 - wdb2  # D2
        e0_dot = -0.5 * (ex * we0 + ey * we1 + ez * we2)  # D3
        # e_dot = 1/2 (e0 w_e + e x w_e)
        ed0 = 0.5 * (e0 * we0 + (ey * we2 - ez * we1))
        ed1 = 0.5 * (e0 * we1 + (ez * we0 - ex * we2))
        ed2 = 0.5 * (e0 * we2 + (ex * we1 - ey * we0))
        a = g.gamma3 + 0.5 * e0  # M = a I + [e/2]x
        cx, cy, cz = 0.5 * ex, 0.5 * ey, 0.5 * ez
        # Delta(e), Delta'(e) per axis (D6; _delta1)
        r, eps = self.r, self._eps
        ab = abs(ex)
        if ab > eps:
            pw = ab**r
            D0, dD0 = (pw if ex > 0.0 else -pw), r * pw / ab
        elif self.smooth:
            D0, dD0 = self.l1 * ex + self.l2 * ex * ab, self.l1 + 2.0 * self.l2 * ab
        else:
            D0, dD0 = ex, 1.0
        ab = abs(ey)
        if ab > eps:
            pw = ab**r
            D1, dD1 = (pw if ey > 0.0 else -pw), r * pw / ab
        elif self.smooth:
            D1, dD1 = self.l1 * ey + self.l2 * ey * ab, self.l1 + 2.0 * self.l2 * ab
        else:
            D1, dD1 = ey, 1.0
        ab = abs(ez)
        if ab > eps:
            pw = ab**r
            D2, dD2 = (pw if ez > 0.0 else -pw), r * pw / ab
        elif self.smooth:
            D2, dD2 = self.l1 * ez + self.l2 * ez * ab, self.l1 + 2.0 * self.l2 * ab
        else:
            D2, dD2 = ez, 1.0
        g1, g2, g1z, g2z = self._g12
        # manifold terms gamma1 e + gamma2 Delta(e), also the rate output's right-hand side
        P0, P1, P2 = g1 * ex, g1 * ey, g1z * ez
        Q0, Q1, Q2 = g2 * D0, g2 * D1, g2z * D2
        m0, m1, m2 = P0 + Q0, P1 + Q1, P2 + Q2
        s0 = a * we0 + (cy * we2 - cz * we1) + P0 + Q0  # eq. 32, 33
        s1 = a * we1 + (cz * we0 - cx * we2) + P1 + Q1
        s2 = a * we2 + (cx * we1 - cy * we0) + P2 + Q2
        K = self.K_hat
        ys = self._ys
        sw_kind = self._switch
        if sw_kind == "tanh":  # D7 (the common case inline; sw1 handles the others)
            k_phi = self._k_phi
            sw0, sw1, sw2 = math.tanh(s0 * k_phi), math.tanh(s1 * k_phi), math.tanh(s2 * k_phi / ys)
        else:
            phi = g.phi
            sw0, sw1, sw2 = _sw1(s0, sw_kind, phi), _sw1(s1, sw_kind, phi), _sw1(s2, sw_kind, phi * ys)
        mu1 = g.mu1
        bx = -0.5 * (e0_dot * we0 + (ed1 * we2 - ed2 * we1)) - (g1 + g2 * dD0) * ed0 - mu1 * s0 - K[0] * sw0
        by = -0.5 * (e0_dot * we1 + (ed2 * we0 - ed0 * we2)) - (g1 + g2 * dD1) * ed1 - mu1 * s1 - K[1] * sw1
        bz = (-0.5 * (e0_dot * we2 + (ed0 * we1 - ed1 * we0)) - (g1z + g2z * dD2) * ed2
              - ys * mu1 * s2 - ys * ys * K[2] * sw2)  # D19
        # M^-1 b in closed form (see solve_M), shared by the two solves below
        aa = a * a
        kM = 1.0 / (a * (aa + cx * cx + cy * cy + cz * cz))
        cb = cx * bx + cy * by + cz * bz
        wed0 = kM * (aa * bx + cb * cx - a * (cy * bz - cz * by))
        wed1 = kM * (aa * by + cb * cy - a * (cz * bx - cx * bz))
        wed2 = kM * (aa * bz + cb * cz - a * (cx * by - cy * bx))
        Jw0, Jw1, Jw2 = Jx * w0, Jy * w1, Jz * w2
        tau0 = (w1 * Jw2 - w2 * Jw1) + Jx * (-(we1 * wdb2 - we2 * wdb1) + wddb0 + wed0)  # D4
        tau1 = (w2 * Jw0 - w0 * Jw2) + Jy * (-(we2 * wdb0 - we0 * wdb2) + wddb1 + wed1)
        tau2 = (w0 * Jw1 - w1 * Jw0) + Jz * (-(we0 * wdb1 - we1 * wdb0) + wddb2 + wed2)
        torque_clamped = False
        tau_max = self.tau_max
        if tau_max is not None:
            if abs(tau0) > tau_max[0]:
                tau0, torque_clamped = math.copysign(tau_max[0], tau0), True
            if abs(tau1) > tau_max[1]:
                tau1, torque_clamped = math.copysign(tau_max[1], tau1), True
            if abs(tau2) > tau_max[2]:
                tau2, torque_clamped = math.copysign(tau_max[2], tau2), True
        # rates output: the rate that puts the state on the manifold s = 0
        cb = cx * m0 + cy * m1 + cz * m2
        rc0 = wdb0 - kM * (aa * m0 + cb * cx - a * (cy * m2 - cz * m1))
        rc1 = wdb1 - kM * (aa * m1 + cb * cy - a * (cz * m0 - cx * m2))
        rc2 = wdb2 - kM * (aa * m2 + cb * cz - a * (cx * m1 - cy * m0))
        # adaptation (eq. ad1): every K_hat_i grows with ||s||; D8 dead zone and clamp;
        # D14: not while the rotors are saturated (hold_adaptation, from the cascade)
        ns = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
        K_clamped = False
        leak = self._leak_decay(dt_s)
        if leak is not None:  # D15: K_hat - K_hat0 decays, exactly over the step
            K0 = g.K_hat0
            K[0] = K0[0] + (K[0] - K0[0]) * leak
            K[1] = K0[1] + (K[1] - K0[1]) * leak
            K[2] = K0[2] + (K[2] - K0[2]) * leak
        if ns > g.dead_zone and not hold_adaptation:
            inc = dt_s * g.lambda_ * ns
            K_max = g.K_max
            for i in (0, 1, 2):
                k = K[i] + inc
                if k > K_max:
                    k, K_clamped = K_max, True
                K[i] = k
        finite = math.isfinite(tau0 + tau1 + tau2 + rc0 + rc1 + rc2)
        return ((tau0, tau1, tau2), (rc0, rc1, rc2), e0, (ex, ey, ez), (we0, we1, we2), (s0, s1, s2),
                K_clamped, torque_clamped, finite)

"""Euler-angle adaptive backstepping + fast terminal sliding mode controller: the baseline the
paper compares against (its Figure 7), after A. Labbadi and M. Cherkaoui, "Robust adaptive
backstepping fast terminal sliding mode controller for uncertain quadrotor UAV", Aerospace
Science and Technology 93 (2019) 105306. Same interface as ``cascade.Cascade``. Pure.

What is taken from Labbadi & Cherkaoui's published structure (as we know it; we have not had
the paper's text at hand, so no equation numbers are cited from it):

- Position: adaptive backstepping giving virtual accelerations U = (Ux, Uy, Uz), then the
  thrust and the desired roll and pitch from U and the desired yaw (the standard relations of
  Euler-angle backstepping designs, here in NED with f = m (g e3 - U), F = |f|, b3 = f / F):
      phi_d   = asin(b3_x sin psi_d - b3_y cos psi_d)
      theta_d = atan2(b3_x cos psi_d + b3_y sin psi_d, b3_z)
  The position loop *is* the project's ABC (``position.AdaptiveBackstepping``, the preset's
  gains and options): Labbadi's is an adaptive backstepping loop too, and sharing it makes
  the comparison isolate the attitude representation, which is the paper's claim.
- Attitude: a fast terminal sliding surface per Euler angle, e = eta - eta_d,
      s = e_dot + alpha e + beta Delta(e)          Delta = sig(e)^r with the nonsingular switch
  (the switching threshold the seed paper's eq. 33 attributes to Labbadi; here the C1 blend of
  D6) and a fast terminal reaching law  s_dot = -k1 s - k2 sig(s)^rho (the common FTSMC form;
  whether the 2019 paper uses exactly this reaching law is not known to us).

What we chose, where the 2019 paper's details are not known to us (documented, not guessed
as theirs): Labbadi's model writes the rotational dynamics directly in Euler angles with the
small-angle assumption (Euler rates = body rates). The comparison needs the singularity to be
real, so we use the exact Euler kinematics instead:
      eta_dot = T(eta) w,  T = [[1, s_phi t_th, c_phi t_th], [0, c_phi, -s_phi],
                                [0, s_phi / c_th, c_phi / c_th]]
      eta_ddot = T w_dot + T_dot w
  and solve the reaching law for the torque through T^-1:
      eta_ddot* = eta_ddot_d - alpha e_dot - beta Delta'(e) e_dot - k1 s - k2 sig(s)^rho
      w_dot*    = T^-1 (eta_ddot* - T_dot w)
      tau       = J w_dot* + w x J w
  T (tan and sec of theta) is what measures the Euler rates, so at theta = +-90 deg the
  surface, hence the torque, blows up: the kinematic singularity of the paper's Section 1.
  The angles are the aerospace ZYX set of the measured quaternion (roll and yaw wrapped to
  [-pi, pi], e wrapped too). Desired rates: in flight, eta_d_dot and eta_d_ddot from a
  critically damped second-order filter on eta_d (the same wn as the cascade's D12 filter,
  and like it integrated exactly for an input ramping over the step: a held input biases
  eta_d_ddot by a sawtooth of wn^2 |eta_d_dot| dt / 2, which crashed this law at 50 Hz);
  in the attitude-reference mode, exactly from q_d's rates, eta_d_dot = T(eta_d) w_d,
  eta_d_ddot = T(eta_d) w_d_dot + T_dot(eta_d) w_d (singular at theta_d = 90 deg, as it must be).
- Gains (not given to us): matched to the preset's AFTSMC manifold near hover, so that both
  have the same small-error bandwidth: the quaternion surface s = M w_e + gamma1 e_q +
  gamma2 Delta(e_q) with e_q ~ angle / 2 and M ~ 1.5 I reads per axis
  w + gamma1/3 angle + gamma2 / (1.5 2^r) angle^r, hence alpha = gamma1 / 3,
  beta = gamma2 / (1.5 2^r), k1 = mu1, k2 = max(K_hat0) / 1.5, rho = 0.5, and the yaw gains
  times ``attitude.yaw_gain_scale``. They are configured through those keys (``attitude.*``
  and, for the shared position loop, ``position.*``).
- Attitude target: the output's ``q_d`` is the quaternion of eta_d (roll, pitch and the ZYX
  yaw this law servoes), so that its attitude error is scored against what it tracks.

Leaves out: Labbadi & Cherkaoui's own position law and adaptive laws of the attitude loop
(the shared ABC position loop stands in), their small-angle model (replaced by the exact
Euler kinematics above), any torque or rotor-saturation handling (none is published; the
rotors limit it in the simulator like every other controller), and their gain values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offboard.core.allocation import ThrustCurve
from offboard.control.position import AdaptiveBackstepping
from offboard.core.geometry import q_from_euler_rpy
from offboard.core.params import Config
from offboard.core.types import ControlOutput, Limits, Reference, VehicleState

Vec3 = tuple[float, float, float]
_PI, _TWO_PI = math.pi, 2.0 * math.pi


@dataclass(frozen=True)
class EulerFTSMCGains:
    alpha: Vec3  # [1/s] linear term of the surface, per axis (roll, pitch, yaw)
    beta: Vec3  # [rad^(1-r)/s] terminal term
    r: float  # terminal exponent, 0 < r < 1
    eps: float  # [rad] switch point of Delta (C1 blend inside)
    k1: float  # [1/s] reaching law, linear
    k2: float  # [rad^(1-rho)/s^2] reaching law, terminal
    rho: float  # 0 < rho < 1
    filter_wn_rad_s: float
    filter_zeta: float

    @classmethod
    def from_config(cfg_cls, cfg: Config) -> "EulerFTSMCGains":
        a = cfg.attitude
        ys = a.yaw_gain_scale
        al = a.gamma1 / 3.0
        be = a.gamma2 / (1.5 * 2.0 ** a.r)
        return cfg_cls((al, al, ys * al), (be, be, ys * be), a.r, a.eps, a.mu1, max(a.K_hat0) / 1.5, 0.5,
                       a.filter_wn_rad_s, a.filter_zeta)


def euler_of_quat(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Aerospace ZYX angles (roll, pitch, yaw) of q; pitch in [-pi/2, pi/2]."""
    sp = 2.0 * (w * y - z * x)
    sp = 1.0 if sp > 1.0 else (-1.0 if sp < -1.0 else sp)
    return (math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)), math.asin(sp),
            math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def _wrap(a: float) -> float:
    return (a + _PI) % _TWO_PI - _PI


def euler_rates(phi: float, theta: float, w) -> tuple[float, float, float]:
    """eta_dot = T(eta) w. Raises ZeroDivisionError at cos(theta) == 0 exactly."""
    sf, cf = math.sin(phi), math.cos(phi)
    ct = math.cos(theta)
    tt = math.sin(theta) / ct
    p, q, r = w
    return (p + sf * tt * q + cf * tt * r, cf * q - sf * r, (sf * q + cf * r) / ct)


def euler_rate_derivative_term(phi: float, theta: float, phi_dot: float, theta_dot: float, w) -> tuple:
    """T_dot(eta, eta_dot) w (closed form of dT/dphi phi_dot + dT/dtheta theta_dot)."""
    sf, cf = math.sin(phi), math.cos(phi)
    ct = math.cos(theta)
    tt = math.sin(theta) / ct
    _, q, r = w
    a = sf * q + cf * r  # psi_dot cos(theta)
    b = cf * q - sf * r  # theta_dot
    return (phi_dot * tt * b + theta_dot * a / (ct * ct), -phi_dot * a, phi_dot * b / ct + theta_dot * tt * a / ct)


def body_from_euler(phi: float, theta: float, v) -> tuple[float, float, float]:
    """T^-1(eta) v = [[1, 0, -s_th], [0, c_phi, s_phi c_th], [0, -s_phi, c_phi c_th]] v (bounded)."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return (v[0] - st * v[2], cf * v[1] + sf * ct * v[2], -sf * v[1] + cf * ct * v[2])


class _AngleFilter:
    """Critically damped (zeta given) second-order filter per angle,
    y'' = wn^2 (u - y) - 2 zeta wn y', integrated exactly for an input that ramps from the
    previous step's value to this one over the step (first-order hold), as the cascade's
    ``DesiredRateFilter``: a held input would bias y'' by wn^2 |u'| dt / 2 (a sawtooth), which
    at 50 Hz with wn = 40 rad/s is as large as the signal. Unwraps the input to stay continuous."""

    def __init__(self, wn: float, zeta: float):
        self.wn, self.zeta = wn, zeta
        self._h = None
        self.reset()

    def reset(self) -> None:
        self.y = None
        self.u_prev = None
        self.yd = [0.0, 0.0, 0.0]

    def update(self, u, dt: float):
        if self.y is None:
            self.y = list(u)
            self.u_prev = list(u)
            return [0.0] * 3, [0.0] * 3
        u = [self.y[i] + _wrap(u[i] - self.y[i]) for i in range(3)]
        wn, z = self.wn, self.zeta
        if dt <= 0.0:
            return list(self.yd), [0.0] * 3
        if dt != self._h:  # exp(A dt), A = [[0, 1], [-wn^2, -2 z wn]] (z = 1: repeated root)
            ex = math.exp(-z * wn * dt)
            if abs(z - 1.0) < 1e-9:
                self._phi = (ex * (1.0 + wn * dt), ex * dt, -ex * wn * wn * dt, ex * (1.0 - wn * dt))
            else:
                qq = wn * wn * (z * z - 1.0)
                rr = math.sqrt(abs(qq))
                c, sn = ((math.cosh(rr * dt), math.sinh(rr * dt) / rr) if qq > 0 else
                         (math.cos(rr * dt), math.sin(rr * dt) / rr))
                self._phi = (ex * (c + sn * z * wn), ex * sn, -ex * sn * wn * wn, ex * (c - sn * z * wn))
            self._h = dt
        p00, p01, p10, p11 = self._phi
        k_v = 2.0 * z / wn  # for u = u0 + v t: e = y - u + k_v v obeys the homogeneous equation
        acc = [0.0] * 3
        for i in range(3):
            # the previous input, unwrapped next to this one
            u0 = u[i] - _wrap(u[i] - self.u_prev[i])
            v = (u[i] - u0) / dt
            e, ed = self.y[i] - u0 + k_v * v, self.yd[i] - v
            e, ed = p00 * e + p01 * ed, p10 * e + p11 * ed
            self.y[i], self.yd[i] = e + u[i] - k_v * v, ed + v
            acc[i] = wn * wn * (u[i] - self.y[i]) - 2.0 * z * wn * self.yd[i]
        self.u_prev = u
        return list(self.yd), acc


def _sig(x: float, p: float) -> float:
    return math.copysign(abs(x) ** p, x)


class EulerFTSMC:
    """Labbadi & Cherkaoui 2019 structure: ABC position loop, Euler-angle FTSMC attitude."""

    name = "euler_ftsmc"

    def __init__(self, cfg: Config, gains: EulerFTSMCGains | None = None):
        v = cfg.vehicle
        self.cfg = cfg
        self.gains = gains or EulerFTSMCGains.from_config(cfg)
        self.curve = ThrustCurve.for_vehicle(v, cfg.gravity_m_s2)
        self.position = AdaptiveBackstepping(cfg.position, v.mass_kg, cfg.gravity_m_s2,
                                             min(v.thrust_max_n, self.curve.thrust_max_n))
        self.J = tuple(float(j) for j in v.inertia_kg_m2)
        r, eps = self.gains.r, self.gains.eps
        self._l1 = (2.0 - r) * eps ** (r - 1.0)  # D6 C1 blend inside |e| <= eps
        self._l2 = (r - 1.0) * eps ** (r - 2.0)
        self.filter = _AngleFilter(self.gains.filter_wn_rad_s, self.gains.filter_zeta)
        self.reset()

    def reset(self) -> None:
        self.position.reset()
        self.filter.reset()
        self.last: ControlOutput | None = None

    def _delta(self, e: float) -> tuple[float, float]:
        gn = self.gains
        a = abs(e)
        if a > gn.eps:
            p = a ** gn.r
            return math.copysign(p, e), gn.r * p / a
        return self._l1 * e + self._l2 * e * a, self._l1 + 2.0 * self._l2 * a

    def update(self, state: VehicleState, ref: Reference, dt_s: float, *, hold: bool = False) -> ControlOutput:
        """One step. ``hold`` (on the ground before lift-off): the adaptive estimates and
        filters restart, so nothing winds up against the ground."""
        if hold:
            self.reset()
        if not (state.is_finite() and math.isfinite(dt_s) and dt_s >= 0.0 and math.isfinite(
                float(ref.pos_ned_m.sum() + ref.vel_ned_m_s.sum() + ref.acc_ned_m_s2.sum()))):
            return self._invalid()
        pos = self.position.update(state.pos_ned_m, state.vel_ned_m_s, state.q_wxyz, ref, dt_s)
        b3x, b3y, b3z = pos.b3_ned
        yaw = ref.yaw_rad if self.position.yaw_override is None else self.position.yaw_override
        cy, sy = math.cos(yaw), math.sin(yaw)
        s_phi = b3x * sy - b3y * cy
        eta_d = (math.asin(max(-1.0, min(1.0, s_phi))), math.atan2(b3x * cy + b3y * sy, b3z), yaw)
        eta_d_dot, eta_d_ddot = self.filter.update(eta_d, dt_s)
        # the attitude this law tracks is eta_d itself (roll, pitch and the ZYX yaw), not the
        # position loop's q_d (tilt composed after the yaw: a different heading when tilted)
        q_d = q_from_euler_rpy(*eta_d)
        if q_d[0] < 0.0:
            q_d = -q_d
        out = self._attitude(state, eta_d, eta_d_dot, eta_d_ddot, q_d, pos.thrust_n,
                             pos.e_pos_ned_m, pos.e_vel_ned_m_s, pos.n_hat, pos.d_hat,
                             Limits(pos.tilt_clamped, pos.thrust_clamped, pos.n_hat_clamped, False, pos.bias_clamped))
        if out.valid:
            self.last = out
            return out
        return self._invalid()

    def update_attitude(self, state: VehicleState, q_d, w_d, w_d_dot, thrust_n: float, dt_s: float) -> ControlOutput:
        """Attitude part alone: eta_d of q_d, its rates through T(eta_d) (singular at 90 deg)."""
        if not state.is_finite():
            return self._invalid()
        qd = np.asarray(q_d, dtype=float)
        phi_d, th_d, psi_d = euler_of_quat(*qd.tolist())
        wd, wdd = tuple(float(a) for a in w_d), tuple(float(a) for a in w_d_dot)
        try:
            ed = euler_rates(phi_d, th_d, wd)
            tw = euler_rate_derivative_term(phi_d, th_d, ed[0], ed[1], wd)
        except ZeroDivisionError:
            return self._invalid()
        edd0 = euler_rates(phi_d, th_d, wdd)
        edd = (edd0[0] + tw[0], edd0[1] + tw[1], edd0[2] + tw[2])
        out = self._attitude(state, (phi_d, th_d, psi_d), ed, edd, qd, thrust_n, np.zeros(3), np.zeros(3),
                             np.zeros(3), np.zeros(3), Limits())
        return out if out.valid else self._invalid()

    def _attitude(self, state, eta_d, eta_d_dot, eta_d_ddot, q_d, thrust_n, e_pos, e_vel, n_hat, d_hat,
                  limits) -> ControlOutput:
        gn = self.gains
        qw, qx, qy, qz = state.q_wxyz.tolist()
        w = state.rate_frd_rad_s.tolist()
        phi, th, psi = euler_of_quat(qw, qx, qy, qz)
        try:
            eta_dot = euler_rates(phi, th, w)  # T(eta) w: tan and sec of theta
            tw = euler_rate_derivative_term(phi, th, eta_dot[0], eta_dot[1], w)
        except ZeroDivisionError:  # exactly at the singularity: the representation has failed
            return ControlOutput(False, 0.0, 0.0, np.zeros(3), np.zeros(3), np.asarray(q_d, dtype=float))
        eta = (phi, th, psi)
        s, v = [0.0] * 3, [0.0] * 3
        for i in range(3):
            e = _wrap(eta[i] - eta_d[i])
            ed = eta_dot[i] - eta_d_dot[i]
            D, dD = self._delta(e)
            si = ed + gn.alpha[i] * e + gn.beta[i] * D  # fast terminal surface
            s[i] = si
            # eta_ddot* from s_dot = -k1 s - k2 sig(s)^rho
            v[i] = (eta_d_ddot[i] - gn.alpha[i] * ed - gn.beta[i] * dD * ed - gn.k1 * si
                    - gn.k2 * _sig(si, gn.rho) - tw[i])
        wdot = body_from_euler(phi, th, v)  # T^-1 (eta_ddot* - T_dot w)
        Jx, Jy, Jz = self.J
        tau = (Jx * wdot[0] + (Jz - Jy) * w[1] * w[2],  # J w_dot + w x J w
               Jy * wdot[1] + (Jx - Jz) * w[2] * w[0],
               Jz * wdot[2] + (Jy - Jx) * w[0] * w[1])
        # rates output: the body rate on the manifold, T^-1 (eta_d_dot - alpha e - beta Delta(e))
        man = []
        for i in range(3):
            e = _wrap(eta[i] - eta_d[i])
            man.append(eta_d_dot[i] - gn.alpha[i] * e - gn.beta[i] * self._delta(e)[0])
        rate_cmd = body_from_euler(phi, th, man)
        dw, dx, dy, dz = (float(a) for a in q_d)
        e0 = dw * qw + dx * qx + dy * qy + dz * qz  # q_e = q_d^* (x) q for the common figures
        ev = [dw * qx - dx * qw - dy * qz + dz * qy, dw * qy + dx * qz - dy * qw - dz * qx,
              dw * qz - dx * qy + dy * qx - dz * qw]
        if e0 < 0.0:
            e0, ev = -e0, [-c for c in ev]
        valid = math.isfinite(thrust_n + tau[0] + tau[1] + tau[2] + rate_cmd[0] + rate_cmd[1] + rate_cmd[2])
        return ControlOutput(valid, float(thrust_n), self.curve.to_norm(thrust_n) if valid else 0.0, np.array(tau),
                             np.array(rate_cmd), np.asarray(q_d, dtype=float), e_pos_ned_m=e_pos,
                             e_vel_ned_m_s=e_vel, e_att=np.array(ev), e0=e0, s=np.array(s), n_hat=n_hat,
                             d_hat=d_hat, limits=limits)

    def _invalid(self) -> ControlOutput:
        if self.last is not None:
            from dataclasses import replace
            return replace(self.last, valid=False)
        z = np.zeros(3)
        return ControlOutput(False, 0.0, 0.0, z, z, np.array([1.0, 0.0, 0.0, 0.0]))

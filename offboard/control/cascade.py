"""The paper's cascade: ABC (outer) -> q_d, F -> AFTSMC (inner) -> tau, with the desired
body rate of q_d (D12) and all three outputs of design/CONTROL.md. Pure: explicit state,
``reset()``, one ``update(state, ref, dt)``.
"""

from __future__ import annotations

import math

import numpy as np

from offboard.allocation import ThrustCurve
from offboard.control.attitude import AFTSMC
from offboard.control.position import AdaptiveBackstepping, attitude_from_b3_yaw
from offboard.geometry import q_conj, q_mul
from offboard.params import Config
from offboard.types import ControlOutput, Limits, Reference, VehicleState


class DesiredRateFilter:
    """w_d and w_d_dot of q_d by a second-order filter on the quaternion (D12):
    q_f'' = wn^2 (q_d - q_f) - 2 zeta wn q_f', integrated exactly for q_d held over dt, then
    w_d = 2 vec(q_f^* (x) q_f') / |q_f|^2 and w_d_dot = 2 vec(q_f^* (x) q_f'') / |q_f|^2.
    (The derivative of q_f^* (x) q_f' adds q_f'^* (x) q_f', whose vector part is zero.)"""

    def __init__(self, wn_rad_s: float, zeta: float):
        self.wn = wn_rad_s
        self.zeta = zeta
        self._dt = None
        self.reset()

    def reset(self) -> None:
        self.q = None
        self.q_dot = [0.0, 0.0, 0.0, 0.0]
        self.u_prev = None

    def _transition(self, h: float):
        """exp(A h) for A = [[0, 1], [-wn^2, -2 zeta wn]] in closed form."""
        if h != self._dt:
            wn, z = self.wn, self.zeta
            sig = -z * wn  # A = sig I + N with N^2 = wn^2 (z^2 - 1) I
            q = wn * wn * (z * z - 1.0)
            if q > 1e-12:
                r = math.sqrt(q)
                c, sn = math.cosh(r * h), math.sinh(r * h) / r
            elif q < -1e-12:
                r = math.sqrt(-q)
                c, sn = math.cos(r * h), math.sin(r * h) / r
            else:
                c, sn = 1.0, h
            ex = math.exp(sig * h)
            # N = [[z wn, 1], [-wn^2, -z wn]]
            self._phi = (ex * (c + sn * z * wn), ex * sn, -ex * sn * wn * wn, ex * (c - sn * z * wn))
            self._dt = h
        return self._phi

    def update(self, q_d, dt_s: float) -> tuple[tuple, tuple]:
        """(w_d, w_d_dot) as tuples of floats [rad/s, rad/s^2], body frame of q_d."""
        qd_in = q_d.tolist() if isinstance(q_d, np.ndarray) else list(q_d)
        if self.q is None:
            self.q = qd_in
            self.u_prev = qd_in
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        q = self.q
        if qd_in[0] * q[0] + qd_in[1] * q[1] + qd_in[2] * q[2] + qd_in[3] * q[3] < 0.0:
            qd_in = [-a for a in qd_in]  # same attitude: keep the filter's hemisphere
        if dt_s <= 0.0:
            return _rate_of(q, self.q_dot), (0.0, 0.0, 0.0)
        p00, p01, p10, p11 = self._transition(dt_s)
        wn2, c = self.wn * self.wn, 2.0 * self.zeta * self.wn
        # The input ramps from the previous q_d to this one over the step (first-order hold;
        # a held input would make q_f'' a sawtooth biased by wn^2 |q_d'| dt / 2). For a ramp
        # u = u0 + v t, y = q_f - u + c v / wn^2 obeys the homogeneous equation.
        k_v = c / wn2
        inv_dt = 1.0 / dt_s
        qn, qv, qa = [], [], []
        for qi, qdi, u0, u1 in zip(q, self.q_dot, self.u_prev, qd_in):
            v = (u1 - u0) * inv_dt
            y, yd = qi - u0 + k_v * v, qdi - v
            y, yd = p00 * y + p01 * yd, p10 * y + p11 * yd
            qni, qvi = y + u1 - k_v * v, yd + v
            qn.append(qni)
            qv.append(qvi)
            qa.append(wn2 * (u1 - qni) - c * qvi)
        self.q, self.q_dot, self.u_prev = qn, qv, qd_in
        return _rate_of(qn, qv), _rate_of(qn, qa)


def _rate_of(q, q_dot) -> np.ndarray:
    """2 vec(q^* (x) q_dot) / |q|^2."""
    w, x, y, z = q
    a, b, c, d = q_dot
    k = 2.0 / (w * w + x * x + y * y + z * z)
    return (k * (w * b - x * a - y * d + z * c),
            k * (w * c + x * d - y * a - z * b),
            k * (w * d - x * c + y * b - z * a))


def flat_rates(mass_kg: float, force_ned_n: np.ndarray, ref: Reference, yaw_rad: float,
               h: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """w_d, w_d_dot from the reference's jerk and snap (flat feed-forward, D12): the force
    f(tau) = f - m j_d tau - m s_d tau^2 / 2 is mapped to q_d(tau) and differentiated by
    central differences in tau (exact to O(h^2) for the feed-forward part)."""
    jerk = ref.jerk_ned_m_s3 if ref.jerk_ned_m_s3 is not None else np.zeros(3)
    snap = ref.snap_ned_m_s4 if ref.snap_ned_m_s4 is not None else np.zeros(3)

    force_ned_n = np.asarray(force_ned_n, dtype=float)

    def qd_at(t: float) -> np.ndarray:
        f = force_ned_n - mass_kg * (jerk * t + 0.5 * snap * t * t)
        yaw = yaw_rad + ref.yaw_rate_rad_s * t + 0.5 * ref.yaw_acc_rad_s2 * t * t
        return attitude_from_b3_yaw(f / np.linalg.norm(f), yaw)

    q0, qp, qm = qd_at(0.0), qd_at(h), qd_at(-h)
    q_dot = (qp - qm) / (2.0 * h)
    q_ddot = (qp - 2.0 * q0 + qm) / (h * h)
    qc = q_conj(q0)
    return 2.0 * q_mul(qc, q_dot)[1:], 2.0 * q_mul(qc, q_ddot)[1:]


class Cascade:
    """ABC + AFTSMC. ``update`` returns a ControlOutput; ``valid`` is False (and nothing
    should be sent) when the state or the reference is not finite."""

    name = "abc_aftsmc"

    def __init__(self, cfg: Config):
        v = cfg.vehicle
        self.cfg = cfg
        self.curve = ThrustCurve.for_vehicle(v, cfg.gravity_m_s2)
        self.position = AdaptiveBackstepping(cfg.position, v.mass_kg, cfg.gravity_m_s2,
                                             min(v.thrust_max_n, self.curve.thrust_max_n))
        self.attitude = AFTSMC(cfg.attitude, v.inertia_kg_m2)
        self.rate_filter = DesiredRateFilter(cfg.attitude.filter_wn_rad_s, cfg.attitude.filter_zeta)
        self.reset()

    def reset(self) -> None:
        self.position.reset()
        self.attitude.reset()
        self.rate_filter.reset()
        self.last: ControlOutput | None = None

    def update(self, state: VehicleState, ref: Reference, dt_s: float) -> ControlOutput:
        # Inputs as Python floats once; a sum is finite only if every term is.
        p, v = state.pos_ned_m.tolist(), state.vel_ned_m_s.tolist()
        q, w = state.q_wxyz.tolist(), state.rate_frd_rad_s.tolist()
        pd, vd, ad = ref.pos_ned_m.tolist(), ref.vel_ned_m_s.tolist(), ref.acc_ned_m_s2.tolist()
        if not (math.isfinite(state.t_s + dt_s + sum(p) + sum(v) + sum(q) + sum(w) + sum(pd) + sum(vd) + sum(ad))
                and dt_s >= 0.0):
            return self._invalid()
        pos = self.position.update_floats(p, v, q, pd, vd, ad, ref.yaw_rad, dt_s)
        mode = self.cfg.attitude.rate_ff
        if mode == "filter":
            w_d, w_d_dot = self.rate_filter.update(pos.q_d_wxyz, dt_s)
        elif mode == "flat":
            yaw = ref.yaw_rad if self.cfg.position.yaw_deg is None else math.radians(self.cfg.position.yaw_deg)
            w_d, w_d_dot = flat_rates(self.position.mass_kg, pos.force_ned_n, ref, yaw)
        else:
            w_d, w_d_dot = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        att = self.attitude.update(q, w, pos.q_d_wxyz, w_d, w_d_dot, dt_s)
        if not (att.finite and math.isfinite(pos.thrust_n)):
            return self._invalid()
        out = ControlOutput(
            valid=True,
            thrust_n=pos.thrust_n,
            thrust_norm=self.curve.to_norm(pos.thrust_n),
            torque_frd_nm=att.torque_frd_nm,
            rate_cmd_frd_rad_s=att.rate_cmd_frd_rad_s,
            q_d_wxyz=pos.q_d_wxyz,
            e_pos_ned_m=pos.e_pos_ned_m,
            e_vel_ned_m_s=pos.e_vel_ned_m_s,
            e_att=att.e,
            e0=att.e0,
            s=att.s,
            K_hat=att.K_hat,
            n_hat=pos.n_hat,
            d_hat=pos.d_hat,
            w_d_frd_rad_s=np.array(w_d),
            limits=Limits(pos.tilt_clamped, pos.thrust_clamped, pos.n_hat_clamped, att.K_hat_clamped,
                          pos.bias_clamped, att.torque_clamped),
        )
        self.last = out
        return out

    def _invalid(self) -> ControlOutput:
        if self.last is not None:
            from dataclasses import replace
            return replace(self.last, valid=False)
        z = np.zeros(3)
        return ControlOutput(False, 0.0, 0.0, z, z, np.array([1.0, 0.0, 0.0, 0.0]))

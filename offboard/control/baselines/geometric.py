"""Geometric tracking controller on SE(3): T. Lee, M. Leok, N. H. McClamroch, "Geometric
tracking control of a quadrotor UAV on SE(3)", IEEE CDC 2010; and, as ``GeometricIntegral``,
its nonlinear PID of Goodarzi, Lee & Lee 2013 (see that class). Baselines of compare, with
the interface of ``offboard.control.cascade.Cascade``. Pure, Python floats in the step.

Lee et al. write the model with e3 pointing down, ``m x_ddot = m g e3 - f R e3`` and
``R_dot = R hat(W)``: exactly this project's NED/FRD convention, so the laws apply as printed:

    e_x = x - x_d,  e_v = v - v_d                                            (eq. 6, 7)
    f_des = kx e_x + kv e_v + m g e3 - m x_d_ddot    (= -A of the paper)
    b3_d = f_des / |f_des|,  f = f_des . R e3                                (eq. 12, 15)
    b2_d = b3_d x b1_c / |b3_d x b1_c|,  b1_d = b2_d x b3_d,  b1_c = [cos psi, sin psi, 0]
    R_d = [b1_d, b2_d, b3_d]
    e_R = 1/2 vee(R_d^T R - R^T R_d),  e_W = W - R^T R_d W_d                 (eq. 10, 11)
    tau = -kR e_R - kW e_W + W x J W - J (hat(W) R^T R_d W_d - R^T R_d W_d_dot)   (eq. 16)

W_d and W_d_dot (the angular-rate feed-forward) come from R_d through the same second-order
filter on q_d that the paper's cascade uses (``DesiredRateFilter``, CONTROL.md D12): the same
information for both controllers.

Beyond the paper (documented choices, shared with the cascade's preset so that the comparison
is about the laws, not the limits): the tilt of b3_d is limited to ``position.tilt_max_deg``
(keeping the vertical force, like the cascade), and ``f`` to [thrust_min, thrust_max].

Gains: Lee et al.'s example (m = 4.34 kg, J = diag(0.0820, 0.0845, 0.1377) kg m^2) uses
kx = 16 m, kv = 5.6 m, kR = 8.81, kW = 2.54: position wn = 4 rad/s (zeta 0.7), attitude
wn = sqrt(kR / J) = 10.4 rad/s (zeta 1.5). Scaled to the vehicle: kR_i = J_i wn_i^2,
kW_i = 2 zeta J_i wn_i, with wn_i = min(10.4, sqrt(alpha_i / 0.5 rad)), alpha_i the vehicle's
angular-acceleration authority about axis i (rotor limits, ``px4.torque_max_nm`` / J_i): the
PD torque of a 0.5 rad error stays within the authority. The position wn is scaled by the
same factor as the roll wn (kx = m wn_p^2, kv = 2 0.7 m wn_p). On the X500 this keeps Lee's
numbers; on the paper's 3 kg vehicle (17 rad/s^2 of roll authority, 0.2 in yaw) it gives
wn = 5.8 rad/s (roll, pitch), 0.6 rad/s (yaw), 2.2 rad/s (position). With Lee's gains as
printed (scaled by inertia only) that vehicle saturates its rotors 88 % of the time and
diverges on the paper scenario (measured), which would be a strawman. Each gain can be
set instead in ``baselines.geometric.*`` (kx_n_m, kv_n_s_m, kR_nm_rad, kW_nm_s_rad).

Leaves out: Lee et al.'s attitude-controlled flight mode (only the position-controlled mode is
here) and their proof's gain conditions (the gains are scaled, above), and any integral action (none in the
2010 paper; under a mass or force error it keeps a steady offset m g dm / kx: see
``GeometricIntegral``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offboard.core.allocation import ThrustCurve, allocation_matrix
from offboard.control.cascade import DesiredRateFilter
from offboard.control.px4_loops import torque_max_nm
from offboard.core.params import Config
from offboard.core.types import ControlOutput, Limits, Reference, VehicleState

Vec3 = tuple[float, float, float]

LEE_INERTIA_XX = 0.0820  # [kg m^2] of the paper's example
LEE_KR, LEE_KW = 8.81, 2.54  # [N m/rad], [N m s/rad] on J_xx = 0.0820
LEE_WN_ATT = math.sqrt(LEE_KR / LEE_INERTIA_XX)  # 10.4 rad/s
LEE_ZETA_ATT = LEE_KW / LEE_INERTIA_XX / (2.0 * LEE_WN_ATT)  # 1.49
LEE_WN_POS = 4.0  # [rad/s]: kx = 16 m
LEE_ZETA_POS = 5.6 / (2.0 * LEE_WN_POS)  # kv = 5.6 m
ERR_REF_RAD = 0.5  # the PD torque of this attitude error fits the vehicle's authority


@dataclass(frozen=True)
class GeometricGains:
    kx_n_m: Vec3  # [N/m]
    kv_n_s_m: Vec3  # [N s/m]
    kR_nm_rad: Vec3  # [N m/rad]
    kW_nm_s_rad: Vec3  # [N m s/rad]
    tilt_max_rad: float
    thrust_min_n: float
    thrust_max_n: float

    @classmethod
    def for_vehicle(cls, cfg: Config, thrust_max_n: float) -> "GeometricGains":
        v = cfg.vehicle
        m, J = v.mass_kg, v.inertia_kg_m2
        tmax = torque_max_nm(allocation_matrix(v), v.rotor_speed_min_rad_s, v.rotor_speed_max_rad_s)
        wn = [min(LEE_WN_ATT, math.sqrt(float(tmax[i]) / J[i] / ERR_REF_RAD)) for i in range(3)]
        wp = LEE_WN_POS * wn[0] / LEE_WN_ATT
        b = cfg.baselines.geometric

        def pick(given, derived, scale):
            return tuple(scale * float(x) for x in (given if given is not None else derived))

        return cls(pick(b.kx_n_m, (m * wp * wp,) * 3, b.kx_scale),
                   pick(b.kv_n_s_m, (2.0 * LEE_ZETA_POS * m * wp,) * 3, b.kv_scale),
                   pick(b.kR_nm_rad, tuple(J[i] * wn[i] * wn[i] for i in range(3)), b.kR_scale),
                   pick(b.kW_nm_s_rad, tuple(2.0 * LEE_ZETA_ATT * J[i] * wn[i] for i in range(3)), b.kW_scale),
                   cfg.position.tilt_max_rad, cfg.position.thrust_min_n, thrust_max_n)


def quat_to_rot(w: float, x: float, y: float, z: float) -> tuple:
    """R(q) as a row-major 9-tuple (paper eq. Rmatrix)."""
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))


def rot_to_quat(r: tuple) -> tuple[float, float, float, float]:
    """Unit quaternion (w >= 0) of a row-major rotation (Shepperd: largest diagonal branch)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    tr = r00 + r11 + r22
    if tr >= r00 and tr >= r11 and tr >= r22:
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 >= r11 and r00 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r00 - r11 - r22, 0.0))
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r11 - r00 - r22, 0.0))
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(max(1.0 + r22 - r00 - r11, 0.0))
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0.0:
        n = -n
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def lee_torque(R: tuple, Rd: tuple, W: Vec3, Wd: Vec3, Wd_dot: Vec3, J: Vec3, kR: Vec3, kW: Vec3):
    """Lee et al. eq. 16 on floats: returns (tau, e_R, e_W, R^T R_d W_d).
    R, Rd row-major 9-tuples; J, kR, kW diagonals."""
    # E = R^T R_d (row-major): E_ij = sum_k R_ki Rd_kj
    E = [R[i] * Rd[j] + R[3 + i] * Rd[3 + j] + R[6 + i] * Rd[6 + j] for i in range(3) for j in range(3)]
    # e_R = 1/2 vee(R_d^T R - R^T R_d) = 1/2 vee(E^T - E)
    eR = (0.5 * (E[5] - E[7]), 0.5 * (E[6] - E[2]), 0.5 * (E[1] - E[3]))
    a = (E[0] * Wd[0] + E[1] * Wd[1] + E[2] * Wd[2],  # R^T R_d W_d
         E[3] * Wd[0] + E[4] * Wd[1] + E[5] * Wd[2],
         E[6] * Wd[0] + E[7] * Wd[1] + E[8] * Wd[2])
    b = (E[0] * Wd_dot[0] + E[1] * Wd_dot[1] + E[2] * Wd_dot[2],  # R^T R_d W_d_dot
         E[3] * Wd_dot[0] + E[4] * Wd_dot[1] + E[5] * Wd_dot[2],
         E[6] * Wd_dot[0] + E[7] * Wd_dot[1] + E[8] * Wd_dot[2])
    wx, wy, wz = W
    eW = (wx - a[0], wy - a[1], wz - a[2])
    jx, jy, jz = J
    JW = (jx * wx, jy * wy, jz * wz)
    WxJW = (wy * JW[2] - wz * JW[1], wz * JW[0] - wx * JW[2], wx * JW[1] - wy * JW[0])
    Wxa = (wy * a[2] - wz * a[1], wz * a[0] - wx * a[2], wx * a[1] - wy * a[0])  # hat(W) R^T R_d W_d
    tau = (-kR[0] * eR[0] - kW[0] * eW[0] + WxJW[0] - jx * (Wxa[0] - b[0]),
           -kR[1] * eR[1] - kW[1] * eW[1] + WxJW[1] - jy * (Wxa[1] - b[1]),
           -kR[2] * eR[2] - kW[2] * eW[2] + WxJW[2] - jz * (Wxa[2] - b[2]))
    return tau, eR, eW, a


def setup_thrust_vector_tracker(ctrl, cfg: Config, gains, gains_for_vehicle) -> None:
    """What the rows that track a thrust vector share (this one and ``indi``): the vehicle's
    mass, inertia and thrust curve, the gains (``gains``, else ``gains_for_vehicle(cfg,
    thrust_max_n)``), the heading override, q_d's rate filter (D12) and the tilt limit."""
    v = cfg.vehicle
    ctrl.cfg = cfg
    ctrl.curve = ThrustCurve.for_vehicle(v, cfg.gravity_m_s2)
    t_max = cfg.position.thrust_max_n or min(v.thrust_max_n, ctrl.curve.thrust_max_n)
    ctrl.gains = gains or gains_for_vehicle(cfg, t_max)
    ctrl.mass_kg = v.mass_kg
    ctrl.gravity = cfg.gravity_m_s2
    ctrl.J = tuple(float(j) for j in v.inertia_kg_m2)
    ctrl.yaw_override = None if cfg.position.yaw_deg is None else math.radians(cfg.position.yaw_deg)
    ctrl.rate_filter = DesiredRateFilter(cfg.attitude.filter_wn_rad_s, cfg.attitude.filter_zeta)
    ctrl._cos_tilt = math.cos(ctrl.gains.tilt_max_rad)
    ctrl._sin_tilt = math.sin(ctrl.gains.tilt_max_rad)


class GeometricSE3:
    """Lee-Leok-McClamroch geometric controller with the rate feed-forward (module docstring)."""

    name = "geometric"

    def __init__(self, cfg: Config, gains: GeometricGains | None = None):
        setup_thrust_vector_tracker(self, cfg, gains, GeometricGains.for_vehicle)
        self.reset()

    def reset(self) -> None:
        self.rate_filter.reset()
        self.last: ControlOutput | None = None
        self._clamped = False

    def update(self, state: VehicleState, ref: Reference, dt_s: float, *, hold: bool = False) -> ControlOutput:
        """One step. ``hold`` (on the ground before lift-off): the integrals and filters
        restart, so nothing winds up against the ground."""
        if hold:
            self.reset()
        if not (state.is_finite() and math.isfinite(dt_s) and dt_s >= 0.0 and math.isfinite(
                float(ref.pos_ned_m.sum() + ref.vel_ned_m_s.sum() + ref.acc_ned_m_s2.sum()))):
            return self._invalid()
        gn = self.gains
        m, g = self.mass_kg, self.gravity
        p, v = state.pos_ned_m.tolist(), state.vel_ned_m_s.tolist()
        pd, vd, ad = ref.pos_ned_m.tolist(), ref.vel_ned_m_s.tolist(), ref.acc_ned_m_s2.tolist()
        ex = [p[i] - pd[i] for i in range(3)]  # eq. 6
        ev = [v[i] - vd[i] for i in range(3)]  # eq. 7
        f = [gn.kx_n_m[i] * ex[i] + gn.kv_n_s_m[i] * ev[i] - m * ad[i] for i in range(3)]
        f[2] += m * g  # f_des = kx e_x + kv e_v + m g e3 - m a_d
        fi = self._position_integral(ex, ev, dt_s)
        if fi is not None:
            f = [f[0] + fi[0], f[1] + fi[1], f[2] + fi[2]]
        tilt_clamped = False
        if f[2] < 1e-6 or f[2] < self._cos_tilt * math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]):
            # tilt limit (beyond the paper): keep the vertical force, limit the horizontal part
            fz = max(f[2], 1e-6)
            h = math.hypot(f[0], f[1])
            k = fz * self._sin_tilt / self._cos_tilt / h if h > 1e-12 else 0.0
            f = [f[0] * k, f[1] * k, fz]
            tilt_clamped = True
        nf = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        b3 = (f[0] / nf, f[1] / nf, f[2] / nf)  # eq. 12
        qw, qx, qy, qz = state.q_wxyz.tolist()
        R = quat_to_rot(qw, qx, qy, qz)
        F = f[0] * R[2] + f[1] * R[5] + f[2] * R[8]  # eq. 15: f = f_des . R e3
        thrust_clamped = False
        if F < gn.thrust_min_n:
            F, thrust_clamped = gn.thrust_min_n, True
        elif F > gn.thrust_max_n:
            F, thrust_clamped = gn.thrust_max_n, True
        yaw = ref.yaw_rad if self.yaw_override is None else self.yaw_override
        c1 = (math.cos(yaw), math.sin(yaw), 0.0)
        b2 = (b3[1] * c1[2] - b3[2] * c1[1], b3[2] * c1[0] - b3[0] * c1[2], b3[0] * c1[1] - b3[1] * c1[0])
        n2 = math.sqrt(b2[0] * b2[0] + b2[1] * b2[1] + b2[2] * b2[2])
        if n2 < 1e-9:  # b3_d along the heading: any b1 (never in practice with the tilt limit)
            b2 = (0.0, 1.0, 0.0)
        else:
            b2 = (b2[0] / n2, b2[1] / n2, b2[2] / n2)
        b1 = (b2[1] * b3[2] - b2[2] * b3[1], b2[2] * b3[0] - b2[0] * b3[2], b2[0] * b3[1] - b2[1] * b3[0])
        Rd = (b1[0], b2[0], b3[0], b1[1], b2[1], b3[1], b1[2], b2[2], b3[2])
        q_d = np.array(rot_to_quat(Rd))
        w_d, w_d_dot = self.rate_filter.update(q_d, dt_s)  # D12, as the cascade
        self._clamped = tilt_clamped or thrust_clamped
        out = self._attitude(state, R, Rd, q_d, w_d, w_d_dot, F, np.array(ex), np.array(ev),
                             Limits(tilt_clamped=tilt_clamped, thrust_clamped=thrust_clamped), dt_s)
        if not out.valid:
            return self._invalid()
        self.last = out
        return out

    def update_attitude(self, state: VehicleState, q_d, w_d, w_d_dot, thrust_n: float, dt_s: float) -> ControlOutput:
        """Attitude part alone (``sim.attitude_reference``): track q_d with W_d, W_d_dot given."""
        if not state.is_finite():
            return self._invalid()
        qd = np.asarray(q_d, dtype=float)
        R = quat_to_rot(*state.q_wxyz.tolist())
        Rd = quat_to_rot(*qd.tolist())
        out = self._attitude(state, R, Rd, qd, w_d, w_d_dot, thrust_n, np.zeros(3), np.zeros(3), Limits(), dt_s)
        return out if out.valid else self._invalid()

    def _position_integral(self, ex, ev, dt_s: float):
        """Extra force [N] added to f_des (none here; ``GeometricIntegral``)."""
        return None

    def _attitude_integral(self, eR, eW, dt_s: float):
        """Extra torque [N m] added to tau (none here; ``GeometricIntegral``)."""
        return None

    def _attitude(self, state, R, Rd, q_d, w_d, w_d_dot, F, ex, ev, limits, dt_s: float = 0.0) -> ControlOutput:
        gn = self.gains
        W = state.rate_frd_rad_s.tolist()
        tau, eR, eW, a = lee_torque(R, Rd, W, tuple(w_d.tolist()) if hasattr(w_d, "tolist") else tuple(w_d),
                                    tuple(w_d_dot.tolist()) if hasattr(w_d_dot, "tolist") else tuple(w_d_dot),
                                    self.J, gn.kR_nm_rad, gn.kW_nm_s_rad)
        ti = self._attitude_integral(eR, eW, dt_s)
        if ti is not None:
            tau = (tau[0] + ti[0], tau[1] + ti[1], tau[2] + ti[2])
        # rates output: the rate at which the PD part of eq. 16 vanishes, W = R^T R_d W_d - kR/kW e_R
        rate_cmd = [a[i] - gn.kR_nm_rad[i] / gn.kW_nm_s_rad[i] * eR[i] for i in range(3)]
        qw, qx, qy, qz = state.q_wxyz.tolist()
        dw, dx, dy, dz = q_d.tolist()
        e0 = dw * qw + dx * qx + dy * qy + dz * qz  # q_e = q_d^* (x) q, for the common figures
        e = [dw * qx - dx * qw - dy * qz + dz * qy, dw * qy + dx * qz - dy * qw - dz * qx,
             dw * qz - dx * qy + dy * qx - dz * qw]
        if e0 < 0.0:
            e0, e = -e0, [-c for c in e]
        valid = math.isfinite(F + tau[0] + tau[1] + tau[2])
        return ControlOutput(valid, F, self.curve.to_norm(F) if valid else 0.0, np.array(tau), np.array(rate_cmd),
                             np.asarray(q_d, dtype=float), e_pos_ned_m=ex, e_vel_ned_m_s=ev, e_att=np.array(e),
                             e0=e0, w_d_frd_rad_s=np.asarray(w_d, dtype=float), limits=limits)

    def _invalid(self) -> ControlOutput:
        if self.last is not None:
            from dataclasses import replace
            return replace(self.last, valid=False)
        z = np.zeros(3)
        return ControlOutput(False, 0.0, 0.0, z, z, np.array([1.0, 0.0, 0.0, 0.0]))


@dataclass(frozen=True)
class IntegralGains:
    ki_n_m: Vec3  # position integral gain on e_i = int(e_v + c1 e_x) [N/m]
    c1_1_s: float
    ki_sat_n: float  # |ki e_i| <= this per axis [N] (the paper's sat_sigma)
    kI_nm_rad: Vec3  # attitude integral gain on e_I = int(e_W + c2 e_R) [N m/rad]
    c2_1_s: float
    kI_sat_nm: float  # |kI e_I| <= this per axis [N m] (beyond the paper)

    @classmethod
    def for_vehicle(cls, cfg: Config, g: GeometricGains) -> "IntegralGains":
        """Defaults scaled like the PD gains: ki = kx / 2 and c1 = wn_pos / 2, which puts the
        slowest closed-loop pole at 0.2 wn_pos (s^3 + 1.4 wn s^2 + 1.5 wn^2 s + 0.25 wn^3 for
        Lee's zeta = 0.7), |ki e_i| <= 0.5 m g (up to a 50 % weight or force error); kI = kR / 5,
        c2 = wn_att / 2, |kI e_I| <= kR 0.1 rad. ``baselines.geometric.*`` overrides each."""
        b = cfg.baselines.geometric
        m = cfg.vehicle.mass_kg
        wp = math.sqrt(g.kx_n_m[0] / m)
        wa = math.sqrt(g.kR_nm_rad[0] / cfg.vehicle.inertia_kg_m2[0])
        ki = tuple(float(x) for x in b.ki_n_m) if b.ki_n_m is not None else tuple(0.5 * k for k in g.kx_n_m)
        kI = (tuple(float(x) for x in b.kI_nm_rad) if b.kI_nm_rad is not None
              else tuple(0.2 * k for k in g.kR_nm_rad))
        return cls(ki, b.c1_1_s if b.c1_1_s is not None else 0.5 * wp,
                   b.ki_sat_n if b.ki_sat_n is not None else 0.5 * m * cfg.gravity_m_s2,
                   kI, b.c2_1_s if b.c2_1_s is not None else 0.5 * wa,
                   b.kI_sat_nm if b.kI_sat_nm is not None else 0.1 * min(g.kR_nm_rad))


class GeometricIntegral(GeometricSE3):
    """Geometric nonlinear PID on SE(3): F. Goodarzi, D. Lee, T. Lee, "Geometric nonlinear
    PID control of a quadrotor UAV on SE(3)", European Control Conference 2013
    (arXiv:1304.6765). Lee et al.'s controller above with the paper's two integral terms:

    - position (the paper's position controller, Section IV): e_i = int_0^t (e_v + c1 e_x) dt
      and A = -kx e_x - kv e_v - ki sat_sigma(e_i) - m g e3 + m x_d_ddot, i.e. f_des = -A
      gains + ki sat(e_i); sat_sigma bounds the integral's force (here |ki e_i| <= ki_sat_n);
    - attitude (the paper's attitude controller, Section III): e_I = int_0^t (e_W + c2 e_R) dt
      and M = (Lee's eq. 16) - kI e_I. (The paper writes the feed-forward as
      (R^T R_d W_d)^ J R^T R_d W_d + J R^T R_d W_d_dot; we keep Lee's eq. 16 form, which is
      the same up to the W x J W arrangement, so that the two rows differ only by the
      integrals.)

    The integral of e_v + c1 e_x (not of e_x alone) is the paper's choice: its Lyapunov
    proof needs it, and the e_v part adds ki to the proportional gain. Beyond the paper: the
    attitude integral is bounded (|kI e_I| <= kI_sat_nm) like the position one, and neither
    integrates while the position loop's tilt or thrust limit holds (anti-windup; the paper
    has no limits). Left out: the paper's estimate of the uncertainty bound and its proof's
    gain conditions (the gains here are scaled, ``IntegralGains.for_vehicle``). Equation
    numbers are not cited: the structure is the paper's, the numbering was not checked."""

    name = "geometric_integral"

    def __init__(self, cfg: Config, gains: GeometricGains | None = None, integral: IntegralGains | None = None):
        super().__init__(cfg, gains)
        self.integral_gains = integral or IntegralGains.for_vehicle(cfg, self.gains)

    def reset(self) -> None:
        super().reset()
        self.e_i = [0.0, 0.0, 0.0]  # position integral [m]
        self.e_I = [0.0, 0.0, 0.0]  # attitude integral [rad]

    def _position_integral(self, ex, ev, dt_s: float):
        ig = self.integral_gains
        if dt_s > 0.0 and not self._clamped:  # the previous step's limits (anti-windup)
            for i in range(3):
                e = self.e_i[i] + (ev[i] + ig.c1_1_s * ex[i]) * dt_s
                k = ig.ki_n_m[i]
                lim = ig.ki_sat_n / k if k > 0.0 else 0.0
                self.e_i[i] = max(-lim, min(lim, e))
        return [ig.ki_n_m[i] * self.e_i[i] for i in range(3)]

    def _attitude_integral(self, eR, eW, dt_s: float):
        ig = self.integral_gains
        if dt_s > 0.0 and not self._clamped:
            for i in range(3):
                e = self.e_I[i] + (eW[i] + ig.c2_1_s * eR[i]) * dt_s
                k = ig.kI_nm_rad[i]
                lim = ig.kI_sat_nm / k if k > 0.0 else 0.0
                self.e_I[i] = max(-lim, min(lim, e))
        return [-ig.kI_nm_rad[i] * self.e_I[i] for i in range(3)]

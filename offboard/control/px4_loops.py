"""PX4-style cascade pieces: attitude P, rate PID, position/velocity PID (pure, no I/O).

Structure follows PX4-Autopilot's multicopter controllers:

- ``AttitudeP``: ``mc_att_control/AttitudeControl`` (D. Brescianini, M. Hehn, R. D'Andrea,
  "Nonlinear quadrocopter attitude control", ETH Zurich 2013): the reduced attitude (thrust
  axis) is corrected first, the yaw is then mixed in with weight ``MC_YAW_WEIGHT``;
  ``rate_sp = P * 2 vec(q_e)`` plus the yaw-rate feed-forward about the world z axis.
- ``RatePID``: ``mc_rate_control/RateControl``: P and I on the rate error, D on the measured
  angular acceleration (not on the error, so a setpoint step gives no kick), feed-forward on
  the setpoint, integrator limit ``MC_RR_INT_LIM`` etc., and anti-windup: no integration in
  the direction in which the output (or the mixer downstream) is saturated; PX4 also fades
  the integration for large errors, ``i_factor = 1 - (e / 400 deg/s)^2``.
- ``PositionVelocityPID``: ``mc_pos_control/PositionControl/PositionControl.cpp`` (v1.14):
  P on position -> velocity setpoint (limited), PID on velocity -> acceleration setpoint
  with the D term on the measured acceleration (MulticopterPositionControl.cpp's
  ``_vel_*_deriv``, a BlockDerivative low-passed at ``MPC_VELD_LP``), then the thrust vector
  from the hover thrust (``MPC_THR_HOVER``), tilt limit (``MPC_TILTMAX_AIR``), thrust
  limits with vertical priority keeping ``MPC_THR_XY_MARG`` for the horizontal; vertical
  anti-windup stops integrating while the thrust is saturated in that direction, horizontal
  tracking anti-windup unwinds what the limits took away.
  A NaN component of a setpoint means "not set" (PX4 convention): a NaN position axis is
  velocity-controlled only.

Default gains are PX4's parameter defaults. Checked against PX4-Autopilot main's
``mc_rate_control_params.yaml`` (MC_ROLLRATE_P 0.15, MC_ROLLRATE_I 0.2, MC_RR_INT_LIM 0.3,
MC_ROLLRATE_D 0.003); the attitude, yaw-rate and MPC_*_ACC values are from memory of
PX4 >= 1.13 parameter files (see each constant).

Rate-gain scaling to the vehicle. PX4's rate loop outputs a *normalized* torque in -1..1,
i.e. a fraction of the airframe's control authority, and its defaults are tuned on
~0.5 m-class quadrotors (x500-like: J ~ 0.03 kg m^2, full roll authority ~ 2.4 N m, so a
normalized torque of 1 gives ~80 rad/s^2; yaw authority ~ 0.45 N m on J_z ~ 0.04 -> ~12
rad/s^2). We keep PX4's closed-loop rate dynamics instead of its normalized units: a gain
``K`` (normalized torque per rad/s) becomes an angular-acceleration gain
``K * ALPHA_REF`` [rad/s^2 per rad/s] and the torque is ``tau = J (K ALPHA_REF e)``.
With J diagonal this gives the same rate bandwidth on every airframe (1/s: roll
0.15 * 80 = 12, yaw 0.2 * 12 = 2.4); the torque is then clamped to the vehicle's own
authority ``torque_max_nm``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from offboard.core.geometry import q_conj, q_mul, q_to_rot, rot_to_q

Vec3 = tuple[float, float, float]

# Reference authority of the airframe PX4's defaults are tuned for (module docstring).
ALPHA_REF_RAD_S2: Vec3 = (80.0, 80.0, 12.0)  # angular acceleration per unit normalized torque

# PX4 parameter defaults (units in brackets).
MC_ROLL_P = 6.5  # [1/s]
MC_PITCH_P = 6.5  # [1/s]
MC_YAW_P = 2.8  # [1/s]
MC_YAW_WEIGHT = 0.4  # [-] yaw weight of the attitude error (PX4 >= 1.12)
MC_ROLLRATE_MAX_DEG = 220.0  # [deg/s]
MC_PITCHRATE_MAX_DEG = 220.0  # [deg/s]
MC_YAWRATE_MAX_DEG = 200.0  # [deg/s]
MC_ROLLRATE_P, MC_ROLLRATE_I, MC_ROLLRATE_D = 0.15, 0.2, 0.003  # [normalized torque per rad/s, .../rad, ...s/rad]
MC_PITCHRATE_P, MC_PITCHRATE_I, MC_PITCHRATE_D = 0.15, 0.2, 0.003
MC_YAWRATE_P, MC_YAWRATE_I, MC_YAWRATE_D = 0.2, 0.1, 0.0
MC_RR_INT_LIM = MC_PR_INT_LIM = MC_YR_INT_LIM = 0.3  # [normalized torque]
MPC_XY_P = 0.95  # [1/s]
MPC_Z_P = 1.0  # [1/s]
MPC_XY_VEL_P_ACC, MPC_XY_VEL_I_ACC, MPC_XY_VEL_D_ACC = 1.8, 0.4, 0.2  # [1/s, 1/s^2, -]
MPC_Z_VEL_P_ACC, MPC_Z_VEL_I_ACC, MPC_Z_VEL_D_ACC = 4.0, 2.0, 0.0
MPC_XY_VEL_MAX = 12.0  # [m/s]
MPC_Z_VEL_MAX_UP = 3.0  # [m/s]
MPC_Z_VEL_MAX_DN = 1.5  # [m/s]
MPC_TILTMAX_AIR_DEG = 45.0  # [deg]
MPC_THR_MIN = 0.12  # [normalized] lowest collective thrust in flight
MPC_THR_MAX = 1.0  # [normalized]
MPC_THR_XY_MARG = 0.3  # [normalized] horizontal thrust margin under vertical priority
MPC_VELD_LP_HZ = 5.0  # [Hz] low-pass of the velocity derivative (D term of the velocity loop)

_RATE_I_FADE_RAD_S = math.radians(400.0)  # PX4 RateControl: integration fades out at this error


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _canonical(q: np.ndarray) -> np.ndarray:
    return -q if q[0] < 0.0 else q


# =========================================================================================
# Attitude
# =========================================================================================

@dataclass(frozen=True)
class AttitudeGains:
    p_rad_s: Vec3 = (MC_ROLL_P, MC_PITCH_P, MC_YAW_P)  # [1/s]
    yaw_weight: float = MC_YAW_WEIGHT
    rate_max_rad_s: Vec3 = (math.radians(MC_ROLLRATE_MAX_DEG), math.radians(MC_PITCHRATE_MAX_DEG),
                            math.radians(MC_YAWRATE_MAX_DEG))

    def __post_init__(self) -> None:
        if not 0.0 <= self.yaw_weight <= 1.0:
            raise ValueError("yaw_weight: must be in [0, 1]")
        if min(self.p_rad_s) < 0.0 or min(self.rate_max_rad_s) <= 0.0:
            raise ValueError("p_rad_s, rate_max_rad_s: must be positive")


class AttitudeP:
    """Quaternion attitude P (Brescianini et al. 2013, as PX4 AttitudeControl).

    ``update(q, q_sp, yaw_rate_ff)`` -> body rate setpoint FRD [rad/s], or None when an input
    is not finite. Stateless (``reset()`` exists for the common interface)."""

    def __init__(self, gains: AttitudeGains = AttitudeGains()):
        self.gains = gains
        p = np.array(gains.p_rad_s, dtype=float)
        # PX4 compensates the yaw weight so that the yaw loop keeps MC_YAW_P.
        if gains.yaw_weight > 1e-4:
            p[2] = p[2] / gains.yaw_weight
        self._p = p
        self._rate_max = np.array(gains.rate_max_rad_s, dtype=float)

    def reset(self) -> None:
        pass

    def update(self, q_wxyz: np.ndarray, q_sp_wxyz: np.ndarray, yaw_rate_ff_rad_s: float = 0.0) -> Optional[np.ndarray]:
        q = np.asarray(q_wxyz, dtype=float)
        qd = np.asarray(q_sp_wxyz, dtype=float)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and math.isfinite(yaw_rate_ff_rad_s)):
            return None
        q = q / np.linalg.norm(q)
        qd = qd / np.linalg.norm(qd)
        e_z = q_to_rot(q)[:, 2]  # current thrust axis (body z) in NED
        e_z_d = q_to_rot(qd)[:, 2]  # desired thrust axis
        # Reduced attitude: the shortest rotation taking e_z to e_z_d, applied to q.
        c = float(np.dot(e_z, e_z_d))
        axis = np.cross(e_z, e_z_d)
        if c > -1.0 + 1e-6:
            qr = np.array([1.0 + c, axis[0], axis[1], axis[2]])
            qr = qr / np.linalg.norm(qr)
        else:  # opposite axes: the shortest rotation is not unique; take the full attitude
            qr = q_mul(qd, q_conj(q))
        qd_red = q_mul(qr, q)
        # Mix the yaw back in with its weight: q_mix is a pure rotation about body z.
        q_mix = _canonical(q_mul(q_conj(qd_red), qd))
        w = self.gains.yaw_weight
        a = math.acos(_clamp(q_mix[0], -1.0, 1.0))
        b = math.asin(_clamp(q_mix[3], -1.0, 1.0))
        qd_mixed = q_mul(qd_red, np.array([math.cos(w * a), 0.0, 0.0, math.sin(w * b)]))
        q_e = _canonical(q_mul(q_conj(q), qd_mixed))
        rate_sp = 2.0 * q_e[1:] * self._p
        # Yaw-rate feed-forward about world z, expressed in the body frame: R^T e3.
        rate_sp = rate_sp + q_to_rot(q)[2, :] * yaw_rate_ff_rad_s
        return np.clip(rate_sp, -self._rate_max, self._rate_max)


# =========================================================================================
# Rates
# =========================================================================================

@dataclass(frozen=True)
class RateGains:
    """PX4 rate gains in its normalized-torque units; the inertia scaling is applied by
    ``RatePID`` (module docstring)."""

    p: Vec3 = (MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P)
    i: Vec3 = (MC_ROLLRATE_I, MC_PITCHRATE_I, MC_YAWRATE_I)
    d: Vec3 = (MC_ROLLRATE_D, MC_PITCHRATE_D, MC_YAWRATE_D)
    ff: Vec3 = (0.0, 0.0, 0.0)  # MC_ROLLRATE_FF ... (default 0)
    int_lim: Vec3 = (MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM)
    alpha_ref_rad_s2: Vec3 = ALPHA_REF_RAD_S2

    def __post_init__(self) -> None:
        for name in ("p", "i", "d", "ff", "int_lim"):
            if min(getattr(self, name)) < 0.0:
                raise ValueError(f"{name}: must be >= 0")
        if min(self.alpha_ref_rad_s2) <= 0.0:
            raise ValueError("alpha_ref_rad_s2: must be > 0")


@dataclass(frozen=True)
class RateOutput:
    valid: bool
    torque_frd_nm: np.ndarray
    saturated: np.ndarray  # per axis, the output clamp was hit
    integral: np.ndarray  # normalized units (PX4's)


class RatePID:
    """Body-rate PID, PX4 RateControl structure, output scaled to torque by J * ALPHA_REF.

    ``update(rate, rate_sp, ang_acc, dt, sat_pos, sat_neg)``: ``ang_acc`` is the measured
    angular acceleration (D term acts on it); ``sat_pos``/``sat_neg`` (per axis, from the
    mixer of the previous step) block integration in that direction."""

    def __init__(self, inertia_kg_m2: Vec3, torque_max_nm: Vec3, gains: RateGains = RateGains()):
        self.gains = gains
        self._scale = np.asarray(inertia_kg_m2, dtype=float) * np.asarray(gains.alpha_ref_rad_s2, dtype=float)
        self._p = np.asarray(gains.p, dtype=float)
        self._i = np.asarray(gains.i, dtype=float)
        self._d = np.asarray(gains.d, dtype=float)
        self._ff = np.asarray(gains.ff, dtype=float)
        self._lim = np.asarray(gains.int_lim, dtype=float)
        self.torque_max = np.asarray(torque_max_nm, dtype=float)
        self.integral = np.zeros(3)

    def reset(self) -> None:
        self.integral = np.zeros(3)

    def update(self, rate_frd_rad_s, rate_sp_frd_rad_s, ang_acc_frd_rad_s2, dt_s: float,
               sat_pos=(False, False, False), sat_neg=(False, False, False)) -> RateOutput:
        w = np.asarray(rate_frd_rad_s, dtype=float)
        w_sp = np.asarray(rate_sp_frd_rad_s, dtype=float)
        dw = np.asarray(ang_acc_frd_rad_s2, dtype=float)
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(w_sp)) and np.all(np.isfinite(dw))
                and math.isfinite(dt_s) and dt_s >= 0.0):
            return RateOutput(False, np.zeros(3), np.zeros(3, dtype=bool), self.integral.copy())
        e = w_sp - w
        u_norm = self._p * e + self.integral - self._d * dw + self._ff * w_sp
        torque = u_norm * self._scale
        clamped = np.clip(torque, -self.torque_max, self.torque_max)
        sat_hi = (torque >= self.torque_max) | np.asarray(sat_pos, dtype=bool)
        sat_lo = (torque <= -self.torque_max) | np.asarray(sat_neg, dtype=bool)
        # Anti-windup: no integration towards a saturated side; fade for large errors.
        for k in range(3):
            ek = e[k]
            if (ek > 0.0 and sat_hi[k]) or (ek < 0.0 and sat_lo[k]):
                continue
            fade = max(0.0, 1.0 - (ek / _RATE_I_FADE_RAD_S) ** 2)
            self.integral[k] = _clamp(self.integral[k] + fade * self._i[k] * ek * dt_s, -self._lim[k], self._lim[k])
        return RateOutput(True, clamped, sat_hi | sat_lo, self.integral.copy())


# =========================================================================================
# Position and velocity
# =========================================================================================

@dataclass(frozen=True)
class PositionGains:
    pos_p: Vec3 = (MPC_XY_P, MPC_XY_P, MPC_Z_P)  # [1/s]
    vel_p: Vec3 = (MPC_XY_VEL_P_ACC, MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC)  # [1/s]
    vel_i: Vec3 = (MPC_XY_VEL_I_ACC, MPC_XY_VEL_I_ACC, MPC_Z_VEL_I_ACC)  # [1/s^2]
    vel_d: Vec3 = (MPC_XY_VEL_D_ACC, MPC_XY_VEL_D_ACC, MPC_Z_VEL_D_ACC)  # [-]
    vel_max_xy_m_s: float = MPC_XY_VEL_MAX
    vel_max_up_m_s: float = MPC_Z_VEL_MAX_UP
    vel_max_down_m_s: float = MPC_Z_VEL_MAX_DN
    tilt_max_rad: float = math.radians(MPC_TILTMAX_AIR_DEG)
    thrust_min_norm: float = MPC_THR_MIN  # as a fraction of thrust_max_n
    thrust_max_norm: float = MPC_THR_MAX
    int_lim_m_s2: float = 5.0  # |integral| bound of x and y (PX4: none, its tracking anti-windup bounds it)
    thr_xy_margin_norm: float = MPC_THR_XY_MARG  # horizontal thrust kept under vertical priority
    veld_lp_hz: float = MPC_VELD_LP_HZ  # low-pass of the measured acceleration (D term)


@dataclass(frozen=True)
class PositionOutput:
    valid: bool
    q_sp_wxyz: np.ndarray
    thrust_n: float
    acc_sp_ned_m_s2: np.ndarray
    vel_sp_ned_m_s: np.ndarray
    thrust_saturated: bool = False
    tilt_limited: bool = False


class PositionVelocityPID:
    """PX4 PositionControl structure. Thrust in newtons from the hover thrust:
    ``F = F_hover (g - a_z) / g / cos(tilt)`` along the body z axis chosen from the
    acceleration setpoint (PX4: ``collective = a_z * hover / g - hover``, divided by the
    body-z component)."""

    def __init__(self, hover_thrust_n: float, thrust_max_n: float, gravity_m_s2: float,
                 gains: PositionGains = PositionGains()):
        if not (hover_thrust_n > 0.0 and thrust_max_n > hover_thrust_n and gravity_m_s2 > 0.0):
            raise ValueError("need 0 < hover_thrust_n < thrust_max_n and gravity > 0")
        self.gains = gains
        self.hover_n = hover_thrust_n
        self.thrust_max_n = thrust_max_n
        self.g = gravity_m_s2
        self.reset()

    def reset(self) -> None:
        self.integral = np.zeros(3)  # [m/s^2]
        self._vel_prev: Optional[np.ndarray] = None
        self._acc_meas = np.zeros(3)

    def set_hover_thrust(self, hover_thrust_n: float) -> None:
        if 0.0 < hover_thrust_n < self.thrust_max_n:
            self.hover_n = hover_thrust_n

    def measured_acceleration(self, vel_ned_m_s: np.ndarray, dt_s: float) -> np.ndarray:
        """PX4 MulticopterPositionControl's ``_vel_{x,y,z}_deriv`` (a BlockDerivative with the
        MPC_VELD_LP cutoff): the finite difference of the measured velocity through a
        first-order low-pass, a = b / (1 + b) with b = 2 pi f_c dt; zero on the first step."""
        if self._vel_prev is not None and dt_s > 0.0:
            b = 2.0 * math.pi * self.gains.veld_lp_hz * dt_s
            a = b / (1.0 + b)
            self._acc_meas = self._acc_meas + a * ((vel_ned_m_s - self._vel_prev) / dt_s - self._acc_meas)
        self._vel_prev = np.array(vel_ned_m_s, dtype=float)
        return self._acc_meas

    def update(self, pos_ned_m, vel_ned_m_s, pos_sp_ned_m, vel_ff_ned_m_s, yaw_sp_rad: float, dt_s: float,
               acc_ff_ned_m_s2=(0.0, 0.0, 0.0)) -> PositionOutput:
        """NaN in ``pos_sp`` = that axis not position-controlled; NaN in ``vel_ff`` = 0.

        PX4 PositionControl::_velocityControl and _accelerationControl (PX4-Autopilot
        src/modules/mc_pos_control/PositionControl/PositionControl.cpp, v1.14):
        acc = P e_v + I - D a_meas + acc_ff (D on the filtered measured acceleration, not on
        the error); the thrust vector T = (F_hover / g) (g e3 - acc) with the tilt limit;
        vertical anti-windup (no integration towards a saturated vertical thrust); vertical
        priority: T_z is capped to leave MPC_THR_XY_MARG of horizontal thrust, then T_xy to
        what remains of the maximum; horizontal tracking anti-windup (Rundqwist 1990):
        e_v,xy -= (2 / P_xy) (acc_xy - acc_xy of the limited T); |I_z| <= g."""
        gn = self.gains
        pos = np.asarray(pos_ned_m, dtype=float)
        vel = np.asarray(vel_ned_m_s, dtype=float)
        psp = np.asarray(pos_sp_ned_m, dtype=float)
        vff = np.nan_to_num(np.asarray(vel_ff_ned_m_s, dtype=float), nan=0.0)
        aff = np.asarray(acc_ff_ned_m_s2, dtype=float)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)) and math.isfinite(yaw_sp_rad)
                and np.all(np.isfinite(aff)) and math.isfinite(dt_s)):
            return PositionOutput(False, np.array([1.0, 0, 0, 0]), 0.0, np.zeros(3), np.zeros(3))
        vel_sp = vff.copy()
        mask = np.isfinite(psp)
        vel_sp[mask] += np.asarray(gn.pos_p)[mask] * (psp[mask] - pos[mask])
        # Velocity limits: horizontal norm, and up/down separately (NED: up is -z).
        vxy = math.hypot(vel_sp[0], vel_sp[1])
        if vxy > gn.vel_max_xy_m_s:
            vel_sp[:2] *= gn.vel_max_xy_m_s / vxy
        vel_sp[2] = _clamp(vel_sp[2], -gn.vel_max_up_m_s, gn.vel_max_down_m_s)
        e_v = vel_sp - vel
        acc_meas = self.measured_acceleration(vel, dt_s)
        acc = np.asarray(gn.vel_p) * e_v + self.integral - np.asarray(gn.vel_d) * acc_meas + aff
        # a = g e3 - (F/m) b3, so the body z axis b3 points along g e3 - a (tilt limited).
        # (PX4 takes the direction of (-a_x, -a_y, g) and divides the thrust by its z part,
        # which scales the horizontal acceleration by (g - a_z) / g; here it is exact.)
        f_dir = np.array([-acc[0], -acc[1], self.g - acc[2]])
        tilt_limited = False
        if f_dir[2] < 1e-3:
            f_dir[2] = 1e-3
        h = math.hypot(f_dir[0], f_dir[1])
        if h > f_dir[2] * math.tan(gn.tilt_max_rad):
            f_dir[0] *= f_dir[2] * math.tan(gn.tilt_max_rad) / h
            f_dir[1] *= f_dir[2] * math.tan(gn.tilt_max_rad) / h
            tilt_limited = True
        k = self.hover_n / self.g
        T = k * f_dir  # thrust vector [N], along body z (down) in NED, magnitude = thrust
        t_lo, t_hi = gn.thrust_min_norm * self.thrust_max_n, gn.thrust_max_norm * self.thrust_max_n
        # collective at least the minimum (PX4: min(collective, -THR_MIN) along body z)
        nT = float(np.linalg.norm(T))
        if nT < t_lo:
            T = T * (t_lo / nT)
        sat_dn = T[2] <= t_lo
        sat_up = T[2] >= t_hi
        # vertical anti-windup: e_v z > 0 asks for less thrust, < 0 for more
        if (sat_dn and e_v[2] >= 0.0) or (sat_up and e_v[2] <= 0.0):
            e_v = e_v.copy()
            e_v[2] = 0.0
        # vertical priority with a horizontal margin (MPC_THR_XY_MARG)
        t_xy = math.hypot(T[0], T[1])
        margin = min(t_xy, gn.thr_xy_margin_norm * self.thrust_max_n)
        tz_max = math.sqrt(max(t_hi * t_hi - margin * margin, 0.0))
        if T[2] > tz_max:
            T[2] = tz_max
            sat_up = True
        txy_max = math.sqrt(max(t_hi * t_hi - T[2] * T[2], 0.0))
        xy_limited = t_xy > txy_max
        if xy_limited:
            T[:2] *= txy_max / t_xy
        # horizontal tracking anti-windup: the integrator unwinds what the limits took away
        acc_xy_lim = -T[:2] / k
        arw = 2.0 / gn.vel_p[0]
        e_i = e_v.copy()
        e_i[:2] = e_v[:2] - arw * (acc[:2] - acc_xy_lim)
        if dt_s > 0.0:
            self.integral = self.integral + np.asarray(gn.vel_i) * e_i * dt_s
            self.integral[2] = _clamp(self.integral[2], -self.g, self.g)
            self.integral[:2] = np.clip(self.integral[:2], -gn.int_lim_m_s2, gn.int_lim_m_s2)
        thrust = float(np.linalg.norm(T))
        body_z = T / thrust
        q_sp = attitude_from_body_z(body_z, yaw_sp_rad)
        return PositionOutput(True, q_sp, thrust, acc, vel_sp, bool(sat_up or sat_dn or xy_limited),
                              tilt_limited)

    def climb_rate_thrust(self, vel_down_m_s: float, vel_down_sp_m_s: float, q_wxyz, dt_s: float) -> float:
        """Vertical velocity loop alone (ArduCopter's climb-rate thrust in GUIDED): the
        thrust [N] along the current body z that gives the z acceleration of the PID."""
        gn = self.gains
        vz_sp = _clamp(vel_down_sp_m_s, -gn.vel_max_up_m_s, gn.vel_max_down_m_s)
        e = vz_sp - vel_down_m_s
        acc_z = gn.vel_p[2] * e + self.integral[2]
        b3z = float(q_to_rot(np.asarray(q_wxyz, dtype=float))[2, 2])
        thrust = self.hover_n * (self.g - acc_z) / self.g / max(b3z, 0.3)
        t_lo, t_hi = gn.thrust_min_norm * self.thrust_max_n, gn.thrust_max_norm * self.thrust_max_n
        sat_up, sat_dn = thrust >= t_hi, thrust <= t_lo
        if dt_s > 0.0 and not ((sat_up and e < 0.0) or (sat_dn and e > 0.0)):
            self.integral[2] = _clamp(self.integral[2] + gn.vel_i[2] * e * dt_s, -gn.int_lim_m_s2, gn.int_lim_m_s2)
        return _clamp(thrust, t_lo, t_hi)


def attitude_from_body_z(body_z_ned: np.ndarray, yaw_rad: float) -> np.ndarray:
    """PX4 ``bodyzToAttitude``: the attitude with body z along ``body_z`` and heading yaw."""
    z = np.asarray(body_z_ned, dtype=float)
    z = z / np.linalg.norm(z)
    y_c = np.array([-math.sin(yaw_rad), math.cos(yaw_rad), 0.0])
    x = np.cross(y_c, z)
    if np.linalg.norm(x) < 1e-6:  # thrust axis horizontal: any heading
        x = np.array([1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return _canonical(rot_to_q(np.column_stack((x, y, z))))


def torque_max_nm(alloc_matrix: np.ndarray, rotor_speed_min_rad_s: float, rotor_speed_max_rad_s: float) -> np.ndarray:
    """Per-axis torque authority [N m]: half of the span sum_j |A_ij| (w_max^2 - w_min^2),
    i.e. the torque reachable about a mid-range thrust."""
    span = rotor_speed_max_rad_s**2 - rotor_speed_min_rad_s**2
    return 0.5 * np.abs(np.asarray(alloc_matrix)[1:4]).sum(axis=1) * span


__all__ = [
    "ALPHA_REF_RAD_S2", "AttitudeGains", "AttitudeP", "RateGains", "RateOutput", "RatePID",
    "PositionGains", "PositionOutput", "PositionVelocityPID", "attitude_from_body_z", "torque_max_nm",
]

"""Incremental nonlinear dynamic inversion (INDI) with differential-flatness feed-forward: a
baseline of compare, with the interface of ``offboard.control.baselines.geometric.GeometricSE3``. Pure,
Python floats in the step; no I/O, no clock (time comes in as ``dt_s``).

References:

- E. J. J. Smeur, Q. P. Chu, G. C. H. E. de Croon, "Adaptive incremental nonlinear dynamic
  inversion for attitude control of micro air vehicles", Journal of Guidance, Control, and
  Dynamics 39(3), 2016: the inner loop, an increment on the actuators' current output
  computed from the filtered angular acceleration, with the actuator estimate passed through
  the same filter as the gyro derivative so the two are synchronised (the adaptive part of
  that paper, online estimation of the control effectiveness, is not here).
- E. Tal, S. Karaman, "Accurate tracking of aggressive quadrotor trajectories using
  incremental nonlinear dynamic inversion and differential flatness", IEEE Transactions on
  Control Systems Technology 29(3), 2021: the structure of the whole controller, a PD (+I)
  position loop on the flat outputs with the reference acceleration as feed-forward, an
  incremental law on the thrust vector from the filtered acceleration, a tilt-prioritised
  attitude loop and the jerk (and snap) of the reference mapped to body-rate (and angular
  acceleration) feed-forward.

The law, NED world and FRD body (Lee's convention: m a = m g e3 - T + D with T = f R e3 the
thrust vector, f the collective thrust):

    e_p = p - p_ref,  e_v = v - v_ref
    a_cmd = a_ref - Kp e_p - Kd e_v - Ki int(e_p)           (Ki = 0 by default)
    T_cmd = T_f + m (a_f - a_cmd)          (outer INDI; ``outer_indi: false``: m (g e3 - a_cmd))
    b3_d = T_cmd / |T_cmd| (tilt-limited), f = T_cmd . R e3, R_d from b3_d and the heading
    q_e = q^* (x) q_d = q_xy (x) q_z            (tilt first, then yaw: Brescianini & D'Andrea)
    w_sp = 2 k_xy vec(q_xy) + 2 k_z vec(q_z) (bounded) + R^T R_d w_ff
    alpha_cmd = K_w (w_sp - w) + R^T R_d w_ff_dot - w x R^T R_d w_ff
    tau = tau_f + J (alpha_cmd - w_dot_f)                   (inner INDI)

where a_f and w_dot_f are the derivatives of the measured velocity and rate through
second-order Butterworth low-passes (``accel_filter_hz``, ``filter_hz``), and T_f and tau_f
are the controller's own estimate of what the rotors produce (the state has no rotor
speeds): its previous commands, as the vehicle's mixer can make them (``Mixer.allocate`` on
the vehicle's rotor limits, with ``sim.motors``; else as clamped here), through a
first-order motor model with the vehicle's ``motor_time_constant_s``, averaged over each
control interval like the finite difference of the measurement, then through the SAME
Butterworth filter as the measurement. (Without the mixer step a saturated command is
taken for made: the estimate then runs ahead of the rotors and the increment winds up; on
the paper scenario the vehicle tumbled within a second and crashed, measured.)
With an exact model the increments cancel everything but the disturbance: the response of
the angular acceleration to alpha_cmd is the motor lag alone, and an unmodelled torque or
force (mass, inertia, wind, rotor loss) is rejected at the filters' bandwidth without an
integrator. The cut-offs are held at a quarter of the loop rate at most.

Feed-forward: with the reference's jerk (and snap), Omega_d and its derivative come from the
flatness of the thrust direction (b3_dot = (T_dot - b3 (b3 . T_dot)) / |T| with T_dot =
-m j_ref; Omega_x = -b2 . b3_dot, Omega_y = b1 . b3_dot and their derivatives from b3_ddot,
T_ddot = -m s_ref, exact for the reference part of T). The yaw part is the heading rate
about the body z axis, psi_dot (e3 . b3_d) and psi_ddot (e3 . b3_d): the exact Omega_z of
R_d's heading construction adds the turn that tilting at a fixed heading makes, and on the
paper's vehicle (0.19 rad/s^2 of yaw authority) asking for it and its derivative saturated
the rotors 80 % of the time in ``figure8_aggressive`` against 10 % without (measured).
Without a jerk, from q_d through the second-order filter of the cascade
(``DesiredRateFilter``, CONTROL.md D12), as in the geometric baseline.

Gains left None are scaled to the vehicle (``IndiGains.for_vehicle``): the rate gain from
the motor bandwidth, K_w = 1 / (4 zeta^2 tau_eff) with zeta = 0.7 and tau_eff =
motor_time_constant_s + one control period (the angular acceleration follows alpha_cmd
through the motor lag, so K_w sets the rate loop's damping), but no more than
alpha_max / 0.1 rad/s per axis, alpha_max the rotors' angular-acceleration authority
(``px4.torque_max_nm`` / J), so that gyro noise does not saturate a weak axis; the attitude
gain k = min(K_w / 4, sqrt(0.5 alpha_max / 0.5 rad)) per axis, its rate bounded by
sqrt(2 (0.5 alpha_max) angle), the rate from which half the authority stops the error
(``tilt_prioritised_rate``); the position natural frequency a quarter of the roll attitude
loop's, sqrt(K_w k), critically damped. On the paper's 3 kg vehicle at 250 Hz: K_w
21 1/s (roll, pitch) and 1.9 1/s (yaw), k 4.1 1/s (roll, pitch) and 0.44 1/s (yaw),
Kp 5.5 1/s^2, Kd 4.7 1/s. The filters default to 10 Hz (angular) and 3 Hz (position
loop): with the exact model the cut-offs set only how fast a disturbance is estimated, and
lower ones keep the gyro and velocity noise off the rotors. Each gain can be set in
``baselines.indi.*`` and each is multiplied by its ``*_scale`` (what ``offboard tune``
searches, with the two cut-offs).

Beyond the references (documented choices, shared with the other rows so that the comparison
is about the laws): the tilt of T_cmd is limited to ``position.tilt_max_deg`` keeping its
vertical part, f to [thrust_min, thrust_max], the torque per axis to the rotors' authority
(what the mixer makes of the clamped values is what the actuator estimate integrates, so
neither increment winds up against a limit), the attitude P's rate by a braking bound, and
the integral stops while a limit held. Left out: the adaptive
control-effectiveness estimation of Smeur et al., Tal & Karaman's rotor-speed measurement
(the actuator state is modelled from the commands) and their accelerometer (the acceleration
is the filtered derivative of the velocity), and their drag model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from offboard.control.baselines.geometric import quat_to_rot, rot_to_quat, setup_thrust_vector_tracker
from offboard.control.px4_loops import torque_max_nm
from offboard.core.allocation import Mixer, allocation_matrix
from offboard.core.params import Config
from offboard.core.types import ControlOutput, Limits, Reference, VehicleState

Vec3 = tuple[float, float, float]

RATE_ZETA = 0.7  # damping of the rate loop through the motor lag
RATE_ERR_REF_RAD_S = 0.1  # the rate gain's angular acceleration for this rate error fits the authority
ALPHA_MARGIN = 0.5  # share of the angular-acceleration authority the attitude P may ask for
ERR_REF_RAD = 0.5  # the attitude P's rate saturates at this error
POS_WN_RATIO = 0.25  # position natural frequency / roll attitude natural frequency
POS_ZETA = 1.0
FILTER_MAX_FRACTION = 0.25  # filter cut-off <= this fraction of the loop rate


# --- filters and the actuator model ----------------------------------------------------------

def butterworth2_coefficients(cutoff_hz: float, dt_s: float) -> tuple[float, float, float, float, float]:
    """(b0, b1, b2, a1, a2) of the discrete second-order Butterworth low-pass at ``cutoff_hz``
    for the sample period ``dt_s``: the bilinear transform with the cut-off prewarped (what
    ``scipy.signal.butter(2, cutoff_hz, fs=1 / dt_s)`` returns, with a0 = 1)."""
    k = math.tan(math.pi * cutoff_hz * dt_s)
    k2 = k * k
    s2k = math.sqrt(2.0) * k
    n = 1.0 / (1.0 + s2k + k2)
    b0 = k2 * n
    return b0, 2.0 * b0, b0, 2.0 * (k2 - 1.0) * n, (1.0 - s2k + k2) * n


class Butterworth2:
    """Second-order Butterworth low-pass on ``n`` channels (direct form II transposed).
    ``reset(x0)`` starts it in steady state at the input x0 (None: at rest at zero, the
    ``scipy.signal.lfilter`` start)."""

    def __init__(self, n: int, cutoff_hz: float):
        self.n = n
        self.cutoff_hz = cutoff_hz
        self._dt = None
        self._c = (1.0, 0.0, 0.0, 0.0, 0.0)
        self.reset()

    def reset(self, x0=None) -> None:
        self.s1 = [0.0] * self.n
        self.s2 = [0.0] * self.n
        self._x0 = None if x0 is None else [float(x) for x in x0]
        self.y = [0.0] * self.n if x0 is None else list(self._x0)

    def coefficients(self, dt_s: float):
        """The coefficients for the period ``dt_s``, the cut-off held at a quarter of 1 / dt_s."""
        if dt_s != self._dt:
            fc = min(self.cutoff_hz, FILTER_MAX_FRACTION / dt_s)
            self._c = butterworth2_coefficients(fc, dt_s)
            self._dt = dt_s
        if self._x0 is not None:  # steady state at x0 for these coefficients
            b0, b1, b2, a1, a2 = self._c
            self.s1 = [x * (1.0 - b0) for x in self._x0]
            self.s2 = [x * (b2 - a2) for x in self._x0]
            self._x0 = None
        return self._c

    def step(self, x, dt_s: float) -> list:
        b0, b1, b2, a1, a2 = self.coefficients(dt_s)
        s1, s2 = self.s1, self.s2
        y = []
        for i in range(self.n):
            xi = x[i]
            yi = b0 * xi + s1[i]
            s1[i] = b1 * xi - a1 * yi + s2[i]
            s2[i] = b2 * xi - a2 * yi
            y.append(yi)
        self.y = y
        return y


class MotorModel:
    """First-order lag y' = (u - y) / tau on ``n`` channels, integrated exactly for u held
    over each step (the zero-order hold of the controller's output). ``advance(u, dt)``
    returns the mean of y over the step (what a finite difference of the measured rate or
    velocity over the same step sees) and leaves the state at the step's end."""

    def __init__(self, n: int, tau_s: float):
        self.n = n
        self.tau_s = tau_s
        self._dt = None
        self._e = 0.0
        self._m = 1.0
        self.y = [0.0] * n

    def reset(self, y0) -> None:
        self.y = [float(v) for v in y0]

    def _factors(self, dt_s: float):
        if dt_s != self._dt:
            if self.tau_s > 0.0:
                r = dt_s / self.tau_s
                self._e = math.exp(-r)
                self._m = -math.expm1(-r) / r  # (1 - e^-r) / r: the mean's share of y0 - u
            else:
                self._e, self._m = 0.0, 0.0
            self._dt = dt_s
        return self._e, self._m

    def advance(self, u, dt_s: float) -> list:
        e, m = self._factors(dt_s)
        y = self.y
        mean = []
        for i in range(self.n):
            d = y[i] - u[i]
            mean.append(u[i] + d * m)
            y[i] = u[i] + d * e
        return mean


# --- gains -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class IndiGains:
    pos_p_1_s2: Vec3
    pos_d_1_s: Vec3
    pos_i_1_s3: Vec3
    pos_i_max_m_s2: float
    att_p_1_s: Vec3
    rate_p_1_s: Vec3
    rate_max_rad_s: Vec3
    alpha_brake_rad_s2: Vec3
    filter_hz: float
    accel_filter_hz: float
    outer_indi: bool
    torque_max_nm: Vec3
    tilt_max_rad: float
    thrust_min_n: float
    thrust_max_n: float
    motor_time_constant_s: float

    @classmethod
    def for_vehicle(cls, cfg: Config, thrust_max_n: float) -> "IndiGains":
        """The gains of ``baselines.indi``, those left None scaled to the vehicle (module
        docstring; each derived from the ones before it as given or derived, before their
        factors), then each times its ``*_scale`` factor, so that the factors are independent."""
        v, b = cfg.vehicle, cfg.baselines.indi
        J = v.inertia_kg_m2
        tmax = torque_max_nm(allocation_matrix(v), v.rotor_speed_min_rad_s, v.rotor_speed_max_rad_s)
        alpha = [float(tmax[i]) / J[i] for i in range(3)]
        tau_eff = v.motor_time_constant_s + 1.0 / cfg.controller.rate_hz
        kw = 1.0 / (4.0 * RATE_ZETA * RATE_ZETA * tau_eff)

        def given_or(given, derived):
            return tuple(float(x) for x in (given if given is not None else derived))

        # the gains before their factors, each derived from the unscaled ones before it
        rate_p = given_or(b.rate_p_1_s, tuple(min(kw, alpha[i] / RATE_ERR_REF_RAD_S) for i in range(3)))
        att_p = given_or(b.att_p_1_s, tuple(min(rate_p[i] / 4.0, math.sqrt(ALPHA_MARGIN * alpha[i] / ERR_REF_RAD))
                                            for i in range(3)))
        wp = POS_WN_RATIO * math.sqrt(rate_p[0] * att_p[0])
        pos_p = given_or(b.pos_p_1_s2, (wp * wp,) * 3)
        pos_d = given_or(b.pos_d_1_s, (2.0 * POS_ZETA * wp,) * 3)
        rate_max = tuple(float(x) for x in b.rate_max_rad_s) if b.rate_max_rad_s is not None else (math.inf,) * 3

        def vec(v, scale):
            return tuple(scale * x for x in v)

        return cls(vec(pos_p, b.pos_p_scale), vec(pos_d, b.pos_d_scale),
                   tuple(float(x) for x in b.pos_i_1_s3), b.pos_i_max_m_s2,
                   vec(att_p, b.att_p_scale), vec(rate_p, b.rate_p_scale), rate_max,
                   tuple(ALPHA_MARGIN * a for a in alpha), b.filter_hz, b.accel_filter_hz, b.outer_indi,
                   tuple(float(x) for x in tmax), cfg.position.tilt_max_rad, cfg.position.thrust_min_n,
                   thrust_max_n, v.motor_time_constant_s)


# --- the controller --------------------------------------------------------------------------

def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def tilt_prioritised_rate(q, q_d, k: Vec3, alpha_brake: Vec3, rate_max: Vec3) -> tuple[Vec3, tuple]:
    """The attitude P of a tilt-prioritised controller (Brescianini & D'Andrea's split, as in
    Tal & Karaman): q_e = q^* (x) q_d (body to desired, shortest way) = q_xy (x) q_z, a tilt
    about a horizontal body axis followed by a turn about z; the rate setpoint
    2 k_xy vec(q_xy) + 2 k_z vec(q_z). Each part's magnitude is bounded by the rate from
    which ``alpha_brake`` [rad/s^2] stops it at the target, sqrt(2 alpha_brake angle) (so a
    large error is closed at a rate the rotors can brake from, not at the P's), and by
    ``rate_max``; the tilt part is scaled as a whole, so its axis stays. Returns
    (rate [rad/s], q_e)."""
    w, x, y, z = q
    a, b, c, d = q_d
    ew = w * a + x * b + y * c + z * d
    ex = w * b - a * x - y * d + z * c
    ey = w * c - a * y - z * b + x * d
    ez = w * d - a * z - x * c + y * b
    if ew < 0.0:
        ew, ex, ey, ez = -ew, -ex, -ey, -ez
    n = math.sqrt(ew * ew + ez * ez)
    if n > 1e-9:
        tx, ty = (ew * ex - ey * ez) / n, (ew * ey + ex * ez) / n  # vec(q_xy)
        tw, tz = ew / n, ez / n  # q_z (scalar part >= 0)
    else:  # a tilt of 180 degrees: no yaw part defined, all tilt
        tx, ty, tw, tz = ex, ey, 1.0, 0.0
    rx, ry = 2.0 * k[0] * tx, 2.0 * k[1] * ty
    r = math.hypot(rx, ry)
    if r > 0.0:
        s = math.hypot(tx, ty)
        angle = 2.0 * math.atan2(s, math.sqrt(max(0.0, 1.0 - s * s)))
        bound = min(math.sqrt(2.0 * min(alpha_brake[0], alpha_brake[1]) * angle), rate_max[0], rate_max[1])
        if r > bound:
            rx, ry = rx * bound / r, ry * bound / r
    rz = 2.0 * k[2] * tz
    bz = min(math.sqrt(2.0 * alpha_brake[2] * 2.0 * math.atan2(abs(tz), tw)), rate_max[2])
    rz = max(-bz, min(bz, rz))
    return (rx, ry, rz), (ew, ex, ey, ez)


class IndiFlatness:
    """INDI with differential-flatness feed-forward (module docstring)."""

    name = "indi"

    def __init__(self, cfg: Config, gains: IndiGains | None = None):
        v = cfg.vehicle
        setup_thrust_vector_tracker(self, cfg, gains, IndiGains.for_vehicle)
        gn = self.gains
        # the inner loop: gyro derivative and torque estimate through one filter design
        self.f_wdot = Butterworth2(3, gn.filter_hz)
        self.f_tau = Butterworth2(3, gn.filter_hz)
        # the outer loop: velocity derivative and thrust-vector estimate
        self.f_acc = Butterworth2(3, gn.accel_filter_hz)
        self.f_thrust = Butterworth2(3, gn.accel_filter_hz)
        self.motor_tau = MotorModel(3, gn.motor_time_constant_s)
        self.motor_thrust = MotorModel(1, gn.motor_time_constant_s)
        # what the rotors can make of a command: the vehicle's mixer with the motor model on
        # (``sim.motors``), else the wrench as clamped here (``compare.ActuatorLimit`` alike)
        self.mixer = Mixer(v, cfg.sim.mixer) if cfg.sim.motors else None
        if self.mixer is not None:
            self._mix_cols = tuple(map(tuple, self.mixer.A_inv.T.tolist()))
            self._w2_lo, self._w2_hi = self.mixer.lo, self.mixer.hi
        self.reset()

    def reset(self) -> None:
        self.rate_filter.reset()
        self.last: ControlOutput | None = None
        self._clamped = False
        self._w_prev = None  # measured rate of the previous step (inner estimators started)
        self._v_prev = None  # measured velocity and body z axis (outer estimators started)
        self._b3_prev = None
        self._u_tau = [0.0, 0.0, 0.0]  # what the rotors make of the last torque command
        self._u_thrust = [self.mass_kg * self.gravity]
        self.wdot_f = [0.0, 0.0, 0.0]
        self.tau_f = [0.0, 0.0, 0.0]
        self.acc_f = [0.0, 0.0, 0.0]
        self.thrust_f = [0.0, 0.0, self.mass_kg * self.gravity]
        self.e_int = [0.0, 0.0, 0.0]  # integral of e_p [m s]

    # --- estimators ---

    def _advance_inner(self, w, dt_s: float) -> None:
        """The filtered angular acceleration and actuator torque at this sample."""
        if self._w_prev is None:
            # start: at rest (zero angular acceleration, zero torque: the rotors at a common
            # speed), the filters in steady state there
            self.f_wdot.reset([0.0, 0.0, 0.0])
            self.f_tau.reset([0.0, 0.0, 0.0])
            self.motor_tau.reset([0.0, 0.0, 0.0])
            self.wdot_f, self.tau_f = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        elif dt_s > 0.0:
            inv = 1.0 / dt_s
            wp = self._w_prev
            self.wdot_f = self.f_wdot.step([(w[0] - wp[0]) * inv, (w[1] - wp[1]) * inv, (w[2] - wp[2]) * inv], dt_s)
            self.tau_f = self.f_tau.step(self.motor_tau.advance(self._u_tau, dt_s), dt_s)
        self._w_prev = w

    def _advance_outer(self, v, b3, dt_s: float) -> None:
        """The filtered acceleration and thrust vector at this sample."""
        if self._v_prev is None:
            # start: hovering (the bundled vehicle starts its rotors at hover speed when airborne)
            th = self.mass_kg * self.gravity
            t0 = [th * b3[0], th * b3[1], th * b3[2]]
            self.f_acc.reset([0.0, 0.0, 0.0])
            self.f_thrust.reset(t0)
            self.motor_thrust.reset([th])
            self._u_thrust = [th]
            self.acc_f, self.thrust_f = [0.0, 0.0, 0.0], t0
        elif dt_s > 0.0:
            inv = 1.0 / dt_s
            vp, bp = self._v_prev, self._b3_prev
            f = self.motor_thrust.advance(self._u_thrust, dt_s)[0]
            h = 0.5 * f  # the thrust along the body z axis averaged over the step
            self.acc_f = self.f_acc.step([(v[0] - vp[0]) * inv, (v[1] - vp[1]) * inv, (v[2] - vp[2]) * inv], dt_s)
            self.thrust_f = self.f_thrust.step([h * (b3[0] + bp[0]), h * (b3[1] + bp[1]), h * (b3[2] + bp[2])], dt_s)
        self._v_prev, self._b3_prev = v, b3

    # --- steps ---

    def update(self, state: VehicleState, ref: Reference, dt_s: float, *, hold: bool = False) -> ControlOutput:
        """One step. ``hold``: the vehicle still sits on the ground: the estimators restart at
        this sample and the integral keeps its value, so nothing winds up against the ground."""
        if not (state.is_finite() and math.isfinite(dt_s) and dt_s >= 0.0 and math.isfinite(
                float(ref.pos_ned_m.sum() + ref.vel_ned_m_s.sum() + ref.acc_ned_m_s2.sum()))):
            return self._invalid()
        if hold:
            kept = list(self.e_int)
            self.reset()
            self.e_int = kept
        gn = self.gains
        m, g = self.mass_kg, self.gravity
        p, v = state.pos_ned_m.tolist(), state.vel_ned_m_s.tolist()
        q = state.q_wxyz.tolist()
        w = state.rate_frd_rad_s.tolist()
        R = quat_to_rot(*q)
        b3 = (R[2], R[5], R[8])
        self._advance_outer(v, b3, dt_s)
        self._advance_inner(w, dt_s)
        pd, vd, ad = ref.pos_ned_m.tolist(), ref.vel_ned_m_s.tolist(), ref.acc_ned_m_s2.tolist()
        ex = [p[i] - pd[i] for i in range(3)]
        ev = [v[i] - vd[i] for i in range(3)]
        ki = gn.pos_i_1_s3
        if dt_s > 0.0 and not self._clamped and (ki[0] > 0.0 or ki[1] > 0.0 or ki[2] > 0.0):
            for i in range(3):
                lim = gn.pos_i_max_m_s2 / ki[i] if ki[i] > 0.0 else 0.0
                self.e_int[i] = max(-lim, min(lim, self.e_int[i] + ex[i] * dt_s))
        a_cmd = [ad[i] - gn.pos_p_1_s2[i] * ex[i] - gn.pos_d_1_s[i] * ev[i] - ki[i] * self.e_int[i] for i in range(3)]
        if gn.outer_indi:
            af, tf = self.acc_f, self.thrust_f
            T = [tf[i] + m * (af[i] - a_cmd[i]) for i in range(3)]
        else:
            T = [-m * a_cmd[0], -m * a_cmd[1], m * (g - a_cmd[2])]
        tilt_clamped = False
        if T[2] < 1e-6 or T[2] < self._cos_tilt * math.sqrt(T[0] * T[0] + T[1] * T[1] + T[2] * T[2]):
            tz = max(T[2], 1e-6)  # keep the vertical part, limit the horizontal one
            hn = math.hypot(T[0], T[1])
            k = tz * self._sin_tilt / self._cos_tilt / hn if hn > 1e-12 else 0.0
            T = [T[0] * k, T[1] * k, tz]
            tilt_clamped = True
        nT = math.sqrt(T[0] * T[0] + T[1] * T[1] + T[2] * T[2])
        b3d = (T[0] / nT, T[1] / nT, T[2] / nT)
        F = _dot(T, b3)  # the thrust vector's part along the body z axis
        thrust_clamped = False
        if F < gn.thrust_min_n:
            F, thrust_clamped = gn.thrust_min_n, True
        elif F > gn.thrust_max_n:
            F, thrust_clamped = gn.thrust_max_n, True
        if self.yaw_override is None:
            yaw, yaw_rate, yaw_acc = ref.yaw_rad, ref.yaw_rate_rad_s, ref.yaw_acc_rad_s2
        else:
            yaw, yaw_rate, yaw_acc = self.yaw_override, 0.0, 0.0
        c1 = (math.cos(yaw), math.sin(yaw), 0.0)
        b2 = _cross(b3d, c1)
        n2 = math.sqrt(_dot(b2, b2))
        b2 = (0.0, 1.0, 0.0) if n2 < 1e-9 else (b2[0] / n2, b2[1] / n2, b2[2] / n2)
        b1 = _cross(b2, b3d)
        Rd = (b1[0], b2[0], b3d[0], b1[1], b2[1], b3d[1], b1[2], b2[2], b3d[2])
        q_d = rot_to_quat(Rd)
        if ref.jerk_ned_m_s3 is not None:
            w_d, w_d_dot = self._flat_rates(b1, b2, b3d, nT, ref, yaw_rate, yaw_acc)
            self.rate_filter.reset()
        else:
            w_d, w_d_dot = self.rate_filter.step_raw(list(q_d), dt_s)
        out = self._attitude(q, w, R, Rd, q_d, w_d, w_d_dot, F, ex, ev, tilt_clamped, thrust_clamped)
        self._clamped = tilt_clamped or thrust_clamped or out.limits.torque_clamped
        if not out.valid:
            return self._invalid()
        self.last = out
        return out

    def update_attitude(self, state: VehicleState, q_d, w_d, w_d_dot, thrust_n: float, dt_s: float) -> ControlOutput:
        """Attitude part alone (``sim.attitude_reference``): track q_d with w_d, w_d_dot given
        (body frame of q_d) and the thrust given."""
        if not (state.is_finite() and math.isfinite(dt_s) and dt_s >= 0.0):
            return self._invalid()
        qd = tuple(float(x) for x in np.asarray(q_d, dtype=float))
        q = state.q_wxyz.tolist()
        w = state.rate_frd_rad_s.tolist()
        R = quat_to_rot(*q)
        self._advance_outer(state.vel_ned_m_s.tolist(), (R[2], R[5], R[8]), dt_s)
        self._advance_inner(w, dt_s)
        out = self._attitude(q, w, R, quat_to_rot(*qd), qd, tuple(float(x) for x in w_d),
                             tuple(float(x) for x in w_d_dot), float(thrust_n), [0.0] * 3, [0.0] * 3, False, False)
        if not out.valid:
            return self._invalid()
        self.last = out
        return out

    def _flat_rates(self, b1, b2, b3, nT: float, ref: Reference, yaw_rate: float, yaw_acc: float):
        """Omega_d and its derivative (body frame of R_d) from the reference's jerk and snap."""
        m = self.mass_kg
        j = ref.jerk_ned_m_s3.tolist()
        s = ref.snap_ned_m_s4.tolist() if ref.snap_ned_m_s4 is not None else [0.0, 0.0, 0.0]
        Td = (-m * j[0], -m * j[1], -m * j[2])  # T = m (g e3 - a): T_dot = -m j, T_ddot = -m s
        Tdd = (-m * s[0], -m * s[1], -m * s[2])
        nd = _dot(b3, Td)
        b3d = ((Td[0] - b3[0] * nd) / nT, (Td[1] - b3[1] * nd) / nT, (Td[2] - b3[2] * nd) / nT)
        ox, oy = -_dot(b2, b3d), _dot(b1, b3d)
        # the heading's rate about the body z axis only: the exact Omega_z of R_d's heading
        # construction adds the turn that tilting about a fixed heading makes, which on a
        # vehicle with little yaw authority only saturates the rotors (module docstring)
        oz = yaw_rate * b3[2]
        # b1 . b3_ddot and b2 . b3_ddot (b3_ddot = (T_ddot - b3 n_ddot - 2 b3_dot n_dot) / |T|)
        p1 = (_dot(b1, Tdd) - 2.0 * nd * _dot(b1, b3d)) / nT
        p2 = (_dot(b2, Tdd) - 2.0 * nd * _dot(b2, b3d)) / nT
        return (ox, oy, oz), (oz * oy - p2, -oz * ox + p1, yaw_acc * b3[2])

    def _attitude(self, q, w, R, Rd, q_d, w_d, w_d_dot, F, ex, ev, tilt_clamped, thrust_clamped) -> ControlOutput:
        gn = self.gains
        # E = R^T R_d (row-major): the desired body frame's vectors in the current body frame
        E = [R[i] * Rd[j] + R[3 + i] * Rd[3 + j] + R[6 + i] * Rd[6 + j] for i in range(3) for j in range(3)]
        wff = (E[0] * w_d[0] + E[1] * w_d[1] + E[2] * w_d[2], E[3] * w_d[0] + E[4] * w_d[1] + E[5] * w_d[2],
               E[6] * w_d[0] + E[7] * w_d[1] + E[8] * w_d[2])
        aff = (E[0] * w_d_dot[0] + E[1] * w_d_dot[1] + E[2] * w_d_dot[2],
               E[3] * w_d_dot[0] + E[4] * w_d_dot[1] + E[5] * w_d_dot[2],
               E[6] * w_d_dot[0] + E[7] * w_d_dot[1] + E[8] * w_d_dot[2])
        wx = _cross(w, wff)  # d/dt (R^T R_d w_d) = R^T R_d w_d_dot - w x R^T R_d w_d
        wp, qe = tilt_prioritised_rate(q, q_d, gn.att_p_1_s, gn.alpha_brake_rad_s2, gn.rate_max_rad_s)
        w_sp = (wp[0] + wff[0], wp[1] + wff[1], wp[2] + wff[2])
        kw, J, tf, wdf, tmax = gn.rate_p_1_s, self.J, self.tau_f, self.wdot_f, gn.torque_max_nm
        tau = []
        torque_clamped = False
        for i in range(3):
            alpha = kw[i] * (w_sp[i] - w[i]) + aff[i] - wx[i]
            t = tf[i] + J[i] * (alpha - wdf[i])
            if t > tmax[i]:
                t, torque_clamped = tmax[i], True
            elif t < -tmax[i]:
                t, torque_clamped = -tmax[i], True
            tau.append(t)
        self._u_thrust, self._u_tau = self._achieved(F, tau)
        e0 = qe[0]  # q_e = q_d^* (x) q for the common figures: the conjugate of q^* (x) q_d
        e_att = np.array((-qe[1], -qe[2], -qe[3]))
        valid = math.isfinite(F + tau[0] + tau[1] + tau[2])
        return ControlOutput(valid, F, self.curve.to_norm(F) if valid else 0.0, np.array(tau), np.array(w_sp),
                             np.asarray(q_d, dtype=float), e_pos_ned_m=np.array(ex), e_vel_ned_m_s=np.array(ev),
                             e_att=e_att, e0=e0, w_d_frd_rad_s=np.asarray(w_d, dtype=float),
                             limits=Limits(tilt_clamped=tilt_clamped, thrust_clamped=thrust_clamped,
                                           torque_clamped=torque_clamped))

    def _achieved(self, F: float, tau: list) -> tuple[list, list]:
        """The wrench the rotors make of (F, tau) once the motors have settled: the command
        itself while every rotor stays within its limits, else what the vehicle's mixer
        (``Mixer.allocate``) makes of it; without the motor model, F within [0, the rotors'
        maximum] (tau is clamped already)."""
        if self.mixer is None:
            return [min(max(F, 0.0), self.gains.thrust_max_n)], tau
        (f0, f1, f2, f3), (x0, x1, x2, x3), (y0, y1, y2, y3), (z0, z1, z2, z3) = self._mix_cols
        t0, t1, t2 = tau
        lo, hi = self._w2_lo, self._w2_hi
        # w^2 = A^-1 [F, tau], summed as the bundled simulator's mixer sums it
        w0 = F * f0 + (t0 * x0 + t1 * y0) + t2 * z0
        w1 = F * f1 + (t0 * x1 + t1 * y1) + t2 * z1
        w2 = F * f2 + (t0 * x2 + t1 * y2) + t2 * z2
        w3 = F * f3 + (t0 * x3 + t1 * y3) + t2 * z3
        if lo <= w0 <= hi and lo <= w1 <= hi and lo <= w2 <= hi and lo <= w3 <= hi:
            return [F], tau
        if not math.isfinite(F + t0 + t1 + t2):
            return [F], tau
        w = self.mixer.allocate(F, np.array(tau)).wrench.tolist()
        return [w[0]], [w[1], w[2], w[3]]

    def _invalid(self) -> ControlOutput:
        if self.last is not None:
            return replace(self.last, valid=False)
        z = np.zeros(3)
        return ControlOutput(False, 0.0, 0.0, z, z, np.array([1.0, 0.0, 0.0, 0.0]))

"""The paper's vehicle model (eq. 1, 4, 6; docs/control.md "Conventions"), pure, no I/O.

State x (17 floats): p_ned (3), v_ned (3), q_wxyz (4), w_frd (3), rotor speeds (4).

    p_dot = v
    v_dot = g e3 - (F/m) R(q) e3 + (f_dist + f_drag) / m              (eq. 1, 7)
    q_dot = 1/2 q (x) [0, w]                                          (eq. eqQ)
    J w_dot = -w x (J w) + tau + tau_dist                             (eq. 4, 8)
    rotor_dot = (rotor_cmd - rotor) / T_motor                          (first-order lag)

The paper prints ``R_dot = -[w]x R`` (world-to-body form); with ``v_world = R v_body`` the
consistent kinematics is ``R_dot = R [w]x``, which the quaternion form above is.
With ``motors`` off, ``F`` and ``tau`` are applied as commanded (the paper's simulation);
with it on, they come from the rotor speeds through the allocation matrix (Step 10, D10).

The four time-varying changes of the paper's Section VI, a_i sin(w_i t + p_i), are added to
the plant's parameters named by ``ParamVariation.mapping`` (the controller never sees them).
The derivative is written on Python floats: for 3-vectors that is several times faster than
numpy in CPython, and the simulator must run far faster than real time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offboard.core.allocation import allocation_matrix
from offboard.core.params import SimConfig, VehicleParams

# Paper Section VI: amplitude, angular frequency [rad/s], phase [rad].
PAPER_VARIATIONS = ((0.025, 0.03, 0.3), (0.03, 0.02, 0.25), (0.04, 0.04, 0.35), (0.035, 0.015, 0.4))
_PARAM_INDEX = {"mass": 0, "ixx": 1, "iyy": 2, "izz": 3}

N_STATE = 17


@dataclass(frozen=True)
class PlantParams:
    """Everything the derivative needs, flattened once from the config."""

    mass_kg: float
    inertia: tuple[float, float, float]
    gravity_m_s2: float
    motors: bool
    motor_tau_s: float
    rotor_min: float
    rotor_max: float
    alloc: tuple  # 4x4 rows F, tx, ty, tz as tuples of floats
    variations: tuple  # ((param index, amplitude, omega, phase), ...)
    force_dist_ned: tuple[float, float, float]
    torque_dist_frd: tuple[float, float, float]
    drag_lin: tuple[float, float, float]
    drag_quad: tuple[float, float, float]
    wind_ned: tuple[float, float, float]
    gust_amp: tuple[float, float, float]
    gust_omega: float

    @classmethod
    def build(cls, v: VehicleParams, sim: SimConfig, gravity_m_s2: float) -> "PlantParams":
        var = []
        if sim.param_variation.enabled and sim.param_variation.scale > 0.0:
            for name, (a, w, ph) in zip(sim.param_variation.mapping, PAPER_VARIATIONS):
                if name != "none":
                    var.append((_PARAM_INDEX[name], a * sim.param_variation.scale, w, ph))
        A = allocation_matrix(v)
        return cls(
            mass_kg=v.mass_kg,
            inertia=tuple(v.inertia_kg_m2),
            gravity_m_s2=gravity_m_s2,
            motors=sim.motors,
            motor_tau_s=v.motor_time_constant_s,
            rotor_min=v.rotor_speed_min_rad_s,
            rotor_max=v.rotor_speed_max_rad_s,
            alloc=tuple(tuple(float(a) for a in row) for row in A),
            variations=tuple(var),
            force_dist_ned=tuple(sim.force_disturbance_ned_n),
            torque_dist_frd=tuple(sim.torque_disturbance_frd_nm),
            drag_lin=tuple(sim.drag_linear_n_s_m),
            drag_quad=tuple(sim.drag_quadratic_n_s2_m2),
            wind_ned=tuple(sim.wind_ned_m_s),
            gust_amp=tuple(sim.gust_amplitude_m_s),
            gust_omega=2.0 * math.pi / sim.gust_period_s,
        )

    def mass_inertia(self, t: float) -> tuple[float, float, float, float]:
        """(m, Ixx, Iyy, Izz) of the plant at time t, variations included."""
        p = [self.mass_kg, self.inertia[0], self.inertia[1], self.inertia[2]]
        for idx, a, w, ph in self.variations:
            p[idx] += a * math.sin(w * t + ph)
        return p[0], p[1], p[2], p[3]

    def wind(self, t: float) -> tuple[float, float, float]:
        s = math.sin(self.gust_omega * t)
        return tuple(self.wind_ned[i] + self.gust_amp[i] * s for i in range(3))


def wrench_of(x, u, p: PlantParams) -> tuple[float, float, float, float]:
    """(F, tau_x, tau_y, tau_z) acting on the body: from the rotors when motors are on,
    else ``u`` = (F, tau_x, tau_y, tau_z) directly."""
    if not p.motors:
        return u[0], u[1], u[2], u[3]
    w2 = (x[13] * x[13], x[14] * x[14], x[15] * x[15], x[16] * x[16])
    a = p.alloc
    return tuple(a[r][0] * w2[0] + a[r][1] * w2[1] + a[r][2] * w2[2] + a[r][3] * w2[3] for r in range(4))


def derivative(t: float, x, u, p: PlantParams) -> list:
    """x_dot = f(t, x, u). ``u``: (F, tau_x, tau_y, tau_z) with motors off, rotor speed
    commands (4) [rad/s] with motors on (held constant over a step)."""
    vx, vy, vz = x[3], x[4], x[5]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    wx, wy, wz = x[10], x[11], x[12]
    m, jx, jy, jz = p.mass_inertia(t)
    F, tx, ty, tz = wrench_of(x, u, p)
    # R(q) e3: third column of the paper's eq. (Rmatrix)
    b3x = 2.0 * (qx * qz + qw * qy)
    b3y = 2.0 * (qy * qz - qw * qx)
    b3z = 1.0 - 2.0 * (qx * qx + qy * qy)
    fx, fy, fz = p.force_dist_ned
    if p.drag_lin[0] or p.drag_lin[1] or p.drag_lin[2] or p.drag_quad[0] or p.drag_quad[1] or p.drag_quad[2]:
        wnx, wny, wnz = p.wind(t)
        rx, ry, rz = vx - wnx, vy - wny, vz - wnz
        fx -= p.drag_lin[0] * rx + p.drag_quad[0] * abs(rx) * rx
        fy -= p.drag_lin[1] * ry + p.drag_quad[1] * abs(ry) * ry
        fz -= p.drag_lin[2] * rz + p.drag_quad[2] * abs(rz) * rz
    g = p.gravity_m_s2
    ax = (-F * b3x + fx) / m
    ay = (-F * b3y + fy) / m
    az = g + (-F * b3z + fz) / m
    # q_dot = 1/2 q (x) [0, w]
    dqw = 0.5 * (-qx * wx - qy * wy - qz * wz)
    dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
    dqy = 0.5 * (qw * wy - qx * wz + qz * wx)
    dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
    # J w_dot = -w x J w + tau   (J diagonal)
    dtx, dty, dtz = p.torque_dist_frd
    dwx = ((jy - jz) * wy * wz + tx + dtx) / jx
    dwy = ((jz - jx) * wz * wx + ty + dty) / jy
    dwz = ((jx - jy) * wx * wy + tz + dtz) / jz
    if p.motors and p.motor_tau_s > 0.0:
        k = 1.0 / p.motor_tau_s
        dr = [k * (min(max(u[i], p.rotor_min), p.rotor_max) - x[13 + i]) for i in range(4)]
    else:
        dr = [0.0, 0.0, 0.0, 0.0]
    return [vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz, dwx, dwy, dwz, dr[0], dr[1], dr[2], dr[3]]


def rk4_step(t: float, x: list, u, dt: float, p: PlantParams) -> list:
    """One fixed RK4 step with the input held; the quaternion is renormalised after."""
    if not p.motors:
        return _rk4_step_direct(t, x, u, dt, p)
    if p.motor_tau_s <= 0.0:  # no lag: the commanded speeds act during this step
        x = [*x[:13], *(min(max(u[i], p.rotor_min), p.rotor_max) for i in range(4))]
    k1 = derivative(t, x, u, p)
    h2 = 0.5 * dt
    x2 = [a + h2 * b for a, b in zip(x, k1)]
    k2 = derivative(t + h2, x2, u, p)
    x3 = [a + h2 * b for a, b in zip(x, k2)]
    k3 = derivative(t + h2, x3, u, p)
    x4 = [a + dt * b for a, b in zip(x, k3)]
    k4 = derivative(t + dt, x4, u, p)
    d6 = dt / 6.0
    xn = [a + d6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
    n = math.sqrt(xn[6] * xn[6] + xn[7] * xn[7] + xn[8] * xn[8] + xn[9] * xn[9])
    xn[6] /= n
    xn[7] /= n
    xn[8] /= n
    xn[9] /= n
    return xn


def _rk4_step_direct(t: float, x: list, u, dt: float, p: PlantParams, mi_cache: list | None = None) -> list:
    """``rk4_step`` with the motors off (the wrench is ``u``, constant over the step), fused:
    ``derivative`` written out for the four stages on local floats, the rotor speeds (whose
    derivative is zero) carried through, and the mass and inertia evaluated once per distinct
    stage time. The same operations in the same order as ``derivative`` and the generic RK4,
    so the same numbers to the last bit (tests/test_dynamics.py compares both).
    ``mi_cache`` ([t, (m, Ixx, Iyy, Izz), params], updated in place): the mass and inertia at
    the end of the previous step, which is this step's start when steps are chained (same t,
    same params)."""
    px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, r0, r1, r2, r3 = x
    nF, tx, ty, tz = -u[0], u[1], u[2], u[3]
    g = p.gravity_m_s2
    fdx, fdy, fdz = p.force_dist_ned
    dtx, dty, dtz = p.torque_dist_frd
    dl0, dl1, dl2 = p.drag_lin
    dq0, dq1, dq2 = p.drag_quad
    h2 = 0.5 * dt
    th = t + h2
    if p.variations:
        if mi_cache is not None and mi_cache[0] == t and mi_cache[2] is p:
            m1, jx1, jy1, jz1 = mi_cache[1]
        else:
            m1, jx1, jy1, jz1 = p.mass_inertia(t)
        m2, jx2, jy2, jz2 = p.mass_inertia(th)
        t4 = t + dt
        mi4 = p.mass_inertia(t4)
        m4, jx4, jy4, jz4 = mi4
        if mi_cache is not None:
            mi_cache[0], mi_cache[1], mi_cache[2] = t4, mi4, p
    else:
        m1 = m2 = m4 = p.mass_kg
        jx1 = jx2 = jx4 = p.inertia[0]
        jy1 = jy2 = jy4 = p.inertia[1]
        jz1 = jz2 = jz4 = p.inertia[2]
    drag = dl0 or dl1 or dl2 or dq0 or dq1 or dq2
    if drag:
        wn1, wn2, wn4 = p.wind(t), p.wind(th), p.wind(t + dt)
    # k1
    b3x = 2.0 * (qx * qz + qw * qy)
    b3y = 2.0 * (qy * qz - qw * qx)
    b3z = 1.0 - 2.0 * (qx * qx + qy * qy)
    if drag:
        rx, ry, rz = vx - wn1[0], vy - wn1[1], vz - wn1[2]
        fx = fdx - (dl0 * rx + dq0 * abs(rx) * rx)
        fy = fdy - (dl1 * ry + dq1 * abs(ry) * ry)
        fz = fdz - (dl2 * rz + dq2 * abs(rz) * rz)
    else:
        fx, fy, fz = fdx, fdy, fdz
    d1_3 = (nF * b3x + fx) / m1
    d1_4 = (nF * b3y + fy) / m1
    d1_5 = g + (nF * b3z + fz) / m1
    d1_6 = 0.5 * (-qx * wx - qy * wy - qz * wz)
    d1_7 = 0.5 * (qw * wx + qy * wz - qz * wy)
    d1_8 = 0.5 * (qw * wy - qx * wz + qz * wx)
    d1_9 = 0.5 * (qw * wz + qx * wy - qy * wx)
    d1_10 = ((jy1 - jz1) * wy * wz + tx + dtx) / jx1
    d1_11 = ((jz1 - jx1) * wz * wx + ty + dty) / jy1
    d1_12 = ((jx1 - jy1) * wx * wy + tz + dtz) / jz1
    vx2 = vx + h2 * d1_3
    vy2 = vy + h2 * d1_4
    vz2 = vz + h2 * d1_5
    qw2 = qw + h2 * d1_6
    qx2 = qx + h2 * d1_7
    qy2 = qy + h2 * d1_8
    qz2 = qz + h2 * d1_9
    wx2 = wx + h2 * d1_10
    wy2 = wy + h2 * d1_11
    wz2 = wz + h2 * d1_12
    # k2
    b3x = 2.0 * (qx2 * qz2 + qw2 * qy2)
    b3y = 2.0 * (qy2 * qz2 - qw2 * qx2)
    b3z = 1.0 - 2.0 * (qx2 * qx2 + qy2 * qy2)
    if drag:
        rx, ry, rz = vx2 - wn2[0], vy2 - wn2[1], vz2 - wn2[2]
        fx = fdx - (dl0 * rx + dq0 * abs(rx) * rx)
        fy = fdy - (dl1 * ry + dq1 * abs(ry) * ry)
        fz = fdz - (dl2 * rz + dq2 * abs(rz) * rz)
    else:
        fx, fy, fz = fdx, fdy, fdz
    d2_3 = (nF * b3x + fx) / m2
    d2_4 = (nF * b3y + fy) / m2
    d2_5 = g + (nF * b3z + fz) / m2
    d2_6 = 0.5 * (-qx2 * wx2 - qy2 * wy2 - qz2 * wz2)
    d2_7 = 0.5 * (qw2 * wx2 + qy2 * wz2 - qz2 * wy2)
    d2_8 = 0.5 * (qw2 * wy2 - qx2 * wz2 + qz2 * wx2)
    d2_9 = 0.5 * (qw2 * wz2 + qx2 * wy2 - qy2 * wx2)
    d2_10 = ((jy2 - jz2) * wy2 * wz2 + tx + dtx) / jx2
    d2_11 = ((jz2 - jx2) * wz2 * wx2 + ty + dty) / jy2
    d2_12 = ((jx2 - jy2) * wx2 * wy2 + tz + dtz) / jz2
    vx3 = vx + h2 * d2_3
    vy3 = vy + h2 * d2_4
    vz3 = vz + h2 * d2_5
    qw3 = qw + h2 * d2_6
    qx3 = qx + h2 * d2_7
    qy3 = qy + h2 * d2_8
    qz3 = qz + h2 * d2_9
    wx3 = wx + h2 * d2_10
    wy3 = wy + h2 * d2_11
    wz3 = wz + h2 * d2_12
    # k3
    b3x = 2.0 * (qx3 * qz3 + qw3 * qy3)
    b3y = 2.0 * (qy3 * qz3 - qw3 * qx3)
    b3z = 1.0 - 2.0 * (qx3 * qx3 + qy3 * qy3)
    if drag:
        rx, ry, rz = vx3 - wn2[0], vy3 - wn2[1], vz3 - wn2[2]
        fx = fdx - (dl0 * rx + dq0 * abs(rx) * rx)
        fy = fdy - (dl1 * ry + dq1 * abs(ry) * ry)
        fz = fdz - (dl2 * rz + dq2 * abs(rz) * rz)
    else:
        fx, fy, fz = fdx, fdy, fdz
    d3_3 = (nF * b3x + fx) / m2
    d3_4 = (nF * b3y + fy) / m2
    d3_5 = g + (nF * b3z + fz) / m2
    d3_6 = 0.5 * (-qx3 * wx3 - qy3 * wy3 - qz3 * wz3)
    d3_7 = 0.5 * (qw3 * wx3 + qy3 * wz3 - qz3 * wy3)
    d3_8 = 0.5 * (qw3 * wy3 - qx3 * wz3 + qz3 * wx3)
    d3_9 = 0.5 * (qw3 * wz3 + qx3 * wy3 - qy3 * wx3)
    d3_10 = ((jy2 - jz2) * wy3 * wz3 + tx + dtx) / jx2
    d3_11 = ((jz2 - jx2) * wz3 * wx3 + ty + dty) / jy2
    d3_12 = ((jx2 - jy2) * wx3 * wy3 + tz + dtz) / jz2
    vx4 = vx + dt * d3_3
    vy4 = vy + dt * d3_4
    vz4 = vz + dt * d3_5
    qw4 = qw + dt * d3_6
    qx4 = qx + dt * d3_7
    qy4 = qy + dt * d3_8
    qz4 = qz + dt * d3_9
    wx4 = wx + dt * d3_10
    wy4 = wy + dt * d3_11
    wz4 = wz + dt * d3_12
    # k4
    b3x = 2.0 * (qx4 * qz4 + qw4 * qy4)
    b3y = 2.0 * (qy4 * qz4 - qw4 * qx4)
    b3z = 1.0 - 2.0 * (qx4 * qx4 + qy4 * qy4)
    if drag:
        rx, ry, rz = vx4 - wn4[0], vy4 - wn4[1], vz4 - wn4[2]
        fx = fdx - (dl0 * rx + dq0 * abs(rx) * rx)
        fy = fdy - (dl1 * ry + dq1 * abs(ry) * ry)
        fz = fdz - (dl2 * rz + dq2 * abs(rz) * rz)
    else:
        fx, fy, fz = fdx, fdy, fdz
    d4_3 = (nF * b3x + fx) / m4
    d4_4 = (nF * b3y + fy) / m4
    d4_5 = g + (nF * b3z + fz) / m4
    d4_6 = 0.5 * (-qx4 * wx4 - qy4 * wy4 - qz4 * wz4)
    d4_7 = 0.5 * (qw4 * wx4 + qy4 * wz4 - qz4 * wy4)
    d4_8 = 0.5 * (qw4 * wy4 - qx4 * wz4 + qz4 * wx4)
    d4_9 = 0.5 * (qw4 * wz4 + qx4 * wy4 - qy4 * wx4)
    d4_10 = ((jy4 - jz4) * wy4 * wz4 + tx + dtx) / jx4
    d4_11 = ((jz4 - jx4) * wz4 * wx4 + ty + dty) / jy4
    d4_12 = ((jx4 - jy4) * wx4 * wy4 + tz + dtz) / jz4
    d6 = dt / 6.0
    pxn = px + d6 * (vx + 2.0 * vx2 + 2.0 * vx3 + vx4)
    pyn = py + d6 * (vy + 2.0 * vy2 + 2.0 * vy3 + vy4)
    pzn = pz + d6 * (vz + 2.0 * vz2 + 2.0 * vz3 + vz4)
    vxn = vx + d6 * (d1_3 + 2.0 * d2_3 + 2.0 * d3_3 + d4_3)
    vyn = vy + d6 * (d1_4 + 2.0 * d2_4 + 2.0 * d3_4 + d4_4)
    vzn = vz + d6 * (d1_5 + 2.0 * d2_5 + 2.0 * d3_5 + d4_5)
    qwn = qw + d6 * (d1_6 + 2.0 * d2_6 + 2.0 * d3_6 + d4_6)
    qxn = qx + d6 * (d1_7 + 2.0 * d2_7 + 2.0 * d3_7 + d4_7)
    qyn = qy + d6 * (d1_8 + 2.0 * d2_8 + 2.0 * d3_8 + d4_8)
    qzn = qz + d6 * (d1_9 + 2.0 * d2_9 + 2.0 * d3_9 + d4_9)
    wxn = wx + d6 * (d1_10 + 2.0 * d2_10 + 2.0 * d3_10 + d4_10)
    wyn = wy + d6 * (d1_11 + 2.0 * d2_11 + 2.0 * d3_11 + d4_11)
    wzn = wz + d6 * (d1_12 + 2.0 * d2_12 + 2.0 * d3_12 + d4_12)

    n = math.sqrt(qwn * qwn + qxn * qxn + qyn * qyn + qzn * qzn)
    # rotor speeds: x + dt/6 (0 + 2 0 + 2 0 + 0), written as x + 0.0 to keep the bits
    return [pxn, pyn, pzn, vxn, vyn, vzn, qwn / n, qxn / n, qyn / n, qzn / n, wxn, wyn, wzn,
            r0 + 0.0, r1 + 0.0, r2 + 0.0, r3 + 0.0]


@dataclass(frozen=True)
class Truth:
    """Ground truth of the plant at t_s."""

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    q_wxyz: np.ndarray
    rate_frd_rad_s: np.ndarray
    rotor_speed_rad_s: np.ndarray
    wrench: np.ndarray  # [F, tau_x, tau_y, tau_z] acting now
    mass_kg: float
    inertia_kg_m2: np.ndarray
    on_ground: bool


class Plant:
    """Fixed-step simulation of the vehicle with ground contact. Holds no clock but its own
    simulated time, and no randomness (sensor noise lives with whoever measures)."""

    def __init__(self, params: PlantParams, x0: list, ground: bool = True, ground_down_m: float = 0.0):
        if len(x0) != N_STATE:
            raise ValueError(f"x0 needs {N_STATE} values")
        self.p = params
        self.x = [float(a) for a in x0]
        self.t = 0.0
        self.ground = ground
        self.ground_down_m = ground_down_m
        self.u = [0.0, 0.0, 0.0, 0.0] if not params.motors else [params.rotor_min] * 4
        self.on_ground = ground and self.x[2] >= ground_down_m
        self.ground_contacts = 0  # touch-downs after being airborne
        self._mi_cache = [None, None, None]  # mass_inertia at the end of the last step (motors off)

    @staticmethod
    def initial_state(pos_ned_m, vel_ned_m_s, q_wxyz, rate_frd_rad_s, rotor_speed_rad_s=(0.0,) * 4) -> list:
        return [*map(float, pos_ned_m), *map(float, vel_ned_m_s), *map(float, q_wxyz),
                *map(float, rate_frd_rad_s), *map(float, rotor_speed_rad_s)]

    def set_input(self, u) -> None:
        """(F, tau_x, tau_y, tau_z) with motors off; 4 rotor speed commands with motors on."""
        self.u = list(map(float, u))

    def step(self, dt: float) -> None:
        p = self.p
        if p.motors:
            xn = rk4_step(self.t, self.x, self.u, dt, p)
        else:  # what rk4_step does, with the mass and inertia carried over from the last step
            xn = _rk4_step_direct(self.t, self.x, self.u, dt, p, self._mi_cache)
        self.t += dt
        if self.ground and xn[2] >= self.ground_down_m:
            # Ground contact: the vehicle cannot sink; it rests (no sliding, no spinning)
            # until the thrust lifts it, i.e. until the net force points up.
            if not self.on_ground:
                self.ground_contacts += 1
            xn[2] = self.ground_down_m
            F = wrench_of(xn, self.u, self.p)[0]
            m = self.p.mass_inertia(self.t)[0]
            b3z = 1.0 - 2.0 * (xn[7] * xn[7] + xn[8] * xn[8])
            lifting = -F * b3z + m * self.p.gravity_m_s2 + self.p.force_dist_ned[2] < 0.0
            if not lifting:
                xn[3] = xn[4] = xn[5] = 0.0
                xn[10] = xn[11] = xn[12] = 0.0
                self.on_ground = True
            else:
                xn[5] = min(xn[5], 0.0)
                self.on_ground = False
        else:
            self.on_ground = False
        self.x = xn

    def truth(self) -> Truth:
        x = self.x
        m, jx, jy, jz = self.p.mass_inertia(self.t)
        return Truth(
            t_s=self.t,
            pos_ned_m=np.array(x[0:3]),
            vel_ned_m_s=np.array(x[3:6]),
            q_wxyz=np.array(x[6:10]),
            rate_frd_rad_s=np.array(x[10:13]),
            rotor_speed_rad_s=np.array(x[13:17]),
            wrench=np.array(wrench_of(x, self.u, self.p)),
            mass_kg=m,
            inertia_kg_m2=np.array([jx, jy, jz]),
            on_ground=self.on_ground,
        )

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
from sim_bridge.physics.fused import rk4_step_direct, rk4_step_rotors

# Paper Section VI: amplitude, angular frequency [rad/s], phase [rad].
PAPER_VARIATIONS = ((0.025, 0.03, 0.3), (0.03, 0.02, 0.25), (0.04, 0.04, 0.35), (0.035, 0.015, 0.4))
_PARAM_INDEX = {"mass": 0, "ixx": 1, "iyy": 2, "izz": 3}
# The paper's vehicle (Table 3): m, Ixx, Iyy, Izz, the nominal the amplitudes belong to
# (``ParamVariation.relative`` scales them to another vehicle's own values).
PAPER_NOMINAL = (3.0, 1.5, 1.5, 3.0)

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
            # relative to the vehicle's own values (the controller's model), not the plant's
            # scaled ones (sim.plant_mass_scale, plant_inertia_scale: a Monte Carlo draw)
            ms, js = sim.plant_mass_scale, sim.plant_inertia_scale
            nominal = (v.mass_kg / ms, *(j / js for j in v.inertia_kg_m2))
            for name, (a, w, ph) in zip(sim.param_variation.mapping, PAPER_VARIATIONS):
                if name != "none":
                    i = _PARAM_INDEX[name]
                    rel = nominal[i] / PAPER_NOMINAL[i] if sim.param_variation.relative else 1.0
                    if abs(rel - 1.0) < 1e-12:  # the paper's vehicle: exactly its amplitudes
                        rel = 1.0
                    var.append((i, a * sim.param_variation.scale * rel, w, ph))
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


def rk4_step_reference(t: float, x: list, u, dt: float, p: PlantParams) -> list:
    """One fixed RK4 step with the input held; the quaternion is renormalised after.
    The reference integrator: ``derivative`` at the four stages, for every configuration.
    ``rk4_step`` (the fused steps below) gives the same numbers to the last bit."""
    if p.motors and p.motor_tau_s <= 0.0:  # no lag: the commanded speeds act during this step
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


def rk4_step(t: float, x: list, u, dt: float, p: PlantParams, mi_cache: list | None = None) -> list:
    """``rk4_step_reference``, fused for each configuration (the same numbers to the last bit,
    tests/sim/test_fast_sim.py): motors off, the wrench ``u`` is constant over the step
    (``rk4_step_direct``); motors on without lag, the clamped commanded speeds are, so their
    wrench is too (``rk4_step_direct`` on it); motors on with lag, the rotor speeds are four
    more states (``rk4_step_rotors``). ``mi_cache``: see ``rk4_step_direct``."""
    if not p.motors:
        return rk4_step_direct(t, x, u, dt, p, mi_cache)
    if p.motor_tau_s <= 0.0:
        lo, hi = p.rotor_min, p.rotor_max
        xr = [*x[:13], *(min(max(u[i], lo), hi) for i in range(4))]
        return rk4_step_direct(t, xr, wrench_of(xr, u, p), dt, p, mi_cache)
    return rk4_step_rotors(t, x, u, dt, p, mi_cache)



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
    simulated time, and no randomness (sensor noise lives with whoever measures).
    ``reference``: integrate with ``rk4_step_reference`` (the unfused integrator the fast
    steps are tested against) instead of ``rk4_step``."""

    def __init__(self, params: PlantParams, x0: list, ground: bool = True, ground_down_m: float = 0.0,
                 reference: bool = False):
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
        self._mi_cache = [None, None, None]  # mass_inertia at the end of the last step
        self.reference = reference

    @staticmethod
    def initial_state(pos_ned_m, vel_ned_m_s, q_wxyz, rate_frd_rad_s, rotor_speed_rad_s=(0.0,) * 4) -> list:
        return [*map(float, pos_ned_m), *map(float, vel_ned_m_s), *map(float, q_wxyz),
                *map(float, rate_frd_rad_s), *map(float, rotor_speed_rad_s)]

    def set_input(self, u) -> None:
        """(F, tau_x, tau_y, tau_z) with motors off; 4 rotor speed commands with motors on."""
        self.u = list(map(float, u))

    def step(self, dt: float) -> None:
        p = self.p
        if self.reference:
            xn = rk4_step_reference(self.t, self.x, self.u, dt, p)
        else:  # the mass and inertia carried over from the last step
            xn = rk4_step(self.t, self.x, self.u, dt, p, self._mi_cache)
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

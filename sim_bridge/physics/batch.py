"""Many independent plants stepped at once: numpy over draws (Monte Carlo, tuning trials).

``BatchPlant`` holds N plants (``PlantParams`` each: their own mass, inertia, disturbances,
drag, wind, allocation, motor lag and limits) as arrays of shape (17, N) and steps them all
with one RK4 step written on those arrays. It is ``rk4_step_reference`` and ``Plant.step``
(ground contact included) operation for operation, elementwise, so each column is the single
plant's state to the last bit (tests/sim/test_fast_sim.py): numpy's float64 ``+ - * /``, ``abs``
and ``sqrt`` round as Python's do, and the sines of time (parameter variations, gusts) are
taken with ``math.sin`` on the one time all draws share.

What the draws must share: the step, the motor model (off, on without lag, on with lag) and
the parameter variations' frequencies and phases (their amplitudes may differ: a draw with
variations off has amplitude 0). Pure, no I/O.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from sim_bridge.physics.dynamics import N_STATE, PlantParams


def _col(values) -> np.ndarray:
    return np.array(values, dtype=float)


class BatchPlant:
    """N plants; ``x`` is (17, N), column j the state of plant j (``Plant.x``)."""

    def __init__(self, params: Sequence[PlantParams], x0: Sequence[Sequence[float]], ground: Sequence[bool] | bool = True,
                 ground_down_m: Sequence[float] | float = 0.0):
        params = list(params)
        n = len(params)
        if n == 0 or len(x0) != n:
            raise ValueError("BatchPlant: one initial state per plant, at least one plant")
        if any(len(x) != N_STATE for x in x0):
            raise ValueError(f"BatchPlant: x0 needs {N_STATE} values per plant")
        p0 = params[0]
        if any(p.motors != p0.motors for p in params):
            raise ValueError("BatchPlant: every plant with motors on, or every one with them off")
        lag = [p.motor_tau_s > 0.0 for p in params]
        if p0.motors and any(a != lag[0] for a in lag):
            raise ValueError("BatchPlant: every plant with a motor lag, or none")
        shape = [tuple((i, w, ph) for i, _, w, ph in p.variations) for p in params]
        keys = max(shape, key=len)
        if any(s and s != keys for s in shape):
            raise ValueError("BatchPlant: the parameter variations must have the same frequencies and phases")
        self.n = n
        self.params = params
        self.motors = p0.motors
        self.lag = p0.motors and lag[0]
        self.x = np.array(x0, dtype=float).T.copy()
        self.t = 0.0
        self.mass = _col([p.mass_kg for p in params])
        self.inertia = np.array([p.inertia for p in params], dtype=float).T
        self.g = _col([p.gravity_m_s2 for p in params])
        self.rotor_min = _col([p.rotor_min for p in params])
        self.rotor_max = _col([p.rotor_max for p in params])
        self.k_motor = _col([1.0 / p.motor_tau_s if p.motor_tau_s > 0.0 else 0.0 for p in params])
        self.alloc = np.array([p.alloc for p in params], dtype=float).transpose(1, 2, 0)  # (4, 4, N)
        # variations: (param index, omega, phase) shared, amplitude per plant (0 where it is off)
        amp = {k: np.zeros(n) for k in keys}
        for j, p in enumerate(params):
            for i, a, w, ph in p.variations:
                amp[(i, w, ph)][j] = a
        self.variations = [(i, w, ph, amp[(i, w, ph)]) for i, w, ph in keys]
        self.force_dist = np.array([p.force_dist_ned for p in params], dtype=float).T
        self.torque_dist = np.array([p.torque_dist_frd for p in params], dtype=float).T
        self.drag_lin = np.array([p.drag_lin for p in params], dtype=float).T
        self.drag_quad = np.array([p.drag_quad for p in params], dtype=float).T
        self.drag = bool(self.drag_lin.any() or self.drag_quad.any())
        self.wind_ned = np.array([p.wind_ned for p in params], dtype=float).T
        self.gust_amp = np.array([p.gust_amp for p in params], dtype=float).T
        self.gust_omega = [p.gust_omega for p in params]
        self._gust_shared = all(w == self.gust_omega[0] for w in self.gust_omega)
        self.ground = np.broadcast_to(np.asarray(ground, dtype=bool), (n,)).copy()
        self.ground_down_m = np.broadcast_to(np.asarray(ground_down_m, dtype=float), (n,)).copy()
        self.u = np.tile(self.rotor_min, (4, 1)) if self.motors else np.zeros((4, n))
        self.on_ground = self.ground & (self.x[2] >= self.ground_down_m)
        self.ground_contacts = np.zeros(n, dtype=int)

    def set_input(self, u) -> None:
        """(4, N): (F, tau_x, tau_y, tau_z) per plant with motors off, 4 rotor speed commands
        [rad/s] per plant with motors on."""
        u = np.array(u, dtype=float)
        if u.shape != (4, self.n):
            raise ValueError(f"BatchPlant.set_input: shape (4, {self.n}) expected, got {u.shape}")
        self.u = u

    # -- the pieces of ``derivative``, on arrays ------------------------------------------------
    def mass_inertia(self, t: float) -> list:
        """[m, Ixx, Iyy, Izz] at t, each an array over the plants (``PlantParams.mass_inertia``)."""
        p = [self.mass, self.inertia[0], self.inertia[1], self.inertia[2]]
        for idx, w, ph, a in self.variations:
            p[idx] = p[idx] + a * math.sin(w * t + ph)
        return p

    def wind(self, t: float) -> np.ndarray:
        if self._gust_shared:
            s = math.sin(self.gust_omega[0] * t)
        else:
            s = np.array([math.sin(w * t) for w in self.gust_omega])
        return self.wind_ned + self.gust_amp * s

    def wrench(self, x, u) -> tuple:
        if not self.motors:
            return u[0], u[1], u[2], u[3]
        w0, w1, w2, w3 = x[13] * x[13], x[14] * x[14], x[15] * x[15], x[16] * x[16]
        a = self.alloc
        return tuple(a[r][0] * w0 + a[r][1] * w1 + a[r][2] * w2 + a[r][3] * w3 for r in range(4))

    def derivative(self, t: float, x: np.ndarray, u: np.ndarray, cmd) -> np.ndarray:
        """``dynamics.derivative`` for every plant: (17, N). ``cmd``: the clamped rotor commands."""
        vx, vy, vz = x[3], x[4], x[5]
        qw, qx, qy, qz = x[6], x[7], x[8], x[9]
        wx, wy, wz = x[10], x[11], x[12]
        m, jx, jy, jz = self.mass_inertia(t)
        F, tx, ty, tz = self.wrench(x, u)
        b3x = 2.0 * (qx * qz + qw * qy)
        b3y = 2.0 * (qy * qz - qw * qx)
        b3z = 1.0 - 2.0 * (qx * qx + qy * qy)
        fx, fy, fz = self.force_dist
        if self.drag:
            wn = self.wind(t)
            rx, ry, rz = vx - wn[0], vy - wn[1], vz - wn[2]
            dl, dq = self.drag_lin, self.drag_quad
            fx = fx - (dl[0] * rx + dq[0] * np.abs(rx) * rx)
            fy = fy - (dl[1] * ry + dq[1] * np.abs(ry) * ry)
            fz = fz - (dl[2] * rz + dq[2] * np.abs(rz) * rz)
        d = np.empty_like(x)
        d[0], d[1], d[2] = vx, vy, vz
        nF = -F
        d[3] = (nF * b3x + fx) / m
        d[4] = (nF * b3y + fy) / m
        d[5] = self.g + (nF * b3z + fz) / m
        d[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
        d[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
        d[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
        d[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
        dtx, dty, dtz = self.torque_dist
        d[10] = ((jy - jz) * wy * wz + tx + dtx) / jx
        d[11] = ((jz - jx) * wz * wx + ty + dty) / jy
        d[12] = ((jx - jy) * wx * wy + tz + dtz) / jz
        if self.lag:
            d[13:17] = self.k_motor * (cmd - x[13:17])
        else:
            d[13:17] = 0.0
        return d

    def step(self, dt: float) -> None:
        """One RK4 step of every plant (``rk4_step_reference``), then ground contact
        (``Plant.step``)."""
        x, u, t = self.x, self.u, self.t
        cmd = None
        if self.motors:
            cmd = np.minimum(np.maximum(u, self.rotor_min), self.rotor_max)
            if not self.lag:  # no lag: the commanded speeds act during this step
                x = x.copy()
                x[13:17] = cmd
        h2 = 0.5 * dt
        k1 = self.derivative(t, x, u, cmd)
        k2 = self.derivative(t + h2, x + h2 * k1, u, cmd)
        k3 = self.derivative(t + h2, x + h2 * k2, u, cmd)
        k4 = self.derivative(t + dt, x + dt * k3, u, cmd)
        d6 = dt / 6.0
        xn = x + d6 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        n = np.sqrt(xn[6] * xn[6] + xn[7] * xn[7] + xn[8] * xn[8] + xn[9] * xn[9])
        xn[6:10] /= n
        self.t += dt
        self._ground(xn)
        self.x = xn

    def _ground(self, xn: np.ndarray) -> None:
        below = self.ground & (xn[2] >= self.ground_down_m)
        if not below.any():
            self.on_ground[:] = False
            return
        self.ground_contacts += below & ~self.on_ground
        xn[2] = np.where(below, self.ground_down_m, xn[2])
        F = self.wrench(xn, self.u)[0]
        m = self.mass_inertia(self.t)[0]
        b3z = 1.0 - 2.0 * (xn[7] * xn[7] + xn[8] * xn[8])
        lifting = -F * b3z + m * self.g + self.force_dist[2] < 0.0
        rest = below & ~lifting
        xn[3:6, rest] = 0.0
        xn[10:13, rest] = 0.0
        up = below & lifting
        xn[5] = np.where(up, np.minimum(xn[5], 0.0), xn[5])
        self.on_ground = rest

    def column(self, j: int) -> "PlantColumn":
        """Plant j as the closed loop sees a ``Plant`` (stepped by the batch, not by itself)."""
        return PlantColumn(self, j)


class PlantColumn:
    """One plant of a ``BatchPlant`` with ``Plant``'s reading interface: ``x`` (a list),
    ``t``, ``on_ground``, ``ground_contacts``, ``set_input``, ``truth``."""

    reference = False

    def __init__(self, batch: BatchPlant, j: int):
        self.batch, self.j = batch, j

    @property
    def x(self) -> list:
        return self.batch.x[:, self.j].tolist()

    @property
    def t(self) -> float:
        return self.batch.t

    @property
    def on_ground(self) -> bool:
        return bool(self.batch.on_ground[self.j])

    @property
    def ground_contacts(self) -> int:
        return int(self.batch.ground_contacts[self.j])

    def set_input(self, u) -> None:
        self.batch.u[:, self.j] = u

    def truth(self):
        from sim_bridge.physics.dynamics import Plant

        b, j = self.batch, self.j
        plant = Plant(b.params[j], self.x, bool(b.ground[j]), float(b.ground_down_m[j]))
        plant.t, plant.u, plant.on_ground = b.t, b.u[:, j].tolist(), self.on_ground
        return plant.truth()

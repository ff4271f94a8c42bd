"""Thrust/torque <-> rotor speeds (paper Step 10, D10) and the normalized thrust curve.

Pure. Rows of the allocation matrix are ordered thrust, roll, pitch, yaw [D10: the paper's
matrix puts the yaw-drag row first, against its own tau = [tau1, tau2, tau3] of eq. 8]:

    [F, tau_x, tau_y, tau_z]^T = A [w1^2, w2^2, w3^2, w4^2]^T

Rotor i at (x_i, y_i) in FRD pushes b w_i^2 along -z body, so it adds ``-y_i b w_i^2`` to
roll and ``x_i b w_i^2`` to pitch; its drag reaction is ``+c w_i^2`` about +z (FRD, i.e.
clockwise seen from above) for a rotor spinning counter-clockwise seen from above, and the
opposite for a clockwise rotor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offboard.core.params import VehicleParams

# Motor layouts: (x_i, y_i) as multiples of the arm length, and spin (+1 CCW seen from above).
# quad_x in PX4 order: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW.
# quad_plus in PX4 order: 1 right CCW, 2 left CCW, 3 front CW, 4 rear CW.
_S = 1.0 / math.sqrt(2.0)
LAYOUTS = {
    "quad_x": (((_S, _S), 1), ((-_S, -_S), 1), ((_S, -_S), -1), ((-_S, _S), -1)),
    "quad_plus": (((0.0, 1.0), 1), ((0.0, -1.0), 1), ((1.0, 0.0), -1), ((-1.0, 0.0), -1)),
}


def allocation_matrix(v: VehicleParams) -> np.ndarray:
    """A with [F, tau_x, tau_y, tau_z] = A @ w^2."""
    b, c, arm = v.rotor_thrust_coeff, v.rotor_drag_coeff, v.arm_length_m
    cols = []
    for (x, y), spin in LAYOUTS[v.frame]:
        cols.append([b, -y * arm * b, x * arm * b, spin * c])
    return np.array(cols).T


@dataclass(frozen=True)
class Allocation:
    rotor_speed_sq: np.ndarray  # w_i^2 [(rad/s)^2], within limits
    wrench: np.ndarray  # achieved [F, tau_x, tau_y, tau_z]
    rp_scaled: bool  # roll/pitch torque had to be reduced
    thrust_clamped: bool
    yaw_scaled: bool

    @property
    def saturated(self) -> bool:
        return self.rp_scaled or self.thrust_clamped or self.yaw_scaled


MIXERS = ("priority", "clip")


class Mixer:
    """Wrench -> rotor speeds.

    ``priority`` (PX4's airmode-off desaturation, PX4-Autopilot
    src/modules/control_allocator/ControlAllocation/ControlAllocationSequentialDesaturation.cpp):
    roll/pitch first (scaled down as a whole if their spread does not fit), then thrust
    (shifted), then yaw (reduced). ``clip``: w^2 = A^-1 [F, tau] and every rotor clipped to
    its own limits, no priority: what a plain mixer or an ESC does, so a saturated wrench
    loses thrust, roll, pitch and yaw in whatever proportion the clipping gives."""

    def __init__(self, v: VehicleParams, mode: str = "priority"):
        if mode not in MIXERS:
            raise ValueError(f"mixer: unknown {mode!r} (known: {', '.join(MIXERS)})")
        self.mode = mode
        self.A = allocation_matrix(v)
        self.A_inv = np.linalg.inv(self.A)
        self.lo = v.rotor_speed_min_rad_s**2
        self.hi = v.rotor_speed_max_rad_s**2

    def allocate(self, thrust_n: float, torque_frd_nm: np.ndarray) -> Allocation:
        col_f, col_x, col_y, col_z = self.A_inv.T  # contributions per unit of each input
        lo, hi = self.lo, self.hi
        rp = torque_frd_nm[0] * col_x + torque_frd_nm[1] * col_y
        yaw = torque_frd_nm[2] * col_z
        base = thrust_n * col_f  # uniform: thrust alone spreads evenly
        w2 = base + rp + yaw
        if np.all(w2 >= lo) and np.all(w2 <= hi):
            return Allocation(w2, self.A @ w2, False, False, False)
        if self.mode == "clip":
            w2 = np.clip(w2, lo, hi)
            achieved = self.A @ w2
            rp_short = not np.allclose(achieved[1:3], np.asarray(torque_frd_nm[:2], dtype=float))
            return Allocation(w2, achieved, bool(rp_short), not math.isclose(achieved[0], thrust_n),
                              not math.isclose(achieved[3], float(torque_frd_nm[2])))
        rp_scaled = thrust_clamped = yaw_scaled = False
        span = float(rp.max() - rp.min())
        if span > hi - lo:
            rp = rp * ((hi - lo) / span)
            rp_scaled = True
        # Uniform thrust level t (w^2 = t + rp) must satisfy lo - min(rp) <= t <= hi - max(rp).
        t = float(base[0])
        t_lo, t_hi = lo - float(rp.min()), hi - float(rp.max())
        if t < t_lo or t > t_hi:
            t = min(max(t, t_lo), t_hi)
            thrust_clamped = True
        w2 = t + rp
        # Largest yaw fraction that keeps every rotor inside its limits.
        k = 1.0
        for i in range(4):  # divide only where the limit binds: a tiny yaw would overflow
            if yaw[i] > 0.0 and k * yaw[i] > hi - w2[i]:
                k = (hi - w2[i]) / yaw[i]
            elif yaw[i] < 0.0 and k * yaw[i] < lo - w2[i]:
                k = (lo - w2[i]) / yaw[i]
        k = max(k, 0.0)
        if k < 1.0:
            yaw_scaled = True
        w2 = np.clip(w2 + k * yaw, lo, hi)
        return Allocation(w2, self.A @ w2, rp_scaled, thrust_clamped, yaw_scaled)


@dataclass(frozen=True)
class ThrustCurve:
    """PX4's model F / F_max = (1 - k) u + k u^2, u in [0, 1] (THR_MDL_FAC = k)."""

    thrust_max_n: float
    factor: float = 0.0

    @classmethod
    def from_hover(cls, hover_throttle: float, hover_thrust_n: float, factor: float = 0.0) -> "ThrustCurve":
        frac = (1.0 - factor) * hover_throttle + factor * hover_throttle**2
        return cls(hover_thrust_n / frac, factor)

    @classmethod
    def for_vehicle(cls, v: VehicleParams, gravity_m_s2: float) -> "ThrustCurve":
        if v.hover_throttle is not None:
            return cls.from_hover(v.hover_throttle, v.mass_kg * gravity_m_s2, v.thrust_model_factor)
        return cls(v.thrust_max_n, v.thrust_model_factor)

    def to_norm(self, thrust_n: float) -> float:
        f = min(max(thrust_n / self.thrust_max_n, 0.0), 1.0)
        k = self.factor
        if k < 1e-9:
            return f
        # k u^2 + (1 - k) u - f = 0, positive root
        u = (-(1.0 - k) + math.sqrt((1.0 - k) ** 2 + 4.0 * k * f)) / (2.0 * k)
        return min(u, 1.0)  # rounding gives 1 + 2e-16 at f = 1

    def to_newton(self, thrust_norm: float) -> float:
        u = min(max(thrust_norm, 0.0), 1.0)
        return self.thrust_max_n * ((1.0 - self.factor) * u + self.factor * u * u)

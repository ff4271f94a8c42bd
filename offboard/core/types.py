"""Typed values passed between layers (pure data). NED world, FRD body, q = [w, x, y, z]."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple, Optional

import numpy as np


@dataclass(frozen=True)
class VehicleState:
    """What the controller knows of the vehicle at time ``t_s`` (vehicle clock)."""

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    q_wxyz: np.ndarray
    rate_frd_rad_s: np.ndarray

    def is_finite(self) -> bool:
        # a sum is finite only if every term is (and no overflow happened, which is as bad)
        return math.isfinite(self.t_s + float(self.pos_ned_m.sum() + self.vel_ned_m_s.sum()
                                              + self.q_wxyz.sum() + self.rate_frd_rad_s.sum()))


@dataclass(frozen=True)
class Reference:
    """Position reference and its derivatives (NED). jerk and snap are None where the
    trajectory has none (then the rate feed-forward falls back to filtering, D12)."""

    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    acc_ned_m_s2: np.ndarray
    jerk_ned_m_s3: Optional[np.ndarray] = None
    snap_ned_m_s4: Optional[np.ndarray] = None
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    yaw_acc_rad_s2: float = 0.0


class Limits(NamedTuple):
    """Which limits a controller step hit (a NamedTuple: built every cycle, cheap)."""

    tilt_clamped: bool = False
    thrust_clamped: bool = False
    n_hat_clamped: bool = False
    K_hat_clamped: bool = False
    bias_clamped: bool = False
    torque_clamped: bool = False
    rotors_saturated: bool = False  # the wrench asked for needs a rotor speed outside its range


@dataclass(slots=True)  # not frozen: built every cycle and a frozen init costs 2 us; read-only by contract
class ControlOutput:
    """One step of a cascade: all three outputs of docs/control.md plus its internals.

    ``valid`` is False when inputs were not finite; the numbers are then the last good ones
    or zeros, and must not be sent.
    """

    valid: bool
    thrust_n: float
    thrust_norm: float
    torque_frd_nm: np.ndarray
    rate_cmd_frd_rad_s: np.ndarray  # sliding-manifold rate (output `rates`)
    q_d_wxyz: np.ndarray  # desired attitude (output `attitude`)
    # internals, for logs, the bus and tests
    e_pos_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    e_vel_ned_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    e_att: np.ndarray = field(default_factory=lambda: np.zeros(3))  # vec(q_e)
    e0: float = 1.0
    s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    K_hat: np.ndarray = field(default_factory=lambda: np.zeros(3))
    n_hat: np.ndarray = field(default_factory=lambda: np.zeros(3))
    d_hat: np.ndarray = field(default_factory=lambda: np.zeros(3))
    w_d_frd_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    limits: Limits = Limits()

"""Gains from the vehicle (D17, ours): the rule behind ``attitude.gains: auto`` and
``position.gains: auto``. Pure. docs/vehicles.md explains each line.

Inputs, all from the vehicle file (and, for the ``rates``/``attitude`` outputs, the
autopilot's rate-loop bandwidth):

    tau_max_i  torque the rotors can add about axis i at hover thrust, from the allocation
               matrix and the rotor limits (offboard.core.allocation)            [N m]
    alpha_i    = tau_max_i / J_i, the angular acceleration authority          [rad/s^2]
    w_motor    = 1 / motor_time_constant_s                                    [rad/s]

The rule keeps the shape of the default preset's tuning (gamma2 / gamma1 = 3, eps = 0.1,
mu1 / w_s = 0.39, which gives the manifold bandwidth w_s = 7.7 rad/s on paper_3kg) and scales
it to the vehicle:

    w_s      = min(7.7, w_motor / 6.4, sqrt(alpha_xy / 0.2), 0.65 w_rate_loop)
               the manifold bandwidth (attitude.manifold_bandwidth_rad_s): below the rotors'
               lag, low enough that a 0.2 rad error at w_s needs no more than the authority,
               and inside the autopilot's rate loop when it closes the rates
    gamma1, gamma2, mu1 = (2, 6, 3) * w_s / 7.7,  eps = 0.1
    K_max    = min(10, 0.75 alpha_xy)          the switching gain cannot ask beyond the rotors
    yaw_gain_scale = clip(1.88 sqrt(alpha_z / alpha_xy), 0.05, 1)   (0.2 on paper_3kg, the old default)
    ref_acc_max  = 0.6 alpha_xy, 0.6 alpha_xy, 0.6 alpha_z      (D16)
    ref_rate_max = min(6, sqrt(ref_acc pi / 2)) per axis      (a quarter turn, accelerating
                                                                then braking at ref_acc)
    m_xy     = min(0.8, w_s / 9.6),  m_z = 1.25 m_xy             the position loop ~10x slower
    approach_speed = 1.35 / T_rev,  T_rev = 2 sqrt(pi / alpha_xy)     (D18) only where the
               torque authority binds w_s (else none): T_rev is the time a bang-bang reversal
               of the tilt from +45 to -45 degrees takes; from far away the vehicle covers at
               most about 1.35 m while the attitude turns the thrust around

AUTO_KEYS lists the keys the rule fills; a key set in the preset that says ``gains: auto`` (or
in a preset extending it, or with --set) wins over the rule.
"""

from __future__ import annotations

import math

import numpy as np

from offboard.core.allocation import allocation_matrix
from offboard.core.params import VehicleParams

AUTO_KEYS = {"attitude": ("gamma1", "gamma2", "eps", "mu1", "K_max", "yaw_gain_scale", "ref_acc_max_rad_s2",
                          "ref_rate_max_rad_s"),
             "position": ("m", "approach_speed_m_s")}
DEFAULT_BANDWIDTH_RAD_S = 7.7  # the default preset's manifold bandwidth (gamma1 2, gamma2 6, eps 0.1)


def hover_torque_authority_nm(v: VehicleParams, gravity_m_s2: float) -> tuple[float, float, float]:
    """Largest torque about each body axis alone that the rotors can add to hover thrust
    without leaving [w_min^2, w_max^2] (the thrust held at m g)."""
    A_inv = np.linalg.inv(allocation_matrix(v))
    w2_hover = A_inv @ np.array([v.mass_kg * gravity_m_s2, 0.0, 0.0, 0.0])
    lo, hi = v.rotor_speed_min_rad_s ** 2, v.rotor_speed_max_rad_s ** 2
    out = []
    for axis in (1, 2, 3):
        col = A_inv[:, axis]  # w^2 per N m about this axis
        k = math.inf
        for i in range(4):
            if col[i] > 0.0:
                k = min(k, (hi - w2_hover[i]) / col[i], (w2_hover[i] - lo) / col[i])
            elif col[i] < 0.0:
                k = min(k, (w2_hover[i] - lo) / -col[i], (hi - w2_hover[i]) / -col[i])
        out.append(max(k, 0.0))
    return tuple(out)


def vehicle_gains(v: VehicleParams, gravity_m_s2: float, rate_loop_bandwidth_rad_s: float | None = None) -> dict:
    """The rule's inputs and outputs: {"inputs": {...}, "attitude": {...}, "position": {...}}
    (the two sections as YAML keys of AttitudeGains / PositionGains)."""
    tau = hover_torque_authority_nm(v, gravity_m_s2)
    alpha = tuple(t / j for t, j in zip(tau, v.inertia_kg_m2))
    a_xy = min(alpha[0], alpha[1])
    w_motor = math.inf if v.motor_time_constant_s <= 0.0 else 1.0 / v.motor_time_constant_s
    limits = {"default": DEFAULT_BANDWIDTH_RAD_S, "motor": w_motor / 6.4, "authority": math.sqrt(a_xy / 0.2)}
    if rate_loop_bandwidth_rad_s is not None:
        limits["rate_loop"] = 0.65 * rate_loop_bandwidth_rad_s
    w_s = min(limits.values())
    binding = min(limits, key=limits.get)
    k = w_s / DEFAULT_BANDWIDTH_RAD_S
    acc = (0.6 * alpha[0], 0.6 * alpha[1], 0.6 * alpha[2])
    rate = tuple(min(6.0, math.sqrt(a * math.pi / 2.0)) for a in acc)
    m_xy = min(0.8, w_s / 9.6)
    t_rev = 2.0 * math.sqrt(math.pi / a_xy)  # D18: a 90 degree tilt reversal, bang-bang at alpha_xy
    r3 = lambda x: float(f"{x:.3g}")  # noqa: E731 - figures a user reads, three digits
    return {
        "inputs": {"torque_authority_nm": [r3(t) for t in tau], "alpha_rad_s2": [r3(a) for a in alpha],
                   "thrust_to_weight": r3(v.thrust_max_n / (v.mass_kg * gravity_m_s2)),
                   "motor_bandwidth_rad_s": None if math.isinf(w_motor) else r3(w_motor),
                   "rate_loop_bandwidth_rad_s": rate_loop_bandwidth_rad_s,
                   "bandwidth_limits_rad_s": {n: r3(x) for n, x in limits.items()},
                   "binding": binding},
        "attitude": {"gamma1": r3(2.0 * k), "gamma2": r3(6.0 * k), "eps": 0.1, "mu1": r3(3.0 * k),
                     "K_max": r3(min(10.0, 0.75 * a_xy)),
                     "yaw_gain_scale": r3(min(max(1.88 * math.sqrt(alpha[2] / a_xy), 0.05), 1.0)),
                     "ref_acc_max_rad_s2": [r3(a) for a in acc], "ref_rate_max_rad_s": [r3(r) for r in rate]},
        "position": {"m": [r3(m_xy), r3(m_xy), r3(1.25 * m_xy)], "approach_speed_m_s": r3(1.35 / t_rev) if binding == "authority" else None},
    }

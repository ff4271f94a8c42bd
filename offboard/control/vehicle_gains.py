"""Gains from the vehicle (D17, ours): the rule behind ``attitude.gains: auto`` and
``position.gains: auto``. Pure. docs/vehicles.md explains each line.

Inputs, all from the vehicle file (and, for the ``rates``/``attitude`` outputs, the
autopilot's rate-loop bandwidth):

    tau_max_i  torque the rotors can add about axis i at hover thrust, from the allocation
               matrix and the rotor limits (offboard.core.allocation)            [N m]
    alpha_i    = tau_max_i / J_i, the angular acceleration authority          [rad/s^2]
    w_motor    = 1 / motor_time_constant_s                                    [rad/s]

The rule keeps the shape of the default preset's manifold (gamma2 / gamma1 = 3, eps = 0.1,
the manifold bandwidth w_s = 7.7 rad/s on paper_3kg) and scales it to the vehicle:

    c_max    = min(0.5 w_motor, 0.25 rate_hz)      (D19) the reaching loop's gain
               mu1 + K_hat / phi at the clamp: below the rotors, and c dt a quarter of the
               explicit-Euler limit at the loop rate
    w_s      = min(7.7, w_motor / 3.5, sqrt(alpha_xy / 0.2), 0.8 c_max, 0.65 w_rate_loop)
               the manifold bandwidth (attitude.manifold_bandwidth_rad_s): the rotors' lag
               costs at most 16 degrees of phase there (atan(1 / 3.5)), low enough that a
               0.2 rad error at w_s needs no more than the authority, below the reaching
               loop, and inside the autopilot's rate loop when it closes the rates
    gamma1, gamma2 = (2, 6) * w_s / 7.7,  eps = 0.1
    K_max    = min(10, 0.75 alpha_xy)          the switching gain cannot ask beyond the rotors
    c0       = min(2 w_s, 0.8 c_max)            (D19) the reaching gain at rest (K_hat = K0)
    phi      = max((K_max - K0) / (c_max - c0), 2 K0 / c0),  mu1 = c0 - K0 / phi,
               dead_zone = 0.3 phi
    yaw_gain_scale = clip(1.88 sqrt(alpha_z / alpha_xy), 0.05, 1)   (0.2 on paper_3kg)
    ref_acc_max  = 0.6 alpha_xy, 0.6 alpha_xy, 0.6 alpha_z      (D16)
    ref_rate_max = min(6, sqrt(ref_acc pi / 2)) per axis      (a quarter turn, accelerating
                                                                then braking at ref_acc)
    w_p      = w_s / 3.85 across, w_z = max(1.25 w_p, min(2.5, w_motor / 8)) along z   (D20)
    m, n_hat0, stiffness, bias_gamma = 0.75 w, w, 0.25 w^2, 0.625 w^2 per axis: the outer
               poles at 0.45 w and (0.65 +- 0.79j) w
    observer_bandwidth = min(5 w_p, w_motor / 4)     (D21, D22) the velocity observer's poles
    approach_speed = 1.35 / T_rev,  T_rev = 2 sqrt(pi / alpha_xy)     (D18) T_rev is the time
               a bang-bang reversal of the tilt from +45 to -45 degrees takes; from far away
               the vehicle covers at most about 1.35 m while the attitude turns the thrust around

AUTO_KEYS lists the keys the rule fills; a key set in the preset that says ``gains: auto`` (or
in a preset extending it, or with --set) wins over the rule.
"""

from __future__ import annotations

import math

import numpy as np

from offboard.core.allocation import allocation_matrix
from offboard.core.params import VehicleParams

AUTO_KEYS = {"attitude": ("gamma1", "gamma2", "eps", "mu1", "K_max", "phi", "dead_zone", "yaw_gain_scale",
                          "ref_acc_max_rad_s2", "ref_rate_max_rad_s"),
             "position": ("m", "n_hat0", "stiffness", "bias_gamma", "observer_bandwidth_rad_s",
                          "approach_speed_m_s")}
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


def vehicle_gains(v: VehicleParams, gravity_m_s2: float, rate_loop_bandwidth_rad_s: float | None = None,
                  rate_hz: float | None = None, K_hat0: float = 0.5) -> dict:
    """The rule's inputs and outputs: {"inputs": {...}, "attitude": {...}, "position": {...}}
    (the two sections as YAML keys of AttitudeGains / PositionGains). ``rate_hz``: the
    controller's loop rate (None: no limit from it); ``K_hat0``: the smallest initial
    switching gain of the preset (the reaching loop's gain at rest depends on it)."""
    tau = hover_torque_authority_nm(v, gravity_m_s2)
    alpha = tuple(t / j for t, j in zip(tau, v.inertia_kg_m2))
    a_xy = min(alpha[0], alpha[1])
    if not a_xy > 0.0:  # the rule scales everything from the torque left at hover
        raise ValueError(f"the rotors leave no roll/pitch torque at hover (thrust_max_n {v.thrust_max_n:.3g} N "
                         f"for a weight of {v.mass_kg * gravity_m_s2:.3g} N): gains: auto needs a vehicle "
                         "that can hover with torque to spare")
    w_motor = math.inf if v.motor_time_constant_s <= 0.0 else 1.0 / v.motor_time_constant_s
    # the reaching loop (s_dot = -(mu1 + K/phi) s inside the boundary layer): at most half the
    # rotors' bandwidth and a quarter of the loop rate (discrete sliding mode: the layer must
    # hold the switching gain's step, K dt, with margin; Gao, Wang & Homaifa 1995)
    reach = {"motor": 0.5 * w_motor} if math.isfinite(w_motor) else {}
    if rate_hz is not None:
        reach["rate"] = 0.25 * rate_hz
    c_max = min(reach.values()) if reach else 50.0  # neither bounds it: 50 rad/s
    limits = {"default": DEFAULT_BANDWIDTH_RAD_S, "motor": w_motor / 3.5, "authority": math.sqrt(a_xy / 0.2),
              "reaching": 0.8 * c_max}
    if not math.isfinite(w_motor):  # no motor lag: no limit from the rotors
        del limits["motor"]
    if rate_loop_bandwidth_rad_s is not None:
        limits["rate_loop"] = 0.65 * rate_loop_bandwidth_rad_s
    w_s = min(limits.values())
    binding = min(limits, key=limits.get)
    k = w_s / DEFAULT_BANDWIDTH_RAD_S
    acc = (0.6 * alpha[0], 0.6 * alpha[1], 0.6 * alpha[2])
    rate = tuple(min(6.0, math.sqrt(a * math.pi / 2.0)) for a in acc)
    K_max = min(10.0, 0.75 * a_xy)
    # D19: the reaching loop's gain c = mu1 + K_hat / phi is c0 at rest (K_hat0) and c_max at
    # the clamp (K_max): phi and mu1 follow; the layer is wide where the loop is slow
    c0 = min(2.0 * w_s, 0.8 * c_max)
    K0 = min(K_hat0, 0.5 * K_max)
    # (the layer no thinner than keeps mu1 >= c0 / 2: at a fast loop on fast rotors c_max is
    # far above c0 and the rest would go to the switching term)
    phi = max((K_max - K0) / (c_max - c0), 2.0 * K0 / c0)
    mu1 = c0 - K0 / phi
    # D20: the outer poles from one bandwidth w_p, 3.85 times below the manifold's (the attitude
    # loop must settle the tilt the position loop asks for): m = 0.75 w_p, n_hat0 = w_p,
    # stiffness 0.25 w_p^2, bias rate 0.625 w_p^2 (poles -0.45 w_p, -0.65 w_p +- 0.78j w_p);
    # z 1.25 times faster (it needs no tilt)
    w_p = w_s / 3.85
    # vertically no tilt is needed: the thrust answers through the rotors' lag alone, so the
    # z loop may be faster than the horizontal one, up to 2.5 rad/s (paper_3kg's) and an
    # eighth of the rotors' bandwidth (a heavy vehicle must hold its altitude against a mass
    # error even where its attitude loop is slow)
    w_z = max(1.25 * w_p, min(2.5, w_motor / 8.0))
    w_pos = (w_p, w_p, w_z)
    t_rev = 2.0 * math.sqrt(math.pi / a_xy)  # D18: a 90 degree tilt reversal, bang-bang at alpha_xy
    r3 = lambda x: float(f"{x:.3g}")  # noqa: E731 - figures a user reads, three digits
    return {
        "inputs": {"torque_authority_nm": [r3(t) for t in tau], "alpha_rad_s2": [r3(a) for a in alpha],
                   "thrust_to_weight": r3(v.thrust_max_n / (v.mass_kg * gravity_m_s2)),
                   "motor_bandwidth_rad_s": None if math.isinf(w_motor) else r3(w_motor),
                   "rate_loop_bandwidth_rad_s": rate_loop_bandwidth_rad_s,
                   "rate_hz": rate_hz,
                   "bandwidth_limits_rad_s": {n: r3(x) for n, x in limits.items()},
                   "binding": binding,
                   "reaching_limits_rad_s": {n: r3(x) for n, x in reach.items()},
                   "reaching_rad_s": [r3(c0), r3(c_max)],
                   "position_bandwidth_rad_s": [r3(w_p), r3(w_z)]},
        "attitude": {"gamma1": r3(2.0 * k), "gamma2": r3(6.0 * k), "eps": 0.1, "mu1": r3(mu1),
                     "K_max": r3(K_max), "phi": r3(phi), "dead_zone": r3(0.3 * phi),
                     "yaw_gain_scale": r3(min(max(1.88 * math.sqrt(alpha[2] / a_xy), 0.05), 1.0)),
                     "ref_acc_max_rad_s2": [r3(a) for a in acc], "ref_rate_max_rad_s": [r3(r) for r in rate]},
        "position": {"m": [r3(0.75 * w) for w in w_pos], "n_hat0": [r3(w) for w in w_pos],
                     "stiffness": [r3(0.25 * w * w) for w in w_pos],
                     "bias_gamma": [r3(0.625 * w * w) for w in w_pos],
                     # D21, D22: the velocity observer five times the outer loop, below a
                     # quarter of the rotors' bandwidth
                     "observer_bandwidth_rad_s": r3(min(5.0 * w_p, 0.25 * w_motor)),
                     "approach_speed_m_s": r3(1.35 / t_rev)},
    }

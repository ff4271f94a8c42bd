"""Figures of a flight from its per-step record (pure; arrays in, numbers out).

The keys are the JSON interface of ``offboard simulate`` / ``demo`` (docs/control.md, "`simulate --json` keys").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def reach_time_bound_s(mu1: float, s0: np.ndarray, K_min: float) -> float | None:
    """Paper eq. (t9): t_r <= 2/mu1 ln((mu1 V(0)^1/2 + rho) / rho), V = 1/2 |s|^2,
    rho = sqrt(2) mu2. For s_dot = -mu1 s - K sign(s) one has V_dot <= -mu1 V - sqrt(2) K_min V^1/2,
    so mu2 = min K_hat(0) (K_hat never decreases). None when K_min = 0 (no finite bound)."""
    if K_min <= 0.0:
        return None
    rho = math.sqrt(2.0) * K_min
    v0 = 0.5 * float(np.dot(s0, s0))
    return 2.0 / mu1 * math.log((mu1 * math.sqrt(v0) + rho) / rho)


def total_variation_per_s(x: np.ndarray, duration_s: float) -> float:
    """sum_k sum_i |x_i[k+1] - x_i[k]| / duration."""
    if len(x) < 2 or duration_s <= 0.0:
        return 0.0
    return float(np.abs(np.diff(x, axis=0)).sum() / duration_s)


@dataclass(frozen=True)
class FlightFigures:
    pos_rmse_m: float
    pos_rmse_settled_m: float
    pos_err_max_settled_m: float
    final_pos_err_m: float
    alt_offset_settled_m: float  # mean altitude error after settling (+: above the reference)
    att_err_max_settled: float  # max |vec(q_e)| after att settle time
    att_err_final: float
    reach_time_s: float | None
    reach_time_bound_s: float | None
    reach_bound_holds: bool | None
    torque_tv: float  # total variation of the torque per second [N m / s]
    K_hat_max: float
    n_hat_max: float
    saturated_fraction: float
    altitude_lost_m: float  # largest descent below the start altitude
    ground_contacts: int
    nan: bool
    sim_s: float

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def flight_figures(t: np.ndarray, e_pos: np.ndarray, e_att: np.ndarray, s: np.ndarray, torque: np.ndarray,
                   K_hat: np.ndarray, n_hat: np.ndarray, saturated: np.ndarray, pos: np.ndarray,
                   settle_time_s: float, att_settle_time_s: float, reach_threshold: float,
                   mu1: float, K_hat0_min: float, ground_contacts: int, nan: bool) -> FlightFigures:
    n = len(t)
    if n == 0:
        nanf = float("nan")
        return FlightFigures(nanf, nanf, nanf, nanf, nanf, nanf, nanf, None, None, None, nanf, nanf, nanf,
                             nanf, nanf, ground_contacts, True, 0.0)
    err = np.linalg.norm(e_pos, axis=1)
    settled = t >= settle_time_s
    att_settled = t >= att_settle_time_s
    att = np.linalg.norm(e_att, axis=1)
    sn = np.linalg.norm(s, axis=1)
    below = np.nonzero(sn < reach_threshold)[0]
    reach = float(t[below[0]] - t[0]) if len(below) else None
    bound = reach_time_bound_s(mu1, s[0], K_hat0_min)
    holds = None if (bound is None or reach is None) else bool(reach <= bound)
    duration = float(t[-1] - t[0]) if n > 1 else 0.0

    def rms(x):
        return float(np.sqrt(np.mean(x * x))) if len(x) else float("nan")

    return FlightFigures(
        pos_rmse_m=rms(err),
        pos_rmse_settled_m=rms(err[settled]),
        pos_err_max_settled_m=float(err[settled].max()) if settled.any() else float("nan"),
        final_pos_err_m=float(err[-1]),
        alt_offset_settled_m=float(-e_pos[settled, 2].mean()) if settled.any() else float("nan"),
        att_err_max_settled=float(att[att_settled].max()) if att_settled.any() else float("nan"),
        att_err_final=float(att[-1]),
        reach_time_s=reach,
        reach_time_bound_s=bound,
        reach_bound_holds=holds,
        torque_tv=total_variation_per_s(torque, duration),
        K_hat_max=float(K_hat.max()),
        n_hat_max=float(n_hat.max()),
        saturated_fraction=float(np.mean(saturated)),
        altitude_lost_m=float(max(0.0, (pos[:, 2] - pos[0, 2]).max())),
        ground_contacts=int(ground_contacts),
        nan=bool(nan),
        sim_s=duration,
    )

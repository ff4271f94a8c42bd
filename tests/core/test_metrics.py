"""offboard.core.metrics against hand computation and numerical integration.

The reaching-time bound (paper eq. t9, t_r <= 2/mu1 ln((mu1 V0^1/2 + rho)/rho),
rho = sqrt(2) mu2, V = |s|^2 / 2) is checked three ways: against the closed form, against
the time the comparison equation of eq. (t5) taken with equality needs to bring V to zero
(integrated with solve_ivp), and as an upper bound on the reaching time of the reaching law
itself, s_dot = -mu1 s - K sign(s), integrated with solve_ivp and a terminal event at s = 0.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from offboard.core.metrics import flight_figures, reach_time_bound_s, total_variation_per_s

CASES = [  # mu1, K (per axis), s0
    (5.0, (0.1, 0.1, 0.1), (0.3, -0.2, 0.05)),
    (5.0, (0.1, 0.5, 2.0), (2.0, -1.0, 0.5)),
    (1.0, (1.0, 1.0, 1.0), (10.0, 0.0, -3.0)),
    (0.2, (3.0, 0.3, 1.0), (-0.01, 0.02, 0.5)),
    (20.0, (0.01, 0.02, 0.05), (1.0, 1.0, 1.0)),
]


def bound_closed_form(mu1: float, s0, K_min: float) -> float:
    V0 = 0.5 * sum(a * a for a in s0)
    rho = math.sqrt(2.0) * K_min
    return 2.0 / mu1 * math.log((mu1 * math.sqrt(V0) + rho) / rho)


def reach_time_numeric(mu1: float, K: float, s0: float) -> float:
    """Time for s_dot = -mu1 s - K sign(s) to reach s = 0 from s0 (terminal event)."""
    if s0 == 0.0:
        return 0.0
    sgn = math.copysign(1.0, s0)

    def zero(t, y):
        return y[0]

    zero.terminal = True
    # sign(s) is constant until the event; writing it as the starting sign keeps the
    # right-hand side smooth up to s = 0, where the integration stops
    sol = solve_ivp(lambda t, y: [-mu1 * y[0] - K * sgn], (0.0, 1e3), [s0], events=zero,
                    method="DOP853", rtol=1e-12, atol=1e-14)
    assert sol.status == 1 and len(sol.t_events[0]) == 1
    return float(sol.t_events[0][0])


def comparison_time_numeric(mu1: float, rho: float, V0: float) -> float:
    """Eq. (t5) with equality, V_dot = -mu1 V - rho V^1/2, written for y = V^1/2 (smooth):
    y_dot = -(mu1 y + rho) / 2; time until y = 0."""

    def zero(t, y):
        return y[0]

    zero.terminal = True
    sol = solve_ivp(lambda t, y: [-0.5 * (mu1 * y[0] + rho)], (0.0, 1e3), [math.sqrt(V0)], events=zero,
                    method="DOP853", rtol=1e-12, atol=1e-14)
    assert sol.status == 1
    return float(sol.t_events[0][0])


# --- reach_time_bound_s ----------------------------------------------------------------------

@pytest.mark.parametrize("mu1,K,s0", CASES)
def test_reach_bound_closed_form_and_comparison_system(mu1, K, s0):
    b = reach_time_bound_s(mu1, np.array(s0), min(K))
    assert b == pytest.approx(bound_closed_form(mu1, s0, min(K)), rel=1e-14)
    V0 = 0.5 * float(np.dot(s0, s0))
    assert b == pytest.approx(comparison_time_numeric(mu1, math.sqrt(2.0) * min(K), V0), rel=1e-9)


@pytest.mark.parametrize("mu1,K,s0", CASES)
def test_reach_bound_holds_for_the_reaching_law(mu1, K, s0):
    # GIVEN the decoupled reaching law per axis with gains K_i >= K_min
    t_axes = [reach_time_numeric(mu1, k, s) for k, s in zip(K, s0)]
    # the integration matches the closed form t = ln(1 + mu1 |s0| / K) / mu1 of each axis
    for t, k, s in zip(t_axes, K, s0):
        assert t == pytest.approx(math.log1p(mu1 * abs(s) / k) / mu1, rel=1e-9, abs=1e-12)
    # THEN the vector s reaches zero (its last axis) no later than the bound
    bound = reach_time_bound_s(mu1, np.array(s0), min(K))
    assert max(t_axes) <= bound
    # and the bound is not vacuous: within a factor 2 for one axis carrying all of |s|
    s_one = np.array([np.linalg.norm(s0), 0.0, 0.0])
    t_one = reach_time_numeric(mu1, min(K), float(s_one[0]))
    assert t_one <= reach_time_bound_s(mu1, s_one, min(K)) <= 2.0 * t_one * (1 + 1e-12)


def test_reach_bound_none_without_switching_gain():
    assert reach_time_bound_s(5.0, np.array([0.1, 0.2, 0.3]), 0.0) is None
    assert reach_time_bound_s(5.0, np.array([0.1, 0.2, 0.3]), -1.0) is None
    assert reach_time_bound_s(5.0, np.zeros(3), 0.3) == 0.0  # already on the surface


# --- total_variation_per_s -------------------------------------------------------------------

def test_total_variation_known_sequences():
    assert total_variation_per_s(np.array([0.0, 1.0, 0.0, 1.0]), 3.0) == pytest.approx(1.0)
    x = np.array([[0.0, 0.0], [1.0, -2.0], [3.0, -2.0]])
    assert total_variation_per_s(x, 2.0) == pytest.approx((1 + 2 + 2 + 0) / 2.0)
    assert total_variation_per_s(np.full((50, 3), 7.0), 1.0) == 0.0
    # one period of A sin(w t) has variation 4 A; five periods in 10 s -> 20 A / 10 s
    t = np.linspace(0.0, 10.0, 20001)
    A = 0.7
    assert total_variation_per_s(A * np.sin(2 * math.pi * 0.5 * t), 10.0) == pytest.approx(20 * A / 10.0, rel=1e-6)
    # degenerate
    assert total_variation_per_s(np.array([1.0]), 1.0) == 0.0
    assert total_variation_per_s(np.zeros((0, 3)), 1.0) == 0.0
    assert total_variation_per_s(np.array([0.0, 5.0]), 0.0) == 0.0


# --- flight_figures --------------------------------------------------------------------------

def figures(**kw):
    d = dict(settle_time_s=2.0, att_settle_time_s=1.0, reach_threshold=0.5, mu1=5.0, K_hat0_min=0.1,
             ground_contacts=3, nan=False)
    d.update(kw)
    return flight_figures(**d)


def test_flight_figures_by_hand():
    # five samples, numbers chosen so that every figure is a short sum
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    e_pos = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 2.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, -2.0]])
    e_att = np.array([[0.3, 0.4, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.2], [0.01, 0.0, 0.0], [0.0, 0.0, 0.001]])
    s = np.array([[1.0, 0.0, 0.0], [0.6, 0.8, 0.0], [0.0, 0.4, 0.0], [0.0, 0.0, 0.1], [0.0, 0.0, 0.0]])
    torque = np.array([[0.0, 0.0, 0.0], [1.0, -1.0, 0.0], [1.0, 0.0, 0.5], [0.0, 0.0, 0.5], [0.0, 0.0, 0.0]])
    K_hat = np.array([[0.1, 0.1, 0.1], [0.2, 0.1, 0.1], [0.3, 0.4, 0.1], [0.3, 0.4, 0.1], [0.3, 0.4, 0.1]])
    n_hat = np.array([[1.0, 1.0, 1.0], [1.0, 1.5, 1.0], [1.0, 1.5, 2.5], [1.0, 1.5, 2.5], [1.0, 1.5, 2.5]])
    saturated = np.array([True, True, False, False, True])
    pos = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -0.5], [0.0, 0.0, -0.2], [0.0, 0.0, -2.0], [0.0, 0.0, -3.0]])
    f = figures(t=t, e_pos=e_pos, e_att=e_att, s=s, torque=torque, K_hat=K_hat, n_hat=n_hat,
                saturated=saturated, pos=pos)
    # |e_pos| = 5, 2, 1, 1, 2; settled (t >= 2): 1, 1, 2
    assert f.pos_rmse_m == pytest.approx(math.sqrt((25 + 4 + 1 + 1 + 4) / 5))
    assert f.pos_rmse_settled_m == pytest.approx(math.sqrt((1 + 1 + 4) / 3))
    assert f.pos_err_max_settled_m == pytest.approx(2.0)
    assert f.final_pos_err_m == pytest.approx(2.0)
    # settled e_z = 0, -1, -2 (NED: negative = above the reference) -> 1 m above on average
    assert f.alt_offset_settled_m == pytest.approx(1.0)
    # |e_att| = 0.5, 0.1, 0.2, 0.01, 0.001; settled (t >= 1): max 0.2
    assert f.att_err_max_settled == pytest.approx(0.2)
    assert f.att_err_final == pytest.approx(0.001)
    # |s| = 1, 1, 0.4, ...: first below 0.5 at t = 2
    assert f.reach_time_s == pytest.approx(2.0)
    assert f.reach_time_bound_s == pytest.approx(2 / 5.0 * math.log((5.0 * math.sqrt(0.5) + math.sqrt(2) * 0.1)
                                                                      / (math.sqrt(2) * 0.1)))
    assert f.reach_bound_holds is (2.0 <= f.reach_time_bound_s)
    # torque steps: |1|+|1| + |0.5|+|1| + |1| + |0.5| = 5 over 4 s
    assert f.torque_tv == pytest.approx(5.0 / 4.0)
    assert f.K_hat_max == pytest.approx(0.4) and f.n_hat_max == pytest.approx(2.5)
    assert f.saturated_fraction == pytest.approx(3 / 5)
    # start at -1 (1 m up), lowest point -0.2: 0.8 m lost
    assert f.altitude_lost_m == pytest.approx(0.8)
    assert f.ground_contacts == 3 and f.nan is False and f.sim_s == pytest.approx(4.0)
    d = f.as_dict()
    assert d["pos_rmse_m"] == f.pos_rmse_m and d["reach_bound_holds"] is f.reach_bound_holds


def test_flight_figures_synthetic_run():
    # GIVEN 10 s at 100 Hz starting at t0 = 5 s: an exponentially settling position error,
    # a sliding variable s = s0 exp(-t), saturation for the first 1.5 s, a climb with a dip
    dt = 0.01
    t = 5.0 + dt * np.arange(1001)
    tau = t - t[0]
    e_pos = np.stack([2.0 * np.exp(-tau), np.zeros_like(tau), 0.1 * np.ones_like(tau)], axis=1)
    e_att = np.stack([0.2 * np.exp(-3 * tau), np.zeros_like(tau), np.zeros_like(tau)], axis=1)
    s0 = np.array([0.6, 0.0, -0.8])
    s = s0[None, :] * np.exp(-tau)[:, None]
    torque = np.stack([np.sin(2 * math.pi * tau), np.zeros_like(tau), np.zeros_like(tau)], axis=1)
    saturated = tau < 1.5 - 1e-9
    # climb 0.3 m in 3 s, sink 0.5 m in 1 s, climb again: 0.2 m below the start at tau = 4 s
    pos_z = np.interp(tau, [0.0, 3.0, 4.0, 10.0], [-1.0, -1.3, -0.8, -2.0])
    pos = np.stack([np.zeros_like(tau), np.zeros_like(tau), pos_z], axis=1)
    K_hat = np.tile([0.1, 0.2, 0.3], (len(t), 1))
    n_hat = np.tile([1.0, 1.0, 1.0], (len(t), 1))
    f = figures(t=t, e_pos=e_pos, e_att=e_att, s=s, torque=torque, K_hat=K_hat, n_hat=n_hat,
                saturated=saturated, pos=pos, settle_time_s=8.0, att_settle_time_s=6.0, reach_threshold=0.01,
                mu1=0.5)
    err = np.sqrt(4.0 * np.exp(-2 * tau) + 0.01)
    settled = t >= 8.0
    assert f.pos_rmse_m == pytest.approx(math.sqrt(np.sum(err**2) / len(err)), rel=1e-12)
    assert f.pos_rmse_settled_m == pytest.approx(math.sqrt(np.sum(err[settled] ** 2) / settled.sum()), rel=1e-12)
    assert f.pos_err_max_settled_m == pytest.approx(err[settled][0], rel=1e-12)  # decreasing: first settled
    assert f.alt_offset_settled_m == pytest.approx(-0.1, rel=1e-12)  # 10 cm below the reference
    assert f.att_err_max_settled == pytest.approx(0.2 * math.exp(-3 * 1.0), rel=1e-9)
    # |s| = exp(-tau) < 0.01 first at the sample after ln(100) = 4.605 s
    assert f.reach_time_s == pytest.approx(math.ceil(math.log(100.0) / dt) * dt, abs=1e-9)
    assert f.reach_time_bound_s == pytest.approx(bound_closed_form(0.5, s0, 0.1), rel=1e-14)
    assert f.reach_time_bound_s == pytest.approx(4.0 * math.log(3.5), rel=1e-12)  # |s0| = 1
    assert f.reach_bound_holds is True  # 4.61 s <= 5.01 s
    # sin over 10 periods sampled 100 per period: variation 4 per period, per s = 4
    assert f.torque_tv == pytest.approx(4.0, rel=1e-9)
    assert f.saturated_fraction == pytest.approx(150 / 1001, rel=1e-12)
    assert f.altitude_lost_m == pytest.approx(0.2, rel=1e-12)
    assert f.sim_s == pytest.approx(10.0, rel=1e-12)


def test_flight_figures_edge_cases():
    t = np.array([0.0, 1.0, 2.0])
    z3 = np.zeros((3, 3))
    pos = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -2.0], [0.0, 0.0, -3.0]])
    # never reached, climbing only, K_hat0 = 0, nothing settled yet
    f = figures(t=t, e_pos=z3 + 1.0, e_att=z3, s=z3 + 1.0, torque=z3, K_hat=z3, n_hat=z3,
                saturated=np.zeros(3, bool), pos=pos, settle_time_s=10.0, att_settle_time_s=10.0, K_hat0_min=0.0)
    assert f.reach_time_s is None and f.reach_time_bound_s is None and f.reach_bound_holds is None
    assert f.altitude_lost_m == 0.0 and f.saturated_fraction == 0.0 and f.torque_tv == 0.0
    assert math.isnan(f.pos_rmse_settled_m) and math.isnan(f.att_err_max_settled)
    assert f.as_dict()["pos_rmse_settled_m"] is None
    # a bound that does not hold is reported as such
    s = np.array([[0.01, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.0, 0.0]])
    f = figures(t=t, e_pos=z3, e_att=z3, s=s, torque=z3, K_hat=z3, n_hat=z3, saturated=np.ones(3, bool), pos=pos,
                reach_threshold=0.001, mu1=5.0, K_hat0_min=10.0)
    assert f.reach_time_s == pytest.approx(2.0)
    assert f.reach_time_bound_s < 0.01 and f.reach_bound_holds is False
    assert f.saturated_fraction == 1.0
    # no samples at all
    e = np.zeros((0, 3))
    f = figures(t=np.zeros(0), e_pos=e, e_att=e, s=e, torque=e, K_hat=e, n_hat=e, saturated=np.zeros(0, bool),
                pos=e, nan=False)
    assert f.nan is True and f.sim_s == 0.0 and f.reach_time_s is None and math.isnan(f.pos_rmse_m)
    assert f.ground_contacts == 3

"""D15: leakage (sigma-modification) of K_hat and n_hat, against the closed-form solutions.

    K_hat_dot = lambda ||s|| - rho (K_hat - K_hat0),   n_hat_dot = eta e_v^2 - rho (n_hat - n_hat0)

The leak is integrated exactly over a step (factor exp(-rho dt)), the growth by explicit
Euler as before, so with s = 0 the decay is exactly K_hat0 + (K - K_hat0) exp(-rho t), and
with ||s|| = S held the discrete solution is the geometric series computed here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.config import load_config
from offboard.control.attitude import AFTSMC
from offboard.control.position import AdaptiveBackstepping
from offboard.core.params import AttitudeGains, PositionGains
from offboard.core.types import Reference

J = (1.5, 1.5, 3.0)
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
Z3 = np.zeros(3)


def test_K_hat_decays_as_the_closed_form_when_s_is_zero():
    # GIVEN K_hat 5 above K_hat0 and the vehicle exactly on the reference (s = 0)
    rho, dt = 0.8, 0.004
    ctrl = AFTSMC(AttitudeGains(leak_1_s=rho, K_hat0=(0.5, 0.5, 0.5), K_max=10.0), J)
    ctrl.K_hat = [5.5, 4.5, 0.5]
    # WHEN 500 steps (2 s) go by
    for _ in range(500):
        out = ctrl.update(LEVEL, Z3, LEVEL, Z3, Z3, dt)
    # THEN K_hat - K_hat0 = (K(0) - K_hat0) exp(-rho t)
    assert np.linalg.norm(out.s) == 0.0
    np.testing.assert_allclose(out.K_hat, 0.5 + np.array([5.0, 4.0, 0.0]) * math.exp(-rho * 2.0), rtol=1e-12)


def test_K_hat_without_leak_keeps_its_value():
    ctrl = AFTSMC(AttitudeGains(leak_1_s=0.0, K_hat0=(0.5, 0.5, 0.5), K_max=10.0), J)
    ctrl.K_hat = [5.5, 4.5, 0.5]
    for _ in range(100):
        out = ctrl.update(LEVEL, Z3, LEVEL, Z3, Z3, 0.004)
    np.testing.assert_array_equal(out.K_hat, [5.5, 4.5, 0.5])


@pytest.mark.parametrize("rho", [0.5, 2.0])
def test_K_hat_is_bounded_by_lambda_S_over_rho(rho):
    # GIVEN a constant attitude error, so ||s|| = S every step, and a wide clamp
    lam, dt, K0 = 30.0, 0.004, 0.5
    gains = AttitudeGains(leak_1_s=rho, lambda_=lam, K_hat0=(K0,) * 3, K_max=1e9)
    ctrl = AFTSMC(gains, J)
    q = np.array([math.cos(0.05), math.sin(0.05), 0.0, 0.0])
    out = ctrl.update(q, Z3, LEVEL, Z3, Z3, dt)
    S = float(np.linalg.norm(out.s))
    ctrl.reset()
    Ks = []
    for _ in range(int(20.0 / rho / dt)):  # 20 time constants
        out = ctrl.update(q, Z3, LEVEL, Z3, Z3, dt)
        Ks.append(out.K_hat[0])
    # THEN the discrete solution K_k = K0 + lam S dt (1 - a^k) / (1 - a), a = exp(-rho dt):
    # monotone, never above its limit K0 + lam S dt / (1 - a) (= K0 + lam S / rho to O(dt))
    a = math.exp(-rho * dt)
    k = np.arange(1, len(Ks) + 1)
    np.testing.assert_allclose(Ks, K0 + lam * S * dt * (1.0 - a**k) / (1.0 - a), rtol=1e-9)
    limit = K0 + lam * S * dt / (1.0 - a)
    assert max(Ks) <= limit and Ks[-1] == pytest.approx(limit, rel=1e-8)
    assert limit == pytest.approx(K0 + lam * S / rho, rel=rho * dt)
    # and without the leak it grows without bound (linearly)
    ctrl = AFTSMC(AttitudeGains(leak_1_s=0.0, lambda_=lam, K_hat0=(K0,) * 3, K_max=1e9), J)
    for _ in range(len(Ks)):
        out = ctrl.update(q, Z3, LEVEL, Z3, Z3, dt)
    assert out.K_hat[0] == pytest.approx(K0 + lam * S * dt * len(Ks), rel=1e-9)


def test_K_hat_bounded_for_any_s_below_a_bound():
    # GIVEN random attitude errors with ||s|| <= S_max
    rho, lam, dt, K0 = 1.0, 30.0, 0.004, 0.5
    ctrl = AFTSMC(AttitudeGains(leak_1_s=rho, lambda_=lam, K_hat0=(K0,) * 3, K_max=1e9), J)
    rng = np.random.default_rng(3)
    s_max = 0.0
    K_top = 0.0
    for _ in range(5000):
        ang = rng.uniform(0.0, 0.3)
        ax = rng.normal(size=3)
        ax /= np.linalg.norm(ax)
        q = np.array([math.cos(ang / 2), *(math.sin(ang / 2) * ax)])
        out = ctrl.update(q, rng.normal(0.0, 0.2, 3), LEVEL, Z3, Z3, dt)
        s_max = max(s_max, float(np.linalg.norm(out.s)))
        K_top = max(K_top, float(out.K_hat.max()))
    # THEN K_hat never exceeds K0 + lam S_max dt / (1 - exp(-rho dt))
    assert K_top <= K0 + lam * s_max * dt / (1.0 - math.exp(-rho * dt))


def _ref(v=(0.0, 0.0, 0.0)):
    return Reference(np.zeros(3), np.array(v, dtype=float), np.zeros(3))


def test_n_hat_decays_and_is_bounded():
    # GIVEN n_hat 3 above n_hat0 with e_v = 0
    rho, dt = 0.5, 0.01
    ctrl = AdaptiveBackstepping(PositionGains(eta=(1.0, 1.0, 1.0), n_hat0=(1.0, 1.0, 1.0), leak_1_s=rho,
                                              n_max=1e9), 3.0, 9.8, 1000.0)
    ctrl.n_hat = [4.0, 1.0, 2.0]
    for _ in range(300):
        out = ctrl.update(np.zeros(3), np.zeros(3), LEVEL, _ref(), dt)
    # THEN the closed-form decay over 3 s
    np.testing.assert_allclose(out.n_hat, 1.0 + np.array([3.0, 0.0, 1.0]) * math.exp(-rho * 3.0), rtol=1e-12)
    # GIVEN a constant e_v = 0.2 m/s on x: n_hat tends to n_hat0 + eta e_v^2 dt / (1 - a)
    ctrl.reset()
    for _ in range(int(20 / rho / dt)):
        out = ctrl.update(np.zeros(3), np.array([0.2, 0.0, 0.0]), LEVEL, _ref(), dt)
    a = math.exp(-rho * dt)
    assert out.n_hat[0] == pytest.approx(1.0 + 0.04 * dt / (1.0 - a), rel=1e-8)


def test_presets_leak_on_by_default_and_off_in_the_paper():
    d = load_config("config/default.yaml")
    p = load_config("config/paper.yaml")
    assert d.attitude.leak_1_s > 0.0 and d.position.leak_1_s > 0.0
    assert p.attitude.leak_1_s == 0.0 and p.position.leak_1_s == 0.0

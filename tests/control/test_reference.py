"""D16: the rate- and acceleration-limited attitude reference (offboard.control.reference)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from offboard.control.reference import AttitudeReferenceLimiter, split_tilt_yaw

W_MAX, A_MAX = (3.0, 3.0, 0.6), (5.0, 5.0, 0.3)


def q_of(rotvec) -> tuple:
    x, y, z, w = Rotation.from_rotvec(rotvec).as_quat()
    return (w, x, y, z)


def angle_between(q1, q2) -> float:
    return 2.0 * math.acos(min(1.0, abs(float(np.dot(q1, q2)))))


def test_step_of_q_d_respects_the_limits_and_lands_without_overshoot():
    # GIVEN a 150 degree roll step of q_d from level
    lim = AttitudeReferenceLimiter(40.0, W_MAX, A_MAX, math.radians(10.0))
    q_d = q_of([math.radians(150.0), 0.0, 0.0])
    lim.start((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    dt, prev_w, errs = 0.004, np.zeros(3), []
    for _ in range(1500):
        q_r, w, a = lim.step(q_d, dt)
        w, a = np.array(w), np.array(a)
        # THEN every step keeps |w| <= w_max and |w_dot| <= a_max per axis, and w_dot is w's change
        assert np.all(np.abs(w) <= np.array(W_MAX) + 1e-12)
        assert np.all(np.abs(a) <= np.array(A_MAX) + 1e-12)
        np.testing.assert_allclose((w - prev_w) / dt, a, atol=1e-9)
        prev_w = w
        errs.append(angle_between(q_r, q_d))
    errs = np.array(errs)
    # it arrives no faster than the limits allow and no slower than 1.5 times that (bang-bang
    # with the rate cap: accelerate, cruise at w_max, brake at 0.8 a_max)
    th, w_m, a_m = math.radians(150.0), W_MAX[0], A_MAX[0]
    t_min = th / w_m + w_m / (2 * a_m) + w_m / (2 * 0.8 * a_m)
    t_in = dt * (np.nonzero(errs < 1e-3)[0][0] + 1)
    assert t_min * 0.9 < t_in < 1.5 * t_min
    # and hardly overshoots: the error falls monotonically until it first arrives within
    # 1 mrad, stays within 1 mrad after that, and ends at zero
    k_in = np.nonzero(errs < 1e-3)[0][0]
    assert np.all(np.diff(errs[:k_in + 1]) <= 1e-9)
    assert errs[k_in:].max() < 1e-3 and errs[-1] < 1e-6


def test_slowly_moving_q_d_is_tracked_through_the_feed_forward():
    # GIVEN q_d turning at 0.3 rad/s about pitch (well inside the limits)
    lim = AttitudeReferenceLimiter(40.0, W_MAX, A_MAX, math.radians(10.0))
    dt = 0.004
    for k in range(2000):
        q_d = q_of([0.0, 0.3 * k * dt, 0.0])
        q_r, w, _ = lim.step(q_d, dt, q_meas=q_d if k == 0 else None)
    # THEN after the start the reference lags by one step of q_d's motion (its rate is a
    # backward difference) and turns at 0.3 rad/s
    assert angle_between(q_r, q_d) < 1.01 * 0.3 * dt
    assert w[1] == pytest.approx(0.3, abs=1e-3)


def test_tilt_is_corrected_before_the_heading():
    # GIVEN q_d 90 degrees of roll and 90 degrees of heading away from level
    lim = AttitudeReferenceLimiter(40.0, (3.0, 3.0, 3.0), (5.0, 5.0, 5.0), math.radians(10.0))
    r = Rotation.from_euler("ZYX", [90.0, 0.0, 90.0], degrees=True)
    x, y, z, w = r.as_quat()
    q_d = (w, x, y, z)
    lim.start((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    dt = 0.004
    for _ in range(3000):
        q_r, _, _ = lim.step(q_d, dt)
        e = Rotation.from_quat([*q_r[1:], q_r[0]]).inv() * r
        xe, ye, ze, we = e.as_quat()
        tilt, yaw = split_tilt_yaw((we, xe, ye, ze) if we >= 0 else (-we, -xe, -ye, -ze))
        if math.hypot(tilt[0], tilt[1]) < math.radians(10.0):
            break
    # THEN by the time the tilt error is below 10 degrees, more than a third of the heading
    # is still to come (without the priority both would arrive together)
    assert abs(yaw[2]) > math.radians(30.0)
    # and both converge in the end
    for _ in range(3000):
        q_r, _, _ = lim.step(q_d, dt)
    assert angle_between(q_r, q_d) < 1e-4


def test_split_tilt_yaw_recomposes():
    rng = np.random.default_rng(2)
    for _ in range(200):
        r = Rotation.from_rotvec(rng.uniform(-2.0, 2.0, 3))
        x, y, z, w = r.as_quat()
        q = (w, x, y, z) if w >= 0 else (-w, -x, -y, -z)
        tilt, yaw = split_tilt_yaw(q)
        assert tilt[2] == pytest.approx(0.0, abs=1e-12) and yaw[0] == 0.0 and yaw[1] == 0.0
        back = Rotation.from_rotvec(tilt) * Rotation.from_rotvec(yaw)
        assert (back.inv() * r).magnitude() < 1e-9

"""offboard.control.px4_loops: gains, structure and limits of the PX4-style pieces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.control import px4_loops as px4
from offboard.core.geometry import q_from_euler_rpy, q_mul, q_from_axis_angle


def test_attitude_p_small_errors_give_px4_gains():
    att = px4.AttitudeP()
    q = q_from_euler_rpy(0.0, 0.0, 0.0)
    # GIVEN a small roll error THEN rate = MC_ROLL_P * error
    assert att.update(q, q_from_euler_rpy(0.05, 0.0, 0.0)) == pytest.approx([6.5 * 0.05, 0, 0], rel=1e-3)
    # a small yaw error: the yaw weight is compensated, so the yaw gain is MC_YAW_P
    assert att.update(q, q_from_euler_rpy(0.0, 0.0, 0.05))[2] == pytest.approx(2.8 * 0.05, rel=1e-3)


def test_attitude_p_yaw_feed_forward_is_about_world_z():
    att = px4.AttitudeP()
    q = q_from_euler_rpy(0.3, 0.0, 0.0)  # rolled: world z has a body y component
    r = att.update(q, q, 1.0)
    assert r == pytest.approx([0.0, math.sin(0.3), math.cos(0.3)], abs=1e-9)


def test_attitude_p_reduced_attitude_first_and_rate_limits():
    att = px4.AttitudeP()
    q = np.array([1.0, 0, 0, 0])
    # tilt and yaw error together: the tilt is corrected at full gain, the yaw at weight 0.4
    qd = q_mul(q_from_axis_angle([0, 0, 1], 1.0), q_from_axis_angle([1, 0, 0], 0.2))
    r = att.update(q, qd)
    assert float(np.hypot(r[0], r[1])) == pytest.approx(6.5 * 2 * math.sin(0.1), rel=0.05)
    assert r[2] == pytest.approx(2.8 / 0.4 * 2 * math.sin(0.4 * 0.5), rel=0.05)
    # huge errors are clamped to MC_*RATE_MAX
    r = att.update(q, q_from_axis_angle([1, 0, 0], 3.0))
    assert abs(r[0]) <= math.radians(220.0) + 1e-12
    # antipodal quaternions are the same attitude: no error
    assert att.update(q, -q) == pytest.approx([0, 0, 0], abs=1e-12)
    assert att.update(q, [math.nan, 0, 0, 0]) is None


def test_rate_pid_torque_is_inertia_times_px4_shaped_acceleration():
    J = (1.5, 1.5, 3.0)
    pid = px4.RatePID(J, (1e3, 1e3, 1e3))
    out = pid.update([0, 0, 0], [0.1, -0.2, 0.3], [0, 0, 0], 0.0)
    expected = np.array([0.15 * 0.1 * 80 * 1.5, -0.15 * 0.2 * 80 * 1.5, 0.2 * 0.3 * 12 * 3.0])
    assert out.torque_frd_nm == pytest.approx(expected)
    # D acts on the measured angular acceleration, not on the setpoint
    out = pid.update([0, 0, 0], [0, 0, 0], [1.0, 0, 0], 0.0)
    assert out.torque_frd_nm[0] == pytest.approx(-0.003 * 80 * 1.5)


def test_rate_pid_integrator_limit_and_anti_windup():
    pid = px4.RatePID((0.03, 0.03, 0.04), (50.0, 50.0, 0.1))
    for _ in range(10000):
        pid.update([0, 0, 0], [1.0, 0, 0], [0, 0, 0], 0.01)
    assert pid.integral[0] == pytest.approx(0.3)  # MC_RR_INT_LIM
    pid = px4.RatePID((0.03, 0.03, 0.04), (0.5, 0.5, 0.1))
    for _ in range(10000):  # the output clamp (0.5 N m) stops the integrator before its limit
        out = pid.update([0, 0, 0], [1.0, 0, 0], [0, 0, 0], 0.01)
    assert out.saturated[0] and 0.0 < pid.integral[0] < 0.3
    assert (0.15 * 1.0 + pid.integral[0]) * 80 * 0.03 == pytest.approx(0.5, abs=0.01)
    pid.reset()
    # saturated output: no integration towards the saturated side
    for _ in range(100):
        out = pid.update([0, 0, 0], [0, 0, 50.0], [0, 0, 0], 0.01)
    assert out.saturated[2] and pid.integral[2] == 0.0
    pid.reset()
    for _ in range(100):
        pid.update([0, 0, 0], [0.5, 0, 0], [0, 0, 0], 0.01, sat_pos=(True, False, False))
    assert pid.integral[0] == 0.0
    assert not pid.update([math.nan, 0, 0], [0, 0, 0], [0, 0, 0], 0.01).valid


def test_position_pid_hover_and_nan_axes():
    pos = px4.PositionVelocityPID(29.4, 73.6, 9.8)
    out = pos.update([0, 0, -2], [0, 0, 0], [0, 0, -2], [0, 0, 0], 0.0, 0.01)
    assert out.thrust_n == pytest.approx(29.4) and out.q_sp_wxyz == pytest.approx([1, 0, 0, 0])
    # below the setpoint: thrust up; NaN z: pure velocity control of z
    out = pos.update([0, 0, -1], [0, 0, 0], [0, 0, -2], [0, 0, 0], 0.0, 0.01)
    assert out.thrust_n > 29.4 and out.vel_sp_ned_m_s[2] == pytest.approx(-1.0)
    out = pos.update([0, 0, -1], [0, 0, 0], [0, 0, math.nan], [0, 0, 0.7], 0.0, 0.01)
    assert out.vel_sp_ned_m_s[2] == pytest.approx(0.7)
    # far north of the setpoint: tilt limited to MPC_TILTMAX_AIR, pitch forward is negative pitch
    out = pos.update([-100, 0, -2], [0, 0, 0], [0, 0, -2], [0, 0, 0], 0.0, 0.01)
    assert out.tilt_limited
    from offboard.core.geometry import q_to_euler_rpy
    r, p, y = q_to_euler_rpy(out.q_sp_wxyz)
    assert p == pytest.approx(-math.radians(45.0), abs=1e-6)


def test_torque_max_of_quad_x():
    from offboard.core.allocation import allocation_matrix
    from offboard.core.params import VehicleParams
    v = VehicleParams(arm_length_m=1.0, rotor_thrust_coeff=1e-5, rotor_drag_coeff=1e-7,
                      rotor_speed_min_rad_s=0.0, rotor_speed_max_rad_s=1000.0)
    t = px4.torque_max_nm(allocation_matrix(v), 0.0, 1000.0)
    assert t == pytest.approx([2 * 1e-5 * 1e6 / math.sqrt(2), 2 * 1e-5 * 1e6 / math.sqrt(2), 2 * 1e-7 * 1e6])

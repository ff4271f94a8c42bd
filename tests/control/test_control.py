"""Unit tests of the control law, one group per deviation of docs/control.md (D1..D13).

Each check is against an independent computation: closed-form polynomials, numpy linear
algebra, scipy's Rotation, or finite differences of the exact kinematics.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from offboard.control.attitude import AFTSMC, attitude_error, delta_fn, solve_M, switch_fn
from offboard.control.cascade import Cascade, DesiredRateFilter, flat_rates
from offboard.control.position import AdaptiveBackstepping, attitude_from_b3_yaw, tilt_quaternion
from offboard.core.geometry import q_conj, q_exp_rate, q_mul, q_to_rot, skew
from offboard.core.params import AttitudeGains, Config, PositionGains, VehicleParams
from offboard.core.types import Reference, VehicleState

G = 9.8
RNG = np.random.default_rng(7)


def rand_q(rng=RNG):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def ref_at(p=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0), a=(0.0, 0.0, 0.0), yaw=0.0):
    return Reference(np.array(p, float), np.array(v, float), np.array(a, float), yaw_rad=yaw)


def abc(**kw):
    gains = dataclasses.replace(PositionGains(), eta=(0.0, 0.0, 0.0), **kw)
    return AdaptiveBackstepping(gains, 3.0, G, 1000.0)


# --- D5: the outer loop's error polynomial ----------------------------------------------------

def _closed_loop_matrix(law: str, m: float, n: float) -> np.ndarray:
    """Numerical Jacobian of (e, e_dot) -> (e_dot, U) for one axis (x), reference at rest."""
    ctrl = abc(law=law, m=(m, m, m), n_hat0=(n, n, n))

    def U_of(e, ed):
        ctrl.reset()
        out = ctrl.update(np.array([e, 0.0, 0.0]), np.array([ed, 0.0, 0.0]), np.array([1.0, 0, 0, 0]), ref_at(), 0.0)
        return out.U_ned_m_s2[0]

    h = 1e-6
    dUde = (U_of(h, 0.0) - U_of(-h, 0.0)) / (2 * h)
    dUded = (U_of(0.0, h) - U_of(0.0, -h)) / (2 * h)
    return np.array([[0.0, 1.0], [dUde, dUded]])


@pytest.mark.parametrize("m,n", [(0.3, 0.1), (0.6, 0.2), (0.5, 3.0), (2.0, 0.5)])
def test_D5_step4_law_gives_stable_polynomial(m, n):
    A = _closed_loop_matrix("paper", m, n)
    # e'' + n e' + (m^2 + n m) e = 0
    assert A[1, 0] == pytest.approx(-(m * m + n * m), rel=1e-6)
    assert A[1, 1] == pytest.approx(-n, rel=1e-6)
    assert np.all(np.linalg.eigvals(A).real < 0.0)
    # eq. (19)'s sign (+m^2 e_p) would give e'' + n e' + (n m - m^2) e: unstable while n < m
    c0 = n * m - m * m
    assert (c0 < 0.0) == (n < m)


@pytest.mark.parametrize("m,n", [(0.3, 0.01), (0.5, 1.0), (1.5, 0.2), (3.0, 3.0)])
def test_D5_exact_backstepping_is_stable_for_positive_gains(m, n):
    A = _closed_loop_matrix("backstepping", m, n)
    # U = -(1 - m^2) e_p - (m + n) e_v with e_v = e' + m e: e'' + (m + n) e' + (1 + m n) e = 0
    assert A[1, 0] == pytest.approx(-(1.0 + m * n), rel=1e-6)
    assert A[1, 1] == pytest.approx(-(m + n), rel=1e-6)
    assert np.all(np.linalg.eigvals(A).real < 0.0)


# --- D1, D9: thrust and desired attitude in NED -----------------------------------------------

def test_D1_hover_is_weight_and_level():
    out = abc().update(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), ref_at(), 0.01)
    assert out.thrust_n == pytest.approx(3.0 * G)
    np.testing.assert_allclose(out.q_d_wxyz, [1, 0, 0, 0], atol=1e-12)


def test_D1_thrust_direction_and_paper_formula_in_ned():
    for _ in range(200):
        b3 = RNG.normal(size=3)
        b3[2] = abs(b3[2]) + 0.2
        b3 /= np.linalg.norm(b3)
        q = tilt_quaternion(b3)
        np.testing.assert_allclose(q_to_rot(q) @ [0, 0, 1], b3, atol=1e-12)
        assert q[3] == 0.0
        # the paper's Step 6 in NED: q0 = sqrt((1 + b3z)/2), q1 = -b3y/(2 q0), q2 = b3x/(2 q0)
        q0 = math.sqrt((1 + b3[2]) / 2)
        np.testing.assert_allclose(q, [q0, -b3[1] / (2 * q0), b3[0] / (2 * q0), 0.0], atol=1e-15)
        # minimal rotation: the axis is horizontal
        rv = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_rotvec()
        assert abs(rv[2]) < 1e-12


def test_D1_forward_acceleration_pitches_nose_down():
    # U_x > 0 (accelerate north): the body z axis must lean back (b3_x < 0), i.e. nose down,
    # which in FRD is a negative pitch.
    out = abc().update(np.array([-1.0, 0, 0]), np.zeros(3), np.array([1.0, 0, 0, 0]), ref_at(), 0.0)
    assert out.U_ned_m_s2[0] > 0 and out.b3_ned[0] < 0
    pitch = Rotation.from_quat(np.roll(out.q_d_wxyz, -1)).as_euler("ZYX")[1]
    assert pitch < 0


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5, math.pi])
def test_D9_yaw_composition(yaw):
    for _ in range(50):
        b3 = RNG.normal(size=3)
        b3[2] = abs(b3[2]) + 0.3
        b3 /= np.linalg.norm(b3)
        q = attitude_from_b3_yaw(b3, yaw)
        R = q_to_rot(q)
        np.testing.assert_allclose(R @ [0, 0, 1], b3, atol=1e-12)
        assert np.linalg.norm(q) == pytest.approx(1.0)
    # level: the heading is exactly yaw
    q = attitude_from_b3_yaw(np.array([0.0, 0.0, 1.0]), yaw)
    assert Rotation.from_quat(np.roll(q, -1)).as_euler("ZYX")[0] == pytest.approx(math.remainder(yaw, 2 * math.pi) if abs(yaw) < math.pi else math.copysign(math.pi, Rotation.from_quat(np.roll(q, -1)).as_euler("ZYX")[0]))
    # yaw 0 reproduces the paper's tilt-only formula
    b3 = np.array([0.3, -0.2, 0.9]) / np.linalg.norm([0.3, -0.2, 0.9])
    np.testing.assert_allclose(attitude_from_b3_yaw(b3, 0.0), tilt_quaternion(b3))


def test_tilt_limit_and_thrust_guards_never_nan():
    ctrl = abc(tilt_max_deg=30.0)
    # demand more than g downwards: f points up, b3_z <= 0 in the raw formula
    out = ctrl.update(np.array([0.0, 0.0, -50.0]), np.array([0.0, 0.0, -20.0]), np.array([1.0, 0, 0, 0]), ref_at(), 0.01)
    assert out.tilt_clamped and np.all(np.isfinite(out.q_d_wxyz))
    assert out.thrust_n == pytest.approx(PositionGains().thrust_min_n)
    # large horizontal demand: the tilt is held at 30 degrees and the vertical force kept
    ctrl.reset()
    out = ctrl.update(np.array([-100.0, 0, 0]), np.zeros(3), np.array([1.0, 0, 0, 0]), ref_at(), 0.01)
    assert out.tilt_clamped
    assert math.degrees(math.acos(out.b3_ned[2])) == pytest.approx(30.0)
    assert out.thrust_n * math.cos(math.radians(30)) == pytest.approx(3.0 * G)
    # thrust above the maximum is clamped and flagged
    ctrl = AdaptiveBackstepping(dataclasses.replace(PositionGains(), eta=(0, 0, 0)), 3.0, G, 35.0)
    out = ctrl.update(np.array([0, 0, 5.0]), np.zeros(3), np.array([1.0, 0, 0, 0]), ref_at(), 0.01)
    assert out.thrust_clamped and out.thrust_n == 35.0


def test_D13_projection_does_not_push_an_inverted_vehicle_down():
    q_inverted = np.array([0.0, 1.0, 0.0, 0.0])  # 180 degree roll: body z points up
    plain = abc(thrust_projection=False).update(np.zeros(3), np.zeros(3), q_inverted, ref_at(), 0.0)
    proj = abc(thrust_projection=True, thrust_projection_min_frac=0.05).update(np.zeros(3), np.zeros(3), q_inverted,
                                                                              ref_at(), 0.0)
    assert plain.thrust_n == pytest.approx(3.0 * G)
    assert proj.thrust_n == pytest.approx(0.05 * 3.0 * G)
    # tilted by 40 degrees: F = f . R e3
    q = np.array([math.cos(math.radians(20)), math.sin(math.radians(20)), 0, 0])
    proj = abc(thrust_projection=True).update(np.zeros(3), np.zeros(3), q, ref_at(), 0.0)
    assert proj.thrust_n == pytest.approx(3.0 * G * math.cos(math.radians(40)))


def test_D11_bias_cancels_a_constant_force():
    """A constant unknown acceleration d on a double integrator: with the bias term the
    steady error goes to zero; without, it stays at d / (m^2 + n m)."""
    d = np.array([0.0, 0.0, 0.4])

    def final_error(bias):
        ctrl = abc(m=(0.6, 0.6, 0.6), n_hat0=(1.0, 1.0, 1.0), bias_enabled=bias, bias_gamma=(0.5, 0.5, 0.5))
        p, v, dt = np.zeros(3), np.zeros(3), 0.01
        for _ in range(8000):
            out = ctrl.update(p, v, np.array([1.0, 0, 0, 0]), ref_at(), dt)
            a = out.U_ned_m_s2 + d
            v = v + a * dt
            p = p + v * dt
        return p[2], out

    e_nobias, _ = final_error(False)
    e_bias, out = final_error(True)
    assert e_nobias == pytest.approx(0.4 / (0.36 + 0.6), rel=2e-2)
    assert abs(e_bias) < 1e-3
    np.testing.assert_allclose(out.d_hat, d, atol=2e-3)


def test_D18_approach_speed_scales_the_position_error_in_the_law():
    """D18: the law sees e_p scaled so that |m e_p| <= v_max; the reported e_p is not scaled;
    a v_max above |m e_p| changes nothing, to the last bit."""
    m, n0, vmax = (0.6, 0.6, 0.8), (1.5, 1.5, 2.0), 3.0
    kw = dict(law="backstepping", m=m, n_hat0=n0, tilt_max_deg=89.0)
    p, v = np.array([12.0, -5.0, 2.0]), np.array([0.5, 1.0, -0.3])
    ref = ref_at(v=(0.2, 0.0, 0.0), a=(0.1, 0.0, 0.0))
    q = np.array([1.0, 0, 0, 0])
    off, on = (abc(**kw, approach_speed_m_s=x).update(p, v, q, ref, 0.0) for x in (None, vmax))
    far = abc(**kw, approach_speed_m_s=1e6).update(p, v, q, ref, 0.0)
    assert np.array_equal(off.U_ned_m_s2, far.U_ned_m_s2) and np.array_equal(off.q_d_wxyz, far.q_d_wxyz)
    mv = np.array(m)
    e = p - ref.pos_ned_m
    e_s = e * vmax / np.linalg.norm(mv * e)  # independent: the scaled error
    assert np.linalg.norm(mv * e_s) == pytest.approx(vmax)
    ev = v - (-mv * e_s + ref.vel_ned_m_s)
    want = -(1.0 - mv ** 2) * e_s - (mv + np.array(n0)) * ev + ref.acc_ned_m_s2
    np.testing.assert_allclose(on.U_ned_m_s2, want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(on.e_vel_ned_m_s, ev, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(on.e_pos_ned_m, e)
    # near the target (|m e_p| < v_max) the law is the unlimited one
    p_near = np.array([1.0, -0.5, 0.2])
    a, b = (abc(**kw, approach_speed_m_s=x).update(p_near, v, q, ref, 0.0) for x in (None, vmax))
    assert np.array_equal(a.U_ned_m_s2, b.U_ned_m_s2)
    # from far away, on a double integrator, the speed settles at the law's approach speed
    # v_max (1 + (1 - m^2) / (m (m + n))) (the backstepping cross term adds to m e_p) and the
    # vehicle stops on the target
    bound = vmax * (1.0 + (1.0 - m[0] ** 2) / (m[0] * (m[0] + n0[0])))
    ctrl = abc(**kw, approach_speed_m_s=vmax)
    pos, vel, dt, vpeak = np.array([20.0, 0.0, 0.0]), np.zeros(3), 0.01, 0.0
    for _ in range(3000):
        u = np.array(ctrl.update(pos, vel, q, ref_at(), dt).U_ned_m_s2)
        vel = vel + u * dt
        pos = pos + vel * dt
        vpeak = max(vpeak, float(np.linalg.norm(vel)))
    assert bound * 0.98 < vpeak < bound * 1.02 and np.linalg.norm(pos) < 1e-3


def test_D8_n_hat_adapts_and_clamps():
    ctrl = AdaptiveBackstepping(dataclasses.replace(PositionGains(), eta=(1.0, 1.0, 1.0), n_hat0=(1.0, 1.0, 1.0),
                                                    n_max=1.5), 3.0, G, 1000.0)
    out = ctrl.update(np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([1.0, 0, 0, 0]), ref_at(), 0.1)
    assert out.n_hat[0] == pytest.approx(1.1) and out.n_hat[1] == 1.0  # n_hat_dot = eta e_v^2
    for _ in range(10):
        out = ctrl.update(np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([1.0, 0, 0, 0]), ref_at(), 0.1)
    assert out.n_hat[0] == 1.5 and out.n_hat_clamped
    # dead zone: no adaptation while |e_v| <= dead zone
    ctrl = AdaptiveBackstepping(dataclasses.replace(PositionGains(), eta=(1.0, 1.0, 1.0), dead_zone_m_s=0.5),
                                3.0, G, 1000.0)
    out = ctrl.update(np.zeros(3), np.array([0.4, 0.0, 0.0]), np.array([1.0, 0, 0, 0]), ref_at(), 0.1)
    assert out.n_hat[0] == PositionGains().n_hat0[0]


# --- D6, D7: the switch and the boundary layer ------------------------------------------------

@pytest.mark.parametrize("eps", [0.01, 0.1, 0.3])
def test_D6_smooth_delta_is_C1_at_eps(eps):
    r = 0.6
    for side in (1.0, -1.0):
        x = side * eps
        h = 1e-9
        lo, dlo = delta_fn(np.array([x - side * h]), r, eps, "smooth")
        hi, dhi = delta_fn(np.array([x + side * h]), r, eps, "smooth")
        assert lo[0] == pytest.approx(hi[0], abs=1e-8)  # continuous value
        assert dlo[0] == pytest.approx(dhi[0], rel=1e-6)  # continuous slope
        assert hi[0] == pytest.approx(side * eps**r, rel=1e-6)
    # Delta' is bounded (at 0 it is l1, finite), unlike sig(e)^r's
    _, d0 = delta_fn(np.array([0.0]), r, eps, "smooth")
    assert d0[0] == pytest.approx((2 - r) * eps ** (r - 1))
    # the derivative is the derivative: finite differences everywhere
    xs = np.linspace(-3 * eps, 3 * eps, 61) + 1e-4
    D, dD = delta_fn(xs, r, eps, "smooth")
    Dp, _ = delta_fn(xs + 1e-7, r, eps, "smooth")
    Dm, _ = delta_fn(xs - 1e-7, r, eps, "smooth")
    np.testing.assert_allclose(dD, (Dp - Dm) / 2e-7, rtol=1e-4, atol=1e-6)


def test_D6_paper_delta_jumps_at_eps():
    eps, r = 0.01, 0.6
    lo, _ = delta_fn(np.array([eps]), r, eps, "paper")
    hi, _ = delta_fn(np.array([eps * (1 + 1e-9)]), r, eps, "paper")
    assert hi[0] - lo[0] == pytest.approx(eps**r - eps, rel=1e-6)  # 0.0631 - 0.01


def test_D7_switch_functions():
    s = np.array([-1.0, -0.05, 0.0, 0.05, 1.0])
    np.testing.assert_array_equal(switch_fn(s, "sign", 0.1), np.sign(s))
    np.testing.assert_allclose(switch_fn(s, "tanh", 0.1), np.tanh(s / 0.1))
    np.testing.assert_allclose(switch_fn(s, "sat", 0.1), [-1, -0.5, 0, 0.5, 1])


# --- D2, D3, D4: error kinematics and the torque law -------------------------------------------

def test_closed_form_M_inverse():
    for _ in range(200):
        a = RNG.uniform(0.5, 2.0)
        c = RNG.normal(size=3) * 0.5
        b = RNG.normal(size=3)
        M = a * np.eye(3) + skew(c)
        np.testing.assert_allclose(solve_M(a, c, b), np.linalg.solve(M, b), rtol=1e-10, atol=1e-12)


def _propagate(q, w, dt):
    return q_mul(q, q_exp_rate(w, dt))


def test_D2_D3_error_kinematics_against_finite_differences():
    """q(t), q_d(t) with body rates w, w_d: the derivative of q_e = q_d^* q must be
    e0_dot = -1/2 e . w_e, e_dot = 1/2 (e0 I + [e]x) w_e with w_e = w - R_e^T w_d."""
    for _ in range(50):
        q, qd = rand_q(), rand_q()
        w, wd = RNG.normal(size=3), RNG.normal(size=3)
        h = 1e-6
        qe_p = q_mul(q_conj(_propagate(qd, wd, h)), _propagate(q, w, h))
        qe_m = q_mul(q_conj(_propagate(qd, wd, -h)), _propagate(q, w, -h))
        qe = q_mul(q_conj(qd), q)
        fd = (qe_p - qe_m) / (2 * h)
        e0, e = qe[0], qe[1:]
        Re = q_to_rot(qe)
        np.testing.assert_allclose(Re, q_to_rot(qd).T @ q_to_rot(q), atol=1e-12)  # D2: R_e = R_d^T R
        w_e = w - Re.T @ wd  # D2
        assert fd[0] == pytest.approx(-0.5 * e @ w_e, abs=1e-7)  # D3
        np.testing.assert_allclose(fd[1:], 0.5 * (e0 * np.eye(3) + skew(e)) @ w_e, atol=1e-7)


def _s_of(ctrl: AFTSMC, q, w, qd, wd):
    out = ctrl.update(q, w, qd, wd, np.zeros(3), 0.0)
    return out.s


@pytest.mark.parametrize("switch", ["tanh", "sign", "sat"])
def test_D4_torque_law_gives_the_reaching_law(switch):
    """Apply the law's torque to the exact rigid body for a tiny step h, with q_d moving at
    w_d with w_d_dot: then (s(h) - s(0)) / h = -mu1 s - K_hat sw(s)."""
    gains = AttitudeGains(switch=switch, lambda_=0.0, K_hat0=(0.7, 0.4, 0.2), mu1=4.0, delta="smooth")
    J = np.array([0.03, 0.04, 0.06])
    for _ in range(20):
        ctrl = AFTSMC(gains, J)
        q, qd = rand_q(), rand_q()
        w, wd, wdd = RNG.normal(size=3), RNG.normal(size=3) * 0.5, RNG.normal(size=3) * 0.5
        out = ctrl.update(q, w, qd, wd, wdd, 0.0)
        if min(abs(out.e)) < 0.02:  # keep away from the switch point eps = 0.01
            continue
        tau = out.torque_frd_nm
        h = 1e-6
        w_dot = (tau - np.cross(w, J * w)) / J
        s0 = out.s

        def s_at(t):
            return _s_of(ctrl, _propagate(q, w + 0.5 * w_dot * t, t), w + w_dot * t,
                         _propagate(qd, wd + 0.5 * wdd * t, t), wd + wdd * t)

        s_dot = (s_at(h) - s_at(-h)) / (2 * h)
        expected = -gains.mu1 * s0 - np.array(gains.K_hat0) * switch_fn(s0, switch, gains.phi)
        np.testing.assert_allclose(s_dot, expected, rtol=1e-4, atol=1e-4)


def test_rates_output_lies_on_the_manifold():
    ctrl = AFTSMC(AttitudeGains(), (1.5, 1.5, 3.0))
    for _ in range(50):
        q, qd, wd = rand_q(), rand_q(), RNG.normal(size=3)
        out = ctrl.update(q, np.zeros(3), qd, wd, np.zeros(3), 0.0)
        s = _s_of(ctrl, q, out.rate_cmd_frd_rad_s, qd, wd)
        np.testing.assert_allclose(s, 0.0, atol=1e-10)


def test_antipodal_quaternions_give_the_same_torque():
    ctrl = AFTSMC(AttitudeGains(), (1.5, 1.5, 3.0))
    for _ in range(50):
        q, qd, w = rand_q(), rand_q(), RNG.normal(size=3)
        a = ctrl.update(q, w, qd, np.zeros(3), np.zeros(3), 0.0).torque_frd_nm
        b = ctrl.update(-q, w, qd, np.zeros(3), np.zeros(3), 0.0).torque_frd_nm
        c = ctrl.update(q, w, -qd, np.zeros(3), np.zeros(3), 0.0).torque_frd_nm
        np.testing.assert_allclose(a, b, atol=1e-12)
        np.testing.assert_allclose(a, c, atol=1e-12)
        assert attitude_error(q, qd)[0] >= 0.0


def test_D8_K_hat_grows_with_norm_s_and_clamps():
    gains = AttitudeGains(lambda_=10.0, K_hat0=(1.0, 2.0, 3.0), K_max=3.5)
    ctrl = AFTSMC(gains, (1.5, 1.5, 3.0))
    q = np.array([math.cos(0.2), math.sin(0.2), 0, 0])
    out = ctrl.update(q, np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), 0.01)
    inc = 0.01 * 10.0 * np.linalg.norm(out.s)  # eq. ad1: lambda ||s|| for each of the three
    np.testing.assert_allclose(out.K_hat, np.minimum([1 + inc, 2 + inc, 3 + inc], 3.5))
    for _ in range(50):
        out = ctrl.update(q, np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), 0.01)
    np.testing.assert_allclose(out.K_hat, 3.5)
    assert out.K_hat_clamped
    ctrl = AFTSMC(dataclasses.replace(gains, dead_zone=1e6), (1.5, 1.5, 3.0))
    out = ctrl.update(q, np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), 0.01)
    np.testing.assert_allclose(out.K_hat, [1.0, 2.0, 3.0])


def _rotor_speeds_sq(v: VehicleParams, thrust_n: float, torque: np.ndarray) -> np.ndarray:
    """w^2 that makes the wrench, by numpy's solver on the allocation matrix (independent of
    the cascade's float rows)."""
    from offboard.core.allocation import allocation_matrix

    return np.linalg.solve(allocation_matrix(v), np.array([thrust_n, *torque]))


def test_D14_rotors_saturated_flag_matches_the_allocation():
    v = VehicleParams()
    c = Cascade.from_config(Config(vehicle=v))
    rng = np.random.default_rng(3)
    lo, hi = v.rotor_speed_min_rad_s ** 2, v.rotor_speed_max_rad_s ** 2
    seen = set()
    for _ in range(300):
        k = rng.uniform(0.0, 1.0) ** 3  # from near hover to far off
        q = np.array([1.0, *rng.normal(0, k, 3)])
        st = VehicleState(0.0, rng.normal(0, k, 3), rng.normal(0, k, 3), q / np.linalg.norm(q), rng.normal(0, k, 3))
        c.reset()
        out = c.update(st, ref_at(p=rng.normal(0, k, 3)), 0.01)
        w2 = _rotor_speeds_sq(v, out.thrust_n, out.torque_frd_nm)
        expected = bool((w2 < lo).any() or (w2 > hi).any())
        assert out.limits.rotors_saturated == expected
        seen.add(expected)
    assert seen == {True, False}  # both cases were exercised


def test_D23_the_wrench_sent_is_the_priority_mixers_and_within_the_rotor_limits():
    from offboard.core.allocation import Mixer

    v = VehicleParams()
    cfg = Config(vehicle=v)
    law = Cascade.from_config(cfg)  # desaturation "none": the law's own wrench
    sent = Cascade.from_config(dataclasses.replace(cfg, attitude=dataclasses.replace(cfg.attitude, desaturation="priority")))
    mixer = Mixer(v, "priority")
    rng = np.random.default_rng(5)
    lo, hi = v.rotor_speed_min_rad_s ** 2, v.rotor_speed_max_rad_s ** 2
    n_sat = 0
    for _ in range(200):
        k = rng.uniform(0.0, 1.0) ** 3
        q = np.array([1.0, *rng.normal(0, k, 3)])
        st = VehicleState(0.0, rng.normal(0, k, 3), rng.normal(0, k, 3), q / np.linalg.norm(q), rng.normal(0, k, 3))
        ref = ref_at(p=rng.normal(0, k, 3))
        law.reset()
        sent.reset()
        a, b = law.update(st, ref, 0.01), sent.update(st, ref, 0.01)
        assert b.limits.rotors_saturated == a.limits.rotors_saturated  # D14 sees the law's wrench
        if a.limits.rotors_saturated:
            n_sat += 1
            made = mixer.allocate(a.thrust_n, a.torque_frd_nm).wrench
            np.testing.assert_allclose([b.thrust_n, *b.torque_frd_nm], made, rtol=1e-9, atol=1e-9)
            w2 = _rotor_speeds_sq(v, b.thrust_n, b.torque_frd_nm)
            assert np.all(w2 >= lo - 1e-9 * hi) and np.all(w2 <= hi * (1 + 1e-9))
        else:
            assert b.thrust_n == a.thrust_n
            np.testing.assert_array_equal(b.torque_frd_nm, a.torque_frd_nm)
    assert n_sat > 20 and 200 - n_sat > 5  # both cases were exercised


@pytest.mark.parametrize("anti_windup", [False, True])
def test_D14_K_hat_and_n_hat_held_while_the_rotors_saturate(anti_windup):
    cfg = Config()
    cfg = dataclasses.replace(cfg, attitude=dataclasses.replace(cfg.attitude, anti_windup=anti_windup, dead_zone=0.0),
                              position=dataclasses.replace(cfg.position, anti_windup=anti_windup, dead_zone_m_s=0.0))
    c = Cascade.from_config(cfg)
    # 120 deg of roll error and a velocity error: the torque asked for is far beyond the rotors
    q = np.array([math.cos(math.radians(60)), math.sin(math.radians(60)), 0.0, 0.0])
    st = VehicleState(0.0, np.zeros(3), np.array([1.0, -1.0, 0.5]), q, np.zeros(3))
    first = c.update(st, ref_at(), 0.01)
    assert first.limits.rotors_saturated
    K1, n1 = first.K_hat.copy(), first.n_hat.copy()
    second = c.update(st, ref_at(), 0.01)
    if anti_windup:  # held on the step after a saturated one
        np.testing.assert_array_equal(second.K_hat, K1)
        np.testing.assert_array_equal(second.n_hat, n1)
    else:  # the paper's laws: K_hat grows by lambda ||s|| dt, n_hat by eta e_v^2 dt
        inc = 0.01 * cfg.attitude.lambda_ * np.linalg.norm(second.s)
        np.testing.assert_allclose(second.K_hat, np.minimum(K1 + inc, cfg.attitude.K_max))
        assert (second.n_hat > n1).all()
    # the bias estimate (D11) keeps integrating either way
    assert not np.array_equal(second.d_hat, first.d_hat) or not cfg.position.bias_enabled


# --- D12: desired rates -------------------------------------------------------------------------

def test_D12_filter_recovers_a_constant_rate():
    wd_true = np.array([0.3, -0.2, 0.5])
    f = DesiredRateFilter(40.0, 1.0)
    q = rand_q()
    dt = 0.004
    for _ in range(500):
        w_d, w_d_dot = f.update(q, dt)
        q = _propagate(q, wd_true, dt)
    np.testing.assert_allclose(w_d, wd_true, atol=2e-3)
    np.testing.assert_allclose(w_d_dot, 0.0, atol=2e-2)


def test_D12_filter_transition_is_exact():
    """The closed-form transition equals scipy's matrix exponential for every damping."""
    from scipy.linalg import expm

    for zeta in (0.5, 1.0, 1.7):
        f = DesiredRateFilter(30.0, zeta)
        p = f._transition(0.01)
        A = np.array([[0.0, 1.0], [-900.0, -2 * zeta * 30.0]])
        np.testing.assert_allclose(np.array(p).reshape(2, 2), expm(A * 0.01), rtol=1e-9, atol=1e-12)


def test_D12_flat_rates_match_the_exact_rate_of_a_circle():
    """Hover-thrust circle with only feed-forward: q_d(t) from the exact force history;
    its rate by finite differences equals flat_rates()."""
    from offboard.core.trajectory import CircleTrajectory

    traj = CircleTrajectory(np.array([0.0, 0, -2]), 2.0, 6.0)
    m = 3.0

    def qd(t):
        r = traj.sample(t)
        f = m * (np.array([0, 0, G]) - r.acc_ned_m_s2)
        return attitude_from_b3_yaw(f / np.linalg.norm(f), 0.0)

    for t in (0.3, 1.7, 4.2):
        r = traj.sample(t)
        f = m * (np.array([0, 0, G]) - r.acc_ned_m_s2)
        w_d, w_d_dot = flat_rates(m, f, r, 0.0)
        h = 1e-4
        q0 = qd(t)
        w_fd = 2 * q_mul(q_conj(q0), (qd(t + h) - qd(t - h)) / (2 * h))[1:]
        np.testing.assert_allclose(w_d, w_fd, atol=1e-6)
        w_fd_p = 2 * q_mul(q_conj(qd(t + h)), (qd(t + 2 * h) - q0) / (2 * h))[1:]
        w_fd_m = 2 * q_mul(q_conj(qd(t - h)), (q0 - qd(t - 2 * h)) / (2 * h))[1:]
        np.testing.assert_allclose(w_d_dot, (w_fd_p - w_fd_m) / (2 * h), atol=1e-4)


# --- the cascade --------------------------------------------------------------------------------

def test_cascade_rejects_non_finite_input():
    c = Cascade.from_config(Config())
    st = VehicleState(0.0, np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
    good = c.update(st, ref_at(p=(0, 0, -1)), 0.01)
    assert good.valid
    bad = c.update(dataclasses.replace(st, pos_ned_m=np.array([np.nan, 0, 0])), ref_at(), 0.01)
    assert not bad.valid
    assert bad.thrust_n == good.thrust_n  # the last good command, flagged invalid
    bad = c.update(st, ref_at(p=(np.inf, 0, 0)), 0.01)
    assert not bad.valid


def test_cascade_hover_thrust_norm_through_the_curve():
    v = VehicleParams(mass_kg=2.0, hover_throttle=0.4, thrust_model_factor=0.0)
    c = Cascade.from_config(Config(vehicle=v))
    st = VehicleState(0.0, np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
    out = c.update(st, ref_at(), 0.01)
    assert out.thrust_n == pytest.approx(2.0 * 9.8)
    assert out.thrust_norm == pytest.approx(0.4)

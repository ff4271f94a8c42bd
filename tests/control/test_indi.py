"""The INDI baseline (offboard/control/baselines/indi.py): its filter, its actuator model, its trim, the
flat feed-forward, and closed-loop figures on the bundled plant (numbers asserted)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, signal

from offboard.config import load_config
from offboard.control.baselines.indi import Butterworth2, IndiFlatness, MotorModel, butterworth2_coefficients
from offboard.core.trajectory import make_trajectory
from offboard.core.types import Reference
from offboard.lab import compare as cmp
from sim_bridge.physics.closed_loop import run_closed_loop

from conftest import REPO, vehicle_state

NOMINAL = ["sim.param_variation.enabled=false"]


def _cfg(*sets):
    return load_config(REPO / "config" / "default.yaml", [*NOMINAL, *sets])


_state = vehicle_state


# --- the filter and the actuator model ----------------------------------------------------------

@pytest.mark.parametrize("fc_hz,fs_hz", [(20.0, 250.0), (3.0, 250.0), (10.0, 50.0), (40.0, 1000.0)])
def test_butterworth_matches_scipy_on_a_random_signal(fc_hz, fs_hz):
    b, a = signal.butter(2, fc_hz, fs=fs_hz)
    b0, b1, b2, a1, a2 = butterworth2_coefficients(fc_hz, 1.0 / fs_hz)
    assert np.allclose([b0, b1, b2], b, rtol=0.0, atol=1e-12) and np.allclose([1.0, a1, a2], a, rtol=0.0, atol=1e-12)
    x = np.random.default_rng(3).normal(size=(2000, 3)) * (1.0, 10.0, 0.1) + (0.0, 5.0, -1.0)
    f = Butterworth2(3, fc_hz)  # at rest at zero: the lfilter start
    y = np.array([f.step(row.tolist(), 1.0 / fs_hz) for row in x])
    assert np.max(np.abs(y - signal.lfilter(b, a, x, axis=0))) < 1e-9
    # started in steady state at the first sample: lfilter with zi = lfilter_zi x0
    f.reset(x[0].tolist())
    y = np.array([f.step(row.tolist(), 1.0 / fs_hz) for row in x])
    ref = np.column_stack([signal.lfilter(b, a, x[:, i], zi=signal.lfilter_zi(b, a) * x[0, i])[0] for i in range(3)])
    assert np.max(np.abs(y - ref)) < 1e-9


def test_butterworth_cutoff_is_held_at_a_quarter_of_the_rate():
    # 100 Hz asked at a 50 Hz loop: the filter is scipy's at 12.5 Hz
    b, a = signal.butter(2, 12.5, fs=50.0)
    f = Butterworth2(1, 100.0)
    x = np.random.default_rng(4).normal(size=500)
    y = np.array([f.step([v], 0.02)[0] for v in x])
    assert np.max(np.abs(y - signal.lfilter(b, a, x))) < 1e-9


@pytest.mark.parametrize("tau_s,dt_s", [(0.02, 0.004), (0.02, 0.02), (0.05, 0.001)])
def test_motor_model_is_the_exact_first_order_discretisation(tau_s, dt_s):
    # y' = (u - y) / tau with u held over each step: the state against scipy's zero-order-hold
    # discretisation, the step mean against the quadrature of the continuous solution
    Ad, Bd, _, _, _ = signal.cont2discrete((np.array([[-1.0 / tau_s]]), np.array([[1.0 / tau_s]]), np.array([[1.0]]),
                                            np.array([[0.0]])), dt_s, "zoh")
    rng = np.random.default_rng(7)
    u = rng.normal(size=(200, 2)) * 10.0
    m = MotorModel(2, tau_s)
    m.reset([1.0, -2.0])
    y = np.array([1.0, -2.0])
    for k in range(len(u)):
        y0 = y.copy()
        mean = m.advance(u[k].tolist(), dt_s)
        y = Ad[0, 0] * y + Bd[0, 0] * u[k]
        assert np.max(np.abs(np.array(m.y) - y)) < 1e-9
        for i in range(2):
            exact = integrate.quad(lambda t: u[k, i] + (y0[i] - u[k, i]) * math.exp(-t / tau_s), 0.0, dt_s,
                                   epsabs=1e-13)[0] / dt_s
            assert mean[i] == pytest.approx(exact, abs=1e-9)
    # no lag: the output is the command
    z = MotorModel(1, 0.0)
    z.reset([3.0])
    assert z.advance([5.0], 0.004) == [5.0] and z.y == [5.0]


# --- trim, gains, feed-forward --------------------------------------------------------------------

def test_hover_trim_gives_weight_and_no_torque():
    # GIVEN level at rest on the reference WHEN two steps THEN thrust m g, torque ~0, no rate
    cfg = _cfg()
    c = IndiFlatness(cfg)
    ref = Reference(np.array([0.0, 0.0, -5.0]), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
    c.update(_state(), ref, 0.0)
    for _ in range(50):
        out = c.update(_state(), ref, 0.004)
    mg = cfg.vehicle.mass_kg * cfg.gravity_m_s2
    assert out.valid and out.thrust_n == pytest.approx(mg, rel=1e-9)
    assert np.max(np.abs(out.torque_frd_nm)) < 1e-9
    assert np.max(np.abs(out.rate_cmd_frd_rad_s)) < 1e-12
    assert np.allclose(out.q_d_wxyz, (1.0, 0.0, 0.0, 0.0), atol=1e-12)
    assert 0.0 < out.thrust_norm < 1.0


def test_gains_scaled_to_the_paper_vehicle():
    # K_w = 1 / (4 0.7^2 (tau_m + dt)) with tau_m 20 ms at 250 Hz; yaw: 0.19 rad/s^2 authority
    g = IndiFlatness(_cfg()).gains
    assert g.rate_p_1_s[0] == pytest.approx(1.0 / (4.0 * 0.49 * 0.024))
    assert g.rate_p_1_s[2] == pytest.approx(0.582912 / 3.0 / 0.1)
    assert g.att_p_1_s[0] == pytest.approx(math.sqrt(0.5 * 25.76131425 / 1.5 / 0.5))
    wp = 0.25 * math.sqrt(g.rate_p_1_s[0] * g.att_p_1_s[0])
    assert g.pos_p_1_s2 == pytest.approx((wp * wp,) * 3) and g.pos_d_1_s == pytest.approx((2.0 * wp,) * 3)
    # the factors are independent: each scales its own gain only
    s = IndiFlatness(_cfg("baselines.indi.pos_p_scale=2", "baselines.indi.rate_p_scale=0.5")).gains
    assert s.pos_p_1_s2 == pytest.approx(tuple(2.0 * x for x in g.pos_p_1_s2))
    assert s.rate_p_1_s == pytest.approx(tuple(0.5 * x for x in g.rate_p_1_s))
    assert (s.pos_d_1_s, s.att_p_1_s) == (g.pos_d_1_s, g.att_p_1_s)


def test_flat_rate_feed_forward_is_the_derivative_of_the_reference_attitude():
    # R_d(t) from the figure eight's acceleration (no feedback): Omega_x, Omega_y and their
    # derivatives against central differences of R_d
    cfg = _cfg("trajectory.type=figure8", "trajectory.radius_m=4.0", "trajectory.period_s=6.5", "trajectory.ramp_s=3.0")
    c = IndiFlatness(cfg)
    traj = make_trajectory(cfg.trajectory)
    m, g = c.mass_kg, c.gravity

    def frame(t):
        r = traj.sample(t)
        a = r.acc_ned_m_s2
        T = np.array([-m * a[0], -m * a[1], m * (g - a[2])])
        b3 = T / np.linalg.norm(T)
        b2 = np.cross(b3, [math.cos(r.yaw_rad), math.sin(r.yaw_rad), 0.0])
        b2 /= np.linalg.norm(b2)
        return np.column_stack([np.cross(b2, b3), b2, b3]), r, T

    def omega(t, h=1e-4):
        R = frame(t)[0]
        W = R.T @ (frame(t + h)[0] - frame(t - h)[0]) / (2.0 * h)
        return np.array([W[2, 1], W[0, 2], W[1, 0]])

    for t in (4.0, 5.3, 7.7):
        R, r, T = frame(t)
        w, wd = c._flat_rates(tuple(R[:, 0]), tuple(R[:, 1]), tuple(R[:, 2]), float(np.linalg.norm(T)), r, 0.0, 0.0)
        W = omega(t)
        assert np.max(np.abs(np.array(w[:2]) - W[:2])) < 1e-6
        assert abs(w[0]) + abs(w[1]) > 0.1  # a real feed-forward, not zero against zero
        # the derivatives, up to the heading's coupling Omega_z (Omega_y, -Omega_x) that the
        # feed-forward leaves out (its Omega_z is the heading rate only, 0 here)
        Wd = (omega(t + 1e-3) - omega(t - 1e-3)) / 2e-3
        assert w[2] == 0.0 and abs(W[2]) > 0.01
        assert np.max(np.abs(np.array(wd[:2]) + W[2] * np.array([W[1], -W[0]]) - Wd[:2])) < 1e-4


# --- closed loop --------------------------------------------------------------------------------

def test_one_metre_step_converges():
    # GIVEN hovering 1 m north of the hover point, level WHEN 10 s of the bundled closed loop
    # (rotors with lag and limits, 250 Hz) THEN the error is below 10 um at the end (measured
    # 0.22 um) and below 5 mm after 5 s (measured 1.7 mm), without touching the ground
    cfg = _cfg("trajectory.type=hover", "trajectory.center_ned_m=[0, 0, -5]", "sim.initial.pos_ned_m=[1, 0, -5]",
               "sim.initial.rpy_deg=[0, 0, 0]")
    res = run_closed_loop(cfg, IndiFlatness(cfg), duration_s=10.0)
    assert not res.figures.nan and res.figures.ground_contacts == 0
    e = np.linalg.norm(res.record.array("e_pos"), axis=1)
    assert e[-1] < 1e-5
    t = res.record.array("t")
    assert np.max(e[t > 5.0]) < 5e-3


def test_ninety_degree_flip_settles():
    # GIVEN the attitude-only mode, a 90 degree roll at 180 deg/s from t = 0.5 s WHEN 4 s
    # THEN the attitude error against q_d is below 0.05 deg after 3 s (measured 0.0021 deg;
    # 20 deg at most during the turn) and the vehicle ends at 90 deg of roll
    cfg = _cfg("sim.attitude_reference.enabled=true", "sim.attitude_reference.axis=roll",
               "sim.attitude_reference.rate_deg_s=180", "sim.attitude_reference.turns=0.25",
               "sim.attitude_reference.start_s=0.5", "sim.initial.pos_ned_m=[0, 0, -50]",
               "sim.initial.rpy_deg=[0, 0, 0]", "sim.ground=false")
    res = run_closed_loop(cfg, IndiFlatness(cfg), duration_s=4.0)
    a = res.record.array
    q, qd, t = a("q"), a("q_d"), a("t")
    att = np.degrees(2.0 * np.arccos(np.clip(np.abs(np.sum(q * qd, axis=1)), 0.0, 1.0)))
    roll = np.degrees(np.arctan2(2.0 * (q[:, 0] * q[:, 1] + q[:, 2] * q[:, 3]),
                                 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)))
    assert not res.figures.nan
    assert np.max(att[t > 3.0]) < 0.05
    assert roll[-1] == pytest.approx(90.0, abs=0.01)


def test_registered_as_a_tuned_baseline():
    assert "indi" in cmp.CONTROLLERS and cmp.OURS != "indi"
    sset = cmp.load_scenarios(REPO / "config" / "scenarios.yaml")
    assert sset.preset_of("indi") == REPO / "config" / "tuned" / "indi.yaml"
    tuned = load_config(sset.preset_of("indi"))
    assert cmp.make_controller("indi", tuned).name == "indi"

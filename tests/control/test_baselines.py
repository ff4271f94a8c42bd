"""Issue 5 baselines: Euler FTSMC (Labbadi & Cherkaoui 2019), PX4-style cascade, Lee geometric
SE(3). Each has the cascade's interface; numbers are asserted, not just "it ran"."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.config import load_config
from offboard.control.baselines.euler_ftsmc import (EulerFTSMC, body_from_euler, euler_of_quat, euler_rate_derivative_term,
                                          euler_rates)
from offboard.control.baselines.geometric import GeometricSE3, lee_torque, quat_to_rot, rot_to_quat
from offboard.control.baselines.px4_cascade import PX4Cascade
from offboard.core.geometry import q_from_euler_rpy, q_mul, q_to_rot
from offboard.core.types import Reference
from sim_bridge.physics.closed_loop import attitude_reference, run_closed_loop

from conftest import REPO, vehicle_state

BASELINES = [EulerFTSMC, PX4Cascade, GeometricSE3]
NOMINAL = ["sim.param_variation.enabled=false"]


def _cfg(*sets):
    return load_config(REPO / "config" / "default.yaml", [*NOMINAL, *sets])


_state = vehicle_state


def _hover_ref(p=(0.0, 0.0, -5.0)):
    return Reference(np.array(p, float), np.zeros(3), np.zeros(3))


# --- interface -------------------------------------------------------------------------------

@pytest.mark.parametrize("cls", BASELINES)
def test_interface_hover_point_gives_weight_and_no_torque(cls):
    # GIVEN the vehicle level at rest on its reference WHEN one step THEN thrust = m g, torque 0
    cfg = _cfg()
    c = cls(cfg)
    assert isinstance(c.name, str) and c.name
    out = c.update(_state(), _hover_ref(), 0.0)
    out = c.update(_state(), _hover_ref(), 0.004)
    assert out.valid
    assert out.thrust_n == pytest.approx(cfg.vehicle.mass_kg * cfg.gravity_m_s2, rel=1e-6)
    assert 0.0 < out.thrust_norm < 1.0
    assert np.allclose(out.torque_frd_nm, 0.0, atol=1e-9)
    assert np.allclose(out.rate_cmd_frd_rad_s, 0.0, atol=1e-9)
    assert np.allclose(out.q_d_wxyz, (1.0, 0.0, 0.0, 0.0), atol=1e-9)


@pytest.mark.parametrize("cls", BASELINES)
def test_non_finite_state_is_invalid_and_reset_restores(cls):
    c = cls(_cfg())
    good = c.update(_state(pos=(1.0, 0.0, -5.0)), _hover_ref(), 0.004)
    bad = c.update(_state(pos=(math.nan, 0.0, -5.0)), _hover_ref(), 0.004)
    assert good.valid and not bad.valid
    assert bad.thrust_n == good.thrust_n  # the last good numbers, flagged invalid
    c.reset()
    again = c.update(_state(pos=(1.0, 0.0, -5.0)), _hover_ref(), 0.004)
    assert np.allclose(again.torque_frd_nm, good.torque_frd_nm)


# --- closed loop on the nominal plant ----------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("cls,bound_m", [(EulerFTSMC, 0.01), (PX4Cascade, 0.02), (GeometricSE3, 0.03)])
def test_tracks_paper_trajectory_nominal_plant(cls, bound_m):
    # Airborne at the reference's start, 5 m/s^2-class rotors of the paper vehicle, 250 Hz.
    # Measured: euler 2 mm, px4 11 mm (PX4's velocity D acts on the measured acceleration, so
    # while tracking it takes MPC_XY_VEL_D_ACC = 20 % off the acceleration feed-forward; 2 mm
    # with D on the error), geometric 15 mm (no integrator; Lee's gains scaled).
    cfg = _cfg("sim.initial.pos_ned_m=[4, 4, -1]", "sim.initial.rpy_deg=[10, 0, 0]", "sim.settle_time_s=10")
    fig = run_closed_loop(cfg, cls(cfg), duration_s=20.0).figures
    assert not fig.nan and fig.ground_contacts == 0
    assert fig.pos_rmse_settled_m < bound_m
    assert fig.att_err_max_settled < 0.02


@pytest.mark.parametrize("cls", BASELINES)
def test_hovers_from_an_offset(cls):
    # 1 m north of the hover point, 10 deg roll: within 2 cm after 8 s
    cfg = _cfg("trajectory.type=hover", "trajectory.center_ned_m=[0, 0, -5]", "sim.initial.pos_ned_m=[1, 0, -5]",
               "sim.initial.rpy_deg=[10, 0, 0]")
    res = run_closed_loop(cfg, cls(cfg), duration_s=8.0)
    assert not res.figures.nan
    assert res.figures.final_pos_err_m < 0.02


# --- Lee geometric: the torque law against an independent numpy implementation ---------------

def _hat(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _vee(m):
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


def test_lee_torque_equals_numpy_implementation():
    rng = np.random.default_rng(5)
    for _ in range(200):
        q = rng.normal(size=4)
        qd = rng.normal(size=4)
        q, qd = q / np.linalg.norm(q), qd / np.linalg.norm(qd)
        R, Rd = q_to_rot(q), q_to_rot(qd)
        W, Wd, Wdd = rng.normal(0, 2, 3), rng.normal(0, 2, 3), rng.normal(0, 5, 3)
        J = rng.uniform(0.02, 3.0, 3)
        kR, kW = rng.uniform(0.1, 50, 3), rng.uniform(0.1, 20, 3)
        Jm = np.diag(J)
        eR = 0.5 * _vee(Rd.T @ R - R.T @ Rd)  # Lee et al. eq. 10
        eW = W - R.T @ Rd @ Wd  # eq. 11
        tau = (-kR * eR - kW * eW + np.cross(W, Jm @ W)
               - Jm @ (_hat(W) @ R.T @ Rd @ Wd - R.T @ Rd @ Wdd))  # eq. 16
        got, geR, geW, _ = lee_torque(tuple(R.ravel()), tuple(Rd.ravel()), tuple(W), tuple(Wd), tuple(Wdd),
                                      tuple(J), tuple(kR), tuple(kW))
        assert np.allclose(got, tau, rtol=1e-10, atol=1e-10)
        assert np.allclose(geR, eR, atol=1e-12) and np.allclose(geW, eW, atol=1e-12)


def test_float_rotation_helpers_round_trip():
    rng = np.random.default_rng(2)
    for _ in range(100):
        q = rng.normal(size=4)
        q = q / np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        assert np.allclose(quat_to_rot(*q), q_to_rot(q).ravel(), atol=1e-12)
        assert np.allclose(rot_to_quat(quat_to_rot(*q)), q, atol=1e-9)


# --- Euler FTSMC: the kinematics and its singularity ----------------------------------------

def test_euler_rates_match_quaternion_kinematics():
    # eta_dot = T(eta) w equals the finite difference of the ZYX angles of q(t) under w
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(50):
        eta = (rng.uniform(-2, 2), rng.uniform(-1.2, 1.2), rng.uniform(-2, 2))
        w = rng.normal(0, 1, 3)
        q = q_from_euler_rpy(*eta)
        dq = np.concatenate(([math.cos(0.5 * h * np.linalg.norm(w))],
                             math.sin(0.5 * h * np.linalg.norm(w)) * w / np.linalg.norm(w)))
        e1 = np.array(euler_of_quat(*q_mul(q, dq)))
        e0 = np.array(euler_of_quat(*q))
        assert np.allclose((e1 - e0) / h, euler_rates(eta[0], eta[1], w), atol=1e-4)
        # T^-1 T = I
        assert np.allclose(body_from_euler(eta[0], eta[1], euler_rates(eta[0], eta[1], w)), w, atol=1e-12)


def test_euler_rate_derivative_term_matches_finite_difference():
    rng = np.random.default_rng(4)
    h = 1e-6
    for _ in range(30):
        phi, th = rng.uniform(-2, 2), rng.uniform(-1.2, 1.2)
        w = rng.normal(0, 1, 3)
        pd, td, _ = euler_rates(phi, th, w)
        num = (np.array(euler_rates(phi + h * pd, th + h * td, w)) - np.array(euler_rates(phi, th, w))) / h
        assert np.allclose(euler_rate_derivative_term(phi, th, pd, td, w), num, atol=1e-4)


def test_euler_torque_blows_up_at_90_deg_pitch_and_quaternion_does_not():
    # GIVEN a 1 deg roll error and a small yaw rate WHEN pitch approaches 90 deg
    # THEN the Euler law's torque grows like 1/cos(theta); the cascade's stays bounded.
    from offboard.control.cascade import Cascade

    cfg = _cfg()
    peaks = {}
    for name, build in (("euler_ftsmc", EulerFTSMC), ("abc_aftsmc", Cascade.from_config)):
        mags = []
        for th_deg in (80.0, 89.0, 89.9, 89.99):
            th = math.radians(th_deg)
            qd = q_from_euler_rpy(0.0, th, 0.0)
            q = q_from_euler_rpy(math.radians(1.0), th, 0.0)
            c = build(cfg)
            assert c.name == name
            out = _attitude_only(c, _state(q=q, w=(0.0, 0.0, 0.1)), qd)
            mags.append(float(np.linalg.norm(out.torque_frd_nm)) if out.valid else math.inf)
        peaks[name] = mags
    e = peaks["euler_ftsmc"]
    assert e[3] > 100.0 * e[0]  # ~1/cos: 0.17 -> 1.7e-4
    c = peaks["abc_aftsmc"]
    assert max(c) < 2.0 * min(c) + 1e-9


def _attitude_only(c, state, qd):
    return c.update_attitude(state, qd, np.zeros(3), np.zeros(3), 29.4, 0.004)


def test_attitude_reference_rates_are_the_derivatives_of_q_d():
    from offboard.core.geometry import q_conj

    cfg = _cfg("sim.attitude_reference.enabled=true", "sim.attitude_reference.rate_deg_s=180",
               "sim.attitude_reference.yaw_rate_deg_s=30")
    h = 1e-5
    for t in (1.3, 1.9, 2.5):
        q, w, wd = attitude_reference(cfg, t)
        qp, wp, _ = attitude_reference(cfg, t + h)
        qm, wm, _ = attitude_reference(cfg, t - h)
        assert np.allclose(w, 2.0 * q_mul(q_conj(q), (qp - qm) / (2 * h))[1:], atol=1e-6)
        assert np.allclose(wd, (wp - wm) / (2 * h), atol=1e-5)
    q_end, w_end, _ = attitude_reference(cfg, 10.0)
    assert np.allclose(w_end, 0.0) and abs(abs(q_end[0]) - abs(math.cos(math.radians(30.0)))) < 1e-9


def test_plant_only_mass_scale_leaves_controller_nominal():
    from sim_bridge.physics.plant import make_plant

    cfg = _cfg("sim.plant_mass_scale=1.3", "sim.plant_inertia_scale=1.3")
    p = make_plant(cfg)
    assert p.p.mass_kg == pytest.approx(1.3 * cfg.vehicle.mass_kg)
    assert p.p.inertia[0] == pytest.approx(1.3 * cfg.vehicle.inertia_kg_m2[0])
    assert GeometricSE3(cfg).mass_kg == cfg.vehicle.mass_kg

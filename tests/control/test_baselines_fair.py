"""The baselines of `offboard compare` as their references define them, scored alike: the
Euler FTSMC's desired-angle filter, its own attitude target, PX4's velocity-loop D term,
vertical thrust priority and anti-windup, the geometric controller with integral action,
"ours as published", one actuator limit for every row, and PX4's yaw-rate feed-forward."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.lab import compare as cmp
from offboard.config import load_config
from offboard.control import px4_loops as px4
from offboard.control.cascade import Cascade
from offboard.control.baselines.euler_ftsmc import EulerFTSMC, _AngleFilter, euler_of_quat
from offboard.control.baselines.geometric import GeometricIntegral, GeometricSE3
from offboard.control.baselines.px4_cascade import PX4Cascade
from offboard.core.geometry import q_from_euler_rpy, q_mul, q_to_rot
from offboard.flight.outputs import command_of, torque_authority_nm, world_yaw_rate
from offboard.core.types import ControlOutput, Reference
from sim_bridge.physics.closed_loop import run_closed_loop

from conftest import REPO, vehicle_state

NOMINAL = ["sim.param_variation.enabled=false"]


def _cfg(*sets, base="default.yaml"):
    return load_config(REPO / "config" / base, [*NOMINAL, *sets])


_state = vehicle_state


# --- Euler FTSMC: the desired-angle filter ramps its input ---------------------------------------

def test_euler_angle_filter_follows_a_ramp_without_a_sawtooth():
    # GIVEN eta_d = v t sampled at 50 Hz (wn = 40 rad/s) WHEN filtered THEN, settled, the rate
    # is v and the acceleration 0, as for the continuous ramp. A held input gives a sawtooth
    # of amplitude ~ wn^2 v dt / 2 = 16 rad/s^2 in the acceleration instead.
    f = _AngleFilter(40.0, 1.0)
    v, dt = 1.0, 0.02
    rates, accs = [], []
    for k in range(200):
        yd, acc = f.update([v * k * dt, 0.5 * v * k * dt, 0.0], dt)
        rates.append(yd[0])
        accs.append(acc[0])
    assert max(abs(r - v) for r in rates[-50:]) < 1e-9
    assert max(abs(a) for a in accs[-50:]) < 1e-7


@pytest.mark.slow
def test_euler_tracks_at_a_50_hz_controller_rate():
    # As shipped it crashed here (6.3 m, 97 deg); measured now 0.9 mm, 0.2 deg.
    sset = cmp.load_scenarios(REPO / "config" / "scenarios.yaml")
    res = cmp.compare(sset, ["euler_ftsmc"], duration_s=30.0, jobs=1, only=["rate_50hz"])
    row = res["rows"][0]
    assert row["failure"] is None
    assert row["pos_rmse_settled_m"] < 0.05
    assert row["att_err_max_deg"] < 2.0


# --- every controller exposes the attitude it tracks ---------------------------------------------

def test_euler_q_d_is_its_roll_pitch_yaw_target_not_the_position_loops():
    # GIVEN a reference with yaw 0.8 rad and a 2 m offset (so the vehicle is asked to tilt)
    cfg = _cfg()
    ref = Reference(np.array([2.0, -1.0, -5.0]), np.zeros(3), np.zeros(3), yaw_rad=0.8)
    st = _state()
    e = EulerFTSMC(cfg).update(st, ref, 0.004)
    c = Cascade.from_config(cfg).update(st, ref, 0.004)
    b3_e, b3_c = q_to_rot(e.q_d_wxyz)[:, 2], q_to_rot(c.q_d_wxyz)[:, 2]
    # THEN the same thrust axis as the (shared) position loop asks for
    assert np.allclose(b3_e, b3_c, atol=1e-12)
    assert np.degrees(math.acos(min(1.0, b3_c[2]))) > 5.0  # really tilted
    # AND the ZYX yaw of Euler's q_d is the reference yaw (the angle it servoes), while the
    # position loop's tilt-after-yaw q_d has another ZYX yaw: scoring Euler against it was wrong
    assert euler_of_quat(*e.q_d_wxyz)[2] == pytest.approx(0.8, abs=1e-12)
    assert abs(euler_of_quat(*c.q_d_wxyz)[2] - 0.8) > 1e-3


# --- PX4 velocity loop ---------------------------------------------------------------------------

def _pid(**kw):
    return px4.PositionVelocityPID(3.0 * 9.8, 2.5 * 3.0 * 9.8, 9.8, px4.PositionGains(**kw))


def test_px4_velocity_d_acts_on_the_filtered_measured_acceleration():
    # GIVEN the vehicle at rest WHEN the position setpoint jumps THEN no derivative kick: the
    # acceleration setpoint is P e_v alone (the D term sees the measured acceleration, zero)
    pid = _pid()
    gn = pid.gains
    pid.update(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), 0.0, 0.004)
    out = pid.update(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0]), np.zeros(3), 0.0, 0.004)
    assert out.acc_sp_ned_m_s2[0] == pytest.approx(gn.vel_p[0] * gn.pos_p[0] * 1.0 + pid.integral[0]
                                                   - gn.vel_i[0] * gn.pos_p[0] * 0.004, rel=1e-9)
    # AND for a constant measured acceleration a the filtered estimate converges to a
    # (BlockDerivative: first-order low-pass at MPC_VELD_LP = 5 Hz of the difference quotient)
    pid.reset()
    a = np.array([0.5, -0.2, 0.1])
    for k in range(1000):
        est = pid.measured_acceleration(a * k * 0.004, 0.004)
    assert np.allclose(est, a, rtol=1e-9)
    # AND its time constant is 1 / (2 pi 5 Hz): after one time constant (~32 ms) 1 - 1/e of a step
    pid.reset()
    n = int(round(1.0 / (2 * math.pi * 5.0) / 0.004))
    for k in range(n + 1):
        est = pid.measured_acceleration(a * k * 0.004, 0.004)
    assert est[0] / a[0] == pytest.approx(1.0 - math.exp(-1.0), abs=0.05)


def test_px4_velocity_loop_does_not_amplify_velocity_noise():
    # GIVEN 2 cm/s velocity noise at 250 Hz and no error otherwise THEN the acceleration
    # setpoint's spread stays a fraction of the 1.4 m/s^2 that an unfiltered D on the error gives
    # (D sigma sqrt2 / dt); measured 0.15)
    rng = np.random.default_rng(1)
    pid = _pid()
    acc = []
    for k in range(2000):
        v = rng.normal(0.0, 0.02, 3)
        acc.append(pid.update(np.zeros(3), v, np.zeros(3), np.zeros(3), 0.0, 0.004).acc_sp_ned_m_s2[0])
    assert float(np.std(acc[200:])) < 0.3


def test_px4_vertical_priority_keeps_the_horizontal_margin():
    # GIVEN a demand far above the maximum thrust both up and sideways (tilt limit wide, so
    # that only the thrust limit acts) THEN PX4's priority: T_z = sqrt(T_max^2 - margin^2)
    # with margin = MPC_THR_XY_MARG T_max, and T_xy = what remains of T_max
    pid = _pid(tilt_max_rad=math.radians(89.0), pos_p=(10.0, 10.0, 10.0), vel_max_up_m_s=100.0)
    tmax = pid.thrust_max_n
    out = pid.update(np.zeros(3), np.zeros(3), np.array([50.0, 0.0, -50.0]), np.zeros(3), 0.0, 0.0)
    T = q_to_rot(out.q_sp_wxyz)[:, 2] * out.thrust_n
    assert out.thrust_n == pytest.approx(tmax, rel=1e-9)
    assert T[2] == pytest.approx(math.sqrt(tmax**2 - (0.3 * tmax) ** 2), rel=1e-9)
    assert math.hypot(T[0], T[1]) == pytest.approx(0.3 * tmax, rel=1e-6)
    assert out.thrust_saturated


def test_px4_horizontal_integrator_unwinds_under_the_limit():
    # GIVEN a horizontal error held while the output is limited (tilt at MPC_TILTMAX_AIR)
    # THEN the tracking anti-windup (PX4 PositionControl) keeps the xy integral near the
    # fixed point e_v = (2 / P) (acc - acc_limited), below the plain integral's growth
    pid = _pid()
    for _ in range(2500):  # 10 s at 250 Hz with a 20 m error: tilt-limited all along
        out = pid.update(np.zeros(3), np.zeros(3), np.array([20.0, 0.0, 0.0]), np.zeros(3), 0.0, 0.004)
    assert out.tilt_limited
    assert pid.integral[0] < 0.0  # unwinding: the limited output is already more than asked of it
    assert abs(pid.integral[2]) <= 9.8  # |I_z| <= g


# --- geometric controller with integral action ---------------------------------------------------

def test_geometric_integral_removes_the_mass_error_offset():
    # GIVEN +30 % mass on the plant only, hovering WHEN 20 s THEN Lee's PD keeps the sag
    # m g 0.3 / kx; the PID of Goodarzi et al. removes it
    cfg = _cfg("trajectory.type=hover", "trajectory.center_ned_m=[0, 0, -5]", "sim.initial.pos_ned_m=[0, 0, -5]",
               "sim.initial.rpy_deg=[0, 0, 0]", "sim.plant_mass_scale=1.3", "sim.settle_time_s=15")
    pd = run_closed_loop(cfg, GeometricSE3(cfg), duration_s=20.0)
    pid = run_closed_loop(cfg, GeometricIntegral(cfg), duration_s=20.0)
    off_pd = float(np.abs(pd.record.array("e_pos")[-1, 2]))
    off_pid = float(np.abs(pid.record.array("e_pos")[-1, 2]))
    kx = GeometricSE3(cfg).gains.kx_n_m[2]
    assert off_pd == pytest.approx(0.3 * cfg.vehicle.mass_kg * cfg.gravity_m_s2 / kx, rel=0.1)
    assert off_pid < 0.01 * off_pd


def test_baseline_gains_come_from_the_config():
    cfg = _cfg("baselines.px4.mpc_xy_p=1.5", "baselines.px4.mc_rate_p=[0.1, 0.12, 0.3]",
               "baselines.geometric.kx_n_m=[1, 2, 3]", "baselines.geometric.c1_1_s=0.7")
    p = PX4Cascade(cfg)
    assert p.position.gains.pos_p == (1.5, 1.5, px4.MPC_Z_P)
    assert p.rate.gains.p == (0.1, 0.12, 0.3)
    g = GeometricIntegral(cfg)
    assert g.gains.kx_n_m == (1.0, 2.0, 3.0) and g.integral_gains.c1_1_s == 0.7
    # defaults are PX4's parameter defaults
    d = PX4Cascade(_cfg())
    assert d.position.gains == px4.PositionGains() and d.rate.gains == px4.RateGains()
    assert d.attitude.gains == px4.AttitudeGains()


# --- ours as published; one actuator limit for all -----------------------------------------------

def test_ours_as_published_is_a_row_with_the_paper_laws():
    assert {"abc_aftsmc_paper", "geometric_integral"} <= set(cmp.CONTROLLERS)
    cfg = _cfg()
    paper = load_config(REPO / "config" / "paper.yaml")
    c = cmp.make_controller("abc_aftsmc_paper", cfg)
    assert c.position_gains == paper.position and c.attitude_gains == paper.attitude
    assert c.vehicle == cfg.vehicle and c.gravity_m_s2 == cfg.gravity_m_s2  # the scenario's vehicle
    assert c.name == "abc_aftsmc_paper"


@pytest.mark.parametrize("name", ["abc_aftsmc", "abc_aftsmc_paper", "euler_ftsmc"])
def test_every_controller_meets_the_rotor_torque_authority_on_a_motors_off_base(name):
    # GIVEN the paper preset (no motor model: the plant takes the torque as commanded) and a
    # 30 deg initial roll WHEN a controller flies through compare THEN its torque never
    # exceeds the rotors' authority, the limit the PX4 cascade always had
    cfg = _cfg(base="paper.yaml")
    tau_max = torque_authority_nm(cfg.vehicle)
    res = run_closed_loop(cfg, cmp.limited_controller(name, cfg), duration_s=1.0)
    tq = np.abs(res.record.array("torque"))
    assert np.all(tq <= tau_max * (1 + 1e-12))
    assert tq[:, 0].max() == pytest.approx(tau_max[0], rel=1e-9)  # it did ask for more


def test_summary_never_takes_ours_as_published_for_the_best_baseline():
    rows = [{"scenario": "s", "controller": c, "kind": "position", "failure": None, "pos_rmse_settled_m": v}
            for c, v in (("abc_aftsmc", 0.2), ("abc_aftsmc_paper", 0.01), ("geometric", 0.1))]
    e = cmp.summarize(rows)["s"]
    assert e["best_baseline"] == "geometric" and e["ours_paper"] == 0.01 and e["ratio"] == pytest.approx(2.0)


# --- PX4's yaw-rate feed-forward is about world z ------------------------------------------------

def test_attitude_output_yaw_rate_is_the_world_z_rate_of_q_d():
    # GIVEN q_d tilted 40 deg in roll and 20 in pitch, rotating at w_d (body of q_d)
    q_d = q_from_euler_rpy(math.radians(40), math.radians(20), 0.3)
    w_d = np.array([0.4, -0.7, 1.1])
    # independent: the world angular velocity from R(t) by central differences,
    # Omega^ = R_dot R^T, of q_d(t) = q_d (x) exp(w_d t / 2)
    h = 1e-6

    def rot(t):
        a = np.linalg.norm(w_d) * t
        dq = np.concatenate(([math.cos(a / 2)], math.sin(a / 2) * w_d / np.linalg.norm(w_d)))
        return q_to_rot(q_mul(q_d, dq))

    S = (rot(h) - rot(-h)) / (2 * h) @ rot(0.0).T
    omega_world_z = S[1, 0]
    out = ControlOutput(True, 30.0, 0.5, np.zeros(3), np.zeros(3), q_d, w_d_frd_rad_s=w_d)
    cmd = command_of(out, np.ones(3))
    assert cmd.yaw_rate_rad_s == pytest.approx(omega_world_z, abs=1e-8)
    assert world_yaw_rate(q_d, w_d) == pytest.approx(omega_world_z, abs=1e-8)
    assert abs(cmd.yaw_rate_rad_s - w_d[2]) > 0.1  # the body z rate is another number here
    # AND PX4's attitude P adds it about world z, R^T e3 (ratesp), which is the part of w_d
    # along world z: the projection of R_d w_d onto e3
    rate_ff = px4.AttitudeP().update(q_d, q_d, cmd.yaw_rate_rad_s)
    assert rate_ff == pytest.approx(q_to_rot(q_d)[2, :] * omega_world_z, abs=1e-9)

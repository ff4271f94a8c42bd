"""D17: gains from the vehicle (offboard.control.vehicle_gains; `gains: auto`)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from offboard.config import load_config, load_vehicle
from offboard.control.attitude import manifold_bandwidth_rad_s
from offboard.control.vehicle_gains import vehicle_gains

G = 9.8
ZOO = ["paper_3kg", "x500", "ardupilot_sitl_quad", "px4_sih_quad", "racer_250", "heavy_8kg", "half_authority_3kg"]


def authority_by_hand(v) -> tuple[float, float, float]:
    """Torque at hover from the geometry, written out: each rotor can move its w^2 by
    d = min(w_h^2 - w_min^2, w_max^2 - w_h^2) either way; quad_x: roll 4 b d arm / sqrt(2),
    quad_plus: roll 2 b d arm (the two side rotors); yaw 4 c d (two rotors up, two down)."""
    w2h = v.mass_kg * G / (4 * v.rotor_thrust_coeff)
    d = min(w2h - v.rotor_speed_min_rad_s ** 2, v.rotor_speed_max_rad_s ** 2 - w2h)
    b, c, arm = v.rotor_thrust_coeff, v.rotor_drag_coeff, v.arm_length_m
    rp = 4 * b * d * arm / math.sqrt(2) if v.frame == "quad_x" else 2 * b * d * arm
    return rp, rp, 4 * c * d


def rule_by_hand(v, alpha, rate_hz=None, K_hat0=0.5):
    """The rule written out once more (docs/vehicles.md): the reaching loop's limit, the
    manifold bandwidth, the reaching gains (D19) and the outer poles (D20)."""
    w_m = 1.0 / v.motor_time_constant_s
    c_max = min(0.5 * w_m, 0.25 * rate_hz) if rate_hz else 0.5 * w_m
    w_s = min(7.7, w_m / 3.5, math.sqrt(alpha[0] / 0.2), 0.8 * c_max)
    K_max = min(10.0, 0.75 * alpha[0])
    c0 = min(2.0 * w_s, 0.8 * c_max)
    K0 = min(K_hat0, 0.5 * K_max)
    phi = max((K_max - K0) / (c_max - c0), 2.0 * K0 / c0)
    w_p = w_s / 3.85
    w_z = max(1.25 * w_p, min(2.5, w_m / 8.0))
    return dict(w_s=w_s, c_max=c_max, c0=c0, K_max=K_max, K0=K0, phi=phi, mu1=c0 - K0 / phi, w_p=w_p, w_z=w_z)


@pytest.mark.parametrize("rate_hz", [None, 50.0, 100.0, 250.0])
@pytest.mark.parametrize("name", ZOO)
def test_rule_for_each_zoo_vehicle(name, rate_hz):
    v = load_vehicle(f"config/vehicles/{name}.yaml")
    rule = vehicle_gains(v, G, rate_hz=rate_hz)
    tau = authority_by_hand(v)
    assert rule["inputs"]["torque_authority_nm"] == pytest.approx(tau, rel=6e-3)
    alpha = [t / j for t, j in zip(tau, v.inertia_kg_m2)]
    h = rule_by_hand(v, alpha, rate_hz)
    a = rule["attitude"]
    k = h["w_s"] / 7.7
    assert (a["gamma1"], a["gamma2"], a["eps"]) == pytest.approx((2 * k, 6 * k, 0.1), rel=6e-3)
    assert (a["mu1"], a["phi"], a["dead_zone"]) == pytest.approx((h["mu1"], h["phi"], 0.3 * h["phi"]), rel=6e-3)
    assert a["K_max"] == pytest.approx(h["K_max"], rel=6e-3)
    # D19: the reaching loop's gain mu1 + K_hat / phi is c0 at K_hat0 and c_max at the clamp,
    # and c_max dt stays a quarter of the explicit-Euler limit (2) at the loop rate
    assert a["mu1"] >= 0.5 * h["c0"] * 0.99
    assert a["mu1"] + h["K0"] / a["phi"] == pytest.approx(h["c0"], rel=2e-2)
    assert a["mu1"] + a["K_max"] / a["phi"] <= h["c_max"] * 1.02
    if rate_hz:
        assert (a["mu1"] + a["K_max"] / a["phi"]) / rate_hz <= 0.25 * 1.02
    assert a["ref_acc_max_rad_s2"] == pytest.approx([0.6 * x for x in alpha], rel=6e-3)
    w = [h["w_p"], h["w_p"], h["w_z"]]
    p = rule["position"]
    assert p["m"] == pytest.approx([0.75 * x for x in w], rel=6e-3)
    assert p["n_hat0"] == pytest.approx(w, rel=6e-3)
    assert p["stiffness"] == pytest.approx([0.25 * x * x for x in w], rel=6e-3)
    assert p["bias_gamma"] == pytest.approx([0.625 * x * x for x in w], rel=6e-3)
    # D18: the approach speed, 1.35 m over the time of a bang-bang 90 degree tilt reversal
    bound = rule["inputs"]["binding"] == "authority"
    assert bound == (h["w_s"] == pytest.approx(math.sqrt(alpha[0] / 0.2)))
    want = 1.35 / (2.0 * math.sqrt(math.pi / alpha[0]))
    assert p["approach_speed_m_s"] == pytest.approx(want, rel=6e-3)
    # the manifold built from the rule has the bandwidth the rule meant
    sets = [f"vehicle={name}"] + ([f"controller.rate_hz={rate_hz}"] if rate_hz else [])
    cfg = load_config("config/default.yaml", sets)
    if rate_hz:
        assert cfg.attitude.mu1 == pytest.approx(h["mu1"], rel=6e-3)
        assert cfg.position.approach_speed_m_s == pytest.approx(want, rel=6e-3)
        assert manifold_bandwidth_rad_s(cfg.attitude) == pytest.approx(h["w_s"], rel=5e-3)


@pytest.mark.parametrize("rate_hz", [250.0, 1000.0, 2000.0])
def test_reaching_gains_stay_positive_without_motor_lag(rate_hz):
    """No motor lag and a fast loop: c_max far above c0; mu1 keeps half of c0 and the JSON
    report stays finite (no infinite bandwidth in it)."""
    import dataclasses

    v = dataclasses.replace(load_vehicle("config/vehicles/paper_3kg.yaml"), motor_time_constant_s=0.0)
    rule = vehicle_gains(v, G, 12.0, rate_hz)
    c0 = rule["inputs"]["reaching_rad_s"][0]
    assert rule["attitude"]["mu1"] == pytest.approx(max(0.5 * c0, rule["attitude"]["mu1"]), rel=1e-2)
    assert rule["attitude"]["mu1"] >= 0.49 * c0
    assert rule["attitude"]["mu1"] + rule["attitude"]["K_max"] / rule["attitude"]["phi"] <= 0.25 * rate_hz * 1.02
    json.dumps(rule, allow_nan=False)


def test_rule_on_paper_3kg():
    cfg = load_config("config/default.yaml")
    a = cfg.attitude
    assert (a.gamma1, a.gamma2, a.eps, a.K_max, a.yaw_gain_scale) == (2.0, 6.0, 0.1, 10.0, 0.2)
    # 250 Hz: the reaching loop's limit is 25 rad/s (half the rotors' 50 rad/s), c0 = 2 w_s = 15.4
    assert (a.mu1, a.phi, a.dead_zone) == pytest.approx((15.4 - 0.5 / 0.99, 0.99, 0.297), abs=0.02)
    p = cfg.position
    assert p.m == pytest.approx((1.5, 1.5, 1.875), abs=0.01)
    assert p.n_hat0 == pytest.approx((2.0, 2.0, 2.5), abs=0.01)
    assert p.stiffness == pytest.approx((1.0, 1.0, 1.56), abs=0.01)
    assert p.bias_gamma == pytest.approx((2.5, 2.5, 3.91), abs=0.01)


def _outer_poles(cfg, axis):
    """The outer loop's closed-loop poles about hover, from the controller itself: the
    gains dU/de_p, dU/de_v by finite differences of AdaptiveBackstepping, the bias as the
    integrator d_hat_dot = gamma (e_v + m e_p) (D11), so with e = e_p:
    s^3 - kv s^2 - (kp - gamma) s + gamma m = 0 (kp, kv the two partial derivatives)."""
    import dataclasses

    import numpy as np

    from offboard.control.position import AdaptiveBackstepping

    g = dataclasses.replace(cfg.position, eta=(0.0, 0.0, 0.0), bias_enabled=False, dead_zone_m_s=0.0)

    def U(ep, ev):
        c = AdaptiveBackstepping(g, cfg.vehicle.mass_kg, cfg.gravity_m_s2, cfg.vehicle.thrust_max_n)
        p, v = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        p[axis], v[axis] = ep, ev
        out = c.update_floats(p, v, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.01)
        return out.U_ned_m_s2[axis]

    h = 1e-4
    kp = (U(h, 0.0) - U(-h, 0.0)) / (2 * h)
    kv = (U(0.0, h) - U(0.0, -h)) / (2 * h)
    gam, m = cfg.position.bias_gamma[axis], cfg.position.m[axis]
    return np.roots([1.0, -kv, gam - kp, gam * m])


@pytest.mark.parametrize("name", ["paper_3kg", "heavy_8kg", "racer_250"])
def test_outer_poles_from_one_bandwidth(name):
    """D20: every outer pole at 0.45 to 1.02 times the axis' bandwidth (w_p across; along z
    the larger of 1.25 w_p and min(2.5, w_motor / 8): no tilt needed there), and the
    horizontal ones more than 3 times below the manifold bandwidth."""
    import numpy as np

    cfg = load_config("config/default.yaml", [f"vehicle={name}"])
    w_s = manifold_bandwidth_rad_s(cfg.attitude)
    w_p = w_s / 3.85
    w_z = max(1.25 * w_p, min(2.5, 1.0 / cfg.vehicle.motor_time_constant_s / 8.0))
    for axis, w in ((0, w_p), (1, w_p), (2, w_z)):
        poles = _outer_poles(cfg, axis)
        assert np.all(poles.real < -0.4 * w)
        assert sorted(np.abs(poles)) == pytest.approx([0.45 * w, 1.016 * w, 1.016 * w], rel=0.02)
        if axis < 2:
            assert max(np.abs(poles)) < w_s / 3.0


def test_binding_limits_per_vehicle():
    b = {n: vehicle_gains(load_vehicle(f"config/vehicles/{n}.yaml"), G)["inputs"]["binding"] for n in ZOO}
    assert b["half_authority_3kg"] == "authority"  # 5.9 rad/s: sqrt(6.93 / 0.2)
    assert b["heavy_8kg"] == "motor"  # 60 ms: 16.7 / 3.5 = 4.76 rad/s
    assert b["px4_sih_quad"] == "motor"  # SIH_T_TAU 50 ms


def test_rate_loop_bandwidth_caps_the_manifold_for_the_rates_output():
    v = load_vehicle("config/vehicles/racer_250.yaml")
    assert vehicle_gains(v, G, 6.0)["attitude"]["gamma1"] == pytest.approx(2.0 * 0.65 * 6.0 / 7.7, rel=6e-3)
    cfg = load_config("config/default.yaml", ["vehicle=racer_250", "controller.rate_loop_bandwidth_rad_s=6"])
    assert manifold_bandwidth_rad_s(cfg.attitude) == pytest.approx(0.65 * 6.0, rel=5e-3)


def test_explicit_gains_win_over_the_rule():
    # --set wins
    cfg = load_config("config/default.yaml", ["vehicle=half_authority_3kg", "attitude.gamma1=3.5"])
    assert cfg.attitude.gamma1 == 3.5 and cfg.attitude.gamma2 == pytest.approx(4.59, rel=6e-3)
    # a preset extending default.yaml wins (px4-sih.yaml sets gamma1 1.2, gamma2 3.5)
    cfg = load_config("config/px4-sih.yaml")
    assert (cfg.attitude.gamma1, cfg.attitude.gamma2) == (1.2, 3.5)
    # the paper preset (no `gains: auto`) keeps Table 3
    assert load_config("config/paper.yaml").attitude.gamma1 == 10.0


def test_gains_command_json_and_bad_value():
    out = subprocess.run([sys.executable, "-m", "offboard.cli", "gains", "--config", "config/default.yaml",
                          "--set", "vehicle=heavy_8kg", "--json"], capture_output=True, text=True, check=True)
    rep = json.loads(out.stdout)
    assert rep["vehicle"] == "heavy-8kg" and rep["rule"]["inputs"]["binding"] == "motor"
    assert rep["used"]["attitude"]["gamma1"] == rep["rule"]["attitude"]["gamma1"]
    bad = subprocess.run([sys.executable, "-m", "offboard.cli", "gains", "--set", "attitude.gains=manual"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "attitude.gains: must be auto" in bad.stderr


def test_simulate_json_carries_the_rule():
    out = subprocess.run([sys.executable, "-m", "offboard.cli", "simulate", "--set", "vehicle=racer_250",
                          "--duration", "0.2", "--json"], capture_output=True, text=True, check=True)
    g = json.loads(out.stdout)["gains"]
    assert g["vehicle"] == "racer-250" and g["used"]["position"]["m"] == g["rule"]["position"]["m"]


@pytest.mark.parametrize("w_max", [300.0, 630.0])  # thrust 0.22 and 0.99 of the weight
def test_a_vehicle_that_cannot_hover_is_one_line_naming_the_vehicle(w_max):
    bad = subprocess.run([sys.executable, "-m", "offboard.cli", "simulate", "--set",
                          f"vehicle.rotor_speed_max_rad_s={w_max}"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "Traceback" not in bad.stderr
    assert "(with --set): vehicle: the rotors leave no roll/pitch torque at hover" in bad.stderr

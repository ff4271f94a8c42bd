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


@pytest.mark.parametrize("name", ZOO)
def test_rule_for_each_zoo_vehicle(name):
    v = load_vehicle(f"config/vehicles/{name}.yaml")
    rule = vehicle_gains(v, G)
    tau = authority_by_hand(v)
    assert rule["inputs"]["torque_authority_nm"] == pytest.approx(tau, rel=6e-3)
    alpha = [t / j for t, j in zip(tau, v.inertia_kg_m2)]
    w_s = min(7.7, 1.0 / v.motor_time_constant_s / 6.4, math.sqrt(alpha[0] / 0.2))
    a = rule["attitude"]
    k = w_s / 7.7
    assert (a["gamma1"], a["gamma2"], a["mu1"], a["eps"]) == pytest.approx((2 * k, 6 * k, 3 * k, 0.1), rel=6e-3)
    assert a["K_max"] == pytest.approx(min(10.0, 0.75 * alpha[0]), rel=6e-3)
    assert a["ref_acc_max_rad_s2"] == pytest.approx([0.6 * x for x in alpha], rel=6e-3)
    assert rule["position"]["m"] == pytest.approx([min(0.8, w_s / 9.6)] * 2 + [1.25 * min(0.8, w_s / 9.6)], rel=6e-3)
    # D18: an approach speed only where the torque authority binds the manifold bandwidth,
    # 1.35 m over the time of a bang-bang 90 degree tilt reversal
    bound = math.sqrt(alpha[0] / 0.2) < min(7.7, 1.0 / v.motor_time_constant_s / 6.4)
    want = 1.35 / (2.0 * math.sqrt(math.pi / alpha[0])) if bound else None
    assert rule["position"]["approach_speed_m_s"] == (pytest.approx(want, rel=6e-3) if bound else None)
    # the manifold built from the rule has the bandwidth the rule meant
    cfg = load_config("config/default.yaml", [f"vehicle={name}"])
    assert cfg.position.approach_speed_m_s == (pytest.approx(want, rel=6e-3) if bound else None)
    assert manifold_bandwidth_rad_s(cfg.attitude) == pytest.approx(w_s, rel=5e-3)


def test_rule_on_paper_3kg_gives_the_previous_default_gains():
    cfg = load_config("config/default.yaml")
    a = cfg.attitude
    assert (a.gamma1, a.gamma2, a.eps, a.mu1, a.K_max) == (2.0, 6.0, 0.1, 3.0, 10.0)
    assert a.yaw_gain_scale == 0.2
    assert cfg.position.m == (0.8, 0.8, 1.0)


def test_binding_limits_per_vehicle():
    b = {n: vehicle_gains(load_vehicle(f"config/vehicles/{n}.yaml"), G)["inputs"]["binding"] for n in ZOO}
    assert b["half_authority_3kg"] == "authority"  # 5.9 rad/s: sqrt(6.93 / 0.2)
    assert b["heavy_8kg"] == "motor"  # 60 ms: 16.7 / 6.4 = 2.6 rad/s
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

"""The vehicle zoo (config/vehicles/): every file loads, its derived figures are what its
comment says, and `--set vehicle=NAME` swaps it into any preset."""

from __future__ import annotations

import math

import pytest

from offboard.config import ConfigError, load_config, load_vehicle

ZOO = ["paper_3kg", "x500", "ardupilot_sitl_quad", "px4_sih_quad", "racer_250", "heavy_8kg", "half_authority_3kg"]
G = 9.8


def hover_roll_authority_nm(v) -> float:
    """quad_x: four rotors at arm / sqrt(2) from the roll axis; at hover each can give
    min(T_h - T_min, T_max - T_h) of differential thrust (written out, not the mixer)."""
    t_h = v.mass_kg * G / 4.0
    d = min(t_h - v.rotor_thrust_coeff * v.rotor_speed_min_rad_s ** 2, v.rotor_thrust_coeff * v.rotor_speed_max_rad_s ** 2 - t_h)
    return 4.0 * d * v.arm_length_m / math.sqrt(2.0)


@pytest.mark.parametrize("name", ZOO)
def test_every_zoo_vehicle_loads_and_can_hover(name):
    v = load_vehicle(f"config/vehicles/{name}.yaml")
    assert v.source
    assert v.thrust_max_n > 1.5 * v.mass_kg * G  # thrust/weight above 1.5
    cfg = load_config("config/default.yaml", [f"vehicle={name}"])
    assert cfg.vehicle == v


def test_zoo_figures_match_their_comments():
    half = load_vehicle("config/vehicles/half_authority_3kg.yaml")
    paper = load_vehicle("config/vehicles/paper_3kg.yaml")
    assert hover_roll_authority_nm(half) == pytest.approx(10.4, abs=0.05)
    assert hover_roll_authority_nm(paper) == pytest.approx(20.3, abs=0.05)
    assert half.thrust_max_n / (half.mass_kg * G) == pytest.approx(3.6, abs=0.05)
    racer = load_vehicle("config/vehicles/racer_250.yaml")
    assert racer.mass_kg == 0.6 and racer.thrust_max_n == pytest.approx(4 * 9.0, rel=0.01)
    heavy = load_vehicle("config/vehicles/heavy_8kg.yaml")
    assert heavy.mass_kg == 8.0 and heavy.motor_time_constant_s == 0.06
    assert heavy.thrust_max_n / (heavy.mass_kg * G) == pytest.approx(2.0, abs=0.01)


def test_vehicle_override_by_file_and_unknown_name():
    cfg = load_config("config/default.yaml", ["vehicle=vehicles/racer_250.yaml"])
    assert cfg.vehicle.name == "racer-250"
    with pytest.raises(ConfigError, match="vehicle: no file nosuch"):
        load_config("config/default.yaml", ["vehicle=nosuch"])

"""The plant of a preset: the paper's model (``sim_bridge.physics.dynamics.Plant``) with the
preset's vehicle, its ``sim.plant_*_scale`` mismatch, its ground and its initial state.
``offboard simulate``, the bundled vehicle and the ArduPilot JSON physics build theirs here.
"""

from __future__ import annotations

import math
from dataclasses import replace

from offboard.core.geometry import q_from_euler_rpy
from offboard.core.params import Config
from sim_bridge.physics.dynamics import Plant, PlantParams


def initial_x(cfg: Config) -> list:
    """The plant state at t = 0 (``sim.initial``): rotors at hover speed when airborne with
    ``sim.motors``, at idle on the ground."""
    ini = cfg.sim.initial
    q0 = q_from_euler_rpy(*(math.radians(a) for a in ini.rpy_deg))
    hover = 0.0
    if cfg.sim.motors:  # start the rotors at hover speed when airborne, idle on the ground
        airborne = not (cfg.sim.ground and ini.pos_ned_m[2] >= cfg.sim.ground_down_m)
        v = cfg.vehicle
        hover = math.sqrt(v.mass_kg * cfg.gravity_m_s2 / (4.0 * v.rotor_thrust_coeff)) if airborne else v.rotor_speed_min_rad_s
    return Plant.initial_state(ini.pos_ned_m, ini.vel_ned_m_s, q0, ini.rate_frd_rad_s, (hover,) * 4)


def plant_vehicle(cfg: Config):
    """The plant's vehicle: ``cfg.vehicle`` with ``sim.plant_mass_scale`` and
    ``sim.plant_inertia_scale`` applied (the controllers keep the nominal values)."""
    v, sim = cfg.vehicle, cfg.sim
    if sim.plant_mass_scale == 1.0 and sim.plant_inertia_scale == 1.0:
        return v
    return replace(v, mass_kg=v.mass_kg * sim.plant_mass_scale,
                   inertia_kg_m2=tuple(j * sim.plant_inertia_scale for j in v.inertia_kg_m2))


def make_plant(cfg: Config, reference: bool = False) -> Plant:
    """The plant of ``cfg``; ``reference``: integrated by the unfused reference integrator."""
    return Plant(PlantParams.build(plant_vehicle(cfg), cfg.sim, cfg.gravity_m_s2), initial_x(cfg),
                 cfg.sim.ground, cfg.sim.ground_down_m, reference=reference)

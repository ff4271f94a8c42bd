"""In-process closed loop: a controller at its rate against the plant at the physics rate.

No wall clock and no global randomness: the simulated clock is the only time, and the
sensor noise comes from a ``numpy.random.Generator`` seeded from the config.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from offboard.allocation import Mixer
from offboard.geometry import normalize, q_from_euler_rpy, q_mul, q_exp_rate
from offboard.metrics import FlightFigures, flight_figures
from offboard.params import Config, SimConfig
from offboard.trajectory import make_trajectory
from offboard.types import ControlOutput, VehicleState
from sim_bridge.dynamics import Plant, PlantParams, Truth


def initial_x(cfg: Config) -> list:
    ini = cfg.sim.initial
    q0 = q_from_euler_rpy(*(math.radians(a) for a in ini.rpy_deg))
    hover = 0.0
    if cfg.sim.motors:  # start the rotors at hover speed when airborne, idle on the ground
        airborne = not (cfg.sim.ground and ini.pos_ned_m[2] >= cfg.sim.ground_down_m)
        v = cfg.vehicle
        hover = math.sqrt(v.mass_kg * cfg.gravity_m_s2 / (4.0 * v.rotor_thrust_coeff)) if airborne else v.rotor_speed_min_rad_s
    return Plant.initial_state(ini.pos_ned_m, ini.vel_ned_m_s, q0, ini.rate_frd_rad_s, (hover,) * 4)


def make_plant(cfg: Config) -> Plant:
    return Plant(PlantParams.build(cfg.vehicle, cfg.sim, cfg.gravity_m_s2), initial_x(cfg),
                 cfg.sim.ground, cfg.sim.ground_down_m)


class Sensor:
    """Truth -> what the controller sees: seeded Gaussian noise, then a pure delay."""

    def __init__(self, sim: SimConfig, rng: np.random.Generator):
        self.sim = sim
        self.rng = rng
        self.buffer: deque[VehicleState] = deque()

    def measure(self, truth: Truth) -> VehicleState:
        sim = self.sim
        pos, vel, q, w = truth.pos_ned_m, truth.vel_ned_m_s, truth.q_wxyz, truth.rate_frd_rad_s
        if sim.noise_pos_m > 0.0:
            pos = pos + self.rng.normal(0.0, sim.noise_pos_m, 3)
        if sim.noise_vel_m_s > 0.0:
            vel = vel + self.rng.normal(0.0, sim.noise_vel_m_s, 3)
        if sim.noise_att_rad > 0.0:
            q = normalize(q_mul(q, q_exp_rate(self.rng.normal(0.0, sim.noise_att_rad, 3), 1.0)))
        if sim.noise_rate_rad_s > 0.0:
            w = w + self.rng.normal(0.0, sim.noise_rate_rad_s, 3)
        st = VehicleState(truth.t_s, pos, vel, q, w)
        if sim.delay_s <= 0.0:
            return st
        self.buffer.append(st)
        while len(self.buffer) > 1 and self.buffer[1].t_s <= truth.t_s - sim.delay_s + 1e-9:
            self.buffer.popleft()
        return self.buffer[0]


@dataclass
class Record:
    """One row per control step (the CSV of ``simulate --out``)."""

    columns: dict = field(default_factory=dict)

    def add(self, **values) -> None:
        for k, v in values.items():
            self.columns.setdefault(k, []).append(v)

    def array(self, key: str) -> np.ndarray:
        return np.asarray(self.columns.get(key, []), dtype=float)


@dataclass
class RunResult:
    figures: FlightFigures
    record: Record
    truth: Truth
    steps: int


def run_closed_loop(cfg: Config, controller=None, duration_s: float | None = None) -> RunResult:
    """Fly ``controller`` (default: the paper's cascade) on the plant for ``duration_s``.

    The controller runs at ``controller.rate_hz``; between control steps its torque and thrust
    are held (through the mixer and motor lag when ``sim.motors`` is on). Stops early on NaN.
    """
    if controller is None:
        from offboard.control.cascade import Cascade
        controller = Cascade(cfg)
    duration = cfg.sim.duration_s if duration_s is None else duration_s
    plant = make_plant(cfg)
    traj = make_trajectory(cfg.trajectory)
    sensor = Sensor(cfg.sim, np.random.default_rng(cfg.sim.seed))
    mixer = Mixer(cfg.vehicle) if cfg.sim.motors else None
    dt_phys = 1.0 / cfg.sim.physics_rate_hz
    n_sub = max(1, int(round(cfg.sim.physics_rate_hz / cfg.controller.rate_hz)))
    dt_ctrl = n_sub * dt_phys
    steps = int(math.floor(duration / dt_ctrl + 1e-9))
    rec = Record()
    nan = False
    for k in range(steps + 1):
        truth = plant.truth()
        state = sensor.measure(truth)
        t = k * dt_ctrl
        ref = traj.sample(t)
        out: ControlOutput = controller.update(state, ref, dt_ctrl if k else 0.0)
        sat = False
        if not out.valid or not np.all(np.isfinite(truth.pos_ned_m)):
            nan = True
        if mixer is not None:
            alloc = mixer.allocate(out.thrust_n, out.torque_frd_nm)
            plant.set_input(np.sqrt(alloc.rotor_speed_sq))
            sat = alloc.saturated
        else:
            plant.set_input((out.thrust_n, *out.torque_frd_nm))
        rec.add(t=t, pos=truth.pos_ned_m, vel=truth.vel_ned_m_s, q=truth.q_wxyz, rate=truth.rate_frd_rad_s,
                ref_pos=ref.pos_ned_m, q_d=out.q_d_wxyz, e_pos=out.e_pos_ned_m, e_att=out.e_att, e0=out.e0,
                s=out.s, K_hat=out.K_hat, n_hat=out.n_hat, d_hat=out.d_hat, thrust_n=out.thrust_n,
                thrust_norm=out.thrust_norm, torque=out.torque_frd_nm, rate_cmd=out.rate_cmd_frd_rad_s,
                rotor=truth.rotor_speed_rad_s, saturated=sat, on_ground=truth.on_ground)
        if nan or k == steps:
            break
        for _ in range(n_sub):
            plant.step(dt_phys)
        if not all(math.isfinite(v) for v in plant.x):
            nan = True
            break
    a = rec.array
    K_hat0 = getattr(getattr(cfg, "attitude", None), "K_hat0", (0.0,))
    fig = flight_figures(a("t"), a("e_pos"), a("e_att"), a("s"), a("torque"), a("K_hat"), a("n_hat"),
                         a("saturated"), a("pos"), cfg.sim.settle_time_s, cfg.sim.att_settle_time_s,
                         cfg.acceptance.reach_threshold, cfg.attitude.mu1, float(min(K_hat0)),
                         plant.ground_contacts, nan)
    return RunResult(fig, rec, plant.truth(), len(rec.columns.get("t", [])))

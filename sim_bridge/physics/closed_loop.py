"""In-process closed loop: a controller at its rate against the plant at the physics rate.

No wall clock and no global randomness: the simulated clock is the only time, and the
sensor noise comes from a ``numpy.random.Generator`` seeded from the config.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from offboard.core.allocation import Mixer
from offboard.core.geometry import normalize, q_conj, q_exp_rate, q_mul, q_rotate
from offboard.core.metrics import FlightFigures, flight_figures
from offboard.core.params import Config, SimConfig
from offboard.core.trajectory import make_trajectory
from offboard.core.types import ControlOutput, Reference, VehicleState
from sim_bridge.physics.dynamics import N_STATE, PlantParams, Truth
from sim_bridge.physics.plant import initial_x, make_plant, plant_vehicle


_AXES = {"roll": 0, "pitch": 1, "yaw": 2}


def attitude_reference(cfg: Config, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q_d(t), w_d, w_d_dot (FRD) of ``sim.attitude_reference``: level until start_s, then a
    rotation about one body axis at a constant rate for ``turns`` turns, then level again,
    composed with a heading change at ``yaw_rate_deg_s`` about the world z axis over the same
    time: q_d = q_z(psi(t)) (x) q_axis(angle(t)). (w_d_dot is not defined at the two steps of
    the rate and given as 0 there.)"""
    ar = cfg.sim.attitude_reference
    rate = ar.rate_rad_s
    yaw_rate = math.radians(ar.yaw_rate_deg_s)
    t_end = ar.start_s + ar.turns * 2.0 * math.pi / rate
    tau = min(max(t - ar.start_s, 0.0), t_end - ar.start_s)
    moving = ar.start_s < t < t_end
    ang, psi = rate * tau, yaw_rate * tau
    i = _AXES[ar.axis]
    q_ax = np.zeros(4)
    q_ax[0] = math.cos(0.5 * ang)
    q_ax[1 + i] = math.sin(0.5 * ang)
    q = q_mul(np.array([math.cos(0.5 * psi), 0.0, 0.0, math.sin(0.5 * psi)]), q_ax)
    w_ax = np.zeros(3)
    if not moving:
        return q, np.zeros(3), np.zeros(3)
    w_ax[i] = rate
    v = q_rotate(q_conj(q_ax), np.array([0.0, 0.0, yaw_rate]))  # R_axis^T e3 psi_dot
    return q, w_ax + v, -np.cross(w_ax, v)  # d/dt R^T u = -w x R^T u


def hold_thrust_n(cfg: Config, state: VehicleState, hold_down_m: float) -> float:
    """Altitude hold of the attitude reference mode, the same for every controller:
    a_z = -kp (z - z_hold) - kd v_z, F = m (g - a_z) / b3_z with b3_z = (R e3)_z >= 0.2,
    and the minimum thrust (10 % of m g) while the body z axis points up."""
    ar = cfg.sim.attitude_reference
    m, g = cfg.vehicle.mass_kg, cfg.gravity_m_s2
    w, x, y, _ = (float(a) for a in state.q_wxyz)
    b3z = 1.0 - 2.0 * (x * x + y * y)
    if b3z < 0.2:
        return 0.1 * m * g
    az = -ar.alt_p_1_s2 * (float(state.pos_ned_m[2]) - hold_down_m) - ar.alt_d_1_s * float(state.vel_ned_m_s[2])
    return min(max(m * (g - az) / b3z, 0.1 * m * g), 2.0 * m * g)


class Sensor:
    """Truth -> what the controller sees: seeded Gaussian noise, then a pure delay."""

    def __init__(self, sim: SimConfig, rng: np.random.Generator):
        self.sim = sim
        self.rng = rng
        self.buffer: deque[VehicleState] = deque()
        self._clean = not (sim.noise_pos_m > 0.0 or sim.noise_vel_m_s > 0.0 or sim.noise_att_rad > 0.0
                           or sim.noise_rate_rad_s > 0.0 or sim.delay_s > 0.0)

    def measure(self, truth: Truth) -> VehicleState:
        return self.measure_arrays(truth.t_s, truth.pos_ned_m, truth.vel_ned_m_s, truth.q_wxyz,
                                   truth.rate_frd_rad_s)

    def measure_arrays(self, t_s: float, pos, vel, q, w) -> VehicleState:
        """``measure`` from the true position, velocity, attitude and rate (arrays, not modified)."""
        if self._clean:  # no noise, no delay: the truth as it is
            return VehicleState(t_s, pos, vel, q, w)
        sim = self.sim
        if sim.noise_pos_m > 0.0:
            pos = pos + self.rng.normal(0.0, sim.noise_pos_m, 3)
        if sim.noise_vel_m_s > 0.0:
            vel = vel + self.rng.normal(0.0, sim.noise_vel_m_s, 3)
        if sim.noise_att_rad > 0.0:
            q = normalize(q_mul(q, q_exp_rate(self.rng.normal(0.0, sim.noise_att_rad, 3), 1.0)))
        if sim.noise_rate_rad_s > 0.0:
            w = w + self.rng.normal(0.0, sim.noise_rate_rad_s, 3)
        st = VehicleState(t_s, pos, vel, q, w)
        if sim.delay_s <= 0.0:
            return st
        self.buffer.append(st)
        while len(self.buffer) > 1 and self.buffer[1].t_s <= t_s - sim.delay_s + 1e-9:
            self.buffer.popleft()
        return self.buffer[0]


def _unsaturated_speeds(cols, lo: float, hi: float, thrust_n, torque_frd_nm) -> list | None:
    """``Mixer.allocate``'s first case on floats: the rotor speeds [rad/s] when w^2 = A^-1
    [F, tau] is within the limits, None when it is not (then ``Mixer.allocate`` desaturates).
    The same operations in the same order as ``Mixer.allocate``, so the same speeds to the
    last bit; ``cols``: the columns of A^-1 (``Mixer.A_inv.T``)."""
    (f0, f1, f2, f3), (x0, x1, x2, x3), (y0, y1, y2, y3), (z0, z1, z2, z3) = cols
    t0, t1, t2 = torque_frd_nm.tolist() if type(torque_frd_nm) is np.ndarray else torque_frd_nm
    F = float(thrust_n)
    w0 = F * f0 + (t0 * x0 + t1 * y0) + t2 * z0
    w1 = F * f1 + (t0 * x1 + t1 * y1) + t2 * z1
    w2 = F * f2 + (t0 * x2 + t1 * y2) + t2 * z2
    w3 = F * f3 + (t0 * x3 + t1 * y3) + t2 * z3
    if lo <= w0 <= hi and lo <= w1 <= hi and lo <= w2 <= hi and lo <= w3 <= hi:
        return [math.sqrt(w0), math.sqrt(w1), math.sqrt(w2), math.sqrt(w3)]
    return None


@dataclass
class Record:
    """One row per control step (the CSV of ``simulate --out``): column name -> a sequence
    with one entry per step (``run_closed_loop`` gives lists for scalars and (steps, n)
    arrays for vectors; ``add`` appends to lists)."""

    columns: dict = field(default_factory=dict)

    def add(self, **values) -> None:
        for k, v in values.items():
            col = self.columns.setdefault(k, [])
            if not isinstance(col, list):
                col = self.columns[k] = list(col)
            col.append(v)

    def array(self, key: str) -> np.ndarray:
        """The column as a float array of its own (a copy)."""
        return np.array(self.columns.get(key, []), dtype=float)


@dataclass
class RunResult:
    figures: FlightFigures
    record: Record
    truth: Truth
    steps: int


def settle_times(cfg: Config, duration_s: float) -> tuple[float, float]:
    """When the settled figures start (position, attitude): ``sim.settle_time_s`` and
    ``sim.att_settle_time_s``, but a run shorter than twice them is judged on its second
    half (as ``fly`` judges a short flight), so that it has settled figures at all."""
    half = 0.5 * duration_s
    return min(cfg.sim.settle_time_s, half), min(cfg.sim.att_settle_time_s, half)


def run_closed_loop(cfg: Config, controller=None, duration_s: float | None = None,
                    progress=None, reference: bool = False) -> RunResult:
    """Fly ``controller`` (default: the paper's cascade) on the plant for ``duration_s``.
    ``progress(phase, t_s, pos_err_m)``, if given, is called every simulated second (it
    decides itself whether to print).

    The controller runs at ``controller.rate_hz``; between control steps its torque and thrust
    are held (through the mixer and motor lag when ``sim.motors`` is on). Stops early on NaN.
    ``reference``: the plant integrated by ``rk4_step_reference`` (the same numbers, slower).
    """
    plant = make_plant(cfg, reference)
    flight = _flight(cfg, controller, duration_s, progress, plant)
    step = plant.step
    try:
        while True:
            n_sub, dt_phys = next(flight)
            for _ in range(n_sub):
                step(dt_phys)
    except StopIteration as done:
        return done.value


def run_closed_loop_batch(cfgs, controllers=None, duration_s: float | None = None) -> list[RunResult]:
    """``run_closed_loop`` of every config at once: each flight's controller, sensor and
    record in Python as there, the plants stepped together by one ``BatchPlant`` (numpy over
    the flights). The same RunResults as ``run_closed_loop`` one by one, to the last bit
    (tests/sim/test_fast_sim.py). ``controllers``: one per config, or None (the cascade each).
    The flights must share the physics and control rates and the duration, and what
    ``BatchPlant`` needs shared (the motor model, the variations' frequencies)."""
    from sim_bridge.physics.batch import BatchPlant

    cfgs = list(cfgs)
    controllers = [None] * len(cfgs) if controllers is None else list(controllers)
    if len(controllers) != len(cfgs):
        raise ValueError("run_closed_loop_batch: one controller per config")
    rates = {(c.sim.physics_rate_hz, c.controller.rate_hz, c.sim.duration_s if duration_s is None else duration_s)
             for c in cfgs}
    if len(rates) != 1:
        raise ValueError("run_closed_loop_batch: the flights must share the physics and control rates and the duration")
    batch = BatchPlant([PlantParams.build(plant_vehicle(c), c.sim, c.gravity_m_s2) for c in cfgs],
                       [initial_x(c) for c in cfgs], [c.sim.ground for c in cfgs], [c.sim.ground_down_m for c in cfgs])
    flights = {j: _flight(c, ctrl, duration_s, None, batch.column(j)) for j, (c, ctrl) in enumerate(zip(cfgs, controllers))}
    results: list = [None] * len(cfgs)
    with np.errstate(all="ignore"):  # a diverged flight's plant goes on stepping, unread
        while flights:
            sub = None
            for j, fl in list(flights.items()):
                try:
                    sub = next(fl)
                except StopIteration as done:
                    results[j] = done.value
                    del flights[j]
            if flights and sub is not None:
                for _ in range(sub[0]):
                    batch.step(sub[1])
    return results


def _flight(cfg: Config, controller, duration_s: float | None, progress, plant):
    """``run_closed_loop`` as a generator: after each control step it yields (n_sub, dt_phys),
    the physics steps the caller makes ``plant`` take, and it returns the RunResult. ``plant``:
    a ``Plant``, or a column of a ``BatchPlant`` (``run_closed_loop_batch``)."""
    if controller is None:
        from offboard.controllers import make_controller
        controller = make_controller(cfg.controller.law, cfg)
    duration = cfg.sim.duration_s if duration_s is None else duration_s
    reference = getattr(plant, "reference", False)
    traj = make_trajectory(cfg.trajectory)
    sensor = Sensor(cfg.sim, np.random.default_rng(cfg.sim.seed))
    mixer = Mixer(cfg.vehicle, cfg.sim.mixer) if cfg.sim.motors else None
    if mixer is not None:
        mix_cols, w2_lo, w2_hi = tuple(map(tuple, mixer.A_inv.T.tolist())), mixer.lo, mixer.hi
    dt_phys = 1.0 / cfg.sim.physics_rate_hz
    n_sub = max(1, int(round(cfg.sim.physics_rate_hz / cfg.controller.rate_hz)))
    dt_ctrl = n_sub * dt_phys
    steps = int(math.floor(duration / dt_ctrl + 1e-9))
    nan = False
    att_mode = cfg.sim.attitude_reference.enabled
    if att_mode:  # attitude-only: hold the start position's altitude, e_pos is the drift from it
        p0 = np.array(cfg.sim.initial.pos_ned_m, dtype=float)
        hold_down = float(p0[2])
        hold_ref = Reference(p0, np.zeros(3), np.zeros(3))
    # The record, kept compact while flying: the plant state x as one flat list of floats per
    # step, the scalars in lists, and the vectors of the reference and the output as one
    # concatenated row per step; split into the Record's columns (in the CSV's order) at the
    # end. (Record.add with an array per vector per step cost ~7 us a step, half the cascade.)
    xs: list = []
    rows: list = []
    t_col, e0_col, thrust_col, thrust_norm_col, sat_col, ground_col = [], [], [], [], [], []
    r_x, r_row = xs.extend, rows.append
    r_t, r_e0, r_thrust_n, r_thrust_norm, r_saturated, r_on_ground = (
        t_col.append, e0_col.append, thrust_col.append, thrust_norm_col.append, sat_col.append, ground_col.append)
    concatenate = np.concatenate
    isfinite = math.isfinite
    array = np.array
    measure = sensor.measure_arrays
    update = controller.update
    every = max(1, int(round(1.0 / dt_ctrl)))
    for k in range(steps + 1):
        # the truth of the plant (what Plant.truth() holds), without building a Truth
        x = plant.x
        pos = array(x[0:3])
        vel, q, rate = array(x[3:6]), array(x[6:10]), array(x[10:13])
        state = measure(plant.t, pos, vel, q, rate)
        t = k * dt_ctrl
        if att_mode:
            ref = hold_ref
            q_d, w_d, w_d_dot = attitude_reference(cfg, t)
            out: ControlOutput = controller.update_attitude(state, q_d, w_d, w_d_dot,
                                                            hold_thrust_n(cfg, state, hold_down), dt_ctrl if k else 0.0)
        else:
            ref = traj.sample(t)
            out = update(state, ref, dt_ctrl if k else 0.0)
        sat = False
        if not (out.valid and isfinite(x[0]) and isfinite(x[1]) and isfinite(x[2])):
            nan = True
        if mixer is not None:
            alloc = None if reference else _unsaturated_speeds(mix_cols, w2_lo, w2_hi, out.thrust_n,
                                                               out.torque_frd_nm)
            if alloc is None:
                alloc = mixer.allocate(out.thrust_n, out.torque_frd_nm)
                plant.set_input(np.sqrt(alloc.rotor_speed_sq))
                sat = alloc.saturated
            else:
                plant.set_input(alloc)
            # a controller that desaturates its own wrench (D23) sends one the rotors can make:
            # its step still counts as saturated when it says the wrench it asked for was not
            sat = sat or out.limits.rotors_saturated
        else:
            tq = out.torque_frd_nm
            plant.set_input((out.thrust_n, *(tq.tolist() if type(tq) is np.ndarray else tq)))
        r_t(t)
        r_x(x)  # pos, vel, q, rate, rotor: the truth
        r_row(concatenate((ref.pos_ned_m, out.q_d_wxyz, (pos - ref.pos_ned_m) if att_mode else out.e_pos_ned_m,
                           out.e_att, out.s, out.K_hat, out.n_hat, out.d_hat, out.torque_frd_nm,
                           out.rate_cmd_frd_rad_s)))
        r_e0(out.e0)
        r_thrust_n(out.thrust_n)
        r_thrust_norm(out.thrust_norm)
        r_saturated(sat)
        r_on_ground(plant.on_ground)
        if nan or k == steps:
            break
        if progress is not None and k % every == 0:
            progress("simulate", t, float(np.linalg.norm(pos - ref.pos_ned_m)))
        yield n_sub, dt_phys
        if not all(map(isfinite, plant.x)):
            nan = True
            break
    X = np.array(xs, dtype=float).reshape(-1, N_STATE)
    V = np.asarray(rows, dtype=float)  # a ragged row (a vector changed length) raises here
    vec = {}
    i = 0  # the widths of the last row's parts (every row has the same)
    for key, a in zip(("ref_pos", "q_d", "e_pos", "e_att", "s", "K_hat", "n_hat", "d_hat", "torque", "rate_cmd"),
                      (ref.pos_ned_m, out.q_d_wxyz, pos if att_mode else out.e_pos_ned_m, out.e_att, out.s,
                       out.K_hat, out.n_hat, out.d_hat, out.torque_frd_nm, out.rate_cmd_frd_rad_s)):
        n = np.size(a)
        vec[key] = V[:, i:i + n]
        i += n
    if i != V.shape[1]:
        raise ValueError(f"record: rows of {V.shape[1]} values, the parts make {i}")
    rec = Record({"t": t_col, "pos": X[:, 0:3], "vel": X[:, 3:6], "q": X[:, 6:10], "rate": X[:, 10:13],
                  "ref_pos": vec["ref_pos"], "q_d": vec["q_d"], "e_pos": vec["e_pos"], "e_att": vec["e_att"],
                  "e0": e0_col, "s": vec["s"], "K_hat": vec["K_hat"], "n_hat": vec["n_hat"], "d_hat": vec["d_hat"],
                  "thrust_n": thrust_col, "thrust_norm": thrust_norm_col, "torque": vec["torque"],
                  "rate_cmd": vec["rate_cmd"], "rotor": X[:, 13:17], "saturated": sat_col, "on_ground": ground_col})
    a = rec.array
    K_hat0 = getattr(getattr(cfg, "attitude", None), "K_hat0", (0.0,))
    settle_s, att_settle_s = settle_times(cfg, duration)
    fig = flight_figures(a("t"), a("e_pos"), a("e_att"), a("s"), a("torque"), a("K_hat"), a("n_hat"),
                         a("saturated"), a("pos"), settle_s, att_settle_s,
                         cfg.acceptance.reach_threshold, cfg.attitude.mu1, float(min(K_hat0)),
                         plant.ground_contacts, nan)
    return RunResult(fig, rec, plant.truth(), len(rec.columns.get("t", [])))

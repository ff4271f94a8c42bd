"""sim_bridge.physics.dynamics against independent computations.

- ``derivative`` against a numpy implementation written here from docs/control.md
  "Conventions" (generic quaternion product, full rotation matrix, ``np.cross`` Euler
  equation, rotor wrench from ``r x f`` of each rotor), with the paper's parameter changes
  re-typed from Section VI rather than taken from the module.
- ``Plant`` (fixed RK4) against ``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-10) on the
  same piecewise-constant inputs; the gap is shown to be RK4 truncation by its order (16x
  smaller at half the step).
- Physics that needs no reference solver: hover, free fall, torque-free rotation, ground
  contact, rotor limits and lag.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from offboard.core.params import ParamVariation, SimConfig, VehicleParams
from sim_bridge.physics.dynamics import N_STATE, Plant, PlantParams, derivative, rk4_step

G = 9.8  # Table 3
# The paper's vehicle with rotor data of config/vehicles/paper_3kg.yaml.
VEHICLE = VehicleParams(
    mass_kg=3.0, inertia_kg_m2=(1.5, 1.5, 3.0), frame="quad_x", arm_length_m=1.0,
    rotor_thrust_coeff=1.84e-5, rotor_drag_coeff=2.944e-7, rotor_speed_min_rad_s=100.0,
    rotor_speed_max_rad_s=1000.0, motor_time_constant_s=0.02, thrust_model_factor=1.0,
)
HOVER_RAD_S = math.sqrt(VEHICLE.mass_kg * G / (4.0 * VEHICLE.rotor_thrust_coeff))  # ~632 rad/s
NO_VARIATION = ParamVariation(enabled=False)
# Everything on: disturbances, drag on the air-relative velocity, steady wind and gusts.
DISTURBED = dict(
    force_disturbance_ned_n=(0.3, -0.2, 0.5), torque_disturbance_frd_nm=(0.02, -0.01, 0.03),
    drag_linear_n_s_m=(0.2, 0.3, 0.4), drag_quadratic_n_s2_m2=(0.05, 0.06, 0.07),
    wind_ned_m_s=(2.0, -1.0, 0.3), gust_amplitude_m_s=(0.8, 0.5, 0.2), gust_period_s=3.0,
)

# Paper Section VI, re-typed: amplitude, angular frequency [rad/s], phase [rad].
PAPER_CHANGES = ((0.025, 0.03, 0.3), (0.03, 0.02, 0.25), (0.04, 0.04, 0.35), (0.035, 0.015, 0.4))


def plant_params(vehicle: VehicleParams = VEHICLE, **sim) -> PlantParams:
    sim.setdefault("param_variation", NO_VARIATION)
    return PlantParams.build(vehicle, SimConfig(**sim), G)


# --- independent reference -------------------------------------------------------------------

def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product, scalar first: [a0 b0 - a.b, a0 b + b0 a + a x b]."""
    return np.concatenate([[a[0] * b[0] - a[1:] @ b[1:]], a[0] * b[1:] + b[0] * a[1:] + np.cross(a[1:], b[1:])])


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rot(q: np.ndarray) -> np.ndarray:
    """R(q) of a unit quaternion (body to world): I + 2 q0 [v]x + 2 [v]x^2."""
    q = np.asarray(q, float) / np.linalg.norm(q)
    V = skew(q[1:])
    return np.eye(3) + 2.0 * q[0] * V + 2.0 * V @ V


def mass_inertia_ref(t: float, m: float, J: tuple, pv: ParamVariation) -> tuple[float, np.ndarray]:
    """(m, diag J) at t: change i of Section VI goes to the parameter mapping[i], times scale."""
    vals = {"mass": m, "ixx": J[0], "iyy": J[1], "izz": J[2], "none": 0.0}
    if pv.enabled:
        for name, (a, w, ph) in zip(pv.mapping, PAPER_CHANGES):
            vals[name] += pv.scale * a * math.sin(w * t + ph)
    return vals["mass"], np.array([vals["ixx"], vals["iyy"], vals["izz"]])


ROTORS_QUAD_X = (  # PX4 order: position (x, y) FRD as multiples of the arm, spin (+1 CCW from above)
    ((1.0, 1.0), +1), ((-1.0, -1.0), +1), ((1.0, -1.0), -1), ((-1.0, 1.0), -1),
)


def rotor_wrench_ref(w: np.ndarray, v: VehicleParams) -> tuple[float, np.ndarray]:
    """F and tau from the rotor speeds: each rotor pushes b w^2 along -z body at r_i, its drag
    reaction is +c w^2 about +z FRD when it spins CCW seen from above."""
    F, tau = 0.0, np.zeros(3)
    for ((x, y), spin), wi in zip(ROTORS_QUAD_X, w):
        r = v.arm_length_m / math.sqrt(2.0) * np.array([x, y, 0.0])
        f = np.array([0.0, 0.0, -v.rotor_thrust_coeff * wi * wi])
        F += -f[2]
        tau += np.cross(r, f) + spin * v.rotor_drag_coeff * wi * wi * np.array([0.0, 0.0, 1.0])
    return F, tau


def derivative_ref(t: float, x: np.ndarray, u: np.ndarray, v: VehicleParams, sim: SimConfig) -> np.ndarray:
    x = np.asarray(x, float)
    vel, q, w, rotor = x[3:6], x[6:10], x[10:13], x[13:17]
    m, Jd = mass_inertia_ref(t, v.mass_kg, v.inertia_kg_m2, sim.param_variation)
    J = np.diag(Jd)
    if sim.motors:
        F, tau = rotor_wrench_ref(rotor, v)
        cmd = np.clip(u, v.rotor_speed_min_rad_s, v.rotor_speed_max_rad_s)
        rotor_dot = (cmd - rotor) / v.motor_time_constant_s
    else:
        F, tau = u[0], np.asarray(u[1:4], float)
        rotor_dot = np.zeros(4)
    wind = np.array(sim.wind_ned_m_s) + np.array(sim.gust_amplitude_m_s) * math.sin(2.0 * math.pi * t / sim.gust_period_s)
    rel = vel - wind
    f_ext = np.array(sim.force_disturbance_ned_n) - np.array(sim.drag_linear_n_s_m) * rel \
        - np.array(sim.drag_quadratic_n_s2_m2) * np.abs(rel) * rel
    e3 = np.array([0.0, 0.0, 1.0])
    v_dot = G * e3 - F / m * rot(q) @ e3 + f_ext / m
    q_dot = 0.5 * quat_mul(q, np.concatenate([[0.0], w]))
    w_dot = np.linalg.solve(J, -np.cross(w, J @ w) + tau + np.array(sim.torque_disturbance_frd_nm))
    return np.concatenate([vel, v_dot, q_dot, w_dot, rotor_dot])


def random_state(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return np.concatenate([rng.uniform(-10, 10, 3), rng.uniform(-5, 5, 3), q, rng.uniform(-3, 3, 3),
                           rng.uniform(VEHICLE.rotor_speed_min_rad_s, VEHICLE.rotor_speed_max_rad_s, 4)])


# --- derivative ------------------------------------------------------------------------------

SIM_CASES = {
    "plain": SimConfig(param_variation=NO_VARIATION),
    "paper_variation": SimConfig(),
    "variation_remapped_x20": SimConfig(param_variation=ParamVariation(scale=20.0, mapping=("izz", "none", "mass", "ixx"))),
    "drag_wind_dist": SimConfig(param_variation=NO_VARIATION, **DISTURBED),
    "all_motors_off": SimConfig(param_variation=ParamVariation(scale=10.0), **DISTURBED),
    "motors": SimConfig(param_variation=NO_VARIATION, motors=True),
    "all_motors_on": SimConfig(param_variation=ParamVariation(scale=10.0), motors=True, **DISTURBED),
}


@pytest.mark.parametrize("name", list(SIM_CASES))
def test_derivative_matches_independent_numpy(name):
    # GIVEN random states, times and inputs (rotor commands partly outside the limits)
    sim = SIM_CASES[name]
    p = PlantParams.build(VEHICLE, sim, G)
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    for _ in range(200):
        x = random_state(rng)
        t = float(rng.uniform(0.0, 200.0))
        if sim.motors:
            u = rng.uniform(0.0, 1.3 * VEHICLE.rotor_speed_max_rad_s, 4)
        else:
            u = np.concatenate([[rng.uniform(0.0, 60.0)], rng.uniform(-3.0, 3.0, 3)])
        # WHEN / THEN
        got = np.array(derivative(t, list(x), list(u), p))
        want = derivative_ref(t, x, u, VEHICLE, sim)
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-10)


def test_mass_inertia_follows_section_vi():
    p = PlantParams.build(VEHICLE, SimConfig(), G)
    for t in np.linspace(0.0, 300.0, 31):
        m, J = mass_inertia_ref(t, 3.0, (1.5, 1.5, 3.0), ParamVariation())
        np.testing.assert_allclose(p.mass_inertia(t), [m, *J], rtol=0, atol=1e-15)
    assert p.mass_inertia(0.0)[0] == pytest.approx(3.0 + 0.025 * math.sin(0.3), abs=1e-15)
    # disabled or zero scale: the nominal values at every t
    for pv in (ParamVariation(enabled=False), ParamVariation(scale=0.0)):
        q = PlantParams.build(VEHICLE, SimConfig(param_variation=pv), G)
        assert q.mass_inertia(17.0) == (3.0, 1.5, 1.5, 3.0)


def test_relative_variation_is_the_same_fraction_on_any_vehicle():
    """relative: a_i times the vehicle's own value over the paper vehicle's: the paper's
    vehicle sees exactly the paper's amplitudes, a 0.6 kg racer the same fractions."""
    import dataclasses

    rel = ParamVariation(relative=True)
    paper = PlantParams.build(VEHICLE, SimConfig(param_variation=rel), G)
    assert paper.variations == PlantParams.build(VEHICLE, SimConfig(), G).variations
    small = dataclasses.replace(VEHICLE, mass_kg=0.6, inertia_kg_m2=(0.003, 0.004, 0.006))
    nominal = np.array([0.6, 0.003, 0.004, 0.006])
    pr, pa = (PlantParams.build(small, SimConfig(param_variation=pv), G) for pv in (rel, ParamVariation()))
    for t in np.linspace(0.0, 300.0, 31):
        m, J = mass_inertia_ref(t, 3.0, (1.5, 1.5, 3.0), ParamVariation())
        paper_frac = (np.array([m, *J]) - [3.0, 1.5, 1.5, 3.0]) / [3.0, 1.5, 1.5, 3.0]
        np.testing.assert_allclose((np.array(pr.mass_inertia(t)) - nominal) / nominal, paper_frac, rtol=1e-9, atol=1e-15)
    # absolute amplitudes exceed this inertia (0.04 kg m^2 on Iyy = 0.004): what relative avoids
    assert min(pa.mass_inertia(t)[2] for t in np.linspace(0.0, 300.0, 301)) < 0.0


# --- RK4 Plant against solve_ivp -------------------------------------------------------------

SEGMENT_S = 0.25
DURATION_S = 3.0


def input_schedule(motors: bool, rng: np.random.Generator) -> list:
    n = int(round(DURATION_S / SEGMENT_S))
    if motors:
        return [list(HOVER_RAD_S + rng.uniform(-20.0, 20.0, 4)) for _ in range(n)]
    return [[VEHICLE.mass_kg * G * rng.uniform(0.8, 1.2), *rng.uniform(-0.5, 0.5, 3)] for _ in range(n)]


def x0_flying(motors: bool) -> list:
    q = np.array([0.95, 0.2, -0.1, 0.2])
    q /= np.linalg.norm(q)
    return Plant.initial_state((1.0, -2.0, -10.0), (0.5, -0.3, 0.2), q, (0.3, -0.2, 0.4),
                               (HOVER_RAD_S,) * 4 if motors else (0.0,) * 4)


def run_plant(p: PlantParams, inputs: list, dt: float) -> np.ndarray:
    plant = Plant(p, x0_flying(p.motors), ground=False)
    steps = int(round(SEGMENT_S / dt))
    out = [list(plant.x)]
    for u in inputs:
        plant.set_input(u)
        for _ in range(steps):
            plant.step(dt)
        out.append(list(plant.x))
    return np.array(out)


def run_reference(p: PlantParams, inputs: list, rtol: float = 1e-10) -> np.ndarray:
    """solve_ivp segment by segment, restarted at each input change (no step across a jump)."""
    x = np.array(x0_flying(p.motors))
    out = [x]
    for k, u in enumerate(inputs):
        sol = solve_ivp(lambda t, y: derivative(t, y, u, p), (k * SEGMENT_S, (k + 1) * SEGMENT_S), x,
                        method="DOP853", rtol=rtol, atol=1e-2 * rtol)
        assert sol.success
        x = sol.y[:, -1]
        out.append(x)
    return np.array(out)


@pytest.mark.parametrize("motors", [False, True], ids=["motors_off", "motors_on"])
def test_plant_matches_solve_ivp(motors):
    """Tolerances: the reference at rtol 1e-10 is itself good to ~1e-8 m over the 12 segments
    (measured against rtol 1e-13); RK4 at 1 kHz adds ~1e-9 m (O(dt^4), next test). 1e-6 m
    and 1e-6 m/s leave two orders of margin while a wrong term of any kind (one sign, one
    missing 1/m, a rotor lag at the wrong place) shows up at 1e-3 or more."""
    p = plant_params(motors=motors, param_variation=ParamVariation(scale=10.0), **DISTURBED)
    inputs = input_schedule(motors, np.random.default_rng(7 if motors else 3))
    ref = run_reference(p, inputs)
    got = run_plant(p, inputs, 1e-3)
    # the trajectory moved: this is not a comparison of two resting states
    assert np.linalg.norm(ref[-1, 0:3] - ref[0, 0:3]) > 1.0
    assert np.ptp(ref[:, 10:13]) > 0.1
    # quaternion: unit in the plant (renormalised), and unit in the reference solution
    np.testing.assert_allclose(np.linalg.norm(got[:, 6:10], axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(ref[:, 6:10], axis=1), 1.0, atol=1e-8)
    err = np.abs(got - ref)
    assert err[:, 0:3].max() < 1e-6  # position [m]
    assert err[:, 3:6].max() < 1e-6  # velocity [m/s]
    assert err[:, 6:10].max() < 1e-8  # quaternion
    assert err[:, 10:13].max() < 1e-8  # body rate [rad/s]
    assert err[:, 13:17].max() < 1e-6  # rotor speed [rad/s] (of ~632)


def test_plant_error_is_rk4_truncation():
    """Against a tighter reference (rtol 1e-12), halving the step from 2 ms to 1 ms divides the
    gap by ~2^4 = 16: the gap is the integrator's order, not a modelling difference between
    the two runs (motors on: the rotor lag is the stiffest part and dominates the error)."""
    p = plant_params(motors=True, param_variation=ParamVariation(scale=10.0), **DISTURBED)
    inputs = input_schedule(True, np.random.default_rng(7))
    ref = run_reference(p, inputs, rtol=1e-12)
    e_2ms = np.abs(run_plant(p, inputs, 2e-3) - ref)
    e_1ms = np.abs(run_plant(p, inputs, 1e-3) - ref)
    for a, b in ((0, 3), (3, 6), (6, 10), (10, 13)):
        assert 12.0 < e_2ms[:, a:b].max() / e_1ms[:, a:b].max() < 21.0
    assert e_1ms[:, 0:3].max() < 1e-9


# --- physical sanity -------------------------------------------------------------------------

def test_hover_holds_position_exactly():
    # GIVEN level attitude, at rest, thrust m g, no torque (motors off)
    p = plant_params()
    plant = Plant(p, Plant.initial_state((1.0, 2.0, -5.0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0)), ground=False)
    plant.set_input([VEHICLE.mass_kg * G, 0.0, 0.0, 0.0])
    for _ in range(2000):
        plant.step(1e-3)
    # THEN nothing moves (to rounding of m g / m)
    np.testing.assert_allclose(plant.x[0:3], [1.0, 2.0, -5.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(plant.x[3:6], 0.0, atol=1e-12)
    np.testing.assert_array_equal(plant.x[6:13], [1, 0, 0, 0, 0, 0, 0])


def test_hover_with_rotors_at_hover_speed():
    p = plant_params(motors=True)
    x0 = Plant.initial_state((0, 0, -5.0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), (HOVER_RAD_S,) * 4)
    plant = Plant(p, x0, ground=False)
    plant.set_input([HOVER_RAD_S] * 4)
    for _ in range(2000):
        plant.step(1e-3)
    np.testing.assert_allclose(plant.x[0:6], [0, 0, -5.0, 0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(plant.x[10:13], 0.0, atol=1e-12)  # symmetric rotors: no torque
    np.testing.assert_allclose(plant.truth().wrench, [VEHICLE.mass_kg * G, 0, 0, 0], atol=1e-9)


def test_free_fall_is_parabolic():
    # GIVEN rest at z0 = -50 m, no thrust, no ground
    p = plant_params()
    z0 = -10.0
    plant = Plant(p, Plant.initial_state((0, 0, z0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0)), ground=False)
    plant.set_input([0.0, 0.0, 0.0, 0.0])
    dt = 1e-3
    for k in range(1, 3001):
        plant.step(dt)
        if k % 500 == 0:
            t = k * dt
            # RK4 is exact for a quadratic: only rounding remains
            assert plant.x[2] == pytest.approx(z0 + 0.5 * G * t * t, abs=1e-9)
            assert plant.x[5] == pytest.approx(G * t, abs=1e-10)
    assert plant.x[2] > 0.0  # fell through z = 0: the ground is off


def test_torque_free_rotation_conserves_momentum_and_energy():
    # GIVEN an asymmetric body tumbling near its intermediate axis, no torque, no thrust
    v = replace(VEHICLE, inertia_kg_m2=(1.0, 2.0, 3.0))
    p = plant_params(v)
    J = np.diag(v.inertia_kg_m2)
    q0 = np.array([0.9, 0.1, -0.3, 0.2])
    w0 = np.array([0.3, 2.0, -0.4])
    plant = Plant(p, Plant.initial_state((0, 0, -10.0), (0, 0, 0), q0 / np.linalg.norm(q0), w0), ground=False)
    plant.set_input([0.0, 0.0, 0.0, 0.0])
    L0 = rot(plant.x[6:10]) @ J @ w0
    E0 = 0.5 * w0 @ J @ w0
    wmin = np.inf
    for _ in range(5000):
        plant.step(1e-3)
        w = np.array(plant.x[10:13])
        wmin = min(wmin, w[1])
    # the body rate itself changed a lot (it flipped about the intermediate axis) ...
    assert wmin < 0.0
    # ... while the world-frame angular momentum and the kinetic energy did not
    np.testing.assert_allclose(rot(plant.x[6:10]) @ J @ w, L0, rtol=0, atol=1e-8 * np.linalg.norm(L0))
    assert 0.5 * w @ J @ w == pytest.approx(E0, rel=1e-9)


def test_ground_rest_with_zero_thrust():
    p = plant_params()
    plant = Plant(p, Plant.initial_state((0, 0, 0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0)))
    assert plant.on_ground
    plant.set_input([0.0, 0.0, 0.0, 0.0])
    for _ in range(1000):
        plant.step(1e-3)
        assert plant.x[2] == 0.0
        assert plant.x[3:6] == [0.0, 0.0, 0.0]
    assert plant.on_ground and plant.truth().on_ground
    assert plant.ground_contacts == 0  # resting from the start is not a touch-down


def test_ground_holds_below_weight_lifts_above():
    p = plant_params()
    x0 = Plant.initial_state((0, 0, 0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0))
    weight = VEHICLE.mass_kg * G
    below = Plant(p, x0)
    below.set_input([0.99 * weight, 0.0, 0.0, 0.0])
    for _ in range(500):
        below.step(1e-3)
    assert below.x[2] == 0.0 and below.x[5] == 0.0 and below.on_ground
    # thrust 1.2 m g: up at a = 0.2 g from the first step, z = -a t^2 / 2
    above = Plant(p, x0)
    above.set_input([1.2 * weight, 0.0, 0.0, 0.0])
    for _ in range(500):
        above.step(1e-3)
    t = 0.5
    assert above.x[2] == pytest.approx(-0.5 * 0.2 * G * t * t, abs=1e-9)
    assert above.x[5] == pytest.approx(-0.2 * G * t, abs=1e-9)
    assert not above.on_ground and above.ground_contacts == 0


def test_touch_down_counted_and_never_below_ground():
    p = plant_params()
    plant = Plant(p, Plant.initial_state((0, 0, -1.0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0)))
    assert not plant.on_ground
    plant.set_input([0.0, 0.0, 0.0, 0.0])
    t_hit = math.sqrt(2.0 * 1.0 / G)  # 0.45 s
    airborne_steps = 0
    for _ in range(1000):
        plant.step(1e-3)
        assert plant.x[2] <= 0.0
        airborne_steps += not plant.on_ground
    assert airborne_steps == pytest.approx(t_hit / 1e-3, abs=1.0)
    assert plant.ground_contacts == 1 and plant.on_ground
    assert plant.x[2] == 0.0 and plant.x[3:6] == [0.0, 0.0, 0.0]
    # lift off and land again: the second touch-down is counted too
    plant.set_input([1.5 * VEHICLE.mass_kg * G, 0.0, 0.0, 0.0])
    for _ in range(300):
        plant.step(1e-3)
    assert plant.x[2] < -0.1 and not plant.on_ground
    plant.set_input([0.0, 0.0, 0.0, 0.0])
    for _ in range(2000):
        plant.step(1e-3)
        assert plant.x[2] <= 0.0
    assert plant.ground_contacts == 2 and plant.on_ground


def test_ground_at_other_level():
    p = plant_params()
    plant = Plant(p, Plant.initial_state((0, 0, -3.0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0)), ground_down_m=-2.0)
    plant.set_input([0.0, 0.0, 0.0, 0.0])
    for _ in range(1000):
        plant.step(1e-3)
        assert plant.x[2] <= -2.0
    assert plant.x[2] == -2.0 and plant.ground_contacts == 1


def test_rotor_step_follows_motor_time_constant():
    # GIVEN motors on, rotors at 300 rad/s, a step command to 800 rad/s, lag tau = 20 ms
    p = plant_params(motors=True)
    tau = VEHICLE.motor_time_constant_s
    plant = Plant(p, Plant.initial_state((0, 0, -100.0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), (300.0,) * 4),
                  ground=False)
    plant.set_input([800.0] * 4)
    dt = 1e-4
    for _ in range(int(round(tau / dt))):
        plant.step(dt)
    # THEN after one time constant 63.2 % of the step: 300 + 500 (1 - e^-1)
    np.testing.assert_allclose(plant.x[13:17], 300.0 + 500.0 * (1.0 - math.exp(-1.0)), rtol=1e-9)
    for _ in range(int(round(4 * tau / dt))):
        plant.step(dt)
    np.testing.assert_allclose(plant.x[13:17], 300.0 + 500.0 * (1.0 - math.exp(-5.0)), rtol=1e-9)


@pytest.mark.parametrize("tau", [0.02, 0.0])
def test_rotor_speeds_respect_limits(tau):
    v = replace(VEHICLE, motor_time_constant_s=tau)
    p = plant_params(v, motors=True)
    plant = Plant(p, Plant.initial_state((0, 0, -100.0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), (HOVER_RAD_S,) * 4),
                  ground=False)
    lo, hi = v.rotor_speed_min_rad_s, v.rotor_speed_max_rad_s
    plant.set_input([5000.0, 0.0, -50.0, 1000.0])
    seen = []
    for _ in range(400):
        plant.step(1e-3)
        seen.append(plant.x[13:17])
    seen = np.array(seen)
    assert seen.min() >= lo and seen.max() <= hi
    # commands beyond the limits are followed to the limits
    np.testing.assert_allclose(seen[-1], [hi, lo, lo, hi], rtol=1e-6)


def test_no_lag_rotors_act_within_the_step():
    """motor_time_constant_s = 0: the commanded speeds produce the wrench during the step
    that follows the command (no hidden one-step lag)."""
    v = replace(VEHICLE, motor_time_constant_s=0.0)
    p = plant_params(v, motors=True)
    # GIVEN rotors at idle and a hover command
    plant = Plant(p, Plant.initial_state((0, 0, -5.0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), (100.0,) * 4),
                  ground=False)
    plant.set_input([HOVER_RAD_S] * 4)
    # WHEN one step is taken THEN the vehicle already hovers during it
    plant.step(1e-3)
    assert plant.x[5] == pytest.approx(0.0, abs=1e-12)
    assert plant.x[13:17] == [HOVER_RAD_S] * 4


def test_rk4_step_keeps_unit_quaternion_and_state_size():
    p = plant_params(param_variation=ParamVariation(scale=10.0), **DISTURBED)
    rng = np.random.default_rng(11)
    x = list(random_state(rng))
    for k in range(200):
        x = rk4_step(k * 0.01, x, [30.0, 2.0, -1.0, 0.5], 0.01, p)
    assert len(x) == N_STATE
    assert math.sqrt(sum(a * a for a in x[6:10])) == pytest.approx(1.0, abs=1e-15)
    with pytest.raises(ValueError):
        Plant(p, x[:-1])

"""The fast simulator paths against the reference integrator, to the last bit.

``rk4_step`` (fused per configuration) and the closed loop's unsaturated-mixer shortcut must
give exactly what ``rk4_step_reference`` (``derivative`` at the four RK4 stages) and
``Mixer.allocate`` give: the same float operations in the same order, so ``np.array_equal``
on every recorded column, not a tolerance.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from offboard.config import load_config
from sim_bridge.physics.closed_loop import run_closed_loop
from sim_bridge.physics.plant import make_plant
from sim_bridge.physics.dynamics import rk4_step, rk4_step_reference

from conftest import REPO


# default.yaml: rotors with lag and limits, 250 Hz control, 1 kHz physics, on the ground at start
SCENARIOS = {
    "default (take-off from the ground)": ("default.yaml", []),
    "disturbances, drag, gusty wind": ("default.yaml", [
        "sim.force_disturbance_ned_n=[0.6, -0.4, 0.3]", "sim.torque_disturbance_frd_nm=[0.02, -0.015, 0.01]",
        "sim.drag_linear_n_s_m=[0.2, 0.2, 0.3]", "sim.drag_quadratic_n_s2_m2=[0.05, 0.05, 0.08]",
        "sim.wind_ned_m_s=[1.5, -0.5, 0.0]", "sim.gust_amplitude_m_s=[0.8, 0.4, 0.1]"]),
    "mass and inertia change, sensor noise": ("default.yaml", [
        "sim.plant_mass_scale=1.25", "sim.plant_inertia_scale=0.8", "sim.param_variation.scale=3.0",
        "sim.noise_pos_m=0.01", "sim.noise_rate_rad_s=0.02", "sim.seed=7"]),
    "touch-down from the air": ("default.yaml", [
        "sim.initial.pos_ned_m=[0.0, 0.0, -0.4]", "sim.initial.vel_ned_m_s=[0.5, 0.0, 4.0]"]),
    "no motor lag": ("default.yaml", ["vehicle.motor_time_constant_s=0.0"]),
    "motors off (paper.yaml)": ("paper.yaml", []),
}


def _fly(name: str, reference: bool, duration_s: float = 3.0):
    path, overrides = SCENARIOS[name]
    cfg = load_config(REPO / "config" / path, overrides)
    return run_closed_loop(cfg, duration_s=duration_s, reference=reference)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_closed_loop_fast_equals_reference_to_the_last_bit(name):
    ref, fast = _fly(name, True), _fly(name, False)
    assert ref.steps == fast.steps > 100
    assert ref.record.columns.keys() == fast.record.columns.keys()
    for key in ref.record.columns:
        a, b = np.asarray(ref.record.columns[key]), np.asarray(fast.record.columns[key])
        assert np.array_equal(a, b), key
    assert ref.figures == fast.figures
    assert ref.truth.t_s == fast.truth.t_s
    for f in ("pos_ned_m", "vel_ned_m_s", "q_wxyz", "rate_frd_rad_s", "rotor_speed_rad_s"):
        assert np.array_equal(getattr(ref.truth, f), getattr(fast.truth, f)), f


def test_scenarios_reach_what_they_are_for():
    """The scenarios above exercise what they claim: a lift-off, a touch-down after being
    airborne, a saturated mixer (the reference ``Mixer.allocate`` path inside the fast loop)."""
    take_off = _fly("default (take-off from the ground)", False)
    assert take_off.record.columns["on_ground"][0] and not take_off.record.columns["on_ground"][-1]
    assert any(take_off.record.columns["saturated"])  # the full-thrust lift-off saturates
    assert _fly("touch-down from the air", False).figures.ground_contacts >= 1


@pytest.mark.parametrize("overrides", [[], ["vehicle.motor_time_constant_s=0.0"], ["sim.motors=false"]])
def test_step_fast_equals_reference_with_saturated_and_unsaturated_commands(overrides):
    """Plant steps alone, rotor commands below, inside and above the limits (clamped)."""
    cfg = load_config(REPO / "config" / "default.yaml",
                      ["sim.drag_linear_n_s_m=[0.1, 0.2, 0.3]", "sim.gust_amplitude_m_s=[1.0, 0.0, 0.5]", *overrides])
    p = make_plant(cfg).p
    x = [0.1, -0.2, -3.0, 0.4, -0.3, 0.2, 0.96, 0.2, -0.1, 0.17, 0.5, -0.4, 0.3, 300.0, 350.0, 400.0, 450.0]
    rng = np.random.default_rng(1)
    t = 0.0
    for _ in range(200):
        u = (rng.uniform(0.0, 1.3 * p.rotor_max, 4) if p.motors else rng.uniform([0, -1, -1, -0.2], [60, 1, 1, 0.2]))
        u = u.tolist()
        a, b = rk4_step_reference(t, x, u, 1e-3, p), rk4_step(t, x, u, 1e-3, p)
        assert a == b  # list equality: every float the same
        x, t = a, t + 1e-3


def _draw_configs(overrides: list[str]):
    """Draws of default.yaml that differ in every per-plant quantity the batch carries."""
    base = ["sim.param_variation.scale=2.0", *overrides]
    draws = [
        [],
        ["sim.plant_mass_scale=1.3", "sim.force_disturbance_ned_n=[0.5, -0.3, 0.8]"],
        ["sim.plant_inertia_scale=0.7", "sim.torque_disturbance_frd_nm=[0.03, -0.02, 0.01]",
         "sim.param_variation.enabled=false"],
        ["sim.drag_linear_n_s_m=[0.3, 0.2, 0.1]", "sim.drag_quadratic_n_s2_m2=[0.1, 0.0, 0.05]",
         "sim.wind_ned_m_s=[2.0, 0.0, 0.0]", "sim.gust_amplitude_m_s=[1.0, 0.5, 0.0]"],
        ["sim.initial.pos_ned_m=[0.0, 0.0, -0.05]", "sim.initial.vel_ned_m_s=[0.0, 0.0, 2.0]"],
        ["vehicle.arm_length_m=0.3", "vehicle.rotor_drag_coeff=2.5e-7", "vehicle.rotor_speed_max_rad_s=900.0",
         "sim.ground_down_m=0.5"],
    ]
    return [load_config(REPO / "config" / "default.yaml", [*base, *d]) for d in draws]


@pytest.mark.parametrize("overrides", [[], ["vehicle.motor_time_constant_s=0.0"], ["sim.motors=false"]])
def test_batch_plant_equals_reference_plants_to_the_last_bit(overrides):
    """BatchPlant over six different draws (mass, inertia, disturbances, drag and gusts,
    variations on and off, ground contact, another vehicle) against each draw's reference
    ``Plant``, with inputs from below the rotor limits to above them, changed every 4 steps."""
    from sim_bridge.physics.batch import BatchPlant
    from sim_bridge.physics.plant import initial_x

    cfgs = _draw_configs(overrides)
    plants = [make_plant(c, reference=True) for c in cfgs]
    batch = BatchPlant([pl.p for pl in plants], [initial_x(c) for c in cfgs],
                       [c.sim.ground for c in cfgs], [c.sim.ground_down_m for c in cfgs])
    rng = np.random.default_rng(3)
    for k in range(1200):
        if k % 4 == 0:
            if plants[0].p.motors:
                u = np.array([rng.uniform(0.0, 1.2 * pl.p.rotor_max, 4) for pl in plants]).T
            else:
                u = np.array([rng.uniform([0, -0.5, -0.5, -0.1], [2.2 * 9.8 * pl.p.mass_kg, 0.5, 0.5, 0.1])
                              for pl in plants]).T
            batch.set_input(u)
            for j, pl in enumerate(plants):
                pl.set_input(u[:, j])
        batch.step(1e-3)
        for pl in plants:
            pl.step(1e-3)
    assert batch.t == plants[0].t
    for j, pl in enumerate(plants):
        assert batch.x[:, j].tolist() == pl.x, j
        assert bool(batch.on_ground[j]) == pl.on_ground
        assert int(batch.ground_contacts[j]) == pl.ground_contacts
    assert sum(pl.ground_contacts for pl in plants) >= 1  # the contact code ran


def _without_wall(row: dict) -> dict:
    return {k: v for k, v in row.items() if k != "wall_s"}


def test_monte_carlo_figures_fast_and_batched_equal_reference(monkeypatch):
    """``compare --monte-carlo`` (``tune`` shares ``run_task``) gives the same figures, RMSE
    percentiles and success rates included, one flight at a time on the fast simulator, with
    the plants batched (``run_tasks_batch``), and on the reference integrator."""
    import dataclasses

    import offboard.lab.compare as cmp
    import offboard.lab.monte_carlo as MC

    sset = cmp.load_scenarios(REPO / "config" / "scenarios.yaml")
    args = (sset, 2, ["abc_aftsmc", "geometric"], "paper")
    fast = MC.monte_carlo(*args, duration_s=4.0, seed=5, jobs=1)  # 4 flights: below the batch size
    monkeypatch.setattr(MC, "BATCH_MIN_FLIGHTS", 1)
    batched = MC.monte_carlo(*args, duration_s=4.0, seed=5, jobs=1)
    monkeypatch.setattr(MC, "BATCH_MIN_FLIGHTS", 10**9)
    plain = cmp.run_task
    monkeypatch.setattr(cmp, "run_task", lambda task: plain(dataclasses.replace(task, reference=True)))
    ref = MC.monte_carlo(*args, duration_s=4.0, seed=5, jobs=1)
    assert fast["stats"] == batched["stats"] == ref["stats"]
    rows = [[_without_wall(r) for r in mc["rows"]] for mc in (fast, batched, ref)]
    assert rows[0] == rows[1] == rows[2]
    assert all(r["pos_rmse_settled_m"] is not None for r in fast["rows"])


def test_closed_loop_batch_equals_single_flights():
    """``run_closed_loop_batch``: every record column, the figures and the final truth of
    each flight as ``run_closed_loop`` gives them (different masses, disturbances, sensor
    noise seeds, start heights, and two controllers)."""
    from offboard.lab.compare import make_controller
    from sim_bridge.physics.closed_loop import run_closed_loop_batch

    cfgs = [load_config(REPO / "config" / "default.yaml", [
        f"sim.plant_mass_scale={1.0 + 0.1 * j}", f"sim.force_disturbance_ned_n=[{0.3 * j}, 0.0, 0.0]",
        "sim.noise_pos_m=0.01", f"sim.seed={j}", f"sim.initial.pos_ned_m=[0.0, 0.0, {-2.0 * (j % 2)}]"])
        for j in range(4)]
    names = ["abc_aftsmc", "geometric", "abc_aftsmc", "geometric"]
    batch = run_closed_loop_batch(cfgs, [make_controller(n, c) for n, c in zip(names, cfgs)], 3.0)
    for c, n, b in zip(cfgs, names, batch):
        one = run_closed_loop(c, make_controller(n, c), duration_s=3.0)
        assert one.steps == b.steps > 700
        for key in one.record.columns:
            assert np.array_equal(np.asarray(one.record.columns[key]), np.asarray(b.record.columns[key])), key
        assert one.figures == b.figures
        assert one.truth.t_s == b.truth.t_s and np.array_equal(one.truth.pos_ned_m, b.truth.pos_ned_m)
        assert np.array_equal(one.truth.wrench, b.truth.wrench) and one.truth.on_ground == b.truth.on_ground


@pytest.mark.parametrize("scenario", ["rotor_saturation", "wind_gusts", "mass_inertia_130"])
def test_compare_rows_fast_equal_reference(scenario):
    """One ``compare`` cell per scenario through both integrators: every figure of the row."""
    import dataclasses

    import offboard.lab.compare as cmp

    sset = cmp.load_scenarios(REPO / "config" / "scenarios.yaml")
    sc = next(s for s in sset.scenarios if s.name == scenario)
    th = (sset.divergence_m, sset.attitude_deg, sset.crash_speed_m_s, sset.reach_pos_m, sset.reach_att_deg)
    task = cmp.Task(sc.name, "abc_aftsmc", str(sset.base), tuple(sc.overrides), 4.0, sc.judge_after_s, th,
                    trace_points=50)
    fast, ref = cmp.run_task(task), cmp.run_task(dataclasses.replace(task, reference=True))
    assert _without_wall(fast) == _without_wall(ref)
    assert fast["pos_rmse_settled_m"] > 0.0 and len(fast["trace"]["e_pos_m"]) > 10


def test_fused_py_is_what_its_generator_writes(tmp_path):
    """sim_bridge/physics/fused.py is generated from one stage template (tools/gen_fused.py); the file
    checked in is its output, so the four stages cannot drift apart by hand."""
    p = subprocess.run([sys.executable, str(REPO / "tools" / "gen_fused.py"), "--check"], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    sys.path.insert(0, str(REPO / "tools"))
    try:
        import gen_fused
    finally:
        sys.path.pop(0)
    assert gen_fused.source() == gen_fused.TARGET.read_text()
    assert gen_fused.source().count("    # k") == 8  # four stages, two steps

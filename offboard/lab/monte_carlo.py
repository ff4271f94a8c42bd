"""Monte Carlo draws around one scenario of `offboard compare` (`compare --monte-carlo N`):
random initial states and plant parameters, every controller on every draw, success rates
and RMSE percentiles. Batches the plants of many flights (sim_bridge.physics.batch) when each worker
has enough of them. No I/O besides the worker processes of compare's pool."""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import numpy as np

import offboard.lab.compare as _cmp
from offboard.config import ConfigError, load_config
from offboard.lab.compare import CONTROLLERS, ScenarioSet, Task, fmt_figure
from offboard.lab.controllers import limited_controller

@dataclass(frozen=True)
class MonteCarloSpec:
    """Random initial states and parameter draws around one scenario (uniform unless said)."""

    pos_offset_m: float = 2.0  # each axis
    vel_m_s: float = 1.0
    rpy_deg: float = 30.0
    mass_scale: tuple[float, float] = (0.8, 1.2)  # plant only
    inertia_scale: tuple[float, float] = (0.8, 1.2)
    force_n: float = 1.0  # standard deviation per horizontal axis
    success_rmse_m: float = 0.1


BATCH_MIN_FLIGHTS = 64  # per worker; fewer are flown one by one (numpy's overhead per step would cost more)


def run_tasks_batch(tasks: Sequence[Task]) -> list[dict]:
    """``[_cmp.run_task(t) for t in tasks]`` with the plants of all the flights stepped together
    (``run_closed_loop_batch``): the same rows (``wall_s``: the batch's wall time per flight).
    The tasks must share the rates and the duration (a Monte Carlo's do)."""
    from sim_bridge.physics.closed_loop import run_closed_loop_batch

    cfgs = [load_config(t.base, list(t.overrides)) for t in tasks]
    ctrls = [limited_controller(t.controller, c) for t, c in zip(tasks, cfgs)]
    t0 = time.perf_counter()
    res = run_closed_loop_batch(cfgs, ctrls, tasks[0].duration_s)
    wall = (time.perf_counter() - t0) / len(tasks)
    return [_cmp.run_task(t, (r, wall)) for t, r in zip(tasks, res)]


def _monte_carlo_rows(tasks: list, jobs: int, progress: Callable | None) -> list[dict]:
    """The rows of the tasks: in ``jobs`` batches (``run_tasks_batch``) when each has at
    least BATCH_MIN_FLIGHTS flights, else one task at a time."""
    if len(tasks) < max(jobs, 1) * BATCH_MIN_FLIGHTS or any(t.reference for t in tasks):
        return _cmp.pool_map(_cmp.run_task, tasks, jobs, progress)
    k = -(-len(tasks) // jobs)
    chunks = [tasks[i:i + k] for i in range(0, len(tasks), k)]
    done = progress and (lambda n, _: progress(min(n * k, len(tasks)), len(tasks)))
    return [row for rows in _cmp.pool_map(run_tasks_batch, chunks, jobs, done) for row in rows]


def monte_carlo(sset: ScenarioSet, n: int, controllers: Iterable[str] = CONTROLLERS, scenario: str = "paper",
                duration_s: float | None = 30.0, seed: int = 0, jobs: int | None = None,
                progress: Callable | None = None, spec: MonteCarloSpec = MonteCarloSpec(),
                presets: dict[str, str] | None = None, vehicles: Sequence[str] | None = None,
                extra: Sequence[str] = ()) -> dict:
    """N draws (numpy Generator seeded with ``seed``), each flown by every controller with its
    own preset (``presets``, else the scenario file's, else its base). With ``vehicles``, draw k
    flies ``vehicles[k % len(vehicles)]`` (``--set vehicle=NAME`` after the scenario's own
    overrides; the mass and inertia scales then apply to that vehicle) and every controller
    flies the file's base (its presets were tuned on the base vehicle), as compare's zoo
    does; ``extra`` overrides go after the scenario's, before the draw's."""
    presets = presets or {}
    vehicles = list(vehicles or ())
    if vehicles:
        sset = _cmp.on_the_zoo(sset)
    sc = next((s for s in sset.scenarios if s.name == scenario), None)
    if sc is None:
        raise ConfigError(f"{sset.path}: no scenario named {scenario}")
    cfg0 = load_config(sset.base, list(sc.overrides))
    rng = np.random.default_rng(seed)
    p0 = np.asarray(cfg0.sim.initial.pos_ned_m, dtype=float)
    if cfg0.sim.ground and p0[2] >= cfg0.sim.ground_down_m:  # start airborne at the reference's start
        from offboard.core.trajectory import make_trajectory

        p0 = make_trajectory(cfg0.trajectory).sample(0.0).pos_ned_m
    th = (sset.divergence_m, sset.attitude_deg, sset.crash_speed_m_s, sset.reach_pos_m, sset.reach_att_deg)
    controllers = list(controllers)
    tasks = []
    for k in range(n):
        p = p0 + rng.uniform(-spec.pos_offset_m, spec.pos_offset_m, 3)
        p[2] = min(p[2], cfg0.sim.ground_down_m - 0.5)
        v = rng.uniform(-spec.vel_m_s, spec.vel_m_s, 3)
        rpy = rng.uniform(-spec.rpy_deg, spec.rpy_deg, 3)
        ms, js = rng.uniform(*spec.mass_scale), rng.uniform(*spec.inertia_scale)
        f = rng.normal(0.0, spec.force_n, 2)
        vo = (f"vehicle={vehicles[k % len(vehicles)]}",) if vehicles else ()
        ov = sc.overrides + vo + tuple(extra) + (f"sim.initial.pos_ned_m=[{p[0]:.6g}, {p[1]:.6g}, {p[2]:.6g}]",
                             f"sim.initial.vel_ned_m_s=[{v[0]:.6g}, {v[1]:.6g}, {v[2]:.6g}]",
                             f"sim.initial.rpy_deg=[{rpy[0]:.6g}, {rpy[1]:.6g}, {rpy[2]:.6g}]",
                             f"sim.plant_mass_scale={ms:.6g}", f"sim.plant_inertia_scale={js:.6g}",
                             f"sim.force_disturbance_ned_n=[{f[0]:.6g}, {f[1]:.6g}, 0.0]", f"sim.seed={seed + k}")
        for c in controllers:
            tasks.append(Task(scenario, c, str(presets.get(c, sset.preset_of(c))), ov, duration_s or sc.duration_s, sc.judge_after_s, th,
                              trace_points=1, run=k))
    rows = _monte_carlo_rows(tasks, jobs or min(2, os.cpu_count() or 1), progress)
    for r in rows:
        r.pop("trace", None)
        r["vehicle"] = vehicles[r["run"] % len(vehicles)] if vehicles else None
    stats = {}
    for c in controllers:
        rs = [r for r in rows if r["controller"] == c]
        ok = [r for r in rs if r["failure"] is None and r["pos_rmse_settled_m"] is not None
              and r["pos_rmse_settled_m"] <= spec.success_rmse_m]
        e = np.array([r["pos_rmse_settled_m"] if r["pos_rmse_settled_m"] is not None else np.inf for r in rs])
        reasons: dict[str, int] = {}
        for r in rs:
            if r in ok:
                continue
            why = r["failure"] or ("no settled RMSE" if r["pos_rmse_settled_m"] is None
                                   else f"settled RMSE > {spec.success_rmse_m:g} m")
            reasons[why] = reasons.get(why, 0) + 1
        stats[c] = {"runs": len(rs), "success_rate": len(ok) / len(rs) if rs else None,
                    "failures": len(rs) - len(ok),  # every run that is not a success, with its reason
                    "failure_reasons": reasons,
                    # "higher": no interpolation, so failed runs (inf) rank last without inf - inf
                    "rmse_p50_m": _finite(np.percentile(e, 50, method="higher")),
                    "rmse_p90_m": _finite(np.percentile(e, 90, method="higher")),
                    "rmse_max_m": _finite(e.max())}
    crashes = [{"controller": r["controller"], "draw": r["run"], "vehicle": r["vehicle"], **r["crash"]}
               for r in rows if r.get("crash")]
    return {"scenario": scenario, "n": n, "seed": seed, "duration_s": duration_s or sc.duration_s,
            "vehicles": vehicles or None, "crashes": crashes,
            "presets": {c: str(presets.get(c, sset.preset_of(c))) for c in controllers},
            "success_rmse_m": spec.success_rmse_m, "stats": stats, "rows": rows}


def _finite(x) -> float | None:
    """None for a failed run's inf (JSON has no infinity)."""
    x = float(x)
    return x if math.isfinite(x) else None


def monte_carlo_table(mc: dict) -> str:
    on = f" on {', '.join(mc['vehicles'])} in turn" if mc.get("vehicles") else ""
    lines = [f"Monte Carlo: {mc['n']} draws around `{mc['scenario']}`{on} ({mc['duration_s']:g} s, seed {mc['seed']}); "
             f"success = no failure and settled RMSE <= {mc['success_rmse_m']} m", "",
             "| controller | success | failures | RMSE p50 [m] | RMSE p90 [m] | RMSE max [m] | why not |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for c, s in mc["stats"].items():
        why = ", ".join(f"{n} {k}" for k, n in s.get("failure_reasons", {}).items()) or "-"
        lines.append(f"| {c} | {s['success_rate']:.0%} | {s['failures']} | {fmt_figure(s['rmse_p50_m'])} | "
                     f"{fmt_figure(s['rmse_p90_m'])} | {fmt_figure(s['rmse_max_m'])} | {why} |")
    return "\n".join(lines)



"""`offboard compare`: every controller on every scenario of a scenario file, same seed, one
table. An edge module, like the CLI: it brings the controllers and the in-process
simulator (``sim_bridge.physics.closed_loop``) together; the pure core never imports it.

Every controller flies with the same actuator limits (``ActuatorLimit``). ``CONTROLLERS`` is
the registry and ``make_controller(name, cfg)`` builds one from a config; each takes its gains
from the config (docs/comparison.md lists the keys).

Figures per (scenario, controller), all computed here from the run's record so that they mean
the same for every controller:

- ``pos_rmse_settled_m``, ``pos_err_max_settled_m``: position error after ``sim.settle_time_s``
  (None in attitude-only scenarios, which report ``drift_max_m`` from the hold point instead:
  the vehicle falls while inverted); a run that ends before the settle time (``--duration``)
  is judged on its second half;
- ``att_err_max_deg``: largest attitude error angle 2 acos|q_d . q| after ``sim.att_settle_time_s``
  (q_d is each controller's own attitude target, ``ControlOutput.q_d_wxyz``: the Euler
  FTSMC's is its roll/pitch/yaw eta_d, the PX4 cascade's its q_sp, Lee's its R_d; in
  attitude-only scenarios the reference itself);
- ``reach_time_s``: when the error (position, or attitude in attitude-only scenarios) enters
  and stays within the file's ``reach`` tolerance; None if it never does;
- ``torque_tv``: total variation of the commanded torque per second [N m/s];
- ``saturated_fraction``: control steps with rotor saturation (the vehicle's mixer desaturated the
  wrench sent, or the controller says the wrench it asked for was beyond the rotors: D23);
- ``failure``: None, ``nan`` (non-finite state or output), ``crash`` (ground contact faster
  than ``failure.crash_speed_m_s``; ``crash``: ``{t_s, speed_m_s}`` of that contact, else None), ``divergence`` (position error above
  ``failure.divergence_m`` after settling; attitude-only scenarios: attitude error above
  ``failure.attitude_deg`` after ``judge_after_s``).
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from offboard.config import ConfigError, _read_yaml, load_config
from offboard.controllers import CONTROLLERS, OURS, OURS_PUBLISHED, make_controller, paper_laws  # noqa: F401 (API)
from offboard.lab.controllers import ActuatorLimit, limited_controller  # noqa: F401 (the API)


# --- scenario file ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Scenario:
    name: str
    overrides: tuple[str, ...]
    duration_s: float
    judge_after_s: float = 0.0


@dataclass(frozen=True)
class ScenarioSet:
    path: Path
    base: Path
    scenarios: tuple[Scenario, ...]
    divergence_m: float = 5.0
    attitude_deg: float = 30.0
    crash_speed_m_s: float = 2.0
    reach_pos_m: float = 0.1
    reach_att_deg: float = 5.0
    # a controller's own preset (its tuned gains, extending the base) in place of the base
    presets: dict = field(default_factory=dict)

    def preset_of(self, controller: str) -> Path:
        return self.presets.get(controller, self.base)


def _num(d: dict, key: str, default: float, where: str, positive: bool = True) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (positive and v <= 0):
        raise ConfigError(f"{where}.{key}: must be a {'positive ' if positive else ''}number, got {v!r}")
    return float(v)


def _section(data: dict, key: str, path: Path, known: set) -> dict:
    sec = data.get(key, {})
    if not isinstance(sec, dict):
        raise ConfigError(f"{path}: {key}: must be a mapping")
    for k in sec:
        if k not in known:
            raise ConfigError(f"{path}: {key}.{k}: unknown key (known: {', '.join(sorted(known))})")
    return sec


def load_scenarios(path: str | Path) -> ScenarioSet:
    """Read and validate a scenario file; every scenario's overrides are loaded once here, so
    that a bad key is one line naming the file, the scenario and the key (ConfigError)."""
    path = Path(path)
    data = _read_yaml(path)
    known = {"base", "set", "duration_s", "failure", "reach", "scenarios", "presets"}
    for k in data:
        if k not in known:
            raise ConfigError(f"{path}: {k}: unknown key (known: {', '.join(sorted(known))})")
    base = data.get("base")
    if not isinstance(base, str):
        raise ConfigError(f"{path}: base: must be a preset file name")
    base_path = (path.parent / base)
    if not base_path.exists():
        raise ConfigError(f"{path}: base: {base_path} does not exist")
    duration = _num(data, "duration_s", 40.0, str(path))
    common = data.get("set", [])
    if not isinstance(common, list) or not all(isinstance(x, str) for x in common):
        raise ConfigError(f"{path}: set: must be a list of KEY=VALUE strings")
    fail = _section(data, "failure", path, {"divergence_m", "attitude_deg", "crash_speed_m_s"})
    reach = _section(data, "reach", path, {"pos_m", "att_deg"})
    items = data.get("scenarios")
    if not isinstance(items, list) or not items:
        raise ConfigError(f"{path}: scenarios: must be a non-empty list")
    scenarios, names = [], set()
    for i, it in enumerate(items):
        where = f"{path}: scenarios[{i}]"
        if not isinstance(it, dict):
            raise ConfigError(f"{where}: must be a mapping with name and set")
        for k in it:
            if k not in ("name", "set", "duration_s", "judge_after_s"):
                raise ConfigError(f"{where}.{k}: unknown key (known: duration_s, judge_after_s, name, set)")
        name = it.get("name")
        if not isinstance(name, str) or not name or not name.replace("_", "").replace("-", "").isalnum():
            raise ConfigError(f"{where}.name: must be a word (letters, digits, _ or -), got {name!r}")
        if name in names:
            raise ConfigError(f"{where}.name: {name} appears twice")
        names.add(name)
        sets = it.get("set", [])
        if not isinstance(sets, list) or not all(isinstance(s, str) for s in sets):
            raise ConfigError(f"{where} ({name}).set: must be a list of KEY=VALUE strings")
        sets = [*common, *sets]  # the file's common overrides first, the scenario's own after
        try:
            load_config(base_path, sets)
        except ConfigError as exc:
            raise ConfigError(f"{where} ({name}): {exc}") from None
        scenarios.append(Scenario(name, tuple(sets), _num(it, "duration_s", duration, f"{where} ({name})"),
                                  _num(it, "judge_after_s", 0.0, f"{where} ({name})", positive=False)))
    return ScenarioSet(path, base_path, tuple(scenarios),
                       _num(fail, "divergence_m", 5.0, f"{path}: failure"),
                       _num(fail, "attitude_deg", 30.0, f"{path}: failure"),
                       _num(fail, "crash_speed_m_s", 2.0, f"{path}: failure"),
                       _num(reach, "pos_m", 0.1, f"{path}: reach"),
                       _num(reach, "att_deg", 5.0, f"{path}: reach"),
                       _scenario_presets(data, path, scenarios))


def _scenario_presets(data: dict, path: Path, scenarios: list) -> dict:
    """``presets: {CONTROLLER: FILE}`` of a scenario file (files relative to it): each one
    loaded with every scenario's overrides, so that a bad one is one line before anything flies."""
    sec = data.get("presets", {}) or {}
    if not isinstance(sec, dict):
        raise ConfigError(f"{path}: presets: must be a mapping CONTROLLER: PRESET.yaml")
    out = {}
    for c, f in sec.items():
        if c not in CONTROLLERS or c == OURS_PUBLISHED:
            raise ConfigError(f"{path}: presets.{c}: not a tunable controller "
                              f"(known: {', '.join(x for x in CONTROLLERS if x != OURS_PUBLISHED)})")
        if not isinstance(f, str) or not (path.parent / f).is_file():
            raise ConfigError(f"{path}: presets.{c}: {f!r} is not a file beside {path.name}")
        for sc in scenarios:
            try:
                load_config(path.parent / f, list(sc.overrides))
            except ConfigError as exc:
                raise ConfigError(f"{path}: presets.{c} ({sc.name}): {exc}") from None
        out[c] = path.parent / f
    return out


# --- one run ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Task:
    """Everything a worker process needs (plain, picklable data)."""

    scenario: str
    controller: str
    base: str
    overrides: tuple[str, ...]
    duration_s: float
    judge_after_s: float
    thresholds: tuple[float, float, float, float, float]  # divergence_m, attitude_deg, crash, reach_pos, reach_att
    trace_points: int = 600
    run: int = 0  # Monte Carlo index
    reference: bool = False  # the plant on the reference integrator (slower, the same figures)


def _stay_within(t: np.ndarray, err: np.ndarray, tol: float) -> float | None:
    out = np.nonzero(~(err <= tol))[0]  # NaN counts as outside
    if len(out) == 0:
        return float(t[0])
    last = out[-1]
    return None if last == len(t) - 1 else float(t[last + 1])


def run_task(task: Task, flown: tuple | None = None) -> dict:
    """Fly one controller on one scenario; figures as in the module docstring, plus a
    down-sampled error trace for the overlay plots. ``flown``: (RunResult, wall_s) of the
    flight when it was flown already (``run_tasks_batch``)."""
    from sim_bridge.physics.closed_loop import run_closed_loop

    cfg = load_config(task.base, list(task.overrides))
    if flown is None:
        ctrl = limited_controller(task.controller, cfg)
        t0 = time.perf_counter()
        res = run_closed_loop(cfg, ctrl, duration_s=task.duration_s, reference=task.reference)
        wall = time.perf_counter() - t0
    else:
        res, wall = flown
    a = res.record.array
    t = a("t")
    att_mode = cfg.sim.attitude_reference.enabled
    e_pos = np.linalg.norm(a("e_pos"), axis=1)
    q, qd = a("q"), a("q_d")
    dot = np.abs(np.sum(q * qd, axis=1)) / np.maximum(np.linalg.norm(qd, axis=1), 1e-12)
    att = np.degrees(2.0 * np.arccos(np.clip(dot, 0.0, 1.0)))
    att[~np.isfinite(dot)] = np.nan
    div_m, att_deg, crash_v, reach_p, reach_a = task.thresholds
    # a run that ends before the settle time is judged on its second half
    settle = cfg.sim.settle_time_s if task.duration_s > cfg.sim.settle_time_s else 0.5 * task.duration_s
    att_settle = cfg.sim.att_settle_time_s if task.duration_s > cfg.sim.att_settle_time_s else 0.5 * task.duration_s
    settled = t >= settle
    att_settled = t >= att_settle
    fig = res.figures
    failure = None
    crash = None  # the first impact faster than crash_v: when, and how fast
    if fig.nan or not np.all(np.isfinite(e_pos)):
        failure = "nan"
    else:
        # ground contact: resting (on_ground), or within 2 cm of the ground at a control step
        # (touching while the thrust still lifts: the plant stops the sinking without setting
        # on_ground, and lifts off again within the step; an impact all the same)
        on = (a("on_ground") > 0.5) | ((a("pos")[:, 2] >= cfg.sim.ground_down_m - 0.02) if cfg.sim.ground else False)
        vel = a("vel")
        for k in np.nonzero(on[1:] & ~on[:-1])[0]:
            if float(np.linalg.norm(vel[k])) > crash_v:
                failure = "crash"
                crash = {"t_s": float(t[k + 1]), "speed_m_s": float(np.linalg.norm(vel[k]))}
                break
        if failure is None:
            if att_mode:
                judged = t >= task.judge_after_s
                if judged.any() and not np.nanmax(att[judged]) <= att_deg:
                    failure = "divergence"
            elif settled.any() and not e_pos[settled].max() <= div_m:
                failure = "divergence"

    def fin(x):
        return None if x is None or not math.isfinite(x) else float(x)

    # recovery figures, from the attitude alone (no q_d: every controller's own, and D16's
    # reference, differ): the body z axis' angle from the vertical, first below 0.01 rad and
    # the largest after that; meaningful where the reference hovers (level at rest)
    tilt = np.arccos(np.clip(1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1.0, 1.0))
    level = np.nonzero(tilt < 0.01)[0]
    # and against the controller's own q_d: the attitude error first below 0.01 rad, and its
    # largest value after that (a recovery that converged and then lost the attitude again)
    ok = np.nonzero(att < np.degrees(0.01))[0]
    stride = max(1, len(t) // task.trace_points)
    return {
        "scenario": task.scenario,
        "controller": task.controller,
        "run": task.run,
        "kind": "attitude" if att_mode else "position",
        "pos_rmse_settled_m": fin(float(np.sqrt(np.mean(e_pos[settled] ** 2)))) if settled.any() and not att_mode else None,
        "pos_err_max_settled_m": fin(float(e_pos[settled].max())) if settled.any() and not att_mode else None,
        "drift_max_m": fin(float(np.nanmax(e_pos))) if att_mode and len(e_pos) else None,
        "att_err_max_deg": fin(float(np.nanmax(att[att_settled]))) if att_settled.any() and np.isfinite(att[att_settled]).any() else None,
        "reach_time_s": _stay_within(t, att if att_mode else e_pos, reach_a if att_mode else reach_p),
        "level_s": float(t[level[0]]) if len(level) else None,
        "tilt_max_after_level_deg": fin(float(np.degrees(np.nanmax(tilt[level[0]:])))) if len(level) else None,
        "att_ok_s": float(t[ok[0]]) if len(ok) else None,
        "att_err_max_after_ok_deg": fin(float(np.nanmax(att[ok[0]:]))) if len(ok) else None,
        "torque_tv": fin(fig.torque_tv),
        "saturated_fraction": fin(fig.saturated_fraction),
        "failure": failure,
        "crash": crash,
        "sim_s": float(t[-1]) if len(t) else 0.0,
        "wall_s": wall,
        "trace": {"t": t[::stride].tolist(), "e_pos_m": e_pos[::stride].tolist(), "att_deg": att[::stride].tolist()},
    }


def _ignore_sigint() -> None:
    """Pool worker initializer: Ctrl-C reaches the whole foreground process group, and the
    parent alone decides (it stops the workers); a worker raising KeyboardInterrupt would
    print a traceback and go on with the next task."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextmanager
def _sigint_ignored():
    """SIGINT ignored inside (in the main thread only: elsewhere signals cannot be set)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


STOP_WORKERS_S = 1.0  # SIGTERM, then SIGKILL after this long


def _stop_workers(procs: Iterable) -> None:
    """Terminate the pool's worker processes, SIGKILL what is still there after
    :data:`STOP_WORKERS_S`; bounded, whatever the workers are doing."""
    procs = [p for p in procs if p.is_alive()]
    for p in procs:
        p.terminate()
    deadline = time.monotonic() + STOP_WORKERS_S
    for p in procs:
        p.join(max(deadline - time.monotonic(), 0.0))
    for p in procs:
        if p.is_alive():
            p.kill()
            p.join(1.0)


def _settle_manager(ex: ProcessPoolExecutor) -> None:
    """After the workers were stopped: the executor's manager thread sees them gone and
    closes its wake-up pipe, and the interpreter's exit hook
    (``concurrent.futures.process._python_exit``) writes to that pipe, racing with the close
    ("Exception ignored ... Bad file descriptor" at exit). Give the thread
    :data:`STOP_WORKERS_S` to finish; if it has not, take it out of the hook's list (it
    still ends on its own: its workers are gone)."""
    import concurrent.futures.process as cfp

    manager = getattr(ex, "_executor_manager_thread", None)
    if manager is None:
        return
    manager.join(STOP_WORKERS_S)
    if manager.is_alive():
        getattr(cfp, "_threads_wakeups", {}).pop(manager, None)


def pool_map(fn: Callable, tasks: Sequence, jobs: int, progress: Callable[[int, int], None] | None = None) -> list:
    """``[fn(t) for t in tasks]`` on ``jobs`` worker processes (in order).

    Ctrl-C: the workers ignore SIGINT (they are started with it ignored, so not even the
    moment between their start and the initializer can raise in them); the parent gets
    KeyboardInterrupt, cancels what has not started, stops the workers at once (no waiting
    for the runs in progress) with further SIGINTs ignored meanwhile, and raises it on."""
    results: list = [None] * len(tasks)
    if jobs <= 1 or len(tasks) <= 1:
        for i, tk in enumerate(tasks):
            results[i] = fn(tk)
            if progress:
                progress(i + 1, len(tasks))
        return results
    ex = ProcessPoolExecutor(max_workers=jobs, initializer=_ignore_sigint)
    try:
        with _sigint_ignored():  # inherited by the workers started here
            futs = {ex.submit(fn, tk): i for i, tk in enumerate(tasks)}
        for n, f in enumerate(as_completed(futs), 1):
            results[futs[f]] = f.result()
            if progress:
                progress(n, len(tasks))
    except BaseException:
        with _sigint_ignored():
            procs = list((getattr(ex, "_processes", None) or {}).values())
            ex.shutdown(wait=False, cancel_futures=True)
            _stop_workers(procs)
            _settle_manager(ex)
        raise
    ex.shutdown(wait=True)
    return results


def progress_bar(stream=None, width: int = 30, label: str = "compare") -> Callable[[int, int], None]:
    """A one-line progress bar, redrawn with a carriage return (stderr by default)."""
    t0 = time.perf_counter()

    def show(done: int, total: int) -> None:
        out = stream or sys.stderr
        k = int(width * done / total)
        el = time.perf_counter() - t0
        out.write(f"\r{label} [{'#' * k}{'.' * (width - k)}] {done}/{total} {el:5.0f} s")
        show.line_open = done != total
        if done == total:
            out.write("\n")
        out.flush()

    show.line_open = False  # a bar drawn and not finished: the cursor is at its end
    return show


# --- the comparison --------------------------------------------------------------------------

def zoo_vehicles(sset: ScenarioSet) -> list[str]:
    """The vehicle files beside the scenario file's base preset (``vehicles/*.yaml``), by name."""
    return sorted(p.stem for p in (sset.base.parent / "vehicles").glob("*.yaml"))


def on_the_zoo(sset: ScenarioSet) -> ScenarioSet:
    """The scenario set as flown on the zoo's vehicles: the file's presets were tuned on its
    base vehicle, so every controller flies the base (gains: auto)."""
    return dataclasses.replace(sset, presets={})


def compare(sset: ScenarioSet, controllers: Iterable[str] = CONTROLLERS, duration_s: float | None = None,
            jobs: int | None = None, progress: Callable | None = None, only: Iterable[str] | None = None,
            presets: dict[str, str] | None = None, vehicles: Iterable[str] | None = None,
            extra: Sequence[str] = ()) -> dict:
    """Run every (scenario, controller); returns {"rows": [...], "summary": {...}}. ``presets``
    gives a controller its own preset in place of the file's base (e.g. its gains from
    `offboard tune`, a preset that extends the base); the scenarios' overrides apply over it.
    With ``vehicles``, every scenario on each of them (``--set vehicle=NAME`` after the
    scenario's own overrides; rows named ``scenario [vehicle]``); ``extra`` overrides go last."""
    controllers = list(controllers)
    only = set(only) if only else None
    presets = presets or {}
    th = (sset.divergence_m, sset.attitude_deg, sset.crash_speed_m_s, sset.reach_pos_m, sset.reach_att_deg)
    fleet = [(None, ())] if not vehicles else [(v, (f"vehicle={v}",)) for v in vehicles]
    if vehicles:
        sset = on_the_zoo(sset)
    tasks = [Task(sc.name if v is None else f"{sc.name} [{v}]", c, str(presets.get(c, sset.preset_of(c))),
                  (*sc.overrides, *vo, *extra), duration_s or sc.duration_s, sc.judge_after_s, th)
             for v, vo in fleet for sc in sset.scenarios if only is None or sc.name in only for c in controllers]
    # longest first, so that two workers finish together
    order = sorted(range(len(tasks)), key=lambda i: -tasks[i].duration_s * (2.5 if tasks[i].controller == "px4_cascade" else 1.0))
    res = pool_map(run_task, [tasks[i] for i in order], jobs or min(2, os.cpu_count() or 1), progress)
    rows: list = [None] * len(tasks)
    for i, r in zip(order, res):
        rows[i] = r
    return {"rows": rows, "summary": summarize(rows), "scenarios_file": str(sset.path), "base": str(sset.base),
            "presets": {c: str(presets.get(c, sset.preset_of(c))) for c in controllers}}


def summarize(rows: list[dict]) -> dict:
    """Per scenario: our settled RMSE against the best baseline's (failed runs excluded)."""
    out = {}
    for sc in dict.fromkeys(r["scenario"] for r in rows):
        rs = [r for r in rows if r["scenario"] == sc]
        key = "att_err_max_deg" if rs[0]["kind"] == "attitude" else "pos_rmse_settled_m"
        ours = next((r for r in rs if r["controller"] == OURS), None)
        paper = next((r for r in rs if r["controller"] == OURS_PUBLISHED), None)
        base = [r for r in rs if r["controller"] not in (OURS, OURS_PUBLISHED) and r["failure"] is None
                and r[key] is not None]
        best = min(base, key=lambda r: r[key]) if base else None
        entry = {"metric": key, "ours": ours[key] if ours else None, "ours_failure": ours["failure"] if ours else None,
                 "best_baseline": best["controller"] if best else None, "best": best[key] if best else None,
                 "ours_paper": paper[key] if paper else None,
                 "ours_paper_failure": paper["failure"] if paper else None}
        if entry["ours"] is not None and entry["best"]:
            entry["ratio"] = entry["ours"] / entry["best"]
        out[sc] = entry
    return out


def fmt_figure(v, fmt: str = "{:.3g}") -> str:
    if v is None:
        return "-"
    return fmt.format(v)


def _presets_line(result: dict) -> list[str]:
    """Which preset each controller flew, when not all flew the base."""
    own = {c: Path(p).name for c, p in result.get("presets", {}).items() if p != result.get("base")}
    if not own:
        return []
    return ["Presets: " + ", ".join(f"{c} `{p}`" for c, p in own.items())
            + f"; the others `{Path(result['base']).name}`.", ""]


def markdown_table(result: dict) -> str:
    lines = [*_presets_line(result), "| scenario | controller | pos RMSE settled [m] | max err settled [m] | att err max [deg] | "
             "reach [s] | torque TV [N m/s] | saturated | failure |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in result["rows"]:
        lines.append(f"| {r['scenario']} | {r['controller']} | {fmt_figure(r['pos_rmse_settled_m'])} | "
                     f"{fmt_figure(r['pos_err_max_settled_m'])} | {fmt_figure(r['att_err_max_deg'])} | {fmt_figure(r['reach_time_s'])} | "
                     f"{fmt_figure(r['torque_tv'])} | {fmt_figure(r['saturated_fraction'], '{:.1%}')} | {r['failure'] or 'ok'} |")
    lines += ["", "| scenario | metric | ours (abc_aftsmc) | best baseline | ours / best |", "| --- | --- | --- | --- | --- |"]
    for sc, e in result["summary"].items():
        ours = fmt_figure(e["ours"]) + (f" ({e['ours_failure']})" if e["ours_failure"] else "")
        best = f"{fmt_figure(e['best'])} ({e['best_baseline']})" if e["best_baseline"] else "- (all failed)"
        lines.append(f"| {sc} | {e['metric']} | {ours} | {best} | {fmt_figure(e.get('ratio'), '{:.2f}')} |")
    return "\n".join(lines)


def vehicle_table(result: dict) -> str:
    """The `--vehicles` table: one row per (scenario [vehicle], controller), with the recovery
    figures (level_s: body z within 0.01 rad of the vertical first; the largest tilt after)."""
    lines = ["| scenario [vehicle] | controller | pos RMSE settled [m] | max err settled [m] | level at [s] | "
             "tilt after [deg] | att err < 0.01 rad at [s] | att err after [deg] | saturated | failure |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in result["rows"]:
        lines.append(f"| {r['scenario']} | {r['controller']} | {fmt_figure(r['pos_rmse_settled_m'])} | "
                     f"{fmt_figure(r['pos_err_max_settled_m'])} | {fmt_figure(r.get('level_s'))} | "
                     f"{fmt_figure(r.get('tilt_max_after_level_deg'))} | {fmt_figure(r.get('att_ok_s'))} | "
                     f"{fmt_figure(r.get('att_err_max_after_ok_deg'))} | {fmt_figure(r['saturated_fraction'], '{:.1%}')} | "
                     f"{r['failure'] or 'ok'} |")
    return "\n".join(lines)


def write_plots(result: dict, out_dir: Path) -> list[Path]:
    """One PNG per scenario, the paper's Figure 7 style: every controller's errors on shared
    axes, position error norm above and attitude error below (attitude-only scenarios: the
    attitude error, then the drift from the hold point)."""
    from offboard.lab.plots import _plt

    plt = _plt()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    styles = {"abc_aftsmc": ("tab:blue", "--"), "abc_aftsmc_paper": ("tab:cyan", ":"),
              "euler_ftsmc": ("tab:red", "-"), "px4_cascade": ("tab:green", "-"),
              "geometric": ("tab:purple", "-"), "geometric_integral": ("tab:orange", "-"),
              "indi": ("tab:brown", "-")}
    for sc in dict.fromkeys(r["scenario"] for r in result["rows"]):
        rs = [r for r in result["rows"] if r["scenario"] == sc and r["run"] == 0]
        att = rs[0]["kind"] == "attitude"
        panels = ([("att_deg", "attitude error [deg]"), ("e_pos_m", "drift from hold point [m]")] if att else
                  [("e_pos_m", "position error |e_p| [m]"), ("att_deg", "attitude error [deg]")])
        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for ax, (key, label) in zip(axes, panels):
            for r in rs:
                tr = r["trace"]
                y = np.asarray(tr[key], dtype=float)
                c, ls = styles.get(r["controller"], (None, "-"))
                lab = r["controller"] + (f" ({r['failure']})" if r["failure"] else "")
                ax.semilogy(tr["t"], np.maximum(y, 1e-4), color=c, linestyle=ls, label=lab, linewidth=1.2)
            ax.set_ylabel(label)
            ax.grid(True, which="both", alpha=0.3)
        axes[0].set_title(sc)
        axes[0].legend(fontsize=8)
        axes[1].set_xlabel("t [s]")
        fig.tight_layout()
        p = out_dir / f"compare_{sc}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def strip_traces(result: dict) -> dict:
    return {**result, "rows": [{k: v for k, v in r.items() if k != "trace"} for r in result["rows"]]}


__all__ = ["CONTROLLERS", "Scenario", "ScenarioSet", "Task", "compare", "load_scenarios", "make_controller",
           "markdown_table", "limited_controller", "ActuatorLimit", "paper_laws", "run_task", "strip_traces", "summarize",
           "write_plots", "progress_bar"]

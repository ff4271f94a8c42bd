"""`offboard tune`: a gain search (Optuna) for any controller of `offboard compare`, with the
same budget for every controller: the same scenarios, the same objective, the same search
(sampler, pruner, seed, number of trials), the controller's own YAML search space.

An edge module like ``offboard.lab.compare``: the objective (:func:`scenario_cost`,
:func:`objective_value`, :func:`evaluate`) is plain Python over compare's per-scenario
figures and needs no Optuna; only :func:`run_study` and the command import it.

The objective, identical for every controller, is the mean over the chosen scenarios of

    cost = settled position RMSE / reach.pos_m         (position scenarios)
    cost = settled attitude error max / reach.att_deg  (attitude-only scenarios)
    cost = FAILURE_COST                                (a failure, or no figure)

with each cost capped at FAILURE_COST, so that 1 is the scenario file's reach tolerance
(0.1 m, 5 deg by default) and no flight counts worse than a failure. Every controller is
judged against its own targets, as compare does: the position error against the reference,
the attitude error against the attitude the controller itself asked for. The simulation seed
is the scenario file's (``sim.seed``), so every trial sees the same noise and disturbances.

A search space is a YAML file (``config/tune/<controller>.yaml``)::

    parameters:
      attitude.gamma1: {low: 0.5, high: 8.0, log: true}
      position.m[0,1]: {low: 0.2, high: 3.0, log: true}   # one value for list items 0 and 1
      attitude.n:      {low: 1, high: 4, int: true}

Each key is a config key of the preset (``offboard.core.params``); ``[i,j]`` picks items of a list
key and sets them to one value. A new controller needs only its file.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from offboard.config import ConfigError, _read_yaml, config_to_dict, load_config

FAILURE_COST = 100.0  # a failed scenario; 100 x the reach tolerance
OBJECTIVE_VERSION = 1  # part of the study name: a changed objective is a new study
PRUNER_STARTUP_TRIALS = 5  # trials finished before the median pruner may prune
INSTALL_HINT = "pip install 'offboard-aftsmc[tune]'"


# --- search space ----------------------------------------------------------------------------

_KEY = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*)(?:\[(\d+(?:\s*,\s*\d+)*)\])?$")


@dataclass(frozen=True)
class Param:
    """One searched value: ``key`` as written in the file (the Optuna parameter name), set on
    every target (a config key's path, and the list items or None for a scalar key)."""

    key: str
    targets: tuple[tuple[tuple[str, ...], tuple[int, ...] | None], ...]
    low: float
    high: float
    log: bool = False
    integer: bool = False


@dataclass(frozen=True)
class Space:
    path: Path
    params: tuple[Param, ...]
    text: str  # the file, for the study name


def _lookup(tree: dict, path: Sequence[str]):
    node = tree
    for p in path:
        if not isinstance(node, dict) or p not in node:
            return KeyError
        node = node[p]
    return node


def _target(text: str, base_tree: dict, where: str):
    """``a.b`` or ``a.b[i,j]`` -> (path, items) and the preset's value there."""
    m = _KEY.match(text.strip())
    if not m:
        raise ConfigError(f"{where}: {text!r} is not a config key (e.g. attitude.gamma1 or position.m[0,1])")
    dotted, idx = m.group(1), m.group(2)
    value = _lookup(base_tree, dotted.split("."))
    if value is KeyError or isinstance(value, dict):
        raise ConfigError(f"{where}: {dotted} is not a key of the preset")
    ids = tuple(int(i) for i in idx.split(",")) if idx else None
    if ids is not None:
        if not isinstance(value, list):
            raise ConfigError(f"{where}: {dotted} is not a list, [..] does not apply")
        if max(ids) >= len(value) or len(set(ids)) != len(ids):
            raise ConfigError(f"{where}: items of {dotted} must be distinct and below {len(value)}")
        value = value[ids[0]]
    elif isinstance(value, list):
        raise ConfigError(f"{where}: {dotted} is a list: pick items, e.g. {dotted}[0,1,2]")
    if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
        raise ConfigError(f"{where}: {dotted} is not a number ({value!r})")
    return (tuple(dotted.split(".")), ids), value


def load_space(path: str | Path, base_tree: dict, controller: str | None = None) -> Space:
    """Read and validate a search-space file against the preset's keys (``base_tree`` is
    ``config_to_dict`` of the base config); ConfigError naming the file and key. A key
    ``a+b`` sets one value on both config keys (e.g. PX4's roll and pitch gains)."""
    path = Path(path)
    data = _read_yaml(path)
    for k in data:
        if k not in ("parameters", "controller"):
            raise ConfigError(f"{path}: {k}: unknown key (known: controller, parameters)")
    if controller is not None and data.get("controller", controller) != controller:
        raise ConfigError(f"{path}: controller: this space is for {data['controller']}, not {controller}")
    items = data.get("parameters")
    if not isinstance(items, dict) or not items:
        raise ConfigError(f"{path}: parameters: must be a non-empty mapping of config key to {{low, high}}")
    params = []
    for key, spec in items.items():
        where = f"{path}: parameters.{key}"
        targets = tuple(_target(t, base_tree, where)[0] for t in str(key).split("+"))
        if not isinstance(spec, dict):
            raise ConfigError(f"{where}: must be a mapping with low and high")
        for k in spec:
            if k not in ("low", "high", "log", "int"):
                raise ConfigError(f"{where}.{k}: unknown key (known: high, int, log, low)")
        for k in ("low", "high"):
            v = spec.get(k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{where}.{k}: must be a number, got {v!r}")
        for k in ("log", "int"):
            if not isinstance(spec.get(k, False), bool):
                raise ConfigError(f"{where}.{k}: must be true or false, got {spec[k]!r}")
        lo, hi, log, integer = float(spec["low"]), float(spec["high"]), spec.get("log", False), spec.get("int", False)
        if not lo < hi:
            raise ConfigError(f"{where}: low must be below high, got {lo:g} >= {hi:g}")
        if log and lo <= 0.0:
            raise ConfigError(f"{where}.low: must be > 0 with log: true, got {lo:g}")
        if integer and not (lo.is_integer() and hi.is_integer()):
            raise ConfigError(f"{where}: low and high must be integers with int: true")
        params.append(Param(str(key), targets, lo, hi, log, integer))
    return Space(path, tuple(params), path.read_text(encoding="utf-8"))


def overrides_of(space: Space, values: dict, base_tree: dict) -> list[str]:
    """The ``--set`` overrides that put ``values`` (parameter key -> number) into the preset."""
    lists: dict[tuple[str, ...], list] = {}
    out = []
    for p in space.params:
        v = values[p.key]
        v = int(round(v)) if p.integer else float(v)
        for path, items in p.targets:
            if items is None:
                out.append(f"{'.'.join(path)}={v!r}")
            else:
                cur = lists.setdefault(path, list(_lookup(base_tree, path)))
                for i in items:
                    cur[i] = v
    out += [f"{'.'.join(path)}={json.dumps(vals)}" for path, vals in lists.items()]
    return out


def base_values(space: Space, base_tree: dict) -> dict | None:
    """The preset's own values of the searched keys (the untuned controller, from the first
    target of each), or None when one is outside its range or not a number (then it cannot be
    the first trial)."""
    out = {}
    for p in space.params:
        path, items = p.targets[0]
        v = _lookup(base_tree, path)
        if items is not None:
            v = v[items[0]]
        if v is None or not p.low <= v <= p.high:
            return None
        out[p.key] = int(v) if p.integer else float(v)
    return out


def check_space(space: Space, base: Path, scenario_overrides: Sequence[str], base_tree: dict) -> None:
    """Both ends of every range must make a valid config (a bound of ``offboard.core.params``)."""
    mid = {p.key: (p.low if not p.log else math.sqrt(p.low * p.high)) for p in space.params}
    for p in space.params:
        for end in ("low", "high"):
            vals = {**mid, p.key: getattr(p, end)}
            try:
                load_config(base, [*scenario_overrides, *overrides_of(space, vals, base_tree)])
            except ConfigError as exc:
                msg = str(exc).split(": ", 1)[-1]
                raise ConfigError(f"{space.path}: parameters.{p.key}.{end}: {msg}") from None


# --- the objective (no Optuna) ---------------------------------------------------------------

def scenario_cost(row: dict, reach_pos_m: float, reach_att_deg: float) -> float:
    """One scenario's cost from a ``compare.run_task`` row (module docstring)."""
    if row.get("failure"):
        return FAILURE_COST
    if row["kind"] == "attitude":
        v, tol = row.get("att_err_max_deg"), reach_att_deg
    else:
        v, tol = row.get("pos_rmse_settled_m"), reach_pos_m
    if v is None or not math.isfinite(v):
        return FAILURE_COST
    return min(v / tol, FAILURE_COST)


def objective_value(costs: Sequence[float]) -> float:
    return float(sum(costs) / len(costs))


class Stop(Exception):
    """Raised by a ``report`` callback to abandon a trial (Optuna's pruning)."""


def evaluate(controller: str, sset, scenarios: Sequence, duration_s: float | None, overrides: Sequence[str],
             report: Callable[[int, float], None] | None = None,
             on_scenario: Callable[[int, int], None] | None = None) -> tuple[float, list[dict]]:
    """Fly ``controller`` with the extra ``overrides`` on every scenario (in order); returns
    (objective, rows). After scenario k (all but the last) ``report(k, sum of costs so far / n)``
    is called, a lower bound of the objective (the costs are >= 0), which may raise to stop."""
    from offboard.lab.compare import Task, run_task

    th = (sset.divergence_m, sset.attitude_deg, sset.crash_speed_m_s, sset.reach_pos_m, sset.reach_att_deg)
    rows, costs = [], []
    for k, sc in enumerate(scenarios):
        if on_scenario:
            on_scenario(k, len(scenarios))
        task = Task(sc.name, controller, str(sset.base), tuple(sc.overrides) + tuple(overrides),
                    min(duration_s, sc.duration_s) if duration_s else sc.duration_s, sc.judge_after_s, th,
                    trace_points=1)
        try:
            row = run_task(task)
        except (ArithmeticError, ValueError) as exc:  # the controller gave up on these gains
            row = {"scenario": sc.name, "controller": controller, "kind": "position", "failure": "error",
                   "error": f"{type(exc).__name__}: {exc}"}
        row.pop("trace", None)
        row["cost"] = scenario_cost(row, sset.reach_pos_m, sset.reach_att_deg)
        rows.append(row)
        costs.append(row["cost"])
        if report and k < len(scenarios) - 1:
            report(k, sum(costs) / len(scenarios))
    return objective_value(costs), rows


# --- the study (Optuna) ----------------------------------------------------------------------

def optuna_module():
    try:
        import optuna
    except ImportError:
        return None
    return optuna


def study_name(controller: str, sset, scenarios: Sequence, duration_s: float | None, space: Space) -> str:
    """Derived from everything the objective depends on, so the same command resumes and a
    changed scenario, duration, space or objective starts a new study."""
    h = hashlib.sha256()
    for part in (Path(sset.path).read_text(encoding="utf-8"), ",".join(s.name for s in scenarios),
                 repr(duration_s), space.text, str(OBJECTIVE_VERSION), controller):
        h.update(part.encode() + b"\0")
    return f"{controller}-{h.hexdigest()[:12]}"


def open_storage(url: str):
    optuna = optuna_module()
    kw = {"connect_args": {"timeout": 60}} if url.startswith("sqlite") else {}
    for attempt in range(8):
        try:
            return optuna.storages.RDBStorage(url, engine_kwargs=kw)
        except Exception as exc:  # noqa: BLE001 - any driver's error is the URL's fault here
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            # two workers creating the tables of a new database at once: the other one won
            racing = type(exc).__name__ in ("OperationalError", "IntegrityError") and "unable to open" not in first
            if attempt < 7 and racing:
                time.sleep(0.2 * (attempt + 1))
                continue
            raise ConfigError(f"--storage {url}: cannot open ({first})") from None


@dataclass
class StudySpec:
    """Plain data a worker process needs."""

    controller: str
    scenario_file: str
    names: tuple[str, ...]
    duration_s: float | None
    space_file: str
    storage: str
    name: str
    trials: int
    seed: int
    shared: bool  # an explicit --storage: other commands may work on the study too


def _finished(study) -> int:
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED)))


def run_worker(spec: StudySpec, worker: int = 0, progress: Callable | None = None) -> list[int]:
    """Run trials of the study until it has ``spec.trials`` finished ones; returns the numbers
    of the trials this worker ran."""
    optuna = optuna_module()
    from offboard.lab.compare import load_scenarios
    from optuna.study import MaxTrialsCallback
    from optuna.trial import TrialState

    optuna.logging.set_verbosity(optuna.logging.ERROR)  # the progress line says it; no tracebacks
    sset = load_scenarios(spec.scenario_file)
    scenarios = [s for s in sset.scenarios if s.name in spec.names]
    base_tree = config_to_dict(load_config(sset.base))
    space = load_space(spec.space_file, base_tree)
    storage = open_storage(spec.storage)
    seed = spec.seed + 7919 * worker
    study = optuna.create_study(study_name=spec.name, storage=storage, load_if_exists=True, direction="minimize",
                                pruner=optuna.pruners.MedianPruner(n_startup_trials=PRUNER_STARTUP_TRIALS))
    done0 = len(study.get_trials(deepcopy=False))
    # a resumed study continues the sampler's draws instead of repeating them; a shared study
    # mixes in the process so that workers started together do not draw the same points
    seed += done0 + (os.getpid() * 104729 if spec.shared else 0)
    study.sampler = optuna.samplers.TPESampler(seed=seed % 2**32)
    if not study.user_attrs:
        study.set_user_attr("controller", spec.controller)
        study.set_user_attr("scenarios", list(spec.names))
        study.set_user_attr("duration_s", spec.duration_s)
    start = base_values(space, base_tree)
    if start is not None and done0 == 0:
        study.enqueue_trial(start, user_attrs={"untuned": True}, skip_if_exists=True)
    mine: list[int] = []
    if _finished(study) >= spec.trials:
        return mine

    def objective(trial) -> float:
        mine.append(trial.number)
        vals = {p.key: (trial.suggest_int(p.key, int(p.low), int(p.high), log=p.log) if p.integer else
                        trial.suggest_float(p.key, p.low, p.high, log=p.log)) for p in space.params}

        def report(k: int, partial: float) -> None:
            trial.report(partial, k)
            if trial.should_prune():
                raise optuna.TrialPruned(f"after {scenarios[k].name}: {partial:.4g}")

        def on_scenario(k: int, n: int) -> None:
            if progress:
                progress(study, trial.number, k, n)

        value, rows = evaluate(spec.controller, sset, scenarios, spec.duration_s,
                               overrides_of(space, vals, base_tree), report, on_scenario)
        trial.set_user_attr("costs", {r["scenario"]: r["cost"] for r in rows})
        trial.set_user_attr("failures", {r["scenario"]: r["failure"] for r in rows if r["failure"]})
        return value

    def after(study, trial) -> None:
        if progress:
            progress(study, None, 0, 0)

    study.optimize(objective, callbacks=[MaxTrialsCallback(spec.trials, states=(TrialState.COMPLETE,
                                                                                TrialState.PRUNED)), after])
    return mine


def _worker_main(spec: StudySpec, worker: int) -> None:
    """Entry of an extra --jobs process: one SIGINT (its own or the parent's) stops it."""
    install_sigint()
    try:
        run_worker(spec, worker)
    except KeyboardInterrupt:
        sys.exit(130)


_INTERRUPTED = False


def install_sigint() -> None:
    """The first SIGINT raises KeyboardInterrupt (Optuna marks the running trial FAIL and the
    command exits 130); later ones are ignored, so that the cleanup cannot be interrupted.
    Ignored by the OS (SIG_IGN), not by a Python handler: the interpreter restores the default
    action of Python handlers while it shuts down, where a second Ctrl-C would kill it."""

    def handler(signum, frame):
        global _INTERRUPTED
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if _INTERRUPTED:
            return
        _INTERRUPTED = True
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)


def run_study(spec: StudySpec, jobs: int = 1, progress: Callable | None = None) -> list[int]:
    """This process plus ``jobs - 1`` worker processes on one study; Ctrl-C stops them all."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_worker_main, args=(spec, k), daemon=True) for k in range(1, jobs)]
    if procs:  # create the study (and its first, untuned trial) before the others start
        optuna = optuna_module()
        optuna.logging.set_verbosity(optuna.logging.ERROR)
        optuna.create_study(study_name=spec.name, storage=open_storage(spec.storage), load_if_exists=True,
                            direction="minimize")
    try:
        for p in procs:
            p.start()
        mine = run_worker(spec, 0, progress)
        for p in procs:
            p.join()
        return mine
    except KeyboardInterrupt:
        deadline = time.monotonic() + 1.5
        for p in procs:
            if p.is_alive() and p.pid:
                os.kill(p.pid, signal.SIGINT)
        for p in procs:
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
        raise


# --- results ---------------------------------------------------------------------------------

def summary(study) -> dict:
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    untuned = next((t for t in complete if t.user_attrs.get("untuned")), None)
    best = min(complete, key=lambda t: t.value) if complete else None
    return {
        "study": study.study_name,
        "trials": {s: sum(t.state == getattr(TrialState, s.upper()) for t in trials)
                   for s in ("complete", "pruned", "fail", "running")},
        "best_value": best.value if best else None,
        "best_trial": best.number if best else None,
        "best_params": dict(best.params) if best else None,
        "best_costs": best.user_attrs.get("costs") if best else None,
        "untuned_value": untuned.value if untuned else None,
        "untuned_costs": untuned.user_attrs.get("costs") if untuned else None,
    }


def write_preset(out: Path, base: Path, controller: str, space: Space, params: dict, base_tree: dict,
                 header: Sequence[str]) -> Path:
    """A preset that ``extends:`` the base and sets the tuned keys (loadable by load_config)."""
    import yaml

    from offboard.config import apply_overrides

    tree = apply_overrides({}, overrides_of(space, params, base_tree))
    out.parent.mkdir(parents=True, exist_ok=True)
    base = base.resolve()
    try:  # relative when the two stay together (a repository's folders), else absolute
        ext = os.path.relpath(base, out.resolve().parent)
    except ValueError:  # another drive
        ext = str(base)
    if Path(ext).parts[:3] == ("..",) * 3:
        ext = str(base)
    body = yaml.safe_dump({"extends": ext, **tree}, sort_keys=False, default_flow_style=None)
    out.write_text("".join(f"# {h}\n" for h in header) + body, encoding="utf-8")
    return out


def write_history_plot(study, out: Path, title: str) -> Path:
    """Objective per trial (complete: dots; pruned: crosses at the last reported lower bound)
    and the best so far (the optimization history)."""
    from optuna.trial import TrialState

    from offboard.lab.plots import _plt

    plt = _plt()
    trials = sorted(study.get_trials(deepcopy=False), key=lambda t: t.number)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    c = [(t.number, t.value) for t in trials if t.state == TrialState.COMPLETE]
    p = [(t.number, t.intermediate_values[max(t.intermediate_values)]) for t in trials
         if t.state == TrialState.PRUNED and t.intermediate_values]
    if c:
        ax.plot(*zip(*c), "o", color="tab:blue", markersize=4, label="trial")
        best, run = [], math.inf
        for n, v in c:
            run = min(run, v)
            best.append((n, run))
        ax.step(*zip(*best), where="post", color="tab:red", label="best so far")
    if p:
        ax.plot(*zip(*p), "x", color="tab:gray", markersize=5, label="pruned (lower bound)")
    ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel("objective (mean scenario cost)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out





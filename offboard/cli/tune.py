"""`offboard tune`: a gain search on compare's scenarios (offboard.lab.tune, Optuna)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Callable

from offboard.cli.common import EXIT_OK, UsageError, resolve_config
from offboard.config import config_to_dict, load_config
from offboard.lab.tune import (INSTALL_HINT, StudySpec, check_space, install_sigint, load_space, open_storage,
                               optuna_module, run_study, study_name, summary, write_history_plot, write_preset)


def _progress_line(controller: str, trials: int, quiet: bool) -> Callable:
    t0 = time.perf_counter()
    state = {"line": ""}

    def show(study, number, k, n) -> None:
        if quiet:
            return
        from optuna.trial import TrialState

        ts = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED))
        complete = [t for t in ts if t.state == TrialState.COMPLETE]
        best = min(complete, key=lambda t: t.value) if complete else None
        done = min(len(ts), trials)
        w = 20
        bar = "#" * int(w * done / trials) + "." * (w - int(w * done / trials))
        line = f"tune {controller} [{bar}] {done}/{trials}"
        if best is not None:
            line += f" best {best.value:.4g} (#{best.number})"
        if number is not None:
            line += f", trial {number}: scenario {k + 1}/{n}"
        line += f", {time.perf_counter() - t0:.0f} s"
        sys.stderr.write("\r" + line.ljust(len(state["line"])))
        sys.stderr.flush()
        state["line"] = line

    return show


def cmd_tune(args) -> int:
    from offboard.lab import compare as cmp

    if optuna_module() is None:
        raise UsageError(f"offboard tune needs Optuna: {INSTALL_HINT}")
    if args.controller == cmp.OURS_PUBLISHED:
        raise UsageError(f"--controller {args.controller}: the published gains are what that row shows; "
                         f"tune {cmp.OURS} instead")
    if args.controller not in cmp.CONTROLLERS:
        raise UsageError(f"--controller: unknown {args.controller} (known: {', '.join(cmp.CONTROLLERS)})")
    for opt, v, lo in (("--trials", args.trials, 1), ("--jobs", args.jobs, 1)):
        if v < lo:
            raise UsageError(f"{opt}: must be >= {lo}, got {v}")
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration: must be > 0, got {args.duration}")
    sset = cmp.load_scenarios(resolve_config(args.scenario_file))
    names = [s.name for s in sset.scenarios]
    chosen = [s.strip() for s in args.scenarios.split(",") if s.strip()] if args.scenarios else names
    bad = [s for s in chosen if s not in names]
    if bad or not chosen:
        raise UsageError(f"--scenarios: unknown {', '.join(bad) or '(empty)'} (in {sset.path}: {', '.join(names)})")
    scenarios = [s for s in sset.scenarios if s.name in chosen]
    space_path = Path(args.space) if args.space else resolve_config(f"config/tune/{args.controller}.yaml")
    if not space_path.exists():
        raise UsageError(f"--space: {space_path} does not exist (a search space for {args.controller}: "
                         f"config/tune/<controller>.yaml)")
    base_tree = config_to_dict(load_config(sset.base))
    space = load_space(space_path, base_tree, args.controller)
    for sc in scenarios:
        check_space(space, sset.base, sc.overrides, base_tree)
    out = Path(args.out) if args.out else Path(f"tune-{args.controller}.yaml")
    if args.storage is None:
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"--out {out}: cannot create its folder ({exc.strerror or exc})") from None
    storage = args.storage or f"sqlite:///{out.parent / f'tune-{args.controller}.db'}"
    spec = StudySpec(args.controller, str(sset.path), tuple(s.name for s in scenarios), args.duration,
                     str(space_path), storage, study_name(args.controller, sset, scenarios, args.duration, space),
                     args.trials, args.seed, shared=args.storage is not None)
    open_storage(storage)  # a bad URL is one line before anything runs
    install_sigint()
    t0 = time.perf_counter()
    mine = run_study(spec, args.jobs, _progress_line(args.controller, args.trials, args.json or args.no_progress))
    wall = time.perf_counter() - t0
    if not (args.json or args.no_progress):
        sys.stderr.write("\n")
    optuna = optuna_module()
    study = optuna.load_study(study_name=spec.name, storage=open_storage(storage))
    res = summary(study)
    res.update({"controller": args.controller, "storage": storage, "scenarios": list(spec.names),
                "duration_s": args.duration, "seed": args.seed, "trials_here": mine, "wall_s": wall})
    if res["best_params"] is not None:
        cmd = (f"offboard tune --controller {args.controller} --scenarios {','.join(spec.names)} "
               f"--trials {args.trials}" + (f" --duration {args.duration:g}" if args.duration else ""))
        header = [f"{args.controller} gains found by `offboard tune` (study {spec.name}): objective "
                  f"{res['best_value']:.4g} at trial {res['best_trial']}"
                  + (f", untuned {res['untuned_value']:.4g}" if res["untuned_value"] is not None else ""),
                  f"scenarios {', '.join(spec.names)} of {sset.path.name}; the same search again: {cmd}"]
        res["preset"] = str(write_preset(out, sset.base, args.controller, space, res["best_params"], base_tree, header))
        try:
            res["plot"] = str(write_history_plot(study, out.with_suffix(".png"),
                                                 f"offboard tune {args.controller}: {', '.join(spec.names)}"))
        except RuntimeError as exc:  # matplotlib missing: say so, keep the preset
            print(f"offboard: warning: {exc}", file=sys.stderr)
    if args.json:
        print(json.dumps(res))
    else:
        t = res["trials"]
        print(f"study {res['study']} in {storage}: {t['complete']} complete, {t['pruned']} pruned, {t['fail']} failed")
        if res["best_params"] is not None:
            print(f"best objective {res['best_value']:.4g} (trial {res['best_trial']})"
                  + (f"; untuned {res['untuned_value']:.4g}" if res["untuned_value"] is not None else ""))
            for k, v in res["best_params"].items():
                print(f"  {k} = {v:.6g}")
            print(f"preset: {res['preset']}" + (f"\nplot: {res['plot']}" if "plot" in res else ""))
    return EXIT_OK


def add_subcommand(sub) -> None:
    from offboard.lab.compare import CONTROLLERS

    t = sub.add_parser("tune", help="gain search (Optuna) of one controller on compare's scenarios: a preset")
    t.add_argument("--controller", required=True, help=f"one of {', '.join(CONTROLLERS)}")
    t.add_argument("--scenarios", default=None, metavar="LIST",
                   help="comma-separated scenario names (default: every scenario of the file)")
    t.add_argument("--scenario-file", default="config/scenarios.yaml", help="scenario file (default: %(default)s)")
    t.add_argument("--duration", type=float, default=None,
                   help="seconds, at most, for every scenario (default: the file's)")
    t.add_argument("--trials", type=int, default=100, help="finished trials of the study (default: %(default)s)")
    t.add_argument("--jobs", type=int, default=1, help="worker processes on the study (default: %(default)s)")
    t.add_argument("--storage", default=None, metavar="URL",
                   help="Optuna storage (default: sqlite:///tune-<controller>.db beside --out)")
    t.add_argument("--out", default=None, metavar="PRESET.yaml",
                   help="the best gains as a preset; the plot beside it (default: tune-<controller>.yaml)")
    t.add_argument("--space", default=None, help="search space (default: config/tune/<controller>.yaml)")
    t.add_argument("--seed", type=int, default=0, help="sampler seed (default: %(default)s)")
    t.add_argument("--json", action="store_true", help="one JSON object on stdout, no progress line")
    t.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    t.set_defaults(func=cmd_tune)

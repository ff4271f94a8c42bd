"""`offboard compare`: every controller on every scenario (and vehicle), or a Monte Carlo."""

from __future__ import annotations

import json
import sys
import time

from offboard.cli.common import EXIT_OK, UsageError, out_dir, resolve_config, wrote
from offboard.config import ConfigError, load_config


def cmd_compare(args) -> int:
    from offboard.lab import compare as cmp

    sset = cmp.load_scenarios(resolve_config(args.scenarios))
    if args.untuned:  # every controller on the base preset, as it ships
        import dataclasses

        sset = dataclasses.replace(sset, presets={})
    ctrls = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = [c for c in ctrls if c not in cmp.CONTROLLERS]
    if bad or not ctrls:
        raise UsageError(f"--controllers: unknown {', '.join(bad) or '(empty)'} (known: {', '.join(cmp.CONTROLLERS)})")
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration: must be > 0, got {args.duration}")
    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs: must be >= 1, got {args.jobs}")
    only = [s.strip() for s in args.only.split(",")] if args.only else None
    out = out_dir(args.out)
    names = [s.name for s in sset.scenarios]
    if only and any(s not in names for s in only):
        raise UsageError(f"--only: unknown scenario {', '.join(s for s in only if s not in names)} "
                         f"(in {sset.path}: {', '.join(names)})")
    presets = {}
    for text in args.presets:
        name, _, path = text.partition("=")
        if name not in ctrls or not path:
            raise UsageError(f"--preset {text}: expected CONTROLLER=PRESET.yaml with a controller of --controllers")
        presets[name] = resolve_config(path)
        for sc in sset.scenarios:  # a bad preset is one line before anything runs
            if only is None or sc.name in only:
                try:
                    load_config(presets[name], list(sc.overrides))
                except ConfigError as exc:
                    raise ConfigError(f"--preset {text}: scenario {sc.name}: {exc}") from None
    vehicles = None
    if args.vehicles:
        zoo = cmp.zoo_vehicles(sset)
        vehicles = zoo if args.vehicles == "all" else [v.strip() for v in args.vehicles.split(",") if v.strip()]
        bad = [v for v in vehicles if v not in zoo]
        if bad or not vehicles:
            raise UsageError(f"--vehicles: unknown {', '.join(bad) or '(empty)'} (in {sset.base.parent / 'vehicles'}: "
                             f"{', '.join(zoo)}, or all)")
    for o in args.overrides:  # checked once here, so that a bad key is one line, not a worker's traceback
        load_config(sset.base, [o])
    bar = None if args.no_progress else cmp.progress_bar()
    try:
        return _compare_runs(args, cmp, sset, ctrls, only, names, bar, presets, out, vehicles)
    except KeyboardInterrupt:
        if bar is not None and bar.line_open:  # "interrupted" on a line of its own
            sys.stderr.write("\n")
        raise


def _compare_runs(args, cmp, sset, ctrls, only, names, bar, presets, out, vehicles) -> int:
    from offboard.lab import monte_carlo as MC
    if args.monte_carlo is not None:
        if args.monte_carlo < 1:
            raise UsageError(f"--monte-carlo: must be >= 1, got {args.monte_carlo}")
        if only and len(only) > 1:
            raise UsageError(f"--monte-carlo: one scenario at a time, --only names {len(only)} ({args.only})")
        scen = only[0] if only else "paper"
        if scen not in names:
            raise UsageError(f"--monte-carlo: scenario {scen} not in {sset.path} (use --only NAME)")
        mc = MC.monte_carlo(sset, args.monte_carlo, ctrls, scen, args.duration or 30.0, args.seed, args.jobs, bar,
                             presets=presets, vehicles=vehicles, extra=tuple(args.overrides))
        if out is not None:
            (out / "monte_carlo.json").write_text(json.dumps(mc, indent=1) + "\n")
            (out / "monte_carlo.md").write_text(MC.monte_carlo_table(mc) + "\n")
        print(json.dumps({k: v for k, v in mc.items() if k != "rows"}) if args.json else MC.monte_carlo_table(mc))
        if out is not None:
            wrote(out)
        return EXIT_OK
    t0 = time.perf_counter()
    result = cmp.compare(sset, ctrls, args.duration, args.jobs, bar, only, presets, vehicles, tuple(args.overrides))
    result["wall_s"] = time.perf_counter() - t0
    table = cmp.vehicle_table(result) if vehicles else cmp.markdown_table(result)
    if out is not None:
        (out / "compare.md").write_text(table + "\n")
        (out / "compare.json").write_text(json.dumps(cmp.strip_traces(result), indent=1) + "\n")
        try:
            result["plots"] = [str(p) for p in cmp.write_plots(result, out)]
        except RuntimeError as exc:  # matplotlib missing: say so, keep the tables
            print(f"offboard: warning: {exc}", file=sys.stderr)
    print(json.dumps(cmp.strip_traces(result)) if args.json else table)
    if out is not None:
        wrote(out)
    return EXIT_OK

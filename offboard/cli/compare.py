"""`offboard compare`: every controller on every scenario (and vehicle), or a Monte Carlo."""

from __future__ import annotations

import json
import sys
import time

from offboard.cli.common import EXIT_FAILED, EXIT_OK, UsageError, out_dir, resolve_config, wrote
from offboard.config import ConfigError, load_config


def cmd_compare(args) -> int:
    from offboard.lab import compare as cmp

    if args.autopilot is not None:
        return _compare_on_firmware(args)
    if args.physics != "sitl" or args.output != "rates" or args.sitl_binary:
        raise UsageError("--physics, --output, --sitl-binary: only with --autopilot ardupilot-sitl|px4-sitl")
    args.controllers = args.controllers or ",".join(cmp.CONTROLLERS)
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


def _compare_on_firmware(args) -> int:
    """``--autopilot``: the rows on the real firmware, one SITL per flight (offboard.lab.compare_firmware)."""
    from offboard.controllers import CONTROLLERS
    from offboard.lab import compare_firmware as FW

    rows = [c.strip() for c in (args.controllers or ",".join(FW.FIRMWARE_ROWS)).split(",") if c.strip()]
    bad = [c for c in rows if c not in CONTROLLERS and c != FW.AUTOPILOT_ROW]
    if bad or not rows:
        raise UsageError(f"--controllers: unknown {', '.join(bad) or '(empty)'} (known: {', '.join(CONTROLLERS)}, "
                         f"{FW.AUTOPILOT_ROW} for the firmware's own position control)")
    if args.only and args.only.strip() != "paper":
        raise UsageError(f"--only {args.only}: on the firmware each row flies the demo's flight, the paper "
                         f"trajectory from the ground (--only paper); the other scenarios change the plant")
    not_here = [k for k, v in (("--monte-carlo", args.monte_carlo is not None),
                               ("--vehicles", args.vehicles), ("--preset", args.presets), ("--untuned", args.untuned),
                               ("--jobs", args.jobs is not None)) if v]
    if not_here:
        raise UsageError(f"{', '.join(not_here)}: not with --autopilot (each row is one demo flight on the firmware)")
    if args.physics != "sitl" and args.autopilot != "ardupilot-sitl":
        raise UsageError("--physics bundled: only with --autopilot ardupilot-sitl")
    if args.output not in ("rates", "attitude"):
        raise UsageError(f"--output {args.output}: rates or attitude on the firmware (the autopilot row flies position)")
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration: must be > 0, got {args.duration}")
    out = out_dir(args.out or f"out/compare-{args.autopilot}")
    log = (lambda s: None) if args.no_progress else (lambda s: print(f"offboard: {s}", file=sys.stderr, flush=True))
    result = FW.compare_on_firmware(args.autopilot, rows, out, output=args.output, physics=args.physics,
                                    duration_s=args.duration, overrides=tuple(args.overrides),
                                    sitl_binary=args.sitl_binary, log=log)
    table = FW.firmware_table(result)
    (out / "compare.md").write_text(table + "\n")
    (out / "compare.json").write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result) if args.json else table)
    wrote(out)
    return EXIT_OK if all(r["returncode"] == 0 for r in result["rows"]) else EXIT_FAILED

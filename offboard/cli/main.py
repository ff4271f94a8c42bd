"""`offboard`: fly the ABC + AFTSMC controller in simulation or over MAVLink, and plot, compare and test it.

User mistakes (bad file, key, value, URL) are one line on stderr and exit code 2;
a flight that misses its acceptance bounds exits 1.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

from offboard.config import ConfigError, defaults_note, load_config

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class UsageError(Exception):
    """A user mistake that is not in a config file; one line."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse's own code), no usage dump
        raise UsageError(message)


def out_dir(path: str | None, option: str = "--out") -> Path | None:
    """The output folder of a command, checked and created before any work: a path that is
    a file, or a folder that cannot be created or written, is a UsageError naming the option."""
    if path is None:
        return None
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{option} {path}: exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot create the folder ({exc.strerror or exc})") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {path}: folder is not writable")
    return p


def wrote(out: Path, quiet: bool = False) -> None:
    """The last line of a command that wrote files: where they are."""
    if not quiet:
        print(f"offboard: files in {out}/", file=sys.stderr, flush=True)


def _add_config_args(p: argparse.ArgumentParser, default: str | None = "config/default.yaml") -> None:
    p.add_argument("--config", default=default, help="preset YAML (default: %(default)s)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one key, e.g. --set attitude.gamma1=12 (repeatable)")


def _resolve_config(path: str) -> Path:
    """A config path as given, else one of the bundled presets: ``config/NAME`` of the
    repository, or of the installed package (``offboard.presets`` is the repository's
    ``config/``, shipped as package data), so that `offboard` works from any folder."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    bundled = Path(__file__).resolve().parents[2] / path
    if bundled.exists():
        return bundled
    parts = p.parts[1:] if p.parts[:1] == ("config",) else p.parts
    if parts:
        try:
            from importlib.resources import files

            shipped = Path(str(files("offboard.presets").joinpath(*parts)))
            if shipped.exists():
                return shipped
        except (ModuleNotFoundError, TypeError):
            pass
    return p


def cmd_simulate(args) -> int:
    from sim_bridge.closed_loop import run_closed_loop, settle_times  # the CLI is where the two packages meet

    cfg = load_preset(args.config, args.overrides)
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration: must be > 0, got {args.duration}")
    out = out_dir(args.out)
    duration = cfg.sim.duration_s if args.duration is None else args.duration
    progress = None if args.json else _progress_printer()
    t0 = time.perf_counter()
    result = run_closed_loop(cfg, duration_s=duration, progress=progress)
    wall = time.perf_counter() - t0
    fig = result.figures.as_dict()
    fig["wall_s"] = wall
    fig["real_time_factor"] = fig["sim_s"] / wall if wall > 0 else None
    fig["config"] = str(args.config)
    fig["gains"] = gains_report(cfg)
    fig["settle_time_s"], fig["att_settle_time_s"] = settle_times(cfg, duration)
    reasons = check_reasons(fig, cfg.acceptance)
    fig["accepted"] = not reasons
    fig["check_failed"] = reasons
    if out is not None:
        from offboard.flight.logio import write_csv

        write_csv(out / "simulate.csv", result.record.columns)
        (out / "summary.json").write_text(json.dumps(fig, indent=2) + "\n")
        try:
            from offboard.lab.plots import write_plots

            fig["plots"] = [str(p) for p in write_plots(result.record.columns, out, f"({Path(args.config).name})")]
        except RuntimeError as exc:  # matplotlib missing: say so, keep the CSV
            print(f"offboard: warning: {exc}", file=sys.stderr)
    if args.json:
        print(json.dumps(fig))
    else:
        _print_summary(fig)
    if out is not None:
        wrote(out)
    if args.check and reasons:
        print(f"offboard: check failed: {'; '.join(reasons)}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def check_reasons(fig: dict, acc) -> list[str]:
    """Why a run misses the acceptance bounds (empty: accepted), one phrase each."""
    reasons = []
    if fig.get("nan"):
        reasons.append("the run produced NaN")
    rmse, att = fig.get("pos_rmse_settled_m"), fig.get("att_err_max_settled")
    if rmse is None:
        reasons.append("no settled position samples (the run is shorter than sim.settle_time_s)")
    elif rmse > acc.pos_rmse_settled_m_max:
        reasons.append(f"settled position RMSE {rmse:.4g} m > acceptance.pos_rmse_settled_m_max "
                       f"{acc.pos_rmse_settled_m_max:g} m")
    if att is None:
        reasons.append("no settled attitude samples (the run is shorter than sim.att_settle_time_s)")
    elif att > acc.att_err_max_settled_max:
        reasons.append(f"settled attitude error max {att:.4g} > acceptance.att_err_max_settled_max "
                       f"{acc.att_err_max_settled_max:g}")
    return reasons


def _progress_printer(every_s: float = 5.0):
    """A progress callback (sim time, position error now) printing a line at most every
    ``every_s`` of wall time, on stderr."""
    t0 = time.monotonic()
    last = [t0]

    def progress(phase: str, t_s: float, err_m: float) -> None:
        now = time.monotonic()
        if now - last[0] >= every_s:
            last[0] = now
            print(f"offboard: {now - t0:5.0f} s  {phase}  t = {t_s:.1f} s  position error {err_m:.3g} m",
                  file=sys.stderr, flush=True)
    return progress


def load_preset(config: str, overrides: list[str]):
    """``--config`` with ``--set``: the validated Config; a note on stderr when the file
    starts from the built-in defaults (no ``extends:``)."""
    path = _resolve_config(config)
    note = defaults_note(path)
    if note:
        print(f"offboard: note: {note}", file=sys.stderr)
    return load_config(path, overrides)


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _print_summary(fig: dict) -> None:
    rows = [
        ("position RMSE (whole run)", "pos_rmse_m", "m"),
        ("position RMSE (settled)", "pos_rmse_settled_m", "m"),
        ("final position error", "final_pos_err_m", "m"),
        ("steady altitude offset", "alt_offset_settled_m", "m"),
        ("attitude error max (settled)", "att_err_max_settled", "|vec q_e|"),
        ("reaching time |s| < threshold", "reach_time_s", "s"),
        ("paper bound (eq. t9)", "reach_time_bound_s", "s"),
        ("torque total variation", "torque_tv", "N m/s"),
        ("K_hat max / n_hat max", None, ""),
        ("saturated fraction", "saturated_fraction", ""),
        ("NaN", "nan", ""),
        ("simulated / wall", None, ""),
    ]
    for label, key, unit in rows:
        if key is None and label.startswith("K_hat"):
            val = f"{_fmt(fig['K_hat_max'])} / {_fmt(fig['n_hat_max'])}"
        elif key is None:
            val = f"{_fmt(fig['sim_s'])} s / {_fmt(fig['wall_s'])} s (x{_fmt(fig['real_time_factor'])})"
        else:
            val = f"{_fmt(fig[key])} {unit}".rstrip()
        print(f"  {label:<32} {val}")
    print(f"  {'accepted':<32} {fig['accepted']}")


def cmd_plot(args) -> int:
    from offboard.flight.logio import read_csv
    from offboard.lab.plots import flight_rows, have_matplotlib, write_plots

    if not have_matplotlib():
        raise UsageError("plot needs matplotlib: pip install 'offboard-aftsmc[plots]' (or pip install matplotlib)")
    path = Path(args.log)
    try:
        cols = read_csv(path)
    except (OSError, ValueError) as exc:
        raise UsageError(f"{path}: cannot read log ({getattr(exc, 'strerror', None) or exc})") from None
    missing = [k for k in ("t", "pos", "ref_pos", "q", "q_d", "torque", "thrust_n", "K_hat", "n_hat", "e_pos",
                           "e_att", "s") if k not in cols]
    if missing:
        raise UsageError(f"{path}: not a flight log (missing columns: {', '.join(missing)})")
    out = out_dir(args.out) if args.out else path.parent
    for p in write_plots(flight_rows(cols), out, f"({path.name})"):
        print(p)
    return EXIT_OK


def cmd_compare(args) -> int:
    from offboard.lab import compare as cmp

    sset = cmp.load_scenarios(_resolve_config(args.scenarios))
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
        presets[name] = _resolve_config(path)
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
    if args.monte_carlo is not None:
        if presets:
            raise UsageError("--preset: not with --monte-carlo")
        if args.monte_carlo < 1:
            raise UsageError(f"--monte-carlo: must be >= 1, got {args.monte_carlo}")
        if only and len(only) > 1:
            raise UsageError(f"--monte-carlo: one scenario at a time, --only names {len(only)} ({args.only})")
        scen = only[0] if only else "paper"
        if scen not in names:
            raise UsageError(f"--monte-carlo: scenario {scen} not in {sset.path} (use --only NAME)")
        mc = cmp.monte_carlo(sset, args.monte_carlo, ctrls, scen, args.duration or 30.0, args.seed, args.jobs, bar)
        if out is not None:
            (out / "monte_carlo.json").write_text(json.dumps(mc, indent=1) + "\n")
            (out / "monte_carlo.md").write_text(cmp.monte_carlo_table(mc) + "\n")
        print(json.dumps({k: v for k, v in mc.items() if k != "rows"}) if args.json else cmp.monte_carlo_table(mc))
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


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("offboard-aftsmc")
    except PackageNotFoundError:  # run from a source tree that is not installed
        return "unknown (not installed)"


def gains_report(cfg) -> dict:
    """The vehicle rule's inputs and numbers (offboard.control.vehicle_gains) beside the gains
    the config really uses (a key set in a preset or with --set wins over the rule)."""
    from offboard.control.attitude import manifold_bandwidth_rad_s
    from offboard.control.vehicle_gains import AUTO_KEYS, vehicle_gains

    c = cfg.controller
    rule = vehicle_gains(cfg.vehicle, cfg.gravity_m_s2,
                         c.rate_loop_bandwidth_rad_s if c.output in ("rates", "attitude") else None)
    used = {sec: {k: (list(v) if isinstance(v, tuple) else v) for k in keys
                  for v in [getattr(getattr(cfg, sec), "lambda_" if k == "lambda" else k)]}
            for sec, keys in AUTO_KEYS.items()}
    return {"vehicle": cfg.vehicle.name, "output": c.output, "rule": rule, "used": used,
            "manifold_bandwidth_rad_s": round(manifold_bandwidth_rad_s(cfg.attitude), 3)}


def cmd_gains(args) -> int:
    rep = gains_report(load_config(_resolve_config(args.config), args.overrides))
    if args.json:
        print(json.dumps(rep))
        return EXIT_OK
    inp = rep["rule"]["inputs"]
    print(f"  vehicle {rep['vehicle']}, output {rep['output']}")
    for k, v in inp.items():
        print(f"  {k:<32} {v}")
    print(f"  {'key':<32} {'rule':<24} used")
    for sec in ("attitude", "position"):
        for k, v in rep["rule"][sec].items():
            print(f"  {sec + '.' + k:<32} {str(v):<24} {rep['used'][sec][k]}")
    print(f"  {'manifold bandwidth (used)':<32} {rep['manifold_bandwidth_rad_s']} rad/s")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="offboard", description=__doc__.splitlines()[0],
                epilog="Exit codes: 0 done, 1 a flight or check failed, 2 a user mistake (one line on stderr), "
                       "130 interrupted. docs/cli.md describes every command and the files it writes.")
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="cmd", parser_class=_Parser, metavar="COMMAND")
    sub.required = True

    s = sub.add_parser("simulate", help="in-process closed loop, no network")
    _add_config_args(s)
    s.add_argument("--duration", type=float, default=None, help="seconds (default: sim.duration_s)")
    s.add_argument("--json", action="store_true", help="one JSON object on stdout")
    s.add_argument("--out", default=None, help="folder for simulate.csv, summary.json and PNG plots")
    s.add_argument("--check", action="store_true", help="exit 1 if the acceptance bounds are missed")
    s.set_defaults(func=cmd_simulate)

    gn = sub.add_parser("gains", help="the gains the vehicle rule derives (attitude/position gains: auto) and those used")
    _add_config_args(gn)
    gn.add_argument("--json", action="store_true", help="one JSON object on stdout")
    gn.set_defaults(func=cmd_gains)

    pl = sub.add_parser("plot", help="figures from a CSV flight log")
    pl.add_argument("log", metavar="LOG.csv",
                    help="a flight log: flight.csv of fly/demo or simulate.csv of simulate --out")
    pl.add_argument("--out", default=None, help="folder for the PNGs (default: beside the log)")
    pl.set_defaults(func=cmd_plot)
    c = sub.add_parser("compare", help="every controller on every scenario (in-process, same seed): table and plots")
    c.add_argument("--scenarios", default="config/scenarios.yaml", help="scenario file (default: %(default)s)")
    from offboard.lab.compare import CONTROLLERS

    c.add_argument("--controllers", default=",".join(CONTROLLERS),
                   help="comma-separated (default: %(default)s)")
    c.add_argument("--only", default=None, metavar="NAMES", help="comma-separated scenario names (default: all)")
    c.add_argument("--vehicles", default=None, metavar="NAMES",
                   help="every scenario on each of these vehicles of config/vehicles (comma-separated, or all)")
    c.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one key in every scenario, after its own, e.g. --set sim.mixer=clip (repeatable)")
    c.add_argument("--duration", type=float, default=None, help="seconds, for every scenario (default: the file's)")
    c.add_argument("--json", action="store_true", help="one JSON object on stdout")
    c.add_argument("--out", default=None, help="folder for compare.md, compare.json and compare_<scenario>.png")
    c.add_argument("--monte-carlo", type=int, default=None, metavar="N",
                   help="N random draws of initial state and plant parameters around one scenario "
                        "(--only NAME, default paper; --duration default 30 s)")
    c.add_argument("--seed", type=int, default=0, help="Monte Carlo generator seed (default: %(default)s)")
    c.add_argument("--preset", dest="presets", action="append", default=[], metavar="CONTROLLER=PRESET.yaml",
                   help="fly CONTROLLER with this preset instead of the scenario file's base, e.g. its "
                        "gains from `offboard tune` (repeatable)")
    c.add_argument("--jobs", type=int, default=None, help="worker processes (default: min(2, CPUs))")
    c.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    c.set_defaults(func=cmd_compare)

    from offboard.lab.tune import add_subcommand as add_tune  # tune: a gain search on compare's scenarios

    add_tune(sub)
    from offboard.cli.fly import add_subcommands  # fly, demo

    add_subcommands(sub)
    from offboard.lab.relay import add_subcommand as add_relay  # relay: a lossy UDP link

    add_relay(sub)
    from offboard.lab.faults import add_subcommand as add_faults  # faults: the scenarios, --table

    add_faults(sub)
    from offboard.cli.fleet import add_subcommands as add_fleet_subcommands  # fleet, watch (Zenoh)

    add_fleet_subcommands(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    from offboard.flight.procs import exit_with_parent

    exit_with_parent()  # started by fleet or faults in a session of its own: not outliving it
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except (ConfigError, UsageError) as exc:
        print(f"offboard: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        if argv is None:  # the program: what is left is its exit, which a further Ctrl-C must not turn
            signal.signal(signal.SIGINT, signal.SIG_IGN)  # into a traceback (a caller's own handler stays)
        print("offboard: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `offboard ... | head`: the reader left; no traceback, as cat does
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # the interpreter's final flush must not fail again
        return 141  # 128 + SIGPIPE, the shell's code for a closed pipe


if __name__ == "__main__":  # `python -m offboard.cli.main`: use the importable module's classes
    from offboard.cli.main import main as _main

    sys.exit(_main())

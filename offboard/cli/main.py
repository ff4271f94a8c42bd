"""`offboard`: fly the ABC + AFTSMC controller in simulation or over MAVLink, and plot, compare and test it.

User mistakes (bad file, key, value, URL) are one line on stderr and exit code 2;
a flight that misses its acceptance bounds exits 1.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys

from offboard.cli.common import EXIT_USAGE, Parser, UsageError, add_config_args, add_controller_arg
from offboard.cli.compare import cmd_compare
from offboard.cli.gains import cmd_gains
from offboard.cli.plot import cmd_plot
from offboard.cli.simulate import cmd_simulate
from offboard.config import ConfigError


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("offboard-aftsmc")
    except PackageNotFoundError:  # run from a source tree that is not installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="offboard", description=__doc__.splitlines()[0],
               epilog="Exit codes: 0 done, 1 a flight or check failed, 2 a user mistake (one line on stderr), "
                      "130 interrupted. docs/cli.md describes every command and the files it writes.")
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="cmd", parser_class=Parser, metavar="COMMAND")
    sub.required = True

    s = sub.add_parser("simulate", help="in-process closed loop, no network")
    add_config_args(s)
    add_controller_arg(s)
    s.add_argument("--duration", type=float, default=None, help="seconds (default: sim.duration_s)")
    s.add_argument("--json", action="store_true", help="one JSON object on stdout")
    s.add_argument("--out", default=None, help="folder for simulate.csv, summary.json and PNG plots")
    s.add_argument("--check", action="store_true", help="exit 1 if the acceptance bounds are missed")
    s.set_defaults(func=cmd_simulate)

    gn = sub.add_parser("gains", help="the gains the vehicle rule derives (attitude/position gains: auto) and those used")
    add_config_args(gn)
    gn.add_argument("--json", action="store_true", help="one JSON object on stdout")
    gn.set_defaults(func=cmd_gains)

    cl = sub.add_parser("controllers", help="the controllers --controller (controller.law) and compare name")
    cl.add_argument("--json", action="store_true", help="one JSON object on stdout")
    cl.set_defaults(func=cmd_controllers)

    pl = sub.add_parser("plot", help="figures from a CSV flight log")
    pl.add_argument("log", metavar="LOG.csv",
                    help="a flight log: flight.csv of fly/demo or simulate.csv of simulate --out")
    pl.add_argument("--out", default=None, help="folder for the PNGs (default: beside the log)")
    pl.set_defaults(func=cmd_plot)
    c = sub.add_parser("compare", help="every controller on every scenario (in-process, same seed): table and plots")
    c.add_argument("--scenarios", default="config/scenarios.yaml", help="scenario file (default: %(default)s)")
    from offboard.lab.compare import CONTROLLERS

    c.add_argument("--controllers", default=None,
                   help=f"comma-separated (default: {','.join(CONTROLLERS)}; with --autopilot "
                        f"abc_aftsmc,px4_cascade,geometric_integral,autopilot, the last the firmware's own "
                        f"position control)")
    c.add_argument("--autopilot", choices=("ardupilot-sitl", "px4-sitl"), default=None,
                   help="fly the rows on the real firmware instead of the simulator: each one `offboard demo "
                        "--autopilot ...` on a fresh SITL, from the ground to a landing (docs/comparison.md)")
    c.add_argument("--physics", choices=("sitl", "bundled"), default="sitl",
                   help="with --autopilot ardupilot-sitl: the firmware's own quad, or our model behind it "
                        "(the truth's figure beside the estimate's)")
    c.add_argument("--output", choices=("rates", "attitude"), default="rates",
                   help="with --autopilot: what the controllers send (default: %(default)s)")
    c.add_argument("--sitl-binary", default=None, metavar="PATH", help="with --autopilot: the SITL binary")
    c.add_argument("--only", default=None, metavar="NAMES", help="comma-separated scenario names (default: all)")
    c.add_argument("--vehicles", default=None, metavar="NAMES",
                   help="every scenario on each of these vehicles of config/vehicles (comma-separated, or all); "
                        "with --monte-carlo the draws take them in turn")
    c.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one key in every scenario, after its own, e.g. --set sim.mixer=clip (repeatable)")
    c.add_argument("--duration", type=float, default=None, help="seconds, for every scenario (default: the file's)")
    c.add_argument("--json", action="store_true", help="one JSON object on stdout")
    c.add_argument("--out", default=None, help="folder for compare.md, compare.json and compare_<scenario>.png")
    c.add_argument("--monte-carlo", type=int, default=None, metavar="N",
                   help="N random draws of initial state and plant parameters around one scenario "
                        "(--only NAME, default paper; --duration default 30 s); the JSON lists every crash "
                        "(draw, time, speed)")
    c.add_argument("--seed", type=int, default=0, help="Monte Carlo generator seed (default: %(default)s)")
    c.add_argument("--preset", dest="presets", action="append", default=[], metavar="CONTROLLER=PRESET.yaml",
                   help="fly CONTROLLER with this preset instead of the scenario file's (its `presets:`, "
                        "else its base), e.g. its gains from `offboard tune` (repeatable)")
    c.add_argument("--untuned", action="store_true",
                   help="ignore the scenario file's `presets:`: every controller on the base preset")
    c.add_argument("--jobs", type=int, default=None, help="worker processes (default: min(2, CPUs))")
    c.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    c.set_defaults(func=cmd_compare)

    from offboard.cli.tune import add_subcommand as add_tune  # tune: a gain search on compare's scenarios

    add_tune(sub)
    from offboard.cli.fly import add_subcommands  # fly, demo

    add_subcommands(sub)
    from offboard.cli.relay import add_subcommand as add_relay  # relay: a lossy UDP link

    add_relay(sub)
    from offboard.cli.faults import add_subcommand as add_faults  # faults: the scenarios, --table

    add_faults(sub)
    from offboard.cli.fleet import add_subcommands as add_fleet_subcommands  # fleet, watch (Zenoh)

    add_fleet_subcommands(sub)
    return p


def cmd_controllers(args) -> int:
    import json

    from offboard.controllers import BUILTIN

    if args.json:
        print(json.dumps({"controllers": [{"name": n, "module": m, "class": c, "about": a}
                                          for n, (m, c, a) in BUILTIN.items()]}))
    else:
        width = max(map(len, BUILTIN))
        for name, (_, _, about) in BUILTIN.items():
            print(f"{name:<{width}}  {about}")
        print("your own: --controller module:Class or file.py:Class (docs/controllers.md)")
    return 0


def main(argv: list[str] | None = None) -> int:
    from offboard.process.children import exit_with_parent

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

"""`offboard fly` and `offboard demo` (wired into ``offboard.cli.main.build_parser`` through
:func:`add_subcommands`).

Exit codes as the rest of the CLI: 0 done (demo: and the acceptance bounds met), 1 failed
or failsafe, 2 a user mistake (bad URL, no vehicle, bad config), 130 interrupted (after the
vehicle was switched to Hold/Land). ``demo`` starts its bundled vehicle in a session of its
own (``offboard.process.children``), so a Ctrl-C reaches the controller only: it lands the vehicle,
``demo`` waits until the vehicle is down (or holding), then stops it.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from offboard.cli.common import EXIT_FAILED, UsageError, add_config_args, add_controller_arg, out_dir, resolve_config
from offboard.cli.flight_run import (add_realtime_arg, check_bus, load_flight, preset_rate_hz, realtime_priorities,
                                     run_flight, start_vehicle, stderr_log, stop_vehicle, usage_error, vehicle_command,
                                     with_realtime_priority, zenoh_overrides)
from offboard.config import override_key
from offboard.process.children import free_udp_port


def key_overrides(args) -> list[str]:
    """``--key-file PATH``: checked now (missing, too open, not 32 bytes: one line, exit 2),
    passed on as ``link.key_file`` (the key itself never goes on a command line)."""
    path = getattr(args, "key_file", None)
    if not path:
        return []
    from offboard.mavlink.signing import SigningError, load_key

    if getattr(args, "backend", "pymavlink") != "pymavlink":
        raise usage_error("--key-file: MAVLink 2 signing is implemented for --backend pymavlink only")
    try:
        load_key(path)
    except SigningError as exc:
        raise usage_error(str(exc)) from None
    return [("link.key_file", str(path))]


def cmd_fly(args) -> int:

    out_dir(args.out)
    rt_sets = [] if args.realtime is None else [("controller.realtime_priority", args.realtime)]
    fcfg = load_flight(args.config, args.overrides + zenoh_overrides(args.zenoh) + key_overrides(args) + rt_sets,
                       args.controller)
    check_bus(fcfg, args.backend)
    return run_flight(fcfg, args.url, args.duration, args.out, args.json, f"({Path(args.config).name})",
                       backend=args.backend)


# --- demo ------------------------------------------------------------------------------------


BACKENDS = ("pymavlink", "mavsdk")
DEMO_RATE_HZ = {"rates": 100.0, "attitude": 100.0, "torque": 250.0, "position": 100.0}
# the preset a demo flies unless --config says otherwise
DEMO_CONFIG = {"px4": "config/default.yaml", "ardupilot": "config/ardupilot.yaml"}


def cmd_demo(args) -> int:

    out = out_dir(args.out)

    speedup = getattr(args, "speedup", 1.0)
    if not (math.isfinite(speedup) and speedup > 0.0):
        raise UsageError(f"--speedup {speedup:g}: must be > 0")
    if speedup != 1.0 and args.autopilot != "ardupilot-sitl":
        raise UsageError("--speedup: only with --autopilot ardupilot-sitl")
    if args.autopilot == "ardupilot-sitl":  # the real firmware instead of the bundled vehicle
        from offboard.cli.sitl import cmd_demo_sitl

        return cmd_demo_sitl(args)
    if getattr(args, "physics", "sitl") != "sitl":
        raise usage_error("--physics bundled: only with --autopilot ardupilot-sitl (the bundled vehicle is bundled already)")
    if args.autopilot == "px4-sitl":
        from offboard.cli.sitl import cmd_demo_px4_sitl

        return cmd_demo_px4_sitl(args)
    if args.sitl_binary:
        raise usage_error("--sitl-binary: only with --autopilot ardupilot-sitl or px4-sitl")
    if args.output == "position":
        raise usage_error("--output position: the bundled vehicle does not take SET_POSITION_TARGET_LOCAL_NED "
                     "(the position baseline is the real autopilot's: --autopilot ardupilot-sitl or px4-sitl)")
    args.config = args.config or DEMO_CONFIG[args.autopilot]
    if args.backend == "mavsdk" and args.autopilot != "px4":
        raise usage_error("--backend mavsdk: only --autopilot px4 (MAVSDK's flight modes are PX4's)")
    if args.backend == "mavsdk" and args.output == "torque":
        raise usage_error("--backend mavsdk: --output torque is not offered (use rates or attitude)")
    overrides = [("controller.output", args.output), ("controller.rate_hz", DEMO_RATE_HZ[args.output])]
    overrides += args.overrides + zenoh_overrides(args.zenoh) + key_overrides(args)
    if args.autopilot == "ardupilot":  # the bundled ArduPilot ships with bit 3 clear, as ArduCopter
        overrides.append(("mission.set_guid_options", True))
    fcfg = load_flight(args.config, overrides, args.controller)
    vehicle_sets = demo_vehicle_sets(args.overrides, stderr_log(args.json))
    if not any(override_key(o) == "controller.rate_hz" for o in args.overrides):
        preset_hz = preset_rate_hz(args.config)
        if preset_hz != fcfg.base.controller.rate_hz:
            stderr_log(args.json)(f"note: the demo flies --output {args.output} at {fcfg.base.controller.rate_hz:g} Hz, "
                            f"not the preset's controller.rate_hz {preset_hz:g} Hz (--set controller.rate_hz=HZ "
                            f"chooses)")
    check_bus(fcfg, args.backend)
    ctrl_prio, veh_prio = realtime_priorities(args.realtime, stderr_log(args.json))
    if ctrl_prio:
        fcfg = with_realtime_priority(fcfg, ctrl_prio)
    port = free_udp_port()
    cmd = vehicle_command(port, args.autopilot, str(resolve_config(args.config)), out,
                          extra=vehicle_sets + (("--zenoh", args.zenoh) if args.zenoh else ())  # its ground truth on the bus
                          + (("--key-file", str(args.key_file), "--require-signing") if args.key_file else ())
                          + (("--realtime", str(veh_prio)) if veh_prio else ()))
    try:
        proc, info = start_vehicle(cmd)
    except (RuntimeError, OSError) as exc:
        print(f"offboard: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    try:
        return run_flight(fcfg, f"udpin://127.0.0.1:{port}", args.duration, str(out), args.json,
                           f"(demo, {args.autopilot}, {args.output})",
                           extra={"vehicle": info, "autopilot": args.autopilot}, backend=args.backend,
                           vehicle=(proc, out / "vehicle.jsonl"))
    finally:
        stop_vehicle(proc)


# the sections of a preset the bundled vehicle reads too: a demo's --set of them goes to both sides
VEHICLE_SIDE_SECTIONS = ("vehicle", "sim", "gravity_m_s2")


def demo_vehicle_sets(overrides: list[str], log) -> tuple[str, ...]:
    """The demo's ``--set`` overrides that the bundled vehicle takes as well (its model:
    ``vehicle.*``, ``sim.*``, ``gravity_m_s2``), as its command-line arguments, each said in
    one line; the others change the controller's side only."""
    extra: tuple[str, ...] = ()
    for o in overrides:
        key = override_key(o)
        if key.split(".", 1)[0] in VEHICLE_SIDE_SECTIONS:
            extra += ("--set", o)
            log(f"--set {key}: applied to the controller's model and to the bundled vehicle")
    return extra


def add_subcommands(sub) -> None:
    """Add `fly` and `demo` to the `offboard` subparsers."""

    f = sub.add_parser("fly", help="fly a MAVLink vehicle (PX4/ArduPilot SITL, real, or bundled)")
    f.add_argument("--url", required=True, help="link, e.g. udpin://0.0.0.0:14540 (pymavlink spellings too)")
    add_config_args(f)
    add_controller_arg(f)
    f.add_argument("--json", action="store_true", help="one JSON object on stdout")
    f.add_argument("--out", default=None, help="folder for flight.csv, summary.json and plots")
    f.add_argument("--duration", type=float, default=None, help="trajectory seconds (default: sim.duration_s)")
    f.add_argument("--backend", choices=BACKENDS, default="pymavlink", help="MAVLink library (default: %(default)s)")
    f.add_argument("--key-file", default=None, metavar="PATH",
                   help="MAVLink 2 signing key file (64 hex digits or 32 bytes, mode 600); sign everything")
    f.add_argument("--zenoh", default=None, metavar="ENDPOINT", help="Zenoh bus on, e.g. tcp/127.0.0.1:7447")
    f.add_argument("--realtime", type=int, default=None, metavar="PRIO",
                   help="loop thread at Linux SCHED_FIFO priority PRIO (= --set controller.realtime_priority=PRIO)")
    f.set_defaults(func=cmd_fly)

    d = sub.add_parser("demo", help="start the bundled vehicle (or ArduPilot's SITL) and fly the paper's "
                                    "trajectory over UDP")
    add_config_args(d, default=None)
    add_controller_arg(d)
    d._option_string_actions["--config"].help = ("preset YAML (default: config/default.yaml; config/ardupilot.yaml "
                                                 "with --autopilot ardupilot; config/ardupilot-sitl.yaml with "
                                                 "--autopilot ardupilot-sitl; config/px4-sih.yaml with "
                                                 "--autopilot px4-sitl)")
    d.add_argument("--json", action="store_true", help="one JSON object on stdout")
    d.add_argument("--duration", type=float, default=None, help="trajectory seconds (default: sim.duration_s)")
    d.add_argument("--autopilot", choices=("px4", "ardupilot", "ardupilot-sitl", "px4-sitl"), default="px4",
                   help="the bundled vehicle's flavour, or ardupilot-sitl / px4-sitl: ArduPilot's or PX4's own "
                        "SITL firmware (offboard/lab/sitl.py) in place of the bundled vehicle")
    d.add_argument("--sitl-binary", default=None, metavar="PATH",
                   help="the SITL binary (default: $OFFBOARD_ARDUPILOT_SITL or $OFFBOARD_PX4_SITL, else "
                        "../shared/sitl/arducopter or ../shared/sitl/px4/bin/px4 beside the repository or the "
                        "working directory)")
    d.add_argument("--output", choices=("rates", "attitude", "torque", "position"), default="rates",
                   help="what is sent: body rates + thrust, attitude + thrust, torque + thrust (bundled vehicle "
                        "only), or position: the autopilot's own position control flying the same reference, "
                        "the baseline (ardupilot-sitl and px4-sitl only; default: %(default)s)")
    d.add_argument("--physics", choices=("sitl", "bundled"), default="sitl",
                   help="--autopilot ardupilot-sitl only: the firmware's own built-in quad (sitl, default), or the "
                        "bundled model of --config behind the firmware over its JSON interface (bundled; "
                        "config/ardupilot-json.yaml unless --config; docs/ardupilot-physics.md)")
    d.add_argument("--speedup", type=float, default=1.0, metavar="K",
                   help="--autopilot ardupilot-sitl only: the firmware's --speedup (lockstep: as fast as it and the "
                        "physics can, at most K times real time); the loop's ticks then follow the vehicle's "
                        "time (controller.clock=vehicle; default: %(default)g)")
    d.add_argument("--backend", choices=BACKENDS, default="pymavlink", help="MAVLink library (default: %(default)s)")
    d.add_argument("--out", default="out/demo", help="folder for logs and plots (default: %(default)s)")
    d.add_argument("--key-file", default=None, metavar="PATH",
                   help="MAVLink 2 signing key file; the bundled vehicle then requires signing")
    d.add_argument("--zenoh", default=None, metavar="ENDPOINT",
                   help="Zenoh bus on for the controller and the vehicle's ground truth")
    add_realtime_arg(d)
    d.set_defaults(func=cmd_demo)

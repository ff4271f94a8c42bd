"""`offboard fly` and `offboard demo` (wired into ``offboard.cli.main.build_parser`` through
:func:`add_subcommands`).

Exit codes as the rest of the CLI: 0 done (demo: and the acceptance bounds met), 1 failed
or failsafe, 2 a user mistake (bad URL, no vehicle, bad config), 130 interrupted (after the
vehicle was switched to Hold/Land). ``demo`` starts its bundled vehicle in a session of its
own (``offboard.flight.procs``), so a Ctrl-C reaches the controller only: it lands the vehicle,
``demo`` waits until the vehicle is down (or holding), then stops it.
"""

from __future__ import annotations

import json
import math
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Optional

from offboard.cli.common import (EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, UsageError, add_config_args, fmt, out_dir,
                                 print_summary, resolve_config, wrote)
from offboard.flight.procs import DEMO_VEHICLE_SETS, free_udp_port

READY_TIMEOUT_S = 15.0
PROGRESS_S = 5.0  # a progress line this often within a long phase (not with --json)


def usage_error(msg: str) -> Exception:
    """The CLI's one-line user error (:class:`offboard.cli.common.UsageError`), to raise."""
    return UsageError(msg)


def load_flight(config: str, overrides: list[str]):
    """``--config`` (a path or a bundled preset) with ``--set``: the validated FlightConfig."""
    from offboard.flight.params import load_flight_config

    return load_flight_config(resolve_config(config), overrides)


class Interrupt:
    """SIGINT sets a flag the loop reads once per cycle (the mission then commands
    Hold/Land before exiting); a second SIGINT while that is going on changes nothing there
    (it is counted: waiting for the bundled vehicle to land afterwards stops at it)."""

    def __init__(self) -> None:
        self.reason: Optional[str] = None
        self.count = 0
        self._old = None

    def __enter__(self) -> "Interrupt":
        self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        self.reason = "interrupted (SIGINT)"
        self.count += 1

    def __call__(self) -> Optional[str]:
        return self.reason

    def __exit__(self, *exc) -> None:
        signal.signal(signal.SIGINT, self._old)


def stderr_log(quiet: bool):
    def log(s: str) -> None:
        if not quiet:
            print(f"offboard: {s}", file=sys.stderr, flush=True)
    return log


def run_flight(fcfg, url: str, duration: Optional[float], out: Optional[str], as_json: bool,
                title: str, extra: Optional[dict] = None, quiet: bool = False, backend: str = "pymavlink",
                vehicle: Optional[tuple[subprocess.Popen, Path]] = None, post: Optional[Callable] = None) -> int:
    """Fly, then (``vehicle``: the bundled vehicle and its ``vehicle.jsonl``) wait until that
    vehicle is down or holding, stop it, and write the summary; its end goes in as
    ``vehicle_end``. ``post(result, figures)``: called after the flight, before the summary is
    written and printed; may add keys to ``figures``.

    ``accepted`` is the acceptance bounds and an end in "landed" or "holding". A SIGINT
    (exit 130, ``interrupted`` true) during the flight ends it in the failsafe
    (``exit_reason`` "interrupted (SIGINT); vehicle in LAND"), never accepted, whatever the
    vehicle did after it; one that comes after the flight ended leaves its "landed"."""
    from offboard.mavlink import link as L
    from offboard.flight.run import FlightSetupError, fly

    if backend == "mavsdk":
        if fcfg.link.key_file:
            raise usage_error("link.key_file: MAVLink 2 signing is implemented for --backend pymavlink only")
        from offboard.flight.mavsdk_backend import fly  # noqa: F811 - the same signature over MAVSDK

    if duration is not None and not duration > 0:
        raise usage_error(f"--duration: must be > 0, got {duration}")
    try:
        L.parse_url(url)
    except L.LinkUrlError as exc:
        raise usage_error(str(exc)) from None
    with Interrupt() as intr:
        try:
            tlog = {"tlog_path": Path(out) / "flight.tlog"} if (out and backend == "pymavlink") else {}
            res = fly(fcfg, url, duration_s=duration, interrupt=intr, log=stderr_log(quiet),
                      progress_s=None if (quiet or as_json) else PROGRESS_S, **tlog)
        except FlightSetupError as exc:
            raise usage_error(str(exc)) from None
        down = None
        if vehicle is not None:  # the controller is done; the vehicle gets to land before it stops
            from offboard.flight.procs import wait_vehicle_down

            down = wait_vehicle_down(vehicle[1], res.flavour, give_up=lambda: intr.count > 1)
            stop_vehicle(vehicle[0])
            stderr_log(quiet)(f"vehicle: {down['end']}")
        # inside: a further Ctrl-C while the outputs are written is counted, not raised (they are
        # bounded, and the summary is always written)
        return _summarize(res, fcfg, intr, down, extra, out, title, as_json, backend, post)


def _summarize(res, fcfg, intr: Interrupt, down: Optional[dict], extra: Optional[dict], out: Optional[str],
               title: str, as_json: bool, backend: str, post: Optional[Callable] = None) -> int:
    """The summary (figures, loop, modes, end) written and printed; the exit code."""
    from offboard.flight.run import accepted

    fig = dict(res.figures)
    fig["wall_s"] = res.wall_s
    fig["real_time_factor"] = (fig["sim_s"] / res.wall_s) if res.wall_s > 0 and fig.get("sim_s") else None
    fig["loop"] = res.loop
    fig["mode_changes"] = res.mode_changes
    fig["phases"] = res.phases
    fig["flavour"] = res.flavour
    fig["output"] = fcfg.base.controller.output
    fig["exit_reason"] = res.reason
    fig["backend"] = backend
    fig["interrupted"] = intr.reason is not None
    fig["accepted"] = accepted(res.figures, fcfg.base, res.reason)
    if down is not None:
        fig["vehicle_end"] = down
    if extra:
        fig.update(extra)
    if post is not None:
        post(res, fig)
    if out:
        fig["files"] = write_outputs(res, Path(out), title)
        if (Path(out) / "flight.tlog").exists():
            fig["files"].append(str(Path(out) / "flight.tlog"))
        Path(out, "summary.json").write_text(json.dumps(fig, indent=2, default=float) + "\n")
    if as_json:
        print(json.dumps(fig, default=float))
    else:
        _print(fig)
    if out:
        wrote(Path(out))
    if res.exit_code != 0:
        print(f"offboard: failsafe: {res.reason}", file=sys.stderr)
    if intr.reason:
        return EXIT_INTERRUPTED
    return EXIT_OK if fig["accepted"] and res.exit_code == 0 else EXIT_FAILED


def write_outputs(res, out_dir: Path, title: str) -> list[str]:
    """flight.csv (every cycle) and the plots (takeoff + fly cycles)."""
    from offboard.flight.logio import write_csv

    out_dir.mkdir(parents=True, exist_ok=True)
    write_csv(out_dir / "flight.csv", res.columns)
    written = [str(out_dir / "flight.csv")]
    try:
        from offboard.lab.plots import write_plots

        from offboard.lab.plots import flight_rows

        sub = flight_rows(res.columns)
        if len(sub["t"]):
            written += [str(p) for p in write_plots(sub, out_dir, title)]
    except RuntimeError as exc:
        written.append(f"(no plots: {exc})")
    return written


def _print(fig: dict) -> None:

    if fig.get("sim_s") is not None and "pos_rmse_m" in fig:
        print_summary(fig)
    lp = fig["loop"]
    print(f"  {'loop rate':<32} {fmt(lp['rate_hz'])} Hz, {lp['cycles']} cycles, {lp.get('scheduling', '?')}")
    print(f"  {'period jitter p50/p99/max':<32} {fmt(lp['jitter_p50_ms'])} / {fmt(lp['jitter_p99_ms'])} / "
          f"{fmt(lp['jitter_max_ms'])} ms")
    print(f"  {'missed deadlines':<32} {lp['missed_deadlines']}")
    print(f"  {'latency p50/p99 (rx -> tx)':<32} {fmt(lp['latency_p50_ms'])} / {fmt(lp['latency_p99_ms'])} ms")
    rates = ", ".join(f"{k} {v:.0f}" for k, v in lp["rx_rates_hz"].items())
    print(f"  {'telemetry rates [Hz]':<32} {rates}")
    print(f"  {'modes':<32} " + " -> ".join(m["mode"] for m in fig["mode_changes"]))
    print(f"  {'result':<32} {fig['exit_reason']}")
    if fig.get("vehicle_end"):
        print(f"  {'vehicle end':<32} {fig['vehicle_end']['end']}")


def zenoh_overrides(endpoint: Optional[str]) -> list[str]:
    """``--zenoh ENDPOINT``: the bus on, as a client of that endpoint (offboard.bus.zenoh_bus)."""
    if not endpoint:
        return []
    return ["bus.enabled=true", f"bus.endpoints.connect={json.dumps([endpoint])}"]


def check_bus(fcfg, backend: str) -> None:
    if fcfg.bus.enabled and backend != "pymavlink":
        raise usage_error("bus.enabled: the Zenoh bus runs with --backend pymavlink only")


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
    return [f"link.key_file={json.dumps(str(path))}"]


def cmd_fly(args) -> int:

    out_dir(args.out)
    rt_sets = [] if args.realtime is None else [f"controller.realtime_priority={args.realtime}"]
    fcfg = load_flight(args.config, args.overrides + zenoh_overrides(args.zenoh) + key_overrides(args) + rt_sets)
    check_bus(fcfg, args.backend)
    return run_flight(fcfg, args.url, args.duration, args.out, args.json, f"({Path(args.config).name})",
                       backend=args.backend)


# --- demo ------------------------------------------------------------------------------------


def vehicle_command(port: int, autopilot: str, config: str, log_dir: Optional[Path] = None,
                    extra: tuple[str, ...] = ()) -> list[str]:
    """The bundled vehicle's command line (``python -m sim_bridge``), sending to our port."""
    cmd = [sys.executable, "-m", "sim_bridge", "--autopilot", autopilot, "--url", f"udpout:127.0.0.1:{port}",
           "--config", config]
    for s in DEMO_VEHICLE_SETS:
        cmd += ["--set", s]
    if log_dir is not None:
        cmd += ["--log-dir", str(log_dir)]
    return cmd + list(extra)


def start_vehicle(cmd: list[str], timeout_s: float = READY_TIMEOUT_S) -> tuple[subprocess.Popen, dict]:
    """Start it in a session of its own (offboard.flight.procs: a Ctrl-C reaches this process, which
    lands it before stopping it) and wait for its ``READY {json}`` line; RuntimeError if it
    does not come. Whatever interrupts the wait stops it."""
    from offboard.flight.procs import popen_own_group

    proc = popen_own_group(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                err = (proc.stderr.read() or "").strip().splitlines()
                raise RuntimeError(f"bundled vehicle exited ({proc.returncode}): {err[-1] if err else 'no message'}")
            r, _, _ = select.select([proc.stdout], [], [], 0.1)
            if not r:
                continue
            buf = proc.stdout.readline().strip()
            if buf.startswith("READY"):
                try:
                    info = json.loads(buf[len("READY"):].strip() or "{}")
                except ValueError:
                    info = {}
                return proc, info
        raise RuntimeError(f"bundled vehicle not READY within {timeout_s:g} s")
    except BaseException:
        stop_vehicle(proc)
        raise


def stop_vehicle(proc: subprocess.Popen) -> None:
    """SIGTERM, SIGKILL after 3 s (it stops at once: it has no flight of its own to end)."""
    from offboard.flight.procs import stop

    stop(proc)


def realtime_priorities(choice: str, log, processes: int = 2) -> tuple[int, int]:
    """``--realtime auto|off|PRIO`` of demo and fleet -> (controller, vehicle) SCHED_FIFO priorities.

    ``auto`` (their default) asks for real time where this process may have it and says so
    where it may not, and only when each of the ``processes`` real-time loops can have a CPU
    of its own: beyond that the kernel's real-time throttling (``sched_rt_runtime_us``, 95 %
    of each CPU) stops them all at once, for tens to hundreds of milliseconds (three vehicles
    and three controllers on two CPUs: stalls of 0.45-0.6 s, telemetry stale in 3 of 4
    fleets; with normal scheduling 6-20 missed deadlines of 2800 and all landed).
    ``PRIO`` asks for it (vehicle at PRIO - 10, at least 1) and fails with one line if not
    permitted; ``off``: normal scheduling."""
    from offboard.flight import rt

    if choice == "off":
        return 0, 0
    if choice == "auto":
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        if processes > cpus:
            log(f"note: normal scheduling: {processes} real-time loops would share {cpus} CPUs, and the "
                "kernel's real-time throttling would stall them all (--realtime PRIO insists)")
            return 0, 0
        if rt.permitted(rt.AUTO_CONTROLLER_PRIORITY):
            return rt.AUTO_CONTROLLER_PRIORITY, rt.AUTO_VEHICLE_PRIORITY
        log("note: real-time scheduling not permitted here (needs root, CAP_SYS_NICE or an rtprio limit); "
            "loop timing depends on the machine's load (--realtime off silences this)")
        return 0, 0
    try:
        prio = int(choice)
    except ValueError:
        prio = -1
    if not 1 <= prio <= rt.PRIORITY_MAX:
        raise usage_error(f"--realtime {choice!r}: expected auto, off or a priority 1..{rt.PRIORITY_MAX}")
    try:
        rt.require(prio, "--realtime")
    except rt.RealtimeError as exc:
        raise usage_error(str(exc)) from None
    return prio, max(1, prio - 10)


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
    overrides = [f"controller.output={args.output}", f"controller.rate_hz={DEMO_RATE_HZ[args.output]:g}"]
    overrides += args.overrides + zenoh_overrides(args.zenoh) + key_overrides(args)
    if args.autopilot == "ardupilot":  # the bundled ArduPilot ships with bit 3 clear, as ArduCopter
        overrides.append("mission.set_guid_options=true")
    fcfg = load_flight(args.config, overrides)
    vehicle_sets = demo_vehicle_sets(args.overrides, stderr_log(args.json))
    if not any(o.split("=", 1)[0].strip() == "controller.rate_hz" for o in args.overrides):
        preset_hz = load_flight(args.config, []).base.controller.rate_hz
        if preset_hz != fcfg.base.controller.rate_hz:
            stderr_log(args.json)(f"note: the demo flies --output {args.output} at {fcfg.base.controller.rate_hz:g} Hz, "
                            f"not the preset's controller.rate_hz {preset_hz:g} Hz (--set controller.rate_hz=HZ "
                            f"chooses)")
    check_bus(fcfg, args.backend)
    ctrl_prio, veh_prio = realtime_priorities(args.realtime, stderr_log(args.json))
    if ctrl_prio:
        fcfg = load_flight(args.config, overrides + [f"controller.realtime_priority={ctrl_prio}"])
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
        key = o.split("=", 1)[0].strip()
        if key.split(".", 1)[0] in VEHICLE_SIDE_SECTIONS:
            extra += ("--set", o)
            log(f"--set {key}: applied to the controller's model and to the bundled vehicle")
    return extra


def add_realtime_arg(p) -> None:
    p.add_argument("--realtime", default="auto", metavar="auto|off|PRIO",
                   help="SCHED_FIFO for the loop threads: auto (default: where permitted, controller 20, "
                        "vehicle 10), off, or the controller's priority 1..99 (vehicle 10 below)")


def add_subcommands(sub) -> None:
    """Add `fly` and `demo` to the `offboard` subparsers."""

    f = sub.add_parser("fly", help="fly a MAVLink vehicle (PX4/ArduPilot SITL, real, or bundled)")
    f.add_argument("--url", required=True, help="link, e.g. udpin://0.0.0.0:14540 (pymavlink spellings too)")
    add_config_args(f)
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

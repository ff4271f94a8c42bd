"""``sim-vehicle`` / ``python -m sim_bridge``: the bundled vehicle on a MAVLink UDP link.

    sim-vehicle [--config FILE] [--set KEY=VALUE ...] [--url URL] [--autopilot px4|ardupilot]
                [--firmware VERSION] [--sysid N] [--compid N] [--speed K] [--log-dir DIR]
                [--duration S] [--home LAT,LON,ALT] [--key-file PATH [--require-signing]]
                [--fault SPEC ...]
    sim-vehicle --physics-for ardupilot [--port P] [--config FILE] [--set KEY=VALUE ...]
                [--log-dir DIR] [--duration S] [--print-parm]

``--physics-for ardupilot``: no MAVLink face and no emulated autopilot; the plant is the
physics of ArduPilot's own SITL firmware (``arducopter --model JSON:127.0.0.1``), in lockstep
over its JSON interface on UDP 127.0.0.1:P (default 9002, +10 per SITL instance):
``sim_bridge.faces.ardupilot_json``, docs/ardupilot-physics.md. ``--print-parm`` prints the
ArduCopter parameter file derived for the config's vehicle instead.

``--firmware`` (ArduPilot only) picks the ArduCopter version emulated: default 4.7.0-dev
(the SITL in ../shared/sitl); ``4.0.7`` (any 4.0.x) has no GUID_OPTIONS parameter (the
thrust of SET_ATTITUDE_TARGET is always a climb rate), answers COMMAND_ACK to 0/0, refuses
SET_MESSAGE_INTERVAL for ATTITUDE_QUATERNION (FAILED) and reports 4.0.7 in AUTOPILOT_VERSION
(``sim_bridge.autopilots.ardupilot.Firmware``).

Once the socket is open it prints one line on stdout::

    READY {"url": "udpout:127.0.0.1:14540", "local": "127.0.0.1:40123", "sysid": 1, "compid": 1,
           "autopilot": "px4", "speed": 1.0, "physics_rate_hz": 1000.0}

Exit status: 0 after SIGINT/SIGTERM or ``--duration``; 2 for a bad config, URL or flag
(one line on stderr); 1 if the physics diverges.

The loop owns time: a fixed physics step on absolute deadlines ``wall0 + t_sim / K``
(monotonic clock); it waits in ``select`` on the socket so commands are answered at once.
When it falls more than 0.25 s (wall) behind, it re-anchors instead of racing to catch up
and logs an ``overrun`` event; timestamps stay on the simulated clock either way.
"""

from __future__ import annotations

import argparse
import json
import math
import select
import signal
import sys
import time
from pathlib import Path
from typing import Optional

from offboard.config import ConfigError, load_config
from offboard.process.quiet_gc import QuietGC

WAKE_S = 0.004  # longest the physics waits between catch-up bursts [s of wall time]

DEFAULT_URL = "udpout:127.0.0.1:14540"  # PX4 SITL's offboard link (docs/autopilots.md)
TRUTH_LOG_RATE_HZ = 50.0


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, no usage dump
        raise _UsageError(message)


def _default_config() -> Path:
    here = Path(__file__).resolve().parent
    for cand in (here.parent / "config" / "default.yaml", here / "config" / "default.yaml"):
        if cand.is_file():
            return cand
    return here.parent / "config" / "default.yaml"


def _parse_home(text: str):
    from sim_bridge.faces.mavlink_face import Home
    parts = text.split(",")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise _UsageError(f"--home {text!r}: expected LAT,LON,ALT (degrees, degrees, metres AMSL)") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
        raise _UsageError(f"--home {text!r}: latitude/longitude out of range")
    return Home(lat, lon, alt)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="sim-vehicle", description="The bundled simulated vehicle behind a MAVLink face.")
    p.add_argument("--config", default=None, help="preset YAML (default: config/default.yaml)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one config key")
    p.add_argument("--url", default=DEFAULT_URL, help=f"link (default {DEFAULT_URL}); udpout:// or udpin://")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4",
                   help="which autopilot the vehicle acts as: modes, parameters, messages (default %(default)s)")
    p.add_argument("--firmware", default=None, metavar="VERSION",
                   help="ArduPilot only: the ArduCopter version to emulate, 4.7.0-dev (default) or 4.0.7 "
                        "(no GUID_OPTIONS, thrust always a climb rate, COMMAND_ACK to 0/0, no ATTITUDE_QUATERNION)")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default %(default)s)")
    p.add_argument("--compid", type=int, default=1, help="MAVLink component id (default %(default)s)")
    p.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second")
    p.add_argument("--log-dir", default=None, help="write vehicle.jsonl and vehicle.tlog here")
    p.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")
    p.add_argument("--zenoh", default=None, metavar="ENDPOINT", help="publish ground truth on Zenoh (sim_bridge.faces.bus_truth)")
    p.add_argument("--zenoh-namespace", default=None, metavar="NS", help="its key prefix (default sim/<sysid>)")
    p.add_argument("--home", default=None, help="LAT,LON,ALT of the local origin (default PX4 SITL's)")
    p.add_argument("--key-file", default=None, metavar="PATH",
                   help="MAVLink 2 signing key (64 hex digits or 32 raw bytes, mode 600): sign everything sent")
    p.add_argument("--require-signing", action="store_true",
                   help="with --key-file: drop (and count) unsigned, badly signed and replayed frames")
    p.add_argument("--realtime", type=int, default=0, metavar="PRIO",
                   help="run the physics thread at Linux SCHED_FIFO priority PRIO (1..99; default 0: normal)")
    p.add_argument("--physics-for", choices=("ardupilot",), default=None,
                   help="be the physics of ArduPilot's SITL (--model JSON) instead of a MAVLink vehicle")
    p.add_argument("--port", type=int, default=None,
                   help="with --physics-for: UDP port for the servo packets (default 9002; +10 per SITL -I)")
    p.add_argument("--print-parm", action="store_true",
                   help="with --physics-for: print the firmware parameter file for this vehicle and exit")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault at simulated time T: reboot@T (boot clock and mode reset), "
                        "motor=I:SCALE@T (rotor I, 0..3, max speed times SCALE)")
    return p


def _parse_faults(specs: list[str]):
    from sim_bridge.autopilots.vehicle import Fault
    out = []
    for spec in specs:
        what, at, t_text = spec.partition("@")
        try:
            t = float(t_text)
        except ValueError:
            t = math.nan
        if not at or not (math.isfinite(t) and t >= 0.0):
            raise _UsageError(f"--fault {spec!r}: expected reboot@T or motor=I:SCALE@T with T >= 0 (simulated s)")
        if what == "reboot":
            out.append(Fault("reboot", t))
            continue
        kind, eq, arg = what.partition("=")
        idx, colon, scale_text = arg.partition(":")
        try:
            i, scale = int(idx), float(scale_text)
        except ValueError:
            i, scale = -1, math.nan
        if kind != "motor" or not eq or not colon or not 0 <= i <= 3 or not (math.isfinite(scale) and 0.0 <= scale <= 1.0):
            raise _UsageError(f"--fault {spec!r}: expected reboot@T or motor=I:SCALE@T (I in 0..3, SCALE in 0..1)")
        out.append(Fault("motor", t, i, scale))
    return out


def _check_physics_for(args) -> None:
    if args.print_parm and not args.physics_for:
        raise _UsageError("--print-parm goes with --physics-for ardupilot")
    if args.port is not None and not args.physics_for:
        raise _UsageError("--port goes with --physics-for ardupilot (the MAVLink side takes --url)")
    if not args.physics_for:
        return
    if args.port is not None and not 1 <= args.port <= 65535:
        raise _UsageError(f"--port {args.port}: must be in 1..65535")
    for flag, given in (("--fault", args.fault), ("--zenoh", args.zenoh), ("--key-file", args.key_file),
                        ("--firmware", args.firmware), ("--home", args.home), ("--realtime", args.realtime),
                        ("--url", args.url != DEFAULT_URL), ("--autopilot", args.autopilot != "px4"),
                        ("--speed", args.speed != 1.0)):
        if given:
            raise _UsageError(f"--physics-for ardupilot: {flag} is not offered (the firmware has the MAVLink "
                              f"side and sets the pace; its --home sets the origin)")


def main(argv: Optional[list[str]] = None) -> int:
    from offboard.process.children import exit_with_parent

    exit_with_parent()  # started by demo, fleet or faults in a session of its own: not outliving it
    try:
        args = build_parser().parse_args(argv)
        if not 1 <= args.sysid <= 255 or not 1 <= args.compid <= 255:
            raise _UsageError("--sysid and --compid must be in 1..255")
        if args.realtime:
            from offboard.process.rt import RealtimeError, require
            try:
                require(args.realtime, "--realtime")
            except RealtimeError as exc:
                raise _UsageError(str(exc)) from None
        if not (math.isfinite(args.speed) and 0.01 <= args.speed <= 1000.0):
            raise _UsageError(f"--speed {args.speed}: must be in 0.01..1000")
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0.0):
            raise _UsageError(f"--duration {args.duration}: must be > 0")
        home = _parse_home(args.home) if args.home else None
        if args.firmware is not None:
            if args.autopilot != "ardupilot":
                raise _UsageError("--firmware is an ArduPilot option (--autopilot ardupilot)")
            from sim_bridge.autopilots.ardupilot_fw import Firmware
            try:
                Firmware.parse(args.firmware)
            except ValueError as exc:
                raise _UsageError(f"--firmware: {exc}") from None
        faults = _parse_faults(args.fault)
        _check_physics_for(args)
        key = None
        if args.require_signing and not args.key_file:
            raise _UsageError("--require-signing needs --key-file")
        if args.key_file:
            from offboard.mavlink.signing import SigningError, load_key
            try:
                key = load_key(args.key_file)
            except SigningError as exc:
                raise _UsageError(str(exc)) from None
        cfg = load_config(args.config or _default_config(), args.set)
    except _UsageError as exc:
        print(f"sim-vehicle: error: {exc}", file=sys.stderr)
        return 2
    except ConfigError as exc:
        print(f"sim-vehicle: error: {exc}", file=sys.stderr)
        return 2
    if args.physics_for:
        from offboard.config import config_to_dict
        from sim_bridge.faces.ardupilot_json import DEFAULT_PORT, PARM_HEADER, firmware_params, format_parm, serve
        if args.print_parm:
            config = args.config or "config/default.yaml"
            print(format_parm(firmware_params(cfg.vehicle, cfg.gravity_m_s2),
                              PARM_HEADER.format(name=cfg.vehicle.name, config=config)), end="")
            return 0
        return serve(cfg, DEFAULT_PORT if args.port is None else args.port, args.log_dir, args.duration,
                     config_to_dict(cfg))
    from sim_bridge.faces.mavlink_face import FaceError, Home, MavlinkFace, TlogWriter
    from sim_bridge.autopilots.vehicle import SimVehicle

    vehicle = SimVehicle(cfg, args.autopilot, args.sysid, args.compid, firmware=args.firmware)
    vehicle.faults = faults
    jsonl = tlog_f = None
    epoch = time.time()
    if args.log_dir:
        d = Path(args.log_dir)
        try:
            d.mkdir(parents=True, exist_ok=True)
            jsonl = open(d / "vehicle.jsonl", "w", encoding="utf-8")
            tlog_f = open(d / "vehicle.tlog", "wb")
        except OSError as exc:
            print(f"sim-vehicle: error: --log-dir {args.log_dir}: {exc.strerror or exc}", file=sys.stderr)
            return 2

    truth_bus = None
    if args.zenoh:  # ground truth on the bus: the records vehicle.jsonl gets
        from offboard.bus.zenoh_bus import BusError
        from sim_bridge.faces.bus_truth import TruthBus
        try:
            truth_bus = TruthBus(args.zenoh, args.zenoh_namespace or f"sim/{args.sysid}", vehicle)
        except BusError as exc:
            print(f"sim-vehicle: error: --zenoh: {exc}", file=sys.stderr)
            return 2

    def log(obj) -> None:
        if jsonl is not None:
            jsonl.write(json.dumps(obj, allow_nan=True) + "\n")
        if truth_bus is not None:
            truth_bus.offer(obj)

    def on_event(e) -> None:
        log({"type": "event", "t": e.t_s, "kind": e.kind, "text": e.text, "data": e.data})

    try:
        face = MavlinkFace(vehicle, args.url, home or Home(), TlogWriter(tlog_f, epoch) if tlog_f else None, on_event,
                           signing_key=None if key is None else key.secret, require_signing=args.require_signing,
                           wall_clock=time.time)
    except FaceError as exc:
        print(f"sim-vehicle: error: {exc}", file=sys.stderr)
        if truth_bus is not None:
            truth_bus.close()
        return 2

    if face.kind == "udpin" and face.local_addr[0] == "0.0.0.0" and not args.require_signing:
        print(f"sim-vehicle: warning: listening on every interface ({args.url}) without --require-signing: "
              f"anyone who can reach the port can arm and fly it", file=sys.stderr)
    stop = {"sig": None}

    def _stop(signum, _frame) -> None:
        stop["sig"] = signum

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    ready = {"url": args.url, "local": f"{face.local_addr[0]}:{face.local_addr[1]}", "sysid": args.sysid,
             "compid": args.compid, "autopilot": args.autopilot,
             "firmware": str(getattr(vehicle.ap, "firmware", "")) or None, "speed": args.speed,
             "physics_rate_hz": cfg.sim.physics_rate_hz,
             "scheduling": f"SCHED_FIFO {args.realtime}" if args.realtime else "SCHED_OTHER",
             "signing": None if key is None else {"key": key.fingerprint, "required": args.require_signing}}
    from offboard.config import config_to_dict
    log({"type": "start", "wall_epoch_s": epoch, **ready, "config": config_to_dict(cfg)})
    print("READY " + json.dumps(ready), flush=True)
    rc = 0
    try:
        from offboard.process.rt import realtime
        with realtime(args.realtime, "--realtime"):  # the physics thread only (offboard.process.rt)
            rc = _run(vehicle, face, args.speed, args.duration, log, stop)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        ap = vehicle.ap
        log({"type": "end", "t": vehicle.t, "counters": ap.counters, "accepted": ap.accepted,
             "sent": face.sent, "received": face.received, "bad": face.bad, "signing": face.signing_counters()})
        face.close()
        if truth_bus is not None:
            truth_bus.close()
        for f in (jsonl, tlog_f):
            if f is not None:
                f.close()
    return rc


def _run(vehicle, face, speed: float, duration: Optional[float], log, stop) -> int:
    """Physics on absolute deadlines; the garbage collector runs only in the slack (QuietGC)."""
    with QuietGC(min_slack_s=0.0003) as quiet_gc:  # 1 kHz steps: collect in short gaps
        return _run_steps(vehicle, face, speed, duration, log, stop, quiet_gc)


def _run_steps(vehicle, face, speed: float, duration: Optional[float], log, stop, quiet_gc) -> int:
    dt = vehicle.dt
    log_every = max(1, int(round(1.0 / (TRUTH_LOG_RATE_HZ * dt))))
    wall0 = time.monotonic()
    sim0 = vehicle.t
    face.tick(vehicle.t)
    while stop["sig"] is None:
        if duration is not None and vehicle.t >= duration - 0.5 * dt:
            return 0
        target = sim0 + (time.monotonic() - wall0) * speed
        while vehicle.t + 0.5 * dt <= target and stop["sig"] is None:
            face.poll(vehicle.t)
            vehicle.step()
            if vehicle.events or vehicle.ap.events:
                face.events(vehicle.t, vehicle.drain_events())
            face.tick(vehicle.t)
            if vehicle.k % log_every == 0:
                _log_truth(vehicle, log)
                if not vehicle.finite():
                    log({"type": "event", "t": vehicle.t, "kind": "diverged", "text": "physics not finite", "data": {}})
                    print(f"sim-vehicle: error: physics diverged at t = {vehicle.t:.3f} s", file=sys.stderr)
                    return 1
            if duration is not None and vehicle.t >= duration - 0.5 * dt:
                return 0
        now = time.monotonic()
        lag = (target - vehicle.t) / speed  # wall seconds behind
        if lag > 0.25:
            log({"type": "event", "t": vehicle.t, "kind": "overrun", "text": f"{lag:.3f} s behind; re-anchored",
                 "data": {"lag_s": lag}})
            wall0, sim0 = now, vehicle.t
        # Wake at most every WAKE_S of wall time (incoming packets wake us at once): a
        # thousand short sleeps a second stall the other processes on this kind of sandbox
        # by tens of milliseconds; the physics catches up in the burst, on its own clock.
        timeout = max(wall0 + (vehicle.t + dt - sim0) / speed - now, WAKE_S)
        quiet_gc.idle(timeout)
        timeout = max(wall0 + (vehicle.t + dt - sim0) / speed - time.monotonic(), WAKE_S - (time.monotonic() - now))
        if timeout > 0.0:
            try:
                select.select([face.fileno()], [], [], timeout)
            except InterruptedError:
                pass
        face.poll(vehicle.t)
    return 0


def _log_truth(vehicle, log) -> None:
    x = vehicle.plant.x
    ap = vehicle.ap
    act = vehicle.actuation
    log({"type": "truth", "t": vehicle.t, "k": vehicle.k, "pos": x[0:3], "vel": x[3:6], "q": x[6:10],
         "rate": x[10:13], "rotor": x[13:17], "thrust_n": act.thrust_n, "torque_nm": [float(c) for c in act.torque_frd_nm],
         "armed": ap.armed, "mode": ap.mode, "on_ground": vehicle.plant.on_ground})

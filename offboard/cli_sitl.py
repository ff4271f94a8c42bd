"""``offboard demo --autopilot ardupilot-sitl``: the demo against the real ArduCopter SITL.

Instead of the bundled vehicle, start ArduPilot's own firmware (``offboard.sitl``), wait
until it can arm in GUIDED (``offboard.sitl_ready``, bounded), fly the demo from the ground
through the same ``fly`` path as ``offboard fly`` with ``config/ardupilot-sitl.yaml`` unless
``--config`` is given, stop the SITL, and write the usual outputs plus the SITL's own folder
(its console log, ``logs/`` with the dataflash ``.BIN``, ``eeprom.bin``) to ``OUT/sitl/``.
The exit code is the flight's (0 only if it landed and met the acceptance bounds).
"""

from __future__ import annotations

import sys
from pathlib import Path

SITL_CONFIG = "config/ardupilot-sitl.yaml"
SITL_DEMO_RATE_HZ = {"rates": 100.0, "attitude": 100.0, "position": 100.0}


def cmd_demo_sitl(args) -> int:
    from offboard import sitl as S
    from offboard.cli_fly import (EXIT_FAILED, _check_bus, _load, _log, _run_flight, _usage, realtime_priorities,
                                  zenoh_overrides)
    from offboard.sitl_ready import DEFAULT_TIMEOUT_S, NotReady, wait_ardupilot_ready

    if args.backend != "pymavlink":
        raise _usage("--autopilot ardupilot-sitl: --backend pymavlink only (MAVSDK's flight modes are PX4's)")
    if args.output not in SITL_DEMO_RATE_HZ:
        raise _usage(f"--autopilot ardupilot-sitl: --output {args.output} is not offered "
                     f"(ArduCopter ignores SET_ACTUATOR_CONTROL_TARGET; use rates, attitude or position)")
    if args.key_file:
        raise _usage("--autopilot ardupilot-sitl: --key-file is not offered (the SITL has no signing key set up)")
    try:
        found = S.find_binary("ardupilot", args.sitl_binary)
    except S.SitlNotFound as exc:
        raise _usage(str(exc)) from None
    config = args.config or SITL_CONFIG
    overrides = [f"controller.output={args.output}", f"controller.rate_hz={SITL_DEMO_RATE_HZ[args.output]:g}"]
    overrides += args.overrides + zenoh_overrides(args.zenoh)
    fcfg = _load(config, overrides)
    _check_bus(fcfg, args.backend)
    log = _log(args.json)
    ctrl_prio, veh_prio = realtime_priorities(args.realtime, log)
    if ctrl_prio:
        fcfg = _load(config, overrides + [f"controller.realtime_priority={ctrl_prio}"])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    timeout_s = DEFAULT_TIMEOUT_S
    sitl = S.ArduPilotSitl(S.ArduPilotSitlConfig(found.path))
    try:
        try:
            proc = sitl.start()
        except S.SitlError as exc:
            print(f"offboard: error: {exc}", file=sys.stderr)
            return EXIT_FAILED
        log(f"ArduPilot SITL {found.path} started: instance {proc.instance}, pid {proc.pid}, "
            f"MAVLink to {proc.url}, folder {proc.folder}")
        if veh_prio:  # as the bundled vehicle: the autopilot below the controller, above the rest
            from offboard.rt import set_process_fifo

            ok = set_process_fifo(proc.pid, veh_prio)
            log(f"SITL at SCHED_FIFO {veh_prio}" if ok else "note: the SITL keeps normal scheduling (not permitted)")
        log(f"waiting up to {timeout_s:g} s until it can arm in GUIDED (GPS fix, EKF using GPS, pre-arm checks)")
        try:
            ready = wait_ardupilot_ready(proc.url, timeout_s, log=log)
        except NotReady as exc:
            print(f"offboard: error: {exc}", file=sys.stderr)
            return EXIT_FAILED
        log(f"ready to arm after {ready.ready_s:.1f} s (GPS fix at {ready.gps_fix_s:.1f} s, "
            f"EKF origin at {_s(ready.ekf_origin_text_s)}, EKF using GPS at {_s(ready.using_gps_text_s)})")
        extra = {"autopilot": "ardupilot-sitl",
                 "sitl": {**proc.as_dict(), "log_dir": str(out / "sitl"), "readiness": ready.as_dict()}}
        return _run_flight(fcfg, proc.url, args.duration, str(out), args.json,
                           f"(demo, ardupilot-sitl, {args.output})", extra=extra)
    finally:
        sitl.stop()
        proc = sitl.process  # also when it failed to start: its console log says why
        if proc is not None:
            try:
                dst = proc.copy_to(out / "sitl")
                log(f"SITL stopped (exit {proc.exit_code}); its folder copied to {dst}")
            except OSError as exc:
                print(f"offboard: warning: could not copy the SITL folder {proc.folder}: {exc}", file=sys.stderr)
            else:
                proc.remove_folder()


def _s(v) -> str:
    return "-" if v is None else f"{v:.1f} s"

"""``offboard demo --autopilot ardupilot-sitl`` and ``--autopilot px4-sitl``: the demo against
the real ArduCopter or PX4 SITL.

Instead of the bundled vehicle, start ArduPilot's own firmware (``offboard.lab.sitl``), wait
until it can arm in GUIDED (``offboard.lab.sitl_ready``, bounded), fly the demo from the ground
through the same ``fly`` path as ``offboard fly`` with ``config/ardupilot-sitl.yaml`` unless
``--config`` is given, stop the SITL, and write the usual outputs plus the SITL's own folder
(its console log, ``logs/`` with the dataflash ``.BIN``, ``eeprom.bin``) to ``OUT/sitl/``.
The exit code is the flight's (0 only if it landed and met the acceptance bounds).

``--physics bundled`` puts the bundled model of the config (default
``config/ardupilot-json.yaml``: the paper's vehicle) behind the same firmware:
``sim-vehicle --physics-for ardupilot`` on UDP 9002 + 10 N as its JSON physics, in lockstep,
ArduCopter parameters derived for the model (``OUT/ardupilot-physics.parm``), the ground
truth in ``OUT/physics/physics.jsonl`` and, in the summary, ``physics`` with the lockstep
counters and the truth against the firmware's estimate (docs/ardupilot-physics.md).

``--autopilot px4-sitl`` does the same with PX4's own firmware (SIH physics, airframe 10040):
a fresh temporary folder and a free instance number, the test rig's estimator tuning for
SIH's sensor noise set first (``offboard.lab.sitl_ready.PX4_RIG_PARAMS``), a bounded wait until it can arm
(``offboard.lab.sitl_ready.wait_px4_ready``), the demo with ``config/px4-sih.yaml`` unless
``--config``, and PX4's folder (``px4.log``, ``log/*/*.ulg``, its parameters) copied to
``OUT/sitl/``. Outputs ``rates`` and ``attitude`` (SET_ATTITUDE_TARGET), ``position`` (PX4's
own position control flying the same reference: the baseline), ``torque`` refused by ``fly``
before arming (PX4 1.14 removed SET_ACTUATOR_CONTROL_TARGET); ``--backend mavsdk`` too.
"""

from __future__ import annotations

import sys
from pathlib import Path

SITL_CONFIG = "config/ardupilot-sitl.yaml"
SITL_DEMO_RATE_HZ = {"rates": 100.0, "attitude": 100.0, "position": 100.0}

PX4_SITL_CONFIG = "config/px4-sih.yaml"
PX4_SITL_DEMO_RATE_HZ = {"rates": 100.0, "attitude": 100.0, "position": 100.0, "torque": 100.0}


def _flight_setup(config: str, overrides: list, args):
    """The flight config of a SITL demo (the controller's real-time priority in it when it gets
    one), the log, the priority for the firmware's process and the output folder."""
    from offboard.cli.flight_run import check_bus, load_flight, realtime_priorities, stderr_log, with_realtime_priority

    fcfg = load_flight(config, overrides, args.controller)
    check_bus(fcfg, args.backend)
    log = stderr_log(args.json)
    ctrl_prio, veh_prio = realtime_priorities(args.realtime, log)
    if ctrl_prio:
        fcfg = with_realtime_priority(fcfg, ctrl_prio)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    return fcfg, log, veh_prio, out


def cmd_demo_sitl(args) -> int:
    from offboard.lab import sitl as S
    from offboard.cli.flight_run import usage_error as _usage, zenoh_overrides
    from offboard.lab.sitl_ready import DEFAULT_TIMEOUT_S, wait_ardupilot_ready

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
    bundled = getattr(args, "physics", "sitl") == "bundled"
    speedup = float(getattr(args, "speedup", 1.0))  # checked by cmd_demo
    config = args.config or (BUNDLED_CONFIG if bundled else SITL_CONFIG)
    overrides = [("controller.output", args.output), ("controller.rate_hz", SITL_DEMO_RATE_HZ[args.output])]
    if bundled:  # ArduCopter linearises its throttle (MOT_THST_EXPO): thrust is linear in it, anchored
        # at the hover throttle it reports (and learns); the model's own curve stays the physics'
        overrides += list(BUNDLED_CONTROLLER_OVERRIDES)
    if bundled or speedup != 1.0:  # ticks at rate_hz of the firmware's time, whatever its speed (offboard.flight.pacing)
        overrides.append(("controller.clock", "vehicle"))
    overrides += args.overrides + zenoh_overrides(args.zenoh)
    fcfg, log, veh_prio, out = _flight_setup(config, overrides, args)
    timeout_s = DEFAULT_TIMEOUT_S
    physics = BundledPhysics(config, args.overrides, out, log) if bundled else None
    if physics is not None:
        try:
            sitl_cfg = physics.sitl_config(found.path, fcfg.base, speedup)
        except ValueError as exc:
            raise _usage(str(exc)) from None
    else:  # the firmware's own quad: only the declination of the home (sim_bridge.faces.ardupilot_json)
        from sim_bridge.faces.ardupilot_json import SITL_HOME_DECLINATION_RAD, format_parm

        home_parm = (out / "ardupilot-home.parm").resolve()
        home_parm.write_text(format_parm({"COMPASS_DEC": SITL_HOME_DECLINATION_RAD},
                                         "COMPASS_DEC of the SITL's home, for EKF3's first yaw alignment"))
        sitl_cfg = S.ArduPilotSitlConfig(found.path, speedup=speedup, extra_defaults=(home_parm,))
    sitl = S.ArduPilotSitl(sitl_cfg)

    def ready(proc):
        log(f"waiting up to {timeout_s:g} s until it can arm in GUIDED (GPS fix, EKF using GPS, pre-arm checks)")
        r = wait_ardupilot_ready(proc.url, timeout_s, log=log)
        log(f"ready to arm after {r.ready_s:.1f} s (GPS fix at {r.gps_fix_s:.1f} s, "
            f"EKF origin at {_s(r.ekf_origin_text_s)}, EKF using GPS at {_s(r.using_gps_text_s)})")
        return r

    title = f"(demo, ardupilot-sitl{', bundled physics' if physics else ''}, {args.output})"
    try:
        return _fly_on_sitl(sitl, "ArduPilot", found, ready, fcfg, args, out, log, "ardupilot-sitl", title,
                            veh_prio=veh_prio, on_instance=None if physics is None else physics.start,
                            post=None if physics is None else (lambda res, fig: physics.report(res, fig, fcfg.base)))
    finally:
        if physics is not None:
            physics.stop()


BUNDLED_CONFIG = "config/ardupilot-json.yaml"
BUNDLED_CONTROLLER_OVERRIDES = (("vehicle.thrust_model_factor", 0.0), ("mission.hover_throttle_param", True),
                                ("mission.set_guid_options", True))


class BundledPhysics:
    """``sim-vehicle --physics-for ardupilot`` as the SITL's physics (``--model JSON``): the
    model of the flight's config (with the same ``--set`` overrides), one frame per main-loop
    cycle (SIM_RATE_HZ 400, the model stepped at 400 Hz), ArduCopter parameters derived for it
    (``sim_bridge.faces.ardupilot_json.firmware_params``, written to ``OUT/ardupilot-physics.parm``),
    its ground truth in ``OUT/physics/physics.jsonl``."""

    def __init__(self, config: str, overrides: list, out: Path, log) -> None:
        from offboard.cli.common import resolve_config as _resolve_config

        self.config, self.overrides, self.out, self.log = config, list(overrides), out, log
        self.config_path = str(_resolve_config(config))  # the physics runs from any folder too
        self.proc = None
        self.log_dir = out / "physics"

    def sitl_config(self, binary: Path, cfg, speedup: float = 1.0):
        from offboard.lab import sitl as S
        from sim_bridge.faces.ardupilot_json import PARM_HEADER, firmware_params, format_parm

        parm = (self.out / "ardupilot-physics.parm").resolve()  # the firmware runs in its own folder
        if cfg.vehicle.frame not in ("quad_x", "quad_plus"):
            raise ValueError(f"--physics bundled: vehicle.frame {cfg.vehicle.frame} has no ArduPilot layout here")
        parm.write_text(format_parm(firmware_params(cfg.vehicle, cfg.gravity_m_s2),
                                    PARM_HEADER.format(name=cfg.vehicle.name, config=self.config)))
        return S.ArduPilotSitlConfig(binary, model="JSON:127.0.0.1", extra_defaults=(parm,), start_timeout_s=30.0,
                                     speedup=speedup)

    def start(self, instance: int) -> None:
        import os
        import select
        import subprocess

        from offboard.lab.sitl import SitlError
        port = 9002 + 10 * instance
        sets = ["--set", "sim.physics_rate_hz=400"] + [a for o in self.overrides for a in ("--set", o)]
        cmd = [sys.executable, "-m", "sim_bridge", "--physics-for", "ardupilot", "--config", self.config_path, *sets,
               "--port", str(port), "--log-dir", str(self.log_dir)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        r, _, _ = select.select([self.proc.stdout], [], [], 30.0)
        line = self.proc.stdout.readline() if r else ""
        if not line.startswith("READY "):
            self.stop()
            raise SitlError(f"the bundled physics did not start on UDP {port} (exit {self.proc.returncode})")
        self.log(f"bundled physics (sim-vehicle --physics-for ardupilot) on UDP 127.0.0.1:{port}, "
                 f"pid {self.proc.pid}, truth log {self.log_dir / 'physics.jsonl'}")

    def stop(self) -> None:
        import subprocess

        p = self.proc
        if p is None or p.poll() is not None:
            return
        p.terminate()
        try:
            p.wait(10.0)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5.0)
        if p.stdout is not None:
            p.stdout.close()

    def report(self, res, fig: dict, cfg) -> None:
        """Stop the physics (its log complete), then ``fig["physics"]``: lockstep counters,
        speed, and the truth against the flight's estimate and reference
        (``sim_bridge.faces.ardupilot_json.truth_figures``)."""
        from sim_bridge.faces.ardupilot_json import read_truth_log, truth_figures

        self.stop()
        try:
            truth, end = read_truth_log(self.log_dir / "physics.jsonl")
        except (OSError, ValueError) as exc:
            fig["physics"] = {"kind": "bundled", "error": str(exc)}
            return
        c = res.columns
        att_win = None  # the samples of the flight's att_err_max_settled (offboard.flight._figures)
        if fig.get("att_settle_time_s") is not None and "phase" in c:
            from offboard.flight.mission import PHASE_CODE, Phase

            fly = (c["phase"] == PHASE_CODE[Phase.FLY]) & c["new_state"].astype(bool)
            t_fly = c["t"][fly]
            att_win = fly & (c["t"] >= (t_fly[0] if len(t_fly) else 0.0) + fig["att_settle_time_s"])
        fig["physics"] = {"kind": "bundled", "log": str(self.log_dir / "physics.jsonl"), **end,
                          **truth_figures(truth, c["t_vehicle"], c["t"], c["pos"], c["ref_pos"],
                                          cfg.sim.settle_time_s, c.get("q"), c.get("q_d"), att_win)}


def cmd_demo_px4_sitl(args) -> int:
    from offboard.lab import sitl as S
    from offboard.cli.flight_run import usage_error as _usage, zenoh_overrides
    from offboard.lab.sitl_ready import PX4_RIG_PARAMS, PX4_TIMEOUT_S, wait_px4_ready

    if args.output not in PX4_SITL_DEMO_RATE_HZ:
        raise _usage(f"--autopilot px4-sitl: --output {args.output} is not offered")
    if args.backend == "mavsdk" and args.output not in ("rates", "attitude"):
        raise _usage(f"--backend mavsdk: --output {args.output} is not offered (use rates or attitude)")
    if args.key_file:
        raise _usage("--autopilot px4-sitl: --key-file is not offered (the SITL has no signing key set up)")
    try:
        found = S.find_binary("px4", args.sitl_binary)
    except S.SitlNotFound as exc:
        raise _usage(str(exc)) from None
    config = args.config or PX4_SITL_CONFIG
    overrides = [("controller.output", args.output), ("controller.rate_hz", PX4_SITL_DEMO_RATE_HZ[args.output])]
    overrides += args.overrides + zenoh_overrides(args.zenoh)
    fcfg, log, _, out = _flight_setup(config, overrides, args)
    sitl = S.Px4Sitl(S.Px4SitlConfig(found.path))

    def ready(proc):
        rig = ", ".join(f"{k} {v:g}" for k, v in PX4_RIG_PARAMS.items())
        log(f"setting the rig's estimator tuning for SIH's sensor noise ({rig}); waiting up to "
            f"{PX4_TIMEOUT_S:g} s until it can arm (estimator position, pre-arm checks, STANDBY)")
        r = wait_px4_ready(proc.url, PX4_TIMEOUT_S, params=PX4_RIG_PARAMS, log=log)
        log(f"ready to arm after {r.ready_s:.1f} s (estimator position at {_s(r.estimator_s)}, "
            f"pre-arm checks at {_s(r.prearm_s)})")
        return r

    return _fly_on_sitl(sitl, "PX4", found, ready, fcfg, args, out, log, "px4-sitl",
                        f"(demo, px4-sitl, {args.output})", backend=args.backend)


def _fly_on_sitl(sitl, name: str, found, ready, fcfg, args, out: Path, log, autopilot: str, title: str, *,
                 veh_prio: int = 0, on_instance=None, post=None, backend: str = "pymavlink") -> int:
    """The one demo flow of both firmwares: start ``sitl`` (``on_instance``: called with its
    instance before it boots), give it ``veh_prio`` (SCHED_FIFO, below the controller), wait
    until it can arm (``ready(proc)``, the firmware's readiness wait), fly, stop it and copy its
    folder to ``OUT/sitl``; the flight's exit code (a SITL that does not start or get ready:
    one line, exit 1)."""
    from offboard.cli.common import EXIT_FAILED
    from offboard.cli.flight_run import run_flight
    from offboard.lab import sitl as S
    from offboard.lab.sitl_ready import NotReady

    try:
        try:
            proc = sitl.start() if on_instance is None else sitl.start(on_instance=on_instance)
        except S.SitlError as exc:
            print(f"offboard: error: {exc}", file=sys.stderr)
            return EXIT_FAILED
        log(f"{name} SITL {found.path} started: instance {proc.instance}, pid {proc.pid}, "
            f"MAVLink to {proc.url}, folder {proc.folder}")
        if veh_prio:  # as the bundled vehicle: the autopilot below the controller, above the rest
            from offboard.process.rt import set_process_fifo

            ok = set_process_fifo(proc.pid, veh_prio)
            log(f"SITL at SCHED_FIFO {veh_prio}" if ok else "note: the SITL keeps normal scheduling (not permitted)")
        try:
            readiness = ready(proc)
        except NotReady as exc:
            print(f"offboard: error: {exc}", file=sys.stderr)
            return EXIT_FAILED
        extra = {"autopilot": autopilot,
                 "sitl": {**proc.as_dict(), "log_dir": str(out / "sitl"), "readiness": readiness.as_dict()}}
        return run_flight(fcfg, proc.url, args.duration, str(out), args.json, title, extra=extra, backend=backend,
                          post=post)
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

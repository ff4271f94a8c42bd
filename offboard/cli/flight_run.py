"""One flight from the command line, shared by `fly`, `demo`, the SITL demos and `fleet`:
the flight config loaded, the bundled vehicle started and stopped, the real-time priorities
chosen, the flight flown, its summary written and printed, and the exit code.

Exit codes as the rest of the CLI: 0 done (and the acceptance bounds met), 1 failed or
failsafe, 2 a user mistake, 130 interrupted (after the vehicle was switched to Hold/Land).
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Optional

from offboard.cli.common import (EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, UsageError, choose_controller, fmt,
                                 print_summary, resolve_config, wrote)
from offboard.process.children import DEMO_VEHICLE_SETS

READY_TIMEOUT_S = 15.0
PROGRESS_S = 5.0  # a progress line this often within a long phase (not with --json)


def usage_error(msg: str) -> Exception:
    """The CLI's one-line user error (:class:`offboard.cli.common.UsageError`), to raise."""
    return UsageError(msg)


def load_flight(config: str, overrides: list, law: Optional[str] = None):
    """``--config`` (a path or a bundled preset) with ``--set`` and ``--controller`` (``law``):
    the validated FlightConfig, its controller checked (``choose_controller``)."""
    from dataclasses import replace

    from offboard.flight.params import load_flight_config

    fcfg = load_flight_config(resolve_config(config), overrides)
    return replace(fcfg, base=choose_controller(fcfg.base, law, config))


def with_realtime_priority(fcfg, priority: int):
    """``fcfg`` with ``controller.realtime_priority`` set (a typed field the gain rule does not
    read; ``priority`` already checked by ``realtime_priorities``)."""
    from dataclasses import replace

    ctrl = replace(fcfg.base.controller, realtime_priority=int(priority))
    return replace(fcfg, base=replace(fcfg.base, controller=ctrl))


def preset_rate_hz(config: str) -> float:
    """The ``controller.rate_hz`` the preset itself gives (its file and those it extends, no
    ``--set``), read from the YAML tree without building a second config."""
    from offboard.config import load_tree
    from offboard.core.params import ControllerConfig

    return float((load_tree(resolve_config(config)).get("controller") or {}).get("rate_hz", ControllerConfig.rate_hz))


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
    from offboard.flight.mavlink_flight import fly
    from offboard.flight.vehicle_setup import FlightSetupError

    if backend == "mavsdk":
        if fcfg.link.key_file:
            raise usage_error("link.key_file: MAVLink 2 signing is implemented for --backend pymavlink only")
        from offboard.flight.mavsdk_flight import fly  # noqa: F811 - the same signature over MAVSDK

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
            from offboard.process.children import wait_vehicle_down

            down = wait_vehicle_down(vehicle[1], res.flavour, give_up=lambda: intr.count > 1)
            stop_vehicle(vehicle[0])
            stderr_log(quiet)(f"vehicle: {down['end']}")
        # inside: a further Ctrl-C while the outputs are written is counted, not raised (they are
        # bounded, and the summary is always written)
        return _summarize(res, fcfg, intr, down, extra, out, title, as_json, backend, post)


def _summarize(res, fcfg, intr: Interrupt, down: Optional[dict], extra: Optional[dict], out: Optional[str],
               title: str, as_json: bool, backend: str, post: Optional[Callable] = None) -> int:
    """The summary (figures, loop, modes, end) written and printed; the exit code."""
    from offboard.flight.cycle import accepted

    fig = dict(res.figures)
    fig["wall_s"] = res.wall_s
    fig["real_time_factor"] = (fig["sim_s"] / res.wall_s) if res.wall_s > 0 and fig.get("sim_s") else None
    fig["loop"] = res.loop
    fig["mode_changes"] = res.mode_changes
    fig["phases"] = res.phases
    fig["flavour"] = res.flavour
    fig["output"] = fcfg.base.controller.output
    fig["controller"] = fcfg.base.controller.law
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


def zenoh_overrides(endpoint: Optional[str]) -> list[tuple]:
    """``--zenoh ENDPOINT``: the bus on, as a client of that endpoint (offboard.bus.zenoh_bus);
    typed (key, value) overrides (offboard.config.Override)."""
    if not endpoint:
        return []
    return [("bus.enabled", True), ("bus.endpoints.connect", [endpoint])]


def check_bus(fcfg, backend: str) -> None:
    if fcfg.bus.enabled and backend != "pymavlink":
        raise usage_error("bus.enabled: the Zenoh bus runs with --backend pymavlink only")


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
    """Start it in a session of its own (offboard.process.children: a Ctrl-C reaches this process, which
    lands it before stopping it) and wait for its ``READY {json}`` line; RuntimeError if it
    does not come. Whatever interrupts the wait stops it."""
    from offboard.process.children import popen_own_group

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
    from offboard.process.children import stop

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
    from offboard.process import rt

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


def add_realtime_arg(p) -> None:
    p.add_argument("--realtime", default="auto", metavar="auto|off|PRIO",
                   help="SCHED_FIFO for the loop threads: auto (default: where permitted, controller 20, "
                        "vehicle 10), off, or the controller's priority 1..99 (vehicle 10 below)")

"""``offboard fleet`` and ``offboard watch``: many controllers on one Zenoh bus.

``fleet --vehicles N`` runs, on loopback: one Zenoh router (a session in router mode in this
process, on a free TCP port), N bundled vehicles (sysids 1..N, their own UDP ports, ground
truth on ``sim/<i>``) and N ``offboard fly`` controllers (namespaces ``fleet/v1..vN``), each
on a copy of the trajectory offset by ``--spacing`` metres east, then prints one summary row
per vehicle. Exit 0 only if every controller exited 0 (flight done, acceptance met).
Every vehicle and controller runs in a session of its own (``offboard.process.children``): Ctrl-C
reaches this process only, which passes it on to each controller (they land their
vehicles), waits until each vehicle is on the ground and disarmed (or holding), stops them
and exits 130; a second Ctrl-C stops everything at once.

``watch [KEYEXPR]`` subscribes to ``KEYEXPR`` (default ``**``) and prints a table of the keys
it saw: messages, rate over the last interval, latest value; liveliness tokens below. With
``--listen ENDPOINT`` it is itself the router (``offboard watch --listen tcp/127.0.0.1:7447``
in one terminal, ``offboard demo --zenoh tcp/127.0.0.1:7447`` in another).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional

from offboard.cli.common import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK
from offboard.process.children import free_tcp_port

INTERRUPT_LAND_S = 40.0  # after a Ctrl-C: how long the controllers get to land and exit
TRAJECTORIES = ("circle", "figure8", "hover")


def _usage(msg: str) -> Exception:
    from offboard.cli.common import UsageError

    return UsageError(msg)


def trajectory_sets(kind: str, east_m: float) -> list[str]:
    """The fleet's trajectory for one vehicle: ``kind`` centred 2 m up, ``east_m`` east."""
    sets = [f"trajectory.type={kind}", f"trajectory.center_ned_m=[0,{east_m:g},-2]"]
    if kind in ("circle", "figure8"):
        sets += ["trajectory.radius_m=1.5", "trajectory.period_s=20", "trajectory.ramp_s=3"]
    return sets


def controller_command(i: int, udp_port: int, endpoint: str, config: str, east_m: float, kind: str,
                       duration_s: float, out_dir: Path, user_sets: list[str], autopilot: str = "px4",
                       realtime_priority: int = 0) -> list[str]:
    cmd = [sys.executable, "-m", "offboard", "fly", "--url", f"udpin://127.0.0.1:{udp_port}", "--config", config,
           "--zenoh", endpoint, "--json", "--out", str(out_dir), "--duration", f"{duration_s:g}"]
    if realtime_priority:
        cmd += ["--realtime", str(realtime_priority)]
    sets = [f"bus.namespace=fleet/v{i}", "controller.rate_hz=100", *trajectory_sets(kind, east_m)]
    if autopilot == "ardupilot":  # the bundled ArduPilot ships with GUID_OPTIONS bit 3 clear
        sets.append("mission.set_guid_options=true")
    for s in [*sets, *user_sets]:
        cmd += ["--set", s]
    return cmd


def cmd_fleet(args) -> int:
    from offboard.cli.common import resolve_config
    from offboard.cli.flight_run import (Interrupt, realtime_priorities, start_vehicle, stop_vehicle,
                                         vehicle_command)
    from offboard.process.children import free_udp_port, popen_own_group, wait_vehicle_down

    if not 1 <= args.vehicles <= 16:
        raise _usage(f"--vehicles {args.vehicles}: must be in 1..16")
    if not args.duration > 0:
        raise _usage(f"--duration: must be > 0, got {args.duration}")
    from offboard.cli.common import out_dir

    out_dir(args.out)
    config = str(resolve_config(args.config))
    from offboard.flight.params import load_flight_config

    load_flight_config(config, args.overrides)  # a bad config: one line, exit 2, before starting anything
    from offboard.bus.zenoh_bus import BusClient, BusError, loads, open_router

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    log = (lambda s: None) if args.json else (lambda s: print(f"fleet: {s}", file=sys.stderr, flush=True))
    ctrl_prio, veh_prio = realtime_priorities(args.realtime, log, processes=2 * args.vehicles)
    try:
        router = open_router([endpoint])
    except BusError as exc:
        print(f"offboard: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    vehicles: list = []
    ctrls: list[tuple[int, subprocess.Popen, object]] = []
    client = None
    rows: list[dict] = []
    intr = Interrupt()
    with intr:
        try:
            log(f"router on {endpoint}")
            client = BusClient(connect=[endpoint])
            status = client.subscribe("fleet/*/status", 256)
            for i in range(1, args.vehicles + 1):
                if intr.count:
                    break
                east = args.spacing * (i - 1)
                port = free_udp_port()
                vdir = out / f"v{i}"
                vdir.mkdir(parents=True, exist_ok=True)
                vcmd = vehicle_command(port, args.autopilot, config, vdir,
                                       extra=("--sysid", str(i), "--zenoh", endpoint,
                                              "--set", f"sim.initial.pos_ned_m=[0,{east:g},0]")
                                       + (("--realtime", str(veh_prio)) if veh_prio else ()))
                proc, info = start_vehicle(vcmd)
                vehicles.append((i, proc))
                log(f"vehicle {i}: sysid {i}, udp {port}, truth on sim/{i}")
                ccmd = controller_command(i, port, endpoint, config, east, args.trajectory, args.duration, vdir,
                                          args.overrides, args.autopilot, ctrl_prio)
                err = open(vdir / "offboard.log", "w", encoding="utf-8")
                ctrls.append((i, popen_own_group(ccmd, stdout=subprocess.PIPE, stderr=err, text=True), err))
            deadline = time.monotonic() + args.duration + 90.0
            phases: dict[str, str] = {}
            results: dict[int, tuple[int, str]] = {}
            forwarded = False
            while len(results) < len(ctrls) and time.monotonic() < deadline and intr.count < 2:
                if intr.count and not forwarded:  # each controller lands its vehicle (offboard fly's SIGINT)
                    log("interrupted: the controllers land their vehicles (Ctrl-C again: stop now)")
                    for i, p, _ in ctrls:
                        if i not in results and p.poll() is None:
                            p.send_signal(signal.SIGINT)
                    forwarded = True
                    deadline = min(deadline, time.monotonic() + INTERRUPT_LAND_S)
                for i, p, _ in ctrls:
                    if i not in results and p.poll() is not None:
                        results[i] = (p.returncode, p.stdout.read())
                while (s := status.try_recv()) is not None:
                    try:
                        st = loads(s)
                    except ValueError:
                        continue
                    key = str(s.key_expr).rsplit("/", 1)[0]
                    if phases.get(key) != st.get("phase"):
                        phases[key] = st.get("phase")
                        log(f"{key}: {st.get('phase')}")
                time.sleep(0.05)
            for i, p, _ in ctrls:
                if i not in results:
                    results[i] = (None, "")
            ends = {}
            for i, proc in vehicles:  # down (or holding) before they stop; a second Ctrl-C: at once
                ends[i] = wait_vehicle_down(out / f"v{i}" / "vehicle.jsonl", args.autopilot,
                                            give_up=lambda: intr.count > 1)
                stop_vehicle(proc)
                log(f"vehicle {i}: {ends[i]['end']}")
            for i, _, _ in ctrls:
                rc, text = results[i]
                rows.append(_row(i, rc, text, out / f"v{i}" / "offboard.log", ends.get(i)))
        except (RuntimeError, OSError) as exc:
            print(f"offboard: error: {exc}", file=sys.stderr)
            return EXIT_FAILED
        finally:
            for _, p, f in ctrls:
                _stop(p, 2.0 if intr.count > 1 else 15.0)
                f.close()
            for _, proc in vehicles:
                stop_vehicle(proc)
            if client is not None:
                client.close()
            router.close()
    ok = all(r["exit_code"] == 0 for r in rows) and len(rows) == args.vehicles
    summary = {"vehicles": rows, "router": endpoint, "duration_s": args.duration, "trajectory": args.trajectory,
               "all_ok": ok, "interrupted": intr.reason is not None}
    (out / "fleet.json").write_text(json.dumps(summary, indent=2) + "\n")
    if args.json:
        print(json.dumps(summary))
    else:
        _print_table(rows)
    if intr.reason:
        return EXIT_INTERRUPTED
    return EXIT_OK if ok else EXIT_FAILED


def _stop(p: subprocess.Popen, timeout_s: float = 15.0) -> None:
    """SIGINT first (the controller lands the vehicle), SIGKILL after ``timeout_s``."""
    from offboard.process.children import stop

    stop(p, signal.SIGINT, timeout_s)


def _row(i: int, rc: Optional[int], text: str, log_path: Path, vehicle_end: Optional[dict] = None) -> dict:
    row = {"vehicle": i, "namespace": f"fleet/v{i}", "exit_code": rc,
           "vehicle_end": (vehicle_end or {}).get("end")}
    try:
        fig = json.loads(text.strip().splitlines()[-1]) if text.strip() else {}
    except ValueError:
        fig = {}
    lp = fig.get("loop") or {}
    row.update(exit_reason=fig.get("exit_reason") or ("timed out" if rc is None else _last_line(log_path)),
               accepted=fig.get("accepted"), pos_rmse_settled_m=fig.get("pos_rmse_settled_m"),
               pos_err_max_settled_m=fig.get("pos_err_max_settled_m"), cycles=lp.get("cycles"),
               missed_deadlines=lp.get("missed_deadlines"), jitter_p99_ms=lp.get("jitter_p99_ms"))
    return row


def _last_line(path: Path) -> str:
    try:
        lines = path.read_text(encoding="utf-8").strip().splitlines()
    except OSError:
        return ""
    return lines[-1] if lines else ""


def _print_table(rows: list[dict]) -> None:
    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    print(f"{'vehicle':<8} {'namespace':<11} {'exit':>4} {'rmse settled':>12} {'err max':>8} {'cycles':>7} "
          f"{'missed':>6} {'p99 ms':>7}  result")
    for r in rows:
        print(f"{r['vehicle']:<8} {r['namespace']:<11} {f(r['exit_code'], 'd'):>4} "
              f"{f(r['pos_rmse_settled_m'], '.4f'):>10} m {f(r['pos_err_max_settled_m'], '.3f'):>6} m "
              f"{f(r['cycles'], 'd'):>7} {f(r['missed_deadlines'], 'd'):>6} {f(r['jitter_p99_ms'], '.2f'):>7}  "
              f"{r['exit_reason']}" + (f" (vehicle: {r['vehicle_end']})" if r.get("vehicle_end") else ""))


# --- watch -----------------------------------------------------------------------------------

def _short(obj, width: int) -> str:
    text = json.dumps(obj, separators=(",", ":"), default=str)
    return text if len(text) <= width else text[: width - 3] + "..."


def cmd_watch(args) -> int:
    from offboard.bus.zenoh_bus import BusClient, BusError, is_put, loads

    if args.duration is not None and not args.duration > 0:
        raise _usage(f"--duration: must be > 0, got {args.duration}")
    try:
        if args.listen:  # be the router the controllers connect to
            client = BusClient(listen=[args.listen], mode="router")
        else:
            client = BusClient(connect=[args.zenoh])
    except BusError as exc:
        raise _usage(str(exc)) from None
    table: dict[str, dict] = {}
    alive: set[str] = set()
    t0 = time.monotonic()
    tty = sys.stdout.isatty() and not args.json
    try:
        sub = client.subscribe(args.keyexpr, 8192, ring=True)
        live = client.liveliness_subscribe(args.keyexpr)
        next_print = t0 + args.interval
        while args.duration is None or time.monotonic() - t0 < args.duration:
            got = False
            while (s := sub.try_recv()) is not None:
                got = True
                key = str(s.key_expr)
                e = table.setdefault(key, {"count": 0, "window": 0, "rate_hz": 0.0, "last": None})
                e["count"] += 1
                e["window"] += 1
                try:
                    e["last"] = loads(s)
                except ValueError:
                    e["last"] = s.payload.to_bytes()[:64].hex()
            while (s := live.try_recv()) is not None:
                (alive.add if is_put(s) else alive.discard)(str(s.key_expr))
            now = time.monotonic()
            if now >= next_print:
                span = args.interval + (now - next_print)
                for e in table.values():
                    e["rate_hz"], e["window"] = e["window"] / span, 0
                next_print = now + args.interval
                if not args.json:
                    _print_watch(table, alive, now - t0, tty)
            if not got:
                time.sleep(0.01)
    except KeyboardInterrupt:
        pass
    finally:
        client.close()
    if args.json:
        print(json.dumps({"keys": {k: {"count": e["count"], "rate_hz": e["rate_hz"], "last": e["last"]}
                                   for k, e in sorted(table.items())},
                          "alive": sorted(alive), "duration_s": time.monotonic() - t0}))
    return EXIT_OK


def _print_watch(table: dict, alive: set, t: float, tty: bool) -> None:
    lines = [f"t = {t:.1f} s, {len(table)} keys", f"{'key':<28} {'msgs':>7} {'Hz':>7}  latest"]
    for k, e in sorted(table.items()):
        lines.append(f"{k:<28} {e['count']:>7} {e['rate_hz']:>7.1f}  {_short(e['last'], 90)}")
    lines.append("alive: " + (", ".join(sorted(alive)) or "-"))
    if tty:
        sys.stdout.write("\x1b[H\x1b[2J")
    print("\n".join(lines), flush=True)


def add_subcommands(sub) -> None:
    from offboard.cli.common import add_config_args
    from offboard.cli.flight_run import add_realtime_arg

    f = sub.add_parser("fleet", help="N bundled vehicles and N controllers on one Zenoh router")
    f.add_argument("--vehicles", type=int, default=3, metavar="N", help="how many vehicles, 1..16 (default %(default)s)")
    f.add_argument("--duration", type=float, default=15.0, help="trajectory seconds per vehicle (default %(default)s)")
    f.add_argument("--trajectory", choices=TRAJECTORIES, default="circle",
                   help="each vehicle's trajectory, 2 m up (default %(default)s)")
    f.add_argument("--spacing", type=float, default=4.0, help="metres east between the copies (default %(default)s)")
    f.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4",
                   help="the bundled vehicles' flavour (default %(default)s)")
    add_config_args(f)
    f.add_argument("--json", action="store_true", help="one JSON object on stdout")
    f.add_argument("--out", default="out/fleet", help="logs per vehicle (default: %(default)s)")
    add_realtime_arg(f)
    f.set_defaults(func=cmd_fleet)

    w = sub.add_parser("watch", help="a live table of what the Zenoh bus carries")
    w.add_argument("keyexpr", nargs="?", default="**", help="key expression (default: %(default)s)")
    w.add_argument("--zenoh", default="tcp/127.0.0.1:7447", metavar="ENDPOINT",
                   help="connect to this router (default: %(default)s)")
    w.add_argument("--listen", default=None, metavar="ENDPOINT",
                   help="instead, be a router listening here (e.g. for `demo --zenoh` to connect to)")
    w.add_argument("--duration", type=float, default=None, help="stop after S seconds (default: until Ctrl-C)")
    w.add_argument("--interval", type=float, default=1.0, help="table refresh [s]")
    w.add_argument("--json", action="store_true", help="no table; one JSON object at the end")
    w.set_defaults(func=cmd_watch)

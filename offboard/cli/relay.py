"""`offboard relay`: a lossy UDP relay between a controller and a vehicle (offboard.lab.relay)."""

from __future__ import annotations

import json
import math
import signal
import sys
from dataclasses import asdict

from offboard.cli.common import UsageError
from offboard.lab.relay import Impairment, Relay, RelayError, parse_hostport


def add_subcommand(sub) -> None:
    r = sub.add_parser("relay", help="a lossy UDP relay between a controller and a vehicle (tests, experiments)")
    r.add_argument("--listen", required=True, metavar="HOST:PORT", help="where the relay listens (e.g. 127.0.0.1:14560)")
    r.add_argument("--to", required=True, metavar="HOST:PORT", help="where it forwards (e.g. 127.0.0.1:14540)")
    r.add_argument("--drop", type=float, default=0.0, metavar="P", help="loss probability per datagram")
    r.add_argument("--dup", type=float, default=0.0, metavar="P", help="duplication probability")
    r.add_argument("--reorder", type=float, default=0.0, metavar="P", help="probability of an adjacent swap")
    r.add_argument("--delay-ms", type=float, default=0.0, metavar="D", help="fixed delay per datagram [ms]")
    r.add_argument("--jitter-ms", type=float, default=0.0, metavar="J", help="extra uniform delay 0..J ms")
    r.add_argument("--cut-at", type=float, default=None, metavar="S", help="cut both ways S seconds after start")
    r.add_argument("--cut-for", type=float, default=0.0, metavar="S", help="for this long")
    r.add_argument("--seed", type=int, default=0, metavar="N",
                   help="random generator seed: the same seed drops the same datagrams (default: %(default)s)")
    r.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    r.add_argument("--json", action="store_true", help="counters as one JSON line at the end")
    r.set_defaults(func=cmd_relay)


def build_relay(args) -> Relay:
    """A :class:`Relay` from parsed arguments; RelayError (one line) for a bad one."""
    listen = parse_hostport(args.listen, "--listen")
    to = parse_hostport(args.to, "--to")
    if to[1] == 0 or to[0] == "0.0.0.0":
        raise RelayError(f"--to {args.to!r}: needs an address and a port to send to")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise RelayError(f"--duration {args.duration}: must be > 0")
    if args.seed < 0:
        raise RelayError(f"--seed {args.seed}: must be >= 0")
    cut_for = args.cut_for if args.cut_for is not None else 0.0
    if args.cut_at is not None and not cut_for > 0:
        raise RelayError("--cut-at needs --cut-for S > 0")
    imp = Impairment(args.drop, args.dup, args.reorder, args.delay_ms / 1e3, args.jitter_ms / 1e3,
                     args.cut_at, cut_for / 1.0)
    return Relay(listen, to, imp, args.seed)


def cmd_relay(args) -> int:
    try:
        relay = build_relay(args)
    except RelayError as exc:
        raise UsageError(str(exc)) from None
    stop = {"sig": None}

    def _stop(signum, _frame) -> None:
        stop["sig"] = signum

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        la, sa = relay.listen_addr, relay.send_addr
        print("READY " + json.dumps({"listen": f"{la[0]}:{la[1]}", "send_from": f"{sa[0]}:{sa[1]}",
                                     "to": f"{relay.to[0]}:{relay.to[1]}", "seed": args.seed,
                                     **{k: v for k, v in asdict(relay.up.imp).items()}}), flush=True)
        relay.serve(lambda: stop["sig"] is not None, args.duration)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        relay.close()
    c = relay.counters()
    if args.json:
        print(json.dumps(c))
    else:
        for d in ("up", "down"):
            print(f"{d}: " + ", ".join(f"{k} {v}" for k, v in c[d].items()))
    sys.stdout.flush()
    return 0

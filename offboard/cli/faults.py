"""`offboard faults`: the fault scenarios over UDP (offboard.lab.faults), one line each, or a table."""

from __future__ import annotations

import sys

from offboard.cli.common import UsageError
from offboard.lab.faults import LINK_SCENARIOS, SCENARIOS, TABLE_HEAD, row


def main_faults(args) -> int:
    table = LINK_SCENARIOS if args.px4_sitl else SCENARIOS
    names = args.only or list(table)
    unknown = [n for n in names if n not in table]
    if unknown:
        what = "link scenario (--px4-sitl runs those only)" if args.px4_sitl else "scenario"
        raise UsageError(f"--only {unknown[0]!r}: unknown {what} (have {', '.join(table)})")
    if args.px4_param and not args.px4_sitl:
        raise UsageError("--px4-param: with --px4-sitl only")
    rows = []
    bad = 0
    if args.px4_sitl:
        from offboard.lab import faults_px4
        from offboard.lab.sitl import SitlError, SitlNotFound

        try:
            params = faults_px4.parse_params(args.px4_param)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    for n in names:
        if args.px4_sitl:
            try:
                oc = table[n](vehicle=faults_px4.Px4SitlVehicle(args.sitl_binary, params), timeout_s=90.0)
            except (SitlError, faults_px4.Px4NotReady) as exc:
                print(f"faults: {n}: {exc}", file=sys.stderr, flush=True)
                return 2 if isinstance(exc, SitlNotFound) else 1
        else:
            oc = table[n]()
        bad += not oc.allowed
        rows.append(row(oc))
        print(f"faults: {n}: {oc.end_state} in {oc.wall_s:.1f} s", file=sys.stderr, flush=True)
    if args.table:
        print(TABLE_HEAD)
        print("\n".join(rows))
    return 1 if bad else 0


def add_subcommand(sub) -> None:
    f = sub.add_parser("faults", help="run the fault scenarios over UDP (vehicle + controller + lossy relay)",
                       epilog="scenarios: " + ", ".join(SCENARIOS) + "; with --px4-sitl: " + ", ".join(LINK_SCENARIOS))
    f.add_argument("--table", action="store_true", help="print the Markdown table of outcomes")
    f.add_argument("--only", action="append", default=[], metavar="NAME", help="run only this scenario (repeatable)")
    f.add_argument("--px4-sitl", action="store_true",
                   help="the link-loss scenarios against PX4's own SITL (../shared/sitl/px4), a fresh one each")
    f.add_argument("--sitl-binary", default=None, metavar="PATH", help="with --px4-sitl: PX4's bin/px4")
    f.add_argument("--px4-param", action="append", default=[], metavar="NAME=VALUE",
                   help="with --px4-sitl: a PX4 parameter set before the flight (repeatable), e.g. COM_OBL_RC_ACT=4")
    f.set_defaults(func=main_faults)

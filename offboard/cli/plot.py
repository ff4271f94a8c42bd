"""`offboard plot`: the figures of a flight log (``flight.csv`` or ``simulate.csv``)."""

from __future__ import annotations

from pathlib import Path

from offboard.cli.common import EXIT_OK, UsageError, out_dir


def cmd_plot(args) -> int:
    from offboard.flight.logio import read_csv
    from offboard.lab.plots import flight_rows, have_matplotlib, write_plots

    if not have_matplotlib():
        raise UsageError("plot needs matplotlib: pip install 'offboard-aftsmc[plots]' (or pip install matplotlib)")
    path = Path(args.log)
    try:
        cols = read_csv(path)
    except (OSError, ValueError) as exc:
        raise UsageError(f"{path}: cannot read log ({getattr(exc, 'strerror', None) or exc})") from None
    missing = [k for k in ("t", "pos", "ref_pos", "q", "q_d", "torque", "thrust_n", "K_hat", "n_hat", "e_pos",
                           "e_att", "s") if k not in cols]
    if missing:
        raise UsageError(f"{path}: not a flight log (missing columns: {', '.join(missing)})")
    out = out_dir(args.out) if args.out else path.parent
    for p in write_plots(flight_rows(cols), out, f"({path.name})"):
        print(p)
    return EXIT_OK

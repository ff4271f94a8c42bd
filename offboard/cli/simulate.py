"""`offboard simulate`: the closed loop in one process (no network), its figures, CSV and plots."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from offboard.cli.common import (EXIT_FAILED, EXIT_OK, UsageError, choose_controller, load_preset, out_dir,
                                 print_summary, wrote)
from offboard.cli.gains import gains_report


def cmd_simulate(args) -> int:
    from sim_bridge.physics.closed_loop import run_closed_loop, settle_times  # the CLI is where the two packages meet

    cfg = load_preset(args.config, args.overrides)
    cfg = choose_controller(cfg, args.controller, args.config, attitude_only=cfg.sim.attitude_reference.enabled)
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration: must be > 0, got {args.duration}")
    out = out_dir(args.out)
    duration = cfg.sim.duration_s if args.duration is None else args.duration
    progress = None if args.json else _progress_printer()
    t0 = time.perf_counter()
    result = run_closed_loop(cfg, duration_s=duration, progress=progress)
    wall = time.perf_counter() - t0
    fig = result.figures.as_dict()
    fig["wall_s"] = wall
    fig["real_time_factor"] = fig["sim_s"] / wall if wall > 0 else None
    fig["config"] = str(args.config)
    fig["controller"] = cfg.controller.law
    fig["gains"] = gains_report(cfg)
    fig["settle_time_s"], fig["att_settle_time_s"] = settle_times(cfg, duration)
    reasons = check_reasons(fig, cfg.acceptance)
    fig["accepted"] = not reasons
    fig["check_failed"] = reasons
    if out is not None:
        from offboard.flight.logio import write_csv

        write_csv(out / "simulate.csv", result.record.columns)
        (out / "summary.json").write_text(json.dumps(fig, indent=2) + "\n")
        try:
            from offboard.lab.plots import write_plots

            fig["plots"] = [str(p) for p in write_plots(result.record.columns, out, f"({Path(args.config).name})")]
        except RuntimeError as exc:  # matplotlib missing: say so, keep the CSV
            print(f"offboard: warning: {exc}", file=sys.stderr)
    if args.json:
        print(json.dumps(fig))
    else:
        print_summary(fig)
    if out is not None:
        wrote(out)
    if args.check and reasons:
        print(f"offboard: check failed: {'; '.join(reasons)}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def check_reasons(fig: dict, acc) -> list[str]:
    """Why a run misses the acceptance bounds (empty: accepted), one phrase each."""
    reasons = []
    if fig.get("nan"):
        reasons.append("the run produced NaN")
    rmse, att = fig.get("pos_rmse_settled_m"), fig.get("att_err_max_settled")
    if rmse is None:
        reasons.append("no settled position samples (the run is shorter than sim.settle_time_s)")
    elif rmse > acc.pos_rmse_settled_m_max:
        reasons.append(f"settled position RMSE {rmse:.4g} m > acceptance.pos_rmse_settled_m_max "
                       f"{acc.pos_rmse_settled_m_max:g} m")
    if att is None:
        reasons.append("no settled attitude samples (the run is shorter than sim.att_settle_time_s)")
    elif att > acc.att_err_max_settled_max:
        reasons.append(f"settled attitude error max {att:.4g} > acceptance.att_err_max_settled_max "
                       f"{acc.att_err_max_settled_max:g}")
    return reasons


def _progress_printer(every_s: float = 5.0):
    """A progress callback (sim time, position error now) printing a line at most every
    ``every_s`` of wall time, on stderr."""
    t0 = time.monotonic()
    last = [t0]

    def progress(phase: str, t_s: float, err_m: float) -> None:
        now = time.monotonic()
        if now - last[0] >= every_s:
            last[0] = now
            print(f"offboard: {now - t0:5.0f} s  {phase}  t = {t_s:.1f} s  position error {err_m:.3g} m",
                  file=sys.stderr, flush=True)
    return progress

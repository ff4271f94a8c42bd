"""Simulator real-time factor: simulated seconds per wall second, on one core.

    python bench/sim_rtf.py [--repeats 3] [--baselines]

Runs the paper's 60 s scenario with 1 kHz physics (i) physics alone with a constant hover
input and (ii) in closed loop with the cascade at the preset's rate; prints medians and the
ratio of each closed-loop row to physics alone, measured in the same run. ``--baselines``
adds the default preset in closed loop with each issue-5 baseline. Single vehicle only (no
batched simulator).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from offboard.config import load_config
from sim_bridge.closed_loop import make_plant, run_closed_loop

ROOT = Path(__file__).resolve().parent.parent


def physics_only(cfg, duration_s: float) -> float:
    plant = make_plant(cfg)
    plant.set_input((cfg.vehicle.mass_kg * cfg.gravity_m_s2, 0.0, 0.0, 0.0))
    dt = 1.0 / cfg.sim.physics_rate_hz
    n = int(duration_s / dt)
    t0 = time.perf_counter()
    for _ in range(n):
        plant.step(dt)
    return duration_s / (time.perf_counter() - t0)


def closed_loop(cfg, duration_s: float, controller: str | None = None) -> float:
    ctrl = None
    if controller is not None:
        from offboard.lab.compare import make_controller

        ctrl = make_controller(controller, cfg)
    t0 = time.perf_counter()
    run_closed_loop(cfg, ctrl, duration_s=duration_s)
    return duration_s / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baselines", action="store_true", help="also the default preset with each baseline")
    args = ap.parse_args()
    paper = load_config(ROOT / "config" / "paper.yaml")
    rows = [
        ("physics only, 1 kHz, motors off", lambda: physics_only(paper, 60.0)),
        ("closed loop paper.yaml (ctrl 1 kHz)", lambda: closed_loop(paper, 60.0)),
        ("closed loop paper.yaml, ctrl 100 Hz", lambda: closed_loop(load_config(ROOT / "config" / "paper.yaml", ["controller.rate_hz=100"]), 60.0)),
        ("closed loop default.yaml (250 Hz, motors)", lambda: closed_loop(load_config(ROOT / "config" / "default.yaml"), 60.0)),
    ]
    if args.baselines:
        default = load_config(ROOT / "config" / "default.yaml")
        for c in ("euler_ftsmc", "px4_cascade", "geometric"):
            rows.append((f"closed loop default.yaml, {c}", lambda c=c: closed_loop(default, 60.0, c)))
    print(f"real-time factor, 60 s scenario, median of {args.repeats}")
    phys = None
    for name, fn in rows:
        rtf = statistics.median(fn() for _ in range(args.repeats))
        phys = phys or rtf
        print(f"  {name:<46} x{rtf:7.1f}   ({rtf / phys:.2f} of physics alone)")


if __name__ == "__main__":
    main()

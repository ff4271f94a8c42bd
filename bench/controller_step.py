"""Controller step time: microseconds per `update()` call, median of repeated batches.

    python bench/controller_step.py [--calls 5000] [--repeats 7]

Prints the median per-call time of each controller on the same input sequence, and the
ratio against the paper's cascade measured in the same run. Baselines are added here as
they land (issue 5).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from offboard.config import load_config
from offboard.control.cascade import Cascade
from offboard.trajectory import make_trajectory
from offboard.types import VehicleState

ROOT = Path(__file__).resolve().parent.parent


def inputs(cfg, n: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    traj = make_trajectory(cfg.trajectory)
    out = []
    for k in range(n):
        q = np.array([1.0, *rng.normal(0.0, 0.1, 3)])
        st = VehicleState(k * 0.01, rng.normal(0, 1, 3), rng.normal(0, 0.5, 3), q / np.linalg.norm(q),
                          rng.normal(0, 0.3, 3))
        out.append((st, traj.sample(k * 0.01)))
    return out


def time_controller(ctrl, data, repeats: int) -> float:
    per_call = []
    for _ in range(repeats):
        ctrl.reset()
        t0 = time.perf_counter()
        for st, ref in data:
            ctrl.update(st, ref, 0.01)
        per_call.append((time.perf_counter() - t0) / len(data))
    return statistics.median(per_call) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    cfg = load_config(ROOT / "config" / "default.yaml")
    data = inputs(cfg, args.calls)
    rows = [("abc_aftsmc (filter D12)", Cascade(cfg)),
            ("abc_aftsmc (flat D12)", Cascade(load_config(ROOT / "config" / "default.yaml", ["attitude.rate_ff=flat"])))]
    base = None
    print(f"controller step, median of {args.repeats} x {args.calls} calls")
    for name, ctrl in rows:
        us = time_controller(ctrl, data, args.repeats)
        base = base or us
        print(f"  {name:<28} {us:8.1f} us/call   x{us / base:.2f}")


if __name__ == "__main__":
    main()

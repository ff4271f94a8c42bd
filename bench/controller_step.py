"""Controller step time: microseconds per `update()` call, median of repeated batches.

    python bench/controller_step.py [--calls 5000] [--repeats 7]

Prints the median per-call time of each controller on the same input sequence (default
preset, the paper's vehicle), and the ratio against the paper's cascade measured in the same
run: ABC+AFTSMC (filter and flat D12 feed-forward) and the issue-5 baselines (Euler FTSMC,
PX4-style cascade, Lee geometric SE(3)). Batches are interleaved (one batch of every
controller, then the next round), so that machine load affects all of them alike.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from offboard.config import load_config
from offboard.control.cascade import Cascade
from offboard.control.baselines.euler_ftsmc import EulerFTSMC
from offboard.control.baselines.geometric import GeometricSE3
from offboard.control.baselines.px4_cascade import PX4Cascade
from offboard.core.trajectory import make_trajectory
from offboard.core.types import VehicleState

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


def time_batch(ctrl, data) -> float:
    ctrl.reset()
    t0 = time.perf_counter()
    for st, ref in data:
        ctrl.update(st, ref, 0.01)
    return (time.perf_counter() - t0) / len(data)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    cfg = load_config(ROOT / "config" / "default.yaml")
    data = inputs(cfg, args.calls)
    rows = [("abc_aftsmc (filter D12)", Cascade.from_config(cfg)),
            ("abc_aftsmc (flat D12)", Cascade.from_config(load_config(ROOT / "config" / "default.yaml", ["attitude.rate_ff=flat"]))),
            ("euler_ftsmc", EulerFTSMC(cfg)),
            ("px4_cascade", PX4Cascade(cfg)),
            ("geometric (Lee, filter)", GeometricSE3(cfg))]
    times = {name: [] for name, _ in rows}
    for _ in range(args.repeats):
        for name, ctrl in rows:
            times[name].append(time_batch(ctrl, data))
    med = {name: statistics.median(v) * 1e6 for name, v in times.items()}
    base = med[rows[0][0]]
    print(f"controller step, median of {args.repeats} x {args.calls} calls (interleaved)")
    for name, _ in rows:
        print(f"  {name:<28} {med[name]:8.1f} us/call   x{med[name] / base:.2f} of abc_aftsmc")
    geo = med["geometric (Lee, filter)"]
    print(f"  abc_aftsmc < 50 us: {base < 50.0}; abc_aftsmc faster than geometric: {base < geo} "
          f"(geometric / abc_aftsmc = {geo / base:.2f})")


if __name__ == "__main__":
    main()

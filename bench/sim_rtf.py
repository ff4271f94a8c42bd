"""Simulator real-time factor: simulated seconds per wall second, fast paths against the
reference integrator measured in the same run.

    python bench/sim_rtf.py [--repeats 3] [--duration 60] [--draws 1024] [--flights 128] [--baselines]
    python bench/sim_rtf.py --batch-sizes 32,64,128 --duration 3

Each row is a median of ``--repeats`` runs of the fast path and of the reference path
(``Plant(reference=True)``: ``derivative`` at the four RK4 stages, and the mixer's
``Mixer.allocate`` at every control step), interleaved, and their ratio. Rows: physics alone
with a held hover input (motors off, then rotors with lag), the closed loop of
``config/paper.yaml`` (controller at 1 kHz and 100 Hz) and of ``config/default.yaml``
(250 Hz, rotors with lag and limits), one core each; then the batch path (``BatchPlant``,
``--draws`` plants of ``default.yaml`` physics at 1 kHz for a tenth of the duration, split
over 2 processes) against reference plants flown one by one on the same 2 processes, as
aggregate simulated seconds per wall second; and 4 closed-loop flights of ``default.yaml``
(half the duration each) on 2 processes, one by one as ``compare --monte-carlo`` flies fewer
than 64 flights per worker, and ``--flights`` flights (a tenth of the duration each) with
their plants batched (``run_closed_loop_batch``, half on each process) as it flies more,
both against the reference flights on 2 processes. With the motors off the plant was fused
before the reference path was kept apart, so for the ``paper.yaml`` rows the former code's
speed is the fast column, not the reference one. The load average (``uptime``) is printed
before and after: the figures of a loaded machine are lower, their ratios much less so.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from offboard.config import load_config
from sim_bridge.physics.batch import BatchPlant
from sim_bridge.physics.closed_loop import run_closed_loop
from sim_bridge.physics.plant import initial_x, make_plant

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = str(ROOT / "config" / "default.yaml")
PAPER = str(ROOT / "config" / "paper.yaml")
AIRBORNE = ["sim.initial.pos_ned_m=[0, 0, -5]"]  # physics alone: hovering, off the ground


def _hover_input(cfg, plant):
    if cfg.sim.motors:
        return [plant.x[13]] * 4  # initial_x starts airborne rotors at hover speed
    return [cfg.vehicle.mass_kg * cfg.gravity_m_s2, 0.0, 0.0, 0.0]


def physics_only(path: str, overrides: list, duration_s: float, reference: bool) -> float:
    cfg = load_config(path, overrides)
    plant = make_plant(cfg, reference)
    plant.set_input(_hover_input(cfg, plant))
    dt = 1.0 / cfg.sim.physics_rate_hz
    n = int(duration_s / dt)
    t0 = time.perf_counter()
    for _ in range(n):
        plant.step(dt)
    return duration_s / (time.perf_counter() - t0)


def closed_loop(path: str, overrides: list, duration_s: float, reference: bool, controller: str | None = None) -> float:
    cfg = load_config(path, overrides)
    ctrl = None
    if controller is not None:
        from offboard.lab.compare import make_controller

        ctrl = make_controller(controller, cfg)
    t0 = time.perf_counter()
    run_closed_loop(cfg, ctrl, duration_s=duration_s, reference=reference)
    return duration_s / (time.perf_counter() - t0)


def batch_physics(draws: int, duration_s: float) -> float:
    """``draws`` plants of default.yaml with their own mass and inertia, one BatchPlant;
    returns the wall time."""
    cfg = load_config(DEFAULT, AIRBORNE)
    p = make_plant(cfg).p
    rng = np.random.default_rng(draws)
    from dataclasses import replace

    params = [replace(p, mass_kg=p.mass_kg * s, inertia=tuple(j * s for j in p.inertia))
              for s in rng.uniform(0.9, 1.1, draws)]
    x0 = initial_x(cfg)
    b = BatchPlant(params, [x0] * draws, False)
    b.set_input(np.full((4, draws), x0[13]))
    dt = 1.0 / cfg.sim.physics_rate_hz
    t0 = time.perf_counter()
    for _ in range(int(duration_s / dt)):
        b.step(dt)
    return time.perf_counter() - t0


def reference_plants(draws: int, duration_s: float) -> float:
    """The same plants flown one by one on the reference integrator; returns the wall time."""
    t0 = time.perf_counter()
    for _ in range(draws):
        physics_only(DEFAULT, AIRBORNE, duration_s, True)
    return time.perf_counter() - t0


def on_two(fn, draws: int, duration_s: float) -> float:
    """Aggregate simulated seconds per wall second of ``fn`` with the draws split over 2 processes."""
    halves = (draws // 2, draws - draws // 2)
    with ProcessPoolExecutor(2) as ex:
        t0 = time.perf_counter()
        list(ex.map(fn, halves, (duration_s,) * 2))
        wall = time.perf_counter() - t0
    return draws * duration_s / wall


def _closed_loop_task(args) -> float:
    path, reference, duration_s = args
    return closed_loop(path, [], duration_s, reference)


def closed_loop_on_two(flights: int, duration_s: float, reference: bool) -> float:
    with ProcessPoolExecutor(2) as ex:
        t0 = time.perf_counter()
        list(ex.map(_closed_loop_task, [(DEFAULT, reference, duration_s)] * flights))
        wall = time.perf_counter() - t0
    return flights * duration_s / wall


def _closed_loop_batch_task(flights: int, duration_s: float) -> None:
    from sim_bridge.physics.closed_loop import run_closed_loop_batch

    cfgs = [load_config(DEFAULT, [f"sim.plant_mass_scale={1.0 + 0.1 * (j % 5 - 2) / 2:.3f}"]) for j in range(flights)]
    run_closed_loop_batch(cfgs, None, duration_s)


def batch_sizes(sizes: list[int], duration_s: float) -> None:
    """Batched closed loops against the same flights one by one, in this process."""
    from sim_bridge.physics.closed_loop import run_closed_loop_batch

    print(f"closed loop default.yaml, {duration_s:g} s flights, batched against one by one, one process")
    for n in sizes:
        cfgs = [load_config(DEFAULT, [f"sim.plant_mass_scale={1.0 + 0.1 * (j % 5 - 2) / 2:.3f}"]) for j in range(n)]
        t0 = time.perf_counter()
        run_closed_loop_batch(cfgs, None, duration_s)
        wb = time.perf_counter() - t0
        t0 = time.perf_counter()
        for c in cfgs:
            run_closed_loop(c, duration_s=duration_s)
        ws = time.perf_counter() - t0
        print(f"  {n:4d} flights: batched x{n * duration_s / wb:.1f}, one by one x{n * duration_s / ws:.1f},"
              f" ratio {ws / wb:.2f}; {load()}", flush=True)


def load() -> str:
    return "load average %.2f %.2f %.2f" % os.getloadavg()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run (default: %(default)s)")
    ap.add_argument("--draws", type=int, default=1024, help="plants of the batch row (default: %(default)s)")
    ap.add_argument("--flights", type=int, default=128, help="flights of the batched closed-loop row (default: %(default)s)")
    ap.add_argument("--batch-sizes", help="only: batched closed loops against one by one at these sizes (e.g. 32,64,128)")
    ap.add_argument("--baselines", action="store_true", help="also the default preset with each baseline")
    args = ap.parse_args()
    d = args.duration
    if args.batch_sizes:
        batch_sizes([int(n) for n in args.batch_sizes.split(",")], d)
        return
    p100 = ["controller.rate_hz=100"]
    rows = [
        ("physics alone, 1 kHz, motors off", lambda r: physics_only(PAPER, [], d, r)),
        ("physics alone, 1 kHz, rotors with lag", lambda r: physics_only(DEFAULT, AIRBORNE, d, r)),
        ("closed loop paper.yaml (ctrl 1 kHz)", lambda r: closed_loop(PAPER, [], d, r)),
        ("closed loop paper.yaml, ctrl 100 Hz", lambda r: closed_loop(PAPER, p100, d, r)),
        ("closed loop default.yaml (250 Hz, rotors)", lambda r: closed_loop(DEFAULT, [], d, r)),
    ]
    if args.baselines:
        for c in ("euler_ftsmc", "px4_cascade", "geometric"):
            rows.append((f"closed loop default.yaml, {c}", lambda r, c=c: closed_loop(DEFAULT, [], d, r, c)))
    print(f"real-time factor, {d:g} s scenario, median of {args.repeats}; {load()}")
    print(f"  {'':<46} {'fast':>9} {'reference':>10} {'ratio':>6}")

    def row(name, fast, ref):
        f = statistics.median(fast)
        r = statistics.median(ref)
        print(f"  {name:<46} x{f:8.1f} x{r:9.1f} {f / r:6.2f}", flush=True)

    for name, fn in rows:
        fast, ref = [], []
        for _ in range(args.repeats):
            fast.append(fn(False))
            ref.append(fn(True))
        row(name, fast, ref)
    print(f"aggregate on 2 processes (simulated s per wall s, all draws together); {load()}")
    n_ref = max(2, args.draws // 64)  # the reference is slow: fewer plants, the same rate per plant
    fast, ref = [], []
    for _ in range(args.repeats):
        fast.append(on_two(batch_physics, args.draws, d / 10))
        ref.append(on_two(reference_plants, n_ref, d / 4))
    row(f"batch physics, {args.draws} draws of default.yaml", fast, ref)
    fast, ref = [], []
    for _ in range(args.repeats):
        fast.append(closed_loop_on_two(4, d / 2, False))
        ref.append(closed_loop_on_two(4, d / 2, True))
    row("closed loop default.yaml, 4 flights", fast, ref)
    fast, ref = [], []
    for _ in range(args.repeats):
        fast.append(on_two(_closed_loop_batch_task, args.flights, d / 10))
        ref.append(closed_loop_on_two(4, d / 10, True))
    row(f"closed loop default.yaml batched, {args.flights} flights", fast, ref)
    print(f"  ({load()})")


if __name__ == "__main__":
    main()

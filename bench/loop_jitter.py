"""Offboard loop timing against the bundled vehicle over UDP on 127.0.0.1.

    python bench/loop_jitter.py [--duration 30] [--rates 100,250,500] [--output rates]

For each loop rate: `offboard demo --json` (the vehicle as a subprocess, real sockets), then
the period jitter p50/p99/max, missed deadlines, overruns and telemetry-to-command latency
that the loop measured. Beside it, at the same time, a bare sleep loop at the same rate in
another process with the loop's scheduling policy (``--realtime``, passed to the demo;
default ``auto``: SCHED_FIFO where permitted): the machine's own floor in the same run
(lateness p99, max, and the ticks it would have missed).

    python bench/loop_jitter.py --host-gaps 20

spins a thread reading the clock for 20 s and prints the gaps: at SCHED_FIFO nothing in the
guest's scheduler can stop that thread, so its gaps are the hypervisor's (vCPU preemption).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np


def sleep_probe(rate_hz: float, seconds: float, priority: int) -> dict:
    """A bare sleep loop on absolute deadlines: lateness p99/max and the ticks it would have
    missed (late by a period or more), at the loop's scheduling policy."""
    from offboard.process.rt import realtime

    period = 1.0 / rate_hz
    late = []
    with realtime(priority, "--realtime"):
        t0 = time.monotonic()
        for k in range(1, int(seconds * rate_hz) + 1):
            due = t0 + k * period
            while (r := due - time.monotonic()) > 0:
                time.sleep(r)
            late.append(time.monotonic() - due)
    a = np.array(late)
    return {"p99_ms": float(np.percentile(a, 99) * 1e3), "max_ms": float(a.max() * 1e3),
            "missed": int((a >= period).sum())}


def host_gaps(seconds: float, priority: int) -> dict:
    """A thread that only reads the clock: every gap is time the thread did not run although
    nothing in this machine's scheduler stopped it (at SCHED_FIFO, only the hypervisor can)."""
    from offboard.process.rt import realtime

    gaps = []
    with realtime(priority, "--realtime"):
        t0 = last = time.monotonic()
        while last - t0 < seconds:
            t = time.monotonic()
            if t - last > 1e-3:
                gaps.append(t - last)
            last = t
    g = np.array(gaps) * 1e3
    return {"seconds": seconds, "gaps_over_1ms": int(len(g)), "gaps_over_5ms": int((g > 5).sum()),
            "gaps_over_10ms": int((g > 10).sum()), "max_ms": float(g.max()) if len(g) else 0.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--rates", default="100,250,500")
    ap.add_argument("--output", default="rates", choices=("rates", "attitude", "torque"))
    ap.add_argument("--autopilot", default="px4", choices=("px4", "ardupilot"))
    ap.add_argument("--realtime", default="auto", help="passed to `offboard demo --realtime` (auto, off, PRIO)")
    ap.add_argument("--host-gaps", type=float, default=None, metavar="S",
                    help="instead: spin S seconds reading the clock and print the gaps (hypervisor preemption)")
    ap.add_argument("--probe", nargs=3, default=None, metavar=("RATE", "S", "PRIO"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.probe:  # the floor, run as a process beside the demo
        print(json.dumps(sleep_probe(float(args.probe[0]), float(args.probe[1]), int(args.probe[2]))))
        return
    from offboard.cli.flight_run import realtime_priorities

    prio, _ = realtime_priorities(args.realtime, lambda s: print(s, file=sys.stderr))
    if args.host_gaps:
        r = host_gaps(args.host_gaps, prio)
        print(f"clock-reading thread at {'SCHED_FIFO %d' % prio if prio else 'SCHED_OTHER'}, {r['seconds']:g} s: "
              f"{r['gaps_over_1ms']} gaps > 1 ms, {r['gaps_over_5ms']} > 5 ms, {r['gaps_over_10ms']} > 10 ms, "
              f"longest {r['max_ms']:.1f} ms")
        return
    print(f"offboard loop vs bundled vehicle ({args.autopilot}), {args.duration:g} s of trajectory, "
          f"output {args.output}, loop and floor at {'SCHED_FIFO %d' % prio if prio else 'SCHED_OTHER'}")
    print(f"  {'rate':>6} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'missed':>7} {'overrun':>8} "
          f"{'lat p50':>8} {'lat p99':>8} | {'floor p99':>9} {'max':>7} {'missed':>7}")
    for rate in (float(r) for r in args.rates.split(",")):
        cmd = [sys.executable, "-m", "offboard", "demo", "--json", "--duration", str(args.duration),
               "--output", args.output, "--autopilot", args.autopilot, "--realtime", args.realtime,
               "--set", f"controller.rate_hz={rate:g}", "--out", f"out/bench_loop_{rate:g}"]
        demo = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # the floor, beside the flight (it covers the trajectory; take-off and landing add ~15 s)
        probe = subprocess.Popen([sys.executable, __file__, "--probe", f"{rate:g}", f"{args.duration:g}", str(prio)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            out, err = demo.communicate(timeout=600)
            pout, _ = probe.communicate(timeout=600)
        finally:
            for proc in (demo, probe):
                if proc.poll() is None:
                    proc.kill()
                    proc.communicate()
        try:
            lp = json.loads(out)["loop"]
            fl = json.loads(pout)
        except (ValueError, KeyError):
            print(f"  {rate:6g} demo failed (exit {demo.returncode}): {err.strip().splitlines()[-1:]}")
            continue
        print(f"  {rate:6g} {lp['jitter_p50_ms']:8.3f} {lp['jitter_p99_ms']:8.3f} {lp['jitter_max_ms']:8.2f} "
              f"{lp['missed_deadlines']:7d} {lp['overruns']:8d} {lp['latency_p50_ms']:8.3f} {lp['latency_p99_ms']:8.3f} | "
              f"{fl['p99_ms']:9.3f} {fl['max_ms']:7.2f} {fl['missed']:7d}")


if __name__ == "__main__":
    main()

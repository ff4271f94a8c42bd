"""Offboard loop timing against the bundled vehicle over UDP on 127.0.0.1.

    python bench/loop_jitter.py [--duration 30] [--rates 100,250,500] [--output rates]

For each loop rate: `offboard demo --json` (the vehicle as a subprocess, real sockets), then
the period jitter p50/p99/max, missed deadlines, overruns and telemetry-to-command latency
that the loop measured. Also a bare sleep loop at the same rate in this process, with the
same scheduling policy as the loop's (``--realtime``, passed to the demo; default ``auto``:
SCHED_FIFO where permitted), as the machine's own floor measured in the same run (the ratio
column is loop p99 / floor p99).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np


def bare_sleep_p99_ms(rate_hz: float, seconds: float = 5.0, priority: int = 0) -> float:
    from offboard.rt import realtime

    with realtime(priority, "--realtime"):
        return _bare_sleep_p99_ms(rate_hz, seconds)


def _bare_sleep_p99_ms(rate_hz: float, seconds: float) -> float:
    period = 1.0 / rate_hz
    t0 = time.monotonic()
    late = []
    for k in range(1, int(seconds * rate_hz) + 1):
        due = t0 + k * period
        while (r := due - time.monotonic()) > 0:
            time.sleep(r)
        late.append(time.monotonic() - due)
    return float(np.percentile(np.array(late) * 1e3, 99))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--rates", default="100,250,500")
    ap.add_argument("--output", default="rates", choices=("rates", "attitude", "torque"))
    ap.add_argument("--autopilot", default="px4", choices=("px4", "ardupilot"))
    ap.add_argument("--realtime", default="auto", help="passed to `offboard demo --realtime` (auto, off, PRIO)")
    args = ap.parse_args()
    from offboard.cli_fly import realtime_priorities

    prio, _ = realtime_priorities(args.realtime, lambda s: print(s, file=sys.stderr))
    print(f"offboard loop vs bundled vehicle ({args.autopilot}), {args.duration:g} s of trajectory, "
          f"output {args.output}, loop and floor at {'SCHED_FIFO %d' % prio if prio else 'SCHED_OTHER'}")
    print(f"  {'rate':>6} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'missed':>7} {'overrun':>8} "
          f"{'lat p50':>8} {'lat p99':>8} {'floor p99':>10} {'ratio':>6}")
    for rate in (float(r) for r in args.rates.split(",")):
        floor = bare_sleep_p99_ms(rate, priority=prio)
        cmd = [sys.executable, "-m", "offboard", "demo", "--json", "--duration", str(args.duration),
               "--output", args.output, "--autopilot", args.autopilot, "--realtime", args.realtime, "--set", f"controller.rate_hz={rate:g}", "--out", f"out/bench_loop_{rate:g}"]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        try:
            lp = json.loads(p.stdout)["loop"]
        except (ValueError, KeyError):
            print(f"  {rate:6g} demo failed (exit {p.returncode}): {p.stderr.strip().splitlines()[-1:]}")
            continue
        print(f"  {rate:6g} {lp['jitter_p50_ms']:8.3f} {lp['jitter_p99_ms']:8.3f} {lp['jitter_max_ms']:8.2f} "
              f"{lp['missed_deadlines']:7d} {lp['overruns']:8d} {lp['latency_p50_ms']:8.3f} {lp['latency_p99_ms']:8.3f} "
              f"{floor:10.3f} {lp['jitter_p99_ms'] / floor:6.1f}")


if __name__ == "__main__":
    main()

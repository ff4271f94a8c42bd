"""The loop's time (pure-ish: the clock and the sleep function are injected).

- :class:`Scheduler`: absolute deadlines ``start + k * period`` (never ``last + period``, so
  no drift), missed deadlines counted and skipped, not bunched.
- :class:`LoopStats`: period jitter, missed deadlines, telemetry-to-command latency,
  message rates; ``as_dict()`` is the ``loop`` object of ``fly --json``.
- :class:`VehicleClock`: dt and the trajectory clock from the vehicle's own timestamps
  (docs/autopilots.md, "Telemetry": ``time_boot_ms`` is the sender's clock), so a vehicle
  running at ``--speed K`` is flown in its time, and dt is clamped to ``dt_max_s``.

Only :meth:`Scheduler.wait` sleeps, through the function it was given.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Callable, Optional

import numpy as np

Clock = Callable[[], float]
Sleep = Callable[[float], None]


class Scheduler:
    """Fixed-rate ticks on absolute deadlines.

    Tick k is due at ``start + k * period``. :meth:`wait` sleeps until the next due tick and
    returns its index; if the caller is late by one period or more, the ticks that passed
    are counted in :attr:`missed` and skipped (the next tick is the first one still in the
    future plus the current one), so a stall never produces a burst of back-to-back cycles
    and the phase of the grid never drifts.
    """

    def __init__(self, period_s: float, clock: Clock, sleep: Sleep, start_s: Optional[float] = None) -> None:
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.period_s = float(period_s)
        self._clock = clock
        self._sleep = sleep
        self.start_s = clock() if start_s is None else float(start_s)
        self.k = 0  # index of the next tick
        self.missed = 0
        self.ticks = 0

    def deadline(self, k: Optional[int] = None) -> float:
        return self.start_s + (self.k if k is None else k) * self.period_s

    def wait(self) -> int:
        """Sleep until the next tick is due; its index."""
        now = self._clock()
        due = self.deadline()
        late = now - due
        if late >= self.period_s:  # one or more whole ticks passed: skip them
            skip = int(math.floor(late / self.period_s))
            self.missed += skip
            self.k += skip
            due = self.deadline()
        while True:
            remaining = due - self._clock()
            if remaining <= 0.0:
                break
            self._sleep(remaining)
        k = self.k
        self.k += 1
        self.ticks += 1
        return k


# =========================================================================================
# Statistics
# =========================================================================================

def _percentiles_ms(values_s: list[float]) -> dict:
    if not values_s:
        return {"p50": None, "p99": None, "max": None}
    a = np.asarray(values_s, dtype=float) * 1e3
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


class LoopStats:
    """What the loop measured. Jitter is |actual period - nominal| between consecutive cycle
    starts (a skipped tick is counted as missed, not as jitter); latency is from the local
    receive time of the state a command was computed from to the moment it was sent."""

    def __init__(self, period_s: float) -> None:
        self.period_s = float(period_s)
        self._last_start: Optional[float] = None
        self._last_k: Optional[int] = None
        self.jitter_s: list[float] = []
        self.latency_s: list[float] = []
        self.cycles = 0
        self.missed = 0
        self.overruns = 0  # cycles whose work took longer than a period
        self.stale_cycles = 0
        self.sent = 0
        self._first_rx: Optional[float] = None
        self._last_rx: Optional[float] = None
        self.rx_counts: dict[str, int] = defaultdict(int)

    def cycle(self, k: int, start_s: float) -> None:
        """A cycle for tick ``k`` started at ``start_s`` (local clock)."""
        self.cycles += 1
        if self._last_start is not None and self._last_k is not None:
            ticks = k - self._last_k
            if ticks >= 1:
                self.jitter_s.append(abs((start_s - self._last_start) - ticks * self.period_s))
        self._last_start, self._last_k = start_s, k

    def work(self, duration_s: float) -> None:
        if duration_s > self.period_s:
            self.overruns += 1

    def command_sent(self, rx_s: Optional[float], tx_s: float) -> None:
        self.sent += 1
        if rx_s is not None:
            self.latency_s.append(max(tx_s - rx_s, 0.0))

    def received(self, msg_type: str, rx_s: float) -> None:
        self.rx_counts[msg_type] += 1
        if self._first_rx is None:
            self._first_rx = rx_s
        self._last_rx = rx_s

    def rates_hz(self) -> dict[str, float]:
        if self._first_rx is None or self._last_rx is None or self._last_rx <= self._first_rx:
            return {}
        span = self._last_rx - self._first_rx
        return {k: v / span for k, v in sorted(self.rx_counts.items())}

    def as_dict(self) -> dict:
        j, lat = _percentiles_ms(self.jitter_s), _percentiles_ms(self.latency_s)
        return {
            "rate_hz": 1.0 / self.period_s,
            "cycles": self.cycles,
            "jitter_p50_ms": j["p50"], "jitter_p99_ms": j["p99"], "jitter_max_ms": j["max"],
            "missed_deadlines": self.missed,
            "overruns": self.overruns,
            "latency_p50_ms": lat["p50"], "latency_p99_ms": lat["p99"], "latency_max_ms": lat["max"],
            "stale_cycles": self.stale_cycles,
            "commands_sent": self.sent,
            "rx_rates_hz": self.rates_hz(),
        }


# =========================================================================================
# Vehicle time
# =========================================================================================

class VehicleClock:
    """dt and the trajectory clock on the vehicle's time base.

    ``step(t_vehicle)`` returns dt = t - t_previous clamped to [0, dt_max_s] (0 on the first
    sample, and for a repeated or older timestamp). ``epoch(t)`` starts the trajectory
    clock; ``since_epoch(t)`` is vehicle seconds since then.
    """

    def __init__(self, dt_max_s: float) -> None:
        self.dt_max_s = float(dt_max_s)
        self.last_t: Optional[float] = None
        self.clamped = 0
        self._epoch: Optional[float] = None

    def step(self, t_vehicle_s: float) -> float:
        if self.last_t is None:
            self.last_t = t_vehicle_s
            return 0.0
        dt = t_vehicle_s - self.last_t
        if dt <= 0.0:
            return 0.0
        self.last_t = t_vehicle_s
        if dt > self.dt_max_s:
            self.clamped += 1
            return self.dt_max_s
        return dt

    def epoch(self, t_vehicle_s: float) -> None:
        self._epoch = float(t_vehicle_s)

    def since_epoch(self, t_vehicle_s: float) -> float:
        if self._epoch is None:
            raise RuntimeError("trajectory clock not started")
        return max(t_vehicle_s - self._epoch, 0.0)

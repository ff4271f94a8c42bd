"""The loop's tick clock on the vehicle's time (``controller.clock: vehicle``).

A simulated vehicle may run faster than real time (ArduPilot SITL ``--speedup K``, in
lockstep with its physics). With ticks on the local clock the controller then commands K
times less often per vehicle second, and a flight's result depends on the speed-up. Ticks on
:class:`VehiclePacedClock` come at ``controller.rate_hz`` of the vehicle's own time
(``time_boot_ms`` of the attitude it sends, docs/autopilots.md "Telemetry"), whatever the
speed-up, and wait for the vehicle when it runs slower than real time. dt and the
trajectory's clock were on the vehicle's time already (``offboard.loop.VehicleClock``).

Only the scheduler's deadlines use it; stale-telemetry watches, heartbeats and timeouts
keep the local clock, so a vehicle that stops sending is still caught in wall-clock time.
Pure: the wall clock is injected.
"""

from __future__ import annotations

import math
from typing import Callable, Optional

SPEED_WINDOW_S = 0.5  # wall seconds over which the vehicle's speed is measured
SPEED_MIN, SPEED_MAX = 0.05, 50.0
PACE_STALL_S = 0.2  # wall seconds without a newer vehicle timestamp before ticks run on unpaced


class VehiclePacedClock:
    """Seconds on the vehicle's time base, continuous and never decreasing.

    Before the first vehicle timestamp it is the wall clock since construction. From the
    first :meth:`observe` on it is ``t_vehicle + offset`` (offset fixed at that first sample,
    so there is no jump) plus the wall time since that sample arrived times :attr:`speed`
    (vehicle seconds per wall second, measured over ``SPEED_WINDOW_S``), the extrapolation
    capped at ``lead_s`` while samples keep coming: a tick due more than ``lead_s`` after the
    newest sample waits for the next one. Once no newer sample came for ``stall_s`` of wall
    time the cap is lifted (the loop keeps ticking at :attr:`speed`, and its stale watch,
    on the local clock, decides what to do)."""

    def __init__(self, wall: Callable[[], float], lead_s: float, stall_s: float) -> None:
        if not (lead_s > 0.0 and stall_s > 0.0):
            raise ValueError(f"lead_s and stall_s must be > 0, got {lead_s}, {stall_s}")
        self._wall = wall
        self.lead_s, self.stall_s = float(lead_s), float(stall_s)
        self._wall0 = wall()
        self._offset: Optional[float] = None
        self._tv: Optional[float] = None  # newest vehicle timestamp
        self._tv_wall = 0.0  # wall time it arrived
        self._ref: Optional[tuple[float, float]] = None  # (vehicle, wall) at the speed window's start
        self.speed = 1.0
        self._last = -math.inf
        self.samples = 0

    def observe(self, t_vehicle_s: Optional[float], rx_wall_s: Optional[float] = None) -> None:
        """A vehicle timestamp received at local time ``rx_wall_s`` (now if None). Older or
        repeated timestamps are ignored (a reboot's clock going back is the flight's business)."""
        if t_vehicle_s is None or not math.isfinite(t_vehicle_s):
            return
        if self._tv is not None and t_vehicle_s <= self._tv:
            return
        w = self._wall() if rx_wall_s is None else float(rx_wall_s)
        if self._offset is None:
            self._offset = self() - t_vehicle_s
            self._ref = (t_vehicle_s, w)
        elif self._ref is not None and w - self._ref[1] >= SPEED_WINDOW_S:
            s = (t_vehicle_s - self._ref[0]) / (w - self._ref[1])
            self.speed = min(max(s, SPEED_MIN), SPEED_MAX)
            self._ref = (t_vehicle_s, w)
        self._tv, self._tv_wall = float(t_vehicle_s), w
        self.samples += 1

    def __call__(self) -> float:
        w = self._wall()
        if self._tv is None or self._offset is None:
            t = w - self._wall0
        else:
            since = max(w - self._tv_wall, 0.0)
            ahead = self.speed * since
            if since < self.stall_s:
                ahead = min(ahead, self.lead_s)
            t = self._tv + self._offset + ahead
        self._last = max(self._last, t)
        return self._last

    def to_wall_s(self, paced_s: float) -> float:
        """A span of this clock in wall seconds (for sleeping)."""
        return max(paced_s, 0.0) / self.speed

"""What the loop watches besides the controller: fresh telemetry, the streams' rates, and
sustained saturation (each a failsafe reason when it trips).

- :class:`StaleWatch`: no fresh state for ``stale_after_s`` (local clock) -> stale.
- :class:`StreamSupervisor`: every requested stream at its rate, asked again when behind.
- :class:`SaturationWatch`: a controller at its limits or off the track for most of a window.
"""

from __future__ import annotations

import math
from typing import Optional


class StaleWatch:
    """Fresh means a new vehicle timestamp arrived within ``stale_after_s`` (local clock)."""

    def __init__(self, stale_after_s: float) -> None:
        self.stale_after_s = float(stale_after_s)
        self._last_t: Optional[float] = None
        self._last_change_s: Optional[float] = None

    def observe(self, t_vehicle_s: Optional[float], now_s: float) -> None:
        if t_vehicle_s is None:
            return
        if self._last_t is None or t_vehicle_s != self._last_t:
            self._last_t = t_vehicle_s
            self._last_change_s = now_s

    def age_s(self, now_s: float) -> float:
        return math.inf if self._last_change_s is None else now_s - self._last_change_s

    def stale(self, now_s: float) -> bool:
        return self.age_s(now_s) > self.stale_after_s


class StreamSupervisor:
    """Each requested telemetry stream on its own: its rate, its age, and a re-request when
    it falls behind (pure: receive times in, what to re-request out).

    Another ground station on the link can change a stream's rate at any time (MAVProxy sends
    REQUEST_DATA_STREAM(all, 4 Hz) every 15 s, which resets LOCAL_POSITION_NED on ArduPilot
    but not ATTITUDE_QUATERNION). A stream whose latest message is older than ``late_periods``
    of its requested period (at least ``late_min_s``) is re-requested, at most once every
    ``retry_s``; every re-request is counted. ``as_dict`` gives, per stream, the requested and
    measured rate, the lowest rate over any ``window_s`` window, the longest gap and the
    re-requests (``loop.telemetry.streams`` in the JSON); the gap and the lowest rate count from
    :meth:`begin_flight` (the runner calls it once the mission is past WAIT_ESTIMATE).
    """

    def __init__(self, requested: dict[str, tuple[int, float]], *, late_periods: float = 4.0,
                 late_min_s: float = 0.05, retry_s: float = 1.0, window_s: float = 1.0) -> None:
        self.requested = dict(requested)  # name -> (message id, Hz)
        self.late_periods, self.late_min_s = float(late_periods), float(late_min_s)
        self.retry_s, self.window_s = float(retry_s), float(window_s)
        self._first: dict[str, float] = {}
        self._last: dict[str, float] = {}
        self._count = {n: 0 for n in self.requested}
        self._max_gap = {n: 0.0 for n in self.requested}
        self._win_start: dict[str, float] = {}
        self._win_count = {n: 0 for n in self.requested}
        self._min_rate: dict[str, float] = {}
        self._asked: dict[str, float] = {}
        self.re_requests = {n: 0 for n in self.requested}

    def start(self, now_s: float) -> None:
        """Begin supervising (after the streams were requested): ages count from here."""
        for n in self.requested:
            self._asked.setdefault(n, now_s)

    def begin_flight(self, now_s: float) -> None:
        """The longest gap and the lowest rate count from here (the flight proper: the
        vehicle may stream slowly or not at all before the estimate is there)."""
        for name in self.requested:
            self._max_gap[name] = 0.0
            self._min_rate.pop(name, None)
            if name in self._last:
                self._max_gap[name] = now_s - self._last[name]
                self._win_start[name], self._win_count[name] = now_s, 0

    def received(self, name: str, rx_s: float) -> None:
        if name not in self.requested:
            return
        last = self._last.get(name)
        if last is not None:
            self._max_gap[name] = max(self._max_gap[name], rx_s - last)
        else:
            self._first[name] = rx_s
            self._win_start[name] = rx_s
        self._last[name] = rx_s
        self._count[name] += 1
        w0 = self._win_start[name]
        if rx_s - w0 >= self.window_s:
            rate = self._win_count[name] / (rx_s - w0)
            self._min_rate[name] = min(self._min_rate.get(name, math.inf), rate)
            self._win_start[name], self._win_count[name] = rx_s, 0
        self._win_count[name] += 1

    def age_s(self, name: str, now_s: float) -> float:
        last = self._last.get(name)
        return math.inf if last is None else now_s - last

    def due(self, now_s: float) -> list[tuple[int, float]]:
        """(message id, Hz) of each stream to request again now; counted as re-requests."""
        out = []
        for name, (mid, hz) in self.requested.items():
            late = max(self.late_periods / hz, self.late_min_s)
            since = self._last.get(name, self._asked.get(name, now_s))
            if now_s - since > late and now_s - self._asked.get(name, -math.inf) >= self.retry_s:
                self._asked[name] = now_s
                self.re_requests[name] += 1
                out.append((mid, hz))
        return out

    def as_dict(self, now_s: float) -> dict:
        out = {}
        for name, (mid, hz) in self.requested.items():
            n, first = self._count[name], self._first.get(name)
            span = (self._last[name] - first) if n > 1 else 0.0
            gap = self._max_gap[name] if n else math.inf
            out[name] = {"message_id": mid, "requested_hz": hz, "received": n,
                         "rate_hz": round(n / span, 2) if span > 0 else None,
                         "min_rate_hz": None if name not in self._min_rate else round(self._min_rate[name], 2),
                         "max_age_s": None if not math.isfinite(gap) else round(gap, 4),
                         "re_requests": self.re_requests[name]}
        return out


class SaturationWatch:
    """Sustained saturation: a vehicle that cannot follow (a weak or failed motor, too much
    payload, a strong wind) shows up as a controller that stays at its limits.

    ``observe(now_s, saturated)`` once per control cycle in flight; it returns the failsafe
    reason once the cycles of the last ``window_s`` (local clock, the window full) are
    saturated for more than ``fraction_max``, else None. Short saturation (a take-off
    transient, a gust) does not trip it. ``reset()`` when the flight phase changes.
    """

    def __init__(self, window_s: float, fraction_max: float) -> None:
        self.window_s = float(window_s)
        self.fraction_max = float(fraction_max)
        self._samples: list[tuple[float, bool]] = []
        self._i0 = 0
        self._n_sat = 0
        self.fraction = 0.0
        self._t_first: Optional[float] = None

    def reset(self) -> None:
        self._samples, self._i0, self._n_sat, self.fraction = [], 0, 0, 0.0
        self._t_first = None

    def observe(self, now_s: float, saturated: bool) -> Optional[str]:
        if self._t_first is None:
            self._t_first = now_s
        self._samples.append((now_s, bool(saturated)))
        self._n_sat += bool(saturated)
        while self._samples[self._i0][0] < now_s - self.window_s:
            self._n_sat -= self._samples[self._i0][1]
            self._i0 += 1
        if self._i0 > 4096:  # drop the consumed head now and then
            self._samples = self._samples[self._i0:]
            self._i0 = 0
        n = len(self._samples) - self._i0
        self.fraction = self._n_sat / n if n else 0.0
        if now_s - self._t_first >= self.window_s and self.fraction > self.fraction_max:
            return (f"sustained saturation: {100 * self.fraction:.0f}% of the last {self.window_s:g} s at the limits "
                    f"or off the track (safety.saturation_fraction_max {self.fraction_max:g})")
        return None

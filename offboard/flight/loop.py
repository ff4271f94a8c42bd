"""Loop machinery of ``fly`` (pure-ish: the clock and the sleep function are injected).

- :class:`Scheduler`: absolute deadlines ``start + k * period`` (never ``last + period``, so
  no drift), missed deadlines counted and skipped, not bunched.
- :class:`LoopStats`: period jitter, missed deadlines, telemetry-to-command latency,
  message rates; ``as_dict()`` is the ``loop`` object of ``fly --json``.
- :class:`VehicleClock`: dt and the trajectory clock from the vehicle's own timestamps
  (docs/autopilots.md, "Telemetry": ``time_boot_ms`` is the sender's clock), so a vehicle
  running at ``--speed K`` is flown in its time, and dt is clamped to ``dt_max_s``.
- :class:`StaleWatch`: no fresh state for ``stale_after_s`` (local clock) -> stale.
- :class:`SafetyGuard`: thrust/rate limits on every command, measured-tilt limit, geofence,
  NaN/inf guard (repeat the last good command for N cycles, then fail safe).

Only :meth:`Scheduler.wait` sleeps, through the function it was given.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from offboard.flight.params import SafetyParams
from offboard.core.types import Reference, VehicleState

Clock = Callable[[], float]
Sleep = Callable[[float], None]


# =========================================================================================
# Scheduler
# =========================================================================================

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


class QuietGC:
    """Keep CPython's cyclic garbage collector off the loop's deadlines.

    A full (generation 2) collection walks every live object; with a flight log growing by
    a few dozen arrays per cycle it takes tens of milliseconds and shows up as missed
    deadlines. Inside ``with QuietGC() as gc_:`` automatic collection is off (what exists
    at entry is frozen out of future collections), and the loop calls ``gc_.idle(slack_s)``
    after each cycle: the young generation is collected only when the cycle left at least
    ``min_slack_s`` before the next deadline. Reference counting still frees everything
    that is not in a cycle at once.
    """

    def __init__(self, min_slack_s: float = 0.004) -> None:
        self.min_slack_s = min_slack_s
        self.collections = 0

    def __enter__(self) -> "QuietGC":
        import gc

        self._was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        return self

    def idle(self, slack_s: float) -> None:
        if slack_s >= self.min_slack_s:
            import gc

            gc.collect(0)
            self.collections += 1

    def __exit__(self, *exc) -> None:
        import gc

        gc.unfreeze()
        if self._was_enabled:
            gc.enable()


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


# =========================================================================================
# Safety
# =========================================================================================

@dataclass(frozen=True)
class Command:
    """What goes to the link, whatever the output mode (FRD, [w,x,y,z], 0..1 thrust)."""

    rate_frd_rad_s: np.ndarray
    q_d_wxyz: np.ndarray
    yaw_rate_rad_s: float
    torque_norm: np.ndarray  # -1..1 per axis (torque / vehicle torque authority)
    thrust_norm: float
    # the desired frame's body rates, the `attitude` output's feed-forward where all three are
    # taken (ArduCopter); zeros: none
    rate_ff_frd_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    # the `position` output (the autopilot's own position control): the reference it is sent
    reference: Optional[Reference] = None

    def is_finite(self) -> bool:
        return math.isfinite(float(self.rate_frd_rad_s.sum() + self.q_d_wxyz.sum() + self.torque_norm.sum()
                                   + self.rate_ff_frd_rad_s.sum()) + self.yaw_rate_rad_s + self.thrust_norm)


class SafetyError(Exception):
    """A guard tripped; the text (one line) is the failsafe reason."""


def tilt_rad(q_wxyz: np.ndarray) -> float:
    """Angle between body z and world z: cos(tilt) = R33 = 1 - 2 (x^2 + y^2)."""
    w, x, y, z = (float(v) for v in q_wxyz)
    return math.acos(min(max(1.0 - 2.0 * (x * x + y * y), -1.0), 1.0))


def clamp_tilt(q_wxyz: np.ndarray, tilt_max_rad: float) -> np.ndarray:
    """q with its tilt reduced to ``tilt_max_rad`` keeping heading: q = q_yaw (x) q_tilt,
    the tilt part's rotation angle scaled down about its (horizontal) axis."""
    q = np.asarray(q_wxyz, dtype=float)
    if tilt_rad(q) <= tilt_max_rad:
        return q
    w, x, y, z = q
    # split q = q_z (x) q_xy with q_z about z: q_z = (w, 0, 0, z)/n
    n = math.hypot(w, z)
    if n < 1e-9:  # upside down: no unique heading; keep the axis, scale the angle
        qz = np.array([1.0, 0.0, 0.0, 0.0])
    else:
        qz = np.array([w / n, 0.0, 0.0, z / n])
    # q_xy = q_z^* (x) q
    a0, a3 = qz[0], qz[3]
    qxy = np.array([a0 * w + a3 * z, a0 * x + a3 * y, a0 * y - a3 * x, a0 * z - a3 * w])
    if qxy[0] < 0.0:  # same rotation, angle below pi
        qxy = -qxy
    axis = qxy[1:3]
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        return q
    half = 0.5 * tilt_max_rad
    qxy_c = np.array([math.cos(half), axis[0] / s * math.sin(half), axis[1] / s * math.sin(half), 0.0])
    # q_z (x) q_xy_c
    b0, b1, b2 = qxy_c[0], qxy_c[1], qxy_c[2]
    return np.array([a0 * b0, a0 * b1 - a3 * b2, a0 * b2 + a3 * b1, a3 * b0])


class SafetyGuard:
    """Checks every state and every command. ``check_state`` raises :class:`SafetyError`;
    ``filter`` returns the command to send (limited, or the last good one while a non-finite
    command lasts at most ``nan_hold_cycles``), or raises."""

    def __init__(self, p: SafetyParams) -> None:
        self.p = p
        self.last_good: Optional[Command] = None
        self.bad_run = 0
        self.bad_total = 0
        self.limited = 0

    def check_state(self, state: VehicleState, in_flight: bool) -> None:
        p = self.p
        if not state.is_finite():
            raise SafetyError("vehicle state is not finite")
        if not in_flight:
            return
        tilt = tilt_rad(state.q_wxyz)
        if tilt > p.tilt_max_rad:
            raise SafetyError(f"tilt {math.degrees(tilt):.1f} deg beyond safety.tilt_max_deg {p.tilt_max_deg:g}")
        n, e, d = (float(v) for v in state.pos_ned_m)
        r = math.hypot(n - p.fence_center_ne_m[0], e - p.fence_center_ne_m[1])
        if r > p.fence_radius_m:
            raise SafetyError(f"geofence: {r:.1f} m from the centre beyond safety.fence_radius_m {p.fence_radius_m:g}")
        alt = -d
        if not p.alt_min_m <= alt <= p.alt_max_m:
            raise SafetyError(f"geofence: altitude {alt:.2f} m outside safety.alt_min_m..alt_max_m "
                              f"{p.alt_min_m:g}..{p.alt_max_m:g}")

    def filter(self, cmd: Command, in_flight: bool) -> Command:
        p = self.p
        if not cmd.is_finite():
            self.bad_run += 1
            self.bad_total += 1
            if self.last_good is None or self.bad_run > p.nan_hold_cycles:
                raise SafetyError(f"non-finite command for {self.bad_run} cycles "
                                  f"(safety.nan_hold_cycles {p.nan_hold_cycles})")
            return self.last_good
        self.bad_run = 0
        lo = p.thrust_min_norm if in_flight else 0.0
        thrust = min(max(cmd.thrust_norm, lo), p.thrust_max_norm)
        rmax = p.rate_max_rad_s
        rate = np.clip(cmd.rate_frd_rad_s, -rmax, rmax)
        q = clamp_tilt(cmd.q_d_wxyz, p.tilt_max_rad)
        yaw_rate = min(max(cmd.yaw_rate_rad_s, -rmax), rmax)
        torque = np.clip(cmd.torque_norm, -1.0, 1.0)
        out = Command(rate, q, yaw_rate, torque, thrust, np.clip(cmd.rate_ff_frd_rad_s, -rmax, rmax), cmd.reference)
        if (thrust != cmd.thrust_norm or yaw_rate != cmd.yaw_rate_rad_s or not np.array_equal(rate, cmd.rate_frd_rad_s)
                or not np.array_equal(torque, cmd.torque_norm) or q is not cmd.q_d_wxyz and not np.array_equal(q, cmd.q_d_wxyz)):
            self.limited += 1
        self.last_good = out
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

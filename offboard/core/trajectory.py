"""Reference trajectories: position in NED [m] and its analytic derivatives (pure; no I/O).

A trajectory maps time ``t_s`` [s] (the loop's trajectory clock, 0 at the start of the
flight phase) to a ``Reference``: position [m], velocity [m/s], acceleration [m/s^2], jerk
[m/s^3] and snap [m/s^4], all in NED (z is DOWN, altitude = -z), and a constant yaw [rad].
Jerk and snap are exact, so the cascade can use the flat rate feed-forward (docs/control.md D12).

Every derivative is written in closed form; the tests check each one against central finite
differences of the one below it. ``sample()`` is called at up to 500 Hz in CPython, so it
uses ``math`` on scalars and builds five 3-vectors, nothing heavier.

``make_trajectory(cfg)`` builds one from ``TrajectoryConfig``; ``PaperTrajectory`` is the
reference of the paper's Section VI (docs/control.md, "Paper scenario").
"""

from __future__ import annotations

import abc
import bisect
import math
from typing import Sequence

import numpy as np

from offboard.core.params import TrajectoryConfig
from offboard.core.types import Reference

__all__ = [
    "Trajectory",
    "PaperTrajectory",
    "HoverTrajectory",
    "CircleTrajectory",
    "FigureEightTrajectory",
    "WaypointTrajectory",
    "TimeShiftedTrajectory",
    "MIN_JERK_PEAK_TO_MEAN_SPEED",
    "MIN_SEGMENT_TIME_S",
    "make_trajectory",
]

# Peak / mean speed of the quintic s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 (s'(1/2) = 15/8).
MIN_JERK_PEAK_TO_MEAN_SPEED = 1.875
# Shortest waypoint segment when its duration comes from the cruise speed [s].
MIN_SEGMENT_TIME_S = 1.0


def _vec3(value: Sequence[float], name: str) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be three finite numbers, got {value!r}")
    return float(arr[0]), float(arr[1]), float(arr[2])


def _check_time(t_s: float) -> float:
    t = float(t_s)
    if not math.isfinite(t):
        raise ValueError(f"t_s: must be finite, got {t_s!r}")
    return t


def _reference(p, v, a, j, s, yaw_rad: float) -> Reference:
    """Fresh arrays on every call: a consumer may keep or modify what it receives."""
    # positional (pos, vel, acc, jerk, snap, yaw, yaw rate, yaw acceleration): cheaper than keywords
    return Reference(np.array(p, dtype=float), np.array(v, dtype=float), np.array(a, dtype=float),
                     np.array(j, dtype=float), np.array(s, dtype=float), yaw_rad, 0.0, 0.0)


_ZERO3 = (0.0, 0.0, 0.0)


class Trajectory(abc.ABC):
    """A reference in NED as a function of time.

    ``sample(t_s)`` returns the reference at ``t_s`` [s]: position [m], velocity [m/s],
    acceleration [m/s^2], jerk [m/s^3], snap [m/s^4] (NED) and yaw [rad] with its rate
    [rad/s] and acceleration [rad/s^2]. It raises ``ValueError`` for a non-finite time.

    ``duration_s`` [s] is when the trajectory ends (``math.inf`` if it never does); after it,
    ``sample()`` keeps returning the final reference.
    """

    duration_s: float = math.inf

    @abc.abstractmethod
    def sample(self, t_s: float) -> Reference:
        """The reference at time ``t_s`` [s]."""


class PaperTrajectory(Trajectory):
    """The paper's reference (Section VI), in NED; the paper draws altitude up, so z < 0:

        x = 4 cos(0.1 t),  y = 4 cos(0.2 t),  z = -(t/15 + 1)   [m], t in [s].

    It never ends (the altitude keeps climbing at 1/15 m/s); the scenario's length is the
    simulation's ``duration_s``.
    """

    AMP_X_M = 4.0
    W_X_RAD_S = 0.1
    AMP_Y_M = 4.0
    W_Y_RAD_S = 0.2
    CLIMB_M_S = 1.0 / 15.0
    Z0_M = -1.0

    def __init__(self, yaw_rad: float = 0.0) -> None:
        self.yaw_rad = float(yaw_rad)
        self.duration_s = math.inf
        # the amplitudes of the derivatives, A w^k (the products sample() would form first)
        ax, wx, ay, wy = self.AMP_X_M, self.W_X_RAD_S, self.AMP_Y_M, self.W_Y_RAD_S
        self._k = (-ax * wx, -ay * wy, -ax * wx**2, -ay * wy**2, ax * wx**3, ay * wy**3, ax * wx**4, ay * wy**4)

    def sample(self, t_s: float) -> Reference:
        t = _check_time(t_s)
        ax, wx, ay, wy = self.AMP_X_M, self.W_X_RAD_S, self.AMP_Y_M, self.W_Y_RAD_S
        cx, sx = math.cos(wx * t), math.sin(wx * t)
        cy, sy = math.cos(wy * t), math.sin(wy * t)
        k1x, k1y, k2x, k2y, k3x, k3y, k4x, k4y = self._k
        return _reference(
            (ax * cx, ay * cy, self.Z0_M - self.CLIMB_M_S * t),
            (k1x * sx, k1y * sy, -self.CLIMB_M_S),
            (k2x * cx, k2y * cy, 0.0),
            (k3x * sx, k3y * sy, 0.0),
            (k4x * cx, k4y * cy, 0.0),
            self.yaw_rad,
        )


class HoverTrajectory(Trajectory):
    """A fixed point ``center_ned_m`` [m]; every derivative is zero. Never ends."""

    def __init__(self, center_ned_m: Sequence[float], yaw_rad: float = 0.0) -> None:
        self.center_ned_m = _vec3(center_ned_m, "center_ned_m")
        self.yaw_rad = float(yaw_rad)
        self.duration_s = math.inf

    def sample(self, t_s: float) -> Reference:
        _check_time(t_s)
        return _reference(self.center_ned_m, _ZERO3, _ZERO3, _ZERO3, _ZERO3, self.yaw_rad)


# --- periodic curves with a phase theta(t) -------------------------------------------------

def _smoothstep7(u: float) -> tuple[float, float, float, float]:
    """s(u) = 35u^4 - 84u^5 + 70u^6 - 20u^7 and its first three derivatives in u.

    s(0) = 0, s(1) = 1 and s', s'', s''' vanish at both ends, so a phase whose angular speed
    follows s has continuous jerk and snap where the ramp starts and ends.
    """
    u2 = u * u
    u3 = u2 * u
    s = u3 * u * (35.0 + u * (-84.0 + u * (70.0 - 20.0 * u)))
    s1 = u3 * (140.0 + u * (-420.0 + u * (420.0 - 140.0 * u)))
    s2 = u2 * (420.0 + u * (-1680.0 + u * (2100.0 - 840.0 * u)))
    s3 = u * (840.0 + u * (-5040.0 + u * (8400.0 - 4200.0 * u)))
    return s, s1, s2, s3


def _smoothstep7_integral(u: float) -> float:
    """Integral of ``_smoothstep7`` from 0 to u: 7u^5 - 14u^6 + 10u^7 - 2.5u^8 (1/2 at u=1)."""
    u5 = u**5
    return u5 * (7.0 + u * (-14.0 + u * (10.0 - 2.5 * u)))


class _PhaseCurve(Trajectory):
    """A closed horizontal curve ``center + f(theta)`` traversed at angular speed
    ``omega = 2 pi / period_s`` [rad/s], optionally ramped up from rest.

    With ``ramp_s > 0`` the angular speed is ``omega s(t / ramp_s)`` for t in [0, ramp_s]
    (``_smoothstep7``) and ``omega`` afterwards, so theta = omega ramp_s S(t / ramp_s) during
    the ramp and omega (t - ramp_s / 2) after it; before t = 0 the reference waits at f(0).
    Without a ramp theta = omega t for every t. Position derivatives follow from the chain
    rule (Faa di Bruno) on f and theta up to the fourth order.
    """

    def __init__(
        self,
        center_ned_m: Sequence[float],
        radius_m: float,
        period_s: float,
        ramp_s: float = 0.0,
        yaw_rad: float = 0.0,
    ) -> None:
        if not (math.isfinite(radius_m) and radius_m > 0.0):
            raise ValueError(f"radius_m: must be > 0, got {radius_m}")
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s: must be > 0, got {period_s}")
        if not (math.isfinite(ramp_s) and ramp_s >= 0.0):
            raise ValueError(f"ramp_s: must be >= 0, got {ramp_s}")
        self.center_ned_m = _vec3(center_ned_m, "center_ned_m")
        self.radius_m = float(radius_m)
        self.period_s = float(period_s)
        self.ramp_s = float(ramp_s)
        self.yaw_rad = float(yaw_rad)
        self.omega_rad_s = 2.0 * math.pi / self.period_s
        self.duration_s = math.inf

    def phase(self, t: float) -> tuple[float, float, float, float, float]:
        """theta [rad] and its first four time derivatives [rad/s^k] at t [s]."""
        w, T = self.omega_rad_s, self.ramp_s
        if T <= 0.0:
            return w * t, w, 0.0, 0.0, 0.0
        if t <= 0.0:
            return 0.0, 0.0, 0.0, 0.0, 0.0
        if t >= T:
            return w * (t - 0.5 * T), w, 0.0, 0.0, 0.0
        u = t / T
        s, s1, s2, s3 = _smoothstep7(u)
        return w * T * _smoothstep7_integral(u), w * s, w * s1 / T, w * s2 / (T * T), w * s3 / T**3

    @abc.abstractmethod
    def _curve(self, theta: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(f_x^(k), f_y^(k)) for k = 0..4: the curve's horizontal offset [m] from the
        centre and its derivatives in theta [m/rad^k]."""

    def sample(self, t_s: float) -> Reference:
        t = _check_time(t_s)
        th, d1, d2, d3, d4 = self.phase(t)
        fx, fy = self._curve(th)
        # d/dt^k f(theta(t)), k = 1..4 (Faa di Bruno)
        c11 = d1
        c21, c22 = d2, d1 * d1
        c31, c32, c33 = d3, 3.0 * d1 * d2, d1 * d1 * d1
        c41 = d4
        c42 = 3.0 * d2 * d2 + 4.0 * d1 * d3
        c43 = 6.0 * d1 * d1 * d2
        c44 = c22 * c22
        cx, cy, cz = self.center_ned_m
        return _reference(
            (cx + fx[0], cy + fy[0], cz),
            (fx[1] * c11, fy[1] * c11, 0.0),
            (fx[1] * c21 + fx[2] * c22, fy[1] * c21 + fy[2] * c22, 0.0),
            (
                fx[1] * c31 + fx[2] * c32 + fx[3] * c33,
                fy[1] * c31 + fy[2] * c32 + fy[3] * c33,
                0.0,
            ),
            (
                fx[1] * c41 + fx[2] * c42 + fx[3] * c43 + fx[4] * c44,
                fy[1] * c41 + fy[2] * c42 + fy[3] * c43 + fy[4] * c44,
                0.0,
            ),
            self.yaw_rad,
        )


class CircleTrajectory(_PhaseCurve):
    """Horizontal circle of ``radius_m`` [m] about ``center_ned_m`` at the centre's altitude,
    one lap per ``period_s`` [s], starting at centre + (radius, 0, 0) and turning from north
    towards east (clockwise seen from above). ``ramp_s`` [s]: see ``_PhaseCurve``.
    """

    def _curve(self, theta: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        r = self.radius_m
        c, s = r * math.cos(theta), r * math.sin(theta)
        return (c, -s, -c, s, c), (s, c, -s, -c, s)


class FigureEightTrajectory(_PhaseCurve):
    """Horizontal figure eight (lemniscate of Gerono) about ``center_ned_m``:

        x = cx + A sin(theta),  y = cy + (A/2) sin(2 theta),  z = cz,   A = radius_m [m],

    one full eight per ``period_s`` [s], starting at the centre heading north-east.
    ``ramp_s`` [s]: see ``_PhaseCurve``.
    """

    def _curve(self, theta: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        a = self.radius_m
        s1, c1 = a * math.sin(theta), a * math.cos(theta)
        s2, c2 = 0.5 * a * math.sin(2.0 * theta), 0.5 * a * math.cos(2.0 * theta)
        return (s1, c1, -s1, -c1, s1), (s2, 2.0 * c2, -4.0 * s2, -8.0 * c2, 16.0 * s2)


# --- waypoints -----------------------------------------------------------------------------

class WaypointTrajectory(Trajectory):
    """Minimum-jerk segments through ``points_ned_m`` [m], at rest at every waypoint.

    Segment k goes p_k -> p_{k+1} as p_k + (p_{k+1} - p_k) s(tau), tau = (t - t_k) / T_k and
    s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 (zero velocity and acceleration at both ends).
    T_k = ``segment_time_s`` if given, else max(|p_{k+1} - p_k| / cruise_speed_m_s * 1.875,
    1 s), so the peak speed of a long segment equals the cruise speed. The trajectory starts
    at t = 0; before it the first point is held, after ``duration_s`` (the sum of the T_k) the
    last. A single waypoint is a hover with ``duration_s`` = 0. Jerk is discontinuous at the
    waypoints (s'''(0) = s'''(1) = 60), as with every minimum-jerk spline.
    """

    def __init__(
        self,
        points_ned_m: Sequence[Sequence[float]],
        segment_time_s: float | None = None,
        cruise_speed_m_s: float = 1.0,
        yaw_rad: float = 0.0,
    ) -> None:
        if len(points_ned_m) == 0:
            raise ValueError("waypoints_ned_m: needs at least one waypoint")
        if segment_time_s is not None and not (
            math.isfinite(segment_time_s) and segment_time_s > 0.0
        ):
            raise ValueError(f"segment_time_s: must be > 0, got {segment_time_s}")
        if not (math.isfinite(cruise_speed_m_s) and cruise_speed_m_s > 0.0):
            raise ValueError(f"cruise_speed_m_s: must be > 0, got {cruise_speed_m_s}")
        self.points_ned_m = tuple(
            _vec3(p, f"waypoints_ned_m[{i}]") for i, p in enumerate(points_ned_m)
        )
        self.yaw_rad = float(yaw_rad)
        times = []
        for p0, p1 in zip(self.points_ned_m[:-1], self.points_ned_m[1:]):
            if segment_time_s is not None:
                times.append(float(segment_time_s))
            else:
                dist = math.dist(p0, p1)
                times.append(
                    max(dist / cruise_speed_m_s * MIN_JERK_PEAK_TO_MEAN_SPEED, MIN_SEGMENT_TIME_S)
                )
        self.segment_times_s = tuple(times)
        starts = [0.0]
        for T in times:
            starts.append(starts[-1] + T)
        self.segment_starts_s = tuple(starts[:-1])
        self.duration_s = starts[-1]

    def sample(self, t_s: float) -> Reference:
        t = _check_time(t_s)
        pts = self.points_ned_m
        if t <= 0.0 or t >= self.duration_s:
            p = pts[0] if t <= 0.0 and len(pts) > 1 else pts[-1]
            return _reference(p, _ZERO3, _ZERO3, _ZERO3, _ZERO3, self.yaw_rad)
        k = bisect.bisect_right(self.segment_starts_s, t) - 1
        T = self.segment_times_s[k]
        tau = (t - self.segment_starts_s[k]) / T
        tau2 = tau * tau
        s0 = tau2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        s1 = tau2 * (30.0 + tau * (-60.0 + 30.0 * tau)) / T
        s2 = tau * (60.0 + tau * (-180.0 + 120.0 * tau)) / (T * T)
        s3 = (60.0 + tau * (-360.0 + 360.0 * tau)) / T**3
        s4 = (-360.0 + 720.0 * tau) / T**4
        p0, p1 = pts[k], pts[k + 1]
        dx, dy, dz = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
        return _reference(
            (p0[0] + dx * s0, p0[1] + dy * s0, p0[2] + dz * s0),
            (dx * s1, dy * s1, dz * s1),
            (dx * s2, dy * s2, dz * s2),
            (dx * s3, dy * s3, dz * s3),
            (dx * s4, dy * s4, dz * s4),
            self.yaw_rad,
        )


# --- time offset and the factory -----------------------------------------------------------

class TimeShiftedTrajectory(Trajectory):
    """``inner`` sampled at t + ``offset_s`` [s]; it ends ``offset_s`` earlier (not below 0)."""

    def __init__(self, inner: Trajectory, offset_s: float) -> None:
        if not math.isfinite(offset_s):
            raise ValueError(f"time_offset_s: must be finite, got {offset_s}")
        self.inner = inner
        self.offset_s = float(offset_s)
        self.duration_s = max(inner.duration_s - self.offset_s, 0.0)

    def sample(self, t_s: float) -> Reference:
        return self.inner.sample(_check_time(t_s) + self.offset_s)


def make_trajectory(cfg: TrajectoryConfig) -> Trajectory:
    """The trajectory ``cfg.type`` describes, with ``cfg.yaw_rad`` and ``cfg.time_offset_s``.

    Raises ``ValueError`` (text "key: message") for a config it cannot build, such as
    ``waypoints`` without any waypoint.
    """
    try:
        return _build(cfg)
    except ValueError as exc:  # constructors say "key: message"; name the config section
        raise ValueError(f"trajectory.{exc}") from None


def _build(cfg: TrajectoryConfig) -> Trajectory:
    yaw = cfg.yaw_rad
    traj: Trajectory
    if cfg.type == "paper":
        traj = PaperTrajectory(yaw)
    elif cfg.type == "hover":
        traj = HoverTrajectory(cfg.center_ned_m, yaw)
    elif cfg.type == "circle":
        traj = CircleTrajectory(cfg.center_ned_m, cfg.radius_m, cfg.period_s, cfg.ramp_s, yaw)
    elif cfg.type == "figure8":
        traj = FigureEightTrajectory(
            cfg.center_ned_m, cfg.radius_m, cfg.period_s, cfg.ramp_s, yaw
        )
    elif cfg.type == "waypoints":
        traj = WaypointTrajectory(
            cfg.waypoints_ned_m, cfg.segment_time_s, cfg.cruise_speed_m_s, yaw
        )
    else:
        raise ValueError(f"type: unknown trajectory {cfg.type!r}")
    if cfg.time_offset_s != 0.0:
        traj = TimeShiftedTrajectory(traj, cfg.time_offset_s)
    return traj

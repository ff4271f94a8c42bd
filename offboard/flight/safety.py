"""The command and the guard every command passes: thrust/rate limits, the measured-tilt
limit, the geofence, the NaN/inf guard (repeat the last good command for N cycles, then
fail safe)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from offboard.flight.params import SafetyParams
from offboard.core.types import Reference, VehicleState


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

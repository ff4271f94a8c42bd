"""What the Zenoh bus carries, without Zenoh (pure: no sockets, no clocks, no threads).

Message builders (plain dicts, JSON-ready), command parsing and validation, the switchable
reference the loop flies when a trajectory command arrives, and the safe gain change of a
live :class:`~offboard.control.cascade.Cascade`. ``offboard.bus.zenoh_bus`` moves these over Zenoh;
everything here is tested without a network. The key and payload schema is in the
docstring of ``offboard.bus.zenoh_bus`` (``SCHEMA`` is its version).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from offboard import config as C
from offboard.core.params import AttitudeGains, Config, PositionGains, TrajectoryConfig
from offboard.core.trajectory import MIN_JERK_PEAK_TO_MEAN_SPEED, Trajectory, make_trajectory
from offboard.core.types import ControlOutput, Reference, VehicleState

SCHEMA = 1
GAIN_SECTIONS = ("position", "attitude")  # what <ns>/gains/** may read and change
BLEND_SPEED_M_S = 1.0  # peak speed of the blend to a new reference, unless the command says
BLEND_TIME_MIN_S = 2.0


class CommandError(ValueError):
    """A refused command; the text (one line) is the reply."""


def _l(a) -> list:
    return [float(v) for v in a]


# --- published ---------------------------------------------------------------------------

def state_message(tick: int, t_s: float, state: VehicleState, armed: Optional[bool], mode: Optional[str]) -> dict:
    """``<ns>/state``: the estimate the loop flies on (vehicle clock ``t_vehicle``)."""
    return {"schema": SCHEMA, "tick": int(tick), "t": float(t_s), "t_vehicle": float(state.t_s),
            "pos_ned_m": _l(state.pos_ned_m), "vel_ned_m_s": _l(state.vel_ned_m_s), "q_wxyz": _l(state.q_wxyz),
            "rate_frd_rad_s": _l(state.rate_frd_rad_s), "armed": armed, "mode": mode}


def control_message(tick: int, t_s: float, phase: str, out: ControlOutput, ref: Optional[Reference]) -> dict:
    """``<ns>/control``: the cascade's internals of cycle ``tick`` (the same numbers as that
    row of flight.csv: e_pos, e_att, s, K_hat, n_hat, d_hat, thrust_n, torque)."""
    lim = out.limits
    return {"schema": SCHEMA, "tick": int(tick), "t": float(t_s), "phase": phase, "valid": bool(out.valid),
            "ref_pos_ned_m": None if ref is None else _l(ref.pos_ned_m),
            "e_pos": _l(out.e_pos_ned_m), "e_vel": _l(out.e_vel_ned_m_s), "e_att": _l(out.e_att),
            "s": _l(out.s), "K_hat": _l(out.K_hat), "n_hat": _l(out.n_hat), "d_hat": _l(out.d_hat),
            "q_d_wxyz": _l(out.q_d_wxyz), "thrust_n": float(out.thrust_n), "thrust_norm": float(out.thrust_norm),
            "torque_frd_nm": _l(out.torque_frd_nm), "rate_cmd_frd_rad_s": _l(out.rate_cmd_frd_rad_s),
            "limits": {"tilt_clamped": lim.tilt_clamped, "thrust_clamped": lim.thrust_clamped,
                       "n_hat_clamped": lim.n_hat_clamped, "K_hat_clamped": lim.K_hat_clamped,
                       "bias_clamped": lim.bias_clamped, "torque_clamped": lim.torque_clamped},
            "saturated": bool(lim.thrust_clamped or lim.tilt_clamped or lim.torque_clamped)}


# --- trajectory commands -------------------------------------------------------------------

@dataclass(frozen=True)
class TrajectoryCommand:
    """A validated ``<ns>/cmd/trajectory``: the new reference and how to blend into it."""

    trajectory: Trajectory
    description: str
    blend_s: Optional[float] = None  # None: from the distance and ``speed_m_s``
    speed_m_s: float = BLEND_SPEED_M_S


def _pos_number(data: dict, key: str, where: str) -> Optional[float]:
    v = data.pop(key, None)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
        raise CommandError(f"{where}.{key}: must be a number > 0, got {v!r}")
    return float(v)


def parse_trajectory_command(payload: Any) -> TrajectoryCommand:
    """A JSON object: ``{"type": "goto", "pos_ned_m": [n, e, d], "yaw_deg": 0}``, or any
    ``trajectory`` section of the YAML presets (``{"type": "waypoints", "waypoints_ned_m":
    [...]}``, ``{"type": "circle", "center_ned_m": [...], "radius_m": 1}``, ...), validated
    by the same loader; optional ``blend_s`` / ``speed_m_s`` for the transition."""
    where = "cmd/trajectory"
    if not isinstance(payload, dict):
        raise CommandError(f"{where}: must be a JSON object, got {type(payload).__name__}")
    data = dict(payload)
    data.pop("schema", None)
    blend = _pos_number(data, "blend_s", where)
    speed = _pos_number(data, "speed_m_s", where) or BLEND_SPEED_M_S
    kind = data.get("type")
    if kind == "goto":
        extra = sorted(set(data) - {"type", "pos_ned_m", "yaw_deg"})
        if extra:
            raise CommandError(f"{where}.{extra[0]}: unknown key for goto (known: pos_ned_m, yaw_deg)")
        if "pos_ned_m" not in data:
            raise CommandError(f"{where}.pos_ned_m: goto needs a point [n, e, d] in metres")
        tc_data = {"type": "hover", "center_ned_m": data["pos_ned_m"], "yaw_deg": data.get("yaw_deg", 0.0)}
        try:
            tc = C.build(TrajectoryConfig, tc_data, where)
        except C.ConfigError as exc:
            raise CommandError(str(exc).replace("center_ned_m", "pos_ned_m")) from None
        desc = f"goto {list(tc.center_ned_m)} yaw {tc.yaw_deg:g} deg"
    else:
        try:
            tc = C.build(TrajectoryConfig, data, where)
        except C.ConfigError as exc:
            raise CommandError(str(exc)) from None
        desc = f"trajectory {tc.type}"
    try:
        traj = make_trajectory(tc)
    except ValueError as exc:
        raise CommandError(f"{where}: {exc}") from None
    return TrajectoryCommand(traj, desc, blend, speed)


class _Quintic(Trajectory):
    """Per axis the quintic from (p0, v0, a0) to (p1, v1, a1) over ``T`` [s] (yaw too): the
    minimum-jerk transition between two references, continuous to the acceleration."""

    def __init__(self, r0: Reference, r1: Reference, T: float) -> None:
        self.T = self.duration_s = float(T)
        y0 = float(r0.yaw_rad)
        y1 = y0 + math.remainder(float(r1.yaw_rad) - y0, 2.0 * math.pi)
        b0 = np.array([*r0.pos_ned_m, y0]), np.array([*r0.vel_ned_m_s, r0.yaw_rate_rad_s]), \
            np.array([*r0.acc_ned_m_s2, r0.yaw_acc_rad_s2])
        b1 = np.array([*r1.pos_ned_m, y1]), np.array([*r1.vel_ned_m_s, r1.yaw_rate_rad_s]), \
            np.array([*r1.acc_ned_m_s2, r1.yaw_acc_rad_s2])
        Tm = self.T
        A = np.array([[Tm**3, Tm**4, Tm**5], [3 * Tm**2, 4 * Tm**3, 5 * Tm**4], [6 * Tm, 12 * Tm**2, 20 * Tm**3]])
        p0, v0, a0 = b0
        p1, v1, a1 = b1
        rhs = np.stack([p1 - (p0 + v0 * Tm + 0.5 * a0 * Tm**2), v1 - (v0 + a0 * Tm), a1 - a0])
        c345 = np.linalg.solve(A, rhs)  # rows: c3, c4, c5 (per axis)
        self.c = np.stack([p0, v0, 0.5 * a0, *c345])  # 6 x 4

    def sample(self, t_s: float) -> Reference:
        t = min(max(float(t_s), 0.0), self.T)
        c = self.c
        p = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))))
        v = c[1] + t * (2 * c[2] + t * (3 * c[3] + t * (4 * c[4] + t * 5 * c[5])))
        a = 2 * c[2] + t * (6 * c[3] + t * (12 * c[4] + t * 20 * c[5]))
        j = 6 * c[3] + t * (24 * c[4] + t * 60 * c[5])
        s = 24 * c[4] + t * 120 * c[5]
        if float(t_s) >= self.T:  # after the end: at rest on the final point of the segment
            v, a, j, s = v * 0, a * 0, j * 0, s * 0
        return Reference(pos_ned_m=p[:3].copy(), vel_ned_m_s=v[:3].copy(), acc_ned_m_s2=a[:3].copy(),
                         jerk_ned_m_s3=j[:3].copy(), snap_ned_m_s4=s[:3].copy(), yaw_rad=float(p[3]),
                         yaw_rate_rad_s=float(v[3]), yaw_acc_rad_s2=float(a[3]))


class SwitchableTrajectory(Trajectory):
    """The loop's reference: ``inner`` until :meth:`switch`, then a minimum-jerk blend from
    the reference at that instant into the new trajectory (started at its own t = 0), then the
    new trajectory. Time is the mission's trajectory clock."""

    def __init__(self, inner: Trajectory) -> None:
        self._segments: list[tuple[float, Trajectory]] = [(0.0, inner)]
        self.duration_s = inner.duration_s
        self.switches = 0

    def sample(self, t_s: float) -> Reference:
        t = float(t_s)
        for t0, traj in reversed(self._segments):
            if t >= t0 or t0 == 0.0:
                return traj.sample(t - t0)
        raise AssertionError("unreachable")

    def switch(self, t_now_s: float, cmd: TrajectoryCommand) -> float:
        """Fly ``cmd`` from ``t_now_s`` on; returns the blend's duration [s]."""
        r0 = self.sample(t_now_s)
        r1 = cmd.trajectory.sample(0.0)
        if cmd.blend_s is not None:
            T = cmd.blend_s
        else:
            dist = float(np.linalg.norm(r1.pos_ned_m - r0.pos_ned_m))
            T = max(dist / cmd.speed_m_s * MIN_JERK_PEAK_TO_MEAN_SPEED, BLEND_TIME_MIN_S)
        self._segments = [s for s in self._segments if s[0] <= t_now_s]
        self._segments += [(float(t_now_s), _Quintic(r0, r1, T)), (float(t_now_s) + T, cmd.trajectory)]
        self.switches += 1
        return T


# --- gains -------------------------------------------------------------------------------

def gain_path(key_suffix: str) -> str:
    """``attitude/gamma1`` (the key after ``<ns>/gains/``) -> ``attitude.gamma1``; CommandError
    outside the gain sections."""
    parts = [p for p in key_suffix.split("/") if p]
    if not parts or parts[0] not in GAIN_SECTIONS:
        raise CommandError(f"gains/{key_suffix}: only {', '.join(GAIN_SECTIONS)} gains (e.g. gains/attitude/gamma1)")
    return ".".join(parts)


def get_gain(cfg: Config | Gains, dotted: str) -> Any:
    node: Any = C.config_to_dict(cfg)
    for p in dotted.split("."):
        if not isinstance(node, dict) or p not in node:
            raise CommandError(f"{dotted}: unknown key")
        node = node[p]
    return node


def set_gain(cfg: Config | Gains, dotted: str, value: Any) -> Config | Gains:
    """``cfg`` with one gain changed, validated as the YAML loader would (CommandError, one line)."""
    try:
        return C.replace_path(cfg, dotted, value)
    except C.ConfigError as exc:
        raise CommandError(str(exc)) from None


@dataclass(frozen=True)
class Gains:
    """The sections ``<ns>/gains/**`` reads and changes (``GAIN_SECTIONS``), as a flying
    cascade holds them (a ``Config`` has the same two attributes: either can be read)."""

    position: PositionGains
    attitude: AttitudeGains


def gains_of(cascade) -> Gains:
    """The gains a cascade flies with (``Cascade.position_gains``, ``attitude_gains``)."""
    return Gains(cascade.position_gains, cascade.attitude_gains)


def rebuild_cascade(old, gains):
    """A new Cascade with ``gains`` (a :class:`Gains` or a ``Config``: its ``position`` and
    ``attitude``) on ``old``'s vehicle, carrying over ``old``'s adaptive estimates (K_hat,
    n_hat, d_hat), its desired-rate filter (if its parameters are unchanged) and its last
    output, so the change takes effect on the next cycle without a reset."""
    from offboard.control.cascade import Cascade

    new = Cascade(old.vehicle, gains.position, gains.attitude, old.gravity_m_s2)
    new.adopt_state(old)
    return new

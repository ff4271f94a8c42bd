"""One control cycle and what a flight leaves, the same for the pymavlink and the MAVSDK
runners: the command a cycle sends (:class:`CycleCommand`), the CSV row
(:func:`record_cycle`), the time axis, the figures and the acceptance of the result."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable, Optional

import numpy as np

from offboard.control.base import Controller
from offboard.core.geometry import yaw_of_q
from offboard.core.metrics import flight_figures
from offboard.core.types import ControlOutput, Reference
from offboard.flight.mission import PHASE_CODE, Mission, Phase, Setpoint
from offboard.flight.outputs import command_of, ground_command, idle_command
from offboard.flight.safety import Command, SafetyError, SafetyGuard
from offboard.flight.timing import VehicleClock


TRACK_PHASES = (Phase.TAKEOFF, Phase.FLY)


@dataclass
class CycleCommand:
    """What one cycle sends, the same for the pymavlink and the MAVSDK runners: while the
    mission tracks, the controller runs on each new vehicle state and the last command is
    repeated between states; on the ground the idle command; every command passes the
    safety guard, and a refusal goes to the mission at once (its FAILSAFE act is returned).
    ``controller`` may be replaced between cycles (a gain change over the bus)."""

    controller: Controller
    guard: SafetyGuard
    vclock: VehicleClock
    authority: tuple
    idle_thrust: float
    carry_reference: bool = False  # the `position` output: the command carries the reference
    last_state_t: Optional[float] = None
    last_cmd: Optional[Command] = None  # the last command actually sent (set by the runner)
    last_out: Optional[ControlOutput] = None

    def decide(self, act, obs, state, fresh: bool, mission: Mission):
        """(act, cmd, out, dt, new_state) for this cycle; cmd None: send nothing."""
        new_state = state is not None and state.t_s != self.last_state_t
        cmd = out = None
        dt = 0.0
        if act.setpoint == Setpoint.TRACK and fresh and act.reference is not None:
            if new_state:
                dt = self.vclock.step(state.t_s)
                self.last_state_t = state.t_s
                out = self.controller.update(state, act.reference, dt, hold=act.ground_hold)
                self.last_out = out
                if not out.valid:
                    raw = _nan_command()
                elif self.carry_reference:  # the autopilot flies the reference itself
                    raw = replace(command_of(out, self.authority), reference=act.reference)
                elif act.ground_hold:
                    raw = ground_command(out.thrust_norm, yaw_of_q(state.q_wxyz))
                else:
                    raw = command_of(out, self.authority)
            else:
                raw = self.last_cmd
            if raw is not None:
                try:
                    cmd = self.guard.filter(raw, in_flight=act.phase in TRACK_PHASES or act.phase == Phase.FAILSAFE)
                except SafetyError as exc:
                    act = mission.step(replace(obs, error=str(exc)))
        elif act.setpoint == Setpoint.IDLE and fresh:
            if new_state:
                self.vclock.step(state.t_s)
                self.last_state_t = state.t_s
            cmd = idle_command(self.idle_thrust)
            if self.carry_reference:  # the autopilot's own position control: stay where it is
                z = np.zeros(3)
                cmd = replace(cmd, reference=Reference(state.pos_ned_m.copy(), z, z, yaw_rad=yaw_of_q(state.q_wxyz)))
        return act, cmd, out, dt, new_state

    def logged_output(self, out, act):
        """The controller output a CSV row shows: this cycle's, else the last one while tracking."""
        return out if out is not None else (self.last_out if act.setpoint == Setpoint.TRACK else None)


@dataclass(frozen=True)
class RunOptions:
    """How :func:`fly` was called: the flight's length, the clock, Ctrl-C, the log, progress."""

    duration_s: Optional[float]
    clock: Callable[[], float]
    interrupt: Callable[[], Optional[str]]
    log: Callable[[str], None]
    progress_s: Optional[float]


@dataclass
class FlightResult:
    exit_code: int
    reason: str
    figures: dict
    loop: dict
    mode_changes: list
    phases: list
    columns: dict = field(default_factory=dict)
    flavour: str = ""
    wall_s: float = 0.0


class Record:
    def __init__(self) -> None:
        self.columns: dict[str, list] = {}

    def add(self, **values) -> None:
        for k, v in values.items():
            self.columns.setdefault(k, []).append(v)


_NAN3 = np.full(3, np.nan)
_NAN4 = np.full(4, np.nan)


def progress_line(elapsed_s: float, act, state, out) -> str:
    """A line while a phase goes on: elapsed wall time, phase, position error now (from the
    reference, else from the controller's last output)."""
    err = None
    if state is not None and act.reference is not None:
        err = float(np.linalg.norm(state.pos_ned_m - act.reference.pos_ned_m))
    elif out is not None:
        err = float(np.linalg.norm(out.e_pos_ned_m))
    what = f", position error {err:.3g} m" if err is not None and math.isfinite(err) else ""
    t = f", t = {act.traj_t_s:.1f} s" if act.traj_t_s is not None else ""
    return f"{elapsed_s:5.0f} s  {act.phase.value}{t}{what}"


def flight_time_axis(cols: dict, fly0: Optional[float]) -> dict:
    """flight.csv's ``t``: the vehicle's clock from the start of FLY (negative before it), one
    monotonic axis through every phase (during a flight the mission sees the reference's own
    clock, which waits on the ground and restarts at FLY). A flight that never reached FLY
    counts from its first tracked cycle; rows without a state keep NaN."""
    if not cols or "t_vehicle" not in cols:
        return cols
    tv = np.asarray(cols["t_vehicle"], dtype=float)
    if fly0 is None:
        track = np.isin(cols["phase"], [PHASE_CODE[p] for p in TRACK_PHASES]) & np.isfinite(tv)
        if not track.any():
            return cols
        fly0 = float(tv[track][0])
    return {**cols, "t": tv - fly0}


def record_cycle(rec: Record, *, wall, tick, act, state, new_state, fly0, dt, out, cmd, work_ms,
                 latency_ms) -> None:
    """One row of flight.csv (shared by the pymavlink and the MAVSDK runners)."""
    o, ref = out, act.reference
    rec.add(
        wall=wall, tick=tick, phase=PHASE_CODE[act.phase], phase_name=act.phase.value, new_state=bool(new_state),
        t_vehicle=np.nan if state is None else state.t_s,
        t=(state.t_s - fly0) if (state is not None and fly0 is not None)
        else (np.nan if act.traj_t_s is None else act.traj_t_s),
        dt=dt, pos=_NAN3 if state is None else state.pos_ned_m, vel=_NAN3 if state is None else state.vel_ned_m_s,
        q=_NAN4 if state is None else state.q_wxyz, rate=_NAN3 if state is None else state.rate_frd_rad_s,
        ref_pos=_NAN3 if ref is None else ref.pos_ned_m, ref_vel=_NAN3 if ref is None else ref.vel_ned_m_s,
        q_d=_NAN4 if o is None else o.q_d_wxyz, e_pos=_NAN3 if o is None else o.e_pos_ned_m,
        e_vel=_NAN3 if o is None else o.e_vel_ned_m_s, e_att=_NAN3 if o is None else o.e_att,
        s=_NAN3 if o is None else o.s, K_hat=_NAN3 if o is None else o.K_hat,
        n_hat=_NAN3 if o is None else o.n_hat, d_hat=_NAN3 if o is None else o.d_hat,
        thrust_n=np.nan if o is None else o.thrust_n, torque=_NAN3 if o is None else o.torque_frd_nm,
        saturated=bool(o is not None and (o.limits.thrust_clamped or o.limits.tilt_clamped
                                          or o.limits.torque_clamped)),
        cmd_rate=_NAN3 if cmd is None else cmd.rate_frd_rad_s, cmd_q=_NAN4 if cmd is None else cmd.q_d_wxyz,
        cmd_torque=_NAN3 if cmd is None else cmd.torque_norm,
        cmd_thrust=np.nan if cmd is None else cmd.thrust_norm,
        work_ms=work_ms, latency_ms=latency_ms,
    )


def _nan_command() -> Command:
    n = np.full(3, np.nan)
    return Command(n, np.full(4, np.nan), math.nan, n, math.nan)


def result_figures(cols: dict, cfg) -> dict:
    """The figures of ``simulate`` over the FLY phase's fresh cycles (t = trajectory clock)."""
    if not cols:
        return {}
    sel = (cols["phase"] == PHASE_CODE[Phase.FLY]) & cols["new_state"].astype(bool)
    sel &= np.isfinite(cols["e_pos"]).all(axis=1)
    K0 = float(min(cfg.attitude.K_hat0))
    # A flight shorter than twice the preset's settle time is judged on its second half
    # (the mission takes off to the trajectory's start, so there is no initial offset).
    t_fly = cols["t"][sel]
    span = float(t_fly[-1] - t_fly[0]) if len(t_fly) > 1 else 0.0
    settle = min(cfg.sim.settle_time_s, 0.5 * span)
    att_settle = min(cfg.sim.att_settle_time_s, 0.5 * span)
    f = flight_figures(cols["t"][sel], cols["e_pos"][sel], cols["e_att"][sel], cols["s"][sel],
                       cols["torque"][sel], cols["K_hat"][sel] if sel.any() else np.zeros((1, 3)),
                       cols["n_hat"][sel] if sel.any() else np.zeros((1, 3)), cols["saturated"][sel],
                       cols["pos"][sel], t_fly[0] + settle if span else settle,
                       t_fly[0] + att_settle if span else att_settle,
                       cfg.acceptance.reach_threshold, cfg.attitude.mu1, K0, 0,
                       bool(sel.any() and not np.isfinite(cols["cmd_thrust"][sel]).all()))
    return {**f.as_dict(), "settle_time_s": settle, "att_settle_time_s": att_settle}


SAFE_END_REASONS = ("landed", "holding")  # FlightResult.reason of a flight that ended as planned


def accepted(figures: dict, cfg, reason: str) -> bool:
    """The acceptance bounds, for a flight that ended as planned (``reason`` "landed" or
    "holding"; a failsafe, a timeout or an interrupt is never accepted, however well it
    tracked before). The ``position`` output (the autopilot's own position control) is
    judged on position alone (the controller's attitude error is not what it flies)."""
    if reason not in SAFE_END_REASONS:
        return False
    acc = cfg.acceptance
    pos_ok = bool(figures and not figures.get("nan") and figures.get("pos_rmse_settled_m") is not None
                  and figures["pos_rmse_settled_m"] <= acc.pos_rmse_settled_m_max)
    if cfg.controller.output == "position":
        return pos_ok
    return bool(pos_ok and figures.get("att_err_max_settled") is not None
                and figures["att_err_max_settled"] <= acc.att_err_max_settled_max)

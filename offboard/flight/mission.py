"""The mission sequence as an explicit state machine (pure: observations in, actions out).

    WAIT_ESTIMATE -> STREAM_WARMUP -> ARM -> SWITCH_MODE -> TAKEOFF -> FLY -> HOLD | LAND
                                                                         LAND -> DISARM -> DONE
    any error, staleness, guard or interrupt -> FAILSAFE (Hold or Land first, then exit 1)
    the vehicle leaves OFFBOARD on its own in TAKEOFF or FLY (its failsafe) -> FAILSAFE

The vehicle's own failsafe (``mission.autopilot_failsafe``, default "accept"): when the
autopilot takes the vehicle out of OFFBOARD / GUIDED by itself (PX4's offboard loss: RTL
after COM_OF_LOSS_T with its default COM_OBL_RC_ACT and no manual control), the flight ends
failsafe with the mode named ("vehicle in AUTO.RTL, left to the autopilot"), and nothing is
commanded over it when the mode is one of :func:`offboard.mavlink.modes.safe_end_modes` or a pilot
mode. Our own failsafe (stale telemetry, a guard, Ctrl-C ...) asks for LAND or HOLD; when
the vehicle is already in a safe end mode that request is not sent. PX4 may run its own
offboard-loss failsafe while our telemetry is stale (the setpoints stop with it): after
``PX4_OFFBOARD_LOSS_S`` of staleness no mode request is sent and none of the setpoints that
would take PX4 back into OFFBOARD, and once the telemetry is back ``MODE_SETTLE_S`` passes
(a HEARTBEAT) before the mode is judged. "override" keeps the older behaviour: LAND or HOLD
is asked for whatever the autopilot chose.

ArduCopter switches to GUIDED before it arms (SWITCH_MODE -> ARM): it refuses to arm in
some modes (LAND: "Arm: LAND mode not armable"), and the refusal's reason, sent as
STATUSTEXT, is named in the failure line. PX4 arms first, then enters OFFBOARD.

Take-off from the ground: straight up to ``takeoff_climb_m`` (or the trajectory start's
altitude if higher) before any lateral motion. Until the vehicle has left the ground (the
autopilot's landed state says so, or it rose ``liftoff_height_m`` or climbs at
``liftoff_speed_m_s``) the action carries ``ground_hold``: the runner then commands level
attitude and zero body rates with the controller's thrust, and holds every adaptive
estimate. An autopilot's own rate loop integrates any rate asked for while the ground holds
the vehicle (ArduCopter's attitude target wound to 165 deg of roll that way) and releases it
at lift-off.

PX4's offboard protocol (docs/autopilots.md, "Offboard"): OFFBOARD is entered only while a
setpoint fresher than COM_OF_LOSS_T (1 s) exists, so setpoints stream for ``warmup_s``
(>= 1 s) before the switch; the switch is a MAV_CMD_DO_SET_MODE (176) confirmed by the
HEARTBEAT's custom_mode (not by the ACK alone), retried on TEMPORARILY_REJECTED or silence.
Arming is MAV_CMD_COMPONENT_ARM_DISARM (400) param1 = 1, confirmed by base_mode's
SAFETY_ARMED bit. ArduCopter takes the same commands, with GUIDED for OFFBOARD.

The machine never touches a socket or a clock: the runner (``offboard.flight.mavlink_flight``) gives it an
:class:`Observation` per cycle and executes the :class:`Action` it returns (which setpoint
to stream, which COMMAND_LONG to send).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Optional

import numpy as np

from offboard.mavlink import modes
from offboard.flight.params import MissionParams
from offboard.core.mission_types import (EXIT_DONE, EXIT_FAILSAFE, MAV_LANDED_STATE_ON_GROUND,  # noqa: F401 (re-exported)
                                    PHASE_CODE, Ack, Action, Observation, Phase, Setpoint)
from offboard.mavlink.modes import Flavour
from offboard.core.geometry import yaw_of_q
from offboard.core.trajectory import HoverTrajectory, Trajectory, WaypointTrajectory
from offboard.core.types import Reference

MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_IN_PROGRESS = 5
# PX4's COM_OF_LOSS_T default: this long without setpoints, PX4 runs its own offboard-loss failsafe
PX4_OFFBOARD_LOSS_S = 1.0
# after a stale stretch that long: wait for a HEARTBEAT (1 Hz) before judging the vehicle's mode
MODE_SETTLE_S = 1.5
# the vehicle out of OFFBOARD this long before it counts as its own switch: an error that comes
# with the mode change (a reboot: its HEARTBEAT is sent at once, its clock step comes with the
# next state) is ours to handle first
LEFT_OFFBOARD_CONFIRM_S = 0.2


class TakeoffPath(Trajectory):
    """A take-off path whose heading turns from ``yaw0_rad`` (the vehicle's, held through the
    climb) to ``yaw1_rad`` (the trajectory's) between ``turn_start_s`` and ``turn_end_s`` by
    the shortest way, on a minimum-jerk profile (rate and acceleration zero at both ends)."""

    def __init__(self, path: Trajectory, yaw0_rad: float, yaw1_rad: float, turn_start_s: float,
                 turn_end_s: float) -> None:
        self.path, self.yaw0 = path, float(yaw0_rad)
        self.dyaw = math.remainder(float(yaw1_rad) - self.yaw0, 2.0 * math.pi)
        self.t0, self.t1 = float(turn_start_s), max(float(turn_end_s), float(turn_start_s) + 1e-3)
        self.duration_s = path.duration_s

    def sample(self, t_s: float) -> Reference:
        ref = self.path.sample(t_s)
        T = self.t1 - self.t0
        u = min(max((t_s - self.t0) / T, 0.0), 1.0)
        s = u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)
        ds = 30.0 * u * u * (1.0 - u) ** 2 / T
        dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (T * T)
        return replace(ref, yaw_rad=math.remainder(self.yaw0 + self.dyaw * s, 2.0 * math.pi),
                       yaw_rate_rad_s=self.dyaw * ds, yaw_acc_rad_s2=self.dyaw * dds)


class LeadIn(Trajectory):
    """The take-off path, then over its last ``lead_s`` (the settle time, from ``t_start_s``)
    a degree-7 polynomial per axis from rest at the trajectory's start point to that same
    point with the trajectory's initial velocity, acceleration and jerk: the reference is
    continuous up to its jerk where FLY takes over, so the desired attitude (from the
    acceleration) and its rate (from the jerk) are too. (Ending at rest instead, the paper's
    trajectory starts with 0.17 m/s^2 of acceleration: a 0.9 deg step of the desired tilt,
    which the desired-rate filter turned into a 28 N m roll-torque spike. With the default
    3 s, ``offboard demo`` stays below 1.6 N m and 0.21 deg of attitude error around the
    switch; a 1 s lead-in rang at +-11 N m and +-2.5 deg of roll on the bundled vehicle.)"""

    def __init__(self, path: Trajectory, first: Reference, t_start_s: float, lead_s: float) -> None:
        self.path, self.t0, self.T = path, float(t_start_s), float(lead_s)
        self.duration_s = path.duration_s + self.T
        self.p0 = np.asarray(first.pos_ned_m, dtype=float)
        T = self.T
        j0 = np.zeros(3) if first.jerk_ned_m_s3 is None else np.asarray(first.jerk_ned_m_s3, float)
        rhs = np.vstack([np.zeros(3), np.asarray(first.vel_ned_m_s, float), np.asarray(first.acc_ned_m_s2, float),
                         j0])
        # p(s) = p0 + sum c_k s^k, k = 4..7, s in [0, T]: at rest at s = 0; p, v, a, jerk at T as the trajectory's
        k = np.arange(4, 8)
        A = np.array([T ** k, k * T ** (k - 1), k * (k - 1) * T ** (k - 2), k * (k - 1) * (k - 2) * T ** (k - 3)])
        self.c = np.linalg.solve(A, rhs)  # a row per power 4..7, a column per axis

    def sample(self, t_s: float) -> Reference:
        ref = self.path.sample(t_s)
        s = min(max(t_s - self.t0, 0.0), self.T)
        if s <= 0.0:
            return ref
        k = np.arange(4, 8)[:, None]
        c = self.c
        return replace(ref, pos_ned_m=self.p0 + (c * s ** k).sum(0), vel_ned_m_s=(c * k * s ** (k - 1)).sum(0),
                       acc_ned_m_s2=(c * k * (k - 1) * s ** (k - 2)).sum(0),
                       jerk_ned_m_s3=(c * k * (k - 1) * (k - 2) * s ** (k - 3)).sum(0),
                       snap_ned_m_s4=(c * k * (k - 1) * (k - 2) * (k - 3) * s ** (k - 4)).sum(0))


class _Attempt:
    """One command until a confirmation: send, re-send every ``timeout_s`` (a rejection
    waits for the next slot), give up after ``1 + retries`` sends."""

    def __init__(self, what: str, cmd: int, params: tuple[float, ...], timeout_s: float, retries: int) -> None:
        self.what, self.cmd, self.params = what, cmd, params
        self.timeout_s, self.retries = timeout_s, retries
        self.sends = 0
        self.sent_at: Optional[float] = None
        self.first_sent_at: Optional[float] = None
        self.last_result: Optional[int] = None

    def step(self, obs: Observation) -> tuple[Optional[tuple[int, tuple[float, ...]]], Optional[str]]:
        """(command to send now or None, failure reason or None)."""
        ack = obs.acks.get(self.cmd)
        if ack is not None and self.sent_at is not None and ack.rx_s >= self.sent_at:
            self.last_result = ack.result
        if self.sent_at is None or obs.now_s - self.sent_at >= self.timeout_s:
            if self.sends > self.retries:
                res = "no COMMAND_ACK" if self.last_result is None else f"last MAV_RESULT {self.last_result}"
                said = [text for rx, text in obs.texts if rx >= self.first_sent_at]
                why = f": the autopilot says \"{said[-1]}\"" if said else ""
                return None, f"{self.what} not confirmed after {self.sends} attempts ({res}){why}"
            self.sends += 1
            self.sent_at = obs.now_s
            if self.first_sent_at is None:
                self.first_sent_at = obs.now_s
            return (self.cmd, self.params), None
        return None, None


class Mission:
    """The sequence for one flight. ``step(obs)`` once per loop cycle."""

    def __init__(self, p: MissionParams, flavour: Flavour, trajectory: Trajectory, duration_s: float,
                 failsafe_mode: str = "land", autopilot_takeoff: bool = False) -> None:
        """``autopilot_takeoff``: on a ground start the climb is the autopilot's own
        (MAV_CMD_NAV_TAKEOFF, ArduCopter GUIDED: it does not leave the ground for position
        targets); the reference then goes on from the top of the climb."""
        self.p = p
        self.autopilot_takeoff = autopilot_takeoff
        self._ap_takeoff_sent: Optional[float] = None
        self._ap_takeoff_done = False
        self.flavour = flavour
        self.trajectory = trajectory
        self.duration_s = float(duration_s)
        self.failsafe_mode = failsafe_mode
        self.phase = Phase.WAIT_ESTIMATE
        self.t_phase = None  # local time the phase began
        self.history: list[tuple[float, Phase]] = []
        self.reason = ""
        self._attempt: Optional[_Attempt] = None
        self._hold_ref: Optional[Trajectory] = None  # position hold before the takeoff
        self._takeoff_traj: Optional[Trajectory] = None
        self._takeoff_t0: Optional[float] = None  # vehicle time
        self._takeoff_tv: Optional[float] = None  # vehicle time of the last TAKEOFF step
        self._tt = 0.0  # the take-off clock [s] (waits on the ground, see _takeoff_step)
        self._takeoff_len = 0.0
        self._climb_len = 0.0  # the vertical segment's duration (0: none)
        self._ground_z = 0.0  # NED z where the takeoff began
        self._airborne = False
        self._fly_t0: Optional[float] = None  # vehicle time (trajectory epoch)
        self._ground_start = True
        self._failsafe_done = False
        self._start_s: Optional[float] = None
        self._end_ref: Optional[Reference] = None
        self._fs_ref: Optional[Reference] = None
        self._land_since: Optional[float] = None
        self._operator_arm = False
        self._last_fresh_s: Optional[float] = None  # local time of the latest fresh state
        self._lapse_end_s: Optional[float] = None  # when fresh telemetry came back after a long stale stretch
        self._autopilot_switched = False  # the vehicle left OFFBOARD by itself while we flew
        self._seen_armed = False
        self._left_since: Optional[float] = None  # first seen out of OFFBOARD in TAKEOFF / FLY

    # --- helpers ------------------------------------------------------------------------------

    def _enter(self, phase: Phase, now_s: float) -> None:
        self.phase = phase
        self.t_phase = now_s
        self._attempt = None
        self.history.append((now_s, phase))

    def _mode_cmd(self, name: str, armed: bool) -> tuple[int, tuple[float, ...]]:
        return MAV_CMD_DO_SET_MODE, modes.do_set_mode_params(self.flavour, name, armed)

    def _attempt_for(self, what: str, cmd: tuple[int, tuple[float, ...]]) -> _Attempt:
        if self._attempt is None:
            self._attempt = _Attempt(what, cmd[0], cmd[1], self.p.command_timeout_s, self.p.command_retries)
        return self._attempt

    def _fail(self, obs: Observation, reason: str) -> Action:
        self.reason = reason
        self._enter(Phase.FAILSAFE, obs.now_s)
        return self._failsafe(obs)

    def _pre_flight_setpoint(self, obs: Observation) -> tuple[Setpoint, Optional[Reference]]:
        if self._ground_start:
            return Setpoint.IDLE, None
        return Setpoint.TRACK, self._hold_ref.sample(0.0) if self._hold_ref else None

    @property
    def fly_epoch_vehicle_s(self) -> Optional[float]:
        return self._fly_t0

    # --- the machine ------------------------------------------------------------------------

    def step(self, obs: Observation) -> Action:
        if self._start_s is None:
            self._start_s = obs.now_s
            self._enter(Phase.WAIT_ESTIMATE, obs.now_s)
        self._seen_armed = self._seen_armed or bool(obs.armed)
        if obs.fresh:
            if self._last_fresh_s is not None and obs.now_s - self._last_fresh_s >= PX4_OFFBOARD_LOSS_S:
                self._lapse_end_s = obs.now_s
            self._last_fresh_s = obs.now_s
        if self.phase == Phase.DONE:
            return Action(Phase.DONE, finished=True, exit_code=EXIT_DONE)
        if self.phase == Phase.FAILSAFE:
            return self._failsafe(obs)
        if obs.interrupt:
            return self._fail(obs, obs.interrupt)
        if obs.error:
            return self._fail(obs, obs.error)
        if self.phase not in (Phase.WAIT_ESTIMATE,) and not obs.fresh:
            return self._fail(obs, "telemetry stale")
        if self.phase in (Phase.TAKEOFF, Phase.FLY) and self._left_offboard(obs):
            self._left_since = obs.now_s if self._left_since is None else self._left_since
            if obs.now_s - self._left_since >= LEFT_OFFBOARD_CONFIRM_S:
                return self._autopilot_switch(obs)
        else:
            self._left_since = None
        if obs.operator:
            self._operator(obs)
        handler = {
            Phase.WAIT_ESTIMATE: self._wait_estimate, Phase.STREAM_WARMUP: self._stream_warmup,
            Phase.ARM: self._arm, Phase.SWITCH_MODE: self._switch_mode, Phase.TAKEOFF: self._takeoff_step,
            Phase.FLY: self._fly, Phase.HOLD: self._hold, Phase.LAND: self._land, Phase.DISARM: self._disarm,
        }[self.phase]
        return handler(obs)

    def _wait_estimate(self, obs: Observation) -> Action:
        if obs.state is not None and obs.fresh and obs.armed is not None:
            self._ground_start = obs.on_ground()
            p0 = obs.state.pos_ned_m
            self._hold_ref = HoverTrajectory(tuple(float(v) for v in p0), 0.0)
            self._enter(Phase.STREAM_WARMUP, obs.now_s)
            return self._stream_warmup(obs)
        if obs.now_s - self.t_phase > self.p.estimate_timeout_s:
            why = f" ({obs.missing})" if obs.missing else (" (telemetry stale)" if obs.state is not None else "")
            return self._fail(obs, f"no valid position and attitude estimate within {self.p.estimate_timeout_s:g} s{why}")
        return Action(Phase.WAIT_ESTIMATE)

    @property
    def _mode_first(self) -> bool:
        """ArduCopter: GUIDED, then arm. PX4: arm, then OFFBOARD."""
        return self.flavour == "ardupilot"

    def _stream_warmup(self, obs: Observation) -> Action:
        sp, ref = self._pre_flight_setpoint(obs)
        if obs.now_s - self.t_phase >= self.p.warmup_s:
            if self._mode_first:
                self._enter(Phase.SWITCH_MODE, obs.now_s)
                return self._switch_mode(obs)
            self._enter(Phase.ARM, obs.now_s)
            return self._arm(obs)
        return Action(Phase.STREAM_WARMUP, sp, ref)

    def _arm(self, obs: Observation) -> Action:
        sp, ref = self._pre_flight_setpoint(obs)
        if obs.armed:
            if self._mode_first:
                self._enter(Phase.TAKEOFF, obs.now_s)
                return self._takeoff_step(obs)
            self._enter(Phase.SWITCH_MODE, obs.now_s)
            return self._switch_mode(obs)
        if not self.p.arm and not self._operator_arm:  # the pilot (or the operator) arms
            limit = self.p.command_timeout_s * (self.p.command_retries + 1)
            if obs.now_s - self.t_phase > limit:
                return self._fail(obs, f"vehicle not armed within {limit:g} s (mission.arm is false)")
            return Action(Phase.ARM, sp, ref)
        cmd, err = self._attempt_for("arming", (MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0))).step(obs)
        if err:
            return self._fail(obs, err)
        return Action(Phase.ARM, sp, ref, command=cmd)

    def _switch_mode(self, obs: Observation) -> Action:
        sp, ref = self._pre_flight_setpoint(obs)
        target = modes.offboard_mode(self.flavour)
        if obs.mode == target:
            if self._mode_first and not obs.armed:
                self._enter(Phase.ARM, obs.now_s)
                return self._arm(obs)
            self._enter(Phase.TAKEOFF, obs.now_s)
            return self._takeoff_step(obs)
        cmd, err = self._attempt_for(f"switch to {target}", self._mode_cmd(target, bool(obs.armed))).step(obs)
        if err:
            return self._fail(obs, err)
        return Action(Phase.SWITCH_MODE, sp, ref, command=cmd)

    def _takeoff_path(self, p0: np.ndarray, yaw0: float) -> None:
        """From ``p0`` to the trajectory's start: on a ground start straight up first (to
        ``takeoff_climb_m`` above ``p0``, or the start's altitude if that is higher), then
        across at that altitude, then to the start; minimum-jerk segments at rest at each
        corner (peak speed ``takeoff_speed_m_s``)."""
        first = self.trajectory.sample(0.0)
        start = first.pos_ned_m
        pts = [tuple(float(v) for v in p0)]
        if self._ground_start:
            z_up = min(float(start[2]), float(p0[2]) - self.p.takeoff_climb_m)  # NED: up is negative
            for corner in ((p0[0], p0[1], z_up), (start[0], start[1], z_up)):
                if math.dist(corner, pts[-1]) > 1e-3:
                    pts.append(tuple(float(v) for v in corner))
        if math.dist(tuple(start), pts[-1]) > 1e-3:
            pts.append(tuple(float(v) for v in start))
        self._climb_len = 0.0
        if len(pts) == 1:
            self._takeoff_len = 0.0
            self._takeoff_traj = HoverTrajectory(pts[0], first.yaw_rad)
            return
        if len(pts) == 2 and not self._ground_start:  # in the air: one segment, as before
            seg = max(math.dist(pts[0], pts[1]) / self.p.takeoff_speed_m_s * 1.875, self.p.takeoff_time_min_s)
            self._takeoff_traj = WaypointTrajectory(pts, segment_time_s=seg, yaw_rad=first.yaw_rad)
        else:
            self._takeoff_traj = WaypointTrajectory(pts, cruise_speed_m_s=self.p.takeoff_speed_m_s,
                                                    yaw_rad=first.yaw_rad)
            if pts[1][0] == pts[0][0] and pts[1][1] == pts[0][1]:
                self._climb_len = self._takeoff_traj.segment_times_s[0]
        self._takeoff_len = self._takeoff_traj.duration_s
        if self.p.takeoff_settle_s > 0.0:  # the settle time leads into the trajectory's motion
            self._takeoff_traj = LeadIn(self._takeoff_traj, first, self._takeoff_len, self.p.takeoff_settle_s)
        if self._ground_start:  # hold the heading the vehicle has through the climb, turn after it
            self._takeoff_traj = TakeoffPath(self._takeoff_traj, yaw0, first.yaw_rad, self._climb_len,
                                             self._takeoff_len + self.p.takeoff_settle_s)

    def _on_ground_now(self, obs: Observation) -> bool:
        """TAKEOFF: has the vehicle not left the ground yet? Latched once it has."""
        if self._airborne or not self._ground_start:
            return False
        st = obs.state
        height = self._ground_z - float(st.pos_ned_m[2])
        climb = -float(st.vel_ned_m_s[2])
        if height > 3.0 * self.p.liftoff_height_m:
            self._airborne = True  # clearly up, whatever a land detector still says
        elif obs.landed_state == MAV_LANDED_STATE_ON_GROUND:
            return True
        elif height > self.p.liftoff_height_m or climb > self.p.liftoff_speed_m_s:
            self._airborne = True
        return not self._airborne

    def _takeoff_step(self, obs: Observation) -> Action:
        t_v = obs.state.t_s
        if self._takeoff_traj is None:
            p0 = obs.state.pos_ned_m if self._hold_ref is None else self._hold_ref.sample(0.0).pos_ned_m
            self._ground_z = float(obs.state.pos_ned_m[2])
            if not self.p.takeoff and self._ground_start:
                return self._fail(obs, "on the ground and mission.takeoff is false")
            if not self.p.takeoff:
                start = self.trajectory.sample(0.0)
                self._takeoff_len = 0.0
                self._takeoff_traj = HoverTrajectory(tuple(float(v) for v in start.pos_ned_m), start.yaw_rad)
            else:
                self._takeoff_path(p0, yaw_of_q(obs.state.q_wxyz))
            self._takeoff_t0 = self._takeoff_tv = t_v
            self._tt = 0.0
        if self.autopilot_takeoff and self._ground_start and not self._ap_takeoff_done and self._climb_len > 0:
            return self._autopilot_climb(obs)
        hold = self._on_ground_now(obs)
        # the take-off clock: on the ground it waits while the reference is ground_lead_m up
        # (an autopilot spools its motors up before the vehicle can leave; the reference must
        # not run away meanwhile), then it runs on
        step = t_v - self._takeoff_tv
        self._takeoff_tv = t_v
        if not (hold and self._ground_z - float(self._takeoff_traj.sample(self._tt).pos_ned_m[2])
                >= self.p.ground_lead_m):
            self._tt += step
        tt = self._tt
        if hold and t_v - self._takeoff_t0 > self._climb_len + self.p.liftoff_timeout_s:
            return self._fail(obs, f"no lift-off within {self._climb_len + self.p.liftoff_timeout_s:.1f} s of "
                                   f"the climb's start (check the hover throttle and the thrust limits)")
        if tt >= self._takeoff_len + (self.p.takeoff_settle_s if self._takeoff_len > 0 else 0.0):
            self._fly_t0 = t_v
            self._enter(Phase.FLY, obs.now_s)
            return self._fly(obs)
        return Action(Phase.TAKEOFF, Setpoint.TRACK, self._takeoff_traj.sample(tt), traj_t_s=tt - self._takeoff_len,
                      ground_hold=hold)

    def _autopilot_climb(self, obs: Observation) -> Action:
        """MAV_CMD_NAV_TAKEOFF to the top of the vertical segment; stream nothing meanwhile."""
        top = self._takeoff_traj.sample(self._climb_len).pos_ned_m
        height = self._ground_z - float(top[2])
        if float(obs.state.pos_ned_m[2]) <= float(top[2]) + 0.1:
            self._ap_takeoff_done, self._airborne = True, True
            self._tt = self._climb_len
            self._takeoff_tv = obs.state.t_s
            return Action(Phase.TAKEOFF, Setpoint.TRACK, self._takeoff_traj.sample(self._tt),
                          traj_t_s=self._tt - self._takeoff_len)
        ack = obs.acks.get(MAV_CMD_NAV_TAKEOFF)
        accepted = ack is not None and self._ap_takeoff_sent is not None and ack.rx_s >= self._ap_takeoff_sent \
            and ack.result == MAV_RESULT_ACCEPTED
        limit = self._climb_len + self.p.liftoff_timeout_s + 10.0
        if obs.now_s - self.t_phase > limit:
            return self._fail(obs, f"the autopilot's take-off to {height:.1f} m not done within {limit:.0f} s")
        cmd = None
        if not accepted and (self._ap_takeoff_sent is None or obs.now_s - self._ap_takeoff_sent >= self.p.command_timeout_s):
            self._ap_takeoff_sent = obs.now_s
            cmd = (MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, math.nan, 0.0, 0.0, height))
        return Action(Phase.TAKEOFF, Setpoint.NONE, command=cmd)

    def _fly(self, obs: Observation) -> Action:
        t = obs.state.t_s - self._fly_t0
        if t >= self.duration_s:
            nxt = Phase.LAND if self.p.on_done == "land" else Phase.HOLD
            self._end_ref = self.trajectory.sample(self.duration_s)
            self._enter(nxt, obs.now_s)
            return self._land(obs) if nxt == Phase.LAND else self._hold(obs)
        return Action(Phase.FLY, Setpoint.TRACK, self.trajectory.sample(t), traj_t_s=t)

    def _left_offboard(self, obs: Observation) -> bool:
        """The vehicle is no longer in the offboard mode we put it in (its own doing)."""
        return obs.mode is not None and modes.canonical_or_none(self.flavour, obs.mode) != \
            modes.offboard_mode(self.flavour)

    def _autopilot_chose(self, mode: Optional[str]) -> Optional[str]:
        """With ``autopilot_failsafe`` "accept": how the mode the vehicle is in is described
        when it is the autopilot's (or a pilot's) to keep, else None. A mode that lands by
        itself (LAND, RTL ...) is always kept; a hover (HOLD, LOITER) or a pilot mode when
        the autopilot switched to it in flight, or when our own failsafe wants a hold too
        (our LAND after a hold is no fight: the hold is not where the flight ends)."""
        if self.p.autopilot_failsafe != "accept" or mode is None:
            return None
        long = modes.long_name(self.flavour, mode)
        if modes.lands_by_itself(self.flavour, mode):
            return f"vehicle in {long}, left to the autopilot"
        if not (self._autopilot_switched or self.failsafe_mode == "hold"):
            return None
        if modes.is_safe_end_mode(self.flavour, mode):
            return f"vehicle in {long}, left to the autopilot"
        if modes.is_pilot_mode(self.flavour, mode):
            return f"vehicle in {long} (a pilot mode), left to the pilot"
        return None

    def _autopilot_switch(self, obs: Observation) -> Action:
        self._autopilot_switched = True
        return self._fail(obs, f"the autopilot switched from {modes.offboard_mode(self.flavour)} to "
                               f"{modes.long_name(self.flavour, obs.mode)}")

    def _switch_to(self, obs: Observation, name: str, phase: Phase) -> tuple[Optional[Action], bool]:
        """Keep the trajectory's end point streamed while asking for ``name``; (action, done).
        The vehicle already in a mode of its own choosing (see :meth:`_autopilot_chose`) ends
        the flight failsafe instead."""
        if obs.mode == name:
            return None, True
        if self._left_offboard(obs) and (modes.is_safe_end_mode(self.flavour, obs.mode)
                                         or modes.is_pilot_mode(self.flavour, obs.mode)) \
                and self.p.autopilot_failsafe == "accept":
            return self._autopilot_switch(obs), False
        cmd, err = self._attempt_for(f"switch to {name}", self._mode_cmd(name, bool(obs.armed))).step(obs)
        if err:
            return self._fail(obs, err), False
        return Action(phase, Setpoint.TRACK, self._end_ref, command=cmd), False

    def _hold(self, obs: Observation) -> Action:
        act, done = self._switch_to(obs, modes.hold_mode(self.flavour), Phase.HOLD)
        if not done:
            return act
        self._enter(Phase.DONE, obs.now_s)
        return Action(Phase.DONE, finished=True, exit_code=EXIT_DONE, reason="holding")

    def _land(self, obs: Observation) -> Action:
        name = modes.land_mode(self.flavour)
        if obs.on_ground() or not obs.armed:
            self._enter(Phase.DISARM, obs.now_s)
            return self._disarm(obs)
        if self._land_since is None:
            if obs.mode != name:
                act, _ = self._switch_to(obs, name, Phase.LAND)
                return act
            self._land_since = obs.now_s
        # in LAND the autopilot flies: stream nothing
        if obs.now_s - self._land_since > self.p.land_timeout_s:
            return self._fail(obs, f"not landed within mission.land_timeout_s {self.p.land_timeout_s:g} s")
        return Action(Phase.LAND)

    def _disarm(self, obs: Observation) -> Action:
        if not obs.armed or not self.p.disarm:
            self._enter(Phase.DONE, obs.now_s)
            return Action(Phase.DONE, finished=True, exit_code=EXIT_DONE, reason="landed")
        cmd, err = self._attempt_for("disarming", (MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0.0))).step(obs)
        if err:
            return self._fail(obs, err)
        return Action(Phase.DISARM, command=cmd)

    def _operator(self, obs: Observation) -> None:
        """An operator's request: "arm" lets ARM send the arming command when mission.arm is
        false; "hold" / "land" in TAKEOFF or FLY end the flight as ``mission.on_done`` would,
        at the current reference's point. Anything else is ignored here (the bus replies)."""
        if obs.operator == "arm":
            self._operator_arm = True
        elif obs.operator in ("hold", "land") and self.phase in (Phase.TAKEOFF, Phase.FLY):
            t_v = obs.state.t_s
            ref = (self.trajectory.sample(t_v - self._fly_t0) if self.phase == Phase.FLY
                   else self._takeoff_traj.sample(self._tt))
            self._end_ref = HoverTrajectory(tuple(float(v) for v in ref.pos_ned_m), ref.yaw_rad).sample(0.0)
            self._enter(Phase.HOLD if obs.operator == "hold" else Phase.LAND, obs.now_s)

    def _failsafe(self, obs: Observation) -> Action:
        """Hold or Land first (confirmed by HEARTBEAT), then finish with exit 1. Nothing to
        command on a vehicle that is not armed, nor (``autopilot_failsafe`` "accept") over a
        mode the autopilot chose. While the switch is pending a fresh state keeps a
        position-hold setpoint streaming (never a silent OFFBOARD); a stale one streams
        nothing, so PX4's own offboard-loss failsafe (COM_OF_LOSS_T) also applies, and on PX4
        a long stale stretch holds every request back (see the module docstring)."""
        if self._failsafe_done or obs.armed is None:
            self._failsafe_done = True
            return Action(Phase.FAILSAFE, finished=True, exit_code=EXIT_FAILSAFE, reason=self.reason)
        if obs.armed is False:  # nothing to command; say so when it had been armed (its own failsafe landed it)
            return self._finish_failsafe("vehicle disarmed") if self._seen_armed else self._finish_failsafe(None)
        name = (modes.land_mode if self.failsafe_mode == "land" else modes.hold_mode)(self.flavour)
        chose = self._autopilot_chose(obs.mode) if self._left_offboard(obs) else None
        if chose and self._autopilot_switched:
            return self._finish_failsafe(chose)
        if modes.canonical_or_none(self.flavour, obs.mode) == name:
            return self._finish_failsafe(f"vehicle in {name}")
        if chose:
            return self._finish_failsafe(chose)
        if self._held_back(obs):
            limit = self.p.command_timeout_s * (self.p.command_retries + 1)
            if not obs.fresh and obs.now_s - self.t_phase > limit:
                return self._finish_failsafe(
                    f"no telemetry for {obs.now_s - (self._last_fresh_s or self.t_phase):.1f} s: "
                    f"left to the vehicle's own failsafe")
            return Action(Phase.FAILSAFE, reason=self.reason)  # no request, no setpoint: learn the mode first
        cmd, err = self._attempt_for(f"failsafe switch to {name}", self._mode_cmd(name, True)).step(obs)
        if err:
            return self._finish_failsafe(err)
        if obs.fresh and obs.state is not None:
            if self._fs_ref is None:
                self._fs_ref = HoverTrajectory(tuple(float(v) for v in obs.state.pos_ned_m), 0.0).sample(0.0)
            return Action(Phase.FAILSAFE, Setpoint.TRACK, self._fs_ref, command=cmd, reason=self.reason)
        return Action(Phase.FAILSAFE, command=cmd, reason=self.reason)

    def _finish_failsafe(self, what: Optional[str]) -> Action:
        self._failsafe_done = True
        if what:
            self.reason = f"{self.reason}; {what}"
        return Action(Phase.FAILSAFE, finished=True, exit_code=EXIT_FAILSAFE, reason=self.reason)

    def _held_back(self, obs: Observation) -> bool:
        """PX4 with "accept": its own offboard-loss failsafe may have run (no fresh state, so
        no setpoint, for PX4_OFFBOARD_LOSS_S), and the mode it chose is not known yet (still
        stale, or fresh again for less than MODE_SETTLE_S): send nothing that would undo it."""
        if self.flavour != "px4" or self.p.autopilot_failsafe != "accept":
            return False
        if not obs.fresh:
            return self._last_fresh_s is not None and obs.now_s - self._last_fresh_s >= PX4_OFFBOARD_LOSS_S
        return self._lapse_end_s is not None and obs.now_s - self._lapse_end_s < MODE_SETTLE_S


def phase_durations(history: list[tuple[float, Phase]]) -> list[dict]:
    """[{t, phase}] relative to the first entry (for the JSON summary)."""
    if not history:
        return []
    t0 = history[0][0]
    return [{"t": round(t - t0, 3), "phase": p.value} for t, p in history]


__all__ = ["Phase", "Setpoint", "Ack", "Observation", "Action", "Mission", "PHASE_CODE", "phase_durations",
           "EXIT_DONE", "EXIT_FAILSAFE"]
